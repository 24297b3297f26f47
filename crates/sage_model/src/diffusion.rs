//! Stratified latent diffusion: a condition encoder and a DiT denoiser with x0-prediction.
//!
//! Condition encoder: sparse `(B, 20, 3, 18)` → 1×1 conv 3 → 22 virtual joints
//! (`cond_encoder`) → flatten 396 → `cond_encoder2` → `(B, 20, W)`. Denoiser: sinusoidal
//! timestep embedding (`[cos | sin]`, max period 1e4) + MLP; the condition goes through a 1×1
//! conv over the time axis (20 → 10, `sparse_up_conv`); the noisy latent through a 1×1 conv over
//! time (`align_net`; for the lower model first `[upper latent | noisy lower] → down_dim_init` and
//! `upper_align_net`), is concatenated with the condition as `[latent | cond]` and projected by
//! `down_dim`; then DiT blocks (LayerNorm without affine, adaLN from the timestep only,
//! tanh-GELU MLP) and `last`. No positional embedding.
//!
//! For speed the `down_dim` product is split into its latent and condition halves, so the
//! condition half is computed once per window for all DDIM steps, and every block's adaLN
//! modulation is precomputed per DDIM step (it depends only on the timestep).

use crate::config::{DiffusionConfig, SageConfig};
use crate::nn::{Conv1x1, LayerNorm, attention};
use crate::nn::{Linear, linear};
use crate::schedule::Schedule;
use candle_core::{D, Device, Module, Result, Tensor};
use candle_nn::VarBuilder;

/// Sinusoidal timestep embedding `[cos | sin]` of `(B,)` timesteps, `(B, dim)`.
pub fn timestep_embedding(t: &[f32], dim: usize, device: &Device) -> Result<Tensor> {
    let half = dim / 2;
    let mut v = Vec::with_capacity(t.len() * dim);
    for &ti in t {
        let args: Vec<f64> = (0..half)
            .map(|i| ti as f64 * (-(10000f64).ln() * i as f64 / half as f64).exp())
            .collect();
        v.extend(args.iter().map(|a| a.cos() as f32));
        v.extend(args.iter().map(|a| a.sin() as f32));
    }
    Tensor::from_vec(v, (t.len(), dim), device)
}

/// One DiT block with adaLN modulation.
#[derive(Clone, Debug)]
pub struct DitBlock {
    norm: LayerNorm,
    qkv: Linear,
    proj: Linear,
    fc1: Linear,
    fc2: Linear,
    ada: Linear,
    heads: usize,
}

impl DitBlock {
    fn new(w: usize, heads: usize, mlp: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            norm: LayerNorm::plain(w, 1e-6, vb.device())?,
            qkv: linear(w, 3 * w, vb.pp("attn.qkv"))?,
            proj: linear(w, w, vb.pp("attn.proj"))?,
            fc1: linear(w, mlp, vb.pp("mlp.fc1"))?,
            fc2: linear(mlp, w, vb.pp("mlp.fc2"))?,
            ada: linear(w, 6 * w, vb.pp("adaLN_modulation.1"))?,
            heads,
        })
    }

    /// adaLN modulation `(B, 6, W)` of a timestep embedding `(B, W)`: shift/scale/gate of the
    /// attention branch, then of the MLP branch.
    pub fn modulation(&self, c: &Tensor) -> Result<Tensor> {
        let (b, w) = c.dims2()?;
        self.ada.forward(&c.silu()?)?.reshape((b, 6, w))
    }

    /// `(B, L, W)` with modulation `(B, 6, W)`.
    pub fn forward(&self, x: &Tensor, m: &Tensor, train: bool) -> Result<Tensor> {
        let get = |i: usize| m.narrow(1, i, 1); // (B, 1, W)
        let (sh1, sc1, g1, sh2, sc2, g2) = (get(0)?, get(1)?, get(2)?, get(3)?, get(4)?, get(5)?);
        let modulate = |h: &Tensor, sh: &Tensor, sc: &Tensor| {
            crate::ops::add_rows(&crate::ops::mul_rows(h, &(sc + 1.0)?)?, sh)
        };
        let h = modulate(&self.norm.forward(x, train)?, &sh1, &sc1)?;
        let qkv = self.qkv.forward(&h)?;
        let w = x.dim(D::Minus1)?;
        let a = attention(
            &qkv.narrow(2, 0, w)?,
            &qkv.narrow(2, w, w)?,
            &qkv.narrow(2, 2 * w, w)?,
            self.heads,
            train,
        )?;
        let x = (x + crate::ops::mul_rows(&self.proj.forward(&a)?, &g1)?)?;
        let h = modulate(&self.norm.forward(&x, train)?, &sh2, &sc2)?;
        let h = self
            .fc2
            .forward(&crate::ops::gelu_tanh(&self.fc1.forward(&h)?)?)?;
        x + crate::ops::mul_rows(&h, &g2)?
    }
}

