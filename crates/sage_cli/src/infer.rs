//! `sage infer`: run the model on a tracker recording and write the motion as BVH (SMPL-22, any
//! DCC tool or `sage data prepare` reads it), or on a features file and write the raw outputs as
//! `.npy` (for cross-checks with other implementations).

use anyhow::{Context, Result, bail};
use clap::Args;
use npyz::WriterBuilder;
use sage_motion::features::{FEATURE_DIM, SparseFeatures};
use std::path::PathBuf;

#[derive(Args)]
pub struct InferArgs {
    /// A weight file (SAGE or the regression baseline).
    #[arg(long)]
    pub weights: PathBuf,
    /// A tracker recording (`.sagerec`, joint or device poses): the estimated motion goes to
    /// `--out` as BVH.
    #[arg(
        long,
        conflicts_with = "features",
        required_unless_present = "features"
    )]
    pub recording: Option<PathBuf>,
    /// Features: `.npy` float32/float64 array `(N, 54)` (tracker-major, as `sage_motion::features`).
    #[arg(long)]
    pub features: Option<PathBuf>,
    /// Output: with `--recording` a `.bvh` (the SMPL mean skeleton, 60 fps, placed so the head
    /// joint is on the head tracker); with `--features` a `.npy` `(N, 132)` float32 of the
    /// refined 6D rotations (root 6, joints 1–21).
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

/// The motion a model estimates from a recording's trackers at 60 Hz: local rotations from the
/// model, the pelvis placed so the head joint is on the head tracker.
pub fn estimate_recording(
    engine: std::sync::Arc<sage_model::Engine>,
    rec: &sage_motion::recording::Recording,
    seed: u64,
    name: &str,
) -> Result<sage_motion::clip::Clip> {
    let fps = 60.0;
    let frames = rec
        .tracker_frames(fps)
        .with_context(|| format!("{name}: a tracker has no valid sample"))?;
    let rig = sage_body::Skeleton::smpl_mean();
    let mut est = sage_model::Estimator::with_engine(engine, seed);
    let (mut rots, mut root) = (Vec::with_capacity(frames.len()), Vec::new());
    for (i, f) in frames.iter().enumerate() {
        let p = est
            .push(f)
            .map_err(|e| anyhow::anyhow!("{name}: frame {i}: {e}"))?;
        let at_origin = sage_body::forward_kinematics(&rig, &p.local_rotations, glam::Vec3::ZERO);
        root.push(f.positions[0] - at_origin.positions[sage_body::Joint::Head.index()]);
        rots.push(p.local_rotations);
    }
    Ok(sage_motion::clip::Clip {
        name: name.to_string(),
        subject: String::new(),
        source: format!("sage infer of {name}"),
        dataset: String::new(),
        fps: fps as f32,
        local_rotations: rots,
        root_translation: root,
    })
}

pub fn run(a: InferArgs) -> Result<()> {
    if let Some(r) = &a.recording {
        let name = r.display().to_string();
        let rec = sage_motion::recording::Recording::from_path(r)?;
        let engine = std::sync::Arc::new(sage_model::Engine::load(&a.weights)?);
        let clip = estimate_recording(engine, &rec, a.seed, &name)?;
        let ext = a.out.extension().and_then(|e| e.to_str()).unwrap_or("");
        if !ext.eq_ignore_ascii_case("bvh") {
            bail!(
                "{}: with --recording the output is a .bvh file",
                a.out.display()
            );
        }
        let text = sage_motion::export::clip_to_bvh_text(&clip, &sage_body::Skeleton::smpl_mean());
        std::fs::write(&a.out, text).with_context(|| format!("writing {}", a.out.display()))?;
        println!(
            "{} frames at 60 fps ({:.1} s) → {}",
            clip.num_frames(),
            clip.num_frames() as f64 / 60.0,
            a.out.display()
        );
        return Ok(());
    }
    let features = a.features.as_ref().expect("clap requires --features");
    let mut model = sage_model::io::load_engine(&a.weights)?;
    if a.zero_noise {
        model.config.sampler.init_noise = 0.0;
    }
    let (shape, data) = read_npy(features)?;
    if shape.len() != 2 || shape[1] as usize != FEATURE_DIM {
        bail!(
            "{}: shape {shape:?}, expected (N, {FEATURE_DIM})",
            features.display()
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

#[cfg(test)]
mod tests {
    use super::*;
    use sage_body::rotation::angle_between;
    use sage_motion::import::{FoundFile, ImportOptions, Imported, import_file};

    fn asset(p: &str) -> PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../assets")
            .join(p)
    }

    /// `sage infer --recording R --out x.bvh`, then `sage data prepare`'s import of x.bvh: the
    /// same rotations (≤ 1e-4 rad) and the head joint on the recording's head tracker.
    #[test]
    fn inferred_motion_exports_as_bvh_and_imports_back() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("12_01-sage.bvh");
        let weights = asset("models/sage-cpu64-v1.safetensors");
        let rec_path = asset("recordings/12_01.sagerec");
        run(InferArgs {
            weights: weights.clone(),
            recording: Some(rec_path.clone()),
            features: None,
            out: out.clone(),
            out_unrefined: None,
            zero_noise: false,
            seed: 10,
            batch: 256,
        })
        .unwrap();
        let rec = sage_motion::recording::Recording::from_path(&rec_path).unwrap();
        let engine = std::sync::Arc::new(sage_model::Engine::load(&weights).unwrap());
        let want = estimate_recording(engine, &rec, 10, "12_01").unwrap();
        let found = FoundFile {
            path: out.clone(),
            relative: "12_01-sage.bvh".into(),
        };
        let Imported::Clip(got) = import_file(&found, &ImportOptions::default()).unwrap() else {
            panic!("skipped");
        };
        assert!(got.problems.is_empty(), "{:?}", got.problems);
        let got = got.clip;
        assert_eq!(got.num_frames(), want.num_frames());
        let frames = rec.tracker_frames(60.0).unwrap();
        let rig = sage_body::Skeleton::smpl_mean();
        let (mut rot, mut head) = (0.0f32, 0.0f32);
        for t in 0..got.num_frames() {
            for j in 0..sage_body::NUM_JOINTS {
                rot = rot.max(angle_between(
                    got.local_rotations[t][j],
                    want.local_rotations[t][j],
                ));
            }
            let fk = sage_body::forward_kinematics(
                &rig,
                &got.local_rotations[t],
                got.root_translation[t],
            );
            head = head
                .max(fk.positions[sage_body::Joint::Head.index()].distance(frames[t].positions[0]));
        }
        println!(
            "{} frames: rotations within {rot:.2e} rad, head within {head:.2e} m",
            got.num_frames()
        );
        assert!(rot <= 1e-4, "{rot}");
        assert!(head <= 1e-3, "{head}");
        // a recording to anything but .bvh is refused
        let e = run(InferArgs {
            weights,
            recording: Some(rec_path),
            features: None,
            out: dir.path().join("x.npy"),
            out_unrefined: None,
            zero_noise: false,
            seed: 10,
            batch: 256,
        })
        .unwrap_err();
        assert!(e.to_string().contains(".bvh"), "{e}");
    }
}
