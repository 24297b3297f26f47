//! # sage_solve
//!
//! The solve stage between the model and the skeleton. **The trackers are the truth for what
//! they track; the model is the best source for what they don't.** Given a model pose (local
//! rotations and a pelvis position on the rig that is shown) and the tracker targets, a
//! [`Solver`] puts
//!
//! * each **wrist** on its tracker-derived wrist pose (position and rotation) with
//!   shoulder–elbow–wrist IK, the model's own elbow as the pole hint, and an optional collar
//!   (clavicle) assist for reaches beyond the arm;
//! * the **head** at the head tracker's rotation;
//! * each **foot** on the ground: contact is detected on the model's toe joint (height above the
//!   [`Ground`] and horizontal speed, with hysteresis), a foot in contact is locked where it was
//!   planted (eased in and out), and hip–knee–ankle IK takes the ankle there with the model's
//!   knee as the pole and the model's foot orientation; the pelvis is lowered (at most
//!   [`SolveSettings::max_pelvis_drop`]) when a locked foot is out of the leg's reach; a foot is
//!   never below the ground.
//!
//! Every part can be switched off and weighted; an optional One-Euro filter smooths the output.
//! The solve works in a Y-up world frame (the Bevy frame) on local rotations whose joint 0 is
//! the pelvis's global rotation in that frame, as `sage_body::forward_kinematics` takes them.
//! The Bevy plugin runs it on every model step of every avatar (`SageSystems::Solve`), and
//! `sage eval --solve` runs the same code on the evaluation clips.
//!
//! ```
//! use glam::{Quat, Vec3};
//! use sage_body::{Joint, NUM_JOINTS, Skeleton, forward_kinematics, ground::FlatGround};
//! use sage_solve::{FootClearance, JointTarget, SolveInput, SolveSettings, Solver};
//! // a model pose: the SMPL mean skeleton in its rest T-pose, its pelvis placed 0.8 m up, which
//! // puts the feet through the floor; the left controller 15 cm nearer the body than its wrist,
//! // and 10 cm lower and in front
//! let rig = Skeleton::smpl_mean();
//! let (local, pelvis) = ([Quat::IDENTITY; NUM_JOINTS], Vec3::new(0.0, 0.8, 0.0));
//! let model = forward_kinematics(&rig, &local, pelvis);
//! let wrist = Joint::LeftWrist.index();
//! let target = model.positions[wrist] + Vec3::new(-0.15, -0.1, 0.1);
//! let input = SolveInput {
//!     skeleton: &rig,
//!     scale: 1.0,
//!     local,
//!     pelvis,
//!     head: None,
//!     wrists: [
//!         Some(JointTarget { position: target, rotation: Quat::IDENTITY, weight: 1.0 }),
//!         None,
//!     ],
//!     feet: FootClearance { toe: 0.03, ankle: 0.07 },
//!     dt: 1.0 / 60.0,
//! };
//! let solved = Solver::new().solve(&input, &FlatGround::default(), &SolveSettings::default());
//! // the tracked hand is on its controller; the untracked one keeps the model's pose
//! let miss = solved.positions[wrist].distance(target);
//! assert!(miss < 1e-3, "{miss} m");
//! let right = Joint::RightWrist.index();
//! assert!(solved.positions[right].distance(model.positions[right]) < 1e-4);
//! // and no foot joint is below its clearance above the floor
//! for (j, clearance) in [(Joint::LeftAnkle, 0.07), (Joint::RightAnkle, 0.07),
//!                        (Joint::LeftFoot, 0.03), (Joint::RightFoot, 0.03)] {
//!     assert!(model.positions[j.index()].y < clearance, "the model's {j:?} is through the floor");
//!     assert!(solved.positions[j.index()].y >= clearance - 1e-4, "{j:?}");
//! }
//! ```

#![warn(missing_docs)]
#![allow(clippy::needless_range_loop)]

mod feet;
pub mod locomotion;
pub mod stance;
pub mod warp;

use feet::FeetPose;

