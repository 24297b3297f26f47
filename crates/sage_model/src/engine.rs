//! One seam for every estimator the project writes: [`Engine`] runs a SAGE weight file or a
//! regression-baseline one behind the same staged interface, so the plugin, `sage eval`,
//! `sage compare` and `sage bench` take either and a game can choose.
//!
//! The stages are SAGE's ([`Engine::prepare`] → [`Engine::sample_upper`] →
//! [`Engine::sample_lower`] → [`Engine::decode_last`] → [`Engine::refine_batch`]); for the
//! regression baseline the two sampling stages do nothing, `decode_last` is its one forward pass
//! and the refiner passes its output through (it has none).

use crate::Canonicalization;
use crate::baseline::RegressionConfig;
use crate::estimator::{PoseEstimate, PreparedStep, StreamState, estimate_clip, refine_batch};
use crate::fast::{FastModel, FastRegressor, Workspace};
use crate::io::{LoadError, WeightKind};
use candle_core::Result;
use sage_motion::features::{FEATURE_DIM, SparseFeatures};
use std::path::Path;

/// An inference engine of either kind of weight file.
// Made once per weight file and shared (`Arc`), so the variants' size difference costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum Engine {
    /// SAGE: two latent diffusions, the full-body decoder and the refiner.
    Sage(FastModel),
    /// The AvatarPoser-style regression baseline: one transformer pass, no refiner.
    Regression(FastRegressor),
}

impl From<FastModel> for Engine {
    fn from(m: FastModel) -> Self {
        Self::Sage(m)
    }
}

impl From<FastRegressor> for Engine {
    fn from(m: FastRegressor) -> Self {
        Self::Regression(m)
    }
}

impl Engine {
    /// Loads either kind of weight file from bytes (told apart by the metadata, see
    /// [`crate::io::weight_kind`]); `file` names the source in errors.
    pub fn load_from_bytes(bytes: &[u8], file: &str) -> std::result::Result<Self, LoadError> {
        Ok(match crate::io::weight_kind(bytes, file)? {
            WeightKind::Sage => Self::Sage(crate::io::load_engine_from_bytes(bytes, file)?),
            WeightKind::Regression => {
                Self::Regression(crate::io::load_regression_engine(bytes, file)?)
            }
        })
    }

