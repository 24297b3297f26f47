//! Headless ECS tests of the plugin: MinimalPlugins + TransformPlugin, manual time steps.

mod common;

use bevy::ecs::system::RunSystemOnce;
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use common::{Follow, asset};
use sage_avatar::plugin::prelude::*;
use sage_avatar::plugin::{
    AvatarJoint, AvatarRuntime, PoseSource, SageStats, SpawnSageAvatar,
    mannequin::mannequin_skeleton, spawn_playback_trackers,
};
use sage_body::{
    NUM_JOINTS, Skeleton, bevy_to_model_pos, bevy_to_model_rot, forward_kinematics,
    model_to_bevy_pos, model_to_bevy_rot,
};
use sage_model::{Engine, Estimator, FastModel};
use sage_motion::features::TrackerFrame;
use sage_motion::metrics::evaluate_sequence;
use sage_motion::recording::Recording;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

fn fast() -> Arc<FastModel> {
    static M: OnceLock<Arc<FastModel>> = OnceLock::new();
    M.get_or_init(|| {
        Arc::new(sage_model::io::load_engine(asset("models/sage-cpu64-v1.safetensors")).unwrap())
    })
    .clone()
}

fn model() -> Arc<Engine> {
    static M: OnceLock<Arc<Engine>> = OnceLock::new();
    M.get_or_init(|| Arc::new(Engine::Sage((*fast()).clone())))
        .clone()
}

fn recording(name: &str, frames: usize) -> Arc<Recording> {
    let mut r = Recording::from_path(asset(&format!("recordings/{name}.sagerec"))).unwrap();
    r.frames.truncate(frames);
    Arc::new(r)
}

fn app(hz: f64) -> App {
    app_with(hz, false)
}

fn app_with(hz: f64, async_inference: bool) -> App {
    app_with_plugin(
        hz,
        SagePlugin::default()
            .with_model_source(sage_avatar::plugin::ModelSource::Loaded(model()))
            .with_async_inference(async_inference),
    )
}

fn app_with_plugin(hz: f64, plugin: SagePlugin) -> App {
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, TransformPlugin, SagePlugins.set(plugin)))
        .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
            1.0 / hz,
        )));
    app.finish();
    app.cleanup();
    app
}

fn avatar_settings(seed: u64) -> SageAvatar {
    SageAvatar::default()
        .with_seed(seed)
        .with_head_height(HeadHeight::Model)
        .with_interpolation(false)
}

/// Spawns an avatar fed by a recording player (not looping); returns (avatar, player).
fn spawn_played(app: &mut App, rec: Arc<Recording>, seed: u64) -> (Entity, Entity) {
    spawn_played_with(app, rec, avatar_settings(seed))
}

/// [`spawn_played`] with given avatar settings.
fn spawn_played_with(app: &mut App, rec: Arc<Recording>, settings: SageAvatar) -> (Entity, Entity) {
    let (a, p) = app
        .world_mut()
        .run_system_once(move |mut commands: Commands| {
            let a = commands.spawn_sage_avatar(settings.clone()).root;
            let p = spawn_playback_trackers(&mut commands, a, rec.clone());
            (a, p)
        })
        .unwrap();
    app.world_mut()
        .get_mut::<sage_avatar::plugin::RecordingPlayer>(p)
        .unwrap()
        .looping = false;
    (a, p)
}

/// Model-rate poses of an avatar: the BodyPose after every update, one per new tick.
fn run_collect(app: &mut App, avatar: Entity, updates: usize) -> Vec<BodyPose> {
    let mut out: Vec<BodyPose> = Vec::new();
    for _ in 0..updates {
        app.update();
        let b = app.world().get::<BodyPose>(avatar).unwrap();
        if b.source == PoseSource::Estimated && out.last().is_none_or(|l| l.tick != b.tick) {
            out.push(b.clone());
        }
    }
    out
}

fn reference(rec: &Recording, seed: u64) -> Vec<sage_model::PoseEstimate> {
    reference_on(model(), rec, seed)
}

fn reference_on(engine: Arc<Engine>, rec: &Recording, seed: u64) -> Vec<sage_model::PoseEstimate> {
    let mut est = Estimator::with_engine(engine, seed);
    rec.frames
        .iter()
        .map(|f| {
            let tf = TrackerFrame {
                rotations: f.poses.map(|p| bevy_to_model_rot(p.rotation.normalize())),
                positions: f.poses.map(|p| bevy_to_model_pos(p.position)),
            };
            est.push(&tf).unwrap()
        })
        .collect()
}

fn max_quat_diff(a: &[Quat], b: &[Quat]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            // the angle of x⁻¹y, stable near zero (acos of a dot product is not)
            let r = x.conjugate() * *y;
            2.0 * r.xyz().length().atan2(r.w.abs())
        })
        .fold(0.0, f32::max)
}

