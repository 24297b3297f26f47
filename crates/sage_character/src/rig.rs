//! The bound character: its reference pose, facing and proportions, and the retarget of an
//! SMPL-22 pose onto every one of its joints.
//!
//! **Reference pose.** The bind pose (from the inverse bind matrices, in scene space: the node
//! rest pose can differ, e.g. arms down) is turned into the SMPL T-pose bone by bone: each
//! mapped bone is swung (minimal rotation, its twist kept) so that it points from its joint to
//! its SMPL child's joint in the direction the SMPL mean skeleton's T-pose does; bones below
//! follow. A T-pose needs almost no swing, an A-pose turns the arms up (the angle is reported).
//! Mapped ends with nothing to aim at (the head, the toes) keep their bind orientation: the
//! file's head looks ahead and its feet are flat, as SMPL's are at rest. A pelvis bone that
//! points more than [`PELVIS_MAX_SWING`] away from SMPL's pelvis → spine direction (laid out
//! unlike SMPL's, e.g. above its spine) keeps its bind orientation too
//! ([`CharacterRig::pelvis_kept`]).
//!
//! **Facing.** Up is from the soles to the head, left from the right hip and shoulder to the
//! left ones, forward is left × up; `body_to_scene` turns the SMPL body frame (Y up, +X left,
//! +Z forward) into the character's scene space, so a character facing +Z, −Z or +X is handled
//! alike.
//!
//! **Proportions.** [`CharacterRig::skeleton`] is the character in the SMPL-22 topology: the
//! positions of its mapped joints in the T-posed reference, in the body frame and the file's
//! units. SMPL joints the character has no bone for are placed on the joint below them (zero
//! length), so their rotation acts at that joint and the character's own bones and the skeleton
//! agree exactly: the solve stage run on this skeleton is the solve on the character's bones.
//! [`CharacterRig::share_missing`] gives half of such a joint's rotation to its parent, so two
//! spine bones bend like three.
//!
//! **Retarget.** A mapped bone turns with its SMPL joint: `Q = W · G_j · W⁻¹ · Q_ref`. Unmapped
//! bones between two mapped ones take a share of both by their place on the chain on the spine
//! and neck (a fourth spine bone), and turn with the upper one along a limb (an inline twist
//! bone); bones co-located with a mapped sibling (three palm bones) turn with it; the other
//! unmapped bones (fingers, an extra wrist bone, twist bones) follow their parent, the fingers
//! curled into a relaxed hand; joints outside the pelvis's subtree (root, IK pole helpers) stay
//! at rest, except a detached IK foot mapped as the ankle, which is moved with its leg.

use crate::bones::{BoneError, BoneMapFile, Finger, HumanoidMap, detect, finger_of};
use crate::source::CharacterSource;
use glam::{Affine3A, Mat3, Quat, Vec3};
use sage_body::ik::{Chain, IkTarget, TwoBoneSettings, solve_two_bone};
use sage_body::skeleton::{PARENTS, SMPL_MEAN_HAND_OFFSETS};
use sage_body::{NUM_JOINTS, Skeleton};

/// Which scene axis the character faces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Facing {
    /// +Z.
    PosZ,
    /// −Z.
    NegZ,
    /// +X.
    PosX,
    /// −X.
    NegX,
    /// ±Y or between axes.
    Other,
}

/// What a mapped bone is aimed at in the reference pose.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Tip {
    /// A mapped joint.
    Joint(usize),
    /// The centre of the hand's joints.
    HandCentre,
    /// A virtual limb joint (bind pose, scene space).
    Point(Vec3),
}

/// The SMPL limbs: left and right arm (shoulder, elbow, wrist), left and right leg (hip, knee,
/// ankle).
const LIMBS: [[usize; 3]; 4] = [[16, 18, 20], [17, 19, 21], [1, 4, 7], [2, 5, 8]];

/// The limb bone a virtual joint `j` (elbow, wrist, knee, ankle) ends: the nearest mapped
/// joint above it on its limb.
fn limb_carrier(b: &[Option<usize>; NUM_JOINTS], j: usize) -> Option<usize> {
    let limb = LIMBS.iter().find(|l| l[1..].contains(&j))?;
    let at = limb.iter().position(|&x| x == j)?;
    limb[..at].iter().rev().find_map(|&x| b[x])
}

