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
