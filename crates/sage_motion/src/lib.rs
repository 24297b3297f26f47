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
