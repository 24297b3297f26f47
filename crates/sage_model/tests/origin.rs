//! A moved tracking origin (teleport, snap turn) announced to the stream leaves the shipped
//! model's estimate exactly as if nothing had moved; unannounced, it is a velocity spike.

use glam::{Quat, Vec3};
use sage_model::{Engine, Estimator};
use sage_motion::features::TrackerFrame;
use sage_motion::recording::Recording;
use std::sync::Arc;

fn frames() -> Vec<TrackerFrame> {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/recordings/12_01.sagerec");
    let rec = Recording::from_path(p).unwrap();
    let clip = rec.ground_truth_clip(60.0).unwrap();
    sage_motion::features::tracker_frames(&clip, &sage_body::Skeleton::smpl_mean())
        .into_iter()
        .take(90)
        .collect()
}

/// The angle between two rotations, accurate near zero (`angle_between` goes through acos).
fn angle(a: Quat, b: Quat) -> f32 {
    2.0 * (a.conjugate() * b).xyz().length().min(1.0).asin()
}

fn engine() -> Arc<Engine> {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/models/sage-cpu64-v1.safetensors");
    Arc::new(Engine::load(p).unwrap())
}

#[test]
fn an_announced_move_changes_nothing_and_an_unannounced_one_does() {
    let f = frames();
    let e = engine();
    // a snap turn of 90° about the vertical (model Z) and a 3 m teleport, at frame 45
    let (rot, trans) = (
        Quat::from_rotation_z(std::f32::consts::FRAC_PI_2),
        Vec3::new(3.0, -2.0, 0.0),
    );
    let at = 45;
    let run = |announce: bool, moved: bool| -> Vec<[Quat; 22]> {
        let mut est = Estimator::with_engine(e.clone(), 5);
        let mut out = Vec::new();
        for (i, fr) in f.iter().enumerate() {
            let fr = if moved && i >= at {
                fr.moved(rot, trans)
            } else {
                *fr
            };
            if announce && i == at {
                est.state.move_origin(rot, trans);
            }
            out.push(est.push(&fr).unwrap().local_rotations);
        }
        out
    };
    let still = run(false, false);
    let told = run(true, true);
    let untold = run(false, true);
    let (mut worst_told, mut worst_untold) = (0.0f32, 0.0f32);
    for i in at..f.len() {
        for j in 1..22 {
            worst_told = worst_told.max(angle(still[i][j], told[i][j]));
            worst_untold = worst_untold.max(angle(still[i][j], untold[i][j]));
        }
        // the root turns with the origin
        let root = angle(rot * still[i][0], told[i][0]);
        assert!(root < 1e-3, "frame {i}: root {root}");
    }
    println!("announced: worst joint {worst_told} rad; unannounced: {worst_untold} rad");
    assert!(
        worst_told < 1e-3,
        "announced move changed the pose by {worst_told} rad"
    );
    assert!(
        worst_untold > 0.1,
        "an unannounced 3 m jump should disturb the pose"
    );
}
