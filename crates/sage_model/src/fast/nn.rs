//! Layers of the engine, one for each of [`crate::nn`]'s: linear layers, layer norm,
//! attention, the 1×1 time convolution ([`crate::nn::Conv1x1`]), the transformer blocks of a
//! [`crate::nn::Stack`] and of the DiT ([`crate::diffusion::DitBlock`]), the rotation heads
//! ([`crate::nn::Head`]), and the sparse-input encoder the diffusion models and the decoder share.

use super::{Workspace, flops};
use crate::POSE_DIM;
use crate::kernels::{self, Mat, dispatch};
use candle_core::{Result, Tensor};
use std::collections::HashMap;

pub(super) fn get(t: &HashMap<String, Tensor>, name: &str) -> Result<Vec<f32>> {
    let v = t
        .get(name)
        .ok_or_else(|| candle_core::Error::msg(format!("engine: missing tensor {name}")))?;
    v.flatten_all()?.to_vec1::<f32>()
}

/// A linear layer's weight `(out, in, …)` as a [`Mat`] (`out` rows).
pub(super) fn get_mat(t: &HashMap<String, Tensor>, name: &str) -> Result<Mat> {
    let v = t
        .get(name)
        .ok_or_else(|| candle_core::Error::msg(format!("engine: missing tensor {name}")))?;
    let rows = v.dims().first().copied().unwrap_or(1);
    Ok(Mat::from_rows(&v.flatten_all()?.to_vec1::<f32>()?, rows))
}

/// `(weight, bias)` of the linear layer `name`.
pub(super) fn lin_pair(t: &HashMap<String, Tensor>, name: &str) -> Result<(Mat, Vec<f32>)> {
    Ok((
        get_mat(t, &format!("{name}.weight"))?,
        get(t, &format!("{name}.bias"))?,
    ))
}

/// `out (n × m) = x (n × k) · wᵀ (+ bias)`, `w` the layer's `(m, k)` weight
/// ([`kernels::matmul`]).
#[allow(clippy::too_many_arguments)]
pub(super) fn linear(
    x: &[f32],
    n: usize,
    k: usize,
    w: &Mat,
    b: Option<&[f32]>,
    m: usize,
    out: &mut [f32],
) {
    assert!(
        w.k() == k && w.m() == m,
        "linear: weight {}×{} used as {m}×{k}",
        w.m(),
        w.k()
    );
    flops::add(2 * n * k * m);
    kernels::matmul(x, n, w, b, out);
}

/// What [`layer_norm_into`] does to each normalised row.
#[derive(Clone, Copy)]
pub(super) enum RowPost<'a> {
    /// LayerNorm's own affine map `x ⊙ weight + bias`.
    Affine(&'a [f32], &'a [f32]),
    /// The DiT's adaLN modulation `x ⊙ (1 + scale) + shift`.
    Modulate {
        /// Added after scaling.
        shift: &'a [f32],
        /// Added to 1 and multiplied.
        scale: &'a [f32],
    },
}

/// LayerNorm over rows of `dim` (population variance, `eps` inside the root) of `src` into
/// `dst` (same length), then the row's [`RowPost`]: one pass over each row (no copy of `src`,
/// no separate modulation); the mean and variance sums with eight partial sums.
pub(super) fn layer_norm_into(src: &[f32], dst: &mut [f32], dim: usize, eps: f32, post: RowPost) {
    dispatch!(layer_norm_avx2, fn(src: &[f32], dst: &mut [f32], dim: usize, eps: f32, post: RowPost) {
    for (row, out) in src.chunks_exact(dim).zip(dst.chunks_exact_mut(dim)) {
        let mean = sum8(row, |v| v) / dim as f32;
        let var = sum8(row, |v| (v - mean) * (v - mean)) / dim as f32;
        let inv = 1.0 / (var + eps).sqrt();
        match post {
            RowPost::Affine(w, b) => {
                for (((o, v), wi), bi) in out.iter_mut().zip(row).zip(w).zip(b) {
                    *o = (*v - mean) * inv * wi + bi;
                }
            }
            RowPost::Modulate { shift, scale } => {
                for (((o, v), sh), sc) in out.iter_mut().zip(row).zip(shift).zip(scale) {
                    *o = (*v - mean) * inv * (1.0 + sc) + sh;
                }
            }
        }
    }
    })
}

