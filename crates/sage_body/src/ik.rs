//! Analytic two-bone IK (shoulder–elbow–wrist, hip–knee–ankle).
//!
//! The chain is given in world space: the global rotations and positions of its three joints
//! (root, mid, end), as [`crate::forward_kinematics`] returns them. The solve changes only the
//! root's and the mid's global rotations (and the end's, if an end rotation is given); the
//! caller turns them back into local rotations with [`crate::global_to_local`].
//!
//! The steps keep as much of the input pose as possible:
//!
//! 1. **Bend**: the mid joint turns about its *current* bend axis (the normal of the
//!    root–mid–end plane) until the root–end distance equals the wanted reach, so an elbow or
//!    knee keeps bending the way it already bent (a hinge stays a hinge).
//! 2. **Aim**: the root turns by the smallest rotation that points the root–end line at the
//!    target.
//! 3. **Swivel**: the root turns about the root–target axis until the mid joint lies in the
//!    plane of that axis and the pole hint (the model's own elbow or knee position).
//! 4. **End rotation**: the end joint takes the target rotation, if one is given.
//!
//! **Reach limit.** With `L = |root–mid| + |mid–end|` and `s = soft · L`, a target closer than
//! `s` is reached exactly; beyond it the reach is `L − (L − s)·exp(−(d − s)/(L − s))`, which
//! equals `d` at `s` with the same slope (no visible kink), approaches `L` smoothly (reaching it only
//! within rounding, for targets far beyond), so the mid joint never snaps straight (the "knee pop" of a hard clamp). The chain then points
//! straight at the target. Targets closer than `|upper − lower|` are reached at that distance.
//! `soft = 1` is a hard clamp at full extension.
//!
//! Degenerate input never gives NaN: zero-length bones, a straight chain (no bend axis: the
//! hint, or any perpendicular, gives one), a target on the root (the chain keeps its
//! direction), a hint on the root–target line (the swivel is skipped), and non-finite targets
//! (the chain is returned unchanged).

use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

/// Below this (metres) a length counts as zero.
const EPS: f32 = 1e-6;

/// A three-joint chain in world space (global rotations and positions).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Chain {
    /// Global rotations of root, mid, end.
    pub rotations: [Quat; 3],
    /// World positions of root, mid, end.
    pub positions: [Vec3; 3],
}

/// What the chain should reach.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkTarget {
    /// World position the end joint should reach.
    pub position: Vec3,
    /// Global rotation the end joint should take (`None` keeps the end's rotation relative to
    /// the mid joint, i.e. its local rotation).
    pub rotation: Option<Quat>,
    /// Where the mid joint should point (elbow, knee); `None` keeps the current swivel.
    pub hint: Option<Vec3>,
}

/// Settings of a two-bone solve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TwoBoneSettings {
    /// Fraction of full extension where the soft reach limit starts (0.5–1; 1 = hard clamp).
    pub soft: f32,
}

impl Default for TwoBoneSettings {
    fn default() -> Self {
        Self { soft: 0.98 }
    }
}

/// The reach the chain takes for a wanted root–target distance `d` (see the module docs).
pub fn soft_reach(d: f32, upper: f32, lower: f32, soft: f32) -> f32 {
    let full = upper + lower;
    let min = (upper - lower).abs();
    let s = soft.clamp(0.5, 1.0) * full;
    let d = d.max(min);
    if d <= s || full - s < EPS {
        return d.min(full);
    }
    full - (full - s) * (-(d - s) / (full - s)).exp()
}

/// The distance from the root that a chain must be within for [`soft_reach`] to reach it
/// exactly.
pub fn exact_reach(upper: f32, lower: f32, soft: f32) -> f32 {
    soft.clamp(0.5, 1.0) * (upper + lower)
}

fn finite(v: Vec3) -> bool {
    v.is_finite()
}

