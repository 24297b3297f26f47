//! # bevy_sage
//!
//! A Bevy plugin that gives a VR player a full body from the three poses a headset tracks (head,
//! left hand, right hand), with SAGE ("Stratified Avatar Generation from Sparse Observations",
//! CVPR 2024) running on the CPU.
//!
//! ```no_run
//! use bevy::prelude::*;
//! use bevy_sage::prelude::*;
//!
//! fn setup(mut commands: Commands) {
//!     let avatar = commands.spawn_sage_avatar(SageAvatar::default()).root;
//!     // any entities whose transforms are the tracked poses (XR spaces, simulated controllers)
//!     commands.spawn((Transform::default(), Tracker::new(TrackerRole::Head, avatar)));
//!     commands.spawn((Transform::default(), Tracker::new(TrackerRole::LeftHand, avatar)));
//!     commands.spawn((Transform::default(), Tracker::new(TrackerRole::RightHand, avatar)));
//! }
//!
//! App::new()
//!     .add_plugins((MinimalPlugins, TransformPlugin, SagePlugins))
//!     .add_systems(Startup, setup)
//!     .run();
//! ```
//!
//! ## Data flow
//!
//! Every frame, in the plugin's schedule (`Update` by default), the chained [`SageSystems`] run:
//!
//! 1. [`SageSystems::Gather`] samples every [`Tracker`] (its fresh `GlobalTransform`, or the
//!    timestamped samples pushed into its [`TrackerSamples`]), checks tracking, calibrates, and
//!    prepares one model step per avatar for every model tick (60 Hz by default) that has come
//!    due since the last frame, resampling the trackers at the tick's time: 0 steps on some
//!    frames at 144 Hz, 2 on some at 30 Hz, more after a hitch (capped, see
//!    [`SagePlugin::with_max_catch_up`]).
//! 2. [`SageSystems::Upper`] samples the upper-body latents of all prepared steps (all avatars,
//!    one batch).
//! 3. [`SageSystems::Lower`] samples the lower-body latents conditioned on them.
//! 4. [`SageSystems::Decode`] decodes both latents to 22 joint rotations.
//! 5. [`SageSystems::Refine`] runs the GRU refiner, carrying each avatar's state.
//! 6. [`SageSystems::Solve`] places each new pose on the avatar's rig (scaled to the user) so
//!    the estimated head meets the tracked head, then runs the solve stage (`sage_solve`, per
//!    [`SageAvatar::solve`]): wrists on their trackers by arm IK, the head at the tracker's
//!    rotation, feet planted on the ground ([`SolveGround`]) by contact detection, foot locks
//!    and leg IK. The raw pose stays in [`BodyPose`] beside the solved one.
//! 7. [`SageSystems::Apply`] updates [`BodyPose`], interpolates between model steps for the
//!    frame's time, and writes the joints' `Transform`s (propagated in `PostUpdate`).
//!
//! The estimator is whatever weight file the plugin is given ([`SagePlugin::with_model`]): SAGE
//! (the default, bundled) or the project's regression baseline (`sage train baseline`), told
//! apart by the file's metadata ([`sage_model::Engine`]). With the baseline, steps 2 and 3 do
//! nothing, step 4 is its single forward pass and step 5 passes it through (it has no refiner);
//! everything else is the same. `docs/plugin.md` says when to pick which.
//!
//! Order your systems that move trackers `.before(SageSystems::Gather)` and systems that read
//! [`BodyPose`] `.after(SageSystems::Apply)`.
//!
//! ## Frames
//!
//! Trackers are in the Bevy world frame (Y up, metres). The model works in its own Z-up frame at
//! the SMPL mean skeleton's size; the conversion is `sage_body::frames` and tracker heights are
//! scaled by the calibration (see [`HeadHeight`]).

#![warn(missing_docs)]

pub mod avatar;
pub mod character;
#[cfg(feature = "gizmos")]
pub mod debug;
pub mod mannequin;
#[cfg(feature = "mannequin")]
mod mannequin_mesh;
pub mod playback;
pub mod record;
pub mod reflect;
pub mod stats;
mod systems;
pub mod tracker;
#[cfg(feature = "asset")]
pub mod weights;
#[cfg(feature = "xr")]
pub mod xr;
#[cfg(feature = "gizmos")]
pub use debug::{SageDebugPlugin, SageGizmos};

