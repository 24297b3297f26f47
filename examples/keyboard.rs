//! Trackers simulated from the keyboard and mouse drive the avatar: walk, run, turn, crouch,
//! jump, reach with either hand. The head bobs and sways and the hands swing with the walk, so
//! the legs have something to follow. R records the trackers to a `.sagerec` file.
//!
//! ```sh
//! cargo run --release --features render --example keyboard
//! ```
//!
//! Keys: W/S walk, A/D step sideways, Shift run, ←/→ (or right-drag) turn, ↑/↓ look, C crouch
//! (hold), Space jump, Q/E reach with the left/right hand (hold), R start/stop recording,
//! G toggle the skeleton/tracker overlay, H toggle this help. Left-drag orbits the camera.

mod common;

use bevy::input::mouse::AccumulatedMouseMotion;
use bevy::prelude::*;
use bevy_egui::{EguiContexts, EguiPlugin, EguiPrimaryContextPass, egui};
use clap::Parser;
use common::Orbit;
use sage_avatar::plugin::{
    HeadHeight, RecordingSaved, SageAvatar, SageGizmos, SagePlugins, SageStats, SageSystems,
    SpawnSageAvatar, StartRecording, StopRecording, Tracker, TrackerRole, model_head_height,
};
use std::f32::consts::PI;
use std::path::PathBuf;

#[derive(Parser)]
struct Args {
    /// Folder for recordings (R).
    #[arg(long, default_value = "recordings")]
    record_dir: PathBuf,
    /// Drive the body with a built-in script (walk, turn, reach, crouch) instead of the keys.
    #[arg(long)]
    script: bool,
    /// Take a screenshot at `--at` seconds, then exit (app time advances 1/30 s per frame).
    #[arg(long)]
    screenshot: Option<PathBuf>,
    /// Seconds for `--screenshot`.
    #[arg(long, default_value_t = 4.0)]
    at: f64,
    /// Drive your own character (a humanoid .glb / .gltf / .vrm) instead of the mannequin.
    #[arg(long)]
    model: Option<PathBuf>,
    /// A bone map file for `--model` (see examples/character.rs).
    #[arg(long)]
    map: Option<PathBuf>,
}

/// What the player asks for this frame.
#[derive(Default, Clone, Copy)]
struct Intent {
    forward: f32,
    side: f32,
    run: bool,
    turn: f32,
    look: f32,
    crouch: bool,
    jump: bool,
    reach: [bool; 2],
}

/// The simulated body the trackers follow.
#[derive(Resource)]
struct Body {
    position: Vec3,
    yaw: f32,
    pitch: f32,
    velocity: Vec3,
    crouch: f32,
    jump_height: f32,
    jump_speed: f32,
    phase: f32,
    reach: [f32; 2],
    trackers: [Entity; 3],
    script: bool,
    show_help: bool,
    avatar: Entity,
    recording: Option<PathBuf>,
    record_dir: PathBuf,
    last_saved: Option<String>,
}

fn main() -> AppExit {
    let args = Args::parse();
    let mut app = App::new();
    let character = args
        .model
        .as_ref()
        .map(|m| common::prepare_character(&mut app, m, args.map.as_deref()));
    app.add_plugins(common::default_plugins("sage_avatar — keyboard trackers"))
        .add_plugins((SagePlugins, EguiPlugin::default()))
        .insert_resource(Orbit {
            distance: 4.5,
            ..default()
        })
        .insert_resource(Pending {
            script: args.script || args.screenshot.is_some(),
            record_dir: args.record_dir,
            character,
        })
        .add_systems(Startup, setup)
        .add_systems(
            Update,
            (
                simulate.before(SageSystems::Gather),
                record.before(SageSystems::Gather),
                common::orbit_camera.after(SageSystems::Apply),
                common::draw_grid,
            ),
        )
        .add_systems(EguiPrimaryContextPass, help);
    if let Some(path) = args.screenshot {
        common::plan_screenshot(&mut app, path, args.at, 30.0);
    }
    app.run()
}

