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
pub mod model;
pub mod nn;
pub mod official;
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
