//! `sage weights`: what a weight file is (`info`) and its provenance metadata (`label`: the
//! licence, attribution and training data of a model trained on data under other terms than
//! the project's, e.g. the CC BY-NC 4.0 Bandai-Namco-2 models of docs/data-scaling.md).

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use std::path::PathBuf;

/// `sage weights` subcommands.
#[derive(Subcommand, Debug)]
pub enum WeightsCommand {
    /// Kind, config, parameters and provenance of a weight file (loaded and checked).
    Info {
        /// Weight file.
        weights: PathBuf,
    },
    /// Write provenance metadata into a copy of a weight file (every tensor kept byte for
    /// byte). The plugin logs it when it loads the file; `sage weights info`, `eval`, `bench`,
    /// `compare` and `infer` print it.
    Label(LabelArgs),
}

/// Arguments of `sage weights label`.
#[derive(Args, Debug)]
pub struct LabelArgs {
    /// Weight file to label.
    pub weights: PathBuf,
    /// Output file (may be the input).
    #[arg(long)]
    pub out: PathBuf,
    /// SPDX licence identifier of the weights (e.g. `CC-BY-NC-4.0`); empty removes it.
    #[arg(long)]
    pub license: Option<String>,
    /// The attribution notice the licence asks for; empty removes it.
    #[arg(long)]
    pub attribution: Option<String>,
    /// What the model was trained on; empty removes it.
    #[arg(long)]
    pub training_data: Option<String>,
}

/// Runs a `sage weights` subcommand.
pub fn run(c: WeightsCommand) -> Result<()> {
    match c {
        WeightsCommand::Info { weights } => info(&weights),
        WeightsCommand::Label(a) => label(a),
    }
}

/// Prints a weight file's licence and provenance to stderr when it states any (every `sage`
/// command that runs weights calls this, so a non-commercial model is never used unnoticed).
/// A file that cannot be read is left to the load that follows to report.
pub fn note_provenance(path: &std::path::Path) {
    let file = path.display().to_string();
    let Ok(bytes) = std::fs::read(path) else {
        return;
    };
    let Ok(p) = sage_model::io::provenance(&bytes, &file) else {
        return;
    };
    if let Some(line) = p.summary() {
        let what = if p.non_commercial() {
            "NON-COMMERCIAL weights"
        } else {
            "weights"
        };
        eprintln!("{what} {file}: {line}");
    }
}

fn info(path: &std::path::Path) -> Result<()> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).with_context(|| format!("{file}: cannot read"))?;
    let engine = sage_model::Engine::load_from_bytes(&bytes, &file)?;
    let p = sage_model::io::provenance(&bytes, &file)?;
    println!("{file}");
    println!("  kind: {:?}, config `{}`", engine.kind(), engine.name());
    println!(
        "  parameters at inference: {}",
        engine.inference_parameters()?
    );
    println!(
        "  licence: {}",
        p.license
            .as_deref()
            .unwrap_or("not stated (the project's own: MIT OR Apache-2.0)")
    );
    if p.non_commercial() {
        println!("  NON-COMMERCIAL: not for use in a product that is sold or earns money");
    }
    if let Some(a) = &p.attribution {
        println!("  attribution: {a}");
    }
    if let Some(t) = &p.training_data {
        println!("  training data: {t}");
    }
    Ok(())
}

fn label(a: LabelArgs) -> Result<()> {
    let file = a.weights.display().to_string();
    let bytes = std::fs::read(&a.weights).with_context(|| format!("{file}: cannot read"))?;
    let set: Vec<(&str, &str)> = [
        ("license", &a.license),
        ("attribution", &a.attribution),
        ("training_data", &a.training_data),
    ]
    .into_iter()
    .filter_map(|(k, v)| v.as_deref().map(|v| (k, v)))
    .collect();
    if set.is_empty() {
        bail!("nothing to set: give --license, --attribution or --training-data");
    }
    let out = sage_model::io::relabel(&bytes, &file, &set)?;
    // the labelled copy must still load as the same kind of model
    sage_model::Engine::load_from_bytes(&out, &file)?;
    let tmp = a.out.with_extension("safetensors.tmp");
    std::fs::write(&tmp, &out).with_context(|| format!("{}: cannot write", tmp.display()))?;
    std::fs::rename(&tmp, &a.out)?;
    info(&a.out)
}
