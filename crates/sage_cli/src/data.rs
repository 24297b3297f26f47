//! `sage data ...`: prepare datasets, statistics, the split manifest, retarget quality.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use sage_motion::bvh::Bvh;
use sage_motion::dataset::{Dataset, Split, SplitManifest, name_stem, stats};
use sage_motion::import::{ImportOptions, Imported, ImportedClip, import_file, walk};
use sage_motion::quirks::Quirks;
use sage_motion::reference::Reference;
use sage_motion::retarget::{Retargeter, measure_quality};
use sage_motion::skeleton_map::{MapFile, detect};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Data commands.
#[derive(Subcommand)]
pub enum DataCommand {
    /// Import a tree of BVH (or AMASS .npz) files into one .sagedata file of 60 fps clips.
    Prepare(PrepareArgs),
    /// Minutes and clips per split and per subject.
    Stats(StatsArgs),
    /// Make a split manifest (whole clips, ~10% of frames held out per subject).
    Split(SplitArgs),
    /// Retarget quality over a tree of BVH: bone-direction and leaf-orientation errors, PNGs.
    RetargetReport(ReportArgs),
    /// Foot-contact statistics of the ground truth (toe and ankle heights, toe speeds): where
    /// the floor is and the contact thresholds the solve stage and the metrics use.
    Contacts(StatsArgs),
    /// The ground truth behind the locomotion state's thresholds (`sage_solve::locomotion`):
    /// pelvis speeds by category, the head while both feet are planted, bob and sway against
    /// the feet's contacts, and what the detector makes of the ground truth's heads.
    Locomotion(crate::locomotion_study::LocomotionArgs),
}

#[derive(Args)]
pub struct SourceArgs {
    /// Files or directories to import (directories are walked; non-motion files are skipped).
    #[arg(long, required = true, num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// Per-file quirks table (missing file = no quirks).
    #[arg(long, default_value = "data/quirks.toml")]
    pub quirks: PathBuf,
    /// A skeleton map file (TOML or JSON) to use instead of automatic detection.
    #[arg(long)]
    pub map: Option<PathBuf>,
}

#[derive(Args)]
pub struct PrepareArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    /// Output .sagedata file.
    #[arg(long)]
    pub out: PathBuf,
    /// Low-pass every clip at this cutoff (Hz; zero-phase, rotations on the rotation manifold:
    /// `sage_motion::smooth`), e.g. to train on less noisy targets.
    #[arg(long)]
    pub smooth: Option<f32>,
    /// Dataset tag of every clip (statistics and training mix by it); default: the output
    /// file's stem (`data/cmu.sagedata` → `cmu`).
    #[arg(long)]
    pub tag: Option<String>,
    /// Split manifest used for the statistics printed at the end.
    #[arg(long, default_value = "data/split.toml")]
    pub split: PathBuf,
    /// Keep clips that fail the sanity check (`sage_motion::sanity`), printed as `CHECK … kept,
    /// but …` with the reasons, instead of dropping them as failed (the default).
    #[arg(long)]
    pub keep_suspect: bool,
}

#[derive(Args)]
pub struct StatsArgs {
    /// A .sagedata file.
    #[arg(long)]
    pub data: PathBuf,
    /// Split manifest (missing file = everything is train).
    #[arg(long, default_value = "data/split.toml")]
    pub split: PathBuf,
}

#[derive(Args)]
pub struct SplitArgs {
    /// A .sagedata file.
    #[arg(long)]
    pub data: PathBuf,
    /// Output manifest (TOML).
    #[arg(long)]
    pub out: PathBuf,
    /// Fraction of each subject's frames to hold out.
    #[arg(long, default_value_t = 0.1)]
    pub fraction: f64,
    /// Subjects whose trials NN pair up (`60:61` keeps 60_NN and 61_NN together).
    #[arg(long, default_value = "60:61")]
    pub pair_subjects: Vec<String>,
    /// RNG seed.
    #[arg(long, default_value_t = 10)]
    pub seed: u64,
    /// What the held-out share is balanced over: `subject` (CMU), or `name-stem` (the clip
    /// name without its trailing `_NNN`: Bandai-Namco's content × style).
    #[arg(long, default_value = "subject")]
    pub by: String,
}

