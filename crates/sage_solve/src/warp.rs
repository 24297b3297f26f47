//! Walking in phase by time-warping the model's legs ([`crate::LocomotionSettings::leg_warp`]).
//!
//! The model's legs walk, but out of phase with the player (its footfalls are not the
//! player's). The head says when the player's feet land ([`crate::LocomotionDetector`]'s
//! footfalls). Instead of holding the model's feet where the head says they landed (which pulls
//! against the model's swinging leg, [`crate::LocomotionSettings::phase_steps`]), this shows the
//! model's own leg motion *later*, by a delay chosen so that its footfalls land when the
//! player's do, and with the legs mirrored (left does what right did) when that needs less
//! delay. The delay changes slowly (the legs play at 1 ± [`crate::LocomotionSettings::warp_rate`]
//! speed) and the mirror blends in; off a walk both ease back to none.
//!
//! Measured (`docs/solve.md`, "Walking: why the feet slide"): the model's footfalls lead the
//! player's by only ~0.1 s, and the warp makes the walking skate worse. The model's feet glide
//! through their stance. The same swing signal gives [`LegWarp::stance`], the contacts of
//! [`crate::LocomotionSettings::reach_contacts`], and [`LegWarp::stride_scale`], the longer
//! strides of [`crate::LocomotionSettings::stride_warp`].

use crate::locomotion::{Locomotion, LocomotionDetector, LocomotionSettings};
use glam::{Quat, Vec3};
use sage_body::NUM_JOINTS;
use std::collections::VecDeque;

/// The leg joints (SMPL): hips, knees, ankles, feet, left then right of each pair.
const LEG: [usize; 8] = [1, 2, 4, 5, 7, 8, 10, 11];

/// The legs of one pose: each of [`LEG`]'s local rotations.
type Legs = [Quat; 8];

/// The mirror image of a leg's local rotation in the body's sagittal plane.
fn mirror(q: Quat) -> Quat {
    Quat::from_xyzw(q.x, -q.y, -q.z, q.w)
}

/// The maxima of a signal that rise at least a prominence above the minima between them.
#[derive(Clone, Copy, Debug, Default)]
struct Peak {
    /// Looking for a maximum (else for a minimum).
    rising: bool,
    extreme: Option<(f32, f64)>,
    /// A maximum has been confirmed (the first minimum sought is not a stance).
    started: bool,
}

impl Peak {
    /// The time of a maximum, once the signal has fallen `prominence` below it.
    fn update(&mut self, x: f32, t: f64, prominence: f32) -> Option<f64> {
        let Some((e, te)) = self.extreme else {
            self.extreme = Some((x, t));
            return None;
        };
        if self.rising {
            if x > e {
                self.extreme = Some((x, t));
            } else if x < e - prominence {
                self.rising = false;
                self.started = true;
                self.extreme = Some((x, t));
                return Some(te);
            }
        } else if x < e {
            self.extreme = Some((x, t));
        } else if x > e + prominence {
            self.rising = true;
            self.extreme = Some((x, t));
        }
        None
    }
}

/// A time warp of one stream's legs.
#[derive(Clone, Debug, Default)]
pub struct LegWarp {
    history: VecDeque<(f64, Legs)>,
    time: f64,
    /// Each foot's reach ahead of the pelvis along the direction of travel (the model's own
    /// legs): its extremes.
    reach: [Peak; 2],
    /// The model's last footfall of each foot (its own legs, before the warp): the moment the
    /// foot is farthest ahead of the pelvis (the heel strike; the model's feet glide, so its
    /// toe heights do not say when they land).
    model_fall: [Option<f64>; 2],
    last_footfall: Option<f64>,
    /// Each foot's mean reach ahead of the pelvis (the middle of its swing), and its last reach.
    center: [Option<f32>; 2],
    last_ahead: [Option<f32>; 2],
    /// How fast the model's stance feet move back relative to the pelvis (m/s, smoothed).
    back_speed: Option<f32>,
    /// How far (0–1) the stride scaling is applied (it eases in and out with the walk).
    stride_weight: f32,
    delay: f32,
    target: f32,
    mirror: f32,
    mirror_target: bool,
}

impl LegWarp {
    /// The delay the legs are shown at now (seconds).
    pub fn delay(&self) -> f32 {
        self.delay
    }

