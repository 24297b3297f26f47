//! Skeleton-convention detectors, each on a small hierarchy-only BVH fixture, and map files.

use sage_body::Joint;
use sage_motion::bvh::Bvh;
use sage_motion::skeleton_map::{MapError, MapFile, detect};

fn fixture(name: &str) -> Bvh {
    let p = format!(
        "{}/tests/fixtures/hierarchies/{name}.bvh",
        env!("CARGO_MANIFEST_DIR")
    );
    Bvh::from_path(&p).unwrap()
}

fn source_name(
    bvh: &Bvh,
    map: &sage_motion::skeleton_map::SkeletonMap,
    j: Joint,
) -> Option<String> {
    map.source[j.index()].map(|i| bvh.joints[i].name.clone())
}

#[test]
fn cmu_motionbuilder() {
    let b = fixture("cmu_mb");
    assert_eq!(b.num_frames, 0);
    let m = detect(&b).unwrap();
    assert_eq!(m.convention, "cmu-mb");
    assert_eq!(
        source_name(&b, &m, Joint::Spine1).as_deref(),
        Some("LowerBack")
    );
    assert_eq!(source_name(&b, &m, Joint::Neck).as_deref(), Some("Neck"));
    assert_eq!(
        source_name(&b, &m, Joint::LeftFoot).as_deref(),
        Some("LeftToeBase")
    );
    assert_eq!(
        source_name(&b, &m, Joint::RightWrist).as_deref(),
        Some("RightHand")
    );
    assert!(m.source.iter().all(Option::is_some));
}

#[test]
fn cmu_daz() {
    let b = fixture("cmu_daz");
    let m = detect(&b).unwrap();
    assert_eq!(m.convention, "cmu-daz");
    assert_eq!(
        source_name(&b, &m, Joint::LeftHip).as_deref(),
        Some("lThigh")
    );
    assert_eq!(source_name(&b, &m, Joint::Spine3).as_deref(), Some("chest"));
    // two spine joints and no toes: spine2 and the feet are left to the retarget's rules
    assert_eq!(m.source[Joint::Spine2.index()], None);
    assert_eq!(m.source[Joint::LeftFoot.index()], None);
}

#[test]
fn cmu_asf_names() {
    let b = fixture("cmu_asf");
    let m = detect(&b).unwrap();
    assert_eq!(m.convention, "cmu-asf");
    assert_eq!(
        source_name(&b, &m, Joint::LeftKnee).as_deref(),
        Some("ltibia")
    );
    assert_eq!(
        source_name(&b, &m, Joint::Spine2).as_deref(),
        Some("upperback")
    );
    assert_eq!(
        source_name(&b, &m, Joint::LeftWrist).as_deref(),
        Some("lwrist")
    );
}

#[test]
fn mixamo_with_prefix() {
    let b = fixture("mixamo");
    let m = detect(&b).unwrap();
    assert_eq!(m.convention, "mixamo");
    assert_eq!(
        source_name(&b, &m, Joint::Spine3).as_deref(),
        Some("mixamorig:Spine2")
    );
    assert_eq!(
        source_name(&b, &m, Joint::Neck).as_deref(),
        Some("mixamorig:Neck")
    );
    assert!(m.source.iter().all(Option::is_some));
}

#[test]
fn unity_humanoid_suffix_sides() {
    let b = fixture("unity_humanoid");
    let m = detect(&b).unwrap();
    assert_eq!(m.convention, "humanoid");
    assert_eq!(
        source_name(&b, &m, Joint::LeftShoulder).as_deref(),
        Some("UpperArm_L")
    );
    assert_eq!(
        source_name(&b, &m, Joint::RightKnee).as_deref(),
        Some("LowerLeg_R")
    );
    assert_eq!(source_name(&b, &m, Joint::Spine2).as_deref(), Some("Chest"));
    assert_eq!(
        source_name(&b, &m, Joint::Spine3).as_deref(),
        Some("UpperChest")
    );
}

#[test]
fn vrm_bone_names_without_upper_chest() {
    let b = fixture("vrm");
    let m = detect(&b).unwrap();
    assert_eq!(m.convention, "humanoid");
    assert_eq!(
        source_name(&b, &m, Joint::LeftElbow).as_deref(),
        Some("leftLowerArm")
    );
    assert_eq!(source_name(&b, &m, Joint::Spine3).as_deref(), Some("chest"));
    assert_eq!(m.source[Joint::Spine2.index()], None);
}

#[test]
fn unknown_rig_needs_a_map_file() {
    let text = "HIERARCHY\nROOT Bone\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\nJOINT Bone.001\n{\nOFFSET 0 1 0\nCHANNELS 3 Xrotation Yrotation Zrotation\nEnd Site\n{\nOFFSET 0 1 0\n}\n}\n}\nMOTION\nFrames: 0\nFrame Time: 0.01\n";
    let b = Bvh::parse(text, "odd.bvh").unwrap();
    let e = detect(&b).unwrap_err();
    assert!(matches!(e, MapError::NoConvention(_)));
    assert!(e.to_string().contains("Bone.001"));
}

#[test]
fn map_files_in_toml_and_json() {
    let b = fixture("unity_humanoid");
    let dir = tempfile::tempdir().unwrap();
    // a TOML map naming every required joint (deliberately through the normalised spelling)
    let mut toml = String::from("name = \"my-rig\"\n[joints]\n");
    let pairs = [
        ("pelvis", "Hips"),
        ("left_hip", "upperleg_l"),
        ("right_hip", "UpperLeg_R"),
        ("left_knee", "LowerLeg_L"),
        ("right_knee", "LowerLeg_R"),
        ("left_ankle", "Foot_L"),
        ("right_ankle", "Foot_R"),
        ("head", "Head"),
        ("left_shoulder", "UpperArm_L"),
        ("right_shoulder", "UpperArm_R"),
        ("left_elbow", "LowerArm_L"),
        ("right_elbow", "LowerArm_R"),
        ("left_wrist", "Hand_L"),
        ("right_wrist", "Hand_R"),
    ];
    for (k, v) in pairs {
        toml.push_str(&format!("{k} = \"{v}\"\n"));
    }
    let p = dir.path().join("map.toml");
    std::fs::write(&p, &toml).unwrap();
    let m = MapFile::from_path(&p).unwrap().resolve(&b).unwrap();
    assert_eq!(m.convention, "my-rig");
    assert_eq!(
        source_name(&b, &m, Joint::LeftHip).as_deref(),
        Some("UpperLeg_L")
    );
    assert_eq!(m.source[Joint::Spine1.index()], None);

    // JSON with a missing required joint
    let p = dir.path().join("map.json");
    std::fs::write(&p, r#"{"joints": {"pelvis": "Hips", "head": "Head"}}"#).unwrap();
    let e = MapFile::from_path(&p).unwrap().resolve(&b).unwrap_err();
    assert!(matches!(e, MapError::MissingRequired(..)), "{e}");
    assert!(e.to_string().contains("left_hip"));

    // unknown names on either side
    std::fs::write(&p, r#"{"joints": {"pelvis": "Nope"}}"#).unwrap();
    assert!(matches!(
        MapFile::from_path(&p).unwrap().resolve(&b),
        Err(MapError::UnknownSource(..))
    ));
    std::fs::write(&p, r#"{"joints": {"hips": "Hips"}}"#).unwrap();
    assert!(matches!(
        MapFile::from_path(&p).unwrap().resolve(&b),
        Err(MapError::UnknownSmpl(..))
    ));
    std::fs::write(&p, "not json").unwrap();
    assert!(matches!(MapFile::from_path(&p), Err(MapError::File(..))));
}
