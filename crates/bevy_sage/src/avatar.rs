//! The avatar: settings ([`SageAvatar`]), the latest estimate ([`BodyPose`]), the joint entities
//! ([`AvatarJoint`]) and the spawn helper ([`SpawnSageAvatar`]).

use crate::mannequin::{MANNEQUIN_JOINTS, mannequin_skeleton};
use crate::reflect::{FootClearanceReflect, JointReflect, SkeletonReflect, SolveSettingsReflect};
use bevy::prelude::*;
use sage_body::skeleton::JOINT_NAMES;
use sage_body::{Joint, NUM_JOINTS, Skeleton};
use sage_model::StreamState;
use sage_solve::{Locomotion, SolveSettings, Solver};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::Arc;

/// How the user's size is known.
#[derive(Clone, Copy, Debug, PartialEq, Reflect, Serialize, Deserialize)]
#[reflect(Debug, PartialEq, Default, Clone)]
pub enum HeadHeight {
    /// Standing calibration: the median head-joint height above the floor over `seconds` of
    /// tracking, taken when tracking starts and again on [`crate::Recalibrate`]. Until it is
    /// done the user is taken to be the model's size.
    Calibrate {
        /// Seconds of standing to average over.
        seconds: f32,
    },
    /// The user's head-joint height above the floor, metres.
    Given(f32),
    /// The user is the SMPL mean skeleton's size (recordings synthesised from mocap): no scaling.
    Model,
}

impl Default for HeadHeight {
    fn default() -> Self {
        Self::Calibrate { seconds: 1.0 }
    }
}

/// An avatar driven by three [`crate::Tracker`]s. Spawn it with [`SpawnSageAvatar`] (which builds
/// the joints) or add it to an entity that already has [`AvatarJoint`] children.
///
/// The avatar's entity should stay at the play-space origin (trackers are read in world space).
///
/// It is `Reflect` (inspectors edit it live; the solve stage reads it every step) and
/// `Serialize`/`Deserialize` (`#[serde(default)]`: a settings file names only what it changes;
/// a partial `solve` table starts from [`SolveSettings::default`], not [`SolveSettings::game`],
/// so give `ground_feet` in it explicitly).
#[derive(Component, Clone, Debug, Reflect, Serialize, Deserialize)]
#[reflect(Component, Debug, Default, Clone)]
#[serde(default)]
#[require(Transform, AvatarRuntime, BodyPose)]
pub struct SageAvatar {
    /// Sampling seed of this avatar's diffusion noise.
    pub seed: u64,
    /// Run the GRU refiner.
    pub use_refiner: bool,
    /// Interpolate joint rotations between model steps (adds one model step, 16.7 ms, of display
    /// delay); off shows the newest step as soon as it exists.
    pub interpolate: bool,
    /// How the user's size is known.
    pub head_height: HeadHeight,
    /// World height (Bevy Y) of the floor: the trackers' heights are measured from it and the
    /// avatar's lowest foot never goes below it.
    pub floor_height: f32,
    /// A tracker whose newest sample is older than this (seconds) counts as lost.
    pub lost_after: f32,
    /// A tracker whose pose has not changed at all for this long (seconds) counts as lost.
    pub frozen_after: f32,
    /// After tracking is lost: seconds to hold the last pose, then to ease to the neutral pose.
    pub hold_for: f32,
    /// Seconds of the ease to the neutral pose.
    pub ease_for: f32,
    /// The rig the joints use (rest offsets); the mannequin's by default.
    #[reflect(remote = SkeletonReflect)]
    pub rig: Skeleton,
    /// The solve stage ([`crate::SageSystems::Solve`]): hands on the trackers, feet planted;
    /// [`SolveSettings::game`] by default (floating feet grounded). [`SolveSettings::default`]
    /// is the evaluation protocol's, [`SolveSettings::off`] shows the model's pose as it is.
    #[reflect(remote = SolveSettingsReflect)]
    pub solve: SolveSettings,
    /// What happens while one hand's tracker is lost (the head and the other hand still
    /// tracked).
    pub hand_loss: HandLoss,
    /// How far the rig's ankle and toe joints sit above its soles at rest, in the rig's units
    /// (the mannequin's by default; a character's from its mesh, see
    /// [`crate::character::SageCharacter`]).
    #[reflect(remote = FootClearanceReflect)]
    pub feet: sage_solve::FootClearance,
    /// SMPL joints the rig has no bone for (a character without collars, a neck or a third
    /// spine bone): half of each one's rotation is given to its parent before the solve, so the
    /// bend is shared out over the bones there are.
    pub missing_joints: [bool; NUM_JOINTS],
    /// A head-tracker jump larger than this (metres, in one model step) that no
    /// [`crate::TrackingOriginMoved`] announced counts as a teleport: the history moves by the
    /// jump ([`crate::TeleportDetected`]). Default 0.5 m (30 m/s at 60 Hz, far beyond a head's
    /// motion); `f32::INFINITY` turns it off.
    pub teleport_distance: f32,
    /// Level of detail: the model runs on every `model_every`-th tick of the plugin's rate (1,
    /// the default: every tick, 60 Hz; 2: 30 Hz, for avatars far from the camera), so the model's
    /// cost for this avatar falls by that factor. The input window still slides every tick (the
    /// model sees its training rate), so a change at run time needs no restart; the pose between
    /// model steps is interpolated, and the display delay eases (at most 10 % of each frame)
    /// from one step to `model_every` steps, so the shown pose never jumps back in time.
    /// Avatars at the same rate take turns (each gets a tick offset, dealt round-robin as the
    /// plugin first sees them at that rate), so a frame runs the model for about 1/n of them,
    /// not all or none. The accuracy cost at 2 is small: `sage eval --model-every 2` gives the
    /// shipped model 9.08 cm MPJPE on the CMU test split against 9.05 at every tick.
    pub model_every: u32,
    /// Seconds over which a change of this avatar's model (inserting, replacing or removing its
    /// [`crate::AvatarModel`], e.g. `cpu-64` near and `tiny` far) blends from the old model's
    /// pose into the new one's. The stream keeps its tracker window, so the new model's first
    /// step already sees the real motion; the difference between the two models' poses at the
    /// switch is carried as a per-joint rotation offset that eases to zero over this time
    /// (inertialization), so the shown pose does not jump. Default 0.3 s; 0 switches at once.
    pub model_blend: f32,
}

