//! The shipped weights load, run, and stay as good as recorded on a held-out recording.

use sage_body::Skeleton;
use sage_motion::features::SparseFeatures;
use sage_motion::metrics::evaluate_sequence;
use sage_motion::recording::Recording;

fn asset(p: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets")
        .join(p)
}

#[test]
fn shipped_model_loads_and_tracks_a_held_out_walk() {
    let model = sage_model::io::load_engine(asset("models/sage-cpu64-v1.safetensors")).unwrap();
    assert_eq!(model.config.name, "cpu-64");
    let f = features("12_01");
    let poses = sage_model::estimate_clip(&model, &f, 10, 128, true).unwrap();
    assert!(poses.iter().all(|p| p.rot6d.iter().all(|v| v.is_finite())));
    let m = walk_metrics(poses.iter().map(|p| p.local_rotations).collect());
    // measured when v1 was made: MPJPE 6.33 cm, Hand PE 3.32 cm (v0: 7.81 / 5.45); a regression
    // guard with margin
    assert!(m.mpjpe < 8.0 && m.hand_pe < 5.0, "{m:?}");
}

/// The metrics of poses estimated for 12_01 (walk), a test-split clip whose recording carries
/// the ground truth (the poses start at its second frame, as the features do).
fn walk_metrics(pred: Vec<[glam::Quat; sage_body::NUM_JOINTS]>) -> sage_motion::metrics::Metrics {
    let rec = Recording::from_path(asset("recordings/12_01.sagerec")).unwrap();
    let gt = rec.ground_truth_clip(60.0).unwrap();
    let m = evaluate_sequence(
        &Skeleton::smpl_mean(),
        &pred,
        &gt.local_rotations[1..],
        &gt.root_translation[1..],
        60.0,
    );
    println!("12_01: {m:?}");
    m
}

/// Features of a recording's ground truth, and the recording's name.
fn features(name: &str) -> SparseFeatures {
    let rec = Recording::from_path(asset(&format!("recordings/{name}.sagerec"))).unwrap();
    SparseFeatures::from_clip(
        &rec.ground_truth_clip(60.0).unwrap(),
        &Skeleton::smpl_mean(),
    )
}

/// Streams `clips[i]` with seed `seeds[i]` for `frames` frames, every stream in one batched
/// `step_batch` per frame: the bits of every output, per stream.
fn stream_bits(
    engine: &sage_model::Engine,
    clips: &[&SparseFeatures],
    seeds: &[u64],
    frames: usize,
) -> Vec<Vec<u32>> {
    let mut states: Vec<sage_model::estimator::StreamState> = seeds
        .iter()
        .map(|&s| sage_model::estimator::StreamState::new(s))
        .collect();
    let mut ws = sage_model::fast::Workspace::default();
    let mut out = vec![Vec::new(); clips.len()];
    for t in 0..frames {
        let f: Vec<[f32; sage_motion::features::FEATURE_DIM]> = clips
            .iter()
            .map(|c| c.frame(t).try_into().unwrap())
            .collect();
        let mut refs: Vec<&mut sage_model::estimator::StreamState> = states.iter_mut().collect();
        let poses = engine.step_batch(&mut ws, &mut refs, &f).unwrap();
        for (k, p) in poses.iter().enumerate() {
            out[k].extend(p.rot6d.iter().map(|v| v.to_bits()));
        }
    }
    out
}

