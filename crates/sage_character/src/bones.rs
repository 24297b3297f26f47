//! Which joint of a character is which SMPL-22 joint.
//!
//! Found among the skin's joints only, tried in this order: a map file the game gives, the VRM
//! 0.x / 1.0 `humanBones` table of the file, then the built-in name conventions:
//!
//! | convention | example names |
//! |---|---|
//! | `smpl` | `Pelvis L_Hip Torso Spine Chest L_Thorax L_Shoulder L_Elbow L_Wrist` (PHC / the wooden mannequin) |
//! | `mixamo` | `mixamorig:Hips Spine Spine1 Spine2 LeftUpLeg LeftArm LeftForeArm LeftHand` (any `prefix:`) |
//! | `unreal` | `pelvis spine_01 spine_02 spine_03 neck_01 clavicle_l upperarm_l lowerarm_l hand_l thigh_l calf_l ball_l` |
//! | `rigify` | Blender metarig: `spine spine.001 … spine.006 thigh.L shin.L foot.L toe.L shoulder.L upper_arm.L forearm.L hand.L` |
//! | `humanoid` | Unity / VRM / KayKit names: `Hips Spine Chest UpperChest Neck Head UpperArm.L LowerArm_R wrist.l hand.l upperleg.l toes.l` |
//!
//! Names are compared after `sage_motion::skeleton_map::normalize_name` (text after the last `:`,
//! lower case, no `_ . - space`). Then the structure is checked and repaired where a rig is
//! unusual but unambiguous:
//!
//! * the pelvis must be an ancestor of both hips and the spine; a named `hips` bone that is not
//!   (the legs hang from a parent of it) gives way to the lowest common ancestor;
//! * a wrist bone (`wrist`) is preferred over a `hand` bone below it (an extra wrist joint);
//!   without either, the lower arm's child with the largest subtree is the wrist;
//! * unmapped bones on the chain between the pelvis and the neck (or head) fill the missing SMPL
//!   spine joints, evenly;
//! * an ankle bone that hangs elsewhere (an IK foot parented to the root) is accepted as a
//!   *detached* bone: the retarget moves it with the leg;
//! * every other mapped bone must descend from its SMPL parent's bone, and the left arm and the
//!   left leg must be on the same side; a map that breaks this is refused with the reason.

use crate::source::CharacterSource;
use sage_body::NUM_JOINTS;
use sage_body::skeleton::{JOINT_NAMES, PARENTS};
use sage_motion::skeleton_map::{REQUIRED_JOINTS, normalize_name};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The character's bone for each SMPL joint.
#[derive(Clone, Debug, PartialEq)]
pub struct HumanoidMap {
    /// How it was found: a convention name, `vrm0`, `vrm1` or the map file's name.
    pub convention: String,
    /// For each SMPL joint, the character joint (index into [`CharacterSource::joints`]).
    pub bones: [Option<usize>; NUM_JOINTS],
    /// SMPL joints whose bone hangs outside their parent's subtree (IK feet under the root).
    pub detached: [bool; NUM_JOINTS],
}

/// Why a character cannot be bound.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoneError {
    /// No convention found the required bones.
    #[error(
        "{origin}: no humanoid bone convention matches (skin joints: {joints}); give a map file \
         naming the character's bones by SMPL joint"
    )]
    NoConvention {
        /// The file.
        origin: String,
        /// The first joint names.
        joints: String,
    },
    /// A required bone is missing.
    #[error(
        "{origin}: {convention}: no bone for {missing} (required: pelvis, hips, knees, ankles, head, shoulders, elbows, wrists)"
    )]
    Missing {
        /// The file.
        origin: String,
        /// The convention or map.
        convention: String,
        /// Missing SMPL joints.
        missing: String,
    },
    /// The mapped bones do not form a humanoid.
    #[error("{origin}: {convention}: {reason}; is the map right?")]
    Structure {
        /// The file.
        origin: String,
        /// The convention or map.
        convention: String,
        /// What is wrong.
        reason: String,
    },
    /// A map file problem.
    #[error("map file {0}: {1}")]
    MapFile(String, String),
}