    /// Loads either kind of weight file.
    pub fn load(path: impl AsRef<Path>) -> std::result::Result<Self, LoadError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| LoadError::Io(file.clone(), e))?;
        Self::load_from_bytes(&bytes, &file)
    }

    /// What kind of model this is.
    pub fn kind(&self) -> WeightKind {
        match self {
            Self::Sage(_) => WeightKind::Sage,
            Self::Regression(_) => WeightKind::Regression,
        }
    }

    /// The config's name (`cpu-64`, `regression-64`, …).
    pub fn name(&self) -> &str {
        match self {
            Self::Sage(m) => &m.config.name,
            Self::Regression(m) => &m.config.name,
        }
    }

    /// The SAGE engine, if it is one.
    pub fn as_sage(&self) -> Option<&FastModel> {
        match self {
            Self::Sage(m) => Some(m),
            Self::Regression(_) => None,
        }
    }

    /// The regression engine, if it is one.
    pub fn as_regression(&self) -> Option<&FastRegressor> {
        match self {
            Self::Sage(_) => None,
            Self::Regression(m) => Some(m),
        }
    }

    /// Input window (frames).
    pub fn window(&self) -> usize {
        match self {
            Self::Sage(m) => m.config.window,
            Self::Regression(m) => m.config.window,
        }
    }

    /// How input windows are canonicalised.
    pub fn canonicalization(&self) -> Canonicalization {
        match self {
            Self::Sage(m) => m.config.canonicalization,
            Self::Regression(m) => m.config.canonicalization,
        }
    }

    /// Whether the model has a refiner (SAGE's GRU); without, [`Self::refine_batch`] passes the
    /// decoder output through.
    pub fn has_refiner(&self) -> bool {
        matches!(self, Self::Sage(_))
    }

    /// First stage of a step: slides the stream's window by one feature frame, canonicalises it
    /// and (SAGE) draws the step's noise. Non-finite features are refused, the state unchanged.
    pub fn prepare(&self, state: &mut StreamState, f: &[f32; FEATURE_DIM]) -> Result<PreparedStep> {
        match self {
            Self::Sage(m) => state.prepare(&m.config, f),
            Self::Regression(m) => regression_prepare(&m.config, state, f),
        }
    }

    /// Upper-body latent diffusion of `n` prepared windows (in place on their noise); nothing
    /// for the regression baseline.
    pub fn sample_upper(&self, windows: &[f32], n: usize, upper: &mut [f32], ws: &mut Workspace) {
        if let Self::Sage(m) = self {
            m.sample_upper(windows, n, upper, ws);
        }
    }

    /// Lower-body latent diffusion conditioned on the upper latents; nothing for the regression
    /// baseline.
    pub fn sample_lower(
        &self,
        windows: &[f32],
        n: usize,
        upper: &[f32],
        lower: &mut [f32],
        ws: &mut Workspace,
    ) {
        if let Self::Sage(m) = self {
            m.sample_lower(windows, n, upper, lower, ws);
        }
    }

    /// Last-frame outputs `(n, 132)` (canonical 6D): SAGE's full-body decoder on the latents, or
    /// the regression baseline's forward pass on the windows.
    pub fn decode_last(
        &self,
        windows: &[f32],
        n: usize,
        upper: &[f32],
        lower: &[f32],
        ws: &mut Workspace,
    ) -> Vec<f32> {
        match self {
            Self::Sage(m) => m.decode_last(windows, n, upper, lower, ws),
            Self::Regression(m) => m.forward_last(windows, n, ws),
        }
    }

    /// The refiner over one output per stream, each with its own GRU state
    /// ([`crate::estimator::refine_batch`]); the regression baseline's outputs pass through.
    pub fn refine_batch(
        &self,
        ws: &mut Workspace,
        states: &mut [&mut StreamState],
        unrefined: &[f32],
    ) -> Vec<f32> {
        match self {
            Self::Sage(m) => refine_batch(m, ws, states, unrefined),
            Self::Regression(_) => unrefined.to_vec(),
        }
    }

    /// Offline inference of a whole feature sequence (`batch` windows at a time); `seed` and
    /// `refiner` only matter to SAGE.
    pub fn estimate_clip(
        &self,
        features: &SparseFeatures,
        seed: u64,
        batch: usize,
        refiner: bool,
    ) -> Result<Vec<PoseEstimate>> {
        match self {
            Self::Sage(m) => estimate_clip(m, features, seed, batch, refiner),
            Self::Regression(m) => crate::baseline::estimate_clip_regression(m, features, batch),
        }
    }

    /// Advances many streams by one frame each in one batched pass (every stage above; as
    /// [`crate::estimator::step_batch`]). Non-finite input is refused, every stream unchanged.
    pub fn step_batch(
        &self,
        ws: &mut Workspace,
        states: &mut [&mut StreamState],
        features: &[[f32; FEATURE_DIM]],
    ) -> Result<Vec<PoseEstimate>> {
        crate::estimator::step_batch_with(self, ws, states, features)
    }

    /// Parameters of the networks inference runs.
    pub fn inference_parameters(&self) -> Result<usize> {
        match self {
            Self::Sage(m) => crate::io::inference_parameters(&m.config),
            Self::Regression(m) => m.config.parameters(),
        }
    }
}

fn regression_prepare(
    cfg: &RegressionConfig,
    state: &mut StreamState,
    f: &[f32; FEATURE_DIM],
) -> Result<PreparedStep> {
    state.prepare_window(cfg.window, cfg.canonicalization, None, f)
}
