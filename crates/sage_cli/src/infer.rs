//! `sage infer`: run the model on a tracker recording and write the motion as BVH (SMPL-22, any
//! DCC tool or `sage data prepare` reads it) or as a glTF animation on a character (`.glb`: the
//! mannequin or any humanoid glTF / VRM, retargeted as the plugin does), or on a features file
//! and write the raw outputs as `.npy` (for cross-checks with other implementations).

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
    /// joint is on the head tracker) or a `.glb` (the `--character` file with the motion added
    /// as an animation); with `--features` a `.npy` `(N, 132)` float32 of the refined 6D
    /// rotations (root 6, joints 1–21).
    #[arg(long)]
    pub out: PathBuf,
    /// The character a `.glb` output animates (`.glb` / `.vrm`, any humanoid rig the plugin
    /// drives).
    #[arg(long, default_value = "assets/mannequin/wooden_mannequin.glb")]
    pub character: PathBuf,
    /// A bone map for `--character` (TOML, as `SageCharacter::with_bone_map`).
    #[arg(long)]
    pub bone_map: Option<PathBuf>,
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
    crate::weights::note_provenance(&a.weights);
    if let Some(r) = &a.recording {
        let name = r.display().to_string();
        let rec = sage_motion::recording::Recording::from_path(r)?;
        let engine = std::sync::Arc::new(sage_model::Engine::load(&a.weights)?);
        let clip = estimate_recording(engine, &rec, a.seed, &name)?;
        let ext = a.out.extension().and_then(|e| e.to_str()).unwrap_or("");
        if ext.eq_ignore_ascii_case("glb") {
            return write_glb(&a, &clip);
        }
        if !ext.eq_ignore_ascii_case("bvh") {
            bail!(
                "{}: with --recording the output is a .bvh or .glb file",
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

/// The motion as a glTF animation on `--character`.
fn write_glb(a: &InferArgs, clip: &sage_motion::clip::Clip) -> Result<()> {
    let file = std::fs::read(&a.character).with_context(|| {
        format!(
            "reading the character {} (run from the project folder for the mannequin, or pass \
             --character)",
            a.character.display()
        )
    })?;
    let map = match &a.bone_map {
        Some(p) => Some(sage_character::BoneMapFile::from_path(p)?),
        None => None,
    };
    // the animation is named after the recording (`12_01`), not its path
    let name = a
        .recording
        .as_ref()
        .and_then(|r| r.file_stem())
        .map(|s| s.to_string_lossy().into_owned());
    let opts = sage_character::export::AnimationOptions {
        name,
        ..Default::default()
    };
    let out = sage_character::export::animation_glb(&file, map.as_ref(), clip, &opts)
        .with_context(|| format!("{}: cannot animate it", a.character.display()))?;
    std::fs::write(&a.out, &out.bytes).with_context(|| format!("writing {}", a.out.display()))?;
    println!(
        "{} frames at 60 fps ({:.1} s) on {} ({} rotation and {} translation channels, motion \
         scaled {:.3}) → {}",
        out.frames,
        out.frames as f64 / 60.0,
        a.character.display(),
        out.rotation_channels,
        out.translation_channels,
        out.scale,
        a.out.display()
    );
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
            character: asset("mannequin/wooden_mannequin.glb"),
            bone_map: None,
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
            character: asset("mannequin/wooden_mannequin.glb"),
            bone_map: None,
            out_unrefined: None,
            zero_noise: false,
            seed: 10,
            batch: 256,
        })
        .unwrap_err();
        assert!(e.to_string().contains(".bvh"), "{e}");
    }

    /// `sage infer --recording R --out x.glb`: the mannequin file with one more animation, a
    /// key per 60 Hz frame, the keys the retarget of the inferred motion, the body upright
    /// (head over pelvis, feet down to the floor); a missing character is a clear error.
    #[test]
    fn inferred_motion_exports_as_glb_on_the_mannequin() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("12_01.glb");
        let weights = asset("models/sage-cpu64-v1.safetensors");
        let rec_path = asset("recordings/12_01.sagerec");
        let args = |out: PathBuf, character: PathBuf| InferArgs {
            weights: weights.clone(),
            recording: Some(rec_path.clone()),
            features: None,
            out,
            character,
            bone_map: None,
            out_unrefined: None,
            zero_noise: false,
            seed: 10,
            batch: 256,
        };
        let mannequin = asset("mannequin/wooden_mannequin.glb");
        run(args(out.clone(), mannequin.clone())).unwrap();
        let bytes = std::fs::read(&out).unwrap();
        let g = gltf::Gltf::from_slice(&bytes).unwrap();
        let orig = gltf::Gltf::from_slice(&std::fs::read(&mannequin).unwrap()).unwrap();
        assert_eq!(
            g.document.animations().count(),
            orig.document.animations().count() + 1
        );
        let anim = g.document.animations().last().unwrap();
        assert_eq!(anim.name(), Some("12_01"));
        let rec = sage_motion::recording::Recording::from_path(&rec_path).unwrap();
        let frames = rec.tracker_frames(60.0).unwrap().len();
        let blob = g.blob.clone().unwrap();
        let times: Vec<f32> = anim
            .channels()
            .next()
            .unwrap()
            .reader(|_| Some(&blob))
            .read_inputs()
            .unwrap()
            .collect();
        assert_eq!(times.len(), frames);
        assert!((times[frames - 1] - (frames - 1) as f32 / 60.0).abs() < 1e-4);
        // the keys are the retarget of the inferred motion
        let engine = std::sync::Arc::new(sage_model::Engine::load(&weights).unwrap());
        let clip = estimate_recording(engine, &rec, 10, "12_01").unwrap();
        let rig = sage_character::CharacterRig::from_path(&mannequin, None).unwrap();
        let want =
            sage_character::export::character_poses(&rig, &clip, &Default::default()).unwrap();
        let pelvis = rig.map.bones[0].unwrap();
        let node = rig.source.joints[pelvis].node;
        let ch = anim
            .channels()
            .find(|c| {
                c.target().node().index() == node
                    && c.target().property() == gltf::animation::Property::Translation
            })
            .expect("the pelvis moves");
        let gltf::animation::util::ReadOutputs::Translations(t) =
            ch.reader(|_| Some(&blob)).read_outputs().unwrap()
        else {
            panic!("translations")
        };
        let mut worst = 0f32;
        for (i, t) in t.enumerate() {
            worst = worst.max(glam::Vec3::from_array(t).distance(want[i].translations[pelvis]));
        }
        assert!(worst < 1e-6, "{worst}");
        // upright on every frame: the head joint well above the pelvis, the soles near the floor
        let (head, up) = (
            rig.map.bones[15].unwrap(),
            rig.body_to_scene * glam::Vec3::Y,
        );
        let mut low = f32::INFINITY;
        for (i, p) in want.iter().enumerate() {
            let rise = (p.positions[head] - p.positions[pelvis]).dot(up);
            assert!(
                rise > 0.25 * rig.head_height,
                "frame {i}: head {rise} above the pelvis"
            );
            low = low.min(rig.lowest_leg_point(p));
        }
        assert!(
            low < rig.soles.ankle + 0.05,
            "the feet never come near the floor: {low}"
        );
        let e = run(args(dir.path().join("y.glb"), dir.path().join("none.glb"))).unwrap_err();
        assert!(format!("{e:#}").contains("--character"), "{e:#}");
    }
}
