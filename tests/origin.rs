//! Teleports and snap turns: announced with `TrackingOriginMoved`, the body continues exactly as
//! if nothing had moved; unannounced, a jump beyond `teleport_distance` is detected and handled
//! the same way (`TeleportDetected`). Time: on the real clock (`SageClock::Real`, the default)
//! pausing or slowing the game's virtual time changes no pose; on the virtual clock the body
//! pauses and slows with the game.

use bevy::ecs::system::RunSystemOnce;
use bevy::prelude::*;
use sage_avatar::plugin::{
    BodyPose, HeadHeight, PoseKind, PoseSource, SageAvatar, SageClock, SageTime, SpawnSageAvatar,
    TeleportDetected, Tracker, TrackerRole, TrackerSample, TrackerSamples, TrackerSource,
    TrackingLost, TrackingOriginMoved, spawn_playback_trackers,
};
use sage_motion::recording::Recording;
use std::sync::Arc;

mod common;
use common::{app, asset};

/// Feeds the recording's frame of the current time to the trackers, moved by `mv` from frame
/// `at` on; announces the move when `announce`.
#[derive(Resource, Clone)]
struct Feed {
    rec: Arc<Recording>,
    trackers: [Entity; 3],
    avatar: Entity,
    at: usize,
    mv: Option<(Quat, Vec3)>,
    announce: bool,
    sent: bool,
}

fn feed(
    time: SageTime,
    mut f: ResMut<Feed>,
    mut s: Query<&mut TrackerSamples>,
    mut w: MessageWriter<TrackingOriginMoved>,
) {
    let now = time.now();
    let i = ((now * 60.0).round() as usize).min(f.rec.frames.len() - 1);
    let moved = f.mv.filter(|_| i >= f.at);
    if let Some((r, t)) = moved
        && f.announce
        && !f.sent
    {
        w.write(TrackingOriginMoved {
            avatar: f.avatar,
            rotation: r,
            translation: t,
            before: Some(now),
        });
        f.sent = true;
    }
    for k in 0..3 {
        let p = f.rec.frames[i].poses[k];
        let (pos, rot) = match moved {
            Some((r, t)) => (r * p.position + t, r * p.rotation),
            None => (p.position, p.rotation),
        };
        let _ = s.get_mut(f.trackers[k]).unwrap().push(TrackerSample {
            time: now,
            position: pos,
            rotation: rot,
        });
    }
}

fn run(mv: Option<(Quat, Vec3)>, announce: bool) -> (Vec<BodyPose>, usize) {
    let mut app = app(60.0);
    let rec = Arc::new(Recording::from_path(asset("recordings/12_01.sagerec")).unwrap());
    let (avatar, trackers) = app
        .world_mut()
        .run_system_once(|mut commands: Commands| {
            let a = commands
                .spawn_sage_avatar(
                    SageAvatar::default()
                        .with_head_height(HeadHeight::Model)
                        .with_interpolation(false),
                )
                .root;
            let t = TrackerRole::ALL.map(|role| {
                commands
                    .spawn((
                        Tracker::new(role, a)
                            .with_kind(PoseKind::Joint)
                            .with_source(TrackerSource::Samples),
                        TrackerSamples::default(),
                    ))
                    .id()
            });
            (a, t)
        })
        .unwrap();
    app.insert_resource(Feed {
        rec,
        trackers,
        avatar,
        at: 120,
        mv,
        announce,
        sent: false,
    })
    .add_systems(
        Update,
        feed.before(sage_avatar::plugin::SageSystems::Gather),
    );
    let mut out = Vec::new();
    let mut detected = 0;
    for _ in 0..220 {
        app.update();
        let b = app.world().get::<BodyPose>(avatar).unwrap().clone();
        if b.estimate.is_some() && out.last().is_none_or(|l: &BodyPose| l.tick != b.tick) {
            out.push(b);
        }
        detected += app
            .world_mut()
            .resource_mut::<Messages<TeleportDetected>>()
            .drain()
            .count();
    }
    (out, detected)
}

fn angle(a: Quat, b: Quat) -> f32 {
    2.0 * (a.conjugate() * b).xyz().length().min(1.0).asin()
}

/// The worst joint-rotation difference (joints 1–21, the model's raw estimate) after the move.
fn worst(a: &[BodyPose], b: &[BodyPose]) -> f32 {
    let mut w = 0.0f32;
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.tick, y.tick);
        let (ex, ey) = (x.estimate.as_ref().unwrap(), y.estimate.as_ref().unwrap());
        for j in 1..22 {
            w = w.max(angle(ex.local_rotations[j], ey.local_rotations[j]));
        }
    }
    w
}

#[test]
fn an_announced_snap_turn_and_teleport_change_nothing() {
    let (still, _) = run(None, false);
    let mv = (Quat::from_rotation_y(1.2), Vec3::new(4.0, 0.0, -3.0));
    let (told, _) = run(Some(mv), true);
    let (untold, detected) = run(Some(mv), false);
    let (w_told, w_untold) = (worst(&still, &told), worst(&still, &untold));
    println!(
        "announced: worst {w_told} rad; a 5 m jump with a turn unannounced: {w_untold} rad, detected {detected}×"
    );
    assert!(still.len() > 150);
    assert!(w_told < 1e-4, "{w_told}");
    // the unannounced jump is caught as a teleport (translation only: the turn is not known)
    assert_eq!(detected, 1);
    // and the body after the move follows the new origin: the shown pelvis moved with it
    let last = told.last().unwrap();
    let last_still = still.last().unwrap();
    let want = mv.0 * last_still.positions[0] + mv.1;
    assert!(
        last.positions[0].distance(want) < 0.02,
        "{} vs {}",
        last.positions[0],
        want
    );
}

