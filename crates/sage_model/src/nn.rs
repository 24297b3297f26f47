//! Building blocks: layer norm, attention, MLPs, 1×1 convolutions, positional encodings.
//!
//! Every module has a `forward(&self, x, train)`: with `train = true` only operations that have a
//! backward pass in candle are used (its fused `layer_norm` and `softmax_last_dim` have none);
//! with `train = false` the fused kernels are used (same values to ~1e-6).

use candle_core::{D, DType, Device, Module, Result, Tensor};
use candle_nn::VarBuilder;

/// A linear layer (PyTorch layout: `weight (out, in)`, `bias (out,)`) that multiplies all
/// leading dimensions at once: `(…, in)` is flattened to one `(N, in)` product rather than
/// candle-nn's batched per-sample products, which matters for small sequences.
#[derive(Clone, Debug)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    /// The weight `(out, in)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias, if any.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let in_dim = *dims.last().expect("at least 1-D");
        let n: usize = dims[..dims.len() - 1].iter().product();
        let y = x.reshape((n, in_dim))?.matmul(&self.weight.t()?)?;
        let y = match &self.bias {
            Some(b) => crate::ops::add_bias(&y, b)?,
            None => y,
        };
        let mut out = dims;
        *out.last_mut().expect("at least 1-D") = self.weight.dim(0)?;
        y.reshape(out)
    }
}

/// `Linear` with bias, PyTorch's default initialisation bounds.
pub fn linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    let l = candle_nn::linear(in_dim, out_dim, vb)?;
    Ok(Linear {
        weight: l.weight().clone(),
        bias: l.bias().cloned(),
    })
}

/// `Linear` without bias.
pub fn linear_no_bias(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    let l = candle_nn::linear_no_bias(in_dim, out_dim, vb)?;
    Ok(Linear {
        weight: l.weight().clone(),
        bias: None,
    })
}

/// Layer normalisation over the last dimension, optionally without affine parameters.
#[derive(Clone, Debug)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    /// With learned `weight` and `bias` (PyTorch names).
    pub fn new(dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(dim, "weight", candle_nn::Init::Const(1.0))?,
            bias: vb.get_with_hints(dim, "bias", candle_nn::Init::Const(0.0))?,
            eps,
        })
    }

    /// Without affine parameters (`elementwise_affine=False`).
    pub fn plain(dim: usize, eps: f64, device: &Device) -> Result<Self> {
        Ok(Self {
            weight: Tensor::ones(dim, DType::F32, device)?,
            bias: Tensor::zeros(dim, DType::F32, device)?,
            eps,
        })
    }

    /// Normalises `x` over its last dimension.
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if train || !x.is_contiguous() {
            crate::ops::layer_norm(x, &self.weight, &self.bias, self.eps as f32)
        } else {
            candle_nn::ops::layer_norm(x, &self.weight, &self.bias, self.eps as f32)
        }
    }
}

fn softmax(x: &Tensor, train: bool) -> Result<Tensor> {
    if train {
        candle_nn::ops::softmax(x, D::Minus1)
    } else {
        candle_nn::ops::softmax_last_dim(x)
    }
}

/// Scaled dot-product attention of `(B, T, C)` queries/keys/values split into `heads`.
pub fn attention(q: &Tensor, k: &Tensor, v: &Tensor, heads: usize, train: bool) -> Result<Tensor> {
    let (b, t, c) = q.dims3()?;
    let d = c / heads;
    let split = |x: &Tensor| x.reshape((b, t, heads, d))?.transpose(1, 2)?.contiguous();
    let (q, k, v) = (split(q)?, split(k)?, split(v)?);
    let att = (q.matmul(&k.t()?)? * (1.0 / (d as f64).sqrt()))?;
    let att = softmax(&att, train)?;
    att.matmul(&v)?.transpose(1, 2)?.reshape((b, t, c))
}

