//! No window: replays tracker recordings through the plugin, prints accuracy against their
//! ground truth, model steps per wall-clock second and the cost per step.
//!
//! ```sh
//! cargo run --release --example headless                      # real time, one avatar
//! cargo run --release --example headless -- --fast            # as fast as possible
//! cargo run --release --example headless -- --fast --avatars 16
//! cargo run --release --example headless -- --fast --avatars 16 --model-threads 1   # one core
//! cargo run --release --example headless -- --fast --avatars 16 --far 12   # 4 at 60 Hz, 12 at 30
//! cargo run --release --example headless -- --fast --avatars 16 --far 12 --far-model tiny --far-every 1
//!                                      # 4 on cpu-64, 12 on the bundled tiny, all at 60 Hz
//! cargo run --release --example headless -- --soak 3600        # one simulated hour, 4 avatars
//! ```
//!
//! `--soak SECONDS` is the long-play check of docs/reliability.md: simulated time at 60 Hz,
//! avatars on looping recordings with seeded tracker dropouts, memory and step time logged every
//! simulated minute, a CSV and a PNG of both curves (`--soak-out`), exit code 1 unless memory
//! stayed flat (≤ 1 MiB after the warm-up minute) and every pose finite.

use bevy::app::ScheduleRunnerPlugin;
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use clap::Parser;
use sage_avatar::body::{Skeleton, bevy_to_model_rot};
use sage_avatar::motion::metrics::{Metrics, evaluate_sequence};
use sage_avatar::motion::recording::Recording;
use sage_avatar::plugin::{
    AvatarModel, BodyPose, HeadHeight, ModelSource, PoseSource, RecordingPlayer, SageAvatar,
    SagePlugin, SagePlugins, SageStats, SpawnSageAvatar, spawn_playback_trackers,
};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[path = "common/soak.rs"]
mod soak;

#[derive(Parser)]
struct Args {
    /// Recordings to replay (avatar i plays recording i mod n).
    #[arg(long, num_args = 1.., default_values = [
        "assets/recordings/12_01.sagerec",
        "assets/recordings/02_04.sagerec",
        "assets/recordings/05_09.sagerec",
        "assets/recordings/60_09.sagerec",
        "assets/recordings/135_09.sagerec",
    ])]
    recordings: Vec<PathBuf>,
    /// Number of avatars.
    #[arg(long, default_value_t = 1)]
    avatars: usize,
    /// Turn the solve stage off (the model's poses as they are).
    #[arg(long)]
    no_solve: bool,
    /// Turn the solve's locomotion state off (the feet follow the model's contacts only).
    #[arg(long)]
    no_locomotion: bool,
    /// Step the clock by 1/60 s per update as fast as the machine goes, instead of real time.
    #[arg(long)]
    fast: bool,
    /// Seconds to run (default: the first recording's length).
    #[arg(long)]
    seconds: Option<f64>,
    /// Run the model on the AsyncComputeTaskPool (one frame behind) instead of inline.
    #[arg(long)]
    async_inference: bool,
    /// Level of detail: the last N avatars are far ones: they run the model on every
    /// `--far-every`-th tick (`SageAvatar::model_every`, default 2: 30 Hz) and on `--far-model`
    /// if given; the others on every tick with the main weights.
    #[arg(long, default_value_t = 0)]
    far: usize,
    /// The far avatars' model rate divider (`SageAvatar::model_every`).
    #[arg(long, default_value_t = 2)]
    far_every: u32,
    /// The far avatars' own model (`AvatarModel`): `tiny` for the bundled tiny weights, or a
    /// weight file.
    #[arg(long)]
    far_model: Option<String>,
    /// Chunks each frame's model steps split into, run on the ComputeTaskPool (0: as many as it
    /// runs; 1: one thread). Poses are the same for any value.
    #[arg(long, default_value_t = 0)]
    model_threads: usize,
    /// Weight file (default: the bundled weights).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Soak: this many simulated seconds on looping recordings with dropouts (`--avatars`
    /// defaults to 4 here); see the file's header.
    #[arg(long)]
    soak: Option<f64>,
    /// Where the soak writes `soak.csv` and `soak.png`.
    #[arg(long, default_value = "out/soak")]
    soak_out: PathBuf,
    /// Seed of the soak's dropouts.
    #[arg(long, default_value_t = 2026)]
    soak_seed: u64,
}