#[derive(Args)]
pub struct ReportArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    /// Output folder for the Markdown report and PNGs.
    #[arg(long, default_value = "docs/retarget")]
    pub out: PathBuf,
    /// Measure every n-th source frame.
    #[arg(long, default_value_t = 2)]
    pub stride: usize,
    /// Leave out the hinge calibration of limb twists for rigs aligned from a frame (to measure
    /// what it does; `sage_motion::retarget::Retargeter::calibrate_hinges`).
    #[arg(long)]
    pub no_hinge_calibration: bool,
    /// Also draw these files (paths relative to the input, repeatable); the first file of each
    /// convention is always drawn.
    #[arg(long)]
    pub picture: Vec<String>,
}

fn load_quirks(p: &PathBuf) -> Result<Quirks> {
    if p.exists() {
        Ok(Quirks::from_path(p)?)
    } else {
        eprintln!("note: no quirks table at {} (none applied)", p.display());
        Ok(Quirks::default())
    }
}

pub(crate) fn load_split(p: &PathBuf) -> Result<SplitManifest> {
    if p.exists() {
        let m = SplitManifest::from_path(p).map_err(anyhow::Error::msg)?;
        m.check_groups().map_err(anyhow::Error::msg)?;
        Ok(m)
    } else {
        eprintln!(
            "note: no split manifest at {} (every clip counts as train)",
            p.display()
        );
        Ok(SplitManifest::default())
    }
}

pub fn run(cmd: DataCommand) -> Result<()> {
    match cmd {
        DataCommand::Prepare(a) => prepare(a),
        DataCommand::Stats(a) => {
            let d = Dataset::load(&a.data)?;
            print_stats(&d, &load_split(&a.split)?);
            Ok(())
        }
        DataCommand::Split(a) => make_split(a),
        DataCommand::RetargetReport(a) => crate::plot::retarget_report(a),
        DataCommand::Contacts(a) => contacts(a),
        DataCommand::Locomotion(a) => crate::locomotion_study::run(a),
    }
}

/// The percentiles `ps` (0–100, nearest rank) of `v` (sorted in place); NaN when `v` is empty.
pub(crate) fn percentile_values(v: &mut [f32], ps: &[f32]) -> Vec<f32> {
    v.sort_by(f32::total_cmp);
    ps.iter()
        .map(|p| {
            let i = ((v.len().max(1) - 1) as f32 * p / 100.0).round() as usize;
            v.get(i).copied().unwrap_or(f32::NAN)
        })
        .collect()
}

