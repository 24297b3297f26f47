//! Weight files as Bevy assets (feature `asset`): the [`SageWeights`] asset, its loader for
//! `.safetensors` files, and the [`SageWeightsAsset`] resource the plugin follows.
//!
//! Loading through the `AssetServer` gives a game its platform's asset paths (Android, wasm,
//! `embedded://`, a custom `AssetSource`) and hot reloading: when the asset behind
//! [`SageWeightsAsset`] is added or modified (Bevy's `file_watcher` feature reloads a changed
//! file), the plugin replaces [`crate::SageModel`] with it, and every avatar's stream restarts
//! cleanly on the new weights (the same path as any other swap of `SageModel`). A file that does
//! not load is reported as [`crate::ModelLoadFailed`], its [`crate::LoadFailure`] taken from the
//! loader's [`sage_model::io::LoadError`].
//!
//! ```no_run
//! # use bevy::prelude::*;
//! # use bevy_sage::{ModelSource, SagePlugin, SagePlugins};
//! App::new().add_plugins((
//!     DefaultPlugins,
//!     // assets/models/my-weights.safetensors, through the AssetServer
//!     SagePlugins.set(SagePlugin::default().with_model_source(ModelSource::Asset(
//!         "models/my-weights.safetensors".into(),
//!     ))),
//! ));
//! ```

use crate::{LoadFailure, ModelLoadFailed, SageModel};
use bevy::asset::io::Reader;
use bevy::asset::{AssetLoadError, AssetLoader, LoadContext};
use bevy::prelude::*;
use sage_model::Engine;
use sage_model::io::LoadError;
use std::sync::Arc;

/// A loaded weight file (SAGE or the regression baseline) as an asset.
#[derive(Asset, TypePath, Clone)]
pub struct SageWeights(pub Arc<Engine>);

/// Loads `.safetensors` weight files the project writes into [`SageWeights`] (the engine is
/// built on the asset task pool). Its error is [`LoadError`].
#[derive(Default, TypePath)]
pub struct SageWeightsLoader;

impl AssetLoader for SageWeightsLoader {
    type Asset = SageWeights;
    type Settings = ();
    type Error = LoadError;

    async fn load(
        &self,
        reader: &mut dyn Reader,
        _settings: &(),
        load_context: &mut LoadContext<'_>,
    ) -> Result<SageWeights, LoadError> {
        let name = load_context.path().to_string();
        let mut bytes = Vec::new();
        reader
            .read_to_end(&mut bytes)
            .await
            .map_err(|e| LoadError::Io(name.clone(), e))?;
        crate::log_provenance(&bytes, &name);
        Engine::load_from_bytes(&bytes, &name).map(|e| SageWeights(Arc::new(e)))
    }

    fn extensions(&self) -> &[&str] {
        &["safetensors"]
    }
}

/// The weight asset the plugin runs on: whenever the asset behind this handle is loaded or
/// changes, it becomes the [`SageModel`]. Inserted by the plugin for
/// [`crate::ModelSource::Asset`]; insert or replace it yourself to switch weights at run time.
#[derive(Resource, Clone, Debug, Reflect)]
#[reflect(Resource, Debug, Clone)]
pub struct SageWeightsAsset(pub Handle<SageWeights>);

/// What kind of failure an asset load failure is: the loader's own [`LoadError`] if it gave one.
fn failure(error: &AssetLoadError) -> LoadFailure {
    match error {
        AssetLoadError::AssetLoaderError(e) => e
            .error()
            .downcast_ref::<LoadError>()
            .map_or(LoadFailure::Asset, LoadFailure::from),
        AssetLoadError::AssetReaderError(_) => LoadFailure::Io,
        _ => LoadFailure::Asset,
    }
}

/// Follows [`SageWeightsAsset`]: a loaded or changed asset becomes the [`SageModel`]; a failed
/// load is reported as [`ModelLoadFailed`].
pub(crate) fn follow_weights(
    mut commands: Commands,
    handle: Option<Res<SageWeightsAsset>>,
    assets: Res<Assets<SageWeights>>,
    model: Option<Res<SageModel>>,
    mut changed: MessageReader<AssetEvent<SageWeights>>,
    mut failed: MessageReader<bevy::asset::AssetLoadFailedEvent<SageWeights>>,
    mut report: MessageWriter<ModelLoadFailed>,
) {
    let Some(handle) = handle else {
        changed.clear();
        failed.clear();
        return;
    };
    let id = handle.0.id();
    let touched = changed.read().any(|e| match e {
        AssetEvent::Added { id: i }
        | AssetEvent::Modified { id: i }
        | AssetEvent::LoadedWithDependencies { id: i } => *i == id,
        _ => false,
    });
    if (touched || handle.is_changed())
        && let Some(w) = assets.get(id)
        && model.is_none_or(|m| !Arc::ptr_eq(&m.0, &w.0))
    {
        commands.insert_resource(SageModel(w.0.clone()));
    }
    for f in failed.read().filter(|f| f.id == id) {
        warn!("sage: could not load the model {}: {}", f.path, f.error);
        report.write(ModelLoadFailed {
            source: f.path.to_string(),
            reason: f.error.to_string(),
            kind: failure(&f.error),
        });
    }
}