pub use avatar::{
    AvatarEntities, AvatarJoint, AvatarRuntime, AvatarSkeleton, BodyPose, HandLoss, HeadHeight,
    PoseSource, SageAvatar, SolveGround, SpawnSageAvatar, TrackingStatus, neutral_pose,
};
#[cfg(feature = "mannequin")]
pub use mannequin_mesh::{MannequinMesh, SageMannequin, SageMannequinPlugin};
pub use playback::{RecordingPlayer, spawn_playback_trackers};
pub use record::{RecordingSaved, RecordingSink, StartRecording, StopRecording, TrackerRecorder};
pub use sage_body::Joint;
pub use sage_solve::{Locomotion, LocomotionSettings, SolveSettings, Solver};
pub use stats::SageStats;
pub use tracker::{
    PoseKind, SampleRejected, Tracker, TrackerOffset, TrackerRole, TrackerSample, TrackerSamples,
    TrackerSource, head_from_eyes,
};

use bevy::ecs::schedule::{InternedScheduleLabel, ScheduleLabel};
use bevy::prelude::*;
use sage_model::Engine;
use std::path::PathBuf;
use std::sync::Arc;

/// The names most users need.
pub mod prelude {
    pub use crate::{
        AvatarJoint, AvatarModel, BodyPose, CalibrationDone, HeadHeight, Joint, LoadFailure,
        Locomotion, ModelLoadFailed, PoseEstimated, PoseKind, PoseSource, Recalibrate,
        RecordingPlayer, RecordingSaved, SageAvatar, SageClock, SageModel, SagePlugin, SagePlugins,
        SageStats, SageSystems, SageTime, SolveGround, SolveSettings, SpawnSageAvatar,
        StartRecording, StopRecording, TeleportDetected, Tracker, TrackerOffset, TrackerRole,
        TrackerSource, TrackingLost, TrackingOriginMoved, TrackingRestored, TrackingStatus,
    };
}

/// The shipped weights (cpu-64, trained on the CMU train split), compiled in.
#[cfg(feature = "bundled-weights")]
pub const BUNDLED_WEIGHTS: &[u8] = include_bytes!("../weights/sage-cpu64-v1.safetensors");

/// The shipped `tiny` weights (the smallest preset, trained on the CMU train split): about a
/// fifth of `cpu-64`'s work per step for 2 cm more MPJPE, for far avatars ([`AvatarModel`]).
/// In a binary only if it is used.
#[cfg(feature = "bundled-weights")]
pub const BUNDLED_TINY_WEIGHTS: &[u8] = include_bytes!("../weights/sage-tiny-v1.safetensors");

/// Where the plugin gets its weights.
#[derive(Clone)]
pub enum ModelSource {
    /// [`BUNDLED_WEIGHTS`] (feature `bundled-weights`, on by default).
    #[cfg(feature = "bundled-weights")]
    Bundled,
    /// [`BUNDLED_TINY_WEIGHTS`] (feature `bundled-weights`): the `tiny` preset, for far avatars.
    #[cfg(feature = "bundled-weights")]
    BundledTiny,
    /// A `.safetensors` weight file.
    File(PathBuf),
    /// Weight-file bytes, with a name for messages.
    Bytes(String, Arc<[u8]>),
    /// An engine already loaded (either kind: `Engine::from(fast_model)`).
    Loaded(Arc<Engine>),
    /// A weight file loaded through the `AssetServer` (feature `asset`; the path is an asset
    /// path, `models/x.safetensors` under the app's asset folder, or any asset source): the
    /// plugin follows the asset ([`weights::SageWeightsAsset`]), so a reloaded file replaces the
    /// model at run time.
    #[cfg(feature = "asset")]
    Asset(String),
}

impl std::fmt::Debug for ModelSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            #[cfg(feature = "bundled-weights")]
            Self::Bundled => write!(f, "Bundled"),
            #[cfg(feature = "bundled-weights")]
            Self::BundledTiny => write!(f, "BundledTiny"),
            Self::File(p) => write!(f, "File({})", p.display()),
            Self::Bytes(n, b) => write!(f, "Bytes({n}, {} bytes)", b.len()),
            Self::Loaded(m) => write!(f, "Loaded({})", m.name()),
            #[cfg(feature = "asset")]
            Self::Asset(p) => write!(f, "Asset({p})"),
        }
    }
}