/// The per-hand tracking-loss policy: the body keeps going on the head and the other hand.
///
/// A lost hand is fed to the model extrapolated from its last velocity for
/// `extrapolate_for` seconds, then eased over `relax_for` seconds to a relaxed place beside the
/// hip, relative to the head (the neutral pose's wrist, turned with the head's yaw, scaled to
/// the user). That arm's IK weight eases to 0 over `ease_out` seconds (the model's own arm is
/// shown); when the hand returns, both the model's input and the IK weight ease back over
/// `ease_in` seconds.
#[derive(Clone, Copy, Debug, PartialEq, Reflect, Serialize, Deserialize)]
#[reflect(Debug, PartialEq, Default, Clone)]
#[serde(default)]
pub struct HandLoss {
    /// Seconds of extrapolation from the last velocity.
    pub extrapolate_for: f32,
    /// Seconds of the ease to the relaxed place.
    pub relax_for: f32,
    /// Seconds for the arm's IK weight to go to 0 after a loss.
    pub ease_out: f32,
    /// Seconds for the input and IK weight to come back after the hand returns.
    pub ease_in: f32,
}

impl Default for HandLoss {
    fn default() -> Self {
        Self {
            extrapolate_for: 0.15,
            relax_for: 0.6,
            ease_out: 0.3,
            ease_in: 0.3,
        }
    }
}

/// The ground an avatar's feet stand on in the solve stage (a component on the avatar; without
/// it, a flat floor at [`SageAvatar::floor_height`]).
///
/// To use the game's physics, update it every frame in a system ordered
/// `.before(SageSystems::Solve)`: cast a ray down under each foot of the avatar's last
/// [`BodyPose`] (`pose.positions[Joint::LeftFoot as usize]`, …) and write one
/// [`sage_body::ground::GroundPiece`] per hit (a small square around the hit point with the
/// hit's normal) into `SolveGround::Planes`; or give an `Arc` of your own
/// [`sage_body::ground::Ground`] implementation.
///
/// Reflected as an opaque value (its pieces and trait objects are not reflected fields).
#[derive(Component, Clone, Reflect)]
#[reflect(opaque)]
#[reflect(Component, Debug, Clone)]
pub enum SolveGround {
    /// Planar pieces over a base floor.
    Planes(sage_body::ground::PlanarGround),
    /// Any ground.
    Custom(Arc<dyn sage_body::ground::Ground + Send + Sync>),
}

