//! The sanity check every import result goes through: a clip that fails is reported as failed,
//! with the reasons, never as "ok".
//!
//! A retarget that misread the source rig (a rest pose that is not an upright T-pose, a wrong
//! map, wrong axes) gives a body lying on the floor, upside down, folded or far from the floor,
//! however clean the numbers look. On the SMPL mean skeleton, model frame (Z up):
//!
//! | check | fails when |
//! |---|---|
//! | head above the pelvis | the head joint is at least 15 cm above the pelvis on fewer than 80 % of frames (standing it is 60 cm above) |
//! | upright | the trunk (pelvis → neck) leans more than 60° from vertical for more than 2 s in a row (lying), or more than 120° (upside down), unless the quirks table marks the clip `allow_lying` |
//! | standing height | the 90th percentile of the head's height above the clip's floor is outside 1.0–2.3 m (the mean skeleton stands 1.58 m) |
//! | feet near the floor | the clip's floor (2nd percentile of the lower toe height) is more than 0.5 m from the model frame's floor (z = 0) |
//!
//! Limb lengths are the mean skeleton's by construction after a retarget, so
//! [`check_source`] checks the *source's* proportions at the retarget's reference pose instead,
//! scaled by its leg length (which a wrong map, e.g. a knee and an ankle swapped, gives away):
//!
//! | check | fails when |
//! |---|---|
//! | limb lengths | a thigh, shin, upper arm or forearm, scaled to SMPL leg length, is outside 0.45–1.8× the SMPL mean bone (CMU MotionBuilder forearms are 0.51–0.69×: the range is wide, the symmetry check below is what catches a swapped map) |
//! | symmetry | a left limb bone is more than 20 % longer or shorter than the right one |
//! | trunk | the pelvis → head distance, scaled, is outside 0.6–1.6× SMPL's |
//!
//! [`check_import`] runs both.

use crate::bvh::Bvh;
use crate::clip::Clip;
use crate::retarget::Retargeter;
use sage_body::skeleton::JOINT_NAMES;
use sage_body::{Joint, NUM_JOINTS, Skeleton, forward_kinematics};

/// Thresholds of [`check_clip`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SanityLimits {
    /// Least share of frames with the head above the pelvis.
    pub head_above_pelvis: f32,
    /// Trunk lean from vertical (degrees) that counts as lying.
    pub lying_degrees: f32,
    /// Trunk lean (degrees) that counts as upside down.
    pub upside_down_degrees: f32,
    /// Longest run of lying frames allowed, seconds.
    pub max_lying_seconds: f32,
    /// Range of the 90th-percentile head height above the floor, metres.
    pub standing_height: (f32, f32),
    /// Largest distance of the clip's floor from z = 0, metres.
    pub max_floor_offset: f32,
    /// Range of a source limb bone's scaled length over the SMPL mean bone's.
    pub limb_ratio: (f32, f32),
    /// Largest relative left/right difference of a source limb bone.
    pub max_asymmetry: f32,
    /// Range of the source trunk's (pelvis → head) scaled length over SMPL's.
    pub trunk_ratio: (f32, f32),
}

impl Default for SanityLimits {
    fn default() -> Self {
        Self {
            head_above_pelvis: 0.8,
            lying_degrees: 60.0,
            upside_down_degrees: 120.0,
            max_lying_seconds: 2.0,
            standing_height: (1.0, 2.3),
            max_floor_offset: 0.5,
            limb_ratio: (0.45, 1.8),
            max_asymmetry: 0.2,
            trunk_ratio: (0.6, 1.6),
        }
    }
}

fn percentile(mut v: Vec<f32>, p: f32) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f32::total_cmp);
    v[((v.len() - 1) as f32 * p / 100.0).round() as usize]
}

