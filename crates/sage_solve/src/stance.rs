//! Planted feet and procedural steps: what the feet do while the player stands.
//!
//! While the [`Locomotion`](crate::Locomotion) state is a planted one, each foot is either
//! **planted** (its toe joint and its orientation held where it was put down) or **stepping**
//! (a short arc from where it was to a landing point). A step is taken, one foot at a time, when
//! the head's ground projection leaves the feet's support polygon by
//! [`LocomotionSettings::support_margin`], when the body's yaw is
//! [`LocomotionSettings::turn_step`] away from the feet's, or when a foot is
//! [`LocomotionSettings::max_stance`] from where the body would put it (and, with
//! [`LocomotionSettings::far_model`], from where the model puts it). The foot that moves is
//! the one farther from its place; it lands where the model's foot is when that is plausible
//! (near the procedural placement under the body, facing the body's way), else at the
//! procedural placement: the rig's rest stance under the pelvis, turned to the body's yaw.
//!
//! Before it steps, a stance **leans** ([`LocomotionSettings::max_lean`], and farther and
//! faster while the head is still: [`LocomotionSettings::lean_limit`]): the model's pelvis,
//! placed under the tracked head, often drifts off the feet, and the whole body is turned about
//! the head (which stays on its tracker) by the smallest angle that brings the pelvis back over
//! the feet and the planted ankles into the legs' reach ([`lean_rotation`]). The step triggers
//! judge the leaned body, so a step comes only when the largest lean is not enough.

use crate::locomotion::{LocomotionSettings, wrap_angle, yaw_of};
use glam::{Quat, Vec2, Vec3};

/// Why a procedural step was taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum StepReason {
    /// A foot in the air when the stance began comes down where it is, straight (no arc: a
    /// foot that is already down is not lifted; one far from where the body would put it
    /// steps there instead, [`Self::Far`]).
    Down,
    /// The pelvis left the feet's support polygon.
    Support,
    /// The body turned away from the feet.
    Turn,
    /// A foot is too far from where the body would put it.
    Far,
    /// A leg cannot reach its planted foot.
    Reach,
    /// A walk's step, timed by the gait phase read from the head.
    Gait,
}

impl StepReason {
    /// A short lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Down => "down",
            Self::Support => "support",
            Self::Turn => "turn",
            Self::Far => "far",
            Self::Reach => "reach",
            Self::Gait => "gait",
        }
    }
}

/// What one foot does in a planted stance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FootPlan {
    /// Not in a planted stance: the foot follows the model's contacts.
    Free,
    /// Held: the toe joint's position and the foot's (ankle's) global rotation.
    Planted {
        /// Toe joint position.
        toe: Vec3,
        /// Ankle global rotation.
        rotation: Quat,
    },
    /// A procedural step in progress.
    Stepping {
        /// Where the toe started.
        from: Vec3,
        /// Where it lands.
        to: Vec3,
        /// The foot's rotation at lift-off.
        from_rotation: Quat,
        /// The foot's rotation at landing.
        to_rotation: Quat,
        /// Seconds into the step.
        t: f32,
        /// The step's duration.
        duration: f32,
        /// Why it was taken.
        reason: StepReason,
    },
}

impl FootPlan {
    /// The toe position and ankle rotation this plan puts the foot at (`None`: free), with the
    /// arc of a step `height` high.
    pub fn target(&self, height: f32) -> Option<(Vec3, Quat)> {
        match *self {
            Self::Free => None,
            Self::Planted { toe, rotation } => Some((toe, rotation)),
            Self::Stepping {
                from,
                to,
                from_rotation,
                to_rotation,
                t,
                duration,
                reason,
            } => {
                let u = (t / duration.max(1e-3)).clamp(0.0, 1.0);
                let e = u * u * (3.0 - 2.0 * u);
                let mut p = from.lerp(to, e);
                if reason != StepReason::Down {
                    p.y += height * (std::f32::consts::PI * u).sin();
                }
                Some((p, from_rotation.slerp(to_rotation, e).normalize()))
            }
        }
    }

    /// The world moved.
    pub fn move_origin(&mut self, r: Quat, tr: Vec3) {
        match self {
            Self::Free => {}
            Self::Planted { toe, rotation } => {
                *toe = r * *toe + tr;
                *rotation = (r * *rotation).normalize();
            }
            Self::Stepping {
                from,
                to,
                from_rotation,
                to_rotation,
                ..
            } => {
                *from = r * *from + tr;
                *to = r * *to + tr;
                *from_rotation = (r * *from_rotation).normalize();
                *to_rotation = (r * *to_rotation).normalize();
            }
        }
    }
}

