//! Rigs whose rest pose is not a standing body: a synthetic hierarchy shaped like
//! Bandai-Namco-2's (its joint names, 6 channels on every joint, every bone along its joint's
//! local X axis, Y up, centimetres) imports upright, with the SMPL joints where the source's are,
//! and passes the sanity check; a deliberately broken map or reference fails it with a reason.
//! No Bandai data is in the repository: the fixture is built here from SMPL motion.

use glam::{EulerRot, Quat, Vec3};
use sage_body::skeleton::PARENTS;
use sage_body::{NUM_JOINTS, Skeleton, bevy_to_model_pos, forward_kinematics};
use sage_motion::bvh::{Bvh, BvhJoint, Channel};
use sage_motion::clip::Clip;
use sage_motion::import::{FoundFile, ImportOptions, Imported, import_file};
use sage_motion::quirks::Quirks;
use sage_motion::reference::Reference;
use sage_motion::retarget::{RetargetOptions, Retargeter, measure_quality, retarget_bvh};
use sage_motion::sanity::{SanityLimits, check_clip, check_import};
use sage_motion::skeleton_map::{MapFile, detect};

/// Source joints: (Bandai name, SMPL joint it sits on; `None` for `joint_Root`, parent index).
const JOINTS: [(&str, Option<usize>, Option<usize>); 22] = [
    ("joint_Root", None, None),
    ("Hips", Some(0), Some(0)),
    ("Spine", Some(3), Some(1)),
    ("Chest", Some(9), Some(2)),
    ("Neck", Some(12), Some(3)),
    ("Head", Some(15), Some(4)),
    ("Shoulder_L", Some(13), Some(3)),
    ("UpperArm_L", Some(16), Some(6)),
    ("LowerArm_L", Some(18), Some(7)),
    ("Hand_L", Some(20), Some(8)),
    ("Shoulder_R", Some(14), Some(3)),
    ("UpperArm_R", Some(17), Some(10)),
    ("LowerArm_R", Some(19), Some(11)),
    ("Hand_R", Some(21), Some(12)),
    ("UpperLeg_L", Some(1), Some(1)),
    ("LowerLeg_L", Some(4), Some(14)),
    ("Foot_L", Some(7), Some(15)),
    ("Toes_L", Some(10), Some(16)),
    ("UpperLeg_R", Some(2), Some(1)),
    ("LowerLeg_R", Some(5), Some(18)),
    ("Foot_R", Some(8), Some(19)),
    ("Toes_R", Some(11), Some(20)),
];

/// The SMPL child a source joint's bone points to (the first source joint below it).
fn bone_child(i: usize) -> Option<usize> {
    JOINTS.iter().position(|j| j.2 == Some(i) && i != 0)
}

struct Fixture {
    bvh: Bvh,
    /// SMPL positions (model frame, metres) the source was made from, per frame.
    positions: Vec<[Vec3; NUM_JOINTS]>,
}