/// A map file: SMPL joint name → the character's bone (node) name, TOML or JSON.
///
/// ```toml
/// name = "my-character"
/// [bones]
/// pelvis = "Root_Hips"
/// left_wrist = "Hand.L"
/// ```
/// Joints it does not name are found by the conventions (a partial map fixes only what they get
/// wrong).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BoneMapFile {
    /// Name used in reports.
    #[serde(default)]
    pub name: Option<String>,
    /// SMPL joint name → bone name (exact, or equal after normalisation).
    pub bones: BTreeMap<String, String>,
}

impl BoneMapFile {
    /// Reads a `.toml` or `.json` map file.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self, BoneError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| BoneError::MapFile(shown.clone(), e.to_string()))?;
        let json = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"));
        let mut m: Self = if json {
            serde_json::from_str(&text)
                .map_err(|e| BoneError::MapFile(shown.clone(), e.to_string()))?
        } else {
            toml::from_str(&text).map_err(|e| BoneError::MapFile(shown.clone(), e.to_string()))?
        };
        m.name.get_or_insert(shown);
        Ok(m)
    }
}

type Table = [&'static [&'static str]; NUM_JOINTS];

const SMPL: Table = [
    &["pelvis"],
    &["lhip"],
    &["rhip"],
    &["torso", "spine1"],
    &["lknee"],
    &["rknee"],
    &["spine", "spine2"],
    &["lankle"],
    &["rankle"],
    &["chest", "spine3"],
    &["ltoe", "lfoot"],
    &["rtoe", "rfoot"],
    &["neck"],
    &["lthorax", "lcollar"],
    &["rthorax", "rcollar"],
    &["head"],
    &["lshoulder"],
    &["rshoulder"],
    &["lelbow"],
    &["relbow"],
    &["lwrist"],
    &["rwrist"],
];

const MIXAMO: Table = sage_motion::skeleton_map::MIXAMO_JOINTS;

const UNREAL: Table = [
    &["pelvis"],
    &["thighl"],
    &["thighr"],
    &["spine01"],
    &["calfl"],
    &["calfr"],
    &["spine02"],
    &["footl"],
    &["footr"],
    &["spine03"],
    &["balll"],
    &["ballr"],
    &["neck01"],
    &["claviclel"],
    &["clavicler"],
    &["head"],
    &["upperarml"],
    &["upperarmr"],
    &["lowerarml"],
    &["lowerarmr"],
    &["handl"],
    &["handr"],
];

const RIGIFY: Table = [
    &["spine"],
    &["thighl"],
    &["thighr"],
    &["spine001"],
    &["shinl"],
    &["shinr"],
    &["spine002"],
    &["footl"],
    &["footr"],
    &["spine003"],
    &["toel"],
    &["toer"],
    &["spine004"],
    &["shoulderl"],
    &["shoulderr"],
    &["spine006", "spine005"],
    &["upperarml"],
    &["upperarmr"],
    &["forearml"],
    &["forearmr"],
    &["handl"],
    &["handr"],
];

/// Humanoid parts (Unity / VRM / KayKit); sided ones take `left`/`l` as prefix or suffix.
const HUMANOID: [(&[&str], bool); NUM_JOINTS] = [
    (&["hips", "hip", "pelvis"], false),
    (&["upperleg", "thigh"], true),
    (&["upperleg", "thigh"], true),
    (&["spine"], false),
    (&["lowerleg", "shin", "calf"], true),
    (&["lowerleg", "shin", "calf"], true),
    (&["chest"], false), // spine2 only when there is an upper chest too
    (&["foot", "ankle"], true),
    (&["foot", "ankle"], true),
    (&["upperchest"], false), // else the chest
    (&["toes", "toe", "toebase"], true),
    (&["toes", "toe", "toebase"], true),
    (&["neck"], false),
    (&["shoulder", "clavicle"], true),
    (&["shoulder", "clavicle"], true),
    (&["head"], false),
    (&["upperarm", "arm"], true),
    (&["upperarm", "arm"], true),
    (&["lowerarm", "forearm"], true),
    (&["lowerarm", "forearm"], true),
    (&["wrist", "hand"], true),
    (&["wrist", "hand"], true),
];

