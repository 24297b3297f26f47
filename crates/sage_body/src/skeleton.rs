//! The SMPL-22 body skeleton: joints, parents, rest offsets, body partition and metric joint sets.
//!
//! The numbers come from `smpl22_skeleton.json` (the SMPL mean rest skeleton, as listed in
//! Stanford-TML/EDGE `vis.py`, MIT); they are numeric facts about the mean shape and may ship.
//! Offsets are parent-relative, in metres, in SMPL's own body frame: +Y up, +X toward the body's
//! left, +Z forward. The rest pose is a T-pose with identity local rotations.

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// Number of SMPL body joints the model works with.
pub const NUM_JOINTS: usize = 22;

/// The 22 SMPL body joints, in SMPL order (the discriminant is the joint index).
#[allow(missing_docs)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[repr(u8)]
pub enum Joint {
    Pelvis = 0,
    LeftHip = 1,
    RightHip = 2,
    Spine1 = 3,
    LeftKnee = 4,
    RightKnee = 5,
    Spine2 = 6,
    LeftAnkle = 7,
    RightAnkle = 8,
    Spine3 = 9,
    LeftFoot = 10,
    RightFoot = 11,
    Neck = 12,
    LeftCollar = 13,
    RightCollar = 14,
    Head = 15,
    LeftShoulder = 16,
    RightShoulder = 17,
    LeftElbow = 18,
    RightElbow = 19,
    LeftWrist = 20,
    RightWrist = 21,
}

/// SMPL joint names, indexed by joint (`smpl22_skeleton.json` spelling).
pub const JOINT_NAMES: [&str; NUM_JOINTS] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
];

/// Parent of each joint (`None` for the pelvis, the root).
pub const PARENTS: [Option<usize>; NUM_JOINTS] = [
    None,
    Some(0),
    Some(0),
    Some(0),
    Some(1),
    Some(2),
    Some(3),
    Some(4),
    Some(5),
    Some(6),
    Some(7),
    Some(8),
    Some(9),
    Some(9),
    Some(9),
    Some(12),
    Some(13),
    Some(14),
    Some(16),
    Some(17),
    Some(18),
    Some(19),
];

/// SMPL mean rest offsets (parent-relative, metres, SMPL body frame), joints 0–21, verbatim from
/// the source table.
#[allow(clippy::excessive_precision)]
pub const SMPL_MEAN_OFFSETS: [[f32; 3]; NUM_JOINTS] = [
    [0.0, 0.0, 0.0],
    [0.058_581_35, -0.082_280_04, -0.017_664_08],
    [-0.060_309_73, -0.090_513_32, -0.013_542_54],
    [0.004_439_45, 0.124_403_52, -0.038_385_22],
    [0.043_451_42, -0.386_469_45, 0.008_037],
    [-0.043_256_63, -0.383_687_91, -0.004_843_04],
    [0.004_488_44, 0.137_956_4, 0.026_820_33],
    [-0.014_790_32, -0.426_874_58, -0.037_428],
    [0.019_055_55, -0.420_045_5, -0.034_561_67],
    [-0.002_264_58, 0.056_032_39, 0.002_855_05],
    [0.041_054_36, -0.060_285_81, 0.122_042_43],
    [-0.034_839_87, -0.062_105_66, 0.130_323_29],
    [-0.013_390_2, 0.211_635_53, -0.033_467_58],
    [0.071_702_45, 0.113_999_69, -0.018_898_17],
    [-0.082_953_66, 0.112_472_34, -0.023_707_39],
    [0.010_113_21, 0.088_937_34, 0.050_409_87],
    [0.122_921_41, 0.045_205_09, -0.019_046],
    [-0.113_228_32, 0.046_853_26, -0.008_472_07],
    [0.255_331_9, -0.015_649_02, -0.022_946_49],
    [-0.260_127_48, -0.014_369_28, -0.031_268_73],
    [0.265_709_25, 0.012_698_11, -0.007_374_73],
    [-0.269_108_36, 0.006_793_72, -0.006_026_76],
];

/// Offsets of the SMPL hand joints (22 = left hand, 23 = right hand) from the wrists. Not part of
/// the model's 22 joints; used to give the wrist a bone direction when retargeting.
pub const SMPL_MEAN_HAND_OFFSETS: [[f32; 3]; 2] = [
    [0.086_690_55, -0.010_636_03, -0.015_594_29],
    [-0.088_753_7, -0.008_651_57, -0.010_107_08],
];

