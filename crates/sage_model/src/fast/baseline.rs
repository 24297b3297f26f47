//! The engine of the regression baseline ([`crate::baseline::Regressor`]).

use super::Workspace;
use super::nn::*;
use crate::POSE_DIM;
use crate::kernels::Mat;
use candle_core::{Device, Result, Tensor};
use sage_motion::features::FEATURE_DIM;
use std::collections::HashMap;

/// The inference engine of the regression baseline ([`crate::baseline::Regressor`]): the same
/// forward pass on plain buffers, only the last frame read out (tested equal to the candle
/// module to ≤ 1e-4), so its latency compares with SAGE's engine like for like.
#[derive(Clone, Debug)]
pub struct FastRegressor {
    /// The configuration.
    pub config: crate::baseline::RegressionConfig,
    embed: (Mat, Vec<f32>),
    pos: Vec<f32>,
    blocks: Vec<GptBlock>,
    ln_f: (Vec<f32>, Vec<f32>),
    head: Mat,
    root: HeadWeights,
    body: HeadWeights,
}

impl FastRegressor {
    /// Copies the weights (named as the [`crate::baseline::Regressor`]'s variables).
    pub fn new(
        config: &crate::baseline::RegressionConfig,
        t: &HashMap<String, Tensor>,
    ) -> Result<Self> {
        let s = &config.stack;
        Ok(Self {
            config: config.clone(),
            embed: lin_pair(t, "embed")?,
            pos: crate::nn::sinusoidal_positions(config.window, s.width, &Device::Cpu)?
                .flatten_all()?
                .to_vec1()?,
            blocks: gpt_blocks(t, "stack.", s.layers)?,
            ln_f: pair(t, "stack.ln_f")?,
            head: get_mat(t, "stack.head.weight")?,
            root: [lin_pair(t, "reg_root.0")?, lin_pair(t, "reg_root.2")?],
            body: [lin_pair(t, "reg_body.0")?, lin_pair(t, "reg_body.2")?],
        })
    }

    /// Last-frame local 6D rotations `(B, 132)` of `B` windows `(B, T, 54)` (already
    /// canonicalised).
    pub fn forward_last(&self, windows: &[f32], batch: usize, ws: &mut Workspace) -> Vec<f32> {
        let (t, w) = (self.config.window, self.config.stack.width);
        let n = batch * t;
        ws.h.resize(n * w, 0.0);
        linear(
            windows,
            n,
            FEATURE_DIM,
            &self.embed.0,
            Some(&self.embed.1),
            w,
            &mut ws.h,
        );
        for (r, row) in ws.h.chunks_exact_mut(w).enumerate() {
            for (v, p) in row.iter_mut().zip(&self.pos[(r % t) * w..][..w]) {
                *v += p;
            }
        }
        let d = Dims {
            batch,
            len: t,
            width: w,
            heads: self.config.stack.heads,
            mlp: self.config.stack.mlp,
        };
        gpt_stack(&self.blocks, d, ws);
        ws.tmp.resize(batch * w, 0.0);
        for b in 0..batch {
            ws.tmp[b * w..(b + 1) * w].copy_from_slice(&ws.h[(b * t + t - 1) * w..(b * t + t) * w]);
        }
        ws.n.resize(batch * w, 0.0);
        let ln_f = RowPost::Affine(&self.ln_f.0, &self.ln_f.1);
        layer_norm_into(&ws.tmp, &mut ws.n, w, 1e-5, ln_f);
        linear(&ws.n, batch, w, &self.head, None, w, &mut ws.tmp);
        let mut out = vec![0.0; batch * POSE_DIM];
        rotation_heads(&ws.tmp, batch, w, &self.root, &self.body, &mut out);
        out
    }
}
