//! Retargeting a BVH skeleton to SMPL-22.
//!
//! **What it reproduces.** For every mapped SMPL joint `j` driven by source joint `s(j)`, the SMPL
//! joint's global orientation is the source's, up to a constant rest-pose alignment `C_j`:
//!
//! `G_smpl[j](t) = W · G_src[s(j)](t) · C_j`
//!
//! where `W` takes the source world to the model frame (for Y-up files it is
//! [`sage_body::frames`]' Bevy→model rotation, since a BVH world is Y up like Bevy's) and `C_j` is
//! computed once from a *reference pose* of the source: its rest pose (all rotations zero) when
//! that is a standing body, else the most standing frame of the motion ([`crate::reference`]
//! says how it is chosen, and how a quirks row or map file names one). With `R` the reference's
//! source global rotations, `C_j = R[s(j)]⁻¹ · A_j`, where `A_j` is the SMPL joint's wanted
//! global orientation at the reference (source world), built as follows:
//!
//! * the source *body frame* `B` (left = left hip − right hip, up = pelvis → head, forward =
//!   left × up) is matched to SMPL's, so a source at rest facing any direction maps to SMPL facing
//!   +Z in its body frame;
//! * single-chain joints (thighs, shins, ankles, spine, neck, collars, arms) additionally get the
//!   smallest swing taking the SMPL rest bone direction onto the source's rest bone direction
//!   (`A_j = swing · B`), so a source rest pose that is not a T-pose (CMU's splayed legs, an
//!   A-pose) is handled; twist follows the source joint exactly;
//! * the pelvis and spine3 (three children each) use a TRIAD fit: pelvis→spine primary, hip→hip
//!   secondary; spine3→neck primary, shoulder→shoulder secondary;
//! * leaves — head 15, wrists 20/21, feet 10/11 — take the source joint's global orientation
//!   through the body-frame alignment alone (`A_j = B`) at a rest pose, and their parent's
//!   `A` at a reference frame (a straight wrist, head and toes there; the body frame only fits a
//!   T-pose).
//!
//! Then, per frame, each single-chain joint's bone is swung (no twist change) onto the source
//! segment between the two mapped joints, which absorbs source joints SMPL does not have (e.g.
//! CMU's `Neck`, Daz's `lButtock`) so bone directions match frame by frame.
//!
//! **Unmapped SMPL joints.** An unmapped joint between two mapped ones (e.g. `spine2` when the
//! source has two spine joints) gets an equal share of the relative rotation between them: with
//! `k` unmapped joints between mapped `a` and `b`, each takes `slerp(I, G_a⁻¹ G_b, 1/(k+1))`. An
//! unmapped leaf (e.g. `left_foot` for a source without toes) takes the global orientation of its
//! parent's source joint through the leaf alignment; its parent's bone is aimed at the source
//! joint's `End Site` when there is one.
//!
//! **Root translation.** Positions are converted to the model frame and scaled by
//! `SMPL leg length / source leg length` (hip→knee + knee→ankle, averaged over both legs, at
//! rest), so file units cancel out. The SMPL hip centre (midpoint of joints 1 and 2) is placed on
//! the scaled source hip centre, and the pelvis above it by SMPL's own rest offset turned with the
//! pelvis: skeletons put their root joint at different heights (CMU MotionBuilder at the hips, Daz
//! at the buttocks), but with equal leg lengths the feet then meet the floor where the source's
//! do, and skate no more than the source's.

use crate::bvh::Bvh;
use crate::clip::Clip;
use crate::reference::{ChosenReference, Reference, choose_reference};
use crate::skeleton_map::SkeletonMap;
use glam::{Mat3, Quat, Vec3};
use sage_body::skeleton::PARENTS;
use sage_body::{NUM_JOINTS, Skeleton, forward_kinematics, global_to_local};

/// SMPL leaves that take the source orientation as it is.
pub const LEAF_JOINTS: [usize; 5] = [10, 11, 15, 20, 21];

