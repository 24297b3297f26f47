//! VR: the headset and both controllers drive the avatar through the documented OpenXR view and
//! grip offsets (`TrackerOffset::openxr_view` / `openxr_grip`), with a mirror in front of you.
//!
//! ```sh
//! cargo run --release --features xr --example vr
//! ```
//!
//! Needs an OpenXR runtime (SteamVR, Monado, Meta Quest Link, …) and, on Linux, the loader
//! `libopenxr_loader.so.1` (Debian: `libopenxr-loader1`). Without a runtime bevy_mod_openxr logs
//! an error and the app falls back to a flat window (the avatar then waits for trackers).
//!
//! `--model PATH` (a humanoid .glb / .gltf / .vrm, `--map FILE` for unusual bone names) makes
//! you that character, seen in first person: its head and neck are on a layer your eyes do not
//! render (`SageFirstPerson`); the mirror image stays the mannequin.
//!
//! `SageXrPlugin` samples the head only once the runtime has located it, stands the avatar in
//! `LOCAL_FLOOR` (else `STAGE`, else `LOCAL`, whose floor it places from the eye height: set
//! `SageXrPlugin::local_eye_height` for a seated player) and turns runtime recenters into
//! `TrackingOriginMoved` (`docs/plugin.md`, "VR").
//!
//! Stand upright for the first two seconds after the headset shows the scene: that is the height
//! calibration. On the keyboard, C
//! calibrates again (or send `Recalibrate`), R starts / stops recording the trackers to
//! `recordings/vr-<time>.sagerec` (device poses; replay them with the playback example).

#[allow(dead_code)] // the flat-screen fallback uses only part of the shared scene code
mod common;

use bevy::prelude::*;
use bevy_mod_openxr::{
    action_binding::{OxrSendActionBindings, OxrSuggestActionBinding},
    action_set_attaching::OxrAttachActionSet,
    action_set_syncing::{OxrActionSetSyncSet, OxrSyncActionSet},
    add_xr_plugins,
    init::OxrInitPlugin,
    openxr_session_running,
    resources::OxrInstance,
    session::OxrSession,
};
use bevy_mod_xr::camera::XrCamera;
use bevy_mod_xr::session::{XrSessionCreated, session_available};
use sage_avatar::body::skeleton::MIRROR;
use sage_avatar::plugin::character::SageFirstPerson;
use sage_avatar::plugin::xr::{SageXrPlugin, request_local_floor, xr_head_space};
use sage_avatar::plugin::{
    AvatarEntities, AvatarJoint, BodyPose, HeadHeight, Joint, PoseKind, PoseSource, Recalibrate,
    SageAvatar, SagePlugins, SageSystems, SpawnSageAvatar, StartRecording, StopRecording, Tracker,
    TrackerRole,
};

/// The mirror plane is z = MIRROR_Z, facing the user (who starts at the origin looking along −Z).
const MIRROR_Z: f32 = -1.5;

/// Command line.
#[derive(clap::Parser)]
struct Args {
    /// Be this character (a humanoid .glb / .gltf / .vrm) instead of the mannequin.
    #[arg(long)]
    model: Option<std::path::PathBuf>,
    /// A bone map file for `--model`.
    #[arg(long)]
    map: Option<std::path::PathBuf>,
}

/// The `--model` character, if any.
#[derive(Resource)]
struct Character(Option<common::CharacterArg>);

fn main() -> AppExit {
    let args = <Args as clap::Parser>::parse();
    let mut app = App::new();
    let character = args
        .model
        .as_ref()
        .map(|m| common::prepare_character(&mut app, m, args.map.as_deref()));
    app.insert_resource(Character(character))
        .add_plugins(
            add_xr_plugins(DefaultPlugins.set(common::asset_plugin())).set(OxrInitPlugin {
                exts: request_local_floor(OxrInitPlugin::default().exts),
                ..default()
            }),
        )
        .add_plugins((SagePlugins, SageXrPlugin::default()))
        .add_systems(Startup, setup)
        .add_systems(Startup, create_actions.run_if(session_available))
        .add_systems(OxrSendActionBindings, suggest_action_bindings)
        .add_systems(XrSessionCreated, (spawn_trackers, attach_set))
        .add_systems(
            PreUpdate,
            sync_actions
                .before(OxrActionSetSyncSet)
                .run_if(openxr_session_running),
        )
        .add_systems(
            Update,
            (
                recalibrate_key.before(SageSystems::Gather),
                mirror_pose.after(SageSystems::Apply),
                first_person_eyes,
                common::draw_grid,
            ),
        )
        .run()
}

