//! `sage train`: every stage from the command line, with progress bars, checkpoints, resume,
//! fixed seeds, a CSV loss log and PNG loss curves.

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use sage_model::baseline::RegressionConfig;
use sage_model::config::{Canonicalization, SageConfig};
use sage_model::train::data::WindowSampler;
use sage_model::train::{RegressionTrainer, Stage, StageSchedule, Trainer};
use sage_motion::dataset::Augment;
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args, Clone)]
pub struct TrainArgs {
    /// Stage: vqvae-upper, vqvae-lower, diffusion-upper, diffusion-lower, decoder, finetune,
    /// refiner, or `all` (every stage in order, skipping finished ones); `baseline` trains the
    /// AvatarPoser-style regression baseline instead (`--preset regression-64|regression-128`);
    /// `plot` redraws the loss curves of `--out` from their CSVs.
    pub stage: String,
    /// Model preset (ignored when the output folder already holds weights with a config).
    #[arg(long, default_value = "cpu-64")]
    pub preset: String,
    /// Training data, its split and the mix of datasets.
    #[command(flatten)]
    pub data: crate::train_data::DataArgs,
    /// Output folder: weights.safetensors, `<stage>.ckpt`, `<stage>.csv`, `<stage>.png`.
    #[arg(long)]
    pub out: PathBuf,
    /// Epochs per stage (default: per stage, see `--budget`).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Steps per epoch.
    #[arg(long)]
    pub steps_per_epoch: Option<usize>,
    /// Windows per step (refiner: frames per sequence).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Seed.
    #[arg(long, default_value_t = 10)]
    pub seed: u64,
    /// Continue from the stage's checkpoint if there is one.
    #[arg(long)]
    pub resume: bool,
    /// Turn the augmentations (mirror, yaw, speed) off.
    #[arg(long)]
    pub no_augment: bool,
    /// Input canonicalisation: world, head-relative, head-relative-yaw.
    #[arg(long)]
    pub canonicalization: Option<String>,
    /// Scale of the default schedule (1.0 = the shipped model's schedule in `docs/training.md`).
    #[arg(long, default_value_t = 1.0)]
    pub budget: f64,
    /// Before the diffusion stages, set `latent_scale` to the VQ latents' RMS (a deviation from
    /// the official code, which uses the latents as they are).
    #[arg(long)]
    pub scale_latents: bool,
    /// The paper's "parallel" ablation: the lower-body diffusion is not conditioned on the
    /// upper latent (`SageConfig::stratified = false`, recorded in the weights).
    #[arg(long)]
    pub parallel_diffusion: bool,
    /// The paper's "w/o disentanglement" ablation: one full-body VQ-VAE and one diffusion model
    /// (`SageConfig::disentangled = false`, recorded in the weights; the lower-body stages are
    /// skipped).
    #[arg(long)]
    pub no_disentanglement: bool,
    /// Train the VQ-VAEs with the official code's CVQ-VAE extras (`VqVaeConfig::cvq`: online
    /// re-initialisation of dead codes, contrastive term; recorded in the weights). On in the
    /// `paper` preset; allowed while no VQ-VAE is trained.
    #[arg(long)]
    pub cvq: bool,
    /// Resize the full-body decoder to `WIDTH,LAYERS` (heads = WIDTH / 32): a deviation to test
    /// whether decoder capacity limits accuracy (`docs/ablations.md`). Allowed while the decoder
    /// is untrained; the VQ-VAEs and diffusion models do not depend on it.
    #[arg(long, value_name = "WIDTH,LAYERS", value_delimiter = ',')]
    pub decoder_size: Option<Vec<usize>>,
    /// Start the stage from freshly initialised parameters instead of the ones already in
    /// `weights.safetensors`, to train a stage again with another schedule (with `--resume`,
    /// the stage's own checkpoint still takes precedence). Not for `finetune`, which
    /// continues trained stages by definition.
    #[arg(long)]
    pub fresh: bool,
    /// Device: `cpu`, or `cuda` (GPU 0) in a build with `--features cuda`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Seconds between checkpoints.
    #[arg(long, default_value_t = 120)]
    pub checkpoint_every: u64,
    /// The default schedules are in passes over the data: their steps per epoch grow with the
    /// training windows over the CMU train split's ([`CMU_TRAIN_WINDOWS`]), so more data trains
    /// longer, up to this factor (the stated budget: 1 keeps the CMU schedule whatever the data).
    /// `--steps-per-epoch` overrides it.
    #[arg(long, default_value_t = 4.0)]
    pub max_data_scale: f64,
    /// CPU threads for the tensor maths (candle's matrix products and rayon). Default: every
    /// core (`docs/training.md`: two threads train 1.2–1.5× faster than one on this 2-core
    /// machine; `scripts/threads.sh` measures it); `RAYON_NUM_THREADS` set in the environment
    /// wins over the default, `--threads` over both.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Sample the frozen diffusion models of the lower-diffusion and decoder stages through
    /// candle, as before 2026-12-21, instead of with the fast inference engine (same values to
    /// float rounding, several times slower): to compare speed and loss curves.
    #[arg(long)]
    pub frozen_candle: bool,
    /// Shards per batch: each step's batch is computed as this many parts, each with its own
    /// windows, random choices and backward pass, their gradients added (`Shards` in
    /// `sage_model::train`), on up to `--threads` threads at once while the tensor maths of each
    /// runs on one. Results depend on the shard count, never on the threads or the machine.
    /// 1 computes the whole batch at once with `--threads` threads inside candle's maths (how
    /// v1 was trained). The refiner stage is never sharded.
    #[arg(long, default_value_t = 2)]
    pub shards: usize,
    /// The no-latent control (issue 34's E3): the decoder receives both sampled latents times
    /// 0 (`SageConfig::latent_scale = [0, 0]`, recorded in the weights), so it learns the pose
    /// from the trackers alone. Allowed while the decoder is untrained and the diffusion stages
    /// are trained already (their targets are divided by the scale).
    #[arg(long)]
    pub zero_latents: bool,
    /// Learning-rate schedule of the stages with drops (VQ-VAEs, diffusion, refiner):
    /// `official` (the official drops at the same fractions of the run), `constant` (none), or
    /// `final-decay` (constant, then ×0.1 for the last tenth of the epochs). Issue 34's E4.
    #[arg(long, value_enum, default_value_t = LrSchedule::Official)]
    pub lr_schedule: LrSchedule,
    /// Initialisation of the transformer stacks' linear layers (attention, MLPs, adaLN, time
    /// embedding) of the stages started from scratch: `pytorch` (uniform ±1/√fan_in, biases
    /// too: what v1 was trained with) or `official` (weights N(0, 0.02), biases 0). Issue
    /// 34's E5.
    #[arg(long, value_enum, default_value_t = InitArg::Pytorch)]
    pub init: InitArg,
}