/// The SMPL child each single-chain joint's bone points to (`None`: leaf or multi-child).
const MAIN_CHILD: [Option<usize>; NUM_JOINTS] = [
    None,
    Some(4),
    Some(5),
    Some(6),
    Some(7),
    Some(8),
    Some(9),
    Some(10),
    Some(11),
    None,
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

/// A retarget problem.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RetargetError {
    /// The map misses a required joint.
    #[error(transparent)]
    Map(#[from] crate::skeleton_map::MapError),
    /// The source rest pose is degenerate (e.g. hips on top of each other).
    #[error("source rest pose is degenerate: {0}")]
    Degenerate(String),
    /// Nothing to retarget.
    #[error("no frames left to retarget (file has {0}, {1} dropped)")]
    NoFrames(usize, usize),
    /// No pose of the file can serve as the reference ([`crate::reference`]).
    #[error("no reference pose: {0}")]
    Reference(String),
    /// The clip would last longer than [`MAX_CLIP_HOURS`] at its frame time (a corrupt
    /// `Frame Time`); resampling it would allocate without bound.
    #[error(
        "{frames} frames at a frame time of {frame_time} s last {hours:.3e} h, over {MAX_CLIP_HOURS} h: the frame time looks wrong"
    )]
    TooLong {
        /// Frames in the file.
        frames: usize,
        /// Its frame time, seconds.
        frame_time: f64,
        /// How long that lasts.
        hours: f64,
    },
}

/// The longest clip an import accepts, hours (motion capture takes are minutes long).
pub const MAX_CLIP_HOURS: f64 = 24.0;

/// How the target bone of a single-chain joint is found in the source.
#[derive(Clone, Copy, Debug)]
enum Aim {
    /// Towards a mapped SMPL joint `b` (SMPL direction in `j`'s frame).
    Joint { b: usize, smpl_dir: Vec3 },
    /// Towards the `End Site` of `j`'s source joint.
    EndSite { end: Vec3, smpl_dir: Vec3 },
    /// Orientation only.
    None,
}

/// A retargeter prepared for one source hierarchy.
#[derive(Clone, Debug)]
pub struct Retargeter {
    map: SkeletonMap,
    target: Skeleton,
    world: Quat,
    y_up: bool,
    align: [Quat; NUM_JOINTS],
    driver: [Option<usize>; NUM_JOINTS],
    aim: [Aim; NUM_JOINTS],
    /// `SMPL leg length / source leg length`.
    pub scale: f32,
    /// Source leg length at rest, file units.
    pub source_leg_length: f32,
    /// SMPL pelvis minus hip centre at rest (SMPL body frame).
    pelvis_from_hips: Vec3,
    /// The source pose the alignment was computed from.
    pub reference: ChosenReference,
    /// Twists (SMPL joint, degrees) [`Self::calibrate_hinges`] applied; empty if it did not run.
    pub hinge_twists: Vec<(usize, f32)>,
}

fn triad(p_from: Vec3, s_from: Vec3, p_to: Vec3, s_to: Vec3) -> Option<Quat> {
    let frame = |p: Vec3, s: Vec3| -> Option<Mat3> {
        let u = p.try_normalize()?;
        let v = (s - s.dot(u) * u).try_normalize()?;
        Some(Mat3::from_cols(u, v, u.cross(v)))
    };
    let a = frame(p_from, s_from)?;
    let b = frame(p_to, s_to)?;
    Some(Quat::from_mat3(&(b * a.transpose())).normalize())
}

/// The principal eigenvector of a symmetric positive semi-definite 3×3 matrix (power
/// iteration) and its eigenvalue's share of the trace; `None` for a zero matrix.
fn principal_axis(m: Mat3) -> Option<(Vec3, f32)> {
    let trace = m.x_axis.x + m.y_axis.y + m.z_axis.z;
    if trace <= 1e-9 {
        return None;
    }
    // start from the largest column, which is never orthogonal to the principal axis
    let mut v = [m.x_axis, m.y_axis, m.z_axis]
        .into_iter()
        .max_by(|a, b| a.length_squared().total_cmp(&b.length_squared()))?
        .try_normalize()?;
    for _ in 0..50 {
        v = (m * v).try_normalize()?;
    }
    Some((v, v.dot(m * v) / trace))
}

fn body_frame(left: Vec3, up: Vec3) -> Option<Mat3> {
    let up = up.try_normalize()?;
    let left = (left - left.dot(up) * up).try_normalize()?;
    Some(Mat3::from_cols(left, up, left.cross(up)))
}

impl Retargeter {
    /// Prepares the alignment from the reference pose [`Reference::Auto`] picks (the rest pose
    /// when it is a standing body). `target` is the SMPL skeleton whose proportions the output
    /// uses (normally [`Skeleton::smpl_mean`]).
    pub fn new(bvh: &Bvh, map: SkeletonMap, target: Skeleton) -> Result<Self, RetargetError> {
        Self::with_reference(bvh, map, target, Reference::Auto)
    }