impl std::fmt::Debug for SolveGround {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Planes(p) => write!(f, "Planes({} pieces)", p.pieces.len()),
            Self::Custom(_) => write!(f, "Custom"),
        }
    }
}

impl sage_body::ground::Ground for SolveGround {
    fn sample(&self, x: f32, z: f32) -> sage_body::ground::GroundSample {
        match self {
            Self::Planes(p) => p.sample(x, z),
            Self::Custom(g) => g.sample(x, z),
        }
    }
}

impl Default for SageAvatar {
    fn default() -> Self {
        Self {
            seed: 10,
            use_refiner: true,
            interpolate: true,
            head_height: HeadHeight::default(),
            floor_height: 0.0,
            lost_after: 0.25,
            frozen_after: 1.0,
            hold_for: 0.5,
            ease_for: 1.0,
            rig: mannequin_skeleton(),
            solve: SolveSettings::game(),
            hand_loss: HandLoss::default(),
            feet: sage_solve::FootClearance {
                toe: crate::mannequin::TOE_CLEARANCE,
                ankle: crate::mannequin::ANKLE_CLEARANCE,
            },
            missing_joints: [false; NUM_JOINTS],
            teleport_distance: 0.5,
            model_every: 1,
            model_blend: 0.3,
        }
    }
}

impl SageAvatar {
    /// The rig's rest head-joint height above its soles (rig units).
    pub fn rig_head_height(&self) -> f32 {
        self.rig.head_height() + self.feet.toe
    }
    /// Sets the seed.
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }
    /// Sets the head-height policy.
    pub fn with_head_height(mut self, h: HeadHeight) -> Self {
        self.head_height = h;
        self
    }
    /// Runs the model on every `n`-th tick only (level of detail; see
    /// [`SageAvatar::model_every`]).
    pub fn with_model_every(mut self, n: u32) -> Self {
        self.model_every = n.max(1);
        self
    }

    /// Sets the blend time of a model switch ([`SageAvatar::model_blend`]).
    pub fn with_model_blend(mut self, seconds: f32) -> Self {
        self.model_blend = seconds.max(0.0);
        self
    }

    /// Turns interpolation between model steps on or off.
    pub fn with_interpolation(mut self, on: bool) -> Self {
        self.interpolate = on;
        self
    }
    /// Turns the refiner on or off.
    pub fn with_refiner(mut self, on: bool) -> Self {
        self.use_refiner = on;
        self
    }
    /// Sets the floor height.
    pub fn with_floor(mut self, y: f32) -> Self {
        self.floor_height = y;
        self
    }
    /// Sets the solve stage's settings ([`SolveSettings::off`] turns it off).
    pub fn with_solve(mut self, solve: SolveSettings) -> Self {
        self.solve = solve;
        self
    }
}

/// What the avatar's pose currently is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Default, Clone)]
pub enum PoseSource {
    /// No estimate yet (the rest pose).
    #[default]
    Rest,
    /// The model's estimate.
    Estimated,
    /// Tracking is lost: holding the last estimate.
    Holding,
    /// Tracking is lost: easing to (or at) the neutral pose; the value is the ease's progress 0–1.
    Neutral(f32),
}

/// The latest pose of an avatar, for game logic. Updated at the model's rate.
///
/// Read joints by name: `pose.position(Joint::LeftWrist)`, `pose.rotation(Joint::Head)`; the
/// arrays are in SMPL order (`Joint::index`).
#[derive(Component, Clone, Debug, Reflect)]
#[reflect(Component, Debug, Default, Clone)]
pub struct BodyPose {
    /// Model step (tick) of the estimate.
    pub tick: u64,
    /// Time of that step (the plugin's clock, [`crate::SageTime`], seconds).
    pub time: f64,
    /// Where the pose comes from.
    pub source: PoseSource,
    /// Local rotations of the 22 SMPL joints; joint 0 is the pelvis's global orientation in the
    /// Bevy frame.
    pub local_rotations: [Quat; NUM_JOINTS],
    /// Global joint orientations, Bevy world frame.
    pub global_rotations: [Quat; NUM_JOINTS],
    /// Joint positions on the avatar's rig (scaled to the user), Bevy world frame.
    pub positions: [Vec3; NUM_JOINTS],
    /// The model's pose before the solve stage (local rotations as above): what
    /// `local_rotations` would be with [`SolveSettings::off`].
    pub raw_local_rotations: [Quat; NUM_JOINTS],
    /// Joint positions of the model's pose before the solve stage.
    pub raw_positions: [Vec3; NUM_JOINTS],
    /// Whether the solve stage has the left and right foot in contact (planted).
    pub foot_contact: [bool; 2],
    /// How far the solve stage lowered the pelvis to keep planted feet in reach (metres; the
    /// head is that much below the head tracker).
    pub pelvis_drop: f32,
    /// The player's locomotion state the solve read from the trackers (standing, walking, …;
    /// `sage_solve::locomotion`). [`Locomotion::Walking`] when the locomotion state is off.
    #[reflect(remote = crate::reflect::LocomotionReflect)]
    pub locomotion: Locomotion,
    /// The model's raw output of this step (model frame, canonical 6D), if it came from the model.
    /// Not a reflected field (a pose rebuilt from reflected data has `None` here).
    #[reflect(ignore)]
    pub estimate: Option<sage_model::PoseEstimate>,
}

