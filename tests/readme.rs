//! The README's plugin example, built as it is shown (`add_plugins`, three `Tracker` entities
//! with device poses, `BodyPose` read after `SageSystems::Apply`), headless: `MinimalPlugins`
//! instead of `DefaultPlugins`, the bundled weights, manual 60 Hz time steps, and a system that
//! moves the three tracked entities as a headset and controllers would on a recorded walk.
#![cfg(all(feature = "plugin", feature = "bundled-weights"))]

use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use sage_avatar::prelude::*;
use std::time::Duration;

/// The README's avatar, for the systems below to find.
#[derive(Resource)]
struct Player(Entity);

/// README `setup`, word for word, plus the resource.
fn setup(mut commands: Commands) {
    let avatar = commands.spawn_sage_avatar(SageAvatar::default()).root;
    commands.spawn((
        Transform::default(),
        Tracker::new(TrackerRole::Head, avatar).with_kind(PoseKind::Device),
    ));
    commands.spawn((
        Transform::default(),
        Tracker::new(TrackerRole::LeftHand, avatar).with_kind(PoseKind::Device),
    ));
    commands.spawn((
        Transform::default(),
        Tracker::new(TrackerRole::RightHand, avatar).with_kind(PoseKind::Device),
    ));
    commands.insert_resource(Player(avatar));
}

/// The device poses a headset and controllers would report for a recorded walk (12_01): each
/// recorded joint pose turned back through the documented OpenXR offsets.
#[derive(Resource)]
struct Walk(sage_avatar::motion::recording::Recording);

fn move_trackers(
    time: Res<Time>,
    walk: Res<Walk>,
    mut trackers: Query<(&Tracker, &mut Transform)>,
) {
    let frames = &walk.0.frames;
    let i = ((time.elapsed_secs_f64() * 60.0).round() as usize).min(frames.len() - 1);
    for (tr, mut tf) in &mut trackers {
        let joint = frames[i].poses[tr.role.index()];
        let off = TrackerOffset::default_for(PoseKind::Device, tr.role);
        // joint = device ∘ offset, so device = joint ∘ offset⁻¹
        let rotation = (joint.rotation * off.rotation.inverse()).normalize();
        *tf = Transform::from_translation(joint.position - rotation * off.translation)
            .with_rotation(rotation);
    }
}

/// What a game reads after `SageSystems::Apply`.
#[derive(Resource, Default)]
struct Seen(Vec<BodyPose>);

fn read_pose(player: Res<Player>, poses: Query<&BodyPose>, mut seen: ResMut<Seen>) {
    if let Ok(p) = poses.get(player.0) {
        seen.0.push(p.clone());
    }
}

#[test]
fn the_readme_app_runs_headless_and_puts_the_wrists_on_the_controllers() {
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, TransformPlugin, SagePlugins))
        .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
            1.0 / 60.0,
        )))
        .init_resource::<Seen>()
        .insert_resource(Walk(
            sage_avatar::motion::recording::Recording::from_path(
                std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join("assets/recordings/12_01.sagerec"),
            )
            .unwrap(),
        ))
        .add_systems(Startup, setup)
        .add_systems(Update, move_trackers.before(SageSystems::Gather))
        .add_systems(Update, read_pose.after(SageSystems::Apply));
    for _ in 0..240 {
        app.update();
    }
    let seen = app.world().resource::<Seen>().0.clone();
    assert_eq!(seen.len(), 240, "BodyPose read every frame");
    let estimated: Vec<&BodyPose> = seen
        .iter()
        .filter(|p| p.source == PoseSource::Estimated)
        .collect();
    // the default calibrates the user's height for 1 s first, then estimates every frame
    assert!(
        estimated.len() >= 150,
        "{} estimated frames",
        estimated.len()
    );
    for p in &estimated {
        assert!(p.positions.iter().all(|v| v.is_finite()));
        assert!(p.local_rotations.iter().all(|q| q.is_finite()));
    }
    // what the system read after Apply is the pose the avatar holds at the end of the frame
    let last = app
        .world()
        .get::<BodyPose>(app.world().resource::<Player>().0)
        .unwrap()
        .clone();
    assert_eq!(seen.last().unwrap().tick, last.tick);
    assert_eq!(seen.last().unwrap().positions, last.positions);
    // the wrists are on the controllers (the grip offset applied), the head under the headset
    let world = app.world_mut();
    let mut q = world.query::<(&Tracker, &GlobalTransform)>();
    let targets: Vec<(TrackerRole, Vec3)> = q
        .iter(world)
        .map(|(tr, g)| {
            let (_, r, t) = g.to_scale_rotation_translation();
            (tr.role, tr.offset.apply(t, r).0)
        })
        .collect();
    let joint = |role| match role {
        TrackerRole::Head => Joint::Head,
        TrackerRole::LeftHand => Joint::LeftWrist,
        TrackerRole::RightHand => Joint::RightWrist,
    };
    for (role, target) in targets {
        let d = last.positions[joint(role).index()].distance(target);
        let limit = if role == TrackerRole::Head {
            0.05
        } else {
            0.005
        };
        assert!(d < limit, "{role:?}: {d} m from its tracker");
    }
    // replicated to another player in 144 bytes: the same body, rebuilt by FK on the rig
    let bytes = last.packed().to_bytes();
    assert_eq!(bytes.len(), 144);
    let (rotations, pelvis) = sage_avatar::body::PackedPose::from_bytes(&bytes)
        .unwrap()
        .unpack();
    let player = app.world().resource::<Player>().0;
    let avatar = app.world().get::<SageAvatar>(player).unwrap();
    let runtime = app
        .world()
        .get::<sage_avatar::plugin::AvatarRuntime>(player)
        .unwrap();
    let scale = runtime
        .user_head_height()
        .unwrap_or_else(sage_avatar::plugin::model_head_height)
        / avatar.rig_head_height();
    let rebuilt =
        sage_avatar::body::forward_kinematics(&avatar.rig.scaled(scale), &rotations, pelvis);
    for j in 0..22 {
        let d = rebuilt.positions[j].distance(last.positions[j]);
        assert!(d < 1e-3, "joint {j}: {d} m");
    }
    // a body: the pelvis under the head, a foot on the floor
    for p in &estimated {
        let y = |j: Joint| p.positions[j.index()].y;
        assert!(y(Joint::Head) - y(Joint::Pelvis) > 0.4, "tick {}", p.tick);
    }
    let grounded = estimated
        .iter()
        .filter(|p| {
            let foot = |j: Joint| p.positions[j.index()].y;
            // the toe joint sits ~3 cm above the sole
            foot(Joint::LeftFoot).min(foot(Joint::RightFoot)) < 0.06
        })
        .count();
    assert!(
        grounded * 10 >= estimated.len() * 9,
        "a foot on the floor in {grounded} of {} frames",
        estimated.len()
    );
}
