//! # sage_motion
//!
//! Motion data for `sage_avatar`, from files on disk to the model's inputs and the paper's metrics:
//!
//! * [`bvh`]: a careful BVH parser; [`skeleton_map`]: which source joint drives which SMPL joint
//!   (detected conventions, or a map file); [`retarget`]: rest-pose-aware retarget to SMPL-22;
//!   [`quirks`]: the committed per-file quirks table;
//! * [`amass`]: AMASS `.npz` import (for users who hold AMASS);
//! * [`clip`]: the clip type (local rotations + pelvis position, model frame, 60 fps);
//! * [`dataset`]: the `.sagedata` file, the committed split manifest and augmentations;
//! * [`features`]: the 54-D sparse tracker features and [`headset`]: a headset noise model;
//! * [`recording`]: the tracker recording format;
//! * [`metrics`]: MPJRE, MPJPE, MPJVE, Jitter, Hand/Upper/Lower/Root PE as SAGE evaluates them.
//!
//! ```
//! use sage_body::{Joint, NUM_JOINTS, Skeleton, glam::{Quat, Vec3}};
//! use sage_motion::{Clip, MODEL_FPS, features::{FEATURE_DIM, SparseFeatures}, metrics};
//! // one second of a figure turning on the spot (model frame: Z up)
//! let frames = MODEL_FPS as usize;
//! let clip = Clip {
//!     name: "turn".into(),
//!     subject: "doc".into(),
//!     source: "a doctest".into(),
//!     dataset: String::new(),
//!     fps: MODEL_FPS,
//!     local_rotations: (0..frames)
//!         .map(|f| {
//!             let mut q = [Quat::IDENTITY; NUM_JOINTS];
//!             q[Joint::Pelvis.index()] = Quat::from_rotation_z(f as f32 * 0.02);
//!             q
//!         })
//!         .collect(),
//!     root_translation: vec![Vec3::new(0.0, 0.0, 0.95); frames],
//! };
//! clip.validate().unwrap();
//! // what the model sees: 54 values per frame from the head and hands (the first frame is dropped)
//! let rig = Skeleton::smpl_mean();
//! let sparse = SparseFeatures::from_clip(&clip, &rig);
//! assert_eq!(sparse.num_frames(), frames - 1);
//! assert_eq!(sparse.frame(0).len(), FEATURE_DIM);
//! // the paper's metrics: a prediction equal to the ground truth has no error; one whose left
//! // elbow is bent 90° about one axis has an MPJRE of 90° / 63 (the official code's mean of the
//! // absolute axis-angle components over 21 joints × 3) and a position error on the hand
//! let exact = metrics::evaluate_sequence(
//!     &rig, &clip.local_rotations, &clip.local_rotations, &clip.root_translation, 60.0);
//! assert!(exact.mpjpe < 1e-4 && exact.mpjre < 1e-4, "{exact:?}"); // cm and degrees
//! let bent: Vec<_> = clip.local_rotations.iter().map(|q| {
//!     let mut q = *q;
//!     q[Joint::LeftElbow.index()] = Quat::from_rotation_y(std::f32::consts::FRAC_PI_2);
//!     q
//! }).collect();
//! let m = metrics::evaluate_sequence(&rig, &bent, &clip.local_rotations, &clip.root_translation, 60.0);
//! assert!((m.mpjre - 90.0 / 63.0).abs() < 1e-3, "{}", m.mpjre);
//! assert!(m.hand_pe > 5.0, "{}", m.hand_pe);
//! ```

// Joint-indexed math (parents, offsets, per-joint arrays) reads better with explicit indices.
#![warn(missing_docs)]
#![allow(clippy::needless_range_loop)]

pub mod amass;
pub mod bvh;
pub mod clip;
pub mod dataset;
pub mod export;
pub mod features;
pub mod headset;
pub mod import;
pub mod metrics;
pub mod quirks;
pub mod recording;
pub mod reference;
pub mod retarget;
pub mod sanity;
pub mod skeleton_map;
pub mod smooth;

pub use clip::{Clip, MODEL_FPS};
