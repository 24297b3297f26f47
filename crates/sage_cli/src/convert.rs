//! `sage convert-official`: an official SAGE checkpoint (its modules' state dicts in one
//! safetensors file) → a weight file of ours (`sage_model::official`).

use anyhow::{Context, Result};
use clap::Args;
use sage_model::SageConfig;
use std::path::{Path, PathBuf};

/// Arguments of `sage convert-official`.
#[derive(Args, Debug)]
pub struct ConvertArgs {
    /// The official state dicts in one safetensors file, every name prefixed by its module
    /// (`vqvae_upper.`, `vqvae_lower.`, `diffusion_upper.`, `diffusion_lower.`, `decoder.`,
    /// `refiner.`): README, "Official checkpoints", shows the export from the `.pt` files.
    #[arg(long)]
    pub input: PathBuf,
    /// The model's sizes: a preset name (`paper` for the official checkpoints) or a JSON file
    /// holding a `SageConfig` (or an object with one under `sage_config`).
    #[arg(long, default_value = "paper")]
    pub config: String,
    /// The weight file to write (loads in `sage eval`, `sage infer` and the plugin).
    #[arg(long)]
    pub out: PathBuf,
}

/// The config named by `--config`.
pub fn read_config(arg: &str) -> Result<SageConfig> {
    if let Some(c) = SageConfig::preset(arg) {
        return Ok(c);
    }
    let p = Path::new(arg);
    if !p.exists() {
        anyhow::bail!("--config `{arg}` is neither a preset nor a file");
    }
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p)?)
        .with_context(|| format!("{arg}: not JSON"))?;
    let v = v.get("sage_config").cloned().unwrap_or(v);
    let c: SageConfig =
        serde_json::from_value(v).with_context(|| format!("{arg}: not a SageConfig"))?;
    c.validate()
        .map_err(|e| anyhow::anyhow!("{arg}: invalid config: {e}"))?;
    Ok(c)
}

/// `sage convert-official`.
pub fn run(a: ConvertArgs) -> Result<()> {
    let cfg = read_config(&a.config)?;
    let official = candle_core::safetensors::load(&a.input, &candle_core::Device::Cpu)
        .with_context(|| format!("reading {}", a.input.display()))?;
    let (tensors, report) = sage_model::official::convert(&official, &cfg, true)
        .with_context(|| format!("converting {}", a.input.display()))?;
    // build both the candle modules and the engine before anything is written
    let vb = candle_nn::VarBuilder::from_tensors(
        tensors.clone(),
        candle_core::DType::F32,
        &candle_core::Device::Cpu,
    );
    sage_model::SageModel::new(&cfg, vb)
        .context("building the model from the converted tensors")?;
    sage_model::FastModel::new(&cfg, &tensors).context("building the inference engine")?;
    sage_model::io::save(&a.out, &cfg, &tensors)?;
    // read back as every loader will
    sage_model::io::load_engine(&a.out)
        .with_context(|| format!("checking the written {}", a.out.display()))?;
    println!(
        "{}: {} tensors converted for `{}`, {} dropped (stored positional encodings), down_dim columns moved in {}",
        a.out.display(),
        report.converted,
        cfg.name,
        report.dropped.len(),
        report.reordered.join(", ")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture(name: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../sage_model/tests/fixtures/official-tiny")
            .join(name)
    }

    #[test]
    fn the_official_fixture_converts_to_a_file_every_loader_takes() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("ours.safetensors");
        run(ConvertArgs {
            input: fixture("official_state_dict.safetensors"),
            config: fixture("config.json").display().to_string(),
            out: out.clone(),
        })
        .unwrap();
        let e = sage_model::Engine::load(&out).unwrap();
        assert_eq!(e.name(), "official-tiny");
        assert!(sage_model::io::load(&out, &candle_core::Device::Cpu).is_ok());
        // the wrong sizes are refused, naming tensors
        let err = run(ConvertArgs {
            input: fixture("official_state_dict.safetensors"),
            config: "paper".into(),
            out: dir.path().join("bad.safetensors"),
        })
        .unwrap_err();
        let msg = format!("{err:#}");
        assert!(msg.contains("does not fit the `paper` config"), "{msg}");
        assert!(msg.contains("the config wants"), "{msg}");
        assert!(!dir.path().join("bad.safetensors").exists());
        assert!(read_config("no-such-preset").is_err());
    }
}
