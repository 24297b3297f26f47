//! The product quantizer: the latent is split into `n_codebooks` chunks, each quantised to the
//! nearest (squared L2) of its own `codebook_size` codes; straight-through gradient.
//!
//! Loss per token (as the official code): `mean((sg[zq] − z)²) + β · mean((zq − sg[z])²)` with
//! β = 1.

use candle_core::{D, Result, Tensor};
use candle_nn::VarBuilder;

/// Output of the quantizer.
#[derive(Clone, Debug)]
pub struct Quantized {
    /// Quantised latent with the straight-through estimator: forward value = codes, gradient to
    /// the encoder = identity.
    pub z_q: Tensor,
    /// Code indices `(B, L, n_codebooks)`.
    pub indices: Tensor,
    /// Commitment + codebook loss (scalar).
    pub loss: Tensor,
}

/// Product quantizer (`embeddings.{k}.weight`, each `(codebook_size, chunk)`).
#[derive(Clone, Debug)]
pub struct ProductQuantizer {
    books: Vec<Tensor>,
    /// Usage EMA kept for the dead-code re-initialisation of training (`embed_prob`).
    pub embed_prob: Tensor,
    chunk: usize,
    /// β of the loss.
    pub beta: f64,
}

impl ProductQuantizer {
    /// `dim` split into `n` chunks of `dim / n`, `size` codes each.
    pub fn new(dim: usize, n: usize, size: usize, vb: VarBuilder) -> Result<Self> {
        let chunk = dim / n;
        let init = candle_nn::Init::Uniform {
            lo: -1.0 / size as f64,
            up: 1.0 / size as f64,
        };
        let books = (0..n)
            .map(|k| vb.get_with_hints((size, chunk), &format!("embeddings.{k}.weight"), init))
            .collect::<Result<_>>()?;
        let embed_prob = vb.get_with_hints((size, n), "embed_prob", candle_nn::Init::Const(0.0))?;
        Ok(Self {
            books,
            embed_prob,
            chunk,
            beta: 1.0,
        })
    }

    /// Number of sub-codebooks.
    pub fn n_codebooks(&self) -> usize {
        self.books.len()
    }

    /// The codebook of chunk `k`.
    pub fn codebook(&self, k: usize) -> &Tensor {
        &self.books[k]
    }

    /// Nearest-code indices `(N,)` of rows `x (N, chunk)` in book `k`.
    pub fn nearest(&self, x: &Tensor, k: usize) -> Result<Tensor> {
        let e = &self.books[k];
        let d = (x
            .sqr()?
            .sum_keepdim(1)?
            .broadcast_sub(&(x.matmul(&e.t()?)? * 2.0)?)?)
        .broadcast_add(&e.sqr()?.sum(1)?.unsqueeze(0)?)?;
        d.argmin(D::Minus1)
    }

    /// Quantises `z (B, L, dim)`.
    pub fn forward(&self, z: &Tensor) -> Result<Quantized> {
        let (b, l, dim) = z.dims3()?;
        let flat = z.reshape((b * l, dim))?;
        let mut q = Vec::with_capacity(self.books.len());
        let mut idx = Vec::with_capacity(self.books.len());
        for k in 0..self.books.len() {
            let x = flat.narrow(1, k * self.chunk, self.chunk)?.contiguous()?;
            let i = self.nearest(&x, k)?;
            q.push(self.books[k].index_select(&i, 0)?);
            idx.push(i);
        }
        let zq = Tensor::cat(&q, 1)?.reshape((b, l, dim))?;
        let indices = Tensor::stack(&idx, 1)?.reshape((b, l, self.books.len()))?;
        let commit = (zq.detach() - z)?.sqr()?.mean_all()?;
        let codebook = (&zq - z.detach())?.sqr()?.mean_all()?;
        let loss = (commit + (codebook * self.beta)?)?;
        // straight-through: value of zq, gradient of z
        let z_q = (z + (&zq - z)?.detach())?;
        Ok(Quantized { z_q, indices, loss })
    }
}
