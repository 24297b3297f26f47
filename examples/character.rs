//! A game's own character driven by the plugin: any humanoid glTF (`--model`), a tracker
//! recording playing (`assets/recordings/`). Bones are found by name (Mixamo, Unreal, Rigify,
//! Unity/VRM/KayKit humanoid names, the mannequin's), by the file's VRM `humanBones`, or by a
//! map file (`--map`, see `sage_character::bones`).
//!
//! ```sh
//! cargo run --release --features render --example character
//! cargo run --release --features render --example character -- --model assets/characters/robot-expressive/RobotExpressive.glb
//! cargo run --release --features render --example character -- --model my_character.glb --map my_character.toml
//! ```
//!
//! `--lineup` drives the wooden mannequin and the three test characters side by side from the
//! same recording (the README's picture).
//!
//! Mouse: left-drag orbits, wheel zooms. The markers are the recording's head and hand trackers.

mod common;

use bevy::camera::visibility::RenderLayers;
use bevy::gltf::GltfAssetLabel;
use bevy::prelude::*;
use clap::Parser;
use common::{CharacterArg, Orbit};
use sage_avatar::motion::recording::Recording;
use sage_avatar::plugin::character::{
    CharacterRig, SageCharacter, SageFirstPerson, SpawnSageCharacter,
};
use sage_avatar::plugin::{
    HeadHeight, SageAvatar, SageGizmos, SagePlugins, SageSystems, SpawnSageAvatar, Tracker,
    TrackerRole, spawn_playback_trackers,
};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Parser)]
struct Args {
    /// The character: a .glb / .gltf (a .vrm is read as the .glb it is).
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/characters/kaykit-mannequin/manny_med_mod.gltf"))]
    model: PathBuf,
    /// A bone map file (TOML or JSON: SMPL joint name → bone name) for rigs the conventions miss.
    #[arg(long)]
    map: Option<PathBuf>,
    /// The recording to play (a file name in assets/recordings without extension).
    #[arg(long, default_value = "05_09")]
    clip: String,
    /// Take a screenshot at `--at` seconds, then exit.
    #[arg(long)]
    screenshot: Option<PathBuf>,
    /// Seconds into the clip for `--screenshot`.
    #[arg(long, default_value_t = 3.0)]
    at: f64,
    /// The mannequin and the three test characters side by side, on the same recording.
    #[arg(long)]
    lineup: bool,
    /// Show what the player's own eyes would see of a first-person character
    /// (`SageFirstPerson`): this camera renders the first-person layer, without the head.
    #[arg(long)]
    first_person_layer: bool,
}

/// The lineup: the test characters (assets/characters), left to right after the mannequin.
const LINEUP: [&str; 3] = [
    "characters/kaykit-mannequin/manny_med_mod.gltf",
    "characters/robot-expressive/RobotExpressive.glb",
    "characters/male-base-mesh/male_base_mesh.glb",
];
const SPACING: f32 = 1.6;

#[derive(Resource)]
struct Setup {
    character: CharacterArg,
    recording: Arc<Recording>,
    lineup: Vec<(Arc<CharacterRig>, String)>,
    first_person: bool,
}

/// The recording moved sideways by `dx` (the model does not depend on where the player stands).
fn shifted(rec: &Recording, dx: f32) -> Arc<Recording> {
    let mut r = rec.clone();
    for f in &mut r.frames {
        for p in &mut f.poses {
            p.position.x += dx;
        }
        if let Some(g) = &mut f.ground_truth {
            g.root_position.x += dx;
        }
    }
    Arc::new(r)
}

fn main() -> AppExit {
    let args = Args::parse();
    let mut app = App::new();
    let character = common::prepare_character(&mut app, &args.model, args.map.as_deref());
    let rec = Recording::from_path(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("assets/recordings")
            .join(format!("{}.sagerec", args.clip)),
    )
    .unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(2)
    });
    let assets_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    let lineup = if args.lineup {
        LINEUP
            .iter()
            .map(|p| {
                let rig = CharacterRig::from_path(assets_dir.join(p), None).unwrap_or_else(|e| {
                    eprintln!("{e}");
                    std::process::exit(2)
                });
                (Arc::new(rig), p.to_string())
            })
            .collect()
    } else {
        Vec::new()
    };
    app.add_plugins((
        common::default_plugins("sage_avatar: your character"),
        SagePlugins,
    ))
    .insert_resource(Setup {
        character,
        recording: Arc::new(rec),
        lineup,
        first_person: args.first_person_layer,
    })
    .init_resource::<Orbit>()
    .add_systems(Startup, setup)
    .add_systems(
        Update,
        (
            common::orbit_camera.after(SageSystems::Apply),
            common::draw_grid,
            report.after(SageSystems::Apply),
            camera_layers,
        ),
    );
    if let Some(path) = args.screenshot {
        common::plan_screenshot(&mut app, path, args.at, 15.0);
    }
    app.run()
}

