//! `sage infer`: run the model on a features file (for cross-checks with other implementations).

use anyhow::{Context, Result, bail};
use clap::Args;
use npyz::WriterBuilder;
use sage_motion::features::{FEATURE_DIM, SparseFeatures};
use std::path::PathBuf;

#[derive(Args)]
pub struct InferArgs {
    /// A weight file.
    #[arg(long)]
    pub weights: PathBuf,
    /// Features: `.npy` float32/float64 array `(N, 54)` (tracker-major, as `sage_motion::features`).
    #[arg(long)]
    pub features: PathBuf,
    /// Output `.npy` `(N, 132)` float32: the refined 6D rotations (root 6, joints 1–21).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the decoder's output before the refiner here.
    #[arg(long)]
    pub out_unrefined: Option<PathBuf>,
    /// Start every DDIM chain from zeros instead of seeded noise.
    #[arg(long)]
    pub zero_noise: bool,
    /// Sampling seed.
    #[arg(long, default_value_t = 10)]
    pub seed: u64,
    /// Windows per batch.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
}

fn read_npy(path: &PathBuf) -> Result<(Vec<u64>, Vec<f32>)> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let npy = npyz::NpyFile::new(&bytes[..])
        .with_context(|| format!("{}: not a .npy file", path.display()))?;
    let shape = npy.shape().to_vec();
    let v = match npy.dtype() {
        npyz::DType::Plain(t) if t.size_field() == 8 => npy
            .into_vec::<f64>()?
            .into_iter()
            .map(|x| x as f32)
            .collect(),
        _ => npy
            .into_vec::<f32>()
            .with_context(|| format!("{}: expected float32 or float64", path.display()))?,
    };
    Ok((shape, v))
}

fn write_npy(path: &PathBuf, rows: &[Vec<f32>]) -> Result<()> {
    let cols = rows.first().map(|r| r.len()).unwrap_or(0) as u64;
    let mut w = npyz::WriteOptions::new()
        .default_dtype()
        .shape(&[rows.len() as u64, cols])
        .writer(std::fs::File::create(path)?)
        .begin_nd()?;
    w.extend(rows.iter().flatten().copied())?;
    w.finish()?;
    Ok(())
}

pub fn run(a: InferArgs) -> Result<()> {
    let mut model = sage_model::io::load_engine(&a.weights)?;
    if a.zero_noise {
        model.config.sampler.init_noise = 0.0;
    }
    let (shape, data) = read_npy(&a.features)?;
    if shape.len() != 2 || shape[1] as usize != FEATURE_DIM {
        bail!(
            "{}: shape {shape:?}, expected (N, {FEATURE_DIM})",
            a.features.display()
        );
    }
    let f = SparseFeatures { data };
    let poses = sage_model::estimate_clip(&model, &f, a.seed, a.batch, true)?;
    write_npy(
        &a.out,
        &poses.iter().map(|p| p.rot6d.clone()).collect::<Vec<_>>(),
    )?;
    if let Some(u) = &a.out_unrefined {
        write_npy(
            u,
            &poses
                .iter()
                .map(|p| p.unrefined.clone())
                .collect::<Vec<_>>(),
        )?;
    }
    println!("{} frames → {}", poses.len(), a.out.display());
    Ok(())
}