const VRM_BONES: [&str; NUM_JOINTS] = [
    "hips",
    "leftUpperLeg",
    "rightUpperLeg",
    "spine",
    "leftLowerLeg",
    "rightLowerLeg",
    "chest",
    "leftFoot",
    "rightFoot",
    "upperChest",
    "leftToes",
    "rightToes",
    "neck",
    "leftShoulder",
    "rightShoulder",
    "head",
    "leftUpperArm",
    "rightUpperArm",
    "leftLowerArm",
    "rightLowerArm",
    "leftHand",
    "rightHand",
];

fn find(names: &[String], cands: &[&str]) -> Option<usize> {
    cands.iter().find_map(|c| names.iter().position(|n| n == c))
}

fn by_table(names: &[String], t: &Table) -> [Option<usize>; NUM_JOINTS] {
    let mut out = [None; NUM_JOINTS];
    for j in 0..NUM_JOINTS {
        out[j] = find(names, t[j]);
    }
    out
}

fn by_humanoid(names: &[String]) -> [Option<usize>; NUM_JOINTS] {
    let mut out = [None; NUM_JOINTS];
    for (j, (parts, sided)) in HUMANOID.iter().enumerate() {
        let mut c: Vec<String> = Vec::new();
        for part in *parts {
            if *sided {
                let (long, short) = if JOINT_NAMES[j].starts_with("left") {
                    ("left", "l")
                } else {
                    ("right", "r")
                };
                c.extend([
                    format!("{long}{part}"),
                    format!("{part}{long}"),
                    format!("{short}{part}"),
                    format!("{part}{short}"),
                ]);
            } else {
                c.push((*part).to_string());
            }
        }
        let c: Vec<&str> = c.iter().map(String::as_str).collect();
        out[j] = find(names, &c);
    }
    if out[9].is_none() {
        out[9] = out[6].take(); // without an upper chest, the chest is spine3
    }
    out
}

fn required_missing(b: &[Option<usize>; NUM_JOINTS]) -> Vec<&'static str> {
    REQUIRED_JOINTS
        .iter()
        .filter(|&&j| b[j].is_none() && j != 20 && j != 21)
        .map(|&j| JOINT_NAMES[j])
        .collect()
}

