//! `sage`: the sage_avatar command line.

// Joint-indexed math reads better with explicit indices.
#![allow(clippy::needless_range_loop)]

use anyhow::Result;

/// mimalloc instead of the C library's allocator: training allocates and frees many
/// medium-sized tensors per step, which glibc serves with `mmap`/`munmap` and fresh zeroed pages
/// — kernel time that grows when two shard threads do it at once (`docs/training.md`,
/// "Training faster").
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;
use clap::{Parser, Subcommand};

mod bench;
mod breakdown;
mod compare;
mod convert;
mod data;
mod diagnose;
mod eval;
mod infer;
mod locomotion_study;
mod losses;
mod plot;
mod record;
mod scaling;
mod sheet;
mod train;
mod train_data;
mod weights;

/// sage_avatar: full-body avatars from three VR trackers (SAGE).
#[derive(Parser)]
#[command(name = "sage", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Motion data: prepare datasets, print statistics, check retarget quality.
    #[command(subcommand)]
    Data(data::DataCommand),
    /// Tracker recordings.
    #[command(subcommand)]
    Record(record::RecordCommand),
    /// Estimator latency (batch 1) and throughput (many avatars). Set RAYON_NUM_THREADS=1 to
    /// measure the single-thread case a game would use.
    Bench(bench::BenchArgs),
    /// Run the model on a tracker recording (motion out as BVH or a glTF animation on a
    /// character) or on a features file (raw outputs as .npy).
    Infer(infer::InferArgs),
    /// Train a stage (or `all`).
    Train(train::TrainArgs),
    /// Evaluate weights on a dataset split: the paper's table.
    Eval(eval::EvalArgs),
    /// Compare trained models in one table (eight metrics clean and noisy, latency, parameters,
    /// training time) and an accuracy-vs-latency PNG.
    Compare(compare::CompareArgs),
    /// Where a SAGE model loses accuracy: VQ-VAE ceiling, decoder on oracle latents, decoder on
    /// sampled latents (and a regression baseline) on the same held-out windows.
    Diagnose(diagnose::DiagnoseArgs),
    /// Convert an official SAGE checkpoint (state dicts exported to safetensors) into a weight
    /// file of ours.
    ConvertOfficial(convert::ConvertArgs),
    /// The data-scaling study's table and chart (docs/data-scaling.md) from its evaluation JSON.
    Scaling(scaling::ScalingArgs),
    /// Several training runs' loss curves of one stage in one chart (`--run LABEL=CSV`).
    Losses(losses::LossesArgs),
    /// What a weight file is, and its licence and provenance (`info`, `label`).
    #[command(subcommand)]
    Weights(weights::WeightsCommand),
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Data(c) => data::run(c),
        Command::Record(c) => record::run(c),
        Command::Bench(a) => bench::run(a),
        Command::Infer(a) => infer::run(a),
        Command::Train(a) => train::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Diagnose(a) => diagnose::run(a),
        Command::Scaling(a) => scaling::run(a),
        Command::Weights(c) => weights::run(c),
        Command::Losses(a) => losses::run(a),
        Command::ConvertOfficial(a) => convert::run(a),
    }
}
