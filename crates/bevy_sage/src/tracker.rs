//! Tracker input: the [`Tracker`] component, pose kinds and offsets, and the timestamped sample
//! history the model resamples at its own rate.

use bevy::prelude::*;
use sage_body::Joint;
pub use sage_motion::recording::PoseKind;
use std::collections::VecDeque;

/// Which of the three tracked poses an entity gives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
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
#[derive(Clone, Copy, Debug, PartialEq)]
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

impl TrackerOffset {
    /// No offset: the pose is already the joint's frame (recordings made from mocap).
    pub const IDENTITY: Self = Self {
        translation: Vec3::ZERO,
        rotation: Quat::IDENTITY,
    };

    /// Default OpenXR view → SMPL head joint. The view looks along its −Z with +Y up; the SMPL
    /// head joint's frame (identity in a standing rest pose, Bevy frame) faces +Z, so the frames
    /// differ by a half turn about Y. The head joint sits about 7 cm below and 9 cm behind the
    /// point between the eyes. Override per user or headset if needed.
    pub fn openxr_view() -> Self {
        Self {
            translation: Vec3::new(0.0, -0.07, 0.09),
            rotation: Quat::from_rotation_y(std::f32::consts::PI),
        }
    }

    /// Default OpenXR grip → SMPL wrist joint for `role`'s hand (identity for the head).
    ///
    /// The grip pose's −Z runs along the controller's handle, its ±X is the palm normal (for a
    /// hand holding the controller, the left palm faces +X and the right palm −X), +Y points up
    /// the handle, its origin is the centre of the closed fist. The SMPL wrist at rest (T-pose)
    /// has the left forearm along +X, the right along −X, palms down (−Y) and thumbs forward
    /// (+Z). So the left wrist's axes in the grip frame are X = −Z, Y = −X, Z = +Y; the right
    /// wrist's X = +Z, Y = +X, Z = +Y. The wrist sits about 8 cm behind the fist's centre.
    pub fn openxr_grip(role: TrackerRole) -> Self {
        let (x, y, z) = match role {
            TrackerRole::Head => return Self::IDENTITY,
            TrackerRole::LeftHand => (Vec3::NEG_Z, Vec3::NEG_X, Vec3::Y),
            TrackerRole::RightHand => (Vec3::Z, Vec3::X, Vec3::Y),
        };
        Self {
            translation: Vec3::new(0.0, 0.0, 0.08),
            rotation: Quat::from_mat3(&Mat3::from_cols(x, y, z)),
        }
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

/// Where a tracker's samples come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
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
#[derive(Component, Clone, Debug)]
#[require(TrackerSamples)]
pub struct Tracker {
    /// Which pose this is.
    pub role: TrackerRole,
    /// The avatar entity (with [`crate::SageAvatar`]) it feeds.
    pub avatar: Entity,
    /// Joint or device pose.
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
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerSample {
    /// Seconds on the app's virtual clock (`Time<Virtual>::elapsed_secs_f64`).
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
#[derive(Component, Clone, Debug, Default)]
pub struct TrackerSamples {
    samples: VecDeque<TrackerSample>,
    /// Since when the pose has not changed at all (a frozen tracker repeats its last pose).
    unchanged_since: Option<f64>,
    /// Samples refused so far (non-finite or out of order).
    pub rejected: u64,
}

impl TrackerSamples {
    /// How many seconds of samples are kept behind the newest one.
    pub const KEEP_SECONDS: f64 = 1.0;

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