#[derive(Resource)]
struct Pending {
    script: bool,
    record_dir: PathBuf,
    character: Option<common::CharacterArg>,
}

fn setup(
    mut commands: Commands,
    pending: Res<Pending>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    mut orbit: ResMut<Orbit>,
    assets: Res<AssetServer>,
) {
    common::spawn_scene(&mut commands, &mut meshes, &mut materials);
    // the simulated player is the model's size
    let settings = SageAvatar::default().with_head_height(HeadHeight::Model);
    let (root, pelvis) = match &pending.character {
        Some(c) => {
            let e = common::spawn_character(&mut commands, &assets, c, settings);
            (e.avatar, e.joints[0])
        }
        None => {
            let e = commands.spawn_sage_avatar(settings);
            (e.root, e.joints[0])
        }
    };
    orbit.follow = Some(pelvis);
    let trackers = TrackerRole::ALL.map(|role| {
        commands
            .spawn((
                Name::new(format!("{role:?} (keyboard)")),
                Transform::default(),
                Tracker::new(role, root),
            ))
            .id()
    });
    commands.insert_resource(Body {
        position: Vec3::ZERO,
        yaw: 0.0,
        pitch: 0.1,
        velocity: Vec3::ZERO,
        crouch: 0.0,
        jump_height: 0.0,
        jump_speed: 0.0,
        phase: 0.0,
        reach: [0.0; 2],
        trackers,
        avatar: root,
        script: pending.script,
        show_help: true,
        recording: None,
        record_dir: pending.record_dir.clone(),
        last_saved: None,
    });
}

/// The built-in script: walk a curve, reach with each hand, crouch, jump.
fn scripted(t: f32) -> Intent {
    let mut i = Intent {
        forward: if t > 0.5 && t < 9.0 { 1.0 } else { 0.0 },
        turn: if t > 2.0 && t < 4.5 { 0.5 } else { 0.0 },
        ..default()
    };
    i.reach[1] = (3.0..5.5).contains(&t);
    i.reach[0] = (6.0..7.5).contains(&t);
    i.crouch = (9.5..11.0).contains(&t);
    i.jump = (12.0..12.1).contains(&t);
    i
}

fn keys_intent(
    keys: &ButtonInput<KeyCode>,
    buttons: &ButtonInput<MouseButton>,
    motion: &AccumulatedMouseMotion,
) -> Intent {
    let axis =
        |pos: KeyCode, neg: KeyCode| (keys.pressed(pos) as i32 - keys.pressed(neg) as i32) as f32;
    let mut turn = axis(KeyCode::ArrowLeft, KeyCode::ArrowRight);
    if buttons.pressed(MouseButton::Right) {
        turn -= motion.delta.x * 0.15;
    }
    Intent {
        forward: axis(KeyCode::KeyW, KeyCode::KeyS),
        side: axis(KeyCode::KeyA, KeyCode::KeyD),
        run: keys.pressed(KeyCode::ShiftLeft) || keys.pressed(KeyCode::ShiftRight),
        turn,
        look: axis(KeyCode::ArrowDown, KeyCode::ArrowUp),
        crouch: keys.pressed(KeyCode::KeyC),
        jump: keys.just_pressed(KeyCode::Space),
        reach: [keys.pressed(KeyCode::KeyQ), keys.pressed(KeyCode::KeyE)],
    }
}