impl ModelSource {
    /// A name for messages.
    pub fn name(&self) -> String {
        match self {
            #[cfg(feature = "bundled-weights")]
            Self::Bundled => "bundled sage-cpu64-v1".into(),
            #[cfg(feature = "bundled-weights")]
            Self::BundledTiny => "bundled sage-tiny-v1".into(),
            Self::File(p) => p.display().to_string(),
            Self::Bytes(n, _) => n.clone(),
            Self::Loaded(m) => format!("loaded {}", m.name()),
            #[cfg(feature = "asset")]
            Self::Asset(p) => format!("asset {p}"),
        }
    }

    /// Loads the engine now: a SAGE weight file or a regression-baseline one (`sage train
    /// baseline`), told apart by its metadata. An asset source is not loaded here (the plugin
    /// asks the `AssetServer`): it gives `Ok(None)`.
    pub fn load(&self) -> Result<Option<Arc<Engine>>, sage_model::io::LoadError> {
        let r = match self {
            #[cfg(feature = "bundled-weights")]
            Self::Bundled => Engine::load_from_bytes(BUNDLED_WEIGHTS, "bundled"),
            #[cfg(feature = "bundled-weights")]
            Self::BundledTiny => Engine::load_from_bytes(BUNDLED_TINY_WEIGHTS, "bundled tiny"),
            Self::File(p) => {
                let file = p.display().to_string();
                let bytes =
                    std::fs::read(p).map_err(|e| sage_model::io::LoadError::Io(file.clone(), e))?;
                log_provenance(&bytes, &file);
                Engine::load_from_bytes(&bytes, &file)
            }
            Self::Bytes(n, b) => {
                log_provenance(b, n);
                Engine::load_from_bytes(b, n)
            }
            Self::Loaded(m) => return Ok(Some(m.clone())),
            #[cfg(feature = "asset")]
            Self::Asset(_) => return Ok(None),
        };
        r.map(|e| Some(Arc::new(e)))
    }
}

/// The loaded model (absent while none loaded: avatars then hold their rest or neutral pose):
/// SAGE (the default) or the regression baseline, whichever the [`ModelSource`] held.
/// Reflected as an opaque value.
#[derive(Resource, Clone, Reflect)]
#[reflect(opaque)]
#[reflect(Resource, Clone)]
pub struct SageModel(pub Arc<Engine>);

/// An avatar's own model, instead of the shared [`SageModel`]: level of detail by preset, e.g.
/// the shipped `cpu-64` for the avatars near the camera and the bundled `tiny`
/// ([`ModelSource::BundledTiny`], about a fifth of the work per step) for the far ones. Any
/// weight file kind runs (SAGE or the regression baseline); load it once and share the `Arc`.
///
/// Insert, replace or remove it at run time, as often as the game likes: the avatar's stream
/// moves to the new model without a restart (its tracker window is kept, so the new model's
/// first step sees the real motion), the old model's refiner state is dropped, and the shown
/// pose blends from the old model's pose into the new one's over
/// [`SageAvatar::model_blend`] seconds, so it does not jump. Each frame the plugin batches the
/// avatars of each model together (one batch per model, each split over
/// [`SageSettings::model_threads`]). Combine with [`SageAvatar::model_every`] for the rate.
///
/// ```no_run
/// # use bevy::prelude::*;
/// # use bevy_sage::{AvatarModel, ModelSource, SageAvatar};
/// # use std::sync::Arc;
/// /// The game's own marker of avatars far from the camera.
/// #[derive(Component)]
/// struct Far;
///
/// fn far_avatars_go_tiny(
///     mut commands: Commands,
///     far: Query<Entity, (With<SageAvatar>, Added<Far>)>,
///     mut near: RemovedComponents<Far>,
///     mut tiny: Local<Option<Arc<sage_model::Engine>>>,
/// ) {
///     // loaded once, shared by every far avatar
///     let tiny = tiny.get_or_insert_with(|| ModelSource::BundledTiny.load().unwrap().unwrap());
///     for e in &far {
///         commands.entity(e).insert(AvatarModel(tiny.clone()));
///     }
///     // back on the shared model when the game removes `Far`
///     for e in near.read() {
///         if let Ok(mut e) = commands.get_entity(e) {
///             e.remove::<AvatarModel>();
///         }
///     }
/// }
/// ```
#[derive(Component, Clone, Reflect)]
#[reflect(opaque)]
#[reflect(Component, Clone)]
pub struct AvatarModel(pub Arc<Engine>);

