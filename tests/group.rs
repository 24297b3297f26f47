//! The plugin group: `SagePlugins` has every part, `.disable::<…>()` leaves one out, and the core
//! `SagePlugin` alone runs inference without recording or playback.

mod common;

use bevy::ecs::message::Messages;
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use sage_avatar::plugin::*;
use std::time::Duration;

fn app<M>(plugins: impl bevy::app::Plugins<M>) -> App {
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, TransformPlugin, plugins))
        .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
            1.0 / 60.0,
        )));
    app.finish();
    app.cleanup();
    app
}

fn core() -> SagePlugin {
    SagePlugin::default().with_model_source(ModelSource::Loaded(common::engine()))
}

/// Spawns an avatar fed by a recording player; the number of model steps after 60 frames.
fn steps_of_a_played_avatar(app: &mut App) -> u64 {
    let avatar = common::spawn_played_avatar(app, "12_01");
    for _ in 0..60 {
        app.update();
    }
    app.world().get::<AvatarRuntime>(avatar).unwrap().steps()
}

#[test]
fn the_group_has_every_part_and_a_part_can_be_disabled() {
    let mut all = app(SagePlugins.set(core()));
    assert!(all.is_plugin_added::<SageRecordingPlugin>());
    assert!(all.is_plugin_added::<SagePlaybackPlugin>());
    assert!(all.world().contains_resource::<Messages<StartRecording>>());
    assert!(steps_of_a_played_avatar(&mut all) > 40);

    let mut no_rec = app(SagePlugins.set(core()).disable::<SageRecordingPlugin>());
    assert!(!no_rec.is_plugin_added::<SageRecordingPlugin>());
    assert!(
        !no_rec
            .world()
            .contains_resource::<Messages<StartRecording>>()
    );
    // playback (and inference) still run
    assert!(steps_of_a_played_avatar(&mut no_rec) > 40);

    // the core alone: inference, but nothing drives a recording player's trackers
    let mut alone = app(core());
    assert!(!alone.is_plugin_added::<SagePlaybackPlugin>());
    assert_eq!(steps_of_a_played_avatar(&mut alone), 0);
}

#[test]
#[should_panic(expected = "SagePlaybackPlugin needs SagePlugin")]
fn a_part_without_the_core_says_what_is_missing() {
    let _ = app(SagePlaybackPlugin);
}
