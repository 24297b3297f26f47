//! `SageXrPlugin` without an OpenXR runtime: the XR spaces are entities with `bevy_mod_xr` /
//! `bevy_mod_openxr` components (`XrSpace`, the location flags) that the test moves and flags
//! itself, as the XR plugins would from a runtime's answers. The head is an OpenXR view pose
//! (`PoseKind::Device`), the hands wrist joint poses, all from a recording of a CMU test clip
//! (135_09, karate).

mod common;

use bevy::ecs::message::MessageCursor;
use bevy::ecs::system::RunSystemOnce;
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use bevy_mod_openxr::spaces::OxrSpaceLocationFlags;
use bevy_mod_xr::session::{XrState, XrTrackingRoot};
use bevy_mod_xr::spaces::{XrSpace, XrSpaceLocationFlags};
use common::asset;
use sage_avatar::plugin::prelude::*;
use sage_avatar::plugin::xr::{
    ReferenceSpaceKind, SageXrPlugin, SageXrSpace, XrRecenter, recenter_move,
};
use sage_avatar::plugin::{PoseSource, SpawnSageAvatar};
use sage_motion::recording::Recording;
use std::sync::Arc;
use std::time::Duration;

/// What the runtime says about the spaces at time `t`: whether the views are located, and a
/// transform applied to every pose (a LOCAL origin, a recenter).
#[derive(Resource)]
struct Runtime {
    rec: Arc<Recording>,
    views_valid_after: f64,
    pose: Box<dyn Fn(f64) -> Transform + Send + Sync>,
}

#[derive(Component)]
struct Played(TrackerRole);

fn rec() -> Arc<Recording> {
    Arc::new(Recording::from_path(asset("recordings/135_09.sagerec")).unwrap())
}

/// The OpenXR view pose whose head joint is `joint` (the inverse of `TrackerOffset::openxr_view`).
fn view_of(joint: (Vec3, Quat)) -> (Vec3, Quat) {
    let off = TrackerOffset::openxr_view();
    let rot = (joint.1 * off.rotation.inverse()).normalize();
    (joint.0 - rot * off.translation, rot)
}

/// The XR plugins' part: each space's transform and flags from the runtime at `Time<Real>`.
fn runtime(
    time: Res<Time<Real>>,
    rt: Res<Runtime>,
    mut q: Query<(
        &Played,
        &mut Transform,
        &mut XrSpaceLocationFlags,
        &mut OxrSpaceLocationFlags,
    )>,
) {
    let t = time.elapsed_secs_f64();
    let m = (rt.pose)(t);
    for (p, mut tf, mut flags, mut raw) in &mut q {
        let valid = p.0 != TrackerRole::Head || t >= rt.views_valid_after;
        if !valid {
            // before the runtime locates the views, the eyes hold the origin
            *tf = Transform::default();
            *flags = XrSpaceLocationFlags::default();
            raw.0 = openxr::SpaceLocationFlags::EMPTY;
            continue;
        }
        let joint = common::recording_pose(&rt.rec, p.0.index(), t);
        let (pos, rot) = if p.0 == TrackerRole::Head {
            view_of(joint)
        } else {
            joint
        };
        tf.translation = m.transform_point(pos);
        tf.rotation = (m.rotation * rot).normalize();
        *flags = XrSpaceLocationFlags {
            position_tracked: true,
            rotation_tracked: true,
        };
        raw.0 = openxr::SpaceLocationFlags::POSITION_VALID
            | openxr::SpaceLocationFlags::ORIENTATION_VALID
            | openxr::SpaceLocationFlags::POSITION_TRACKED
            | openxr::SpaceLocationFlags::ORIENTATION_TRACKED;
    }
}

/// An app at 60 Hz with the XR plugin, a running session, a tracking root, an avatar and its
/// three XR spaces.
fn xr_app(rt: Runtime, plugin: SageXrPlugin, head_height: HeadHeight) -> (App, Entity, Entity) {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        TransformPlugin,
        // headless: no gizmos to draw
        SagePlugins
            .set(
                SagePlugin::default()
                    .with_model_source(sage_avatar::plugin::ModelSource::Loaded(common::engine())),
            )
            .disable::<sage_avatar::plugin::SageDebugPlugin>(),
        plugin,
    ))
    .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
        1.0 / 60.0,
    )));
    app.finish();
    app.cleanup();
    app.insert_resource(XrState::Running)
        .insert_resource(rt)
        .add_systems(PreUpdate, runtime);
    let (avatar, root) = app
        .world_mut()
        .run_system_once(move |mut commands: Commands| {
            let a = commands
                .spawn_sage_avatar(
                    SageAvatar::default()
                        .with_seed(10)
                        .with_head_height(head_height)
                        .with_interpolation(false),
                )
                .root;
            let root = commands.spawn((XrTrackingRoot, Transform::default())).id();
            for (i, role) in TrackerRole::ALL.into_iter().enumerate() {
                let kind = if role == TrackerRole::Head {
                    PoseKind::Device
                } else {
                    PoseKind::Joint
                };
                // SAFETY: a handle the test makes up; no OpenXR call ever sees it
                let space = unsafe { XrSpace::from_raw(100 + i as u64) };
                let e = commands
                    .spawn((
                        space,
                        OxrSpaceLocationFlags::default(),
                        Played(role),
                        Tracker::new(role, a).with_kind(kind),
                    ))
                    .id();
                commands.entity(root).add_child(e);
            }
            (a, root)
        })
        .unwrap();
    (app, avatar, root)
}

