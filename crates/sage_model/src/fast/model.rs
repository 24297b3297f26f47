//! The engine of the whole model ([`crate::model::SageModel`]): the upper and lower diffusion
//! models, the full-body decoder and the refiner, as the three stages a stream step runs.

use super::Workspace;
use super::decoder::Decoder;
use super::diffusion::Diffusion;
use super::refiner::Refiner;
use crate::POSE_DIM;
use crate::config::SageConfig;
use candle_core::{Result, Tensor};
use std::collections::HashMap;

/// The inference engine for one configuration.
#[derive(Clone, Debug)]
pub struct FastModel {
    /// The configuration.
    pub config: SageConfig,
    upper: Diffusion,
    /// `None` for a non-disentangled model.
    lower: Option<Diffusion>,
    decoder: Decoder,
    refiner: Refiner,
}

impl FastModel {
    /// Copies the weights (named as in [`crate::io`]) into the engine.
    pub fn new(config: &SageConfig, tensors: &HashMap<String, Tensor>) -> Result<Self> {
        Ok(Self {
            config: config.clone(),
            upper: Diffusion::new(config, tensors, false)?,
            lower: config
                .disentangled
                .then(|| Diffusion::new(config, tensors, true))
                .transpose()?,
            decoder: Decoder::new(config, tensors)?,
            refiner: Refiner::new(config, tensors)?,
        })
    }

    /// Denoiser evaluations per part and frame.
    pub fn evaluations(&self) -> usize {
        self.upper.coefs.iter().filter(|c| !c.2).count()
    }

    /// Decoder last-frame outputs `(B, 132)` of `B` windows `(B, T, 54)` with their initial
    /// noise `(B, T/2, latent)` for each part (already scaled).
    pub fn infer_windows(
        &self,
        windows: &[f32],
        batch: usize,
        noise_upper: &[f32],
        noise_lower: &[f32],
        ws: &mut Workspace,
    ) -> Vec<f32> {
        let mut up = noise_upper.to_vec();
        self.sample_upper(windows, batch, &mut up, ws);
        let mut lo = noise_lower.to_vec();
        self.sample_lower(windows, batch, &up, &mut lo, ws);
        self.decode_last(windows, batch, &up, &lo, ws)
    }

    /// Stage 1: samples the upper-body latents `(B, T/2, latent)` of `B` windows, in place from
    /// their initial noise.
    pub fn sample_upper(
        &self,
        windows: &[f32],
        batch: usize,
        latent: &mut [f32],
        ws: &mut Workspace,
    ) {
        self.upper
            .sample(windows, batch, self.config.window, None, latent, ws);
    }

    /// Stage 2: samples the lower-body latents in place from their initial noise, conditioned on
    /// the windows and on the sampled upper latents. Does nothing for a non-disentangled model
    /// (its one latent is sampled by [`FastModel::sample_upper`]).
    pub fn sample_lower(
        &self,
        windows: &[f32],
        batch: usize,
        upper: &[f32],
        latent: &mut [f32],
        ws: &mut Workspace,
    ) {
        if let Some(lower) = &self.lower {
            lower.sample(
                windows,
                batch,
                self.config.window,
                self.config.stratified.then_some(upper),
                latent,
                ws,
            );
        }
    }

    /// Stage 3: the full-body decoder's last frame `(B, 132)` from both sampled latents
    /// (diffusion space; the configured latent scales are applied here) and the windows.
    pub fn decode_last(
        &self,
        windows: &[f32],
        batch: usize,
        upper: &[f32],
        lower: &[f32],
        ws: &mut Workspace,
    ) -> Vec<f32> {
        let cfg = &self.config;
        let (t, lat) = (cfg.window, cfg.latent_dim);
        let [su, sl] = cfg.latent_scale;
        let up = scaled(upper, su);
        let lo = if cfg.disentangled {
            scaled(lower, sl)
        } else {
            std::borrow::Cow::Borrowed(&[][..])
        };
        let mut out = vec![0.0; batch * POSE_DIM];
        self.decoder
            .forward_last(windows, &up, &lo, batch, t, lat, ws, &mut out);
        out
    }

    /// One refiner step for `B` streams: `x (B, 132)` → refined, `state[layer]` `(B, hidden)`.
    pub fn refine_step(
        &self,
        x: &[f32],
        batch: usize,
        state: &mut [Vec<f32>],
        ws: &mut Workspace,
    ) -> Vec<f32> {
        self.refiner.step(x, batch, state, ws)
    }
}

/// `x` times `s`, borrowed when `s` is 1.
fn scaled(x: &[f32], s: f32) -> std::borrow::Cow<'_, [f32]> {
    if s == 1.0 {
        std::borrow::Cow::Borrowed(x)
    } else {
        std::borrow::Cow::Owned(x.iter().map(|v| v * s).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::super::flops;
    use super::*;
    use candle_core::Device;
    use sage_motion::features::FEATURE_DIM;

    #[test]
    fn a_step_of_b_streams_is_b_times_the_work_of_one() {
        let cfg = SageConfig::preset("tiny").unwrap();
        let (_, vm) = crate::model::SageModel::random(&cfg, 1, &Device::Cpu).unwrap();
        let model = FastModel::new(&cfg, &crate::io::varmap_tensors(&vm)).unwrap();
        let work = |b: usize| {
            let mut states: Vec<crate::estimator::StreamState> = (0..b)
                .map(|i| crate::estimator::StreamState::new(i as u64))
                .collect();
            let mut ws = Workspace::default();
            let f = vec![[0.01f32; FEATURE_DIM]; b];
            let mut refs: Vec<&mut crate::estimator::StreamState> = states.iter_mut().collect();
            let (r, n) =
                flops::count(|| crate::estimator::step_batch(&model, &mut ws, &mut refs, &f));
            r.unwrap();
            n
        };
        let one = work(1);
        assert!(one > 100_000, "{one} FLOPs");
        assert_eq!(work(4), 4 * one);
    }
}