impl BodyPose {
    /// The pose in 144 bytes for replicating it to other players
    /// ([`sage_body::PackedPose`]: local rotations within 1.5·10⁻⁴ rad, the pelvis exact). A
    /// receiver unpacks it and runs forward kinematics on its copy of the avatar's rig
    /// (`sage_body::forward_kinematics(&rig.scaled(scale), &rotations, pelvis)`).
    pub fn packed(&self) -> sage_body::PackedPose {
        sage_body::PackedPose::pack(&self.local_rotations, self.positions[0])
    }
    /// World position of a joint.
    pub fn position(&self, joint: Joint) -> Vec3 {
        self.positions[joint.index()]
    }
    /// Global rotation of a joint.
    pub fn rotation(&self, joint: Joint) -> Quat {
        self.global_rotations[joint.index()]
    }
}

impl Default for BodyPose {
    fn default() -> Self {
        Self {
            tick: 0,
            time: 0.0,
            source: PoseSource::Rest,
            local_rotations: [Quat::IDENTITY; NUM_JOINTS],
            global_rotations: [Quat::IDENTITY; NUM_JOINTS],
            positions: [Vec3::ZERO; NUM_JOINTS],
            raw_local_rotations: [Quat::IDENTITY; NUM_JOINTS],
            raw_positions: [Vec3::ZERO; NUM_JOINTS],
            foot_contact: [false; 2],
            pelvis_drop: 0.0,
            locomotion: Locomotion::Standing,
            estimate: None,
        }
    }
}

/// One of an avatar's 22 driven joints (entity named by its SMPL joint name).
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq, Reflect)]
#[reflect(Component, Debug, PartialEq, Clone)]
pub struct AvatarJoint {
    /// The avatar.
    pub avatar: Entity,
    /// Which SMPL joint (`joint.index()` indexes [`BodyPose`]'s arrays).
    #[reflect(remote = JointReflect)]
    pub joint: Joint,
}

/// Tracking status of an avatar.
#[derive(Clone, Copy, Debug, Default, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Default, Clone)]
pub enum TrackingStatus {
    /// Waiting for all three trackers.
    #[default]
    Waiting,
    /// All three tracked.
    Tracking,
    /// At least one tracker lost since `since`.
    Lost {
        /// When tracking was lost (the plugin's clock).
        since: f64,
    },
}

/// The model an avatar's stream runs on.
#[derive(Clone, Debug)]
pub(crate) struct RunsOn {
    /// The engine (held, so its address cannot be reused by another one while compared).
    pub engine: std::sync::Arc<sage_model::Engine>,
    /// `Some(n)`: the shared [`crate::SageModel`] as of its n-th insertion or change; `None`:
    /// the avatar's own [`crate::AvatarModel`].
    pub shared: Option<u64>,
}

/// The blend of a switch between two models (see [`SageAvatar::model_blend`]).
#[derive(Clone, Debug, Default)]
pub(crate) struct ModelBlend {
    /// The model's pose (local rotations, Bevy; offset applied) at the newest step and at the
    /// one before.
    pub last: Option<[Quat; NUM_JOINTS]>,
    /// See `last`.
    pub before: Option<[Quat; NUM_JOINTS]>,
    /// A switch happened: the next step measures the offset.
    pub pending: bool,
    /// The blend under way: the step time it started and the offset (old · new⁻¹ per joint).
    pub offset: Option<(f64, [Quat; NUM_JOINTS])>,
}