fn percentiles(v: &mut [f32], ps: &[f32]) -> String {
    ps.iter()
        .zip(percentile_values(v, ps))
        .map(|(p, x)| format!("p{p:.0} {x:.3}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// `sage data contacts`: the ground truth's foot heights and speeds on the train split.
fn contacts(a: StatsArgs) -> Result<()> {
    use sage_motion::metrics::{FloorSpec, clip_floor, toe_contacts};
    let d = Dataset::load(&a.data)?;
    let split = load_split(&a.split)?;
    let s = sage_body::Skeleton::smpl_mean();
    let clips = split.select(&d, Some(Split::Train));
    let (mut toe_z, mut ankle_z, mut slow_toe_z, mut low_speed) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let floor = FloorSpec::CMU;
    let mut floors = Vec::new();
    let (mut frames, mut in_contact, mut skate, mut skate_n) = (0usize, 0usize, 0.0f64, 0usize);
    for c in &clips {
        let p: Vec<[glam::Vec3; 22]> = c
            .local_rotations
            .iter()
            .zip(&c.root_translation)
            .map(|(l, r)| sage_body::forward_kinematics(&s, l, *r).positions)
            .collect();
        let fps = c.fps;
        let fl = clip_floor(&p, floor.percentile);
        floors.push(fl);
        for t in 1..p.len() {
            for (toe, ankle) in [(10, 7), (11, 8)] {
                let z = p[t][toe].z - fl;
                let d = p[t][toe] - p[t - 1][toe];
                let speed = d.x.hypot(d.y) * fps;
                toe_z.push(z);
                ankle_z.push(p[t][ankle].z - fl);
                if speed < 0.1 {
                    slow_toe_z.push(z);
                }
                if z < floor.toe_clearance + floor.contact.on_height {
                    low_speed.push(speed);
                }
            }
        }
        let labels = toe_contacts(&p, &floor, fl, fps as f64);
        for (side, toe) in [10, 11].into_iter().enumerate() {
            for t in 1..p.len() {
                frames += 1;
                if labels[side][t] {
                    in_contact += 1;
                    if labels[side][t - 1] {
                        let d = p[t][toe] - p[t - 1][toe];
                        skate += (d.x.hypot(d.y) * fps) as f64;
                        skate_n += 1;
                    }
                }
            }
        }
    }
    let ps = [1.0, 5.0, 10.0, 25.0, 50.0, 75.0, 90.0];
    println!("train split: {} clips, {} foot-frames", clips.len(), frames);
    println!(
        "clip floors z (m):               {}",
        percentiles(&mut floors, &ps)
    );
    println!("(heights below are above each clip's floor)");
    println!(
        "toe joint height (m):            {}",
        percentiles(&mut toe_z, &ps)
    );
    println!(
        "ankle joint height (m):          {}",
        percentiles(&mut ankle_z, &ps)
    );
    println!(
        "toe height while toe < 0.1 m/s:  {}",
        percentiles(&mut slow_toe_z, &ps)
    );
    println!(
        "toe speed while toe low (m/s):   {}",
        percentiles(&mut low_speed, &ps)
    );
    println!(
        "with FloorSpec::CMU ({floor:?}): {:.1} % of foot-frames in contact, GT foot skate {:.2} cm/s",
        100.0 * in_contact as f64 / frames.max(1) as f64,
        100.0 * skate / skate_n.max(1) as f64
    );
    Ok(())
}

pub fn import_options(s: &SourceArgs) -> Result<ImportOptions> {
    Ok(ImportOptions {
        quirks: load_quirks(&s.quirks)?,
        map: s.map.as_ref().map(MapFile::from_path).transpose()?,
        ..Default::default()
    })
}

fn prepare(a: PrepareArgs) -> Result<()> {
    let opts = import_options(&a.source)?;
    let tag = a.tag.clone().unwrap_or_else(|| {
        a.out
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    });
    let w = walk(&a.source.input)?;
    let mut clips = Vec::new();
    let mut failed = Vec::new();
    let mut skipped: Vec<(String, String)> = w
        .skipped
        .iter()
        .map(|f| {
            (
                f.relative.clone(),
                "not a motion file (.bvh / .npz)".to_string(),
            )
        })
        .collect();
    let mut conventions: BTreeMap<String, usize> = BTreeMap::new();
    let results: Vec<_> = std::thread::scope(|s| {
        let chunks: Vec<_> = w.motion.chunks(w.motion.len().div_ceil(2).max(1)).collect();
        let handles: Vec<_> = chunks
            .into_iter()
            .map(|chunk| {
                let opts = &opts;
                s.spawn(move || {
                    chunk
                        .iter()
                        .map(|f| (f.clone(), import_file(f, opts)))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("import thread"))
            .collect()
    });
    let mut suspect = Vec::new();
    for (f, r) in results {
        match r {
            Ok(Imported::Clip(i)) => {
                let ImportedClip {
                    clip: c,
                    convention: conv,
                    quirks: reasons,
                    reference,
                    problems,
                } = *i;
                let mut q = if reasons.is_empty() {
                    String::new()
                } else {
                    format!("  [quirks: {}]", reasons.join("; "))
                };
                if reference != "rest pose" && !reference.is_empty() {
                    q.push_str(&format!("  [reference: {reference}]"));
                }
                if !problems.is_empty() {
                    let why = format!("the imported body is implausible: {}", problems.join("; "));
                    if !a.keep_suspect {
                        failed.push((f.relative.clone(), why));
                        continue;
                    }
                    println!(
                        "  CHECK {:<47} {:>6} frames  {conv}{q}  kept, but {why}",
                        f.relative,
                        c.num_frames()
                    );
                    suspect.push(f.relative.clone());
                } else {
                    println!(
                        "  ok   {:<48} {:>6} frames  {conv}{q}",
                        f.relative,
                        c.num_frames()
                    );
                }
                *conventions.entry(conv.clone()).or_default() += 1;
                let mut c = match a.smooth {
                    Some(hz) => sage_motion::smooth::smooth_clip(&c, hz),
                    None => c,
                };
                c.dataset = tag.clone();
                clips.push(c);
            }
            Ok(Imported::Skipped(why)) => skipped.push((f.relative.clone(), why)),
            Err(e) => failed.push((f.relative.clone(), e)),
        }
    }
    if clips.is_empty() {
        // say why before giving up
        for (f, why) in &skipped {
            println!("  skipped {f}: {why}");
        }
        for (f, why) in &failed {
            println!("  FAILED  {f}: {why}");
        }
        bail!(
            "no clips imported ({} failed, {} skipped)",
            failed.len(),
            skipped.len()
        );
    }
    let mut names = std::collections::HashSet::new();
    for c in &clips {
        if !names.insert(c.name.clone()) {
            bail!(
                "two clips are named `{}`; clip names must be unique",
                c.name
            );
        }
    }
    let inputs: Vec<String> = a
        .source
        .input
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    let d = Dataset {
        description: format!(
            "SMPL-22 clips at 60 fps retargeted by sage_motion {} from {}{}",
            env!("CARGO_PKG_VERSION"),
            inputs.join(", "),
            a.smooth
                .map(|hz| format!(", low-passed at {hz} Hz (zero-phase)"))
                .unwrap_or_default()
        ),
        clips,
    };
    d.save(&a.out)
        .with_context(|| format!("writing {}", a.out.display()))?;
    println!();
    println!(
        "wrote {}: {} clips, {} frames, {:.1} min; conventions: {}",
        a.out.display(),
        d.clips.len(),
        d.num_frames(),
        d.minutes(),
        conventions
            .iter()
            .map(|(k, v)| format!("{k} ×{v}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    for (f, why) in &skipped {
        println!("  skipped {f}: {why}");
    }
    for (f, why) in &failed {
        println!("  FAILED  {f}: {why}");
    }
    println!(
        "{} imported ({} of them kept although they fail the sanity check: {}), {} skipped, {} failed",
        d.clips.len(),
        suspect.len(),
        if suspect.is_empty() {
            "none".to_string()
        } else {
            suspect.join(", ")
        },
        skipped.len(),
        failed.len()
    );
    println!();
    print_stats(&d, &load_split(&a.split)?);
    Ok(())
}

fn print_stats(d: &Dataset, split: &SplitManifest) {
    let s = stats(d, split);
    let row = |t: Option<&sage_motion::dataset::Tally>| match t {
        Some(t) => format!("{:>5} {:>8.2}", t.clips, t.minutes),
        None => format!("{:>5} {:>8}", 0, "-"),
    };
    println!("{:<10} {:>14} {:>14}", "", "train", "test");
    println!(
        "{:<10} {:>5} {:>8} {:>5} {:>8}",
        "subject", "clips", "min", "clips", "min"
    );
    for (subj, per) in &s.per_subject {
        println!(
            "{:<10} {} {}",
            subj,
            row(per.get(&Split::Train)),
            row(per.get(&Split::Test))
        );
    }
    println!(
        "{:<10} {} {}",
        "all",
        row(s.per_split.get(&Split::Train)),
        row(s.per_split.get(&Split::Test))
    );
    let total = d.num_frames().max(1) as f64;
    let test = s.per_split.get(&Split::Test).map(|t| t.frames).unwrap_or(0) as f64;
    println!("test share of frames: {:.1}%", 100.0 * test / total);
    println!();
    println!("{:<10} {:>14} {:>14}", "dataset", "train", "test");
    for (src, per) in &s.per_source {
        println!(
            "{:<10} {} {}",
            if src.is_empty() { "(untagged)" } else { src },
            row(per.get(&Split::Train)),
            row(per.get(&Split::Test))
        );
    }
}

fn make_split(a: SplitArgs) -> Result<()> {
    let d = Dataset::load(&a.data)?;
    let mut groups = Vec::new();
    for p in &a.pair_subjects {
        let (x, y) = p.split_once(':').context("--pair-subjects takes A:B")?;
        for c in d.clips.iter().filter(|c| c.subject == x) {
            let trial = c.name.split_once('_').map(|t| t.1).unwrap_or("");
            let partner = format!("{y}_{trial}");
            if d.clip(&partner).is_some() {
                groups.push(vec![c.name.clone(), partner]);
            }
        }
    }
    let (mut m, what) = match a.by.as_str() {
        "subject" => (
            SplitManifest::make(&d, groups, a.fraction, a.seed),
            "subject",
        ),
        "name-stem" => (
            SplitManifest::make_by(&d, groups, a.fraction, a.seed, name_stem),
            "name stem (clip name without its trailing _NNN)",
        ),
        other => bail!("--by {other}: expected subject or name-stem"),
    };
    m.description = format!(
        "Held-out test clips (whole clips), about {:.0}% of each {what}'s frames, made by `sage data split --fraction {} --seed {} --by {}`; strata with fewer than 3 clip groups stay in train. Every clip not listed is train. Groups stay on one side.",
        a.fraction * 100.0,
        a.fraction,
        a.seed,
        a.by
    );
    m.check_groups().map_err(anyhow::Error::msg)?;
    std::fs::write(&a.out, toml::to_string_pretty(&m)?)?;
    println!("wrote {} ({} test clips)", a.out.display(), m.test.len());
    print_stats(&d, &m);
    Ok(())
}

/// The retargeter of a BVH: the map file's or the detected map, the quirks row's, the map
/// file's or the automatic reference pose.
pub fn retargeter_for(
    bvh: &Bvh,
    map: Option<&MapFile>,
    reference: Option<Reference>,
    calibrate_hinges: bool,
) -> Result<Retargeter> {
    let m = match map {
        Some(m) => m.resolve(bvh)?,
        None => detect(bvh)?,
    };
    let reference = reference
        .or(map.and_then(|m| m.reference))
        .unwrap_or_default();
    let target = sage_body::Skeleton::smpl_mean();
    Ok(if calibrate_hinges {
        Retargeter::with_reference(bvh, m, target, reference)?
    } else {
        Retargeter::uncalibrated(bvh, m, target, reference)?
    })
}

/// Per-bone quality samples gathered over many files.
pub type Samples = BTreeMap<(usize, usize), Vec<sage_motion::retarget::BoneSample>>;
/// Per-joint angle samples (leaf orientation errors, hinge-axis errors) gathered over many files.
pub type LeafSamples = BTreeMap<usize, Vec<f32>>;

/// Quality samples of one convention, gathered over its files.
#[derive(Default)]
pub struct Gathered {
    /// Bone-direction samples.
    pub bones: Samples,
    /// Leaf orientation errors.
    pub leaves: LeafSamples,
    /// Hinge-axis errors of knees and elbows.
    pub hinges: LeafSamples,
}

pub fn gather_quality(r: &Retargeter, bvh: &Bvh, first: usize, stride: usize, into: &mut Gathered) {
    let q = measure_quality(r, bvh, first, stride);
    for (k, v) in q.bones {
        into.bones.entry(k).or_default().extend(v);
    }
    for (j, v) in q.leaf_errors {
        into.leaves.entry(j).or_default().extend(v);
    }
    for (j, v) in q.hinge_errors {
        into.hinges.entry(j).or_default().extend(v);
    }
}