    /// Prepares the alignment from the reference pose `reference` names (see
    /// [`crate::reference`]). When that is a frame of the motion (not the rest pose), the limb
    /// twists are then calibrated on the knee and elbow hinges ([`Self::calibrate_hinges`]).
    pub fn with_reference(
        bvh: &Bvh,
        map: SkeletonMap,
        target: Skeleton,
        reference: Reference,
    ) -> Result<Self, RetargetError> {
        let mut r = Self::uncalibrated(bvh, map, target, reference)?;
        if r.reference.frame.is_some() {
            r.calibrate_hinges(bvh);
        }
        Ok(r)
    }

    /// [`Self::with_reference`] without the hinge calibration (for measuring what it does).
    pub fn uncalibrated(
        bvh: &Bvh,
        map: SkeletonMap,
        target: Skeleton,
        reference: Reference,
    ) -> Result<Self, RetargetError> {
        map.check()?;
        let chosen = choose_reference(bvh, &map, reference).map_err(RetargetError::Reference)?;
        let s = |j: usize| map.source[j];
        let req = |j: usize| map.source[j].expect("required joint checked");
        // `rest`: the reference pose's joint positions (the file's rest pose, or a frame).
        let (ref_g, rest) = bvh.global_pose(chosen.frame);
        let off = target.offsets;
        let smpl_rest = target.rest_positions();

        // Body frames: source rest and SMPL rest.
        let head = rest[req(15)];
        let b_src =
            body_frame(rest[req(1)] - rest[req(2)], head - rest[req(0)]).ok_or_else(|| {
                RetargetError::Degenerate("hips coincide or head is level with the pelvis".into())
            })?;
        let b_smpl = body_frame(smpl_rest[1] - smpl_rest[2], smpl_rest[15] - smpl_rest[0])
            .expect("SMPL rest is not degenerate");
        let body = Quat::from_mat3(&(b_src * b_smpl.transpose())).normalize();

        // World: the source axis nearest to its body's up is mapped to model +Z.
        let up = b_src.y_axis;
        let axes = [Vec3::X, Vec3::Y, Vec3::Z, -Vec3::X, -Vec3::Y, -Vec3::Z];
        let up_axis = axes
            .into_iter()
            .max_by(|a, b| a.dot(up).total_cmp(&b.dot(up)))
            .expect("six axes");
        let y_up = up_axis == Vec3::Y;
        let world = if y_up {
            sage_body::BEVY_TO_MODEL
        } else {
            Quat::from_rotation_arc(up_axis, Vec3::Z)
        };

        let mut align = [body; NUM_JOINTS];
        let mut driver = [None; NUM_JOINTS];
        let mut aim = [Aim::None; NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            driver[j] = s(j);
            if let Some(c) = MAIN_CHILD[j] {
                let a = if s(c).is_some() {
                    Aim::Joint {
                        b: c,
                        smpl_dir: off[c],
                    }
                } else if let Some(c2) = MAIN_CHILD[c].filter(|&c2| s(c2).is_some()) {
                    Aim::Joint {
                        b: c2,
                        smpl_dir: off[c] + off[c2],
                    }
                } else if let Some(end) = s(j).and_then(|sj| bvh.joints[sj].end_site) {
                    Aim::EndSite {
                        end,
                        smpl_dir: off[c],
                    }
                } else {
                    Aim::None
                };
                aim[j] = a;
                if let Some(sj) = s(j) {
                    let src_dir = match a {
                        Aim::Joint { b, .. } => Some(rest[req(b)] - rest[sj]),
                        Aim::EndSite { end, .. } => Some(ref_g[sj] * end),
                        Aim::None => None,
                    };
                    let smpl_dir = match a {
                        Aim::Joint { smpl_dir, .. } | Aim::EndSite { smpl_dir, .. } => smpl_dir,
                        Aim::None => Vec3::ZERO,
                    };
                    if let Some(d) = src_dir.filter(|d| d.length() > 1e-6) {
                        align[j] = sage_body::rotation::swing_between(body * smpl_dir, d) * body;
                    } else {
                        aim[j] = Aim::None;
                    }
                }
            }
        }
        // The first mapped joint of `chain` whose source position differs from `from`'s.
        let first_apart = |from: usize, chain: &[usize]| -> Option<usize> {
            let sf = rest[s(from)?];
            chain
                .iter()
                .copied()
                .find(|&c| s(c).is_some_and(|sc| (rest[sc] - sf).length() > 1e-6))
        };
        // Pelvis: spine primary, hips secondary.
        if let Some(b) = first_apart(0, &[3, 6, 9, 12, 15])
            && let Some(q) = triad(
                smpl_rest[b] - smpl_rest[0],
                smpl_rest[1] - smpl_rest[2],
                rest[req(b)] - rest[req(0)],
                rest[req(1)] - rest[req(2)],
            )
        {
            align[0] = q;
        }
        // Spine3: neck (or head) primary, shoulders secondary.
        if let Some(b) = s(9).and_then(|_| first_apart(9, &[12, 15]))
            && let Some(q) = triad(
                smpl_rest[b] - smpl_rest[9],
                smpl_rest[16] - smpl_rest[17],
                rest[req(b)] - rest[s(9).expect("mapped")],
                rest[req(16)] - rest[req(17)],
            )
        {
            align[9] = q;
        }
        // Unmapped leaves follow their parent's source joint.
        for &j in &LEAF_JOINTS {
            if driver[j].is_none() {
                driver[j] = PARENTS[j].and_then(&s);
                align[j] = body;
            }
        }
        if chosen.frame.is_some() {
            // A frame of the motion: the leaves sit straight on their parent bone there (wrist
            // on forearm, head on neck, toes on foot), not in the body frame, which only fits a
            // T-pose.
            for &j in &LEAF_JOINTS {
                let parent = PARENTS[j].expect("leaves have parents");
                align[j] = align[parent];
            }
        }
        // So far `align` is the SMPL joint's global orientation at the reference, in the source
        // world; the alignment is relative to the source joint's orientation there (identity at
        // the rest pose, skipped so rest-pose imports stay bit-identical to before).
        if chosen.frame.is_some() {
            for j in 0..NUM_JOINTS {
                if let Some(d) = driver[j] {
                    align[j] = (ref_g[d].conjugate() * align[j]).normalize();
                }
            }
        }
        let leg = |h: usize, k: usize, a: usize| {
            (rest[req(k)] - rest[req(h)]).length() + (rest[req(a)] - rest[req(k)]).length()
        };
        let source_leg_length = 0.5 * (leg(1, 4, 7) + leg(2, 5, 8));
        if source_leg_length <= 1e-6 {
            return Err(RetargetError::Degenerate("legs have zero length".into()));
        }
        Ok(Retargeter {
            scale: target.leg_length() / source_leg_length,
            source_leg_length,
            pelvis_from_hips: smpl_rest[0] - 0.5 * (smpl_rest[1] + smpl_rest[2]),
            map,
            target,
            world,
            y_up,
            align,
            driver,
            aim,
            reference: chosen,
            hinge_twists: Vec::new(),
        })
    }

