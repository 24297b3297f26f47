//! The engine's latent diffusion model ([`crate::diffusion::LatentDiffusion`]): the condition
//! encoder, the DiT denoiser with its modulation precomputed per DDIM step, and the DDIM chain
//! (x0-prediction), on plain buffers.

use super::Workspace;
use super::nn::*;
use crate::config::SageConfig;
use crate::diffusion::timestep_embedding;
use crate::kernels::{self, Mat};
use crate::schedule::Schedule;
use candle_core::{Device, Result, Tensor};
use std::collections::HashMap;

#[derive(Clone, Debug)]
pub(super) struct Diffusion {
    pub(super) cond: CondEncoder,
    pub(super) init: Option<(Mat, Vec<f32>)>,
    pub(super) align_w: Vec<f32>,
    pub(super) align_b: Vec<f32>,
    pub(super) down_x: Mat, // (w, lat)
    pub(super) down_c: Mat, // (w, w)
    pub(super) down_b: Vec<f32>,
    pub(super) blocks: Vec<DitBlock>,
    pub(super) last_w: Mat,
    pub(super) last_b: Vec<f32>,
    /// `[step][block]` → 6·w modulation (shift1, scale1, gate1, shift2, scale2, gate2).
    pub(super) modulation: Vec<Vec<Vec<f32>>>,
    pub(super) coefs: Vec<(f32, f32, bool)>,
    pub(super) width: usize,
    pub(super) heads: usize,
    pub(super) mlp: usize,
    pub(super) latent: usize,
}

