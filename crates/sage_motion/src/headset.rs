//! A simple headset model: what a real VR runtime does to the three tracker poses.
//!
//! Applied to [`TrackerFrame`]s before the features are built: white Gaussian position noise
//! (σ metres per axis), rotation noise (a random rotation whose axis-angle components are
//! Gaussian with σ degrees), a latency of whole frames (frame `t` shows the pose of `t − L`), and
//! dropped frames (with a probability per tracker and frame the tracker repeats its last
//! delivered pose and is flagged invalid). Seeded: the same seed gives the same output.

use crate::features::{NUM_TRACKERS, TrackerFrame};
use glam::Vec3;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// Headset imperfections.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadsetModel {
    /// Position noise σ per axis, metres.
    pub position_noise_m: f32,
    /// Rotation noise σ per axis-angle component, degrees.
    pub rotation_noise_deg: f32,
    /// Latency in frames.
    pub latency_frames: usize,
    /// Probability that a tracker's pose is dropped (held) in a frame.
    pub drop_probability: f32,
    /// RNG seed.
    pub seed: u64,
}

impl Default for HeadsetModel {
    /// A consumer headset: 3 mm position noise, 0.5° rotation noise, 1 frame (16.7 ms) latency,
    /// 1% dropped frames per tracker.
    fn default() -> Self {
        Self {
            position_noise_m: 0.003,
            rotation_noise_deg: 0.5,
            latency_frames: 1,
            drop_probability: 0.01,
            seed: 10,
        }
    }
}

impl HeadsetModel {
    /// Applies the model; returns the degraded frames and per-tracker validity.
    pub fn apply(&self, frames: &[TrackerFrame]) -> (Vec<TrackerFrame>, Vec<[bool; NUM_TRACKERS]>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(self.seed);
        let pos_n = Normal::new(0.0f32, self.position_noise_m.max(0.0)).expect("finite sigma");
        let rot_n = Normal::new(0.0f32, self.rotation_noise_deg.max(0.0).to_radians())
            .expect("finite sigma");
        let mut out = Vec::with_capacity(frames.len());
        let mut valid = Vec::with_capacity(frames.len());
        let mut last: Option<TrackerFrame> = None;
        for t in 0..frames.len() {
            let src = frames[t.saturating_sub(self.latency_frames)];
            let mut f = src;
            let mut v = [true; NUM_TRACKERS];
            for k in 0..NUM_TRACKERS {
                let noise = Vec3::new(
                    pos_n.sample(&mut rng),
                    pos_n.sample(&mut rng),
                    pos_n.sample(&mut rng),
                );
                let aa = Vec3::new(
                    rot_n.sample(&mut rng),
                    rot_n.sample(&mut rng),
                    rot_n.sample(&mut rng),
                );
                if self.position_noise_m > 0.0 {
                    f.positions[k] += noise;
                }
                if self.rotation_noise_deg > 0.0 {
                    f.rotations[k] =
                        (sage_body::rotation::axis_angle_to_quat(aa) * f.rotations[k]).normalize();
                }
                let dropped = rand::Rng::random::<f32>(&mut rng) < self.drop_probability;
                if dropped && let Some(l) = &last {
                    f.positions[k] = l.positions[k];
                    f.rotations[k] = l.rotations[k];
                    v[k] = false;
                }
            }
            last = Some(f);
            out.push(f);
            valid.push(v);
        }
        (out, valid)
    }

    /// No imperfections (the identity).
    pub fn perfect() -> Self {
        Self {
            position_noise_m: 0.0,
            rotation_noise_deg: 0.0,
            latency_frames: 0,
            drop_probability: 0.0,
            seed: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Quat;

    fn frames(n: usize) -> Vec<TrackerFrame> {
        (0..n)
            .map(|t| TrackerFrame {
                rotations: [Quat::from_rotation_z(0.01 * t as f32); 3],
                positions: [
                    Vec3::new(t as f32, 0.0, 1.6),
                    Vec3::new(t as f32, 0.3, 1.0),
                    Vec3::new(t as f32, -0.3, 1.0),
                ],
            })
            .collect()
    }

    #[test]
    fn perfect_is_identity_and_latency_shifts() {
        let f = frames(10);
        let (o, v) = HeadsetModel::perfect().apply(&f);
        assert_eq!(o, f);
        assert!(v.iter().all(|v| v.iter().all(|&x| x)));
        let (o, _) = HeadsetModel {
            latency_frames: 2,
            ..HeadsetModel::perfect()
        }
        .apply(&f);
        assert_eq!(o[5], f[3]);
        assert_eq!(o[0], f[0]);
    }

    #[test]
    fn noise_has_the_stated_size_and_is_seeded() {
        let f = frames(4000);
        let m = HeadsetModel {
            position_noise_m: 0.01,
            rotation_noise_deg: 1.0,
            ..HeadsetModel::perfect()
        };
        let (o, _) = m.apply(&f);
        let var: f32 = o
            .iter()
            .zip(&f)
            .map(|(a, b)| (a.positions[0] - b.positions[0]).length_squared())
            .sum::<f32>()
            / (3.0 * f.len() as f32);
        assert!((var.sqrt() - 0.01).abs() < 0.001, "{}", var.sqrt());
        assert_eq!(m.apply(&f).0, o);
        assert_ne!(
            HeadsetModel {
                seed: 11,
                ..m.clone()
            }
            .apply(&f)
            .0,
            o
        );
    }

    #[test]
    fn dropped_frames_hold_and_are_flagged() {
        let f = frames(2000);
        let m = HeadsetModel {
            drop_probability: 0.2,
            ..HeadsetModel::perfect()
        };
        let (o, v) = m.apply(&f);
        let dropped: usize = v.iter().flatten().filter(|x| !**x).count();
        assert!((900..1500).contains(&dropped), "{dropped}");
        for t in 1..f.len() {
            for k in 0..3 {
                if !v[t][k] {
                    assert_eq!(o[t].positions[k], o[t - 1].positions[k]);
                }
            }
        }
    }
}