/// The avatar and its mirror image.
#[derive(Resource)]
struct Avatars {
    avatar: Entity,
    mirror: AvatarEntities,
}

fn setup(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    character: Res<Character>,
    assets: Res<AssetServer>,
) {
    common::spawn_scene(&mut commands, &mut meshes, &mut materials);
    let settings = SageAvatar::default().with_head_height(HeadHeight::Calibrate { seconds: 2.0 });
    let avatar = match &character.0 {
        Some(c) => {
            let e = common::spawn_character(&mut commands, &assets, c, settings);
            commands.entity(e.avatar).insert(SageFirstPerson::default());
            e.avatar
        }
        None => commands.spawn_sage_avatar(settings).root,
    };
    let mirror = commands.spawn_sage_avatar(SageAvatar::default());
    // a frame for the mirror
    commands.spawn((
        Mesh3d(meshes.add(Cuboid::new(2.2, 2.4, 0.02))),
        MeshMaterial3d(materials.add(StandardMaterial {
            base_color: Color::srgba(0.6, 0.7, 0.8, 0.08),
            alpha_mode: AlphaMode::Blend,
            ..default()
        })),
        Transform::from_xyz(0.0, 1.2, MIRROR_Z),
    ));
    commands.insert_resource(Avatars { avatar, mirror });
}

/// Cameras without render layers yet, and whether each is an eye.
type UnlayeredCameras<'w, 's> = Query<
    'w,
    's,
    (Entity, Has<XrCamera>),
    (
        With<Camera>,
        Without<bevy::camera::visibility::RenderLayers>,
    ),
>;

/// With a `--model` character: the eye cameras render the first-person layer (no head), any
/// other camera the third-person one.
fn first_person_eyes(mut commands: Commands, character: Res<Character>, cams: UnlayeredCameras) {
    if character.0.is_none() {
        return;
    }
    let fp = SageFirstPerson::default();
    for (e, eye) in &cams {
        // the eyes see the headless body; the flat-window fallback camera sees all of it
        let layer = if eye {
            fp.first_person
        } else {
            fp.third_person
        };
        commands
            .entity(e)
            .insert(bevy::camera::visibility::RenderLayers::from_layers(&[
                0, layer,
            ]));
    }
}

#[derive(Resource)]
struct ControllerActions {
    set: openxr::ActionSet,
    left: openxr::Action<openxr::Posef>,
    right: openxr::Action<openxr::Posef>,
}

fn create_actions(instance: Res<OxrInstance>, mut commands: Commands) {
    let Ok(set) = instance.create_action_set("sage_hands", "SAGE hands", 0) else {
        error!("could not create the OpenXR action set");
        return;
    };
    let (Ok(left), Ok(right)) = (
        set.create_action("left_grip", "Left grip pose", &[]),
        set.create_action("right_grip", "Right grip pose", &[]),
    ) else {
        error!("could not create the OpenXR grip actions");
        return;
    };
    commands.insert_resource(ControllerActions { set, left, right });
}

fn suggest_action_bindings(
    actions: Option<Res<ControllerActions>>,
    mut bindings: MessageWriter<OxrSuggestActionBinding>,
) {
    let Some(actions) = actions else { return };
    for profile in [
        "/interaction_profiles/oculus/touch_controller",
        "/interaction_profiles/valve/index_controller",
        "/interaction_profiles/htc/vive_controller",
        "/interaction_profiles/khr/simple_controller",
    ] {
        bindings.write(OxrSuggestActionBinding {
            action: actions.left.as_raw(),
            interaction_profile: profile.into(),
            bindings: vec!["/user/hand/left/input/grip/pose".into()],
        });
        bindings.write(OxrSuggestActionBinding {
            action: actions.right.as_raw(),
            interaction_profile: profile.into(),
            bindings: vec!["/user/hand/right/input/grip/pose".into()],
        });
    }
}

fn attach_set(
    actions: Option<Res<ControllerActions>>,
    mut attach: MessageWriter<OxrAttachActionSet>,
) {
    if let Some(a) = actions {
        attach.write(OxrAttachActionSet(a.set.clone()));
    }
}

