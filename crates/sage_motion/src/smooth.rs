//! Zero-phase low-pass filtering of clips (`sage data prepare --smooth <Hz>`).
//!
//! CMU's ground truth is noisy (ground-truth jitter about 15.7 ×10² m/s³ on our test split, AMASS
//! about 4), and models learn that noise. This filter smooths a clip without delaying it:
//!
//! * **rotations** on the rotation manifold, per joint: each frame's rotation `q_t` moves to the
//!   weighted mean of its neighbours in the tangent space at `q_t`,
//!   `q_t · exp(Σ_k w_k · log(q_t⁻¹ q_{t+k}))` (one Gauss–Newton step of the Karcher mean), with
//!   symmetric Gaussian weights, so it is zero-phase and never mixes Euler angles;
//! * **the pelvis position** with the same weights, per axis.
//!
//! The Gaussian's width comes from the cutoff: its −3 dB frequency is `fc` when
//! `σ = fs · √(ln 2) / (2π · fc)` frames. At the clip's ends the kernel is cut and renormalised.

use crate::clip::Clip;
use glam::{Quat, Vec3};
use sage_body::NUM_JOINTS;

/// Gaussian weights `w_{-r..=r}` (sum 1) for a −3 dB cutoff of `cutoff_hz` at `fps`.
pub fn gaussian_kernel(cutoff_hz: f32, fps: f32) -> Vec<f32> {
    let sigma = fps * std::f32::consts::LN_2.sqrt() / (2.0 * std::f32::consts::PI * cutoff_hz);
    let r = (3.0 * sigma).ceil().max(1.0) as i64;
    let w: Vec<f32> = (-r..=r)
        .map(|k| (-0.5 * (k as f32 / sigma).powi(2)).exp())
        .collect();
    let s: f32 = w.iter().sum();
    w.into_iter().map(|x| x / s).collect()
}

fn log(q: Quat) -> Vec3 {
    let q = if q.w < 0.0 { -q } else { q };
    let v = Vec3::new(q.x, q.y, q.z);
    let s = v.length();
    if s < 1e-9 {
        return 2.0 * v;
    }
    2.0 * s.atan2(q.w) * v / s
}

fn exp(v: Vec3) -> Quat {
    let a = v.length();
    if a < 1e-9 {
        return Quat::from_xyzw(0.5 * v.x, 0.5 * v.y, 0.5 * v.z, 1.0).normalize();
    }
    Quat::from_axis_angle(v / a, a)
}

/// The clip low-passed at `cutoff_hz` (see the module docs). A cutoff at or above half the
/// frame rate, not finite, or ≤ 0 returns the clip unchanged.
pub fn smooth_clip(clip: &Clip, cutoff_hz: f32) -> Clip {
    let n = clip.num_frames();
    if !(cutoff_hz.is_finite() && cutoff_hz > 0.0 && cutoff_hz < 0.5 * clip.fps) || n < 3 {
        return clip.clone();
    }
    let w = gaussian_kernel(cutoff_hz, clip.fps);
    let r = (w.len() / 2) as i64;
    let w = &w;
    let taps = |t: usize| -> Vec<(usize, f32)> {
        (-r..=r)
            .filter_map(|k| {
                let u = t as i64 + k;
                (0..n as i64)
                    .contains(&u)
                    .then(|| (u as usize, w[(k + r) as usize]))
            })
            .collect()
    };
    let mut out = clip.clone();
    for t in 0..n {
        let taps = taps(t);
        let norm: f32 = taps.iter().map(|(_, x)| x).sum();
        for j in 0..NUM_JOINTS {
            let q = clip.local_rotations[t][j];
            let mut v = Vec3::ZERO;
            for &(u, x) in &taps {
                v += x * log(q.conjugate() * clip.local_rotations[u][j]);
            }
            out.local_rotations[t][j] = (q * exp(v / norm)).normalize();
        }
        let mut p = Vec3::ZERO;
        for &(u, x) in &taps {
            p += x * clip.root_translation[u];
        }
        out.root_translation[t] = p / norm;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clip(n: usize, f: impl Fn(usize) -> (Quat, Vec3)) -> Clip {
        let mut c = Clip {
            name: "t".into(),
            subject: "s".into(),
            source: "test".into(),
            dataset: String::new(),
            fps: 60.0,
            local_rotations: vec![[Quat::IDENTITY; NUM_JOINTS]; n],
            root_translation: vec![Vec3::ZERO; n],
        };
        for t in 0..n {
            let (q, p) = f(t);
            c.local_rotations[t][18] = q;
            c.root_translation[t] = p;
        }
        c
    }

    #[test]
    fn the_kernel_has_its_cutoff() {
        // the kernel's gain at the cutoff frequency is 1/√2
        let (fc, fs) = (6.0f32, 60.0f32);
        let w = gaussian_kernel(fc, fs);
        let r = (w.len() / 2) as f32;
        let gain: f32 = w
            .iter()
            .enumerate()
            .map(|(i, x)| x * (2.0 * std::f32::consts::PI * fc / fs * (i as f32 - r)).cos())
            .sum();
        assert!(
            (gain - std::f32::consts::FRAC_1_SQRT_2).abs() < 0.01,
            "{gain}"
        );
    }

    #[test]
    fn noise_goes_slow_motion_stays_and_nothing_is_delayed() {
        // a slow swing (0.5 Hz) plus frame-to-frame noise
        let noisy = clip(600, |t| {
            let a = (t as f32 / 60.0 * std::f32::consts::TAU * 0.5).sin();
            let jitter = if t % 2 == 0 { 0.03 } else { -0.03 };
            (
                Quat::from_rotation_y(0.8 * a + jitter),
                Vec3::new(a + jitter, 0.0, 0.9),
            )
        });
        let s = smooth_clip(&noisy, 6.0);
        let clean = |t: usize| 0.8 * (t as f32 / 60.0 * std::f32::consts::TAU * 0.5).sin();
        for t in 30..570 {
            let got = s.local_rotations[t][18];
            let want = Quat::from_rotation_y(clean(t));
            assert!(got.angle_between(want) < 0.004, "frame {t}");
            assert!((s.root_translation[t].x - clean(t) / 0.8).abs() < 0.005);
        }
        // zero phase: the swing's peak stays at its frame (t = 30 + 120 k)
        let peak = (100..200)
            .max_by(|&a, &b| s.root_translation[a].x.total_cmp(&s.root_translation[b].x))
            .unwrap();
        assert!((peak as i64 - 150).abs() <= 1, "{peak}");
        // an untouched joint stays exactly the identity; a static clip stays itself
        assert!(s.local_rotations.iter().all(|r| r[3] == Quat::IDENTITY));
        let still = clip(50, |_| (Quat::from_rotation_x(0.3), Vec3::ONE));
        let s = smooth_clip(&still, 6.0);
        for t in 0..50 {
            assert!(s.local_rotations[t][18].angle_between(Quat::from_rotation_x(0.3)) < 1e-5);
            assert!((s.root_translation[t] - Vec3::ONE).length() < 1e-5);
        }
        // a cutoff past Nyquist is no filter
        assert_eq!(smooth_clip(&noisy, 40.0), noisy);
    }
}
