//! Retarget to SMPL-22: an exact synthetic round trip, real CMU clips, quirks.

use glam::{EulerRot, Quat, Vec3};
use sage_body::{NUM_JOINTS, Skeleton, rotation::angle_between};
use sage_motion::bvh::{Bvh, BvhJoint, Channel};
use sage_motion::import::{FoundFile, ImportOptions, Imported, import_file};
use sage_motion::quirks::Quirks;
use sage_motion::retarget::{RetargetOptions, Retargeter, measure_quality, retarget_bvh};
use sage_motion::skeleton_map::detect;

/// The Unity humanoid names the exporter writes (the importer's `humanoid` convention).
const NAMES: [&str; NUM_JOINTS] = sage_motion::export::BVH_JOINT_NAMES;

/// An SMPL-topology BVH in centimetres (Y up) with the SMPL mean offsets, driven by known local
/// rotations: retargeting must give those rotations back.
fn smpl_as_bvh(frames: usize) -> (Bvh, Vec<Vec<Quat>>, Vec<Vec3>) {
    let s = Skeleton::smpl_mean();
    let order = [Channel::Zrotation, Channel::Xrotation, Channel::Yrotation];
    let joints: Vec<BvhJoint> = (0..NUM_JOINTS)
        .map(|j| BvhJoint {
            name: NAMES[j].to_string(),
            parent: sage_body::skeleton::PARENTS[j],
            offset: s.offsets[j] * 100.0,
            channels: if j == 0 {
                [Channel::Xposition, Channel::Yposition, Channel::Zposition]
                    .into_iter()
                    .chain(order)
                    .collect()
            } else {
                order.to_vec()
            },
            first_channel: 0,
            end_site: None,
            line: 0,
        })
        .collect();
    let rots: Vec<Vec<Quat>> = (0..frames)
        .map(|t| {
            let a = t as f32 * 0.05;
            (0..NUM_JOINTS)
                .map(|j| {
                    let k = j as f32;
                    Quat::from_euler(
                        EulerRot::XYZ,
                        0.4 * (a + k).sin(),
                        0.3 * (0.7 * a + k).cos(),
                        0.2 * (1.3 * a - k).sin(),
                    )
                })
                .collect()
        })
        .collect();
    let root: Vec<Vec3> = (0..frames)
        .map(|t| Vec3::new(10.0 * t as f32, 95.0, -3.0 * t as f32))
        .collect();
    // joints in depth-first order as a file would have them: parents already precede children
    (
        Bvh::from_local_poses(joints, 1.0 / 120.0, &rots, &root),
        rots,
        root,
    )
}

#[test]
fn smpl_shaped_source_round_trips_exactly() {
    let (bvh, rots, root) = smpl_as_bvh(40);
    // written depth-first and re-read: joint indices change, names (and the map) do not
    let bvh = Bvh::parse(&bvh.to_text(), "synthetic.bvh").unwrap();
    let map = detect(&bvh).unwrap();
    assert_eq!(map.convention, "humanoid");
    let r = Retargeter::new(&bvh, map, Skeleton::smpl_mean()).unwrap();
    assert!(
        (r.scale - 0.01).abs() < 1e-5,
        "cm → m by leg ratio: {}",
        r.scale
    );
    let (local, trans) = r.retarget_frames(&bvh, 0);
    let w = sage_body::BEVY_TO_MODEL;
    for t in 0..40 {
        assert!(
            angle_between(local[t][0], w * rots[t][0]) < 2e-3,
            "root t{t}"
        );
        for j in 1..NUM_JOINTS {
            assert!(
                angle_between(local[t][j], rots[t][j]) < 2e-3,
                "t{t} joint {j}: {}",
                angle_between(local[t][j], rots[t][j])
            );
        }
        assert!(
            trans[t].distance(sage_body::bevy_to_model_pos(root[t] * 0.01)) < 1e-4,
            "root position t{t}"
        );
    }
    // the whole clip through retarget_bvh: 120 → 60 fps
    let (clip, _) = retarget_bvh(
        &bvh,
        detect(&bvh).unwrap(),
        "syn",
        "s",
        "mem",
        &RetargetOptions::default(),
    )
    .unwrap();
    assert_eq!(clip.fps, 60.0);
    assert_eq!(clip.num_frames(), 20);
    assert!(angle_between(clip.local_rotations[5][16], rots[10][16]) < 2e-3);
}

