//! Tracker input: the [`Tracker`] component, pose kinds and offsets, and the timestamped sample
//! history the model resamples at its own rate.

use bevy::prelude::*;
use sage_body::Joint;
pub use sage_motion::recording::PoseKind;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Which of the three tracked poses an entity gives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Reflect, Serialize, Deserialize)]
#[reflect(Debug, PartialEq, Hash, Clone)]
pub enum TrackerRole {
    /// The head (an OpenXR view, or the SMPL head joint 15).
    Head,
    /// The left hand (an OpenXR left grip, or the SMPL left wrist 20).
    LeftHand,
    /// The right hand (an OpenXR right grip, or the SMPL right wrist 21).
    RightHand,
}

impl TrackerRole {
    /// The roles in the model's tracker order.
    pub const ALL: [TrackerRole; 3] = [Self::Head, Self::LeftHand, Self::RightHand];

    /// Position in the model's tracker order (head 0, left 1, right 2).
    pub fn index(self) -> usize {
        match self {
            Self::Head => 0,
            Self::LeftHand => 1,
            Self::RightHand => 2,
        }
    }

    /// The SMPL joint the role stands for.
    pub fn joint(self) -> Joint {
        match self {
            Self::Head => Joint::Head,
            Self::LeftHand => Joint::LeftWrist,
            Self::RightHand => Joint::RightWrist,
        }
    }
}

/// Maps a tracked pose to its SMPL joint's frame: `joint = pose * offset`, i.e. the offset is
/// expressed in the tracked pose's own frame.
///
/// `Serialize`/`Deserialize`, so a per-user or per-headset calibration can be stored.
#[derive(Clone, Copy, Debug, PartialEq, Reflect, Serialize, Deserialize)]
#[reflect(Debug, PartialEq, Default, Clone)]
pub struct TrackerOffset {
    /// Joint origin in the tracked frame (metres).
    pub translation: Vec3,
    /// Joint orientation relative to the tracked frame.
    pub rotation: Quat,
}

impl Default for TrackerOffset {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// A recording's or a calibration file's offset pose (position = translation) as an offset.
impl From<sage_motion::recording::Pose> for TrackerOffset {
    fn from(p: sage_motion::recording::Pose) -> Self {
        Self {
            translation: p.position,
            rotation: p.rotation,
        }
    }
}

impl TrackerOffset {
    /// No offset: the pose is already the joint's frame (recordings made from mocap).
    pub const IDENTITY: Self = Self {
        translation: Vec3::ZERO,
        rotation: Quat::IDENTITY,
    };

    /// Default OpenXR view → SMPL head joint: a half turn about Y (the view looks along −Z,
    /// the head joint faces +Z), the joint about 7 cm below and 9 cm behind the point between
    /// the eyes ([`sage_motion::recording::openxr_offset`] documents the frames). Override per
    /// user or headset if needed.
    pub fn openxr_view() -> Self {
        sage_motion::recording::openxr_offset(0).into()
    }

    /// Default OpenXR grip → SMPL wrist joint for `role`'s hand (identity for the head). The
    /// grip space (OpenXR `…/input/grip/pose`, same as
    /// WebXR's `gripSpace`) has its origin at the centre of the fist, the fingers along −Y; the
    /// wrist joint sits about 8 cm behind it. The axes are in
    /// [`sage_motion::recording::openxr_offset`].
    pub fn openxr_grip(role: TrackerRole) -> Self {
        if role == TrackerRole::Head {
            return Self::IDENTITY;
        }
        sage_motion::recording::openxr_offset(role.index()).into()
    }

    /// The documented default for a pose kind and role: identity for joint poses, the OpenXR
    /// view/grip offsets for device poses.
    pub fn default_for(kind: PoseKind, role: TrackerRole) -> Self {
        match (kind, role) {
            (PoseKind::Joint, _) => Self::IDENTITY,
            (PoseKind::Device, TrackerRole::Head) => Self::openxr_view(),
            (PoseKind::Device, r) => Self::openxr_grip(r),
        }
    }

