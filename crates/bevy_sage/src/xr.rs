//! OpenXR (feature `xr`, through `bevy_mod_openxr` / `bevy_mod_xr`): what a headset app needs
//! beyond putting [`Tracker`]s on XR spaces. Add [`SageXrPlugin`] after the XR plugins.
//!
//! - **The head only while the runtime has located it.** [`xr_head_space`] makes the head
//!   tracker an OpenXR `VIEW` space, which the XR plugins locate every frame with its location
//!   flags. [`SageXrPlugin`] samples a head tracker only while the session is running and the
//!   flags say its position and orientation are valid (tracked or not), and a hand tracker only
//!   while its grip is tracked; otherwise the tracker is "not tracked" (no samples: the avatar
//!   waits before its first pose, and reports [`crate::TrackingLost`] after
//!   [`crate::SageAvatar::lost_after`] later on). A standing calibration therefore starts from
//!   the first valid head pose, not from the origin the eyes hold before the runtime locates them.
//! - **A reference space with a floor.** On the first frame of a session the plugin picks
//!   [`ReferenceSpaceKind::choose`]: `LOCAL_FLOOR` (core in OpenXR 1.1, `XR_EXT_local_floor`
//!   before; [`request_local_floor`] asks the instance for the extension), else `STAGE`, else
//!   `LOCAL`. It logs the choice and keeps it in [`SageXrSpace`]. `LOCAL`'s origin is where the
//!   head was when the app started, so its floor is not at y = 0: the plugin raises the XR
//!   tracking root so that the first valid head pose is at the player's eye height
//!   ([`SageXrPlugin::local_eye_height`], or the avatar's [`HeadHeight::Given`]): the floor is then
//!   at y = 0 and the calibration measures the height it was given.
//! - **Recenters.** A runtime's `ReferenceSpaceChangePending` event for the space in use (the
//!   user recentred, or the boundary was redrawn) becomes an [`XrRecenter`] message, and every
//!   avatar gets a [`TrackingOriginMoved`] for it: the body continues instead of jumping.
//!
//! Frame rate: tracking loss is judged on the trackers' own sample times (a moving pose is
//! sampled every frame and never counts as frozen), so a VR app that falls to 1 frame per second
//! keeps its avatar (`tests/frame_rate.rs`); frames over 1 s apart restart the model's stream
//! (its window would otherwise slide through every missed step), which is not a tracking loss.

use crate::{HeadHeight, SageAvatar, SageSystems, Tracker, TrackerRole, TrackerSource};
use crate::{TrackerOffset, TrackingOriginMoved};
use bevy::prelude::*;
use bevy_mod_openxr::exts::OxrExtensions;
use bevy_mod_openxr::poll_events::{OxrEventHandlerExt, OxrEventIn};
use bevy_mod_openxr::session::OxrSession;
use bevy_mod_openxr::spaces::OxrSpaceLocationFlags;
use bevy_mod_xr::session::{XrState, XrTrackingRoot};
use bevy_mod_xr::spaces::{XrPrimaryReferenceSpace, XrSpace, XrSpaceLocationFlags};

/// The OpenXR reference spaces the avatar can stand in, best first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub enum ReferenceSpaceKind {
    /// `LOCAL_FLOOR`: gravity-aligned, its origin on the floor below where the head started.
    LocalFloor,
    /// `STAGE`: the room-scale play area, its origin on the floor.
    Stage,
    /// `LOCAL`: its origin where the head was at the start (head height ≈ 0): the floor comes
    /// from the player's height instead.
    Local,
}

impl ReferenceSpaceKind {
    /// Best first.
    pub const PREFERENCE: [Self; 3] = [Self::LocalFloor, Self::Stage, Self::Local];

    /// The best of the spaces the runtime offers (`None`: none of them, which no conformant
    /// runtime does: `LOCAL` is always there).
    pub fn choose(available: &[Self]) -> Option<Self> {
        Self::PREFERENCE.into_iter().find(|k| available.contains(k))
    }

