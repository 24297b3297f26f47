//! A GRU layer over a whole sequence as one operation with its own backward pass (through
//! time), for training the refiner.
//!
//! candle-nn's `GRU::step` per frame builds a graph of ~15 operations per frame and layer; its
//! backward then adds every frame's weight gradients into the running sum one by one (for the
//! refiner's 300-frame sequences, 600 additions of a 384 × 128 matrix per layer and step: a
//! quarter of the stage's time, `perf`). Here the input products of all frames are one matrix
//! product before the recurrence (`x Wᵢₕᵀ + bᵢₕ`, with candle's backward), and the recurrence
//! (`h Wₕₕᵀ + bₕₕ`, the gates) is one loop forward and one loop back, with `Wₕₕ`'s and `bₕₕ`'s
//! gradients summed in place. Same equations as candle-nn and PyTorch (gate order r, z, n):
//!
//! `r = σ(gᵢᵣ + Wₕᵣh + bₕᵣ)`, `z = σ(gᵢ𝓏 + Wₕ𝓏h + bₕ𝓏)`, `n = tanh(gᵢₙ + r ⊙ (Wₕₙh + bₕₙ))`,
//! `h' = (1 − z) ⊙ n + z ⊙ h`, from `h = 0`.

use super::{f32s, out};
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

/// The recurrence of a GRU layer: input gates `gi (B, N, 3H)` (already `x Wᵢₕᵀ + bᵢₕ`) and
/// `wb (3H, H + 1)`, `Wₕₕ` with `bₕₕ` as its last column → hidden states `(B, N, H)`.
struct GruSeq;

/// What the backward pass needs of the forward recurrence of one sequence: every step's
/// `h_prev`, gates and the `n` part of `Wₕₕh + bₕₕ`. (The forward pass discards it; the
/// backward pass runs the recurrence again rather than keep it between the two, which a custom
/// op cannot: its output is the hidden states only.)
struct Trace {
    /// Per step: `h_prev (H)`.
    h_prev: Vec<f32>,
    /// Per step: `r, z, n (3H)`.
    gates: Vec<f32>,
    /// Per step: the `n` part of `Wₕₕh + bₕₕ` (H).
    ghn: Vec<f32>,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Runs the recurrence over `gi (N, 3H)`, writing `h (N, H)`; returns the trace.
fn recur(gi: &[f32], wb: &[f32], h_dim: usize, hs: &mut [f32]) -> Trace {
    let n_steps = gi.len() / (3 * h_dim);
    let cols = h_dim + 1;
    let mut tr = Trace {
        h_prev: vec![0.0; n_steps * h_dim],
        gates: vec![0.0; n_steps * 3 * h_dim],
        ghn: vec![0.0; n_steps * h_dim],
    };
    let mut h = vec![0.0f32; h_dim];
    let mut gh = vec![0.0f32; 3 * h_dim];
    for t in 0..n_steps {
        tr.h_prev[t * h_dim..(t + 1) * h_dim].copy_from_slice(&h);
        for (o, g) in gh.iter_mut().enumerate() {
            let row = &wb[o * cols..(o + 1) * cols];
            *g = row[h_dim] + row[..h_dim].iter().zip(&h).map(|(w, x)| w * x).sum::<f32>();
        }
        let gi_t = &gi[t * 3 * h_dim..(t + 1) * 3 * h_dim];
        let gates = &mut tr.gates[t * 3 * h_dim..(t + 1) * 3 * h_dim];
        for k in 0..h_dim {
            let r = sigmoid(gi_t[k] + gh[k]);
            let z = sigmoid(gi_t[h_dim + k] + gh[h_dim + k]);
            let n = (gi_t[2 * h_dim + k] + r * gh[2 * h_dim + k]).tanh();
            gates[k] = r;
            gates[h_dim + k] = z;
            gates[2 * h_dim + k] = n;
            tr.ghn[t * h_dim + k] = gh[2 * h_dim + k];
            h[k] = (1.0 - z) * n + z * h[k];
        }
        hs[t * h_dim..(t + 1) * h_dim].copy_from_slice(&h);
    }
    tr
}

impl CustomOp2 for GruSeq {
    fn name(&self) -> &'static str {
        "sage-gru-seq"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let gi = f32s(s1, l1, self.name())?;
        let wb = f32s(s2, l2, self.name())?;
        let (b, n, g3) = l1.shape().dims3()?;
        let h_dim = g3 / 3;
        let mut hs = vec![0.0f32; b * n * h_dim];
        for i in 0..b {
            recur(
                &gi[i * n * g3..(i + 1) * n * g3],
                wb,
                h_dim,
                &mut hs[i * n * h_dim..(i + 1) * n * h_dim],
            );
        }
        out(hs, &Shape::from((b, n, h_dim)))
    }

