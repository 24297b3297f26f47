//! Every test character (assets/characters, CC0) bound and driven over a recording: mapped bones
//! point where the SMPL pose's bones point, the wrists meet their trackers after the solve, no
//! joint goes below the ground, nothing is NaN.

use glam::{Quat, Vec3};
use sage_body::NUM_JOINTS;
use sage_character::{CharacterRig, CharacterSource, Facing};
use std::path::PathBuf;

mod common;
use common::{assets, drive, recording};

fn character(name: &str) -> PathBuf {
    let a = assets().join("characters");
    match name {
        "kaykit" => a.join("kaykit-mannequin/manny_med_mod.gltf"),
        "robot" => a.join("robot-expressive/RobotExpressive.glb"),
        "male" => a.join("male-base-mesh/male_base_mesh.glb"),
        "vrm" => a.join("vrm0-sphere-fixture/sphere.vrm"),
        "mannequin" => assets().join("mannequin/wooden_mannequin.glb"),
        _ => unreachable!(),
    }
}

fn check(name: &str, facing: Facing) -> CharacterRig {
    let rig =
        CharacterRig::from_path(character(name), None).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(rig.facing, facing, "{name} faces {:?}", rig.facing);
    let r = drive(&rig, &recording());
    println!(
        "{name}: {} via {}, faces {:?}, arms {:.0}° below horizontal, {} frames: worst bone direction {:.3}° ({:?}), wrists on their trackers (≤ 1 mm) {:.1} % of the time, worst {:.1} mm, the solved skeleton's worst {:.1} mm, largest stretch {:.3}, lowest joint {:.4} m",
        rig.source.origin,
        rig.map.convention,
        rig.facing,
        rig.arm_angle,
        r.frames,
        r.worst_dir_deg,
        r.worst_pair,
        100.0 * r.wrists_on as f32 / (2 * r.frames) as f32,
        r.worst_wrist_mm,
        r.worst_follow_mm,
        r.max_stretch,
        r.lowest_joint
    );
    assert!(r.frames > 100);
    assert!(
        r.worst_dir_deg <= 2.0,
        "{name}: a bone {:.2}° off the SMPL pose's",
        r.worst_dir_deg
    );
    assert!(
        r.worst_wrist_mm <= 1.0,
        "{name}: a wrist {:.2} mm off its tracker",
        r.worst_wrist_mm
    );
    assert!(
        r.lowest_joint >= -0.001,
        "{name}: a joint {:.3} m below the ground",
        r.lowest_joint
    );
    rig
}

#[test]
fn kaykit_mannequin() {
    let rig = check("kaykit", Facing::PosZ);
    assert_eq!(rig.map.convention, "humanoid");
    // the wrist joint, not the extra hand joint below it; no neck, no collars
    assert_eq!(
        rig.source.joints[rig.map.bones[20].unwrap()].name,
        "wrist.l"
    );
    assert!(rig.missing[12] && rig.missing[13] && rig.missing[14]);
    assert!(rig.arm_angle.abs() < 5.0);
}

/// The mesh the pelvis bone carries (the vertices skinned mostly to it) hangs from the pelvis
/// joint the way it does in the bind pose when the character takes SMPL's rest pose: the
/// hips and, for RobotExpressive, the whole torso stay the right way up. Before the pelvis was
/// kept for layouts unlike SMPL's, the robot's torso centroid turned 120° about its pelvis.
#[test]
fn the_pelvis_mesh_stays_the_right_way_up() {
    for name in ["robot", "kaykit", "male", "vrm", "mannequin"] {
        let rig = CharacterRig::from_path(character(name), None).unwrap();
        let k = rig.map.bones[0].unwrap();
        let on_pelvis: Vec<Vec3> = rig
            .source
            .vertices
            .iter()
            .filter(|v| v.joint == k)
            .map(|v| v.position)
            .collect();
        if on_pelvis.is_empty() {
            println!("{name}: no vertex on the pelvis bone");
            continue;
        }
        let pose = rig.pose(&[Quat::IDENTITY; NUM_JOINTS], Vec3::ZERO, None);
        let bind = rig.source.joints[k].bind;
        let posed =
            glam::Affine3A::from_rotation_translation(pose.global_rotations[k], pose.positions[k])
                * glam::Affine3A::from_scale(Vec3::splat(bind.matrix3.x_axis.length()))
                * bind.inverse();
        let centre = on_pelvis.iter().copied().sum::<Vec3>() / on_pelvis.len() as f32;
        let before = centre - Vec3::from(bind.translation);
        let after = posed.transform_point3(centre) - pose.positions[k];
        let deg = before.angle_between(after).to_degrees();
        println!(
            "{name}: {} vertices on the pelvis bone, their centre turned {deg:.1}° about it (pelvis kept: {})",
            on_pelvis.len(),
            rig.pelvis_kept
        );
        assert!(deg < 30.0, "{name}: the pelvis mesh turned {deg:.1}°");
        assert_eq!(rig.pelvis_kept, name == "robot", "{name}");
    }
}

