//! The main demo: held-out tracker recordings (`assets/recordings/`) replayed through the plugin.
//! The wooden mannequin is the estimate from the three trackers alone; the translucent blue
//! ghost is the recording's ground truth.
//!
//! ```sh
//! cargo run --release --features render --example playback
//! cargo run --release --features render --example playback -- --clip 135_09
//! ```
//!
//! Mouse: left-drag orbits, wheel zooms. The panel picks the clip, plays / pauses / scrubs /
//! changes speed, toggles the ghost, trackers, skeleton and refiner, switches the avatar to the
//! bundled `tiny` model (the far-avatar level of detail; `--tiny` starts on it) and back, and
//! shows live metrics against the ground truth and the model's time per frame.

mod common;

use bevy::prelude::*;
use bevy_egui::{EguiContexts, EguiPlugin, EguiPrimaryContextPass, egui};
use clap::Parser;
use common::Orbit;
use sage_avatar::body::skeleton::METRIC_LOWER;
use sage_avatar::body::{NUM_JOINTS, Skeleton, forward_kinematics};
use sage_avatar::motion::recording::Recording;
use sage_avatar::plugin::{
    AvatarEntities, AvatarJoint, AvatarModel, HeadHeight, Joint, LocomotionSettings, ModelSource,
    PoseEstimated, RecordingPlayer, SageAvatar, SageGizmos, SageMannequin, SagePlugins, SageStats,
    SageSystems, SpawnSageAvatar, model_head_height, rig_head_height, spawn_playback_trackers,
};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Parser)]
struct Args {
    /// Clip to start with (a file name in assets/recordings without extension).
    #[arg(long, default_value = "12_01")]
    clip: String,
    /// Start with the ghost hidden.
    #[arg(long)]
    no_ghost: bool,
    /// Take a screenshot at `--at` seconds into the clip, then exit (app time advances 1/15 s
    /// per frame, so the picture is the same on any machine).
    #[arg(long)]
    screenshot: Option<PathBuf>,
    /// Seconds into the clip for `--screenshot`.
    #[arg(long, default_value_t = 3.0)]
    at: f64,
    /// Start on the bundled `tiny` model (`AvatarModel`) instead of the shared `cpu-64`.
    #[arg(long)]
    tiny: bool,
    /// Walk on the model's own steps (`LocomotionSettings::model_walk()`, the default before
    /// 2026-12-24) instead of planted walking feet (`docs/solve.md`, "Planted walking feet").
    #[arg(long)]
    model_walk: bool,
}

/// The clips, the avatar, the ghost, and the live statistics.
#[derive(Resource)]
struct Demo {
    clips: Vec<(String, Arc<Recording>)>,
    current: usize,
    avatar: Entity,
    ghost: AvatarEntities,
    player: Option<Entity>,
    show_ghost: bool,
    paused: bool,
    speed: f64,
    stats: Stats,
    model_ms: f64,
    /// The bundled `tiny` engine while the avatar runs on it (`AvatarModel`).
    tiny: Option<Arc<sage_avatar::model::Engine>>,
}

/// Errors of the estimate against the ground truth since the clip (re)started.
#[derive(Default)]
struct Stats {
    last_tick: Option<u64>,
    ticks: usize,
    sum_mpjpe: f64,
    sum_lower: f64,
    sum_jitter: f64,
    jitter_n: usize,
    history: VecDeque<[Vec3; NUM_JOINTS]>,
    series: VecDeque<f32>,
}

fn load_clips() -> Vec<(String, Arc<Recording>)> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/recordings");
    let mut paths: Vec<_> = std::fs::read_dir(&dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    paths.retain(|p: &PathBuf| p.extension().is_some_and(|e| e == "sagerec"));
    paths.sort();
    paths
        .into_iter()
        .filter_map(|p| match Recording::from_path(&p) {
            Ok(r) => Some((p.file_stem()?.to_string_lossy().into_owned(), Arc::new(r))),
            Err(e) => {
                warn!("skipping {}: {e}", p.display());
                None
            }
        })
        .collect()
}

