//! The engine's numeric kernels, written for SAGE's shapes (widths 32–512, 10–20 tokens, batch
//! 1–64): a matrix product against weights stored once in the layout the kernel reads, and
//! elementwise activations with a vectorisable `exp`.
//!
//! Why not a general SGEMM: at these shapes `matrixmultiply` spent as long packing its operands
//! as multiplying them (`perf`, docs/latency.md "Session 12"), and `tanhf` / `expm1f` from the C
//! library, called once per GELU input, took half of a frame. Here the weights are transposed
//! at load, so no packing is needed, and the activations are branch-free `f32` code LLVM
//! vectorises.
//!
//! Runtime CPU-feature detection: on x86-64 with AVX2 and FMA every kernel runs a copy compiled
//! for them (the product with explicit FMA intrinsics, 6 rows × 16 columns per block); elsewhere
//! the same code compiled for the baseline target.
//!
//! Weights over 1 MiB (the `paper` preset's MLPs and `q | k | v`, 512 × 1536–2048) go to the
//! `gemm` crate instead (the one candle uses): at those sizes a batch's inputs no longer stay in
//! cache across the weight panels, and `gemm`'s packing and cache blocking give 1.6–1.8× the
//! throughput of the kernel here at batch 64 (docs/latency.md, session 16), with AVX-512 where
//! the CPU has it. It is used for every call on such a weight whatever the row count (a single
//! row is computed as two, since `gemm` takes another path for one), so the properties below
//! hold for it too (tested). Below 1 MiB (`cpu-256` and smaller) the kernel here stays: `gemm`
//! packs the whole weight on every call, which cost a single `cpu-256` stream 39 %. Results:
//! - **do not depend on the batch size or on how a batch is split into chunks**: each output
//!   element is computed by the same sequence of operations whatever the rows around it, so a
//!   batch split over threads gives bit-identical results (tested);
//! - may differ in the last bits between a CPU with FMA and one without (a fused multiply-add
//!   rounds once); the elementwise kernels use no FMA and agree bit for bit across CPUs.

/// A linear layer's weight `W (m × k)` (PyTorch's `(out, in)`), stored transposed `(k × m)`
/// so the kernel reads a row of `m` outputs' weights per input channel.
#[derive(Clone, Debug)]
pub(crate) struct Mat {
    wt: Vec<f32>,
    k: usize,
    m: usize,
}

impl Mat {
    /// From `W` row-major `(m × k)`.
    pub(crate) fn from_rows(w: &[f32], m: usize) -> Self {
        assert!(
            m > 0 && w.len().is_multiple_of(m),
            "Mat: {} values are not {m} rows",
            w.len()
        );
        let k = w.len() / m;
        let mut wt = vec![0.0; k * m];
        for (o, row) in w.chunks_exact(k).enumerate() {
            for (i, v) in row.iter().enumerate() {
                wt[i * m + o] = *v;
            }
        }
        Self { wt, k, m }
    }

    /// Input channels.
    pub(crate) fn k(&self) -> usize {
        self.k
    }

    /// Output channels.
    pub(crate) fn m(&self) -> usize {
        self.m
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) fn has_avx2_fma() -> bool {
    // std caches the CPUID answer; this is an atomic load after the first call
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// The kernels' instruction set on this CPU, for `sage bench`'s printout.
pub fn kernel_isa() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        return "AVX2+FMA";
    }
    "portable (autovectorised for the build target)"
}

/// Runs `$body` (an expression over the arguments) compiled for AVX2+FMA when the CPU has them,
/// else as compiled for the build target; it `return`s from the function it is in, so it must
/// be that function's whole body. Rust never contracts `a * b + c` into a fused
/// multiply-add on its own, so plain arithmetic in `$body` gives bit-identical results on both
/// paths: only wider vectors. (Used by the engine's layers too: `crate::kernels::dispatch`.)
macro_rules! dispatch {
    ($name:ident, fn($($a:ident: $t:ty),*) $body:block) => {{
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx2,fma")]
            #[allow(clippy::too_many_arguments)]
            fn $name($($a: $t),*) $body
            if $crate::kernels::has_avx2_fma() {
                // SAFETY: the CPU has the features the function was compiled for.
                return unsafe { $name($($a),*) };
            }
        }
        #[inline(always)]
        #[allow(clippy::too_many_arguments)]
        fn portable($($a: $t),*) $body
        portable($($a),*)
    }};
}
pub(crate) use dispatch;

