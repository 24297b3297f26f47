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
        let layers = (0..r.layers)
            .map(|k| {
                let input = if k == 0 { POSE_DIM } else { r.hidden };
                gru(
                    input,
                    r.hidden,
                    GRUConfig::default(),
                    vb.pp(format!("refine_net.l{k}")),
                )
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            layers,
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

    /// A whole sequence `(B, N, 132)` from zero state.
    pub fn forward_seq(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n, _) = x.dims3()?;
        let mut state = self.zero_state(b, x.device())?;
        let mut out = Vec::with_capacity(n);
        for i in 0..n {
            out.push(self.step(&x.narrow(1, i, 1)?.squeeze(1)?, &mut state)?);
        }
        Tensor::stack(&out, 1)
    }
}