    /// The joint pose of a tracked pose.
    pub fn apply(&self, position: Vec3, rotation: Quat) -> (Vec3, Quat) {
        (
            position + rotation * self.translation,
            (rotation * self.rotation).normalize(),
        )
    }
}

/// The OpenXR view pose from the two eye views (as bevy_mod_openxr's eye cameras give them): the
/// midpoint of the eyes, oriented halfway between them.
pub fn head_from_eyes(left: &Transform, right: &Transform) -> Transform {
    Transform {
        translation: left.translation.lerp(right.translation, 0.5),
        rotation: left.rotation.slerp(right.rotation, 0.5).normalize(),
        scale: Vec3::ONE,
    }
}

/// Where a tracker's samples come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Reflect, Serialize, Deserialize)]
#[reflect(Debug, PartialEq, Default, Clone)]
pub enum TrackerSource {
    /// The entity's up-to-date `GlobalTransform`, sampled every frame at the frame's time (an XR
    /// space, a simulated controller, anything you move).
    #[default]
    Transform,
    /// Timestamped samples pushed into [`TrackerSamples`] by their producer (a recording player,
    /// a network stream, an XR runtime's predicted times). The plugin does not sample the
    /// transform.
    Samples,
}

/// A tracked pose feeding one avatar. Put it on any entity whose pose is the tracked pose.
#[derive(Component, Clone, Debug, Reflect)]
#[reflect(Component, Debug, Clone)]
#[require(TrackerSamples)]
pub struct Tracker {
    /// Which pose this is.
    pub role: TrackerRole,
    /// The avatar entity (with [`crate::SageAvatar`]) it feeds.
    pub avatar: Entity,
    /// Joint or device pose.
    #[reflect(remote = crate::reflect::PoseKindReflect)]
    pub kind: PoseKind,
    /// Tracked pose → joint frame.
    pub offset: TrackerOffset,
    /// Where its samples come from.
    pub source: TrackerSource,
}

impl Tracker {
    /// A joint-pose tracker (identity offset) sampled from its transform.
    pub fn new(role: TrackerRole, avatar: Entity) -> Self {
        Self {
            role,
            avatar,
            kind: PoseKind::Joint,
            offset: TrackerOffset::IDENTITY,
            source: TrackerSource::Transform,
        }
    }

    /// Sets the pose kind and its documented default offset.
    pub fn with_kind(mut self, kind: PoseKind) -> Self {
        self.kind = kind;
        self.offset = TrackerOffset::default_for(kind, self.role);
        self
    }

    /// Overrides the offset.
    pub fn with_offset(mut self, offset: TrackerOffset) -> Self {
        self.offset = offset;
        self
    }

    /// Takes pushed, timestamped samples instead of sampling the transform.
    pub fn with_source(mut self, source: TrackerSource) -> Self {
        self.source = source;
        self
    }
}

/// One timestamped tracked pose (Bevy world frame, before the tracker's offset).
#[derive(Clone, Copy, Debug, PartialEq, Reflect, Serialize, Deserialize)]
#[reflect(Debug, PartialEq, Clone)]
pub struct TrackerSample {
    /// Seconds on the plugin's clock ([`crate::SageTime::now`]; `Time<Real>` by default).
    pub time: f64,
    /// Position, metres.
    pub position: Vec3,
    /// Orientation.
    pub rotation: Quat,
}

/// Why a sample was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SampleRejected {
    /// A non-finite position or rotation, or a zero quaternion.
    NonFinite,
    /// Not later than the newest sample.
    NotIncreasing,
}

/// The recent samples of one tracker, resampled by the model at its own rate.
#[derive(Component, Clone, Debug, Default, Reflect)]
#[reflect(Component, Debug, Default, Clone)]
pub struct TrackerSamples {
    samples: VecDeque<TrackerSample>,
    /// Since when the pose has not changed at all (a frozen tracker repeats its last pose).
    #[reflect(ignore)]
    unchanged_since: Option<f64>,
    /// Samples refused so far (non-finite or out of order).
    pub rejected: u64,
}

