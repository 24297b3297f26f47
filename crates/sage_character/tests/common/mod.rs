//! What the character tests share: driving a bound rig over a recording and measuring it.

#![allow(dead_code)]

use glam::Vec3;
use sage_body::skeleton::PARENTS;
use sage_body::{NUM_JOINTS, Skeleton, forward_kinematics};
use sage_character::{CharacterRig, PoseTargets};
use sage_motion::recording::Recording;
use sage_solve::{FootClearance, JointTarget, SolveInput, SolveSettings, Solver};
use std::path::PathBuf;

pub fn assets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets")
}

/// SMPL children whose direction from their parent is checked (limbs, spine, neck).
pub fn checked_pairs(rig: &CharacterRig) -> Vec<(usize, usize)> {
    (1..NUM_JOINTS)
        .filter_map(|c| {
            let p = PARENTS[c]?;
            // the direct SMPL bone, both ends the character's own bones; the pelvis has three
            // children, only the spine is aimed, and not when its bone layout is unlike SMPL's
            let unaimed = matches!(
                (p, c),
                (0, 1) | (0, 2) | (9, 13) | (9, 14) | (7, 10) | (8, 11)
            ) || (p == 0 && rig.pelvis_kept);
            let aimed = !unaimed;
            (aimed && rig.map.bones[p].is_some() && rig.map.bones[c].is_some()).then_some((p, c))
        })
        .collect()
}

pub struct Report {
    pub worst_dir_deg: f32,
    pub worst_pair: (usize, usize),
    pub worst_follow_mm: f32,
    pub wrists_on: usize,
    pub max_stretch: f32,
    pub worst_wrist_mm: f32,
    pub lowest_joint: f32,
    pub frames: usize,
    /// Short arms (no wrist bone): the worst angle between the arm's virtual wrist and its
    /// tracker, seen from the shoulder.
    pub worst_aim_deg: f32,
}

pub fn drive(rig: &CharacterRig, rec: &Recording) -> Report {
    let w = rig.body_to_scene;
    let smpl = Skeleton::smpl_mean();
    // the user is the recording's performer (SMPL mean); the character is scaled to meet its head
    let user_head = smpl.head_height() + 0.02;
    let s = user_head / rig.head_height;
    let skel = rig.skeleton.scaled(s);
    let feet = FootClearance {
        toe: rig.soles.toe * s,
        ankle: rig.soles.ankle * s,
    };
    let pairs = checked_pairs(rig);
    let mut solver = Solver::new();
    let settings = SolveSettings::default();
    let mut r = Report {
        worst_dir_deg: 0.0,
        worst_pair: (0, 0),
        worst_follow_mm: 0.0,
        wrists_on: 0,
        max_stretch: 0.0,
        worst_wrist_mm: 0.0,
        lowest_joint: f32::INFINITY,
        frames: 0,
        worst_aim_deg: 0.0,
    };
    let to_world = |p: Vec3| (w.inverse() * p) * s;
    for f in &rec.frames {
        let gt = f.ground_truth.as_ref().expect("ground truth");
        let local = gt.local_rotations;
        // 1. the retarget alone: bone directions against the SMPL pose's
        let fk = forward_kinematics(&smpl, &local, Vec3::ZERO);
        let pose = rig.pose(&fk.global_rotations, Vec3::ZERO, None);
        for &(p, c) in &pairs {
            let want = (fk.positions[c] - fk.positions[p]).normalize();
            let (bp, bc) = (rig.map.bones[p].unwrap(), rig.map.bones[c].unwrap());
            let got = (w.inverse() * (pose.positions[bc] - pose.positions[bp])).normalize();
            let deg = want.dot(got).clamp(-1.0, 1.0).acos().to_degrees();
            if deg > r.worst_dir_deg {
                r.worst_dir_deg = deg;
                r.worst_pair = (p, c);
            }
        }
        // 2. the solve on the character's skeleton, then the character's own arms and legs
        let mut l = local;
        rig.share_missing(&mut l);
        let rel = forward_kinematics(&skel, &l, Vec3::ZERO);
        let pelvis = f.poses[0].position - rel.positions[15];
        let target = |k: usize| JointTarget {
            position: f.poses[k].position,
            rotation: f.poses[k].rotation,
            weight: 1.0,
        };
        let input = SolveInput {
            skeleton: &skel,
            scale: s * rig.head_height / user_head,
            local: l,
            pelvis,
            head: Some(target(0)),
            wrists: [Some(target(1)), Some(target(2))],
            feet,
            dt: 1.0 / 60.0,
        };
        let flat = sage_body::ground::FlatGround { height: 0.0 };
        let out = solver.solve(&input, &flat, &settings);
        // the character's own arms go to the trackers themselves (the skeleton's solve may be
        // short of them on other proportions), its legs to the solved ankles
        let targets = PoseTargets {
            floor: Some(0.0),
            ..PoseTargets::new(
                [1, 2].map(|k| f.poses[k].position / s),
                [7, 8].map(|j| out.positions[j] / s),
            )
        };
        let pose = rig.pose(&out.global, out.pelvis / s, Some(&targets));
        for (k, p) in pose.positions.iter().enumerate() {
            assert!(p.is_finite(), "joint {k} not finite");
            assert!(pose.rotations[k].is_finite());
        }
        for &x in &pose.stretch {
            r.max_stretch = r.max_stretch.max((x - 1.0).abs());
        }
        for (i, j) in [20usize, 21].into_iter().enumerate() {
            let Some(at) = rig.joint_position(&pose, j) else {
                continue;
            };
            let got = to_world(at);
            let want = f.poses[i + 1].position;
            if rig.map.bones[j].is_none() {
                // a virtual wrist (a short arm): its direction from the shoulder
                let s0 = to_world(pose.positions[rig.map.bones[16 + i].unwrap()]);
                let deg = (got - s0)
                    .normalize()
                    .dot((want - s0).normalize())
                    .clamp(-1.0, 1.0)
                    .acos()
                    .to_degrees();
                r.worst_aim_deg = r.worst_aim_deg.max(deg);
                continue;
            }
            let mm = (got - want).length() * 1000.0;
            r.worst_wrist_mm = r.worst_wrist_mm.max(mm);
            if mm <= 1.0 {
                r.wrists_on += 1;
            }
            let skeleton_mm = (out.positions[j] - f.poses[i + 1].position).length() * 1000.0;
            r.worst_follow_mm = r.worst_follow_mm.max(skeleton_mm);
        }
        let body = rig.map.bones[0].unwrap();
        for k in 0..pose.positions.len() {
            if rig.source.descends_from(k, body) {
                r.lowest_joint = r.lowest_joint.min(to_world(pose.positions[k]).y);
            }
        }
        r.frames += 1;
    }
    r
}

pub fn recording() -> Recording {
    Recording::from_path(assets().join("recordings/05_09.sagerec")).expect("recording")
}