/// `--init` (see [`sage_model::train::StackInit`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum InitArg {
    /// Uniform ±1/√fan_in, biases too (v1).
    Pytorch,
    /// Weights N(0, 0.02), biases 0 (the official code).
    Official,
}

impl From<InitArg> for sage_model::train::StackInit {
    fn from(a: InitArg) -> Self {
        match a {
            InitArg::Pytorch => Self::Pytorch,
            InitArg::Official => Self::Official,
        }
    }
}

/// `--lr-schedule`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LrSchedule {
    /// The official drops at the same fractions of the run.
    Official,
    /// No drops.
    Constant,
    /// No drops until the last tenth of the epochs, then ×0.1.
    FinalDecay,
}

impl LrSchedule {
    /// Applies the choice to a stage's official schedule.
    fn apply(self, s: &mut StageSchedule) {
        match self {
            LrSchedule::Official => {}
            LrSchedule::Constant => s.milestones.clear(),
            LrSchedule::FinalDecay => {
                if !s.milestones.is_empty() {
                    let e = s.epochs;
                    s.milestones = vec![(e - e.div_ceil(10)).max(1)];
                    s.gamma = 0.1;
                }
            }
        }
    }
}

/// Usable 20-frame windows of the CMU train split (`data/cmu.sagedata`, `data/split.toml`): the
/// data size the default schedules were made for (`docs/training.md`).
pub const CMU_TRAIN_WINDOWS: usize = 97_819;

