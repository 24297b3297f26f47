//! The 54-D sparse tracker features SAGE consumes, exactly as its data preparation builds them.
//!
//! Per tracker (head = joint 15, left wrist = 20, right wrist = 21), 18 values in this order:
//! global rotation 6D (`[c0 | c1]`), rotational velocity 6D of `R(t−1)ᵀ R(t)`, global position (m),
//! linear velocity `p(t) − p(t−1)` in metres **per frame** (not per second). Trackers are
//! concatenated tracker-major — `[head 18 | left 18 | right 18]`, i.e. the model's `(T, 3, 18)` —
//! and the first frame is dropped because it has no velocity: a clip of N frames gives N−1
//! feature frames aligned with frames 1..N−1. Everything is in the model frame (Z up). No
//! canonicalisation or normalisation is applied here (SAGE applies none).

use crate::clip::Clip;
use glam::{Quat, Vec3};
use sage_body::rotation::quat_to_rot6d;
use sage_body::skeleton::TRACKER_JOINTS;
use sage_body::{FkFrame, Skeleton};

/// Values per tracker.
pub const PER_TRACKER: usize = 18;
/// Number of trackers.
pub const NUM_TRACKERS: usize = 3;
/// Values per feature frame.
pub const FEATURE_DIM: usize = PER_TRACKER * NUM_TRACKERS;

/// Global poses of the three trackers in one frame (model frame, SMPL joint frames).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerFrame {
    /// Global rotations: head, left wrist, right wrist.
    pub rotations: [Quat; NUM_TRACKERS],
    /// Global positions (m): head, left wrist, right wrist.
    pub positions: [Vec3; NUM_TRACKERS],
}

impl TrackerFrame {
    /// The tracker joints of one FK frame.
    pub fn from_fk(f: &FkFrame) -> Self {
        Self {
            rotations: TRACKER_JOINTS.map(|j| f.global_rotations[j]),
            positions: TRACKER_JOINTS.map(|j| f.positions[j]),
        }
    }

    /// Whether every value is finite.
    pub fn is_finite(&self) -> bool {
        self.rotations.iter().all(|q| q.is_finite()) && self.positions.iter().all(|p| p.is_finite())
    }
}

/// Tracker poses of every frame of a clip (FK on `skeleton`).
pub fn tracker_frames(clip: &Clip, skeleton: &Skeleton) -> Vec<TrackerFrame> {
    clip.fk(skeleton)
        .iter()
        .map(TrackerFrame::from_fk)
        .collect()
}

/// One feature frame from the previous and the current tracker poses.
pub fn feature_frame(prev: &TrackerFrame, cur: &TrackerFrame) -> [f32; FEATURE_DIM] {
    let mut out = [0.0; FEATURE_DIM];
    for k in 0..NUM_TRACKERS {
        let o = &mut out[k * PER_TRACKER..(k + 1) * PER_TRACKER];
        let r = cur.rotations[k];
        o[0..6].copy_from_slice(&quat_to_rot6d(r));
        o[6..12].copy_from_slice(&quat_to_rot6d(prev.rotations[k].conjugate() * r));
        o[12..15].copy_from_slice(&cur.positions[k].to_array());
        o[15..18].copy_from_slice(&(cur.positions[k] - prev.positions[k]).to_array());
    }
    out
}

/// Moves a feature frame with its tracking origin: every global pose `(R, p)` becomes
/// `(rotation · R, rotation · p + translation)` (model frame). Rotations and positions turn,
/// linear velocities turn, rotational velocities (`R(t−1)ᵀ R(t)`) do not change.
pub fn move_feature_origin(f: &mut [f32; FEATURE_DIM], rotation: Quat, translation: Vec3) {
    for k in 0..NUM_TRACKERS {
        let o = &mut f[k * PER_TRACKER..(k + 1) * PER_TRACKER];
        let v = |o: &[f32], i: usize| Vec3::new(o[i], o[i + 1], o[i + 2]);
        let (c0, c1, p, vel) = (v(o, 0), v(o, 3), v(o, 12), v(o, 15));
        o[0..3].copy_from_slice(&(rotation * c0).to_array());
        o[3..6].copy_from_slice(&(rotation * c1).to_array());
        o[12..15].copy_from_slice(&(rotation * p + translation).to_array());
        o[15..18].copy_from_slice(&(rotation * vel).to_array());
    }
}

impl TrackerFrame {
    /// This frame seen from a moved tracking origin (see [`move_feature_origin`]).
    pub fn moved(&self, rotation: Quat, translation: Vec3) -> Self {
        Self {
            rotations: self.rotations.map(|q| (rotation * q).normalize()),
            positions: self.positions.map(|p| rotation * p + translation),
        }
    }
}

/// Feature frames of a whole sequence, `(N−1) × 54` flat (row-major).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SparseFeatures {
    /// Flat values, `frames × 54`.
    pub data: Vec<f32>,
}

