//! The regression baseline, AvatarPoser style (Jiang et al., ECCV 2022): a transformer encoder
//! over the sparse-input window, read out at the last frame by two MLP heads (global orientation
//! and body rotations) → 22 local 6D rotations. No latent spaces, no diffusion, no refiner.
//!
//! It takes the same input as SAGE (the `(T, 54)` window, canonicalised the same way), predicts
//! the same output, and trains with the SAGE decoder's loss (6D rotations + head-aligned FK
//! positions, `train::stages::pose_loss`), so the comparison isolates the model. It
//! exists to test the paper's claims (`docs/ablations.md`), not for the plugin.
//!
//! Layers: `embed` Linear(54 → width); a [`Stack`] (sinusoidal positions, pre-norm blocks,
//! final norm and head); `reg_root` and `reg_body` [`Head`]s (width → width → 6 / 126) on the
//! last frame. AvatarPoser itself feeds the window without positional encoding; ours adds it
//! like every other transformer in this crate.

use crate::POSE_DIM;
use crate::config::{Canonicalization, StackConfig};
use crate::estimator::PoseEstimate;
use crate::nn::{Head, Linear, Stack, linear};
use candle_core::{DType, Device, Module, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use sage_motion::features::{FEATURE_DIM, SparseFeatures};
use serde::{Deserialize, Serialize};

/// Size of the regression baseline.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RegressionConfig {
    /// Preset name.
    pub name: String,
    /// Input window (frames).
    pub window: usize,
    /// The transformer.
    pub stack: StackConfig,
    /// Input canonicalisation (as [`crate::SageConfig::canonicalization`]).
    pub canonicalization: Canonicalization,
}

/// Names of the regression presets.
pub const REGRESSION_PRESETS: [&str; 2] = ["regression-64", "regression-128"];

impl RegressionConfig {
    /// A preset: `regression-64` (≈ 0.82 M parameters, the size of `cpu-64`'s inference
    /// networks, 0.78 M) and `regression-128` (≈ 2.4 M, about `cpu-128`'s).
    pub fn preset(name: &str) -> Option<Self> {
        let (width, heads, layers) = match name {
            "regression-64" => (128, 4, 4),
            "regression-128" => (192, 4, 5),
            _ => return None,
        };
        Some(Self {
            name: name.into(),
            window: 20,
            stack: StackConfig {
                width,
                heads,
                mlp: 4 * width,
                layers,
            },
            canonicalization: Canonicalization::HeadRelativeYaw,
        })
    }

    /// Parameter count of this size.
    pub fn parameters(&self) -> Result<usize> {
        let varmap = VarMap::new();
        Regressor::new(
            self,
            VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
        )?;
        Ok(parameter_count(&varmap))
    }

    /// Checks the sizes.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.window < 1 {
            return Err("window must be ≥ 1".into());
        }
        if self.stack.heads == 0 || !self.stack.width.is_multiple_of(self.stack.heads) {
            return Err(format!(
                "width {} not divisible by {} heads",
                self.stack.width, self.stack.heads
            ));
        }
        Ok(())
    }
}

/// The regression network.
#[derive(Clone, Debug)]
pub struct Regressor {
    embed: Linear,
    stack: Stack,
    reg_root: Head,
    reg_body: Head,
    /// Its config.
    pub config: RegressionConfig,
}

impl Regressor {
    /// Builds the network.
    pub fn new(cfg: &RegressionConfig, vb: VarBuilder) -> Result<Self> {
        let s = &cfg.stack;
        Ok(Self {
            embed: linear(FEATURE_DIM, s.width, vb.pp("embed"))?,
            stack: Stack::new(
                s.width,
                s.heads,
                s.mlp,
                s.layers,
                cfg.window,
                vb.pp("stack"),
            )?,
            reg_root: Head::new(s.width, s.width, 6, vb.pp("reg_root"))?,
            reg_body: Head::new(s.width, s.width, 126, vb.pp("reg_body"))?,
            config: cfg.clone(),
        })
    }

    /// A network with seeded random weights and the `VarMap` holding them.
    pub fn random(cfg: &RegressionConfig, seed: u64, dev: &Device) -> Result<(Self, VarMap)> {
        let varmap = VarMap::new();
        Self::new(cfg, VarBuilder::from_varmap(&varmap, DType::F32, dev))?;
        crate::model::seeded_init(&varmap, seed)?;
        let m = Self::new(cfg, VarBuilder::from_varmap(&varmap, DType::F32, dev))?;
        Ok((m, varmap))
    }

    /// Last-frame local 6D rotations `(B, 132)` (root, then joints 1–21) of windows
    /// `sparse (B, T, 3, 18)` or `(B, T, 54)`.
    pub fn forward(&self, sparse: &Tensor, train: bool) -> Result<Tensor> {
        let (b, t) = (sparse.dim(0)?, sparse.dim(1)?);
        let x = self.embed.forward(&sparse.reshape((b, t, FEATURE_DIM))?)?;
        let x = self.stack.blocks(&x, train)?;
        let x = self
            .stack
            .finish(&x.narrow(1, t - 1, 1)?.squeeze(1)?, train)?;
        Tensor::cat(&[self.reg_root.forward(&x)?, self.reg_body.forward(&x)?], 1)
    }
}

