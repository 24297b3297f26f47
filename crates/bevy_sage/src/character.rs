//! A game's own humanoid character driven by an avatar (`sage_character` does the binding and
//! the retarget; this module finds the character's joints among the entities and writes them).
//!
//! ```no_run
//! # use bevy::prelude::*;
//! # use bevy_sage::prelude::*;
//! # use bevy_sage::character::{SpawnSageCharacter, CharacterRig};
//! # use std::sync::Arc;
//! fn setup(mut commands: Commands) {
//!     // bind the file's rig (bones found by name, VRM humanBones or a map file)
//!     let path = "assets/characters/robot-expressive/RobotExpressive.glb";
//!     let rig = Arc::new(CharacterRig::from_path(path, None).unwrap());
//!     // `None`: the character's skeleton as bare entities (a headless server); with the
//!     // `mannequin` feature pass `Some(asset_server.load(GltfAssetLabel::Scene(0).from_asset(…)))`
//!     // to show its glTF scene
//!     let avatar = commands.spawn_sage_character(SageAvatar::default(), rig, None).avatar;
//!     commands.spawn((Transform::default(), Tracker::new(TrackerRole::Head, avatar)));
//!     // ... and the two hands
//! }
//! ```
//!
//! The avatar's model, solve stage and calibration run on the character's own proportions
//! ([`CharacterRig::skeleton`] becomes [`SageAvatar::rig`], its soles [`SageAvatar::feet`]);
//! every frame, after [`crate::SageSystems::Apply`], the shown pose is retargeted onto every
//! joint of the character and its own arms and legs are solved so its wrists meet the hand
//! trackers (stretching an arm by at most [`SageCharacter::max_stretch`] when its proportions
//! fall short of the user's) and its feet meet the solved ankles, no leg joint below the floor.
//!
//! The character's joints are found, once its scene has spawned, among the joints of its
//! skinned meshes only (meshes and helper nodes may share joint names), by node name. Without a
//! scene ([`SpawnSageCharacter::spawn_sage_character`] with `None`: a headless server, a test)
//! the character's skeleton is built as bare entities with the file's rest transforms.

use crate::avatar::{AvatarRuntime, SageAvatar};
use bevy::prelude::*;
use sage_body::{NUM_JOINTS, forward_kinematics};
pub use sage_character::{BoneMapFile, CharacterRig, PoseTargets};
use sage_solve::FootClearance;
use std::sync::Arc;

/// On an avatar entity: the character it drives (reflected: its entities, stretch and error;
/// the rig is not a reflected field).
#[derive(Component, Clone, Reflect)]
#[reflect(Component, Clone, from_reflect = false)]
pub struct SageCharacter {
    /// The bound rig.
    #[reflect(ignore)]
    pub rig: Arc<CharacterRig>,
    /// The entity whose children are the character's nodes (its transform turns the file's
    /// facing to the avatar's and scales the character to the user).
    pub root: Entity,
    /// The character's joint entities, in `rig.source.joints` order (empty until found).
    pub joints: Vec<Entity>,
    /// How much an arm or leg may stretch to reach its goal (0.25 = ±25 %).
    pub max_stretch: f32,
    /// The last problem loading the character or binding its joints, if any (also sent once
    /// as [`CharacterLoadFailed`]).
    pub error: Option<String>,
    /// The glTF scene spawned for it, watched for load failures (`None`: bare joints).
    #[reflect(ignore)]
    pub scene: Option<CharacterScene>,
}

/// A character cannot be shown or driven: its file, or a texture in it, failed to load (an
/// image format the app's Bevy features do not decode, a truncated file), or its scene's joints
/// are not the bound rig's. Sent once per character, in the first frame the failure is known
/// (the asset server reports a failed load within a frame of finding it); the avatar keeps
/// running (its own skeleton, its trackers) and [`SageCharacter::error`] keeps the reason.
#[derive(Message, Clone, Debug, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub struct CharacterLoadFailed {
    /// The avatar entity.
    pub avatar: Entity,
    /// The character's file ([`sage_character::CharacterSource::origin`]).
    pub origin: String,
    /// Why, for people.
    pub reason: String,
}

