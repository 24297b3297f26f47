//! `sage train`: every stage from the command line, with progress bars, checkpoints, resume,
//! fixed seeds, a CSV loss log and PNG loss curves.

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use sage_model::config::{Canonicalization, SageConfig};
use sage_model::train::data::WindowSampler;
use sage_model::train::{Stage, StageSchedule, Trainer};
use sage_motion::dataset::{Augment, Dataset, Split, SplitManifest};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args, Clone)]
pub struct TrainArgs {
    /// Stage: vqvae-upper, vqvae-lower, diffusion-upper, diffusion-lower, decoder, finetune,
    /// refiner, or `all` (every stage in order, skipping finished ones); `plot` redraws the
    /// loss curves of `--out` from their CSVs.
    pub stage: String,
    /// Model preset (ignored when the output folder already holds weights with a config).
    #[arg(long, default_value = "cpu-64")]
    pub preset: String,
    /// Training data (.sagedata).
    #[arg(long, default_value = "data/cmu.sagedata")]
    pub data: PathBuf,
    /// Split manifest; only train clips are used.
    #[arg(long, default_value = "data/split.toml")]
    pub split: PathBuf,
    /// Output folder: weights.safetensors, <stage>.ckpt, <stage>.csv, <stage>.png.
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
    /// Scale of the default schedule (1.0 ≈ the budget in `docs/training.md`).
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
    /// Device: `cpu`, or `cuda` (GPU 0) in a build with `--features cuda`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Seconds between checkpoints.
    #[arg(long, default_value_t = 120)]
    pub checkpoint_every: u64,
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

/// Default schedule of a stage: (epochs, steps per epoch, batch) at budget 1.
fn default_schedule(stage: Stage) -> (usize, usize, usize) {
    match stage {
        Stage::VqVaeUpper | Stage::VqVaeLower => (8, 250, 128),
        Stage::DiffusionUpper | Stage::DiffusionLower => (8, 250, 128),
        Stage::Decoder => (6, 150, 64),
        Stage::Finetune => (3, 100, 32),
        Stage::Refiner => (4, 60, 300),
    }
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

pub fn train_data(data: &Path, split: &Path) -> Result<Vec<sage_motion::Clip>> {
    let d = Dataset::load(data).with_context(|| {
        format!(
            "loading {} (make it with `sage data prepare`)",
            data.display()
        )
    })?;
    let m = SplitManifest::from_path(split).map_err(anyhow::Error::msg)?;
    Ok(m.select(&d, Some(Split::Train))
        .into_iter()
        .cloned()
        .collect())
}

pub fn run(a: TrainArgs) -> Result<()> {
    if a.stage == "plot" {
        // redraw every stage's loss curve from its CSV
        for stage in Stage::ALL {
            let csv = a.out.join(format!("{}.csv", stage.name()));
            if csv.exists() {
                crate::plot::loss_curve(
                    &csv,
                    &a.out.join(format!("{}.png", stage.name())),
                    stage.name(),
                )?;
            }
        }
        return Ok(());
    }
    let dev = device(&a.device)?;
    std::fs::create_dir_all(&a.out)?;
    let stages = parse_stage(&a.stage)?;
    let clips = train_data(&a.data, &a.split)?;
    let mut current = load_weights(&a.out)?;
    let mut cfg = match &current {
        Some((c, _)) => c.clone(),
        None => SageConfig::preset(&a.preset)
            .with_context(|| format!("unknown preset `{}`", a.preset))?,
    };
    if let Some(c) = &a.canonicalization {
        let want: Canonicalization = serde_json::from_str(&format!("\"{c}\""))
            .with_context(|| format!("canonicalization `{c}`"))?;
        if current.is_some() && cfg.canonicalization != want {
            bail!(
                "{} was trained with {:?}; use a new --out for {want:?}",
                a.out.display(),
                cfg.canonicalization
            );
        }
        cfg.canonicalization = want;
    }
    if a.parallel_diffusion {
        if current.is_some() && cfg.stratified {
            bail!(
                "{} holds a stratified model; use a new --out for --parallel-diffusion",
                a.out.display()
            );
        }
        cfg.stratified = false;
    }
    let augment = if a.no_augment {
        Augment::off()
    } else {
        Augment::default()
    };
    let sampler = WindowSampler::new(clips, cfg.window, augment.clone(), cfg.canonicalization);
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
        let done = a.out.join(format!("{}.done.json", stage.name()));
        if done.exists() && a.stage == "all" {
            println!(
                "{}: done already ({}), skipping",
                stage.name(),
                done.display()
            );
            continue;
        }
        let (e, s, b) = default_schedule(stage);
        let scale = |x: usize| ((x as f64 * a.budget).round() as usize).max(1);
        let schedule = StageSchedule::official(
            stage,
            a.epochs.unwrap_or(e),
            a.steps_per_epoch.unwrap_or(scale(s)),
            a.batch.unwrap_or(b),
        );
        let mut t = Trainer::new_on(
            &cfg,
            current.as_ref().map(|c| &c.1),
            stage,
            schedule.clone(),
            a.seed,
            &dev,
        )?;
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
        let ck = a.out.join(format!("{}.ckpt", stage.name()));
        let csv_path = a.out.join(format!("{}.csv", stage.name()));
        if a.resume && ck.exists() {
            t.load_checkpoint(&ck)?;
            println!("{}: resumed at step {}", stage.name(), t.step);
        }
        let mut csv = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&csv_path)?;
        if t.step == 0 {
            csv.set_len(0)?;
        }
        let total = schedule.total_steps();
        let bar = ProgressBar::new(total as u64).with_position(t.step as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>16} [{elapsed_precise}] {bar:30} {pos}/{len} ETA {eta} {msg}",
            )
            .expect("template"),
        );
        bar.set_prefix(stage.name());
        let started = Instant::now();
        let mut last_ck = Instant::now();
        let mut header_done = t.step > 0;
        let mut ema: Option<f32> = None;
        while t.step < total {
            let t0 = Instant::now();
            let (terms, missing) = t.step(&sampler)?;
            if missing > 0 {
                bail!(
                    "{}: {missing} trained variables got no gradient",
                    stage.name()
                );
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
            let epoch = (t.step - 1) / schedule.steps_per_epoch;
            writeln!(
                csv,
                "{},{},{:e},{:.1},{}",
                t.step,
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
        let weights = t.tensors();
        sage_model::io::save(a.out.join("weights.safetensors"), &cfg, &weights)?;
        crate::plot::loss_curve(
            &csv_path,
            &a.out.join(format!("{}.png", stage.name())),
            stage.name(),
        )?;
        let secs = started.elapsed().as_secs_f64();
        std::fs::write(
            &done,
            serde_json::to_string_pretty(&serde_json::json!({
                "stage": stage.name(), "steps": total, "schedule": schedule, "seconds_this_run": secs, "seed": a.seed,
                "augment": augment, "canonicalization": cfg.canonicalization,
            }))?,
        )?;
        println!(
            "{}: {} steps in {:.1} min this run",
            stage.name(),
            total,
            secs / 60.0
        );
        current = Some((cfg.clone(), weights));
    }
    Ok(())
}