/// A Bandai-shaped BVH of `frames` frames at 30 fps made from a standing, swaying SMPL motion
/// that walks forward while turning: the file's joints have their bone along local ±X (right
/// side −X, like Bandai) and an arbitrary twist about it, so all rotations zero is no body.
fn bandai_like(frames: usize) -> Fixture {
    let s = Skeleton::smpl_mean();
    let rest = s.rest_positions();
    // SMPL motion (model frame, Z up): small sways, spine2 straight (the source has one joint
    // for spine2 and spine3).
    let locals: Vec<[Quat; NUM_JOINTS]> = (0..frames)
        .map(|t| {
            let a = t as f32 * 0.07;
            let mut r = [Quat::IDENTITY; NUM_JOINTS];
            for (j, q) in r.iter_mut().enumerate() {
                let k = j as f32;
                *q = Quat::from_euler(
                    EulerRot::XYZ,
                    0.12 * (a + k).sin(),
                    0.1 * (0.7 * a + k).cos(),
                    0.08 * (1.3 * a - k).sin(),
                );
            }
            // standing (SMPL's Y-up body in the Z-up model frame), turning
            r[0] = Quat::from_rotation_z(0.4 + 0.01 * t as f32) * sage_body::BEVY_TO_MODEL * r[0];
            // elbows and knees bend about their hinges, a lot, now and then
            let bend = 0.8 + 0.7 * (0.5 * a).sin();
            r[4] = Quat::from_rotation_x(bend * 0.6);
            r[5] = Quat::from_rotation_x(bend * 0.5);
            r[18] = Quat::from_rotation_y(-bend);
            r[19] = Quat::from_rotation_y(bend);
            r[6] = Quat::IDENTITY;
            // the arms hang turned inwards by 35° (a twist the standing assumption misses)
            for (j, sign) in [(16, 1.0), (17, -1.0)] {
                let bone = s.offsets[j + 2].normalize();
                r[j] *= Quat::from_axis_angle(bone, sign * 0.6);
            }
            r
        })
        .collect();
    let fk: Vec<_> = locals
        .iter()
        .enumerate()
        .map(|(t, l)| {
            let root = Vec3::new(0.01 * t as f32, 0.02 * t as f32, 0.93);
            forward_kinematics(&s, l, root)
        })
        .collect();
    // The file is Y up (model +Z → file +Y), in centimetres.
    // (a rotation of model-frame vectors, as the same rotation of file vectors)
    let m = sage_body::BEVY_TO_MODEL;
    let to_file_rot = |q: Quat| (m.conjugate() * q * m).normalize();
    let to_file = |p: Vec3| sage_body::model_to_bevy_pos(p) * 100.0;
    // Each source joint's frame at the SMPL rest pose: bone along ±X, some twist about it.
    let frame: Vec<Quat> = (0..JOINTS.len())
        .map(|i| {
            let Some(j) = JOINTS[i].1 else {
                return Quat::IDENTITY;
            };
            let axis = if JOINTS[i].0.ends_with("_R") {
                -Vec3::X
            } else {
                Vec3::X
            };
            let dir = match bone_child(i).and_then(|c| JOINTS[c].1) {
                Some(c) => rest[c] - rest[j],
                None => rest[j] - rest[PARENTS[j].expect("leaf")],
            };
            let dir = sage_body::model_to_bevy_pos(dir).normalize();
            (Quat::from_rotation_arc(axis, dir) * Quat::from_axis_angle(axis, 0.6 * i as f32))
                .normalize()
        })
        .collect();
    let joints: Vec<BvhJoint> = JOINTS
        .iter()
        .enumerate()
        .map(|(i, &(name, j, parent))| {
            let offset = match (j, parent.and_then(|p| JOINTS[p].1)) {
                (Some(j), Some(pj)) => {
                    frame[parent.expect("has parent")].conjugate() * to_file(rest[j] - rest[pj])
                }
                _ => Vec3::ZERO,
            };
            BvhJoint {
                name: name.to_string(),
                parent,
                offset,
                channels: vec![
                    Channel::Xposition,
                    Channel::Yposition,
                    Channel::Zposition,
                    Channel::Zrotation,
                    Channel::Xrotation,
                    Channel::Yrotation,
                ],
                first_channel: 0,
                end_site: (i > 0 && bone_child(i).is_none()).then_some(Vec3::ZERO),
                line: 0,
            }
        })
        .collect();
    let rots: Vec<Vec<Quat>> = fk
        .iter()
        .map(|f| {
            let global = |i: usize| match JOINTS[i].1 {
                Some(j) => to_file_rot(f.global_rotations[j]) * frame[i],
                None => Quat::IDENTITY,
            };
            (0..JOINTS.len())
                .map(|i| {
                    let p = JOINTS[i].2.map_or(Quat::IDENTITY, global);
                    (p.conjugate() * global(i)).normalize()
                })
                .collect()
        })
        .collect();
    let root: Vec<Vec3> = fk.iter().map(|f| to_file(f.positions[0])).collect();
    let bvh = Bvh::from_local_poses(joints, 1.0 / 30.0, &rots, &root);
    // through text and back, as a file would come
    let bvh = Bvh::parse(&bvh.to_text(), "dataset-2_walk_normal_001.bvh").unwrap();
    Fixture {
        bvh,
        positions: fk.iter().map(|f| f.positions).collect(),
    }
}

fn clip_positions(c: &Clip) -> Vec<[Vec3; NUM_JOINTS]> {
    c.fk(&Skeleton::smpl_mean())
        .iter()
        .map(|f| f.positions)
        .collect()
}