/// Where the limb joints a rig has no bone for would be (bind pose, scene space): along the
/// limb's last bone, at SMPL's mean fractions of the way from the shoulder to the fingertips
/// (elbow 38 %, wrist 74 %) or from the hip down to the sole (knee 45 %, ankle 90 %). The far
/// end is the limb subtree's farthest skinned point (arms) or lowest one (legs); without a mesh,
/// SMPL's limb length for the character's height, along the bone.
fn virtual_limb_joints(
    src: &CharacterSource,
    b: &[Option<usize>; NUM_JOINTS],
    bind_pos: &[Vec3],
    up: Vec3,
    head_height: f32,
) -> [Option<Vec3>; NUM_JOINTS] {
    let mut out = [None; NUM_JOINTS];
    let n = src.joints.len();
    // the points (joints, vertices) of k's subtree, without other mapped bones' subtrees
    let points = |k: usize| {
        let others: Vec<usize> = b.iter().flatten().copied().filter(|&x| x != k).collect();
        let inside = |x: usize| {
            src.descends_from(x, k)
                && !others
                    .iter()
                    .any(|&o| src.descends_from(x, o) && src.descends_from(o, k))
        };
        let mut p: Vec<Vec3> = (0..n).filter(|&x| inside(x)).map(|x| bind_pos[x]).collect();
        // (an even sample of a dense mesh is enough for its far end)
        let stride = src.vertices.len().div_ceil(4096).max(1);
        p.extend(
            src.vertices
                .iter()
                .step_by(stride)
                .filter(|v| v.joint < n && inside(v.joint))
                .map(|v| v.position),
        );
        p
    };
    for limb in LIMBS {
        // the fractions of the way from its first joint to the far end
        let leg = limb[0] < 16;
        let frac = if leg {
            [0.0, 0.45, 0.9]
        } else {
            [0.0, 0.38, 0.74]
        };
        let Some(last) = (0..3).rev().find(|&i| b[limb[i]].is_some()) else {
            continue;
        };
        if last == 2 || (0..last).any(|i| b[limb[i]].is_none()) {
            continue; // the limb ends in its own bone, or has a gap (handled by the retarget)
        }
        let k = b[limb[last]].unwrap();
        let start = bind_pos[k];
        let pts = points(k);
        let along = |p: &Vec3| {
            if leg {
                -(*p - start).dot(up)
            } else {
                (*p - start).length()
            }
        };
        let far = pts
            .iter()
            .copied()
            .max_by(|x, y| along(x).total_cmp(&along(y)))
            .filter(|p| along(p) > 0.05 * head_height);
        let parent_dir = src.joints[k]
            .parent
            .map(|p| (start - bind_pos[p]).normalize_or_zero())
            .unwrap_or(Vec3::ZERO);
        let (dir, reach) = match far {
            Some(f) if leg => {
                // along the bone's mean direction, down to the sole's height
                let c = pts.iter().copied().sum::<Vec3>() / pts.len() as f32;
                let d = (c - start).normalize_or_zero();
                let d = if d.dot(-up) > 0.5 { d } else { -up };
                (d, (start - f).dot(up) / d.dot(-up))
            }
            Some(f) => ((f - start).normalize(), (f - start).length()),
            None => {
                // no mesh: SMPL's proportions of the height, along the bone
                let d = if leg { -up } else { parent_dir };
                let share = if leg { 0.5 } else { 0.42 };
                (d, share * head_height * (1.0 - frac[last]))
            }
        };
        if dir == Vec3::ZERO || !reach.is_finite() || reach <= 0.0 {
            continue;
        }
        for i in last + 1..3 {
            let f = (frac[i] - frac[last]) / (1.0 - frac[last]);
            out[limb[i]] = Some(start + dir * reach * f);
        }
    }
    out
}

/// How a joint's rotation is made.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Driver {
    /// Mapped to this SMPL joint.
    Bone(usize),
    /// Between two mapped SMPL joints on a chain, at fraction `f` from `from`.
    Between { from: usize, to: usize, f: f32 },
    /// Co-located with the mapped sibling of this SMPL joint.
    With(usize),
    /// Follows its parent.
    Follow,
    /// Outside the body: stays at rest.
    Static,
}

/// The pose of every character joint, node-local (what a game writes into its joints'
/// transforms).
#[derive(Clone, Debug, PartialEq)]
pub struct CharacterPose {
    /// Node-local rotation of every joint.
    pub rotations: Vec<Quat>,
    /// Node-local translation of every joint (the rest translation except for the pelvis and
    /// detached bones).
    pub translations: Vec<Vec3>,
    /// Global rotation of every joint (scene space).
    pub global_rotations: Vec<Quat>,
    /// Global position of every joint (scene space).
    pub positions: Vec<Vec3>,
    /// Length factor of every joint's rest translation (1 unless an arm or leg was stretched to
    /// reach its goal; see [`PoseTargets::max_stretch`]).
    pub stretch: Vec<f32>,
}

/// Where the character's own limbs go (body frame, the skeleton's units): usually the solved
/// skeleton's wrist and ankle positions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseTargets {
    /// Left and right wrist.
    pub wrists: [Vec3; 2],
    /// Left and right ankle.
    pub ankles: [Vec3; 2],
    /// Height of the floor (body frame): the character is raised so no leg joint is below it.
    pub floor: Option<f32>,
    /// How much an arm or leg may lengthen (or its longer bone shorten) to reach a goal its
    /// proportions cannot: 0.25 = ±25 %. A character whose arms are shorter than the user's
    /// still has its hands on the controllers.
    pub max_stretch: f32,
}

impl PoseTargets {
    /// Goals with the default stretch limit (±25 %) and no floor.
    pub fn new(wrists: [Vec3; 2], ankles: [Vec3; 2]) -> Self {
        Self {
            wrists,
            ankles,
            floor: None,
            max_stretch: 0.25,
        }
    }
}

/// Distance from the soles of the SMPL foot joints, in the skeleton's units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Soles {
    /// Ankle joints above the soles.
    pub ankle: f32,
    /// Toe joints above the soles.
    pub toe: f32,
}