/// Plugin settings, as built.
#[derive(Resource, Clone, Debug, Reflect)]
#[reflect(Resource, Debug, Clone)]
pub struct SageSettings {
    /// Model steps per second (the training data's 60 fps).
    pub rate: f64,
    /// At most this many model steps are run per avatar in one frame; steps beyond (after a
    /// hitch) only slide the input window.
    pub max_catch_up: usize,
    /// Run the model stages on Bevy's `AsyncComputeTaskPool` (needs Bevy's `multi_threaded`
    /// feature to leave the main thread), applying each frame's steps one frame later.
    pub async_inference: bool,
    /// The clock that stamps tracker samples and times the model steps.
    pub clock: SageClock,
    /// Each frame's batch of model steps (all avatars) is split into this many contiguous
    /// chunks, run in parallel: on Bevy's `ComputeTaskPool` when it has a thread per chunk,
    /// else on the plugin's own worker threads (cores − 1, named `sage-model-N`, parked between
    /// frames; the calling thread runs the first chunk). 0 (the default) means one chunk per
    /// core of the machine, 1 runs the batch on one thread. Never more chunks than steps.
    /// Poses are bit-identical for any value (the engine's arithmetic per avatar does not
    /// depend on the avatars beside it); only the time changes (docs/latency.md).
    pub model_threads: usize,
}

/// The clock the plugin runs on: it stamps the samples of transform-driven trackers, times the
/// model steps, the tracking checks and the interpolation between steps, and drives
/// [`RecordingPlayer`]s. Systems that push [`TrackerSamples`] themselves stamp them with
/// [`SageTime::now`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Reflect)]
#[reflect(Debug, PartialEq, Hash, Default, Clone)]
pub enum SageClock {
    /// `Time<Real>` (the default): the player's body is real, so pausing the game
    /// (`Time<Virtual>::pause`) or slowing it (`set_relative_speed`) neither freezes nor
    /// distorts it, and a hitch is seen at its real length (`Time<Virtual>` clamps every frame
    /// to its `max_delta`, 250 ms by default, so a 2 s hitch would look like 0.25 s of motion).
    #[default]
    Real,
    /// `Time<Virtual>`: the body follows the game's clock, pausing and slowing with it — for
    /// replays and simulations whose trackers live in game time.
    Virtual,
}

/// The plugin's clock ([`SageClock`]) as a system parameter: stamp pushed tracker samples with
/// [`Self::now`].
///
/// ```no_run
/// # use bevy::prelude::*;
/// # use bevy_sage::{SageTime, TrackerSample, TrackerSamples};
/// fn push_poses(time: SageTime, mut samples: Query<&mut TrackerSamples>) {
///     for mut s in &mut samples {
///         let _ = s.push(TrackerSample { time: time.now(), position: Vec3::ZERO, rotation: Quat::IDENTITY });
///     }
/// }
/// ```
#[derive(bevy::ecs::system::SystemParam)]
pub struct SageTime<'w> {
    settings: Option<Res<'w, SageSettings>>,
    real: Res<'w, Time<Real>>,
    virt: Res<'w, Time<Virtual>>,
}

impl SageTime<'_> {
    /// Seconds on the plugin's clock since the app started.
    pub fn now(&self) -> f64 {
        match self.clock() {
            SageClock::Real => self.real.elapsed_secs_f64(),
            SageClock::Virtual => self.virt.elapsed_secs_f64(),
        }
    }
    /// Which clock that is (the default before the plugin is built).
    pub fn clock(&self) -> SageClock {
        self.settings
            .as_ref()
            .map_or_else(SageClock::default, |s| s.clock)
    }
}

/// The core plugin (inference; see [`SagePlugins`] for the group with recording, playback, the
/// mannequin and debug drawing). `SagePlugin::default()` loads the bundled weights and runs in
/// `Update` at 60 Hz.
#[derive(Clone, Debug)]
pub struct SagePlugin {
    /// Weights.
    pub model: ModelSource,
    /// Model rate (Hz).
    pub rate: f64,
    /// Catch-up cap per frame.
    pub max_catch_up: usize,
    /// Inference off the main thread (see [`SageSettings::async_inference`]).
    pub async_inference: bool,
    /// The plugin's clock (see [`SageClock`]).
    pub clock: SageClock,
    /// Chunks a frame's model steps split into (see [`SageSettings::model_threads`]).
    pub model_threads: usize,
    /// Schedule the systems run in.
    pub schedule: InternedScheduleLabel,
}