/// The rotation about the tracked `head` that moves the `pelvis` by (about) the horizontal
/// `shift`: the whole body turned about the head, so the head stays on its tracker while the
/// pelvis moves over the feet (a lean).
pub fn lean_rotation(head: Vec3, pelvis: Vec3, shift: Vec3) -> Quat {
    let a = pelvis - head;
    let b = a + shift;
    if shift.length_squared() < 1e-12 || a.length_squared() < 1e-8 || b.length_squared() < 1e-8 {
        return Quat::IDENTITY;
    }
    Quat::from_rotation_arc(a.normalize(), b.normalize())
}

/// A planted foot's heel raised: the foot turned about its toe joint by the smallest angle (at
/// most `max` radians) that brings its `ankle` within `reach` of the `hip`, as a walk's
/// trailing foot rolls onto its toes. Returns the ankle and the foot's (ankle's) rotation.
pub fn heel_raise(
    hip: Vec3,
    ankle: Vec3,
    rotation: Quat,
    toe: Vec3,
    reach: f32,
    max: f32,
) -> (Vec3, Quat) {
    let a = heel_raise_angle(hip, ankle, toe, reach, max);
    turn_heel(hip, ankle, rotation, toe, a)
}

/// The angle [`heel_raise`] turns the foot by.
pub fn heel_raise_angle(hip: Vec3, ankle: Vec3, toe: Vec3, reach: f32, max: f32) -> f32 {
    if max <= 0.0 || hip.distance(ankle) <= reach {
        return 0.0;
    }
    let Some((axis, angle)) = heel_axis(hip, ankle, toe) else {
        return 0.0;
    };
    let arm = ankle - toe;
    let fits = |a: f32| (toe + Quat::from_axis_angle(axis, a) * arm).distance(hip) <= reach;
    smallest_fitting(angle.min(max), fits)
}

/// An ankle target out of a leg's reach from `hip`, moved horizontally towards the hip (at its
/// height) until the leg reaches it, or to straight below the hip if no horizontal move does:
/// a foot the leg cannot take to its place is dragged along the ground rather than left in the
/// air at the leg's full stretch towards it. A target in reach is returned as it is.
pub fn drag_into_reach(hip: Vec3, ankle: Vec3, reach: f32) -> Vec3 {
    let v = ankle - hip;
    if v.length() <= reach || !v.is_finite() {
        return ankle;
    }
    let flat = Vec3::new(v.x, 0.0, v.z);
    let room = reach * reach - v.y * v.y;
    let horiz = flat.length();
    if room <= 0.0 || horiz < 1e-6 {
        return Vec3::new(hip.x, ankle.y, hip.z);
    }
    hip + Vec3::Y * v.y + flat * (room.sqrt() / horiz)
}

