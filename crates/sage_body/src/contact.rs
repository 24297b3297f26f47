//! Foot contact: detection with hysteresis, and foot locking with ease-in and ease-out.
//!
//! **Contact** of a foot is decided on its toe joint (SMPL joint 10 / 11, the ball of the foot,
//! the part planted longest in a step): its height above the ground *less its rest clearance*
//! (the toe joint's height above the sole when standing; 0 = resting on the ground) and its
//! horizontal speed. A foot comes into contact when both are under the `on` thresholds and
//! leaves it when either is over the `off` thresholds. Heights and speeds are at the SMPL mean
//! skeleton's size: callers divide by the avatar's scale.
//!
//! The default thresholds are derived from the CMU ground truth (`sage data contacts`, see
//! `docs/solve.md`): on the CMU train split the toe joint's height above its clip's floor has
//! its mode at the floor, and a planted toe moves at well under 0.1 m/s; the thresholds sit
//! above the planted cluster and below the swing phase.

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// Thresholds of [`ContactDetector`] (metres above the ground less clearance, m/s horizontal).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContactThresholds {
    /// Contact starts below this height…
    pub on_height: f32,
    /// …and ends above this one.
    pub off_height: f32,
    /// Contact starts below this horizontal speed…
    pub on_speed: f32,
    /// …and ends above this one.
    pub off_speed: f32,
}

impl Default for ContactThresholds {
    fn default() -> Self {
        Self::CMU
    }
}

impl ContactThresholds {
    /// Derived from the CMU ground truth (see the module docs and `docs/solve.md`).
    pub const CMU: Self = Self {
        on_height: 0.03,
        off_height: 0.05,
        on_speed: 0.15,
        off_speed: 0.3,
    };
}

/// Contact state of one foot.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ContactDetector {
    /// In contact now.
    pub in_contact: bool,
    prev: Option<Vec3>,
}

impl ContactDetector {
    /// The world moved under the foot (a teleport): the remembered toe position moves along.
    pub fn move_origin(&mut self, rotation: glam::Quat, translation: Vec3) {
        if let Some(p) = &mut self.prev {
            *p = rotation * *p + translation;
        }
    }

    /// Updates the state from the toe joint's position (Y up), its height above the ground less
    /// clearance, and the step `dt`. `scale` divides heights and speeds to the model's size.
    /// The first call (no speed yet) only looks at the height. Non-finite input keeps the state.
    pub fn update(
        &mut self,
        position: Vec3,
        height: f32,
        dt: f32,
        scale: f32,
        t: &ContactThresholds,
    ) -> bool {
        if !(position.is_finite() && height.is_finite()) {
            return self.in_contact;
        }
        let s = if scale > 1e-3 { scale } else { 1.0 };
        let h = height / s;
        let speed = match self.prev {
            Some(p) if dt > 0.0 => {
                let d = position - p;
                Vec3::new(d.x, 0.0, d.z).length() / dt / s
            }
            _ => 0.0,
        };
        self.prev = Some(position);
        self.in_contact = if self.in_contact {
            !(h > t.off_height || speed > t.off_speed)
        } else {
            h < t.on_height && speed < t.on_speed
        };
        self.in_contact
    }

    /// Forgets the history (after a teleport or a restart).
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

/// Contact labels of a whole sequence of toe positions (Y up) over a flat floor at
/// `floor + clearance`, at `fps`. Used for the ground truth's contacts in the metrics.
pub fn contact_labels(
    toe: &[Vec3],
    floor: f32,
    clearance: f32,
    fps: f32,
    t: &ContactThresholds,
) -> Vec<bool> {
    let mut d = ContactDetector::default();
    toe.iter()
        .map(|p| d.update(*p, p.y - floor - clearance, 1.0 / fps, 1.0, t))
        .collect()
}

/// Foot locking parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LockParams {
    /// Seconds for the lock's weight to go 0 → 1 after contact starts.
    pub ease_in: f32,
    /// Seconds for it to go 1 → 0 after contact ends.
    pub ease_out: f32,
    /// A lock further than this from the model's foot (metres, at the model's size) is let go
    /// at once (a teleport, a turn the model made on the spot)…
    pub max_drift: f32,
    /// …or, when this is above 0, eased out over this many seconds (the foot moves to the
    /// model's without a jump; it is not locked again until the ease has ended).
    #[serde(default)]
    pub drift_ease_out: f32,
}