impl std::fmt::Debug for SageCharacter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SageCharacter")
            .field("origin", &self.rig.source.origin)
            .field("root", &self.root)
            .field("joints", &self.joints.len())
            .finish()
    }
}

/// The entities of a spawned character avatar.
#[derive(Clone, Debug)]
pub struct CharacterEntities {
    /// The avatar entity (trackers point at it).
    pub avatar: Entity,
    /// The character's root (child of the avatar).
    pub root: Entity,
    /// The avatar's own 22 joints (the solved pose on the character's proportions; no mesh).
    pub joints: [Entity; NUM_JOINTS],
}

impl SageAvatar {
    /// These settings on a character's proportions: its skeleton as the rig, its soles.
    pub fn with_character(mut self, rig: &CharacterRig) -> Self {
        self.rig = rig.skeleton.clone();
        self.feet = FootClearance {
            toe: rig.soles.toe,
            ankle: rig.soles.ankle,
        };
        self.missing_joints = rig.missing;
        self
    }
}

/// A character's glTF scene (`Handle<WorldAsset>`, e.g. `GltfAssetLabel::Scene(0)`) with the
/// `mannequin` feature; without it there is no scene to give (`None`: bare joints).
#[cfg(feature = "mannequin")]
pub type CharacterScene = Handle<bevy::world_serialization::WorldAsset>;
/// Without the `mannequin` feature there is no scene type: pass `None`.
#[cfg(not(feature = "mannequin"))]
pub type CharacterScene = std::convert::Infallible;

/// Spawns avatars that drive a character.
pub trait SpawnSageCharacter {
    /// Spawns an avatar on the character's proportions and the character under it: its glTF
    /// scene if given (feature `mannequin`), else bare joint entities with the file's rest
    /// transforms.
    fn spawn_sage_character(
        &mut self,
        avatar: SageAvatar,
        rig: Arc<CharacterRig>,
        scene: Option<CharacterScene>,
    ) -> CharacterEntities;
}

impl SpawnSageCharacter for Commands<'_, '_> {
    fn spawn_sage_character(
        &mut self,
        avatar: SageAvatar,
        rig: Arc<CharacterRig>,
        scene: Option<CharacterScene>,
    ) -> CharacterEntities {
        use crate::avatar::SpawnSageAvatar;
        let avatar = avatar.with_character(&rig);
        let e = self.spawn_sage_avatar(avatar);
        let root = self
            .spawn((
                Name::new("sage character"),
                Transform::from_rotation(rig.body_to_scene.inverse())
                    .with_scale(Vec3::splat(crate::model_head_height() / rig.head_height)),
                ChildOf(e.root),
            ))
            .id();
        #[cfg(feature = "render")]
        self.entity(root).insert(Visibility::default());
        // the scene's joints are found once it has spawned (`bind_character_joints`)
        #[allow(clippy::clone_on_copy)] // a handle with `mannequin`, else `Option<Infallible>`
        let watched = scene.clone();
        let joints = match scene {
            #[cfg(feature = "mannequin")]
            Some(h) => {
                self.entity(root)
                    .insert(bevy::world_serialization::WorldAssetRoot(h));
                Vec::new()
            }
            #[cfg(not(feature = "mannequin"))]
            Some(never) => match never {},
            None => spawn_skeleton(self, &rig, root),
        };
        self.entity(e.root).insert(SageCharacter {
            rig,
            root,
            joints,
            max_stretch: 0.25,
            error: None,
            scene: watched,
        });
        CharacterEntities {
            avatar: e.root,
            root,
            joints: e.joints,
        }
    }
}

/// Bare joint entities with the rest transforms (non-joint nodes in between as one entity).
fn spawn_skeleton(commands: &mut Commands, rig: &CharacterRig, root: Entity) -> Vec<Entity> {
    let mut out: Vec<Entity> = Vec::with_capacity(rig.source.joints.len());
    for j in &rig.source.joints {
        let mut parent = j.parent.map_or(root, |p| out[p]);
        if j.pre != bevy::math::Affine3A::IDENTITY {
            let (s, r, t) = j.pre.to_scale_rotation_translation();
            parent = commands
                .spawn((
                    Transform {
                        translation: t,
                        rotation: r,
                        scale: s,
                    },
                    ChildOf(parent),
                ))
                .id();
        }
        let e = commands
            .spawn((
                Name::new(j.name.clone()),
                Transform {
                    translation: j.translation,
                    rotation: j.rotation,
                    scale: j.scale,
                },
                ChildOf(parent),
            ))
            .id();
        out.push(e);
    }
    out
}