/// With the solve stage off, the plugin shows exactly the model's pose (what it did before the
/// solve stage existed); with it on, `BodyPose::raw_local_rotations` still are the model's.
#[test]
fn recording_through_trackers_equals_the_estimator_and_fk() {
    let rec = recording("12_01", 150);
    let mut app = app(60.0);
    let (avatar, _) = spawn_played_with(
        &mut app,
        rec.clone(),
        avatar_settings(10).with_solve(SolveSettings::off()),
    );
    let mut app_on = self::app(60.0);
    let (avatar_on, _) = spawn_played(&mut app_on, rec.clone(), 10);
    let reference = reference(&rec, 10);
    let rig = mannequin_skeleton();
    let scale =
        sage_avatar::plugin::model_head_height() / sage_avatar::plugin::rig_head_height(&rig);
    let mut checked = 0;
    for _ in 0..150 {
        app.update();
        app_on.update();
        let body = app.world().get::<BodyPose>(avatar).unwrap().clone();
        if body.source != PoseSource::Estimated {
            continue;
        }
        let r = &reference[body.tick as usize];
        // the estimate itself
        let mut want = r.local_rotations;
        want[0] = model_to_bevy_rot(want[0]);
        let d = max_quat_diff(&body.local_rotations, &want);
        assert!(d < 1e-4, "tick {}: {d}", body.tick);
        assert_eq!(body.local_rotations, body.raw_local_rotations);
        let on = app_on.world().get::<BodyPose>(avatar_on).unwrap();
        assert_eq!(on.tick, body.tick);
        let d = max_quat_diff(&on.raw_local_rotations, &want);
        assert!(d < 1e-4, "solve on, raw pose, tick {}: {d}", body.tick);
        // joint entities: global rotations and positions = sage_body FK on the mannequin rig
        let fk = forward_kinematics(
            &rig.scaled(scale),
            &r.local_rotations,
            bevy_to_model_pos(body.positions[0]),
        );
        let mut q = app.world_mut().query::<(&AvatarJoint, &GlobalTransform)>();
        let mut seen = 0;
        for (j, g) in q.iter(app.world()) {
            let (_, rot, pos) = g.to_scale_rotation_translation();
            let want_rot = model_to_bevy_rot(fk.global_rotations[j.joint.index()]);
            let want_pos = model_to_bevy_pos(fk.positions[j.joint.index()]);
            assert!(
                max_quat_diff(&[rot], &[want_rot]) < 1e-4,
                "joint {:?}",
                j.joint
            );
            assert!(
                pos.distance(want_pos) < 1e-4,
                "joint {:?} {pos} {want_pos}",
                j.joint
            );
            seen += 1;
        }
        assert_eq!(seen, NUM_JOINTS);
        // the estimated head meets the tracked head (12_01 walks: the floor clamp stays off)
        let head = rec.frames[body.tick as usize].poses[0].position;
        assert!(body.positions[15].distance(head) < 1e-4);
        checked += 1;
    }
    assert!(checked >= 145, "{checked} ticks checked");
}

fn mpjpe(poses: &[[Quat; NUM_JOINTS]], rec: &Recording, from: usize) -> f64 {
    let gt = rec.ground_truth_clip(60.0).unwrap();
    let n = poses.len().min(gt.local_rotations.len() - from);
    evaluate_sequence(
        &Skeleton::smpl_mean(),
        &poses[..n],
        &gt.local_rotations[from..from + n],
        &gt.root_translation[from..from + n],
        60.0,
    )
    .mpjpe
}

#[test]
fn shipped_weights_track_as_well_as_offline_eval() {
    let rec = recording("12_01", usize::MAX);
    let n = rec.frames.len();
    let mut app = app(60.0);
    let (avatar, _) = spawn_played(&mut app, rec.clone(), 10);
    let poses = run_collect(&mut app, avatar, n);
    assert_eq!(poses.len(), n);
    // BodyPose's root is in the Bevy frame; metrics want the model frame
    let plugin: Vec<[Quat; NUM_JOINTS]> = poses[1..]
        .iter()
        .map(|b| {
            let mut l = b.raw_local_rotations;
            l[0] = bevy_to_model_rot(l[0]);
            l
        })
        .collect();
    // what `sage eval` computes for this clip: estimate_clip on the ground-truth features
    let gt = rec.ground_truth_clip(60.0).unwrap();
    let f = sage_motion::features::SparseFeatures::from_clip(&gt, &Skeleton::smpl_mean());
    let offline: Vec<_> = sage_model::estimate_clip(&fast(), &f, 10, 64, true)
        .unwrap()
        .iter()
        .map(|p| p.local_rotations)
        .collect();
    let (m_plugin, m_eval) = (mpjpe(&plugin, &rec, 1), mpjpe(&offline, &rec, 1));
    println!("12_01 MPJPE: plugin {m_plugin:.3} cm, offline eval {m_eval:.3} cm");
    assert!(m_plugin <= 1.1 * m_eval, "{m_plugin} vs {m_eval}");
}

#[test]
fn several_avatars_each_equal_their_single_runs() {
    let recs = [
        (recording("12_01", 90), 1),
        (recording("02_04", 90), 2),
        (recording("135_09", 90), 3),
    ];
    let single: Vec<Vec<BodyPose>> = recs
        .iter()
        .map(|(r, seed)| {
            let mut app = app(60.0);
            let (a, _) = spawn_played(&mut app, r.clone(), *seed);
            run_collect(&mut app, a, 90)
        })
        .collect();
    let mut app = app(60.0);
    let avatars: Vec<Entity> = recs
        .iter()
        .map(|(r, seed)| spawn_played(&mut app, r.clone(), *seed).0)
        .collect();
    let mut together: Vec<Vec<BodyPose>> = vec![Vec::new(); 3];
    for _ in 0..90 {
        app.update();
        assert_eq!(app.world().resource::<SageStats>().frame_steps() % 3, 0);
        let stats = app.world().resource::<SageStats>();
        let per_avatar: u64 = avatars
            .iter()
            .map(|a| app.world().get::<AvatarRuntime>(*a).unwrap().steps())
            .sum();
        assert_eq!(stats.total_steps(), per_avatar);
        // the same counters as Bevy diagnostics
        let store = app.world().resource::<bevy::diagnostic::DiagnosticsStore>();
        let steps = store.get(&SageStats::STEPS).unwrap().value().unwrap();
        assert_eq!(steps, stats.frame_steps() as f64);
        if stats.frame_steps() > 0 {
            let ms = store.get(&SageStats::MODEL_MS).unwrap().value().unwrap();
            assert!((ms - 1e3 * stats.frame_model_seconds()).abs() < 1e-9 && ms > 0.0);
        }
        for (k, a) in avatars.iter().enumerate() {
            let b = app.world().get::<BodyPose>(*a).unwrap();
            if b.source == PoseSource::Estimated
                && together[k].last().is_none_or(|l| l.tick != b.tick)
            {
                together[k].push(b.clone());
            }
        }
    }
    for k in 0..3 {
        assert_eq!(single[k].len(), together[k].len());
        assert!(single[k].len() >= 85);
        for (s, t) in single[k].iter().zip(&together[k]) {
            assert_eq!(s.tick, t.tick);
            assert!(max_quat_diff(&s.local_rotations, &t.local_rotations) < 1e-4);
            for j in 0..NUM_JOINTS {
                assert!(s.positions[j].distance(t.positions[j]) < 1e-4);
            }
        }
    }
}