/// What the default schedules' steps per epoch are multiplied by: `--budget` times the data's
/// windows over [`CMU_TRAIN_WINDOWS`], the latter at most `--max-data-scale` (exactly 1 on CMU).
fn schedule_scale(a: &TrainArgs, windows: usize) -> f64 {
    let data = if windows == CMU_TRAIN_WINDOWS {
        1.0
    } else {
        (windows as f64 / CMU_TRAIN_WINDOWS as f64).min(a.max_data_scale.max(0.0))
    };
    println!(
        "schedule: budget {} × data {data:.3} ({windows} windows per pass over CMU's {CMU_TRAIN_WINDOWS}, at most {}) = {:.3} × the default steps per epoch",
        a.budget,
        a.max_data_scale,
        a.budget * data
    );
    a.budget * data
}

/// Applies `--threads` and `--shards` before any tensor work (candle and rayon read
/// `RAYON_NUM_THREADS`): with one shard, the threads go to candle's maths; with several,
/// candle gets one thread and the shards are computed on up to `--threads` threads (the
/// default: `RAYON_NUM_THREADS` if set, else every core). Returns the shard threads.
fn set_threads(n: Option<usize>, shards: usize) -> Result<usize> {
    if n == Some(0) {
        bail!("--threads must be at least 1");
    }
    if shards == 0 {
        bail!("--shards must be at least 1");
    }
    let from_env = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|s| s.parse::<usize>().ok())
        .filter(|&t| t > 0);
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    let threads = n.or(from_env).unwrap_or(cores);
    let candle = if shards > 1 { Some(1) } else { n };
    if let Some(c) = candle {
        // SAFETY: called once at the start of `run`, before this process starts any thread
        // (candle's and rayon's pools are created on first use, after this).
        unsafe { std::env::set_var("RAYON_NUM_THREADS", c.to_string()) };
    }
    Ok(if shards > 1 { threads.min(shards) } else { 1 })
}

/// The training device. `cuda` needs a build with the `cuda` feature (candle's CUDA backend);
/// without it candle reports that it was not compiled with CUDA support.
fn device(name: &str) -> Result<candle_core::Device> {
    match name {
        "cpu" => Ok(candle_core::Device::Cpu),
        "cuda" => candle_core::Device::new_cuda(0).with_context(|| {
            "`--device cuda` needs a CUDA GPU and a build with `--features cuda` \
             (cargo run --release -p sage_cli --features cuda -- train ...)"
        }),
        other => bail!("unknown device `{other}` (cpu or cuda)"),
    }
}

fn parse_canonicalization(c: &str) -> Result<Canonicalization> {
    serde_json::from_str(&format!("\"{c}\"")).with_context(|| format!("canonicalization `{c}`"))
}

fn augmentations(a: &TrainArgs) -> Augment {
    if a.no_augment {
        Augment::off()
    } else {
        Augment::default()
    }
}

/// Default schedule of a stage: (epochs, steps per epoch, batch) at budget 1, the shipped
/// model's schedule (`docs/training.md`). The decoder gets the most steps: the canonicalisation
/// study found it the stage that limits accuracy at CPU budgets.
fn default_schedule(stage: Stage) -> (usize, usize, usize) {
    match stage {
        Stage::VqVaeUpper | Stage::VqVaeLower => (8, 250, 128),
        Stage::DiffusionUpper | Stage::DiffusionLower => (8, 300, 128),
        Stage::Decoder => (8, 1000, 64),
        Stage::Finetune => (3, 150, 32),
        Stage::Refiner => (4, 120, 300),
    }
}