pub use locomotion::{Footfall, Locomotion, LocomotionDetector, LocomotionSettings};
use stance::{Stance, StanceView};

use glam::{Quat, Vec3};
use sage_body::contact::{ContactDetector, ContactThresholds, FootLock, LockParams};
use sage_body::filter::{OneEuroParams, OneEuroQuat, OneEuroVec3};
use sage_body::ground::Ground;
use sage_body::ik::{Chain, IkTarget, TwoBoneSettings, exact_reach, solve_two_bone};
use sage_body::skeleton::PARENTS;
use sage_body::{Joint, NUM_JOINTS, Skeleton, forward_kinematics, global_to_local};
use serde::{Deserialize, Serialize};

/// Joints of one arm: collar, shoulder, elbow, wrist.
pub const ARMS: [[Joint; 4]; 2] = [
    [
        Joint::LeftCollar,
        Joint::LeftShoulder,
        Joint::LeftElbow,
        Joint::LeftWrist,
    ],
    [
        Joint::RightCollar,
        Joint::RightShoulder,
        Joint::RightElbow,
        Joint::RightWrist,
    ],
];

/// Joints of one leg: hip, knee, ankle, toe (SMPL "foot").
pub const LEGS: [[Joint; 4]; 2] = [
    [
        Joint::LeftHip,
        Joint::LeftKnee,
        Joint::LeftAnkle,
        Joint::LeftFoot,
    ],
    [
        Joint::RightHip,
        Joint::RightKnee,
        Joint::RightAnkle,
        Joint::RightFoot,
    ],
];

/// What the solve does. Defaults: hands on, head rotation on, feet on, filter off.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SolveSettings {
    /// Arm IK to the wrist trackers.
    pub hands: bool,
    /// Weight of the arm IK, 0–1 (multiplied by each hand's own tracking weight).
    pub hand_weight: f32,
    /// The wrist takes the tracker's rotation (else only its position).
    pub hand_rotation: bool,
    /// Rotate the collar towards a target beyond the arm's reach.
    pub collar_assist: bool,
    /// Largest collar turn of the assist, radians.
    pub max_collar_angle: f32,
    /// The head joint takes the head tracker's rotation.
    pub head_rotation: bool,
    /// Foot contact, locking and leg IK.
    pub feet: bool,
    /// Weight of the leg IK, 0–1.
    pub foot_weight: f32,
    /// Largest pelvis drop (metres at the model's size) to keep locked feet in reach.
    pub max_pelvis_drop: f32,
    /// Bring floating feet down: when the lower foot is above the ground by less than
    /// [`SolveSettings::max_float`], both feet are lowered by that much (the legs reach down, the
    /// pelvis drops if they cannot), so the avatar stands on the ground instead of hovering.
    /// Off in [`SolveSettings::default`] (the evaluation protocol: on the CMU test split it
    /// costs MPJPE +0.5 cm and Jitter +2.3, `docs/solve.md`), on in [`SolveSettings::game`], the
    /// plugin's default: without it the avatar hovers when the model's pose is shorter than the
    /// user (6–12 cm on a walk).
    pub ground_feet: bool,
    /// Up to this height (metres at the model's size) a floating lower foot is brought down
    /// all the way; above it the lowering fades out (smoothly, reaching none at 1.5 times this), so
    /// a foot in the air (a jump) is left there and one rising through the threshold does not
    /// snap.
    pub max_float: f32,
    /// Reach limit of the arms.
    pub arm_ik: TwoBoneSettings,
    /// Reach limit of the legs.
    pub leg_ik: TwoBoneSettings,
    /// Foot contact thresholds.
    pub contact: ContactThresholds,
    /// Foot locking.
    pub lock: LockParams,
    /// One-Euro output smoothing of the pelvis and every local rotation (`None`: off).
    pub filter: Option<OneEuroParams>,
    /// The locomotion state from the head tracker and what the feet do in it: planted while the
    /// player stands, procedural steps when the body leaves its support ([`locomotion`],
    /// [`stance`]). Needs the head target ([`SolveInput::head`]); without it the feet follow
    /// the model's contacts.
    pub locomotion: LocomotionSettings,
}

