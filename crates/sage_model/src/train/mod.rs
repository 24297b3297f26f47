//! Training: every stage of SAGE on the CPU, resumable bit for bit.
//!
//! Stage order (official README): both VQ-VAEs; upper diffusion; lower diffusion (conditioned on
//! the frozen upper model's samples); decoder with frozen diffusion, then joint fine-tuning of
//! decoder and both diffusion models through the DDIM chains; refiner. Each step `k` of a stage
//! draws its batch and every random choice from an RNG seeded by `(seed, stage, k)`, and the
//! optimiser state is checkpointed, so a resumed run continues exactly where it stopped.

pub mod data;
pub mod diagnose;
pub mod fk;
pub mod loss;
pub mod optim;
pub mod stages;

use crate::POSE_DIM;
use crate::config::SageConfig;
use crate::model::SageModel;
use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use data::WindowSampler;
use optim::{AdamW, AdamWConfig};
use serde::{Deserialize, Serialize};
pub use stages::{Stage, Terms};
use std::collections::HashMap;
use std::path::Path;

/// Schedule and optimiser settings of one stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageSchedule {
    /// Epochs.
    pub epochs: usize,
    /// Optimiser steps per epoch.
    pub steps_per_epoch: usize,
    /// Windows per step (for the refiner: frames per sequence).
    pub batch: usize,
    /// Initial learning rate.
    pub lr: f64,
    /// Epochs after which the learning rate is multiplied by `gamma`.
    pub milestones: Vec<usize>,
    /// Learning-rate factor at each milestone.
    pub gamma: f64,
    /// AdamW β2 (β1 = 0.9).
    pub beta2: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
}

impl StageSchedule {
    /// The official optimiser settings of each stage with `epochs × steps_per_epoch` steps of
    /// `batch` windows; milestones are placed at the same fractions of the run as the official
    /// ones.
    pub fn official(stage: Stage, epochs: usize, steps_per_epoch: usize, batch: usize) -> Self {
        let frac = |fs: &[f64]| {
            fs.iter()
                .map(|f| ((f * epochs as f64).round() as usize).max(1))
                .collect::<Vec<_>>()
        };
        let (lr, milestones, gamma, beta2) = match stage {
            Stage::VqVaeUpper | Stage::VqVaeLower => {
                (1e-4, frac(&[30.0 / 40.0, 50.0 / 40.0]), 0.25, 0.99)
            }
            Stage::DiffusionUpper => (2e-4, frac(&[20.0 / 51.0, 30.0 / 51.0]), 0.25, 0.999),
            Stage::DiffusionLower => (2e-4, frac(&[15.0 / 41.0, 20.0 / 41.0]), 0.2, 0.999),
            Stage::Decoder => (1e-4, vec![], 1.0, 0.999),
            Stage::Finetune => (8e-5, vec![], 1.0, 0.999),
            Stage::Refiner => (8e-5, frac(&[15.0 / 18.0]), 0.2, 0.999),
        };
        Self {
            epochs,
            steps_per_epoch,
            batch,
            lr,
            milestones,
            gamma,
            beta2,
            weight_decay: 1e-4,
        }
    }

    /// Learning rate during `epoch`.
    pub fn lr_at(&self, epoch: usize) -> f64 {
        self.lr
            * self
                .gamma
                .powi(self.milestones.iter().filter(|&&m| epoch >= m).count() as i32)
    }

    /// Total steps.
    pub fn total_steps(&self) -> usize {
        self.epochs * self.steps_per_epoch
    }
}

/// One stage being trained.
pub struct Trainer {
    /// Every network's variables.
    pub varmap: VarMap,
    /// The networks (sharing the variables).
    pub model: SageModel,
    opt: AdamW,
    /// The stage.
    pub stage: Stage,
    /// Its schedule.
    pub schedule: StageSchedule,
    /// Base seed.
    pub seed: u64,
    /// Steps done.
    pub step: usize,
    /// The frozen networks as the fast engine (the refiner stage's inputs; the conditioning
    /// samples of the lower-diffusion and decoder stages, see [`stages::Frozen`]).
    engine: Option<crate::fast::FastModel>,
    /// Shards of a batch and the threads computing them ([`Trainer::set_shards`]).
    shards: Shards,
}