/// Why a character's scene (its file, or a texture in it) failed to load, if it did: a failed
/// file fails the labelled scene handle too.
#[cfg(feature = "mannequin")]
fn load_failure(assets: &AssetServer, h: &CharacterScene) -> Option<String> {
    use bevy::asset::{LoadState, RecursiveDependencyLoadState};
    match (
        assets.load_state(h),
        assets.recursive_dependency_load_state(h),
    ) {
        // the first line: Bevy appends a backtrace when RUST_BACKTRACE is set
        (LoadState::Failed(e), _) | (_, RecursiveDependencyLoadState::Failed(e)) => {
            Some(e.to_string().lines().next().unwrap_or_default().to_string())
        }
        _ => None,
    }
}

/// Records a character's failure, logs it and sends [`CharacterLoadFailed`] (once: a character
/// with an error is not looked at again).
#[cfg(feature = "mannequin")]
fn fail(
    c: &mut SageCharacter,
    avatar: Entity,
    reason: String,
    failed: &mut MessageWriter<CharacterLoadFailed>,
) {
    warn!(
        "sage: cannot show or drive the character {}: {reason}",
        c.rig.source.origin
    );
    failed.write(CharacterLoadFailed {
        avatar,
        origin: c.rig.source.origin.clone(),
        reason: reason.clone(),
    });
    c.error = Some(reason);
}

/// Once a character's scene has spawned: its joints among the skinned meshes' joints, by name;
/// skin weights normalised where the file's do not sum to 1.
#[cfg(feature = "mannequin")]
pub(crate) fn bind_character_joints(
    mut avatars: Query<(Entity, &mut SageCharacter)>,
    children: Query<&Children>,
    skinned: Query<(&bevy::mesh::skinning::SkinnedMesh, Option<&Mesh3d>)>,
    names: Query<&Name>,
    mut meshes: ResMut<Assets<Mesh>>,
    assets: Option<Res<AssetServer>>,
    mut failed: MessageWriter<CharacterLoadFailed>,
) {
    for (avatar, mut c) in &mut avatars {
        if !c.joints.is_empty() || c.error.is_some() {
            continue;
        }
        if let (Some(h), Some(assets)) = (&c.scene, &assets)
            && let Some(reason) = load_failure(assets, h)
        {
            fail(&mut c, avatar, reason, &mut failed);
            continue;
        }
        let mut skin_joints: Vec<Entity> = Vec::new();
        let mut mesh_handles = Vec::new();
        for d in children.iter_descendants(c.root) {
            if let Ok((s, m)) = skinned.get(d) {
                for &j in &s.joints {
                    if !skin_joints.contains(&j) {
                        skin_joints.push(j);
                    }
                }
                if let Some(m) = m {
                    mesh_handles.push(m.0.clone());
                }
            }
        }
        if skin_joints.is_empty() {
            continue; // not spawned yet
        }
        let mut found = Vec::with_capacity(c.rig.source.joints.len());
        for j in &c.rig.source.joints {
            let want = if j.name.is_empty() {
                format!("GltfNode{}", j.node)
            } else {
                j.name.clone()
            };
            let hits: Vec<Entity> = skin_joints
                .iter()
                .copied()
                .filter(|e| names.get(*e).is_ok_and(|n| n.as_str() == want))
                .collect();
            match hits[..] {
                [e] => found.push(e),
                [] => {
                    c.error = Some(format!(
                        "joint `{want}` is not among the scene's skin joints"
                    ));
                    break;
                }
                _ => {
                    c.error = Some(format!("{} skin joints are named `{want}`", hits.len()));
                    break;
                }
            }
        }
        if let Some(e) = c.error.take() {
            fail(&mut c, avatar, e, &mut failed);
            continue;
        }
        if c.rig.weights_need_normalising {
            for h in mesh_handles {
                if let Some(mut mesh) = meshes.get_mut(&h) {
                    normalise_weights(&mut mesh);
                }
            }
        }
        c.joints = found;
    }
}

