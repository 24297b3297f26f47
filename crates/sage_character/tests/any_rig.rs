//! Any humanoid rig without a map file: synthetic characters (`sage_character::synthetic`,
//! written as GLB files and read back) named in every convention the bone detection knows,
//! named meaninglessly (found by structure) in T- and A-poses, Y- and Z-up, and minimal rigs
//! with one-bone limbs. Each must map the right SMPL joints, stand upright at SMPL's rest
//! pose, put its wrists on their trackers (where it has wrists) and produce no NaN.

#![allow(clippy::needless_range_loop)]

mod common;

use common::{drive, recording};
use glam::Vec3;
use sage_body::NUM_JOINTS;
use sage_body::skeleton::JOINT_NAMES;
use sage_character::bones::FoundBy;
use sage_character::synthetic::{Bone, Layout, SyntheticJoint, SyntheticRig};
use sage_character::{CharacterRig, CharacterSource};

fn bind(rig: &SyntheticRig, what: &str) -> CharacterRig {
    let glb = rig.to_glb();
    let src =
        CharacterSource::from_slice(&glb, what, None).unwrap_or_else(|e| panic!("{what}: {e}"));
    CharacterRig::bind(src, None).unwrap_or_else(|e| panic!("{what}: {e}"))
}

/// Every SMPL joint the synthetic rig has is mapped to it; returns the bound rig.
fn maps_right(rig: &SyntheticRig, what: &str) -> CharacterRig {
    let bound = bind(rig, what);
    for j in 0..NUM_JOINTS {
        let want = rig
            .joints
            .iter()
            .find(|x| x.smpl == Some(j))
            .map(|x| x.name.as_str());
        let got = bound.map.bones[j].map(|k| bound.source.joints[k].name.as_str());
        assert_eq!(
            got, want,
            "{what} ({}): {} is `{got:?}`, want `{want:?}`",
            bound.map.convention, JOINT_NAMES[j]
        );
    }
    bound
}

/// At SMPL's rest pose (every rotation the identity) the character stands upright: its head
/// above its pelvis and every mapped bone (and virtual limb end) along SMPL's rest direction.
fn upright_at_rest(rig: &CharacterRig, what: &str) {
    let pose = rig.pose(&[glam::Quat::IDENTITY; NUM_JOINTS], Vec3::ZERO, None);
    let to_body = rig.body_to_scene.inverse();
    let at = |j: usize| rig.joint_position(&pose, j).map(|p| to_body * p);
    let (head, pelvis) = (at(15).unwrap(), at(0).unwrap());
    let up = (head - pelvis).normalize();
    assert!(
        up.y > 0.99,
        "{what}: the head is not above the pelvis at rest ({up})"
    );
    let smpl = sage_body::Skeleton::smpl_mean().rest_positions();
    let limbs = [[16, 18, 20], [17, 19, 21], [1, 4, 7], [2, 5, 8]];
    // the bones the rig has: a limb whose middle joint is virtual is one straight bone
    let pairs = limbs.iter().flat_map(|&[a, m, e]| {
        if rig.map.bones[m].is_none() {
            vec![(a, e)]
        } else {
            vec![(a, m), (m, e)]
        }
    });
    for (p, c) in pairs {
        if let (Some(a), Some(b)) = (at(p), at(c)) {
            let want = (smpl[c] - smpl[p]).normalize();
            let deg = (b - a)
                .normalize()
                .dot(want)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees();
            assert!(
                deg <= 2.0,
                "{what}: {}→{} {deg:.2}° off SMPL's rest",
                JOINT_NAMES[p],
                JOINT_NAMES[c]
            );
        }
    }
}