    fn bwd(
        &self,
        gi: &Tensor,
        wb: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let packed = gi.apply_op3_no_bwd(wb, &grad.contiguous()?, &GruSeqGrad)?;
        let n_gi = gi.elem_count();
        let dgi = packed.narrow(0, 0, n_gi)?.reshape(gi.shape())?;
        let dwb = packed
            .narrow(0, n_gi, wb.elem_count())?
            .reshape(wb.shape())?;
        Ok((Some(dgi), Some(dwb)))
    }
}

/// Backward through time of [`GruSeq`]: `(gi, wb, dL/dh)` → `[dL/dgi, dL/dwb]` flattened into
/// one vector.
struct GruSeqGrad;

impl CustomOp3 for GruSeqGrad {
    fn name(&self) -> &'static str {
        "sage-gru-seq-grad"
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
        let gi = f32s(s1, l1, self.name())?;
        let wb = f32s(s2, l2, self.name())?;
        let dh_out = f32s(s3, l3, self.name())?;
        let (b, n, g3) = l1.shape().dims3()?;
        let h_dim = g3 / 3;
        let cols = h_dim + 1;
        let mut dgi = vec![0.0f32; gi.len()];
        let mut dwb = vec![0.0f32; wb.len()];
        let mut hs = vec![0.0f32; n * h_dim];
        let mut dgh = vec![0.0f32; 3 * h_dim];
        for i in 0..b {
            let gi_i = &gi[i * n * g3..(i + 1) * n * g3];
            let tr = recur(gi_i, wb, h_dim, &mut hs);
            let mut carry = vec![0.0f32; h_dim];
            let mut dh_prev = vec![0.0f32; h_dim];
            for t in (0..n).rev() {
                let gates = &tr.gates[t * g3..(t + 1) * g3];
                let h_prev = &tr.h_prev[t * h_dim..(t + 1) * h_dim];
                let ghn = &tr.ghn[t * h_dim..(t + 1) * h_dim];
                let dgi_t = &mut dgi[(i * n + t) * g3..(i * n + t + 1) * g3];
                for k in 0..h_dim {
                    let dh = dh_out[(i * n + t) * h_dim + k] + carry[k];
                    let (r, z, nn) = (gates[k], gates[h_dim + k], gates[2 * h_dim + k]);
                    let dn = dh * (1.0 - z);
                    let dz = dh * (h_prev[k] - nn);
                    dh_prev[k] = dh * z;
                    let dn_pre = dn * (1.0 - nn * nn);
                    let dr_pre = dn_pre * ghn[k] * r * (1.0 - r);
                    let dz_pre = dz * z * (1.0 - z);
                    dgi_t[k] = dr_pre;
                    dgi_t[h_dim + k] = dz_pre;
                    dgi_t[2 * h_dim + k] = dn_pre;
                    dgh[k] = dr_pre;
                    dgh[h_dim + k] = dz_pre;
                    dgh[2 * h_dim + k] = dn_pre * r;
                }
                for (o, &g) in dgh.iter().enumerate() {
                    let row = &mut dwb[o * cols..(o + 1) * cols];
                    for (w, x) in row[..h_dim].iter_mut().zip(h_prev) {
                        *w += g * x;
                    }
                    row[h_dim] += g;
                    let wrow = &wb[o * cols..o * cols + h_dim];
                    for (d, w) in dh_prev.iter_mut().zip(wrow) {
                        *d += g * w;
                    }
                }
                std::mem::swap(&mut carry, &mut dh_prev);
            }
        }
        dgi.extend(dwb);
        let len = dgi.len();
        out(dgi, &Shape::from(len))
    }
}