impl Default for SolveSettings {
    fn default() -> Self {
        Self {
            hands: true,
            hand_weight: 1.0,
            hand_rotation: true,
            collar_assist: true,
            max_collar_angle: 25f32.to_radians(),
            head_rotation: true,
            feet: true,
            foot_weight: 1.0,
            max_pelvis_drop: 0.08,
            ground_feet: false,
            max_float: 0.12,
            arm_ik: TwoBoneSettings { soft: 0.99 },
            leg_ik: TwoBoneSettings { soft: 0.985 },
            contact: ContactThresholds::default(),
            lock: LockParams::default(),
            filter: None,
            locomotion: LocomotionSettings::default(),
        }
    }
}

impl SolveSettings {
    /// What a game shows (the plugin's default, `SageAvatar::default`): [`Self::default`] with
    /// [`Self::ground_feet`] on, so the feet stand on the ground instead of hovering; the price
    /// is a pelvis (and head) up to [`Self::max_pelvis_drop`] lower than the model's placement
    /// and +0.5 cm MPJPE against motion capture.
    pub fn game() -> Self {
        Self {
            ground_feet: true,
            ..Self::default()
        }
    }

    /// Everything off: the solve returns the model pose unchanged.
    pub fn off() -> Self {
        Self {
            hands: false,
            head_rotation: false,
            feet: false,
            filter: None,
            ..Self::default()
        }
    }
}

/// A tracker-derived target of a wrist or the head.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointTarget {
    /// World position of the joint.
    pub position: Vec3,
    /// Global rotation of the joint (Y-up world).
    pub rotation: Quat,
    /// How much to follow it, 0–1 (a hand whose tracking is lost eases to 0).
    pub weight: f32,
}

/// How far the rig's foot joints sit above its soles at rest (scaled with the rig).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FootClearance {
    /// Toe (SMPL "foot") joints above the sole, metres.
    pub toe: f32,
    /// Ankle joints above the sole, metres.
    pub ankle: f32,
}

/// One model pose to solve.
#[derive(Clone, Copy, Debug)]
pub struct SolveInput<'a> {
    /// The rig the pose is shown on, already scaled to the user.
    pub skeleton: &'a Skeleton,
    /// The rig's scale relative to the model's size (for contact thresholds and limits).
    pub scale: f32,
    /// The model's local rotations; joint 0 is the pelvis's global rotation (Y-up world).
    pub local: [Quat; NUM_JOINTS],
    /// The model's pelvis position (world).
    pub pelvis: Vec3,
    /// Head tracker target (rotation used; position already met by the pelvis placement).
    pub head: Option<JointTarget>,
    /// Wrist targets, left and right.
    pub wrists: [Option<JointTarget>; 2],
    /// The rig's foot clearances (scaled).
    pub feet: FootClearance,
    /// Seconds since the previous pose of this stream.
    pub dt: f32,
}

/// A solved pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolvedPose {
    /// Local rotations (joint 0 global).
    pub local: [Quat; NUM_JOINTS],
    /// Pelvis position.
    pub pelvis: Vec3,
    /// Global rotations.
    pub global: [Quat; NUM_JOINTS],
    /// Joint positions.
    pub positions: [Vec3; NUM_JOINTS],
    /// Contact state of the left and right foot.
    pub contact: [bool; 2],
    /// How far the pelvis was lowered for the feet (metres; negative: raised so no joint is
    /// below the ground).
    pub pelvis_drop: f32,
    /// The locomotion state this pose was solved in ([`Locomotion::Walking`] when the
    /// locomotion state is off or has no head target: the model's stepping).
    pub locomotion: Locomotion,
}