impl TrackerSamples {
    /// How many seconds of samples are kept behind the newest one.
    pub const KEEP_SECONDS: f64 = 1.0;

    /// The tracking origin moved: every held sample (older than `before`, if given) becomes `(rotation · p + translation,
    /// rotation · q)`, so resampling across the move stays continuous.
    pub fn move_origin(&mut self, rotation: Quat, translation: Vec3, before: Option<f64>) {
        for s in self
            .samples
            .iter_mut()
            .filter(|s| before.is_none_or(|b| s.time < b))
        {
            s.position = rotation * s.position + translation;
            s.rotation = (rotation * s.rotation).normalize();
        }
    }

    /// Adds a sample. Non-finite poses and out-of-order times are refused (and counted) so that
    /// bad input never reaches the model; everything already held is kept.
    pub fn push(&mut self, sample: TrackerSample) -> Result<(), SampleRejected> {
        let q = sample.rotation;
        if !sample.time.is_finite()
            || !sample.position.is_finite()
            || !q.is_finite()
            || q.length_squared() < 1e-12
        {
            self.rejected += 1;
            return Err(SampleRejected::NonFinite);
        }
        let sample = TrackerSample {
            rotation: q.normalize(),
            ..sample
        };
        if let Some(last) = self.samples.back() {
            if sample.time <= last.time {
                self.rejected += 1;
                return Err(SampleRejected::NotIncreasing);
            }
            let same = last.position == sample.position && last.rotation == sample.rotation;
            if !same {
                self.unchanged_since = None;
            } else if self.unchanged_since.is_none() {
                self.unchanged_since = Some(last.time);
            }
        }
        self.samples.push_back(sample);
        while self
            .samples
            .front()
            .is_some_and(|s| s.time < sample.time - Self::KEEP_SECONDS)
            && self.samples.len() > 2
        {
            self.samples.pop_front();
        }
        Ok(())
    }

    /// The newest sample.
    pub fn latest(&self) -> Option<&TrackerSample> {
        self.samples.back()
    }

    /// Seconds the pose has been exactly unchanged at `now` (0 if it is moving).
    pub fn frozen_for(&self, now: f64) -> f64 {
        self.unchanged_since.map_or(0.0, |t| now - t)
    }

    /// Drops (and counts as refused) samples stamped after `limit`: a clock far ahead of the
    /// app's would otherwise block every later sample as out of order.
    pub fn drop_after(&mut self, limit: f64) -> usize {
        let mut n = 0;
        while self.samples.back().is_some_and(|s| s.time > limit) {
            self.samples.pop_back();
            n += 1;
        }
        self.rejected += n as u64;
        n
    }

    /// Forgets every sample.
    pub fn clear(&mut self) {
        self.samples.clear();
        self.unchanged_since = None;
    }