    /// Calibrates the twist of the upper arms and forearms on the motion's own elbow hinges.
    /// At a reference *frame* the alignment assumes each limb's twist is the smallest swing
    /// from the SMPL T-pose; for legs standing straight that holds, but hanging arms turn
    /// inwards by a varying amount. An elbow bends about one axis: over the frames where the
    /// source forearm has turned more than [`HINGE_MIN_BEND`] from where it was at the
    /// reference, relative to the upper arm, the turn's axis is gathered in the source upper
    /// arm's and forearm's frames (`Rel(t)·Rel(ref)⁻¹` and `Rel(ref)⁻¹·Rel(t)` with
    /// `Rel = G_upper⁻¹·G_fore`), and the principal axis of each set is turned, about the SMPL
    /// bone, onto SMPL's elbow hinge (the canonical Y axis of the T-posed arm), whichever sign
    /// is nearer. The wrists get their forearm's correction, so they stay straight at the
    /// reference. Arms with fewer than 10 such frames, or whose axes do not agree (principal
    /// share under 0.8), are left alone. The applied twists are in [`Self::hinge_twists`].
    /// Knees are not calibrated: legs standing straight meet the standing assumption, and the
    /// retarget report's hinge check shows them within the CMU rest-pose rigs' range.
    pub fn calibrate_hinges(&mut self, bvh: &Bvh) {
        const CHAINS: [(usize, usize, usize); 2] = [(16, 18, 20), (17, 19, 21)];
        let Some(reference) = self.reference.frame else {
            return;
        };
        let src = |j: usize| self.map.source[j].expect("limb joints are required");
        let (g_ref, _) = bvh.global_pose(Some(reference));
        let rel_ref: Vec<Quat> = CHAINS
            .iter()
            .map(|&(a, b, _)| g_ref[src(a)].conjugate() * g_ref[src(b)])
            .collect();
        let stride = bvh.num_frames.div_ceil(600).max(1);
        // Per chain: scatter matrices of the bend axis in the source upper and lower joint frames.
        let mut scatter = [(Mat3::ZERO, Mat3::ZERO, 0usize); 2];
        let min_bend = HINGE_MIN_BEND.to_radians();
        let outer = |v: Vec3| Mat3::from_cols(v * v.x, v * v.y, v * v.z);
        for f in (0..bvh.num_frames).step_by(stride) {
            let (g, _) = bvh.global_pose(Some(f));
            for (c, &(a, b, _)) in CHAINS.iter().enumerate() {
                let rel = g[src(a)].conjugate() * g[src(b)];
                // Rel(t)·Rel(ref)⁻¹ turns about the hinge seen from the upper joint,
                // Rel(ref)⁻¹·Rel(t) about the hinge seen from the lower one.
                let (up_axis, angle) = (rel * rel_ref[c].conjugate()).to_axis_angle();
                let (low_axis, _) = (rel_ref[c].conjugate() * rel).to_axis_angle();
                let angle = angle.min(std::f32::consts::TAU - angle);
                if angle < min_bend {
                    continue;
                }
                scatter[c].0 += outer(up_axis);
                scatter[c].1 += outer(low_axis);
                scatter[c].2 += 1;
            }
        }
        self.hinge_twists.clear();
        for (c, &(a, b, e)) in CHAINS.iter().enumerate() {
            let (sa, sb, count) = scatter[c];
            if count < 10 {
                continue;
            }
            for (j, m, bone) in [
                (a, sa, self.target.offsets[b]),
                (b, sb, self.target.offsets[e]),
            ] {
                let Some((axis_src, share)) = principal_axis(m * (1.0 / count as f32)) else {
                    continue;
                };
                if share < 0.8 {
                    continue;
                }
                // the hinge in the SMPL joint's frame under the current alignment
                let n = self.align[j].conjugate() * axis_src;
                let Some(bone) = bone.try_normalize() else {
                    continue;
                };
                let flat = |x: Vec3| (x - x.dot(bone) * bone).try_normalize();
                // SMPL's elbow hinge: the canonical Y axis (up) of the T-posed arm.
                let (Some(n), Some(mut h)) = (flat(n), flat(Vec3::Y)) else {
                    continue;
                };
                if n.dot(h) < 0.0 {
                    h = -h;
                }
                // G' = G·T with T about the bone taking h to n, so that T⁻¹·n = h.
                let angle = h.cross(n).dot(bone).atan2(h.dot(n));
                let t = Quat::from_axis_angle(bone, angle);
                self.align[j] = (self.align[j] * t).normalize();
                if b == j && LEAF_JOINTS.contains(&e) {
                    self.align[e] = (self.align[e] * t).normalize();
                }
                self.hinge_twists.push((j, angle.to_degrees()));
            }
        }
    }

