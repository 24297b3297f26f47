//! Which source joint drives which SMPL joint: built-in conventions with automatic detection, and
//! map files a user writes for anything else.
//!
//! Built-in conventions (tried in this order):
//!
//! | convention | example names | notes |
//! |---|---|---|
//! | `cmu-mb` | `Hips LeftUpLeg LowerBack Spine Spine1 Neck Neck1 LeftArm LeftToeBase` | cgspeed MotionBuilder-friendly CMU, 31 joints |
//! | `cmu-asf` | `hip lfemur ltibia lowerback upperback thorax lowerneck lhumerus lradius lwrist` | raw amc2bvh output with CMU ASF names |
//! | `cmu-daz` | `hip abdomen chest neck lShldr lForeArm lThigh lShin lFoot` | cgspeed Daz-friendly CMU, 43 joints |
//! | `mixamo` | `mixamorig:Hips Spine Spine1 Spine2 LeftUpLeg LeftToeBase` | Mixamo (any `prefix:`) |
//! | `humanoid` | `Hips Spine Chest UpperChest UpperArm_L LowerLeg_R`, VRM `leftUpperArm` | Unity / VRM humanoid bone names, side as `Left…`, `…_L`, `L_…`, `….L` |
//!
//! Names are compared after normalisation: anything up to the last `:` is dropped, case is
//! ignored and `_ . - space` are removed. SMPL joints a convention has no source joint for
//! (e.g. `spine2` for skeletons with two spine joints, `left_foot` for skeletons without toes)
//! are left unmapped; [`crate::retarget`] documents how they are filled.
//!
//! CMU skeletons pivot the lumbar spine (`LowerBack`) and the neck (`Neck`) at the joint below
//! them (zero offset); SMPL's `spine1` and `neck` are the joints that carry those rotations, so
//! they are mapped there, which keeps every SMPL bone rigid with the source segment it follows.
//!
//! A map file (TOML or JSON) names source joints by SMPL joint name:
//!
//! ```toml
//! name = "my-rig"          # optional
//! [joints]
//! pelvis = "Root_Hips"
//! left_hip = "Thigh.L"
//! # ... any SMPL joint name from sage_body::skeleton::JOINT_NAMES
//! ```
//!
//! A top-level `reference = "rest" | "auto" | <frame>` names the retarget's reference pose
//! ([`crate::reference`]); the default `auto` works for T-pose, A-pose and bones-along-X rigs.

use crate::bvh::Bvh;
use sage_body::NUM_JOINTS;
use sage_body::skeleton::JOINT_NAMES;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// SMPL joints every map must provide: pelvis, hips, knees, ankles, head, shoulders, elbows, wrists.
pub const REQUIRED_JOINTS: [usize; 14] = [0, 1, 2, 4, 5, 7, 8, 15, 16, 17, 18, 19, 20, 21];

/// A skeleton map resolved against one source hierarchy.
#[derive(Clone, Debug, PartialEq)]
pub struct SkeletonMap {
    /// Convention or map-file name.
    pub convention: String,
    /// For each SMPL joint, the index of the source joint that drives it.
    pub source: [Option<usize>; NUM_JOINTS],
}

/// A problem with a map.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapError {
    /// No built-in convention matched.
    #[error(
        "no built-in skeleton convention matches this hierarchy (joints: {0}); write a map file"
    )]
    NoConvention(String),
    /// A required SMPL joint is not mapped.
    #[error("map `{0}` leaves required SMPL joint(s) unmapped: {1}")]
    MissingRequired(String, String),
    /// A map names a source joint the hierarchy does not have.
    #[error("map `{0}`: source joint `{1}` (for SMPL `{2}`) is not in the hierarchy")]
    UnknownSource(String, String, String),
    /// A map names an SMPL joint that does not exist.
    #[error("map `{0}`: `{1}` is not an SMPL joint name (expected one of pelvis, left_hip, ...)")]
    UnknownSmpl(String, String),
    /// The map file cannot be read or parsed.
    #[error("map file {0}: {1}")]
    File(String, String),
}

/// Normalised joint name: text after the last `:`, lower case, without `_ . - space`.
pub fn normalize_name(name: &str) -> String {
    let tail = name.rsplit(':').next().unwrap_or(name);
    tail.chars()
        .filter(|c| !matches!(c, '_' | '.' | '-' | ' '))
        .flat_map(char::to_lowercase)
        .collect()
}

/// A built-in convention: per SMPL joint, candidate source names (normalised, first found wins).
struct Convention {
    name: &'static str,
    joints: [&'static [&'static str]; NUM_JOINTS],
    /// Extra names that must exist for the convention to match (disambiguation).
    markers: &'static [&'static str],
}

