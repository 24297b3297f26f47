//! Windows of sparse features as the networks take them, and the input canonicalisation.
//!
//! A window is `T = 20` feature frames of 54 values (`sage_motion::features`), i.e. the model's
//! `(T, 3, 18)`. [`Canonicalization::World`] leaves it as it is (the paper). The head-relative
//! variants subtract the head's horizontal position at the window's last frame from every tracker
//! position, and `HeadRelativeYaw` also turns everything about the vertical so the head's heading
//! at the last frame is fixed; the predicted root orientation is turned back by the same yaw.

use crate::config::Canonicalization;
use glam::{Quat, Vec3};
use sage_body::rotation::{quat_to_rot6d, rot6d_to_quat};
use sage_motion::features::{FEATURE_DIM, NUM_TRACKERS, PER_TRACKER};

/// Canonicalises a window in place (`frames × 54`); returns the yaw (radians) that was removed.
pub fn canonicalize(window: &mut [f32], mode: Canonicalization) -> f32 {
    let frames = window.len() / FEATURE_DIM;
    if frames == 0 || mode == Canonicalization::World {
        return 0.0;
    }
    let last = &window[(frames - 1) * FEATURE_DIM..frames * FEATURE_DIM];
    let head = Vec3::new(last[12], last[13], 0.0);
    let yaw = if mode == Canonicalization::HeadRelativeYaw {
        let r: [f32; 6] = last[0..6].try_into().expect("6 values");
        let f = rot6d_to_quat(&r) * Vec3::Z; // SMPL head looks along its +Z
        if f.x.hypot(f.y) > 1e-4 {
            f.y.atan2(f.x)
        } else {
            0.0
        }
    } else {
        0.0
    };
    let turn = Quat::from_rotation_z(-yaw);
    for t in 0..frames {
        for k in 0..NUM_TRACKERS {
            let o = t * FEATURE_DIM + k * PER_TRACKER;
            let v = &mut window[o..o + PER_TRACKER];
            let p = turn * (Vec3::new(v[12], v[13], v[14]) - head);
            v[12..15].copy_from_slice(&p.to_array());
            if yaw != 0.0 {
                let r: [f32; 6] = v[0..6].try_into().expect("6 values");
                v[0..6].copy_from_slice(&quat_to_rot6d(turn * rot6d_to_quat(&r)));
                let d = turn * Vec3::new(v[15], v[16], v[17]);
                v[15..18].copy_from_slice(&d.to_array());
                // R(t-1)ᵀ R(t) is unchanged by a constant turn on the left
            }
        }
    }
    yaw
}

#[cfg(test)]
mod tests {
    use super::*;

    fn window() -> Vec<f32> {
        let mut w = vec![0.0; 2 * FEATURE_DIM];
        for t in 0..2 {
            for k in 0..3 {
                let o = t * FEATURE_DIM + k * PER_TRACKER;
                let r = Quat::from_rotation_z(0.7) * sage_body::BEVY_TO_MODEL;
                w[o..o + 6].copy_from_slice(&quat_to_rot6d(r));
                w[o + 6..o + 12].copy_from_slice(&quat_to_rot6d(Quat::IDENTITY));
                w[o + 12..o + 15].copy_from_slice(&[1.0 + t as f32, 2.0 + k as f32, 1.5]);
                w[o + 15..o + 18].copy_from_slice(&[0.01, 0.0, 0.0]);
            }
        }
        w
    }

    #[test]
    fn world_is_identity_and_head_relative_centres_the_head() {
        let mut w = window();
        let orig = w.clone();
        assert_eq!(canonicalize(&mut w, Canonicalization::World), 0.0);
        assert_eq!(w, orig);
        canonicalize(&mut w, Canonicalization::HeadRelative);
        let last = FEATURE_DIM;
        assert!((w[last + 12]).abs() < 1e-6 && (w[last + 13]).abs() < 1e-6);
        assert!((w[last + 14] - 1.5).abs() < 1e-6, "height is kept");
        assert_eq!(w[..12], orig[..12]);
    }

    #[test]
    fn yaw_removes_the_heading() {
        let mut w = window();
        let yaw = canonicalize(&mut w, Canonicalization::HeadRelativeYaw);
        // the head (rotated 0.7 about z, facing along its +Z → world −Y turned by 0.7) now faces +X
        let r: [f32; 6] = w[FEATURE_DIM..FEATURE_DIM + 6].try_into().unwrap();
        let f = rot6d_to_quat(&r) * Vec3::Z;
        assert!(f.y.abs() < 1e-5 && f.x > 0.99, "{f:?}");
        assert!(
            (yaw - (0.7 - std::f32::consts::FRAC_PI_2)).abs() < 1e-5,
            "{yaw}"
        );
        // velocities turned too, length kept
        let v = Vec3::new(w[15], w[16], w[17]);
        assert!((v.length() - 0.01).abs() < 1e-6);
    }
}
