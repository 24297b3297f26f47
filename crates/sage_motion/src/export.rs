//! Writing motion out: a [`Clip`] as a BVH file on an SMPL-22 skeleton, which any DCC tool (and
//! `sage data prepare`) reads back.
//!
//! The file's skeleton is the clip's rig (the SMPL mean skeleton by default) in centimetres,
//! Y up, facing +Z, at rest in the SMPL T-pose; joints are named with the Unity humanoid names
//! the importer's `humanoid` convention detects (`Hips`, `UpperLeg_L`, …, `Hand_R`), every joint
//! has `Zrotation Xrotation Yrotation` channels and the root `Xposition Yposition Zposition`
//! before them. Read back, the rotations are the clip's within 10⁻⁴ rad
//! (`tests/export.rs`).

use crate::bvh::{Bvh, BvhJoint, Channel};
use crate::clip::Clip;
use glam::{Quat, Vec3};
use sage_body::skeleton::PARENTS;
use sage_body::{NUM_JOINTS, Skeleton, model_to_bevy_pos, model_to_bevy_rot};

/// The joint names written, in SMPL order (Unity humanoid bone names).
pub const BVH_JOINT_NAMES: [&str; NUM_JOINTS] = [
    "Hips",
    "UpperLeg_L",
    "UpperLeg_R",
    "Spine",
    "LowerLeg_L",
    "LowerLeg_R",
    "Chest",
    "Foot_L",
    "Foot_R",
    "UpperChest",
    "Toes_L",
    "Toes_R",
    "Neck",
    "Shoulder_L",
    "Shoulder_R",
    "Head",
    "UpperArm_L",
    "UpperArm_R",
    "LowerArm_L",
    "LowerArm_R",
    "Hand_L",
    "Hand_R",
];

/// Where the leaf joints' end sites are (rig units, the joint's rest frame): the toes, the head
/// top and the finger tips, so a viewer draws the last bones.
fn end_site(j: usize) -> Option<Vec3> {
    match j {
        10 | 11 => Some(Vec3::new(0.0, 0.0, 0.05)),
        15 => Some(Vec3::new(0.0, 0.1, 0.0)),
        20 => Some(Vec3::new(0.08, 0.0, 0.0)),
        21 => Some(Vec3::new(-0.08, 0.0, 0.0)),
        _ => None,
    }
}

/// A clip as a BVH on `rig` (model-frame clip in, Y-up centimetre file out).
pub fn clip_to_bvh(clip: &Clip, rig: &Skeleton) -> Bvh {
    let rot = [Channel::Zrotation, Channel::Xrotation, Channel::Yrotation];
    let joints: Vec<BvhJoint> = (0..NUM_JOINTS)
        .map(|j| BvhJoint {
            name: BVH_JOINT_NAMES[j].to_string(),
            parent: PARENTS[j],
            // the root's offset is where the pelvis sits at rest relative to the origin: none
            offset: if j == 0 {
                Vec3::ZERO
            } else {
                rig.offsets[j] * 100.0
            },
            channels: if j == 0 {
                [Channel::Xposition, Channel::Yposition, Channel::Zposition]
                    .into_iter()
                    .chain(rot)
                    .collect()
            } else {
                rot.to_vec()
            },
            first_channel: 0,
            end_site: end_site(j).map(|e| e * 100.0),
            line: 0,
        })
        .collect();
    let rotations: Vec<Vec<Quat>> = clip
        .local_rotations
        .iter()
        .map(|r| {
            let mut v = r.to_vec();
            v[0] = model_to_bevy_rot(v[0]);
            v
        })
        .collect();
    let root: Vec<Vec3> = clip
        .root_translation
        .iter()
        .map(|p| model_to_bevy_pos(*p) * 100.0)
        .collect();
    Bvh::from_local_poses(joints, 1.0 / clip.fps as f64, &rotations, &root)
}

/// [`clip_to_bvh`] as file text.
pub fn clip_to_bvh_text(clip: &Clip, rig: &Skeleton) -> String {
    clip_to_bvh(clip, rig).to_text()
}