const CMU_MB: Convention = Convention {
    name: "cmu-mb",
    joints: [
        &["hips"],
        &["leftupleg"],
        &["rightupleg"],
        &["lowerback"],
        &["leftleg"],
        &["rightleg"],
        &["spine"],
        &["leftfoot"],
        &["rightfoot"],
        &["spine1"],
        &["lefttoebase"],
        &["righttoebase"],
        &["neck"],
        &["leftshoulder"],
        &["rightshoulder"],
        &["head"],
        &["leftarm"],
        &["rightarm"],
        &["leftforearm"],
        &["rightforearm"],
        &["lefthand"],
        &["righthand"],
    ],
    markers: &["lhipjoint", "neck1"],
};

const CMU_ASF: Convention = Convention {
    name: "cmu-asf",
    joints: [
        &["hip", "root", "hips"],
        &["lfemur"],
        &["rfemur"],
        &["lowerback"],
        &["ltibia"],
        &["rtibia"],
        &["upperback"],
        &["lfoot"],
        &["rfoot"],
        &["thorax"],
        &["ltoes"],
        &["rtoes"],
        &["lowerneck"],
        &["lclavicle"],
        &["rclavicle"],
        &["head"],
        &["lhumerus"],
        &["rhumerus"],
        &["lradius"],
        &["rradius"],
        &["lwrist"],
        &["rwrist"],
    ],
    markers: &["lowerback", "upperneck"],
};

const CMU_DAZ: Convention = Convention {
    name: "cmu-daz",
    joints: [
        &["hip"],
        &["lthigh"],
        &["rthigh"],
        &["abdomen"],
        &["lshin"],
        &["rshin"],
        &[],
        &["lfoot"],
        &["rfoot"],
        &["chest"],
        &[],
        &[],
        &["neck"],
        &["lcollar"],
        &["rcollar"],
        &["head"],
        &["lshldr"],
        &["rshldr"],
        &["lforearm"],
        &["rforearm"],
        &["lhand"],
        &["rhand"],
    ],
    markers: &[],
};

/// Mixamo joint names (normalised) for each SMPL joint.
pub const MIXAMO_JOINTS: [&[&str]; NUM_JOINTS] = [
    &["hips"],
    &["leftupleg"],
    &["rightupleg"],
    &["spine"],
    &["leftleg"],
    &["rightleg"],
    &["spine1"],
    &["leftfoot"],
    &["rightfoot"],
    &["spine2"],
    &["lefttoebase"],
    &["righttoebase"],
    &["neck"],
    &["leftshoulder"],
    &["rightshoulder"],
    &["head"],
    &["leftarm"],
    &["rightarm"],
    &["leftforearm"],
    &["rightforearm"],
    &["lefthand"],
    &["righthand"],
];

const MIXAMO: Convention = Convention {
    name: "mixamo",
    joints: MIXAMO_JOINTS,
    markers: &[],
};

/// Humanoid (Unity / VRM) parts; sided parts accept `left`/`l` as prefix or suffix.
const HUMANOID_PARTS: [(&str, bool); NUM_JOINTS] = [
    ("hips", false),
    ("upperleg", true),
    ("upperleg", true),
    ("spine", false),
    ("lowerleg", true),
    ("lowerleg", true),
    ("chest", false), // spine2 only when there is also an upper chest
    ("foot", true),
    ("foot", true),
    ("upperchest", false), // else chest
    ("toes", true),
    ("toes", true),
    ("neck", false),
    ("shoulder", true),
    ("shoulder", true),
    ("head", false),
    ("upperarm", true),
    ("upperarm", true),
    ("lowerarm", true),
    ("lowerarm", true),
    ("hand", true),
    ("hand", true),
];

fn find(names: &[String], candidates: &[&str]) -> Option<usize> {
    candidates
        .iter()
        .find_map(|c| names.iter().position(|n| n == c))
}

fn humanoid_candidates(part: &str, left: bool) -> Vec<String> {
    let (long, short) = if left { ("left", "l") } else { ("right", "r") };
    vec![
        format!("{long}{part}"),
        format!("{part}{long}"),
        format!("{short}{part}"),
        format!("{part}{short}"),
    ]
}