impl ModelBlend {
    /// Applies the blend to a new step's model pose `local` at `time`, and keeps the result as
    /// the newest pose.
    pub fn apply(&mut self, local: &mut [Quat; NUM_JOINTS], time: f64, seconds: f32) {
        if std::mem::take(&mut self.pending)
            && seconds > 0.0
            && seconds.is_finite()
            && let Some(last) = self.last
        {
            // the old model's pose carried one step on at its last velocity (so the shown pose
            // does not stand still for a step), then the new pose offset to meet it
            let mut offset = [Quat::IDENTITY; NUM_JOINTS];
            for j in 0..NUM_JOINTS {
                let carried = match self.before {
                    Some(b) => (last[j] * b[j].inverse()).normalize() * last[j],
                    None => last[j],
                };
                offset[j] = (carried * local[j].inverse()).normalize();
            }
            self.offset = Some((time, offset));
        }
        if let Some((since, offset)) = self.offset {
            let u = ((time - since) as f32 / seconds).clamp(0.0, 1.0);
            let u = u * u * (3.0 - 2.0 * u);
            if u >= 1.0 {
                self.offset = None;
            } else {
                for j in 0..NUM_JOINTS {
                    local[j] = (offset[j].slerp(Quat::IDENTITY, u) * local[j]).normalize();
                }
            }
        }
        self.before = self.last.replace(*local);
    }
}

/// A timed display pose: pelvis position (world) and local rotations (joint 0 global, Bevy).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct TimedPose {
    pub time: f64,
    pub pelvis: Vec3,
    pub local: [Quat; NUM_JOINTS],
}

/// Per-avatar runtime state kept by the plugin (required by [`SageAvatar`]). Read-only from
/// outside: [`Self::status`], [`Self::user_head_height`], [`Self::steps`], [`Self::skipped`],
/// [`Self::hand_weights`], [`Self::hands_lost`], [`Self::input_scale`]. Its internal buffers are
/// not reflected fields.
#[derive(Component, Clone, Debug, Default, Reflect)]
#[reflect(Component, Debug, Default, Clone)]
pub struct AvatarRuntime {
    #[reflect(ignore)]
    pub(crate) stream: Option<StreamState>,
    /// Level of detail: `(model_every, offset)`, the tick offset at which this avatar steps when
    /// [`SageAvatar::model_every`] > 1, dealt round-robin among the avatars at the same rate the
    /// first time the plugin sees it at that rate.
    #[reflect(ignore)]
    pub(crate) lod_phase: Option<(u32, u32)>,
    /// Time of model step 0 of the current stream.
    #[reflect(ignore)]
    pub(crate) t0: Option<f64>,
    /// The next model step to run.
    #[reflect(ignore)]
    pub(crate) next_tick: u64,
    /// Tracking status.
    pub(crate) status: TrackingStatus,
    /// The user's head-joint height above the floor once known (metres).
    pub(crate) user_head_height: Option<f32>,
    #[reflect(ignore)]
    pub(crate) calibrating: Option<(f64, Vec<f32>)>,
    #[reflect(ignore)]
    pub(crate) history: VecDeque<TimedPose>,
    /// The pose being held when tracking was lost.
    #[reflect(ignore)]
    pub(crate) held: Option<TimedPose>,
    /// The pose shown last frame.
    #[reflect(ignore)]
    pub(crate) last_shown: Option<TimedPose>,
    /// This frame's wrist goals of the display pass (world position, IK weight), for a
    /// character's own arms.
    #[reflect(ignore)]
    pub(crate) display_wrists: [Option<(Vec3, f32)>; 2],
    /// Incremented at every stream restart (results of an older stream are dropped).
    #[reflect(ignore)]
    pub(crate) generation: u64,
    /// Model steps run for this avatar.
    pub(crate) steps: u64,
    /// Model steps skipped to catch up after a hitch.
    pub(crate) skipped: u64,
    /// The solve stage's state (contacts, locks, filters).
    #[reflect(ignore)]
    pub(crate) solver: Solver,
    /// Time of the last solved step.
    #[reflect(ignore)]
    pub(crate) last_solve: Option<f64>,
    /// Per-hand tracking (left, right).
    #[reflect(ignore)]
    pub(crate) hands: [HandTrack; 2],
    /// Trackers reported lost (by role index) and not yet back.
    #[reflect(ignore)]
    pub(crate) reported: [bool; 3],
    /// The head pose fed to the last model step (world), for jump detection.
    #[reflect(ignore)]
    pub(crate) last_head: Option<Vec3>,
    /// The model the stream runs on: a change of the shared [`crate::SageModel`] restarts the
    /// stream, a change to or from an avatar's own [`crate::AvatarModel`] blends.
    #[reflect(ignore)]
    pub(crate) engine: Option<RunsOn>,
    /// The blend of a model switch in progress.
    #[reflect(ignore)]
    pub(crate) blend: ModelBlend,
    /// How far behind the frame the interpolated pose is shown (seconds) and the frame time it
    /// was last set at: eases toward `model_every` model steps.
    #[reflect(ignore)]
    pub(crate) display_delay: Option<(f64, f64)>,
}

