//! The engine's full-body decoder ([`crate::decoder::FullBodyDecoder`]): only the last output
//! frame is computed (the transposed convolution's last frame depends on the last latent frame
//! only).

use super::Workspace;
use super::nn::*;
use crate::config::SageConfig;
use crate::kernels::Mat;
use candle_core::{Device, Result, Tensor};
use std::collections::HashMap;

#[derive(Clone, Debug)]
pub(super) struct Decoder {
    pub(super) cond: CondEncoder,
    pub(super) pq_w: Mat,
    pub(super) pq_b: Vec<f32>,
    pub(super) pos: Vec<f32>,
    pub(super) blocks: Vec<GptBlock>,
    pub(super) up_last_w: Mat, // tap 2 as (out, in)
    pub(super) up_b: Vec<f32>,
    pub(super) ln_f: (Vec<f32>, Vec<f32>),
    pub(super) head: Mat,
    pub(super) root: HeadWeights,
    pub(super) body: HeadWeights,
    pub(super) width: usize,
    pub(super) heads: usize,
    pub(super) mlp: usize,
    pub(super) cond_dim: usize,
    /// Latents taken (`SageConfig::n_latents`: 2, or 1 when not disentangled).
    pub(super) n_latents: usize,
}

impl Decoder {
    pub(super) fn new(cfg: &SageConfig, t: &HashMap<String, Tensor>) -> Result<Self> {
        let d = &cfg.decoder;
        let w = d.stack.width;
        let s = "decoder.decoder_stacks.0.";
        let pair = |n: &str| pair(t, n);
        let blocks = gpt_blocks(t, s, d.stack.layers)?;
        let up = get(t, &format!("{s}up_conv.conv.weight"))?; // (in, out, 3)
        let mut up_last_w = vec![0.0; w * w];
        for i in 0..w {
            for o in 0..w {
                up_last_w[o * w + i] = up[(i * w + o) * 3 + 2];
            }
        }
        let pos: Vec<f32> = crate::nn::sinusoidal_positions(cfg.window / 2, w, &Device::Cpu)?
            .flatten_all()?
            .to_vec1()?;
        Ok(Self {
            cond: CondEncoder::new(t, "decoder.", "", d.cond_joints, d.cond_dim)?,
            pq_w: get_mat(t, "decoder.post_quant_emb.weight")?,
            pq_b: get(t, "decoder.post_quant_emb.bias")?,
            pos,
            blocks,
            up_last_w: Mat::from_rows(&up_last_w, w),
            up_b: get(t, &format!("{s}up_conv.conv.bias"))?,
            ln_f: pair(&format!("{s}ln_f"))?,
            head: get_mat(t, &format!("{s}head.weight"))?,
            root: [
                lin_pair(t, "decoder.reg_root.0")?,
                lin_pair(t, "decoder.reg_root.2")?,
            ],
            body: [
                lin_pair(t, "decoder.reg_body.0")?,
                lin_pair(t, "decoder.reg_body.2")?,
            ],
            width: w,
            heads: d.stack.heads,
            mlp: d.stack.mlp,
            cond_dim: d.cond_dim,
            n_latents: cfg.n_latents(),
        })
    }

    /// Last-frame output `(B, 132)`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn forward_last(
        &self,
        sparse: &[f32],
        up: &[f32],
        lo: &[f32],
        batch: usize,
        window: usize,
        lat: usize,
        ws: &mut Workspace,
        out: &mut [f32],
    ) {
        let (w, l) = (self.width, window / 2);
        let n = batch * l;
        self.cond
            .forward(sparse, batch, window, &mut ws.a, &mut ws.cond);
        // `lo` is unused (empty) for a non-disentangled model
        let n_lat = self.n_latents;
        let cin = self.cond_dim + n_lat * lat;
        ws.cat.resize(n * cin, 0.0);
        for r in 0..n {
            let dst = &mut ws.cat[r * cin..(r + 1) * cin];
            dst[..self.cond_dim]
                .copy_from_slice(&ws.cond[r * self.cond_dim..(r + 1) * self.cond_dim]);
            dst[self.cond_dim..self.cond_dim + lat].copy_from_slice(&up[r * lat..(r + 1) * lat]);
            if n_lat == 2 {
                dst[self.cond_dim + lat..].copy_from_slice(&lo[r * lat..(r + 1) * lat]);
            }
        }
        ws.h.resize(n * w, 0.0);
        linear(&ws.cat, n, cin, &self.pq_w, Some(&self.pq_b), w, &mut ws.h);
        for (r, row) in ws.h.chunks_exact_mut(w).enumerate() {
            let p = &self.pos[(r % l) * w..][..w];
            for (v, pi) in row.iter_mut().zip(p) {
                *v += pi;
            }
        }
        let d = Dims {
            batch,
            len: l,
            width: w,
            heads: self.heads,
            mlp: self.mlp,
        };
        gpt_stack(&self.blocks, d, ws);
        // the last output frame of the transposed conv = tap 2 of the last latent frame
        ws.n.resize(batch * w, 0.0);
        for b in 0..batch {
            ws.n[b * w..(b + 1) * w].copy_from_slice(&ws.h[(b * l + l - 1) * w..(b * l + l) * w]);
        }
        ws.tmp.resize(batch * w, 0.0);
        linear(
            &ws.n,
            batch,
            w,
            &self.up_last_w,
            Some(&self.up_b),
            w,
            &mut ws.tmp,
        );
        ws.n.resize(batch * w, 0.0);
        let ln_f = RowPost::Affine(&self.ln_f.0, &self.ln_f.1);
        layer_norm_into(&ws.tmp[..batch * w], &mut ws.n, w, 1e-5, ln_f);
        ws.tmp.resize(batch * w, 0.0);
        linear(&ws.n, batch, w, &self.head, None, w, &mut ws.tmp);
        rotation_heads(&ws.tmp, batch, w, &self.root, &self.body, out);
    }
}