/// Every message of type `M` written since the cursor last read.
fn drain<M: Message + Clone>(
    app: &App,
    cursor: &mut bevy::ecs::message::MessageCursor<M>,
) -> Vec<M> {
    let m = app.world().resource::<Messages<M>>();
    cursor.read(m).cloned().collect()
}

fn ticks_by_index(poses: &[BodyPose]) -> std::collections::BTreeMap<u64, BodyPose> {
    poses.iter().map(|p| (p.tick, p.clone())).collect()
}

#[test]
fn render_rate_does_not_change_model_rate_poses() {
    let rec = recording("05_09", 120);
    let run = |hz: f64| {
        let mut app = app(hz);
        let (a, _) = spawn_played(&mut app, rec.clone(), 10);
        let updates = (120.0 / 60.0 * hz) as usize + 2;
        ticks_by_index(&run_collect(&mut app, a, updates))
    };
    let (r60, r144, r30) = (run(60.0), run(144.0), run(30.0));
    assert!(r60.len() >= 118);
    // 144 Hz: every tick is seen (at most one per frame) and equal
    assert_eq!(r144.len(), r60.len());
    // 30 Hz: two ticks run per frame, the later one is what BodyPose shows
    assert!(r30.len() >= r60.len() / 2 - 1);
    for (name, other) in [("144", &r144), ("30", &r30)] {
        for (tick, p) in other {
            let q = &r60[tick];
            // the model's poses: batching two steps changes only float rounding
            let d = max_quat_diff(&p.raw_local_rotations, &q.raw_local_rotations);
            assert!(d < 1e-4, "{name} Hz tick {tick}: {d}");
            for j in 0..NUM_JOINTS {
                assert!(p.raw_positions[j].distance(q.raw_positions[j]) < 1e-4);
            }
            // the solved poses: the IK's acos near full extension can grow that rounding
            // (measured worst 4.9e-4 rad on 05_09 at 30 Hz)
            let d = max_quat_diff(&p.local_rotations, &q.local_rotations);
            assert!(d < 2e-3, "{name} Hz tick {tick}, solved: {d}");
            for j in 0..NUM_JOINTS {
                assert!(p.positions[j].distance(q.positions[j]) < 1e-3);
            }
        }
    }
}

#[test]
fn async_inference_gives_the_same_poses_one_frame_later() {
    let rec = recording("02_04", 120);
    let run = |asyn: bool| {
        let mut app = app_with(60.0, asyn);
        let (a, _) = spawn_played(&mut app, rec.clone(), 10);
        let mut shown = Vec::new();
        let mut poses = Vec::new();
        for _ in 0..120 {
            app.update();
            let b = app.world().get::<BodyPose>(a).unwrap();
            shown.push((b.source == PoseSource::Estimated).then_some(b.tick));
            if b.source == PoseSource::Estimated
                && poses.last().is_none_or(|l: &BodyPose| l.tick != b.tick)
            {
                poses.push(b.clone());
            }
        }
        (shown, ticks_by_index(&poses))
    };
    let ((shown_inline, inline), (shown_async, asyn)) = (run(false), run(true));
    // the same step appears one frame later
    assert_eq!(shown_async[1..], shown_inline[..119]);
    assert!(asyn.len() >= 115);
    for (tick, p) in &asyn {
        let q = &inline[tick];
        assert!(
            max_quat_diff(&p.local_rotations, &q.local_rotations) < 1e-6,
            "tick {tick}"
        );
    }
}

fn spawn_followed(app: &mut App, rec: Arc<Recording>) -> (Entity, [Entity; 3]) {
    common::spawn_followed(app, rec, avatar_settings(10))
}