/// The solve's state for one stream (one avatar): foot contacts, locks and filters.
#[derive(Clone, Debug, Default)]
pub struct Solver {
    contacts: [ContactDetector; 2],
    locks: [FootLock; 2],
    pelvis_filter: OneEuroVec3,
    rot_filters: Vec<OneEuroQuat>,
    locomotion: LocomotionDetector,
    stance: Stance,
    /// Each foot's last solved toe joint and ankle rotation.
    last_feet: [Option<(Vec3, Quat)>; 2],
    last_contact: [bool; 2],
    /// Phase-timed contacts while walking, and when each ends.
    phase: [bool; 2],
    toe_off: [Option<f64>; 2],
    /// Seconds since either of the model's feet was last in contact.
    model_free: f64,
    /// The planted stance's lean: the horizontal shift of the pelvis applied (Y-up world).
    lean: Vec3,
    /// Phase-timed gait: each foot's next lift-off and landing (the detector's clock).
    gait_lift: [Option<(f64, f64)>; 2],
    /// Each planted foot's heel raise (radians).
    heel: [f32; 2],
    /// The time warp of the model's legs while walking, and their stance from their swing.
    warp: warp::LegWarp,
}

/// Descendants of each joint, including itself (for moving a subtree).
fn subtree(j: usize) -> impl Iterator<Item = usize> {
    (j..NUM_JOINTS).filter(move |&k| {
        let mut c = Some(k);
        while let Some(x) = c {
            if x == j {
                return true;
            }
            c = PARENTS[x];
        }
        false
    })
}

/// Turns joint `j`'s subtree by the world rotation `q` about joint `j`'s position.
fn turn_subtree(g: &mut [Quat; NUM_JOINTS], p: &mut [Vec3; NUM_JOINTS], j: usize, q: Quat) {
    let c = p[j];
    for k in subtree(j) {
        g[k] = (q * g[k]).normalize();
        p[k] = c + q * (p[k] - c);
    }
}

/// How far leg `side`'s ankle reaches from its hip in `p` (the exact two-bone reach).
fn leg_reach(p: &[Vec3; NUM_JOINTS], side: usize, soft: f32) -> f32 {
    let [hip, knee, ankle, _] = LEGS[side].map(|j| j.index());
    exact_reach(p[knee].distance(p[hip]), p[ankle].distance(p[knee]), soft)
}

fn finite_pose(local: &[Quat; NUM_JOINTS], pelvis: Vec3) -> bool {
    pelvis.is_finite() && local.iter().all(|q| q.is_finite())
}

impl Solver {
    /// A new stream.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets contacts, locks, planted feet, the locomotion history and filter history (a
    /// restart, a teleport).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// The tracking origin moved (`p ↦ rotation · p + translation`, Y-up world): planted feet
    /// and remembered toe positions move along; the output filters restart.
    pub fn move_origin(&mut self, rotation: Quat, translation: Vec3) {
        for k in 0..2 {
            self.contacts[k].move_origin(rotation, translation);
            self.locks[k].move_origin(rotation, translation);
            if let Some((p, q)) = &mut self.last_feet[k] {
                *p = rotation * *p + translation;
                *q = (rotation * *q).normalize();
            }
        }
        self.locomotion.move_origin(rotation, translation);
        self.stance.move_origin(rotation, translation);
        self.lean = rotation * self.lean;
        self.pelvis_filter = OneEuroVec3::default();
        self.rot_filters.clear();
    }

    /// Contact state of the left and right foot after the last solve.
    pub fn contacts(&self) -> [bool; 2] {
        self.last_contact
    }

    /// The locomotion detector (state, speeds, footfalls, gait phase).
    pub fn locomotion(&self) -> &LocomotionDetector {
        &self.locomotion
    }

    /// Procedural steps the planted stance has taken in this stream.
    pub fn steps_taken(&self) -> u64 {
        self.stance.steps
    }

    /// The planted stance: what each foot does while the state is a planted one.
    pub fn stance(&self) -> &Stance {
        &self.stance
    }

