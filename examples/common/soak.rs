//! `examples/headless.rs --soak SECONDS`: long play in simulated time. Avatars walk on looping
//! recordings (each loop continues where the last one ended), with seeded tracker dropouts (one
//! tracker for 0.1–3 s, or the whole headset for up to 5 s); every simulated minute the process's
//! resident heap (`RssAnon`) and whole resident memory (`VmRSS`), the update and model-step
//! times, non-finite poses and tracking events are logged. At the end: a CSV and a PNG of the
//! memory and time curves, and a verdict (heap flat after the warm-up minute within 1 MiB, no
//! non-finite pose).

use bevy::prelude::{
    App, Entity, IntoScheduleConfigs, MessageReader, PostUpdate, Query, ResMut, Resource, Update,
    Vec3,
};
use bevy::time::TimeUpdateStrategy;
use plotters::prelude::*;
use sage_avatar::motion::recording::Recording;
use sage_avatar::plugin::{
    BodyPose, HeadHeight, PoseKind, SageAvatar, SageStats, SageSystems, SageTime, SpawnSageAvatar,
    Tracker, TrackerRole, TrackerSample, TrackerSamples, TrackerSource, TrackingLost,
    TrackingRestored,
};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Soak settings.
pub struct SoakArgs {
    /// Simulated seconds (at 60 updates per simulated second).
    pub seconds: f64,
    /// Avatars.
    pub avatars: usize,
    /// Recordings (avatar i walks recording i mod n).
    pub recordings: Vec<Arc<Recording>>,
    /// Seed of the dropouts.
    pub seed: u64,
    /// CSV of the per-minute log.
    pub csv: PathBuf,
    /// PNG of the curves.
    pub png: PathBuf,
}

/// A tiny seeded generator (splitmix64), so the dropouts repeat run to run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// One avatar's feed: a looping recording and its dropouts.
struct Walker {
    trackers: [Entity; 3],
    rec: Arc<Recording>,
    /// Where the recording's clip time 0 lies on the clock.
    loop_start: f64,
    /// Horizontal offset of the current loop (each loop continues where the last ended).
    offset: Vec3,
    /// Per tracker: no samples until this time.
    silent_until: [f64; 3],
}

#[derive(Resource)]
struct Feed {
    walkers: Vec<Walker>,
    rng: Rng,
    dropouts: u64,
}

/// Pushes every avatar's tracker samples for this frame (before `Gather`).
fn feed(time: SageTime, mut f: ResMut<Feed>, mut samples: Query<&mut TrackerSamples>) {
    let now = time.now();
    let dt = 1.0 / 60.0;
    let Feed {
        walkers,
        rng,
        dropouts,
    } = &mut *f;
    for w in walkers.iter_mut() {
        let frames = &w.rec.frames;
        let duration = frames.last().map_or(0.0, |l| l.time).max(dt);
        if now - w.loop_start > duration {
            // the next loop starts where this one ended (horizontally)
            let (first, last) = (
                frames[0].poses[0].position,
                frames[frames.len() - 1].poses[0].position,
            );
            let d = last - first;
            w.offset += Vec3::new(d.x, 0.0, d.z);
            w.loop_start += duration;
        }
        // a dropout starts with probability 1/30 per simulated second
        if rng.unit() < dt / 30.0 {
            *dropouts += 1;
            if rng.unit() < 0.2 {
                let until = now + 0.5 + 4.5 * rng.unit(); // the headset off
                w.silent_until = [until; 3];
            } else {
                let k = (rng.next() % 3) as usize;
                w.silent_until[k] = now + 0.1 + 2.9 * rng.unit();
            }
        }
        let t = now - w.loop_start;
        let i = frames
            .partition_point(|fr| fr.time < t)
            .min(frames.len() - 1);
        for k in 0..3 {
            if now < w.silent_until[k] {
                continue;
            }
            if let Ok(mut s) = samples.get_mut(w.trackers[k]) {
                let p = frames[i].poses[k];
                let _ = s.push(TrackerSample {
                    time: now,
                    position: p.position + w.offset,
                    rotation: p.rotation,
                });
            }
        }
    }
}

/// Counts of this minute.
#[derive(Resource, Default)]
struct Minute {
    non_finite: u64,
    lost: u64,
    restored: u64,
    estimated: u64,
    shown: u64,
}

fn watch(
    q: Query<&BodyPose>,
    mut m: ResMut<Minute>,
    mut lost: MessageReader<TrackingLost>,
    mut restored: MessageReader<TrackingRestored>,
) {
    for b in &q {
        m.shown += 1;
        m.estimated += u64::from(b.source == sage_avatar::plugin::PoseSource::Estimated);
        if !(b.positions.iter().all(|p| p.is_finite())
            && b.local_rotations.iter().all(|r| r.is_finite()))
        {
            m.non_finite += 1;
        }
    }
    m.lost += lost.read().count() as u64;
    m.restored += restored.read().count() as u64;
}

