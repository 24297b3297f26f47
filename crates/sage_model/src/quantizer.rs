//! The product quantizer: the latent is split into `n_codebooks` chunks, each quantised to the
//! nearest (squared L2) of its own `codebook_size` codes; straight-through gradient.
//!
//! Loss per token (as the official code): `mean((sg[zq] − z)²) + β · mean((zq − sg[z])²)` with
//! β = 1.
//!
//! With [`crate::config::VqVaeConfig::cvq`] training adds the official code's CVQ-VAE extras
//! (Zheng & Vedaldi 2023, "Online Clustered Codebook"): a contrastive term on sub-books 0 and 1
//! ([`ProductQuantizer::forward_train`]) and, after each optimiser step, the online
//! re-initialisation of rarely used codes ([`ProductQuantizer::cvq_update`]).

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
    /// Commitment + codebook loss (scalar), plus the contrastive term in
    /// [`ProductQuantizer::forward_train`] with CVQ on.
    pub loss: Tensor,
    /// The encoder features `(B·L, dim)`, detached (what [`ProductQuantizer::cvq_update`] pulls
    /// the codes towards).
    pub features: Tensor,
}

/// Usage-EMA decay of the CVQ update.
pub const CVQ_DECAY: f64 = 0.99;
/// Temperature of the CVQ contrastive term.
pub const CVQ_TEMPERATURE: f64 = 0.07;
/// Sub-books that get the contrastive term (the official code's: the first two).
pub const CVQ_CONTRASTIVE_BOOKS: usize = 2;