impl AvatarRuntime {
    /// Tracking status.
    pub fn status(&self) -> TrackingStatus {
        self.status
    }
    /// The user's head-joint height above the floor once known (calibrated or given), metres.
    pub fn user_head_height(&self) -> Option<f32> {
        self.user_head_height
    }
    /// Model steps run for this avatar.
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// Model steps skipped to catch up after hitches.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
    /// The avatar's scale relative to its rig's rest size (the user's head height over the
    /// rig's; 1 until calibrated).
    pub fn avatar_scale(&self, avatar: &SageAvatar) -> f32 {
        crate::systems::avatar_scale(avatar, self)
    }
}

impl AvatarRuntime {
    /// Moves everything this avatar remembers in world coordinates with its tracking origin
    /// (`p ↦ rotation · p + translation`); `floor` and the input scale give the model frame.
    pub(crate) fn move_origin(&mut self, rotation: Quat, translation: Vec3, floor: f32) {
        let mv = |p: Vec3| rotation * p + translation;
        for pose in self
            .history
            .iter_mut()
            .chain(self.held.as_mut())
            .chain(self.last_shown.as_mut())
        {
            pose.pelvis = mv(pose.pelvis);
            pose.local[0] = (rotation * pose.local[0]).normalize();
        }
        for h in &mut self.hands {
            for (_, p, q) in h.last.iter_mut().flatten() {
                *p = mv(*p);
                *q = (rotation * *q).normalize();
            }
            if let Some((_, (p, q), _)) = &mut h.back {
                *p = mv(*p);
                *q = (rotation * *q).normalize();
            }
        }
        if let Some(h) = &mut self.last_head {
            *h = mv(*h);
        }
        self.solver.move_origin(rotation, translation);
        let scale = self.input_scale();
        if let Some(s) = &mut self.stream {
            // model frame: positions are `F (p − floor·Y) · scale`
            let f = sage_body::frames::BEVY_TO_MODEL;
            let r_m = (f * rotation * f.conjugate()).normalize();
            let up = Vec3::Y * floor;
            let t_m = sage_body::bevy_to_model_pos(translation + rotation * up - up) * scale;
            s.move_origin(r_m, t_m);
        }
    }
}

impl AvatarRuntime {
    /// The arms' IK weights now (left, right): 1 while tracked, easing to 0 while a hand is
    /// lost (see [`HandLoss`]).
    pub fn hand_weights(&self, now: f64, p: &HandLoss) -> [f32; 2] {
        [self.hands[0].weight(now, p), self.hands[1].weight(now, p)]
    }
    /// Whether each hand (left, right) is lost now.
    pub fn hands_lost(&self) -> [bool; 2] {
        [self.hands[0].lost.is_some(), self.hands[1].lost.is_some()]
    }
}

/// Tracking of one hand (see [`HandLoss`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct HandTrack {
    /// When the hand was lost (while lost), and its IK weight then.
    pub lost: Option<(f64, f32)>,
    /// When it came back (while easing back), the pose fed to the model then, and the weight.
    pub back: Option<(f64, (Vec3, Quat), f32)>,
    /// The last two real poses fed to the model: `(time, position, rotation)`.
    pub last: [Option<(f64, Vec3, Quat)>; 2],
}