/// A field of /proc/self/status in MiB (Linux; NaN elsewhere): `VmRSS` (all resident memory)
/// or `RssAnon` (the resident heap and stacks: what a leak grows; the code's file-backed pages
/// can be evicted under memory pressure from other processes, which makes VmRSS drop).
fn status_mib(field: &str) -> f64 {
    let read = || -> Option<f64> {
        let s = std::fs::read_to_string("/proc/self/status").ok()?;
        let line = s.lines().find(|l| l.starts_with(field))?;
        let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kib / 1024.0)
    };
    read().unwrap_or(f64::NAN)
}

/// One logged minute.
struct Row {
    minute: f64,
    rss_mib: f64,
    anon_mib: f64,
    update_mean_ms: f64,
    update_p99_ms: f64,
    model_ms_per_step: f64,
    steps: u64,
    estimated_share: f64,
    lost: u64,
    restored: u64,
    non_finite: u64,
}

/// Runs the soak; returns whether it passed (memory flat, no non-finite pose).
pub fn run(mut app: App, a: SoakArgs) -> anyhow::Result<bool> {
    app.insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
        1.0 / 60.0,
    )))
    .init_resource::<Minute>()
    .add_systems(Update, feed.before(SageSystems::Gather))
    .add_systems(PostUpdate, watch);
    app.finish();
    app.cleanup();
    let mut walkers = Vec::new();
    {
        let world = app.world_mut();
        let mut commands = world.commands();
        for i in 0..a.avatars {
            let avatar = commands
                .spawn_sage_avatar(
                    SageAvatar::default()
                        .with_seed(10 + i as u64)
                        .with_head_height(HeadHeight::Model),
                )
                .root;
            let trackers = TrackerRole::ALL.map(|role| {
                commands
                    .spawn((
                        Tracker::new(role, avatar)
                            .with_kind(PoseKind::Joint)
                            .with_source(TrackerSource::Samples),
                        TrackerSamples::default(),
                    ))
                    .id()
            });
            walkers.push(Walker {
                trackers,
                rec: a.recordings[i % a.recordings.len()].clone(),
                loop_start: 0.0,
                offset: Vec3::ZERO,
                silent_until: [0.0; 3],
            });
        }
        world.flush();
    }
    app.insert_resource(Feed {
        walkers,
        rng: Rng(a.seed),
        dropouts: 0,
    });
    let updates = (a.seconds * 60.0).round() as u64;
    let per_minute = 3600u64;
    let mut rows: Vec<Row> = Vec::new();
    let mut times: Vec<f64> = Vec::with_capacity(per_minute as usize);
    let (mut steps0, mut model0) = (0u64, 0.0f64);
    let wall = Instant::now();
    println!(
        "soak: {} avatars, {:.0} simulated s ({updates} updates at 60 Hz)",
        a.avatars, a.seconds
    );
    println!(
        "| minute | heap RSS (MiB) | RSS (MiB) | update mean (ms) | update p99 (ms) | model per step (ms) | estimated | lost / restored | non-finite |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for u in 1..=updates {
        let t = Instant::now();
        app.update();
        times.push(t.elapsed().as_secs_f64() * 1e3);
        if u % per_minute == 0 || u == updates {
            let b = app.world().resource::<SageStats>();
            let (steps, model) = (b.total_steps() - steps0, b.total_model_seconds() - model0);
            (steps0, model0) = (b.total_steps(), b.total_model_seconds());
            let m = std::mem::take(&mut *app.world_mut().resource_mut::<Minute>());
            times.sort_by(f64::total_cmp);
            let row = Row {
                minute: u as f64 / per_minute as f64,
                rss_mib: status_mib("VmRSS:"),
                anon_mib: status_mib("RssAnon:"),
                update_mean_ms: times.iter().sum::<f64>() / times.len() as f64,
                update_p99_ms: times[(times.len() * 99 / 100).min(times.len() - 1)],
                model_ms_per_step: 1e3 * model / steps.max(1) as f64,
                steps,
                estimated_share: m.estimated as f64 / m.shown.max(1) as f64,
                lost: m.lost,
                restored: m.restored,
                non_finite: m.non_finite,
            };
            times.clear();
            println!(
                "| {:.1} | {:.2} | {:.2} | {:.3} | {:.3} | {:.3} | {:.1} % | {} / {} | {} |",
                row.minute,
                row.anon_mib,
                row.rss_mib,
                row.update_mean_ms,
                row.update_p99_ms,
                row.model_ms_per_step,
                100.0 * row.estimated_share,
                row.lost,
                row.restored,
                row.non_finite
            );
            rows.push(row);
        }
    }
    let dropouts = app.world().resource::<Feed>().dropouts;
    write_csv(&a.csv, &rows)?;
    draw(&a.png, &rows, a.avatars)?;
    // memory after the warm-up minute
    let warm = rows.iter().find(|r| r.minute >= 1.0).map(|r| r.anon_mib);
    let growth = match (warm, rows.last()) {
        (Some(w), Some(l)) => l.anon_mib - w,
        _ => f64::NAN,
    };
    let peak = rows.iter().map(|r| r.anon_mib).fold(f64::NAN, f64::max);
    let non_finite: u64 = rows.iter().map(|r| r.non_finite).sum();
    let flat = growth.abs() <= 1.0;
    println!(
        "{} model steps in {:.1} min wall; {dropouts} dropouts; heap RSS after minute 1 → end: {:+.2} MiB (peak {peak:.1} MiB); non-finite poses: {non_finite}",
        app.world().resource::<SageStats>().total_steps(),
        wall.elapsed().as_secs_f64() / 60.0,
        growth
    );
    println!(
        "verdict: memory {} , poses {}; wrote {} and {}",
        if flat { "flat (≤ 1 MiB)" } else { "GREW" },
        if non_finite == 0 {
            "finite"
        } else {
            "NON-FINITE"
        },
        a.csv.display(),
        a.png.display()
    );
    Ok(flat && non_finite == 0)
}