    /// The pose at `time`: linear / spherical interpolation between the samples around it; the
    /// first or last sample outside their span. `None` without samples.
    pub fn sample_at(&self, time: f64) -> Option<(Vec3, Quat)> {
        let first = self.samples.front()?;
        if time <= first.time {
            return Some((first.position, first.rotation));
        }
        let i = self.samples.partition_point(|s| s.time <= time);
        if i >= self.samples.len() {
            let s = self.samples.back()?;
            return Some((s.position, s.rotation));
        }
        let (a, b) = (&self.samples[i - 1], &self.samples[i]);
        let u = ((time - a.time) / (b.time - a.time)) as f32;
        // exact at the samples themselves (no rounding from a zero-weight blend)
        if u <= 0.0 {
            return Some((a.position, a.rotation));
        }
        Some((
            a.position.lerp(b.position, u),
            a.rotation.slerp(b.rotation, u).normalize(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3) -> bool {
        a.distance(b) < 1e-5
    }

    #[test]
    fn view_offset_faces_the_head_joint_where_the_user_looks() {
        // a user looking along −Z (OpenXR's forward), upright
        let (p, q) = TrackerOffset::openxr_view().apply(Vec3::new(0.0, 1.7, 0.0), Quat::IDENTITY);
        // the SMPL head joint faces its own +Z, which must be the view direction, up stays up
        assert!(close(q * Vec3::Z, Vec3::NEG_Z));
        assert!(close(q * Vec3::Y, Vec3::Y));
        // and sits below and behind the eyes
        assert!(p.y < 1.7 && p.z > 0.0);
    }

    /// A hand held forward in front of the body, thumb up, palm facing the body's midline:
    /// the grip space has −Z up (thumb), the palm normal towards the midline.
    fn forward_grip() -> Quat {
        // columns: grip X, Y, Z in world coordinates (world forward is −Z). +X is out of the
        // left palm and out of the back of the right hand: both face world +X here.
        let x = Vec3::X;
        let z = Vec3::NEG_Y; // −Z up along the handle
        let y = z.cross(x);
        Quat::from_mat3(&Mat3::from_cols(x, y, z))
    }

    #[test]
    fn grip_offsets_give_wrists_with_fingers_forward_and_thumbs_up() {
        for role in [TrackerRole::LeftHand, TrackerRole::RightHand] {
            let g = forward_grip();
            let (p, q) = TrackerOffset::openxr_grip(role).apply(Vec3::ZERO, g);
            // SMPL wrist: fingers along +X (left) / −X (right), thumb +Z, palm normal −Y
            let fingers = if role == TrackerRole::LeftHand {
                q * Vec3::X
            } else {
                q * Vec3::NEG_X
            };
            assert!(close(fingers, Vec3::NEG_Z), "{role:?} fingers {fingers}");
            assert!(close(q * Vec3::Z, Vec3::Y), "{role:?} thumb");
            let palm = q * Vec3::NEG_Y;
            let midline = if role == TrackerRole::LeftHand {
                Vec3::X
            } else {
                Vec3::NEG_X
            };
            assert!(close(palm, midline), "{role:?} palm {palm}");
            // the wrist is behind the fist, towards the elbow
            assert!(close(p, Vec3::new(0.0, 0.0, 0.08)), "{role:?} wrist at {p}");
        }
    }

    #[test]
    fn the_view_is_between_the_eyes() {
        let toe_in = 0.02;
        let l = Transform::from_xyz(-0.032, 1.7, 0.0).with_rotation(Quat::from_rotation_y(-toe_in));
        let r = Transform::from_xyz(0.032, 1.7, 0.0).with_rotation(Quat::from_rotation_y(toe_in));
        let v = head_from_eyes(&l, &r);
        assert!(close(v.translation, Vec3::new(0.0, 1.7, 0.0)));
        assert!(v.rotation.angle_between(Quat::IDENTITY) < 1e-6);
    }

    #[test]
    fn joint_poses_need_no_offset() {
        for role in TrackerRole::ALL {
            assert_eq!(
                TrackerOffset::default_for(PoseKind::Joint, role),
                TrackerOffset::IDENTITY
            );
        }
    }

    #[test]
    fn samples_refuse_bad_input_and_keep_the_rest() {
        let mut s = TrackerSamples::default();
        let ok = |t| TrackerSample {
            time: t,
            position: Vec3::new(t as f32, 0.0, 0.0),
            rotation: Quat::IDENTITY,
        };
        s.push(ok(0.0)).unwrap();
        s.push(ok(0.1)).unwrap();
        assert_eq!(s.push(ok(0.1)), Err(SampleRejected::NotIncreasing));
        let mut bad = ok(0.2);
        bad.position.y = f32::NAN;
        assert_eq!(s.push(bad), Err(SampleRejected::NonFinite));
        bad = ok(0.2);
        bad.rotation = Quat::from_xyzw(0.0, 0.0, 0.0, 0.0);
        assert_eq!(s.push(bad), Err(SampleRejected::NonFinite));
        assert_eq!(s.rejected, 3);
        assert_eq!(s.latest().unwrap().time, 0.1);
        let (p, _) = s.sample_at(0.05).unwrap();
        assert!((p.x - 0.05).abs() < 1e-6);
    }
}
