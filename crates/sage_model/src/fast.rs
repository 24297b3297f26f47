//! The inference engine: the same forward pass as the candle modules, on plain `f32` buffers
//! with the kernels of [`crate::kernels`] (a matrix product against weights transposed once at
//! load, vectorised activations; AVX2+FMA when the CPU has them), for the hot path of a game
//! frame.
//!
//! At batch 1 the networks are small enough that candle's per-operation overhead (a few µs per
//! tensor op, hundreds of ops per frame) dominates; this engine runs the same arithmetic with
//! weights copied once into the kernels' layout and a workspace that is reused between calls, so
//! the per-frame path does no allocation after the first frame. It also computes only what
//! inference keeps: the decoder's last output frame (the transposed convolution's last frame
//! depends on the last latent frame only), and it skips a final DDIM step whose update does not
//! depend on the model. Tests hold it equal to the candle modules (≤ 1e-4).

use crate::config::SageConfig;
use crate::diffusion::timestep_embedding;
use crate::kernels::{self, Mat};
use crate::schedule::Schedule;
use candle_core::{Device, Result, Tensor};
use sage_motion::features::FEATURE_DIM;
use std::collections::HashMap;

/// Counting the floating-point work the engine does: 2 FLOPs per multiply-add in its matrix
/// products, attention and time convolutions (elementwise work — norms, activations, softmax,
/// the DDIM update — is not counted; it is a few percent of the products). Off unless a
/// [`flops::count`] is running on the thread; one thread-local check per product otherwise.
pub mod flops {
    use std::cell::Cell;

    thread_local! {
        static COUNT: Cell<Option<u64>> = const { Cell::new(None) };
    }

    /// Adds `n` FLOPs to the running count of this thread, if any.
    #[inline]
    pub(crate) fn add(n: usize) {
        COUNT.with(|c| {
            if let Some(v) = c.get() {
                c.set(Some(v + n as u64));
            }
        });
    }

    /// Runs `f` and returns its result with the FLOPs the engine did in it on this thread.
    pub fn count<R>(f: impl FnOnce() -> R) -> (R, u64) {
        let outer = COUNT.with(|c| c.replace(Some(0)));
        let r = f();
        let n = COUNT.with(|c| c.get()).unwrap_or(0);
        // a count running outside this one goes on with this one's work in it
        COUNT.with(|c| c.set(outer.map(|o| o + n)));
        (r, n)
    }
}

fn get(t: &HashMap<String, Tensor>, name: &str) -> Result<Vec<f32>> {
    let v = t
        .get(name)
        .ok_or_else(|| candle_core::Error::msg(format!("engine: missing tensor {name}")))?;
    v.flatten_all()?.to_vec1::<f32>()
}

/// A linear layer's weight `(out, in, …)` as a [`Mat`] (`out` rows).
fn get_mat(t: &HashMap<String, Tensor>, name: &str) -> Result<Mat> {
    let v = t
        .get(name)
        .ok_or_else(|| candle_core::Error::msg(format!("engine: missing tensor {name}")))?;
    let rows = v.dims().first().copied().unwrap_or(1);
    Ok(Mat::from_rows(&v.flatten_all()?.to_vec1::<f32>()?, rows))
}

/// `(weight, bias)` of the linear layer `name`.
fn lin_pair(t: &HashMap<String, Tensor>, name: &str) -> Result<(Mat, Vec<f32>)> {
    Ok((
        get_mat(t, &format!("{name}.weight"))?,
        get(t, &format!("{name}.bias"))?,
    ))
}

/// `out (n × m) = x (n × k) · wᵀ (+ bias)`, `w` the layer's `(m, k)` weight
/// ([`kernels::matmul`]).
#[allow(clippy::too_many_arguments)]
fn linear(x: &[f32], n: usize, k: usize, w: &Mat, b: Option<&[f32]>, m: usize, out: &mut [f32]) {
    assert!(
        w.k() == k && w.m() == m,
        "linear: weight {}×{} used as {m}×{k}",
        w.m(),
        w.k()
    );
    flops::add(2 * n * k * m);
    kernels::matmul(x, n, w, b, out);
}

fn layer_norm(x: &mut [f32], dim: usize, eps: f32, affine: Option<(&[f32], &[f32])>) {
    for row in x.chunks_exact_mut(dim) {
        let mean = row.iter().sum::<f32>() / dim as f32;
        let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / dim as f32;
        let inv = 1.0 / (var + eps).sqrt();
        match affine {
            Some((w, b)) => {
                for ((v, wi), bi) in row.iter_mut().zip(w).zip(b) {
                    *v = (*v - mean) * inv * wi + bi;
                }
            }
            None => {
                for v in row.iter_mut() {
                    *v = (*v - mean) * inv;
                }
            }
        }
    }
}