#[test]
fn the_fixture_is_what_it_claims() {
    let f = bandai_like(120);
    // every non-root bone lies along its joint's parent's local X axis (offsets (±l, 0, 0)) for
    // the main chains, and the rest pose is no body: the left leg points where the spine does
    let j = |n: &str| f.bvh.joint_index(n).unwrap();
    for n in [
        "Spine",
        "Neck",
        "LowerLeg_L",
        "Foot_R",
        "LowerArm_L",
        "Hand_R",
    ] {
        let o = f.bvh.joints[j(n)].offset;
        assert!(
            o.y.abs() < 1e-3 && o.z.abs() < 1e-3 && o.x.abs() > 5.0,
            "{n}: {o}"
        );
    }
    assert!(f.bvh.joints.iter().all(|j| j.channels.len() == 6));
    let (_, rest) = f.bvh.global_pose(None);
    let leg = rest[j("LowerLeg_L")] - rest[j("UpperLeg_L")];
    let spine = rest[j("Chest")] - rest[j("Spine")];
    assert!(leg.normalize().dot(spine.normalize()) > 0.99);
    // and the source's world positions are the SMPL motion's (Y up, cm)
    let (_, p) = f.bvh.global_pose(Some(50));
    for (i, joint) in JOINTS.iter().enumerate() {
        if let Some(sj) = joint.1 {
            let err = (bevy_to_model_pos(p[j(joint.0)]) / 100.0 - f.positions[50][sj]).length();
            assert!(err < 1e-3, "{} {err} {i}", joint.0);
        }
    }
}