/// Hanging and reaching wrist frames in the body frame (SMPL wrist axes, +X = body left).
fn wrist_rotation(side: usize, reach: f32, swing: f32) -> Quat {
    let (x, y, z) = if side == 0 {
        (Vec3::NEG_Y, Vec3::X, Vec3::Z) // left: fingers down, palm to the thigh, thumb forward
    } else {
        (Vec3::Y, Vec3::NEG_X, Vec3::Z) // right: fingers (−X) down
    };
    let hang = Quat::from_mat3(&Mat3::from_cols(x, y, z));
    let (x, y) = if side == 0 {
        (Vec3::Z, Vec3::Y) // fingers forward, palm down
    } else {
        (Vec3::NEG_Z, Vec3::Y)
    };
    let reach_q = Quat::from_mat3(&Mat3::from_cols(x, y, x.cross(y)));
    // the arm swings about the body's left-right axis
    Quat::from_rotation_x(-swing) * hang.slerp(reach_q, reach)
}

fn simulate(
    time: Res<Time>,
    keys: Res<ButtonInput<KeyCode>>,
    buttons: Res<ButtonInput<MouseButton>>,
    motion: Res<AccumulatedMouseMotion>,
    mut body: ResMut<Body>,
    mut trackers: Query<&mut Transform>,
    mut gizmo_settings: ResMut<SageGizmos>,
) {
    let dt = time.delta_secs().min(0.1);
    let t = time.elapsed_secs();
    let i = if body.script {
        scripted(t)
    } else {
        keys_intent(&keys, &buttons, &motion)
    };
    if keys.just_pressed(KeyCode::KeyH) {
        body.show_help = !body.show_help;
    }
    if keys.just_pressed(KeyCode::KeyG) {
        gizmo_settings.skeleton = !gizmo_settings.skeleton;
        gizmo_settings.trackers = gizmo_settings.skeleton;
    }
    body.yaw += i.turn * 1.8 * dt;
    body.pitch = (body.pitch + i.look * 1.2 * dt).clamp(-0.8, 0.9);
    let facing = Quat::from_rotation_y(body.yaw);
    let (fwd, left) = (facing * Vec3::Z, facing * Vec3::X);
    let crouch_slow = 1.0 - 0.6 * body.crouch;
    let speed = if i.run { 2.8 } else { 1.3 } * crouch_slow;
    let want = (fwd * i.forward + left * i.side).clamp_length_max(1.0) * speed;
    let k = 1.0 - (-5.0 * dt).exp();
    body.velocity = body.velocity.lerp(want, k);
    let v = body.velocity;
    body.position += v * dt;
    // stride: ~1.4 m per cycle walking, longer running
    let stride = if i.run { 2.2 } else { 1.4 };
    body.phase = (body.phase + 2.0 * PI * v.length() / stride * dt) % (2.0 * PI);
    let c = if i.crouch { 1.0 } else { 0.0 };
    body.crouch += (c - body.crouch) * (1.0 - (-6.0 * dt).exp());
    if i.jump && body.jump_height <= 0.0 {
        body.jump_speed = 2.6;
    }
    body.jump_speed -= 9.81 * dt;
    body.jump_height = (body.jump_height + body.jump_speed * dt).max(0.0);
    if body.jump_height <= 0.0 {
        body.jump_speed = body.jump_speed.max(0.0);
    }
    for s in 0..2 {
        let target = if i.reach[s] { 1.0 } else { 0.0 };
        body.reach[s] += (target - body.reach[s]) * (1.0 - (-8.0 * dt).exp());
    }
    // head: bob twice per stride, sway once, lower when crouching, up when jumping
    let gait = (v.length() / 1.3).min(1.5);
    let bob = 0.022 * gait * (2.0 * body.phase).cos();
    let sway = 0.015 * gait * body.phase.sin();
    let head_y = model_head_height() - 0.5 * body.crouch + bob + body.jump_height;
    let head = body.position + Vec3::Y * head_y + left * sway;
    let head_rot = facing * Quat::from_rotation_x(body.pitch);
    // hands: hang from the shoulders, swing against the legs, reach forward on Q/E
    let mut hands = [(Vec3::ZERO, Quat::IDENTITY); 2];
    for (s, hand) in hands.iter_mut().enumerate() {
        let lr = if s == 0 { 1.0 } else { -1.0 };
        let shoulder = head - Vec3::Y * 0.26 + left * (0.18 * lr) - fwd * 0.03;
        let swing = 0.35 * gait * body.phase.sin() * lr;
        let hang = shoulder
            + Quat::from_axis_angle(left, -swing) * (Vec3::NEG_Y * 0.53)
            + left * (0.04 * lr);
        let reached = shoulder + fwd * 0.52 + Vec3::Y * 0.12 - left * (0.06 * lr);
        let r = body.reach[s];
        *hand = (
            hang.lerp(reached, r),
            facing * wrist_rotation(s, r, swing * (1.0 - r)),
        );
    }
    let poses = [(head, head_rot), hands[0], hands[1]];
    for (e, (p, q)) in body.trackers.iter().zip(poses) {
        if let Ok(mut tf) = trackers.get_mut(*e) {
            tf.translation = p;
            tf.rotation = q;
        }
    }
}

