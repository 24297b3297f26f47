//! AdamW with state that can be saved and restored (candle-nn's keeps it private), so a resumed
//! run continues bit for bit.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
use std::collections::HashMap;

/// AdamW settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamWConfig {
    /// Learning rate.
    pub lr: f64,
    /// β1.
    pub beta1: f64,
    /// β2.
    pub beta2: f64,
    /// ε.
    pub eps: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
}

/// AdamW over named variables.
pub struct AdamW {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Steps taken.
    pub step: u64,
    /// Settings (the learning rate may be changed between steps).
    pub config: AdamWConfig,
}

impl AdamW {
    /// Optimises `vars` (sorted by name for a stable order).
    pub fn new(mut vars: Vec<(String, Var)>, config: AdamWConfig) -> Result<Self> {
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let m = vars
            .iter()
            .map(|(_, v)| v.as_tensor().zeros_like())
            .collect::<Result<_>>()?;
        let v = vars
            .iter()
            .map(|(_, v)| v.as_tensor().zeros_like())
            .collect::<Result<_>>()?;
        Ok(Self {
            vars,
            m,
            v,
            step: 0,
            config,
        })
    }

    /// Names of the optimised variables.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.vars.iter().map(|(n, _)| n.as_str())
    }

    /// Backward pass of `loss` and one update. Returns how many variables got no gradient.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<usize> {
        self.step_with(&[(1.0, loss.backward()?)])
    }

    /// One update with the gradient `Σ wᵢ gᵢ` of several backward passes (the shards of a
    /// batch, `wᵢ` the share of the batch each one holds; one pass with weight 1 is
    /// [`AdamW::backward_step`] exactly). Returns how many variables got no gradient.
    pub fn step_with(&mut self, grads: &[(f64, GradStore)]) -> Result<usize> {
        self.step += 1;
        let c = self.config;
        let t = self.step as i32;
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2 = 1.0 - c.beta2.powi(t);
        let mut missing = 0;
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let mut sum: Option<Tensor> = None;
            for (w, store) in grads {
                if let Some(g) = store.get(var) {
                    let g = if *w == 1.0 { g.clone() } else { (g * *w)? };
                    sum = Some(match sum {
                        Some(s) => (s + g)?,
                        None => g,
                    });
                }
            }
            let Some(g) = sum.as_ref() else {
                missing += 1;
                continue;
            };
            let m = ((&self.m[i] * c.beta1)? + (g * (1.0 - c.beta1))?)?;
            let v = ((&self.v[i] * c.beta2)? + (g.sqr()? * (1.0 - c.beta2))?)?;
            let update = ((&m / bc1)? / ((&v / bc2)?.sqrt()? + c.eps)?)?;
            let decayed = (var.as_tensor() * (1.0 - c.lr * c.weight_decay))?;
            var.set(&(decayed - (update * c.lr)?)?)?;
            self.m[i] = m.detach();
            self.v[i] = v.detach();
        }
        Ok(missing)
    }

    /// The moments, for a checkpoint (`adam.m.<name>`, `adam.v.<name>`).
    pub fn state(&self) -> HashMap<String, Tensor> {
        let mut h = HashMap::new();
        for (i, (n, _)) in self.vars.iter().enumerate() {
            h.insert(format!("adam.m.{n}"), self.m[i].clone());
            h.insert(format!("adam.v.{n}"), self.v[i].clone());
        }
        h
    }

    /// Restores the moments saved by [`AdamW::state`].
    pub fn load_state(&mut self, t: &HashMap<String, Tensor>, step: u64) -> Result<()> {
        for (i, (n, _)) in self.vars.iter().enumerate() {
            let get = |k: String| {
                t.get(&k)
                    .cloned()
                    .ok_or_else(|| candle_core::Error::msg(format!("checkpoint has no {k}")))
            };
            self.m[i] = get(format!("adam.m.{n}"))?;
            self.v[i] = get(format!("adam.v.{n}"))?;
        }
        self.step = step;
        Ok(())
    }
}
