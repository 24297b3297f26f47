//! Scene pieces shared by the windowed examples: floor, grid, lights, an orbit camera that
//! follows the avatar, and scripted screenshots for the docs.

use bevy::input::mouse::{AccumulatedMouseMotion, AccumulatedMouseScroll};
use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, save_to_disk};
use std::path::PathBuf;

/// The project's `assets/` folder, wherever the example binary is started from.
pub fn asset_plugin() -> AssetPlugin {
    AssetPlugin {
        file_path: concat!(env!("CARGO_MANIFEST_DIR"), "/assets").into(),
        ..default()
    }
}

/// An orbit camera around a target that follows an entity's position (smoothed).
#[derive(Resource)]
pub struct Orbit {
    pub yaw: f32,
    pub pitch: f32,
    pub distance: f32,
    pub target: Vec3,
    pub follow: Option<Entity>,
    /// The target's height follows `follow` too (else it stays 1 m above the floor, a person's
    /// chest): for characters of any size.
    pub follow_height: bool,
    /// Set by the UI when the pointer is over a panel.
    pub blocked: bool,
}

impl Default for Orbit {
    fn default() -> Self {
        Self {
            yaw: 0.6,
            pitch: 0.25,
            distance: 4.0,
            target: Vec3::new(0.0, 1.0, 0.0),
            follow: None,
            follow_height: false,
            blocked: false,
        }
    }
}