impl SparseFeatures {
    /// From tracker poses (drops the first frame).
    pub fn from_trackers(frames: &[TrackerFrame]) -> Self {
        let mut data = Vec::with_capacity(frames.len().saturating_sub(1) * FEATURE_DIM);
        for w in frames.windows(2) {
            data.extend_from_slice(&feature_frame(&w[0], &w[1]));
        }
        Self { data }
    }

    /// From a clip (FK on `skeleton`, first frame dropped).
    pub fn from_clip(clip: &Clip, skeleton: &Skeleton) -> Self {
        Self::from_trackers(&tracker_frames(clip, skeleton))
    }

    /// Number of feature frames.
    pub fn num_frames(&self) -> usize {
        self.data.len() / FEATURE_DIM
    }

    /// One feature frame.
    pub fn frame(&self, t: usize) -> &[f32] {
        &self.data[t * FEATURE_DIM..(t + 1) * FEATURE_DIM]
    }

    /// The 18 values of tracker `k` (0 head, 1 left, 2 right) in frame `t`.
    pub fn tracker(&self, t: usize, k: usize) -> &[f32] {
        &self.frame(t)[k * PER_TRACKER..(k + 1) * PER_TRACKER]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sage_body::NUM_JOINTS;

    /// A hand-computed 3-frame case.
    #[test]
    fn three_frame_clip_by_hand() {
        // Frame t: root at (0.1 t, 0, 1), root orientation Rz(0.2 t) · Rx(90°), other joints rest.
        let rx = Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
        let clip = Clip {
            name: "hand".into(),
            subject: "x".into(),
            source: "test".into(),
            dataset: String::new(),
            fps: 60.0,
            local_rotations: (0..3)
                .map(|t| {
                    let mut r = [Quat::IDENTITY; NUM_JOINTS];
                    r[0] = Quat::from_rotation_z(0.2 * t as f32) * rx;
                    r
                })
                .collect(),
            root_translation: (0..3)
                .map(|t| Vec3::new(0.1 * t as f32, 0.0, 1.0))
                .collect(),
        };
        let s = Skeleton::smpl_mean();
        let f = SparseFeatures::from_clip(&clip, &s);
        assert_eq!(f.num_frames(), 2);
        let rest = s.rest_positions();
        for t in 1..3usize {
            let g = Quat::from_rotation_z(0.2 * t as f32) * rx;
            let gp = Quat::from_rotation_z(0.2 * (t - 1) as f32) * rx;
            for (k, &j) in TRACKER_JOINTS.iter().enumerate() {
                let v = f.tracker(t - 1, k);
                // rotation 6D: first two columns of Rz(0.2t)·Rx(90°)
                let m = glam::Mat3::from_quat(g);
                let want_rot = [
                    m.x_axis.x, m.x_axis.y, m.x_axis.z, m.y_axis.x, m.y_axis.y, m.y_axis.z,
                ];
                // rotational velocity: R(t-1)^T R(t) = Rx(-90) Rz(0.2) Rx(90) = rotation 0.2 about
                // Rx(-90)·Z = +Y  => columns (cos, 0, -sin), (0, 1, 0)
                let (sn, cs) = 0.2f32.sin_cos();
                let want_vel = [cs, 0.0, -sn, 0.0, 1.0, 0.0];
                let pos = Vec3::new(0.1 * t as f32, 0.0, 1.0) + g * rest[j];
                let prev = Vec3::new(0.1 * (t - 1) as f32, 0.0, 1.0) + gp * rest[j];
                for i in 0..6 {
                    assert!((v[i] - want_rot[i]).abs() < 1e-5, "rot t{t} k{k} i{i}");
                    assert!(
                        (v[6 + i] - want_vel[i]).abs() < 1e-5,
                        "rotvel t{t} k{k} i{i}: {} vs {}",
                        v[6 + i],
                        want_vel[i]
                    );
                }
                for i in 0..3 {
                    assert!((v[12 + i] - pos[i]).abs() < 1e-5, "pos");
                    assert!((v[15 + i] - (pos - prev)[i]).abs() < 1e-5, "vel");
                }
                // the rotation entry also equals the global rotation of the SMPL joint itself
                let g_joint = clip.fk(&s)[t].global_rotations[j];
                assert!(g_joint.abs_diff_eq(g, 1e-5) || g_joint.abs_diff_eq(-g, 1e-5));
            }
        }
        // translation of 0.1 m per frame along x appears in the velocity of all trackers at t=1
        // (rotation adds the rest offset's swing)
        let head_vel_x = f.tracker(0, 0)[15];
        let want = 0.1 + (Quat::from_rotation_z(0.2) * rx * rest[15]).x - (rx * rest[15]).x;
        assert!((head_vel_x - want).abs() < 1e-5);
    }
}
