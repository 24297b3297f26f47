//! The refiner: a residual 2-layer GRU over the stream of per-frame poses,
//! `out = in + Linear(GRU(in))`, zero initial state. candle's GRU is one layer, so layers are
//! stacked (`refine_net.l{k}.*_l0` here, `refine_net.*_l{k}` in the official checkpoint).

use crate::POSE_DIM;
use crate::config::SageConfig;
use crate::nn::{Linear, linear};
use candle_core::{Module, Result, Tensor};
use candle_nn::rnn::{GRU, GRUConfig, GRUState, RNN};
use candle_nn::{VarBuilder, gru};

/// The refiner.
#[derive(Clone, Debug)]
pub struct Refiner {
    layers: Vec<GRU>,
    /// Each layer's `(W_ih, b_ih, W_hh, b_hh)` (the same variables as `layers`), for the
    /// whole-sequence path of [`Refiner::forward_seq`].
    weights: Vec<[Tensor; 4]>,
    linear: Linear,
    hidden: usize,
}

/// Hidden state of every layer `(B, hidden)`.
#[derive(Clone, Debug)]
pub struct RefinerState {
    /// Per layer.
    pub h: Vec<Tensor>,
}

impl Refiner {
    /// Builds the refiner.
    pub fn new(cfg: &SageConfig, vb: VarBuilder) -> Result<Self> {
        let r = &cfg.refiner;
        let mut layers = Vec::with_capacity(r.layers);
        let mut weights = Vec::with_capacity(r.layers);
        for k in 0..r.layers {
            let input = if k == 0 { POSE_DIM } else { r.hidden };
            let vb = vb.pp(format!("refine_net.l{k}"));
            layers.push(gru(input, r.hidden, GRUConfig::default(), vb.clone())?);
            let g3 = 3 * r.hidden;
            weights.push([
                vb.get((g3, input), "weight_ih_l0")?,
                vb.get(g3, "bias_ih_l0")?,
                vb.get((g3, r.hidden), "weight_hh_l0")?,
                vb.get(g3, "bias_hh_l0")?,
            ]);
        }
        Ok(Self {
            layers,
            weights,
            linear: linear(r.hidden, POSE_DIM, vb.pp("linear"))?,
            hidden: r.hidden,
        })
    }

    /// Zero state for `batch` streams.
    pub fn zero_state(&self, batch: usize, device: &candle_core::Device) -> Result<RefinerState> {
        Ok(RefinerState {
            h: (0..self.layers.len())
                .map(|_| Tensor::zeros((batch, self.hidden), candle_core::DType::F32, device))
                .collect::<Result<_>>()?,
        })
    }

    /// One frame `(B, 132)` → refined `(B, 132)`, advancing `state`.
    pub fn step(&self, x: &Tensor, state: &mut RefinerState) -> Result<Tensor> {
        let mut h = x.clone();
        for (layer, s) in self.layers.iter().zip(state.h.iter_mut()) {
            let next = layer.step(&h, &GRUState { h: s.clone() })?;
            *s = next.h.clone();
            h = next.h;
        }
        x + self.linear.forward(&h)?
    }

    /// A whole sequence `(B, N, 132)` from zero state: each layer's input products of all
    /// frames at once, then its recurrence as one operation ([`crate::ops::gru_sequence`], with
    /// a backward pass through time): what training uses. Same values as [`Refiner::step`]
    /// frame by frame (tested).
    pub fn forward_seq(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for [w_ih, b_ih, w_hh, b_hh] in &self.weights {
            let gi = crate::ops::add_bias(&crate::ops::matmul_rows(&h, &w_ih.t()?)?, b_ih)?;
            h = crate::ops::gru_sequence(&gi, w_hh, b_hh)?;
        }
        x + self.linear.forward(&h)?
    }

    /// [`Refiner::forward_seq`] frame by frame through [`Refiner::step`] (candle-nn's GRU).
    pub fn forward_seq_stepwise(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n, _) = x.dims3()?;
        let mut state = self.zero_state(b, x.device())?;
        let mut out = Vec::with_capacity(n);
        for i in 0..n {
            out.push(self.step(&x.narrow(1, i, 1)?.squeeze(1)?, &mut state)?);
        }
        Tensor::stack(&out, 1)
    }
}