impl HandTrack {
    /// The arm's IK weight at `t`.
    pub fn weight(&self, t: f64, p: &HandLoss) -> f32 {
        let ss = |u: f32| {
            let u = u.clamp(0.0, 1.0);
            u * u * (3.0 - 2.0 * u)
        };
        if let Some((since, w0)) = self.lost {
            w0 * (1.0 - ss((t - since) as f32 / p.ease_out.max(1e-3)))
        } else if let Some((since, _, w0)) = self.back {
            w0 + (1.0 - w0) * ss((t - since) as f32 / p.ease_in.max(1e-3))
        } else {
            1.0
        }
    }

    /// Remembers a real pose fed to the model.
    pub fn push(&mut self, t: f64, pos: Vec3, rot: Quat) {
        if self.last[1].is_none_or(|l| t > l.0) {
            self.last = [self.last[1], Some((t, pos, rot))];
        }
    }

    /// The pose to feed the model at `t` while lost: the last pose extrapolated, then eased to
    /// `relaxed`.
    pub fn synthesize(&self, t: f64, relaxed: (Vec3, Quat), p: &HandLoss) -> (Vec3, Quat) {
        let Some((t1, p1, q1)) = self.last[1] else {
            return relaxed;
        };
        let vel = match self.last[0] {
            Some((t0, p0, _)) if t1 > t0 => ((p1 - p0) / (t1 - t0) as f32).clamp_length_max(3.0),
            _ => Vec3::ZERO,
        };
        // the relaxing starts from when the hand was declared lost (or its last sample)
        let since = self.lost.map_or(t1, |l| l.0);
        let e = (t - since).max(0.0) as f32;
        let extrap = p1 + vel * ((t - t1).max(0.0) as f32).min(p.extrapolate_for);
        let u = ((e - p.extrapolate_for) / p.relax_for.max(1e-3)).clamp(0.0, 1.0);
        let u = u * u * (3.0 - 2.0 * u);
        (
            extrap.lerp(relaxed.0, u),
            q1.normalize().slerp(relaxed.1, u).normalize(),
        )
    }
}

impl AvatarRuntime {
    /// Tracker position scale into the model: model head height / user head height.
    pub fn input_scale(&self) -> f32 {
        self.user_head_height
            .map_or(1.0, |h| crate::model_head_height() / h)
    }
}

/// A neutral standing pose (arms hanging), local rotations with an upright pelvis facing `yaw`
/// (Bevy frame, about +Y).
pub fn neutral_pose(yaw: Quat) -> [Quat; NUM_JOINTS] {
    let mut q = [Quat::IDENTITY; NUM_JOINTS];
    q[Joint::Pelvis.index()] = yaw;
    // shoulders down by ~75° (left arm along +X rotates about +Z by −75°)
    q[Joint::LeftShoulder.index()] = Quat::from_rotation_z(-1.3);
    q[Joint::RightShoulder.index()] = Quat::from_rotation_z(1.3);
    q[Joint::LeftElbow.index()] = Quat::from_rotation_y(-0.15);
    q[Joint::RightElbow.index()] = Quat::from_rotation_y(0.15);
    q
}

/// The entities of a spawned avatar.
#[derive(Clone, Debug)]
pub struct AvatarEntities {
    /// The avatar (root) entity.
    pub root: Entity,
    /// The 22 driven joints, by SMPL index.
    pub joints: [Entity; NUM_JOINTS],
    /// The mannequin's extra hand and finger joints (fixed children of the wrists), in skin
    /// order 22–53.
    pub extra_joints: Vec<Entity>,
}

/// Every joint of an avatar's rig in skin order (22 SMPL joints, then any extra fixed joints).
#[derive(Component, Clone, Debug, Reflect)]
#[reflect(Component, Debug, Clone)]
pub struct AvatarSkeleton {
    /// Joint entities.
    pub joints: Vec<Entity>,
}

/// Spawns avatars: `commands.spawn_sage_avatar(SageAvatar::default())`.
pub trait SpawnSageAvatar {
    /// Spawns the avatar entity and its skeleton: 22 joint entities named by SMPL joint with the
    /// rig's rest offsets (the mannequin's by default) plus, for the mannequin rig, its 32 hand
    /// and finger joints as fixed children. With the `mannequin` feature, `SageMannequin`
    /// binds the skinned mesh to them once the glTF has loaded.
    fn spawn_sage_avatar(&mut self, avatar: SageAvatar) -> AvatarEntities;
}

