//! Forward kinematics on the SMPL-22 tree.
//!
//! `global[0] = local[0]` (the root orientation is global, as AMASS `root_orient`),
//! `global[j] = global[parent] * local[j]`, `pos[0] = root_translation`,
//! `pos[j] = pos[parent] + global[parent] * offsets[j]`.
//! Rotations are unit quaternions; positions are in the frame the root orientation maps to
//! (the model frame for clips).

use crate::skeleton::{NUM_JOINTS, PARENTS, Skeleton};
use glam::{Quat, Vec3};

/// Global rotations and joint positions of one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FkFrame {
    /// Global (world) rotation of every joint.
    pub global_rotations: [Quat; NUM_JOINTS],
    /// World position of every joint.
    pub positions: [Vec3; NUM_JOINTS],
}

/// Forward kinematics of one frame.
pub fn forward_kinematics(
    skeleton: &Skeleton,
    local_rotations: &[Quat; NUM_JOINTS],
    root_translation: Vec3,
) -> FkFrame {
    let mut g = [Quat::IDENTITY; NUM_JOINTS];
    let mut p = [Vec3::ZERO; NUM_JOINTS];
    g[0] = local_rotations[0];
    p[0] = root_translation;
    for j in 1..NUM_JOINTS {
        let parent = PARENTS[j].expect("non-root joint has a parent");
        g[j] = g[parent] * local_rotations[j];
        p[j] = p[parent] + g[parent] * skeleton.offsets[j];
    }
    FkFrame {
        global_rotations: g,
        positions: p,
    }
}

/// Forward kinematics of every frame of a clip (`local.len()` must equal `root_translation.len()`).
pub fn forward_kinematics_clip(
    skeleton: &Skeleton,
    local_rotations: &[[Quat; NUM_JOINTS]],
    root_translation: &[Vec3],
) -> Vec<FkFrame> {
    assert_eq!(
        local_rotations.len(),
        root_translation.len(),
        "one root translation per frame"
    );
    local_rotations
        .iter()
        .zip(root_translation)
        .map(|(l, t)| forward_kinematics(skeleton, l, *t))
        .collect()
}

/// Local rotations from global ones: `local[j] = global[parent]⁻¹ * global[j]`.
pub fn global_to_local(global: &[Quat; NUM_JOINTS]) -> [Quat; NUM_JOINTS] {
    let mut l = [Quat::IDENTITY; NUM_JOINTS];
    l[0] = global[0];
    for j in 1..NUM_JOINTS {
        let parent = PARENTS[j].expect("non-root joint has a parent");
        l[j] = (global[parent].conjugate() * global[j]).normalize();
    }
    l
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rest_pose_reproduces_offsets() {
        let s = Skeleton::smpl_mean();
        let root = Vec3::new(0.5, -1.0, 0.9);
        let f = forward_kinematics(&s, &[Quat::IDENTITY; NUM_JOINTS], root);
        let rest = s.rest_positions();
        for j in 0..NUM_JOINTS {
            assert!(f.positions[j].abs_diff_eq(root + rest[j], 1e-6));
            assert_eq!(f.global_rotations[j], Quat::IDENTITY);
            if let Some(p) = PARENTS[j] {
                assert!((f.positions[j] - f.positions[p]).abs_diff_eq(s.offsets[j], 1e-6));
            }
        }
    }

    #[test]
    fn elbow_bend_moves_only_the_forearm_chain() {
        let s = Skeleton::smpl_mean();
        let mut l = [Quat::IDENTITY; NUM_JOINTS];
        // bend the left elbow 90° about the body's up axis
        l[18] = Quat::from_rotation_y(std::f32::consts::FRAC_PI_2);
        let f = forward_kinematics(&s, &l, Vec3::ZERO);
        let rest = forward_kinematics(&s, &[Quat::IDENTITY; NUM_JOINTS], Vec3::ZERO);
        for j in 0..NUM_JOINTS {
            if j != 20 {
                assert!(f.positions[j].abs_diff_eq(rest.positions[j], 1e-6), "{j}");
            }
        }
        // the wrist offset (mostly +X) is rotated to −Z by Ry(90°)
        let d = f.positions[20] - f.positions[18];
        let want = Quat::from_rotation_y(std::f32::consts::FRAC_PI_2) * s.offsets[20];
        assert!(d.abs_diff_eq(want, 1e-6));
        assert!(d.z < -0.25);
    }

    #[test]
    fn global_local_round_trip() {
        let s = Skeleton::smpl_mean();
        let mut l = [Quat::IDENTITY; NUM_JOINTS];
        for (j, q) in l.iter_mut().enumerate() {
            *q = Quat::from_euler(glam::EulerRot::XYZ, 0.1 * j as f32, -0.05 * j as f32, 0.3);
        }
        let f = forward_kinematics(&s, &l, Vec3::ZERO);
        let back = global_to_local(&f.global_rotations);
        for j in 0..NUM_JOINTS {
            assert!(crate::rotation::angle_between(back[j], l[j]) < 1e-3);
        }
        let clip = forward_kinematics_clip(&s, &[l, l], &[Vec3::ZERO, Vec3::X]);
        assert!(clip[1].positions[5].abs_diff_eq(f.positions[5] + Vec3::X, 1e-6));
    }

    #[test]
    fn offsets_are_a_parameter() {
        let s = Skeleton::smpl_mean().scaled(2.0);
        let f = forward_kinematics(&s, &[Quat::IDENTITY; NUM_JOINTS], Vec3::ZERO);
        let base = Skeleton::smpl_mean().rest_positions();
        assert!(f.positions[15].abs_diff_eq(base[15] * 2.0, 1e-6));
    }
}
