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
    // 12_01 (walk) is a test-split clip; its recording carries the ground truth
    let rec = Recording::from_path(asset("recordings/12_01.sagerec")).unwrap();
    let gt = rec.ground_truth_clip(60.0).unwrap();
    let s = Skeleton::smpl_mean();
    let f = SparseFeatures::from_clip(&gt, &s);
    let poses = sage_model::estimate_clip(&model, &f, 10, 128, true).unwrap();
    assert!(poses.iter().all(|p| p.rot6d.iter().all(|v| v.is_finite())));
    let pred: Vec<_> = poses.iter().map(|p| p.local_rotations).collect();
    let m = evaluate_sequence(
        &s,
        &pred,
        &gt.local_rotations[1..],
        &gt.root_translation[1..],
        60.0,
    );
    println!("12_01: {m:?}");
    // measured when v1 was made: MPJPE 6.33 cm, Hand PE 3.32 cm (v0: 7.81 / 5.45); a regression
    // guard with margin
    assert!(m.mpjpe < 8.0 && m.hand_pe < 5.0, "{m:?}");
}