#[test]
fn transform_sampled_trackers_at_30_hz_stay_close_to_60_hz() {
    let rec = recording("12_01", 180);
    let run = |hz: f64, settings: SageAvatar| {
        let mut app = app(hz);
        let (a, _) = common::spawn_followed(&mut app, rec.clone(), settings);
        ticks_by_index(&run_collect(&mut app, a, (3.0 * hz) as usize - 2))
    };
    // the defaults (planted walking feet) and the model's own steps: a planted foot's lock
    // and release fall on whichever step its contact turns, so planted walking feet differ a
    // little more
    let model_walk = {
        let a = avatar_settings(10);
        let mut solve = a.solve;
        solve.locomotion = sage_avatar::plugin::LocomotionSettings::model_walk();
        a.with_solve(solve)
    };
    // 30 Hz transforms resampled at 60 Hz: in-between ticks come from linear interpolation of
    // the 30 Hz samples, so poses differ a little (stated tolerances: mean joint position
    // difference and worst tick; measured on 12_01, 2026-12-24: `model_walk()` 1.6 mm and
    // 9 mm, planted walking feet 7.4 mm and 2.0 cm)
    for (what, settings, most_mean, most_worst) in [
        ("defaults", avatar_settings(10), 0.012, 0.03),
        ("model_walk()", model_walk, 0.005, 0.02),
    ] {
        let (r60, r30) = (run(60.0, settings.clone()), run(30.0, settings));
        let mut diffs = Vec::new();
        for (tick, p) in &r30 {
            if let Some(q) = r60.get(tick) {
                let d: f32 = (0..NUM_JOINTS)
                    .map(|j| p.positions[j].distance(q.positions[j]))
                    .sum::<f32>()
                    / NUM_JOINTS as f32;
                diffs.push(d);
            }
        }
        assert!(diffs.len() > 60);
        let mean = diffs.iter().sum::<f32>() / diffs.len() as f32;
        let worst = diffs.iter().copied().fold(0.0, f32::max);
        println!("30 vs 60 Hz transform sampling ({what}): mean {mean:.4} m, worst {worst:.4} m");
        assert!(
            mean < most_mean && worst < most_worst,
            "{what}: mean {mean} worst {worst}"
        );
    }
}

/// A lost head takes the whole body: hold, ease to neutral, recover.
#[test]
fn head_loss_holds_eases_to_neutral_and_recovers() {
    let rec = recording("12_01", 400);
    let mut app = app(60.0);
    let (avatar, trackers) = spawn_followed(&mut app, rec.clone());
    for _ in 0..60 {
        app.update();
    }
    assert_eq!(
        app.world().get::<BodyPose>(avatar).unwrap().source,
        PoseSource::Estimated
    );
    // the head sends NaN from now on
    app.world_mut().entity_mut(trackers[0]).remove::<Follow>();
    app.world_mut()
        .get_mut::<Transform>(trackers[0])
        .unwrap()
        .translation = Vec3::NAN;
    let mut lost = Vec::new();
    let mut sources = Vec::new();
    let mut cursor = Default::default();
    for _ in 0..120 {
        app.update();
        lost.extend(drain::<TrackingLost>(&app, &mut cursor));
        sources.push(app.world().get::<BodyPose>(avatar).unwrap().source);
    }
    assert_eq!(lost.len(), 1, "{lost:?}");
    assert_eq!(lost[0].avatar, avatar);
    assert_eq!(lost[0].trackers, vec![TrackerRole::Head]);
    assert!(sources.contains(&PoseSource::Holding));
    // after hold (0.5 s) + ease (1 s) the pose is the neutral one
    let body = app.world().get::<BodyPose>(avatar).unwrap().clone();
    assert_eq!(body.source, PoseSource::Neutral(1.0));
    let neutral = sage_avatar::plugin::neutral_pose(body.local_rotations[0]);
    assert!(max_quat_diff(&body.local_rotations[1..], &neutral[1..]) < 1e-3);
    assert!(body.positions.iter().all(|p| p.is_finite()));
    // the head comes back
    app.world_mut().entity_mut(trackers[0]).insert(Follow {
        rec: rec.clone(),
        k: 0,
    });
    let mut restored = 0;
    let mut cursor = Default::default();
    for _ in 0..30 {
        app.update();
        restored += drain::<TrackingRestored>(&app, &mut cursor).len();
    }
    assert_eq!(restored, 1);
    assert_eq!(
        app.world().get::<BodyPose>(avatar).unwrap().source,
        PoseSource::Estimated
    );
}

#[test]
fn a_frozen_tracker_counts_as_lost() {
    let rec = recording("12_01", 300);
    let mut app = app(60.0);
    let (avatar, trackers) = spawn_followed(&mut app, rec);
    for _ in 0..30 {
        app.update();
    }
    // the head stops updating but keeps reporting its last pose
    app.world_mut().entity_mut(trackers[0]).remove::<Follow>();
    let mut lost = Vec::new();
    let mut cursor = Default::default();
    for _ in 0..90 {
        app.update();
        lost.extend(drain::<TrackingLost>(&app, &mut cursor));
    }
    assert_eq!(lost.len(), 1);
    assert_eq!(lost[0].trackers, vec![TrackerRole::Head]);
    assert_ne!(
        app.world().get::<BodyPose>(avatar).unwrap().source,
        PoseSource::Estimated
    );
}

