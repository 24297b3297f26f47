//! The full-body decoder: both continuous latents and the sparse input → 22 local 6D rotations.
//!
//! Sparse input `(B, 20, 3, 18)` → 1×1 conv 3 → 22 (`cond_encoder`) → flatten → `cond_encoder2`
//! → 1×1 time-axis conv 20 → 10 (`sparse_up_conv`); `[cond | upper | lower]` → `post_quant_emb`;
//! transformer stack; ×2 transposed-conv upsampling back to 20 frames; final norm/head; two heads
//! `reg_root` (6) and `reg_body` (126), concatenated to `(B, 20, 132)` = root 6D, then joints 1–21.
//! The VQ-VAE decoders are not used at inference; this decoder is trained from scratch.

use crate::config::SageConfig;
use crate::nn::{Conv1x1, Head, Stack, UpConv};
use crate::nn::{Linear, linear};
use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

/// Full-body decoder.
#[derive(Clone, Debug)]
pub struct FullBodyDecoder {
    cond_encoder: Conv1x1,
    cond_encoder2: Linear,
    sparse_up_conv: Conv1x1,
    post_quant_emb: Linear,
    stack: Stack,
    up_conv: UpConv,
    reg_root: Head,
    reg_body: Head,
}

impl FullBodyDecoder {
    /// Builds the decoder.
    pub fn new(cfg: &SageConfig, vb: VarBuilder) -> Result<Self> {
        let d = &cfg.decoder;
        let w = d.stack.width;
        Ok(Self {
            cond_encoder: Conv1x1::new(3, d.cond_joints, vb.pp("cond_encoder"))?,
            cond_encoder2: linear(d.cond_joints * 18, d.cond_dim, vb.pp("cond_encoder2"))?,
            sparse_up_conv: Conv1x1::new(cfg.window, cfg.window / 2, vb.pp("sparse_up_conv"))?,
            post_quant_emb: linear(
                d.cond_dim + cfg.n_latents() * cfg.latent_dim,
                w,
                vb.pp("post_quant_emb"),
            )?,
            stack: Stack::new(
                w,
                d.stack.heads,
                d.stack.mlp,
                d.stack.layers,
                cfg.window,
                vb.pp("decoder_stacks.0"),
            )?,
            up_conv: UpConv::new(w, vb.pp("decoder_stacks.0.up_conv.conv"))?,
            reg_root: Head::new(w, w, 6, vb.pp("reg_root"))?,
            reg_body: Head::new(w, w, 126, vb.pp("reg_body"))?,
        })
    }

    /// `(B, 20, 132)` local 6D rotations from latents `(B, 10, latent)` and sparse `(B, 20, 3, 18)`
    /// (`lower` is `None` for the non-disentangled ablation: `upper` is then the full-body latent).
    pub fn forward(
        &self,
        upper: &Tensor,
        lower: Option<&Tensor>,
        sparse: &Tensor,
        train: bool,
    ) -> Result<Tensor> {
        let (b, t, _, _) = sparse.dims4()?;
        let c = self
            .cond_encoder
            .forward(&sparse.reshape((b * t, 3, 18))?)?;
        let c = self
            .sparse_up_conv
            .forward(&self.cond_encoder2.forward(&c.reshape((b, t, ()))?)?)?;
        let x = match lower {
            Some(lower) => Tensor::cat(&[&c, upper, lower], 2)?,
            None => Tensor::cat(&[&c, upper], 2)?,
        };
        let x = self.post_quant_emb.forward(&x)?;
        let x = self.stack.blocks(&x, train)?;
        let x = self.stack.finish(&self.up_conv.forward(&x)?, train)?;
        Tensor::cat(&[self.reg_root.forward(&x)?, self.reg_body.forward(&x)?], 2)
    }

    /// Only the last frame `(B, 132)` (what inference keeps). The transposed convolution's last
    /// output frame depends on the last two latent frames only, but the stack before it mixes
    /// all of them, so this is the full forward and a slice.
    pub fn forward_last(
        &self,
        upper: &Tensor,
        lower: Option<&Tensor>,
        sparse: &Tensor,
    ) -> Result<Tensor> {
        let y = self.forward(upper, lower, sparse, false)?;
        let t = y.dim(1)?;
        y.narrow(1, t - 1, 1)?.squeeze(1)
    }
}