/// Finds the character's humanoid bones (see the module docs).
pub fn detect(src: &CharacterSource, map: Option<&BoneMapFile>) -> Result<HumanoidMap, BoneError> {
    let names: Vec<String> = src.joints.iter().map(|j| normalize_name(&j.name)).collect();
    let mut candidates: Vec<(String, [Option<usize>; NUM_JOINTS])> = Vec::new();
    if let Some(vrm) = &src.vrm {
        let mut b = [None; NUM_JOINTS];
        for (j, name) in VRM_BONES.iter().enumerate() {
            b[j] = vrm
                .iter()
                .find(|v| v.bone == *name)
                .and_then(|v| src.joint_of_node(v.node));
        }
        if b[9].is_none() {
            b[9] = b[6].take();
        }
        candidates.push((format!("vrm{}", src.vrm_version.unwrap_or(0)), b));
    }
    for (name, t) in [
        ("smpl", &SMPL),
        ("mixamo", &MIXAMO),
        ("unreal", &UNREAL),
        ("rigify", &RIGIFY),
    ] {
        candidates.push((name.to_string(), by_table(&names, t)));
    }
    candidates.push(("humanoid".to_string(), by_humanoid(&names)));
    // the first convention that finds every required bone (wrists may be inferred)
    let mut chosen = candidates
        .iter()
        .find(|(_, b)| required_missing(b).is_empty())
        .cloned();
    if let Some(m) = map {
        let label = m.name.clone().unwrap_or_else(|| "map file".into());
        let mut b = chosen.as_ref().map_or([None; NUM_JOINTS], |c| c.1);
        for (smpl, bone) in &m.bones {
            let j = JOINT_NAMES.iter().position(|n| n == smpl).ok_or_else(|| {
                BoneError::MapFile(label.clone(), format!("`{smpl}` is not an SMPL joint name"))
            })?;
            let k = src
                .joint_named(bone)
                .or_else(|| names.iter().position(|n| *n == normalize_name(bone)))
                .ok_or_else(|| {
                    BoneError::MapFile(
                        label.clone(),
                        format!(
                            "bone `{bone}` (for {smpl}) is not a joint of the character's skin"
                        ),
                    )
                })?;
            b[j] = Some(k);
        }
        chosen = Some((label, b));
    }
    if chosen.is_none() {
        // the convention that found most of them says which are missing
        if let Some((name, b)) = candidates
            .iter()
            .filter(|(_, b)| b.iter().filter(|x| x.is_some()).count() >= 8)
            .max_by_key(|(_, b)| b.iter().filter(|x| x.is_some()).count())
        {
            return Err(BoneError::Missing {
                origin: src.origin.clone(),
                convention: name.clone(),
                missing: required_missing(b).join(", "),
            });
        }
    }
    let Some((convention, mut bones)) = chosen else {
        let listed: Vec<&str> = src
            .joints
            .iter()
            .take(12)
            .map(|j| j.name.as_str())
            .collect();
        return Err(BoneError::NoConvention {
            origin: src.origin.clone(),
            joints: format!(
                "{}{}",
                listed.join(", "),
                if src.joints.len() > 12 { ", ..." } else { "" }
            ),
        });
    };
    let missing = required_missing(&bones);
    if !missing.is_empty() {
        return Err(BoneError::Missing {
            origin: src.origin.clone(),
            convention,
            missing: missing.join(", "),
        });
    }
    let err = |reason: String| BoneError::Structure {
        origin: src.origin.clone(),
        convention: convention.clone(),
        reason,
    };
    let name = |k: usize| src.joints[k].name.clone();

    // the pelvis: an ancestor of both hips
    let (lh, rh) = (bones[1].expect("required"), bones[2].expect("required"));
    let pelvis = bones[0].expect("required");
    if !(src.descends_from(lh, pelvis) && src.descends_from(rh, pelvis)) {
        let lca = common_ancestor(src, lh, rh).ok_or_else(|| {
            err(format!(
                "the hips `{}` and `{}` have no common ancestor",
                name(lh),
                name(rh)
            ))
        })?;
        bones[0] = Some(lca);
    }
    // wrists: a `wrist` bone above a `hand` bone, or the lower arm's main child
    for (w, e) in [(20usize, 18usize), (21, 19)] {
        let elbow = bones[e].expect("required");
        if bones[w].is_none() {
            let kids: Vec<usize> = (0..src.joints.len())
                .filter(|&k| src.joints[k].parent == Some(elbow))
                .collect();
            bones[w] = kids.into_iter().max_by_key(|&k| {
                (0..src.joints.len())
                    .filter(|&d| src.descends_from(d, k))
                    .count()
            });
        }
        if bones[w].is_none() {
            return Err(BoneError::Missing {
                origin: src.origin.clone(),
                convention: convention.clone(),
                missing: JOINT_NAMES[w].into(),
            });
        }
    }
    // missing spine joints from the unmapped bones between the pelvis and the neck / head
    let top = bones[12].or(bones[15]).expect("head is required");
    let mut chain = Vec::new();
    let mut k = src.joints[top].parent;
    while let Some(p) = k {
        if Some(p) == bones[0] {
            break;
        }
        chain.push(p);
        k = src.joints[p].parent;
    }
    if k.is_none() {
        return Err(err(format!(
            "the head `{}` does not descend from the pelvis `{}`",
            name(top),
            name(bones[0].unwrap())
        )));
    }
    chain.reverse(); // pelvis side first
    let spine = [3usize, 6, 9];
    let free: Vec<usize> = chain
        .iter()
        .copied()
        .filter(|c| !bones.contains(&Some(*c)))
        .collect();
    let missing: Vec<usize> = spine
        .iter()
        .copied()
        .filter(|&j| bones[j].is_none())
        .collect();
    if !missing.is_empty() && !free.is_empty() && spine.iter().all(|&j| bones[j].is_none()) {
        // evenly: spine1 lowest, spine3 highest
        let n = free.len();
        let m = missing.len().min(n);
        for (i, &j) in missing.iter().take(m).enumerate() {
            let at = if m == 1 { n - 1 } else { i * (n - 1) / (m - 1) };
            bones[j] = Some(free[at]);
        }
    }

    // structure: each bone below its SMPL parent's bone (ankles and toes may be detached)
    let mut detached = [false; NUM_JOINTS];
    for j in 1..NUM_JOINTS {
        let Some(b) = bones[j] else { continue };
        let mut p = PARENTS[j];
        while let Some(pj) = p {
            if bones[pj].is_some() {
                break;
            }
            p = PARENTS[pj];
        }
        let pb = bones[p.expect("the pelvis is mapped")].expect("mapped");
        if b == pb {
            return Err(err(format!(
                "{} and {} are both `{}`",
                JOINT_NAMES[j],
                JOINT_NAMES[p.unwrap()],
                name(b)
            )));
        }
        if !src.descends_from(b, pb) {
            if matches!(j, 7 | 8) {
                detached[j] = true;
                continue;
            }
            if matches!(j, 10 | 11)
                && detached[j - 3]
                && src.descends_from(b, bones[j - 3].unwrap())
            {
                continue;
            }
            return Err(err(format!(
                "the source's {}→{} (`{}` → `{}`): `{}` does not hang below `{}`",
                JOINT_NAMES[p.unwrap()],
                JOINT_NAMES[j],
                name(pb),
                name(b),
                name(b),
                name(pb)
            )));
        }
    }
    for (a, b) in bones.iter().enumerate() {
        if let Some(b) = b
            && let Some(c) = bones
                .iter()
                .enumerate()
                .find(|(o, x)| *o != a && **x == Some(*b))
        {
            return Err(err(format!(
                "{} and {} are both `{}`",
                JOINT_NAMES[a],
                JOINT_NAMES[c.0],
                name(*b)
            )));
        }
    }
    // sides: the left arm and the left leg on the same side
    let pos = |j: usize| src.joints[bones[j].unwrap()].bind.translation;
    let arms = pos(16) - pos(17);
    let legs = pos(1) - pos(2);
    if arms.dot(legs) <= 0.0 {
        return Err(err(format!(
            "the left arm (`{}`) and the left leg (`{}`) are on opposite sides",
            name(bones[16].unwrap()),
            name(bones[1].unwrap())
        )));
    }
    Ok(HumanoidMap {
        convention,
        bones,
        detached,
    })
}

fn common_ancestor(src: &CharacterSource, a: usize, b: usize) -> Option<usize> {
    let mut x = Some(a);
    while let Some(k) = x {
        if src.descends_from(b, k) {
            return Some(k);
        }
        x = src.joints[k].parent;
    }
    None
}

/// A finger bone, for the relaxed hand pose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Finger {
    /// The thumb.
    Thumb,
    /// Index, middle, ring or little finger.
    Other,
}

/// Whether an unmapped joint below a wrist is a finger (by name).
pub fn finger_of(name: &str) -> Option<Finger> {
    let n = normalize_name(name);
    if n.contains("thumb") {
        Some(Finger::Thumb)
    } else if ["index", "middle", "ring", "pinky", "little", "finger"]
        .iter()
        .any(|f| n.contains(f))
    {
        Some(Finger::Other)
    } else {
        None
    }
}