    /// The reference pose's global rotations and positions of every source joint (file units).
    pub fn reference_pose(&self, bvh: &Bvh) -> (Vec<Quat>, Vec<Vec3>) {
        bvh.global_pose(self.reference.frame)
    }

    /// The skeleton map in use.
    pub fn map(&self) -> &SkeletonMap {
        &self.map
    }

    /// A source-world vector in the model frame (unscaled).
    pub fn to_model_pos(&self, p: Vec3) -> Vec3 {
        if self.y_up {
            sage_body::bevy_to_model_pos(p)
        } else {
            self.world * p
        }
    }

    fn to_model_rot(&self, q: Quat) -> Quat {
        if self.y_up {
            sage_body::bevy_to_model_rot(q)
        } else {
            (self.world * q).normalize()
        }
    }

    /// Source joint positions of `frame` in the model frame, scaled to SMPL size.
    pub fn source_positions(&self, bvh: &Bvh, frame: usize) -> Vec<Vec3> {
        let (_, p) = bvh.global_pose(Some(frame));
        p.into_iter()
            .map(|x| self.to_model_pos(x) * self.scale)
            .collect()
    }

    /// The aligned source orientation `W · G_src · C_j` of every SMPL joint that has a driver.
    pub fn aligned_source_orientations(&self, g: &[Quat]) -> [Option<Quat>; NUM_JOINTS] {
        let mut out = [None; NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            out[j] = self.driver[j].map(|d| (self.to_model_rot(g[d]) * self.align[j]).normalize());
        }
        out
    }

