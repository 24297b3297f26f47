//! The avatar: settings ([`SageAvatar`]), the latest estimate ([`BodyPose`]), the joint entities
//! ([`AvatarJoint`]) and the spawn helper ([`SpawnSageAvatar`]).

use crate::mannequin::{MANNEQUIN_JOINTS, mannequin_skeleton};
use bevy::prelude::*;
use sage_body::skeleton::JOINT_NAMES;
use sage_body::{NUM_JOINTS, Skeleton};
use sage_model::StreamState;
use std::collections::VecDeque;

/// How the user's size is known.
#[derive(Clone, Copy, Debug, PartialEq)]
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
#[derive(Component, Clone, Debug)]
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
    pub rig: Skeleton,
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
        }
    }
}

impl SageAvatar {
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
}

/// What the avatar's pose currently is.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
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
#[derive(Component, Clone, Debug)]
pub struct BodyPose {
    /// Model step (tick) of the estimate.
    pub tick: u64,
    /// Time of that step (virtual clock, seconds).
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
    /// The model's raw output of this step (model frame, canonical 6D), if it came from the model.
    pub estimate: Option<sage_model::PoseEstimate>,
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
            estimate: None,
        }
    }
}

/// One of an avatar's 22 driven joints (entity named by its SMPL joint name).
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq)]
pub struct AvatarJoint {
    /// The avatar.
    pub avatar: Entity,
    /// SMPL joint index 0–21.
    pub joint: usize,
}

/// Tracking status of an avatar.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum TrackingStatus {
    /// Waiting for all three trackers.
    #[default]
    Waiting,
    /// All three tracked.
    Tracking,
    /// At least one tracker lost since `since`.
    Lost {
        /// When tracking was lost (virtual clock).
        since: f64,
    },
}

/// A timed display pose: pelvis position (world) and local rotations (joint 0 global, Bevy).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct TimedPose {
    pub time: f64,
    pub pelvis: Vec3,
    pub local: [Quat; NUM_JOINTS],
}

/// Per-avatar runtime state kept by the plugin.
#[derive(Component, Clone, Debug, Default)]
pub struct AvatarRuntime {
    pub(crate) stream: Option<StreamState>,
    /// Time of model step 0 of the current stream.
    pub(crate) t0: Option<f64>,
    /// The next model step to run.
    pub(crate) next_tick: u64,
    /// Tracking status.
    pub status: TrackingStatus,
    /// The user's head-joint height above the floor once known (metres).
    pub user_head_height: Option<f32>,
    pub(crate) calibrating: Option<(f64, Vec<f32>)>,
    pub(crate) history: VecDeque<TimedPose>,
    /// The pose being held when tracking was lost.
    pub(crate) held: Option<TimedPose>,
    /// The pose shown last frame.
    pub(crate) last_shown: Option<TimedPose>,
    /// Incremented at every stream restart (results of an older stream are dropped).
    pub(crate) generation: u64,
    /// Model steps run for this avatar.
    pub steps: u64,
    /// Model steps skipped to catch up after a hitch.
    pub skipped: u64,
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
    q[0] = yaw;
    // shoulders down by ~75° (left arm along +X rotates about +Z by −75°)
    q[16] = Quat::from_rotation_z(-1.3);
    q[17] = Quat::from_rotation_z(1.3);
    q[18] = Quat::from_rotation_y(-0.15);
    q[19] = Quat::from_rotation_y(0.15);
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
#[derive(Component, Clone, Debug)]
pub struct AvatarSkeleton {
    /// Joint entities.
    pub joints: Vec<Entity>,
}

/// Spawns avatars: `commands.spawn_sage_avatar(SageAvatar::default())`.
pub trait SpawnSageAvatar {
    /// Spawns the avatar entity and its skeleton: 22 joint entities named by SMPL joint with the
    /// rig's rest offsets (the mannequin's by default) plus, for the mannequin rig, its 32 hand
    /// and finger joints as fixed children. With the `mannequin` feature, [`crate::SageMannequin`]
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
                        joint: j,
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