/// A character bound for retargeting.
#[derive(Clone, Debug)]
pub struct CharacterRig {
    /// What the file contains.
    pub source: CharacterSource,
    /// Which bone is which SMPL joint.
    pub map: HumanoidMap,
    /// Rotation from the SMPL body frame to the character's scene space.
    pub body_to_scene: Quat,
    /// The axis it faces in its file.
    pub facing: Facing,
    /// How far the upper arms hang below horizontal in the bind pose, degrees (≈0 for a
    /// T-pose, 40–60 for an A-pose), mean of both arms.
    pub arm_angle: f32,
    /// The character in the SMPL-22 topology (body frame, the file's scene units).
    pub skeleton: Skeleton,
    /// The foot joints' height above the soles in the reference pose.
    pub soles: Soles,
    /// Head joint above the soles in the reference pose (scene units).
    pub head_height: f32,
    /// Sums of skin weights above 1.001 were found (the game should normalise them).
    pub weights_need_normalising: bool,
    /// SMPL joints with no bone of their own (placed on the joint below them).
    pub missing: [bool; NUM_JOINTS],
    /// Limb joints the rig has no bone for (a one-bone arm's elbow and wrist, a leg without a
    /// knee or ankle), placed along the limb's last bone where SMPL's proportions put them
    /// (reference pose, scene space); the limb's last bone is aimed so this point meets its goal.
    pub virtual_ref: [Option<Vec3>; NUM_JOINTS],
    /// The pelvis bone kept its bind orientation instead of being aimed at the spine: in the
    /// bind pose it points more than [`PELVIS_MAX_SWING`] away from SMPL's pelvis → spine
    /// direction (a bone layout unlike SMPL's, e.g. RobotExpressive's `Body` above its first
    /// spine bone), so aiming it would turn the mesh it carries over. Its rotation still
    /// follows the SMPL pelvis's.
    pub pelvis_kept: bool,
    ref_rot: Vec<Quat>,
    ref_pos: Vec<Vec3>,
    drivers: Vec<Driver>,
    /// Joints in evaluation order: parents first, a detached bone after the bone it moves with.
    order: Vec<usize>,
    /// Joints below the knees or a detached ankle (what must stay above the floor).
    leg: Vec<bool>,
    /// The frame each joint hangs from in the reference (its parent, or a detached bone's
    /// SMPL parent's bone).
    anchors: Vec<Option<usize>>,
}

/// The largest swing (degrees) that aims the pelvis bone at the spine in the reference pose;
/// beyond it the bone keeps its bind orientation ([`CharacterRig::pelvis_kept`]). Ordinary
/// characters' pelvis → spine bones lie within 25° of SMPL's.
pub const PELVIS_MAX_SWING: f32 = 60.0;

/// The SMPL child each joint is aimed at in the reference pose.
const AIM: [Option<usize>; NUM_JOINTS] = [
    Some(3),
    Some(4),
    Some(5),
    Some(6),
    Some(7),
    Some(8),
    Some(9),
    Some(10),
    Some(11),
    Some(12),
    None,
    None,
    Some(15),
    Some(16),
    Some(17),
    None,
    Some(18),
    Some(19),
    Some(20),
    Some(21),
    None,
    None,
];

/// Relaxed finger curl per finger joint, radians (thumb, others).
const CURL: (f32, f32) = (0.12, 0.30);

/// The rotation of a transform with a uniform scale.
fn rot(a: &Affine3A) -> Quat {
    let m = Mat3::from(a.matrix3);
    Quat::from_mat3(&(m * (1.0 / m.x_axis.length()))).normalize()
}

impl CharacterRig {
    /// Reads and binds a character file (`map`: an optional bone map).
    pub fn from_path(
        path: impl AsRef<std::path::Path>,
        map: Option<&BoneMapFile>,
    ) -> Result<Self, BindError> {
        let src = CharacterSource::from_path(path)?;
        Self::bind(src, map)
    }