fn drain<M: Message + Clone>(app: &App, cursor: &mut MessageCursor<M>) -> Vec<M> {
    cursor
        .read(app.world().resource::<Messages<M>>())
        .cloned()
        .collect()
}

/// Median of the recording's head-joint heights over [a, b) seconds.
fn median_head(rec: &Recording, a: f64, b: f64) -> f32 {
    let mut h: Vec<f32> = rec
        .frames
        .iter()
        .filter(|f| f.time >= a && f.time < b)
        .map(|f| f.poses[0].position.y)
        .collect();
    h.sort_by(f32::total_cmp);
    h[h.len() / 2]
}

#[test]
fn reference_spaces_best_first() {
    use ReferenceSpaceKind::*;
    assert_eq!(
        ReferenceSpaceKind::choose(&[Local, Stage, LocalFloor]),
        Some(LocalFloor)
    );
    assert_eq!(ReferenceSpaceKind::choose(&[Local, Stage]), Some(Stage));
    assert_eq!(ReferenceSpaceKind::choose(&[Local]), Some(Local));
    assert_eq!(ReferenceSpaceKind::choose(&[]), None);
    for k in ReferenceSpaceKind::PREFERENCE {
        assert_eq!(ReferenceSpaceKind::from_openxr(k.openxr()), Some(k));
    }
    assert_eq!(
        ReferenceSpaceKind::from_openxr(openxr::ReferenceSpaceType::VIEW),
        None
    );
    assert!(LocalFloor.floor_at_origin() && Stage.floor_at_origin() && !Local.floor_at_origin());
    assert_eq!(SageXrSpace::new(Local).floor_offset, None);
    assert_eq!(SageXrSpace::new(Stage).floor_offset, Some(0.0));
}

#[test]
fn calibration_waits_for_located_views() {
    let rec = rec();
    let rt = Runtime {
        rec: rec.clone(),
        views_valid_after: 2.0,
        pose: Box::new(|_| Transform::IDENTITY),
    };
    let (mut app, avatar, _) = xr_app(
        rt,
        SageXrPlugin::default(),
        HeadHeight::Calibrate { seconds: 1.0 },
    );
    app.insert_resource(SageXrSpace::new(ReferenceSpaceKind::Stage));
    let mut cursor = MessageCursor::<CalibrationDone>::default();
    let mut done = Vec::new();
    let mut sources = Vec::new();
    for _ in 0..(5.0 * 60.0) as usize {
        app.update();
        done.extend(drain(&app, &mut cursor));
        sources.push(app.world().get::<BodyPose>(avatar).unwrap().source);
    }
    // nothing is estimated before the views are located
    assert!(
        sources[..110].iter().all(|s| *s == PoseSource::Rest),
        "{:?}",
        &sources[..120]
    );
    assert_eq!(done.len(), 1, "{done:?}");
    // the median over the first second of located views (the calibration's window)
    let want = median_head(&rec, 2.0, 3.0);
    println!(
        "calibrated {:.3} m, the capture's {want:.3} m",
        done[0].head_height
    );
    assert!(
        (done[0].head_height - want).abs() < 0.02,
        "{done:?} vs {want}"
    );
    assert_eq!(*sources.last().unwrap(), PoseSource::Estimated);
}

