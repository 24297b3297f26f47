//! Which joint of a character is which SMPL-22 joint.
//!
//! Found among the skin's joints only, tried in this order: a map file the game gives, the VRM
//! 0.x / 1.0 `humanBones` table of the file, the built-in name conventions, then the
//! [`structure`] of the skin when no convention finds every bone:
//!
//! | convention | example names |
//! |---|---|
//! | `smpl` | `Pelvis L_Hip Torso Spine Chest L_Thorax L_Shoulder L_Elbow L_Wrist` (PHC / the wooden mannequin) |
//! | `mixamo` | `mixamorig:Hips Spine Spine1 Spine2 LeftUpLeg LeftArm LeftForeArm LeftHand` (any `prefix:`) |
//! | `unreal` | `pelvis spine_01 spine_02 spine_03 neck_01 clavicle_l upperarm_l lowerarm_l hand_l thigh_l calf_l ball_l` |
//! | `rigify` | Blender metarig or its deform bones: `(DEF-)spine spine.001 … spine.006 thigh.L shin.L foot.L toe.L shoulder.L upper_arm.L forearm.L hand.L` |
//! | `humanoid` | Unity / VRM / KayKit names: `Hips Spine Chest UpperChest Neck Head UpperArm.L LowerArm_R wrist.l hand.l upperleg.l toes.l L_Thigh` |
//! | `names` | anything whose words say the part and side ([`name_words`]): `DEF-hips`, `J_Bip_L_UpperArm`, `Bip01 L Thigh`, `lShldrBend`, `Arm_Upper_Left`, `UPPER-ARM L`, `abdomenLower` |
//! | `structure` | no names needed: `Bone.001`, `leg_joint_L_2` (see [`structure`]) |
//!
//! The tables compare names after `sage_motion::skeleton_map::normalize_name` (text after the
//! last `:`, lower case, no `_ . - space`) with a Rigify `DEF-` / `ORG-` / `MCH-` prefix
//! dropped. The `names` reader splits a name into words (separators, case changes, digits),
//! takes `l`/`left`/`r`/`right` anywhere as the side, ignores tool words (`DEF`, `J`, `Bip01`,
//! `joint`, `bone`, `bend`) and skips helper, twist, IK, finger and face bones; of several
//! bones saying the same part (`thigh.L`, `thigh.L.001`) it takes `DEF-` before plain before
//! `ORG-`, then the unnumbered or lowest-numbered, then the one nearest the root.
//!
//! A character needs bones for at least the pelvis, both hips, the head and both shoulders
//! ([`MINIMAL_JOINTS`]); knees, ankles, elbows, wrists, the spine, the neck and the toes are
//! used where it has them (a 7-bone low-poly body binds; see [`crate::rig`] for how its
//! one-bone limbs are driven). A name convention must find the full set (pelvis, hips, knees,
//! ankles, head, shoulders, elbows) to be taken before the structure; a rig the structure
//! cannot read with confidence ≥ [`MIN_CONFIDENCE`] falls back to the convention that finds
//! the most bones including the minimal ones, and is refused otherwise, with the reason.
//!
//! Then the map is checked and repaired where a rig is unusual but unambiguous:
//!
//! * the pelvis must be an ancestor of both hips and the spine; a named `hips` bone that is not
//!   (the legs hang from a parent of it) gives way to the lowest common ancestor;
//! * a wrist bone (`wrist`) is preferred over a `hand` bone below it (an extra wrist joint);
//!   without either, a named lower arm's child with the largest subtree is the wrist;
//! * unmapped bones on the chain between the pelvis and the neck (or head) fill the missing SMPL
//!   spine joints, evenly between their mapped neighbours;
//! * an ankle bone that hangs elsewhere (an IK foot parented to the root) is accepted as a
//!   *detached* bone: the retarget moves it with the leg;
//! * every other mapped bone must descend from its SMPL parent's bone, and the left arm and the
//!   left leg must be on the same side; a map that breaks this is refused with the reason.
//!
//! [`HumanoidMap::how`] says how each bone was found, [`HumanoidMap::confidence`] how sure the
//! map is and [`HumanoidMap::notes`] what was decided (the structure's confidence, where left
//! and right came from).

mod names;
pub mod structure;

use names::{MIXAMO, RIGIFY, SMPL, UNREAL, by_humanoid, by_table};
pub use names::{VRM_BONES, name_words};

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
    /// How each joint's bone was found.
    pub how: [Option<FoundBy>; NUM_JOINTS],
    /// How sure the map is: 1 for names, VRM and map files; the structure's confidence
    /// ([`structure`](self#structure), at least [`MIN_CONFIDENCE`]) otherwise.
    pub confidence: f32,
    /// What the detection decided that a user may want to know (one line each).
    pub notes: Vec<String>,
}