    /// The phase-timed gait's events of this pose: a footfall read from the head lands its
    /// foot and times the other's next step (lift-off `toe_off_delay` after the footfall's
    /// contact start, landing one step period after it); a step due now starts, to under where
    /// the body will be half the foot's stance after it lands.
    fn gait_steps(
        &mut self,
        v: &StanceView,
        loco: &LocomotionSettings,
        ground: &dyn Fn(Vec3) -> f32,
    ) {
        let now = self.locomotion.time();
        let period = self
            .locomotion
            .step_period()
            .unwrap_or(0.55)
            .clamp(0.3, 0.9);
        let swing = (period - loco.toe_off_delay).max(0.5 * loco.step_time) as f64;
        if self.gait_lift == [None; 2] && self.locomotion.footfall().is_none() {
            // a walk starts: the foot farther behind the body's travel steps first, the other
            // a step period later
            let vel = self.locomotion.velocity();
            let back = |k: usize| {
                self.stance.feet[k]
                    .target(0.0)
                    .map_or(0.0, |(t, _)| -(t - v.pelvis).dot(vel))
            };
            let k = if back(0) >= back(1) { 0 } else { 1 };
            self.gait_lift[k] = Some((now, now + swing));
            self.gait_lift[1 - k] = Some((now + period as f64, now + period as f64 + swing));
        }
        if let Some(f) = self.locomotion.footfall() {
            self.stance.land(f.side, ground);
            let start = f.time - loco.footfall_delay as f64;
            let (lift, p) = (loco.toe_off_delay as f64, period as f64);
            // the other foot's next step, and this one's after it (until the next footfall
            // read retimes both: a footfall the head does not show is not a step missed)
            self.gait_lift[1 - f.side] = Some((start + lift, start + p));
            self.gait_lift[f.side] = Some((start + p + lift, start + 2.0 * p));
        }
        for k in 0..2 {
            if let Some((lift, land)) = self.gait_lift[k]
                && now >= lift
            {
                // and the one after, a stride later
                self.gait_lift[k] = Some((lift + 2.0 * period as f64, land + 2.0 * period as f64));
                let d = ((land - now) as f32).max(0.5 * loco.step_time);
                // it lands ahead of the body by half its stance (a step period and the
                // double support), so the body passes over it mid-stance
                let stance = period + loco.toe_off_delay;
                let lead = self.locomotion.velocity() * (d + 0.5 * stance);
                self.stance.step_to(k, v, lead, d, ground);
            }
        }
    }

