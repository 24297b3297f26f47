//! The One-Euro filter (Casiez, Roussel, Vogel, CHI 2012): a low-pass filter whose cutoff rises
//! with the signal's speed, so slow motion is smoothed (less jitter) and fast motion lags little.
//!
//! Per step with time step `dt`: the derivative `dx = (x − x̂_prev)/dt` is low-passed at
//! `d_cutoff`; the cutoff is `min_cutoff + beta·|dx̂|`; `x̂ = x̂_prev + α(x − x̂_prev)` with
//! `α = 1/(1 + τ/dt)`, `τ = 1/(2π·cutoff)`. [`OneEuroQuat`] does the same on the rotation
//! manifold (angular speed as the derivative, slerp as the blend).

use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

/// One-Euro parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OneEuroParams {
    /// Cutoff (Hz) at rest: lower smooths more.
    pub min_cutoff: f32,
    /// Cutoff increase per unit of speed (per m/s, or per rad/s): higher lags less.
    pub beta: f32,
    /// Cutoff (Hz) of the derivative's own low-pass.
    pub d_cutoff: f32,
}

impl Default for OneEuroParams {
    fn default() -> Self {
        Self {
            min_cutoff: 1.5,
            beta: 0.5,
            d_cutoff: 1.0,
        }
    }
}

fn alpha(cutoff: f32, dt: f32) -> f32 {
    let tau = 1.0 / (2.0 * std::f32::consts::PI * cutoff.max(1e-4));
    1.0 / (1.0 + tau / dt)
}

/// A One-Euro filter for a 3-vector.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OneEuroVec3 {
    prev: Option<(Vec3, Vec3)>,
}

impl OneEuroVec3 {
    /// Filters `x` after a step of `dt` seconds. A non-positive or non-finite `dt`, or a
    /// non-finite `x`, returns the last output unchanged (or `x` at the start).
    pub fn filter(&mut self, x: Vec3, dt: f32, p: &OneEuroParams) -> Vec3 {
        let Some((xp, dxp)) = self.prev else {
            if x.is_finite() {
                self.prev = Some((x, Vec3::ZERO));
            }
            return x;
        };
        if !(dt > 0.0 && dt.is_finite() && x.is_finite()) {
            return xp;
        }
        let dx = (x - xp) / dt;
        let dxh = dxp.lerp(dx, alpha(p.d_cutoff, dt));
        let a = alpha(p.min_cutoff + p.beta * dxh.length(), dt);
        let xh = xp.lerp(x, a);
        self.prev = Some((xh, dxh));
        xh
    }

    /// Forgets the history (the next value passes through).
    pub fn reset(&mut self) {
        self.prev = None;
    }
}

/// A One-Euro filter for a rotation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OneEuroQuat {
    prev: Option<(Quat, f32)>,
}

impl OneEuroQuat {
    /// Filters `q` after a step of `dt` seconds (see [`OneEuroVec3::filter`]).
    pub fn filter(&mut self, q: Quat, dt: f32, p: &OneEuroParams) -> Quat {
        let Some((qp, wp)) = self.prev else {
            if q.is_finite() && q.length() > 0.5 {
                self.prev = Some((q.normalize(), 0.0));
            }
            return q;
        };
        if !(dt > 0.0 && dt.is_finite() && q.is_finite() && q.length() > 0.5) {
            return qp;
        }
        let q = q.normalize();
        let q = if qp.dot(q) < 0.0 { -q } else { q };
        let w = crate::rotation::angle_between(qp, q) / dt;
        let wh = wp + (w - wp) * alpha(p.d_cutoff, dt);
        let a = alpha(p.min_cutoff + p.beta * wh, dt);
        let qh = qp.slerp(q, a).normalize();
        self.prev = Some((qh, wh));
        qh
    }

    /// Forgets the history.
    pub fn reset(&mut self) {
        self.prev = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooths_noise_at_rest_and_follows_motion() {
        let p = OneEuroParams::default();
        let mut f = OneEuroVec3::default();
        let dt = 1.0 / 60.0;
        // noisy constant signal: the output's spread is much smaller than the input's
        let mut seed = 1u32;
        let mut noise = || {
            seed = seed.wrapping_mul(1664525).wrapping_add(1013904223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        };
        let (mut input, mut out) = (Vec::new(), Vec::new());
        for _ in 0..600 {
            let x = 0.01 * noise();
            input.push(x);
            out.push(f.filter(Vec3::new(x, 0.0, 0.0), dt, &p).x);
        }
        let rms = |v: &[f32]| (v.iter().map(|x| x * x).sum::<f32>() / v.len() as f32).sqrt();
        let (a, b) = (rms(&input[300..]), rms(&out[300..]));
        assert!(b < 0.35 * a, "filtered rms {b} vs input rms {a}");
        // a fast ramp (1 m/s): the lag stays small
        let mut f = OneEuroVec3::default();
        let mut last = Vec3::ZERO;
        for i in 0..120 {
            last = f.filter(Vec3::X * (i as f32 * dt), dt, &p);
        }
        let lag = 119.0 * dt - last.x;
        assert!(lag > 0.0 && lag < 0.08, "lag {lag}");
    }

    #[test]
    fn quaternion_filter_converges_and_ignores_bad_input() {
        let p = OneEuroParams::default();
        let mut f = OneEuroQuat::default();
        let target = Quat::from_rotation_y(1.0);
        f.filter(Quat::IDENTITY, 1.0 / 60.0, &p);
        let mut q = Quat::IDENTITY;
        for _ in 0..600 {
            q = f.filter(target, 1.0 / 60.0, &p);
        }
        assert!(crate::rotation::angle_between(q, target) < 1e-3);
        let held = f.filter(Quat::from_xyzw(f32::NAN, 0.0, 0.0, 1.0), 1.0 / 60.0, &p);
        assert_eq!(held, q);
        assert_eq!(f.filter(target, 0.0, &p), q, "dt 0 keeps the output");
    }
}