/// Self-attention over `batch` sequences of `len` tokens: `q, k, v` read from rows of `qkv`
/// (row stride `stride`, at column offsets `oq, ok, ov`), result `(batch·len, width)`.
#[allow(clippy::too_many_arguments)]
fn attention(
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
                    let s = qi.iter().zip(kj).map(|(a, c)| a * c).sum::<f32>() * scale;
                    scores[j] = s;
                    max = max.max(s);
                }
                let mut sum = 0.0;
                for s in scores.iter_mut() {
                    *s = kernels::exp(*s - max);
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
}

/// `y[b, o, :] = Σ_t w[o, t] · x[b, t, :] + bias[o]` — a 1×1 conv over the time axis.
#[allow(clippy::too_many_arguments)]
fn time_conv(
    x: &[f32],
    batch: usize,
    t_in: usize,
    t_out: usize,
    width: usize,
    w: &[f32],
    bias: &[f32],
    out: &mut [f32],
) {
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
}

/// The sparse-input encoder shared by the diffusion models and the decoder: a 1×1 conv from 3
/// tracker channels to `joints` (over the 18 features), a linear layer, and the 1×1 time conv.
#[derive(Clone, Debug)]
struct CondEncoder {
    joints: usize,
    w1: Vec<f32>,
    b1: Vec<f32>,
    w2: Mat,
    b2: Vec<f32>,
    out: usize,
    wt: Vec<f32>,
    bt: Vec<f32>,
}

