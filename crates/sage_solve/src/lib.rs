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

pub mod locomotion;
pub mod stance;
pub mod warp;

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
        let mut contact_out = self.last_contact;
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
            let mut ankle_targets = [Vec3::ZERO; 2];
            let mut ankle_rots = [Quat::IDENTITY; 2];
            let mut stance_view = None;
            // the model's toes, brought down if the lower one floats
            let mut toes = LEGS.map(|l| p[l[3].index()]);
            let float = toes
                .iter()
                .map(|t| t.y - ground.height(t.x, t.z) - input.feet.toe)
                .fold(f32::INFINITY, f32::min);
            let max_float = s.max_float * scale;
            if s.ground_feet && float > 0.0 && float < 1.5 * max_float {
                // all of it up to max_float, then less and less up to 1.5 times that: a foot rising
                // through the threshold (a step up, a jump) is let go smoothly, not in one step
                // (a hard threshold snapped the legs by up to max_float from one step to the next)
                let u = ((float - max_float) / (0.5 * max_float)).clamp(0.0, 1.0);
                let lower = float * (1.0 - u * u * (3.0 - 2.0 * u));
                for t in toes.iter_mut() {
                    t.y -= lower;
                }
            }
            // the locomotion state from the head tracker
            let head = input
                .head
                .filter(|h| h.position.is_finite() && h.rotation.is_finite());
            let loco = &s.locomotion;
            if let Some(h) = head.filter(|_| loco.enabled) {
                let rest =
                    forward_kinematics(input.skeleton, &[Quat::IDENTITY; NUM_JOINTS], Vec3::ZERO)
                        .positions;
                let standing =
                    rest[Joint::Head.index()].y - rest[10].y.min(rest[11].y) + input.feet.toe;
                let gy = ground.height(h.position.x, h.position.z);
                let body = if loco.pelvis_speed { p[0] } else { h.position };
                locomotion = self
                    .locomotion
                    .update(h.position, h.rotation, body, gy, standing, dt, scale, loco);
                let hd = rest[0];
                stance_view = Some(StanceView {
                    pelvis: p[0],
                    body_yaw: locomotion::yaw_of(g[0]),
                    model_toes: [0, 1].map(|k| {
                        let t = toes[k];
                        let a = LEGS[k][2].index();
                        (
                            Vec3::new(t.x, ground.height(t.x, t.z) + input.feet.toe, t.z),
                            g[a],
                        )
                    }),
                    rest_toes: [10, 11].map(|j| Vec3::new(rest[j].x - hd.x, 0.0, rest[j].z - hd.z)),
                    toe_offsets: [10, 11].map(|j| input.skeleton.offsets[j]),
                    hips: [0, 1].map(|k| {
                        let hip = LEGS[k][0].index();
                        let reach = leg_reach(&p, k, s.leg_ik.soft);
                        // the pelvis may drop to keep a planted foot in reach
                        (p[hip], reach + s.max_pelvis_drop * scale)
                    }),
                    avatar_scale: scale,
                    lead: Vec3::ZERO,
                    gait: false,
                });
            }
            // a walk whose model feet never plant (they glide): procedural steps, led by the
            // body's velocity, instead of the model's
            let glide = locomotion == Locomotion::Walking
                && loco.glide_time > 0.0
                && self.model_free > loco.glide_time as f64;
            // a walk on procedural steps timed by the head's footfalls
            let gait = locomotion == Locomotion::Walking && loco.phase_gait;
            if !gait {
                self.gait_lift = [None; 2];
            }
            if (glide || gait)
                && let Some(v) = stance_view.as_mut()
            {
                v.gait = gait;
                v.lead = self.locomotion.velocity() * loco.step_time;
                // on the move a foot steps before the leg needs the pelvis lowered
                if !gait {
                    for h in v.hips.iter_mut() {
                        h.1 -= s.max_pelvis_drop * scale;
                    }
                }
            }
            let planted = (locomotion.planted() || glide || gait)
                && stance_view.is_some()
                && (self.locomotion.warm() || loco.plant_cold);
            // phase-timed contacts while walking: a foot's contact starts at its footfall (read
            // from the head) and ends a little after the other foot's
            let phase_walk = loco.phase_steps && !gait && locomotion == Locomotion::Walking;
            // contacts from the feet's swing while walking
            let reach_walk =
                loco.reach_contacts && !gait && !phase_walk && locomotion == Locomotion::Walking;
            if phase_walk {
                let now = self.locomotion.time();
                if let Some(f) = self.locomotion.footfall() {
                    self.phase[f.side] = true;
                    self.toe_off[f.side] = None;
                    self.toe_off[1 - f.side] = Some(now + loco.toe_off_delay as f64);
                }
                for k in 0..2 {
                    if self.toe_off[k].is_some_and(|t| now >= t) {
                        self.phase[k] = false;
                        self.toe_off[k] = None;
                    }
                }
            }
            // longer strides while walking: the model's stance feet move back at the body's speed
            if loco.enabled && loco.stride_warp && !gait {
                let v = self.locomotion.velocity();
                let f = self.warp.stride_scale(v.length(), loco.max_stride_scale);
                if f > 1.0 {
                    let travel = v.normalize_or_zero();
                    for (k, t) in toes.iter_mut().enumerate() {
                        *t += self.warp.stride_offset(k, *t, p[0], travel, f);
                    }
                }
            }
            let mut lock_params = s.lock;
            if phase_walk || reach_walk {
                // a phase-timed plant may be far from the model's foot: ease, do not let go
                lock_params.max_drift = lock_params.max_drift.max(0.6);
            }
            if reach_walk {
                lock_params.ease_out = loco.walk_ease_out;
            }
            let mut model_targets = [(Vec3::ZERO, Quat::IDENTITY, Vec3::ZERO); 2];
            let mut model_contact = [false; 2];
            let mut model_any = false;
            for (side, leg) in LEGS.iter().enumerate() {
                let [_, _, ankle, toe] = leg.map(|j| j.index());
                let model_toe = toes[side];
                let ground_toe = ground.height(model_toe.x, model_toe.z);
                let h = model_toe.y - ground_toe - input.feet.toe;
                let mut contact = self.contacts[side].update(model_toe, h, dt, scale, &s.contact);
                if phase_walk {
                    contact = self.phase[side];
                } else if reach_walk {
                    contact = self.warp.stance()[side];
                    self.phase[side] = contact;
                    self.toe_off[side] = None;
                } else {
                    self.phase[side] = contact;
                    self.toe_off[side] = None;
                }
                model_contact[side] = contact;
                model_any |= self.contacts[side].in_contact;
                let plant = Vec3::new(model_toe.x, ground_toe + input.feet.toe, model_toe.z);
                let locked =
                    self.locks[side].update(contact, model_toe, plant, dt, scale, &lock_params);
                let mut toe_t = model_toe.lerp(locked, s.foot_weight.clamp(0.0, 1.0));
                toe_t.y = toe_t
                    .y
                    .max(ground.height(toe_t.x, toe_t.z) + input.feet.toe);
                model_targets[side] = (toe_t, g[ankle], p[ankle] - p[toe]);
            }
            self.model_free = if model_any {
                0.0
            } else {
                self.model_free + dt as f64
            };
            let ground_toe = |q: Vec3| ground.height(q.x, q.z) + input.feet.toe;
            let mut stance_targets = None;
            let mut lean_target = Vec3::ZERO;
            let head_p = p[Joint::Head.index()];
            if planted && let Some(v) = stance_view.as_mut() {
                if !self.stance.active() {
                    self.stance
                        .begin(self.last_feet, self.last_contact, v, loco, &ground_toe);
                }
                if gait {
                    self.gait_steps(v, loco, &ground_toe);
                } else {
                    // the lean the feet need; the steps are judged with it
                    lean_target = self.stance.lean(v, head_p, loco);
                }
                let r = stance::lean_rotation(head_p, v.pelvis, lean_target);
                v.pelvis = head_p + r * (v.pelvis - head_p);
                for h in v.hips.iter_mut() {
                    h.0 = head_p + r * (h.0 - head_p);
                }
                stance_targets = Some(self.stance.update(dt, v, loco, &ground_toe));
            } else if self.stance.active() {
                self.stance.end(loco.step_height * scale);
            }
            // the lean shown follows what is needed at `lean_speed` (and eases out off a stance)
            let step = loco.lean_speed.max(0.0) * scale * dt;
            let d = lean_target - self.lean;
            self.lean = if d.length() <= step {
                lean_target
            } else {
                self.lean + d * (step / d.length())
            };
            if self.lean.length_squared() > 1e-12 {
                let r = stance::lean_rotation(head_p, p[0], self.lean);
                for j in 0..NUM_JOINTS {
                    p[j] = head_p + r * (p[j] - head_p);
                    g[j] = (r * g[j]).normalize();
                }
                pelvis = p[0];
            }
            let fw = s.foot_weight.clamp(0.0, 1.0);
            for (side, leg) in LEGS.iter().enumerate() {
                let [_, _, _, toe] = leg.map(|j| j.index());
                let (model_toe_t, model_rot, model_ankle_off) = model_targets[side];
                let (rot, mut ankle_t) = if let Some(t) = stance_targets {
                    let (tp, tq) = t[side];
                    let toe_t = toes[side].lerp(tp, fw);
                    let rot = g[LEGS[side][2].index()].slerp(tq, fw).normalize();
                    contact_out[side] =
                        matches!(self.stance.feet[side], stance::FootPlan::Planted { .. });
                    (rot, toe_t - rot * input.skeleton.offsets[toe])
                } else if let Some((rp, rq, w)) = self.stance.release[side] {
                    // leaving a stance: ease from the planted foot into the model's
                    let w = (w + dt / 0.25).min(1.0);
                    self.stance.release[side] = (w < 1.0).then_some((rp, rq, w));
                    let e = w * w * (3.0 - 2.0 * w);
                    let toe_t = rp.lerp(model_toe_t, e);
                    let rot = rq.slerp(model_rot, e).normalize();
                    // the foot is moving to the model's: not planted
                    contact_out[side] = false;
                    (rot, toe_t - rot * input.skeleton.offsets[toe])
                } else {
                    contact_out[side] = model_contact[side];
                    (model_rot, model_toe_t + model_ankle_off)
                };
                let lift =
                    (ground.height(ankle_t.x, ankle_t.z) + input.feet.ankle - ankle_t.y).max(0.0);
                ankle_t.y += lift;
                ankle_targets[side] = ankle_t;
                ankle_rots[side] = rot;
            }
            // a planted foot out of reach rolls onto its toes before the pelvis is lowered
            // (which would take the head off its tracker). Standing, the raise holds still
            // until what is needed leaves a band around it (so sway and tracker noise do not
            // move the ankles; the pelvis drop covers the difference); a walk's follows at once
            if stance_targets.is_some() {
                for (side, leg) in LEGS.iter().enumerate() {
                    let [hip, _, _, toe] = leg.map(|j| j.index());
                    let reach = leg_reach(&p, side, s.leg_ik.soft) - 1e-4;
                    let toe_t =
                        ankle_targets[side] + ankle_rots[side] * input.skeleton.offsets[toe];
                    let most = if gait {
                        loco.gait_heel_raise
                    } else {
                        loco.heel_raise
                    };
                    // standing, only what the pelvis drop cannot do (`heel_first` off)
                    let from = if gait || loco.heel_first {
                        p[hip]
                    } else {
                        p[hip] - Vec3::Y * (s.max_pelvis_drop * scale)
                    };
                    let need =
                        stance::heel_raise_angle(from, ankle_targets[side], toe_t, reach, most);
                    let h = &mut self.heel[side];
                    if gait {
                        *h = need;
                    } else if (need - *h).abs() > loco.heel_band {
                        let want = need - loco.heel_band.copysign(need - *h) * 0.5;
                        let step = loco.heel_speed * dt;
                        *h += (want - *h).clamp(-step, step);
                    }
                    (ankle_targets[side], ankle_rots[side]) =
                        stance::turn_heel(p[hip], ankle_targets[side], ankle_rots[side], toe_t, *h);
                }
            } else {
                self.heel = [0.0; 2];
            }
            // lower the pelvis if a target is out of the leg's exact reach
            let mut drop = 0.0f32;
            for (side, leg) in LEGS.iter().enumerate() {
                let hip = leg[0].index();
                let reach = leg_reach(&p, side, s.leg_ik.soft) - 1e-4;
                let v = p[hip] - ankle_targets[side];
                let horiz2 = v.x * v.x + v.z * v.z;
                if v.length() > reach {
                    let need = if reach * reach > horiz2 {
                        v.y - (reach * reach - horiz2).sqrt()
                    } else {
                        f32::INFINITY
                    };
                    drop = drop.max(need);
                }
            }
            // walking on the feet's swing, a stance foot the leg cannot reach is dragged rather
            // than the whole body lowered
            let most = if reach_walk {
                loco.walk_pelvis_drop.min(s.max_pelvis_drop)
            } else {
                s.max_pelvis_drop
            };
            let drop = drop.clamp(0.0, most * scale);
            if drop > 0.0 {
                pelvis.y -= drop;
                for x in p.iter_mut() {
                    x.y -= drop;
                }
                pelvis_drop = drop;
            }
            for (side, leg) in LEGS.iter().enumerate() {
                let [hip, knee, ankle, toe] = leg.map(|j| j.index());
                let chain = Chain {
                    rotations: [g[hip], g[knee], g[ankle]],
                    positions: [p[hip], p[knee], p[ankle]],
                };
                // the knee's forward direction keeps a straight leg's knee pointing forward
                let hint = p[knee] + g[knee] * Vec3::Z * (0.1 * scale);
                let out = solve_two_bone(
                    &chain,
                    &IkTarget {
                        position: ankle_targets[side],
                        rotation: Some(ankle_rots[side]),
                        hint: Some(hint),
                    },
                    &s.leg_ik,
                );
                [g[hip], g[knee], g[ankle]] = out.rotations;
                [p[hip], p[knee], p[ankle]] = out.positions;
                p[toe] = p[ankle] + g[ankle] * input.skeleton.offsets[toe];
                g[toe] = g[ankle] * input.local[toe];
            }
            // whatever the legs could not do (a target closer than the leg folds, a pelvis
            // below the ground): raise the body so no joint but the arms' is below the ground
            let mut raise = 0.0f32;
            for j in 0..NUM_JOINTS {
                if ARMS.iter().any(|a| a[1..].iter().any(|x| x.index() == j)) {
                    continue;
                }
                let clearance = match j {
                    10 | 11 => input.feet.toe,
                    7 | 8 => input.feet.ankle,
                    _ => 0.0,
                };
                raise = raise.max(ground.height(p[j].x, p[j].z) + clearance - p[j].y);
            }
            if raise > 0.0 && raise.is_finite() {
                pelvis.y += raise;
                for x in p.iter_mut() {
                    x.y += raise;
                }
                pelvis_drop -= raise;
            }
            for (side, leg) in LEGS.iter().enumerate() {
                self.last_feet[side] = Some((p[leg[3].index()], g[leg[2].index()]));
                // a foot the leg could not take to its planted place is dragged, not planted
                if (stance_targets.is_some() || reach_walk)
                    && p[leg[2].index()].distance(ankle_targets[side]) > 0.01 * scale
                {
                    contact_out[side] = false;
                }
            }
            self.last_contact = contact_out;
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