/// Weights with more values than this (1 MiB) are multiplied by `gemm` ([`matmul_large`]).
const LARGE: usize = 262_144;

/// `out (n × m) = bias + x (n × k) · Wᵀ`: for each output element, the bias (or 0) and then
/// `x[i, p] · W[j, p]` added for `p = 0, 1, …, k−1` in order (weights over [`LARGE`]: the
/// product as `gemm` blocks it, then the bias added).
pub(crate) fn matmul(x: &[f32], n: usize, w: &Mat, bias: Option<&[f32]>, out: &mut [f32]) {
    let (k, m) = (w.k, w.m);
    assert!(
        x.len() >= n * k && out.len() >= n * m && bias.is_none_or(|b| b.len() == m),
        "matmul: bad buffer sizes"
    );
    if k * m > LARGE && n > 0 {
        return matmul_large(x, n, w, bias, out);
    }
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA; the assert above bounds every access.
        unsafe { avx2::matmul(x, n, w, bias, out) };
        return;
    }
    matmul_portable(x, n, w, bias, out);
}

/// [`matmul`] for large weights through `gemm` (single-threaded: the engine splits batches over
/// threads itself): `out` starts as the bias rows (or zeros) and gets `x · Wᵀ` added. One row is
/// computed as two (the row twice) so that a row's result never depends on how many rows came
/// with it: `gemm` multiplies a single row by another method, whose sums round differently.
fn matmul_large(x: &[f32], n: usize, w: &Mat, bias: Option<&[f32]>, out: &mut [f32]) {
    let (k, m) = (w.k, w.m);
    let run = |x: &[f32], n: usize, out: &mut [f32]| {
        for o in out[..n * m].chunks_exact_mut(m) {
            match bias {
                Some(b) => o.copy_from_slice(b),
                None => o.fill(0.0),
            }
        }
        // SAFETY: `out` holds n × m values, `x` n × k and the weights k × m, all row-major with
        // the strides given; gemm reads and writes nothing else.
        unsafe {
            gemm::gemm(
                n,
                m,
                k,
                out.as_mut_ptr(),
                1,
                m as isize,
                true,
                x.as_ptr(),
                1,
                k as isize,
                w.wt.as_ptr(),
                1,
                m as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    };
    if n == 1 {
        thread_local! {
            static TWO: std::cell::RefCell<(Vec<f32>, Vec<f32>)> = Default::default();
        }
        TWO.with_borrow_mut(|(x2, o2)| {
            x2.clear();
            x2.extend_from_slice(&x[..k]);
            x2.extend_from_slice(&x[..k]);
            o2.resize(2 * m, 0.0);
            run(x2, 2, o2);
            out[..m].copy_from_slice(&o2[..m]);
        });
    } else {
        run(x, n, out);
    }
}

fn matmul_portable(x: &[f32], n: usize, w: &Mat, bias: Option<&[f32]>, out: &mut [f32]) {
    let (k, m) = (w.k, w.m);
    for i in 0..n {
        let o = &mut out[i * m..(i + 1) * m];
        match bias {
            Some(b) => o.copy_from_slice(b),
            None => o.fill(0.0),
        }
        let xi = &x[i * k..(i + 1) * k];
        for (p, &a) in xi.iter().enumerate() {
            let wr = &w.wt[p * m..(p + 1) * m];
            for (ov, wv) in o.iter_mut().zip(wr) {
                *ov += a * wv;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Mat;
    use std::arch::x86_64::*;

    /// Rows per block: 6 rows × 16 columns is 12 accumulators, with the two weight vectors and
    /// the broadcast 15 of the 16 `ymm` registers (the classic AVX2 sgemm block), enough
    /// independent FMAs to cover their latency on both FMA units.
    const ROWS: usize = 6;

    /// See [`super::matmul`] (weights up to 1 MiB). Up to 256 KiB, which stay in L2: row blocks
    /// outside, each block's inputs in L1; larger: column panels outside, so a panel of the
    /// weights (`k × 16`) is read from memory once and then served from cache to every row
    /// block. Panels of 16 columns (blocks of up to [`ROWS`] rows × 16 columns in 12 registers),
    /// then of 8, then single columns with scalar FMA — the same operations per element in
    /// every case.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn matmul(
        x: &[f32],
        n: usize,
        w: &Mat,
        bias: Option<&[f32]>,
        out: &mut [f32],
    ) {
        let m = w.m;
        // SAFETY (every call below): rows i..i+rows < n and columns j..j+width ≤ m are inside
        // x, out, W and the bias (the caller's assert).
        // a block of rows × a panel of columns: 16 or 8 wide, up to 6 rows
        let block = |i: usize, r: usize, j: usize, wide: bool, out: &mut [f32]| unsafe {
            match (wide, r) {
                (true, 6) => panel::<6, 2>(x, i, j, w, bias, out),
                (true, 5) => panel::<5, 2>(x, i, j, w, bias, out),
                (true, 4) => panel::<4, 2>(x, i, j, w, bias, out),
                (true, 3) => panel::<3, 2>(x, i, j, w, bias, out),
                (true, 2) => panel::<2, 2>(x, i, j, w, bias, out),
                (true, _) => panel::<1, 2>(x, i, j, w, bias, out),
                (false, 6) => panel::<6, 1>(x, i, j, w, bias, out),
                (false, 5) => panel::<5, 1>(x, i, j, w, bias, out),
                (false, 4) => panel::<4, 1>(x, i, j, w, bias, out),
                (false, 3) => panel::<3, 1>(x, i, j, w, bias, out),
                (false, 2) => panel::<2, 1>(x, i, j, w, bias, out),
                (false, _) => panel::<1, 1>(x, i, j, w, bias, out),
            }
        };
        // the panels' column starts and widths, then the single columns from `tail`
        let panels = || {
            (0..m / 16)
                .map(|p| (16 * p, true))
                .chain((m % 16 >= 8).then_some((m / 16 * 16, false)))
        };
        let tail = m / 16 * 16 + if m % 16 >= 8 { 8 } else { 0 };
        if w.k * m <= 65_536 {
            // the weights fit in L2 (≤ 256 KiB): rows outside, each row block's inputs stay in L1
            let mut i = 0;
            while i < n {
                let r = (n - i).min(ROWS);
                for (j, wide) in panels() {
                    block(i, r, j, wide, out);
                }
                i += r;
            }
        } else {
            // larger (up to 1 MiB; beyond, `gemm`): panels outside, so each weight is read from
            // memory once per call and served from cache to every row block
            for (j, wide) in panels() {
                let mut i = 0;
                while i < n {
                    let r = (n - i).min(ROWS);
                    block(i, r, j, wide, out);
                    i += r;
                }
            }
        }
        let mut j = tail;
        let k = w.k;
        while j < m {
            for i in 0..n {
                let mut s = bias.map_or(0.0, |b| b[j]);
                for p in 0..k {
                    s = x[i * k + p].mul_add(w.wt[p * m + j], s);
                }
                out[i * m + j] = s;
            }
            j += 1;
        }
    }

    /// Rows `i0..i0+R` × columns `j..j+8P` (`P` registers of 8 per row).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn panel<const R: usize, const P: usize>(
        x: &[f32],
        i0: usize,
        j: usize,
        w: &Mat,
        bias: Option<&[f32]>,
        out: &mut [f32],
    ) {
        let (k, m) = (w.k, w.m);
        let (xp, wp, op) = (x.as_ptr(), w.wt.as_ptr(), out.as_mut_ptr());
        // SAFETY: see `matmul`.
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); P]; R];
            if let Some(b) = bias {
                let b = b.as_ptr();
                let row: [__m256; P] = std::array::from_fn(|q| _mm256_loadu_ps(b.add(j + 8 * q)));
                acc = [row; R];
            }
            for p in 0..k {
                let wv: [__m256; P] =
                    std::array::from_fn(|q| _mm256_loadu_ps(wp.add(p * m + j + 8 * q)));
                for (r, a) in acc.iter_mut().enumerate() {
                    let xv = _mm256_broadcast_ss(&*xp.add((i0 + r) * k + p));
                    for q in 0..P {
                        a[q] = _mm256_fmadd_ps(xv, wv[q], a[q]);
                    }
                }
            }
            for (r, a) in acc.iter().enumerate() {
                for (q, v) in a.iter().enumerate() {
                    _mm256_storeu_ps(op.add((i0 + r) * m + j + 8 * q), *v);
                }
            }
        }
    }
}