/// How a step's batch is computed: as `count` shards of about `batch / count` windows, each
/// with its own windows and random choices (seeded by the step and the shard) and its own
/// backward pass, their gradients added in proportion to their sizes; on up to `threads`
/// threads at once. Results depend on `count`, never on `threads`. The refiner stage (one
/// sequence per step) is never sharded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shards {
    /// Shards per batch (1: the whole batch at once, as before 2026-12-21).
    pub count: usize,
    /// Threads computing shards at the same time.
    pub threads: usize,
}

impl Shards {
    /// `self`; panics on zero shards or threads.
    fn checked(self) -> Self {
        assert!(
            self.count >= 1 && self.threads >= 1,
            "shards and threads ≥ 1"
        );
        self
    }
}

impl Default for Shards {
    fn default() -> Self {
        Self {
            count: 1,
            threads: 1,
        }
    }
}

/// How the linear layers of the transformer stacks are initialised when a stage starts from
/// scratch ([`Trainer::init_stacks`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StackInit {
    /// PyTorch's `nn.Linear` default, uniform in ±1/√fan_in for weights and biases (what v1
    /// was trained with).
    #[default]
    Pytorch,
    /// The official code's: weights N(0, 0.02), biases 0.
    Official,
}

/// Whether `name` is a linear layer of a transformer stack: attention, MLP and adaLN layers of
/// the VQ-VAE, decoder and DiT blocks, and the timestep-embedding MLP (layer norms, 1×1
/// convolutions, input/output projections, codebooks and the refiner keep their init).
pub fn is_stack_linear(name: &str) -> bool {
    let in_stack = name.contains(".blocks.") || name.contains(".embed_timestep.mlp.");
    let norm = name.contains(".ln") || name.contains("norm");
    in_stack && !norm && (name.ends_with(".weight") || name.ends_with(".bias"))
}

/// One shard's weight (its share of the batch) and gradients.
type ShardGrads = (f64, candle_core::backprop::GradStore);

/// The seed of shard `k` of a step (shard 0 keeps the step's seed, so one shard is the
/// unsharded step exactly).
fn shard_seed(seed: u64, k: usize) -> u64 {
    seed ^ (k as u64).wrapping_mul(0xA076_1D64_78BD_642F)
}

/// Sizes of `count` shards of `batch` (the first ones one larger when it does not divide).
fn shard_sizes(batch: usize, count: usize) -> Vec<usize> {
    let count = count.clamp(1, batch.max(1));
    (0..count)
        .map(|k| batch / count + usize::from(k < batch % count))
        .collect()
}

/// The loss terms of a batch from its shards' `(weight, terms)`: each term's weighted sum (one
/// shard of weight 1: its terms as they are).
fn weighted_terms(shards: &[(f64, Terms)]) -> Terms {
    let Some((_, first)) = shards.first() else {
        return Vec::new();
    };
    first
        .iter()
        .enumerate()
        .map(|(i, (name, _))| {
            let v: f64 = shards.iter().map(|(w, t)| w * f64::from(t[i].1)).sum();
            (*name, v as f32)
        })
        .collect()
}

/// `run(k)` for every shard `k < count`, on up to `threads` threads at once, in shard order.
fn run_shards<T: Send>(
    count: usize,
    threads: usize,
    run: impl Fn(usize) -> Result<T> + Sync,
) -> Vec<Result<T>> {
    if threads <= 1 || count <= 1 {
        return (0..count).map(run).collect();
    }
    let mut outs = Vec::with_capacity(count);
    let run = &run;
    for group in (0..count).collect::<Vec<_>>().chunks(threads) {
        std::thread::scope(|sc| {
            let handles: Vec<_> = group.iter().map(|&k| sc.spawn(move || run(k))).collect();
            for h in handles {
                outs.push(
                    h.join().unwrap_or_else(|_| {
                        Err(candle_core::Error::msg("a shard's thread panicked"))
                    }),
                );
            }
        });
    }
    outs
}