    /// Binds a character.
    pub fn bind(src: CharacterSource, map: Option<&BoneMapFile>) -> Result<Self, BindError> {
        let map = detect(&src, map)?;
        let n = src.joints.len();
        let b = map.bones;
        let bone = |j: usize| b[j];
        let bind_rot: Vec<Quat> = src.joints.iter().map(|j| rot(&j.bind)).collect();
        let bind_pos: Vec<Vec3> = src
            .joints
            .iter()
            .map(|j| j.bind.translation.into())
            .collect();
        let bad = |what: String| BindError::Pose {
            origin: src.origin.clone(),
            what,
        };
        if bind_rot.iter().any(|q| !q.is_finite()) || bind_pos.iter().any(|p| !p.is_finite()) {
            return Err(bad("the bind pose is not finite".into()));
        }

        // facing
        let p = |j: usize| bind_pos[bone(j).expect("required")];
        // the lowest mapped joint of each leg (ankle, else knee, else hip)
        let foot = |l: usize| bind_pos[bone(7 + l).or(bone(4 + l)).or(bone(1 + l)).expect("hip")];
        let mut sole = f32::INFINITY;
        let up0 = (p(15) - (foot(0) + foot(1)) * 0.5).normalize_or_zero();
        let left0 = ((p(1) - p(2)) + (p(16) - p(17))).normalize_or_zero();
        let up = up0;
        let left = (left0 - up * left0.dot(up)).normalize_or_zero();
        if up == Vec3::ZERO || left == Vec3::ZERO {
            return Err(bad(
                "cannot tell up and left from the hips, shoulders and head".into(),
            ));
        }
        let fwd = left.cross(up);
        let w = Quat::from_mat3(&Mat3::from_cols(left, up, fwd)).normalize();
        let facing = [
            (Vec3::Z, Facing::PosZ),
            (Vec3::NEG_Z, Facing::NegZ),
            (Vec3::X, Facing::PosX),
            (Vec3::NEG_X, Facing::NegX),
        ]
        .into_iter()
        .find(|(a, _)| fwd.dot(*a) > 0.95)
        .map_or(Facing::Other, |(_, f)| f);
        // the soles: the lowest skinned point of the legs below the knees, never above the
        // lowest foot joint (a fixture whose mesh is not a body has its soles at its feet)
        // below the knees (a leg without a knee: the whole leg)
        let knees = [bone(4).or(bone(1)).unwrap(), bone(5).or(bone(2)).unwrap()];
        let feet_joints: Vec<usize> = [7usize, 8, 10, 11]
            .iter()
            .filter_map(|&j| bone(j))
            .collect();
        let lowest_foot = feet_joints
            .iter()
            .map(|&k| bind_pos[k].dot(up))
            .fold(f32::INFINITY, f32::min);
        let leg_mask: Vec<bool> = (0..src.joints.len())
            .map(|k| {
                knees.iter().any(|&kn| src.descends_from(k, kn))
                    || feet_joints.iter().any(|&f| src.descends_from(k, f))
            })
            .collect();
        for v in &src.vertices {
            if leg_mask[v.joint] {
                sole = sole.min(v.position.dot(up));
            }
        }
        sole = sole.min(lowest_foot);
        let head_height = p(15).dot(up) - sole;
        if head_height <= 0.0 {
            return Err(bad("the head is not above the soles".into()));
        }
        // limb joints the rig has no bone for, where its last bone ends (bind pose)
        let virt = virtual_limb_joints(&src, &b, &bind_pos, up, head_height);
        let at = |j: usize| bone(j).map(|k| bind_pos[k]).or(virt[j]);
        // upper-arm angle below horizontal (bind pose)
        let arm_angle = {
            let a = |s: usize, e: usize| {
                let d = at(e).map_or(Vec3::ZERO, |e| (e - p(s)).normalize_or_zero());
                (-d.dot(up)).clamp(-1.0, 1.0).asin().to_degrees()
            };
            0.5 * (a(16, 18) + a(17, 19))
        };

        // SMPL directions of each aim, in scene space; a missing aim child aims past it
        let smpl = Skeleton::smpl_mean();
        let smpl_rest = smpl.rest_positions();
        let mut aim_of = vec![None::<(Tip, Vec3)>; n];
        for j in 0..NUM_JOINTS {
            let Some(k) = bone(j) else { continue };
            let mut c = AIM[j];
            while let Some(cj) = c {
                if bone(cj).is_some() || virt[cj].is_some() {
                    break;
                }
                c = AIM[cj];
            }
            // a bone ending in virtual joints (a one-bone arm) aims at the last of them: the
            // straight bone takes SMPL's shoulder → wrist direction, not its upper arm's
            while let Some(cj) = c
                && bone(cj).is_none()
                && let Some(next) = AIM[cj].filter(|&n| virt[n].is_some() && bone(n).is_none())
            {
                c = Some(next);
            }
            if let Some(cj) = c {
                let d = smpl_rest[cj] - smpl_rest[j];
                let tip = bone(cj).map_or_else(|| Tip::Point(virt[cj].unwrap()), Tip::Joint);
                aim_of[k] = Some((tip, w * d.normalize()));
            } else if j == 20 || j == 21 {
                let off = Vec3::from_array(SMPL_MEAN_HAND_OFFSETS[j - 20]);
                aim_of[k] = Some((Tip::HandCentre, w * off.normalize()));
            }
        }
        // the bind-pose centre of each wrist's descendants (the hand's aim)
        let hand_centre = |k: usize| {
            let d: Vec<Vec3> = (0..n)
                .filter(|&x| x != k && src.descends_from(x, k))
                .map(|x| bind_pos[x])
                .collect();
            if d.is_empty() {
                None
            } else {
                Some(d.iter().copied().sum::<Vec3>() / d.len() as f32)
            }
        };

        // drivers
        let body = bone(0).unwrap();
        let mapped_of = |k: usize| b.iter().position(|x| *x == Some(k));
        let eps = 0.01 * head_height;
        let mut drivers = vec![Driver::Static; n];
        for k in 0..n {
            if let Some(j) = mapped_of(k) {
                drivers[k] = Driver::Bone(j);
                continue;
            }
            if !src.descends_from(k, body) {
                continue; // Static
            }
            let parent = src.joints[k].parent.expect("below the pelvis");
            // co-located with a mapped sibling
            if let Some(j) = (0..NUM_JOINTS).find(|&j| {
                bone(j).is_some_and(|s| {
                    s != k
                        && src.joints[s].parent == Some(parent)
                        && (bind_pos[s] - bind_pos[k]).length() < eps
                })
            }) {
                drivers[k] = Driver::With(j);
                continue;
            }
            // between two mapped joints on a chain
            let mut a = Some(parent);
            while let Some(x) = a {
                if mapped_of(x).is_some() {
                    break;
                }
                a = src.joints[x].parent;
            }
            let a = a.expect("the pelvis is mapped");
            let ja = mapped_of(a).unwrap();
            let below: Vec<usize> = (0..NUM_JOINTS)
                .filter(|&j| bone(j).is_some_and(|d| src.descends_from(d, k)) && !map.detached[j])
                .collect();
            // the nearest mapped descendant along the SMPL chain from ja
            if let Some(&jd) = below.iter().min_by_key(|&&j| {
                let mut d = 0;
                let mut x = Some(j);
                while let Some(y) = x {
                    if y == ja {
                        break;
                    }
                    d += 1;
                    x = PARENTS[y];
                }
                if x.is_none() { usize::MAX } else { d }
            }) {
                let d = bone(jd).unwrap();
                let l1 = (bind_pos[k] - bind_pos[a]).length();
                let l2 = (bind_pos[d] - bind_pos[k]).length();
                // along a limb (an inline twist bone: Rigify's `upper_arm.L.001`) the segment is
                // rigid with its upper joint, the bend is at the joint below; along the spine and
                // neck the bend is shared by place
                let limb = PARENTS[jd] == Some(ja) && !matches!(ja, 0 | 3 | 6 | 9 | 12);
                let f = if limb {
                    0.0
                } else if l1 + l2 > 0.0 {
                    l1 / (l1 + l2)
                } else {
                    0.5
                };
                drivers[k] = Driver::Between {
                    from: ja,
                    to: jd,
                    f,
                };
                continue;
            }
            drivers[k] = Driver::Follow;
        }

        // the T-posed reference pose, in an order where every anchor comes first
        let anchors: Vec<Option<usize>> = (0..n)
            .map(|k| match drivers[k] {
                Driver::Bone(j) if map.detached[j] => {
                    let mut x = PARENTS[j];
                    while let Some(y) = x {
                        if bone(y).is_some() {
                            return bone(y);
                        }
                        x = PARENTS[y];
                    }
                    src.joints[k].parent
                }
                _ => src.joints[k].parent,
            })
            .collect();
        let mut order = Vec::with_capacity(n);
        let mut placed = vec![false; n];
        while order.len() < n {
            let before = order.len();
            for k in 0..n {
                let ready = |x: Option<usize>| x.is_none_or(|x| placed[x]);
                if !placed[k] && ready(anchors[k]) && ready(src.joints[k].parent) {
                    placed[k] = true;
                    order.push(k);
                }
            }
            if order.len() == before {
                return Err(bad("the bones hang from each other in a loop".into()));
            }
        }
        let mut ref_rot = bind_rot.clone();
        let mut ref_pos = bind_pos.clone();
        let down = w * Vec3::NEG_Y;
        let mut pelvis_kept = false;
        for &k in &order {
            if matches!(drivers[k], Driver::Static) {
                continue;
            }
            let delta = match anchors[k] {
                Some(q) => ref_rot[q] * bind_rot[q].inverse(),
                None => Quat::IDENTITY,
            };
            ref_rot[k] = (delta * bind_rot[k]).normalize();
            if let Some(q) = anchors[k] {
                ref_pos[k] = ref_pos[q] + delta * (bind_pos[k] - bind_pos[q]);
            }
            if matches!(drivers[k], Driver::Bone(_)) && aim_of[k].is_none() {
                // a mapped end (head, toes, an ankle without toes) keeps its bind orientation
                // in the world: the file's head looks ahead and its feet are flat, as SMPL's are
                // at rest, whatever the bones above it were swung by
                ref_rot[k] = bind_rot[k];
            }
            if let Some((target, dir)) = aim_of[k] {
                let tip = match target {
                    Tip::HandCentre => hand_centre(k),
                    Tip::Joint(t) => Some(bind_pos[t]),
                    Tip::Point(p) => Some(p),
                };
                if let Some(tip) = tip {
                    let cur = delta * (tip - bind_pos[k]);
                    // the body stands upright in its bind pose, so a pelvis bone pointing far
                    // from SMPL's pelvis → spine direction is a different bone layout, not a
                    // different pose (RobotExpressive's `Body` lies above its spine `Hips`):
                    // swinging it would turn the torso mesh it carries over
                    let layout = k == body
                        && cur.normalize_or_zero().dot(dir) < PELVIS_MAX_SWING.to_radians().cos();
                    pelvis_kept |= layout;
                    if cur.length() > 1e-6 * head_height && !layout {
                        let s = Quat::from_rotation_arc(cur.normalize(), dir);
                        ref_rot[k] = (s * ref_rot[k]).normalize();
                    }
                }
            }
            if matches!(drivers[k], Driver::Follow)
                && let (Some(f), Some(q)) = (finger_of(&src.joints[k].name), anchors[k])
            {
                // a relaxed hand: curl about the axis across the finger, towards the palm
                let tip = (0..n)
                    .find(|&x| src.joints[x].parent == Some(k))
                    .map(|x| bind_pos[x] - bind_pos[k]);
                let dir = tip.unwrap_or(bind_pos[k] - bind_pos[q]);
                let dir = (ref_rot[k] * bind_rot[k].inverse() * dir).normalize_or_zero();
                let axis = dir.cross(down).normalize_or_zero();
                if axis != Vec3::ZERO {
                    let a = if f == Finger::Thumb { CURL.0 } else { CURL.1 };
                    ref_rot[k] = (Quat::from_axis_angle(axis, a) * ref_rot[k]).normalize();
                }
            }
        }

        // the skeleton: mapped joints' reference positions in the body frame; a missing joint
        // sits on the nearest mapped joint below it (along AIM), a missing toe ahead of the
        // ankle like SMPL's, scaled by leg length
        let to_body = w.inverse();
        let mut pos = [Vec3::ZERO; NUM_JOINTS];
        let mut missing = [false; NUM_JOINTS];
        // a virtual limb joint moves rigidly with the limb bone it ends (in the reference too)
        let carrier = |j: usize| limb_carrier(&b, j);
        let mut virtual_ref = [None; NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            match (bone(j), virt[j]) {
                (Some(k), _) => pos[j] = to_body * (ref_pos[k] - ref_pos[body]),
                (None, Some(v)) => {
                    let k = carrier(j).expect("a virtual joint ends a bone");
                    let r = ref_pos[k] + ref_rot[k] * bind_rot[k].inverse() * (v - bind_pos[k]);
                    virtual_ref[j] = Some(r);
                    pos[j] = to_body * (r - ref_pos[body]);
                }
                (None, None) => missing[j] = true,
            }
        }
        let leg = |p: &[Vec3; NUM_JOINTS]| {
            0.5 * ((p[4] - p[1]).length()
                + (p[7] - p[4]).length()
                + (p[5] - p[2]).length()
                + (p[8] - p[5]).length())
        };
        let ratio = leg(&pos) / smpl.leg_length();
        for j in (0..NUM_JOINTS).rev() {
            if !missing[j] {
                continue;
            }
            if j == 10 || j == 11 {
                pos[j] = pos[j - 3] + smpl.offsets[j] * ratio;
                continue;
            }
            let mut c = AIM[j];
            while let Some(cj) = c {
                if !missing[cj] {
                    break;
                }
                c = AIM[cj];
            }
            pos[j] = c.map_or(pos[PARENTS[j].unwrap()], |cj| pos[cj]);
        }
        let mut offsets = [Vec3::ZERO; NUM_JOINTS];
        for j in 1..NUM_JOINTS {
            offsets[j] = pos[j] - pos[PARENTS[j].unwrap()];
        }
        let skeleton = Skeleton::from_offsets(offsets);
        let sole_rel = sole - ref_pos[body].dot(up);
        let soles = Soles {
            ankle: 0.5 * (pos[7].y + pos[8].y) - sole_rel,
            toe: 0.5 * (pos[10].y + pos[11].y) - sole_rel,
        };
        let weights_need_normalising = src.max_weight_sum() > 1.001;
        Ok(Self {
            source: src,
            map,
            body_to_scene: w,
            facing,
            arm_angle,
            skeleton,
            soles,
            head_height,
            weights_need_normalising,
            missing,
            virtual_ref,
            pelvis_kept,
            ref_rot,
            ref_pos,
            drivers,
            order,
            anchors,
            leg: leg_mask,
        })
    }