impl Default for SagePlugin {
    fn default() -> Self {
        Self {
            #[cfg(feature = "bundled-weights")]
            model: ModelSource::Bundled,
            #[cfg(not(feature = "bundled-weights"))]
            model: ModelSource::File("assets/models/sage-cpu64-v1.safetensors".into()),
            rate: 60.0,
            max_catch_up: 8,
            async_inference: false,
            clock: SageClock::Real,
            model_threads: 0,
            schedule: Update.intern(),
        }
    }
}

impl SagePlugin {
    /// Weights from a file: a SAGE model or a regression baseline (`sage train baseline`).
    pub fn with_model(mut self, path: impl Into<PathBuf>) -> Self {
        self.model = ModelSource::File(path.into());
        self
    }
    /// Weights from any source.
    pub fn with_model_source(mut self, source: ModelSource) -> Self {
        self.model = source;
        self
    }
    /// Model rate in Hz (the shipped weights are trained at 60).
    pub fn with_rate(mut self, hz: f64) -> Self {
        self.rate = hz;
        self
    }
    /// Catch-up cap per frame.
    pub fn with_max_catch_up(mut self, steps: usize) -> Self {
        self.max_catch_up = steps.max(1);
        self
    }
    /// Runs the model stages on the `AsyncComputeTaskPool`, one frame behind (off by default:
    /// see `docs/plugin.md` for the measurements).
    pub fn with_async_inference(mut self, on: bool) -> Self {
        self.async_inference = on;
        self
    }
    /// The clock the plugin runs on (`SageClock::Real` by default).
    pub fn with_clock(mut self, clock: SageClock) -> Self {
        self.clock = clock;
        self
    }
    /// Splits each frame's model steps into `threads` chunks run in parallel (0, the default:
    /// as many as the `ComputeTaskPool` can run; see [`SageSettings::model_threads`]).
    pub fn with_model_threads(mut self, threads: usize) -> Self {
        self.model_threads = threads;
        self
    }
    /// Runs the systems in another schedule.
    pub fn in_schedule(mut self, schedule: impl ScheduleLabel) -> Self {
        self.schedule = schedule.intern();
        self
    }
}

/// The plugin's systems, chained in this order in the plugin's schedule.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SageSystems {
    /// Sample trackers, check tracking, calibrate, prepare due model steps.
    Gather,
    /// Upper-body latent diffusion.
    Upper,
    /// Lower-body latent diffusion, conditioned on the upper latent.
    Lower,
    /// Full-body decoder.
    Decode,
    /// GRU refiner.
    Refine,
    /// Place each new pose on the avatar's rig and run the solve stage (hands on the trackers,
    /// feet planted).
    Solve,
    /// Write [`BodyPose`] and the joints' transforms.
    Apply,
}

/// One model step's pose of an avatar (written by [`SageSystems::Apply`] for every step, also
/// when a frame runs several: [`BodyPose`] only holds the newest).
#[derive(Message, Clone, Debug, Reflect)]
#[reflect(Debug, Clone)]
pub struct PoseEstimated {
    /// The avatar.
    pub avatar: Entity,
    /// The pose of that step.
    pub pose: BodyPose,
}

/// Tracking of an avatar was lost (a tracker missing, stale, non-finite or frozen). A lost head
/// takes the whole body to the hold-then-neutral policy; a lost hand only that arm (see
/// [`HandLoss`]).
#[derive(Message, Clone, Debug, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub struct TrackingLost {
    /// The avatar.
    pub avatar: Entity,
    /// The trackers at fault.
    pub trackers: Vec<TrackerRole>,
}

/// Tracking of an avatar is back (all three trackers valid again, after a [`TrackingLost`]).
#[derive(Message, Clone, Debug, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub struct TrackingRestored {
    /// The avatar.
    pub avatar: Entity,
}