/// Found by the long fuzz run: a corrupt `Frame Time` (1e9 s) made the 60 fps resampling ask
/// for terabytes. The import refuses a clip over 24 h and says why.
#[test]
fn an_absurd_frame_time_is_refused_before_resampling() {
    let (bvh, _, _) = smpl_as_bvh(40);
    let text = bvh.to_text().replace(
        &format!("Frame Time: {:.8}", bvh.frame_time),
        "Frame Time: 1000000000",
    );
    let bvh = Bvh::parse(&text, "slow.bvh").unwrap();
    assert_eq!(bvh.frame_time, 1e9);
    let e = retarget_bvh(
        &bvh,
        detect(&bvh).unwrap(),
        "syn",
        "s",
        "mem",
        &RetargetOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("frame time looks wrong"), "{e}");
}

#[test]
fn a_pose_source_keeps_bone_directions_and_twist() {
    // Same motion, but the source's arms rest 40° down (an A-pose) and its hands have their own
    // rest frame: bone directions must still match frame by frame.
    let (bvh, _, _) = smpl_as_bvh(30);
    let mut joints = bvh.joints.clone();
    let down = |side: f32| Quat::from_rotation_z(side * -40f32.to_radians());
    for (j, side) in [(18usize, 1.0f32), (19, -1.0), (20, 1.0), (21, -1.0)] {
        joints[j].offset = down(side) * joints[j].offset;
    }
    let rots: Vec<Vec<Quat>> = (0..30)
        .map(|t| {
            (0..NUM_JOINTS)
                .map(|j| Quat::from_rotation_y(0.02 * t as f32 * (j % 5) as f32))
                .collect()
        })
        .collect();
    let root: Vec<Vec3> = (0..30).map(|_| Vec3::new(0.0, 95.0, 0.0)).collect();
    let a_pose = Bvh::parse(
        &Bvh::from_local_poses(joints, 1.0 / 60.0, &rots, &root).to_text(),
        "apose.bvh",
    )
    .unwrap();
    let r = Retargeter::new(&a_pose, detect(&a_pose).unwrap(), Skeleton::smpl_mean()).unwrap();
    let q = measure_quality(&r, &a_pose, 0, 1);
    for ((a, b), v) in &q.bones {
        for s in v {
            assert!(s.aligned < 0.1, "bone {a}->{b}: {s:?}");
        }
    }
    for (j, v) in &q.leaf_errors {
        assert!(v.iter().all(|e| *e < 0.1), "leaf {j}");
    }
}

/// The CMU clips shipped in `assets/clips` (paths relative to it).
const SHIPPED_CLIPS: [&str; 4] = [
    "mb_subjects01-09/07/07_09.bvh",
    "daz_subjects10-16/13/13_11.bvh",
    "daz_subjects10-16/16/16_01.bvh",
    "daz_subjects60-61-94-135/60/60_09.bvh",
];

fn clips_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/clips")
}

fn quirks() -> Quirks {
    Quirks::from_path(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/quirks.toml"),
    )
    .unwrap()
}

#[test]
fn shipped_cmu_clips_meet_the_quality_targets() {
    let q = quirks();
    for rel in SHIPPED_CLIPS {
        let bvh = Bvh::from_path(clips_dir().join(rel)).unwrap();
        let r = Retargeter::new(&bvh, detect(&bvh).unwrap(), Skeleton::smpl_mean()).unwrap();
        let quality = measure_quality(&r, &bvh, q.for_file(rel).drop_first_frames, 1);
        assert!(
            quality.bones.len() >= 17,
            "{rel}: {} bones measured",
            quality.bones.len()
        );
        for ((a, b), v) in &quality.bones {
            let mut al: Vec<f32> = v.iter().map(|s| s.aligned).collect();
            al.sort_by(f32::total_cmp);
            let med = al[al.len() / 2];
            let p95 = al[(al.len() - 1) * 95 / 100];
            assert!(
                med < 2.0 && p95 < 8.0,
                "{rel} bone {a}->{b}: median {med}, p95 {p95}"
            );
        }
        for (j, v) in &quality.leaf_errors {
            assert!(v.iter().all(|e| *e < 1.0), "{rel} leaf {j}");
        }
    }
}