/// Scales every vertex's four joint weights to sum to 1 (all-zero weights are left).
#[cfg(feature = "mannequin")]
pub fn normalise_weights(mesh: &mut Mesh) {
    use bevy::mesh::VertexAttributeValues;
    if let Some(VertexAttributeValues::Float32x4(w)) =
        mesh.attribute_mut(Mesh::ATTRIBUTE_JOINT_WEIGHT)
    {
        for v in w.iter_mut() {
            let s: f32 = v.iter().sum();
            if s > 0.0 && s.is_finite() {
                for x in v.iter_mut() {
                    *x /= s;
                }
            }
        }
    }
}

/// After `Apply`: the shown pose onto every character joint.
pub(crate) fn drive_characters(
    avatars: Query<(
        &SageAvatar,
        &AvatarRuntime,
        &SageCharacter,
        Option<&GlobalTransform>,
    )>,
    mut transforms: Query<&mut Transform, Without<SageAvatar>>,
) {
    for (a, rt, c, g) in &avatars {
        let Some(shown) = rt.last_shown else { continue };
        if c.joints.len() != c.rig.source.joints.len() {
            continue;
        }
        let scale = crate::systems::avatar_scale(a, rt);
        if !(scale.is_finite() && scale > 0.0) {
            continue;
        }
        let affine = g.map_or(bevy::math::Affine3A::IDENTITY, |g| g.affine());
        let inv = affine.inverse();
        let (_, parent_rot, _) = affine.to_scale_rotation_translation();
        let fk = forward_kinematics(&a.rig.scaled(scale), &shown.local, shown.pelvis);
        let to_local = |p: Vec3| inv.transform_point3(p) / scale;
        let global: [Quat; NUM_JOINTS] =
            std::array::from_fn(|j| (parent_rot.inverse() * fk.global_rotations[j]).normalize());
        let wrists = [0, 1].map(|k| {
            let rig_wrist = fk.positions[20 + k];
            let p = match rt.display_wrists[k] {
                Some((t, w)) => rig_wrist.lerp(t, w.clamp(0.0, 1.0)),
                None => rig_wrist,
            };
            to_local(p)
        });
        let targets = PoseTargets {
            floor: Some(to_local(Vec3::new(0.0, a.floor_height, 0.0)).y),
            max_stretch: c.max_stretch,
            ..PoseTargets::new(
                wrists,
                [to_local(fk.positions[7]), to_local(fk.positions[8])],
            )
        };
        let pose = c.rig.pose(&global, to_local(shown.pelvis), Some(&targets));
        if !pose.rotations.iter().all(|q| q.is_finite())
            || !pose.translations.iter().all(|t| t.is_finite())
        {
            continue; // keep last frame's pose
        }
        if let Ok(mut t) = transforms.get_mut(c.root) {
            t.rotation = c.rig.body_to_scene.inverse();
            t.scale = Vec3::splat(scale);
            t.translation = Vec3::ZERO;
        }
        for (k, &e) in c.joints.iter().enumerate() {
            if let Ok(mut t) = transforms.get_mut(e) {
                t.rotation = pose.rotations[k];
                t.translation = pose.translations[k];
            }
        }
    }
}

/// On the local player's character avatar: its head and neck are hidden from the player's own
/// camera and still seen by every other camera (mirrors, spectators). Each skinned mesh of the
/// character is put on `third_person` and gets a copy without the head's and neck's triangles
/// on `first_person`; give the player's camera `RenderLayers::from_layers(&[0, first_person])`
/// and other cameras `RenderLayers::from_layers(&[0, third_person])`.
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default, Clone)]
pub struct SageFirstPerson {
    /// The layer of the headless copies (the player's own camera).
    pub first_person: usize,
    /// The layer of the full meshes (everyone else).
    pub third_person: usize,
}