    /// Whether the space's origin is on the floor (y = 0 is the floor).
    pub fn floor_at_origin(self) -> bool {
        !matches!(self, Self::Local)
    }

    /// The OpenXR type.
    pub fn openxr(self) -> openxr::ReferenceSpaceType {
        match self {
            Self::LocalFloor => openxr::ReferenceSpaceType::LOCAL_FLOOR,
            Self::Stage => openxr::ReferenceSpaceType::STAGE,
            Self::Local => openxr::ReferenceSpaceType::LOCAL,
        }
    }

    /// From the OpenXR type (`None` for `VIEW` and the vendors' own).
    pub fn from_openxr(t: openxr::ReferenceSpaceType) -> Option<Self> {
        Self::PREFERENCE.into_iter().find(|k| k.openxr() == t)
    }
}

/// The reference space in use (inserted by [`SageXrPlugin`] on a session's first frame; insert
/// it yourself to choose, before the session starts).
#[derive(Resource, Clone, Copy, Debug, PartialEq, Reflect)]
#[reflect(Resource, Debug, PartialEq, Clone)]
pub struct SageXrSpace {
    /// Which space.
    pub kind: ReferenceSpaceKind,
    /// How far the XR tracking root was raised to put the floor at y = 0 (`LOCAL`: set at the
    /// first valid head pose; `None` until then; 0 for the spaces with a floor).
    pub floor_offset: Option<f32>,
}

impl SageXrSpace {
    /// A space as chosen: its floor offset known (0) when its origin is on the floor.
    pub fn new(kind: ReferenceSpaceKind) -> Self {
        Self {
            kind,
            floor_offset: kind.floor_at_origin().then_some(0.0),
        }
    }
}

/// The runtime moved the reference space's origin (a recenter): the new origin's pose in the
/// previous space (OpenXR's `poseInPreviousSpace`, in the space's own frame).
#[derive(Message, Clone, Copy, Debug, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub struct XrRecenter {
    /// Where the new origin is in the previous space.
    pub pose_in_previous_space: Transform,
}

/// The OpenXR helpers of the avatar. Add after the XR plugins (`add_xr_plugins`).
#[derive(Clone, Copy, Debug)]
pub struct SageXrPlugin {
    /// In a `LOCAL` space, the eye height (metres above the floor) the first valid head pose is
    /// put at when the head tracker's avatar has no [`HeadHeight::Given`]: 1.6 m, a standing
    /// adult; a seated player sets about 1.2 m (or gives the avatar its height).
    pub local_eye_height: f32,
}

impl Default for SageXrPlugin {
    fn default() -> Self {
        Self {
            local_eye_height: 1.6,
        }
    }
}

/// The plugin's settings, as a resource.
#[derive(Resource, Clone, Copy, Debug)]
struct XrSettings(SageXrPlugin);

/// The systems of [`SageXrPlugin`], in `Update` before [`SageSystems::Gather`], in this order.
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SageXrSystems {
    /// The reference space is chosen (once a session has its primary space).
    Space,
    /// Which XR trackers are sampled this frame.
    Validity,
    /// A `LOCAL` space's floor is placed; recenters become [`TrackingOriginMoved`].
    Origin,
}

impl Plugin for SageXrPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(XrSettings(*self))
            .add_message::<XrRecenter>()
            .add_message::<TrackingOriginMoved>()
            .register_type::<SageXrSpace>()
            .configure_sets(
                Update,
                (
                    SageXrSystems::Space,
                    SageXrSystems::Validity,
                    SageXrSystems::Origin,
                )
                    .chain()
                    .before(SageSystems::Gather),
            )
            .add_systems(Update, choose_space.in_set(SageXrSystems::Space))
            .add_systems(Update, sample_valid_poses.in_set(SageXrSystems::Validity))
            .add_systems(
                Update,
                (place_local_floor, recenter_avatars).in_set(SageXrSystems::Origin),
            );
        // the runtime's events exist only with an OpenXR instance
        app.add_oxr_event_handler(reference_space_change);
    }
}