/// Determinism of the inference engine: the same seed and input give bit-identical outputs in
/// a second run, in a batch of one or of four (with other streams beside it, in any slot), and
/// with a workspace that served another batch size before.
#[test]
fn streaming_is_bit_identical_across_runs_and_batch_sizes() {
    let engine = sage_model::Engine::load(asset("models/sage-cpu64-v1.safetensors")).unwrap();
    let names = ["12_01", "02_04", "05_09", "135_09"];
    let clips: Vec<SparseFeatures> = names.iter().map(|n| features(n)).collect();
    let frames = 40;
    let alone = stream_bits(&engine, &[&clips[0]], &[10], frames);
    let again = stream_bits(&engine, &[&clips[0]], &[10], frames);
    assert_eq!(alone, again, "a second run differs");
    let all: Vec<&SparseFeatures> = clips.iter().collect();
    let four = stream_bits(&engine, &all, &[10, 11, 12, 13], frames);
    assert_eq!(alone[0], four[0], "batch 1 and batch 4 differ");
    let mut rev = all.clone();
    rev.reverse();
    let four_rev = stream_bits(&engine, &rev, &[13, 12, 11, 10], frames);
    assert_eq!(
        alone[0], four_rev[3],
        "the stream's slot in the batch matters"
    );
    // a different seed does change the output (the check above can fail)
    let other = stream_bits(&engine, &[&clips[0]], &[11], frames);
    assert_ne!(alone[0], other[0]);
}

/// The shipped regression baseline (`assets/models/regression-64-v1.safetensors`, `sage train
/// baseline` on the same CMU train split as v1) loads as the baseline kind, streams through the
/// same seam as SAGE, and stays as good as recorded on the held-out walk. It states no licence
/// of its own (the project's).
#[test]
fn shipped_baseline_loads_and_tracks_a_held_out_walk() {
    let (m, p) = baseline_walk("models/regression-64-v1.safetensors");
    assert_eq!(p, sage_model::io::Provenance::default());
    // `sage eval` of this file on the CMU test split gives 12_01 MPJPE 4.88 cm, Hand PE 2.92 cm
    // (v1: 6.33 / 3.32); a regression guard with margin
    assert!(m.mpjpe < 6.0 && m.hand_pe < 4.0, "{m:?}");
}

/// The non-commercial baseline (`regression-64-bandai2-nc-v1`: CMU + Bandai-Namco-2, the 4×
/// schedule of docs/data-scaling.md) says so in its metadata, with the attribution CC BY-NC 4.0
/// asks for, and tracks the held-out walk better than the CMU-only file.
#[test]
fn non_commercial_baseline_is_labelled_and_tracks_a_held_out_walk() {
    let (m, p) = baseline_walk("models/regression-64-bandai2-nc-v1.safetensors");
    assert_eq!(p.license.as_deref(), Some("CC-BY-NC-4.0"));
    assert!(p.non_commercial());
    let a = p.attribution.unwrap_or_default();
    assert!(
        a.contains(
            "Bandai-Namco-Research-Motiondataset-2 by Bandai Namco Research Inc., CC BY-NC 4.0"
        ) && a.contains("mocap.cs.cmu.edu"),
        "{a}"
    );
    assert!(
        p.training_data
            .unwrap_or_default()
            .contains("Bandai-Namco-2")
    );
    // `sage eval` on the CMU test split gives 12_01 MPJPE 3.52 cm, Hand PE 1.98 cm (the
    // CMU-only file: 4.88 / 2.92); a regression guard with margin that the CMU-only file fails
    assert!(m.mpjpe < 4.2 && m.hand_pe < 2.5, "{m:?}");
}

/// Streams the held-out walk through a shipped baseline file: its metrics and provenance.
fn baseline_walk(file: &str) -> (sage_motion::metrics::Metrics, sage_model::io::Provenance) {
    let path = asset(file);
    let bytes = std::fs::read(&path).unwrap();
    let engine = std::sync::Arc::new(sage_model::Engine::load_from_bytes(&bytes, file).unwrap());
    assert_eq!(engine.kind(), sage_model::io::WeightKind::Regression);
    assert!(!engine.has_refiner());
    let f = features("12_01");
    let mut est = sage_model::estimator::Estimator::with_engine(engine, 10);
    let pred: Vec<_> = (0..f.num_frames())
        .map(|t| {
            let p = est.push_features(f.frame(t).try_into().unwrap()).unwrap();
            assert!(p.rot6d.iter().all(|v| v.is_finite()));
            p.local_rotations
        })
        .collect();
    (
        walk_metrics(pred),
        sage_model::io::provenance(&bytes, file).unwrap(),
    )
}