fn main() -> AppExit {
    let args = Args::parse();
    let clips = load_clips();
    if clips.is_empty() {
        eprintln!("no recordings in assets/recordings");
        return AppExit::error();
    }
    let current = clips.iter().position(|(n, _)| *n == args.clip).unwrap_or(0);
    let mut app = App::new();
    app.add_plugins(common::default_plugins("sage_avatar — recorded playback"))
        .add_plugins((SagePlugins, EguiPlugin::default()))
        .insert_resource(Orbit::default())
        .insert_resource(Startup0 {
            clips,
            current,
            show_ghost: !args.no_ghost,
            tiny: args.tiny,
            model_walk: args.model_walk,
        })
        .add_systems(Startup, setup)
        .add_systems(
            Update,
            (
                (pose_ghost, statistics).after(SageSystems::Apply),
                common::orbit_camera.after(SageSystems::Apply),
                common::draw_grid,
            ),
        )
        .add_systems(EguiPrimaryContextPass, ui);
    if let Some(path) = args.screenshot {
        // the player feeds the recording's own frames, so larger app-time steps give the same
        // model steps (4 per frame) in a quarter of the (software-rendered) frames
        common::plan_screenshot(&mut app, path, args.at, 15.0);
    }
    app.run()
}

/// What setup needs.
#[derive(Resource)]
struct Startup0 {
    clips: Vec<(String, Arc<Recording>)>,
    current: usize,
    show_ghost: bool,
    tiny: bool,
    model_walk: bool,
}

fn setup(
    mut commands: Commands,
    start: Res<Startup0>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    mut orbit: ResMut<Orbit>,
) {
    common::spawn_scene(&mut commands, &mut meshes, &mut materials);
    // recordings synthesised from mocap are on the SMPL mean skeleton: no calibration needed
    let mut settings = SageAvatar::default().with_head_height(HeadHeight::Model);
    if start.model_walk {
        let mut solve = settings.solve;
        solve.locomotion = LocomotionSettings::model_walk();
        settings = settings.with_solve(solve);
    }
    let avatar = commands.spawn_sage_avatar(settings).root;
    let ghost = commands.spawn_sage_avatar(SageAvatar::default());
    commands.entity(ghost.root).insert((
        SageMannequin {
            color: Color::srgba(0.35, 0.6, 1.0, 0.35),
        },
        GhostMarker,
        if start.show_ghost {
            Visibility::Inherited
        } else {
            Visibility::Hidden
        },
    ));
    orbit.follow = Some(ghost.joints[0]);
    let mut demo = Demo {
        clips: start.clips.clone(),
        current: start.current,
        avatar,
        ghost,
        player: None,
        show_ghost: start.show_ghost,
        paused: false,
        speed: 1.0,
        stats: Stats::default(),
        model_ms: 0.0,
        tiny: None,
    };
    if start.tiny {
        set_tiny(&mut commands, &mut demo, true);
    }
    play(&mut commands, &mut demo, None);
    commands.insert_resource(demo);
}

/// The ghost avatar (no trackers: the plugin leaves its joints alone).
#[derive(Component)]
struct GhostMarker;

/// Starts the current clip (despawning the previous player and its trackers).
fn play(commands: &mut Commands, demo: &mut Demo, old: Option<&RecordingPlayer>) {
    if let (Some(p), Some(old)) = (demo.player, old) {
        for t in old.trackers {
            commands.entity(t).despawn();
        }
        commands.entity(p).despawn();
    }
    let rec = demo.clips[demo.current].1.clone();
    demo.player = Some(spawn_playback_trackers(commands, demo.avatar, rec));
    demo.stats = Stats::default();
}

/// The ground truth of the frame being played, on the ghost.
fn pose_ghost(
    demo: Res<Demo>,
    players: Query<&RecordingPlayer>,
    mut joints: Query<(&AvatarJoint, &mut Transform)>,
) {
    let Some(frame) = demo
        .player
        .and_then(|p| players.get(p).ok())
        .and_then(|p| p.current_frame())
    else {
        return;
    };
    let Some(gt) = &frame.ground_truth else {
        return;
    };
    let scale = model_head_height() / rig_head_height(&SageAvatar::default().rig);
    for (j, mut tf) in &mut joints {
        if j.avatar != demo.ghost.root {
            continue;
        }
        tf.rotation = gt.local_rotations[j.joint.index()];
        if j.joint == Joint::Pelvis {
            tf.translation = gt.root_position;
            tf.scale = Vec3::splat(scale);
        }
    }
}

/// Joint positions on the SMPL mean skeleton, head at `head` (Bevy frame).
fn head_aligned(local: &[Quat; NUM_JOINTS], head: Option<Vec3>, root: Vec3) -> [Vec3; NUM_JOINTS] {
    let p = forward_kinematics(&Skeleton::smpl_mean(), local, root).positions;
    match head {
        Some(h) => p.map(|x| x - p[15] + h),
        None => p,
    }
}

