//! Training-time operations with a backward pass, as candle custom ops on the CPU: GELU (tanh
//! and erf forms), a bias added to the rows of a matrix, and layer normalisation.
//!
//! Why: profiling `sage train` (`perf`, docs/training.md "Training faster") found a third of a
//! step in candle's generic paths for these — `tanhf` / `expm1f` from the C library for every
//! GELU input and again, through a `powf` and half a dozen temporary tensors, in its backward;
//! the bias gradient and the layer norm's weight gradient as a sum over the leading dimension,
//! which candle's CPU backend reduces element by element with index arithmetic; and the layer
//! norm of the training path (`layer_norm_slow`) as nine tensor operations, each with its own
//! backward. Here each is one pass over contiguous rows, with the engine's vectorised
//! activations ([`crate::kernels`]).
//!
//! The values are those of candle's operations to float rounding (the activations' error
//! bounds are in `kernels`; tests below compare forward and backward against candle's
//! operations). Off the CPU (a CUDA build) every function falls back to candle's operations.

mod gru;

pub use gru::gru_sequence;

use crate::kernels;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

pub(super) fn f32s<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("{what}: only f32 is supported");
    };
    let Some((a, b)) = l.contiguous_offsets() else {
        candle_core::bail!("{what}: the input must be contiguous");
    };
    Ok(&v[a..b])
}

pub(super) fn out(v: Vec<f32>, shape: &Shape) -> Result<(CpuStorage, Shape)> {
    Ok((CpuStorage::F32(v), shape.clone()))
}

/// The two GELU forms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Gelu {
    /// `½x(1 + tanh(√(2/π)(x + 0.044715x³)))`, candle's `gelu`, PyTorch's `approximate="tanh"`.
    Tanh,
    /// `x Φ(x)`, candle's `gelu_erf`, PyTorch's default.
    Erf,
}

impl Gelu {
    fn value(self, xs: &mut [f32]) {
        match self {
            Gelu::Tanh => kernels::gelu_tanh_inplace(xs),
            Gelu::Erf => kernels::gelu_erf_inplace(xs),
        }
    }

    /// `dGELU/dx` at every `x`, in place.
    fn derivative(self, xs: &mut [f32]) {
        match self {
            Gelu::Tanh => kernels::dispatch!(dgelu_tanh_avx2, fn(xs: &mut [f32]) {
                for v in xs.iter_mut() {
                    let x = *v;
                    const K: f32 = 0.797_884_6; // √(2/π)
                    let u = K * (x + 0.044_715 * x * x * x);
                    // ½(1 + tanh u) = sigmoid(2u); 1 − tanh²u = 4 s (1 − s)
                    let s = kernels::sigmoid(2.0 * u);
                    *v = s + x * 2.0 * s * (1.0 - s) * K * (1.0 + 3.0 * 0.044_715 * x * x);
                }
            }),
            Gelu::Erf => kernels::dispatch!(dgelu_erf_avx2, fn(xs: &mut [f32]) {
                const INV_SQRT_2PI: f32 = 0.398_942_3;
                for v in xs.iter_mut() {
                    let x = *v;
                    // Φ(x) = GELU(x) / x, the standard normal CDF (½ at 0)
                    let phi_cdf = if x.abs() < 1e-4 {
                        0.5 + x * INV_SQRT_2PI
                    } else {
                        kernels::gelu_erf(x) / x
                    };
                    *v = phi_cdf + x * INV_SQRT_2PI * kernels::exp(-0.5 * x * x);
                }
            }),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Gelu::Tanh => "sage-gelu-tanh",
            Gelu::Erf => "sage-gelu-erf",
        }
    }
}

impl CustomOp1 for Gelu {
    fn name(&self) -> &'static str {
        Gelu::name(*self)
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let mut v = f32s(s, l, self.name())?.to_vec();
        self.value(&mut v);
        out(v, l.shape())
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(
            arg.apply_op2_no_bwd(&grad.contiguous()?, &GeluGrad(*self))?,
        ))
    }
}

/// `grad · GELU'(x)`.
struct GeluGrad(Gelu);

