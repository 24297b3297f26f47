//! With the `gizmos` feature: skeleton and tracker debug drawing ([`SageDebugPlugin`]).

use crate::avatar::{BodyPose, PoseSource};
use crate::tracker::{Tracker, TrackerRole};
use bevy::prelude::*;
use sage_body::skeleton::PARENTS;

/// Draws every avatar's estimated skeleton (from [`BodyPose`]) and every tracker's pose.
#[derive(Default)]
pub struct SageDebugPlugin;

/// What [`SageDebugPlugin`] draws.
#[derive(Resource, Clone, Debug, Reflect)]
#[reflect(Resource, Debug, Default, Clone)]
pub struct SageGizmos {
    /// Bones of the estimated skeleton.
    pub skeleton: bool,
    /// Tracker markers (a small sphere and axes per tracker).
    pub trackers: bool,
    /// A ring around each foot the solve stage has planted.
    pub contacts: bool,
}

impl Default for SageGizmos {
    fn default() -> Self {
        Self {
            skeleton: true,
            trackers: true,
            contacts: true,
        }
    }
}

impl Plugin for SageDebugPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<SageGizmos>()
            .register_type::<SageGizmos>()
            .add_systems(PostUpdate, draw.after(TransformSystems::Propagate));
    }
}

fn draw(
    settings: Res<SageGizmos>,
    mut gizmos: Gizmos,
    bodies: Query<&BodyPose>,
    trackers: Query<(&Tracker, &GlobalTransform)>,
) {
    if settings.skeleton {
        for b in &bodies {
            let color = match b.source {
                PoseSource::Estimated => Color::srgb(0.1, 0.9, 0.4),
                PoseSource::Rest => continue,
                _ => Color::srgb(0.95, 0.5, 0.1),
            };
            for (j, p) in PARENTS.iter().enumerate().skip(1) {
                let p = p.expect("non-root");
                gizmos.line(b.positions[p], b.positions[j], color);
            }
        }
    }
    if settings.contacts {
        for b in &bodies {
            if b.source != PoseSource::Estimated {
                continue;
            }
            for (k, toe) in [sage_body::Joint::LeftFoot, sage_body::Joint::RightFoot]
                .into_iter()
                .enumerate()
            {
                if b.foot_contact[k] {
                    // a ring around the toe joint, at its height (visible above the floor)
                    let p = b.position(toe);
                    gizmos.circle(
                        Isometry3d::new(p, Quat::from_rotation_x(std::f32::consts::FRAC_PI_2)),
                        0.09,
                        Color::srgb(1.0, 0.85, 0.1),
                    );
                }
            }
        }
    }
    if settings.trackers {
        for (t, g) in &trackers {
            let color = match t.role {
                TrackerRole::Head => Color::srgb(0.9, 0.9, 0.2),
                TrackerRole::LeftHand => Color::srgb(0.2, 0.5, 1.0),
                TrackerRole::RightHand => Color::srgb(1.0, 0.3, 0.3),
            };
            let (_, r, p) = g.to_scale_rotation_translation();
            gizmos.sphere(Isometry3d::new(p, r), 0.04, color);
            gizmos.axes(Transform::from_translation(p).with_rotation(r), 0.08);
        }
    }
}