/// The smallest `a` in `[0, top]` for which `fits(a)` holds (bisection to `top`/2¹⁶; `fits`
/// turns true once and stays true as `a` grows), or `top` if even it does not fit.
fn smallest_fitting(top: f32, fits: impl Fn(f32) -> bool) -> f32 {
    if fits(0.0) {
        return 0.0;
    }
    if !fits(top) {
        return top;
    }
    let (mut lo, mut hi) = (0.0f32, top);
    for _ in 0..16 {
        let mid = 0.5 * (lo + hi);
        if fits(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi
}

/// The foot turned about its toe joint by `angle` radians, its ankle towards the `hip`.
/// Returns the ankle and the foot's (ankle's) rotation.
pub fn turn_heel(hip: Vec3, ankle: Vec3, rotation: Quat, toe: Vec3, angle: f32) -> (Vec3, Quat) {
    match heel_axis(hip, ankle, toe) {
        Some((axis, _)) if angle > 0.0 => {
            let q = Quat::from_axis_angle(axis, angle);
            (toe + q * (ankle - toe), (q * rotation).normalize())
        }
        _ => (ankle, rotation),
    }
}

/// The axis a heel turns about (through the toe, taking the ankle towards the hip) and the
/// angle that points it at the hip.
fn heel_axis(hip: Vec3, ankle: Vec3, toe: Vec3) -> Option<(Vec3, f32)> {
    let arm = ankle - toe;
    let to_hip = hip - toe;
    if arm.length_squared() < 1e-10 || to_hip.length_squared() < 1e-10 {
        return None;
    }
    let (axis, angle) =
        Quat::from_rotation_arc(arm.normalize(), to_hip.normalize()).to_axis_angle();
    axis.is_finite().then_some((axis, angle))
}

/// Most points [`outside_distance`] looks at (the first finite ones; a stance has four).
pub const MAX_SUPPORT_POINTS: usize = 8;

/// The 2D convex hull (counter-clockwise) of at most [`MAX_SUPPORT_POINTS`] points (monotone
/// chain), on the stack: the solve calls it on every pose of a planted stance. Returns the
/// buffer and the hull's length.
fn hull(points: &[Vec2]) -> ([Vec2; 2 * MAX_SUPPORT_POINTS], usize) {
    let mut p = [Vec2::ZERO; MAX_SUPPORT_POINTS];
    let mut n = 0;
    for x in points
        .iter()
        .filter(|x| x.is_finite())
        .take(MAX_SUPPORT_POINTS)
    {
        p[n] = *x;
        n += 1;
    }
    let p = &mut p[..n];
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    // drop repeated points (sorted, so repeats are neighbours)
    let mut m = 0;
    for i in 0..p.len() {
        if m == 0 || p[i] != p[m - 1] {
            p[m] = p[i];
            m += 1;
        }
    }
    let p = &p[..m];
    let mut h = [Vec2::ZERO; 2 * MAX_SUPPORT_POINTS];
    if p.len() < 3 {
        h[..p.len()].copy_from_slice(p);
        return (h, p.len());
    }
    let cross = |o: Vec2, a: Vec2, b: Vec2| (a - o).perp_dot(b - o);
    let mut k = 0;
    // the lower hull left to right, then the upper one right to left
    for &x in p {
        while k >= 2 && cross(h[k - 2], h[k - 1], x) <= 0.0 {
            k -= 1;
        }
        h[k] = x;
        k += 1;
    }
    let lower = k + 1;
    for &x in p.iter().rev().skip(1) {
        while k >= lower && cross(h[k - 2], h[k - 1], x) <= 0.0 {
            k -= 1;
        }
        h[k] = x;
        k += 1;
    }
    (h, k - 1)
}

fn segment_distance(a: Vec2, b: Vec2, q: Vec2) -> f32 {
    let ab = b - a;
    let u = if ab.length_squared() > 1e-12 {
        ((q - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    q.distance(a + ab * u)
}

/// How far `q` is outside the convex hull of `points` (0 inside; horizontal metres; at most
/// [`MAX_SUPPORT_POINTS`] finite points are used). The support polygon of a stance is the hull
/// of both feet's toe and ankle joints' ground projections.
pub fn outside_distance(points: &[Vec2], q: Vec2) -> f32 {
    let (h, n) = hull(points);
    let h = &h[..n];
    match n {
        0 => f32::INFINITY,
        1 => q.distance(h[0]),
        2 => segment_distance(h[0], h[1], q),
        n => {
            let inside = (0..n).all(|i| (h[(i + 1) % n] - h[i]).perp_dot(q - h[i]) >= 0.0);
            if inside {
                0.0
            } else {
                (0..n)
                    .map(|i| segment_distance(h[i], h[(i + 1) % n], q))
                    .fold(f32::INFINITY, f32::min)
            }
        }
    }
}

/// Horizontal (XZ) part.
pub(crate) fn flat(v: Vec3) -> Vec2 {
    Vec2::new(v.x, v.z)
}

/// What the stance needs of the current pose to plan a step.
#[derive(Clone, Copy)]
pub(crate) struct StanceView {
    /// The pelvis's position (the model's, placed by the head tracker): the body's centre of
    /// support.
    pub pelvis: Vec3,
    /// The body's yaw (the pelvis's).
    pub body_yaw: f32,
    /// The model's toe joints (grounded) and their ankle rotations.
    pub model_toes: [(Vec3, Quat); 2],
    /// The rig's rest toe joints relative to its pelvis, horizontal, in the body's frame.
    pub rest_toes: [Vec3; 2],
    /// The toe joints' offsets from their ankles (rig).
    pub toe_offsets: [Vec3; 2],
    /// The hip joints (the model's, placed) and how far each leg reaches from them (its exact
    /// reach plus the pelvis drop allowed).
    pub hips: [(Vec3, f32); 2],
    /// The avatar's scale (thresholds are at the model's size).
    pub avatar_scale: f32,
    /// Where the body will be by the time a step lands, relative to now (horizontal; zero
    /// while standing, the body's velocity × the step time while walking on procedural steps).
    pub lead: Vec3,
    /// Walking on the gait phase: the steps are timed by the head's footfalls
    /// ([`Stance::step_to`]); only a foot too far or out of reach steps on its own.
    pub gait: bool,
}

/// The planted stance of both feet.
#[derive(Clone, Copy, Debug)]
pub struct Stance {
    /// Each foot's plan.
    pub feet: [FootPlan; 2],
    /// Seconds since the last step landed.
    pub since_step: f32,
    /// Procedural steps taken (landed) in this stream.
    pub steps: u64,
    /// After a stance ends: each foot's last planted target, and how far (0–1) it has eased
    /// into the model's.
    pub release: [Option<(Vec3, Quat, f32)>; 2],
}

impl Default for Stance {
    fn default() -> Self {
        Self {
            feet: [FootPlan::Free; 2],
            since_step: 1.0,
            steps: 0,
            release: [None; 2],
        }
    }
}

impl Stance {
    /// Whether a stance is active.
    pub fn active(&self) -> bool {
        self.feet.iter().any(|f| *f != FootPlan::Free)
    }

    /// Where the body would put foot `side`: the rig's rest stance under the pelvis, turned
    /// to the body's yaw (toe position; height 0).
    fn home(v: &StanceView, side: usize) -> Vec3 {
        let r = Quat::from_rotation_y(v.body_yaw);
        let o = r * v.rest_toes[side];
        Vec3::new(
            v.pelvis.x + o.x + v.lead.x,
            0.0,
            v.pelvis.z + o.z + v.lead.z,
        )
    }

    /// The landing point and rotation of foot `side` (toe y from `ground`).
    fn landing(
        v: &StanceView,
        side: usize,
        s: &LocomotionSettings,
        ground: &dyn Fn(Vec3) -> f32,
    ) -> (Vec3, Quat) {
        let home = Self::home(v, side);
        let (model, model_rot) = v.model_toes[side];
        let model_yaw = yaw_of(model_rot);
        let scale = v.avatar_scale;
        // the model's foot, if it is near the body's place for it and faces the body's way
        let plausible = flat(model).distance(flat(home)) < 0.5 * s.max_stance * scale
            && wrap_angle(model_yaw - v.body_yaw).abs() < 0.5;
        let (mut p, yaw) = if plausible {
            (model, model_yaw)
        } else {
            (home, v.body_yaw)
        };
        p.y = ground(p);
        (p, Quat::from_rotation_y(yaw))
    }

    /// Starts a planted stance from the feet's last solved toes and rotations (`None` on a
    /// stream's first pose: the rig's rest stance under the body); `planted` says which feet
    /// were in contact (planted at once, as is a foot whose toe is within `on_height` of the
    /// ground; the others step down).
    pub(crate) fn begin(
        &mut self,
        last: [Option<(Vec3, Quat)>; 2],
        planted: [bool; 2],
        on_height: f32,
        v: &StanceView,
        s: &LocomotionSettings,
        ground: &dyn Fn(Vec3) -> f32,
    ) {
        for side in 0..2 {
            self.release[side] = None;
            let level = |q: Quat| Quat::from_rotation_y(yaw_of(q));
            // a foot reported planted, or one whose toe is on the ground (a walking foot the
            // lock did not hold is reported not planted), is planted where it is
            let down = |toe: Vec3| planted[side] || toe.y - ground(toe) < on_height;
            self.feet[side] = match last[side] {
                Some((toe, rot)) if down(toe) => FootPlan::Planted {
                    toe: Vec3::new(toe.x, ground(toe), toe.z),
                    rotation: level(rot),
                },
                Some((toe, rot)) => {
                    // a foot in the air comes down where it is (a short step), unless that is
                    // far from where the body would put it
                    let down = Vec3::new(toe.x, ground(toe), toe.z);
                    let near = flat(toe).distance(flat(Self::home(v, side)))
                        < 0.5 * s.max_stance * v.avatar_scale;
                    let (to, to_rotation, duration, reason) = if near {
                        (down, level(rot), 0.5 * s.step_time, StepReason::Down)
                    } else {
                        let (to, q) = Self::landing(v, side, s, ground);
                        (to, q, s.step_time, StepReason::Far)
                    };
                    FootPlan::Stepping {
                        from: toe,
                        to,
                        from_rotation: rot,
                        to_rotation,
                        t: 0.0,
                        duration,
                        reason,
                    }
                }
                None => {
                    // a stream's first pose (the model has no history yet): the rest stance
                    // under the body
                    let home = Self::home(v, side);
                    FootPlan::Planted {
                        toe: Vec3::new(home.x, ground(home), home.z),
                        rotation: Quat::from_rotation_y(v.body_yaw),
                    }
                }
            };
        }
    }

    /// Ends the stance: each foot eases from its planted target into the model's.
    pub(crate) fn end(&mut self, height: f32) {
        for side in 0..2 {
            self.release[side] = self.feet[side].target(height).map(|(p, q)| (p, q, 0.0));
            self.feet[side] = FootPlan::Free;
        }
    }

    /// Advances steps by `dt`, lands them, and starts a new one if the body has left its
    /// support. Returns each foot's target (toe, ankle rotation).
    pub(crate) fn update(
        &mut self,
        dt: f32,
        v: &StanceView,
        s: &LocomotionSettings,
        ground: &dyn Fn(Vec3) -> f32,
    ) -> [(Vec3, Quat); 2] {
        let scale = v.avatar_scale;
        let mut stepping = false;
        for f in self.feet.iter_mut() {
            if let FootPlan::Stepping {
                to,
                to_rotation,
                t,
                duration,
                ..
            } = f
            {
                *t += dt;
                if *t >= *duration {
                    *f = FootPlan::Planted {
                        toe: *to,
                        rotation: *to_rotation,
                    };
                    self.steps += 1;
                    self.since_step = 0.0;
                } else {
                    stepping = true;
                }
            }
        }
        if !stepping {
            self.since_step += dt;
        }
        if !stepping && self.since_step > 0.05 {
            // the support polygon: both feet's toe and ankle ground projections
            let mut pts = [Vec2::NAN; 4];
            let mut yaws = Vec2::ZERO;
            let mut err = [0.0f32; 2];
            let mut far_err = [0.0f32; 2];
            for side in 0..2 {
                if let Some((toe, rot)) = self.feet[side].target(0.0) {
                    let ankle = toe - rot * v.toe_offsets[side];
                    pts[2 * side] = flat(toe);
                    pts[2 * side + 1] = flat(ankle);
                    let y = yaw_of(rot);
                    yaws += Vec2::new(y.sin(), y.cos());
                    let home = Self::home(v, side);
                    err[side] = flat(toe).distance(flat(home))
                        + 0.15 * scale * wrap_angle(y - v.body_yaw).abs();
                    far_err[side] = err[side];
                    if s.far_model {
                        // where the model puts the foot counts as a place for it too
                        let (model, model_rot) = v.model_toes[side];
                        let to_model = flat(toe).distance(flat(model))
                            + 0.15 * scale * wrap_angle(y - yaw_of(model_rot)).abs();
                        far_err[side] = far_err[side].min(to_model);
                    }
                }
            }
            let feet_yaw = yaws.x.atan2(yaws.y);
            let out = outside_distance(&pts, flat(v.pelvis));
            let turn = wrap_angle(v.body_yaw - feet_yaw).abs();
            let far = far_err[0].max(far_err[1]);
            // a planted foot the leg cannot reach from the model's hip, even with the pelvis
            // lowered (by more than 2 cm)
            let mut short = [false; 2];
            for side in 0..2 {
                if let Some((toe, rot)) = self.feet[side].target(0.0) {
                    let (hip, reach) = v.hips[side];
                    let mut ankle = toe - rot * v.toe_offsets[side];
                    // a planted foot may roll onto its toes
                    let most = if v.gait {
                        s.gait_heel_raise
                    } else {
                        s.heel_raise
                    };
                    ankle = heel_raise(hip, ankle, rot, toe, reach, most).0;
                    // (and only when a step would help: a foot under the body that the leg
                    // cannot reach either, because the model's pelvis is too high, stays)
                    let mut home = Self::home(v, side);
                    home.y = toe.y;
                    let at_home = home - Quat::from_rotation_y(v.body_yaw) * v.toe_offsets[side];
                    short[side] = hip.distance(ankle) > reach + 0.02 * scale
                        && hip.distance(at_home) <= reach + 0.02 * scale;
                }
            }
            // walking on the gait phase, the body leaves the support, turns and moves away from
            // the feet all the time: only a foot out of reach steps on its own
            let support = !v.gait && out > s.support_margin * scale;
            let turned = !v.gait && turn > s.turn_step;
            let far = !v.gait && far > s.max_stance * scale;
            if support || turned || far || short[0] || short[1] {
                let side = if short[0] != short[1] {
                    if short[0] { 0 } else { 1 }
                } else if err[0] >= err[1] {
                    0
                } else {
                    1
                };
                if let Some((from, from_rotation)) = self.feet[side].target(0.0) {
                    let (to, to_rotation) = Self::landing(v, side, s, ground);
                    let reason = if short[0] || short[1] {
                        StepReason::Reach
                    } else if support {
                        StepReason::Support
                    } else if turned {
                        StepReason::Turn
                    } else {
                        StepReason::Far
                    };
                    self.feet[side] = FootPlan::Stepping {
                        from,
                        to,
                        from_rotation,
                        to_rotation,
                        t: 0.0,
                        duration: s.step_time,
                        reason,
                    };
                }
            }
        }
        let h = s.step_height * scale;
        [0, 1].map(|side| self.feet[side].target(h).unwrap_or(v.model_toes[side]))
    }

    /// Gait: foot `side` has landed (a footfall read from the head). A step still in the air
    /// is put down where it is.
    pub(crate) fn land(&mut self, side: usize, ground: &dyn Fn(Vec3) -> f32) {
        if let FootPlan::Stepping { .. } = self.feet[side]
            && let Some((mut toe, rotation)) = self.feet[side].target(0.0)
        {
            toe.y = ground(toe);
            self.feet[side] = FootPlan::Planted { toe, rotation };
            self.steps += 1;
            self.since_step = 0.0;
        }
    }

    /// Gait: foot `side` lifts off now and lands in `duration` seconds under where the body
    /// will then be plus `lead` (the rig's rest stance turned to the body's yaw). A foot already
    /// in the air, or not in a stance, is left alone.
    pub(crate) fn step_to(
        &mut self,
        side: usize,
        v: &StanceView,
        lead: Vec3,
        duration: f32,
        ground: &dyn Fn(Vec3) -> f32,
    ) {
        let FootPlan::Planted { toe, rotation } = self.feet[side] else {
            return;
        };
        let mut view = *v;
        view.lead = Vec3::new(lead.x, 0.0, lead.z);
        let mut to = Self::home(&view, side);
        to.y = ground(to);
        self.feet[side] = FootPlan::Stepping {
            from: toe,
            to,
            from_rotation: rotation,
            to_rotation: Quat::from_rotation_y(v.body_yaw),
            t: 0.0,
            duration: duration.max(0.05),
            reason: StepReason::Gait,
        };
    }

    /// The lean that keeps the body over its planted feet: the smallest horizontal shift of
    /// the pelvis (towards the middle of the feet's support polygon, at most `most`, metres at
    /// the model's size: [`LocomotionSettings::lean_limit`]) that puts it within [`LocomotionSettings::lean_margin`]
    /// of the polygon and each planted ankle within its leg's reach, the body turned about the
    /// tracked `head` so the head stays on its tracker ([`lean_rotation`]). Zero when no shift
    /// is needed; the largest one when no shift is enough (a step follows).
    pub(crate) fn lean(
        &self,
        v: &StanceView,
        head: Vec3,
        most: f32,
        s: &LocomotionSettings,
    ) -> Vec3 {
        if most <= 0.0 {
            return Vec3::ZERO;
        }
        let scale = v.avatar_scale;
        let mut pts = [Vec2::NAN; 4];
        let mut ankles = [None; 2];
        for side in 0..2 {
            if let Some((toe, rot)) = self.feet[side].target(0.0) {
                let ankle = toe - rot * v.toe_offsets[side];
                pts[2 * side] = flat(toe);
                pts[2 * side + 1] = flat(ankle);
                ankles[side] = Some(ankle);
            }
        }
        let (mut c, mut n) = (Vec2::ZERO, 0.0);
        for x in pts.iter().filter(|x| x.is_finite()) {
            c += *x;
            n += 1.0;
        }
        if n == 0.0 {
            return Vec3::ZERO;
        }
        let to = c / n - flat(v.pelvis);
        let room = to.length().min(most * scale);
        if room < 1e-4 {
            return Vec3::ZERO;
        }
        let dir = to.normalize();
        let ok = |a: f32| {
            let shift = Vec3::new(dir.x * a, 0.0, dir.y * a);
            let r = lean_rotation(head, v.pelvis, shift);
            let pelvis = head + r * (v.pelvis - head);
            if outside_distance(&pts, flat(pelvis)) > s.lean_margin * scale {
                return false;
            }
            (0..2).all(|side| {
                let (hip, reach) = v.hips[side];
                ankles[side]
                    .is_none_or(|a| (head + r * (hip - head)).distance(a) <= reach + 0.01 * scale)
            })
        };
        let a = smallest_fitting(room, ok);
        Vec3::new(dir.x * a, 0.0, dir.y * a)
    }

    /// The world moved.
    pub fn move_origin(&mut self, r: Quat, tr: Vec3) {
        for f in self.feet.iter_mut() {
            f.move_origin(r, tr);
        }
        for x in self.release.iter_mut().flatten() {
            x.0 = r * x.0 + tr;
            x.1 = (r * x.1).normalize();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A body facing +Z with its pelvis at `pelvis`, hips 0.1 m to either side reaching 2 m,
    /// the model's toes at `model_toes` (unturned) and the rig's rest toes at `rest_toes`.
    fn test_view(pelvis: Vec3, model_toes: [Vec3; 2], rest_toes: [Vec3; 2]) -> StanceView {
        StanceView {
            pelvis,
            body_yaw: 0.0,
            model_toes: model_toes.map(|t| (t, Quat::IDENTITY)),
            rest_toes,
            toe_offsets: [Vec3::new(0.0, -0.06, 0.13); 2],
            hips: [-1.0f32, 1.0].map(|x| (pelvis + Vec3::new(-0.1 * x, 0.0, 0.0), 2.0)),
            avatar_scale: 1.0,
            lead: Vec3::ZERO,
            gait: false,
        }
    }

    #[test]
    fn a_foot_out_of_reach_is_dragged_along_the_ground() {
        let hip = Vec3::new(0.0, 0.9, 0.0);
        // 0.8 below and 0.6 behind the hip: 1.0 away, the leg reaches 0.85
        let ankle = Vec3::new(0.0, 0.1, -0.6);
        let d = drag_into_reach(hip, ankle, 0.85);
        // on the ground still, moved straight towards the hip, and just in reach
        assert!((d.y - ankle.y).abs() < 1e-6 && d.x.abs() < 1e-6, "{d}");
        assert!(d.z < 0.0 && d.z > ankle.z, "{d}");
        assert!((d.distance(hip) - 0.85).abs() < 1e-5, "{}", d.distance(hip));
        // in reach: unchanged
        assert_eq!(
            drag_into_reach(hip, Vec3::new(0.0, 0.1, -0.2), 0.85),
            Vec3::new(0.0, 0.1, -0.2)
        );
        // the ground farther below than the leg: straight below the hip, at the ground
        let d = drag_into_reach(hip, Vec3::new(0.3, -0.1, 0.0), 0.85);
        assert_eq!(d, Vec3::new(0.0, -0.1, 0.0));
    }

    #[test]
    fn support_polygon_distance() {
        let pts = [
            Vec2::new(-0.1, 0.1),
            Vec2::new(-0.1, -0.05),
            Vec2::new(0.1, 0.1),
            Vec2::new(0.1, -0.05),
        ];
        assert_eq!(outside_distance(&pts, Vec2::ZERO), 0.0);
        assert!((outside_distance(&pts, Vec2::new(0.0, 0.3)) - 0.2).abs() < 1e-6);
        assert!((outside_distance(&pts, Vec2::new(0.3, 0.0)) - 0.2).abs() < 1e-6);
        // degenerate: a segment, a point, nothing
        assert!((outside_distance(&pts[..2], Vec2::new(0.1, 0.0)) - 0.2).abs() < 1e-6);
        assert!((outside_distance(&pts[..1], Vec2::new(-0.1, 0.2)) - 0.1).abs() < 1e-6);
        assert!(outside_distance(&[], Vec2::ZERO).is_infinite());
        assert!(outside_distance(&[Vec2::NAN, pts[0], pts[3]], Vec2::ZERO).is_finite());
    }

    #[test]
    fn a_raised_heel_turns_the_foot_about_its_toe_into_reach() {
        // a foot 0.6 m behind a hip 0.85 m up: the flat foot's ankle is out of a 0.95 m reach
        let hip = Vec3::new(0.0, 0.85, 0.0);
        let toe = Vec3::new(0.0, 0.0, -0.6);
        let ankle = toe + Vec3::new(0.0, 0.06, -0.13);
        let rot = Quat::IDENTITY;
        assert!(hip.distance(ankle) > 0.95);
        let (a, q) = heel_raise(hip, ankle, rot, toe, 0.95, 1.3);
        assert!(
            (a.distance(toe) - ankle.distance(toe)).abs() < 1e-5,
            "turned about the toe"
        );
        assert!(hip.distance(a) <= 0.95 + 1e-4, "{}", hip.distance(a));
        assert!(hip.distance(a) > 0.95 - 1e-3, "the smallest turn");
        assert!(a.y > ankle.y, "the heel goes up");
        // the rotation turns the toe offset the same way
        assert!((toe + q * (ankle - toe) - a).length() < 1e-5);
        // within reach, or no raise allowed: unchanged
        assert_eq!(heel_raise(hip, ankle, rot, toe, 1.2, 1.3), (ankle, rot));
        assert_eq!(heel_raise(hip, ankle, rot, toe, 0.95, 0.0), (ankle, rot));
        // a raise too small to reach: the largest one
        let (b, _) = heel_raise(hip, ankle, rot, toe, 0.5, 0.2);
        let turned = (ankle - toe).angle_between(b - toe);
        assert!((turned - 0.2).abs() < 1e-4, "{turned}");
    }

    #[test]
    fn a_step_arcs_and_lands() {
        let f = FootPlan::Stepping {
            from: Vec3::ZERO,
            to: Vec3::new(0.3, 0.0, 0.0),
            from_rotation: Quat::IDENTITY,
            to_rotation: Quat::from_rotation_y(1.0),
            t: 0.175,
            duration: 0.35,
            reason: StepReason::Support,
        };
        let (p, _) = f.target(0.06).unwrap();
        assert!(
            (p.y - 0.06).abs() < 1e-5 && (p.x - 0.15).abs() < 1e-5,
            "{p}"
        );
        let end = FootPlan::Stepping {
            from: Vec3::ZERO,
            to: Vec3::new(0.3, 0.0, 0.0),
            from_rotation: Quat::IDENTITY,
            to_rotation: Quat::from_rotation_y(1.0),
            t: 0.35,
            duration: 0.35,
            reason: StepReason::Support,
        };
        let (p, q) = end.target(0.06).unwrap();
        assert!(p.distance(Vec3::new(0.3, 0.0, 0.0)) < 1e-5);
        assert!(q.angle_between(Quat::from_rotation_y(1.0)) < 1e-4);
    }

    #[test]
    fn a_foot_coming_down_where_it_is_is_not_lifted() {
        // a stance begins with the left foot 2 cm up and not planted, near its rest place: it
        // comes down where it is, never higher than it started (an arc would lift a foot that
        // is as good as down: a phantom step); the right foot, 5 cm up and 0.6 m away, steps
        // there
        let view = test_view(
            Vec3::new(0.0, 0.9, 0.0),
            [Vec3::new(0.1, 0.0, 0.1); 2],
            [Vec3::new(0.1, 0.0, 0.1), Vec3::new(-0.1, 0.0, 0.1)],
        );
        let s = LocomotionSettings::CMU;
        let start = Vec3::new(0.12, 0.02, 0.12);
        let far = Vec3::new(-0.1, 0.05, -0.5);
        let last = [Some((start, Quat::IDENTITY)), Some((far, Quat::IDENTITY))];
        // within `on_height` of the ground (3 cm): planted where it is, no step at all
        let mut st = Stance::default();
        st.begin(last, [false, false], 0.03, &view, &s, &|_| 0.0);
        let FootPlan::Planted { toe, .. } = st.feet[0] else {
            panic!("{:?}", st.feet[0]);
        };
        assert!(flat(toe) == flat(start) && toe.y == 0.0, "{toe}");
        // above it (1 cm): a step down
        let mut st = Stance::default();
        st.begin(last, [false, false], 0.01, &view, &s, &|_| 0.0);
        assert!(matches!(
            st.feet[0],
            FootPlan::Stepping {
                reason: StepReason::Down,
                ..
            }
        ));
        assert!(matches!(
            st.feet[1],
            FootPlan::Stepping {
                reason: StepReason::Far,
                ..
            }
        ));
        let mut highest = [0.0f32; 2];
        for _ in 0..60 {
            let t = st.update(1.0 / 60.0, &view, &s, &|_| 0.0);
            for k in 0..2 {
                highest[k] = highest[k].max(t[k].0.y);
            }
        }
        assert!(highest[0] <= start.y + 1e-6, "{highest:?}");
        assert!(
            highest[1] > 0.5 * s.step_height,
            "a real step arcs: {highest:?}"
        );
        let FootPlan::Planted { toe, .. } = st.feet[0] else {
            panic!("{:?}", st.feet[0]);
        };
        assert!(
            toe.y.abs() < 1e-6 && flat(toe).distance(flat(start)) < 1e-6,
            "{toe}"
        );
    }

    #[test]
    fn a_larger_lean_brings_a_bent_body_back_over_its_feet() {
        // both feet planted under the head; the model's pelvis 0.35 m in front of their
        // support polygon (an arched back under raised hands)
        let view = test_view(
            Vec3::new(0.0, 0.9, 0.45),
            [Vec3::new(0.1, 0.0, 0.1), Vec3::new(-0.1, 0.0, 0.1)],
            [Vec3::new(0.1, 0.0, 0.1), Vec3::new(-0.1, 0.0, 0.1)],
        );
        let s = LocomotionSettings::CMU;
        let planted = |x: f32| FootPlan::Planted {
            toe: Vec3::new(x, 0.0, 0.1),
            rotation: Quat::IDENTITY,
        };
        let st = Stance {
            feet: [planted(0.1), planted(-0.1)],
            ..Default::default()
        };
        let head = Vec3::new(0.0, 1.6, 0.05);
        let off = |shift: Vec3| {
            let r = lean_rotation(head, view.pelvis, shift);
            let pts = [0.1f32, -0.1].map(|x| Vec2::new(x, 0.1));
            outside_distance(&pts, flat(head + r * (view.pelvis - head)))
        };
        // the moving lean (0.2 m) is not enough: the pelvis stays outside the margin
        let small = st.lean(&view, head, s.max_lean, &s);
        assert!(small.length() <= s.max_lean + 1e-4, "{small}");
        assert!(off(small) > s.lean_margin, "{}", off(small));
        // the still lean (0.4 m) is: the pelvis comes within the margin, by the smallest shift
        let large = st.lean(&view, head, s.still_lean, &s);
        assert!(off(large) <= s.lean_margin + 1e-3, "{}", off(large));
        assert!(large.length() < s.still_lean && large.z < 0.0, "{large}");
        // no lean allowed: none
        assert_eq!(st.lean(&view, head, 0.0, &s), Vec3::ZERO);
    }

    #[test]
    fn a_wide_stance_the_model_agrees_with_does_not_step() {
        // a lunge: the left foot planted 0.45 m ahead of where the rest stance under the
        // pelvis puts it (beyond max_stance, 0.4 m), the pelvis over the middle of the feet
        let left = Vec3::new(0.1, 0.0, 0.6);
        let right = Vec3::new(-0.1, 0.0, -0.1);
        let view = |model_left: Vec3| {
            test_view(
                Vec3::new(0.0, 0.9, 0.15),
                [model_left, right],
                [Vec3::new(0.1, 0.0, 0.0), Vec3::new(-0.1, 0.0, -0.1)],
            )
        };
        let planted = |toe: Vec3| FootPlan::Planted {
            toe,
            rotation: Quat::IDENTITY,
        };
        let stepped = |model_left: Vec3, far_model: bool| {
            let s = LocomotionSettings {
                far_model,
                ..LocomotionSettings::CMU
            };
            let mut st = Stance {
                feet: [planted(left), planted(right)],
                ..Default::default()
            };
            st.update(1.0 / 60.0, &view(model_left), &s, &|_| 0.0);
            st.feet
                .iter()
                .any(|f| matches!(f, FootPlan::Stepping { .. }))
        };
        // the model's foot is where the planted one is: a step only without far_model
        assert!(stepped(left, false));
        assert!(!stepped(left, true));
        // the model's foot is under the body: the planted one is far from both, it steps
        assert!(stepped(Vec3::new(0.1, 0.0, 0.15), true));
    }
}