/// `eˣ`, branch-free and vectorisable (Cephes' `expf`: `x = n·ln 2 + r`, a degree-6 polynomial
/// in `r`, `2ⁿ` from the exponent bits); within 2 ulp of the true value on `[−87, 88]`,
/// clamped outside it (so `eˣ` of a very negative `x` is ~1e-38, not 0). NaN stays NaN.
#[inline(always)]
pub(crate) fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const C1: f32 = 0.693_359_4;
    const C2: f32 = -2.121_944_4e-4;
    const ROUND: f32 = 12_582_912.0; // 1.5 · 2²³: adding it rounds to an integer
    let x = if x > 88.0 { 88.0 } else { x };
    let x = if x < -87.0 { -87.0 } else { x };
    let t = x * LOG2E + ROUND;
    let n = t - ROUND;
    let r = x - n * C1 - n * C2;
    let mut p = 1.987_569_1e-4_f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let y = p * (r * r) + r + 1.0;
    // n is in the low bits of t's mantissa (t = 1.5·2²³ + n)
    let ni = (t.to_bits() as i32).wrapping_sub(0x4B40_0000);
    let pow2 = f32::from_bits(((ni + 127) << 23) as u32);
    y * pow2
}

/// The logistic function `1 / (1 + e⁻ˣ)`.
#[inline(always)]
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// `tanh x = 2·sigmoid(2x) − 1` (absolute error ~1e-7 near 0, where the true value is small).
#[inline(always)]
pub(crate) fn tanh(x: f32) -> f32 {
    2.0 / (1.0 + exp(-2.0 * x)) - 1.0
}