/// How a bone was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FoundBy {
    /// By its name (a convention).
    Name,
    /// The VRM `humanBones` table.
    Vrm,
    /// The map file.
    Map,
    /// The skin's hierarchy and bind-pose geometry.
    Structure,
    /// Filled in along a chain (a spine bone between the pelvis and the neck, a wrist below a
    /// named lower arm).
    Chain,
}

/// Why a character cannot be bound.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoneError {
    /// No convention found the required bones.
    #[error(
        "{origin}: no humanoid bone convention matches (skin joints: {joints}) and {structure}; \
         give a map file naming the character's bones by SMPL joint"
    )]
    NoConvention {
        /// The file.
        origin: String,
        /// The first joint names.
        joints: String,
        /// Why the structure did not tell either.
        structure: String,
    },
    /// A required bone is missing.
    #[error(
        "{origin}: {convention}: no bone for {missing} (a character needs at least a pelvis, \
         hips, a head and shoulders; knees, ankles, elbows and wrists where it has them){}",
        if structure.is_empty() { String::new() } else { format!("; {structure}") }
    )]
    Missing {
        /// The file.
        origin: String,
        /// The convention or map.
        convention: String,
        /// Missing SMPL joints.
        missing: String,
        /// Why the structure did not tell either (empty if it was not asked).
        structure: String,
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

/// SMPL joints every character must have a bone for: the pelvis, the hips, the head and the
/// shoulders (upper arms). Knees, ankles, elbows, wrists, the spine, the neck and the toes
/// are used where the rig has them.
pub const MINIMAL_JOINTS: [usize; 6] = [0, 1, 2, 15, 16, 17];

/// The names of the SMPL joints of `joints` that `b` has no bone for.
fn missing_of(
    b: &[Option<usize>; NUM_JOINTS],
    joints: impl IntoIterator<Item = usize>,
) -> Vec<&'static str> {
    joints
        .into_iter()
        .filter(|&j| b[j].is_none())
        .map(|j| JOINT_NAMES[j])
        .collect()
}

fn minimal_missing(b: &[Option<usize>; NUM_JOINTS]) -> Vec<&'static str> {
    missing_of(b, MINIMAL_JOINTS)
}

/// The full set a name convention must find (the wrists may be inferred).
fn required_missing(b: &[Option<usize>; NUM_JOINTS]) -> Vec<&'static str> {
    missing_of(
        b,
        REQUIRED_JOINTS
            .into_iter()
            .filter(|j| !matches!(j, 20 | 21)),
    )
}

/// Finds the character's humanoid bones (see the module docs).
pub fn detect(src: &CharacterSource, map: Option<&BoneMapFile>) -> Result<HumanoidMap, BoneError> {
    let names: Vec<String> = src
        .joints
        .iter()
        .map(|j| names::table_name(&j.name))
        .collect();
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
    candidates.push(("names".to_string(), names::by_parts(src)));
    let count = |b: &[Option<usize>; NUM_JOINTS]| b.iter().filter(|x| x.is_some()).count();
    // the first convention that finds every required bone (wrists may be inferred)
    let mut chosen = candidates
        .iter()
        .find(|(_, b)| required_missing(b).is_empty())
        .map(|(c, b)| (c.clone(), *b, FoundBy::Name));
    let mut confidence = 1.0;
    let mut notes = Vec::new();
    let mut structure_error = None;
    if chosen.is_none() && map.is_none() {
        // the structure, when it is sure enough; else a minimal rig the names cover
        match structure::by_structure(src) {
            Ok(f) if f.confidence >= MIN_CONFIDENCE => {
                notes.push(format!(
                    "found by structure (confidence {:.2}); left and right from {}",
                    f.confidence, f.sides_from
                ));
                confidence = f.confidence;
                chosen = Some(("structure".into(), f.bones, FoundBy::Structure));
            }
            Ok(f) => {
                structure_error = Some(format!(
                    "the structure looks like a humanoid only with confidence {:.2} (under \
                     {MIN_CONFIDENCE}; weakest check: {})",
                    f.confidence, f.weakest
                ))
            }
            Err(e) => structure_error = Some(e),
        }
        if chosen.is_none() {
            chosen = candidates
                .iter()
                .filter(|(_, b)| minimal_missing(b).is_empty())
                .max_by_key(|(_, b)| count(b))
                .map(|(c, b)| (c.clone(), *b, FoundBy::Name));
        }
    }
    if let Some(m) = map {
        let label = m.name.clone().unwrap_or_else(|| "map file".into());
        let mut b = chosen.as_ref().map_or([None; NUM_JOINTS], |c| c.1);
        let mut by = chosen
            .as_ref()
            .map_or([None; NUM_JOINTS], |c| b.map(|x| x.map(|_| c.2)));
        for (smpl, bone) in &m.bones {
            let j = JOINT_NAMES.iter().position(|n| n == smpl).ok_or_else(|| {
                BoneError::MapFile(label.clone(), format!("`{smpl}` is not an SMPL joint name"))
            })?;
            let k = src
                .joint_named(bone)
                .or_else(|| {
                    let want = normalize_name(bone);
                    src.joints
                        .iter()
                        .position(|x| normalize_name(&x.name) == want)
                })
                .ok_or_else(|| {
                    BoneError::MapFile(
                        label.clone(),
                        format!(
                            "bone `{bone}` (for {smpl}) is not a joint of the character's skin"
                        ),
                    )
                })?;
            b[j] = Some(k);
            by[j] = Some(FoundBy::Map);
        }
        return finish(src, label, b, by, 1.0, notes);
    }
    if chosen.is_none() {
        // the convention that found most of them says which are missing
        if let Some((name, b)) = candidates
            .iter()
            .filter(|(_, b)| count(b) >= 8)
            .max_by_key(|(_, b)| count(b))
        {
            return Err(BoneError::Missing {
                origin: src.origin.clone(),
                convention: name.clone(),
                missing: required_missing(b).join(", "),
                structure: structure_error.unwrap_or_default(),
            });
        }
    }
    let Some((convention, bones, by)) = chosen else {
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
            structure: structure_error.unwrap_or_default(),
        });
    };
    let how = bones.map(|x| x.map(|_| by));
    finish(src, convention, bones, how, confidence, notes)
}