/// Render layers the example's camera gets (`--first-person-layer`).
#[derive(Resource)]
struct CameraLayers(RenderLayers);

fn camera_layers(
    mut commands: Commands,
    layers: Option<Res<CameraLayers>>,
    cams: Query<Entity, (With<Camera3d>, Without<RenderLayers>)>,
) {
    let Some(l) = layers else { return };
    for e in &cams {
        commands.entity(e).insert(l.0.clone());
    }
}

fn setup(
    mut commands: Commands,
    s: Res<Setup>,
    assets: Res<AssetServer>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    mut orbit: ResMut<Orbit>,
    mut gizmos: ResMut<SageGizmos>,
) {
    common::spawn_scene(&mut commands, &mut meshes, &mut materials);
    gizmos.skeleton = false;
    // recordings synthesised from mocap are on the SMPL mean skeleton: no calibration needed
    let settings = SageAvatar::default().with_head_height(HeadHeight::Model);
    if s.lineup.is_empty() {
        let c = common::spawn_character(&mut commands, &assets, &s.character, settings);
        if s.first_person {
            let fp = SageFirstPerson::default();
            commands.entity(c.avatar).insert(fp);
            commands.insert_resource(CameraLayers(RenderLayers::from_layers(&[
                0,
                fp.first_person,
            ])));
        }
        spawn_playback_trackers(&mut commands, c.avatar, s.recording.clone());
        orbit.follow = Some(c.joints[0]);
        orbit.distance = 3.5;
        return;
    }
    // the mannequin first, then the characters, each on the recording moved sideways
    let n = s.lineup.len() + 1;
    let x0 = -SPACING * (n - 1) as f32 / 2.0;
    let m = commands.spawn_sage_avatar(settings.clone());
    spawn_playback_trackers(&mut commands, m.root, shifted(&s.recording, x0));
    for (i, (rig, path)) in s.lineup.iter().enumerate() {
        let scene = assets.load(GltfAssetLabel::Scene(0).from_asset(path.clone()));
        let c = commands.spawn_sage_character(settings.clone(), rig.clone(), Some(scene));
        let dx = x0 + SPACING * (i + 1) as f32;
        spawn_playback_trackers(&mut commands, c.avatar, shifted(&s.recording, dx));
    }
    orbit.follow = None;
    orbit.target = Vec3::new(0.0, 0.9, 0.0);
    orbit.distance = 6.5;
    orbit.yaw = 0.0;
    orbit.pitch = 0.12;
}

/// Once a second: each character's bound joints and how far its head and wrists are from the
/// trackers (the first line to read when a character looks wrong).
fn report(
    time: Res<Time>,
    mut last: Local<f64>,
    avatars: Query<(Entity, &SageCharacter)>,
    trackers: Query<(&Tracker, &GlobalTransform)>,
    globals: Query<&GlobalTransform>,
) {
    let now = time.elapsed_secs_f64();
    if now - *last < 1.0 {
        return;
    }
    *last = now;
    for (e, c) in &avatars {
        if c.joints.len() != c.rig.source.joints.len() {
            info!(
                "{}: joints not bound yet{}",
                c.rig.source.origin,
                c.error
                    .as_deref()
                    .map(|e| format!(" ({e})"))
                    .unwrap_or_default()
            );
            continue;
        }
        // (a rig without wrist bones has nothing to measure there)
        let at = |j: usize| {
            let b = c.rig.map.bones[j]?;
            globals.get(c.joints[b]).map(|g| g.translation()).ok()
        };
        let mut line = String::new();
        for (role, j) in [
            (TrackerRole::Head, 15usize),
            (TrackerRole::LeftHand, 20),
            (TrackerRole::RightHand, 21),
        ] {
            let t = trackers
                .iter()
                .find(|(t, _)| t.avatar == e && t.role == role)
                .map(|(_, g)| g.translation());
            if let (Some(t), Some(p)) = (t, at(j)) {
                line += &format!(" {role:?} {:.1} cm", (t - p).length() * 100.0);
            }
        }
        info!(
            "{} at {now:.1} s: joint to tracker:{line}",
            c.rig.source.origin
        );
    }
}
