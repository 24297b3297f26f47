//! The disentangled VQ-VAE of one body part (upper: 14 joints, lower: 9), sparse-conditioned.
//!
//! Encoder: the sparse input `(B, T, 3, 18)` goes through a 1×1 conv from 3 tracker channels to
//! `J` joint channels (`up_sparse`), is concatenated with each joint's 6D rotation (`J × 24`) and
//! embedded (`emb`); `Conv1d(k=3, p=1)` + `MaxPool1d(2)` halve the time axis (20 → 10); then the
//! encoder stack, `quant_emb`, and the product quantizer. Decoder: `post_quant_emb`, the decoder
//! stack, `ConvTranspose1d(k=3, s=2)` back to 20 frames (first output frame dropped), the final
//! norm/head, and `reg_body` (`Linear → ReLU → Linear(J × 6)`).

use crate::config::{SageConfig, VqVaeConfig};
use crate::nn::{Conv1x1, Head, Stack, UpConv};
use crate::nn::{Linear, linear};
use crate::quantizer::{ProductQuantizer, Quantized};
use candle_core::{Module, Result, Tensor};
use candle_nn::{Conv1d, Conv1dConfig, VarBuilder, conv1d};

/// Which body part.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    /// Joints `sage_body::skeleton::UPPER_BODY`.
    Upper,
    /// Joints `sage_body::skeleton::LOWER_BODY`.
    Lower,
    /// All 22 joints (the "w/o disentanglement" ablation, `SageConfig::disentangled = false`).
    Full,
}

impl Part {
    /// The part's SMPL joints.
    pub fn joints(self) -> &'static [usize] {
        match self {
            Part::Upper => &sage_body::skeleton::UPPER_BODY,
            Part::Lower => &sage_body::skeleton::LOWER_BODY,
            Part::Full => &ALL_JOINTS,
        }
    }
}

const ALL_JOINTS: [usize; sage_body::NUM_JOINTS] = {
    let mut a = [0; sage_body::NUM_JOINTS];
    let mut i = 0;
    while i < a.len() {
        a[i] = i;
        i += 1;
    }
    a
};

/// One VQ-VAE.
#[derive(Clone, Debug)]
pub struct VqVae {
    part: Part,
    up_sparse: Conv1x1,
    emb: Linear,
    down_conv: Conv1d,
    encoder: Stack,
    quant_emb: Linear,
    /// The product quantizer.
    pub quantizer: ProductQuantizer,
    post_quant_emb: Linear,
    decoder: Stack,
    up_conv: UpConv,
    reg_body: Head,
}

impl VqVae {
    /// Builds the VQ-VAE of `part`.
    pub fn new(cfg: &SageConfig, part: Part, vb: VarBuilder) -> Result<Self> {
        let v: &VqVaeConfig = match part {
            Part::Upper | Part::Full => &cfg.vqvae_upper,
            Part::Lower => &cfg.vqvae_lower,
        };
        let j = part.joints().len();
        let w = v.encoder.width;
        let e = &v.encoder;
        let d = &v.decoder;
        Ok(Self {
            part,
            up_sparse: Conv1x1::new(3, j, vb.pp("up_sparse"))?,
            emb: linear(j * 24, w, vb.pp("emb"))?,
            down_conv: conv1d(
                w,
                w,
                3,
                Conv1dConfig {
                    padding: 1,
                    ..Default::default()
                },
                vb.pp("encoder_stacks.0.down_conv.conv"),
            )?,
            encoder: Stack::new(
                w,
                e.heads,
                e.mlp,
                e.layers,
                cfg.window,
                vb.pp("encoder_stacks.0"),
            )?,
            quant_emb: linear(w, cfg.latent_dim, vb.pp("quant_emb"))?,
            quantizer: ProductQuantizer::new(
                cfg.latent_dim,
                v.n_codebooks,
                v.codebook_size,
                vb.pp("quantizer"),
            )?
            .with_cvq(v.cvq),
            post_quant_emb: linear(cfg.latent_dim, w, vb.pp("post_quant_emb"))?,
            decoder: Stack::new(
                w,
                d.heads,
                d.mlp,
                d.layers,
                cfg.window,
                vb.pp("decoder_stacks.0"),
            )?,
            up_conv: UpConv::new(w, vb.pp("decoder_stacks.0.up_conv.conv"))?,
            reg_body: Head::new(w, w, j * 6, vb.pp("reg_body"))?,
        })
    }

    /// The body part.
    pub fn part(&self) -> Part {
        self.part
    }

    /// Continuous latent `(B, T/2, latent)` of `rot6d (B, T, J, 6)` given `sparse (B, T, 3, 18)`.
    pub fn encode(&self, rot6d: &Tensor, sparse: &Tensor, train: bool) -> Result<Tensor> {
        let (b, t, _, _) = sparse.dims4()?;
        let j = self.part.joints().len();
        let s = self
            .up_sparse
            .forward(&sparse.reshape((b * t, 3, 18))?)?
            .reshape((b, t, j, 18))?;
        let x = Tensor::cat(&[&s, rot6d], 3)?.reshape((b, t, j * 24))?;
        let x = self.emb.forward(&x)?; // (B, T, W)
        let x = self.down_conv.forward(&x.transpose(1, 2)?.contiguous()?)?; // (B, W, T)
        let (_, w, _) = x.dims3()?;
        let x = x
            .reshape((b, w, t / 2, 2))?
            .max(3)?
            .transpose(1, 2)?
            .contiguous()?; // (B, T/2, W)
        let x = self
            .encoder
            .finish(&self.encoder.blocks(&x, train)?, train)?;
        self.quant_emb.forward(&x)
    }

    /// Quantises a latent (straight-through).
    pub fn quantize(&self, z: &Tensor) -> Result<Quantized> {
        self.quantizer.forward(z)
    }

    /// [`VqVae::quantize`] for the VQ-VAE's own training stage (with the CVQ contrastive term
    /// when the config asks for it).
    pub fn quantize_train(&self, z: &Tensor) -> Result<Quantized> {
        self.quantizer.forward_train(z)
    }

    /// 6D rotations `(B, 2L, J, 6)` of a latent `(B, L, latent)`.
    pub fn decode(&self, z: &Tensor, train: bool) -> Result<Tensor> {
        let (b, l, _) = z.dims3()?;
        let x = self.post_quant_emb.forward(z)?;
        let x = self.decoder.blocks(&x, train)?;
        let x = self.up_conv.forward(&x)?;
        let x = self.decoder.finish(&x, train)?;
        let j = self.part.joints().len();
        self.reg_body.forward(&x)?.reshape((b, 2 * l, j, 6))
    }
}