/// Every model-rate pose of every avatar.
#[derive(Resource, Default)]
struct Log(Vec<(Entity, Vec<BodyPose>)>);

fn log(mut log: ResMut<Log>, q: Query<&BodyPose>) {
    for (e, poses) in &mut log.0 {
        if let Ok(b) = q.get(*e)
            && b.source == PoseSource::Estimated
            && poses.last().is_none_or(|l| l.tick != b.tick)
        {
            poses.push(b.clone());
        }
    }
}

fn metrics(rec: &Recording, poses: &[BodyPose]) -> Option<Metrics> {
    let gt = rec.ground_truth_clip(60.0)?;
    // tick k of an unlooped stream is recording frame k; skip tick 0 (no velocity), as eval does
    let pred: Vec<_> = poses
        .iter()
        .filter(|p| p.tick >= 1 && (p.tick as usize) < gt.local_rotations.len())
        .map(|p| {
            let mut l = p.local_rotations;
            l[0] = bevy_to_model_rot(l[0]);
            l
        })
        .collect();
    let n = pred.len();
    (n > 3).then(|| {
        evaluate_sequence(
            &Skeleton::smpl_mean(),
            &pred,
            &gt.local_rotations[1..1 + n],
            &gt.root_translation[1..1 + n],
            60.0,
        )
    })
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let recordings: Vec<Arc<Recording>> = args
        .recordings
        .iter()
        .map(|p| Recording::from_path(p).map(Arc::new))
        .collect::<Result<_, _>>()?;
    let seconds = args
        .seconds
        .unwrap_or_else(|| recordings[0].duration())
        .max(0.1);
    let mut plugin = SagePlugin::default()
        .with_async_inference(args.async_inference)
        .with_model_threads(args.model_threads);
    if let Some(w) = &args.weights {
        plugin = plugin.with_model(w);
    }
    let mut app = App::new();
    if let Some(secs) = args.soak {
        app.add_plugins((
            MinimalPlugins,
            // the plugin's warnings (a weight file that does not load, a non-commercial licence)
            bevy::log::LogPlugin::default(),
            TransformPlugin,
            SagePlugins.set(plugin),
        ));
        let avatars = if args.avatars == 1 { 4 } else { args.avatars };
        let ok = soak::run(
            app,
            soak::SoakArgs {
                seconds: secs,
                avatars,
                recordings,
                seed: args.soak_seed,
                csv: args.soak_out.join("soak.csv"),
                png: args.soak_out.join("soak.png"),
            },
        )?;
        std::process::exit(if ok { 0 } else { 1 });
    }
    app.add_plugins((
        MinimalPlugins.set(ScheduleRunnerPlugin::run_loop(Duration::from_secs_f64(
            1.0 / 240.0,
        ))),
        bevy::log::LogPlugin::default(),
        TransformPlugin,
        SagePlugins.set(plugin),
    ))
    .init_resource::<Log>()
    .add_systems(PostUpdate, log);
    if args.fast {
        app.insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
            1.0 / 60.0,
        )));
    }
    app.finish();
    app.cleanup();
    let far_model = match args.far_model.as_deref() {
        None => None,
        Some("tiny") => ModelSource::BundledTiny.load()?,
        Some(path) => ModelSource::File(path.into()).load()?,
    };
    if args.far > 0 {
        println!(
            "far avatars: the last {} of {}, model every {} tick(s), on {}",
            args.far.min(args.avatars),
            args.avatars,
            args.far_every,
            far_model.as_ref().map_or("the main weights", |m| m.name())
        );
    }
    let mut avatars = Vec::new();
    {
        let world = app.world_mut();
        let mut commands = world.commands();
        for i in 0..args.avatars {
            let rec = recordings[i % recordings.len()].clone();
            let far = i + args.far >= args.avatars;
            let a = commands
                .spawn_sage_avatar(
                    SageAvatar::default()
                        .with_seed(10 + i as u64)
                        .with_head_height(HeadHeight::Model)
                        .with_model_every(if far { args.far_every } else { 1 })
                        .with_solve(if args.no_solve {
                            sage_avatar::solve::SolveSettings::off()
                        } else {
                            let mut s = sage_avatar::solve::SolveSettings::default();
                            s.locomotion.enabled = !args.no_locomotion;
                            s
                        }),
                )
                .root;
            if let (true, Some(m)) = (far, &far_model) {
                commands.entity(a).insert(AvatarModel(m.clone()));
            }
            let p = spawn_playback_trackers(&mut commands, a, rec.clone());
            avatars.push((a, p, rec));
        }
        world.flush();
        for (a, p, _) in &avatars {
            world.get_mut::<RecordingPlayer>(*p).unwrap().looping = false;
            world.resource_mut::<Log>().0.push((*a, Vec::new()));
        }
    }
    let start = Instant::now();
    let mut frames = 0u64;
    let mut update_time = 0.0;
    // per update: model time and the whole update, ms (the first second is warm-up)
    let mut per_frame: Vec<(f64, f64)> = Vec::new();
    loop {
        let t = Instant::now();
        app.update();
        let dt = t.elapsed().as_secs_f64();
        update_time += dt;
        frames += 1;
        if frames > 60 {
            let model = app.world().resource::<SageStats>().frame_model_seconds();
            per_frame.push((1e3 * model, 1e3 * dt));
        }
        let elapsed = app.world().resource::<Time>().elapsed_secs_f64();
        if elapsed >= seconds {
            break;
        }
        if !args.fast {
            // real time: wait for the next frame (240 Hz loop)
            std::thread::sleep(Duration::from_secs_f64(1.0 / 240.0).saturating_sub(t.elapsed()));
        }
    }
    let wall = start.elapsed().as_secs_f64();
    let batch = app.world().resource::<SageStats>();
    let steps = batch.total_steps();
    println!(
        "{} avatar(s), {:.2} s of app time in {:.2} s wall ({frames} updates, {}, inference {})",
        args.avatars,
        seconds,
        wall,
        if args.fast { "fast" } else { "real time" },
        if args.async_inference {
            "async"
        } else {
            "inline"
        }
    );
    println!(
        "model steps: {steps} = {:.1} per wall-clock second ({:.1} per avatar)",
        steps as f64 / wall,
        steps as f64 / wall / args.avatars as f64
    );
    println!(
        "per model step: model {:.3} ms, plugin gather+solve+apply {:.3} ms (solve stage {:.4} ms), whole update {:.3} ms",
        1e3 * batch.total_model_seconds() / steps.max(1) as f64,
        1e3 * batch.total_plugin_seconds() / steps.max(1) as f64,
        1e3 * batch.total_solve_seconds() / steps.max(1) as f64,
        1e3 * update_time / steps.max(1) as f64,
    );
    println!(
        "per frame: whole update (main thread) {:.3} ms",
        1e3 * update_time / frames as f64
    );
    if !per_frame.is_empty() {
        let pct = |mut v: Vec<f64>, q: f64| {
            v.sort_by(f64::total_cmp);
            v[((v.len() - 1) as f64 * q).round() as usize]
        };
        let model: Vec<f64> = per_frame.iter().map(|p| p.0).collect();
        let whole: Vec<f64> = per_frame.iter().map(|p| p.1).collect();
        println!(
            "per update after the first second ({} updates; one 60 Hz tick each with --fast): model median {:.3} ms, p99 {:.3} ms; whole update median {:.3} ms, p99 {:.3} ms; model threads {}",
            per_frame.len(),
            pct(model.clone(), 0.5),
            pct(model, 0.99),
            pct(whole.clone(), 0.5),
            pct(whole, 0.99),
            match args.model_threads {
                0 => "auto".to_string(),
                t => t.to_string(),
            }
        );
    }
    let log = &app.world().resource::<Log>().0;
    println!(
        "| avatar | recording | ticks | MPJRE | MPJPE | Lower PE | Jitter | GT Jitter | feet planted (L / R) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (k, ((_, poses), (_, _, rec))) in log.iter().zip(&avatars).enumerate() {
        let planted = |side: usize| {
            100.0 * poses.iter().filter(|p| p.foot_contact[side]).count() as f64
                / poses.len().max(1) as f64
        };
        let feet = format!("{:.0} % / {:.0} %", planted(0), planted(1));
        match metrics(rec, poses) {
            Some(m) => println!(
                "| {k} | {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {feet} |",
                rec.header.source,
                poses.len(),
                m.mpjre,
                m.mpjpe,
                m.lower_pe,
                m.jitter,
                m.gt_jitter
            ),
            None => println!(
                "| {k} | {} | {} | – | – | – | – | – | {feet} |",
                rec.header.source,
                poses.len()
            ),
        }
    }
    Ok(())
}