impl CustomOp2 for GeluGrad {
    fn name(&self) -> &'static str {
        "sage-gelu-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let mut d = f32s(s1, l1, self.name())?.to_vec();
        let g = f32s(s2, l2, self.name())?;
        self.0.derivative(&mut d);
        for (d, g) in d.iter_mut().zip(g) {
            *d *= g;
        }
        out(d, l1.shape())
    }
}

fn gelu_with(x: &Tensor, form: Gelu) -> Result<Tensor> {
    if !x.device().is_cpu() || x.dtype() != candle_core::DType::F32 {
        return match form {
            Gelu::Tanh => x.gelu(),
            Gelu::Erf => x.gelu_erf(),
        };
    }
    x.contiguous()?.apply_op1(form)
}

/// GELU, tanh approximation (candle's `Tensor::gelu`), with a backward pass.
pub fn gelu_tanh(x: &Tensor) -> Result<Tensor> {
    gelu_with(x, Gelu::Tanh)
}

/// GELU, exact form with erf (candle's `Tensor::gelu_erf`), with a backward pass.
pub fn gelu_erf(x: &Tensor) -> Result<Tensor> {
    gelu_with(x, Gelu::Erf)
}

/// Sum over the rows of a contiguous `(n, m)` → `(m)`.
fn column_sums(v: &[f32], m: usize) -> Vec<f32> {
    let mut s = vec![0.0f32; m];
    for row in v.chunks_exact(m) {
        for (a, b) in s.iter_mut().zip(row) {
            *a += b;
        }
    }
    s
}

/// `(…, m) → (m)`: the sum over every leading dimension (no backward: used only inside
/// backward passes).
struct ColumnSums;

impl CustomOp1 for ColumnSums {
    fn name(&self) -> &'static str {
        "sage-column-sums"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let m = *l.dims().last().unwrap_or(&1);
        let v = f32s(s, l, self.name())?;
        out(column_sums(v, m.max(1)), &Shape::from(m))
    }
}

/// `y + b` with `b (m)` added to every row of `y (…, m)`.
struct AddBias;

impl CustomOp2 for AddBias {
    fn name(&self) -> &'static str {
        "sage-add-bias"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let mut y = f32s(s1, l1, self.name())?.to_vec();
        let b = f32s(s2, l2, self.name())?;
        for row in y.chunks_exact_mut(b.len().max(1)) {
            for (a, c) in row.iter_mut().zip(b) {
                *a += c;
            }
        }
        out(y, l1.shape())
    }

    fn bwd(
        &self,
        _y: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let gb = grad.contiguous()?.apply_op1_no_bwd(&ColumnSums)?;
        Ok((Some(grad.clone()), Some(gb)))
    }
}

/// `y + b` for `y (…, m)` and `b (m)` (`broadcast_add`), whose backward sums the gradient over
/// the rows in one pass.
pub fn add_bias(y: &Tensor, b: &Tensor) -> Result<Tensor> {
    if !y.device().is_cpu()
        || y.dtype() != candle_core::DType::F32
        || b.rank() != 1
        || y.dims().last() != Some(&b.dim(0)?)
    {
        return y.broadcast_add(b);
    }
    y.contiguous()?.apply_op2(&b.contiguous()?, AddBias)
}

/// `x (…, k) · w (k, m) → (…, m)` as one `(N, k) · (k, m)` product over all leading
/// dimensions (`broadcast_matmul` would repeat `w` per leading index and, in the backward, sum
/// its gradient over them with candle's slow strided reduction).
pub fn matmul_rows(x: &Tensor, w: &Tensor) -> Result<Tensor> {
    let dims = x.dims().to_vec();
    let (k, m) = w.dims2()?;
    let n: usize = dims[..dims.len() - 1].iter().product();
    let y = x.reshape((n, k))?.matmul(w)?;
    let mut out = dims;
    *out.last_mut().expect("at least 1-D") = m;
    y.reshape(out)
}

/// `h (B, L, W)` and `v (B, 1, W)`: `h + v` or `h · v` with `v` repeated along `L`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Rows {
    Add,
    Mul,
}

