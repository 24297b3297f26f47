//! Characters through Bevy's own asset loading, headless (no window, no GPU): a VRM-style file
//! with a JPEG texture loads and its joints are bound; a file whose texture cannot be decoded,
//! and a truncated file, are each reported once, within the first second, as
//! `CharacterLoadFailed` with the reason, and the avatar keeps running. The files are written by
//! the test (`sage_character::synthetic`). Needs the examples' features:
//! `cargo test --features render --test character_load` (`.ci/run` runs it).

use bevy::prelude::*;
use bevy::render::RenderPlugin;
use bevy::render::settings::{RenderCreation, WgpuSettings};
use bevy::time::TimeUpdateStrategy;
use sage_avatar::plugin::character::{CharacterLoadFailed, SageCharacter, SpawnSageCharacter};
use sage_avatar::plugin::{SageAvatar, SagePlugins};
use sage_character::synthetic::{Layout, SyntheticRig};
use sage_character::{CharacterRig, CharacterSource};
use std::sync::Arc;
use std::time::Duration;

/// A small JPEG (a colour gradient), encoded by the `image` crate.
fn jpeg() -> Vec<u8> {
    let img = image::RgbImage::from_fn(16, 16, |x, y| {
        image::Rgb([(x * 16) as u8, (y * 16) as u8, 128])
    });
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 80)
        .encode_image(&img)
        .expect("a JPEG");
    out
}

/// A VRM 0.x-style character (its humanBones table, Unity names) with `image` as its texture.
fn character(image: Option<(&str, Vec<u8>)>) -> Vec<u8> {
    let mut rig = SyntheticRig::humanoid(&Layout::default(), |b| Some(b.unity_name()));
    rig.vrm0 = sage_character::bones::VRM_BONES
        .iter()
        .enumerate()
        .map(|(j, name)| {
            let k = rig.joints.iter().position(|x| x.smpl == Some(j)).unwrap();
            (name.to_string(), k)
        })
        .collect();
    rig.image = image.map(|(m, b)| (m.to_string(), b));
    rig.to_glb()
}

struct Run {
    failures: Vec<CharacterLoadFailed>,
    /// Frames (1/60 s of app time each, ~16 ms apart) until the first failure.
    first_failure_frame: Option<usize>,
    bound: bool,
    avatar_pose_finite: bool,
}

/// Writes `file` as `character.glb`, spawns it on an avatar driven by still trackers and runs
/// `frames` frames at 60 Hz (real time, as a game would).
fn run(file: &[u8], rig_bytes: &[u8], frames: usize) -> Run {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("character.glb"), file).unwrap();
    let src = CharacterSource::from_slice(rig_bytes, "character.glb", None).unwrap();
    let rig = Arc::new(CharacterRig::bind(src, None).unwrap());
    let mut app = App::new();
    app.add_plugins((
        DefaultPlugins
            .set(AssetPlugin {
                file_path: dir.path().to_string_lossy().into_owned(),
                ..default()
            })
            .set(RenderPlugin {
                render_creation: RenderCreation::Automatic(Box::new(WgpuSettings {
                    backends: None,
                    ..default()
                })),
                ..default()
            })
            .set(WindowPlugin {
                primary_window: None,
                exit_condition: bevy::window::ExitCondition::DontExit,
                ..default()
            })
            .disable::<bevy::winit::WinitPlugin>()
            .disable::<bevy::log::LogPlugin>(),
        SagePlugins,
    ))
    .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
        1.0 / 60.0,
    )));
    // plugins finish (the glTF loader is registered here) before anything loads
    app.finish();
    app.cleanup();
    let avatar = {
        let world = app.world_mut();
        let assets = world.resource::<AssetServer>().clone();
        let scene = assets.load(GltfAssetLabel::Scene(0).from_asset("character.glb"));
        let mut commands = world.commands();
        let e = commands.spawn_sage_character(SageAvatar::default(), rig, Some(scene));
        for (role, p) in [
            (
                sage_avatar::plugin::TrackerRole::Head,
                Vec3::new(0.0, 1.6, 0.0),
            ),
            (
                sage_avatar::plugin::TrackerRole::LeftHand,
                Vec3::new(0.3, 1.0, 0.1),
            ),
            (
                sage_avatar::plugin::TrackerRole::RightHand,
                Vec3::new(-0.3, 1.0, 0.1),
            ),
        ] {
            commands.spawn((
                Transform::from_translation(p),
                sage_avatar::plugin::Tracker::new(role, e.avatar),
            ));
        }
        world.flush();
        e.avatar
    };
    let mut out = Run {
        failures: Vec::new(),
        first_failure_frame: None,
        bound: false,
        avatar_pose_finite: true,
    };
    let mut cursor = app
        .world()
        .resource::<Messages<CharacterLoadFailed>>()
        .get_cursor();
    for frame in 0..frames {
        app.update();
        std::thread::sleep(Duration::from_millis(16));
        let msgs = app.world().resource::<Messages<CharacterLoadFailed>>();
        for m in cursor.read(msgs) {
            out.failures.push(m.clone());
            out.first_failure_frame.get_or_insert(frame);
        }
        let c = app.world().get::<SageCharacter>(avatar).unwrap();
        out.bound = c.joints.len() == c.rig.source.joints.len();
    }
    for t in app
        .world_mut()
        .query::<&GlobalTransform>()
        .iter(app.world())
    {
        out.avatar_pose_finite &= t.translation().is_finite();
    }
    out
}