/// Floor with a grid, sun and fill light, a camera.
pub fn spawn_scene(
    commands: &mut Commands,
    meshes: &mut Assets<Mesh>,
    materials: &mut Assets<StandardMaterial>,
) {
    commands.spawn((
        Mesh3d(meshes.add(Plane3d::default().mesh().size(40.0, 40.0))),
        MeshMaterial3d(materials.add(StandardMaterial {
            base_color: Color::srgb(0.32, 0.34, 0.37),
            perceptual_roughness: 0.95,
            ..default()
        })),
    ));
    commands.spawn((
        DirectionalLight {
            illuminance: 9000.0,
            shadow_maps_enabled: true,
            ..default()
        },
        Transform::from_xyz(3.0, 8.0, 5.0).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    commands.spawn((
        PointLight {
            intensity: 400_000.0,
            range: 30.0,
            ..default()
        },
        Transform::from_xyz(-4.0, 3.0, -3.0),
    ));
    commands.spawn((
        Camera3d::default(),
        Transform::from_xyz(3.0, 2.0, 4.0).looking_at(Vec3::new(0.0, 1.0, 0.0), Vec3::Y),
        AmbientLight {
            color: Color::srgb(0.8, 0.85, 1.0),
            brightness: 400.0,
            ..default()
        },
    ));
}

/// Grid lines on the floor (0.5 m cells).
pub fn draw_grid(mut gizmos: Gizmos) {
    gizmos.grid(
        Isometry3d::from_rotation(Quat::from_rotation_x(std::f32::consts::FRAC_PI_2)),
        UVec2::splat(40),
        Vec2::splat(0.5),
        Color::srgba(0.8, 0.8, 0.8, 0.25),
    );
}

/// Left-drag orbits, the wheel zooms, the camera target follows `Orbit::follow`.
pub fn orbit_camera(
    mut orbit: ResMut<Orbit>,
    buttons: Res<ButtonInput<MouseButton>>,
    motion: Res<AccumulatedMouseMotion>,
    scroll: Res<AccumulatedMouseScroll>,
    targets: Query<&GlobalTransform>,
    mut camera: Query<&mut Transform, With<Camera3d>>,
    time: Res<Time<Real>>,
) {
    if !orbit.blocked {
        if buttons.pressed(MouseButton::Left) {
            orbit.yaw -= motion.delta.x * 0.005;
            orbit.pitch = (orbit.pitch + motion.delta.y * 0.005).clamp(-0.2, 1.4);
        }
        orbit.distance = (orbit.distance * (1.0 - scroll.delta.y * 0.1)).clamp(1.0, 20.0);
    }
    if let Some(t) = orbit.follow.and_then(|e| targets.get(e).ok()) {
        let p = t.translation();
        let want = Vec3::new(p.x, if orbit.follow_height { p.y } else { 1.0 }, p.z);
        let k = 1.0 - (-6.0 * time.delta_secs()).exp();
        orbit.target = orbit.target.lerp(want, k);
    }
    let dir = Vec3::new(
        orbit.yaw.sin() * orbit.pitch.cos(),
        orbit.pitch.sin(),
        orbit.yaw.cos() * orbit.pitch.cos(),
    );
    for mut tf in &mut camera {
        *tf = Transform::from_translation(orbit.target + dir * orbit.distance)
            .looking_at(orbit.target, Vec3::Y);
    }
}

/// Bevy's default plugins with a 1280×720 window titled `title` and the project's assets.
pub fn default_plugins(title: &str) -> bevy::app::PluginGroupBuilder {
    DefaultPlugins
        .set(WindowPlugin {
            primary_window: Some(Window {
                title: title.into(),
                resolution: bevy::window::WindowResolution::new(1280, 720),
                ..default()
            }),
            ..default()
        })
        .set(asset_plugin())
}

/// Screenshot mode: the app clock advances `1/step_hz` s per frame (so the picture does not
/// depend on the machine's speed), the screenshot is saved at app time `at`, then the app exits.
pub fn plan_screenshot(app: &mut App, path: PathBuf, at: f64, step_hz: f64) {
    app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(
        std::time::Duration::from_secs_f64(1.0 / step_hz),
    ))
    .insert_resource(ScreenshotPlan {
        shots: vec![(at, path)],
        exit_after: None,
    })
    .add_systems(Last, take_screenshots);
}

/// Screenshots to take at given app times (seconds), then exit.
#[derive(Resource, Default)]
pub struct ScreenshotPlan {
    pub shots: Vec<(f64, PathBuf)>,
    pub exit_after: Option<u32>,
}

/// Takes the planned screenshots when their time has come, then quits a few frames later.
pub fn take_screenshots(
    mut commands: Commands,
    mut plan: ResMut<ScreenshotPlan>,
    time: Res<Time>,
    mut exit: MessageWriter<AppExit>,
) {
    if let Some(n) = plan.exit_after.as_mut() {
        if *n == 0 {
            exit.write(AppExit::Success);
        } else {
            *n -= 1;
        }
        return;
    }
    let now = time.elapsed_secs_f64();
    if let Some(i) = plan.shots.iter().position(|(t, _)| now >= *t) {
        let (_, path) = plan.shots.remove(i);
        info!("screenshot {} at {now:.2} s", path.display());
        commands
            .spawn(Screenshot::primary_window())
            .observe(save_to_disk(path));
        if plan.shots.is_empty() {
            plan.exit_after = Some(30);
        }
    }
}

/// A character for `--model` (examples/character.rs, keyboard.rs, vr.rs): the bound rig and
/// the asset path of its first scene.
#[allow(dead_code)]
pub struct CharacterArg {
    pub rig: std::sync::Arc<sage_avatar::plugin::character::CharacterRig>,
    pub scene: String,
}

/// Binds `--model` (with an optional `--map`) and makes its folder the `character://` asset
/// source (call before the asset plugin is added). Bevy's glTF loader knows the .glb / .gltf
/// extensions only, so a .vrm is linked under a .glb name. Exits with the reason if the file
/// cannot be bound.
#[allow(dead_code)]
pub fn prepare_character(
    app: &mut App,
    model: &std::path::Path,
    map: Option<&std::path::Path>,
) -> CharacterArg {
    use sage_avatar::plugin::character::{BoneMapFile, CharacterRig};
    let fail = |e: &dyn std::fmt::Display| -> ! {
        eprintln!("{e}");
        std::process::exit(2)
    };
    let map = map.map(|m| BoneMapFile::from_path(m).unwrap_or_else(|e| fail(&e)));
    let rig = CharacterRig::from_path(model, map.as_ref()).unwrap_or_else(|e| fail(&e));
    println!(
        "{}: {} joints, bones by {}, faces {:?}, upper arms {:.0}° below horizontal{}",
        model.display(),
        rig.source.joints.len(),
        rig.map.convention,
        rig.facing,
        rig.arm_angle,
        if rig.weights_need_normalising {
            ", skin weights normalised"
        } else {
            ""
        }
    );
    for note in &rig.map.notes {
        println!("  {note}");
    }
    app.add_systems(Update, report_character_failures);
    let model = std::fs::canonicalize(model).unwrap_or_else(|e| fail(&e));
    let (dir, file) = if model
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("vrm"))
    {
        let dir = std::env::temp_dir().join(format!("sage-character-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| fail(&e));
        let link = dir.join("character.glb");
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(&model, &link).unwrap_or_else(|e| fail(&e));
        (dir, "character.glb".to_string())
    } else {
        let dir = model.parent().expect("a file has a folder").to_path_buf();
        let file = model.file_name().expect("a file name");
        (dir, file.to_string_lossy().into_owned())
    };
    app.register_asset_source(
        "character",
        bevy::asset::io::AssetSourceBuilder::platform_default(
            dir.to_str().expect("a UTF-8 path"),
            None,
        ),
    );
    CharacterArg {
        rig: std::sync::Arc::new(rig),
        scene: format!("character://{file}"),
    }
}

/// Prints every [`CharacterLoadFailed`](sage_avatar::plugin::character::CharacterLoadFailed);
/// in screenshot mode the app exits with code 1 (the picture would have no character in it).
#[allow(dead_code)]
pub fn report_character_failures(
    mut failed: MessageReader<sage_avatar::plugin::character::CharacterLoadFailed>,
    plan: Option<Res<ScreenshotPlan>>,
    mut exit: MessageWriter<AppExit>,
) {
    for f in failed.read() {
        eprintln!("error: the character {} failed: {}", f.origin, f.reason);
        if plan.is_some() {
            exit.write(AppExit::from_code(1));
        }
    }
}

/// Spawns an avatar driving the character's glTF scene.
#[allow(dead_code)]
pub fn spawn_character(
    commands: &mut Commands,
    assets: &AssetServer,
    c: &CharacterArg,
    settings: sage_avatar::plugin::SageAvatar,
) -> sage_avatar::plugin::character::CharacterEntities {
    use sage_avatar::plugin::character::SpawnSageCharacter;
    let scene = assets.load(bevy::gltf::GltfAssetLabel::Scene(0).from_asset(c.scene.clone()));
    commands.spawn_sage_character(settings, c.rig.clone(), Some(scene))
}