fn sync_actions(
    actions: Option<Res<ControllerActions>>,
    mut sync: MessageWriter<OxrSyncActionSet>,
) {
    if let Some(a) = actions {
        sync.write(OxrSyncActionSet(a.set.clone()));
    }
}

/// The view space becomes the head tracker and the grip spaces the hand trackers (device poses:
/// the view → head and grip → wrist offsets apply). `SageXrPlugin` samples each only while the
/// runtime locates it (a hand: while it is tracked).
fn spawn_trackers(
    actions: Option<Res<ControllerActions>>,
    session: Res<OxrSession>,
    avatars: Res<Avatars>,
    mut commands: Commands,
) {
    match xr_head_space(&session) {
        Ok(space) => {
            commands.spawn((
                Name::new("head tracker (XR view space)"),
                space,
                Tracker::new(TrackerRole::Head, avatars.avatar).with_kind(PoseKind::Device),
            ));
        }
        Err(e) => error!("could not create the view space for the head: {e}"),
    }
    let Some(actions) = actions else { return };
    for (role, action) in [
        (TrackerRole::LeftHand, &actions.left),
        (TrackerRole::RightHand, &actions.right),
    ] {
        match session.create_action_space(action, openxr::Path::NULL, Isometry3d::IDENTITY) {
            Ok(space) => {
                commands.spawn((
                    Name::new(format!("{role:?} grip")),
                    space,
                    Tracker::new(role, avatars.avatar).with_kind(PoseKind::Device),
                ));
            }
            Err(e) => error!("could not create the {role:?} grip space: {e}"),
        }
    }
}

fn recalibrate_key(
    keys: Res<ButtonInput<KeyCode>>,
    avatars: Res<Avatars>,
    mut out: MessageWriter<Recalibrate>,
    mut start: MessageWriter<StartRecording>,
    mut stop: MessageWriter<StopRecording>,
    mut recording: Local<bool>,
) {
    if keys.just_pressed(KeyCode::KeyC) {
        out.write(Recalibrate {
            avatar: avatars.avatar,
        });
    }
    if keys.just_pressed(KeyCode::KeyR) {
        if *recording {
            stop.write(StopRecording {
                avatar: avatars.avatar,
            });
        } else {
            let _ = std::fs::create_dir_all("recordings");
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            start.write(
                StartRecording::new(avatars.avatar, format!("recordings/vr-{stamp}.sagerec"))
                    .with_description("OpenXR view and grip poses"),
            );
        }
        *recording = !*recording;
    }
}

/// The mirror avatar shows the avatar reflected in the plane z = MIRROR_Z: left and right joints
/// swap, rotations are conjugated by the reflection.
fn mirror_pose(
    avatars: Res<Avatars>,
    bodies: Query<&BodyPose>,
    mut joints: Query<(&AvatarJoint, &mut Transform)>,
) {
    let Ok(body) = bodies.get(avatars.avatar) else {
        return;
    };
    if body.source == PoseSource::Rest {
        return;
    }
    // reflection across z = const: (x, y, z, w) ↦ (−x, −y, z, w)
    let reflect = |q: Quat| Quat::from_xyzw(-q.x, -q.y, q.z, q.w);
    let p = body.positions[0];
    let pelvis = Vec3::new(p.x, p.y, 2.0 * MIRROR_Z - p.z);
    let mut scale = None;
    for (j, t) in &joints {
        if j.avatar == avatars.avatar && j.joint == Joint::Pelvis {
            scale = Some(t.scale);
        }
    }
    for (j, mut t) in &mut joints {
        if j.avatar != avatars.mirror.root {
            continue;
        }
        // the reflection maps the body's own left axis too, so the joint frames are mirrored
        // SMPL frames: swap sides and conjugate by the body-frame reflection x ↦ −x as well
        let q = body.local_rotations[MIRROR[j.joint.index()]];
        let q = if j.joint == Joint::Pelvis {
            reflect(q) * Quat::from_rotation_y(std::f32::consts::PI)
        } else {
            Quat::from_xyzw(q.x, -q.y, -q.z, q.w)
        };
        t.rotation = q.normalize();
        if j.joint == Joint::Pelvis {
            t.translation = pelvis;
            if let Some(s) = scale {
                t.scale = s;
            }
        }
    }
}