/// minGPT self-attention: separate `key`, `query`, `value` projections and `proj`.
#[derive(Clone, Debug)]
pub struct SelfAttention {
    key: Linear,
    query: Linear,
    value: Linear,
    proj: Linear,
    heads: usize,
}

impl SelfAttention {
    /// `width` channels, `heads` heads.
    pub fn new(width: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            key: linear(width, width, vb.pp("key"))?,
            query: linear(width, width, vb.pp("query"))?,
            value: linear(width, width, vb.pp("value"))?,
            proj: linear(width, width, vb.pp("proj"))?,
            heads,
        })
    }

    /// Non-causal self-attention over `(B, T, C)`.
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let y = attention(
            &self.query.forward(x)?,
            &self.key.forward(x)?,
            &self.value.forward(x)?,
            self.heads,
            train,
        )?;
        self.proj.forward(&y)
    }
}

/// Pre-LN transformer block (minGPT): `x + attn(ln1(x))`, then `x + mlp(ln2(x))`, exact GELU.
#[derive(Clone, Debug)]
pub struct Block {
    ln1: LayerNorm,
    ln2: LayerNorm,
    attn: SelfAttention,
    mlp0: Linear,
    mlp2: Linear,
}

impl Block {
    /// A block of `width` with `heads` heads and an MLP of `mlp` hidden units.
    pub fn new(width: usize, heads: usize, mlp: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            ln1: LayerNorm::new(width, 1e-5, vb.pp("ln1"))?,
            ln2: LayerNorm::new(width, 1e-5, vb.pp("ln2"))?,
            attn: SelfAttention::new(width, heads, vb.pp("attn"))?,
            mlp0: linear(width, mlp, vb.pp("mlp.0"))?,
            mlp2: linear(mlp, width, vb.pp("mlp.2"))?,
        })
    }

    /// `(B, T, C) → (B, T, C)`.
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let x = (x + self.attn.forward(&self.ln1.forward(x, train)?, train)?)?;
        let h = self.mlp0.forward(&self.ln2.forward(&x, train)?)?;
        let h = crate::ops::gelu_erf(&h)?;
        x + self.mlp2.forward(&h)?
    }
}

/// Sinusoidal positional encoding `(1, len, dim)`: `sin` on even, `cos` on odd channels.
pub fn sinusoidal_positions(len: usize, dim: usize, device: &Device) -> Result<Tensor> {
    let mut pe = vec![0f32; len * dim];
    for pos in 0..len {
        for i in (0..dim).step_by(2) {
            let div = (-(i as f64) * (10000f64).ln() / dim as f64).exp();
            pe[pos * dim + i] = (pos as f64 * div).sin() as f32;
            if i + 1 < dim {
                pe[pos * dim + i + 1] = (pos as f64 * div).cos() as f32;
            }
        }
    }
    Tensor::from_vec(pe, (1, len, dim), device)
}

/// A 1×1 convolution `(N, in, L) → (N, out, L)` stored as PyTorch's `Conv1d` weight
/// `(out, in, 1)` and bias `(out,)`, computed as one matrix product.
#[derive(Clone, Debug)]
pub struct Conv1x1 {
    weight: Tensor,
    bias: Tensor,
}