/// Checks an imported clip (see the module docs); `Err` lists every reason it fails.
pub fn check_clip(clip: &Clip, allow_lying: bool, l: &SanityLimits) -> Result<(), Vec<String>> {
    let s = Skeleton::smpl_mean();
    let n = clip.num_frames();
    if n == 0 {
        return Err(vec!["no frames".into()]);
    }
    let p: Vec<[glam::Vec3; NUM_JOINTS]> = clip
        .local_rotations
        .iter()
        .zip(&clip.root_translation)
        .map(|(r, t)| forward_kinematics(&s, r, *t).positions)
        .collect();
    let (head, pelvis, neck) = (
        Joint::Head.index(),
        Joint::Pelvis.index(),
        Joint::Neck.index(),
    );
    let mut why = Vec::new();
    let above = p.iter().filter(|x| x[head].z > x[pelvis].z + 0.15).count() as f32 / n as f32;
    if above < l.head_above_pelvis {
        why.push(format!(
            "the head is 15 cm above the pelvis on only {:.0} % of frames (a lying or upside-down body: was the source's up axis or rest pose read right?)",
            100.0 * above
        ));
    }
    let lean: Vec<f32> = p
        .iter()
        .map(|x| {
            (x[neck] - x[pelvis])
                .try_normalize()
                .map_or(0.0, |d| d.z.clamp(-1.0, 1.0).acos().to_degrees())
        })
        .collect();
    if !allow_lying {
        for (limit, what) in [
            (l.upside_down_degrees, "upside down"),
            (l.lying_degrees, "lying"),
        ] {
            let (mut run, mut longest, mut at) = (0usize, 0usize, 0usize);
            for (t, a) in lean.iter().enumerate() {
                if *a > limit {
                    run += 1;
                    if run > longest {
                        longest = run;
                        at = t + 1 - run;
                    }
                } else {
                    run = 0;
                }
            }
            let secs = longest as f32 / clip.fps;
            if secs > l.max_lying_seconds {
                why.push(format!(
                    "the trunk is {what} (over {limit:.0}° from vertical) for {secs:.1} s from {:.1} s (mark the clip `allow_lying` in the quirks table if it really is)",
                    at as f32 / clip.fps
                ));
                break;
            }
        }
    }
    let floor = crate::metrics::clip_floor(&p, 2.0);
    let height = percentile(p.iter().map(|x| x[head].z - floor).collect(), 90.0);
    if height < l.standing_height.0 || height > l.standing_height.1 {
        why.push(format!(
            "the head stands {height:.2} m above the floor (90th percentile), outside {:.1}–{:.1} m",
            l.standing_height.0, l.standing_height.1
        ));
    }
    if floor.abs() > l.max_floor_offset {
        why.push(format!(
            "the feet are {floor:.2} m from the floor (z = 0): the root translation or the up axis is off"
        ));
    }
    if why.is_empty() { Ok(()) } else { Err(why) }
}

/// The limb bones [`check_source`] measures, as (SMPL joint a, SMPL joint b) and their mirrors.
pub const LIMB_BONES: [((usize, usize), (usize, usize)); 4] = [
    ((1, 4), (2, 5)),
    ((4, 7), (5, 8)),
    ((16, 18), (17, 19)),
    ((18, 20), (19, 21)),
];

