//! The determinism matrix of docs/reliability.md: the same seed and tracker input give
//! bit-identical poses across runs, thread counts, inline vs async inference and batch sizes
//! (an avatar alone or among others), how the batch is split over threads
//! (`SageSettings::model_threads`), and the model's poses do not depend on the render rate.
//! (Across CPU feature sets it cannot hold: the engine's matrix product picks its AVX2+FMA or
//! portable kernel at run time, and fused multiply-adds round differently.)

use bevy::app::{TaskPoolOptions, TaskPoolPlugin};
use bevy::ecs::system::RunSystemOnce;
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use sage_avatar::plugin::{
    BodyPose, HeadHeight, ModelSource, PoseSource, RecordingPlayer, SageAvatar, SagePlugin,
    SagePlugins, SpawnSageAvatar, spawn_playback_trackers,
};
use sage_motion::recording::Recording;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

mod common;
use common::asset;

/// How a run is set up.
#[derive(Clone, Copy)]
struct Setup {
    hz: f64,
    threads: usize,
    async_inference: bool,
    /// Other avatars beside the one compared (each on its own recording and seed).
    others: usize,
    /// Spawn the others first, so the compared avatar sits later in the batch.
    others_first: bool,
    /// `SagePlugin::with_model_threads` (0: as many chunks as the pool runs).
    chunks: usize,
}

const BASE: Setup = Setup {
    hz: 60.0,
    threads: 1,
    async_inference: false,
    others: 0,
    others_first: false,
    chunks: 0,
};

fn recording(name: &str) -> Arc<Recording> {
    Arc::new(Recording::from_path(asset(&format!("recordings/{name}.sagerec"))).unwrap())
}

/// The compared avatar's poses by model tick (on 12_01, seed 10), over 2 s of app time.
fn run(s: Setup) -> BTreeMap<u64, BodyPose> {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins.set(TaskPoolPlugin {
            task_pool_options: TaskPoolOptions::with_num_threads(s.threads),
        }),
        TransformPlugin,
        SagePlugins.set(
            SagePlugin::default()
                .with_model_source(ModelSource::Loaded(common::engine()))
                .with_async_inference(s.async_inference)
                .with_model_threads(s.chunks),
        ),
    ))
    .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
        1.0 / s.hz,
    )));
    app.finish();
    app.cleanup();
    let others = ["02_04", "05_09", "135_09", "60_09"];
    let spawn = move |app: &mut App, name: &str, seed: u64| {
        let rec = recording(name);
        let (a, p) = app
            .world_mut()
            .run_system_once(move |mut commands: Commands| {
                let a = commands
                    .spawn_sage_avatar(
                        SageAvatar::default()
                            .with_seed(seed)
                            .with_head_height(HeadHeight::Model)
                            .with_interpolation(false),
                    )
                    .root;
                (a, spawn_playback_trackers(&mut commands, a, rec.clone()))
            })
            .unwrap();
        app.world_mut()
            .get_mut::<RecordingPlayer>(p)
            .unwrap()
            .looping = false;
        a
    };
    let spawn_others = |app: &mut App| {
        for k in 0..s.others {
            spawn(app, others[k % others.len()], 20 + k as u64);
        }
    };
    if s.others_first {
        spawn_others(&mut app);
    }
    let avatar = spawn(&mut app, "12_01", 10);
    if !s.others_first {
        spawn_others(&mut app);
    }
    let mut out = BTreeMap::new();
    for _ in 0..(2.0 * s.hz) as usize {
        app.update();
        let b = app.world().get::<BodyPose>(avatar).unwrap();
        if b.source == PoseSource::Estimated {
            out.entry(b.tick).or_insert_with(|| b.clone());
        }
    }
    out
}

/// Every tick of `a` is in `b` with the same bits (raw model pose, and the solved pose when
/// `solved`).
fn identical(what: &str, a: &BTreeMap<u64, BodyPose>, b: &BTreeMap<u64, BodyPose>, solved: bool) {
    assert!(a.len() >= 100, "{what}: {} ticks", a.len());
    let mut common_ticks = 0;
    for (tick, p) in a {
        let Some(q) = b.get(tick) else { continue };
        common_ticks += 1;
        let bits = |v: &[Quat]| -> Vec<u32> {
            v.iter()
                .flat_map(|q| q.to_array().map(f32::to_bits))
                .collect()
        };
        assert_eq!(
            bits(&p.raw_local_rotations),
            bits(&q.raw_local_rotations),
            "{what}: tick {tick}, the model's pose"
        );
        if solved {
            assert_eq!(
                bits(&p.local_rotations),
                bits(&q.local_rotations),
                "{what}: tick {tick}, the solved pose"
            );
            assert_eq!(p.positions, q.positions, "{what}: tick {tick}, positions");
        }
    }
    assert!(
        common_ticks + 2 >= a.len(),
        "{what}: {common_ticks} of {} ticks in common",
        a.len()
    );
}