impl Diffusion {
    pub(super) fn new(cfg: &SageConfig, t: &HashMap<String, Tensor>, lower: bool) -> Result<Self> {
        let d = if lower {
            &cfg.diffusion_lower
        } else {
            &cfg.diffusion_upper
        };
        let p = if lower {
            "diffusion_lower."
        } else {
            "diffusion_upper."
        };
        let dn = format!("{p}denoiser.");
        let takes_upper = lower && cfg.stratified;
        let (w, lat) = (d.width, cfg.latent_dim);
        let down = get(t, &format!("{dn}down_dim.weight"))?; // (w, lat + w)
        let mut down_x = Vec::with_capacity(w * lat);
        let mut down_c = Vec::with_capacity(w * w);
        for r in 0..w {
            down_x.extend_from_slice(&down[r * (lat + w)..r * (lat + w) + lat]);
            down_c.extend_from_slice(&down[r * (lat + w) + lat..(r + 1) * (lat + w)]);
        }
        let blocks = (0..d.blocks)
            .map(|i| {
                let b = format!("{dn}blocks.{i}.");
                Ok(DitBlock {
                    qkv_w: get_mat(t, &format!("{b}attn.qkv.weight"))?,
                    qkv_b: get(t, &format!("{b}attn.qkv.bias"))?,
                    proj_w: get_mat(t, &format!("{b}attn.proj.weight"))?,
                    proj_b: get(t, &format!("{b}attn.proj.bias"))?,
                    fc1_w: get_mat(t, &format!("{b}mlp.fc1.weight"))?,
                    fc1_b: get(t, &format!("{b}mlp.fc1.bias"))?,
                    fc2_w: get_mat(t, &format!("{b}mlp.fc2.weight"))?,
                    fc2_b: get(t, &format!("{b}mlp.fc2.bias"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        // Per-step modulations: timestep embedding → MLP → SiLU → each block's adaLN linear.
        let sched = Schedule::new(cfg.sampler.train_steps, cfg.sampler.ddim_steps);
        let (m0w, m0b) = (
            get_mat(t, &format!("{dn}embed_timestep.mlp.0.weight"))?,
            get(t, &format!("{dn}embed_timestep.mlp.0.bias"))?,
        );
        let (m2w, m2b) = (
            get_mat(t, &format!("{dn}embed_timestep.mlp.2.weight"))?,
            get(t, &format!("{dn}embed_timestep.mlp.2.bias"))?,
        );
        let ada: Vec<(Mat, Vec<f32>)> = (0..d.blocks)
            .map(|i| {
                Ok((
                    get_mat(t, &format!("{dn}blocks.{i}.adaLN_modulation.1.weight"))?,
                    get(t, &format!("{dn}blocks.{i}.adaLN_modulation.1.bias"))?,
                ))
            })
            .collect::<Result<_>>()?;
        let mut modulation = Vec::new();
        for &ts in &sched.timesteps {
            let e: Vec<f32> = timestep_embedding(&[ts as f32], d.time_dim, &Device::Cpu)?
                .flatten_all()?
                .to_vec1()?;
            let mut h = vec![0.0; w];
            linear(&e, 1, d.time_dim, &m0w, Some(&m0b), w, &mut h);
            kernels::silu_inplace(&mut h);
            let mut c = vec![0.0; w];
            linear(&h, 1, w, &m2w, Some(&m2b), w, &mut c);
            kernels::silu_inplace(&mut c);
            modulation.push(
                ada.iter()
                    .map(|(aw, ab)| {
                        let mut m = vec![0.0; 6 * w];
                        linear(&c, 1, w, aw, Some(ab), 6 * w, &mut m);
                        m
                    })
                    .collect(),
            );
        }
        let coefs = (0..sched.timesteps.len())
            .map(|s| {
                let (a, b) = sched.ddim_coefficients(s);
                (
                    a as f32,
                    b as f32,
                    a.abs() < 1e-12 && (b - 1.0).abs() < 1e-12,
                )
            })
            .collect();
        Ok(Self {
            cond: CondEncoder::new(t, p, "denoiser.", d.cond_joints, w)?,
            init: if takes_upper {
                Some((
                    get_mat(t, &format!("{dn}down_dim_init.weight"))?,
                    get(t, &format!("{dn}down_dim_init.bias"))?,
                ))
            } else {
                None
            },
            align_w: get(
                t,
                &format!(
                    "{dn}{}.weight",
                    if takes_upper {
                        "upper_align_net"
                    } else {
                        "align_net"
                    }
                ),
            )?,
            align_b: get(
                t,
                &format!(
                    "{dn}{}.bias",
                    if takes_upper {
                        "upper_align_net"
                    } else {
                        "align_net"
                    }
                ),
            )?,
            down_x: Mat::from_rows(&down_x, w),
            down_c: Mat::from_rows(&down_c, w),
            down_b: get(t, &format!("{dn}down_dim.bias"))?,
            blocks,
            last_w: get_mat(t, &format!("{dn}last.weight"))?,
            last_b: get(t, &format!("{dn}last.bias"))?,
            modulation,
            coefs,
            width: w,
            heads: d.heads,
            mlp: w * d.mlp_ratio,
            latent: lat,
        })
    }

    /// Samples latents `x (B·L, lat)` in place from their initial noise.
    pub(super) fn sample(
        &self,
        sparse: &[f32],
        batch: usize,
        window: usize,
        upper: Option<&[f32]>,
        x: &mut [f32],
        ws: &mut Workspace,
    ) {
        let (w, lat, l) = (self.width, self.latent, window / 2);
        let n = batch * l;
        self.cond
            .forward(sparse, batch, window, &mut ws.a, &mut ws.cond);
        ws.condp.resize(n * w, 0.0);
        linear(
            &ws.cond,
            n,
            w,
            &self.down_c,
            Some(&self.down_b),
            w,
            &mut ws.condp,
        );
        for (step, &(a, b, skip)) in self.coefs.iter().enumerate() {
            if skip {
                continue;
            }
            // latent input
            ws.lat_in.resize(n * lat, 0.0);
            match (&self.init, upper) {
                (Some((iw, ib)), Some(u)) => {
                    ws.cat.resize(n * 2 * lat, 0.0);
                    for r in 0..n {
                        ws.cat[r * 2 * lat..r * 2 * lat + lat]
                            .copy_from_slice(&u[r * lat..(r + 1) * lat]);
                        ws.cat[r * 2 * lat + lat..(r + 1) * 2 * lat]
                            .copy_from_slice(&x[r * lat..(r + 1) * lat]);
                    }
                    linear(&ws.cat, n, 2 * lat, iw, Some(ib), lat, &mut ws.lat_in);
                }
                _ => ws.lat_in.copy_from_slice(&x[..n * lat]),
            }
            ws.aligned.resize(n * lat, 0.0);
            time_conv(
                &ws.lat_in,
                batch,
                l,
                l,
                lat,
                &self.align_w,
                &self.align_b,
                &mut ws.aligned,
            );
            ws.h.resize(n * w, 0.0);
            linear(&ws.aligned, n, lat, &self.down_x, None, w, &mut ws.h);
            for (h, c) in ws.h.iter_mut().zip(&ws.condp) {
                *h += c;
            }
            for (blk, m) in self.blocks.iter().zip(&self.modulation[step]) {
                self.block(blk, m, batch, l, ws);
            }
            ws.x0.resize(n * lat, 0.0);
            linear(
                &ws.h,
                n,
                w,
                &self.last_w,
                Some(&self.last_b),
                lat,
                &mut ws.x0,
            );
            for (xi, x0) in x[..n * lat].iter_mut().zip(&ws.x0) {
                *xi = a * x0 + b * *xi;
            }
        }
    }

    pub(super) fn block(
        &self,
        blk: &DitBlock,
        m: &[f32],
        batch: usize,
        l: usize,
        ws: &mut Workspace,
    ) {
        let w = self.width;
        let part = |k: usize| &m[k * w..(k + 1) * w];
        let norm = |src: &[f32], dst: &mut [f32], sub: usize| {
            let (shift, scale) = (part(3 * sub), part(3 * sub + 1));
            layer_norm_into(src, dst, w, 1e-6, RowPost::Modulate { shift, scale });
        };
        let d = Dims {
            batch,
            len: l,
            width: w,
            heads: self.heads,
            mlp: self.mlp,
        };
        transformer_block(
            blk,
            d,
            &norm,
            Some((part(2), part(5))),
            kernels::gelu_tanh_inplace,
            ws,
        );
    }
}
