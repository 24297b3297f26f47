//! # sage_model
//!
//! The SAGE networks in [candle](https://github.com/huggingface/candle), faithful to the
//! official code (see `config::SageConfig::paper`), with smaller presets for the CPU, weight I/O
//! and the streaming estimator.
//!
//! One model per file, candle-transformers style (a config, `new(vb)`, `forward`):
//! [`vqvae`] (+ [`quantizer`]), [`diffusion`] (+ [`schedule`]), [`decoder`], [`refiner`];
//! [`nn`] holds the shared blocks, [`model`] puts them together, [`io`] reads and writes weight
//! files, [`input`] shapes the sparse input and [`estimator`] runs inference. [`baseline`] is the
//! AvatarPoser-style regression model the ablations compare against.
//!
//! Streaming inference, one tracker frame in and one body pose out (here the shipped weights in
//! `bevy_sage/weights/`, on the SMPL rest pose's trackers):
//!
//! ```
//! use sage_body::{NUM_JOINTS, Skeleton, forward_kinematics, glam::{Quat, Vec3}};
//! use sage_motion::features::TrackerFrame;
//! let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/../bevy_sage/weights/sage-cpu64-v1.safetensors");
//! let engine = std::sync::Arc::new(sage_model::Engine::load(weights)?);
//! let mut estimator = sage_model::Estimator::with_engine(engine, 10);
//! // model frame (Z up): a T-pose standing at the origin, its trackers (head, wrists)
//! let rest = [Quat::IDENTITY; NUM_JOINTS];
//! let up = sage_body::bevy_to_model_rot(Quat::IDENTITY);
//! let mut local = rest;
//! local[0] = up;
//! let fk = forward_kinematics(&Skeleton::smpl_mean(), &local, Vec3::new(0.0, 0.0, 0.95));
//! let frame = TrackerFrame::from_fk(&fk);
//! let mut pose = None;
//! for _ in 0..30 {
//!     pose = Some(estimator.push(&frame)?);
//! }
//! let pose = pose.unwrap();
//! assert!(pose.local_rotations.iter().all(|q| q.is_finite()));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]
// Index-heavy numeric kernels read better with explicit indices.
#![allow(clippy::needless_range_loop)]

pub mod baseline;
pub mod config;
pub mod decoder;
pub mod diffusion;
pub mod engine;
pub mod estimator;
pub mod fast;
pub mod input;
pub mod io;
pub mod kernels;
pub mod lod;
pub mod model;
pub mod nn;
pub mod official;
pub mod ops;
pub mod quantizer;
pub mod refiner;
pub mod schedule;
#[cfg(feature = "train")]
pub mod train;
pub mod vqvae;

pub use config::{Canonicalization, SageConfig};
pub use engine::{Engine, split_ranges};
pub use estimator::{Estimator, PoseEstimate, StreamState, estimate_clip, step_batch};
pub use fast::FastModel;
pub use model::SageModel;

/// Values per frame of the model's pose output: the 6D rotations (`[c0 | c1]`) of the 22 joints,
/// the root's first, `6 × 22 = 132` (the decoder's and the refiner's width, `PoseEstimate::rot6d`).
pub const POSE_DIM: usize = 6 * sage_body::NUM_JOINTS;
