//! The mannequin is compiled in (`bevy_sage` feature `mannequin`, here through `render`): an app whose asset folder is empty still
//! reads the file from Bevy's `embedded://` source at [`MANNEQUIN_PATH`], byte for byte the
//! repository's file. (The windowed examples draw it from there; `playback` under Xvfb is the
//! picture.) Run: `cargo test --features render --test embedded_mannequin` (`.ci/run` does, with the
//! examples' features).

use bevy::asset::io::AssetSourceId;
use bevy::prelude::*;
use sage_avatar::plugin::SageMannequinPlugin;
use sage_avatar::plugin::mannequin::{MANNEQUIN_GLB, MANNEQUIN_PATH};

#[test]
fn the_mannequin_is_served_from_the_embedded_source_with_an_empty_asset_folder() {
    let empty = tempfile::tempdir().unwrap();
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin {
            file_path: empty.path().to_string_lossy().into_owned(),
            ..default()
        },
        SageMannequinPlugin,
    ));
    app.update();
    let assets = app.world().resource::<AssetServer>().clone();
    let path = MANNEQUIN_PATH.strip_prefix("embedded://").unwrap();
    let source = assets
        .get_source(AssetSourceId::from("embedded"))
        .expect("the embedded source");
    let bytes = bevy::tasks::block_on(async {
        let mut reader = source
            .reader()
            .read(std::path::Path::new(path))
            .await
            .expect("the mannequin is in the embedded source");
        let mut bytes = Vec::new();
        reader.read_to_end(&mut bytes).await.unwrap();
        bytes
    });
    // the bytes served are the repository's file, a glTF with the mannequin's skin
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("crates/bevy_sage/mannequin/wooden_mannequin.glb");
    assert_eq!(bytes, std::fs::read(file).unwrap());
    assert_eq!(bytes, MANNEQUIN_GLB);
    assert_eq!(&bytes[..4], b"glTF");
    // nothing of it is in the app's own asset folder
    assert_eq!(std::fs::read_dir(empty.path()).unwrap().count(), 0);
}