/// Removes the parameters `stage` trains from `weights` (`--fresh`: the trainer then
/// initialises them as for a new model).
fn drop_stage_parameters(weights: &mut HashMap<String, candle_core::Tensor>, stage: Stage) {
    weights.retain(|k, _| !stage.trains().iter().any(|p| k.starts_with(p)));
}

fn parse_stage(s: &str) -> Result<Vec<Stage>> {
    if s == "all" {
        return Ok(Stage::ALL.to_vec());
    }
    Stage::ALL
        .iter()
        .copied()
        .find(|x| x.name() == s)
        .map(|x| vec![x])
        .with_context(|| format!("unknown stage `{s}`"))
}

fn load_weights(out: &Path) -> Result<Option<(SageConfig, HashMap<String, candle_core::Tensor>)>> {
    let p = out.join("weights.safetensors");
    if !p.exists() {
        return Ok(None);
    }
    // weights of a partly trained model: read names and values without the full-model check
    let bytes = std::fs::read(&p)?;
    let cfg = sage_model::io::read_config(&bytes, &p.display().to_string())?;
    let t = candle_core::safetensors::load_buffer(&bytes, &candle_core::Device::Cpu)?;
    Ok(Some((cfg, t)))
}

/// Whether any of `stages` has finished in the run folder `out` (its `<stage>.done.json`).
fn any_done(out: &Path, stages: &[Stage]) -> bool {
    stages
        .iter()
        .any(|s| out.join(format!("{}.done.json", s.name())).exists())
}