    /// Moves half of each missing SMPL joint's local rotation to its parent (see the module
    /// docs): call on the model's local rotations before the solve. Joint 0 is global.
    pub fn share_missing(&self, local: &mut [Quat; NUM_JOINTS]) {
        share_missing(&self.missing, local);
    }

    /// The character's pose for an SMPL-22 pose: `global` are the SMPL joints' global rotations
    /// in the body frame (the avatar's world orientation), `pelvis` the pelvis position in the
    /// body frame relative to the character's root, in the skeleton's units. With `targets`, the
    /// character's own arms and legs are solved (two-bone IK) so its wrists and ankles are
    /// exactly where the solved skeleton's are, and no leg joint is below the floor.
    pub fn pose(
        &self,
        global: &[Quat; NUM_JOINTS],
        pelvis: Vec3,
        targets: Option<&PoseTargets>,
    ) -> CharacterPose {
        let w = self.body_to_scene;
        let deltas: [Quat; NUM_JOINTS] =
            std::array::from_fn(|j| (w * global[j] * w.inverse()).normalize());
        let Some(t) = targets else {
            return self.pose_from_deltas(&deltas, w * pelvis, None);
        };
        let mut out = self.solve_limbs(deltas, pelvis, t, 0.0);
        if let Some(floor) = t.floor {
            let lowest = self.lowest_leg_point(&out);
            if lowest < floor {
                out = self.solve_limbs(deltas, pelvis, t, floor - lowest);
            }
        }
        out
    }