#[test]
fn a_local_space_gets_its_floor_from_the_eye_height() {
    let rec = rec();
    // LOCAL: the origin where the head (the view) was at the start: every pose 1.6-odd m lower
    let start = view_of(common::recording_pose(&rec, 0, 0.0)).0;
    let rt = Runtime {
        rec: rec.clone(),
        views_valid_after: 0.0,
        pose: Box::new(move |_| Transform::from_xyz(-start.x, -start.y, -start.z)),
    };
    let plugin = SageXrPlugin {
        local_eye_height: start.y,
    };
    let (mut app, avatar, root) = xr_app(rt, plugin, HeadHeight::Calibrate { seconds: 1.0 });
    app.insert_resource(SageXrSpace::new(ReferenceSpaceKind::Local));
    let mut cursor = MessageCursor::<CalibrationDone>::default();
    let mut done = Vec::new();
    let mut lowest_toe = f32::INFINITY;
    let mut head_err = 0.0f32;
    for f in 0..(6.0 * 60.0) as usize {
        app.update();
        done.extend(drain(&app, &mut cursor));
        let body = app.world().get::<BodyPose>(avatar).unwrap();
        if f > 180 && body.source == PoseSource::Estimated {
            lowest_toe = lowest_toe.min(body.positions[10].y.min(body.positions[11].y));
            let t = f as f64 / 60.0;
            let want = common::recording_pose(&rec, 0, t).0.y;
            head_err = head_err.max((body.positions[15].y - want).abs());
        }
    }
    let space = *app.world().resource::<SageXrSpace>();
    let raised = app.world().get::<Transform>(root).unwrap().translation.y;
    println!(
        "root raised {raised:.3} m ({space:?}); calibrated {done:?}; lowest toe {lowest_toe:.3} m; head joint height off by at most {head_err:.3} m"
    );
    assert!((raised - start.y).abs() < 0.01, "{raised} vs {}", start.y);
    assert_eq!(space.floor_offset, Some(raised));
    // the calibration measures the height it was given, and the body stands on y = 0
    assert_eq!(done.len(), 1, "{done:?}");
    let want = median_head(&rec, 0.0, 1.0);
    assert!(
        (done[0].head_height - want).abs() < 0.02,
        "{done:?} vs {want}"
    );
    // (the toe joint stands a little above the floor: 2–3 cm)
    assert!(
        lowest_toe > -0.01 && lowest_toe < 0.05,
        "lowest toe {lowest_toe}"
    );
    assert!(head_err < 0.09, "head joint {head_err} m off its height");
}

#[test]
fn a_runtime_recenter_moves_the_origin_without_a_jump() {
    let rec = rec();
    // at 3 s the user recentres: the new origin is 1 m ahead and a quarter turn to the left
    let recenter = Transform::from_xyz(0.4, 0.0, -1.0).with_rotation(Quat::from_rotation_y(1.2));
    let at = 3.0;
    let rt = Runtime {
        rec: rec.clone(),
        views_valid_after: 0.0,
        pose: Box::new(move |t| {
            if t >= at {
                Transform::from_matrix(recenter.to_matrix().inverse())
            } else {
                Transform::IDENTITY
            }
        }),
    };
    let (mut app, avatar, _) = xr_app(rt, SageXrPlugin::default(), HeadHeight::Model);
    app.insert_resource(SageXrSpace::new(ReferenceSpaceKind::Stage));
    let mut teleports = MessageCursor::<TeleportDetected>::default();
    let mut seen = Vec::new();
    let mut before = None;
    let (mut worst, mut at_move) = (0.0f32, 0.0f32);
    let (rotation, translation) = recenter_move(&Transform::IDENTITY, &recenter);
    for f in 0..(5.0 * 60.0) as usize {
        // the runtime's clock in this update (`Time<Real>`'s first update has no delta)
        let now = f as f64 / 60.0;
        let moving = now >= at && now - 1.0 / 60.0 < at;
        if moving {
            // the runtime's event comes in the frame the poses move
            app.world_mut().write_message(XrRecenter {
                pose_in_previous_space: recenter,
            });
        }
        app.update();
        seen.extend(drain(&app, &mut teleports));
        let body = app.world().get::<BodyPose>(avatar).unwrap().clone();
        if body.source != PoseSource::Estimated {
            continue;
        }
        // (the model's first poses, while its window fills, settle quickly: judged after 1 s)
        if let Some(prev) = before.replace(body.positions)
            && f > 60
        {
            // from one frame to the next the body moves as the move says (then a little)
            let moved = if moving {
                prev.map(|p| rotation * p + translation)
            } else {
                prev
            };
            for (m, p) in moved.iter().zip(&body.positions) {
                let d = m.distance(*p);
                if moving {
                    at_move = at_move.max(d);
                } else {
                    worst = worst.max(d);
                }
            }
        }
    }
    println!(
        "teleports {seen:?}; largest joint step on the recenter's frame, the move taken out: {at_move:.3} m (on the other frames of this karate: {worst:.3} m)"
    );
    assert!(seen.is_empty(), "{seen:?}");
    assert!(
        at_move > 0.0 && at_move < 0.05,
        "a joint jumped {at_move} m"
    );
}

#[test]
fn recenter_move_maps_old_coordinates_to_new() {
    let root = Transform::from_xyz(0.0, 0.3, 0.0).with_rotation(Quat::from_rotation_y(0.5));
    let pose = Transform::from_xyz(1.0, 0.0, 2.0).with_rotation(Quat::from_rotation_y(-0.7));
    let (r, t) = recenter_move(&root, &pose);
    // a fixed point: old space coordinates p, new ones pose⁻¹ · p, world = root · space
    let p = Vec3::new(0.2, 1.5, -0.4);
    let world_old = root.transform_point(p);
    let world_new =
        root.transform_point(Transform::from_matrix(pose.to_matrix().inverse()).transform_point(p));
    assert!((r * world_old + t).distance(world_new) < 1e-5);
}