#[test]
fn a_bones_along_x_rig_imports_upright_where_the_source_is() {
    let f = bandai_like(240);
    let map = detect(&f.bvh).unwrap();
    assert_eq!(map.convention, "humanoid");
    // the rest pose, read as the body, lies or folds: the sanity check says so
    let (lying, r) = retarget_bvh(
        &f.bvh,
        map.clone(),
        "rest",
        "s",
        "mem",
        &RetargetOptions {
            reference: Reference::Rest,
            ..Default::default()
        },
    )
    .unwrap();
    let why = check_import(&lying, &r, &f.bvh, false, &SanityLimits::default())
        .expect_err("the rest pose of this rig is not a body")
        .join(" | ");
    assert!(!why.is_empty());
    // the default picks a standing frame and the body comes out upright
    let (clip, r) = retarget_bvh(&f.bvh, map, "auto", "s", "mem", &Default::default()).unwrap();
    let frame = r.reference.frame.expect("aligned from a frame");

    assert!(
        r.reference.why.contains("not a standing body"),
        "{}",
        r.reference
    );
    assert!(frame < 240);
    assert_eq!(clip.fps, 60.0);
    // every SMPL joint is where the source put it: compare at the source frames (every other
    // 60 fps frame), same skeleton, so within millimetres
    let got = clip_positions(&clip);
    let mut worst = 0.0f32;
    for (t, want) in f.positions.iter().enumerate() {
        let Some(g) = got.get(2 * t) else { break };
        for j in 0..NUM_JOINTS {
            worst = worst.max((g[j] - want[j]).length());
        }
    }
    assert!(worst < 0.01, "worst joint error {worst} m");
    assert_eq!(
        check_import(&clip, &r, &f.bvh, false, &SanityLimits::default()),
        Ok(())
    );
    // bones follow the source frame by frame, leaves keep the constant alignment
    let q = measure_quality(&r, &f.bvh, 0, 3);
    for ((a, b), v) in &q.bones {
        let m = v.iter().map(|s| s.aligned).fold(0.0f32, f32::max);
        assert!(m < 3.0, "bone {a}->{b}: {m}°");
    }
    for (j, v) in &q.leaf_errors {
        assert!(v.iter().all(|e| *e < 0.5), "leaf {j}");
    }
    // the elbows bend about SMPL's elbow hinge after the calibration, where the standing
    // assumption alone misses the arms' inward turn; the knees are right by that assumption
    let hinge = |q: &sage_motion::retarget::RetargetQuality, j: usize| {
        let v = &q.hinge_errors.iter().find(|h| h.0 == j).unwrap().1;
        assert!(v.len() > 20, "joint {j} bends in only {} frames", v.len());
        let mut v = v.clone();
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    let raw = Retargeter::uncalibrated(
        &f.bvh,
        detect(&f.bvh).unwrap(),
        Skeleton::smpl_mean(),
        Reference::Auto,
    )
    .unwrap();
    let q0 = measure_quality(&raw, &f.bvh, 0, 3);
    for j in [4, 5] {
        assert!(hinge(&q, j) < 8.0, "knee {j}: {}°", hinge(&q, j));
    }
    for j in [18, 19] {
        assert!(hinge(&q, j) < 1.0, "elbow {j}: {}°", hinge(&q, j));
        assert!(
            hinge(&q0, j) > 20.0,
            "uncalibrated elbow {j}: {}°",
            hinge(&q0, j)
        );
    }
    assert_eq!(r.hinge_twists.len(), 4, "{:?}", r.hinge_twists);
}

#[test]
fn a_named_reference_frame_and_a_bad_one() {
    let f = bandai_like(90);
    let map = detect(&f.bvh).unwrap();
    let r = Retargeter::with_reference(
        &f.bvh,
        map.clone(),
        Skeleton::smpl_mean(),
        Reference::Frame(5),
    )
    .unwrap();
    assert_eq!(r.reference.frame, Some(5));
    let e = Retargeter::with_reference(&f.bvh, map, Skeleton::smpl_mean(), Reference::Frame(90))
        .unwrap_err()
        .to_string();
    assert!(e.contains("past the file's 90 frames"), "{e}");
}

#[test]
fn a_wrong_map_fails_the_sanity_check_with_the_reason() {
    let f = bandai_like(120);
    let dir = std::env::temp_dir().join(format!("sage_any_rig_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("dataset-2_walk_normal_001.bvh");
    std::fs::write(&path, f.bvh.to_text()).unwrap();
    let file = FoundFile {
        path: path.clone(),
        relative: "dataset-2_walk_normal_001.bvh".into(),
    };
    // detection: imported, from a frame, and it passes
    let Imported::Clip(ok) = import_file(&file, &ImportOptions::default()).unwrap() else {
        panic!("not a clip")
    };
    assert!(ok.problems.is_empty(), "{:?}", ok.problems);
    assert!(ok.reference.starts_with("frame "), "{}", ok.reference);
    // a map file with the left elbow and wrist swapped
    let mut joints = std::collections::BTreeMap::new();
    for (smpl, src) in [
        ("pelvis", "Hips"),
        ("spine1", "Spine"),
        ("spine3", "Chest"),
        ("neck", "Neck"),
        ("head", "Head"),
        ("left_collar", "Shoulder_L"),
        ("right_collar", "Shoulder_R"),
        ("left_shoulder", "UpperArm_L"),
        ("right_shoulder", "UpperArm_R"),
        ("left_elbow", "Hand_L"),
        ("left_wrist", "LowerArm_L"),
        ("right_elbow", "LowerArm_R"),
        ("right_wrist", "Hand_R"),
        ("left_hip", "UpperLeg_L"),
        ("right_hip", "UpperLeg_R"),
        ("left_knee", "LowerLeg_L"),
        ("right_knee", "LowerLeg_R"),
        ("left_ankle", "Foot_L"),
        ("right_ankle", "Foot_R"),
        ("left_foot", "Toes_L"),
        ("right_foot", "Toes_R"),
    ] {
        joints.insert(smpl.to_string(), src.to_string());
    }
    let map = MapFile {
        name: Some("swapped".into()),
        joints,
        reference: None,
    };
    let opts = ImportOptions {
        map: Some(map),
        ..Default::default()
    };
    let Imported::Clip(bad) = import_file(&file, &opts).unwrap() else {
        panic!("not a clip")
    };
    let why = bad.problems.join(" | ");
    assert!(
        why.contains("left_shoulder→left_elbow") && why.contains("is the map right?"),
        "{why}"
    );
    // a quirks row that forces the rest pose: the lying body is caught
    let quirks = Quirks::from_toml(
        "[[quirk]]\nfiles = \"*.bvh\"\nreference = \"rest\"\nreason = \"test\"\n",
        "test",
    )
    .unwrap();
    let opts = ImportOptions {
        quirks,
        ..Default::default()
    };
    let Imported::Clip(rest) = import_file(&file, &opts).unwrap() else {
        panic!("not a clip")
    };
    assert_eq!(rest.reference, "rest pose (as asked)");
    assert!(!rest.problems.is_empty());
    assert!(check_clip(&rest.clip, false, &SanityLimits::default()).is_err());
    std::fs::remove_dir_all(&dir).ok();
}