/// Whether a stage's frozen networks run on the fast engine: the refiner always does; the
/// lower-diffusion and decoder stages unless [`Trainer::set_frozen_engine`] turned it off.
fn wants_engine(stage: Stage) -> bool {
    matches!(
        stage,
        Stage::Refiner | Stage::DiffusionLower | Stage::Decoder
    )
}

fn step_seed(seed: u64, stage: Stage, step: usize) -> u64 {
    let s = Stage::ALL.iter().position(|x| *x == stage).unwrap_or(0) as u64;
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (s << 56)
        ^ (step as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93)
}

impl Trainer {
    /// A trainer for `stage`, starting from `weights` (earlier stages' results) or seeded random
    /// weights for whatever `weights` lacks.
    pub fn new(
        config: &SageConfig,
        weights: Option<&HashMap<String, Tensor>>,
        stage: Stage,
        schedule: StageSchedule,
        seed: u64,
    ) -> Result<Self> {
        Self::new_on(config, weights, stage, schedule, seed, &Device::Cpu)
    }

    /// [`Trainer::new`] on `device` (the CPU, or a CUDA device in a build with candle's `cuda`
    /// feature). The seeded initial weights are drawn on the CPU, so they do not depend on it.
    pub fn new_on(
        config: &SageConfig,
        weights: Option<&HashMap<String, Tensor>>,
        stage: Stage,
        schedule: StageSchedule,
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        if !stage.applies(config) {
            candle_core::bail!(
                "stage {} does not exist for a model that is not disentangled",
                stage.name()
            );
        }
        let dev = device.clone();
        let (_, cpu) = SageModel::random(config, seed, &Device::Cpu)?;
        let varmap = if dev.is_cpu() {
            cpu
        } else {
            let vm = candle_nn::VarMap::new();
            {
                let src = cpu.data().lock().expect("varmap lock");
                let mut dst = vm.data().lock().expect("varmap lock");
                for (k, v) in src.iter() {
                    let t = v.as_tensor().to_device(&dev)?;
                    dst.insert(k.clone(), candle_core::Var::from_tensor(&t)?);
                }
            }
            vm
        };
        if let Some(w) = weights {
            let data = varmap.data().lock().expect("varmap lock");
            for (k, v) in data.iter() {
                if let Some(t) = w.get(k) {
                    v.set(&t.to_device(&dev)?)?;
                }
            }
        }
        let model = SageModel::new(config, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
        let vars: Vec<(String, candle_core::Var)> = varmap
            .data()
            .lock()
            .expect("varmap lock")
            .iter()
            .filter(|(k, _)| {
                stage.trains().iter().any(|p| k.starts_with(p)) && !k.ends_with("embed_prob")
            })
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let opt = AdamW::new(
            vars,
            AdamWConfig {
                lr: schedule.lr,
                beta1: 0.9,
                beta2: schedule.beta2,
                eps: 1e-8,
                weight_decay: schedule.weight_decay,
            },
        )?;
        let engine = if wants_engine(stage) {
            Some(crate::fast::FastModel::new(
                config,
                &crate::io::varmap_tensors(&varmap),
            )?)
        } else {
            None
        };
        Ok(Self {
            varmap,
            model,
            opt,
            stage,
            schedule,
            seed,
            step: 0,
            engine,
            shards: Shards::default(),
        })
    }

    /// Computes each batch as shards ([`Shards`]). Panics on zero shards or threads.
    pub fn set_shards(&mut self, shards: Shards) {
        self.shards = shards.checked();
    }

    /// Re-initialises the linear layers of the transformer stacks this stage trains
    /// ([`is_stack_linear`]) as `init` says, from an RNG seeded by `seed` and the stage. Call
    /// it on a stage started from scratch, before its first step. Returns how many tensors
    /// were set (0 for [`StackInit::Pytorch`], which is how they were made).
    pub fn init_stacks(&mut self, init: StackInit, seed: u64) -> Result<usize> {
        if init == StackInit::Pytorch {
            return Ok(0);
        }
        use rand::SeedableRng;
        use rand_distr::Distribution;
        let mut rng = rand::rngs::StdRng::seed_from_u64(step_seed(seed, self.stage, usize::MAX));
        let normal = rand_distr::Normal::new(0.0f32, 0.02).expect("valid normal");
        let mut n = 0;
        for name in self.trained_names() {
            if !is_stack_linear(&name) {
                continue;
            }
            let data = self.varmap.data().lock().expect("varmap lock");
            let var = &data[&name];
            let shape = var.as_tensor().shape().clone();
            let values: Vec<f32> = if name.ends_with(".bias") {
                vec![0.0; shape.elem_count()]
            } else {
                (0..shape.elem_count())
                    .map(|_| normal.sample(&mut rng))
                    .collect()
            };
            var.set(&Tensor::from_vec(values, shape, var.as_tensor().device())?)?;
            n += 1;
        }
        self.model.prepare()?;
        if let Some(e) = &mut self.engine {
            *e = crate::fast::FastModel::new(
                &self.model.config,
                &crate::io::varmap_tensors(&self.varmap),
            )?;
        }
        Ok(n)
    }

    /// Whether the lower-diffusion and decoder stages sample their frozen conditioning latents
    /// with the fast engine (`true`, the default) or through candle (`false`: the way before
    /// 2026-12-21, kept to compare speed and losses). No effect on the other stages.
    pub fn set_frozen_engine(&mut self, on: bool) -> Result<()> {
        if self.stage == Stage::Refiner || !wants_engine(self.stage) {
            return Ok(());
        }
        self.engine = if on {
            Some(crate::fast::FastModel::new(
                &self.model.config,
                &self.tensors(),
            )?)
        } else {
            None
        };
        Ok(())
    }

    /// Names of the variables this stage optimises.
    pub fn trained_names(&self) -> Vec<String> {
        self.opt.names().map(String::from).collect()
    }

    /// One optimiser step. Returns the loss terms and how many trained variables received no
    /// gradient (should be 0).
    pub fn step(&mut self, sampler: &WindowSampler) -> Result<(Terms, usize)> {
        let epoch = self.step / self.schedule.steps_per_epoch.max(1);
        self.opt.config.lr = self.schedule.lr_at(epoch);
        let seed = step_seed(self.seed, self.stage, self.step);
        if self.stage == Stage::Refiner {
            let (loss, terms) = self.refiner_loss(sampler, seed)?;
            let missing = self.opt.backward_step(&loss)?;
            self.step += 1;
            return Ok((terms, missing));
        }
        let (loss, terms, codes) = self.sharded_losses(sampler, seed)?;
        let missing = self.opt.step_with(&loss)?;
        if let Some(codes) = codes {
            self.cvq_update(&codes)?;
        }
        self.step += 1;
        Ok((terms, missing))
    }

    /// The refiner stage's loss on one sequence: the frozen networks' poses by the engine,
    /// refined with gradients.
    fn refiner_loss(&self, sampler: &WindowSampler, seed: u64) -> Result<(Tensor, Terms)> {
        let engine = self.engine.as_ref().expect("refiner stage has an engine");
        let (windows, target) = sampler.sequence(self.schedule.batch, seed);
        let n = target.len() / POSE_DIM;
        let cfg = &self.model.config;
        let (half, lat) = (cfg.window / 2, cfg.latent_dim);
        // the frozen networks' poses, 64 windows at a time, the chunks spread over the shard
        // threads (the engine's results do not depend on how a batch is split)
        let chunk = |c: usize| -> Result<Vec<f32>> {
            let (a, b) = (c * 64, (c * 64 + 64).min(n));
            let (mut nu, mut nl) = (Vec::new(), Vec::new());
            for i in a..b {
                let (u, l) = crate::estimator::window_noise(
                    seed,
                    i as u64,
                    half,
                    lat,
                    cfg.sampler.init_noise,
                );
                nu.extend(u);
                nl.extend(l);
            }
            let w = &windows[a * cfg.window * 54..b * cfg.window * 54];
            let mut ws = crate::fast::Workspace::default();
            Ok(engine.infer_windows(w, b - a, &nu, &nl, &mut ws))
        };
        let mut x = Vec::with_capacity(n * POSE_DIM);
        for part in run_shards(n.div_ceil(64), self.shards.threads, chunk) {
            x.extend(part?);
        }
        let dev = &self.model.device;
        let xin = Tensor::from_vec(x, (1, n, POSE_DIM), dev)?;
        let pred = self.model.refiner.forward_seq(&xin)?.squeeze(0)?;
        let tgt = Tensor::from_vec(target, (n, POSE_DIM), dev)?;
        stages::refiner_loss(&pred, &tgt)
    }

    /// Per shard its weight (share of the batch) and gradients, the loss terms (weighted by
    /// shard size) and the CVQ codes of all shards, of one step's batch ([`Shards`]).
    fn sharded_losses(
        &self,
        sampler: &WindowSampler,
        seed: u64,
    ) -> Result<(Vec<ShardGrads>, Terms, Option<stages::VqCodes>)> {
        let sizes = shard_sizes(self.schedule.batch, self.shards.count);
        let (model, stage, engine) = (&self.model, self.stage, self.engine.as_ref());
        let run = |k: usize| -> Result<(
            Terms,
            Option<stages::VqCodes>,
            candle_core::backprop::GradStore,
        )> {
            let s = shard_seed(seed, k);
            let batch = sampler.batch(sizes[k], s, &model.device)?;
            let (loss, terms, codes) = stages::stage_loss_codes(model, stage, &batch, s, engine)?;
            Ok((terms, codes, loss.backward()?))
        };
        let outs = run_shards(sizes.len(), self.shards.threads, run);
        let total = self.schedule.batch.max(1) as f64;
        let mut shard_terms = Vec::with_capacity(outs.len());
        let mut shards = Vec::with_capacity(outs.len());
        let (mut feats, mut idx) = (Vec::new(), Vec::new());
        for (k, out) in outs.into_iter().enumerate() {
            let (t, codes, grads) = out?;
            let w = sizes[k] as f64 / total;
            if let Some(c) = codes {
                feats.push(c.features);
                idx.push(c.indices);
            }
            shard_terms.push((w, t));
            shards.push((w, grads));
        }
        let terms = weighted_terms(&shard_terms);
        let codes = if feats.is_empty() {
            None
        } else {
            Some(stages::VqCodes {
                features: Tensor::cat(&feats, 0)?,
                indices: Tensor::cat(&idx, 0)?,
            })
        };
        Ok((shards, terms, codes))
    }

    /// The CVQ code update of a VQ-VAE stage after its optimiser step (nothing when the
    /// VQ-VAE's config has `cvq` off): the usage EMA and the codebooks are set in place.
    fn cvq_update(&self, codes: &stages::VqCodes) -> Result<()> {
        let (vq, prefix) = match self.stage {
            Stage::VqVaeUpper => (&self.model.vqvae_upper, "vqvae_upper"),
            Stage::VqVaeLower => match &self.model.vqvae_lower {
                Some(v) => (v, "vqvae_lower"),
                None => return Ok(()),
            },
            _ => return Ok(()),
        };
        if !vq.quantizer.cvq {
            return Ok(());
        }
        let (prob, books) = vq.quantizer.cvq_update(&codes.features, &codes.indices)?;
        let data = self.varmap.data().lock().expect("varmap lock");
        let var = |name: String| {
            data.get(&name)
                .ok_or_else(|| candle_core::Error::msg(format!("no variable {name}")))
        };
        var(format!("{prefix}.quantizer.embed_prob"))?.set(&prob)?;
        for (k, b) in books.iter().enumerate() {
            var(format!("{prefix}.quantizer.embeddings.{k}.weight"))?.set(b)?;
        }
        Ok(())
    }

    /// Every variable's value (for saving weights).
    pub fn tensors(&self) -> HashMap<String, Tensor> {
        crate::io::varmap_tensors(&self.varmap)
    }

    /// Writes a checkpoint: weights, optimiser moments, step.
    pub fn save_checkpoint(&self, path: &Path) -> Result<()> {
        let json = serde_json::to_string(&self.model.config).map_err(candle_core::Error::msg)?;
        let run = (self.stage.name(), self.step, self.seed, &self.schedule);
        let config = ("sage_config", json);
        write_checkpoint(
            path,
            &self.tensors(),
            &self.opt,
            config,
            run,
            self.shards.count,
        )
    }

    /// Resumes from a checkpoint written by [`Trainer::save_checkpoint`] for the same stage and
    /// shard count ([`Trainer::set_shards`] first: another count would continue another run).
    pub fn load_checkpoint(&mut self, path: &Path) -> Result<()> {
        let (t, step) = read_checkpoint(path, self.stage.name(), &self.varmap, self.shards.count)?;
        self.opt.load_state(&t, step as u64)?;
        self.step = step;
        self.model.prepare()?;
        if self.engine.is_some() {
            self.engine = Some(crate::fast::FastModel::new(
                &self.model.config,
                &self.tensors(),
            )?);
        }
        Ok(())
    }
}

/// Writes weights (`w.<name>`), the optimiser's moments, the model config (`(key, json)`), the
/// run's `(stage, step, seed, schedule)` and its shard count to a checkpoint file (atomically: a
/// temporary file renamed).
fn write_checkpoint(
    path: &Path,
    weights: &HashMap<String, Tensor>,
    opt: &AdamW,
    config: (&str, String),
    (stage, step, seed, schedule): (&str, usize, u64, &StageSchedule),
    shards: usize,
) -> Result<()> {
    let mut t: HashMap<String, Tensor> = weights
        .iter()
        .map(|(k, v)| (format!("w.{k}"), v.clone()))
        .collect();
    t.extend(opt.state());
    let schedule = serde_json::to_string(schedule).map_err(candle_core::Error::msg)?;
    let m: HashMap<String, String> = [
        ("format", "sage-checkpoint/1".to_string()),
        (config.0, config.1),
        ("stage", stage.to_string()),
        ("step", step.to_string()),
        ("seed", seed.to_string()),
        ("schedule", schedule),
        ("shards", shards.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let tmp = path.with_extension("tmp");
    let mut sorted: Vec<(&String, &Tensor)> = t.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(b.0));
    safetensors::serialize_to_file(sorted, Some(m), &tmp).map_err(candle_core::Error::wrap)?;
    std::fs::rename(&tmp, path).map_err(candle_core::Error::wrap)
}

/// Reads a checkpoint of `stage` written with `shards` shards (checkpoints from before shards
/// existed count as one): sets every variable of `varmap` from it and returns all its tensors
/// (for the optimiser state) and the step.
fn read_checkpoint(
    path: &Path,
    stage: &str,
    varmap: &VarMap,
    shards: usize,
) -> Result<(HashMap<String, Tensor>, usize)> {
    let bytes = std::fs::read(path).map_err(candle_core::Error::wrap)?;
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(candle_core::Error::wrap)?;
    let m = meta.metadata().clone().unwrap_or_default();
    if m.get("stage").map(String::as_str) != Some(stage) {
        candle_core::bail!(
            "{}: checkpoint of stage {:?}, not {stage}",
            path.display(),
            m.get("stage"),
        );
    }
    let step: usize = m
        .get("step")
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| candle_core::Error::msg("checkpoint has no step"))?;
    let written: usize = m.get("shards").and_then(|s| s.parse().ok()).unwrap_or(1);
    if written != shards {
        candle_core::bail!(
            "{}: the run was trained with {written} shard(s) per batch; resume it with --shards \
             {written} (another count would continue a different run)",
            path.display()
        );
    }
    let t = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?;
    {
        let data = varmap.data().lock().expect("varmap lock");
        for (k, v) in data.iter() {
            let w = t
                .get(&format!("w.{k}"))
                .ok_or_else(|| candle_core::Error::msg(format!("checkpoint has no w.{k}")))?;
            v.set(w)?;
        }
    }
    Ok((t, step))
}

/// Trains the regression baseline ([`crate::baseline`]): one stage, `baseline`, with the SAGE
/// decoder's loss and optimiser settings.
pub struct RegressionTrainer {
    /// The variables.
    pub varmap: VarMap,
    /// The network (sharing the variables).
    pub model: crate::baseline::Regressor,
    opt: AdamW,
    /// Its schedule.
    pub schedule: StageSchedule,
    /// Base seed.
    pub seed: u64,
    /// Steps done.
    pub step: usize,
    shards: Shards,
}

/// The stage name of the regression baseline (checkpoints, logs).
pub const REGRESSION_STAGE: &str = "baseline";

impl RegressionTrainer {
    /// A trainer with seeded random weights. The schedule's optimiser settings are the SAGE
    /// decoder's (`StageSchedule::official(Stage::Decoder, ..)`).
    pub fn new(
        config: &crate::baseline::RegressionConfig,
        schedule: StageSchedule,
        seed: u64,
    ) -> Result<Self> {
        let (model, varmap) = crate::baseline::Regressor::random(config, seed, &Device::Cpu)?;
        let vars: Vec<(String, candle_core::Var)> = varmap
            .data()
            .lock()
            .expect("varmap lock")
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let opt = AdamW::new(
            vars,
            AdamWConfig {
                lr: schedule.lr,
                beta1: 0.9,
                beta2: schedule.beta2,
                eps: 1e-8,
                weight_decay: schedule.weight_decay,
            },
        )?;
        Ok(Self {
            varmap,
            model,
            opt,
            schedule,
            seed,
            step: 0,
            shards: Shards::default(),
        })
    }