impl CustomOp2 for Rows {
    fn name(&self) -> &'static str {
        match self {
            Rows::Add => "sage-add-rows",
            Rows::Mul => "sage-mul-rows",
        }
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let mut h = f32s(s1, l1, self.name())?.to_vec();
        let v = f32s(s2, l2, self.name())?;
        let (b, l, w) = l1.shape().dims3()?;
        for i in 0..b {
            let vi = &v[i * w..(i + 1) * w];
            for row in h[i * l * w..(i + 1) * l * w].chunks_exact_mut(w) {
                for (a, c) in row.iter_mut().zip(vi) {
                    match self {
                        Rows::Add => *a += c,
                        Rows::Mul => *a *= c,
                    }
                }
            }
        }
        out(h, l1.shape())
    }

    fn bwd(
        &self,
        h: &Tensor,
        v: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        Ok(match self {
            Rows::Add => (Some(grad.clone()), Some(grad.apply_op1_no_bwd(&SumRows)?)),
            Rows::Mul => (
                Some(grad.apply_op2_no_bwd(v, &Rows::Mul)?),
                Some((&grad * h)?.apply_op1_no_bwd(&SumRows)?),
            ),
        })
    }
}

/// `(B, L, W) → (B, 1, W)`: the sum over `L`.
struct SumRows;

impl CustomOp1 for SumRows {
    fn name(&self) -> &'static str {
        "sage-sum-rows"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, len, w) = l.shape().dims3()?;
        let v = f32s(s, l, self.name())?;
        let sums = (0..b)
            .flat_map(|i| column_sums(&v[i * len * w..(i + 1) * len * w], w))
            .collect();
        out(sums, &Shape::from((b, 1, w)))
    }
}

fn rows(h: &Tensor, v: &Tensor, op: Rows) -> Result<Tensor> {
    let fits = match (h.dims3(), v.dims3()) {
        (Ok((b, _, w)), Ok((bv, 1, wv))) => b == bv && w == wv,
        _ => false,
    };
    if !fits || !h.device().is_cpu() || h.dtype() != candle_core::DType::F32 {
        return match op {
            Rows::Add => h.broadcast_add(v),
            Rows::Mul => h.broadcast_mul(v),
        };
    }
    h.contiguous()?.apply_op2(&v.contiguous()?, op)
}

/// `h (B, L, W) + v (B, 1, W)` (`broadcast_add`; other shapes fall back to it), whose backward
/// sums `v`'s gradient over `L` in one pass.
pub fn add_rows(h: &Tensor, v: &Tensor) -> Result<Tensor> {
    rows(h, v, Rows::Add)
}

/// `h (B, L, W) · v (B, 1, W)` (`broadcast_mul`; other shapes fall back to it), whose backward
/// sums `v`'s gradient over `L` in one pass.
pub fn mul_rows(h: &Tensor, v: &Tensor) -> Result<Tensor> {
    rows(h, v, Rows::Mul)
}

/// Per row of `(n, m)`: the mean and `1 / √(var + eps)` (biased variance).
fn row_stats(row: &[f32], eps: f32) -> (f32, f32) {
    let m = row.len() as f32;
    let mean = row.iter().sum::<f32>() / m;
    let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / m;
    (mean, 1.0 / (var + eps).sqrt())
}

/// Layer normalisation over the last dimension with weight and bias.
struct LayerNormOp {
    eps: f32,
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "sage-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32s(s1, l1, self.name())?;
        let (w, b) = (f32s(s2, l2, self.name())?, f32s(s3, l3, self.name())?);
        let m = w.len();
        let mut y = vec![0.0f32; x.len()];
        for (xr, yr) in x.chunks_exact(m).zip(y.chunks_exact_mut(m)) {
            let (mean, inv) = row_stats(xr, self.eps);
            for k in 0..m {
                yr[k] = (xr[k] - mean) * inv * w[k] + b[k];
            }
        }
        out(y, l1.shape())
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let dx = x.apply_op3_no_bwd(w, &grad, &LayerNormGradX { eps: self.eps })?;
        let dw = x.apply_op2_no_bwd(&grad, &LayerNormGradW { eps: self.eps })?;
        let db = grad.apply_op1_no_bwd(&ColumnSums)?;
        Ok((Some(dx), Some(dw), Some(db)))
    }
}

