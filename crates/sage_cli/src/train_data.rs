//! The training data of `sage train`: one or several `.sagedata` files, each with its split
//! manifest, optionally a subset of a dataset's clips, mixed with stated weights.

use anyhow::{Context, Result, bail};
use clap::Args;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use sage_model::config::Canonicalization;
use sage_model::train::data::WindowSampler;
use sage_motion::Clip;
use sage_motion::dataset::{Augment, Dataset, Split, SplitManifest};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Where training windows come from.
#[derive(Args, Clone, Debug)]
pub struct DataArgs {
    /// Training data (.sagedata); repeat for several datasets (`--data data/cmu.sagedata
    /// --data data/bandai2.sagedata`). Clips without a dataset tag get the file's stem as tag.
    #[arg(long, default_value = "data/cmu.sagedata")]
    pub data: Vec<PathBuf>,
    /// Split manifest of each `--data` (one for all, or one per file in the same order); only
    /// train clips are used.
    #[arg(long, default_value = "data/split.toml")]
    pub split: Vec<PathBuf>,
    /// Share of windows per dataset tag, `TAG=WEIGHT,...` (e.g. `cmu=1,bandai2=1`: half each).
    /// Default: in proportion to each dataset's windows, as if the files were one.
    #[arg(long)]
    pub mix: Option<String>,
    /// Keep only a fraction of a dataset's train clips, `TAG=FRACTION,...` (whole clips, at
    /// least that share of its frames, in an order fixed by `--subset-seed`, so a smaller subset
    /// is part of every larger one).
    #[arg(long)]
    pub subset: Option<String>,
    /// Seed of the subset order.
    #[arg(long, default_value_t = 10)]
    pub subset_seed: u64,
}

/// `TAG=NUMBER,...` as a map.
pub fn parse_tagged(s: &str, what: &str) -> Result<BTreeMap<String, f64>> {
    let mut out = BTreeMap::new();
    for part in s.split(',').filter(|p| !p.trim().is_empty()) {
        let (tag, v) = part
            .split_once('=')
            .with_context(|| format!("{what}: `{part}` is not TAG=NUMBER"))?;
        let v: f64 = v
            .trim()
            .parse()
            .with_context(|| format!("{what}: `{v}` is not a number"))?;
        if !v.is_finite() || v < 0.0 {
            bail!("{what}: {tag} = {v} must be a number ≥ 0");
        }
        out.insert(tag.trim().to_string(), v);
    }
    Ok(out)
}

/// The train clips of one file, tagged.
fn load_train(data: &Path, split: &Path) -> Result<Vec<Clip>> {
    let d = Dataset::load(data).with_context(|| {
        format!(
            "loading {} (make it with `sage data prepare`)",
            data.display()
        )
    })?;
    let m = SplitManifest::from_path(split)
        .map_err(anyhow::Error::msg)
        .with_context(|| format!("split manifest of {}", data.display()))?;
    let stem = data
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok(m.select(&d, Some(Split::Train))
        .into_iter()
        .map(|c| {
            let mut c = c.clone();
            if c.dataset.is_empty() {
                c.dataset = stem.clone();
            }
            c
        })
        .collect())
}

/// Whole clips of `clips`, shuffled by `seed`, until at least `fraction` of their frames.
pub fn subset(mut clips: Vec<Clip>, fraction: f64, seed: u64) -> Vec<Clip> {
    if fraction >= 1.0 {
        return clips;
    }
    clips.sort_by(|a, b| a.name.cmp(&b.name));
    clips.shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed));
    let total: usize = clips.iter().map(Clip::num_frames).sum();
    let want = fraction * total as f64;
    let mut kept = 0usize;
    clips
        .into_iter()
        .take_while(|c| {
            let take = (kept as f64) < want;
            kept += c.num_frames();
            take
        })
        .collect()
}