/// GELU, tanh approximation: `½x(1 + tanh u)` with `u = √(2/π)(x + 0.044715x³)`, computed as
/// `x · sigmoid(2u)` (the same function, without the cancellation of `1 + tanh u`).
#[inline(always)]
pub(crate) fn gelu_tanh(v: f32) -> f32 {
    const K: f32 = 0.797_884_6; // √(2/π)
    let u = K * (v + 0.044_715 * v * v * v);
    v / (1.0 + exp(-2.0 * u))
}

/// GELU with the tanh approximation (the DiT blocks'), in place.
pub(crate) fn gelu_tanh_inplace(xs: &mut [f32]) {
    dispatch!(gelu_tanh_avx2, fn(xs: &mut [f32]) {
        for v in xs.iter_mut() {
            *v = gelu_tanh(*v);
        }
    })
}

/// Exact GELU `½x(1 + erf(x/√2))` (minGPT's), branch-free: `erfc` as the Chebyshev fit of
/// *Numerical Recipes* (`erfcc`, fractional error under 1.2·10⁻⁷ everywhere; `t·e^(−z² + P(t))`
/// with `t = 1/(1 + z/2)`, `z = |x|/√2`), through [`exp`], so the loop vectorises
/// (`libm::erff`, one call per input, does not).
#[inline(always)]
pub(crate) fn gelu_erf(x: f32) -> f32 {
    let z = x.abs() * std::f32::consts::FRAC_1_SQRT_2;
    let t = 1.0 / (1.0 + 0.5 * z);
    let mut p = 0.170_872_77_f32;
    p = p * t - 0.822_152_23;
    p = p * t + 1.488_515_9;
    p = p * t - 1.135_204;
    p = p * t + 0.278_868_07;
    p = p * t - 0.186_288_06;
    p = p * t + 0.096_784_18;
    p = p * t + 0.374_091_96;
    p = p * t + 1.000_023_7;
    p = p * t - 1.265_512_2;
    let erfc = t * exp(-z * z + p); // erfc(|x|/√2)
    // 1 + erf(x/√2) is 2 − erfc for x ≥ 0 and erfc for x < 0
    let one_plus_erf = if x >= 0.0 { 2.0 - erfc } else { erfc };
    0.5 * x * one_plus_erf
}