#[test]
fn an_unannounced_teleport_is_detected_and_leaves_the_pose() {
    let (still, _) = run(None, false);
    let (jumped, detected) = run(Some((Quat::IDENTITY, Vec3::new(6.0, 0.0, 2.0))), false);
    let w = worst(&still, &jumped);
    println!("unannounced 6.3 m teleport: detected {detected}×, worst joint {w} rad");
    assert_eq!(detected, 1);
    // interpolation of the samples around the jump can leave one step partly moved
    assert!(w < 0.05, "{w}");
}

// ---- time: the plugin's clock (`SageClock`) ------------------------------------------------

/// What the game does to its virtual clock at an update.
#[derive(Clone, Copy)]
enum Game {
    Run,
    Pause,
    Resume,
    Speed(f64),
}

/// A recording player on the shipped weights at 60 Hz for `updates` frames, with `events[i]`
/// applied to `Time<Virtual>` before update `i`: the model-rate poses and the TrackingLost count.
fn clock_run(clock: SageClock, updates: usize, events: &[(usize, Game)]) -> (Vec<BodyPose>, usize) {
    let mut app = common::app_with(60.0, |p| p.with_clock(clock));
    let rec = Arc::new(Recording::from_path(asset("recordings/12_01.sagerec")).unwrap());
    let avatar = app
        .world_mut()
        .run_system_once(move |mut commands: Commands| {
            let a = commands
                .spawn_sage_avatar(
                    SageAvatar::default()
                        .with_head_height(HeadHeight::Model)
                        .with_interpolation(false),
                )
                .root;
            spawn_playback_trackers(&mut commands, a, rec.clone());
            a
        })
        .unwrap();
    let mut out: Vec<BodyPose> = Vec::new();
    let mut lost = 0;
    for i in 0..updates {
        for (_, g) in events.iter().filter(|(at, _)| *at == i) {
            let mut v = app.world_mut().resource_mut::<Time<Virtual>>();
            match g {
                Game::Run => {}
                Game::Pause => v.pause(),
                Game::Resume => v.unpause(),
                Game::Speed(s) => v.set_relative_speed_f64(*s),
            }
        }
        app.update();
        let b = app.world().get::<BodyPose>(avatar).unwrap();
        if b.source == PoseSource::Estimated && out.last().is_none_or(|l| l.tick != b.tick) {
            out.push(b.clone());
        }
        lost += app
            .world_mut()
            .resource_mut::<Messages<TrackingLost>>()
            .drain()
            .count();
    }
    (out, lost)
}

fn same_poses(a: &[BodyPose], b: &[BodyPose]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.tick, y.tick);
        assert_eq!(x.local_rotations, y.local_rotations, "tick {}", x.tick);
        assert_eq!(x.positions, y.positions, "tick {}", x.tick);
    }
}

#[test]
fn on_the_real_clock_pausing_or_slowing_the_game_changes_nothing() {
    let (free, lost) = clock_run(SageClock::Real, 200, &[(0, Game::Run)]);
    assert_eq!(lost, 0);
    assert!(free.len() >= 190, "{} steps", free.len());
    // paused for 1.5 s in the middle: the body goes on, step for step the same
    let (paused, lost) = clock_run(
        SageClock::Real,
        200,
        &[(60, Game::Pause), (150, Game::Resume)],
    );
    assert_eq!(lost, 0, "pausing the game lost tracking");
    same_poses(&free, &paused);
    // the game at a quarter of its speed: the same
    let (slow, _) = clock_run(SageClock::Real, 200, &[(40, Game::Speed(0.25))]);
    same_poses(&free, &slow);
}

#[test]
fn on_the_virtual_clock_the_body_pauses_and_slows_with_the_game() {
    let (free, _) = clock_run(SageClock::Virtual, 200, &[(0, Game::Run)]);
    let (paused, lost) = clock_run(
        SageClock::Virtual,
        200,
        &[(60, Game::Pause), (150, Game::Resume)],
    );
    // no steps while paused (90 frames), no loss reported (its clock stood still), and the
    // steps it did run are the unpaused run's (the recording pauses with the game)
    assert_eq!(lost, 0);
    assert!(
        paused.len() + 85 <= free.len() && paused.len() + 95 >= free.len(),
        "{} steps paused against {} free",
        paused.len(),
        free.len()
    );
    same_poses(&free[..paused.len()], &paused);
    // at a quarter of the speed: a quarter of the steps after the change
    let (slow, _) = clock_run(SageClock::Virtual, 200, &[(40, Game::Speed(0.25))]);
    let after = slow.len() - free.iter().filter(|p| p.tick < 40).count();
    assert!(
        (35..=45).contains(&after),
        "{after} steps after slowing down"
    );
}