pub fn run(a: TrainArgs) -> Result<()> {
    let shard_threads = set_threads(a.threads, a.shards)?;
    let shards = sage_model::train::Shards {
        count: a.shards,
        threads: shard_threads,
    };
    if a.stage == "plot" {
        // redraw every stage's loss curve from its CSV
        let names = Stage::ALL.iter().map(|s| s.name());
        for name in names.chain([sage_model::train::REGRESSION_STAGE]) {
            let csv = a.out.join(format!("{name}.csv"));
            if csv.exists() {
                crate::plot::loss_curve(&csv, &a.out.join(format!("{name}.png")), name)?;
            }
        }
        return Ok(());
    }
    let dev = device(&a.device)?;
    std::fs::create_dir_all(&a.out)?;
    if a.stage == "baseline" {
        return run_baseline(&a, shards);
    }
    let stages = parse_stage(&a.stage)?;
    if a.fresh && stages.contains(&Stage::Finetune) {
        bail!(
            "--fresh does not apply to finetune (it continues the trained stages); name one stage"
        );
    }
    let mut current = load_weights(&a.out)?;
    let mut cfg = match &current {
        Some((c, _)) => c.clone(),
        None => SageConfig::preset(&a.preset)
            .with_context(|| format!("unknown preset `{}`", a.preset))?,
    };
    if let Some(c) = &a.canonicalization {
        let want = parse_canonicalization(c)?;
        if current.is_some() && cfg.canonicalization != want {
            bail!(
                "{} was trained with {:?}; use a new --out for {want:?}",
                a.out.display(),
                cfg.canonicalization
            );
        }
        cfg.canonicalization = want;
    }
    // the lower diffusion and everything after it depend on `stratified`: it may change while
    // none of them is trained (so a parallel ablation can start from a stratified run's VQ-VAEs
    // and upper diffusion, which do not depend on it)
    let lower_trained = any_done(
        &a.out,
        &[
            Stage::DiffusionLower,
            Stage::Decoder,
            Stage::Finetune,
            Stage::Refiner,
        ],
    );
    if a.parallel_diffusion && cfg.stratified {
        if lower_trained {
            bail!(
                "{} holds a stratified model with its lower diffusion trained; use a new --out \
                 for --parallel-diffusion",
                a.out.display()
            );
        }
        cfg.stratified = false;
    }
    if a.zero_latents && cfg.latent_scale != [0.0, 0.0] {
        if any_done(&a.out, &[Stage::Decoder, Stage::Finetune, Stage::Refiner]) {
            bail!(
                "{}: the decoder is trained already; use a new --out for --zero-latents",
                a.out.display()
            );
        }
        let untrained_diffusion = stages.iter().any(|s| {
            matches!(s, Stage::DiffusionUpper | Stage::DiffusionLower) && !any_done(&a.out, &[*s])
        });
        if untrained_diffusion {
            bail!(
                "--zero-latents needs the diffusion stages trained already (their targets are \
                 divided by the latent scale); train them first, then the decoder with it"
            );
        }
        cfg.latent_scale = [0.0, 0.0];
        cfg.name = format!("{}-nolatent", cfg.name);
    }
    if let Some(v) = &a.decoder_size {
        let [w, l] = v[..] else {
            bail!("--decoder-size takes WIDTH,LAYERS, got {v:?}");
        };
        let (heads, mlp) = ((w / 32).max(1), 4 * w);
        let want = (w, heads, mlp, l);
        let d = &cfg.decoder.stack;
        if (d.width, d.heads, d.mlp, d.layers) != want {
            let decoder_trained =
                any_done(&a.out, &[Stage::Decoder, Stage::Finetune, Stage::Refiner]);
            if decoder_trained {
                bail!(
                    "{}: the decoder is trained already; use a new --out for --decoder-size",
                    a.out.display()
                );
            }
            cfg.decoder.stack = sage_model::config::StackConfig {
                width: w,
                heads,
                mlp,
                layers: l,
            };
            cfg.name = format!("{}-dec{w}x{l}", cfg.name);
            // the old (untrained) decoder's tensors no longer fit
            if let Some((_, t)) = &mut current {
                t.retain(|k, _| !k.starts_with("decoder."));
            }
        }
    }
    if a.no_disentanglement && cfg.disentangled {
        if current.is_some() {
            bail!(
                "{} holds a disentangled model; use a new --out for --no-disentanglement",
                a.out.display()
            );
        }
        cfg.disentangled = false;
    }
    if a.cvq && !(cfg.vqvae_upper.cvq && cfg.vqvae_lower.cvq) {
        let vq_trained = any_done(&a.out, &[Stage::VqVaeUpper, Stage::VqVaeLower]);
        if vq_trained {
            bail!(
                "{}: a VQ-VAE is trained already without --cvq; use a new --out",
                a.out.display()
            );
        }
        cfg.vqvae_upper.cvq = true;
        cfg.vqvae_lower.cvq = true;
    }
    let augment = augmentations(&a);
    let sampler =
        crate::train_data::sampler(&a.data, cfg.window, augment.clone(), cfg.canonicalization)?;
    let factor = schedule_scale(&a, sampler.windows_per_epoch());
    println!(
        "training `{}` ({:?}) on {} clips ({} windows per pass), augment {}, out {}",
        cfg.name,
        cfg.canonicalization,
        sampler.num_clips(),
        sampler.windows_per_epoch(),
        if a.no_augment { "off" } else { "on" },
        a.out.display()
    );
    for stage in stages {
        if !stage.applies(&cfg) {
            if a.stage == "all" {
                println!(
                    "{}: not part of a non-disentangled model, skipping",
                    stage.name()
                );
                continue;
            }
            bail!(
                "stage {} does not exist for a model that is not disentangled",
                stage.name()
            );
        }
        let done = a.out.join(format!("{}.done.json", stage.name()));
        if done.exists() && a.stage == "all" {
            println!(
                "{}: done already ({}), skipping",
                stage.name(),
                done.display()
            );
            continue;
        }
        if let (true, Some((_, t))) = (a.fresh, &mut current) {
            drop_stage_parameters(t, stage);
        }
        let (e, s, b) = default_schedule(stage);
        let scale = |x: usize| ((x as f64 * factor).round() as usize).max(1);
        let mut schedule = StageSchedule::official(
            stage,
            a.epochs.unwrap_or(e),
            a.steps_per_epoch.unwrap_or(scale(s)),
            a.batch.unwrap_or(b),
        );
        a.lr_schedule.apply(&mut schedule);
        // whether this stage's parameters start from scratch (not in the weights so far)
        let from_scratch = current.as_ref().is_none_or(|(_, w)| {
            !w.keys()
                .any(|k| stage.trains().iter().any(|p| k.starts_with(p)))
        });
        let mut t = Trainer::new_on(
            &cfg,
            current.as_ref().map(|c| &c.1),
            stage,
            schedule.clone(),
            a.seed,
            &dev,
        )?;
        if a.frozen_candle {
            t.set_frozen_engine(false)?;
        }
        t.set_shards(shards);
        if from_scratch && a.init != InitArg::Pytorch {
            let n = t.init_stacks(a.init.into(), a.seed)?;
            println!(
                "{}: {n} tensors of the transformer stacks initialised {:?}",
                stage.name(),
                a.init
            );
        }
        if a.scale_latents
            && stage == Stage::DiffusionUpper
            && cfg.latent_scale == [1.0, 1.0]
            && t.step == 0
        {
            let mut rms = [0f32; 2];
            for k in 0..8u64 {
                let b = sampler.batch(128, 0xC0FFEE + k, &candle_core::Device::Cpu)?;
                for (i, lower) in [false, true].into_iter().enumerate() {
                    rms[i] += sage_model::train::stages::latent_rms(&t.model, lower, &b)? / 8.0;
                }
            }
            cfg.latent_scale = rms;
            t.model.config.latent_scale = rms;
            println!(
                "latent scale set to the VQ latents' RMS: upper {:.4}, lower {:.4}",
                rms[0], rms[1]
            );
        }
        let secs = run_loop(&mut t, stage.name(), &schedule, &sampler, &a)?;
        let weights = t.tensors();
        sage_model::io::save(a.out.join("weights.safetensors"), &cfg, &weights)?;
        std::fs::write(
            &done,
            serde_json::to_string_pretty(&serde_json::json!({
                "stage": stage.name(), "steps": schedule.total_steps(), "schedule": schedule, "seconds_this_run": secs, "seed": a.seed, "shards": shards.count, "init": format!("{:?}", a.init), "lr_schedule": format!("{:?}", a.lr_schedule),
                "augment": augment, "canonicalization": cfg.canonicalization,
            }))?,
        )?;
        println!(
            "{}: {} steps in {:.1} min this run",
            stage.name(),
            schedule.total_steps(),
            secs / 60.0
        );
        current = Some((cfg.clone(), weights));
    }
    Ok(())
}