    /// Global SMPL rotations and the pelvis position for one source frame.
    pub fn frame_global(&self, bvh: &Bvh, frame: usize) -> ([Quat; NUM_JOINTS], Vec3) {
        let (g, p) = bvh.global_pose(Some(frame));
        self.pose_global(&g, &p)
    }

    /// Global SMPL rotations and the pelvis position for a source pose given as global
    /// rotations `g` and positions `p` of every source joint (file units).
    pub fn pose_global(&self, g: &[Quat], p: &[Vec3]) -> ([Quat; NUM_JOINTS], Vec3) {
        let base = self.aligned_source_orientations(g);
        let mut out = [Quat::IDENTITY; NUM_JOINTS];
        let mapped = |j: usize| self.map.source[j].is_some();
        for j in 0..NUM_JOINTS {
            let Some(mut q) = base[j] else { continue };
            if mapped(j) {
                let sj = self.map.source[j].expect("mapped");
                let (target, smpl_dir) = match self.aim[j] {
                    Aim::Joint { b, smpl_dir } => (
                        p[self.map.source[b].expect("aim at mapped")] - p[sj],
                        smpl_dir,
                    ),
                    Aim::EndSite { end, smpl_dir } => (g[sj] * end, smpl_dir),
                    Aim::None => (Vec3::ZERO, Vec3::ZERO),
                };
                if target.length() > 1e-6 {
                    let t = self.to_model_pos(target);
                    q = (sage_body::rotation::swing_between(q * smpl_dir, t) * q).normalize();
                }
            }
            out[j] = q;
        }
        // Unmapped joints with a mapped ancestor a and a mapped descendant b: equal shares.
        for j in 1..NUM_JOINTS {
            if base[j].is_some() {
                continue;
            }
            let parent = PARENTS[j].expect("non-root");
            // walk down the main chain to the first mapped joint
            let mut chain = vec![j];
            let mut c = MAIN_CHILD[j];
            let mut end = None;
            while let Some(k) = c {
                if base[k].is_some() {
                    end = Some(k);
                    break;
                }
                chain.push(k);
                c = MAIN_CHILD[k];
            }
            match end {
                Some(b) => {
                    // The parent aims at `b` through this chain: re-aim it a few times so the
                    // bent chain (not the straight rest chain) points at the source segment.
                    let reaim = match self.aim[parent] {
                        Aim::Joint { b: ab, .. } if ab == b => self.map.source[parent]
                            .zip(self.map.source[b])
                            .map(|(sa, sb)| self.to_model_pos(p[sb] - p[sa]))
                            .filter(|t| t.length() > 1e-6),
                        _ => None,
                    };
                    let passes = if reaim.is_some() { 4 } else { 1 };
                    for _ in 0..passes {
                        let ga = out[parent];
                        let rel = ga.conjugate() * out[b];
                        let n = chain.len() + 1;
                        let step = Quat::IDENTITY.slerp(rel, 1.0 / n as f32);
                        let mut acc = ga;
                        let mut dir = ga * self.target.offsets[chain[0]];
                        for (i, &k) in chain.iter().enumerate() {
                            acc = (acc * step).normalize();
                            out[k] = acc;
                            let next = chain.get(i + 1).copied().unwrap_or(b);
                            dir += acc * self.target.offsets[next];
                        }
                        if let Some(t) = reaim {
                            out[parent] = (sage_body::rotation::swing_between(dir, t)
                                * out[parent])
                                .normalize();
                        }
                    }
                    // final shares for the re-aimed parent
                    let ga = out[parent];
                    let step = Quat::IDENTITY
                        .slerp(ga.conjugate() * out[b], 1.0 / (chain.len() + 1) as f32);
                    let mut acc = ga;
                    for &k in &chain {
                        acc = (acc * step).normalize();
                        out[k] = acc;
                    }
                }
                None => out[j] = out[parent],
            }
        }
        let hips = 0.5
            * (p[self.map.source[1].expect("hip mapped")]
                + p[self.map.source[2].expect("hip mapped")]);
        let root = self.to_model_pos(hips) * self.scale + out[0] * self.pelvis_from_hips;
        (out, root)
    }

    /// Retargets every frame from `first` on, at the source rate.
    pub fn retarget_frames(&self, bvh: &Bvh, first: usize) -> (Vec<[Quat; NUM_JOINTS]>, Vec<Vec3>) {
        (first..bvh.num_frames)
            .map(|f| {
                let (g, t) = self.frame_global(bvh, f);
                (global_to_local(&g), t)
            })
            .unzip()
    }