    /// Computes each batch as shards ([`Shards`]). Panics on zero shards or threads.
    pub fn set_shards(&mut self, shards: Shards) {
        self.shards = shards.checked();
    }

    /// One optimiser step; returns the loss terms and how many variables got no gradient.
    pub fn step(&mut self, sampler: &WindowSampler) -> Result<(Terms, usize)> {
        let epoch = self.step / self.schedule.steps_per_epoch.max(1);
        self.opt.config.lr = self.schedule.lr_at(epoch);
        let seed = (self.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (0xBA5E << 48))
            ^ (self.step as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93);
        let sizes = shard_sizes(self.schedule.batch, self.shards.count);
        let model = &self.model;
        let run = |k: usize| -> Result<(Terms, candle_core::backprop::GradStore)> {
            let batch = sampler.batch(sizes[k], shard_seed(seed, k), &Device::Cpu)?;
            let b = batch.sparse.dim(0)?;
            let pred = model.forward(&batch.sparse, true)?;
            let target = stages::last_frame(&batch.rot6d)?.reshape((b, POSE_DIM))?;
            let (loss, terms) = stages::pose_loss(&pred, &target, &batch.pos_last)?;
            Ok((terms, loss.backward()?))
        };
        let total = self.schedule.batch.max(1) as f64;
        let mut grads = Vec::with_capacity(sizes.len());
        let mut shard_terms = Vec::with_capacity(sizes.len());
        for (k, out) in run_shards(sizes.len(), self.shards.threads, run)
            .into_iter()
            .enumerate()
        {
            let (t, g) = out?;
            let w = sizes[k] as f64 / total;
            shard_terms.push((w, t));
            grads.push((w, g));
        }
        let missing = self.opt.step_with(&grads)?;
        self.step += 1;
        Ok((weighted_terms(&shard_terms), missing))
    }

    /// Every variable's value.
    pub fn tensors(&self) -> HashMap<String, Tensor> {
        crate::io::varmap_tensors(&self.varmap)
    }

    /// Writes a checkpoint.
    pub fn save_checkpoint(&self, path: &Path) -> Result<()> {
        let json = serde_json::to_string(&self.model.config).map_err(candle_core::Error::msg)?;
        let run = (REGRESSION_STAGE, self.step, self.seed, &self.schedule);
        let config = (crate::io::REGRESSION_KEY, json);
        write_checkpoint(
            path,
            &self.tensors(),
            &self.opt,
            config,
            run,
            self.shards.count,
        )
    }

    /// Resumes from a checkpoint written by [`RegressionTrainer::save_checkpoint`] with the same
    /// shard count.
    pub fn load_checkpoint(&mut self, path: &Path) -> Result<()> {
        let (t, step) = read_checkpoint(path, REGRESSION_STAGE, &self.varmap, self.shards.count)?;
        self.opt.load_state(&t, step as u64)?;
        self.step = step;
        Ok(())
    }
}
