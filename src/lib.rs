//! # sage_avatar
//!
//! Full-body VR avatars from three tracked poses (head, left hand, right hand), after SAGE
//! ("Stratified Avatar Generation from Sparse Observations", CVPR 2024).
//!
//! This facade re-exports the workspace crates; most users want [`prelude`].

pub use sage_body as body;
pub use sage_motion as motion;

/// The names most users need.
pub mod prelude {
    pub use sage_body::{Joint, NUM_JOINTS, Skeleton};
    pub use sage_motion::{Clip, features::SparseFeatures, recording::Recording};
}