#[test]
fn robot_expressive() {
    let rig = check("robot", Facing::PosZ);
    // the legs hang from Body, the parent of Hips; the IK feet hang from the root
    assert_eq!(rig.source.joints[rig.map.bones[0].unwrap()].name, "Body");
    assert!(rig.map.detached[7] && rig.map.detached[8]);
    assert!(rig.weights_need_normalising);
    // the reference comes from the inverse bind matrices (a T-pose), not the node rest (arms down)
    assert!(rig.arm_angle.abs() < 10.0, "arms {}°", rig.arm_angle);
    for helper in ["PoleTarget.L", "PoleTarget.R", "Bone"] {
        let k = rig.source.joint_named(helper).unwrap();
        assert!(!rig.map.bones.contains(&Some(k)), "{helper} mapped");
    }
}

#[test]
fn male_base_mesh_rigify_a_pose() {
    let rig = check("male", Facing::PosX);
    assert_eq!(rig.map.convention, "rigify");
    assert!(
        rig.arm_angle > 40.0 && rig.arm_angle < 70.0,
        "A-pose: {}°",
        rig.arm_angle
    );
}

#[test]
fn vrm0_fixture() {
    let rig = check("vrm", Facing::NegZ);
    assert_eq!(rig.map.convention, "vrm0");
    assert!(
        rig.map.bones.iter().all(Option::is_some),
        "all 22 bones found"
    );
}

#[test]
fn the_wooden_mannequin_through_the_generic_path() {
    let rig = check("mannequin", Facing::PosZ);
    assert_eq!(rig.map.convention, "smpl");
    assert!(rig.map.bones.iter().all(Option::is_some));
}

/// The KayKit file with its bones renamed.
fn renamed(renames: &[(&str, &str)]) -> Result<CharacterRig, sage_character::BindError> {
    let path = character("kaykit");
    let mut j: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    for n in j["nodes"].as_array_mut().unwrap() {
        if let Some(name) = n["name"].as_str()
            && let Some((_, to)) = renames.iter().find(|(from, _)| *from == name)
        {
            n["name"] = serde_json::Value::String((*to).to_string());
        }
    }
    let bytes = serde_json::to_vec(&j).unwrap();
    let src = CharacterSource::from_slice(&bytes, "renamed kaykit", path.parent())?;
    CharacterRig::bind(src, None)
}