/// Checks the source's proportions at the retarget's reference pose (see the module docs).
pub fn check_source(r: &Retargeter, bvh: &Bvh, l: &SanityLimits) -> Result<(), Vec<String>> {
    let (_, p) = r.reference_pose(bvh);
    let smpl = r.target().rest_positions();
    let src = |j: usize| r.map().source[j].map(|s| p[s]);
    let len = |a: usize, b: usize| -> Option<f32> { Some((src(b)? - src(a)?).length() * r.scale) };
    let smpl_len = |a: usize, b: usize| (smpl[b] - smpl[a]).length();
    let bone = |a: usize, b: usize| format!("{}→{}", JOINT_NAMES[a], JOINT_NAMES[b]);
    let mut why = Vec::new();
    for (left, right) in LIMB_BONES {
        let (Some(ll), Some(lr)) = (len(left.0, left.1), len(right.0, right.1)) else {
            continue;
        };
        for ((a, b), x) in [(left, ll), (right, lr)] {
            let ratio = x / smpl_len(a, b);
            if ratio < l.limb_ratio.0 || ratio > l.limb_ratio.1 {
                why.push(format!(
                    "the source's {} is {ratio:.2}× the SMPL bone after scaling to SMPL leg length (plausible: {}–{}×): is the map right?",
                    bone(a, b),
                    l.limb_ratio.0,
                    l.limb_ratio.1
                ));
            }
        }
        let asym = (ll - lr).abs() / ll.max(lr).max(1e-9);
        if asym > l.max_asymmetry {
            why.push(format!(
                "the source's {} and {} differ by {:.0} % (plausible: up to {:.0} %): is the map right?",
                bone(left.0, left.1),
                bone(right.0, right.1),
                100.0 * asym,
                100.0 * l.max_asymmetry
            ));
        }
    }
    if let Some(t) = len(0, 15) {
        let ratio = t / smpl_len(0, 15);
        if ratio < l.trunk_ratio.0 || ratio > l.trunk_ratio.1 {
            why.push(format!(
                "the source's pelvis → head is {ratio:.2}× SMPL's after scaling (plausible: {}–{}×)",
                l.trunk_ratio.0, l.trunk_ratio.1
            ));
        }
    }
    if why.is_empty() { Ok(()) } else { Err(why) }
}

/// [`check_source`] and [`check_clip`] together: every reason an import is implausible.
pub fn check_import(
    clip: &Clip,
    r: &Retargeter,
    bvh: &Bvh,
    allow_lying: bool,
    l: &SanityLimits,
) -> Result<(), Vec<String>> {
    let mut why = check_source(r, bvh, l).err().unwrap_or_default();
    why.extend(check_clip(clip, allow_lying, l).err().unwrap_or_default());
    if why.is_empty() { Ok(()) } else { Err(why) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Quat, Vec3};

    fn standing(n: usize) -> Clip {
        let mut r = [Quat::IDENTITY; NUM_JOINTS];
        r[0] = sage_body::BEVY_TO_MODEL;
        let f = forward_kinematics(&Skeleton::smpl_mean(), &r, Vec3::ZERO);
        let lift = -f.positions[10].z.min(f.positions[11].z);
        Clip {
            name: "t".into(),
            subject: "s".into(),
            source: "test".into(),
            dataset: String::new(),
            fps: 60.0,
            local_rotations: vec![r; n],
            root_translation: vec![Vec3::new(0.0, 0.0, lift); n],
        }
    }

    #[test]
    fn an_upright_clip_passes() {
        assert_eq!(
            check_clip(&standing(300), false, &SanityLimits::default()),
            Ok(())
        );
    }

    #[test]
    fn a_lying_clip_fails_with_reasons_unless_allowed() {
        let mut c = standing(300);
        // lying on its back: the root turned −90° about X (Z up → the body along −Y)
        for (r, t) in c.local_rotations.iter_mut().zip(&mut c.root_translation) {
            r[0] = Quat::from_rotation_x(-std::f32::consts::FRAC_PI_2) * r[0];
            *t = Vec3::new(0.0, 0.0, 0.1);
        }
        let why = check_clip(&c, false, &SanityLimits::default()).unwrap_err();
        let all = why.join(" | ");
        assert!(all.contains("above the pelvis on only"), "{all}");
        assert!(all.contains("lying"), "{all}");
        assert!(all.contains("above the floor"), "{all}");
        // allowed lying still fails the height and head checks: a lying retarget is wrong
        assert!(check_clip(&c, true, &SanityLimits::default()).is_err());
        // upside down
        let mut c = standing(300);
        for r in &mut c.local_rotations {
            r[0] = Quat::from_rotation_x(std::f32::consts::PI) * r[0];
        }
        let all = check_clip(&c, false, &SanityLimits::default())
            .unwrap_err()
            .join(" | ");
        assert!(all.contains("upside down"), "{all}");
    }

    #[test]
    fn a_floating_clip_fails() {
        let mut c = standing(100);
        for t in &mut c.root_translation {
            t.z += 3.0;
        }
        let all = check_clip(&c, false, &SanityLimits::default())
            .unwrap_err()
            .join(" | ");
        assert!(all.contains("from the floor"), "{all}");
    }
}
