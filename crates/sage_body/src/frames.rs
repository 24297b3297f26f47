//! The one conversion between the Bevy world frame and the model frame.
//!
//! * **Model frame** = AMASS world: right-handed, Z up, metres.
//! * **Bevy frame**: right-handed, Y up, metres.
//!
//! Bevy → model is the rotation Rx(+90°): `(x, y, z) ↦ (x, −z, y)`; model → Bevy is its inverse.
//! A global orientation (a rotation taking a joint's own frame to the world) changes by
//! left-multiplication; the joint's own frame does not change. BVH import, tracker recordings and
//! the Bevy plugin all call these functions; nothing re-derives them.

use glam::{Quat, Vec3};

/// Rx(+90°) as a quaternion: the rotation taking Bevy-frame vectors to model-frame vectors.
pub const BEVY_TO_MODEL: Quat = Quat::from_xyzw(
    std::f32::consts::FRAC_1_SQRT_2,
    0.0,
    0.0,
    std::f32::consts::FRAC_1_SQRT_2,
);

/// A Bevy-frame position (or direction) in the model frame: `(x, y, z) ↦ (x, −z, y)`.
pub fn bevy_to_model_pos(p: Vec3) -> Vec3 {
    Vec3::new(p.x, -p.z, p.y)
}

/// A model-frame position (or direction) in the Bevy frame: `(x, y, z) ↦ (x, z, −y)`.
pub fn model_to_bevy_pos(p: Vec3) -> Vec3 {
    Vec3::new(p.x, p.z, -p.y)
}

/// A Bevy-frame global orientation in the model frame (`BEVY_TO_MODEL * q`).
pub fn bevy_to_model_rot(q: Quat) -> Quat {
    (BEVY_TO_MODEL * q).normalize()
}

/// A model-frame global orientation in the Bevy frame (`BEVY_TO_MODEL⁻¹ * q`).
pub fn model_to_bevy_rot(q: Quat) -> Quat {
    (BEVY_TO_MODEL.conjugate() * q).normalize()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn up_maps_to_up() {
        assert!(bevy_to_model_pos(Vec3::Y).abs_diff_eq(Vec3::Z, 0.0));
        assert!(model_to_bevy_pos(Vec3::Z).abs_diff_eq(Vec3::Y, 0.0));
        // The quaternion and the position map agree.
        for v in [Vec3::X, Vec3::Y, Vec3::Z, Vec3::new(0.3, -1.2, 2.0)] {
            assert!((BEVY_TO_MODEL * v).abs_diff_eq(bevy_to_model_pos(v), 1e-6));
            assert!(model_to_bevy_pos(bevy_to_model_pos(v)).abs_diff_eq(v, 0.0));
        }
    }

    #[test]
    fn orientation_round_trip_and_consistency() {
        let q = Quat::from_euler(glam::EulerRot::YXZ, 0.4, -0.2, 1.1);
        let m = bevy_to_model_rot(q);
        assert!(
            model_to_bevy_rot(m).abs_diff_eq(q, 1e-6) || model_to_bevy_rot(m).abs_diff_eq(-q, 1e-6)
        );
        // A direction carried by the orientation converts like a position.
        let local = Vec3::new(0.1, 0.7, -0.3);
        assert!((m * local).abs_diff_eq(bevy_to_model_pos(q * local), 1e-5));
    }
}