/// What the shared training loop needs of a trainer.
trait StageRun {
    fn step(&mut self, s: &WindowSampler)
    -> candle_core::Result<(sage_model::train::Terms, usize)>;
    fn steps_done(&self) -> usize;
    fn save_checkpoint(&self, p: &Path) -> candle_core::Result<()>;
    fn load_checkpoint(&mut self, p: &Path) -> candle_core::Result<()>;
}

impl StageRun for Trainer {
    fn step(
        &mut self,
        s: &WindowSampler,
    ) -> candle_core::Result<(sage_model::train::Terms, usize)> {
        Trainer::step(self, s)
    }
    fn steps_done(&self) -> usize {
        self.step
    }
    fn save_checkpoint(&self, p: &Path) -> candle_core::Result<()> {
        Trainer::save_checkpoint(self, p)
    }
    fn load_checkpoint(&mut self, p: &Path) -> candle_core::Result<()> {
        Trainer::load_checkpoint(self, p)
    }
}

impl StageRun for RegressionTrainer {
    fn step(
        &mut self,
        s: &WindowSampler,
    ) -> candle_core::Result<(sage_model::train::Terms, usize)> {
        RegressionTrainer::step(self, s)
    }
    fn steps_done(&self) -> usize {
        self.step
    }
    fn save_checkpoint(&self, p: &Path) -> candle_core::Result<()> {
        RegressionTrainer::save_checkpoint(self, p)
    }
    fn load_checkpoint(&mut self, p: &Path) -> candle_core::Result<()> {
        RegressionTrainer::load_checkpoint(self, p)
    }
}