#[test]
fn mixamo_names_are_detected() {
    let m = |s: &str| format!("mixamorig:{s}");
    let names: Vec<(&str, String)> = vec![
        ("hips", m("Hips")),
        ("spine", m("Spine")),
        ("chest", m("Spine2")),
        ("head", m("Head")),
        ("upperleg.l", m("LeftUpLeg")),
        ("upperleg.r", m("RightUpLeg")),
        ("lowerleg.l", m("LeftLeg")),
        ("lowerleg.r", m("RightLeg")),
        ("foot.l", m("LeftFoot")),
        ("foot.r", m("RightFoot")),
        ("toes.l", m("LeftToeBase")),
        ("toes.r", m("RightToeBase")),
        ("upperarm.l", m("LeftArm")),
        ("upperarm.r", m("RightArm")),
        ("lowerarm.l", m("LeftForeArm")),
        ("lowerarm.r", m("RightForeArm")),
        ("wrist.l", m("LeftHand")),
        ("wrist.r", m("RightHand")),
        ("hand.l", m("LeftHandMiddle1")),
        ("hand.r", m("RightHandMiddle1")),
    ];
    let r: Vec<(&str, &str)> = names.iter().map(|(a, b)| (*a, b.as_str())).collect();
    let rig = renamed(&r).unwrap();
    assert_eq!(rig.map.convention, "mixamo");
    assert_eq!(
        rig.source.joints[rig.map.bones[20].unwrap()].name,
        "mixamorig:LeftHand"
    );
    assert_eq!(
        rig.source.joints[rig.map.bones[9].unwrap()].name,
        "mixamorig:Spine2"
    );
    let rep = drive(&rig, &recording());
    assert!(rep.worst_wrist_mm <= 1.0 && rep.worst_dir_deg <= 2.0);
}

#[test]
fn a_bone_the_names_miss_is_found_by_structure() {
    let rig = renamed(&[("lowerarm.l", "blob")]).unwrap();
    println!(
        "{} {:.3} {:?}",
        rig.map.convention, rig.map.confidence, rig.map.notes
    );
    for j in 0..NUM_JOINTS {
        println!(
            "{j} {:?} {:?}",
            rig.map.bones[j].map(|k| &rig.source.joints[k].name),
            rig.map.how[j]
        );
    }
    assert_eq!(rig.map.convention, "structure");
    let name = |j: usize| rig.map.bones[j].map(|k| rig.source.joints[k].name.as_str());
    assert_eq!(name(18), Some("blob"));
    let by_name = renamed(&[]).unwrap();
    for j in 0..NUM_JOINTS {
        if j != 18 {
            let want = by_name.map.bones[j].map(|k| by_name.source.joints[k].name.as_str());
            assert_eq!(name(j), want, "{}", sage_body::skeleton::JOINT_NAMES[j]);
        }
    }
    let rep = drive(&rig, &recording());
    assert!(rep.worst_wrist_mm <= 1.0 && rep.worst_dir_deg <= 2.0);
}

#[test]
fn a_map_with_swapped_sides_is_refused() {
    let dir = tempdir();
    let map = dir.path().join("swap.toml");
    std::fs::write(&map, "[bones]\nleft_shoulder = \"upperarm.r\"\nright_shoulder = \"upperarm.l\"\nleft_elbow = \"lowerarm.r\"\nright_elbow = \"lowerarm.l\"\nleft_wrist = \"wrist.r\"\nright_wrist = \"wrist.l\"\n").unwrap();
    let m = sage_character::BoneMapFile::from_path(&map).unwrap();
    let e = CharacterRig::from_path(character("kaykit"), Some(&m))
        .unwrap_err()
        .to_string();
    assert!(e.contains("opposite sides"), "{e}");
}

/// A temporary folder, removed when the returned guard drops (at the end of the test).
fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

#[test]
fn the_rest_pose_is_the_reference_t_pose() {
    // identity SMPL rotations give the reference pose: every mapped bone at its reference
    let rig = CharacterRig::from_path(character("male"), None).unwrap();
    let pose = rig.pose(&[Quat::IDENTITY; NUM_JOINTS], Vec3::ZERO, None);
    for j in 0..NUM_JOINTS {
        if let Some(k) = rig.map.bones[j] {
            let (q, _) = rig.reference(k);
            assert!(
                pose.global_rotations[k].angle_between(q) < 1e-3,
                "joint {j}"
            );
        }
    }
}