impl Conv1x1 {
    /// `in_ch → out_ch`.
    pub fn new(in_ch: usize, out_ch: usize, vb: VarBuilder) -> Result<Self> {
        let bound = 1.0 / (in_ch as f64).sqrt();
        let w = vb.get_with_hints(
            (out_ch, in_ch, 1),
            "weight",
            candle_nn::Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        let b = vb.get_with_hints(
            out_ch,
            "bias",
            candle_nn::Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        Ok(Self {
            weight: w.squeeze(2)?,
            bias: b,
        })
    }

    /// `(N, in, L) → (N, out, L)`: one `(N·L, in) · (in, out)` product on the channels-last
    /// view (so the weight's and bias's gradients are one product and one column sum, not
    /// candle's reduction of a per-sample broadcast).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = crate::ops::matmul_rows(&x.transpose(1, 2)?, &self.weight.t()?)?;
        crate::ops::add_bias(&y, &self.bias)?.transpose(1, 2)
    }
}

/// `ConvTranspose1d(k=3, stride=2, padding=0)` followed by dropping the first output frame:
/// `(B, L, C) → (B, 2L, C)`, as three matrix products interleaved. PyTorch weight `(in, out, 3)`.
#[derive(Clone, Debug)]
pub struct UpConv {
    weight: Tensor,
    bias: Tensor,
}

impl UpConv {
    /// `channels → channels`.
    pub fn new(channels: usize, vb: VarBuilder) -> Result<Self> {
        let bound = 1.0 / ((channels * 3) as f64).sqrt();
        let init = candle_nn::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        Ok(Self {
            weight: vb.get_with_hints((channels, channels, 3), "weight", init)?,
            bias: vb.get_with_hints(channels, "bias", init)?,
        })
    }

    /// `(B, L, C) → (B, 2L, C)`. Output frame `2m` is tap 1 of input `m`; frame `2m+1` is tap 2
    /// of input `m` plus tap 0 of input `m+1`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, l, c) = x.dims3()?;
        let tap = |k: usize| -> Result<Tensor> {
            crate::ops::matmul_rows(x, &self.weight.narrow(2, k, 1)?.squeeze(2)?)
        };
        let (y0, y1, y2) = (tap(0)?, tap(1)?, tap(2)?);
        let y0_next = Tensor::cat(
            &[
                y0.narrow(1, 1, l - 1)?,
                Tensor::zeros((b, 1, c), x.dtype(), x.device())?,
            ],
            1,
        )?;
        let odd = (y2 + y0_next)?;
        let y = Tensor::stack(&[y1, odd], 2)?.reshape((b, 2 * l, c))?;
        crate::ops::add_bias(&y, &self.bias)
    }
}

/// `Linear → ReLU → Linear` head (`reg_body`, `reg_root`).
#[derive(Clone, Debug)]
pub struct Head {
    l0: Linear,
    l2: Linear,
}

impl Head {
    /// `width → hidden → out`.
    pub fn new(width: usize, hidden: usize, out: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            l0: linear(width, hidden, vb.pp("0"))?,
            l2: linear(hidden, out, vb.pp("2"))?,
        })
    }

    /// Applies the head.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.l2.forward(&self.l0.forward(x)?.relu()?)
    }
}

/// A stack of [`Block`]s with the positional encoding added before the first, a final layer
/// norm and a bias-free head (`pos`, `blocks.N`, `ln_f`, `head`), plus a down- or up-sampling
/// convolution.
#[derive(Clone, Debug)]
pub struct Stack {
    blocks: Vec<Block>,
    ln_f: LayerNorm,
    head: Linear,
    pos: Tensor,
}

impl Stack {
    /// `layers` blocks of `width`; positions for sequences up to `max_len`.
    pub fn new(
        width: usize,
        heads: usize,
        mlp: usize,
        layers: usize,
        max_len: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let blocks = (0..layers)
            .map(|i| Block::new(width, heads, mlp, vb.pp(format!("blocks.{i}"))))
            .collect::<Result<_>>()?;
        Ok(Self {
            blocks,
            ln_f: LayerNorm::new(width, 1e-5, vb.pp("ln_f"))?,
            head: linear_no_bias(width, width, vb.pp("head"))?,
            pos: sinusoidal_positions(max_len, width, vb.device())?,
        })
    }

    /// Positions + blocks on `(B, T, C)`.
    pub fn blocks(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let t = x.dim(1)?;
        let mut x = x.broadcast_add(&self.pos.narrow(1, 0, t)?)?;
        for b in &self.blocks {
            x = b.forward(&x, train)?;
        }
        Ok(x)
    }

    /// Final norm and head.
    pub fn finish(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        self.head.forward(&self.ln_f.forward(x, train)?)
    }
}