    /// Whether each of the model's feet is in its stance: moving back relative to the pelvis,
    /// from its farthest ahead (the heel strike) to its farthest behind (the toe-off), each
    /// extreme confirmed once the foot has moved 3 cm back from it. The model's feet glide, so
    /// their heights do not say when they are down; this does.
    pub fn stance(&self) -> [bool; 2] {
        self.reach
            .map(|r| !r.rising && r.extreme.is_some() && r.started)
    }

    /// The stride scaling ([`crate::LocomotionSettings::stride_warp`]): how much farther each
    /// foot swings about the middle of its swing, so that a stance foot moves back relative to
    /// the pelvis at the body's `speed` (m/s, world) and stays put: 1 (none) up to `most`,
    /// eased in and out with the walk.
    pub fn stride_scale(&self, speed: f32, most: f32) -> f32 {
        let f = match self.back_speed {
            Some(b) if b > 0.05 => (speed / b).clamp(1.0, most.max(1.0)),
            _ => 1.0,
        };
        1.0 + (f - 1.0) * self.stride_weight
    }

    /// The offset that scales foot `k`'s swing by `f` (see [`Self::stride_scale`]): along
    /// `travel`, `f − 1` times the foot's reach ahead of `pelvis` beyond the swing's middle.
    pub fn stride_offset(&self, k: usize, toe: Vec3, pelvis: Vec3, travel: Vec3, f: f32) -> Vec3 {
        let ahead = (toe - pelvis).dot(travel);
        let c = self.center[k].unwrap_or(ahead);
        travel * ((f - 1.0) * (ahead - c))
    }

    /// How far (0–1) the legs are mirrored now.
    pub fn mirrored(&self) -> f32 {
        self.mirror
    }