/// A condition encoding computed once per window and reused by every DDIM step.
#[derive(Clone, Debug)]
pub struct Condition {
    /// The condition half of `down_dim` plus its bias, `(B, L, W)`.
    pub projected: Tensor,
}

/// Upper or lower latent diffusion model.
#[derive(Clone, Debug)]
pub struct LatentDiffusion {
    cond_encoder: Conv1x1,
    cond_encoder2: Linear,
    t_mlp0: Linear,
    t_mlp2: Linear,
    sparse_up_conv: Conv1x1,
    align_net: Conv1x1,
    /// `Some` for the lower model: `[upper | noisy lower] → latent`.
    down_dim_init: Option<Linear>,
    down_x: Tensor,
    down_c: Tensor,
    down_b: Tensor,
    blocks: Vec<DitBlock>,
    last: Linear,
    time_dim: usize,
    schedule: Schedule,
    /// Precomputed modulations `[step][block]`, each `(1, 6, W)`.
    step_modulations: Vec<Vec<Tensor>>,
}

impl LatentDiffusion {
    /// The upper (`lower = false`) or lower model. Weight names follow the official code with the
    /// denoiser under `denoiser.` (see `crate::io` for the rename table).
    pub fn new(cfg: &SageConfig, lower: bool, vb: VarBuilder) -> Result<Self> {
        let d: &DiffusionConfig = if lower {
            &cfg.diffusion_lower
        } else {
            &cfg.diffusion_upper
        };
        let (w, lat, t2) = (d.width, cfg.latent_dim, cfg.window / 2);
        // the stratified lower model takes the upper latent; the parallel one does not
        let takes_upper = lower && cfg.stratified;
        let dn = vb.pp("denoiser");
        let down = linear(lat + w, w, dn.pp("down_dim"))?;
        let dw = down.weight();
        let blocks = (0..d.blocks)
            .map(|i| DitBlock::new(w, d.heads, w * d.mlp_ratio, dn.pp(format!("blocks.{i}"))))
            .collect::<Result<Vec<_>>>()?;
        let m = Self {
            cond_encoder: Conv1x1::new(3, d.cond_joints, vb.pp("cond_encoder"))?,
            cond_encoder2: linear(d.cond_joints * 18, w, vb.pp("cond_encoder2"))?,
            t_mlp0: linear(d.time_dim, w, dn.pp("embed_timestep.mlp.0"))?,
            t_mlp2: linear(w, w, dn.pp("embed_timestep.mlp.2"))?,
            sparse_up_conv: Conv1x1::new(cfg.window, t2, dn.pp("sparse_up_conv"))?,
            align_net: Conv1x1::new(
                t2,
                t2,
                dn.pp(if takes_upper {
                    "upper_align_net"
                } else {
                    "align_net"
                }),
            )?,
            down_dim_init: if takes_upper {
                Some(linear(2 * lat, lat, dn.pp("down_dim_init"))?)
            } else {
                None
            },
            down_x: dw.narrow(1, 0, lat)?.t()?,
            down_c: dw.narrow(1, lat, w)?.t()?,
            down_b: down.bias().expect("linear has a bias").clone(),
            blocks,
            last: linear(w, lat, dn.pp("last"))?,
            time_dim: d.time_dim,
            schedule: Schedule::new(cfg.sampler.train_steps, cfg.sampler.ddim_steps),
            step_modulations: Vec::new(),
        };
        Ok(m)
    }

    /// Recomputes the per-step adaLN modulations (after weights change).
    pub fn precompute(&mut self) -> Result<()> {
        let dev = self.down_b.device().clone();
        let mut all = Vec::new();
        for &t in &self.schedule.timesteps.clone() {
            let c = self.time_embed(&[t as f32], &dev, false)?;
            all.push(
                self.blocks
                    .iter()
                    .map(|b| b.modulation(&c))
                    .collect::<Result<Vec<_>>>()?,
            );
        }
        self.step_modulations = all;
        Ok(())
    }

    /// The schedule.
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    fn time_embed(&self, t: &[f32], dev: &Device, _train: bool) -> Result<Tensor> {
        let e = timestep_embedding(t, self.time_dim, dev)?;
        self.t_mlp2.forward(&self.t_mlp0.forward(&e)?.silu()?)
    }

    /// Encodes the sparse input `(B, T, 3, 18)` once per window.
    pub fn condition(&self, sparse: &Tensor) -> Result<Condition> {
        self.condition_masked(sparse, None)
    }