/// A forward pass of the baseline: the candle [`Regressor`] or its engine
/// ([`crate::fast::FastRegressor`]).
pub trait RegressionForward {
    /// The configuration.
    fn config(&self) -> &RegressionConfig;
    /// Last-frame outputs `(B, 132)` of `batch` canonicalised windows `(B, T, 54)`; `ws` is the
    /// engine's reusable workspace (unused by the candle module).
    fn last_frames(
        &self,
        windows: &[f32],
        batch: usize,
        ws: &mut crate::fast::Workspace,
    ) -> Result<Vec<f32>>;
}

impl RegressionForward for Regressor {
    fn config(&self) -> &RegressionConfig {
        &self.config
    }

    fn last_frames(
        &self,
        windows: &[f32],
        batch: usize,
        _: &mut crate::fast::Workspace,
    ) -> Result<Vec<f32>> {
        let shape = (batch, self.config.window, FEATURE_DIM);
        let x = Tensor::from_slice(windows, shape, &Device::Cpu)?;
        self.forward(&x, false)?.flatten_all()?.to_vec1()
    }
}

impl RegressionForward for crate::fast::FastRegressor {
    fn config(&self) -> &RegressionConfig {
        &self.config
    }

    fn last_frames(
        &self,
        windows: &[f32],
        batch: usize,
        ws: &mut crate::fast::Workspace,
    ) -> Result<Vec<f32>> {
        Ok(self.forward_last(windows, batch, ws))
    }
}

/// Offline inference of a whole feature sequence, `batch` windows at a time (windows built and
/// canonicalised exactly as for SAGE, first frame repeated in front).
pub fn estimate_clip_regression<M: RegressionForward + ?Sized>(
    model: &M,
    features: &SparseFeatures,
    batch: usize,
) -> Result<Vec<PoseEstimate>> {
    if features.data.iter().any(|v| !v.is_finite()) {
        candle_core::bail!("non-finite features");
    }
    let cfg = model.config();
    let n = features.num_frames();
    let mut ws = crate::fast::Workspace::default();
    let mut out = Vec::with_capacity(n);
    let mut start = 0;
    while start < n {
        let b = batch.max(1).min(n - start);
        let (windows, yaws) = crate::estimator::feature_windows(
            cfg.window,
            cfg.canonicalization,
            features,
            start..start + b,
        );
        let y = model.last_frames(&windows, b, &mut ws)?;
        for i in 0..b {
            let p = &y[i * POSE_DIM..(i + 1) * POSE_DIM];
            out.push(crate::estimator::pose_from_output(p, p, yaws[i]));
        }
        start += b;
    }
    Ok(out)
}

/// Parameter count.
pub fn parameter_count(varmap: &VarMap) -> usize {
    varmap
        .data()
        .lock()
        .expect("varmap lock")
        .values()
        .map(|v| v.as_tensor().elem_count())
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_sized_like_the_sage_presets() {
        let (_, vm) = Regressor::random(
            &RegressionConfig::preset("regression-64").unwrap(),
            1,
            &Device::Cpu,
        )
        .unwrap();
        let n = parameter_count(&vm);
        assert!((700_000..950_000).contains(&n), "{n}");
        for p in REGRESSION_PRESETS {
            RegressionConfig::preset(p).unwrap().validate().unwrap();
        }
    }

    #[test]
    fn output_shape_and_determinism() {
        let cfg = RegressionConfig::preset("regression-64").unwrap();
        let (m, _) = Regressor::random(&cfg, 3, &Device::Cpu).unwrap();
        let x = Tensor::ones((2, 20, 3, 18), DType::F32, &Device::Cpu).unwrap();
        let y = m.forward(&x, false).unwrap();
        assert_eq!(y.dims(), &[2, POSE_DIM]);
        let (m2, _) = Regressor::random(&cfg, 3, &Device::Cpu).unwrap();
        let d = (y - m2.forward(&x, false).unwrap())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert_eq!(d, 0.0);
    }

    #[test]
    fn engine_equals_the_candle_module() {
        let cfg = RegressionConfig::preset("regression-64").unwrap();
        let (m, vm) = Regressor::random(&cfg, 5, &Device::Cpu).unwrap();
        let (b, t) = (3, cfg.window);
        let x: Vec<f32> = (0..b * t * FEATURE_DIM)
            .map(|i| ((i * 7919 % 1000) as f32 / 500.0 - 1.0) * 0.8)
            .collect();
        let want: Vec<f32> = m
            .forward(
                &Tensor::from_vec(x.clone(), (b, t, FEATURE_DIM), &Device::Cpu).unwrap(),
                false,
            )
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let engine =
            crate::fast::FastRegressor::new(&cfg, &crate::io::varmap_tensors(&vm)).unwrap();
        let got = engine.forward_last(&x, b, &mut crate::fast::Workspace::default());
        assert_eq!(got.len(), want.len());
        let d = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(d <= 1e-4, "engine vs candle: {d}");
        assert!(want.iter().any(|v| v.abs() > 1e-2), "a trivial output");
    }
}
