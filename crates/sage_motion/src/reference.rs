//! The reference pose a retarget aligns the source rig to SMPL from.
//!
//! [`crate::retarget`] needs one source pose in which it knows what the body is doing, to compute
//! the constant per-joint alignment. The classic choice is the file's rest pose (every rotation
//! zero), which is right only when the rest pose *is* a standing body — CMU's T-pose, an A-pose.
//! Rigs whose bones all lie along their joint's local X axis (Bandai-Namco, many Maya and
//! Blender exports) have a rest pose that is not a body at all: the spine, one leg and one arm
//! point the same way. For those the reference is a frame of the motion itself, chosen as the
//! most "standing" one.
//!
//! [`Reference::Auto`] (the default) checks the rest pose first ([`rest_problems`]): the legs
//! must point down from the hips (within 45°) and the arms must not point up, relative to the
//! pelvis → head direction, and the hips must be apart. If it passes, the rest pose is used (so
//! every rig that worked before retargets exactly as before). Otherwise the vertical axis is
//! the source axis nearest to the mean pelvis → head direction over the clip, and the frame
//! with the best [`standing_score`] is used: trunk along the vertical, legs straight down, arms
//! hanging. The constant alignment then assumes that in that frame the body faces where its
//! hips say (forward = left × up), and that each limb's twist is the smallest swing from the
//! SMPL T-pose (arms hanging with the palms towards the thighs, knees and feet forward) — what
//! a person standing relaxed does. The retarget report's hinge check
//! ([`crate::retarget::measure_quality`]) measures whether the knees and elbows then bend about
//! SMPL's hinge axes, which is what a wrong twist would break.
//!
//! A quirks row or a map file can name the reference instead: `reference = "rest"`,
//! `reference = "auto"` or `reference = 12` (a frame index of the file, counted before any
//! dropped frames).

use crate::bvh::Bvh;
use crate::skeleton_map::SkeletonMap;
use glam::Vec3;
use serde::{Deserialize, Serialize};

/// Which source pose the retarget aligns from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "ReferenceSpec", into = "ReferenceSpec")]
pub enum Reference {
    /// The rest pose if it is a standing body, else the most standing frame of the motion.
    #[default]
    Auto,
    /// The file's rest pose (all rotations zero), whatever it looks like.
    Rest,
    /// This frame of the file (0-based, before any dropped frames).
    Frame(usize),
}

/// How a reference is written in TOML / JSON: `"auto"`, `"rest"` or a frame number.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ReferenceSpec {
    /// `"auto"` or `"rest"`.
    Name(String),
    /// A frame index.
    Frame(usize),
}

impl TryFrom<ReferenceSpec> for Reference {
    type Error = String;
    fn try_from(s: ReferenceSpec) -> Result<Self, String> {
        match s {
            ReferenceSpec::Frame(f) => Ok(Reference::Frame(f)),
            ReferenceSpec::Name(n) => match n.as_str() {
                "auto" => Ok(Reference::Auto),
                "rest" => Ok(Reference::Rest),
                other => Err(format!(
                    "reference `{other}`: expected \"auto\", \"rest\" or a frame number"
                )),
            },
        }
    }
}

impl From<Reference> for ReferenceSpec {
    fn from(r: Reference) -> Self {
        match r {
            Reference::Auto => ReferenceSpec::Name("auto".into()),
            Reference::Rest => ReferenceSpec::Name("rest".into()),
            Reference::Frame(f) => ReferenceSpec::Frame(f),
        }
    }
}

/// The reference a retarget ended up using, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct ChosenReference {
    /// `None`: the rest pose; `Some(f)`: frame `f` of the file.
    pub frame: Option<usize>,
    /// Why (shown by `sage data prepare` and the retarget report).
    pub why: String,
}

impl std::fmt::Display for ChosenReference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.frame {
            None => write!(f, "rest pose"),
            Some(k) => write!(f, "frame {k}"),
        }?;
        if !self.why.is_empty() {
            write!(f, " ({})", self.why)?;
        }
        Ok(())
    }
}

/// Joint positions a pose check needs, by SMPL joint.
struct Body {
    pelvis: Vec3,
    head: Vec3,
    hips: [Vec3; 2],
    knees: [Vec3; 2],
    ankles: [Vec3; 2],
    shoulders: [Vec3; 2],
    elbows: [Vec3; 2],
    wrists: [Vec3; 2],
}

impl Body {
    fn new(map: &SkeletonMap, p: &[Vec3]) -> Body {
        let at = |j: usize| p[map.source[j].expect("required joint checked")];
        Body {
            pelvis: at(0),
            head: at(15),
            hips: [at(1), at(2)],
            knees: [at(4), at(5)],
            ankles: [at(7), at(8)],
            shoulders: [at(16), at(17)],
            elbows: [at(18), at(19)],
            wrists: [at(20), at(21)],
        }
    }

    /// Per side, `-(end - start)·up / chain length`: 1 when the chain hangs straight down.
    fn hang(a: [Vec3; 2], b: [Vec3; 2], c: [Vec3; 2], up: Vec3) -> [f32; 2] {
        [0, 1].map(|s| {
            let len = (b[s] - a[s]).length() + (c[s] - b[s]).length();
            if len <= 1e-9 {
                0.0
            } else {
                -(c[s] - a[s]).dot(up) / len
            }
        })
    }
}

const SIDES: [&str; 2] = ["left", "right"];