impl Default for LockParams {
    fn default() -> Self {
        Self {
            ease_in: 0.08,
            ease_out: 0.15,
            max_drift: 0.25,
            drift_ease_out: 0.0,
        }
    }
}

/// A foot's lock: while in contact the foot stays where it was planted.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FootLock {
    /// Where the foot is planted, while locked or easing out.
    pub point: Option<Vec3>,
    /// The lock's weight 0–1 (smoothstepped when used).
    pub weight: f32,
    /// Easing out because the lock drifted too far from the model's foot
    /// ([`LockParams::drift_ease_out`]).
    pub drifted: bool,
}

fn smoothstep(u: f32) -> f32 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

impl FootLock {
    /// Whether the lock holds the foot fully where it was planted: locked, eased all the way
    /// in, not easing out (the foot does not move while this holds; while easing in or out it
    /// does).
    pub fn holds(&self) -> bool {
        self.point.is_some() && self.weight >= 1.0 && !self.drifted
    }

    /// The world moved (a teleport): the planted point moves along.
    pub fn move_origin(&mut self, rotation: glam::Quat, translation: Vec3) {
        if let Some(p) = &mut self.point {
            *p = rotation * *p + translation;
        }
    }

    /// Updates the lock and returns the foot's target: the model's position `model`, the planted
    /// point, or a blend while easing. A new lock plants the foot at `plant` (the model's foot
    /// put on the ground). `scale` scales `max_drift` to the avatar's size.
    pub fn update(
        &mut self,
        contact: bool,
        model: Vec3,
        plant: Vec3,
        dt: f32,
        scale: f32,
        p: &LockParams,
    ) -> Vec3 {
        if !model.is_finite() {
            return self.point.unwrap_or(model);
        }
        let dt = if dt.is_finite() { dt.max(0.0) } else { 0.0 };
        if let Some(pt) = self.point
            && pt.distance(model) > p.max_drift * scale
        {
            if p.drift_ease_out > 0.0 {
                self.drifted = true;
            } else {
                *self = Self::default();
            }
        }
        if contact && !self.drifted {
            if self.point.is_none() && plant.is_finite() {
                self.point = Some(plant);
                self.weight = 0.0;
            }
            self.weight = (self.weight + dt / p.ease_in.max(1e-4)).min(1.0);
        } else if self.point.is_some() {
            let out = if self.drifted {
                p.drift_ease_out
            } else {
                p.ease_out
            };
            self.weight -= dt / out.max(1e-4);
            if self.weight <= 0.0 {
                *self = Self::default();
            }
        }
        match self.point {
            Some(pt) => model.lerp(pt, smoothstep(self.weight)),
            None => model,
        }
    }

    /// Lets go at once.
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hysteresis() {
        let t = ContactThresholds::CMU;
        let mut d = ContactDetector::default();
        let dt = 1.0 / 60.0;
        assert!(d.update(Vec3::ZERO, 0.0, dt, 1.0, &t));
        // between on and off: stays in contact
        let mid = (t.on_height + t.off_height) / 2.0;
        assert!(d.update(Vec3::ZERO, mid, dt, 1.0, &t));
        assert!(!d.update(Vec3::ZERO, t.off_height + 0.01, dt, 1.0, &t));
        // between on and off: stays out
        assert!(!d.update(Vec3::ZERO, mid, dt, 1.0, &t));
        assert!(d.update(Vec3::ZERO, 0.0, dt, 1.0, &t));
        // a fast foot leaves contact
        assert!(!d.update(Vec3::X * (t.off_speed * dt * 1.5), 0.0, dt, 1.0, &t));
        // scale: a 2x avatar's foot at 1.5x the height threshold is still "low"
        let mut d = ContactDetector::default();
        assert!(d.update(Vec3::ZERO, t.on_height * 1.5, dt, 2.0, &t));
    }