#[test]
fn the_same_input_gives_bit_identical_poses() {
    let base = run(BASE);
    identical("a second run", &base, &run(BASE), true);
    identical(
        "among 3 other avatars (batch of 4)",
        &base,
        &run(Setup { others: 3, ..BASE }),
        true,
    );
    identical(
        "after 4 other avatars in the batch",
        &base,
        &run(Setup {
            others: 4,
            others_first: true,
            ..BASE
        }),
        true,
    );
    let asyn = run(Setup {
        async_inference: true,
        ..BASE
    });
    identical("async inference", &base, &asyn, true);
    identical(
        "async inference on 4 threads, among 3 others",
        &base,
        &run(Setup {
            async_inference: true,
            threads: 4,
            others: 3,
            ..BASE
        }),
        true,
    );
    identical(
        "inline on 4 threads",
        &base,
        &run(Setup { threads: 4, ..BASE }),
        true,
    );
    // the batch of 5 split into 1, 2, 3 and 5 chunks (inline on 2 threads, and async)
    for (chunks, async_inference) in [(1, false), (2, false), (3, false), (5, false), (3, true)] {
        identical(
            &format!("among 4 others in {chunks} chunks (async: {async_inference})"),
            &base,
            &run(Setup {
                others: 4,
                threads: 2,
                chunks,
                async_inference,
                ..BASE
            }),
            true,
        );
    }
    // the render rate: at 144 Hz (at most one tick per frame) the same model steps run
    identical(
        "rendered at 144 Hz",
        &base,
        &run(Setup { hz: 144.0, ..BASE }),
        false,
    );
    // at 30 Hz (two ticks per frame) the steps are fed what has arrived by the frame's clock,
    // which steps in whole nanoseconds: a tick that lands a nanosecond past the newest hand
    // sample extrapolates the hand instead of interpolating it. Not bit-identical, then, but
    // within float rounding of the input (the model itself is batch-independent, above).
    let slow = run(Setup { hz: 30.0, ..BASE });
    let mut worst = 0.0f32;
    for (tick, p) in &base {
        if let Some(q) = slow.get(tick) {
            for j in 0..22 {
                let (a, b) = (p.raw_local_rotations[j], q.raw_local_rotations[j]);
                // the largest component difference (angle_between's acos cannot resolve it)
                worst = worst.max(
                    (Vec4::from(a) - Vec4::from(b))
                        .abs()
                        .max_element()
                        .min((Vec4::from(a) + Vec4::from(b)).abs().max_element()),
                );
            }
        }
    }
    println!("rendered at 30 Hz: worst quaternion component difference {worst:e}");
    assert!(slow.len() >= 55);
    assert!(worst < 1e-4, "rendered at 30 Hz: {worst}");
}

/// The check above can fail: another seed changes the poses.
#[test]
fn another_seed_changes_the_poses() {
    let base = run(BASE);
    let rec = recording("12_01");
    let mut app = common::app(60.0);
    let a = app
        .world_mut()
        .run_system_once(move |mut commands: Commands| {
            let a = commands
                .spawn_sage_avatar(
                    SageAvatar::default()
                        .with_seed(11)
                        .with_head_height(HeadHeight::Model)
                        .with_interpolation(false),
                )
                .root;
            spawn_playback_trackers(&mut commands, a, rec.clone());
            a
        })
        .unwrap();
    let mut differs = false;
    for _ in 0..120 {
        app.update();
        let b = app.world().get::<BodyPose>(a).unwrap();
        if let Some(p) = base.get(&b.tick)
            && b.source == PoseSource::Estimated
        {
            differs |= p.raw_local_rotations != b.raw_local_rotations;
        }
    }
    assert!(differs, "seed 11 gave seed 10's poses");
}