    /// Takes the model's pose (`local`, its pelvis and toe positions) for a step of `dt`, the
    /// head's locomotion state, and returns the legs to show in place of the model's.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        local: &[Quat; NUM_JOINTS],
        pelvis: Vec3,
        toes: [Vec3; 2],
        dt: f32,
        scale: f32,
        detector: &LocomotionDetector,
        s: &LocomotionSettings,
    ) -> [Quat; NUM_JOINTS] {
        self.time += dt as f64;
        if s.leg_warp {
            // (the poses a delay can show; the stances and stride scale need none)
            self.history.push_back((self.time, LEG.map(|j| local[j])));
            let keep = s.warp_max_delay as f64 + 0.2;
            while self.history.len() > 2 && self.time - self.history[1].0 > keep {
                self.history.pop_front();
            }
        } else {
            self.history.clear();
        }
        let travel = detector.velocity().normalize_or_zero();
        let walking = detector.state() == Locomotion::Walking;
        for k in 0..2 {
            let ahead = (toes[k] - pelvis).dot(travel);
            if let Some(t) = self.reach[k].update(ahead, self.time, s.reach_prominence * scale) {
                self.model_fall[k] = Some(t);
            }
            // the swing's middle (over about a second) and the stance feet's speed back
            let a = (dt / 1.0).min(1.0);
            let c = self.center[k].get_or_insert(ahead);
            *c += a * (ahead - *c);
            if let Some(last) = self.last_ahead[k]
                && walking
                && dt > 0.0
                && self.stance()[k]
            {
                // (the stance as read runs a little past the farthest behind, where the foot
                // already moves forward: only the frames it moves back count)
                let v = (last - ahead) / dt;
                if v > 0.0 {
                    let b = self.back_speed.get_or_insert(v);
                    *b += (dt / 0.5).min(1.0) * (v - *b);
                }
            }
            self.last_ahead[k] = Some(ahead);
        }
        let ease = dt / 0.3;
        self.stride_weight = if walking {
            (self.stride_weight + ease).min(1.0)
        } else {
            (self.stride_weight - ease).max(0.0)
        };
        if !walking {
            self.target = 0.0;
            self.mirror_target = false;
        } else if let (Some(f), Some(p)) = (detector.footfalls().last(), detector.step_period())
            && self.last_footfall.is_none_or(|t| f.time > t)
        {
            self.last_footfall = Some(f.time);
            // the player's contact start, and the delay that puts the model's (or, mirrored,
            // the other foot's) last contact start there
            let at = f.time - s.footfall_delay as f64;
            let stride = 2.0 * p as f64;
            let wrap = |d: f64| d.rem_euclid(stride) as f32;
            let side = f.side;
            let plain = self.model_fall[side].map(|t| wrap(at - t));
            let mirrored = self.model_fall[1 - side].map(|t| wrap(at - t));
            let best = match (plain, mirrored) {
                (Some(a), Some(b)) => {
                    // keep the current mirroring unless the other is clearly shorter
                    let keep = if self.mirror_target { b } else { a };
                    let other = if self.mirror_target { a } else { b };
                    if other + 0.1 < keep {
                        Some((other, !self.mirror_target))
                    } else {
                        Some((keep, self.mirror_target))
                    }
                }
                (Some(a), None) => Some((a, false)),
                (None, Some(b)) => Some((b, true)),
                (None, None) => None,
            };
            if let Some((d, m)) = best.filter(|(d, _)| *d <= s.warp_max_delay) {
                self.target = d;
                self.mirror_target = m;
            }
        }
        let step = s.warp_rate.max(0.0) * dt;
        self.delay += (self.target - self.delay).clamp(-step, step);
        let mstep = dt / 0.25;
        self.mirror = if self.mirror_target {
            (self.mirror + mstep).min(1.0)
        } else {
            (self.mirror - mstep).max(0.0)
        };
        let mut out = *local;
        if !s.leg_warp {
            return out;
        }
        if self.delay <= 1e-4 && self.mirror <= 0.0 {
            return out;
        }
        let shown = self.sample(self.time - self.delay as f64);
        for (i, &j) in LEG.iter().enumerate() {
            let plain = shown[i];
            let other = mirror(shown[i ^ 1]);
            out[j] = plain.slerp(other, self.mirror).normalize();
        }
        out
    }

    /// The legs at `t` (between the stored poses; the oldest before them).
    fn sample(&self, t: f64) -> Legs {
        let h = &self.history;
        let i = h.partition_point(|x| x.0 <= t);
        if i == 0 {
            return h[0].1;
        }
        if i >= h.len() {
            return h[h.len() - 1].1;
        }
        let (a, b) = (&h[i - 1], &h[i]);
        let u = ((t - a.0) / (b.0 - a.0).max(1e-9)).clamp(0.0, 1.0) as f32;
        let mut out = a.1;
        for k in 0..8 {
            out[k] = a.1[k].slerp(b.1[k], u).normalize();
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirroring_twice_is_the_identity_and_swaps_sides() {
        let q = Quat::from_euler(glam::EulerRot::XYZ, 0.3, -0.2, 0.5);
        assert!(mirror(mirror(q)).abs_diff_eq(q, 1e-6));
        // a hip flexed forward (about +X) stays flexed forward; a yaw turns the other way
        let flex = Quat::from_rotation_x(0.4);
        assert!(mirror(flex).abs_diff_eq(flex, 1e-6));
        let yaw = Quat::from_rotation_y(0.4);
        assert!(mirror(yaw).abs_diff_eq(Quat::from_rotation_y(-0.4), 1e-6));
        assert_eq!(LEG.map(|j| j % 3), [1, 2, 1, 2, 1, 2, 1, 2]);
    }

    #[test]
    fn off_a_walk_the_legs_are_the_models() {
        let mut w = LegWarp::default();
        let d = LocomotionDetector::new();
        let s = LocomotionSettings {
            leg_warp: true,
            ..LocomotionSettings::CMU
        };
        let mut local = [Quat::IDENTITY; NUM_JOINTS];
        for i in 0..120 {
            local[1] = Quat::from_rotation_x(0.01 * i as f32);
            let out = w.update(&local, Vec3::ZERO, [Vec3::ZERO; 2], 1.0 / 60.0, 1.0, &d, &s);
            assert_eq!(out, local);
        }
        assert_eq!((w.delay(), w.mirrored()), (0.0, 0.0));
    }

    #[test]
    fn a_delay_shows_the_legs_of_that_long_ago() {
        let mut w = LegWarp::default();
        let mut local = [Quat::IDENTITY; NUM_JOINTS];
        for i in 0..60 {
            local[4] = Quat::from_rotation_x(0.01 * i as f32);
            w.history
                .push_back((i as f64 / 60.0, LEG.map(|j| local[j])));
        }
        let legs = w.sample(0.5);
        assert!(legs[2].abs_diff_eq(Quat::from_rotation_x(0.30), 1e-5));
        let legs = w.sample(0.5 + 0.5 / 60.0);
        assert!(legs[2].abs_diff_eq(Quat::from_rotation_x(0.305), 1e-5));
    }

    #[test]
    fn the_stance_is_the_foot_moving_back_from_its_farthest_ahead() {
        // a body walking +Z at 1 m/s; the left foot swings 0.3 m ahead and behind the pelvis
        // with a 1 s stride (farthest ahead at t = 0.25 + k), the right foot half a stride later
        let s = LocomotionSettings {
            reach_contacts: true,
            ..LocomotionSettings::CMU
        };
        let mut d = LocomotionDetector::new();
        let mut w = LegWarp::default();
        let dt = 1.0 / 60.0;
        let local = [Quat::IDENTITY; NUM_JOINTS];
        let mut wrong = 0;
        let mut frames = 0;
        for i in 0..240 {
            let t = i as f32 * dt;
            let pelvis = Vec3::new(0.0, 0.9, t);
            let head = pelvis + Vec3::Y * 0.7;
            d.update(head, Quat::IDENTITY, pelvis, 0.0, 1.6, dt, 1.0, &s);
            let ahead = |phase: f32| 0.3 * (std::f32::consts::TAU * (t - phase)).sin();
            let toes = [ahead(0.0), ahead(0.5)].map(|a| pelvis + Vec3::new(0.0, -0.85, a));
            w.update(&local, pelvis, toes, dt, 1.0, &d, &s);
            if t > 1.0 {
                // moving back: the derivative of the swing is negative, 0.1 s of slack each side
                // of the extremes (where the 3 cm confirmation lags)
                for (k, phase) in [0.0f32, 0.5].into_iter().enumerate() {
                    let u = (t - phase - 0.25).rem_euclid(1.0);
                    if (0.1..0.4).contains(&u) || (0.6..0.9).contains(&u) {
                        frames += 1;
                        let back = u < 0.5;
                        if w.stance()[k] != back {
                            wrong += 1;
                        }
                    }
                }
            }
        }
        assert!(frames > 150);
        assert_eq!(wrong, 0, "{wrong} of {frames} foot-frames");
    }

    #[test]
    fn short_strides_are_scaled_to_the_body_s_travel() {
        // the body at 1 m/s, the feet swinging only ±0.1 m about the pelvis with a 1 s stride:
        // in a stance a foot moves back at 2·0.1·2π·(mean |cos|) ≈ 0.4 m/s on average, so the
        // strides need about 2.5 times their length
        let s = LocomotionSettings::CMU;
        let mut d = LocomotionDetector::new();
        let mut w = LegWarp::default();
        let dt = 1.0 / 60.0;
        let local = [Quat::IDENTITY; NUM_JOINTS];
        assert_eq!(w.stride_scale(1.0, 4.0), 1.0, "nothing measured yet");
        let mut last = (Vec3::ZERO, [Vec3::ZERO; 2]);
        for i in 0..300 {
            let t = i as f32 * dt;
            let pelvis = Vec3::new(0.0, 0.9, t);
            d.update(
                pelvis + Vec3::Y * 0.7,
                Quat::IDENTITY,
                pelvis,
                0.0,
                1.6,
                dt,
                1.0,
                &s,
            );
            let ahead = |phase: f32| 0.1 * (std::f32::consts::TAU * (t - phase)).sin();
            let toes = [ahead(0.0), ahead(0.5)].map(|a| pelvis + Vec3::new(0.0, -0.85, a));
            w.update(&local, pelvis, toes, dt, 1.0, &d, &s);
            last = (pelvis, toes);
        }
        let f = w.stride_scale(1.0, 4.0);
        assert!((2.0..3.2).contains(&f), "scale {f}");
        assert_eq!(w.stride_scale(1.0, 1.5), 1.5, "capped");
        // the offset moves a foot along the travel by (f − 1) times its reach beyond the middle
        let (pelvis, toes) = last;
        let off = w.stride_offset(0, toes[0], pelvis, Vec3::Z, f);
        let beyond = (toes[0] - pelvis).z - w.center[0].unwrap();
        assert!((off - Vec3::Z * ((f - 1.0) * beyond)).length() < 1e-6);
        assert!(
            w.center[0].unwrap().abs() < 0.03,
            "the swing's middle {:?}",
            w.center
        );
    }
}
