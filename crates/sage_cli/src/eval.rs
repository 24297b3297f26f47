//! `sage eval`: the paper's table for a weight file on a dataset split.

use anyhow::{Context, Result};
use clap::Args;
use sage_body::Skeleton;
use sage_motion::dataset::{Dataset, Split, SplitManifest};
use sage_motion::features::{SparseFeatures, tracker_frames};
use sage_motion::headset::HeadsetModel;
use sage_motion::metrics::{
    EvalContext, FloorSpec, Metrics, clip_floor, evaluate_sequence_with, format_locomotion_table,
    format_solve_table, format_table, mean_over_sequences,
};
use sage_solve::{
    FootClearance, LocomotionSettings, SolveSettings, SolveTrace, solve_model_frame_sequence,
};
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
    /// Run the solve stage (hands on the trackers, feet planted; the plugin's code) on the
    /// model's poses before scoring them.
    #[arg(long)]
    pub solve: bool,
    /// Parts of the solve to leave out (with `--solve`): hands, collar, head, feet, grounding;
    /// `+grounding` turns the (default off) grounding of floating feet on.
    #[arg(long, value_delimiter = ',', requires = "solve")]
    pub solve_without: Vec<String>,
    /// The solve's foot-contact thresholds ON_HEIGHT,OFF_HEIGHT,ON_SPEED,OFF_SPEED (m, m/s;
    /// default: `ContactThresholds::CMU`); the metrics' ground-truth contacts keep the default.
    #[arg(long, value_delimiter = ',', requires = "solve")]
    pub solve_contact: Option<Vec<f32>>,
    /// Locomotion settings of the solve, `KEY=VALUE,...` (fields of
    /// `sage_solve::LocomotionSettings` by name, e.g. `walk_on=0.4,max_lean=0,plant_cold=false`).
    #[arg(long, value_delimiter = ',', requires = "solve")]
    pub solve_locomotion: Vec<String>,
    /// Draw a contact sheet of this clip (by name) instead of scoring: the solve without the
    /// locomotion state and with the solve settings given, a row of frames each and the toes'
    /// tracks from above (`--sheet-out`).
    #[arg(long, requires = "solve")]
    pub sheet: Option<String>,
    /// The contact sheet's PNG.
    #[arg(long, default_value = "sheet.png")]
    pub sheet_out: PathBuf,
    /// Turn on the solve's One-Euro output filter (default parameters).
    #[arg(long, requires = "solve")]
    pub solve_filter: bool,
    /// The solve's foot-lock max drift (m; default: `LockParams::default()`).
    #[arg(long, requires = "solve")]
    pub solve_max_drift: Option<f32>,
    /// The most the solve lowers the pelvis to keep a foot in reach (m at the model's size;
    /// default: `SolveSettings::max_pelvis_drop`).
    #[arg(long, requires = "solve")]
    pub solve_max_pelvis_drop: Option<f32>,
    /// The plugin's level of detail (`SageAvatar::model_every`): the model runs on every N-th
    /// frame (the refiner too), the frames between interpolated; each step's noise is the one
    /// the full-rate run gives that frame, so the difference is the rate alone.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=8))]
    pub model_every: u32,
    /// With `--solve`: where the locomotion metrics come from, by the solve's state and what
    /// each foot did (foot skate and phantom steps on the ground truth's standing frames, foot
    /// skate on its walking frames), pooled over the clips' frames.
    #[arg(long, requires = "solve")]
    pub breakdown: bool,
    /// Write the per-sequence and mean metrics here as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Only the mean metrics in `--json`, no per-clip rows (for data whose licence keeps
    /// anything derived clip by clip out of the repository, e.g. Bandai-Namco-2).
    #[arg(long)]
    pub json_means_only: bool,
}

/// Solve settings from `--solve-without` names.
pub fn solve_settings(without: &[String]) -> Result<SolveSettings> {
    let mut s = SolveSettings::default();
    for w in without {
        match w.as_str() {
            "hands" => s.hands = false,
            "collar" => s.collar_assist = false,
            "head" => s.head_rotation = false,
            "feet" => s.feet = false,
            "grounding" => s.ground_feet = false,
            "+grounding" => s.ground_feet = true,
            "locomotion" => s.locomotion.enabled = false,
            "+phase" => s.locomotion.phase_steps = true,
            "+gait" => s.locomotion.phase_gait = true,
            "gait" => s.locomotion.phase_gait = false,
            "phase" => s.locomotion.phase_steps = false,
            o => anyhow::bail!(
                "--solve-without takes hands, collar, head, feet, grounding, +grounding, locomotion, phase, +phase, gait or +gait, not `{o}`"
            ),
        }
    }
    Ok(s)
}

/// A model `sage eval` can score: either kind of weight file ([`sage_model::Engine`]).
pub type EvalModel = sage_model::Engine;