impl Default for SageFirstPerson {
    fn default() -> Self {
        Self {
            first_person: 30,
            third_person: 31,
        }
    }
}

/// A copy of `mesh` without the triangles any of whose vertices is mostly weighted to a joint
/// `hidden` holds (indices into the mesh's skin joints). `None` if the mesh has no joint
/// attributes.
#[cfg(feature = "mannequin")]
pub fn mesh_without_joints(mesh: &Mesh, hidden: &[bool]) -> Option<Mesh> {
    use bevy::mesh::{Indices, VertexAttributeValues};
    let (
        Some(VertexAttributeValues::Uint16x4(joints)),
        Some(VertexAttributeValues::Float32x4(weights)),
    ) = (
        mesh.attribute(Mesh::ATTRIBUTE_JOINT_INDEX),
        mesh.attribute(Mesh::ATTRIBUTE_JOINT_WEIGHT),
    )
    else {
        return None;
    };
    let tri: Vec<u32> = match mesh.indices() {
        Some(i) => i.iter().map(|x| x as u32).collect(),
        None => (0..joints.len() as u32).collect(),
    };
    let kept = sage_character::triangles_without_joints(&tri, joints, weights, hidden);
    let mut out = mesh.clone();
    out.insert_indices(Indices::U32(kept));
    Some(out)
}

/// Puts a first-person avatar's character meshes on their layers (see [`SageFirstPerson`]).
#[cfg(feature = "render")]
#[allow(clippy::type_complexity)]
pub(crate) fn split_first_person(
    mut commands: Commands,
    avatars: Query<(&SageCharacter, &SageFirstPerson), Without<FirstPersonDone>>,
    avatar_ids: Query<Entity, (With<SageFirstPerson>, Without<FirstPersonDone>)>,
    children: Query<&Children>,
    skinned: Query<(
        &bevy::mesh::skinning::SkinnedMesh,
        &Mesh3d,
        Option<&MeshMaterial3d<StandardMaterial>>,
        Option<&ChildOf>,
    )>,
    mut meshes: ResMut<Assets<Mesh>>,
) {
    use bevy::camera::visibility::RenderLayers;
    for e in &avatar_ids {
        let Ok((c, fp)) = avatars.get(e) else {
            continue;
        };
        if c.joints.is_empty() {
            continue; // not bound yet
        }
        // the head and neck and everything below them
        let top = c.rig.map.bones[12].or(c.rig.map.bones[15]).expect("a head");
        let hidden_joint: Vec<Entity> = (0..c.joints.len())
            .filter(|&k| c.rig.source.descends_from(k, top))
            .map(|k| c.joints[k])
            .collect();
        let parts: Vec<Entity> = children
            .iter_descendants(c.root)
            .filter(|d| skinned.contains(*d))
            .collect();
        if parts.is_empty()
            || parts
                .iter()
                .any(|d| meshes.get(&skinned.get(*d).unwrap().1.0).is_none())
        {
            continue; // the scene or its meshes are not there yet
        }
        for d in parts {
            let (s, m, mat, parent) = skinned.get(d).expect("filtered above");
            let hidden: Vec<bool> = s.joints.iter().map(|j| hidden_joint.contains(j)).collect();
            let Some(copy) = meshes
                .get(&m.0)
                .and_then(|mesh| mesh_without_joints(mesh, &hidden))
            else {
                continue;
            };
            let copy = meshes.add(copy);
            let mut twin = commands.spawn((
                Name::new("first-person mesh"),
                Mesh3d(copy),
                s.clone(),
                RenderLayers::layer(fp.first_person),
                bevy::camera::visibility::NoFrustumCulling,
            ));
            if let Some(mat) = mat {
                twin.insert(mat.clone());
            }
            if let Some(p) = parent {
                twin.insert(ChildOf(p.parent()));
            }
            commands
                .entity(d)
                .insert(RenderLayers::layer(fp.third_person));
        }
        commands.entity(e).insert(FirstPersonDone);
    }
}

/// Marks a first-person avatar whose meshes are split.
#[cfg(feature = "render")]
#[derive(Component)]
pub(crate) struct FirstPersonDone;
