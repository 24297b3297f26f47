//! Helpers shared by the integration tests.

use sage_motion::features::SparseFeatures;

/// Smooth synthetic tracker features: a standing body swaying, built through sage_motion so the
/// layout is the real one.
pub fn features(n: usize) -> SparseFeatures {
    use glam::{Quat, Vec3};
    let clip = sage_motion::Clip {
        name: "sway".into(),
        subject: "t".into(),
        source: "test".into(),
        dataset: String::new(),
        fps: 60.0,
        local_rotations: (0..n + 1)
            .map(|i| {
                let a = i as f32 * 0.05;
                let mut r = [Quat::IDENTITY; 22];
                r[0] = Quat::from_rotation_z(0.3 * a.sin()) * sage_body::BEVY_TO_MODEL;
                r[16] = Quat::from_rotation_z(-1.0 + 0.2 * a.cos());
                r[17] = Quat::from_rotation_z(1.0 - 0.2 * a.sin());
                r
            })
            .collect(),
        root_translation: (0..n + 1)
            .map(|i| Vec3::new(0.01 * i as f32, 0.0, 0.95))
            .collect(),
    };
    SparseFeatures::from_clip(&clip, &sage_body::Skeleton::smpl_mean())
}