#[test]
fn fingers_rest_relaxed_towards_the_palm() {
    // the Rigify hand: each finger's tip below its knuckle in the reference T-pose (the palms
    // face down in SMPL's T-pose), the fingers' own bones curled, not straight
    let rig = CharacterRig::from_path(character("male"), None).unwrap();
    let to_body = rig.body_to_scene.inverse();
    let src = &rig.source;
    let mut checked = 0;
    for (k, j) in src.joints.iter().enumerate() {
        if !(j.name.starts_with("f_") && j.name.contains(".01.")) {
            continue;
        }
        // the finger's last joint
        let mut tip = k;
        while let Some(c) = (0..src.joints.len()).find(|&c| src.joints[c].parent == Some(tip)) {
            tip = c;
        }
        let (_, knuckle) = rig.reference(k);
        let (_, end) = rig.reference(tip);
        let drop = (to_body * (end - knuckle)).y;
        assert!(drop < 0.0, "{}: tip {drop} above the knuckle", j.name);
        checked += 1;
    }
    assert_eq!(checked, 8, "four fingers per hand");
}

#[test]
fn the_head_and_toes_keep_their_bind_orientation() {
    // ends with nothing to aim at are not tilted by the swings of the spine and legs above them
    // (the robot's neck is swung 29° forward to SMPL's neck direction; its head must still look
    // ahead)
    for name in ["robot", "kaykit", "male"] {
        let rig = CharacterRig::from_path(character(name), None).unwrap();
        for j in [15usize, 10, 11] {
            let Some(k) = rig.map.bones[j] else { continue };
            let (_, bind, _) = rig.source.joints[k].bind.to_scale_rotation_translation();
            let (q, _) = rig.reference(k);
            assert!(q.angle_between(bind.normalize()) < 1e-3, "{name} joint {j}");
        }
    }
}

/// The VRM 0.x fixture rewritten as VRM 1.0 (`extensions.VRMC_vrm.humanoid.humanBones`, an
/// object of `{ "node": i }` by bone name) in the GLB's JSON chunk.
#[test]
fn vrm1_human_bones_are_read() {
    let bytes = std::fs::read(character("vrm")).unwrap();
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let mut j: serde_json::Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    let bones = j["extensions"]["VRM"]["humanoid"]["humanBones"]
        .as_array()
        .unwrap()
        .clone();
    let mut map = serde_json::Map::new();
    for b in bones {
        map.insert(
            b["bone"].as_str().unwrap().to_string(),
            serde_json::json!({ "node": b["node"] }),
        );
    }
    let ext = j["extensions"].as_object_mut().unwrap();
    ext.remove("VRM");
    ext.insert(
        "VRMC_vrm".into(),
        serde_json::json!({ "specVersion": "1.0", "humanoid": { "humanBones": map } }),
    );
    // a GLB again: header, the JSON chunk padded to 4 bytes, the binary chunk as it was
    let mut text = serde_json::to_vec(&j).unwrap();
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let rest = &bytes[20 + json_len..];
    let mut glb = Vec::new();
    glb.extend_from_slice(b"glTF");
    glb.extend_from_slice(&2u32.to_le_bytes());
    glb.extend_from_slice(&((12 + 8 + text.len() + rest.len()) as u32).to_le_bytes());
    glb.extend_from_slice(&(text.len() as u32).to_le_bytes());
    glb.extend_from_slice(b"JSON");
    glb.extend_from_slice(&text);
    glb.extend_from_slice(rest);
    let src = CharacterSource::from_slice(&glb, "vrm1 fixture", None).unwrap();
    assert_eq!(src.vrm_version, Some(1));
    let rig = CharacterRig::bind(src, None).unwrap();
    assert_eq!(rig.map.convention, "vrm1");
    assert!(rig.map.bones.iter().all(Option::is_some));
    assert_eq!(rig.facing, Facing::NegZ);
}