/// Product quantizer (`embeddings.{k}.weight`, each `(codebook_size, chunk)`).
#[derive(Clone, Debug)]
pub struct ProductQuantizer {
    books: Vec<Tensor>,
    /// Usage EMA kept for the dead-code re-initialisation of training (`embed_prob`).
    pub embed_prob: Tensor,
    chunk: usize,
    /// β of the loss.
    pub beta: f64,
    /// Train with the CVQ-VAE extras ([`crate::config::VqVaeConfig::cvq`]).
    pub cvq: bool,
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
            cvq: false,
        })
    }

    /// The same quantizer with the CVQ-VAE training extras on or off.
    pub fn with_cvq(mut self, cvq: bool) -> Self {
        self.cvq = cvq;
        self
    }

    /// Number of sub-codebooks.
    pub fn n_codebooks(&self) -> usize {
        self.books.len()
    }

    /// The codebook of chunk `k`.
    pub fn codebook(&self, k: usize) -> &Tensor {
        &self.books[k]
    }

    /// Squared distances `(N, codebook_size)` of rows `x (N, chunk)` to the codes of book `k`.
    fn distances(&self, x: &Tensor, k: usize) -> Result<Tensor> {
        let e = &self.books[k];
        (x.sqr()?
            .sum_keepdim(1)?
            .broadcast_sub(&(x.matmul(&e.t()?)? * 2.0)?)?)
        .broadcast_add(&e.sqr()?.sum(1)?.unsqueeze(0)?)
    }

    /// Nearest-code indices `(N,)` of rows `x (N, chunk)` in book `k`.
    pub fn nearest(&self, x: &Tensor, k: usize) -> Result<Tensor> {
        self.distances(x, k)?.argmin(D::Minus1)
    }

    /// Quantises `z (B, L, dim)`.
    pub fn forward(&self, z: &Tensor) -> Result<Quantized> {
        self.quantize(z, false)
    }

    /// [`ProductQuantizer::forward`] for training: with [`ProductQuantizer::cvq`] the loss also
    /// holds the contrastive term of sub-books 0 and 1 ([`ProductQuantizer::contrastive`]).
    pub fn forward_train(&self, z: &Tensor) -> Result<Quantized> {
        self.quantize(z, self.cvq)
    }

    /// CVQ contrastive term of book `k` on rows `x (N, chunk)`: for every code, the positive is
    /// the mean negative distance of its `max(1, N / codes)` closest features, the negatives are
    /// the negative distances of the farthest half of the features; cross-entropy (temperature
    /// 0.07) with the positive as the class, averaged over the codes. Gradients reach both the
    /// codes and the features.
    pub fn contrastive(&self, x: &Tensor, k: usize) -> Result<Tensor> {
        let n = x.dim(0)?;
        let size = self.books[k].dim(0)?;
        let neg_d = self.distances(x, k)?.neg()?.t()?.contiguous()?; // (codes, N)
        let order = neg_d.arg_sort_last_dim(true)?; // ascending: farthest first
        let sorted = neg_d.gather(&order, 1)?;
        let p = (n / (self.books.len() * size)).max(1);
        let pos = sorted.narrow(1, n - p, p)?.mean_keepdim(1)?; // (codes, 1)
        let neg = sorted.narrow(1, 0, (n / 2).max(1))?;
        let logits = (Tensor::cat(&[&pos, &neg], 1)? / CVQ_TEMPERATURE)?;
        // cross-entropy with class 0: logsumexp − logit₀ (max-shifted; no fused softmax)
        let max = logits.max_keepdim(1)?.detach();
        let lse = (logits.broadcast_sub(&max)?.exp()?.sum_keepdim(1)?.log()? + &max)?;
        (lse - logits.narrow(1, 0, 1)?)?.mean_all()
    }

    /// The CVQ code update after an optimiser step, from a training step's `features (N, dim)`
    /// and `indices (N, n_codebooks)` (both from [`Quantized`]): returns the new usage EMA
    /// `(codebook_size, n_codebooks)` and the new codebooks. The usage EMA moves by
    /// `(1 − 0.99) ×` this batch's code frequencies; then every code moves to
    /// `code · (1 − w) + f · w`, `f` its closest feature in the batch and
    /// `w = exp(−usage · codes · 10 / (1 − 0.99) − 1e−3)` with `codes` all the codes of the
    /// quantizer: ≈ 1 for a code nobody picks, ≈ 0 for one in use.
    pub fn cvq_update(&self, features: &Tensor, indices: &Tensor) -> Result<(Tensor, Vec<Tensor>)> {
        let (n, nb) = indices.dims2()?;
        let size = self.books[0].dim(0)?;
        let codes = (nb * size) as f64;
        let idx: Vec<Vec<u32>> = indices.to_dtype(candle_core::DType::U32)?.to_vec2()?;
        let mut freq = vec![0f32; size * nb];
        for row in &idx {
            for (k, &c) in row.iter().enumerate() {
                freq[c as usize * nb + k] += 1.0 / n as f32;
            }
        }
        let dev = features.device();
        let freq = Tensor::from_vec(freq, (size, nb), dev)?;
        let prob = ((&self.embed_prob * CVQ_DECAY)? + (freq * (1.0 - CVQ_DECAY))?)?;
        let weight = ((&prob * (-codes * 10.0 / (1.0 - CVQ_DECAY)))? - 1e-3)?.exp()?;
        let mut books = Vec::with_capacity(nb);
        for k in 0..nb {
            let x = features
                .narrow(1, k * self.chunk, self.chunk)?
                .contiguous()?;
            let closest = self.distances(&x, k)?.argmin(0)?; // (codes,)
            let f = x.index_select(&closest, 0)?;
            let w = weight.narrow(1, k, 1)?; // (codes, 1)
            let e = &self.books[k];
            books.push((e.broadcast_mul(&(1.0 - &w)?)? + f.broadcast_mul(&w)?)?.detach());
        }
        Ok((prob.detach(), books))
    }

    fn quantize(&self, z: &Tensor, contrastive: bool) -> Result<Quantized> {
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
        let mut loss = (commit + (codebook * self.beta)?)?;
        if contrastive {
            for k in 0..self.books.len().min(CVQ_CONTRASTIVE_BOOKS) {
                let x = flat.narrow(1, k * self.chunk, self.chunk)?.contiguous()?;
                loss = (loss + self.contrastive(&x, k)?)?;
            }
        }
        // straight-through: value of zq, gradient of z
        let z_q = (z + (&zq - z)?.detach())?;
        Ok(Quantized {
            z_q,
            indices,
            loss,
            features: flat.detach(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    /// One book of 4 two-dimensional codes: codes 0–2 near the data, code 3 far away.
    fn quantizer(vm: &VarMap) -> ProductQuantizer {
        let q = ProductQuantizer::new(
            2,
            1,
            4,
            VarBuilder::from_varmap(vm, DType::F32, &Device::Cpu),
        )
        .unwrap();
        let books =
            Tensor::new(&[[0f32, 0.], [1., 0.], [0., 1.], [50., 50.]], &Device::Cpu).unwrap();
        vm.data().lock().unwrap()["embeddings.0.weight"]
            .set(&books)
            .unwrap();
        q
    }

    fn data() -> Tensor {
        // four features around codes 0–2; the closest feature to code 3 is (1.2, 1.1)
        Tensor::new(
            &[[[0.1f32, 0.0], [0.9, 0.1], [0.1, 0.8], [1.2, 1.1]]],
            &Device::Cpu,
        )
        .unwrap()
    }

    #[test]
    fn a_dead_code_jumps_to_its_closest_feature_and_used_codes_stay() {
        let vm = VarMap::new();
        let q = quantizer(&vm);
        let out = q.forward(&data()).unwrap();
        let idx = out.indices.flatten_to(1).unwrap();
        assert_eq!(
            idx.flatten_all().unwrap().to_vec1::<u32>().unwrap(),
            [0, 1, 2, 1]
        );
        let (prob, books) = q.cvq_update(&out.features, &idx).unwrap();
        // EMA: 0.01 × frequency (0.25, 0.5, 0.25, 0)
        let p = prob.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (a, b) in p.iter().zip([0.0025, 0.005, 0.0025, 0.0]) {
            assert!((a - b).abs() < 1e-7, "{p:?}");
        }
        let b = books[0].to_vec2::<f32>().unwrap();
        // used codes: weight exp(−0.0025 · 4 · 10 / 0.01 − 1e−3) = exp(−10) ≈ 4.5e−5
        assert!(
            (b[0][0] - 0.0).abs() < 1e-4 && (b[1][0] - 1.0).abs() < 1e-4,
            "{b:?}"
        );
        // the dead one: weight exp(−1e−3) ≈ 0.999 → (1.2, 1.1) up to 0.1 % of the jump
        assert!(
            (b[3][0] - 1.2).abs() < 0.06 && (b[3][1] - 1.1).abs() < 0.06,
            "{b:?}"
        );
        assert!(b[3][0] < 1.25, "{b:?}");
    }

    #[test]
    fn the_contrastive_term_is_finite_and_trains_codes_and_features() {
        let vm = VarMap::new();
        let mut q = quantizer(&vm);
        q.cvq = true;
        let z = Var::from_tensor(&data()).unwrap();
        let plain = q
            .forward(z.as_tensor())
            .unwrap()
            .loss
            .to_scalar::<f32>()
            .unwrap();
        let out = q.forward_train(z.as_tensor()).unwrap();
        let with = out.loss.to_scalar::<f32>().unwrap();
        assert!(with.is_finite() && with > plain, "{with} vs {plain}");
        let grads = out.loss.backward().unwrap();
        let books = vm.data().lock().unwrap()["embeddings.0.weight"].clone();
        for t in [z.as_tensor(), books.as_tensor()] {
            let g = grads.get(t).expect("a gradient");
            let n = g
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(n.is_finite() && n > 0.0, "{n}");
        }
    }
}