/// The hidden states `(B, N, H)` of a GRU layer from zero state over input gates
/// `gi (B, N, 3H)` (`x Wᵢₕᵀ + bᵢₕ` of every frame), with `w_hh (3H, H)` and `b_hh (3H)`; with a
/// backward pass to all three. Off the CPU: candle's operations, frame by frame.
pub fn gru_sequence(gi: &Tensor, w_hh: &Tensor, b_hh: &Tensor) -> Result<Tensor> {
    let wb = Tensor::cat(&[w_hh, &b_hh.unsqueeze(1)?], 1)?;
    if gi.device().is_cpu() && gi.dtype() == candle_core::DType::F32 {
        return gi.contiguous()?.apply_op2(&wb.contiguous()?, GruSeq);
    }
    let (b, n, g3) = gi.dims3()?;
    let h_dim = g3 / 3;
    let mut h = Tensor::zeros((b, h_dim), gi.dtype(), gi.device())?;
    let mut out = Vec::with_capacity(n);
    for t in 0..n {
        let g = gi.narrow(1, t, 1)?.squeeze(1)?;
        let gh = h.matmul(&w_hh.t()?)?.broadcast_add(b_hh)?;
        let (gi_c, gh_c) = (g.chunk(3, 1)?, gh.chunk(3, 1)?);
        let r = candle_nn::ops::sigmoid(&(&gi_c[0] + &gh_c[0])?)?;
        let z = candle_nn::ops::sigmoid(&(&gi_c[1] + &gh_c[1])?)?;
        let nn = (&gi_c[2] + (&r * &gh_c[2])?)?.tanh()?;
        h = ((&z * &h)? - ((&z - 1.0)? * nn)?)?;
        out.push(h.clone());
    }
    Tensor::stack(&out, 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use candle_nn::rnn::{GRUState, RNN};

    #[test]
    fn matches_candle_nn_gru_forward_and_backward() {
        let (inp, hid, n) = (7, 5, 9);
        let vm = candle_nn::VarMap::new();
        let vb = candle_nn::VarBuilder::from_varmap(&vm, candle_core::DType::F32, &Device::Cpu);
        let gru = candle_nn::gru(inp, hid, Default::default(), vb.pp("g")).unwrap();
        // non-zero biases so their gradients mean something
        for (k, v) in vm.data().lock().unwrap().iter() {
            if k.contains("bias") {
                let vals: Vec<f32> = (0..3 * hid)
                    .map(|i| (i as f32 * 0.37).sin() * 0.5)
                    .collect();
                v.set(&Tensor::from_vec(vals, 3 * hid, &Device::Cpu).unwrap())
                    .unwrap();
            }
        }
        let get = |name: &str| vm.data().lock().unwrap()[name].clone();
        let (w_ih, w_hh, b_ih, b_hh) = (
            get("g.weight_ih_l0"),
            get("g.weight_hh_l0"),
            get("g.bias_ih_l0"),
            get("g.bias_hh_l0"),
        );
        let xs: Vec<f32> = (0..n * inp).map(|i| (i as f32 * 0.71).cos()).collect();
        let x =
            Var::from_tensor(&Tensor::from_vec(xs, (1, n, inp), &Device::Cpu).unwrap()).unwrap();
        let wts: Vec<f32> = (0..n * hid).map(|i| (i as f32 * 1.3).sin()).collect();
        let wts = Tensor::from_vec(wts, (1, n, hid), &Device::Cpu).unwrap();
        // candle-nn, frame by frame
        let mut state = GRUState {
            h: Tensor::zeros((1, hid), candle_core::DType::F32, &Device::Cpu).unwrap(),
        };
        let mut hs = Vec::new();
        for t in 0..n {
            state = gru
                .step(
                    &x.as_tensor().narrow(1, t, 1).unwrap().squeeze(1).unwrap(),
                    &state,
                )
                .unwrap();
            hs.push(state.h.clone());
        }
        let reference = Tensor::stack(&hs, 1).unwrap();
        // ours
        let gi = crate::ops::add_bias(
            &crate::ops::matmul_rows(x.as_tensor(), &w_ih.as_tensor().t().unwrap()).unwrap(),
            b_ih.as_tensor(),
        )
        .unwrap();
        let ours = gru_sequence(&gi, w_hh.as_tensor(), b_hh.as_tensor()).unwrap();
        let diff = crate::ops::tests::max_diff;
        assert!(
            diff(&ours, &reference) < 1e-5,
            "forward differs by {}",
            diff(&ours, &reference)
        );
        let g1 = (&ours * &wts)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let g2 = (&reference * &wts)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for v in [&x, &w_ih, &w_hh, &b_ih, &b_hh] {
            let (a, b) = (g1.get(v).unwrap(), g2.get(v).unwrap());
            assert!(diff(a, b) < 1e-5, "gradient differs by {}", diff(a, b));
        }
    }
}
