//! # sage_character
//!
//! Drive a game's own humanoid character with sage_avatar's SMPL-22 poses, whatever its rig:
//! [`CharacterSource`] reads what a glTF / VRM file holds (only the skin's joints count as
//! bones), [`bones::detect`] finds the humanoid bones (built-in conventions, VRM `humanBones`, or
//! a map file), and [`CharacterRig`] binds them: the reference pose from the inverse bind
//! matrices, facing, T- or A-pose, proportions as an SMPL-topology [`sage_body::Skeleton`] for
//! the solve stage, and the retarget of every pose onto every joint (see [`rig`]).
//! [`export`] writes a clip onto the character as a glTF animation.
//!
//! Bevy-free: the `bevy_sage` plugin uses it to drive characters a game has loaded.
//!
//! ```
//! use sage_body::{Joint, NUM_JOINTS, glam::{Quat, Vec3}};
//! use sage_character::CharacterRig;
//! // the repository's wooden mannequin; any humanoid glTF or VRM binds the same way
//! let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../bevy_sage/mannequin/wooden_mannequin.glb");
//! let rig = CharacterRig::from_path(file, None)?;
//! let bone = |j: Joint| rig.map.bones[j.index()].expect("a humanoid bone");
//! // an SMPL pose (global rotations in the body frame: Y up, +X the body's left, +Z forward),
//! // the T-pose with the left forearm bent forward
//! let mut global = [Quat::IDENTITY; NUM_JOINTS];
//! let bend = Quat::from_rotation_y(-std::f32::consts::FRAC_PI_2); // +X → +Z
//! global[Joint::LeftElbow.index()] = bend;
//! global[Joint::LeftWrist.index()] = bend;
//! let pose = rig.pose(&global, Vec3::ZERO, None);
//! // the character's own bones (scene space) follow: the left forearm points forward, the right
//! // one still to the body's right, whatever axis the file faces
//! let to_body = rig.body_to_scene.inverse();
//! let forearm = |e: Joint, w: Joint| {
//!     (to_body * (pose.positions[bone(w)] - pose.positions[bone(e)])).normalize()
//! };
//! assert!(forearm(Joint::LeftElbow, Joint::LeftWrist).dot(Vec3::Z) > 0.99);
//! assert!(forearm(Joint::RightElbow, Joint::RightWrist).dot(-Vec3::X) > 0.99);
//! # Ok::<(), sage_character::BindError>(())
//! ```

#![warn(missing_docs)]
#![allow(clippy::needless_range_loop)]

pub mod bones;
pub mod export;
pub mod rig;
pub mod source;
pub mod synthetic;

pub use bones::{BoneError, BoneMapFile, HumanoidMap};
pub use rig::{BindError, CharacterPose, CharacterRig, Facing, PoseTargets, Soles, share_missing};
pub use source::{CharacterSource, SourceError};

/// The triangles (`indices`, three per triangle) none of whose vertices is mostly (over half
/// its weight) skinned to a joint `hidden` marks; `joints` / `weights` are the vertices' four
/// skin joints and weights. First-person bodies hide the head and neck this way.
pub fn triangles_without_joints(
    indices: &[u32],
    joints: &[[u16; 4]],
    weights: &[[f32; 4]],
    hidden: &[bool],
) -> Vec<u32> {
    let on_hidden = |v: u32| {
        let (Some(j), Some(w)) = (joints.get(v as usize), weights.get(v as usize)) else {
            return false;
        };
        let hid: f32 = (0..4)
            .filter(|&c| hidden.get(j[c] as usize).copied().unwrap_or(false))
            .map(|c| w[c])
            .sum();
        let all: f32 = w.iter().sum();
        all > 0.0 && hid > 0.5 * all
    };
    indices
        .chunks_exact(3)
        .filter(|t| t.iter().all(|&v| !on_hidden(v)))
        .flatten()
        .copied()
        .collect()
}

#[cfg(test)]
mod tests {
    #[test]
    fn triangles_on_hidden_joints_are_dropped() {
        // four vertices: 0, 1 on joint 0 (body), 2 mostly on joint 1 (head), 3 split 50/50
        let joints = [[0, 0, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]];
        let weights = [
            [1.0, 0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
            [0.8, 0.2, 0.0, 0.0],
            [0.5, 0.5, 0.0, 0.0],
        ];
        let hidden = [false, true];
        let idx = [0, 1, 3, 0, 1, 2, 1, 3, 2];
        let kept = super::triangles_without_joints(&idx, &joints, &weights, &hidden);
        assert_eq!(kept, vec![0, 1, 3]);
        // nothing hidden keeps everything
        assert_eq!(
            super::triangles_without_joints(&idx, &joints, &weights, &[false, false]),
            idx.to_vec()
        );
    }
}