/// Asks the OpenXR instance for `XR_EXT_local_floor` (needed for `LOCAL_FLOOR` before OpenXR
/// 1.1; a runtime without it is not asked: the XR plugins intersect the request with what the
/// runtime has). Use on the `exts` of `bevy_mod_openxr`'s `OxrInitPlugin`.
pub fn request_local_floor(mut exts: OxrExtensions) -> OxrExtensions {
    exts.ext_local_floor = true;
    exts
}

/// The head tracker's space: OpenXR's `VIEW` space (between the eyes, looking along −Z), which
/// the XR plugins locate every frame with its validity flags. Spawn it with a head
/// [`Tracker`] of kind `PoseKind::Device` (the view → head-joint offset then applies).
pub fn xr_head_space(session: &OxrSession) -> openxr::Result<XrSpace> {
    session
        .create_reference_space(openxr::ReferenceSpaceType::VIEW, Isometry3d::IDENTITY)
        .map(|s| s.0)
}

fn choose_space(
    mut commands: Commands,
    session: Option<Res<OxrSession>>,
    primary: Option<Res<XrPrimaryReferenceSpace>>,
    chosen: Option<Res<SageXrSpace>>,
) {
    let (Some(session), Some(primary)) = (session, primary) else {
        return;
    };
    if chosen.is_some() {
        return;
    }
    let available: Vec<ReferenceSpaceKind> = match session.enumerate_reference_spaces() {
        Ok(v) => v
            .into_iter()
            .filter_map(ReferenceSpaceKind::from_openxr)
            .collect(),
        Err(e) => {
            warn!("sage: OpenXR reference spaces not enumerated ({e}); keeping the primary one");
            commands.insert_resource(SageXrSpace::new(ReferenceSpaceKind::Stage));
            return;
        }
    };
    let Some(kind) = ReferenceSpaceKind::choose(&available) else {
        warn!(
            "sage: the runtime offers none of LOCAL_FLOOR, STAGE, LOCAL; keeping the primary space"
        );
        commands.insert_resource(SageXrSpace::new(ReferenceSpaceKind::Stage));
        return;
    };
    match session.create_reference_space(kind.openxr(), Isometry3d::IDENTITY) {
        Ok(space) => {
            let old = primary.0.0;
            commands.insert_resource(XrPrimaryReferenceSpace(space));
            let _ = session.destroy_space(old);
            commands.insert_resource(SageXrSpace::new(kind));
            info!(
                "sage: OpenXR reference space {kind:?} (offered: {available:?}){}",
                if kind.floor_at_origin() {
                    ""
                } else {
                    "; the floor is placed from the player's eye height"
                }
            );
        }
        Err(e) => {
            warn!(
                "sage: could not create the {kind:?} reference space ({e}); keeping the primary one"
            );
            commands.insert_resource(SageXrSpace::new(ReferenceSpaceKind::Stage));
        }
    }
}

/// Whether an XR tracker's pose is usable this frame.
fn pose_valid(
    role: TrackerRole,
    raw: Option<&OxrSpaceLocationFlags>,
    flags: &XrSpaceLocationFlags,
) -> bool {
    match (role, raw) {
        // the head: located at all (a runtime that only estimates it still gives a pose)
        (TrackerRole::Head, Some(r)) => r.pos_valid() && r.rot_valid(),
        // a hand: tracked (a controller out of view holds a stale, "valid" pose)
        _ => flags.position_tracked && flags.rotation_tracked,
    }
}

