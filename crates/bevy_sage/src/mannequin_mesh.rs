//! With the `mannequin` feature: the skinned wooden mannequin bound to an avatar's joints.

use crate::avatar::AvatarSkeleton;
use crate::mannequin::MANNEQUIN_PATH;
use bevy::gltf::GltfAssetLabel;
use bevy::mesh::skinning::SkinnedMesh;
use bevy::prelude::*;

/// Gives an avatar the mannequin's skinned mesh (added by
/// [`crate::SpawnSageAvatar::spawn_sage_avatar`] for the mannequin rig). The mesh and its
/// inverse bind matrices load from the embedded [`MANNEQUIN_PATH`] (no file in the game's
/// `assets/` folder needed).
#[derive(Component, Clone, Debug, Reflect)]
#[reflect(Component, Debug, Default, Clone)]
pub struct SageMannequin {
    /// Base colour of the wood material (with the `render` feature); an alpha below 1 makes it
    /// translucent (a ghost).
    pub color: Color,
}

impl Default for SageMannequin {
    fn default() -> Self {
        Self {
            color: Color::srgb(0.76, 0.6, 0.42),
        }
    }
}

/// The mesh entity made for an avatar's [`SageMannequin`].
#[derive(Component, Clone, Copy, Debug, Reflect)]
#[reflect(Component, Debug, Clone)]
pub struct MannequinMesh(pub Entity);

/// Binds the skinned mannequin to avatars with a [`SageMannequin`] (feature `mannequin`); part of
/// [`crate::SagePlugins`].
#[derive(Default)]
pub struct SageMannequinPlugin;

impl Plugin for SageMannequinPlugin {
    fn build(&self, app: &mut App) {
        // the file, compiled in, behind `embedded://bevy_sage/mannequin/wooden_mannequin.glb`
        // (needs the AssetPlugin, added by DefaultPlugins before this group)
        match app
            .world()
            .get_resource::<bevy::asset::io::embedded::EmbeddedAssetRegistry>()
        {
            Some(registry) => registry.insert_asset(
                std::path::PathBuf::new(),
                std::path::Path::new(
                    MANNEQUIN_PATH
                        .strip_prefix("embedded://")
                        .expect("an embedded path"),
                ),
                crate::mannequin::MANNEQUIN_GLB,
            ),
            None => warn!(
                "SageMannequinPlugin added without the AssetPlugin: the mannequin mesh cannot load \
                 (add DefaultPlugins or AssetPlugin first)"
            ),
        }
        app.register_type::<SageMannequin>()
            .register_type::<MannequinMesh>()
            .add_systems(Update, attach_mannequins);
    }
}

#[allow(clippy::type_complexity)]
fn attach_mannequins(
    mut commands: Commands,
    assets: Option<Res<AssetServer>>,
    avatars: Query<(Entity, &AvatarSkeleton, &SageMannequin), Without<MannequinMesh>>,
    // absent in a headless app built with the `render` feature (no PBR plugin): no material
    #[cfg(feature = "render")] mut materials: Option<ResMut<Assets<StandardMaterial>>>,
) {
    let Some(assets) = assets else {
        return; // no AssetPlugin: nothing to draw with
    };
    for (avatar, skeleton, m) in &avatars {
        let mesh: Handle<Mesh> = assets.load(
            GltfAssetLabel::Primitive {
                mesh: 0,
                primitive: 0,
            }
            .from_asset(MANNEQUIN_PATH),
        );
        let inverse_bindposes =
            assets.load(GltfAssetLabel::InverseBindMatrices(0).from_asset(MANNEQUIN_PATH));
        #[cfg_attr(not(feature = "render"), allow(unused_mut))]
        let mut e = commands.spawn((
            Name::new("mannequin mesh"),
            Mesh3d(mesh),
            SkinnedMesh {
                inverse_bindposes,
                joints: skeleton.joints.clone(),
            },
            ChildOf(avatar),
        ));
        #[cfg(feature = "render")]
        if let Some(materials) = materials.as_mut() {
            e.insert((
                MeshMaterial3d(materials.add(StandardMaterial {
                    base_color: m.color,
                    perceptual_roughness: 0.7,
                    alpha_mode: if m.color.alpha() < 1.0 {
                        AlphaMode::Blend
                    } else {
                        AlphaMode::Opaque
                    },
                    ..default()
                })),
                // the bind-pose bounds do not follow the animated joints
                bevy::camera::visibility::NoFrustumCulling,
            ));
        }
        #[cfg(not(feature = "render"))]
        let _ = m;
        let id = e.id();
        commands.entity(avatar).insert(MannequinMesh(id));
    }
}
