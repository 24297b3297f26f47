//! `sage diagnose`: where a SAGE model loses accuracy (VQ-VAE ceiling, decoder on oracle
//! latents, decoder on sampled latents), optionally beside a regression baseline, on the same
//! held-out windows. See `sage_model::train::diagnose`.

use anyhow::{Context, Result};
use clap::Args;
use sage_model::train::data::WindowSampler;
use sage_model::train::diagnose::{Diagnosis, PosError, diagnose, position_error};
use sage_motion::dataset::{Augment, Dataset, Split, SplitManifest};
use std::path::PathBuf;

#[derive(Args)]
pub struct DiagnoseArgs {
    /// SAGE weight file.
    #[arg(long)]
    pub weights: PathBuf,
    /// A regression-baseline weight file to score on the same windows.
    #[arg(long)]
    pub baseline: Option<PathBuf>,
    /// Dataset (.sagedata).
    #[arg(long, default_value = "data/cmu.sagedata")]
    pub data: PathBuf,
    /// Split manifest.
    #[arg(long, default_value = "data/split.toml")]
    pub split_file: PathBuf,
    /// Which clips: test or train.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Windows drawn (uniformly over the clips' frames, no augmentation).
    #[arg(long, default_value_t = 2048)]
    pub windows: usize,
    /// Seed of the window draw and the sampling noise.
    #[arg(long, default_value_t = 10)]
    pub seed: u64,
    /// Write the numbers here as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

const CHUNK: usize = 256;

fn mean(v: &[PosError]) -> PosError {
    let n = v.len().max(1) as f64;
    PosError {
        all_cm: v.iter().map(|e| e.all_cm).sum::<f64>() / n,
        lower_cm: v.iter().map(|e| e.lower_cm).sum::<f64>() / n,
    }
}

pub fn run(a: DiagnoseArgs) -> Result<()> {
    let dev = candle_core::Device::Cpu;
    let model = sage_model::io::load(&a.weights, &dev)?;
    let d = Dataset::load(&a.data).with_context(|| format!("loading {}", a.data.display()))?;
    let m = SplitManifest::from_path(&a.split_file).map_err(anyhow::Error::msg)?;
    let side = match a.split.as_str() {
        "test" => Split::Test,
        "train" => Split::Train,
        o => anyhow::bail!("--split takes test or train, not `{o}`"),
    };
    let clips: Vec<sage_motion::Clip> = m.select(&d, Some(side)).into_iter().cloned().collect();
    let cfg = &model.config;
    let sampler = WindowSampler::new(
        clips.clone(),
        cfg.window,
        Augment::off(),
        cfg.canonicalization,
    );
    let baseline = match &a.baseline {
        Some(p) => {
            let bytes = std::fs::read(p)?;
            let r = sage_model::io::load_regression(&bytes, &p.display().to_string())?;
            let s = WindowSampler::new(
                clips,
                r.config.window,
                Augment::off(),
                r.config.canonicalization,
            );
            Some((r, s))
        }
        None => None,
    };
    let chunks = a.windows.div_ceil(CHUNK);
    let mut parts: Vec<Diagnosis> = Vec::new();
    let mut base = Vec::new();
    for c in 0..chunks {
        let seed = a.seed.wrapping_add(1000 * c as u64);
        let batch = sampler.batch(CHUNK, seed, &dev)?;
        parts.push(diagnose(&model, &batch, a.seed + c as u64)?);
        if let Some((r, s)) = &baseline {
            let b = s.batch(CHUNK, seed, &dev)?;
            let pred = r
                .forward(&b.sparse, false)?
                .reshape((CHUNK, sage_body::NUM_JOINTS, 6))?;
            base.push(position_error(&pred, &b)?);
        }
    }
    let vq = mean(
        &parts
            .iter()
            .map(|p| p.vq_reconstruction)
            .collect::<Vec<_>>(),
    );
    let oracle = mean(
        &parts
            .iter()
            .map(|p| p.decoder_oracle_latents)
            .collect::<Vec<_>>(),
    );
    let sampled = mean(
        &parts
            .iter()
            .map(|p| p.decoder_sampled_latents)
            .collect::<Vec<_>>(),
    );
    println!(
        "{} ({}, {} windows of the {} split): last-frame joint position error after aligning \
         the heads, cm\n",
        a.weights.display(),
        cfg.name,
        chunks * CHUNK,
        a.split
    );
    println!("| decoding | all joints | lower body |\n|---|---|---|");
    let mut rows = vec![
        ("VQ-VAE reconstruction (ceiling of the latent spaces)", vq),
        ("full-body decoder, oracle (ground-truth) latents", oracle),
        (
            "full-body decoder, sampled latents (inference, no refiner)",
            sampled,
        ),
    ];
    if !base.is_empty() {
        rows.push(("regression baseline", mean(&base)));
    }
    for (label, e) in &rows {
        println!("| {label} | {:.2} | {:.2} |", e.all_cm, e.lower_cm);
    }
    let avg = |f: &dyn Fn(&Diagnosis) -> Option<f64>| -> Option<f64> {
        let v: Vec<f64> = parts.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let table6 = avg(&|p| p.lower_vq_sampled_pelvis_cm);
    let table6_oracle = avg(&|p| p.lower_vq_oracle_pelvis_cm);
    if let (Some(v), Some(o)) = (table6, table6_oracle) {
        println!(
            "\npaper Table 6 protocol (lower latent decoded by the lower VQ-VAE, lower-body joints \
             relative to the pelvis): sampled {v:.2} cm ({}), ground-truth latent {o:.2} cm",
            if cfg.stratified {
                "stratified"
            } else {
                "parallel"
            }
        );
    }
    if let Some(j) = &a.json {
        let mut v: serde_json::Map<String, serde_json::Value> = rows
            .iter()
            .map(|(l, e)| Ok((l.to_string(), serde_json::to_value(e)?)))
            .collect::<Result<_>>()?;
        v.insert(
            "table6_lower_vq_sampled_pelvis_cm".into(),
            serde_json::to_value(table6)?,
        );
        std::fs::write(j, serde_json::to_string_pretty(&v)?)?;
    }
    Ok(())
}