/// The joints SAGE's upper-body VQ-VAE and diffusion model own (root included): 14 joints.
pub const UPPER_BODY: [usize; 14] = [0, 3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21];
/// The joints SAGE's lower-body VQ-VAE and diffusion model own (root included): 9 joints.
pub const LOWER_BODY: [usize; 9] = [0, 1, 2, 4, 5, 7, 8, 10, 11];

/// Tracked joints, in the order of the sparse input: head, left wrist, right wrist.
pub const TRACKER_JOINTS: [usize; 3] = [15, 20, 21];

/// Joints of the "Upper PE" metric (AGRoL / SAGE convention: 13 joints, root excluded).
pub const METRIC_UPPER: [usize; 13] = [3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21];
/// Joints of the "Lower PE" metric (AGRoL / SAGE convention: 9 joints, root included).
pub const METRIC_LOWER: [usize; 9] = [0, 1, 2, 4, 5, 7, 8, 10, 11];
/// Joints of the "Hand PE" metric.
pub const METRIC_HAND: [usize; 2] = [20, 21];
/// Joints of the "Root PE" metric.
pub const METRIC_ROOT: [usize; 1] = [0];

/// Left/right partner of every joint (the joint itself on the midline); used for mirroring.
pub const MIRROR: [usize; NUM_JOINTS] = [
    0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20,
];

impl Joint {
    /// All joints in index order.
    pub const ALL: [Joint; NUM_JOINTS] = [
        Joint::Pelvis,
        Joint::LeftHip,
        Joint::RightHip,
        Joint::Spine1,
        Joint::LeftKnee,
        Joint::RightKnee,
        Joint::Spine2,
        Joint::LeftAnkle,
        Joint::RightAnkle,
        Joint::Spine3,
        Joint::LeftFoot,
        Joint::RightFoot,
        Joint::Neck,
        Joint::LeftCollar,
        Joint::RightCollar,
        Joint::Head,
        Joint::LeftShoulder,
        Joint::RightShoulder,
        Joint::LeftElbow,
        Joint::RightElbow,
        Joint::LeftWrist,
        Joint::RightWrist,
    ];

    /// The joint's SMPL index (0–21).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The joint with SMPL index `i`, if `i < 22`.
    pub fn from_index(i: usize) -> Option<Joint> {
        Joint::ALL.get(i).copied()
    }

    /// The SMPL name (`"left_wrist"`, ...).
    pub const fn name(self) -> &'static str {
        JOINT_NAMES[self as usize]
    }

    /// The joint with this SMPL name.
    pub fn from_name(name: &str) -> Option<Joint> {
        JOINT_NAMES
            .iter()
            .position(|n| *n == name)
            .map(|i| Joint::ALL[i])
    }

    /// The parent joint (`None` for the pelvis).
    pub fn parent(self) -> Option<Joint> {
        PARENTS[self as usize].map(|p| Joint::ALL[p])
    }

    /// Children of this joint among the 22.
    pub fn children(self) -> impl Iterator<Item = Joint> {
        Joint::ALL
            .into_iter()
            .filter(move |j| PARENTS[j.index()] == Some(self.index()))
    }
}

/// A skeleton with the SMPL-22 topology and its own rest offsets (another rig's bone lengths).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Skeleton {
    /// Parent-relative rest offsets in the SMPL body frame (metres). `offsets[0]` is ignored by
    /// forward kinematics: the root translation places the pelvis.
    pub offsets: [Vec3; NUM_JOINTS],
}

impl Default for Skeleton {
    fn default() -> Self {
        Self::smpl_mean()
    }
}

impl Skeleton {
    /// The SMPL mean-shape skeleton (zero betas).
    pub fn smpl_mean() -> Self {
        Self {
            offsets: SMPL_MEAN_OFFSETS.map(Vec3::from_array),
        }
    }

    /// A skeleton with these offsets.
    pub fn from_offsets(offsets: [Vec3; NUM_JOINTS]) -> Self {
        Self { offsets }
    }

