//! `sage eval`: the paper's table for a weight file on a dataset split.

use anyhow::{Context, Result};
use clap::Args;
use sage_body::Skeleton;
use sage_model::estimator::estimate_clip;
use sage_model::io::WeightKind;
use sage_motion::dataset::{Dataset, Split, SplitManifest};
use sage_motion::features::{SparseFeatures, tracker_frames};
use sage_motion::headset::HeadsetModel;
use sage_motion::metrics::{Metrics, evaluate_sequence, format_table, mean_over_sequences};
use std::path::PathBuf;

#[derive(Args)]
pub struct EvalArgs {
    /// Weight file.
    #[arg(long)]
    pub weights: PathBuf,
    /// Dataset (.sagedata).
    #[arg(long, default_value = "data/cmu.sagedata")]
    pub data: PathBuf,
    /// Split manifest.
    #[arg(long, default_value = "data/split.toml")]
    pub split_file: PathBuf,
    /// Which clips: test, train or all.
    #[arg(long, visible_alias = "on", default_value = "test")]
    pub split: String,
    /// Apply the headset model (noise, latency, drops) to the trackers.
    #[arg(long)]
    pub noise: bool,
    /// Disable the refiner.
    #[arg(long)]
    pub no_refiner: bool,
    /// Sampling seed.
    #[arg(long, default_value_t = 10)]
    pub seed: u64,
    /// Evaluate as if the player stood elsewhere in the room: every clip turned by YAW degrees
    /// about the vertical and moved by (X, Y) metres (model frame, Z up) before the trackers
    /// are made, e.g. `--move 3,-2,90`. Tests how the input canonicalisation generalises.
    #[arg(
        long = "move",
        value_name = "X,Y,YAW",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    pub moved: Option<Vec<f32>>,
    /// Write the per-sequence and mean metrics here as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// A model `sage eval` can score: a SAGE model (inference engine) or the regression baseline.
pub enum EvalModel {
    /// SAGE.
    Sage(Box<sage_model::FastModel>),
    /// The AvatarPoser-style regression baseline (inference engine; no refiner).
    Regression(Box<sage_model::fast::FastRegressor>),
}

impl EvalModel {
    /// Loads either kind of weight file.
    pub fn load(path: &std::path::Path) -> Result<Self> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).with_context(|| format!("reading {file}"))?;
        Ok(match sage_model::io::weight_kind(&bytes, &file)? {
            WeightKind::Sage => Self::Sage(Box::new(sage_model::io::load_engine_from_bytes(
                &bytes, &file,
            )?)),
            WeightKind::Regression => Self::Regression(Box::new(
                sage_model::io::load_regression_engine(&bytes, &file)?,
            )),
        })
    }

    /// The config's name.
    pub fn name(&self) -> &str {
        match self {
            Self::Sage(m) => &m.config.name,
            Self::Regression(m) => &m.config.name,
        }
    }

    /// Poses of a whole feature sequence (the regression baseline has no refiner).
    pub fn estimate(
        &self,
        f: &SparseFeatures,
        seed: u64,
        refiner: bool,
    ) -> Result<Vec<sage_model::PoseEstimate>> {
        Ok(match self {
            Self::Sage(m) => estimate_clip(m, f, seed, 256, refiner)?,
            Self::Regression(m) => {
                sage_model::baseline::estimate_clip_regression(m.as_ref(), f, 256)?
            }
        })
    }
}

/// Metrics of every clip of a split, and their mean.
pub fn evaluate(
    model: &EvalModel,
    clips: &[&sage_motion::Clip],
    noise: bool,
    refiner: bool,
    seed: u64,
) -> Result<(Vec<(String, Metrics)>, Metrics)> {
    let s = Skeleton::smpl_mean();
    let mut per = Vec::new();
    for c in clips {
        if c.num_frames() < 2 {
            continue;
        }
        let mut tf = tracker_frames(c, &s);
        if noise {
            tf = HeadsetModel::default().apply(&tf).0;
        }
        let f = SparseFeatures::from_trackers(&tf);
        let poses = model.estimate(&f, seed, refiner)?;
        let pred: Vec<_> = poses.iter().map(|p| p.local_rotations).collect();
        let m = evaluate_sequence(
            &s,
            &pred,
            &c.local_rotations[1..],
            &c.root_translation[1..],
            c.fps as f64,
        );
        per.push((c.name.clone(), m));
    }
    let mean = mean_over_sequences(&per.iter().map(|p| p.1).collect::<Vec<_>>());
    Ok((per, mean))
}

pub fn run(a: EvalArgs) -> Result<()> {
    let model = EvalModel::load(&a.weights)?;
    let d = Dataset::load(&a.data).with_context(|| format!("loading {}", a.data.display()))?;
    let m = SplitManifest::from_path(&a.split_file).map_err(anyhow::Error::msg)?;
    let side = match a.split.as_str() {
        "test" => Some(Split::Test),
        "train" => Some(Split::Train),
        "all" => None,
        o => anyhow::bail!("--split takes test, train or all, not `{o}`"),
    };
    let mut clips: Vec<sage_motion::Clip> = m.select(&d, side).into_iter().cloned().collect();
    if let Some(v) = &a.moved {
        if v.len() != 3 {
            anyhow::bail!("--move takes X,Y,YAW (metres, metres, degrees), got {v:?}");
        }
        for c in &mut clips {
            *c = sage_motion::dataset::rotate_yaw(c, v[2].to_radians());
            for t in &mut c.root_translation {
                *t += glam::Vec3::new(v[0], v[1], 0.0);
            }
        }
    }
    let refs: Vec<&sage_motion::Clip> = clips.iter().collect();
    let (per, mean) = evaluate(&model, &refs, a.noise, !a.no_refiner, a.seed)?;
    let label = format!(
        "{} ({}, {} clips{}{})",
        model.name(),
        a.split,
        per.len(),
        if a.noise { ", headset noise" } else { "" },
        a.moved
            .as_ref()
            .map(|v| format!(", moved by ({}, {}) m and {}°", v[0], v[1], v[2]))
            .unwrap_or_default()
    );
    println!("{}", format_table(&[(&label, mean)]));
    if let Some(j) = &a.json {
        std::fs::write(
            j,
            serde_json::to_string_pretty(
                &serde_json::json!({"label": label, "mean": mean, "per_sequence": per}),
            )?,
        )?;
    }
    Ok(())
}