/// One clip through the model (and the solve stage, with `solve`): the predicted local
/// rotations of clip frames 1.., their pelvis positions when solved (`None`: to be placed by
/// the ground-truth head), the wrist targets, the ground truth's joint positions and its floor.
pub struct ClipRun {
    /// Predicted local rotations (model frame).
    pub pred: Vec<[glam::Quat; sage_body::NUM_JOINTS]>,
    /// Solved pelvis positions.
    pub root: Option<Vec<glam::Vec3>>,
    /// The wrist trackers' targets.
    pub wrists: Vec<[glam::Vec3; 2]>,
    /// The ground truth's joint positions.
    pub gt: Vec<[glam::Vec3; sage_body::NUM_JOINTS]>,
    /// The clip's floor height.
    pub floor: f32,
    /// Each solved pose's locomotion state and foot plans (with `solve`).
    pub trace: Option<Vec<SolveTrace>>,
}

/// Runs one clip (see [`ClipRun`]).
#[allow(clippy::too_many_arguments)]
pub fn run_clip(
    model: &EvalModel,
    c: &sage_motion::Clip,
    noise: bool,
    refiner: bool,
    seed: u64,
    solve: Option<&SolveSettings>,
    every: usize,
) -> Result<ClipRun> {
    let s = Skeleton::smpl_mean();
    let spec = FloorSpec::CMU;
    let mut tf = tracker_frames(c, &s);
    if noise {
        tf = HeadsetModel::default().apply(&tf).0;
    }
    let f = SparseFeatures::from_trackers(&tf);
    let poses = model.estimate_clip_every(&f, seed, 256, refiner, every)?;
    let mut pred: Vec<_> = poses.iter().map(|p| p.local_rotations).collect();
    // pose i is of clip frame i + 1
    let trackers: Vec<_> = tf[1..]
        .iter()
        .map(|f| [0, 1, 2].map(|k| (f.positions[k], f.rotations[k])))
        .collect();
    let wrists: Vec<[glam::Vec3; 2]> = trackers.iter().map(|t| [t[1].0, t[2].0]).collect();
    let gt: Vec<_> = c.local_rotations[1..]
        .iter()
        .zip(&c.root_translation[1..])
        .map(|(l, r)| sage_body::forward_kinematics(&s, l, *r).positions)
        .collect();
    let floor = clip_floor(&gt, spec.percentile);
    let mut root = None;
    let mut trace = None;
    if let Some(settings) = solve {
        let solved = solve_model_frame_sequence(
            &s,
            &pred,
            &trackers,
            floor,
            FootClearance {
                toe: spec.toe_clearance,
                ankle: spec.ankle_clearance,
            },
            c.fps,
            settings,
        );
        pred = solved.iter().map(|p| p.0).collect();
        root = Some(solved.iter().map(|p| p.1).collect::<Vec<_>>());
        trace = Some(solved.iter().map(|p| p.2).collect::<Vec<_>>());
    }
    Ok(ClipRun {
        pred,
        root,
        wrists,
        gt,
        floor,
        trace,
    })
}

/// Metrics of every clip of a split, and their mean. With `solve`, the model's poses go through
/// the solve stage first (placed by the tracked head, as in the plugin); without, they are
/// placed by the ground-truth head (the paper's protocol). Each solved clip is also added to
/// `breakdown`, if given.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    model: &EvalModel,
    clips: &[&sage_motion::Clip],
    noise: bool,
    refiner: bool,
    seed: u64,
    solve: Option<&SolveSettings>,
    every: usize,
    mut breakdown: Option<&mut crate::breakdown::Breakdown>,
) -> Result<(Vec<(String, Metrics)>, Metrics)> {
    let s = Skeleton::smpl_mean();
    let spec = FloorSpec::CMU;
    let mut per = Vec::new();
    for c in clips {
        if c.num_frames() < 2 {
            continue;
        }
        let r = run_clip(model, c, noise, refiner, seed, solve, every)?;
        let m = evaluate_sequence_with(
            &s,
            &r.pred,
            &c.local_rotations[1..],
            &c.root_translation[1..],
            c.fps as f64,
            &EvalContext {
                pred_root: r.root.as_deref(),
                wrist_targets: Some(&r.wrists),
                floor: spec,
                floor_height: Some(r.floor),
            },
        );
        if let Some(b) = breakdown.as_deref_mut() {
            b.add(&s, &r, c.fps as f64);
        }
        per.push((c.name.clone(), m));
    }
    let mean = mean_over_sequences(&per.iter().map(|p| p.1).collect::<Vec<_>>());
    Ok((per, mean))
}