/// Live metrics of every model step against the ground truth at its time.
fn statistics(
    mut demo: ResMut<Demo>,
    players: Query<&RecordingPlayer>,
    mut steps: MessageReader<PoseEstimated>,
    batch: Res<SageStats>,
) {
    let k = 1.0 - (-0.05f64).exp();
    demo.model_ms += (batch.frame_model_seconds() * 1e3 - demo.model_ms) * k;
    let Some(player) = demo.player.and_then(|p| players.get(p).ok()) else {
        return;
    };
    let avatar = demo.avatar;
    for step in steps.read().filter(|s| s.avatar == avatar) {
        let body = &step.pose;
        let Some(t) = player.recording_time_at(body.time) else {
            continue;
        };
        let frames = &player.recording.frames;
        let i = frames
            .partition_point(|f| f.time < t - 1e-4)
            .min(frames.len() - 1);
        let Some(gt) = &frames[i].ground_truth else {
            continue;
        };
        let g = head_aligned(&gt.local_rotations, None, gt.root_position);
        let p = head_aligned(&body.local_rotations, Some(g[15]), Vec3::ZERO);
        let err: Vec<f32> = (0..NUM_JOINTS).map(|j| p[j].distance(g[j])).collect();
        let mpjpe = err.iter().sum::<f32>() / NUM_JOINTS as f32;
        let lower = METRIC_LOWER.iter().map(|&j| err[j]).sum::<f32>() / METRIC_LOWER.len() as f32;
        let s = &mut demo.stats;
        if s.last_tick.is_some_and(|l| l + 1 != body.tick) {
            s.history.clear(); // a restart: no jerk across it
        }
        s.last_tick = Some(body.tick);
        s.ticks += 1;
        s.sum_mpjpe += mpjpe as f64;
        s.sum_lower += lower as f64;
        s.history.push_back(p);
        if s.history.len() > 4 {
            s.history.pop_front();
        }
        if s.history.len() == 4 {
            let h = &s.history;
            let jerk: f32 = (0..NUM_JOINTS)
                .map(|j| (h[3][j] - 3.0 * h[2][j] + 3.0 * h[1][j] - h[0][j]).length())
                .sum::<f32>()
                / NUM_JOINTS as f32
                * 60f32.powi(3);
            s.sum_jitter += jerk as f64 / 100.0;
            s.jitter_n += 1;
        }
        s.series.push_back(mpjpe * 100.0);
        if s.series.len() > 600 {
            s.series.pop_front();
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn ui(
    mut contexts: EguiContexts,
    mut commands: Commands,
    mut demo: ResMut<Demo>,
    mut players: Query<&mut RecordingPlayer>,
    mut avatars: Query<&mut SageAvatar>,
    mut ghosts: Query<&mut Visibility, With<GhostMarker>>,
    mut gizmo_settings: ResMut<SageGizmos>,
    mut time: ResMut<Time<Virtual>>,
    mut orbit: ResMut<Orbit>,
    batch: Res<SageStats>,
) -> Result {
    let ctx = contexts.ctx_mut()?;
    let demo = &mut *demo;
    let mut switch_to = None;
    egui::Window::new("SAGE avatar")
        .default_pos([12.0, 12.0])
        .default_width(300.0)
        .resizable(false)
        .show(ctx, |ui| {
            let names: Vec<String> = demo.clips.iter().map(|(n, _)| n.clone()).collect();
            egui::ComboBox::from_label("clip")
                .selected_text(&names[demo.current])
                .show_ui(ui, |ui| {
                    for (i, n) in names.iter().enumerate() {
                        if ui.selectable_label(i == demo.current, n).clicked() && i != demo.current
                        {
                            switch_to = Some(i);
                        }
                    }
                });
            ui.label(
                egui::RichText::new(&demo.clips[demo.current].1.header.description)
                    .small()
                    .weak(),
            );
            if let Some(mut p) = demo.player.and_then(|p| players.get_mut(p).ok()) {
                ui.horizontal(|ui| {
                    let label = if demo.paused { "▶ play" } else { "⏸ pause" };
                    if ui.button(label).clicked() {
                        demo.paused = !demo.paused;
                        if demo.paused {
                            time.pause();
                        } else {
                            time.unpause();
                        }
                    }
                    if ui.button("⏮ restart").clicked() {
                        p.seek(0.0);
                        demo.stats = Stats::default();
                    }
                });
                let end = p.recording.frames.last().map_or(0.0, |f| f.time);
                let mut pos = p.position();
                let slider = ui.add(egui::Slider::new(&mut pos, 0.0..=end).text("s"));
                // only a user's drag seeks (a slider may round its value on its own)
                if (slider.dragged() || slider.lost_focus()) && (pos - p.position()).abs() > 1e-3 {
                    p.seek(pos);
                    demo.stats = Stats::default();
                }
                ui.add(egui::Slider::new(&mut demo.speed, 0.25..=2.0).text("speed"));
                p.speed = demo.speed;
            }
            ui.separator();
            ui.horizontal(|ui| {
                if ui
                    .checkbox(&mut demo.show_ghost, "ghost (ground truth)")
                    .changed()
                {
                    for mut v in &mut ghosts {
                        *v = if demo.show_ghost {
                            Visibility::Inherited
                        } else {
                            Visibility::Hidden
                        };
                    }
                }
            });
            ui.horizontal(|ui| {
                ui.checkbox(&mut gizmo_settings.trackers, "trackers");
                ui.checkbox(&mut gizmo_settings.skeleton, "skeleton");
                if let Ok(mut a) = avatars.get_mut(demo.avatar) {
                    let mut r = a.use_refiner;
                    if ui.checkbox(&mut r, "refiner").changed() {
                        a.use_refiner = r;
                    }
                }
            });
            let mut tiny = demo.tiny.is_some();
            if ui
                .checkbox(&mut tiny, "tiny model (far-avatar LOD; blends over 0.3 s)")
                .changed()
            {
                set_tiny(&mut commands, demo, tiny);
            }
            ui.separator();
            let s = &demo.stats;
            let n = s.ticks.max(1) as f64;
            egui::Grid::new("metrics").striped(true).show(ui, |ui| {
                ui.label("MPJPE so far");
                ui.label(format!("{:.2} cm", 100.0 * s.sum_mpjpe / n));
                ui.end_row();
                ui.label("Lower PE so far");
                ui.label(format!("{:.2} cm", 100.0 * s.sum_lower / n));
                ui.end_row();
                ui.label("Jitter so far");
                ui.label(format!(
                    "{:.1} ×10² m/s³",
                    s.sum_jitter / s.jitter_n.max(1) as f64
                ));
                ui.end_row();
                ui.label("model time / frame");
                ui.label(format!("{:.2} ms", demo.model_ms));
                ui.end_row();
                ui.label("model steps");
                ui.label(format!("{}", batch.total_steps()));
                ui.end_row();
            });
            ui.label("MPJPE per model step (cm)");
            let (rect, _) = ui.allocate_exact_size(egui::vec2(280.0, 80.0), egui::Sense::hover());
            let painter = ui.painter_at(rect);
            painter.rect_filled(rect, 2.0, egui::Color32::from_gray(25));
            let top = s.series.iter().copied().fold(5.0f32, f32::max);
            let pts: Vec<egui::Pos2> = s
                .series
                .iter()
                .enumerate()
                .map(|(i, v)| {
                    egui::pos2(
                        rect.left() + rect.width() * i as f32 / 600.0,
                        rect.bottom() - rect.height() * v / top,
                    )
                })
                .collect();
            painter.add(egui::Shape::line(
                pts,
                egui::Stroke::new(1.5, egui::Color32::from_rgb(120, 200, 255)),
            ));
            painter.text(
                rect.left_top() + egui::vec2(4.0, 2.0),
                egui::Align2::LEFT_TOP,
                format!("{top:.0}"),
                egui::FontId::monospace(10.0),
                egui::Color32::GRAY,
            );
            ui.label(
                egui::RichText::new("wood: estimate from head + hands · blue: ground truth")
                    .small(),
            );
        });
    orbit.blocked = ctx.egui_wants_pointer_input() || ctx.is_pointer_over_egui();
    if let Some(i) = switch_to {
        let old = demo.player.and_then(|p| players.get(p).ok()).cloned();
        demo.current = i;
        play(&mut commands, demo, old.as_ref());
    }
    Ok(())
}

/// Puts the avatar on the bundled `tiny` model (`AvatarModel`) or back on the shared one.
fn set_tiny(commands: &mut Commands, demo: &mut Demo, on: bool) {
    if !on {
        demo.tiny = None;
        commands.entity(demo.avatar).remove::<AvatarModel>();
        return;
    }
    match ModelSource::BundledTiny.load() {
        Ok(Some(engine)) => {
            demo.tiny = Some(engine.clone());
            commands.entity(demo.avatar).insert(AvatarModel(engine));
        }
        Ok(None) => {}
        Err(e) => warn!("the bundled tiny model does not load: {e}"),
    }
}