/// `Σ f(x)` over `x` with eight partial sums (vectorised by the compiler; the order differs from
/// a sequential sum only in rounding).
#[inline(always)]
fn sum8(x: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut acc = [0.0f32; 8];
    let c = x.chunks_exact(8);
    let tail: f32 = c.remainder().iter().map(|&v| f(v)).sum();
    for ch in c {
        for k in 0..8 {
            acc[k] += f(ch[k]);
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `a · b` with eight partial sums (vectorised by the compiler; the order differs from a
/// sequential sum only in rounding).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f32>() + tail
}

/// Self-attention over `batch` sequences of `len` tokens: `q, k, v` read from rows of `qkv`
/// (row stride `stride`, at column offsets `oq, ok, ov`), result `(batch·len, width)`.
#[allow(clippy::too_many_arguments)]
pub(super) fn attention(
    qkv: &[f32],
    stride: usize,
    (oq, ok, ov): (usize, usize, usize),
    batch: usize,
    len: usize,
    width: usize,
    heads: usize,
    out: &mut [f32],
    scores: &mut Vec<f32>,
) {
    dispatch!(attention_avx2, fn(qkv: &[f32], stride: usize, oq: usize, ok: usize, ov: usize, batch: usize, len: usize, width: usize, heads: usize, out: &mut [f32], scores: &mut Vec<f32>) {
    let d = width / heads;
    let scale = 1.0 / (d as f32).sqrt();
    scores.resize(len, 0.0);
    // q·k and p·v: 2 multiply-adds per (sequence, head, query, key, channel)
    flops::add(4 * batch * heads * len * len * d);
    for b in 0..batch {
        for h in 0..heads {
            for i in 0..len {
                let qi = &qkv[(b * len + i) * stride + oq + h * d..][..d];
                let mut max = f32::NEG_INFINITY;
                for j in 0..len {
                    let kj = &qkv[(b * len + j) * stride + ok + h * d..][..d];
                    let s = dot(qi, kj) * scale;
                    scores[j] = s;
                    max = max.max(s);
                }
                // two loops: the first vectorises, the sum keeps its order
                for s in scores.iter_mut() {
                    *s = kernels::exp(*s - max);
                }
                let mut sum = 0.0;
                for s in scores.iter() {
                    sum += *s;
                }
                let o = &mut out[(b * len + i) * width + h * d..][..d];
                o.fill(0.0);
                for j in 0..len {
                    let p = scores[j] / sum;
                    let vj = &qkv[(b * len + j) * stride + ov + h * d..][..d];
                    for (oo, vv) in o.iter_mut().zip(vj) {
                        *oo += p * vv;
                    }
                }
            }
        }
    }
    })
}

/// `y[b, o, :] = Σ_t w[o, t] · x[b, t, :] + bias[o]` — a 1×1 conv over the time axis.
#[allow(clippy::too_many_arguments)]
pub(super) fn time_conv(
    x: &[f32],
    batch: usize,
    t_in: usize,
    t_out: usize,
    width: usize,
    w: &[f32],
    bias: &[f32],
    out: &mut [f32],
) {
    dispatch!(time_conv_avx2, fn(x: &[f32], batch: usize, t_in: usize, t_out: usize, width: usize, w: &[f32], bias: &[f32], out: &mut [f32]) {
    flops::add(2 * batch * t_out * t_in * width);
    for b in 0..batch {
        for o in 0..t_out {
            let dst = &mut out[(b * t_out + o) * width..][..width];
            dst.fill(bias[o]);
            for t in 0..t_in {
                let wt = w[o * t_in + t];
                let src = &x[(b * t_in + t) * width..][..width];
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += wt * s;
                }
            }
        }
    }
    })
}

/// The sparse-input encoder shared by the diffusion models and the decoder: a 1×1 conv from 3
/// tracker channels to `joints` (over the 18 features), a linear layer, and the 1×1 time conv.
#[derive(Clone, Debug)]
pub(super) struct CondEncoder {
    pub(super) joints: usize,
    pub(super) w1: Vec<f32>,
    pub(super) b1: Vec<f32>,
    pub(super) w2: Mat,
    pub(super) b2: Vec<f32>,
    pub(super) out: usize,
    pub(super) wt: Vec<f32>,
    pub(super) bt: Vec<f32>,
}

impl CondEncoder {
    pub(super) fn new(
        t: &HashMap<String, Tensor>,
        p: &str,
        time_prefix: &str,
        joints: usize,
        out: usize,
    ) -> Result<Self> {
        Ok(Self {
            joints,
            w1: get(t, &format!("{p}cond_encoder.weight"))?,
            b1: get(t, &format!("{p}cond_encoder.bias"))?,
            w2: get_mat(t, &format!("{p}cond_encoder2.weight"))?,
            b2: get(t, &format!("{p}cond_encoder2.bias"))?,
            out,
            wt: get(t, &format!("{p}{time_prefix}sparse_up_conv.weight"))?,
            bt: get(t, &format!("{p}{time_prefix}sparse_up_conv.bias"))?,
        })
    }

    /// `(B·T, 54)` → `(B·T/2, out)`.
    pub(super) fn forward(
        &self,
        sparse: &[f32],
        batch: usize,
        t: usize,
        ws: &mut Vec<f32>,
        out: &mut Vec<f32>,
    ) {
        let n = batch * t;
        let j = self.joints;
        ws.resize(n * j * 18 + n * self.out, 0.0);
        let (virt, enc) = ws.split_at_mut(n * j * 18);
        flops::add(2 * n * j * 18 * 3);
        tracker_conv(&sparse[..n * 54], virt, &self.w1, &self.b1, j);
        linear(virt, n, j * 18, &self.w2, Some(&self.b2), self.out, enc);
        out.resize(batch * (t / 2) * self.out, 0.0);
        time_conv(enc, batch, t, t / 2, self.out, &self.wt, &self.bt, out);
    }
}

/// The encoder's 1×1 conv from the 3 trackers to `j` virtual joints, row by row of `sparse`
/// (`54` = 3 × 18 per row) into `virt` (`j × 18` per row): per element the bias, then the three
/// trackers in order (vectorised over the 18 features).
fn tracker_conv(sparse: &[f32], virt: &mut [f32], w1: &[f32], b1: &[f32], j: usize) {
    dispatch!(tracker_conv_avx2, fn(sparse: &[f32], virt: &mut [f32], w1: &[f32], b1: &[f32], j: usize) {
        for (x, rows) in sparse.chunks_exact(54).zip(virt.chunks_exact_mut(j * 18)) {
            for (jj, dst) in rows.chunks_exact_mut(18).enumerate() {
                dst.fill(b1[jj]);
                for i in 0..3 {
                    let w = w1[jj * 3 + i];
                    for (d, v) in dst.iter_mut().zip(&x[i * 18..(i + 1) * 18]) {
                        *d += w * v;
                    }
                }
            }
        }
    })
}

/// Weights of one transformer block: fused `q | k | v` projection, output projection, MLP.
#[derive(Clone, Debug)]
pub(super) struct BlockWeights {
    pub(super) qkv_w: Mat,
    pub(super) qkv_b: Vec<f32>,
    pub(super) proj_w: Mat,
    pub(super) proj_b: Vec<f32>,
    pub(super) fc1_w: Mat,
    pub(super) fc1_b: Vec<f32>,
    pub(super) fc2_w: Mat,
    pub(super) fc2_b: Vec<f32>,
}

pub(super) type DitBlock = BlockWeights;

/// Sizes of a transformer stack.
#[derive(Clone, Copy, Debug)]
pub(super) struct Dims {
    pub(super) batch: usize,
    pub(super) len: usize,
    pub(super) width: usize,
    pub(super) heads: usize,
    pub(super) mlp: usize,
}

/// `h += y`, or with DiT gates `h += g ⊙ y` (`g` one row of `w`, the same for every row).
fn residual(h: &mut [f32], y: &[f32], w: usize, g: Option<&[f32]>) {
    dispatch!(residual_avx2, fn(h: &mut [f32], y: &[f32], w: usize, g: Option<&[f32]>) {
        match g {
            Some(g) => {
                for (row, t) in h.chunks_exact_mut(w).zip(y.chunks_exact(w)) {
                    for ((hv, v), gv) in row.iter_mut().zip(t).zip(g) {
                        *hv += gv * v;
                    }
                }
            }
            None => {
                for (hv, v) in h.iter_mut().zip(y) {
                    *hv += v;
                }
            }
        }
    })
}

/// `norm(src, dst, k)`: writes `src` normalised for sub-block `k` into `dst`.
pub(super) type NormInto<'a> = &'a dyn Fn(&[f32], &mut [f32], usize);

/// One pre-norm block on `ws.h` (`B·L × W`): `h += g1 ⊙ proj(attn(norm(h, 0)))`, then
/// `h += g2 ⊙ fc2(act(fc1(norm(h, 1))))`. `norm(h, out, k)` writes `h` normalised (and for DiT modulated) into `out`, a
/// copy of `h` for sub-block `k`; `gates` are the DiT gates (none for minGPT blocks).
pub(super) fn transformer_block(
    b: &BlockWeights,
    d: Dims,
    norm: NormInto,
    gates: Option<(&[f32], &[f32])>,
    act: fn(&mut [f32]),
    ws: &mut Workspace,
) {
    let (w, n) = (d.width, d.batch * d.len);
    ws.n.resize(n * w, 0.0);
    norm(&ws.h, &mut ws.n, 0);
    ws.qkv.resize(n * 3 * w, 0.0);
    linear(&ws.n, n, w, &b.qkv_w, Some(&b.qkv_b), 3 * w, &mut ws.qkv);
    ws.att.resize(n * w, 0.0);
    attention(
        &ws.qkv,
        3 * w,
        (0, w, 2 * w),
        d.batch,
        d.len,
        w,
        d.heads,
        &mut ws.att,
        &mut ws.scores,
    );
    ws.tmp.resize(n * w, 0.0);
    linear(&ws.att, n, w, &b.proj_w, Some(&b.proj_b), w, &mut ws.tmp);
    residual(&mut ws.h, &ws.tmp, w, gates.map(|g| g.0));
    ws.n.resize(n * w, 0.0);
    norm(&ws.h, &mut ws.n, 1);
    ws.mlp.resize(n * d.mlp, 0.0);
    linear(&ws.n, n, w, &b.fc1_w, Some(&b.fc1_b), d.mlp, &mut ws.mlp);
    act(&mut ws.mlp);
    linear(&ws.mlp, n, d.mlp, &b.fc2_w, Some(&b.fc2_b), w, &mut ws.tmp);
    residual(&mut ws.h, &ws.tmp, w, gates.map(|g| g.1));
}

#[derive(Clone, Debug)]
pub(super) struct GptBlock {
    pub(super) ln1: (Vec<f32>, Vec<f32>),
    pub(super) ln2: (Vec<f32>, Vec<f32>),
    /// query, key, value stacked as one `(3w, w)` projection; `mlp.0` / `mlp.2` as fc1 / fc2.
    pub(super) w: BlockWeights,
}

/// `Linear → ReLU → Linear` weights (`.0` and `.2` as `(weight, bias)` pairs).
pub(super) type HeadWeights = [(Mat, Vec<f32>); 2];

/// The root (6) and body (126) heads on `x (B, w)` into `out (B, 132)`.
pub(super) fn rotation_heads(
    x: &[f32],
    batch: usize,
    w: usize,
    root: &HeadWeights,
    body: &HeadWeights,
    out: &mut [f32],
) {
    let mut hid = vec![0.0; batch * w];
    for (head, off, dim) in [(root, 0usize, 6usize), (body, 6, 126)] {
        linear(x, batch, w, &head[0].0, Some(&head[0].1), w, &mut hid);
        for v in hid.iter_mut() {
            *v = v.max(0.0);
        }
        let mut y = vec![0.0; batch * dim];
        linear(&hid, batch, w, &head[1].0, Some(&head[1].1), dim, &mut y);
        for b in 0..batch {
            out[b * POSE_DIM + off..b * POSE_DIM + off + dim]
                .copy_from_slice(&y[b * dim..(b + 1) * dim]);
        }
    }
}

/// `(weight, bias)` of the layer `name`.
pub(super) fn pair(t: &HashMap<String, Tensor>, name: &str) -> Result<(Vec<f32>, Vec<f32>)> {
    Ok((
        get(t, &format!("{name}.weight"))?,
        get(t, &format!("{name}.bias"))?,
    ))
}

/// The minGPT blocks `{prefix}blocks.{i}.` of a [`crate::nn::Stack`].
pub(super) fn gpt_blocks(
    t: &HashMap<String, Tensor>,
    prefix: &str,
    layers: usize,
) -> Result<Vec<GptBlock>> {
    (0..layers)
        .map(|i| {
            let b = format!("{prefix}blocks.{i}.");
            let p = |n: &str| pair(t, &format!("{b}{n}"));
            let (q, k, v) = (p("attn.query")?, p("attn.key")?, p("attn.value")?);
            let (o, m0, m2) = (p("attn.proj")?, p("mlp.0")?, p("mlp.2")?);
            Ok(GptBlock {
                ln1: p("ln1")?,
                ln2: p("ln2")?,
                w: BlockWeights {
                    qkv_w: Mat::from_rows(
                        &[q.0, k.0, v.0].concat(),
                        q.1.len() + k.1.len() + v.1.len(),
                    ),
                    qkv_b: [q.1, k.1, v.1].concat(),
                    proj_w: Mat::from_rows(&o.0, o.1.len()),
                    proj_b: o.1,
                    fc1_w: Mat::from_rows(&m0.0, m0.1.len()),
                    fc1_b: m0.1,
                    fc2_w: Mat::from_rows(&m2.0, m2.1.len()),
                    fc2_b: m2.1,
                },
            })
        })
        .collect()
}

/// Runs minGPT `blocks` on `ws.h` (`B·L × W`).
pub(super) fn gpt_stack(blocks: &[GptBlock], d: Dims, ws: &mut Workspace) {
    for blk in blocks {
        let norm = |src: &[f32], dst: &mut [f32], sub: usize| {
            let (lw, lb) = if sub == 0 { &blk.ln1 } else { &blk.ln2 };
            layer_norm_into(src, dst, d.width, 1e-5, RowPost::Affine(lw, lb));
        };
        transformer_block(&blk.w, d, &norm, None, kernels::gelu_erf_inplace, ws);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flops_are_counted_per_product_and_only_inside_count() {
        let (n, k, m) = (3, 5, 7);
        let (x, w) = (vec![1.0; n * k], Mat::from_rows(&vec![0.5; m * k], m));
        let mut out = vec![0.0; n * m];
        linear(&x, n, k, &w, None, m, &mut out); // not counting: nothing happens
        let ((), c) = flops::count(|| linear(&x, n, k, &w, None, m, &mut out));
        assert_eq!(c, 2 * 3 * 5 * 7);
        // nested counts: the outer one includes the inner one's work
        let ((), outer) = flops::count(|| {
            linear(&x, n, k, &w, None, m, &mut out);
            let ((), inner) = flops::count(|| linear(&x, n, k, &w, None, m, &mut out));
            assert_eq!(inner, 210);
        });
        assert_eq!(outer, 420);
        let mut scores = Vec::new();
        let qkv = vec![0.1; 2 * 4 * 3 * 8];
        let mut att = vec![0.0; 2 * 4 * 8];
        let ((), a) =
            flops::count(|| attention(&qkv, 24, (0, 8, 16), 2, 4, 8, 2, &mut att, &mut scores));
        assert_eq!(a, 4 * 2 * 2 * 4 * 4 * 4);
    }
}