/// Driven over the recording: bones along the SMPL pose's, wrists on their trackers, no joint
/// below the floor, nothing NaN (`drive` asserts finiteness).
fn moves_right(rig: &CharacterRig, what: &str) {
    upright_at_rest(rig, what);
    let r = drive(rig, &recording());
    println!(
        "{what}: via {} (confidence {:.2}), faces {:?}, arms {:.0}° below horizontal: worst bone direction {:.2}°, worst wrist {:.2} mm, short arms' worst aim {:.2}°, lowest joint {:.4} m",
        rig.map.convention,
        rig.map.confidence,
        rig.facing,
        rig.arm_angle,
        r.worst_dir_deg,
        r.worst_wrist_mm,
        r.worst_aim_deg,
        r.lowest_joint
    );
    assert!(r.frames > 100);
    assert!(
        r.worst_dir_deg <= 2.0,
        "{what}: a bone {:.2}° off ({:?})",
        r.worst_dir_deg,
        r.worst_pair
    );
    assert!(
        r.worst_wrist_mm <= 1.0,
        "{what}: a wrist {:.2} mm off",
        r.worst_wrist_mm
    );
    assert!(
        r.lowest_joint >= -0.001,
        "{what}: {:.3} m below the floor",
        r.lowest_joint
    );
}