/// Exact GELU (minGPT's, [`gelu_erf`]), in place.
pub(crate) fn gelu_erf_inplace(xs: &mut [f32]) {
    dispatch!(gelu_erf_avx2, fn(xs: &mut [f32]) {
        for v in xs.iter_mut() {
            *v = gelu_erf(*v);
        }
    })
}

/// SiLU `x · sigmoid(x)`, in place.
pub(crate) fn silu_inplace(xs: &mut [f32]) {
    dispatch!(silu_avx2, fn(xs: &mut [f32]) {
        for v in xs.iter_mut() {
            *v *= sigmoid(*v);
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(x: &[f32], n: usize, w: &[f32], m: usize, b: Option<&[f32]>) -> Vec<f64> {
        let k = w.len() / m;
        let mut out = vec![0.0f64; n * m];
        for i in 0..n {
            for j in 0..m {
                let mut s = b.map_or(0.0, |b| b[j] as f64);
                for p in 0..k {
                    s += x[i * k + p] as f64 * w[j * k + p] as f64;
                }
                out[i * m + j] = s;
            }
        }
        out
    }

    fn values(len: usize, seed: u32) -> Vec<f32> {
        // a small LCG: deterministic, no dependency
        let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        (0..len)
            .map(|_| {
                s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (s >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
            })
            .collect()
    }

    #[test]
    fn matmul_equals_a_double_precision_product_at_every_shape_class() {
        // column counts that exercise the 16-, 8- and 1-wide paths, row counts giving blocks of 1 to 6 rows
        for &(n, k, m) in &[
            (1, 64, 64),
            (10, 64, 192),
            (7, 33, 27),
            (5, 96, 8),
            (3, 1, 5),
            (20, 54, 132),
            // over 256 KiB: column panels outside
            (9, 300, 300),
            // over 1 MiB: through gemm (one row, a few, more than a block)
            (1, 512, 640),
            (4, 2048, 160),
            (33, 600, 600),
        ] {
            let (x, w, b) = (values(n * k, 1), values(m * k, 2), values(m, 3));
            let mat = Mat::from_rows(&w, m);
            assert_eq!((mat.k(), mat.m()), (k, m));
            for bias in [None, Some(&b[..])] {
                let mut out = vec![f32::NAN; n * m];
                matmul(&x, n, &mat, bias, &mut out);
                let want = naive(&x, n, &w, m, bias);
                let mut portable = vec![f32::NAN; n * m];
                matmul_portable(&x, n, &mat, bias, &mut portable);
                for ((o, p), t) in out.iter().zip(&portable).zip(&want) {
                    assert!(
                        (*o as f64 - t).abs() < 1e-5 * (k as f64).sqrt(),
                        "{n}×{k}×{m}: {o} vs {t}"
                    );
                    assert!(
                        (*p as f64 - t).abs() < 1e-5 * (k as f64).sqrt(),
                        "{n}×{k}×{m}: {p} vs {t}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_row_of_matmul_does_not_depend_on_the_rows_beside_it() {
        // the kernel here (64 × 200; 300 × 300: panels outside), and gemm's weights over 1 MiB
        // (a long sum, split into blocks of k by gemm; a wide one)
        for (k, m, rows) in [(64, 200, 9), (300, 300, 9), (2048, 160, 24), (512, 640, 24)] {
            rows_alone_equal_rows_in_a_batch(k, m, rows);
        }
    }

    fn rows_alone_equal_rows_in_a_batch(k: usize, m: usize, rows: usize) {
        let (x, w, b) = (values(rows * k, 4), values(m * k, 5), values(m, 6));
        let mat = Mat::from_rows(&w, m);
        let mut all = vec![0.0; rows * m];
        matmul(&x, rows, &mat, Some(&b), &mut all);
        for start in 0..rows {
            for len in 1..=(rows - start) {
                let mut part = vec![0.0; len * m];
                matmul(&x[start * k..], len, &mat, Some(&b), &mut part);
                assert_eq!(
                    part.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    all[start * m..(start + len) * m]
                        .iter()
                        .map(|v| v.to_bits())
                        .collect::<Vec<_>>(),
                    "{k}×{m}: rows {start}..{}",
                    start + len
                );
            }
        }
    }

    #[test]
    fn exp_and_the_activations_match_the_c_library() {
        let mut worst = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for i in -20_000..=20_000 {
            let x = i as f32 * 0.004_3; // −86 … 86
            let rel = ((exp(x) as f64) - (x as f64).exp()).abs() / (x as f64).exp();
            worst.0 = worst.0.max(rel);
            let y = x / 8.0; // −10.75 … 10.75 for the activations
            worst.1 = worst.1.max((tanh(y) as f64 - (y as f64).tanh()).abs());
            worst.2 = worst
                .2
                .max((sigmoid(y) as f64 - 1.0 / (1.0 + (-(y as f64)).exp())).abs());
            let yd = y as f64;
            let g = 0.5
                * yd
                * (1.0
                    + ((2.0 / std::f64::consts::PI).sqrt() * (yd + 0.044715 * yd.powi(3))).tanh());
            worst.3 = worst
                .3
                .max((gelu_tanh(y) as f64 - g).abs() / yd.abs().max(1.0));
        }
        assert!(worst.0 < 3e-7, "exp relative error {}", worst.0);
        assert!(worst.1 < 3e-7, "tanh absolute error {}", worst.1);
        assert!(worst.2 < 2e-7, "sigmoid absolute error {}", worst.2);
        assert!(worst.3 < 3e-7, "gelu error {}", worst.3);
        // the ends: clamped, finite, NaN stays NaN
        assert!(exp(-200.0) > 0.0 && exp(-200.0) < 1e-37 && exp(200.0).is_finite());
        assert_eq!((tanh(50.0), tanh(-50.0)), (1.0, -1.0));
        assert!(sigmoid(-200.0) < 1e-37 && sigmoid(200.0) == 1.0);
        assert!(exp(f32::NAN).is_nan() && gelu_tanh(f32::NAN).is_nan());
    }

    #[test]
    fn gelu_erf_matches_the_exact_function() {
        let mut worst = 0.0f64;
        for i in -40_000..=40_000 {
            let x = i as f32 * 0.000_5; // −20 … 20
            let xd = x as f64;
            let exact = 0.5 * xd * (1.0 + libm::erf(xd / std::f64::consts::SQRT_2));
            worst = worst.max((gelu_erf(x) as f64 - exact).abs() / xd.abs().max(1.0));
        }
        assert!(worst < 5e-7, "gelu_erf error {worst}");
        assert_eq!(gelu_erf(0.0), 0.0);
        // far below: e^(−z²) is clamped at e^(−87), so about −1e-38 rather than −0
        assert!(gelu_erf(-30.0).abs() < 1e-30);
        assert_eq!(gelu_erf(30.0), 30.0);
        assert!(gelu_erf(f32::NAN).is_nan());
    }

    #[test]
    fn the_vectorised_activations_equal_the_scalar_ones_bit_for_bit() {
        let xs: Vec<f32> = values(1003, 7).iter().map(|v| v * 12.0).collect();
        let mut g = xs.clone();
        gelu_tanh_inplace(&mut g);
        let mut s = xs.clone();
        silu_inplace(&mut s);
        let mut e = xs.clone();
        gelu_erf_inplace(&mut e);
        for (i, x) in xs.iter().enumerate() {
            assert_eq!(e[i].to_bits(), gelu_erf(*x).to_bits());
            assert_eq!(g[i].to_bits(), gelu_tanh(*x).to_bits());
            assert_eq!(s[i].to_bits(), (x * sigmoid(*x)).to_bits());
        }
    }
}