/// The train clips of every `--data` file, with `--subset` applied.
pub fn train_clips(a: &DataArgs) -> Result<Vec<Clip>> {
    if a.split.len() != 1 && a.split.len() != a.data.len() {
        bail!(
            "{} --split manifests for {} --data files: give one for all, or one per file",
            a.split.len(),
            a.data.len()
        );
    }
    let subsets = match &a.subset {
        Some(s) => parse_tagged(s, "--subset")?,
        None => BTreeMap::new(),
    };
    let mut by_tag: BTreeMap<String, Vec<Clip>> = BTreeMap::new();
    for (i, data) in a.data.iter().enumerate() {
        let split = &a.split[if a.split.len() == 1 { 0 } else { i }];
        for c in load_train(data, split)? {
            by_tag.entry(c.dataset.clone()).or_default().push(c);
        }
    }
    for tag in subsets.keys() {
        if !by_tag.contains_key(tag) {
            bail!(
                "--subset names `{tag}`, which no --data file has (tags: {})",
                by_tag.keys().cloned().collect::<Vec<_>>().join(", ")
            );
        }
    }
    let mut out = Vec::new();
    for (tag, clips) in by_tag {
        match subsets.get(&tag) {
            Some(&f) => out.extend(subset(clips, f, a.subset_seed)),
            None => out.extend(clips),
        }
    }
    let mut names = std::collections::HashSet::new();
    for c in &out {
        if !names.insert(c.name.clone()) {
            bail!("two training clips are named `{}`", c.name);
        }
    }
    Ok(out)
}

/// The window sampler over [`train_clips`], mixed by `--mix`; prints what each dataset gives.
pub fn sampler(
    a: &DataArgs,
    window: usize,
    augment: Augment,
    canonicalization: Canonicalization,
) -> Result<WindowSampler> {
    let clips = train_clips(a)?;
    let mut minutes: BTreeMap<String, (usize, f64)> = BTreeMap::new();
    for c in &clips {
        let e = minutes.entry(c.dataset.clone()).or_default();
        e.0 += 1;
        e.1 += c.duration() as f64 / 60.0;
    }
    let mut s = WindowSampler::new(clips, window, augment, canonicalization);
    if let Some(m) = &a.mix {
        s = s
            .with_mix(&parse_tagged(m, "--mix")?)
            .map_err(anyhow::Error::msg)?;
    }
    let shares = s.dataset_shares();
    for (tag, (n, min)) in &minutes {
        println!(
            "  data `{tag}`: {n} train clips, {min:.1} min, {:.1} % of the windows",
            100.0 * shares.get(tag).copied().unwrap_or(0.0)
        );
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clip(name: &str, frames: usize) -> Clip {
        Clip {
            name: name.into(),
            subject: "s".into(),
            source: "t".into(),
            dataset: "d".into(),
            fps: 60.0,
            local_rotations: vec![[glam::Quat::IDENTITY; sage_body::NUM_JOINTS]; frames],
            root_translation: vec![glam::Vec3::ZERO; frames],
        }
    }

    #[test]
    fn subsets_are_nested_and_big_enough() {
        let clips: Vec<Clip> = (0..40).map(|i| clip(&format!("c{i}"), 100 + i)).collect();
        let total: usize = clips.iter().map(Clip::num_frames).sum();
        let names = |v: &[Clip]| v.iter().map(|c| c.name.clone()).collect::<Vec<_>>();
        let q = subset(clips.clone(), 0.25, 3);
        let h = subset(clips.clone(), 0.5, 3);
        let frames = |v: &[Clip]| v.iter().map(Clip::num_frames).sum::<usize>();
        assert!(frames(&q) as f64 >= 0.25 * total as f64);
        assert!((frames(&q) as f64) < 0.25 * total as f64 + 140.0);
        assert!(frames(&h) as f64 >= 0.5 * total as f64);
        assert!(names(&q).iter().all(|n| names(&h).contains(n)));
        assert_eq!(subset(clips.clone(), 1.0, 3).len(), 40);
    }

    #[test]
    fn tagged_lists_parse_and_refuse_nonsense() {
        let m = parse_tagged("cmu=1, bandai2=0.5", "--mix").unwrap();
        assert_eq!(m["cmu"], 1.0);
        assert_eq!(m["bandai2"], 0.5);
        assert!(parse_tagged("cmu", "--mix").is_err());
        assert!(parse_tagged("cmu=-1", "--mix").is_err());
        assert!(parse_tagged("cmu=x", "--mix").is_err());
    }
}