pub fn run(a: EvalArgs) -> Result<()> {
    crate::weights::note_provenance(&a.weights);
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
    let mut settings = a
        .solve
        .then(|| solve_settings(&a.solve_without))
        .transpose()?;
    if let Some(s) = settings.as_mut() {
        if let Some(c) = &a.solve_contact {
            if c.len() != 4 {
                anyhow::bail!("--solve-contact takes ON_HEIGHT,OFF_HEIGHT,ON_SPEED,OFF_SPEED");
            }
            s.contact = sage_body::contact::ContactThresholds {
                on_height: c[0],
                off_height: c[1],
                on_speed: c[2],
                off_speed: c[3],
            };
        }
        if let Some(d) = a.solve_max_drift {
            s.lock.max_drift = d;
        }
        if let Some(d) = a.solve_max_pelvis_drop {
            s.max_pelvis_drop = d;
        }
        for kv in &a.solve_locomotion {
            s.locomotion = set_locomotion(s.locomotion, kv)?;
        }
        if a.solve_filter {
            s.filter = Some(Default::default());
        }
    }
    if let Some(name) = &a.sheet {
        let c = clips
            .iter()
            .find(|c| &c.name == name)
            .with_context(|| format!("no clip `{name}` in the {} split", a.split))?;
        let s = settings.as_ref().expect("--sheet requires --solve");
        crate::sheet::draw(&model, c, s, a.seed, &a.sheet_out)?;
        println!("wrote {}", a.sheet_out.display());
        return Ok(());
    }
    let mut breakdown = crate::breakdown::Breakdown::default();
    let (per, mean) = evaluate(
        &model,
        &refs,
        a.noise,
        !a.no_refiner,
        a.seed,
        settings.as_ref(),
        a.model_every as usize,
        a.breakdown.then_some(&mut breakdown),
    )?;
    let label = format!(
        "{} ({}, {} clips{}{}{}{})",
        model.name(),
        a.split,
        per.len(),
        if a.noise { ", headset noise" } else { "" },
        if a.model_every > 1 {
            format!(", model every {} frames", a.model_every)
        } else {
            String::new()
        },
        if a.solve {
            let mut l = if a.solve_without.is_empty() {
                ", solved".to_string()
            } else {
                format!(", solved without {}", a.solve_without.join("+"))
            };
            if a.solve_filter {
                l.push_str(", One-Euro filter");
            }
            l
        } else {
            String::new()
        },
        a.moved
            .as_ref()
            .map(|v| format!(", moved by ({}, {}) m and {}°", v[0], v[1], v[2]))
            .unwrap_or_default()
    );
    println!("{}", format_table(&[(&label, mean)]));
    println!("{}", format_solve_table(&[(&label, mean)]));
    println!("{}", format_locomotion_table(&[(&label, mean)]));
    if a.breakdown {
        println!("{}", breakdown.table());
    }
    if let Some(j) = &a.json {
        std::fs::write(
            j,
            serde_json::to_string_pretty(&if a.json_means_only {
                serde_json::json!({"label": label, "mean": mean})
            } else {
                serde_json::json!({"label": label, "mean": mean, "per_sequence": per})
            })?,
        )?;
    }
    Ok(())
}

/// `settings` with one `KEY=VALUE` of `--solve-locomotion` applied: any field of
/// [`LocomotionSettings`] by its name (booleans as `true`/`false` or 1/0); `walk_on` moves
/// `walk_off` with it ([`LocomotionSettings::with_walk_on`]).
fn set_locomotion(settings: LocomotionSettings, kv: &str) -> Result<LocomotionSettings> {
    let (k, v) = kv
        .split_once('=')
        .with_context(|| format!("--solve-locomotion takes KEY=VALUE, not `{kv}`"))?;
    let mut json = serde_json::to_value(settings)?;
    let field = json
        .get_mut(k)
        .with_context(|| format!("--solve-locomotion: no setting `{k}`"))?;
    *field = match (&*field, v) {
        (serde_json::Value::Bool(_), "true" | "1") => true.into(),
        (serde_json::Value::Bool(_), "false" | "0") => false.into(),
        (serde_json::Value::Bool(_), _) => anyhow::bail!("--solve-locomotion {kv}: true or false"),
        _ => v
            .parse::<f64>()
            .with_context(|| format!("--solve-locomotion {kv}"))?
            .into(),
    };
    let out: LocomotionSettings = serde_json::from_value(json)?;
    Ok(if k == "walk_on" {
        settings.with_walk_on(out.walk_on)
    } else {
        out
    })
}

#[cfg(test)]
mod set_locomotion_tests {
    use super::*;

    #[test]
    fn any_field_by_name() {
        let d = LocomotionSettings::CMU;
        let s = set_locomotion(d, "run_on=1.5").unwrap();
        assert_eq!(s.run_on, 1.5);
        assert!(!set_locomotion(d, "plant_cold=false").unwrap().plant_cold);
        assert!(set_locomotion(d, "heel_first=1").unwrap().heel_first);
        let w = set_locomotion(d, "walk_on=0.7").unwrap();
        assert_eq!((w.walk_on, w.walk_off), (0.7, 0.7 * d.walk_off / d.walk_on));
        assert!(set_locomotion(d, "no_such=1").is_err());
        assert!(set_locomotion(d, "run_on=fast").is_err());
        assert!(set_locomotion(d, "plant_cold=2").is_err());
        assert!(set_locomotion(d, "run_on").is_err());
    }
}
