//! # sage_avatar
//!
//! Full-body VR avatars from three tracked poses (head, left hand, right hand), after SAGE
//! ("Stratified Avatar Generation from Sparse Observations", CVPR 2024).
//!
//! This facade re-exports the workspace crates; most users want [`prelude`]:
//!
//! * [`body`] — the SMPL-22 skeleton, rotations, forward kinematics, the Bevy ↔ model frames;
//! * [`motion`] — BVH / AMASS import, clips, datasets, tracker features and recordings, metrics;
//! * [`model`] — the networks, the CPU inference engine, the streaming estimator, training;
//! * [`solve`] — the solve stage: hands on the trackers, feet planted (IK, contacts, ground);
//! * [`plugin`] (feature `plugin`, on by default) — the Bevy plugin.
//!
//! The README's app (compiled here; `tests/readme.rs` runs it on a recording under
//! `MinimalPlugins` and checks the body it gives):
//!
//! ```no_run
//! use bevy::prelude::*;
//! use sage_avatar::prelude::*;
//!
//! fn setup(mut commands: Commands) {
//!     let avatar = commands.spawn_sage_avatar(SageAvatar::default()).root;
//!     for role in [TrackerRole::Head, TrackerRole::LeftHand, TrackerRole::RightHand] {
//!         commands.spawn((
//!             Transform::default(),
//!             Tracker::new(role, avatar).with_kind(PoseKind::Device),
//!         ));
//!     }
//! }
//!
//! /// After the plugin's last stage, every avatar's body for this frame.
//! fn read_bodies(bodies: Query<&BodyPose>) {
//!     for body in &bodies {
//!         let _wrist = body.position(Joint::LeftWrist);
//!     }
//! }
//!
//! fn main() {
//!     App::new()
//!         .add_plugins((DefaultPlugins, SagePlugins))
//!         .add_systems(Startup, setup)
//!         .add_systems(Update, read_bodies.after(SageSystems::Apply))
//!         .run();
//! }
//! ```

pub use sage_body as body;
pub use sage_character as character;
pub use sage_model as model;
pub use sage_motion as motion;
pub use sage_solve as solve;

#[cfg(feature = "plugin")]
pub use bevy_sage as plugin;

/// The names most users need.
pub mod prelude {
    #[cfg(feature = "plugin")]
    pub use bevy_sage::prelude::*;
    pub use sage_body::{Joint, NUM_JOINTS, Skeleton};
    pub use sage_model::{Engine, Estimator, FastModel};
    pub use sage_motion::{Clip, features::SparseFeatures, recording::Recording};
    pub use sage_solve::{SolveSettings, Solver};
}
