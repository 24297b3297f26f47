//! Seeded fault injection into the plugin's inputs (headless): a walking avatar fed by tracker
//! samples, and every few frames a fault — NaN / Inf / 1e30 positions, zero, denormal and
//! non-unit quaternions, time stamps backwards, repeated and far in the future, hitches of 1 ms
//! to 2 s, 100 m teleports, trackers despawned and respawned, a tracker pointing at a despawned
//! or a non-avatar entity, a second avatar despawned mid-stream, the weights swapped at run time
//! (SAGE, SAGE loaded again, a regression baseline), the avatar's own model switched (`tiny`, a
//! baseline, back to the shared one) and recordings started into writers that fail after a few
//! bytes. No panic, every pose finite, every failed recording reported once with
//! every line it wrote readable, and once good input returns the body tracks again within a
//! stated time.

use bevy::ecs::system::RunSystemOnce;
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use sage_avatar::plugin::{
    AvatarModel, BodyPose, HeadHeight, PoseKind, PoseSource, RecordingSaved, SageAvatar, SageModel,
    SageTime, SpawnSageAvatar, StartRecording, Tracker, TrackerRole, TrackerSample, TrackerSamples,
    TrackerSource,
};
use sage_model::Engine;
use sage_motion::recording::Recording;
use sage_testkit::Rng;
use std::sync::{Arc, Mutex};
use std::time::Duration;

mod common;
use common::{app, asset};

#[derive(Resource)]
struct Feed {
    rec: Arc<Recording>,
    avatar: Entity,
    trackers: [Entity; 3],
    rng: Rng,
    /// Faults are injected while `frame < faults_until`.
    faults_until: usize,
    frame: usize,
    /// Faults injected, by kind.
    injected: [usize; KINDS.len()],
    /// Engines the weights are swapped between.
    engines: Vec<Arc<Engine>>,
    /// What each failing recording writer received, by its name.
    writers: Vec<(String, Arc<Mutex<Vec<u8>>>)>,
}

/// Every `RecordingSaved` of the run.
#[derive(Resource, Default)]
struct Saved(Vec<RecordingSaved>);

fn collect_saved(mut r: MessageReader<RecordingSaved>, mut saved: ResMut<Saved>) {
    saved.0.extend(r.read().cloned());
}

const KINDS: [&str; 15] = [
    "NaN position",
    "Inf / 1e30 position",
    "zero quaternion",
    "denormal / non-unit quaternion",
    "time backwards",
    "time repeated",
    "time far in the future",
    "hitch 1 ms - 2 s",
    "100 m teleport",
    "tracker despawned and respawned",
    "tracker for a despawned entity",
    "tracker for a non-avatar entity",
    "weights swapped (SAGE, SAGE reloaded, a baseline)",
    "recording started whose writes fail",
    "the avatar's own model switched (tiny, a baseline, removed)",
];

#[allow(clippy::too_many_arguments)]
fn feed(
    mut commands: Commands,
    time: SageTime,
    mut f: ResMut<Feed>,
    mut samples: Query<&mut TrackerSamples>,
    mut step: ResMut<TimeUpdateStrategy>,
    mut start: MessageWriter<StartRecording>,
) {
    let now = time.now();
    f.frame += 1;
    *step = TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(1.0 / 72.0));
    let i = ((now * 60.0) as usize) % f.rec.frames.len();
    let frame = f.rec.frames[i].clone();
    let mut poses: Vec<(f64, Vec3, Quat)> = frame
        .poses
        .iter()
        .map(|p| (now, p.position, p.rotation))
        .collect();
    if f.frame < f.faults_until && f.rng.below(3) == 0 {
        let kind = f.rng.below(KINDS.len());
        let k = f.rng.below(3);
        f.injected[kind] += 1;
        match kind {
            0 => poses[k].1.x = f32::NAN,
            1 => {
                poses[k].1 = Vec3::splat(if f.rng.below(2) == 0 {
                    f32::INFINITY
                } else {
                    1e30
                })
            }
            2 => poses[k].2 = Quat::from_xyzw(0.0, 0.0, 0.0, 0.0),
            3 => {
                poses[k].2 = if f.rng.below(2) == 0 {
                    Quat::from_xyzw(1e-40, 0.0, 0.0, 1e-40)
                } else {
                    Quat::from_xyzw(3.0, -2.0, 0.5, 7.0)
                }
            }
            4 => poses[k].0 = now - 0.5,
            5 => poses[k].0 = now - 1.0 / 72.0,
            6 => poses[k].0 = now + 1e6,
            7 => {
                let secs = [0.001, 0.05, 0.3, 2.0][f.rng.below(4)];
                *step = TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(secs));
            }
            8 => {
                for p in &mut poses {
                    p.1 += Vec3::new(100.0, 0.0, 0.0);
                }
            }
            9 => {
                let role = TrackerRole::ALL[k];
                commands.entity(f.trackers[k]).despawn();
                let avatar = f.avatar;
                f.trackers[k] = commands
                    .spawn((
                        Tracker::new(role, avatar)
                            .with_kind(PoseKind::Joint)
                            .with_source(TrackerSource::Samples),
                        TrackerSamples::default(),
                    ))
                    .id();
                return;
            }
            10 => {
                let gone = commands.spawn_empty().id();
                commands.entity(gone).despawn();
                commands.spawn((
                    Tracker::new(TrackerRole::ALL[k], gone).with_source(TrackerSource::Samples),
                    TrackerSamples::default(),
                ));
            }
            11 => {
                let plain = commands.spawn(Transform::default()).id();
                commands.spawn((
                    Tracker::new(TrackerRole::ALL[k], plain).with_source(TrackerSource::Samples),
                    TrackerSamples::default(),
                ));
            }
            12 => {
                let n = f.engines.len();
                let i = f.rng.below(n);
                let e = f.engines[i].clone();
                commands.insert_resource(SageModel(e));
            }
            14 => {
                let avatar = f.avatar;
                match f.rng.below(3) {
                    0 => commands
                        .entity(avatar)
                        .insert(AvatarModel(common::tiny_engine())),
                    1 => commands
                        .entity(avatar)
                        .insert(AvatarModel(f.engines[2].clone())),
                    _ => commands.entity(avatar).remove::<AvatarModel>(),
                };
            }
            _ => {
                let written = Arc::new(Mutex::new(Vec::new()));
                let name = format!("failing-{}.sagerec", f.writers.len());
                let left = f.rng.below(4000);
                f.writers.push((name.clone(), written.clone()));
                start.write(StartRecording::to_writer(
                    f.avatar,
                    name,
                    common::FailAfter { written, left },
                ));
            }
        }
    }
    for (k, (t, p, q)) in poses.into_iter().enumerate() {
        if let Ok(mut s) = samples.get_mut(f.trackers[k]) {
            let _ = s.push(TrackerSample {
                time: t,
                position: p,
                rotation: q,
            });
        }
    }
}