/// The game moved an avatar's tracking origin (a teleport, a snap turn, a recenter): every
/// tracked pose changes by `p ↦ rotation · p + translation` (world frame) from now on. Send it
/// in the frame the origin moves, before [`SageSystems::Gather`]; the avatar's history (tracker
/// samples, the model's input window, the shown poses, planted feet) moves with it, so the body
/// continues instead of seeing a velocity spike. `rotation` should be about the vertical (a
/// snap turn); an unannounced jump is handled as [`SageAvatar::teleport_distance`] says.
#[derive(Message, Clone, Copy, Debug, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub struct TrackingOriginMoved {
    /// The avatar.
    pub avatar: Entity,
    /// Rotation of the move (world frame).
    pub rotation: Quat,
    /// Translation of the move (world frame, after the rotation).
    pub translation: Vec3,
    /// Only tracker samples older than this (the plugin's clock, [`SageTime`], seconds) are from before the move
    /// (a producer that pushes [`TrackerSamples`] may already have pushed moved ones); `None`:
    /// every sample held now (trackers that follow a `Transform` are sampled in `Gather`, after
    /// the message is read).
    pub before: Option<f64>,
}

impl TrackingOriginMoved {
    /// A teleport by `by`.
    pub fn teleport(avatar: Entity, by: Vec3) -> Self {
        Self {
            avatar,
            rotation: Quat::IDENTITY,
            translation: by,
            before: None,
        }
    }
    /// A snap turn by `angle` (radians, about +Y) around `pivot` (usually the head's position).
    pub fn snap_turn(avatar: Entity, angle: f32, pivot: Vec3) -> Self {
        let rotation = Quat::from_rotation_y(angle);
        Self {
            avatar,
            rotation,
            translation: pivot - rotation * pivot,
            before: None,
        }
    }
}

/// A jump of the head tracker larger than [`SageAvatar::teleport_distance`] in one model step
/// that no [`TrackingOriginMoved`] announced: handled as a teleport by that much.
#[derive(Message, Clone, Copy, Debug, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub struct TeleportDetected {
    /// The avatar.
    pub avatar: Entity,
    /// How far the head jumped (world frame).
    pub translation: Vec3,
}

/// Calibration finished.
#[derive(Message, Clone, Debug, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub struct CalibrationDone {
    /// The avatar.
    pub avatar: Entity,
    /// The user's head-joint height above the floor (metres).
    pub head_height: f32,
    /// The avatar's scale relative to its rig's rest size.
    pub avatar_scale: f32,
}

/// Ask for a new standing calibration of an avatar (send it while the user stands upright).
#[derive(Message, Clone, Debug, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub struct Recalibrate {
    /// The avatar.
    pub avatar: Entity,
}

/// The weights could not be loaded; the app keeps running without a model (or on the one it
/// had, when a replacement fails).
#[derive(Message, Clone, Debug, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub struct ModelLoadFailed {
    /// Which weights.
    pub source: String,
    /// Why, for people.
    pub reason: String,
    /// Why, for code.
    pub kind: LoadFailure,
}

/// What kind of problem stopped a weight file from loading ([`ModelLoadFailed::kind`]; from
/// [`sage_model::io::LoadError`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Reflect)]
#[reflect(Debug, PartialEq, Hash, Clone)]
pub enum LoadFailure {
    /// The file cannot be read (missing, no permission, no such asset).
    Io,
    /// Not a safetensors file, or cut short.
    Format,
    /// No config in the file, or a bad one.
    Config,
    /// The tensors do not match the config (names or shapes).
    Mismatch,
    /// The tensors could not be turned into the networks.
    Build,
    /// The asset system failed otherwise (no loader for the path, …).
    Asset,
}

impl From<&sage_model::io::LoadError> for LoadFailure {
    fn from(e: &sage_model::io::LoadError) -> Self {
        use sage_model::io::LoadError as E;
        match e {
            E::Io(..) => Self::Io,
            E::Format(..) => Self::Format,
            E::Config(..) => Self::Config,
            E::Mismatch { .. } => Self::Mismatch,
            E::Candle(..) => Self::Build,
        }
    }
}

/// The model's standing head-joint height above the floor, metres: the SMPL mean skeleton's
/// rest head height above its toe joints (1.575 m). The training data's floor lies at about the
/// toe joints' height (walking clips keep the head at 1.54–1.58 m), so that is the model's size.
pub fn model_head_height() -> f32 {
    sage_body::Skeleton::smpl_mean().head_height()
}