fn match_humanoid(names: &[String]) -> [Option<usize>; NUM_JOINTS] {
    let mut out = [None; NUM_JOINTS];
    for (j, (part, sided)) in HUMANOID_PARTS.iter().enumerate() {
        out[j] = if *sided {
            let left = JOINT_NAMES[j].starts_with("left");
            let c = humanoid_candidates(part, left);
            let c: Vec<&str> = c.iter().map(String::as_str).collect();
            find(names, &c)
        } else {
            find(names, &[part])
        };
    }
    // Without an upper chest, "chest" is the top spine joint (spine3) and spine2 stays unmapped.
    if out[9].is_none() {
        out[9] = out[6].take();
    }
    out
}

fn required_ok(m: &[Option<usize>; NUM_JOINTS]) -> bool {
    REQUIRED_JOINTS.iter().all(|&j| m[j].is_some())
}

/// Detects the convention of a hierarchy and resolves the map.
pub fn detect(bvh: &Bvh) -> Result<SkeletonMap, MapError> {
    let names: Vec<String> = bvh.joints.iter().map(|j| normalize_name(&j.name)).collect();
    for conv in [&CMU_MB, &CMU_ASF, &CMU_DAZ, &MIXAMO] {
        if !conv.markers.iter().all(|m| names.iter().any(|n| n == m)) {
            continue;
        }
        let mut source = [None; NUM_JOINTS];
        let mut all = true;
        for (j, cands) in conv.joints.iter().enumerate() {
            if cands.is_empty() {
                continue;
            }
            source[j] = find(&names, cands);
            all &= source[j].is_some();
        }
        if all {
            return Ok(SkeletonMap {
                convention: conv.name.to_string(),
                source,
            });
        }
    }
    let h = match_humanoid(&names);
    if required_ok(&h) {
        return Ok(SkeletonMap {
            convention: "humanoid".to_string(),
            source: h,
        });
    }
    let listed: Vec<&str> = bvh
        .joints
        .iter()
        .take(12)
        .map(|j| j.name.as_str())
        .collect();
    Err(MapError::NoConvention(format!(
        "{}{}",
        listed.join(", "),
        if bvh.joints.len() > 12 { ", ..." } else { "" }
    )))
}

/// A user-written map file: SMPL joint name → source joint name.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MapFile {
    /// Name used in reports.
    #[serde(default)]
    pub name: Option<String>,
    /// SMPL joint name → source joint name (exact, or equal after normalisation).
    pub joints: BTreeMap<String, String>,
    /// The retarget's reference pose for files this map reads (`"auto"`, `"rest"` or a frame
    /// number; see [`crate::reference`]). A quirks row for a file overrides it.
    #[serde(default)]
    pub reference: Option<crate::reference::Reference>,
}

impl MapFile {
    /// Reads a `.toml` or `.json` map file.
    pub fn from_path(path: impl AsRef<Path>) -> Result<MapFile, MapError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| MapError::File(shown.clone(), e.to_string()))?;
        let is_json = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"));
        let mut m: MapFile = if is_json {
            serde_json::from_str(&text).map_err(|e| MapError::File(shown.clone(), e.to_string()))?
        } else {
            toml::from_str(&text).map_err(|e| MapError::File(shown.clone(), e.to_string()))?
        };
        if m.name.is_none() {
            m.name = Some(shown);
        }
        Ok(m)
    }

    /// Resolves the map against a hierarchy.
    pub fn resolve(&self, bvh: &Bvh) -> Result<SkeletonMap, MapError> {
        let name = self.name.clone().unwrap_or_else(|| "map file".to_string());
        let norm: Vec<String> = bvh.joints.iter().map(|j| normalize_name(&j.name)).collect();
        let mut source = [None; NUM_JOINTS];
        for (smpl, src) in &self.joints {
            let j = JOINT_NAMES
                .iter()
                .position(|n| n == smpl)
                .ok_or_else(|| MapError::UnknownSmpl(name.clone(), smpl.clone()))?;
            let idx = bvh
                .joint_index(src)
                .or_else(|| norm.iter().position(|n| *n == normalize_name(src)))
                .ok_or_else(|| MapError::UnknownSource(name.clone(), src.clone(), smpl.clone()))?;
            source[j] = Some(idx);
        }
        let map = SkeletonMap {
            convention: name,
            source,
        };
        map.check()?;
        Ok(map)
    }
}

impl SkeletonMap {
    /// Checks that every required SMPL joint is mapped.
    pub fn check(&self) -> Result<(), MapError> {
        let missing: Vec<&str> = REQUIRED_JOINTS
            .iter()
            .filter(|&&j| self.source[j].is_none())
            .map(|&j| JOINT_NAMES[j])
            .collect();
        if missing.is_empty() {
            Ok(())
        } else {
            Err(MapError::MissingRequired(
                self.convention.clone(),
                missing.join(", "),
            ))
        }
    }
}
