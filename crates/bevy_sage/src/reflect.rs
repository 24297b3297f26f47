//! Reflection of the settings types that live in the Bevy-free crates below the plugin
//! (`sage_body`, `sage_solve`), and the registration of every public plugin type.
//!
//! Those crates do not depend on Bevy, so their types cannot derive `Reflect`; the plugin's
//! components reflect them through *remote* wrappers instead (`#[reflect(remote = …)]` on the
//! field), which mirror their fields one to one (the compiler checks the mirror: a field added
//! to the remote type and not here fails to build). An inspector therefore sees and edits
//! `SageAvatar::solve.contact.on_height` like any other field.

use bevy::prelude::*;
use bevy::reflect::reflect_remote;
use sage_body::contact::{ContactThresholds, LockParams};
use sage_body::filter::OneEuroParams;
use sage_body::ik::TwoBoneSettings;
use sage_body::{Joint, Skeleton};
use sage_motion::recording::PoseKind;
use sage_solve::{FootClearance, Locomotion, LocomotionSettings, SolveSettings};

/// Reflection of [`sage_body::ik::TwoBoneSettings`].
#[reflect_remote(TwoBoneSettings)]
#[derive(Clone, Copy, Debug, PartialEq)]
#[reflect(Debug, PartialEq, Clone)]
pub struct TwoBoneSettingsReflect {
    /// See [`TwoBoneSettings::soft`].
    pub soft: f32,
}

/// Reflection of [`sage_body::contact::ContactThresholds`].
#[reflect_remote(ContactThresholds)]
#[derive(Clone, Copy, Debug, PartialEq)]
#[reflect(Debug, PartialEq, Clone)]
pub struct ContactThresholdsReflect {
    /// See [`ContactThresholds::on_height`].
    pub on_height: f32,
    /// See [`ContactThresholds::off_height`].
    pub off_height: f32,
    /// See [`ContactThresholds::on_speed`].
    pub on_speed: f32,
    /// See [`ContactThresholds::off_speed`].
    pub off_speed: f32,
}

/// Reflection of [`sage_body::contact::LockParams`].
#[reflect_remote(LockParams)]
#[derive(Clone, Copy, Debug, PartialEq)]
#[reflect(Debug, PartialEq, Clone)]
pub struct LockParamsReflect {
    /// See [`LockParams::ease_in`].
    pub ease_in: f32,
    /// See [`LockParams::ease_out`].
    pub ease_out: f32,
    /// See [`LockParams::max_drift`].
    pub max_drift: f32,
    /// See [`LockParams::drift_ease_out`].
    pub drift_ease_out: f32,
}

/// Reflection of [`sage_body::filter::OneEuroParams`].
#[reflect_remote(OneEuroParams)]
#[derive(Clone, Copy, Debug, PartialEq)]
#[reflect(Debug, PartialEq, Clone)]
pub struct OneEuroParamsReflect {
    /// See [`OneEuroParams::min_cutoff`].
    pub min_cutoff: f32,
    /// See [`OneEuroParams::beta`].
    pub beta: f32,
    /// See [`OneEuroParams::d_cutoff`].
    pub d_cutoff: f32,
}