#[test]
fn a_vrm_with_a_jpeg_texture_loads_and_binds() {
    let file = character(Some(("image/jpeg", jpeg())));
    let r = run(&file, &file, 60);
    assert!(r.failures.is_empty(), "{:?}", r.failures);
    assert!(r.bound, "the character's joints were not bound in 1 s");
    assert!(r.avatar_pose_finite);
}

#[test]
fn an_undecodable_texture_is_reported_once_within_a_second() {
    // the bytes say JPEG and are not
    let bad = character(Some((
        "image/jpeg",
        b"not a jpeg at all, just text".repeat(8),
    )));
    let r = run(&bad, &bad, 120);
    println!("{:?} at frame {:?}", r.failures, r.first_failure_frame);
    assert_eq!(r.failures.len(), 1, "{:?}", r.failures);
    assert!(
        r.first_failure_frame.unwrap() < 60,
        "{:?}",
        r.first_failure_frame
    );
    let f = &r.failures[0];
    assert!(
        f.origin.contains("character.glb") && !f.reason.is_empty(),
        "{f:?}"
    );
    assert!(!r.bound);
    assert!(r.avatar_pose_finite, "the avatar keeps running");
}

#[test]
fn a_truncated_file_is_reported_once_within_a_second() {
    let good = character(None);
    let cut = &good[..good.len() / 2];
    let r = run(cut, &good, 120);
    println!("{:?} at frame {:?}", r.failures, r.first_failure_frame);
    assert_eq!(r.failures.len(), 1, "{:?}", r.failures);
    assert!(r.first_failure_frame.unwrap() < 60);
    assert!(
        r.failures[0].reason.contains("glTF") && !r.failures[0].reason.contains('\n'),
        "{:?}",
        r.failures
    );
    assert!(!r.bound);
}

#[test]
fn the_synthetic_character_is_not_a_bone_short() {
    // the character used above binds every SMPL joint by its VRM table and names
    let file = character(None);
    let src = CharacterSource::from_slice(&file, "character", None).unwrap();
    let rig = CharacterRig::bind(src, None).unwrap();
    assert_eq!(rig.map.convention, "vrm0");
    assert!(rig.map.bones.iter().all(Option::is_some));
}

/// `SAGE_WRITE_RIGS=DIR cargo test --features render --test character_load write_rigs` writes
/// the files the docs' pictures show: a VRM with a JPEG texture and one whose texture is not an
/// image.
#[test]
fn write_rigs() {
    let Ok(dir) = std::env::var("SAGE_WRITE_RIGS") else {
        return;
    };
    let dir = std::path::PathBuf::from(dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("jpeg-texture.vrm"),
        character(Some(("image/jpeg", jpeg()))),
    )
    .unwrap();
    std::fs::write(
        dir.join("bad-texture.glb"),
        character(Some(("image/jpeg", b"not a jpeg".repeat(8)))),
    )
    .unwrap();
}