/// Runs one stage to the end of its schedule: resume from `<name>.ckpt` (with `--resume`),
/// progress bar, a CSV line per step, checkpoints every `--checkpoint-every` seconds and at the
/// end, the loss-curve PNG. Returns the seconds this run took.
fn run_loop(
    t: &mut dyn StageRun,
    name: &str,
    schedule: &StageSchedule,
    sampler: &WindowSampler,
    a: &TrainArgs,
) -> Result<f64> {
    let ck = a.out.join(format!("{name}.ckpt"));
    let csv_path = a.out.join(format!("{name}.csv"));
    if a.resume && ck.exists() {
        t.load_checkpoint(&ck)?;
        println!("{name}: resumed at step {}", t.steps_done());
    }
    let mut csv = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&csv_path)?;
    if t.steps_done() == 0 {
        csv.set_len(0)?;
    }
    let total = schedule.total_steps();
    let bar = ProgressBar::new(total as u64).with_position(t.steps_done() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix:>16} [{elapsed_precise}] {bar:30} {pos}/{len} ETA {eta} {msg}",
        )
        .expect("template"),
    );
    bar.set_prefix(name.to_string());
    let started = Instant::now();
    let mut last_ck = Instant::now();
    let mut header_done = t.steps_done() > 0;
    let mut ema: Option<f32> = None;
    while t.steps_done() < total {
        let t0 = Instant::now();
        let (terms, missing) = t.step(sampler)?;
        if missing > 0 {
            bail!("{name}: {missing} trained variables got no gradient");
        }
        let rate = schedule.batch as f64 / t0.elapsed().as_secs_f64();
        if !header_done {
            writeln!(
                csv,
                "step,epoch,lr,windows_per_s,{}",
                terms.iter().map(|x| x.0).collect::<Vec<_>>().join(",")
            )?;
            header_done = true;
        }
        let step = t.steps_done();
        let epoch = (step - 1) / schedule.steps_per_epoch;
        writeln!(
            csv,
            "{},{},{:e},{:.1},{}",
            step,
            epoch,
            schedule.lr_at(epoch),
            rate,
            terms
                .iter()
                .map(|x| format!("{:.6}", x.1))
                .collect::<Vec<_>>()
                .join(",")
        )?;
        let v = terms[0].1;
        ema = Some(ema.map_or(v, |e| 0.95 * e + 0.05 * v));
        bar.set_message(format!(
            "loss {:.4} (avg {:.4}) {rate:.0} win/s",
            v,
            ema.unwrap_or(v)
        ));
        bar.inc(1);
        if last_ck.elapsed().as_secs() >= a.checkpoint_every {
            t.save_checkpoint(&ck)?;
            csv.flush()?;
            last_ck = Instant::now();
        }
    }
    bar.finish();
    t.save_checkpoint(&ck)?;
    csv.flush()?;
    crate::plot::loss_curve(&csv_path, &a.out.join(format!("{name}.png")), name)?;
    Ok(started.elapsed().as_secs_f64())
}

