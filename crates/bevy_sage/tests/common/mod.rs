//! Shared by the headless test files added with characters, origin moves and faults: the
//! assets folder and an app with the shipped weights on manual time steps.

use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

/// A path in the repository's `assets/`.
pub fn asset(p: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets")
        .join(p)
}

/// The shipped weights, loaded once per test binary.
pub fn engine() -> Arc<sage_model::Engine> {
    static E: OnceLock<Arc<sage_model::Engine>> = OnceLock::new();
    E.get_or_init(|| {
        Arc::new(sage_model::Engine::Sage(
            sage_model::io::load_engine(asset("models/sage-cpu64-v1.safetensors")).unwrap(),
        ))
    })
    .clone()
}

/// MinimalPlugins + TransformPlugin + the plugin on the shipped weights, `hz` frames per second.
#[allow(dead_code)] // not every test binary uses it
pub fn app(hz: f64) -> App {
    app_with(hz, |p| p)
}

/// [`app`] with the plugin changed by `f` (its model source is the shipped weights).
#[allow(dead_code)] // not every test binary uses it
pub fn app_with(hz: f64, f: impl FnOnce(bevy_sage::SagePlugin) -> bevy_sage::SagePlugin) -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        TransformPlugin,
        bevy_sage::SagePlugins.set(f(bevy_sage::SagePlugin::default()
            .with_model_source(bevy_sage::ModelSource::Loaded(engine())))),
    ))
    .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
        1.0 / hz,
    )));
    app.finish();
    app.cleanup();
    app
}