    /// The bones the quality report measures: (SMPL joint a, SMPL joint b, source a, source b),
    /// `a` the nearest mapped ancestor of mapped `b`.
    pub fn measured_bones(&self) -> Vec<(usize, usize, usize, usize)> {
        let mut v = Vec::new();
        for b in 1..NUM_JOINTS {
            let Some(sb) = self.map.source[b] else {
                continue;
            };
            let mut a = PARENTS[b];
            while let Some(x) = a {
                if self.map.source[x].is_some() {
                    break;
                }
                a = PARENTS[x];
            }
            if let Some(a) = a {
                v.push((a, b, self.map.source[a].expect("mapped"), sb));
            }
        }
        v
    }

    /// Target skeleton.
    pub fn target(&self) -> &Skeleton {
        &self.target
    }
}

/// Retarget quality samples of one clip.
#[derive(Clone, Debug, Default)]
pub struct RetargetQuality {
    /// Per measured bone `(a, b)`: samples of [`BoneSample`], one per measured source frame.
    /// Bones whose source segment has (near) zero length are skipped.
    pub bones: Vec<((usize, usize), Vec<BoneSample>)>,
    /// Per leaf joint (10, 11, 15, 20, 21): orientation error in degrees against the aligned
    /// source orientation, one sample per frame.
    pub leaf_errors: Vec<(usize, Vec<f32>)>,
    /// Per hinge joint ([`HINGE_JOINTS`]: knees and elbows): in frames where it bends more than
    /// [`HINGE_MIN_BEND`] degrees, the angle (degrees) between its local rotation axis and
    /// SMPL's hinge line (knees: left–right; elbows: up–down in the T-pose). A wrong twist in
    /// the constant alignment (a rig whose reference is misread) shows here as tens of degrees.
    pub hinge_errors: Vec<(usize, Vec<f32>)>,
}

/// Joints whose bend axis [`measure_quality`] checks: knees 4/5, elbows 18/19.
pub const HINGE_JOINTS: [usize; 4] = [4, 5, 18, 19];
/// Least bend (degrees) for a frame to count in the hinge check.
pub const HINGE_MIN_BEND: f32 = 30.0;

/// Errors of one bone in one frame, degrees.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BoneSample {
    /// Angle between the source segment and the SMPL bone in the world. Includes any constant
    /// difference of the two skeletons' rest shapes (e.g. where the hips sit below the pelvis).
    pub raw: f32,
    /// How far the source segment has turned, relative to the SMPL joint `a`'s frame, from where
    /// it was at rest: the error after the constant rest-pose alignment.
    pub aligned: f32,
    /// The constant rest-shape difference (same for every frame).
    pub rest_shape: f32,
}