impl SpawnSageAvatar for Commands<'_, '_> {
    fn spawn_sage_avatar(&mut self, avatar: SageAvatar) -> AvatarEntities {
        let mannequin_rig = avatar.rig == mannequin_skeleton();
        let rig = avatar.rig.clone();
        let root = self.spawn((avatar, Name::new("sage avatar"))).id();
        let mut joints = [Entity::PLACEHOLDER; NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            let parent = sage_body::skeleton::PARENTS[j].map_or(root, |p| joints[p]);
            let t = if j == 0 {
                Vec3::from_array(MANNEQUIN_JOINTS[0].2)
            } else {
                rig.offsets[j]
            };
            joints[j] = self
                .spawn((
                    Name::new(JOINT_NAMES[j]),
                    AvatarJoint {
                        avatar: root,
                        joint: Joint::ALL[j],
                    },
                    Transform::from_translation(t),
                    ChildOf(parent),
                ))
                .id();
        }
        let mut extra_joints = Vec::new();
        if mannequin_rig {
            let mut all: Vec<Entity> = joints.to_vec();
            for (name, parent, t) in MANNEQUIN_JOINTS.iter().skip(NUM_JOINTS) {
                let p = all[parent.expect("hand joints have parents")];
                let e = self
                    .spawn((
                        Name::new(*name),
                        Transform::from_translation(Vec3::from_array(*t)),
                        ChildOf(p),
                    ))
                    .id();
                all.push(e);
                extra_joints.push(e);
            }
        }
        let mut all = joints.to_vec();
        all.extend(&extra_joints);
        let mut e = self.entity(root);
        e.insert(AvatarSkeleton { joints: all });
        #[cfg(feature = "mannequin")]
        if mannequin_rig {
            e.insert(crate::SageMannequin::default());
        }
        #[cfg(feature = "render")]
        e.insert(Visibility::default());
        AvatarEntities {
            root,
            joints,
            extra_joints,
        }
    }
}

#[cfg(test)]
mod blend_tests {
    use super::*;

    /// Every joint turned by `a` radians about X.
    fn pose(a: f32) -> [Quat; NUM_JOINTS] {
        [Quat::from_rotation_x(a); NUM_JOINTS]
    }

    /// Well conditioned for small angles (`angle_between` goes through `acos`).
    fn angle(p: Quat, q: Quat) -> f32 {
        2.0 * (p.inverse() * q).xyz().length().min(1.0).asin()
    }

    /// The step after a switch shows the old pose carried on at its velocity (no jump, no
    /// standstill); the offset then eases out and is gone after the blend time; with no
    /// switch, or a blend of 0, poses pass through unchanged.
    #[test]
    fn a_switch_starts_where_the_old_model_was_heading_and_eases_out() {
        let dt = 1.0 / 60.0;
        let mut b = ModelBlend::default();
        // the old model turning 0.01 rad per step
        for k in 0..3 {
            let mut p = pose(0.01 * k as f32);
            b.apply(&mut p, k as f64 * dt, 0.3);
            assert!(
                angle(p[5], pose(0.01 * k as f32)[5]) < 1e-6,
                "no switch: unchanged"
            );
        }
        // switch at step 3: the new model's pose is 0.5 rad away
        b.pending = true;
        let mut p = pose(0.5 + 0.03);
        b.apply(&mut p, 3.0 * dt, 0.3);
        assert!(
            angle(p[5], pose(0.03)[5]) < 1e-5,
            "{}",
            angle(p[5], pose(0.03)[5])
        );
        // mid-blend: between the two
        let mut p = pose(0.5 + 0.12);
        b.apply(&mut p, 12.0 * dt, 0.3);
        let (to_old, to_new) = (angle(p[5], pose(0.12)[5]), angle(p[5], pose(0.62)[5]));
        assert!(to_old > 0.05 && to_new > 0.05, "{to_old} {to_new}");
        // after the blend time: the new pose as it is
        let mut p = pose(0.5 + 0.25);
        b.apply(&mut p, 3.0 * dt + 0.3, 0.3);
        assert!(angle(p[5], pose(0.75)[5]) < 1e-6);
        assert!(b.offset.is_none());
        // a blend of 0: the switch shows the new pose at once
        let mut b = ModelBlend::default();
        b.apply(&mut pose(0.0), 0.0, 0.0);
        b.pending = true;
        let mut p = pose(0.5);
        b.apply(&mut p, dt, 0.0);
        assert!(angle(p[5], pose(0.5)[5]) < 1e-6);
    }
}