    /// Rest-pose joint positions relative to the pelvis (SMPL body frame).
    pub fn rest_positions(&self) -> [Vec3; NUM_JOINTS] {
        let mut p = [Vec3::ZERO; NUM_JOINTS];
        for j in 1..NUM_JOINTS {
            p[j] = p[PARENTS[j].expect("non-root joint has a parent")] + self.offsets[j];
        }
        p
    }

    /// Every bone's length (`|offsets[j]|`, 0 for the root).
    pub fn bone_lengths(&self) -> [f32; NUM_JOINTS] {
        let mut l = self.offsets.map(|o| o.length());
        l[0] = 0.0;
        l
    }

    /// Leg length: hip→knee + knee→ankle, averaged over both legs.
    pub fn leg_length(&self) -> f32 {
        let l = self.bone_lengths();
        0.5 * (l[4] + l[7] + l[5] + l[8])
    }

    /// Rest height of the head joint above the lower foot joint (a T-pose "head height").
    pub fn head_height(&self) -> f32 {
        let p = self.rest_positions();
        p[15].y - p[10].y.min(p[11].y)
    }

    /// Uniformly scaled copy.
    pub fn scaled(&self, s: f32) -> Self {
        Self {
            offsets: self.offsets.map(|o| o * s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parents_precede_children() {
        for (j, p) in PARENTS.iter().enumerate().skip(1) {
            assert!(p.unwrap() < j);
        }
    }

    #[test]
    fn names_round_trip() {
        for j in Joint::ALL {
            assert_eq!(Joint::from_name(j.name()), Some(j));
            assert_eq!(Joint::from_index(j.index()), Some(j));
        }
        assert_eq!(Joint::LeftWrist.index(), 20);
        assert_eq!(Joint::Head.parent(), Some(Joint::Neck));
        let spine3: Vec<_> = Joint::Spine3.children().collect();
        assert_eq!(
            spine3,
            vec![Joint::Neck, Joint::LeftCollar, Joint::RightCollar]
        );
    }

    #[test]
    fn partition_covers_body_and_shares_only_root() {
        let mut seen = [0; NUM_JOINTS];
        for &j in UPPER_BODY.iter().chain(LOWER_BODY.iter()) {
            seen[j] += 1;
        }
        assert_eq!(seen[0], 2);
        assert!(seen[1..].iter().all(|&c| c == 1));
    }

    #[test]
    fn mirror_is_an_involution_that_swaps_sides() {
        for j in 0..NUM_JOINTS {
            assert_eq!(MIRROR[MIRROR[j]], j);
            let n = JOINT_NAMES[j];
            let m = JOINT_NAMES[MIRROR[j]];
            assert_eq!(
                n.replace("left", "X")
                    .replace("right", "left")
                    .replace('X', "right"),
                m
            );
        }
    }

    /// The baked table equals the shared JSON (when the checkout has `../shared`).
    #[test]
    fn offsets_match_shared_json_when_present() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../../shared/data/smpl_skeleton/smpl22_skeleton.json"
        );
        let Ok(text) = std::fs::read_to_string(path) else {
            return; // a user's clone has no ../shared; the numbers are baked in
        };
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let offs = v["offsets"].as_array().unwrap();
        for j in 0..NUM_JOINTS {
            for k in 0..3 {
                let want = offs[j][k].as_f64().unwrap() as f32;
                assert!((SMPL_MEAN_OFFSETS[j][k] - want).abs() < 1e-7, "joint {j}");
            }
        }
        for h in 0..2 {
            for k in 0..3 {
                let want = offs[22 + h][k].as_f64().unwrap() as f32;
                assert!((SMPL_MEAN_HAND_OFFSETS[h][k] - want).abs() < 1e-7);
            }
        }
        let parents = v["parents"].as_array().unwrap();
        for j in 0..NUM_JOINTS {
            let want = parents[j].as_i64().unwrap();
            assert_eq!(PARENTS[j].map(|p| p as i64).unwrap_or(-1), want);
        }
    }

    #[test]
    fn mean_skeleton_proportions() {
        let s = Skeleton::smpl_mean();
        assert!((s.leg_length() - 0.8125).abs() < 0.01, "{}", s.leg_length());
        let h = s.head_height();
        assert!((1.5..1.65).contains(&h), "{h}");
    }
}