impl CondEncoder {
    fn new(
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
    fn forward(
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
        for r in 0..n {
            let x = &sparse[r * 54..][..54];
            for jj in 0..j {
                for c in 0..18 {
                    let mut s = self.b1[jj];
                    for i in 0..3 {
                        s += self.w1[jj * 3 + i] * x[i * 18 + c];
                    }
                    virt[(r * j + jj) * 18 + c] = s;
                }
            }
        }
        linear(virt, n, j * 18, &self.w2, Some(&self.b2), self.out, enc);
        out.resize(batch * (t / 2) * self.out, 0.0);
        time_conv(enc, batch, t, t / 2, self.out, &self.wt, &self.bt, out);
    }
}

/// Weights of one transformer block: fused `q | k | v` projection, output projection, MLP.
#[derive(Clone, Debug)]
struct BlockWeights {
    qkv_w: Mat,
    qkv_b: Vec<f32>,
    proj_w: Mat,
    proj_b: Vec<f32>,
    fc1_w: Mat,
    fc1_b: Vec<f32>,
    fc2_w: Mat,
    fc2_b: Vec<f32>,
}

type DitBlock = BlockWeights;

/// Sizes of a transformer stack.
#[derive(Clone, Copy, Debug)]
struct Dims {
    batch: usize,
    len: usize,
    width: usize,
    heads: usize,
    mlp: usize,
}

/// One pre-norm block on `ws.h` (`B·L × W`): `h += g1 ⊙ proj(attn(norm(h, 0)))`, then
/// `h += g2 ⊙ fc2(act(fc1(norm(h, 1))))`. `norm(buf, k)` normalises (and for DiT modulates) a
/// copy of `h` for sub-block `k`; `gates` are the DiT gates (none for minGPT blocks).
fn transformer_block(
    b: &BlockWeights,
    d: Dims,
    norm: &dyn Fn(&mut [f32], usize),
    gates: Option<(&[f32], &[f32])>,
    act: fn(&mut [f32]),
    ws: &mut Workspace,
) {
    let (w, n) = (d.width, d.batch * d.len);
    let residual = |h: &mut [f32], y: &[f32], g: Option<&[f32]>| match g {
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
    };
    ws.n.clear();
    ws.n.extend_from_slice(&ws.h);
    norm(&mut ws.n, 0);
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
    residual(&mut ws.h, &ws.tmp, gates.map(|g| g.0));
    ws.n.clear();
    ws.n.extend_from_slice(&ws.h);
    norm(&mut ws.n, 1);
    ws.mlp.resize(n * d.mlp, 0.0);
    linear(&ws.n, n, w, &b.fc1_w, Some(&b.fc1_b), d.mlp, &mut ws.mlp);
    act(&mut ws.mlp);
    linear(&ws.mlp, n, d.mlp, &b.fc2_w, Some(&b.fc2_b), w, &mut ws.tmp);
    residual(&mut ws.h, &ws.tmp, gates.map(|g| g.1));
}

#[derive(Clone, Debug)]
struct Diffusion {
    cond: CondEncoder,
    init: Option<(Mat, Vec<f32>)>,
    align_w: Vec<f32>,
    align_b: Vec<f32>,
    down_x: Mat, // (w, lat)
    down_c: Mat, // (w, w)
    down_b: Vec<f32>,
    blocks: Vec<DitBlock>,
    last_w: Mat,
    last_b: Vec<f32>,
    /// `[step][block]` → 6·w modulation (shift1, scale1, gate1, shift2, scale2, gate2).
    modulation: Vec<Vec<Vec<f32>>>,
    coefs: Vec<(f32, f32, bool)>,
    width: usize,
    heads: usize,
    mlp: usize,
    latent: usize,
}

impl Diffusion {
    fn new(cfg: &SageConfig, t: &HashMap<String, Tensor>, lower: bool) -> Result<Self> {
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
    fn sample(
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

    fn block(&self, blk: &DitBlock, m: &[f32], batch: usize, l: usize, ws: &mut Workspace) {
        let w = self.width;
        let part = |k: usize| &m[k * w..(k + 1) * w];
        let norm = |buf: &mut [f32], sub: usize| {
            layer_norm(buf, w, 1e-6, None);
            let (sh, sc) = (part(3 * sub), part(3 * sub + 1));
            for row in buf.chunks_exact_mut(w) {
                for ((v, s), c) in row.iter_mut().zip(sh).zip(sc) {
                    *v = *v * (1.0 + c) + s;
                }
            }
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

#[derive(Clone, Debug)]
struct GptBlock {
    ln1: (Vec<f32>, Vec<f32>),
    ln2: (Vec<f32>, Vec<f32>),
    /// query, key, value stacked as one `(3w, w)` projection; `mlp.0` / `mlp.2` as fc1 / fc2.
    w: BlockWeights,
}

#[derive(Clone, Debug)]
struct Decoder {
    cond: CondEncoder,
    pq_w: Mat,
    pq_b: Vec<f32>,
    pos: Vec<f32>,
    blocks: Vec<GptBlock>,
    up_last_w: Mat, // tap 2 as (out, in)
    up_b: Vec<f32>,
    ln_f: (Vec<f32>, Vec<f32>),
    head: Mat,
    root: HeadWeights,
    body: HeadWeights,
    width: usize,
    heads: usize,
    mlp: usize,
    cond_dim: usize,
    /// Latents taken (`SageConfig::n_latents`: 2, or 1 when not disentangled).
    n_latents: usize,
}

impl Decoder {
    fn new(cfg: &SageConfig, t: &HashMap<String, Tensor>) -> Result<Self> {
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
    fn forward_last(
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
        layer_norm(
            &mut ws.tmp[..batch * w],
            w,
            1e-5,
            Some((&self.ln_f.0, &self.ln_f.1)),
        );
        ws.n.resize(batch * w, 0.0);
        linear(&ws.tmp, batch, w, &self.head, None, w, &mut ws.n);
        rotation_heads(&ws.n, batch, w, &self.root, &self.body, out);
    }
}

/// `Linear → ReLU → Linear` weights (`.0` and `.2` as `(weight, bias)` pairs).
type HeadWeights = [(Mat, Vec<f32>); 2];

/// The root (6) and body (126) heads on `x (B, w)` into `out (B, 132)`.
fn rotation_heads(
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
            out[b * 132 + off..b * 132 + off + dim].copy_from_slice(&y[b * dim..(b + 1) * dim]);
        }
    }
}

/// `(weight, bias)` of the layer `name`.
fn pair(t: &HashMap<String, Tensor>, name: &str) -> Result<(Vec<f32>, Vec<f32>)> {
    Ok((
        get(t, &format!("{name}.weight"))?,
        get(t, &format!("{name}.bias"))?,
    ))
}

/// The minGPT blocks `{prefix}blocks.{i}.` of a [`crate::nn::Stack`].
fn gpt_blocks(t: &HashMap<String, Tensor>, prefix: &str, layers: usize) -> Result<Vec<GptBlock>> {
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
fn gpt_stack(blocks: &[GptBlock], d: Dims, ws: &mut Workspace) {
    for blk in blocks {
        let norm = |buf: &mut [f32], sub: usize| {
            let (lw, lb) = if sub == 0 { &blk.ln1 } else { &blk.ln2 };
            layer_norm(buf, d.width, 1e-5, Some((lw, lb)));
        };
        transformer_block(&blk.w, d, &norm, None, kernels::gelu_erf_inplace, ws);
    }
}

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
        layer_norm(&mut ws.tmp, w, 1e-5, Some((&self.ln_f.0, &self.ln_f.1)));
        ws.n.resize(batch * w, 0.0);
        linear(&ws.tmp, batch, w, &self.head, None, w, &mut ws.n);
        let mut out = vec![0.0; batch * 132];
        rotation_heads(&ws.n, batch, w, &self.root, &self.body, &mut out);
        out
    }
}

#[derive(Clone, Debug)]
struct GruLayer {
    w_ih: Mat,
    w_hh: Mat,
    b_ih: Vec<f32>,
    b_hh: Vec<f32>,
    input: usize,
}

/// Reusable buffers (one per thread of inference).
#[derive(Clone, Debug, Default)]
pub struct Workspace {
    a: Vec<f32>,
    cond: Vec<f32>,
    condp: Vec<f32>,
    cat: Vec<f32>,
    lat_in: Vec<f32>,
    aligned: Vec<f32>,
    h: Vec<f32>,
    n: Vec<f32>,
    qkv: Vec<f32>,
    att: Vec<f32>,
    tmp: Vec<f32>,
    mlp: Vec<f32>,
    x0: Vec<f32>,
    scores: Vec<f32>,
    gi: Vec<f32>,
    gh: Vec<f32>,
}

/// The inference engine for one configuration.
#[derive(Clone, Debug)]
pub struct FastModel {
    /// The configuration.
    pub config: SageConfig,
    upper: Diffusion,
    /// `None` for a non-disentangled model.
    lower: Option<Diffusion>,
    decoder: Decoder,
    gru: Vec<GruLayer>,
    out_w: Mat,
    out_b: Vec<f32>,
}

impl FastModel {
    /// Copies the weights (named as in [`crate::io`]) into the engine.
    pub fn new(config: &SageConfig, tensors: &HashMap<String, Tensor>) -> Result<Self> {
        let h = config.refiner.hidden;
        let gru = (0..config.refiner.layers)
            .map(|k| {
                let p = format!("refiner.refine_net.l{k}.");
                Ok(GruLayer {
                    w_ih: get_mat(tensors, &format!("{p}weight_ih_l0"))?,
                    w_hh: get_mat(tensors, &format!("{p}weight_hh_l0"))?,
                    b_ih: get(tensors, &format!("{p}bias_ih_l0"))?,
                    b_hh: get(tensors, &format!("{p}bias_hh_l0"))?,
                    input: if k == 0 { 132 } else { h },
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            config: config.clone(),
            upper: Diffusion::new(config, tensors, false)?,
            lower: config
                .disentangled
                .then(|| Diffusion::new(config, tensors, true))
                .transpose()?,
            decoder: Decoder::new(config, tensors)?,
            gru,
            out_w: get_mat(tensors, "refiner.linear.weight")?,
            out_b: get(tensors, "refiner.linear.bias")?,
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
        let mut out = vec![0.0; batch * 132];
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
        let h = self.config.refiner.hidden;
        let mut input = x.to_vec();
        for (layer, s) in self.gru.iter().zip(state.iter_mut()) {
            ws.gi.resize(batch * 3 * h, 0.0);
            ws.gh.resize(batch * 3 * h, 0.0);
            linear(
                &input,
                batch,
                layer.input,
                &layer.w_ih,
                Some(&layer.b_ih),
                3 * h,
                &mut ws.gi,
            );
            linear(
                s,
                batch,
                h,
                &layer.w_hh,
                Some(&layer.b_hh),
                3 * h,
                &mut ws.gh,
            );
            for b in 0..batch {
                let gi = &ws.gi[b * 3 * h..(b + 1) * 3 * h];
                let gh = &ws.gh[b * 3 * h..(b + 1) * 3 * h];
                let hs = &mut s[b * h..(b + 1) * h];
                for i in 0..h {
                    let r = kernels::sigmoid(gi[i] + gh[i]);
                    let z = kernels::sigmoid(gi[h + i] + gh[h + i]);
                    let n = kernels::tanh(gi[2 * h + i] + r * gh[2 * h + i]);
                    hs[i] = z * hs[i] + (1.0 - z) * n;
                }
            }
            input.clone_from(s);
        }
        let mut out = vec![0.0; batch * 132];
        linear(
            &input,
            batch,
            h,
            &self.out_w,
            Some(&self.out_b),
            132,
            &mut out,
        );
        for (o, xi) in out.iter_mut().zip(x) {
            *o += xi;
        }
        out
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