    /// [`Self::condition`] with training's augmentation: where `mask (B, J)` is 1, that
    /// virtual joint's channel is replaced by 0.01 for the whole window.
    pub fn condition_masked(&self, sparse: &Tensor, mask: Option<&Tensor>) -> Result<Condition> {
        let (b, t, _, _) = sparse.dims4()?;
        let c = self
            .cond_encoder
            .forward(&sparse.reshape((b * t, 3, 18))?)?;
        let c = match mask {
            Some(m) => {
                let j = c.dim(1)?;
                let m = m
                    .reshape((b, 1, j, 1))?
                    .broadcast_as((b, t, j, 1))?
                    .reshape((b * t, j, 1))?;
                let keep = (1.0 - &m)?;
                (c.broadcast_mul(&keep)? + (m * 0.01)?.broadcast_as(c.shape())?)?
            }
            None => c,
        };
        let c = self.cond_encoder2.forward(&c.reshape((b, t, ()))?)?; // (B, T, W)
        let c = self.sparse_up_conv.forward(&c)?; // (B, T/2, W)
        let projected =
            crate::ops::add_bias(&crate::ops::matmul_rows(&c, &self.down_c)?, &self.down_b)?;
        Ok(Condition { projected })
    }

    /// Predicted x0 `(B, L, latent)` from the noisy latent at timestep(s) `t`, with
    /// modulations either precomputed for DDIM step `step` or computed from `t` (training).
    fn denoise(
        &self,
        x_t: &Tensor,
        upper: Option<&Tensor>,
        cond: &Condition,
        m: &[Tensor],
        train: bool,
    ) -> Result<Tensor> {
        let x = match (&self.down_dim_init, upper) {
            (Some(init), Some(u)) => init.forward(&Tensor::cat(&[u, x_t], 2)?)?,
            (None, None) => x_t.clone(),
            (None, Some(_)) => candle_core::bail!("this model takes no upper latent"),
            (Some(_), None) => candle_core::bail!("the lower model needs the upper latent"),
        };
        let x = self.align_net.forward(&x)?;
        let mut h = crate::ops::matmul_rows(&x, &self.down_x)?.broadcast_add(&cond.projected)?;
        for (b, mb) in self.blocks.iter().zip(m) {
            h = b.forward(&h, mb, train)?;
        }
        self.last.forward(&h)
    }

    /// x0 prediction at arbitrary per-sample training timesteps `t (B,)` (used in training).
    pub fn predict_x0(
        &self,
        x_t: &Tensor,
        t: &[f32],
        upper: Option<&Tensor>,
        cond: &Condition,
        train: bool,
    ) -> Result<Tensor> {
        let c = self.time_embed(t, x_t.device(), train)?;
        let m = self
            .blocks
            .iter()
            .map(|b| b.modulation(&c))
            .collect::<Result<Vec<_>>>()?;
        self.denoise(x_t, upper, cond, &m, train)
    }

    /// DDIM sampling from `noise (B, L, latent)` (already scaled by the initial-noise factor).
    /// A final step whose coefficients are `x_prev = x_t` (x0-prediction with
    /// `set_alpha_to_one = false` at t = 0) is skipped: its output does not depend on the model.
    pub fn sample(
        &self,
        noise: &Tensor,
        upper: Option<&Tensor>,
        cond: &Condition,
    ) -> Result<Tensor> {
        self.ddim(noise, upper, cond, false)
    }

    /// DDIM sampling that recomputes every modulation from the current weights, so gradients
    /// reach the denoiser through the whole chain (the decoder stage's joint fine-tuning).
    pub fn sample_with_grad(
        &self,
        noise: &Tensor,
        upper: Option<&Tensor>,
        cond: &Condition,
    ) -> Result<Tensor> {
        self.ddim(noise, upper, cond, true)
    }

    fn ddim(
        &self,
        noise: &Tensor,
        upper: Option<&Tensor>,
        cond: &Condition,
        train: bool,
    ) -> Result<Tensor> {
        let mut x = noise.clone();
        let b = x.dim(0)?;
        for step in 0..self.schedule.timesteps.len() {
            let (a, bb) = self.schedule.ddim_coefficients(step);
            if a.abs() < 1e-12 && (bb - 1.0).abs() < 1e-12 {
                continue;
            }
            let x0 = match self.step_modulations.get(step).filter(|_| !train) {
                Some(m) => self.denoise(&x, upper, cond, m, false)?,
                None => {
                    let t = self.schedule.timesteps[step] as f32;
                    self.predict_x0(&x, &vec![t; b], upper, cond, train)?
                }
            };
            x = ((x0 * a)? + (x * bb)?)?;
        }
        Ok(x)
    }

    /// Number of denoiser evaluations per sample.
    pub fn evaluations(&self) -> usize {
        (0..self.schedule.timesteps.len())
            .filter(|&s| {
                let (a, b) = self.schedule.ddim_coefficients(s);
                !(a.abs() < 1e-12 && (b - 1.0).abs() < 1e-12)
            })
            .count()
    }
}