    /// Solves one pose (see the crate docs). Non-finite input comes back unchanged.
    pub fn solve(
        &mut self,
        input: &SolveInput,
        ground: &dyn Ground,
        s: &SolveSettings,
    ) -> SolvedPose {
        // walking in phase: the model's legs shown later (and mirrored) so that its footfalls
        // land when the head says the player's do
        let mut fk = forward_kinematics(input.skeleton, &input.local, input.pelvis);
        let warped;
        let input = if s.locomotion.enabled
            && (s.locomotion.leg_warp || s.locomotion.reach_contacts || s.locomotion.stride_warp)
            && finite_pose(&input.local, input.pelvis)
        {
            let dt = if input.dt.is_finite() && input.dt > 0.0 {
                input.dt
            } else {
                0.0
            };
            let local = self.warp.update(
                &input.local,
                fk.positions[0],
                [fk.positions[10], fk.positions[11]],
                dt,
                if input.scale > 1e-3 { input.scale } else { 1.0 },
                &self.locomotion,
                &s.locomotion,
            );
            warped = SolveInput { local, ..*input };
            // only the leg warp changes the pose (the stances and stride scale only read it)
            if s.locomotion.leg_warp {
                fk = forward_kinematics(input.skeleton, &warped.local, input.pelvis);
            }
            &warped
        } else {
            input
        };
        let mut g = fk.global_rotations;
        let mut p = fk.positions;
        let mut pelvis = input.pelvis;
        let mut pelvis_drop = 0.0;
        let mut locomotion = Locomotion::Walking;
        let contact_out = self.last_contact;
        if !finite_pose(&input.local, input.pelvis) {
            return SolvedPose {
                local: input.local,
                pelvis,
                global: g,
                positions: p,
                contact: self.contacts(),
                pelvis_drop,
                locomotion: self.locomotion.state(),
            };
        }
        let scale = if input.scale > 1e-3 { input.scale } else { 1.0 };
        let dt = if input.dt.is_finite() && input.dt > 0.0 {
            input.dt
        } else {
            0.0
        };

        // feet: contacts, locks, targets
        if s.feet && s.foot_weight > 0.0 {
            let mut body = FeetPose {
                g,
                p,
                pelvis,
                pelvis_drop,
                locomotion,
                contact_out,
            };
            self.feet(input, ground, s, scale, dt, &mut body);
            FeetPose {
                g,
                p,
                pelvis,
                pelvis_drop,
                locomotion,
                ..
            } = body;
        }

        // head rotation
        if s.head_rotation
            && let Some(h) = input
                .head
                .filter(|h| h.rotation.is_finite() && h.weight > 0.0)
        {
            let j = Joint::Head.index();
            g[j] = g[j]
                .slerp(h.rotation.normalize(), h.weight.clamp(0.0, 1.0))
                .normalize();
        }

        // arms
        if s.hands && s.hand_weight > 0.0 {
            for (side, arm) in ARMS.iter().enumerate() {
                let Some(t) = input.wrists[side]
                    .filter(|t| t.position.is_finite() && t.rotation.is_finite() && t.weight > 0.0)
                else {
                    continue;
                };
                let [collar, shoulder, elbow, wrist] = arm.map(|j| j.index());
                let w = (t.weight * s.hand_weight).clamp(0.0, 1.0);
                let target = p[wrist].lerp(t.position, w);
                let upper = p[elbow].distance(p[shoulder]);
                let fore = p[wrist].distance(p[elbow]);
                let reach = exact_reach(upper, fore, s.arm_ik.soft) - 1e-4;
                if s.collar_assist && p[shoulder].distance(target) > reach {
                    let c = p[collar];
                    let full = sage_body::rotation::swing_between(p[shoulder] - c, target - c);
                    let (axis, angle) = full.to_axis_angle();
                    let max = angle.min(s.max_collar_angle);
                    if axis.is_finite() && max > 1e-6 {
                        let dist = |a: f32| {
                            (c + Quat::from_axis_angle(axis, a) * (p[shoulder] - c))
                                .distance(target)
                        };
                        // the smallest turn that brings the target into reach (bisection)
                        let (mut lo, mut hi) = (0.0f32, max);
                        if dist(hi) > reach {
                            lo = hi;
                        }
                        for _ in 0..20 {
                            if hi - lo < 1e-5 {
                                break;
                            }
                            let mid = 0.5 * (lo + hi);
                            if dist(mid) > reach {
                                lo = mid;
                            } else {
                                hi = mid;
                            }
                        }
                        turn_subtree(&mut g, &mut p, collar, Quat::from_axis_angle(axis, hi));
                    }
                }
                let rotation = if s.hand_rotation {
                    g[wrist].slerp(t.rotation.normalize(), w).normalize()
                } else {
                    g[wrist]
                };
                let chain = Chain {
                    rotations: [g[shoulder], g[elbow], g[wrist]],
                    positions: [p[shoulder], p[elbow], p[wrist]],
                };
                let out = solve_two_bone(
                    &chain,
                    &IkTarget {
                        position: target,
                        rotation: Some(rotation),
                        hint: Some(p[elbow]),
                    },
                    &s.arm_ik,
                );
                [g[shoulder], g[elbow], g[wrist]] = out.rotations;
                [p[shoulder], p[elbow], p[wrist]] = out.positions;
            }
        }

        let mut local = global_to_local(&g);
        if let Some(f) = &s.filter {
            pelvis = self.pelvis_filter.filter(pelvis, dt, f);
            self.rot_filters.resize(NUM_JOINTS, OneEuroQuat::default());
            for j in 0..NUM_JOINTS {
                local[j] = self.rot_filters[j].filter(local[j], dt, f);
            }
            let fk = forward_kinematics(input.skeleton, &local, pelvis);
            g = fk.global_rotations;
            p = fk.positions;
        }
        SolvedPose {
            local,
            pelvis,
            global: g,
            positions: p,
            contact: self.contacts(),
            pelvis_drop,
            locomotion,
        }
    }
}

