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
use std::ops::Range;
use std::path::Path;

/// Splits `n` items into at most `parts` contiguous chunks of balanced size, none empty, in
/// order (the first `n % parts` chunks one longer): how a batch of streams is shared out over
/// threads. The engine's results do not depend on the split (each stream's arithmetic is the
/// same whatever the streams around it; [`crate::kernels`]).
pub fn split_ranges(n: usize, parts: usize) -> Vec<Range<usize>> {
    let parts = parts.clamp(1, n.max(1));
    let (q, r) = (n / parts, n % parts);
    let mut start = 0;
    (0..parts)
        .map(|i| {
            let len = q + usize::from(i < r);
            let range = start..start + len;
            start += len;
            range
        })
        .filter(|r| !r.is_empty())
        .collect()
}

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

    /// [`Self::estimate_clip`] at one model step every `every` frames, the frames between
    /// interpolated (the plugin's level of detail, offline: [`crate::lod`]). The regression
    /// baseline has no refiner, so its steps are its full-rate estimates of those frames.
    pub fn estimate_clip_every(
        &self,
        features: &SparseFeatures,
        seed: u64,
        batch: usize,
        refiner: bool,
        every: usize,
    ) -> Result<Vec<PoseEstimate>> {
        match self {
            Self::Sage(m) => {
                crate::lod::estimate_clip_every(m, features, seed, batch, refiner, every)
            }
            Self::Regression(m) => {
                let all = crate::baseline::estimate_clip_regression(m, features, batch)?;
                let steps: Vec<_> = crate::lod::model_frames(all.len(), every)
                    .map(|i| (i, all[i].clone()))
                    .collect();
                Ok(crate::lod::interpolate_steps(&steps, all.len()))
            }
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

    /// [`Self::step_batch`] with the streams split into `threads` contiguous chunks
    /// ([`split_ranges`]), each stepped on its own scoped thread with its own workspace
    /// (`workspaces` grows to the chunk count and is reused between calls). The results are
    /// bit-identical to [`Self::step_batch`] for any thread count (tested). Non-finite input
    /// is refused before any stream moves.
    pub fn step_batch_threads(
        &self,
        workspaces: &mut Vec<Workspace>,
        states: &mut [&mut StreamState],
        features: &[[f32; FEATURE_DIM]],
        threads: usize,
    ) -> Result<Vec<PoseEstimate>> {
        crate::estimator::check_batch(states.len(), features)?;
        let ranges = split_ranges(states.len(), threads);
        if workspaces.len() < ranges.len().max(1) {
            workspaces.resize_with(ranges.len().max(1), Workspace::default);
        }
        if ranges.len() <= 1 {
            return self.step_batch(&mut workspaces[0], states, features);
        }
        // hand each chunk its streams, features and workspace
        let mut rest_states = states;
        let mut jobs = Vec::with_capacity(ranges.len());
        for (r, ws) in ranges.iter().zip(workspaces.iter_mut()) {
            let (chunk, rest) = rest_states.split_at_mut(r.len());
            rest_states = rest;
            jobs.push((chunk, &features[r.clone()], ws));
        }
        let results: Vec<Result<Vec<PoseEstimate>>> = std::thread::scope(|s| {
            let mut jobs = jobs.into_iter();
            let (first_states, first_features, first_ws) = jobs.next().expect("two chunks or more");
            let handles: Vec<_> = jobs
                .map(|(st, f, ws)| s.spawn(move || self.step_batch(ws, st, f)))
                .collect();
            let mut out = vec![self.step_batch(first_ws, first_states, first_features)];
            out.extend(handles.into_iter().map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(candle_core::Error::msg("a stepping thread panicked")))
            }));
            out
        });
        let mut all = Vec::with_capacity(features.len());
        for r in results {
            all.extend(r?);
        }
        Ok(all)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SageConfig;
    use crate::estimator::StreamState;

    #[test]
    fn split_ranges_cover_everything_in_order_and_balanced() {
        for n in 0..12 {
            for parts in 0..6 {
                let r = split_ranges(n, parts);
                assert_eq!(r.iter().map(|r| r.len()).sum::<usize>(), n);
                assert!(r.windows(2).all(|w| w[0].end == w[1].start));
                assert!(r.iter().all(|r| !r.is_empty()));
                assert!(r.len() <= parts.max(1));
                let (lo, hi) = (
                    r.iter().map(|r| r.len()).min(),
                    r.iter().map(|r| r.len()).max(),
                );
                assert!(
                    hi.unwrap_or(0) - lo.unwrap_or(0) <= 1,
                    "{n} over {parts}: {r:?}"
                );
            }
        }
    }

    /// 7 streams stepped 12 frames on 1, 2, 3 and 7 threads: every pose bit-identical.
    #[test]
    fn a_batch_split_over_threads_steps_bit_identically() {
        let cfg = SageConfig::preset("tiny").unwrap();
        let (_, vm) = crate::model::SageModel::random(&cfg, 3, &candle_core::Device::Cpu).unwrap();
        let engine: Engine = FastModel::new(&cfg, &crate::io::varmap_tensors(&vm))
            .unwrap()
            .into();
        let run = |threads: usize| {
            let mut states: Vec<StreamState> = (0..7).map(|i| StreamState::new(40 + i)).collect();
            let mut wss = Vec::new();
            let mut bits = Vec::new();
            for t in 0..12 {
                let f: Vec<[f32; FEATURE_DIM]> = (0..7)
                    .map(|i| {
                        std::array::from_fn(|c| {
                            ((t * 7 + i) as f32 * 0.37 + c as f32 * 0.11).sin() * 0.3
                        })
                    })
                    .collect();
                let mut refs: Vec<&mut StreamState> = states.iter_mut().collect();
                for est in engine
                    .step_batch_threads(&mut wss, &mut refs, &f, threads)
                    .unwrap()
                {
                    bits.extend(est.rot6d.iter().map(|v| v.to_bits()));
                    bits.extend(est.unrefined.iter().map(|v| v.to_bits()));
                }
            }
            (bits, wss.len())
        };
        let (one, w1) = run(1);
        assert_eq!(w1, 1);
        for threads in [2, 3, 7] {
            let (many, w) = run(threads);
            assert_eq!(w, threads);
            assert!(one == many, "{threads} threads differ from one");
        }
        // and non-finite input moves no stream on any thread
        let mut states: Vec<StreamState> = (0..4).map(StreamState::new).collect();
        let mut refs: Vec<&mut StreamState> = states.iter_mut().collect();
        let mut f = vec![[0.1f32; FEATURE_DIM]; 4];
        f[3][5] = f32::NAN;
        assert!(
            engine
                .step_batch_threads(&mut Vec::new(), &mut refs, &f, 2)
                .is_err()
        );
        assert!(states.iter().all(|s| s.frames() == 0));
    }
}