    /// The lowest joint of the legs (below the knees), height in the body frame.
    pub fn lowest_leg_point(&self, pose: &CharacterPose) -> f32 {
        let to_body = self.body_to_scene.inverse();
        pose.positions
            .iter()
            .zip(&self.leg)
            .filter(|(_, leg)| **leg)
            .map(|(p, _)| (to_body * *p).y)
            .fold(f32::INFINITY, f32::min)
    }

    fn solve_limbs(
        &self,
        mut deltas: [Quat; NUM_JOINTS],
        pelvis: Vec3,
        t: &PoseTargets,
        lift: f32,
    ) -> CharacterPose {
        let w = self.body_to_scene;
        let up = Vec3::Y * lift;
        let pelvis_s = w * (pelvis + up);
        let mut stretch = vec![1.0f32; self.source.joints.len()];
        let out = self.pose_from_deltas(&deltas, pelvis_s, None);
        let goals = [t.wrists[0], t.wrists[1], t.ankles[0] + up, t.ankles[1] + up];
        // first the bone lengths a goal out of reach needs (within max_stretch), then the IK
        let mut stretched = false;
        for (c, goal) in LIMBS.iter().zip(goals) {
            let Some(ks) = self.chain_bones(c) else {
                continue;
            };
            let p = |i: usize| out.positions[ks[i]];
            let (u, l) = ((p(1) - p(0)).length(), (p(2) - p(1)).length());
            let d = (w * goal - p(0)).length();
            let m = t.max_stretch.max(0.0);
            let (ku, kl) = if d > u + l {
                let k = (d / (u + l)).min(1.0 + m);
                (k, k)
            } else if d < (u - l).abs() {
                // too close for the longer bone: shorten it
                if u > l {
                    (((l + d) / u).max(1.0 - m), 1.0)
                } else {
                    (1.0, ((u + d) / l).max(1.0 - m))
                }
            } else {
                (1.0, 1.0)
            };
            if ku == 1.0 && kl == 1.0 {
                continue;
            }
            stretched = true;
            // every joint from below the first bone to the middle one, then to the end one
            for (from, to, k) in [(ks[0], ks[1], ku), (ks[1], ks[2], kl)] {
                let mut x = to;
                while x != from {
                    stretch[x] *= k;
                    match self.source.joints[x].parent {
                        Some(pp) => x = pp,
                        None => break,
                    }
                }
            }
        }
        let out = if stretched {
            self.pose_from_deltas(&deltas, pelvis_s, Some(&stretch))
        } else {
            out
        };
        for (c, goal) in LIMBS.iter().zip(goals) {
            let goal = w * goal;
            let Some(ks) = self.chain_bones(c) else {
                self.aim_short_limb(&out, &mut deltas, c, goal);
                continue;
            };
            let chain = Chain {
                rotations: [0, 1, 2].map(|i| out.global_rotations[ks[i]]),
                positions: [0, 1, 2].map(|i| out.positions[ks[i]]),
            };
            two_bone(&chain, goal, &mut deltas, c);
        }
        let mut out = self.pose_from_deltas(&deltas, pelvis_s, stretched.then_some(&stretch[..]));
        out.stretch = stretch;
        out
    }