#[test]
fn standing_calibration_scales_input_and_avatar() {
    // a user 1.2 × the model's size: every tracker position scaled about the floor
    let mut r = (*recording("12_01", 200)).clone();
    for f in &mut r.frames {
        for p in &mut f.poses {
            p.position *= 1.2;
        }
    }
    let rec = Arc::new(r);
    let mut app = app(60.0);
    let rec2 = rec.clone();
    let (avatar, player) = app
        .world_mut()
        .run_system_once(move |mut commands: Commands| {
            let a = commands
                .spawn_sage_avatar(
                    avatar_settings(10).with_head_height(HeadHeight::Calibrate { seconds: 0.5 }),
                )
                .root;
            let p = spawn_playback_trackers(&mut commands, a, rec2.clone());
            (a, p)
        })
        .unwrap();
    let mut done = Vec::new();
    let mut cursor = Default::default();
    for _ in 0..150 {
        app.update();
        done.extend(drain::<CalibrationDone>(&app, &mut cursor));
    }
    assert_eq!(done.len(), 1);
    let heads: Vec<f32> = rec.frames[..31]
        .iter()
        .map(|f| f.poses[0].position.y)
        .collect();
    let (lo, hi) = heads
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &h| (a.min(h), b.max(h)));
    assert!(done[0].head_height >= lo && done[0].head_height <= hi);
    let rt = app
        .world()
        .get::<sage_avatar::plugin::AvatarRuntime>(avatar)
        .unwrap();
    assert!(
        (rt.input_scale() - sage_avatar::plugin::model_head_height() / done[0].head_height).abs()
            < 1e-6
    );
    // the scaled avatar's head still meets the tracked head
    let body = app.world().get::<BodyPose>(avatar).unwrap();
    let head_tracker = app
        .world()
        .get::<sage_avatar::plugin::RecordingPlayer>(player)
        .unwrap()
        .trackers[0];
    let samples = app
        .world()
        .get::<sage_avatar::plugin::TrackerSamples>(head_tracker)
        .unwrap();
    let head = samples.sample_at(body.time).unwrap().0;
    // (the solve stage may lower the body by `pelvis_drop` to keep a planted foot in reach)
    assert!(
        body.positions[15].distance(head) < 1e-3 + body.pelvis_drop,
        "{} {head} drop {}",
        body.positions[15],
        body.pelvis_drop
    );
    // and its feet are not under the floor
    assert!(body.positions.iter().all(|p| p.y > -1e-4));
    // a recalibration on request gives a second CalibrationDone after its 0.5 s
    app.world_mut().write_message(Recalibrate { avatar });
    let mut again = Vec::new();
    for _ in 0..45 {
        app.update();
        again.extend(drain::<CalibrationDone>(&app, &mut cursor));
    }
    assert_eq!(again.len(), 1, "{again:?}");
    assert!((again[0].head_height - done[0].head_height).abs() < 0.1);
}

