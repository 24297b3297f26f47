//! Weight files as Bevy assets (feature `asset`, on by default): `ModelSource::Asset` loads
//! through the `AssetServer`, a replaced asset (what hot reloading does) swaps the engine and
//! restarts the streams, and files that do not load are reported with a typed `LoadFailure`.
#![cfg(feature = "asset")]

mod common;

use bevy::asset::AssetPlugin;
use bevy::ecs::message::{MessageCursor, Messages};
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use sage_avatar::plugin::weights::{SageWeights, SageWeightsAsset};
use sage_avatar::plugin::*;
use sage_model::Engine;
use std::sync::Arc;
use std::time::Duration;

/// An asset folder with the shipped weights, a truncated copy and a seeded baseline.
fn asset_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    std::fs::create_dir_all(&models).unwrap();
    let bytes = std::fs::read(common::asset("models/sage-cpu64-v1.safetensors")).unwrap();
    std::fs::write(models.join("v1.safetensors"), &bytes).unwrap();
    std::fs::write(models.join("cut.safetensors"), &bytes[..bytes.len() / 3]).unwrap();
    common::seeded_baseline(&models);
    dir
}

fn app(dir: &std::path::Path, path: &str) -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        TransformPlugin,
        AssetPlugin {
            file_path: dir.display().to_string(),
            ..default()
        },
        SagePlugins.set(SagePlugin::default().with_model_source(ModelSource::Asset(path.into()))),
    ))
    .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
        1.0 / 60.0,
    )));
    app.finish();
    app.cleanup();
    app
}

/// Updates (with a pause, so the asset task pool gets to run) until `done`, at most `frames`.
fn update_until(app: &mut App, frames: usize, mut done: impl FnMut(&App) -> bool) -> bool {
    for _ in 0..frames {
        app.update();
        if done(app) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    false
}

fn failures(app: &App, cursor: &mut MessageCursor<ModelLoadFailed>) -> Vec<ModelLoadFailed> {
    let m = app.world().resource::<Messages<ModelLoadFailed>>();
    cursor.read(m).cloned().collect()
}

#[test]
fn a_weight_asset_loads_drives_the_avatar_and_a_replaced_one_restarts_the_streams() {
    let dir = asset_dir();
    let mut app = app(dir.path(), "models/v1.safetensors");
    let avatar = common::spawn_played_avatar(&mut app, "12_01");
    assert!(
        update_until(&mut app, 2000, |a| a
            .world()
            .contains_resource::<SageModel>()),
        "the weight asset never loaded"
    );
    let loaded = app.world().resource::<SageModel>().0.clone();
    assert_eq!(loaded.kind(), common::engine().kind());
    assert_eq!(loaded.name(), common::engine().name());
    assert!(update_until(&mut app, 200, |a| {
        a.world().get::<AvatarRuntime>(avatar).unwrap().steps() > 30
    }));
    let tick_before = app.world().get::<BodyPose>(avatar).unwrap().tick;
    assert!(tick_before > 20, "{tick_before}");

    // replace the asset's contents (what a hot reload of the file does): the plugin follows it
    let baseline = Arc::new(
        Engine::load(dir.path().join("models/baseline.safetensors")).expect("baseline loads"),
    );
    let handle = app.world().resource::<SageWeightsAsset>().0.clone();
    app.world_mut()
        .resource_mut::<Assets<SageWeights>>()
        .insert(handle.id(), SageWeights(baseline.clone()))
        .unwrap();
    app.update();
    app.update();
    assert!(Arc::ptr_eq(
        &app.world().resource::<SageModel>().0,
        &baseline
    ));
    // the stream restarted on the new engine: the ticks start again and estimates resume
    let mut restarted = false;
    let resumed = update_until(&mut app, 30, |a| {
        let b = a.world().get::<BodyPose>(avatar).unwrap();
        restarted |= b.tick < tick_before;
        restarted && b.source == PoseSource::Estimated && b.tick > 3
    });
    assert!(
        restarted && resumed,
        "restarted {restarted}, resumed {resumed}"
    );
}

#[test]
fn weight_assets_that_do_not_load_are_reported_with_their_kind() {
    let dir = asset_dir();
    for (path, kind) in [
        ("models/cut.safetensors", LoadFailure::Format),
        ("models/missing.safetensors", LoadFailure::Io),
    ] {
        let mut app = app(dir.path(), path);
        let mut cursor = MessageCursor::default();
        let mut failed = Vec::new();
        update_until(&mut app, 2000, |a| {
            failed.extend(failures(a, &mut cursor));
            !failed.is_empty()
        });
        for _ in 0..10 {
            app.update();
            failed.extend(failures(&app, &mut cursor));
        }
        assert_eq!(failed.len(), 1, "{path}: {failed:?}");
        assert_eq!(failed[0].kind, kind, "{path}: {failed:?}");
        assert!(failed[0].source.contains(path), "{failed:?}");
        assert!(!app.world().contains_resource::<SageModel>());
    }
}