    fn pose_from_deltas(
        &self,
        deltas: &[Quat; NUM_JOINTS],
        pelvis_s: Vec3,
        stretch: Option<&[f32]>,
    ) -> CharacterPose {
        let src = &self.source;
        let n = src.joints.len();
        let mut grot = vec![Quat::IDENTITY; n];
        let mut gaff = vec![Affine3A::IDENTITY; n];
        let mut rotations = vec![Quat::IDENTITY; n];
        let mut translations = vec![Vec3::ZERO; n];
        let body = self.map.bones[0].unwrap();
        for &k in &self.order {
            let jt = &src.joints[k];
            let parent_aff = match jt.parent {
                Some(p) => gaff[p] * jt.pre,
                None => jt.pre,
            };
            let parent_rot = rot(&parent_aff);
            let want = match self.drivers[k] {
                Driver::Bone(j) | Driver::With(j) => Some(deltas[j] * self.ref_rot[k]),
                Driver::Between { from, to, f } => {
                    Some(deltas[from].slerp(deltas[to], f) * self.ref_rot[k])
                }
                Driver::Follow => {
                    let p = jt.parent.expect("below the pelvis");
                    Some(grot[p] * self.ref_rot[p].inverse() * self.ref_rot[k])
                }
                Driver::Static => None,
            };
            let local_rot = match want {
                Some(q) => (parent_rot.inverse() * q.normalize()).normalize(),
                None => jt.rotation,
            };
            let mut t = jt.translation * stretch.map_or(1.0, |s| s[k]);
            let target = if k == body {
                Some(pelvis_s)
            } else if let Driver::Bone(j) = self.drivers[k]
                && self.map.detached[j]
                && let Some(a) = self.anchors[k]
            {
                // moved with its SMPL parent's bone, rigidly from the reference
                let pa: Vec3 = gaff[a].translation.into();
                Some(pa + grot[a] * self.ref_rot[a].inverse() * (self.ref_pos[k] - self.ref_pos[a]))
            } else {
                None
            };
            if let Some(p) = target {
                t = parent_aff.inverse().transform_point3(p);
            }
            rotations[k] = local_rot;
            translations[k] = t;
            gaff[k] =
                parent_aff * Affine3A::from_scale_rotation_translation(jt.scale, local_rot, t);
            grot[k] = rot(&gaff[k]);
        }
        CharacterPose {
            rotations,
            translations,
            global_rotations: grot,
            positions: gaff.iter().map(|a| a.translation.into()).collect(),
            stretch: stretch.map_or_else(|| vec![1.0; n], <[f32]>::to_vec),
        }
    }