#[test]
fn a_bad_weight_file_does_not_panic() {
    let dir = std::env::temp_dir().join(format!("bevy_sage_bad_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let truncated = dir.join("truncated.safetensors");
    let bytes = std::fs::read(asset("models/sage-cpu64-v1.safetensors")).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    for (path, expect, kind) in [
        (
            dir.join("missing.safetensors"),
            "missing.safetensors",
            sage_avatar::plugin::LoadFailure::Io,
        ),
        (
            truncated,
            "truncated",
            sage_avatar::plugin::LoadFailure::Format,
        ),
    ] {
        let mut app = App::new();
        app.add_plugins((
            MinimalPlugins,
            TransformPlugin,
            SagePlugin::default().with_model(&path),
        ));
        app.finish();
        app.cleanup();
        let rec = recording("12_01", 30);
        let avatar = app
            .world_mut()
            .run_system_once(move |mut commands: Commands| {
                let a = commands.spawn_sage_avatar(avatar_settings(1)).root;
                spawn_playback_trackers(&mut commands, a, rec.clone());
                a
            })
            .unwrap();
        let mut failed = Vec::new();
        let mut cursor = Default::default();
        for _ in 0..20 {
            app.update();
            failed.extend(drain::<ModelLoadFailed>(&app, &mut cursor));
        }
        assert_eq!(failed.len(), 1, "{path:?}");
        assert!(
            failed[0].reason.contains(expect) || failed[0].source.contains(expect),
            "{failed:?}"
        );
        assert_eq!(failed[0].kind, kind, "{failed:?}");
        assert!(!app.world().contains_resource::<SageModel>());
        assert_eq!(
            app.world().get::<BodyPose>(avatar).unwrap().source,
            PoseSource::Rest
        );
    }
}

#[test]
fn mannequin_table_matches_the_gltf() {
    let bytes = std::fs::read(asset("mannequin/wooden_mannequin.glb")).unwrap();
    let len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let json: serde_json::Value = serde_json::from_slice(&bytes[20..20 + len]).unwrap();
    let nodes = json["nodes"].as_array().unwrap();
    let skin: Vec<usize> = json["skins"][0]["joints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(skin.len(), 54);
    let mut parent = vec![None; nodes.len()];
    for (i, n) in nodes.iter().enumerate() {
        for c in n["children"].as_array().into_iter().flatten() {
            parent[c.as_u64().unwrap() as usize] = Some(i);
        }
    }
    for (k, (name, par, t)) in sage_avatar::plugin::mannequin::MANNEQUIN_JOINTS
        .iter()
        .enumerate()
    {
        let n = &nodes[skin[k]];
        assert_eq!(n["name"].as_str().unwrap(), *name);
        let p = parent[skin[k]].map(|p| skin.iter().position(|&s| s == p).unwrap());
        assert_eq!(p, *par, "{name}");
        for a in 0..3 {
            let v = n["translation"][a].as_f64().unwrap() as f32;
            assert!((v - t[a]).abs() < 1e-6, "{name}");
        }
    }
    // joints 0-21 follow the SMPL tree
    for j in 1..NUM_JOINTS {
        assert_eq!(
            sage_avatar::plugin::mannequin::MANNEQUIN_JOINTS[j].1,
            sage_body::skeleton::PARENTS[j]
        );
    }
}

#[test]
fn recording_the_trackers_writes_what_they_were_fed() {
    let rec = recording("12_01", 200);
    let mut app = app(60.0);
    let (avatar, _) = spawn_played(&mut app, rec.clone(), 10);
    let path = std::env::temp_dir().join(format!("bevy_sage_rec_{}.sagerec", std::process::id()));
    app.world_mut()
        .write_message(StartRecording::new(avatar, path.clone()).with_description("test"));
    for _ in 0..60 {
        app.update();
    }
    app.world_mut().write_message(StopRecording { avatar });
    let mut cursor = Default::default();
    app.update();
    let saved = drain::<RecordingSaved>(&app, &mut cursor);
    assert_eq!(saved.len(), 1, "{saved:?}");
    assert_eq!(saved[0].error, None);
    let back = Recording::from_path(&path).unwrap();
    assert_eq!(back.frames.len(), saved[0].frames);
    assert!(back.frames.len() >= 59);
    // the recorded poses are the fed ones, at the same spacing
    let k0 = rec
        .frames
        .iter()
        .position(|f| f.poses[0].position == back.frames[0].poses[0].position)
        .unwrap();
    for (i, f) in back.frames.iter().enumerate() {
        let want = &rec.frames[k0 + i];
        assert!(f.valid.iter().all(|v| *v));
        assert!((f.time - (want.time - rec.frames[k0].time)).abs() < 1e-4);
        for k in 0..3 {
            assert!(f.poses[k].position.distance(want.poses[k].position) < 1e-6);
        }
    }
    let _ = std::fs::remove_file(&path);
}

#[test]
fn a_recording_whose_writes_fail_keeps_what_it_wrote_and_the_body_goes_on() {
    let rec = recording("12_01", 200);
    let mut app = app(60.0);
    let (avatar, _) = spawn_played(&mut app, rec.clone(), 10);
    let w = common::FailAfter {
        written: Default::default(),
        left: 9000,
    };
    app.world_mut().write_message(StartRecording::to_writer(
        avatar,
        "full-disk.sagerec",
        w.clone(),
    ));
    let mut cursor = Default::default();
    let mut saved = Vec::new();
    let mut estimated = 0;
    for _ in 0..120 {
        app.update();
        saved.extend(drain::<RecordingSaved>(&app, &mut cursor));
        let b = app.world().get::<BodyPose>(avatar).unwrap();
        estimated += usize::from(b.source == PoseSource::Estimated);
    }
    // the recording ended once, with the error, while the body went on
    assert_eq!(saved.len(), 1, "{saved:?}");
    let err = saved[0]
        .error
        .as_deref()
        .expect("the failed write is reported");
    assert!(
        err.contains("full-disk.sagerec") && err.contains("no space left"),
        "{err}"
    );
    assert!(
        app.world()
            .get::<sage_avatar::plugin::TrackerRecorder>(avatar)
            .is_none()
    );
    assert!(estimated >= 110, "{estimated} estimated frames");
    // every line written before the failure reads back (the cut one is dropped)
    let bytes = w.written.lock().unwrap().clone();
    assert_eq!(bytes.len(), 9000);
    let back = Recording::read(&bytes[..], "full-disk.sagerec").unwrap();
    assert!(saved[0].frames >= 10, "{} frames", saved[0].frames);
    assert_eq!(back.frames.len(), saved[0].frames);
    assert_eq!(back.warnings.len(), 1, "{:?}", back.warnings);
}

#[cfg(target_os = "linux")]
#[test]
fn a_recording_that_cannot_be_created_is_reported() {
    let mut app = app(60.0);
    let (avatar, _) = spawn_played(&mut app, recording("12_01", 30), 10);
    // /dev/full: opening works, the header's write fails (ENOSPC)
    app.world_mut()
        .write_message(StartRecording::new(avatar, "/dev/full"));
    let mut cursor = Default::default();
    app.update();
    let saved = drain::<RecordingSaved>(&app, &mut cursor);
    assert_eq!(saved.len(), 1, "{saved:?}");
    assert_eq!(saved[0].frames, 0);
    let err = saved[0].error.as_deref().unwrap();
    assert!(err.starts_with("creating /dev/full"), "{err}");
    app.update();
    assert!(app.world().get::<BodyPose>(avatar).is_some());
}

/// The tracked wrist joint poses at a time (recordings are joint poses: no offset).
fn tracked_wrists(app: &App, player: Entity, t: f64) -> [(Vec3, Quat); 2] {
    let trackers = app
        .world()
        .get::<sage_avatar::plugin::RecordingPlayer>(player)
        .unwrap()
        .trackers;
    [1, 2].map(|k| {
        app.world()
            .get::<sage_avatar::plugin::TrackerSamples>(trackers[k])
            .unwrap()
            .sample_at(t)
            .unwrap()
    })
}

/// Both wrists on their trackers at every model step (≤ 1 mm, ≤ 0.5°), on the mannequin at the
/// model's size and for a user 1.2 × the model's size (calibrated), and the joint entities show
/// it.
#[test]
fn wrists_are_on_their_trackers_every_step() {
    for user in [1.0f32, 1.2] {
        let mut r = (*recording("12_01", 240)).clone();
        for f in &mut r.frames {
            for p in &mut f.poses {
                p.position *= user;
            }
        }
        let rec = Arc::new(r);
        let mut app = app(60.0);
        let settings = if user == 1.0 {
            avatar_settings(10)
        } else {
            avatar_settings(10).with_head_height(HeadHeight::Calibrate { seconds: 0.5 })
        };
        let (avatar, player) = spawn_played_with(&mut app, rec.clone(), settings);
        let (mut checked, mut worst_p, mut worst_r, mut first_step) = (0, 0.0f32, 0.0f32, 0.0f32);
        let mut last_tick = None;
        for _ in 0..240 {
            app.update();
            let body = app.world().get::<BodyPose>(avatar).unwrap().clone();
            if body.source != PoseSource::Estimated || last_tick == Some(body.tick) {
                continue;
            }
            last_tick = Some(body.tick);
            let calibrated = app
                .world()
                .get::<sage_avatar::plugin::AvatarRuntime>(avatar)
                .unwrap()
                .user_head_height()
                .is_some();
            if user != 1.0 && !calibrated {
                continue;
            }
            let w = tracked_wrists(&app, player, body.time);
            #[allow(clippy::needless_range_loop)]
            for k in 0..2 {
                let e = body.positions[20 + k].distance(w[k].0);
                // The first step of a stream (no motion history yet) can lean the model's torso
                // so far that a tracker is beyond arm + collar (12_01: 3.3 cm short); the solve
                // has no spine assist, so that step only has to come close.
                if body.tick == 0 {
                    first_step = first_step.max(e);
                    continue;
                }
                worst_p = worst_p.max(e);
                worst_r = worst_r.max(max_quat_diff(
                    &[body.global_rotations[20 + k]],
                    &[w[k].1.normalize()],
                ));
            }
            assert!(body.positions.iter().all(|p| p.is_finite() && p.y > -1e-4));
            checked += 1;
        }
        println!(
            "user ×{user}: {checked} steps, worst wrist {worst_p} m, {worst_r} rad; first step {first_step} m"
        );
        assert!(first_step < 0.05, "first step {first_step}");
        assert!(checked > 150, "{checked}");
        assert!(
            worst_p <= 1e-3,
            "user ×{user}: worst wrist position error {worst_p} m"
        );
        assert!(
            worst_r <= 0.5f32.to_radians(),
            "user ×{user}: worst wrist rotation error {worst_r} rad"
        );
        // the joint entities (no interpolation) show the solved pose
        let body = app.world().get::<BodyPose>(avatar).unwrap().clone();
        app.update();
        let mut q = app.world_mut().query::<(&AvatarJoint, &GlobalTransform)>();
        let shown: Vec<(usize, Vec3)> = q
            .iter(app.world())
            .map(|(j, g)| (j.joint.index(), g.translation()))
            .collect();
        let now = app.world().get::<BodyPose>(avatar).unwrap().clone();
        for (j, pos) in shown {
            // transforms propagate in PostUpdate of the same frame as `now`
            assert!(
                pos.distance(now.positions[j]) < 1e-3,
                "joint {j}: shown {pos}, pose {} (tick {} -> {})",
                now.positions[j],
                body.tick,
                now.tick
            );
        }
    }
}

/// One hand lost while walking: the body keeps going, that arm blends to the model's arm
/// without a jump and back when the hand returns; no NaN.
#[test]
fn one_hand_lost_while_walking_keeps_the_body_going() {
    let rec = recording("12_01", 400);
    let mut app = app(60.0);
    let (avatar, trackers) = spawn_followed(&mut app, rec.clone());
    for _ in 0..60 {
        app.update();
    }
    app.world_mut().entity_mut(trackers[1]).remove::<Follow>();
    app.world_mut()
        .get_mut::<Transform>(trackers[1])
        .unwrap()
        .translation = Vec3::NAN;
    let mut lost = Vec::new();
    let mut cursor = Default::default();
    let mut poses: Vec<BodyPose> = Vec::new();
    for _ in 0..150 {
        app.update();
        lost.extend(drain::<TrackingLost>(&app, &mut cursor));
        let b = app.world().get::<BodyPose>(avatar).unwrap().clone();
        assert_eq!(
            b.source,
            PoseSource::Estimated,
            "the body keeps being estimated"
        );
        assert!(b.positions.iter().all(|p| p.is_finite()));
        assert!(b.local_rotations.iter().all(|q| q.is_finite()));
        poses.push(b);
    }
    assert_eq!(lost.len(), 1, "{lost:?}");
    assert_eq!(lost[0].trackers, vec![TrackerRole::LeftHand]);
    // the pelvis and the ankles keep walking
    let (first, last) = (&poses[0], &poses[poses.len() - 1]);
    for j in [0, 7, 8] {
        let d = first.positions[j].distance(last.positions[j]);
        assert!(d > 0.5, "joint {j} moved only {d} m in 2.5 s of walking");
    }
    // the left arm: no jump between steps, and in the end the model's own arm
    let mut worst_step = 0.0f32;
    for w in poses.windows(2) {
        worst_step = worst_step.max(w[1].positions[20].distance(w[0].positions[20]));
    }
    println!("left wrist, largest per-frame move while lost: {worst_step} m");
    assert!(
        worst_step < 0.08,
        "left wrist jumped {worst_step} m in a frame"
    );
    for j in [16, 18, 20] {
        assert!(
            max_quat_diff(&[last.local_rotations[j]], &[last.raw_local_rotations[j]]) < 1e-4,
            "joint {j} is the model's"
        );
    }
    // the right hand stays on its tracker
    let t = last.time;
    let right = {
        let s = app
            .world()
            .get::<sage_avatar::plugin::TrackerSamples>(trackers[2])
            .unwrap();
        s.sample_at(t).unwrap().0
    };
    assert!(last.positions[21].distance(right) < 1e-3);
    // the hand comes back: restored, and after the ease the wrist is on it again
    app.world_mut().entity_mut(trackers[1]).insert(Follow {
        rec: rec.clone(),
        k: 1,
    });
    let mut restored = 0;
    let mut cursor = Default::default();
    let mut prev = last.positions[20];
    let mut worst_back = 0.0f32;
    for _ in 0..60 {
        app.update();
        restored += drain::<TrackingRestored>(&app, &mut cursor).len();
        let b = app.world().get::<BodyPose>(avatar).unwrap();
        worst_back = worst_back.max(b.positions[20].distance(prev));
        prev = b.positions[20];
    }
    assert_eq!(restored, 1);
    println!("left wrist, largest per-frame move while coming back: {worst_back} m");
    assert!(
        worst_back < 0.08,
        "left wrist jumped {worst_back} m coming back"
    );
    let b = app.world().get::<BodyPose>(avatar).unwrap().clone();
    let left = app
        .world()
        .get::<sage_avatar::plugin::TrackerSamples>(trackers[1])
        .unwrap()
        .sample_at(b.time)
        .unwrap()
        .0;
    assert!(
        b.positions[20].distance(left) < 1e-3,
        "{}",
        b.positions[20].distance(left)
    );
}

/// The estimator seam: given a regression-baseline weight file (`sage train baseline` writes
/// these; here one with seeded weights), the plugin runs it instead of SAGE, and every tick's
/// pose is the baseline's streamed over the same trackers.
#[test]
fn a_regression_baseline_file_drives_the_avatar() {
    let dir = tempfile::tempdir().unwrap();
    let path = common::seeded_baseline(dir.path());
    let rec = recording("12_01", 90);
    let mut app = app_with_plugin(60.0, SagePlugin::default().with_model(&path));
    let (avatar, _) = spawn_played_with(
        &mut app,
        rec.clone(),
        avatar_settings(10).with_solve(SolveSettings::off()),
    );
    let mut reference = None;
    let mut checked = 0;
    let mut moved = 0.0f32;
    for _ in 0..90 {
        app.update();
        // the weights load in the first update
        let reference = reference.get_or_insert_with(|| {
            let loaded = app
                .world()
                .resource::<sage_avatar::plugin::SageModel>()
                .0
                .clone();
            assert_eq!(loaded.kind(), sage_model::io::WeightKind::Regression);
            reference_on(loaded, &rec, 10)
        });
        let body = app.world().get::<BodyPose>(avatar).unwrap().clone();
        if body.source != PoseSource::Estimated {
            continue;
        }
        let mut want = reference[body.tick as usize].local_rotations;
        want[0] = model_to_bevy_rot(want[0]);
        let d = max_quat_diff(&body.local_rotations, &want);
        assert!(d < 1e-4, "tick {}: {d}", body.tick);
        moved = moved.max(max_quat_diff(&body.local_rotations, &{
            let mut r = reference[0].local_rotations;
            r[0] = model_to_bevy_rot(r[0]);
            r
        }));
        checked += 1;
    }
    assert!(checked >= 85, "{checked} ticks checked");
    assert!(moved > 1e-3, "the pose follows the trackers");
}

/// Replacing the `SageModel` resource at run time (SAGE → a baseline → SAGE loaded again):
/// every swap starts the avatar's stream again on the new engine (the tick count restarts),
/// estimates resume within a few frames, and nothing of the old engine's state leaks: after the
/// swap back, the poses are those of a run that started fresh on SAGE at that moment.
#[test]
fn swapping_the_weights_at_run_time_restarts_the_streams_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let path = common::seeded_baseline(dir.path());
    let baseline = Arc::new(Engine::load(&path).unwrap());
    let rec = recording("12_01", 200);
    let run = |swaps: &[(usize, Arc<Engine>)]| {
        let mut app = app(60.0);
        let (avatar, _) = spawn_played(&mut app, rec.clone(), 10);
        let mut poses: Vec<(usize, BodyPose)> = Vec::new();
        for frame in 0..170 {
            if let Some((_, e)) = swaps.iter().find(|(at, _)| *at == frame) {
                app.insert_resource(sage_avatar::plugin::SageModel(e.clone()));
            }
            app.update();
            let b = app.world().get::<BodyPose>(avatar).unwrap().clone();
            assert!(b.positions.iter().all(|p| p.is_finite()));
            if b.source == PoseSource::Estimated
                && poses.last().is_none_or(|(_, l)| l.tick != b.tick)
            {
                poses.push((frame, b));
            }
        }
        poses
    };
    let sage_again = Arc::new(Engine::load(asset("models/sage-cpu64-v1.safetensors")).unwrap());
    let swapped = run(&[(60, baseline.clone()), (110, sage_again.clone())]);
    // a run on SAGE from the start, swapped only once at 110 (to the same weights loaded again)
    let fresh = run(&[(110, sage_again)]);
    for at in [60, 110] {
        let after: Vec<&(usize, BodyPose)> = swapped.iter().filter(|(f, _)| *f >= at).collect();
        let (f, first) = after[0];
        assert!(
            f - at <= 3,
            "estimates resume {} frames after the swap",
            f - at
        );
        assert_eq!(first.tick, 0, "the stream restarts at a swap");
    }
    // the baseline ran between the swaps
    let between: Vec<&BodyPose> = swapped
        .iter()
        .filter(|(f, _)| (60..110).contains(f))
        .map(|(_, p)| p)
        .collect();
    assert!(between.len() >= 45, "{} baseline steps", between.len());
    // after the swap back: exactly the poses of the run that was on SAGE all along and also
    // restarted at 110 (no refiner state, window or noise of the baseline left)
    let tail = |v: &[(usize, BodyPose)]| -> Vec<BodyPose> {
        v.iter()
            .filter(|(f, _)| *f >= 110)
            .map(|(_, p)| p.clone())
            .collect()
    };
    let (a, b) = (tail(&swapped), tail(&fresh));
    assert!(a.len() >= 55);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.tick, y.tick);
        assert_eq!(x.local_rotations, y.local_rotations, "tick {}", x.tick);
    }
}