/// The lowest structure confidence [`detect`] accepts (see [`structure`]).
pub const MIN_CONFIDENCE: f32 = 0.5;

/// Checks and repairs a map (see the module docs).
fn finish(
    src: &CharacterSource,
    convention: String,
    mut bones: [Option<usize>; NUM_JOINTS],
    mut how: [Option<FoundBy>; NUM_JOINTS],
    confidence: f32,
    notes: Vec<String>,
) -> Result<HumanoidMap, BoneError> {
    let missing = minimal_missing(&bones);
    if !missing.is_empty() {
        return Err(BoneError::Missing {
            origin: src.origin.clone(),
            convention,
            missing: missing.join(", "),
            structure: String::new(),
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
    // wrists: a `wrist` bone above a `hand` bone, or a named lower arm's main child
    for (w, e) in [(20usize, 18usize), (21, 19)] {
        let Some(elbow) = bones[e] else { continue };
        if bones[w].is_none() && matches!(how[e], Some(FoundBy::Name | FoundBy::Map)) {
            let kids: Vec<usize> = (0..src.joints.len())
                .filter(|&k| src.joints[k].parent == Some(elbow))
                .collect();
            bones[w] = kids.into_iter().max_by_key(|&k| {
                (0..src.joints.len())
                    .filter(|&d| src.descends_from(d, k))
                    .count()
            });
            how[w] = bones[w].map(|_| FoundBy::Chain);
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
    // each run of missing spine joints takes the free bones between its mapped neighbours
    // (the pelvis, a mapped spine joint, the neck / head), evenly: the lowest joint lowest, the
    // highest highest (a single one the highest)
    let spine = [3usize, 6, 9];
    let at_of = |b: Option<usize>| b.and_then(|b| chain.iter().position(|&c| c == b));
    let mut i = 0;
    while i < spine.len() {
        if bones[spine[i]].is_some() {
            i += 1;
            continue;
        }
        let mut e = i;
        while e < spine.len() && bones[spine[e]].is_none() {
            e += 1;
        }
        let lo = if i == 0 {
            Some(0)
        } else {
            at_of(bones[spine[i - 1]]).map(|a| a + 1)
        };
        let hi = if e == spine.len() {
            Some(chain.len())
        } else {
            at_of(bones[spine[e]])
        };
        if let (Some(lo), Some(hi)) = (lo, hi) {
            let free: Vec<usize> = chain[lo..hi.max(lo)]
                .iter()
                .copied()
                .filter(|c| !bones.contains(&Some(*c)))
                .collect();
            let n = free.len();
            let m = (e - i).min(n);
            for (x, &j) in spine[i..e].iter().take(m).enumerate() {
                let at = if m == 1 { n - 1 } else { x * (n - 1) / (m - 1) };
                bones[j] = Some(free[at]);
                how[j] = Some(FoundBy::Chain);
            }
        }
        i = e;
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
        how: std::array::from_fn(|j| bones[j].and(how[j])),
        confidence,
        notes,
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