/// SMPL joint names in a style: (pelvis, spine1, spine2, spine3, neck, head) and the sided
/// parts (hip, knee, ankle, toe, collar, shoulder, elbow, wrist) with a side → name rule.
struct Style {
    name: &'static str,
    centre: [&'static str; 6],
    sided: [&'static str; 8],
    side: fn(&str, bool) -> String,
    /// The convention that should find it.
    convention: &'static str,
}

fn styled(s: &Style, layout: &Layout, extras: bool) -> SyntheticRig {
    SyntheticRig::humanoid(layout, |b| match b {
        Bone::Smpl(j) => {
            let centre = [0usize, 3, 6, 9, 12, 15];
            let sided = [
                (1, 2),
                (4, 5),
                (7, 8),
                (10, 11),
                (13, 14),
                (16, 17),
                (18, 19),
                (20, 21),
            ];
            if let Some(i) = centre.iter().position(|&c| c == j) {
                return Some(s.centre[i].to_string());
            }
            let (i, left) = sided
                .iter()
                .enumerate()
                .find_map(|(i, &(l, r))| (j == l || j == r).then_some((i, j == l)))
                .unwrap();
            Some((s.side)(s.sided[i], left))
        }
        Bone::Root => Some("root".into()),
        _ if !extras => None,
        Bone::HeadEnd => Some(format!("{}_end", s.centre[5])),
        Bone::Index(l, k) => Some((s.side)(&format!("index_0{k}"), l)),
        Bone::ToeEnd(l) => Some((s.side)(&format!("{}_end", s.sided[3]), l)),
        Bone::UpperArmTwist(l) => Some((s.side)(&format!("{}_twist", s.sided[5]), l)),
    })
}

const STYLES: &[Style] = &[
    Style {
        name: "Rigify deform bones (DEF-, .L/.R, spine.00N)",
        centre: [
            "DEF-spine",
            "DEF-spine.001",
            "DEF-spine.002",
            "DEF-spine.003",
            "DEF-spine.004",
            "DEF-spine.005",
        ],
        sided: [
            "DEF-thigh",
            "DEF-shin",
            "DEF-foot",
            "DEF-toe",
            "DEF-shoulder",
            "DEF-upper_arm",
            "DEF-forearm",
            "DEF-hand",
        ],
        side: |p, l| format!("{p}.{}", if l { "L" } else { "R" }),
        convention: "rigify",
    },
    Style {
        name: "Rigify deform bones with DEF-hips, DEF-neck, DEF-head",
        centre: [
            "DEF-hips",
            "DEF-spine.001",
            "DEF-spine.002",
            "DEF-spine.003",
            "DEF-neck",
            "DEF-head",
        ],
        sided: [
            "DEF-thigh",
            "DEF-shin",
            "DEF-foot",
            "DEF-toe",
            "DEF-shoulder",
            "DEF-upper_arm",
            "DEF-forearm",
            "DEF-hand",
        ],
        side: |p, l| format!("{p}.{}", if l { "L" } else { "R" }),
        convention: "humanoid",
    },
    Style {
        name: "suffix _L/_R",
        centre: ["Hips", "Spine", "Chest", "UpperChest", "Neck", "Head"],
        sided: [
            "UpperLeg", "LowerLeg", "Foot", "Toes", "Shoulder", "UpperArm", "LowerArm", "Hand",
        ],
        side: |p, l| format!("{p}_{}", if l { "L" } else { "R" }),
        convention: "humanoid",
    },
    Style {
        name: "prefix L_/R_",
        centre: ["Pelvis", "Spine_1", "Spine_2", "Chest", "Neck", "Head"],
        sided: [
            "Thigh", "Calf", "Foot", "Toe", "Clavicle", "UpperArm", "Forearm", "Hand",
        ],
        side: |p, l| format!("{}_{p}", if l { "L" } else { "R" }),
        convention: "humanoid",
    },
    Style {
        name: "Left/Right at the end, words reversed",
        centre: [
            "hips",
            "spine_lower",
            "spine_middle",
            "chest",
            "neck",
            "head",
        ],
        sided: [
            "Leg_Upper",
            "Leg_Lower",
            "Foot",
            "Toe",
            "Collar",
            "Arm_Upper",
            "Arm_Lower",
            "Hand",
        ],
        side: |p, l| format!("{p}_{}", if l { "Left" } else { "Right" }),
        convention: "names",
    },
    Style {
        name: "VRoid (J_Bip_C_, J_Bip_L_)",
        centre: [
            "J_Bip_C_Hips",
            "J_Bip_C_Spine",
            "J_Bip_C_Chest2",
            "J_Bip_C_UpperChest",
            "J_Bip_C_Neck",
            "J_Bip_C_Head",
        ],
        sided: [
            "UpperLeg", "LowerLeg", "Foot", "ToeBase", "Shoulder", "UpperArm", "LowerArm", "Hand",
        ],
        side: |p, l| format!("J_Bip_{}_{p}", if l { "L" } else { "R" }),
        convention: "names",
    },
    Style {
        name: "3ds Max Biped (Bip01 L Thigh)",
        centre: [
            "Bip01 Pelvis",
            "Bip01 Spine",
            "Bip01 Spine1",
            "Bip01 Spine2",
            "Bip01 Neck",
            "Bip01 Head",
        ],
        sided: [
            "Thigh", "Calf", "Foot", "Toe0", "Clavicle", "UpperArm", "Forearm", "Hand",
        ],
        side: |p, l| format!("Bip01 {} {p}", if l { "L" } else { "R" }),
        convention: "names",
    },
    Style {
        name: "DAZ (lThigh, lShldrBend)",
        centre: [
            "hip",
            "abdomenLower",
            "abdomenUpper",
            "chestUpper",
            "neckLower",
            "head",
        ],
        sided: [
            "Thigh",
            "Shin",
            "Foot",
            "Toe",
            "Collar",
            "ShldrBend",
            "ForearmBend",
            "Hand",
        ],
        side: |p, l| format!("{}{p}", if l { "l" } else { "r" }),
        convention: "names",
    },
    Style {
        name: "upper case, mixed separators",
        centre: ["HIPS", "SPINE-A", "SPINE-B", "CHEST", "NECK", "HEAD"],
        sided: [
            "UPPER LEG",
            "LOWER.LEG",
            "FOOT",
            "TOES",
            "SHOULDER",
            "UPPER-ARM",
            "FORE ARM",
            "WRIST",
        ],
        side: |p, l| format!("{p} {}", if l { "L" } else { "R" }),
        convention: "humanoid",
    },
];

#[test]
fn every_naming_style_maps_to_the_right_joints() {
    let mut wrong = Vec::new();
    for s in STYLES {
        for extras in [false, true] {
            let rig = styled(s, &Layout::default(), extras);
            let what = format!(
                "{}{}",
                s.name,
                if extras {
                    " + fingers, twist, ends"
                } else {
                    ""
                }
            );
            let bound = maps_right(&rig, &what);
            println!("{what}: {}", bound.map.convention);
            if bound.map.convention != s.convention {
                wrong.push(format!(
                    "{what}: {} (want {})",
                    bound.map.convention, s.convention
                ));
            }
            assert!(
                bound
                    .map
                    .how
                    .iter()
                    .flatten()
                    .all(|h| matches!(h, FoundBy::Name | FoundBy::Chain))
            );
            if extras {
                moves_right(&bound, &what);
            }
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}

/// Names that say nothing: `Bone.000` …, in the order the body lists them.
fn meaningless(layout: &Layout) -> SyntheticRig {
    let mut i = 0;
    SyntheticRig::humanoid(layout, |_| {
        i += 1;
        Some(format!("Bone.{i:03}"))
    })
}

#[test]
fn meaningless_names_are_found_by_structure_in_any_pose_and_frame() {
    for z_up in [false, true] {
        for arm_angle in [0.0, 30.0, 45.0] {
            for extras in [false, true] {
                let layout = Layout {
                    arm_angle,
                    z_up,
                    extras,
                    ..Layout::default()
                };
                let what = format!(
                    "Bone.NNN, arms {arm_angle}° down, {}{}",
                    if z_up { "Z up" } else { "Y up" },
                    if extras { ", fingers, twist, ends" } else { "" }
                );
                let rig = meaningless(&layout);
                let bound = maps_right(&rig, &what);
                assert_eq!(bound.map.convention, "structure", "{what}");
                assert!(
                    bound.map.confidence >= 0.9,
                    "{what}: confidence {}",
                    bound.map.confidence
                );
                assert!(
                    (bound.arm_angle - arm_angle).abs() < 1.0,
                    "{what}: arms {}° down",
                    bound.arm_angle
                );
                moves_right(&bound, &what);
            }
        }
    }
}

#[test]
fn ad_hoc_names_with_sides_are_found_by_structure() {
    // the issue's rig: `Skeleton_torso_joint_1`, `leg_joint_L_2`, `Skeleton_arm_joint_R`
    let layout = Layout {
        arm_angle: 29.0,
        z_up: true,
        ..Layout::default()
    };
    let mut counts = std::collections::HashMap::new();
    let rig = SyntheticRig::humanoid(&layout, |b| {
        let (part, side) = match b {
            Bone::Smpl(1 | 4 | 7 | 10) => ("leg", Some(true)),
            Bone::Smpl(2 | 5 | 8 | 11) => ("leg", Some(false)),
            Bone::Smpl(13 | 16 | 18 | 20) | Bone::Index(true, _) | Bone::UpperArmTwist(true) => {
                ("arm", Some(true))
            }
            Bone::Smpl(14 | 17 | 19 | 21) | Bone::Index(false, _) | Bone::UpperArmTwist(false) => {
                ("arm", Some(false))
            }
            Bone::ToeEnd(l) => ("leg", Some(l)),
            _ => ("torso", None),
        };
        let key = format!("{part}{side:?}");
        let n = counts.entry(key).or_insert(0);
        *n += 1;
        Some(match side {
            Some(l) => format!("{part}_joint_{}_{n}", if l { "L" } else { "R" }),
            None => format!("Skeleton_{part}_joint_{n}"),
        })
    });
    let bound = maps_right(&rig, "ad-hoc names, 29° A-pose, Z up");
    assert_eq!(bound.map.convention, "structure");
    assert!(
        bound.map.notes.iter().any(|n| n.contains("from names")),
        "{:?}",
        bound.map.notes
    );
    moves_right(&bound, "ad-hoc names, 29° A-pose, Z up");
}

/// A joint at `p` with a box to `tip`, mapped to SMPL `smpl`.
fn joint(
    name: &str,
    parent: Option<usize>,
    p: Vec3,
    tip: Vec3,
    smpl: Option<usize>,
) -> SyntheticJoint {
    SyntheticJoint {
        name: name.into(),
        parent,
        position: p,
        tip: Some(tip),
        smpl,
    }
}

/// A 7-bone low-poly body: root (pelvis), torso, head, one bone per arm and leg.
fn seven_bones(z_up: bool) -> SyntheticRig {
    let turn = if z_up {
        glam::Quat::from_rotation_x(std::f32::consts::FRAC_PI_2)
    } else {
        glam::Quat::IDENTITY
    };
    // (name, parent, joint, where its box ends, SMPL joint)
    type Row = (&'static str, Option<usize>, [f32; 3], [f32; 3], usize);
    const BONES: [Row; 7] = [
        ("root", None, [0.0, 0.95, 0.0], [0.0, 1.05, 0.0], 0),
        ("torso", Some(0), [0.0, 1.05, 0.0], [0.0, 1.45, 0.0], 9),
        ("head", Some(1), [0.0, 1.5, 0.0], [0.0, 1.75, 0.0], 15),
        ("arm-left", Some(1), [0.18, 1.4, 0.0], [0.85, 1.4, 0.0], 16),
        (
            "arm-right",
            Some(1),
            [-0.18, 1.4, 0.0],
            [-0.85, 1.4, 0.0],
            17,
        ),
        ("leg-left", Some(0), [0.1, 0.9, 0.0], [0.1, 0.0, 0.08], 1),
        ("leg-right", Some(0), [-0.1, 0.9, 0.0], [-0.1, 0.0, 0.08], 2),
    ];
    let v = |a: [f32; 3]| turn * Vec3::from_array(a);
    SyntheticRig {
        joints: BONES
            .iter()
            .map(|&(name, parent, p, tip, smpl)| joint(name, parent, v(p), v(tip), Some(smpl)))
            .collect(),
        ..SyntheticRig::default()
    }
}

#[test]
fn a_seven_bone_rig_maps_what_it_has_and_aims_its_arms() {
    for z_up in [false, true] {
        let what = format!("7 bones, {}", if z_up { "Z up" } else { "Y up" });
        let rig = seven_bones(z_up);
        let bound = maps_right(&rig, &what);
        // the virtual limb joints lie along the one-bone limbs
        for j in [18, 20, 4, 7] {
            assert!(
                bound.virtual_ref[j].is_some(),
                "{what}: no virtual {}",
                JOINT_NAMES[j]
            );
        }
        assert!(bound.skeleton.offsets.iter().all(|o| o.is_finite()));
        // the skeleton's arms and legs have SMPL-like lengths, not zero
        let rest = bound.skeleton.rest_positions();
        let arm = (rest[20] - rest[16]).length();
        let leg = (rest[7] - rest[1]).length();
        assert!(arm > 0.4 && leg > 0.7, "{what}: arm {arm:.2}, leg {leg:.2}");
        upright_at_rest(&bound, &what);
        let r = drive(&bound, &recording());
        println!(
            "{what}: via {} (confidence {:.2}), worst bone direction {:.2}°, arms' worst aim {:.2}°, lowest joint {:.4} m",
            bound.map.convention,
            bound.map.confidence,
            r.worst_dir_deg,
            r.worst_aim_deg,
            r.lowest_joint
        );
        assert!(
            r.worst_aim_deg <= 1.0,
            "{what}: an arm {:.2}° off its tracker",
            r.worst_aim_deg
        );
        assert!(
            r.lowest_joint >= -0.001,
            "{what}: {:.3} m below the floor",
            r.lowest_joint
        );
    }
}

#[test]
fn two_bone_limbs_without_hands_or_feet_reach_their_goals() {
    // upper and lower arm and leg bones only (no hands, feet or toes; one spine bone)
    let mut rig = SyntheticRig::humanoid(
        &Layout {
            extras: false,
            ..Layout::default()
        },
        |b| match b {
            Bone::Smpl(j) if [0, 9, 15, 1, 2, 4, 5, 16, 17, 18, 19].contains(&j) => {
                Some(JOINT_NAMES[j].to_string())
            }
            _ => None,
        },
    );
    // the lower bones' boxes reach to where the hands and soles were
    for j in &mut rig.joints {
        if let Some(s) = j.smpl
            && matches!(s, 18 | 19 | 4 | 5)
        {
            let t = j.tip.unwrap();
            let d = t - j.position;
            j.tip = Some(if s >= 18 {
                t + d.normalize() * 0.18
            } else {
                j.position + d * 1.2
            });
        }
    }
    for j in &mut rig.joints {
        // SMPL-style names the `smpl` table does not know without ankles: renamed by role
        j.name = j.name.replace("left_", "L_").replace("right_", "R_");
    }
    let bound = maps_right(&rig, "two-bone limbs");
    assert!(bound.virtual_ref[20].is_some() && bound.virtual_ref[7].is_some());
    upright_at_rest(&bound, "two-bone limbs");
    let r = drive(&bound, &recording());
    println!(
        "two-bone limbs: via {}, worst bone direction {:.2}°, virtual wrists' worst aim {:.2}°, lowest joint {:.4} m",
        bound.map.convention, r.worst_dir_deg, r.worst_aim_deg, r.lowest_joint
    );
    assert!(
        r.worst_aim_deg <= 1.0,
        "a virtual wrist {:.2}° off",
        r.worst_aim_deg
    );
    assert!(r.lowest_joint >= -0.001);
}

#[test]
fn a_body_that_is_not_humanoid_is_refused_with_the_reason() {
    // a chain of bones (a snake): no limb pairs
    let joints = (0..8)
        .map(|i| {
            let p = Vec3::new(0.0, 0.1, i as f32 * 0.2);
            joint(
                &format!("seg{i}"),
                (i > 0).then(|| i - 1),
                p,
                p + Vec3::Z * 0.2,
                None,
            )
        })
        .collect();
    let glb = SyntheticRig {
        joints,
        ..SyntheticRig::default()
    }
    .to_glb();
    let src = CharacterSource::from_slice(&glb, "snake", None).unwrap();
    let e = CharacterRig::bind(src, None).unwrap_err().to_string();
    assert!(e.contains("snake") && e.contains("limbs"), "{e}");
    // a body whose "arms" point up: a humanoid only with low confidence
    let mut rig = meaningless(&Layout {
        extras: false,
        ..Layout::default()
    });
    for j in &mut rig.joints {
        if matches!(j.smpl, Some(18..=21)) {
            j.position.y += 0.9;
            j.tip = j.tip.map(|t| t + Vec3::Y * 0.9);
        }
    }
    let glb = rig.to_glb();
    let src = CharacterSource::from_slice(&glb, "arms up", None).unwrap();
    match CharacterRig::bind(src, None) {
        Err(e) => {
            let e = e.to_string();
            assert!(e.contains("confidence") || e.contains("humanoid"), "{e}");
        }
        Ok(r) => panic!(
            "bound with confidence {}: {:?}",
            r.map.confidence, r.map.notes
        ),
    }
}

/// `SAGE_WRITE_RIGS=DIR cargo test -p sage_character --test any_rig write_rigs` writes the
/// synthetic rigs the docs' pictures show (`examples/character.rs --model DIR/…`).
#[test]
fn write_rigs() {
    let Ok(dir) = std::env::var("SAGE_WRITE_RIGS") else {
        return;
    };
    let dir = std::path::PathBuf::from(dir);
    std::fs::create_dir_all(&dir).unwrap();
    let layout = Layout {
        arm_angle: 45.0,
        z_up: true,
        ..Layout::default()
    };
    std::fs::write(
        dir.join("bone-nnn-a45-zup.glb"),
        meaningless(&layout).to_glb(),
    )
    .unwrap();
    std::fs::write(dir.join("seven-bones.glb"), seven_bones(false).to_glb()).unwrap();
    let rigify = styled(
        &STYLES[0],
        &Layout {
            arm_angle: 30.0,
            ..Layout::default()
        },
        true,
    );
    std::fs::write(dir.join("rigify-def.glb"), rigify.to_glb()).unwrap();
}