/// The engines the run swaps between: the shipped SAGE weights, the same file loaded again (a
/// new engine of the same kind) and a regression baseline with seeded weights.
fn swap_engines() -> Vec<Arc<Engine>> {
    let dir = tempfile::tempdir().unwrap();
    let path = common::seeded_baseline(dir.path());
    vec![
        common::engine(),
        Arc::new(Engine::load(asset("models/sage-cpu64-v1.safetensors")).unwrap()),
        Arc::new(Engine::load(&path).unwrap()),
    ]
}

#[test]
fn faults_never_panic_and_tracking_recovers() {
    let mut app = app(72.0);
    let rec = Arc::new(Recording::from_path(asset("recordings/12_01.sagerec")).unwrap());
    let (avatar, trackers, doomed) = app
        .world_mut()
        .run_system_once(|mut commands: Commands| {
            let settings = SageAvatar::default().with_head_height(HeadHeight::Model);
            let a = commands.spawn_sage_avatar(settings.clone()).root;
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
            // a second avatar, despawned mid-stream below, with its trackers left behind
            let b = commands.spawn_sage_avatar(settings).root;
            for role in TrackerRole::ALL {
                commands.spawn((Transform::default(), Tracker::new(role, b)));
            }
            (a, t, b)
        })
        .unwrap();
    let faults_until = 1500;
    app.insert_resource(Feed {
        rec,
        avatar,
        trackers,
        rng: Rng::new(2026),
        faults_until,
        frame: 0,
        injected: [0; KINDS.len()],
        engines: swap_engines(),
        writers: Vec::new(),
    })
    .init_resource::<Saved>()
    .add_systems(
        Update,
        feed.before(sage_avatar::plugin::SageSystems::Gather),
    )
    .add_systems(
        Update,
        collect_saved.after(sage_avatar::plugin::SageSystems::Apply),
    );
    let mut recovered_at = None;
    for frame in 0..2200 {
        if frame == 300 {
            app.world_mut().entity_mut(doomed).despawn();
        }
        if frame == faults_until {
            // good input returns: the shipped weights again (the last swap may have left the
            // seeded baseline in place)
            let e = common::engine();
            app.insert_resource(SageModel(e));
            // and the avatar back on it (a switch may have left it on the seeded baseline)
            app.world_mut().entity_mut(avatar).remove::<AvatarModel>();
        }
        app.update();
        let body = app.world().get::<BodyPose>(avatar).unwrap();
        assert!(
            body.positions.iter().all(|p| p.is_finite())
                && body.local_rotations.iter().all(|q| q.is_finite()),
            "frame {frame}: a non-finite pose"
        );
        if frame > faults_until && recovered_at.is_none() && body.source == PoseSource::Estimated {
            // estimating again, with the wrists near the hand samples
            let f = app.world().resource::<Feed>();
            let ok = [1, 2].iter().all(|&k| {
                app.world()
                    .get::<TrackerSamples>(f.trackers[k])
                    .and_then(|s| s.latest().copied())
                    .is_some_and(|s| s.position.distance(body.positions[19 + k]) < 0.05)
            });
            if ok {
                recovered_at = Some(frame);
            }
        }
    }
    let f = app.world().resource::<Feed>();
    for (k, n) in KINDS.iter().zip(f.injected) {
        println!("{k}: {n}");
    }
    // every failing recording: reported once, with its error, and every line it got reads back
    let saved = &app.world().resource::<Saved>().0;
    for (name, bytes) in &f.writers {
        let s: Vec<&RecordingSaved> = saved
            .iter()
            .filter(|s| s.path.to_str() == Some(name))
            .collect();
        assert_eq!(s.len(), 1, "{name}: {s:?}");
        let bytes = bytes.lock().unwrap();
        match Recording::read(&bytes[..], name) {
            Ok(back) => assert_eq!(back.frames.len(), s[0].frames, "{name}"),
            // cut inside the header line: nothing was recorded
            Err(_) => assert_eq!(s[0].frames, 0, "{name}"),
        }
    }
    println!(
        "{} failing recordings, {} frames kept in all",
        f.writers.len(),
        saved.iter().map(|s| s.frames).sum::<usize>()
    );
    let rec = recovered_at.expect("tracking recovers after the faults stop");
    let secs = (rec - faults_until) as f64 / 72.0;
    println!("recovered {secs:.2} s after the last fault");
    assert!(f.injected.iter().all(|&n| n > 5), "every kind injected");
    assert!(secs < 3.0, "recovery took {secs} s");
}