/// The rest head-joint height above the soles of a rig (toe joints taken at the mannequin's toe
/// clearance above the floor).
pub fn rig_head_height(rig: &sage_body::Skeleton) -> f32 {
    rig.head_height() + mannequin::TOE_CLEARANCE
}

impl Plugin for SagePlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(SageSettings {
            rate: self.rate,
            max_catch_up: self.max_catch_up,
            async_inference: self.async_inference,
            clock: self.clock,
            model_threads: self.model_threads,
        })
        .init_resource::<systems::StepBatch>()
        .init_resource::<systems::InFlight>()
        .add_message::<PoseEstimated>()
        .add_message::<TrackingLost>()
        .add_message::<TrackingRestored>()
        .add_message::<TrackingOriginMoved>()
        .add_message::<TeleportDetected>()
        .add_message::<CalibrationDone>()
        .add_message::<Recalibrate>()
        .add_message::<ModelLoadFailed>()
        .add_message::<character::CharacterLoadFailed>()
        .insert_resource(SageSchedule(self.schedule));
        reflect::register_types(app);
        stats::register(app);
        let source = self.model.clone();
        app.add_systems(
            PreStartup,
            move |mut commands: Commands,
                  mut failed: MessageWriter<ModelLoadFailed>,
                  #[cfg(feature = "asset")] assets: Option<Res<AssetServer>>| {
                match source.load() {
                    Ok(Some(m)) => commands.insert_resource(SageModel(m)),
                    Ok(None) =>
                    {
                        #[cfg(feature = "asset")]
                        if let ModelSource::Asset(path) = &source {
                            match assets {
                                Some(a) => commands.insert_resource(weights::SageWeightsAsset(
                                    a.load(path.clone()),
                                )),
                                None => {
                                    failed.write(ModelLoadFailed {
                                        source: source.name(),
                                        reason: "ModelSource::Asset needs the AssetPlugin".into(),
                                        kind: LoadFailure::Asset,
                                    });
                                }
                            }
                        }
                    }
                    Err(e) => {
                        warn!("sage: could not load the model {}: {e}", source.name());
                        failed.write(ModelLoadFailed {
                            source: source.name(),
                            reason: e.to_string(),
                            kind: LoadFailure::from(&e),
                        });
                    }
                }
            },
        );
        let s = self.schedule;
        #[cfg(feature = "asset")]
        if app.is_plugin_added::<bevy::asset::AssetPlugin>() {
            app.init_asset::<weights::SageWeights>()
                .register_asset_loader(weights::SageWeightsLoader)
                .register_type::<weights::SageWeightsAsset>()
                .add_systems(s, weights::follow_weights.before(SageSystems::Gather));
        }
        app.configure_sets(
            s,
            (
                SageSystems::Gather,
                SageSystems::Upper,
                SageSystems::Lower,
                SageSystems::Decode,
                SageSystems::Refine,
                SageSystems::Solve,
                SageSystems::Apply,
            )
                .chain(),
        );
        app.add_systems(
            s,
            (
                systems::gather.in_set(SageSystems::Gather),
                // async mode: one task does all model stages, started in `Upper`
                systems::run_async
                    .run_if(systems::in_task)
                    .in_set(SageSystems::Upper),
                systems::upper
                    .run_if(systems::inline)
                    .in_set(SageSystems::Upper),
                systems::lower
                    .run_if(systems::inline)
                    .in_set(SageSystems::Lower),
                systems::decode
                    .run_if(systems::inline)
                    .in_set(SageSystems::Decode),
                systems::refine
                    .run_if(systems::inline)
                    .in_set(SageSystems::Refine),
                systems::solve.in_set(SageSystems::Solve),
                systems::apply.in_set(SageSystems::Apply),
                character::drive_characters
                    .in_set(SageSystems::Apply)
                    .after(systems::apply),
                stats::publish
                    .in_set(SageSystems::Apply)
                    .after(systems::apply),
            ),
        );
        // (characters need meshes: an app without Bevy's asset and mesh plugins, a headless
        // server built with these features, skips them)
        #[cfg(feature = "mannequin")]
        app.add_systems(
            s,
            character::bind_character_joints
                .run_if(resource_exists::<Assets<Mesh>>)
                .before(SageSystems::Gather),
        );
        #[cfg(feature = "render")]
        app.add_systems(
            s,
            character::split_first_person
                .run_if(resource_exists::<Assets<Mesh>>)
                .after(character::bind_character_joints)
                .before(SageSystems::Gather),
        );
    }
}