/// `dL/dx` of the layer norm from `(x, w, dL/dy)`: per row, with `x̂ = (x − μ)·inv` and
/// `g = dL/dy · w`, `inv · (g − mean(g) − x̂ · mean(g x̂))`.
struct LayerNormGradX {
    eps: f32,
}

impl CustomOp3 for LayerNormGradX {
    fn name(&self) -> &'static str {
        "sage-layer-norm-grad-x"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32s(s1, l1, self.name())?;
        let w = f32s(s2, l2, self.name())?;
        let dy = f32s(s3, l3, self.name())?;
        let m = w.len();
        let mut dx = vec![0.0f32; x.len()];
        let mut g = vec![0.0f32; m];
        for ((xr, dyr), dxr) in x
            .chunks_exact(m)
            .zip(dy.chunks_exact(m))
            .zip(dx.chunks_exact_mut(m))
        {
            let (mean, inv) = row_stats(xr, self.eps);
            let (mut sg, mut sgx) = (0.0f32, 0.0f32);
            for k in 0..m {
                g[k] = dyr[k] * w[k];
                sg += g[k];
                sgx += g[k] * (xr[k] - mean) * inv;
            }
            let (mg, mgx) = (sg / m as f32, sgx / m as f32);
            for k in 0..m {
                let xh = (xr[k] - mean) * inv;
                dxr[k] = inv * (g[k] - mg - xh * mgx);
            }
        }
        out(dx, l1.shape())
    }
}

/// `dL/dw` of the layer norm from `(x, dL/dy)`: the sum over rows of `dL/dy · x̂`.
struct LayerNormGradW {
    eps: f32,
}

impl CustomOp2 for LayerNormGradW {
    fn name(&self) -> &'static str {
        "sage-layer-norm-grad-w"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32s(s1, l1, self.name())?;
        let dy = f32s(s2, l2, self.name())?;
        let m = *l1.dims().last().unwrap_or(&1);
        let mut dw = vec![0.0f32; m];
        for (xr, dyr) in x.chunks_exact(m).zip(dy.chunks_exact(m)) {
            let (mean, inv) = row_stats(xr, self.eps);
            for k in 0..m {
                dw[k] += dyr[k] * (xr[k] - mean) * inv;
            }
        }
        out(dw, &Shape::from(m))
    }
}