fn write_csv(path: &Path, rows: &[Row]) -> anyhow::Result<()> {
    let mut s = String::from(
        "minute,anon_mib,rss_mib,update_mean_ms,update_p99_ms,model_ms_per_step,steps,estimated_share,lost,restored,non_finite\n",
    );
    for r in rows {
        s += &format!(
            "{:.3},{:.3},{:.3},{:.4},{:.4},{:.4},{},{:.4},{},{},{}\n",
            r.minute,
            r.anon_mib,
            r.rss_mib,
            r.update_mean_ms,
            r.update_p99_ms,
            r.model_ms_per_step,
            r.steps,
            r.estimated_share,
            r.lost,
            r.restored,
            r.non_finite
        );
    }
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d)?;
    }
    std::fs::write(path, s)?;
    Ok(())
}

/// A curve of the PNG: its name, colour and value per row.
type Series = (&'static str, RGBColor, fn(&Row) -> f64);

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSansMono.ttf");

/// Two panels over simulated minutes: resident memory, and the update / model-step times.
fn draw(path: &Path, rows: &[Row], avatars: usize) -> anyhow::Result<()> {
    if rows.is_empty() {
        return Ok(());
    }
    let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    let root = BitMapBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(340);
    let end = rows.last().map_or(1.0, |r| r.minute).max(1.0);
    let (lo, hi) = rows
        .iter()
        .flat_map(|r| [r.rss_mib, r.anon_mib])
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    let pad = ((hi - lo) * 0.2).max(2.0);
    let mut c = ChartBuilder::on(&top)
        .caption(
            format!("soak, {avatars} avatars: resident memory per simulated minute"),
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(0f64..end, (lo - pad)..(hi + pad))?;
    c.configure_mesh()
        .x_desc("simulated minutes")
        .y_desc("MiB")
        .label_style(("sans-serif", 13))
        .draw()?;
    let memory: [Series; 2] = [
        ("heap RSS (RssAnon)", BLUE, |r| r.anon_mib),
        ("RSS (VmRSS)", RGBColor(150, 150, 150), |r| r.rss_mib),
    ];
    for (name, color, f) in memory {
        c.draw_series(LineSeries::new(
            rows.iter().map(|r| (r.minute, f(r))),
            color.stroke_width(2),
        ))?
        .label(name)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2)));
        c.draw_series(
            rows.iter()
                .map(|r| plotters::element::Circle::new((r.minute, f(r)), 3, color.filled())),
        )?;
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()?;
    let top_ms = rows
        .iter()
        .map(|r| r.update_p99_ms)
        .fold(0.0, f64::max)
        .max(0.1)
        * 1.25;
    let mut c = ChartBuilder::on(&bottom)
        .caption(
            "time per update (60 Hz) and per model step",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(0f64..end, 0f64..top_ms)?;
    c.configure_mesh()
        .x_desc("simulated minutes")
        .y_desc("ms")
        .label_style(("sans-serif", 13))
        .draw()?;
    let series: [Series; 3] = [
        ("update, mean", BLUE, |r| r.update_mean_ms),
        ("update, p99", RED, |r| r.update_p99_ms),
        ("model per step", GREEN, |r| r.model_ms_per_step),
    ];
    for (name, color, f) in series {
        c.draw_series(LineSeries::new(
            rows.iter().map(|r| (r.minute, f(r))),
            color.stroke_width(2),
        ))?
        .label(name)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2)));
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()?;
    root.present()?;
    Ok(())
}