/// Reflection of an optional [`OneEuroParams`] (the solve's output filter).
#[reflect_remote(Option<OneEuroParams>)]
#[derive(Clone, Copy, Debug, PartialEq)]
#[reflect(Debug, PartialEq, Clone)]
pub enum OneEuroOptionReflect {
    /// Off.
    None,
    /// On, with these parameters.
    Some(#[reflect(remote = OneEuroParamsReflect)] OneEuroParams),
}

/// Reflection of [`sage_solve::LocomotionSettings`].
#[reflect_remote(LocomotionSettings)]
#[derive(Clone, Copy, Debug, PartialEq)]
#[reflect(Debug, PartialEq, Clone)]
pub struct LocomotionSettingsReflect {
    /// See [`LocomotionSettings::enabled`].
    pub enabled: bool,
    /// See [`LocomotionSettings::phase_steps`].
    pub phase_steps: bool,
    /// See [`LocomotionSettings::phase_gait`].
    pub phase_gait: bool,
    /// See [`LocomotionSettings::leg_warp`].
    pub leg_warp: bool,
    /// See [`LocomotionSettings::reach_contacts`].
    pub reach_contacts: bool,
    /// See [`LocomotionSettings::stride_warp`].
    pub stride_warp: bool,
    /// See [`LocomotionSettings::max_stride_scale`].
    pub max_stride_scale: f32,
    /// See [`LocomotionSettings::stand_pelvis_drop`].
    pub stand_pelvis_drop: f32,
    /// See [`LocomotionSettings::walk_pelvis_drop`].
    pub walk_pelvis_drop: f32,
    /// See [`LocomotionSettings::walk_heel_raise`].
    pub walk_heel_raise: bool,
    /// See [`LocomotionSettings::walk_ground_drag`].
    pub walk_ground_drag: bool,
    /// See [`LocomotionSettings::reach_prominence`].
    pub reach_prominence: f32,
    /// See [`LocomotionSettings::walk_ease_out`].
    pub walk_ease_out: f32,
    /// See [`LocomotionSettings::walk_max_drift`].
    pub walk_max_drift: f32,
    /// See [`LocomotionSettings::walk_drift_ease`].
    pub walk_drift_ease: f32,
    /// See [`LocomotionSettings::warp_max_delay`].
    pub warp_max_delay: f32,
    /// See [`LocomotionSettings::warp_rate`].
    pub warp_rate: f32,
    /// See [`LocomotionSettings::footfall_delay`].
    pub footfall_delay: f32,
    /// See [`LocomotionSettings::heel_raise`].
    pub heel_raise: f32,
    /// See [`LocomotionSettings::gait_heel_raise`].
    pub gait_heel_raise: f32,
    /// See [`LocomotionSettings::heel_band`].
    pub heel_band: f32,
    /// See [`LocomotionSettings::heel_first`].
    pub heel_first: bool,
    /// See [`LocomotionSettings::heel_speed`].
    pub heel_speed: f32,
    /// See [`LocomotionSettings::plant_cold`].
    pub plant_cold: bool,
    /// See [`LocomotionSettings::pelvis_speed`].
    pub pelvis_speed: bool,
    /// See [`LocomotionSettings::window`].
    pub window: f32,
    /// See [`LocomotionSettings::walk_on`].
    pub walk_on: f32,
    /// See [`LocomotionSettings::walk_off`].
    pub walk_off: f32,
    /// See [`LocomotionSettings::walk_head`].
    pub walk_head: f32,
    /// See [`LocomotionSettings::run_on`].
    pub run_on: f32,
    /// See [`LocomotionSettings::shift_speed`].
    pub shift_speed: f32,
    /// See [`LocomotionSettings::walk_hold`].
    pub walk_hold: f32,
    /// See [`LocomotionSettings::cold_hold`].
    pub cold_hold: f32,
    /// See [`LocomotionSettings::fast_cold_hold`].
    pub fast_cold_hold: f32,
    /// See [`LocomotionSettings::fast_cold_speed`].
    pub fast_cold_speed: f32,
    /// See [`LocomotionSettings::stand_hold`].
    pub stand_hold: f32,
    /// See [`LocomotionSettings::stop_window`].
    pub stop_window: f32,
    /// See [`LocomotionSettings::stop_head`].
    pub stop_head: f32,
    /// See [`LocomotionSettings::turn_rate`].
    pub turn_rate: f32,
    /// See [`LocomotionSettings::crouch`].
    pub crouch: f32,
    /// See [`LocomotionSettings::airborne`].
    pub airborne: f32,
    /// See [`LocomotionSettings::support_margin`].
    pub support_margin: f32,
    /// See [`LocomotionSettings::max_lean`].
    pub max_lean: f32,
    /// See [`LocomotionSettings::still_lean`].
    pub still_lean: f32,
    /// See [`LocomotionSettings::lean_margin`].
    pub lean_margin: f32,
    /// See [`LocomotionSettings::lean_speed`].
    pub lean_speed: f32,
    /// See [`LocomotionSettings::still_lean_speed`].
    pub still_lean_speed: f32,
    /// See [`LocomotionSettings::turn_step`].
    pub turn_step: f32,
    /// See [`LocomotionSettings::max_stance`].
    pub max_stance: f32,
    /// See [`LocomotionSettings::far_model`].
    pub far_model: bool,
    /// See [`LocomotionSettings::step_time`].
    pub step_time: f32,
    /// See [`LocomotionSettings::step_height`].
    pub step_height: f32,
    /// See [`LocomotionSettings::bob_depth`].
    pub bob_depth: f32,
    /// See [`LocomotionSettings::glide_time`].
    pub glide_time: f32,
    /// See [`LocomotionSettings::toe_off_delay`].
    pub toe_off_delay: f32,
}

/// Reflection of [`sage_solve::Locomotion`].
#[reflect_remote(Locomotion)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
#[reflect(Debug, PartialEq, Hash, Clone, Default)]
#[allow(missing_docs)]
pub enum LocomotionReflect {
    #[default]
    Standing,
    ShiftingWeight,
    Walking,
    Running,
    TurningInPlace,
    Crouching,
    Airborne,
}

/// Reflection of [`sage_solve::SolveSettings`].
#[reflect_remote(SolveSettings)]
#[derive(Clone, Copy, Debug, PartialEq)]
#[reflect(Debug, PartialEq, Clone)]
pub struct SolveSettingsReflect {
    /// See [`SolveSettings::hands`].
    pub hands: bool,
    /// See [`SolveSettings::hand_weight`].
    pub hand_weight: f32,
    /// See [`SolveSettings::hand_rotation`].
    pub hand_rotation: bool,
    /// See [`SolveSettings::collar_assist`].
    pub collar_assist: bool,
    /// See [`SolveSettings::max_collar_angle`].
    pub max_collar_angle: f32,
    /// See [`SolveSettings::head_rotation`].
    pub head_rotation: bool,
    /// See [`SolveSettings::feet`].
    pub feet: bool,
    /// See [`SolveSettings::foot_weight`].
    pub foot_weight: f32,
    /// See [`SolveSettings::max_pelvis_drop`].
    pub max_pelvis_drop: f32,
    /// See [`SolveSettings::ground_feet`].
    pub ground_feet: bool,
    /// See [`SolveSettings::max_float`].
    pub max_float: f32,
    /// See [`SolveSettings::arm_ik`].
    #[reflect(remote = TwoBoneSettingsReflect)]
    pub arm_ik: TwoBoneSettings,
    /// See [`SolveSettings::leg_ik`].
    #[reflect(remote = TwoBoneSettingsReflect)]
    pub leg_ik: TwoBoneSettings,
    /// See [`SolveSettings::contact`].
    #[reflect(remote = ContactThresholdsReflect)]
    pub contact: ContactThresholds,
    /// See [`SolveSettings::lock`].
    #[reflect(remote = LockParamsReflect)]
    pub lock: LockParams,
    /// See [`SolveSettings::filter`].
    #[reflect(remote = OneEuroOptionReflect)]
    pub filter: Option<OneEuroParams>,
    /// See [`SolveSettings::locomotion`].
    #[reflect(remote = LocomotionSettingsReflect)]
    pub locomotion: LocomotionSettings,
}

/// Reflection of [`sage_solve::FootClearance`].
#[reflect_remote(FootClearance)]
#[derive(Clone, Copy, Debug, PartialEq)]
#[reflect(Debug, PartialEq, Clone)]
pub struct FootClearanceReflect {
    /// See [`FootClearance::toe`].
    pub toe: f32,
    /// See [`FootClearance::ankle`].
    pub ankle: f32,
}

/// Reflection of [`sage_body::Skeleton`] (a rig's rest offsets).
#[reflect_remote(Skeleton)]
#[derive(Clone, Debug, PartialEq)]
#[reflect(Debug, PartialEq, Clone)]
pub struct SkeletonReflect {
    /// See [`Skeleton::offsets`].
    pub offsets: [Vec3; sage_body::NUM_JOINTS],
}

/// Reflection of [`sage_body::Joint`] (the 22 SMPL joints, in SMPL order).
#[reflect_remote(Joint)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[reflect(Debug, PartialEq, Hash, Clone)]
#[allow(missing_docs)]
pub enum JointReflect {
    Pelvis,
    LeftHip,
    RightHip,
    Spine1,
    LeftKnee,
    RightKnee,
    Spine2,
    LeftAnkle,
    RightAnkle,
    Spine3,
    LeftFoot,
    RightFoot,
    Neck,
    LeftCollar,
    RightCollar,
    Head,
    LeftShoulder,
    RightShoulder,
    LeftElbow,
    RightElbow,
    LeftWrist,
    RightWrist,
}

/// Reflection of [`sage_motion::recording::PoseKind`].
#[reflect_remote(PoseKind)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[reflect(Debug, PartialEq, Clone)]
pub enum PoseKindReflect {
    /// See [`PoseKind::Joint`].
    Joint,
    /// See [`PoseKind::Device`].
    Device,
}

/// Registers every public component, resource, message and settings type of the plugin for
/// reflection (inspectors, scenes, `bevy_remote`).
pub(crate) fn register_types(app: &mut App) {
    use crate::*;
    app.register_type::<SageAvatar>()
        .register_type::<HeadHeight>()
        .register_type::<HandLoss>()
        .register_type::<SolveGround>()
        .register_type::<BodyPose>()
        .register_type::<PoseSource>()
        .register_type::<AvatarJoint>()
        .register_type::<AvatarRuntime>()
        .register_type::<TrackingStatus>()
        .register_type::<AvatarSkeleton>()
        .register_type::<Tracker>()
        .register_type::<TrackerRole>()
        .register_type::<TrackerOffset>()
        .register_type::<TrackerSource>()
        .register_type::<TrackerSamples>()
        .register_type::<TrackerRecorder>()
        .register_type::<RecordingPlayer>()
        .register_type::<SageModel>()
        .register_type::<AvatarModel>()
        .register_type::<SageSettings>()
        .register_type::<SageClock>()
        .register_type::<SageStats>()
        .register_type::<PoseEstimated>()
        .register_type::<TrackingLost>()
        .register_type::<TrackingRestored>()
        .register_type::<TrackingOriginMoved>()
        .register_type::<TeleportDetected>()
        .register_type::<CalibrationDone>()
        .register_type::<Recalibrate>()
        .register_type::<ModelLoadFailed>()
        .register_type::<crate::character::CharacterLoadFailed>()
        .register_type::<LoadFailure>()
        .register_type::<StartRecording>()
        .register_type::<StopRecording>()
        .register_type::<RecordingSaved>()
        .register_type::<character::SageCharacter>()
        .register_type::<character::SageFirstPerson>()
        .register_type::<SolveSettingsReflect>()
        .register_type::<SkeletonReflect>()
        .register_type::<FootClearanceReflect>()
        .register_type::<JointReflect>()
        .register_type::<LocomotionReflect>()
        .register_type::<LocomotionSettingsReflect>()
        .register_type::<PoseKindReflect>();
}