fn sample_valid_poses(
    state: Option<Res<XrState>>,
    mut q: Query<(
        &mut Tracker,
        &XrSpaceLocationFlags,
        Option<&OxrSpaceLocationFlags>,
    )>,
) {
    let running = state.is_some_and(|s| *s == XrState::Running);
    for (mut t, flags, raw) in &mut q {
        let source = if running && pose_valid(t.role, raw, flags) {
            TrackerSource::Transform
        } else {
            TrackerSource::Samples
        };
        if t.source != source {
            t.source = source;
        }
    }
}

/// XR trackers' poses relative to the tracking root.
type XrTrackerPoses<'w, 's> =
    Query<'w, 's, (&'static Tracker, &'static Transform), (With<XrSpace>, Without<XrTrackingRoot>)>;

fn place_local_floor(
    settings: Res<XrSettings>,
    space: Option<ResMut<SageXrSpace>>,
    heads: XrTrackerPoses,
    avatars: Query<&SageAvatar>,
    mut roots: Query<&mut Transform, With<XrTrackingRoot>>,
) {
    let Some(mut space) = space else { return };
    if space.floor_offset.is_some() {
        return;
    }
    let Some((t, head)) = heads
        .iter()
        .find(|(t, _)| t.role == TrackerRole::Head && t.source == TrackerSource::Transform)
    else {
        return;
    };
    // the eyes above the head joint (the documented view offset, in the view's frame)
    let eyes_above_joint = -TrackerOffset::openxr_view().translation.y;
    let eye_height = match avatars.get(t.avatar).map(|a| a.head_height) {
        Ok(HeadHeight::Given(h)) => h + eyes_above_joint,
        _ => settings.0.local_eye_height,
    };
    let offset = eye_height - head.translation.y;
    for mut r in &mut roots {
        r.translation.y += offset;
    }
    space.floor_offset = Some(offset);
    info!(
        "sage: LOCAL reference space: the tracking root raised {offset:.2} m (eyes at {eye_height:.2} m)"
    );
}

/// The world-frame move (`p ↦ rotation · p + translation`) of the tracked poses when the
/// reference space's origin moves to `pose_in_previous_space` (in the space's frame), under a
/// tracking root at `root`.
pub fn recenter_move(root: &Transform, pose_in_previous_space: &Transform) -> (Quat, Vec3) {
    let r = Transform::from_translation(root.translation).with_rotation(root.rotation);
    let m = r.to_matrix() * pose_in_previous_space.to_matrix().inverse() * r.to_matrix().inverse();
    let (_, rotation, translation) = m.to_scale_rotation_translation();
    (rotation.normalize(), translation)
}

fn recenter_avatars(
    mut recenters: MessageReader<XrRecenter>,
    roots: Query<&Transform, With<XrTrackingRoot>>,
    avatars: Query<Entity, With<SageAvatar>>,
    mut moved: MessageWriter<TrackingOriginMoved>,
) {
    for r in recenters.read() {
        let root = roots.iter().next().copied().unwrap_or_default();
        let (rotation, translation) = recenter_move(&root, &r.pose_in_previous_space);
        for avatar in &avatars {
            moved.write(TrackingOriginMoved {
                avatar,
                rotation,
                translation,
                before: None,
            });
        }
    }
}

fn reference_space_change(
    event: OxrEventIn,
    space: Option<Res<SageXrSpace>>,
    mut out: MessageWriter<XrRecenter>,
) {
    if let openxr::Event::ReferenceSpaceChangePending(e) = *event {
        let kind = ReferenceSpaceKind::from_openxr(e.reference_space_type());
        if space.is_some_and(|s| Some(s.kind) == kind) {
            let p = e.pose_in_previous_space();
            let pose = Transform::from_xyz(p.position.x, p.position.y, p.position.z).with_rotation(
                Quat::from_xyzw(
                    p.orientation.x,
                    p.orientation.y,
                    p.orientation.z,
                    p.orientation.w,
                ),
            );
            info!("sage: the runtime moved the {kind:?} space's origin (a recenter)");
            out.write(XrRecenter {
                pose_in_previous_space: pose,
            });
        }
    }
}