#[test]
fn quirks_fix_frame_rate_and_drop_the_tpose() {
    let opts = ImportOptions {
        quirks: quirks(),
        ..Default::default()
    };
    let file = |rel: &str| FoundFile {
        path: clips_dir().join(rel),
        relative: rel.to_string(),
    };
    // 16_01: header says 30 fps; the table says 120 → 322 frames become 161 at 60 fps
    let Imported::Clip(i) = import_file(&file("daz_subjects10-16/16/16_01.bvh"), &opts).unwrap()
    else {
        panic!("not a clip")
    };
    let (c, conv, reasons) = (&i.clip, &i.convention, &i.quirks);
    assert_eq!(
        (c.num_frames(), c.fps, conv.as_str()),
        (161, 60.0, "cmu-asf")
    );
    assert!(!reasons.is_empty());
    // 07_09: 307 frames at 120 fps, the first (a synthetic T-pose) dropped → 306 → 153 at 60 fps
    let Imported::Clip(i) = import_file(&file("mb_subjects01-09/07/07_09.bvh"), &opts).unwrap()
    else {
        panic!("not a clip")
    };
    let c = &i.clip;
    assert_eq!(c.num_frames(), 153);
    assert_eq!(c.name, "07_09");
    assert_eq!(c.subject, "07");
    // feet on the floor: the retargeted clip's lowest foot joint is near z = 0 (the source's floor)
    let fk = c.fk(&Skeleton::smpl_mean());
    let lowest = fk
        .iter()
        .map(|f| f.positions[10].z.min(f.positions[11].z))
        .fold(f32::INFINITY, f32::min);
    assert!(
        (-0.05..0.08).contains(&lowest),
        "lowest foot joint at {lowest} m"
    );
}

/// The import sanity check: the shipped CMU clips and an upright synthetic source pass; the same
/// source recorded Z-up (the importer reads every file as Y-up) comes out lying and fails, with
/// the reasons named.
#[test]
fn the_sanity_check_passes_upright_imports_and_fails_a_misread_one() {
    use sage_motion::sanity::{SanityLimits, check_clip};
    let q = quirks();
    for rel in SHIPPED_CLIPS {
        let f = FoundFile {
            path: clips_dir().join(rel),
            relative: rel.into(),
        };
        let opts = ImportOptions {
            quirks: q.clone(),
            ..Default::default()
        };
        let Ok(Imported::Clip(i)) = import_file(&f, &opts) else {
            panic!("{rel} did not import");
        };
        assert_eq!(
            check_clip(&i.clip, false, &SanityLimits::default()),
            Ok(()),
            "{rel}"
        );
        assert!(i.problems.is_empty(), "{rel}: {:?}", i.problems);
        assert_eq!(i.reference, "rest pose", "{rel}");
    }
    let (bvh, mut rots, mut root) = smpl_as_bvh(600);
    // calm the synthetic motion (its root swings ±0.4 rad per axis) to a standing sway
    for r in rots.iter_mut() {
        for q in r.iter_mut() {
            *q = Quat::IDENTITY.slerp(*q, 0.3);
        }
    }
    let upright = Bvh::from_local_poses(bvh.joints.clone(), 1.0 / 120.0, &rots, &root);
    let ropts = RetargetOptions::default();
    let (clip, _) = retarget_bvh(
        &upright,
        detect(&upright).unwrap(),
        "up",
        "s",
        "mem",
        &ropts,
    )
    .unwrap();
    assert_eq!(check_clip(&clip, false, &SanityLimits::default()), Ok(()));
    // the same motion in a Z-up file: the whole body turned +90° about X
    let zup = Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
    for (r, t) in rots.iter_mut().zip(root.iter_mut()) {
        r[0] = zup * r[0];
        *t = zup * *t;
    }
    let misread = Bvh::from_local_poses(bvh.joints.clone(), 1.0 / 120.0, &rots, &root);
    let (clip, _) = retarget_bvh(
        &misread,
        detect(&misread).unwrap(),
        "zup",
        "s",
        "mem",
        &ropts,
    )
    .unwrap();
    let why = check_clip(&clip, false, &SanityLimits::default())
        .expect_err("a lying import must fail")
        .join(" | ");
    assert!(why.contains("above the pelvis on only"), "{why}");
    assert!(why.contains("lying"), "{why}");
}
