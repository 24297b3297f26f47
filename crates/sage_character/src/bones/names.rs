//! Bone names: the built-in convention tables, and the name reader that takes apart names no
//! table lists (`DEF-upper_arm.L.001`, `J_Bip_L_UpperArm`, `Arm_Left`, `lShldrBend`).

use crate::source::CharacterSource;
use sage_body::NUM_JOINTS;
use sage_body::skeleton::JOINT_NAMES;

pub(super) type Table = [&'static [&'static str]; NUM_JOINTS];

pub(super) const SMPL: Table = [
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

pub(super) const MIXAMO: Table = sage_motion::skeleton_map::MIXAMO_JOINTS;

pub(super) const UNREAL: Table = [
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

pub(super) const RIGIFY: Table = [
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
pub(super) const HUMANOID: [(&[&str], bool); NUM_JOINTS] = [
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

/// The VRM humanoid bone name of each SMPL joint (VRM 0.x and 1.0 share them).
pub const VRM_BONES: [&str; NUM_JOINTS] = [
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

pub(super) fn by_table(names: &[String], t: &Table) -> [Option<usize>; NUM_JOINTS] {
    let mut out = [None; NUM_JOINTS];
    for j in 0..NUM_JOINTS {
        out[j] = find(names, t[j]);
    }
    out
}

pub(super) fn by_humanoid(names: &[String]) -> [Option<usize>; NUM_JOINTS] {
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

/// A name as the tables see it: after the last `:`, without a Rigify `DEF-` / `ORG-` / `MCH-`
/// prefix, normalised (`sage_motion::skeleton_map::normalize_name`).
pub(super) fn table_name(name: &str) -> String {
    let tail = name.rsplit(':').next().unwrap_or(name);
    let lower = tail.to_ascii_lowercase();
    let stripped = ["def", "org", "mch"]
        .iter()
        .find_map(|p| {
            lower
                .strip_prefix(p)
                .filter(|r| r.starts_with(['-', '_', '.', ' ']))
                .map(|_| &tail[p.len() + 1..])
        })
        .unwrap_or(tail);
    sage_motion::skeleton_map::normalize_name(stripped)
}

/// The words of a bone name, lower case: split at `_ . - : space`, at lower→upper case changes
/// (`LeftUpLeg` → `left up leg`, `lShldr` → `l shldr`, `HTMLParser`-style runs before their
/// last capital) and between letters and digits (`spine01` → `spine 01`).
pub fn name_words(name: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut cur = String::new();
    let chars: Vec<char> = name.chars().collect();
    for (i, &c) in chars.iter().enumerate() {
        if !c.is_alphanumeric() {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
            continue;
        }
        if let Some(&p) = cur.chars().last().as_ref() {
            let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
            let split = (p.is_lowercase() && c.is_uppercase())
                || (p.is_uppercase() && c.is_uppercase() && next_lower)
                || (p.is_ascii_digit() != c.is_ascii_digit());
            if split {
                out.push(std::mem::take(&mut cur));
            }
        }
        cur.extend(c.to_lowercase());
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// A humanoid part a bone name can say.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Part {
    Hips,
    Spine,
    Chest,
    UpperChest,
    Neck,
    Head,
    Shoulder,
    UpperArm,
    LowerArm,
    Hand,
    UpperLeg,
    LowerLeg,
    Foot,
    Toe,
}

/// Words that make a bone no humanoid bone: helpers, twist and IK bones, fingers, face, props.
const NOT_A_BODY_BONE: &[&str] = &[
    "twist",
    "roll",
    "ik",
    "pole",
    "target",
    "ctrl",
    "control",
    "mch",
    "helper",
    "end",
    "nub",
    "tip",
    "top",
    "null",
    "socket",
    "weapon",
    "prop",
    "attach",
    "eye",
    "eyes",
    "jaw",
    "tongue",
    "teeth",
    "ear",
    "hair",
    "breast",
    "bust",
    "skirt",
    "cloth",
    "tail",
    "wing",
    "corrective",
    "adj",
    "thumb",
    "index",
    "middle",
    "ring",
    "pinky",
    "little",
    "finger",
    "fingers",
    "palm",
    "meta",
    "metacarpal",
    "carpal",
    "pivot",
    "offset",
    "lid",
    "brow",
    "cheek",
    "lip",
    "nose",
];

/// Words that say nothing about the part (rig and tool prefixes, `joint`, `bone`, `bend`).
const FILLER: &[&str] = &[
    "def",
    "org",
    "j",
    "jnt",
    "jt",
    "joint",
    "bone",
    "bn",
    "b",
    "bip",
    "biped",
    "skeleton",
    "skel",
    "rig",
    "cc",
    "base",
    "c",
    "armature",
    "char",
    "character",
    "mixamorig",
    "bend",
    "deform",
    "main",
    "sk",
    "bind",
];

/// (part, spellings without a side, spellings with a side).
const PARTS: &[(Part, &[&str], &[&str])] = &[
    (Part::Hips, &["hips", "hip", "pelvis", "hipsroot"], &[]),
    (
        Part::Spine,
        &[
            "spine",
            "torso",
            "abdomen",
            "waist",
            "lowerback",
            "spinelower",
            "belly",
        ],
        &[],
    ),
    (
        Part::Chest,
        &["chest", "thorax", "ribcage", "upperback"],
        &[],
    ),
    (Part::UpperChest, &["upperchest", "chestupper"], &[]),
    (Part::Neck, &["neck"], &[]),
    (Part::Head, &["head"], &[]),
    (
        Part::Shoulder,
        &[],
        &[
            "shoulder",
            "clavicle",
            "collar",
            "collarbone",
            "clav",
            "thorax",
        ],
    ),
    (
        Part::UpperArm,
        &[],
        &[
            "upperarm", "uparm", "arm", "humerus", "shldr", "armupper", "armup",
        ],
    ),
    (
        Part::LowerArm,
        &[],
        &[
            "lowerarm", "forearm", "loarm", "lowarm", "elbow", "armlower", "radius", "ulna",
        ],
    ),
    (Part::Hand, &[], &["hand", "wrist"]),
    (
        Part::UpperLeg,
        &[],
        &[
            "upperleg", "upleg", "thigh", "femur", "hip", "legupper", "legup",
        ],
    ),
    (
        Part::LowerLeg,
        &[],
        &[
            "lowerleg", "loleg", "lowleg", "shin", "calf", "knee", "leg", "tibia", "leglower",
            "crus",
        ],
    ),
    (Part::Foot, &[], &["foot", "ankle"]),
    (Part::Toe, &[], &["toe", "toes", "toebase", "ball"]),
];

/// What a bone's name says: its part, its side (`true` = left), its number (`spine.002` → 2)
/// and a rank among bones saying the same (Rigify `DEF-` bones before plain ones before `ORG-`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Said {
    pub part: Part,
    pub left: Option<bool>,
    pub number: Option<u32>,
    pub rank: u8,
}

/// Reads a bone name (see [`name_words`]); `None` for names that say no body part, say both
/// sides, or name a helper, twist, finger or face bone.
pub(super) fn read_name(name: &str) -> Option<Said> {
    let words = name_words(name.rsplit(':').next().unwrap_or(name));
    if words.iter().any(|w| NOT_A_BODY_BONE.contains(&w.as_str())) {
        return None;
    }
    let rank = if words.first().is_some_and(|w| w == "def") {
        0
    } else if words.first().is_some_and(|w| w == "org") {
        2
    } else {
        1
    };
    let mut left = None;
    let mut number = None;
    let mut rest: Vec<&str> = Vec::new();
    for w in &words {
        let side = match w.as_str() {
            "l" | "left" | "lf" | "lft" => Some(true),
            "r" | "right" | "rt" | "rgt" => Some(false),
            _ => None,
        };
        if let Some(s) = side {
            if left.is_some_and(|l| l != s) {
                return None;
            }
            left = Some(s);
        } else if w.chars().all(|c| c.is_ascii_digit()) {
            number = w.parse().ok();
        } else if !FILLER.contains(&w.as_str()) {
            rest.push(w);
        }
    }
    if rest.is_empty() || rest.len() > 3 {
        return None;
    }
    let find = |rest: &[&str]| {
        let joined = rest.concat();
        let reversed: String = rest.iter().rev().copied().collect();
        PARTS.iter().find_map(|(part, plain, sided)| {
            let spellings = if left.is_some() { sided } else { plain };
            spellings
                .iter()
                .any(|s| *s == joined || *s == reversed)
                .then_some(*part)
        })
    };
    // `neckLower`, `abdomenUpper`: a centre part with a place word
    let part = find(&rest).or_else(|| {
        let core: Vec<&str> = rest
            .iter()
            .copied()
            .filter(|w| !matches!(*w, "lower" | "upper" | "mid"))
            .collect();
        find(&core).filter(|p| matches!(p, Part::Spine | Part::Chest | Part::Neck | Part::Head))
    })?;
    Some(Said {
        part,
        left,
        number,
        rank,
    })
}

/// The SMPL joint of each part (left, right; the same for unsided parts).
const SMPL_OF: &[(Part, usize, usize)] = &[
    (Part::Hips, 0, 0),
    (Part::Neck, 12, 12),
    (Part::Head, 15, 15),
    (Part::Shoulder, 13, 14),
    (Part::UpperArm, 16, 17),
    (Part::LowerArm, 18, 19),
    (Part::Hand, 20, 21),
    (Part::UpperLeg, 1, 2),
    (Part::LowerLeg, 4, 5),
    (Part::Foot, 7, 8),
    (Part::Toe, 10, 11),
];

/// The `names` convention: every bone's name read by [`read_name`]; for each SMPL joint the
/// best bone saying its part and side (by rank, then unnumbered or lowest number, then nearest
/// the root). The spine is left to the chain filler (the bones between the pelvis and the neck),
/// except a named chest (spine3) and a first spine bone (spine1).
pub(super) fn by_parts(src: &CharacterSource) -> [Option<usize>; NUM_JOINTS] {
    let said: Vec<Option<Said>> = src.joints.iter().map(|j| read_name(&j.name)).collect();
    let depth = |mut k: usize| {
        let mut d = 0;
        while let Some(p) = src.joints[k].parent {
            d += 1;
            k = p;
        }
        d
    };
    let best = |part: Part, left: Option<bool>| {
        (0..src.joints.len())
            .filter(|&k| said[k].is_some_and(|s| s.part == part && s.left == left))
            .min_by_key(|&k| {
                let s = said[k].unwrap();
                (s.rank, s.number.map_or(0, |n| n + 1), depth(k))
            })
    };
    let mut out = [None; NUM_JOINTS];
    for &(part, l, r) in SMPL_OF {
        if l == r {
            out[l] = best(part, None);
        } else {
            out[l] = best(part, Some(true));
            out[r] = best(part, Some(false));
        }
    }
    out[3] = best(Part::Spine, None);
    out[9] = best(Part::UpperChest, None).or_else(|| best(Part::Chest, None));
    if out[3].is_some() && out[3] == out[9] {
        out[9] = None;
    }
    debug_assert_eq!(JOINT_NAMES.len(), NUM_JOINTS);
    out
}