/// One frame of tracker poses in the model frame (Z up): head, left wrist, right wrist joints,
/// `(position, global rotation)`.
pub type ModelFrameTrackers = [(Vec3, Quat); 3];

/// What a foot did in one solved pose (for breakdowns of the locomotion metrics).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum FootTrace {
    /// Following the model's contacts (locked while the model's foot is in contact).
    Model,
    /// Easing from a planted stance's foot into the model's.
    Releasing,
    /// Held where a planted stance put it.
    Planted,
    /// A planted stance's procedural step, and why it was taken.
    Stepping(stance::StepReason),
}

/// A short lower-case name: `model`, `releasing`, `planted`, `stepping (reason)`.
impl std::fmt::Display for FootTrace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Model => f.write_str("model"),
            Self::Releasing => f.write_str("releasing"),
            Self::Planted => f.write_str("planted"),
            Self::Stepping(r) => write!(f, "stepping ({})", r.name()),
        }
    }
}

/// Per pose of [`solve_model_frame_sequence`]: the locomotion state and what each foot
/// did.
pub type SolveTrace = (Locomotion, [FootTrace; 2]);

/// The solve of a whole sequence of model poses in the **model frame** (Z up, joint 0's
/// rotation global in that frame), as `sage eval --solve` runs it: each pose is placed so its
/// head meets the head tracker, converted to the Y-up frame the solver works in, solved with
/// the same [`Solver`] the plugin uses, and converted back. `floor` is the floor's model-frame
/// height; `feet` the skeleton's foot clearances. Returns local rotations and pelvis positions
/// in the model frame, and each pose's [`SolveTrace`].
pub fn solve_model_frame_sequence(
    skeleton: &Skeleton,
    poses: &[[Quat; NUM_JOINTS]],
    trackers: &[ModelFrameTrackers],
    floor: f32,
    feet: FootClearance,
    fps: f32,
    settings: &SolveSettings,
) -> Vec<([Quat; NUM_JOINTS], Vec3, SolveTrace)> {
    use sage_body::{bevy_to_model_pos, bevy_to_model_rot, model_to_bevy_pos, model_to_bevy_rot};
    let ground = sage_body::ground::FlatGround { height: floor };
    let mut solver = Solver::new();
    poses
        .iter()
        .zip(trackers)
        .map(|(local, tr)| {
            let rel = forward_kinematics(skeleton, local, Vec3::ZERO).positions;
            let pelvis = tr[0].0 - rel[Joint::Head.index()];
            let mut l = *local;
            l[0] = model_to_bevy_rot(l[0]);
            let target = |k: usize| JointTarget {
                position: model_to_bevy_pos(tr[k].0),
                rotation: model_to_bevy_rot(tr[k].1),
                weight: 1.0,
            };
            let input = SolveInput {
                skeleton,
                scale: 1.0,
                local: l,
                pelvis: model_to_bevy_pos(pelvis),
                head: Some(target(0)),
                wrists: [Some(target(1)), Some(target(2))],
                feet,
                dt: 1.0 / fps,
            };
            let out = solver.solve(&input, &ground, settings);
            let mut l = out.local;
            l[0] = bevy_to_model_rot(l[0]);
            let st = solver.stance();
            let trace = [0, 1].map(|k| match st.feet[k] {
                stance::FootPlan::Planted { .. } => FootTrace::Planted,
                stance::FootPlan::Stepping { reason, .. } => FootTrace::Stepping(reason),
                stance::FootPlan::Free if st.release[k].is_some() => FootTrace::Releasing,
                stance::FootPlan::Free => FootTrace::Model,
            });
            (l, bevy_to_model_pos(out.pelvis), (out.locomotion, trace))
        })
        .collect()
}