/// Why the pose `p` (source joint positions) is not a standing body, judged against its own
/// pelvis → head direction; empty if it is.
pub fn rest_problems(map: &SkeletonMap, p: &[Vec3]) -> Vec<String> {
    let b = Body::new(map, p);
    let Some(up) = (b.head - b.pelvis).try_normalize() else {
        return vec!["the head is at the pelvis".into()];
    };
    let mut why = Vec::new();
    let legs = Body::hang(b.hips, b.knees, b.ankles, up);
    for s in 0..2 {
        if legs[s] < std::f32::consts::FRAC_1_SQRT_2 {
            why.push(format!(
                "the {} leg does not point down from the hip",
                SIDES[s]
            ));
        }
    }
    let arms = Body::hang(b.shoulders, b.elbows, b.wrists, up);
    for s in 0..2 {
        if arms[s] < -std::f32::consts::FRAC_1_SQRT_2 {
            why.push(format!("the {} arm points up", SIDES[s]));
        }
    }
    let across = b.hips[0] - b.hips[1];
    let leg = (b.knees[0] - b.hips[0]).length() + (b.ankles[0] - b.knees[0]).length();
    if (across - across.dot(up) * up).length() < 0.02 * leg {
        why.push("the hips are not apart".into());
    }
    why
}

/// How much the pose `p` looks like a person standing relaxed with `up` the vertical: trunk
/// along `up` (cosine), plus legs hanging straight (mean of [-1, 1]), plus half of arms hanging.
/// At most 2.5.
pub fn standing_score(map: &SkeletonMap, p: &[Vec3], up: Vec3) -> f32 {
    let b = Body::new(map, p);
    let trunk = (b.head - b.pelvis)
        .try_normalize()
        .map_or(-1.0, |d| d.dot(up));
    let legs = Body::hang(b.hips, b.knees, b.ankles, up);
    let arms = Body::hang(b.shoulders, b.elbows, b.wrists, up);
    trunk + 0.5 * (legs[0] + legs[1]) + 0.25 * (arms[0] + arms[1])
}

/// The source axis (±X, ±Y, ±Z) nearest to `d`.
pub fn nearest_axis(d: Vec3) -> Vec3 {
    [Vec3::X, Vec3::Y, Vec3::Z, -Vec3::X, -Vec3::Y, -Vec3::Z]
        .into_iter()
        .max_by(|a, b| a.dot(d).total_cmp(&b.dot(d)))
        .expect("six axes")
}

/// Least [`standing_score`] a frame needs to serve as the reference (trunk and legs within
/// about 25° of vertical, arms anywhere).
pub const MIN_STANDING_SCORE: f32 = 1.3;

/// Chooses the reference pose of `bvh` under `map`. Errors say why nothing fits.
pub fn choose_reference(
    bvh: &Bvh,
    map: &SkeletonMap,
    want: Reference,
) -> Result<ChosenReference, String> {
    match want {
        Reference::Rest => {
            return Ok(ChosenReference {
                frame: None,
                why: "as asked".into(),
            });
        }
        Reference::Frame(f) => {
            if f >= bvh.num_frames {
                return Err(format!(
                    "reference frame {f} is past the file's {} frames",
                    bvh.num_frames
                ));
            }
            return Ok(ChosenReference {
                frame: Some(f),
                why: "as asked".into(),
            });
        }
        Reference::Auto => {}
    }
    let (_, rest) = bvh.global_pose(None);
    let problems = rest_problems(map, &rest);
    if problems.is_empty() {
        return Ok(ChosenReference {
            frame: None,
            why: String::new(),
        });
    }
    if bvh.num_frames == 0 {
        return Err(format!(
            "the rest pose is not a standing body ({}) and there are no frames",
            problems.join(", ")
        ));
    }
    // At most ~600 candidate frames.
    let stride = bvh.num_frames.div_ceil(600).max(1);
    let poses: Vec<(usize, Vec<Vec3>)> = (0..bvh.num_frames)
        .step_by(stride)
        .map(|f| (f, bvh.global_pose(Some(f)).1))
        .collect();
    let mean_up: Vec3 = poses
        .iter()
        .filter_map(|(_, p)| {
            let b = Body::new(map, p);
            (b.head - b.pelvis).try_normalize()
        })
        .sum();
    let up = nearest_axis(mean_up);
    let (best, score) = poses
        .iter()
        .map(|(f, p)| (*f, standing_score(map, p, up)))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .expect("at least one frame");
    if score < MIN_STANDING_SCORE {
        return Err(format!(
            "the rest pose is not a standing body ({}) and no frame stands either (best: frame {best}, score {score:.2} < {MIN_STANDING_SCORE}); name a reference frame in the quirks table or map file",
            problems.join(", ")
        ));
    }
    Ok(ChosenReference {
        frame: Some(best),
        why: format!(
            "the rest pose is not a standing body: {}; most standing frame, score {score:.2} of 2.5",
            problems.join(", ")
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse() {
        #[derive(Deserialize)]
        struct T {
            r: Reference,
        }
        let r = |s: &str| toml::from_str::<T>(s).map(|t| t.r);
        assert_eq!(r("r = \"rest\"").unwrap(), Reference::Rest);
        assert_eq!(r("r = \"auto\"").unwrap(), Reference::Auto);
        assert_eq!(r("r = 12").unwrap(), Reference::Frame(12));
        assert!(
            r("r = \"tpose\"")
                .unwrap_err()
                .to_string()
                .contains("expected")
        );
    }

    #[test]
    fn nearest_axes() {
        assert_eq!(nearest_axis(Vec3::new(0.1, 0.9, -0.2)), Vec3::Y);
        assert_eq!(nearest_axis(Vec3::new(-0.9, 0.1, 0.0)), -Vec3::X);
    }
}