/// Bones with names no convention knows, bound by a map file.
#[test]
fn a_map_file_binds_unknown_names() {
    let names = [
        ("hips", "B_01"),
        ("upperleg.l", "B_02"),
        ("upperleg.r", "B_03"),
        ("lowerleg.l", "B_04"),
        ("lowerleg.r", "B_05"),
        ("foot.l", "B_06"),
        ("foot.r", "B_07"),
        ("head", "B_08"),
        ("upperarm.l", "B_09"),
        ("upperarm.r", "B_10"),
        ("lowerarm.l", "B_11"),
        ("lowerarm.r", "B_12"),
        ("wrist.l", "B_13"),
        ("wrist.r", "B_14"),
    ];
    // no convention knows these names (the structure may)
    assert!(
        !renamed(&names).is_ok_and(|r| r.map.convention != "structure"),
        "no convention knows these names"
    );
    let dir = tempdir();
    let map = dir.path().join("b.toml");
    let smpl = [
        "pelvis",
        "left_hip",
        "right_hip",
        "left_knee",
        "right_knee",
        "left_ankle",
        "right_ankle",
        "head",
        "left_shoulder",
        "right_shoulder",
        "left_elbow",
        "right_elbow",
        "left_wrist",
        "right_wrist",
    ];
    let mut text = String::from("name = \"b-rig\"\n[bones]\n");
    for (s, (_, b)) in smpl.iter().zip(names) {
        text += &format!("{s} = \"{b}\"\n");
    }
    std::fs::write(&map, text).unwrap();
    let m = sage_character::BoneMapFile::from_path(&map).unwrap();
    let path = character("kaykit");
    let mut j: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    for n in j["nodes"].as_array_mut().unwrap() {
        if let Some(name) = n["name"].as_str()
            && let Some((_, to)) = names.iter().find(|(from, _)| *from == name)
        {
            n["name"] = serde_json::Value::String((*to).to_string());
        }
    }
    let src = CharacterSource::from_slice(&serde_json::to_vec(&j).unwrap(), "b-rig", path.parent())
        .unwrap();
    let rig = CharacterRig::bind(src, Some(&m)).unwrap();
    assert_eq!(rig.map.convention, "b-rig");
    assert_eq!(rig.source.joints[rig.map.bones[20].unwrap()].name, "B_13");
    let rep = drive(&rig, &recording());
    assert!(rep.worst_wrist_mm <= 1.0 && rep.worst_dir_deg <= 2.0);
}

/// A glTF or GLB file with every node renamed `n<index>`.
fn without_names(path: &std::path::Path) -> Vec<u8> {
    let bytes = std::fs::read(path).unwrap();
    let rename = |json: &[u8]| {
        let mut j: serde_json::Value = serde_json::from_slice(json).unwrap();
        for (i, n) in j["nodes"].as_array_mut().unwrap().iter_mut().enumerate() {
            n["name"] = serde_json::Value::String(format!("n{i}"));
        }
        serde_json::to_vec(&j).unwrap()
    };
    if !bytes.starts_with(b"glTF") {
        return rename(&bytes);
    }
    let mut glb = gltf::binary::Glb::from_slice(&bytes).unwrap();
    glb.json = std::borrow::Cow::Owned(rename(&glb.json));
    glb.to_vec().unwrap()
}

#[test]
fn the_test_characters_without_names_bind_by_structure_alike() {
    for (name, facing) in [
        ("kaykit", Facing::PosZ),
        ("male", Facing::PosX),
        ("mannequin", Facing::PosZ),
    ] {
        let path = character(name);
        let by_name = CharacterRig::from_path(&path, None).unwrap();
        let src = CharacterSource::from_slice(&without_names(&path), name, path.parent()).unwrap();
        let rig = CharacterRig::bind(src, None).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(rig.map.convention, "structure", "{name}");
        println!("{name}: {:?}", rig.map.notes);
        // the same bones (the spine filled along the same chain)
        let differ: Vec<&str> = (0..NUM_JOINTS)
            .filter(|&j| rig.map.bones[j] != by_name.map.bones[j])
            .map(|j| sage_body::skeleton::JOINT_NAMES[j])
            .collect();
        assert!(
            differ.is_empty(),
            "{name}: structure differs from names at {differ:?}"
        );
        assert_eq!(rig.facing, facing, "{name}");
        let r = drive(&rig, &recording());
        assert!(r.worst_wrist_mm <= 1.0 && r.worst_dir_deg <= 2.0, "{name}");
    }
}