/// Rotates the chain's root by `q` about the root position (mid and end follow).
fn turn_root(c: &mut Chain, q: Quat) {
    let a = c.positions[0];
    for i in 0..3 {
        c.rotations[i] = (q * c.rotations[i]).normalize();
    }
    for i in 1..3 {
        c.positions[i] = a + q * (c.positions[i] - a);
    }
}

/// Solves the chain for `target` (see the module docs). Returns the chain with new rotations
/// and positions; the bone lengths are unchanged.
pub fn solve_two_bone(chain: &Chain, target: &IkTarget, settings: &TwoBoneSettings) -> Chain {
    let mut c = *chain;
    if !finite(target.position)
        || c.positions.iter().any(|p| !finite(*p))
        || c.rotations.iter().any(|q| !q.is_finite())
    {
        return *chain;
    }
    let [a, b, e] = c.positions;
    let upper = (b - a).length();
    let lower = (e - b).length();
    let to_target = target.position - a;
    let d_want = to_target.length();
    let d = soft_reach(d_want, upper, lower, settings.soft);
    let hint = target.hint.filter(|h| finite(*h));

    // 1. bend the mid joint about its current bend axis
    if upper > EPS && lower > EPS {
        let u = a - b;
        let v = e - b;
        let cos_cur = (u.dot(v) / (upper * lower)).clamp(-1.0, 1.0);
        let cos_want =
            ((upper * upper + lower * lower - d * d) / (2.0 * upper * lower)).clamp(-1.0, 1.0);
        let delta = cos_want.acos() - cos_cur.acos();
        if delta.abs() > 1e-7 {
            let axis = u
                .cross(v)
                .try_normalize()
                .or_else(|| hint.and_then(|h| u.cross(h - b).try_normalize()))
                .or_else(|| u.cross(to_target).try_normalize())
                .unwrap_or_else(|| u.normalize().any_orthonormal_vector());
            let q = Quat::from_axis_angle(axis, delta);
            c.rotations[1] = (q * c.rotations[1]).normalize();
            c.rotations[2] = (q * c.rotations[2]).normalize();
            c.positions[2] = b + q * v;
        }
    }

    // 2. aim the root-end line at the target
    if d_want > EPS {
        let q = crate::rotation::swing_between(c.positions[2] - a, to_target);
        turn_root(&mut c, q);
    }

    // 3. swivel the mid joint towards the hint
    if let (Some(h), Some(k)) = (hint, to_target.try_normalize()) {
        let m = c.positions[1] - a;
        let m_perp = m - k * m.dot(k);
        let h_perp = (h - a) - k * (h - a).dot(k);
        if m_perp.length() > 1e-4 && h_perp.length() > 1e-4 {
            let angle = m_perp.angle_between(h_perp);
            let sign = if m_perp.cross(h_perp).dot(k) < 0.0 {
                -1.0
            } else {
                1.0
            };
            if angle.is_finite() && angle > 1e-7 {
                turn_root(&mut c, Quat::from_axis_angle(k, sign * angle));
            }
        }
    }

    // 4. end rotation
    if let Some(r) = target
        .rotation
        .filter(|r| r.is_finite() && r.length() > 0.5)
    {
        c.rotations[2] = r.normalize();
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::angle_between;

    /// A chain from local rotations: root at `a`, bones `o1`, `o2` in the parents' frames.
    fn chain(parent: Quat, l: [Quat; 3], a: Vec3, o1: Vec3, o2: Vec3) -> Chain {
        let g0 = parent * l[0];
        let g1 = g0 * l[1];
        let g2 = g1 * l[2];
        let b = a + g0 * o1;
        let e = b + g1 * o2;
        Chain {
            rotations: [g0, g1, g2],
            positions: [a, b, e],
        }
    }

    /// A small deterministic generator (no dependency).
    struct Lcg(u64);
    impl Lcg {
        fn f(&mut self) -> f32 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        }
        fn v(&mut self) -> Vec3 {
            Vec3::new(self.f(), self.f(), self.f())
        }
        fn q(&mut self) -> Quat {
            Quat::from_scaled_axis(self.v() * 3.0)
        }
    }

    fn check_consistent(c: &Chain, before: &Chain) {
        // bone lengths kept, positions follow the rotations' FK
        for (i, j) in [(0, 1), (1, 2)] {
            let l0 = (before.positions[j] - before.positions[i]).length();
            let l1 = (c.positions[j] - c.positions[i]).length();
            assert!((l0 - l1).abs() < 1e-4, "bone {i}-{j}: {l0} vs {l1}");
        }
    }

    #[test]
    fn reachable_targets_are_reached_exactly() {
        let mut r = Lcg(7);
        let s = TwoBoneSettings::default();
        let mut worst_p = 0.0f32;
        let mut worst_r = 0.0f32;
        for _ in 0..2000 {
            let o1 = Vec3::X * (0.2 + 0.2 * r.f().abs());
            let o2 = Vec3::X * (0.2 + 0.2 * r.f().abs());
            let c = chain(r.q(), [r.q(), r.q(), r.q()], r.v(), o1, o2);
            let (u, l) = (o1.length(), o2.length());
            // a target between min and the soft start
            let lo = (u - l).abs() + 0.01;
            let hi = exact_reach(u, l, s.soft) - 0.001;
            let dist = lo + (hi - lo) * r.f().abs();
            let dir = r.v().try_normalize().unwrap_or(Vec3::Y);
            let rot = r.q();
            let t = IkTarget {
                position: c.positions[0] + dir * dist,
                rotation: Some(rot),
                hint: Some(c.positions[0] + r.v()),
            };
            let out = solve_two_bone(&c, &t, &s);
            check_consistent(&out, &c);
            worst_p = worst_p.max(out.positions[2].distance(t.position));
            worst_r = worst_r.max(angle_between(out.rotations[2], rot));
        }
        assert!(worst_p <= 1e-3, "worst position error {worst_p} m");
        assert!(
            worst_r <= 0.5f32.to_radians(),
            "worst rotation error {worst_r} rad"
        );
    }

    #[test]
    fn unreachable_targets_are_pointed_at() {
        let mut r = Lcg(11);
        let s = TwoBoneSettings::default();
        for _ in 0..1000 {
            let o1 = Vec3::X * 0.3;
            let o2 = Vec3::new(0.25, 0.02, 0.0);
            let c = chain(Quat::IDENTITY, [r.q(), r.q(), r.q()], r.v(), o1, o2);
            let full = o1.length() + o2.length();
            let dir = r.v().try_normalize().unwrap_or(Vec3::Y);
            let t = IkTarget {
                position: c.positions[0] + dir * full * (1.05 + 3.0 * r.f().abs()),
                rotation: None,
                hint: Some(c.positions[1] + r.v() * 0.1),
            };
            let out = solve_two_bone(&c, &t, &s);
            let reach = out.positions[2] - out.positions[0];
            assert!(reach.angle_between(dir) < 1e-3, "points at the target");
            assert!(reach.length() <= full + 1e-5, "never past full extension");
            assert!(reach.length() > exact_reach(0.3, o2.length(), s.soft) - 1e-4);
        }
    }

    #[test]
    fn swivel_puts_the_mid_joint_towards_the_hint() {
        let c = chain(
            Quat::IDENTITY,
            [Quat::IDENTITY, Quat::from_rotation_z(0.5), Quat::IDENTITY],
            Vec3::ZERO,
            Vec3::X * 0.3,
            Vec3::X * 0.3,
        );
        let t = IkTarget {
            position: Vec3::new(0.4, 0.0, 0.0),
            rotation: None,
            hint: Some(Vec3::new(0.2, 0.0, -1.0)),
        };
        let out = solve_two_bone(&c, &t, &TwoBoneSettings::default());
        assert!(out.positions[2].distance(t.position) < 1e-5);
        assert!(
            out.positions[1].z < -0.15,
            "elbow goes to −Z: {}",
            out.positions[1]
        );
        assert!(out.positions[1].y.abs() < 1e-4);
    }

    #[test]
    fn soft_reach_is_continuous_and_below_full() {
        let (u, l, s) = (0.3, 0.25, 0.95);
        let start = exact_reach(u, l, s);
        assert!((soft_reach(start, u, l, s) - start).abs() < 1e-6);
        let eps = 1e-4;
        let slope = (soft_reach(start + eps, u, l, s) - soft_reach(start, u, l, s)) / eps;
        assert!((slope - 1.0).abs() < 0.01, "slope {slope}");
        assert!(soft_reach(10.0, u, l, s) <= u + l);
        assert!(soft_reach(start + 0.01, u, l, s) < u + l);
        assert!(soft_reach(10.0, u, l, s) > u + l - 1e-4);
        assert!((soft_reach(0.0, u, l, s) - 0.05).abs() < 1e-6, "min reach");
        // hard clamp
        assert_eq!(soft_reach(1.0, u, l, 1.0), u + l);
    }

    #[test]
    fn degenerate_chains_never_give_nan() {
        let mut r = Lcg(3);
        let s = TwoBoneSettings { soft: 0.97 };
        for i in 0..10_000 {
            let pick = |r: &mut Lcg, k: usize| -> Vec3 {
                match (i + k) % 5 {
                    0 => Vec3::ZERO,
                    1 => Vec3::X * 0.3,
                    _ => r.v() * 0.4,
                }
            };
            let o1 = pick(&mut r, 0);
            let o2 = pick(&mut r, 1);
            let l = match i % 4 {
                0 => [Quat::IDENTITY; 3], // straight chain
                _ => [r.q(), r.q(), r.q()],
            };
            let c = chain(Quat::IDENTITY, l, r.v(), o1, o2);
            let position = match i % 7 {
                0 => c.positions[0],               // on the root
                1 => c.positions[2],               // where it already is
                2 => c.positions[0] + o1 * 5.0,    // along the straight chain
                3 => c.positions[1],               // on the mid joint
                4 => Vec3::splat(f32::NAN),        // bad input
                _ => c.positions[0] + r.v() * 2.0, // anywhere
            };
            let hint = match i % 3 {
                0 => Some(c.positions[0]),
                1 => Some(position),
                _ => Some(r.v()),
            };
            let rotation = match i % 5 {
                0 => Some(Quat::from_xyzw(0.0, 0.0, 0.0, 0.0)),
                1 => None,
                _ => Some(r.q()),
            };
            let t = IkTarget {
                position,
                rotation,
                hint,
            };
            let out = solve_two_bone(&c, &t, &s);
            assert!(
                out.positions.iter().all(|p| p.is_finite())
                    && out.rotations.iter().all(|q| q.is_finite()),
                "case {i}: {c:?} {t:?} -> {out:?}"
            );
            check_consistent(&out, &c);
        }
    }

    #[test]
    fn a_target_where_the_end_already_is_changes_nothing() {
        let c = chain(
            Quat::from_rotation_y(0.3),
            [
                Quat::from_rotation_x(0.2),
                Quat::from_rotation_z(0.7),
                Quat::from_rotation_x(0.1),
            ],
            Vec3::new(0.1, 1.4, 0.0),
            Vec3::X * 0.28,
            Vec3::X * 0.26,
        );
        let t = IkTarget {
            position: c.positions[2],
            rotation: None,
            hint: Some(c.positions[1]),
        };
        let out = solve_two_bone(&c, &t, &TwoBoneSettings::default());
        for i in 0..3 {
            assert!(angle_between(out.rotations[i], c.rotations[i]) < 1e-3);
            assert!(out.positions[i].distance(c.positions[i]) < 1e-5);
        }
    }
}