/// The schedule [`SagePlugin`] runs in, for the group's other plugins.
#[derive(Resource, Clone, Copy)]
pub(crate) struct SageSchedule(pub InternedScheduleLabel);

/// The schedule of an app's [`SagePlugin`] (panics with a clear message without one: the group's
/// other plugins need it, and [`SagePlugins`] adds it first).
pub(crate) fn sage_schedule(app: &App, plugin: &str) -> InternedScheduleLabel {
    app.world()
        .get_resource::<SageSchedule>()
        .unwrap_or_else(|| {
            panic!("{plugin} needs SagePlugin: add SagePlugins, or SagePlugin first")
        })
        .0
}

/// Every plugin of the crate, in order:
///
/// 1. [`SagePlugin`]: inference (trackers → model → solve → `BodyPose` and the joints), the
///    messages of tracking, calibration and model loading, [`SageStats`] and its diagnostics,
///    characters, reflection of every type;
/// 2. [`SageRecordingPlugin`]: [`StartRecording`] / [`StopRecording`] / [`RecordingSaved`];
/// 3. [`SagePlaybackPlugin`]: [`RecordingPlayer`]s driving trackers from recordings;
/// 4. `SageMannequinPlugin` (feature `mannequin`): the skinned mannequin on avatars that have a
///    `SageMannequin`;
/// 5. `SageDebugPlugin` (feature `gizmos`): skeleton, tracker and contact drawing.
///
/// Configure the core with `.set(SagePlugin::default().with_model(path))`; leave a part out
/// with `.disable::<SageRecordingPlugin>()` (a headless server that never records or replays
/// needs only [`SagePlugin`]).
///
/// ```no_run
/// # use bevy::prelude::*;
/// # use bevy_sage::{SagePlugin, SagePlugins, SageRecordingPlugin};
/// App::new().add_plugins((
///     MinimalPlugins,
///     TransformPlugin,
///     SagePlugins
///         .set(SagePlugin::default().with_rate(60.0))
///         .disable::<SageRecordingPlugin>(),
/// ));
/// ```
pub struct SagePlugins;

impl PluginGroup for SagePlugins {
    fn build(self) -> bevy::app::PluginGroupBuilder {
        let group = bevy::app::PluginGroupBuilder::start::<Self>()
            .add(SagePlugin::default())
            .add(SageRecordingPlugin)
            .add(SagePlaybackPlugin);
        #[cfg(feature = "mannequin")]
        let group = group.add(SageMannequinPlugin);
        #[cfg(feature = "gizmos")]
        let group = group.add(SageDebugPlugin);
        group
    }
}

/// Recording trackers to `.sagerec` files ([`record`]); part of [`SagePlugins`], after
/// [`SagePlugin`].
#[derive(Default)]
pub struct SageRecordingPlugin;

impl Plugin for SageRecordingPlugin {
    fn build(&self, app: &mut App) {
        let s = sage_schedule(app, "SageRecordingPlugin");
        app.add_message::<StartRecording>()
            .add_message::<StopRecording>()
            .add_message::<RecordingSaved>()
            .add_systems(
                s,
                record::record_trackers
                    .in_set(SageSystems::Gather)
                    .after(systems::gather),
            );
    }
}

/// [`RecordingPlayer`]s: recordings replayed into trackers ([`playback`]); part of
/// [`SagePlugins`], after [`SagePlugin`].
#[derive(Default)]
pub struct SagePlaybackPlugin;

impl Plugin for SagePlaybackPlugin {
    fn build(&self, app: &mut App) {
        let s = sage_schedule(app, "SagePlaybackPlugin");
        app.add_systems(s, playback::drive_players.before(SageSystems::Gather));
    }
}

/// Logs a weight file's licence and provenance (`sage weights label`) when it states any: a
/// warning for a non-commercial licence, so a game does not ship one unnoticed.
pub(crate) fn log_provenance(bytes: &[u8], file: &str) {
    let Ok(p) = sage_model::io::provenance(bytes, file) else {
        return; // the load that follows reports the error
    };
    if let Some(line) = p.summary() {
        if p.non_commercial() {
            warn!("sage: {file} is for non-commercial use only: {line}");
        } else {
            info!("sage: {file}: {line}");
        }
    }
}