/// Measures bone directions and leaf orientations of every `stride`-th source frame from `first`.
pub fn measure_quality(r: &Retargeter, bvh: &Bvh, first: usize, stride: usize) -> RetargetQuality {
    let bones = r.measured_bones();
    let mut q = RetargetQuality {
        bones: bones
            .iter()
            .map(|&(a, b, _, _)| ((a, b), Vec::new()))
            .collect(),
        leaf_errors: LEAF_JOINTS.iter().map(|&j| (j, Vec::new())).collect(),
        hinge_errors: HINGE_JOINTS.iter().map(|&j| (j, Vec::new())).collect(),
    };
    // SMPL hinge lines in the (rest = identity) local frames, SMPL's canonical axes (X left,
    // Y up, Z forward): the knee bends about X, the elbow of a T-posed arm about Y.
    let hinge = |j: usize| if j < 10 { Vec3::X } else { Vec3::Y };
    let (rest_g, rest) = r.reference_pose(bvh);
    let (rest_global, rest_root) = r.pose_global(&rest_g, &rest);
    let rest_fk = forward_kinematics(r.target(), &global_to_local(&rest_global), rest_root);
    // source segment in SMPL joint a's frame, and the SMPL bone, at rest
    let rest_dirs: Vec<(Vec3, f32)> = bones
        .iter()
        .map(|&(a, b, sa, sb)| {
            let u = rest_global[a].conjugate() * r.to_model_pos(rest[sb] - rest[sa]);
            let v = rest_fk.positions[b] - rest_fk.positions[a];
            (
                u,
                u.angle_between(rest_global[a].conjugate() * v).to_degrees(),
            )
        })
        .collect();
    for f in (first..bvh.num_frames).step_by(stride.max(1)) {
        let (g, p) = bvh.global_pose(Some(f));
        let (global, root) = r.pose_global(&g, &p);
        let fk = forward_kinematics(r.target(), &global_to_local(&global), root);
        for (k, &(a, b, sa, sb)) in bones.iter().enumerate() {
            if (rest[sb] - rest[sa]).length() < 1e-4 * r.source_leg_length {
                continue;
            }
            let src = r.to_model_pos(p[sb] - p[sa]);
            let dst = fk.positions[b] - fk.positions[a];
            let u = fk.global_rotations[a].conjugate() * src;
            q.bones[k].1.push(BoneSample {
                raw: src.angle_between(dst).to_degrees(),
                aligned: u.angle_between(rest_dirs[k].0).to_degrees(),
                rest_shape: rest_dirs[k].1,
            });
        }
        let local = global_to_local(&global);
        for (k, &j) in HINGE_JOINTS.iter().enumerate() {
            let (axis, angle) = local[j].to_axis_angle();
            let bend = angle.to_degrees();
            let bend = bend.min(360.0 - bend);
            if bend > HINGE_MIN_BEND {
                let c = axis.dot(hinge(j)).abs().min(1.0);
                q.hinge_errors[k].1.push(c.acos().to_degrees());
            }
        }
        let aligned = r.aligned_source_orientations(&g);
        for (k, &j) in LEAF_JOINTS.iter().enumerate() {
            if let Some(want) = aligned[j] {
                let e = sage_body::rotation::angle_between(fk.global_rotations[j], want);
                q.leaf_errors[k].1.push(e.to_degrees());
            }
        }
    }
    q.bones.retain(|(_, v)| !v.is_empty());
    q
}

/// Options for [`retarget_bvh`].
#[derive(Clone, Debug)]
pub struct RetargetOptions {
    /// Frames to drop at the start (e.g. a synthetic T-pose frame).
    pub drop_first_frames: usize,
    /// Seconds per frame to use instead of the header's.
    pub frame_time: Option<f64>,
    /// Output frame rate.
    pub fps: f32,
    /// The reference pose of the alignment.
    pub reference: Reference,
}

impl Default for RetargetOptions {
    fn default() -> Self {
        Self {
            drop_first_frames: 0,
            frame_time: None,
            fps: crate::clip::MODEL_FPS,
            reference: Reference::Auto,
        }
    }
}

/// Retargets a parsed BVH to an SMPL-22 clip at `opts.fps` on the SMPL mean skeleton.
pub fn retarget_bvh(
    bvh: &Bvh,
    map: SkeletonMap,
    name: &str,
    subject: &str,
    source: &str,
    opts: &RetargetOptions,
) -> Result<(Clip, Retargeter), RetargetError> {
    if bvh.num_frames <= opts.drop_first_frames {
        return Err(RetargetError::NoFrames(
            bvh.num_frames,
            opts.drop_first_frames,
        ));
    }
    // found by the long fuzz run: `Frame Time: 1e9` resampled to 60 fps asked for 7 TB
    let frame_time = opts.frame_time.unwrap_or(bvh.frame_time);
    let hours = bvh.num_frames as f64 * frame_time / 3600.0;
    if hours.is_nan() || hours > MAX_CLIP_HOURS {
        return Err(RetargetError::TooLong {
            frames: bvh.num_frames,
            frame_time,
            hours,
        });
    }
    let r = Retargeter::with_reference(bvh, map, Skeleton::smpl_mean(), opts.reference)?;
    let clip = r.clip(bvh, name, subject, source, opts);
    Ok((clip, r))
}

impl Retargeter {
    /// The clip of `bvh` from `opts.drop_first_frames` on, resampled to `opts.fps`
    /// (`opts.reference` is not used: the retargeter's own reference is).
    pub fn clip(
        &self,
        bvh: &Bvh,
        name: &str,
        subject: &str,
        source: &str,
        opts: &RetargetOptions,
    ) -> Clip {
        let (rots, trans) = self.retarget_frames(bvh, opts.drop_first_frames);
        let src_fps = 1.0 / opts.frame_time.unwrap_or(bvh.frame_time);
        Clip {
            name: name.to_string(),
            subject: subject.to_string(),
            source: source.to_string(),
            dataset: String::new(),
            fps: src_fps as f32,
            local_rotations: rots,
            root_translation: trans,
        }
        .resample(opts.fps)
    }
}