    /// A limb without all three bones (see [`CharacterRig::virtual_ref`]): two bones ending in a
    /// virtual joint are solved like a full limb with that end; one bone (to a mapped or
    /// virtual end) is turned so its end points at the goal.
    fn aim_short_limb(
        &self,
        out: &CharacterPose,
        deltas: &mut [Quat; NUM_JOINTS],
        c: &[usize; 3],
        goal: Vec3,
    ) {
        let b = &self.map.bones;
        let Some(k0) = b[c[0]] else { return };
        // where the limb ends now: its end bone, or the virtual end carried by its last bone
        let Some(end) = self.joint_position(out, c[2]) else {
            return;
        };
        if let Some(k1) = b[c[1]] {
            let chain = Chain {
                rotations: [
                    out.global_rotations[k0],
                    out.global_rotations[k1],
                    out.global_rotations[k1],
                ],
                positions: [out.positions[k0], out.positions[k1], end],
            };
            two_bone(&chain, goal, deltas, c);
        } else {
            let from = out.positions[k0];
            let (have, want) = (
                (end - from).normalize_or_zero(),
                (goal - from).normalize_or_zero(),
            );
            if have != Vec3::ZERO && want != Vec3::ZERO {
                let turn = Quat::from_rotation_arc(have, want);
                deltas[c[0]] = (turn * deltas[c[0]]).normalize();
            }
        }
    }

    /// Where SMPL joint `j` is on the character in `pose` (scene space): its bone's position, or
    /// for a limb joint the rig has no bone for, its virtual point carried by the limb's last
    /// bone ([`CharacterRig::virtual_ref`]); `None` for other joints the rig lacks.
    pub fn joint_position(&self, pose: &CharacterPose, j: usize) -> Option<Vec3> {
        let b = &self.map.bones;
        if let Some(k) = b[j] {
            return pose.positions.get(k).copied();
        }
        let v = self.virtual_ref[j]?;
        let k = limb_carrier(b, j)?;
        Some(
            pose.positions[k]
                + pose.global_rotations[k] * self.ref_rot[k].inverse() * (v - self.ref_pos[k]),
        )
    }

    /// The character's bones of three SMPL joints, if all are mapped.
    fn chain_bones(&self, c: &[usize; 3]) -> Option<[usize; 3]> {
        Some([
            self.map.bones[c[0]]?,
            self.map.bones[c[1]]?,
            self.map.bones[c[2]]?,
        ])
    }

    /// The reference (T-posed) global rotation and position of joint `k` (scene space).
    pub fn reference(&self, k: usize) -> (Quat, Vec3) {
        (self.ref_rot[k], self.ref_pos[k])
    }
}

/// Two-bone IK of `chain` (the SMPL joints `c`) to `goal`: the two upper bones take the IK's
/// turn; the end joint keeps its global rotation (its delta is global).
fn two_bone(chain: &Chain, goal: Vec3, deltas: &mut [Quat; NUM_JOINTS], c: &[usize; 3]) {
    let target = IkTarget {
        position: goal,
        rotation: None,
        hint: Some(chain.positions[1]),
    };
    let solved = solve_two_bone(chain, &target, &TwoBoneSettings { soft: 1.0 });
    for i in 0..2 {
        let turn = solved.rotations[i] * chain.rotations[i].inverse();
        deltas[c[i]] = (turn * deltas[c[i]]).normalize();
    }
}

/// Moves half of the local rotation of each SMPL joint `missing` marks to its parent (not the
/// toes, whose rotation nothing shows): a rig with two spine bones bends like three.
pub fn share_missing(missing: &[bool; NUM_JOINTS], local: &mut [Quat; NUM_JOINTS]) {
    for j in 1..NUM_JOINTS {
        if !missing[j] || matches!(j, 10 | 11) {
            continue;
        }
        let p = PARENTS[j].expect("non-root");
        if missing[p] {
            continue;
        }
        let half = Quat::IDENTITY.slerp(local[j], 0.5).normalize();
        local[p] = (local[p] * half).normalize();
        local[j] = (half.inverse() * local[j]).normalize();
    }
}

/// Why a character cannot be bound.
#[derive(Debug, thiserror::Error)]
pub enum BindError {
    /// The file.
    #[error(transparent)]
    Source(#[from] crate::source::SourceError),
    /// The bones.
    #[error(transparent)]
    Bones(#[from] BoneError),
    /// The bind pose.
    #[error("{origin}: {what}")]
    Pose {
        /// The file.
        origin: String,
        /// What is wrong.
        what: String,
    },
}