/// `sage train baseline`: the AvatarPoser-style regression baseline (`--preset regression-64`
/// by default), one stage with the SAGE decoder's loss and optimiser settings.
fn run_baseline(a: &TrainArgs, shards: sage_model::train::Shards) -> Result<()> {
    let preset = if a.preset.starts_with("regression") {
        a.preset.as_str()
    } else {
        "regression-64"
    };
    let weights = a.out.join("weights.safetensors");
    let mut cfg = if weights.exists() {
        let bytes = std::fs::read(&weights)?;
        sage_model::io::load_regression(&bytes, &weights.display().to_string())?.config
    } else {
        RegressionConfig::preset(preset).with_context(|| {
            format!(
                "unknown regression preset `{preset}` (one of {:?})",
                sage_model::baseline::REGRESSION_PRESETS
            )
        })?
    };
    if let Some(c) = &a.canonicalization {
        cfg.canonicalization = parse_canonicalization(c)?;
    }
    let augment = augmentations(a);
    let sampler =
        crate::train_data::sampler(&a.data, cfg.window, augment.clone(), cfg.canonicalization)?;
    let (e, s, b) = default_baseline_schedule();
    let factor = schedule_scale(a, sampler.windows_per_epoch());
    let scale = |x: usize| ((x as f64 * factor).round() as usize).max(1);
    let schedule = StageSchedule::official(
        Stage::Decoder,
        a.epochs.unwrap_or(e),
        a.steps_per_epoch.unwrap_or(scale(s)),
        a.batch.unwrap_or(b),
    );
    let mut t = RegressionTrainer::new(&cfg, schedule.clone(), a.seed)?;
    t.set_shards(shards);
    println!(
        "training `{}` ({:?}, {} parameters) on {} clips, augment {}, out {}",
        cfg.name,
        cfg.canonicalization,
        sage_model::baseline::parameter_count(&t.varmap),
        sampler.num_clips(),
        if a.no_augment { "off" } else { "on" },
        a.out.display()
    );
    let name = sage_model::train::REGRESSION_STAGE;
    let secs = run_loop(&mut t, name, &schedule, &sampler, a)?;
    sage_model::io::save_regression(&weights, &cfg, &t.tensors())?;
    std::fs::write(
        a.out.join(format!("{name}.done.json")),
        serde_json::to_string_pretty(&serde_json::json!({
            "stage": name, "steps": schedule.total_steps(), "schedule": schedule,
            "seconds_this_run": secs, "seed": a.seed, "augment": augment,
            "shards": shards.count,
            "canonicalization": cfg.canonicalization,
        }))?,
    )?;
    println!(
        "{name}: {} steps in {:.1} min this run",
        schedule.total_steps(),
        secs / 60.0
    );
    Ok(())
}

/// The baseline's schedule at budget 1: (epochs, steps per epoch, batch). Its wall time on one
/// thread is about the shipped SAGE schedule's (`docs/ablations.md`).
fn default_baseline_schedule() -> (usize, usize, usize) {
    (8, 1000, 64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lr_schedules_move_only_the_drops() {
        let base = StageSchedule::official(Stage::DiffusionUpper, 8, 10, 4);
        assert!(!base.milestones.is_empty());
        let mut o = base.clone();
        LrSchedule::Official.apply(&mut o);
        assert_eq!(o, base);
        let mut c = base.clone();
        LrSchedule::Constant.apply(&mut c);
        assert!(c.milestones.is_empty());
        assert_eq!(c.lr_at(7), base.lr);
        let mut f = base.clone();
        LrSchedule::FinalDecay.apply(&mut f);
        assert_eq!(f.milestones, vec![7]);
        assert_eq!(f.lr_at(6), base.lr);
        assert!((f.lr_at(7) - base.lr * 0.1).abs() < 1e-15);
        // a stage without drops (the decoder) gets none
        let mut d = StageSchedule::official(Stage::Decoder, 8, 10, 4);
        LrSchedule::FinalDecay.apply(&mut d);
        assert!(d.milestones.is_empty());
    }

    #[test]
    fn threads_go_to_shards_or_to_candle() {
        assert!(set_threads(Some(0), 2).is_err());
        assert!(set_threads(Some(1), 0).is_err());
    }

    #[test]
    fn fresh_drops_only_the_stage_s_own_parameters() {
        let t = candle_core::Tensor::zeros(1, candle_core::DType::F32, &candle_core::Device::Cpu)
            .unwrap();
        let names = [
            "vqvae_upper.enc.w",
            "diffusion_upper.blocks.0.w",
            "diffusion_lower.blocks.0.w",
            "decoder.head.w",
        ];
        let mut w: HashMap<String, _> = names.iter().map(|n| (n.to_string(), t.clone())).collect();
        drop_stage_parameters(&mut w, Stage::DiffusionUpper);
        let mut left: Vec<&str> = w.keys().map(String::as_str).collect();
        left.sort();
        assert_eq!(
            left,
            [
                "decoder.head.w",
                "diffusion_lower.blocks.0.w",
                "vqvae_upper.enc.w"
            ]
        );
    }
}
