//! BVH export round trip: a clip written as an SMPL-22 BVH and imported again (`sage data
//! prepare`'s import) gives the same rotations within 1e-4 rad and the same root within 0.1 mm.

use sage_body::rotation::angle_between;
use sage_body::{NUM_JOINTS, Skeleton};
use sage_motion::export::clip_to_bvh_text;
use sage_motion::import::{FoundFile, ImportOptions, Imported, import_file};
use sage_motion::recording::Recording;

fn shipped_clip(name: &str) -> sage_motion::clip::Clip {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/recordings")
        .join(format!("{name}.sagerec"));
    Recording::from_path(path)
        .unwrap()
        .ground_truth_clip(60.0)
        .unwrap()
}

#[test]
fn a_clip_written_as_bvh_imports_back_to_the_same_rotations() {
    for name in ["12_01", "60_09"] {
        let clip = shipped_clip(name);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(format!("{name}.bvh"));
        std::fs::write(&path, clip_to_bvh_text(&clip, &Skeleton::smpl_mean())).unwrap();
        let found = FoundFile {
            path: path.clone(),
            relative: format!("{name}.bvh"),
        };
        let Imported::Clip(back) = import_file(&found, &ImportOptions::default()).unwrap() else {
            panic!("skipped");
        };
        assert_eq!(back.convention, "humanoid");
        assert!(back.problems.is_empty(), "{:?}", back.problems);
        let back = back.clip;
        assert_eq!(back.num_frames(), clip.num_frames(), "{name}");
        let (mut worst_rot, mut worst_root) = (0.0f32, 0.0f32);
        for t in 0..clip.num_frames() {
            for j in 0..NUM_JOINTS {
                worst_rot = worst_rot.max(angle_between(
                    back.local_rotations[t][j],
                    clip.local_rotations[t][j],
                ));
            }
            worst_root =
                worst_root.max(back.root_translation[t].distance(clip.root_translation[t]));
        }
        println!(
            "{name}: {} frames, worst rotation {worst_rot:.2e} rad, root {worst_root:.2e} m",
            clip.num_frames()
        );
        assert!(worst_rot <= 1e-4, "{name}: rotation off by {worst_rot}");
        assert!(worst_root <= 1e-4, "{name}: root off by {worst_root}");
    }
}

/// `Recording::tracker_frames` (what `sage infer --recording` feeds the model): a device-pose
/// recording (OpenXR view and grips) gives the same joint poses as the joint recording it was
/// made from.
#[test]
fn a_device_recording_resamples_to_the_joint_poses_it_came_from() {
    use sage_motion::recording::{Pose, PoseKind, openxr_offset};
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/recordings/12_01.sagerec");
    let joint = Recording::from_path(path).unwrap();
    assert_eq!(joint.header.pose_kind, PoseKind::Joint);
    let mut device = joint.clone();
    device.header.pose_kind = PoseKind::Device;
    for f in &mut device.frames {
        for (k, p) in f.poses.iter_mut().enumerate() {
            let o = openxr_offset(k);
            let rotation = (p.rotation * o.rotation.inverse()).normalize();
            *p = Pose {
                position: p.position - rotation * o.position,
                rotation,
            };
        }
    }
    let a = joint.tracker_frames(60.0).unwrap();
    let b = device.tracker_frames(60.0).unwrap();
    assert_eq!(a.len(), b.len());
    assert!(a.len() >= joint.frames.len() - 1);
    for (x, y) in a.iter().zip(&b) {
        for k in 0..3 {
            assert!(x.positions[k].distance(y.positions[k]) < 1e-5);
            assert!(angle_between(x.rotations[k], y.rotations[k]) < 1e-4);
        }
    }
    // and an offset that is not undone shows (the check can fail)
    device.header.pose_kind = PoseKind::Joint;
    let c = device.tracker_frames(60.0).unwrap();
    assert!(a[0].positions[0].distance(c[0].positions[0]) > 0.05);
}
