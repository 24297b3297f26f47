//! Headless: every test character (assets/characters) driven by the plugin over a recording,
//! its skeleton built from the file (no glTF scene, no renderer): the character's own wrists on
//! the hand trackers every frame, no joint below the floor, nothing NaN.

use bevy::ecs::system::RunSystemOnce;
use bevy::prelude::*;
use sage_avatar::plugin::character::{CharacterRig, SageCharacter, SpawnSageCharacter};
use sage_avatar::plugin::{
    BodyPose, HeadHeight, PoseSource, SageAvatar, TrackerSamples, spawn_playback_trackers,
};
use sage_motion::recording::Recording;
use std::sync::Arc;

mod common;
use common::{app, asset};

fn drive(file: &str) {
    let rig = Arc::new(CharacterRig::from_path(asset(file), None).unwrap());
    let mut rec = Recording::from_path(asset("recordings/12_01.sagerec")).unwrap();
    rec.frames.truncate(240);
    let rec = Arc::new(rec);
    let mut app = app(72.0);
    let r2 = rig.clone();
    let (avatar, player) = app
        .world_mut()
        .run_system_once(move |mut commands: Commands| {
            let settings = SageAvatar::default().with_head_height(HeadHeight::Model);
            let a = commands
                .spawn_sage_character(settings, r2.clone(), None)
                .avatar;
            let p = spawn_playback_trackers(&mut commands, a, rec.clone());
            (a, p)
        })
        .unwrap();
    app.world_mut()
        .get_mut::<sage_avatar::plugin::RecordingPlayer>(player)
        .unwrap()
        .looping = false;
    let trackers = app
        .world()
        .get::<sage_avatar::plugin::RecordingPlayer>(player)
        .unwrap()
        .trackers;
    let body_bone = rig.map.bones[0].unwrap();
    let (mut checked, mut worst, mut lowest, mut worst_head) = (0, 0.0f32, f32::INFINITY, 0.0f32);
    for _ in 0..260 {
        app.update();
        let body = app.world().get::<BodyPose>(avatar).unwrap();
        if body.source != PoseSource::Estimated || body.tick < 2 {
            continue;
        }
        let now = app.world().resource::<Time<Real>>().elapsed_secs_f64();
        let c = app.world().get::<SageCharacter>(avatar).unwrap().clone();
        let g = |e: Entity| {
            app.world()
                .get::<GlobalTransform>(e)
                .unwrap()
                .compute_transform()
        };
        for (k, &e) in c.joints.iter().enumerate() {
            let t = g(e);
            assert!(
                t.translation.is_finite() && t.rotation.is_finite(),
                "joint {k}"
            );
            if rig.source.descends_from(k, body_bone) {
                lowest = lowest.min(t.translation.y);
            }
        }
        let stale = [1, 2].iter().any(|&k| {
            let s = app.world().get::<TrackerSamples>(trackers[k]).unwrap();
            s.latest().is_none_or(|l| l.time < now - 2.0 / 60.0)
        });
        if stale {
            continue; // the recording has ended: the display pass no longer follows it
        }
        for k in 0..2 {
            let (want, _) = app
                .world()
                .get::<TrackerSamples>(trackers[k + 1])
                .unwrap()
                .sample_at(now)
                .unwrap();
            let got = g(c.joints[rig.map.bones[20 + k].unwrap()]).translation;
            worst = worst.max(got.distance(want));
        }
        let (head, _) = app
            .world()
            .get::<TrackerSamples>(trackers[0])
            .unwrap()
            .sample_at(now)
            .unwrap();
        let got = g(c.joints[rig.map.bones[15].unwrap()]).translation;
        worst_head = worst_head.max(got.distance(head));
        checked += 1;
    }
    println!(
        "{file}: {checked} frames, worst wrist {:.3} mm from its tracker, head joint at most {:.1} mm from the head tracker, lowest joint {lowest:.4} m",
        worst * 1000.0,
        worst_head * 1000.0
    );
    assert!(checked > 150, "{checked}");
    assert!(
        worst <= 1e-3,
        "{file}: a wrist {:.2} mm off its tracker",
        worst * 1000.0
    );
    assert!(
        lowest >= -1e-3,
        "{file}: a joint {lowest} m below the floor"
    );
}

#[test]
fn kaykit_mannequin_follows_the_trackers() {
    drive("characters/kaykit-mannequin/manny_med_mod.gltf");
}

#[test]
fn robot_expressive_follows_the_trackers() {
    drive("characters/robot-expressive/RobotExpressive.glb");
}

#[test]
fn male_base_mesh_follows_the_trackers() {
    drive("characters/male-base-mesh/male_base_mesh.glb");
}

#[test]
fn vrm_fixture_follows_the_trackers() {
    drive("characters/vrm0-sphere-fixture/sphere.vrm");
}

/// The model sees only the trackers: an avatar driving a character gets the same estimate as a
/// mannequin avatar on the same input, here also moved 2 m sideways.
#[test]
fn a_character_avatar_gets_the_mannequins_estimate() {
    use sage_avatar::plugin::SpawnSageAvatar;
    let rig = Arc::new(
        CharacterRig::from_path(asset("characters/male-base-mesh/male_base_mesh.glb"), None)
            .unwrap(),
    );
    let mut rec = Recording::from_path(asset("recordings/135_09.sagerec")).unwrap();
    rec.frames.truncate(200);
    let mut moved = rec.clone();
    for f in &mut moved.frames {
        for p in &mut f.poses {
            p.position.x += 2.0;
        }
    }
    let (rec, moved) = (Arc::new(rec), Arc::new(moved));
    let mut app = app(72.0);
    let (m, c) = app
        .world_mut()
        .run_system_once(move |mut commands: Commands| {
            let settings = SageAvatar::default().with_head_height(HeadHeight::Model);
            let m = commands.spawn_sage_avatar(settings.clone()).root;
            spawn_playback_trackers(&mut commands, m, rec.clone());
            let c = commands
                .spawn_sage_character(settings, rig.clone(), None)
                .avatar;
            spawn_playback_trackers(&mut commands, c, moved.clone());
            (m, c)
        })
        .unwrap();
    let mut compared = 0;
    for _ in 0..200 {
        app.update();
        let a = app.world().get::<BodyPose>(m).unwrap();
        let b = app.world().get::<BodyPose>(c).unwrap();
        let (Some(ea), Some(eb)) = (&a.estimate, &b.estimate) else {
            continue;
        };
        assert_eq!(a.tick, b.tick);
        for j in 1..22 {
            let d = ea.local_rotations[j].angle_between(eb.local_rotations[j]);
            assert!(d < 1e-3, "tick {}: joint {j} differs by {d} rad", a.tick);
        }
        compared += 1;
    }
    assert!(compared > 100, "{compared}");
}