/// Layer normalisation of `x (…, m)` over its last dimension with `weight (m)` and `bias (m)`
/// (candle-nn's `layer_norm_slow`), with a backward pass for all three.
pub fn layer_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f32) -> Result<Tensor> {
    if !x.device().is_cpu() || x.dtype() != candle_core::DType::F32 {
        return candle_nn::ops::layer_norm_slow(x, weight, bias, eps);
    }
    x.contiguous()?.apply_op3(
        &weight.contiguous()?,
        &bias.contiguous()?,
        LayerNormOp { eps },
    )
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn values(shape: &[usize], seed: u32) -> Vec<f32> {
        let n: usize = shape.iter().product();
        (0..n)
            .map(|i| {
                let h = (i as u32 ^ seed).wrapping_mul(2_654_435_761);
                (h % 20_001) as f32 / 2_500.0 - 4.0 // −4 … 4
            })
            .collect()
    }

    fn var(shape: &[usize], seed: u32) -> Var {
        Var::from_tensor(&Tensor::from_vec(values(shape, seed), shape, &Device::Cpu).unwrap())
            .unwrap()
    }

    /// The largest absolute difference of two tensors of one shape.
    pub(crate) fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    /// `f` and `reference` on the same variables: values and every gradient of a weighted sum
    /// of the output agree within `tol`.
    fn agree(vars: &[&Var], f: impl Fn() -> Tensor, reference: impl Fn() -> Tensor, tol: f32) {
        let (y, r) = (f(), reference());
        assert_eq!(y.dims(), r.dims());
        assert!(
            max_diff(&y, &r) < tol,
            "forward differs by {}",
            max_diff(&y, &r)
        );
        let wts = Tensor::from_vec(values(y.dims(), 99), y.dims(), &Device::Cpu).unwrap();
        let gy = (&y * &wts).unwrap().sum_all().unwrap().backward().unwrap();
        let gr = (&r * &wts).unwrap().sum_all().unwrap().backward().unwrap();
        for v in vars {
            let (a, b) = (gy.get(v).expect("gradient"), gr.get(v).expect("gradient"));
            let d = max_diff(a, b);
            assert!(d < tol, "gradient differs by {d}");
        }
    }

    #[test]
    fn gelu_tanh_matches_candle_forward_and_backward() {
        let x = var(&[3, 5, 64], 1);
        agree(
            &[&x],
            || gelu_tanh(x.as_tensor()).unwrap(),
            || x.as_tensor().gelu().unwrap(),
            2e-5,
        );
    }

    #[test]
    fn gelu_erf_matches_candle_forward_and_backward() {
        let x = var(&[3, 5, 64], 2);
        agree(
            &[&x],
            || gelu_erf(x.as_tensor()).unwrap(),
            || x.as_tensor().gelu_erf().unwrap(),
            2e-5,
        );
        // the derivative at and near 0 (½ and its neighbourhood), and far out (0 and 1)
        let t = Tensor::new(&[0.0f32, 1e-6, -1e-5, 30.0, -30.0], &Device::Cpu).unwrap();
        let ones = Tensor::ones(5, candle_core::DType::F32, &Device::Cpu).unwrap();
        let d: Vec<f32> = t
            .apply_op2_no_bwd(&ones, &GeluGrad(Gelu::Erf))
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!((d[0] - 0.5).abs() < 1e-6 && (d[1] - 0.5).abs() < 1e-5);
        assert!((d[2] - 0.5).abs() < 1e-5, "{d:?}");
        assert!((d[3] - 1.0).abs() < 1e-6 && d[4].abs() < 1e-6, "{d:?}");
    }

    #[test]
    fn add_bias_matches_broadcast_add() {
        let (y, b) = (var(&[4, 7, 48], 3), var(&[48], 4));
        agree(
            &[&y, &b],
            || add_bias(y.as_tensor(), b.as_tensor()).unwrap(),
            || y.as_tensor().broadcast_add(b.as_tensor()).unwrap(),
            1e-4,
        );
    }

    #[test]
    fn layer_norm_matches_candle_forward_and_backward() {
        let (x, w, b) = (var(&[4, 10, 64], 5), var(&[64], 6), var(&[64], 7));
        agree(
            &[&x, &w, &b],
            || layer_norm(x.as_tensor(), w.as_tensor(), b.as_tensor(), 1e-5).unwrap(),
            || {
                candle_nn::ops::layer_norm_slow(x.as_tensor(), w.as_tensor(), b.as_tensor(), 1e-5)
                    .unwrap()
            },
            2e-4,
        );
    }

    #[test]
    fn matmul_rows_matches_broadcast_matmul() {
        let (x, w) = (var(&[3, 10, 24], 9), var(&[24, 40], 10));
        agree(
            &[&x, &w],
            || matmul_rows(x.as_tensor(), w.as_tensor()).unwrap(),
            || x.as_tensor().broadcast_matmul(w.as_tensor()).unwrap(),
            1e-3,
        );
    }

    #[test]
    fn row_broadcasts_match_candle() {
        let (h, v) = (var(&[3, 10, 24], 11), var(&[3, 1, 24], 12));
        agree(
            &[&h, &v],
            || add_rows(h.as_tensor(), v.as_tensor()).unwrap(),
            || h.as_tensor().broadcast_add(v.as_tensor()).unwrap(),
            1e-4,
        );
        agree(
            &[&h, &v],
            || mul_rows(h.as_tensor(), v.as_tensor()).unwrap(),
            || h.as_tensor().broadcast_mul(v.as_tensor()).unwrap(),
            1e-3,
        );
    }

    #[test]
    fn non_contiguous_inputs_are_made_contiguous() {
        let x = var(&[6, 8], 8);
        let t = x.as_tensor().t().unwrap();
        let a = gelu_erf(&t).unwrap();
        let r = t.gelu_erf().unwrap();
        assert!(max_diff(&a, &r) < 1e-5);
        let b = Tensor::zeros(6, candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(max_diff(&add_bias(&t, &b).unwrap(), &t) == 0.0);
    }
}