    #[test]
    fn a_locked_foot_does_not_drift_and_eases_in_and_out() {
        let p = LockParams::default();
        let mut l = FootLock::default();
        let dt = 1.0 / 60.0;
        let plant = Vec3::new(0.1, 0.05, 0.2);
        // the model's foot slides 3 mm per step while in contact (18 cm in all, under max_drift)
        let mut first_locked = None;
        let mut prev = None;
        let mut max_jump = 0.0f32;
        for i in 0..60 {
            let model = plant + Vec3::X * (0.003 * i as f32);
            let t = l.update(true, model, model, dt, 1.0, &p);
            if let Some(pv) = prev {
                max_jump = max_jump.max(t.distance(pv));
            }
            prev = Some(t);
            assert_eq!(l.holds(), l.weight >= 1.0, "holds once eased in, at {i}");
            if l.weight >= 1.0 {
                let f = *first_locked.get_or_insert(t);
                assert!(t.distance(f) < 1e-3, "drift {} at {i}", t.distance(f));
            }
        }
        assert!(first_locked.is_some());
        assert!(max_jump < 0.02, "ease-in without a jump: {max_jump}");
        // contact ends: eases back to the model without a jump
        let model_end = plant + Vec3::X * 0.6;
        let mut prev = l.update(true, plant + Vec3::X * 0.1, plant, dt, 1.0, &p);
        assert_eq!(prev, plant, "still locked");
        for _ in 0..30 {
            let t = l.update(false, plant + Vec3::X * 0.1, plant, dt, 1.0, &p);
            assert!(!l.holds(), "easing out");
            assert!(
                t.distance(prev) < 0.02,
                "ease-out step {}",
                t.distance(prev)
            );
            prev = t;
        }
        assert_eq!(l.point, None);
        assert_eq!(l.update(false, model_end, plant, dt, 1.0, &p), model_end);
    }

    #[test]
    fn a_far_lock_is_let_go() {
        let p = LockParams::default();
        let mut l = FootLock::default();
        l.update(true, Vec3::ZERO, Vec3::ZERO, 0.1, 1.0, &p);
        let t = l.update(true, Vec3::X * 5.0, Vec3::X * 5.0, 0.0, 1.0, &p);
        assert_eq!(
            l.point,
            Some(Vec3::X * 5.0),
            "re-planted where the model is"
        );
        assert_eq!(t, Vec3::X * 5.0);
    }

    #[test]
    fn a_drifted_lock_eases_out_when_asked() {
        let dt = 1.0 / 60.0;
        let at_once = LockParams::default();
        let eased = LockParams {
            drift_ease_out: 0.2,
            ..at_once
        };
        for (p, frames) in [(at_once, 0usize), (eased, 12)] {
            let mut l = FootLock::default();
            for _ in 0..10 {
                l.update(true, Vec3::ZERO, Vec3::ZERO, dt, 1.0, &p);
            }
            // the model's foot moves away past max_drift, still in contact
            let mut last = Vec3::ZERO;
            let mut jumps = 0.0f32;
            let mut held = 0;
            let mut relocked = false;
            for i in 1..=30 {
                let model = Vec3::new(0.02 * i as f32 + 0.2, 0.0, 0.0);
                let out = l.update(true, model, model, dt, 1.0, &p);
                jumps = jumps.max(out.distance(last));
                last = out;
                if l.point.is_some_and(|pt| pt == Vec3::ZERO) {
                    held += 1;
                }
                relocked |= !l.drifted && l.point.is_some_and(|pt| pt != Vec3::ZERO);
            }
            if frames == 0 {
                // let go at once: the foot jumps to the model's
                assert!(jumps > 0.2, "{jumps}");
            } else {
                // eased: no jump, the old point held while it eases, then a new lock
                assert!(jumps < 0.1, "{jumps}");
                assert!((frames - 2..=frames + 2).contains(&held), "{held}");
                assert!(relocked, "locked again at the model's foot once eased out");
            }
        }
    }
}
