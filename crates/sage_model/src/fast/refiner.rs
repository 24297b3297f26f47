//! The engine's refiner ([`crate::refiner::Refiner`]): GRU layers and the output layer with
//! its residual, one step for `B` streams at a time.

use super::Workspace;
use super::nn::*;
use crate::POSE_DIM;
use crate::config::SageConfig;
use crate::kernels::{self, Mat};
use candle_core::{Result, Tensor};
use std::collections::HashMap;

#[derive(Clone, Debug)]
struct GruLayer {
    w_ih: Mat,
    w_hh: Mat,
    b_ih: Vec<f32>,
    b_hh: Vec<f32>,
    input: usize,
}

#[derive(Clone, Debug)]
pub(super) struct Refiner {
    gru: Vec<GruLayer>,
    out_w: Mat,
    out_b: Vec<f32>,
    hidden: usize,
}

impl Refiner {
    pub(super) fn new(cfg: &SageConfig, tensors: &HashMap<String, Tensor>) -> Result<Self> {
        let h = cfg.refiner.hidden;
        let gru = (0..cfg.refiner.layers)
            .map(|k| {
                let p = format!("refiner.refine_net.l{k}.");
                Ok(GruLayer {
                    w_ih: get_mat(tensors, &format!("{p}weight_ih_l0"))?,
                    w_hh: get_mat(tensors, &format!("{p}weight_hh_l0"))?,
                    b_ih: get(tensors, &format!("{p}bias_ih_l0"))?,
                    b_hh: get(tensors, &format!("{p}bias_hh_l0"))?,
                    input: if k == 0 { POSE_DIM } else { h },
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            gru,
            out_w: get_mat(tensors, "refiner.linear.weight")?,
            out_b: get(tensors, "refiner.linear.bias")?,
            hidden: h,
        })
    }

    /// One step for `B` streams: `x (B, 132)` → refined, `state[layer]` `(B, hidden)`.
    pub(super) fn step(
        &self,
        x: &[f32],
        batch: usize,
        state: &mut [Vec<f32>],
        ws: &mut Workspace,
    ) -> Vec<f32> {
        let h = self.hidden;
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
        let mut out = vec![0.0; batch * POSE_DIM];
        linear(
            &input,
            batch,
            h,
            &self.out_w,
            Some(&self.out_b),
            POSE_DIM,
            &mut out,
        );
        for (o, xi) in out.iter_mut().zip(x) {
            *o += xi;
        }
        out
    }
}
