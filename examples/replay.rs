//! Plays a `.glb` that `sage infer --recording R --out motion.glb` wrote, with nothing but
//! Bevy's own glTF loader and `AnimationPlayer`: no SAGE plugin, no model. This is what a
//! spectator view, a replay or a cutscene gets from a recorded session.
//!
//! ```sh
//! cargo run --release -p sage_cli -- infer --weights assets/models/sage-cpu64-v1.safetensors \
//!     --recording assets/recordings/05_09.sagerec --out /tmp/05_09.glb
//! cargo run --release --features render --example replay -- /tmp/05_09.glb
//! ```
//!
//! `--character` in `sage infer` picks another humanoid file to animate (default the wooden
//! mannequin). The animation played is the file's last one (what `sage infer` appended) unless
//! `--animation NAME` names another; it loops. Mouse: left-drag orbits, wheel zooms.

mod common;

use bevy::gltf::Gltf;
use bevy::mesh::skinning::SkinnedMesh;
use bevy::prelude::*;
use bevy::world_serialization::{WorldAssetRoot, WorldInstanceReady};
use clap::Parser;
use common::Orbit;
use std::path::PathBuf;

#[derive(Parser)]
struct Args {
    /// The `.glb` to play.
    glb: PathBuf,
    /// The animation's name (default: the file's last animation).
    #[arg(long)]
    animation: Option<String>,
    /// Take a screenshot at `--at` seconds, then exit.
    #[arg(long)]
    screenshot: Option<PathBuf>,
    /// Seconds into the animation for `--screenshot`.
    #[arg(long, default_value_t = 2.0)]
    at: f64,
    /// Camera distance, metres (a character taller than a person needs more).
    #[arg(long, default_value_t = 4.0)]
    distance: f32,
}

#[derive(Resource)]
struct Replay {
    file: Handle<Gltf>,
    animation: Option<String>,
    spawned: bool,
}

fn main() -> AppExit {
    let args = Args::parse();
    let glb = std::fs::canonicalize(&args.glb).unwrap_or_else(|e| {
        eprintln!("{}: {e}", args.glb.display());
        std::process::exit(2)
    });
    let mut app = App::new();
    // the file's folder as the `replay://` asset source
    app.register_asset_source(
        "replay",
        bevy::asset::io::AssetSourceBuilder::platform_default(
            glb.parent().and_then(|d| d.to_str()).expect("a UTF-8 path"),
            None,
        ),
    );
    let name = glb.file_name().expect("a file name").to_string_lossy();
    let path = format!("replay://{name}");
    app.add_plugins(common::default_plugins(
        "sage_avatar: replay of an exported .glb",
    ))
    .insert_resource(Orbit {
        distance: args.distance,
        // the pelvis's own height, not a person's chest: a character of any size stays framed
        follow_height: true,
        ..default()
    })
    .add_systems(
        Startup,
        move |mut commands: Commands,
              assets: Res<AssetServer>,
              mut meshes: ResMut<Assets<Mesh>>,
              mut materials: ResMut<Assets<StandardMaterial>>| {
            common::spawn_scene(&mut commands, &mut meshes, &mut materials);
            commands.insert_resource(Replay {
                file: assets.load(path.clone()),
                animation: args.animation.clone(),
                spawned: false,
            });
        },
    )
    .add_systems(
        Update,
        (
            spawn_when_loaded,
            follow_pelvis,
            common::orbit_camera,
            common::draw_grid,
        ),
    );
    if let Some(path) = args.screenshot {
        common::plan_screenshot(&mut app, path, args.at, 60.0);
    }
    app.run()
}

/// Once the file has loaded: its first scene, and the chosen animation on its player.
fn spawn_when_loaded(
    mut commands: Commands,
    mut replay: ResMut<Replay>,
    files: Res<Assets<Gltf>>,
    mut graphs: ResMut<Assets<AnimationGraph>>,
    mut orbit: ResMut<Orbit>,
    mut exit: MessageWriter<AppExit>,
) {
    if replay.spawned {
        return;
    }
    let Some(file) = files.get(&replay.file) else {
        return;
    };
    replay.spawned = true;
    let clip = match &replay.animation {
        Some(n) => file.named_animations.get(n.as_str()).cloned(),
        None => file.animations.last().cloned(),
    };
    let Some(clip) = clip else {
        error!(
            "no animation {:?} in the file (it has {:?})",
            replay.animation,
            file.named_animations.keys().collect::<Vec<_>>()
        );
        exit.write(AppExit::error());
        return;
    };
    let (graph, node) = AnimationGraph::from_clip(clip);
    let graph = graphs.add(graph);
    let scene = file
        .scenes
        .first()
        .cloned()
        .unwrap_or_else(|| file.default_scene.clone().expect("a glTF with a scene"));
    let root = commands
        .spawn(WorldAssetRoot(scene))
        .observe(
            move |ready: On<WorldInstanceReady>,
                  mut commands: Commands,
                  children: Query<&Children>,
                  mut players: Query<(Entity, &mut AnimationPlayer)>| {
                for e in children.iter_descendants(ready.entity) {
                    if let Ok((e, mut player)) = players.get_mut(e) {
                        player.play(node).repeat();
                        commands
                            .entity(e)
                            .insert(AnimationGraphHandle(graph.clone()));
                        info!("playing on {e}");
                    }
                }
            },
        )
        .id();
    orbit.follow = Some(root);
}

/// Once the scene is in: the camera follows the skin's pelvis (a joint named like hips or
/// pelvis, else the skin's first joint), which the animation moves.
fn follow_pelvis(
    mut orbit: ResMut<Orbit>,
    skins: Query<&SkinnedMesh, Added<SkinnedMesh>>,
    names: Query<&Name>,
) {
    for skin in &skins {
        let named = skin.joints.iter().find(|&&j| {
            names.get(j).is_ok_and(|n| {
                let n = n.as_str().to_lowercase();
                n.contains("pelvis") || n.contains("hips")
            })
        });
        orbit.follow = named.or(skin.joints.first()).copied();
    }
}