/// R starts and stops recording the three trackers (the plugin's recorder, `.sagerec`).
fn record(
    keys: Res<ButtonInput<KeyCode>>,
    mut body: ResMut<Body>,
    mut start: MessageWriter<StartRecording>,
    mut stop: MessageWriter<StopRecording>,
    mut saved: MessageReader<RecordingSaved>,
) {
    for s in saved.read() {
        body.last_saved = Some(match &s.error {
            None => format!("saved {} ({} frames)", s.path.display(), s.frames),
            Some(e) => format!("{e} ({} frames kept)", s.frames),
        });
        body.recording = None;
    }
    if keys.just_pressed(KeyCode::KeyR) {
        if body.recording.is_some() {
            stop.write(StopRecording {
                avatar: body.avatar,
            });
        } else {
            let _ = std::fs::create_dir_all(&body.record_dir);
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            let path = body.record_dir.join(format!("keyboard-{stamp}.sagerec"));
            start.write(
                StartRecording::new(body.avatar, path.clone())
                    .with_description("trackers simulated from keyboard and mouse"),
            );
            body.recording = Some(path);
        }
    }
}

fn help(
    mut contexts: EguiContexts,
    body: Res<Body>,
    batch: Res<SageStats>,
    mut orbit: ResMut<Orbit>,
) -> Result {
    let ctx = contexts.ctx_mut()?;
    if body.show_help {
        egui::Window::new("keyboard trackers")
            .default_pos([12.0, 12.0])
            .resizable(false)
            .show(ctx, |ui| {
                egui::Grid::new("keys").show(ui, |ui| {
                    for (k, what) in [
                        ("W / S", "walk forward / back"),
                        ("A / D", "step left / right"),
                        ("Shift", "run"),
                        ("← / → or right-drag", "turn"),
                        ("↑ / ↓", "look up / down"),
                        ("C (hold)", "crouch"),
                        ("Space", "jump"),
                        ("Q / E (hold)", "reach left / right"),
                        ("R", "start / stop recording"),
                        ("G", "skeleton + tracker overlay"),
                        ("H", "hide this help"),
                        ("left-drag / wheel", "orbit / zoom camera"),
                    ] {
                        ui.monospace(k);
                        ui.label(what);
                        ui.end_row();
                    }
                });
                ui.separator();
                if body.script {
                    ui.label("driven by the built-in script (--script)");
                }
                if let Some(p) = &body.recording {
                    ui.colored_label(
                        egui::Color32::RED,
                        format!("● recording to {}", p.display()),
                    );
                }
                if let Some(s) = &body.last_saved {
                    ui.label(s);
                }
                ui.label(format!(
                    "model: {} steps, {:.2} ms this frame",
                    batch.total_steps(),
                    batch.frame_model_seconds() * 1e3
                ));
            });
    }
    orbit.blocked = ctx.egui_wants_pointer_input() || ctx.is_pointer_over_egui();
    Ok(())
}
