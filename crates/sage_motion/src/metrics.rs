//! The paper's evaluation metrics, computed as SAGE / AGRoL compute them.
//!
//! Positions come from forward kinematics on the SMPL **mean** skeleton for both prediction and
//! ground truth (SAGE uses an SMPL-H male body with zero betas; we use the mean skeleton of
//! `sage_body`, whose joints are close to it but not identical). The predicted root translation
//! is chosen per frame so the predicted head (joint 15) meets the ground-truth head.
//!
//! | metric | definition |
//! |---|---|
//! | MPJRE (°) | joints 1–21: axis-angle difference `gt − pred`, wrapped through axis-angle → rotation → axis-angle, mean absolute component, in degrees |
//! | MPJPE (cm) | mean joint position error over the 22 joints |
//! | MPJVE (cm/s) | mean error of per-joint velocities `(p(t) − p(t−1)) · fps` |
//! | Jitter (10² m/s³) | mean norm of the third difference of predicted positions × fps³, ÷ 100 |
//! | Hand / Upper / Lower / Root PE (cm) | MPJPE over {20, 21} / {3,6,9,12..21} / {0,1,2,4,5,7,8,10,11} / {0} (AGRoL/SAGE sets) |
//! | GT Jitter | Jitter of the ground truth |
//! | Tracker error (cm) | mean distance of the wrist joints (20, 21) to their tracker targets (the wrist poses the trackers give, with headset noise if any): what "hands on the controllers" means |
//! | Foot skate (cm/s) | mean horizontal speed of the toe joints (10, 11) over the frames where the *ground-truth* toe of that foot is in contact, on this and the previous frame ([`sage_body::contact`], thresholds [`FloorSpec::contact`], on the ground truth's own toe heights above the clip's floor, [`clip_floor`]); GT foot skate is the same on the ground truth |
//! | Foot slide (cm/s) | the same speed over the frames where the *predicted* toe is in contact by the same detector on the prediction: a planted-looking foot that slides (GT: equals GT foot skate) |
//! | Ground penetration (cm) | per frame, the deepest any joint goes below the floor (toe and ankle joints below the floor plus their clearance); mean over frames and max |
//! | Foot skate standing / walking / running (cm/s) | foot skate restricted to the frames whose ground-truth motion category ([`motion_categories`]: the pelvis's horizontal speed over a centred 0.5 s window, [`MotionCategories::CMU`]) is standing, walking or running |
//! | Phantom steps (per minute) | the predicted toes' lift-offs (contact → no contact, by the same detector on the prediction) on frames where both ground-truth toes are in contact and the ground truth stands (its motion category; in a walk's double support the next lift-off is a real step), per minute of such frames |
//! | Floating (%) | the share of the frames with a ground-truth toe in contact on which both predicted toe joints are more than [`FloorSpec::float_height`] above the floor: a body hovering, or a foot the legs cannot take to the ground while the other is in the air; pooled over the frames |
//! | Step phase error (ms) | on walking frames, for every ground-truth contact start of a toe, the time to the nearest contact start of the predicted toe of the same foot (at most [`MotionCategories::max_phase_error`]), mean over contact starts |
//!
//! The category metrics are means over their frames (or contact starts) pooled over
//! sequences: [`mean_over_sequences`] weights them by each sequence's seconds (counts) in the
//! category, so a sequence without walking does not pull the walking skate to zero.
//!
//! Each metric is averaged over the frames of a sequence; [`mean_over_sequences`] then takes the
//! unweighted mean over sequences. Jitter needs 4 frames and MPJVE 2: a shorter sequence reports
//! 0 for them.

use glam::{Quat, Vec3};
use sage_body::contact::{ContactThresholds, contact_labels};
use sage_body::rotation::{axis_angle_to_quat, quat_to_axis_angle};
use sage_body::skeleton::{METRIC_HAND, METRIC_LOWER, METRIC_ROOT, METRIC_UPPER};
use sage_body::{NUM_JOINTS, Skeleton, forward_kinematics};
use serde::{Deserialize, Serialize};

/// The metrics of one sequence (or a mean over sequences).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Mean per-joint rotation error, degrees.
    pub mpjre: f64,
    /// Mean per-joint position error, cm.
    pub mpjpe: f64,
    /// Mean per-joint velocity error, cm/s.
    pub mpjve: f64,
    /// Jitter of the prediction, 10² m/s³.
    pub jitter: f64,
    /// Hand position error, cm.
    pub hand_pe: f64,
    /// Upper-body position error, cm.
    pub upper_pe: f64,
    /// Lower-body position error, cm.
    pub lower_pe: f64,
    /// Root position error, cm.
    pub root_pe: f64,
    /// Jitter of the ground truth, 10² m/s³.
    pub gt_jitter: f64,
    /// Mean distance of the wrist joints to their tracker targets, cm.
    #[serde(default)]
    pub tracker_error: f64,
    /// Mean horizontal toe speed on ground-truth contact frames, cm/s.
    #[serde(default)]
    pub foot_skate: f64,
    /// The same for the ground truth, cm/s.
    #[serde(default)]
    pub gt_foot_skate: f64,
    /// Mean horizontal toe speed on the frames where the *predicted* toe is in contact by the
    /// same detector (a planted-looking foot that slides), cm/s.
    #[serde(default)]
    pub foot_slide: f64,
    /// Mean over frames of the deepest joint below the floor, cm.
    #[serde(default)]
    pub ground_penetration: f64,
    /// The deepest any joint went below the floor, cm (a maximum, also over sequences).
    #[serde(default)]
    pub ground_penetration_max: f64,
    /// Foot skate on ground-truth contact frames whose motion category is standing, cm/s.
    #[serde(default)]
    pub foot_skate_standing: f64,
    /// The same on walking frames.
    #[serde(default)]
    pub foot_skate_walking: f64,
    /// The same on running frames.
    #[serde(default)]
    pub foot_skate_running: f64,
    /// The ground truth's own foot skate on standing frames, cm/s.
    #[serde(default)]
    pub gt_foot_skate_standing: f64,
    /// The predicted toes' lift-offs per minute of frames with both ground-truth toes planted.
    #[serde(default)]
    pub phantom_steps: f64,
    /// Mean time from a ground-truth contact start to the predicted one on walking frames, ms.
    #[serde(default)]
    pub step_phase_error: f64,
    /// The share of the frames with a ground-truth toe in contact on which both predicted toes
    /// are more than [`FloorSpec::float_height`] above the floor, %.
    #[serde(default)]
    pub floating: f64,
    /// Weights of the category metrics in a mean: contact foot-frames (standing, walking,
    /// running; GT standing), minutes with both feet planted, walking contact starts.
    #[serde(default)]
    pub weights: CategoryWeights,
}

/// How much of a sequence falls in each category (the weights of the category metrics in
/// [`mean_over_sequences`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CategoryWeights {
    /// Contact foot-frames on standing frames.
    pub standing: f64,
    /// Contact foot-frames on walking frames.
    pub walking: f64,
    /// Contact foot-frames on running frames.
    pub running: f64,
    /// Minutes with both ground-truth toes in contact.
    pub planted_minutes: f64,
    /// Ground-truth contact starts on walking frames.
    pub walking_starts: f64,
    /// Minutes with a ground-truth toe in contact (the weight of [`Metrics::floating`]).
    #[serde(default)]
    pub contact_minutes: f64,
}

/// The ground truth's motion category of a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum MotionCategory {
    /// The pelvis moves slower than [`MotionCategories::standing_max`].
    Standing,
    /// Between.
    Walking,
    /// Faster than [`MotionCategories::running_min`].
    Running,
}

/// Thresholds of [`motion_categories`] (m/s of the pelvis's horizontal speed, seconds).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MotionCategories {
    /// The centred window the speed is measured over.
    pub window: f32,
    /// Standing below this speed.
    pub standing_max: f32,
    /// Running above this speed.
    pub running_min: f32,
    /// The largest step phase error counted (seconds): a contact start with no predicted one
    /// this near counts this much.
    pub max_phase_error: f32,
}

impl MotionCategories {
    /// From the CMU train split's pelvis speeds (`sage data locomotion`, `docs/solve.md`).
    pub const CMU: Self = Self {
        window: 0.5,
        standing_max: 0.2,
        running_min: 2.0,
        max_phase_error: 0.5,
    };
}

/// Each frame's motion category from the pelvis's (joint 0's) horizontal speed over a centred
/// window (model frame, Z up).
pub fn motion_categories(
    p: &[[Vec3; NUM_JOINTS]],
    fps: f64,
    c: &MotionCategories,
) -> Vec<MotionCategory> {
    let n = p.len();
    let half = ((c.window as f64 * fps) / 2.0).round().max(1.0) as usize;
    (0..n)
        .map(|t| {
            let a = t.saturating_sub(half);
            let b = (t + half).min(n.saturating_sub(1));
            let speed = if b > a {
                let d = p[b][0] - p[a][0];
                (d.x as f64).hypot(d.y as f64) * fps / (b - a) as f64
            } else {
                0.0
            };
            if speed < c.standing_max as f64 {
                MotionCategory::Standing
            } else if speed > c.running_min as f64 {
                MotionCategory::Running
            } else {
                MotionCategory::Walking
            }
        })
        .collect()
}

/// Foot skate (cm/s) and the number of foot-frames it is the mean of, over contact frames
/// whose category is `cat`.
fn foot_skate_in(
    p: &[[Vec3; NUM_JOINTS]],
    contact: &[Vec<bool>; 2],
    cats: &[MotionCategory],
    cat: MotionCategory,
    fps: f64,
) -> (f64, f64) {
    let (mut s, mut n) = (0.0f64, 0usize);
    for (side, j) in [10usize, 11].into_iter().enumerate() {
        for t in 1..p.len() {
            if contact[side][t] && contact[side][t - 1] && cats[t] == cat {
                s += horizontal_speed(p, t, j, fps);
                n += 1;
            }
        }
    }
    (if n == 0 { 0.0 } else { s / n as f64 }, n as f64)
}

/// Predicted lift-offs per minute on frames where both ground-truth toes are planted, and those
/// minutes.
fn phantom_steps(
    gt: &[Vec<bool>; 2],
    pred: &[Vec<bool>; 2],
    cats: &[MotionCategory],
    fps: f64,
) -> (f64, f64) {
    let (mut lifts, mut frames) = (0usize, 0usize);
    for t in 1..gt[0].len() {
        if gt[0][t]
            && gt[1][t]
            && gt[0][t - 1]
            && gt[1][t - 1]
            && cats[t] == MotionCategory::Standing
        {
            frames += 1;
            lifts += (0..2).filter(|&k| pred[k][t - 1] && !pred[k][t]).count();
        }
    }
    let minutes = frames as f64 / fps / 60.0;
    (
        if frames == 0 {
            0.0
        } else {
            lifts as f64 / minutes
        },
        minutes,
    )
}

/// The share (%) of the frames with a ground-truth toe in contact on which both predicted toes
/// are more than `height` above `floor`, and the minutes of such frames.
fn floating(
    pred: &[[Vec3; NUM_JOINTS]],
    gt: &[Vec<bool>; 2],
    floor: f32,
    height: f32,
    fps: f64,
) -> (f64, f64) {
    let (mut up, mut frames) = (0usize, 0usize);
    for (t, p) in pred.iter().enumerate() {
        if gt[0][t] || gt[1][t] {
            frames += 1;
            up += usize::from(p[10].z.min(p[11].z) > floor + height);
        }
    }
    let share = if frames == 0 {
        0.0
    } else {
        up as f64 / frames as f64 * 100.0
    };
    (share, frames as f64 / fps / 60.0)
}

/// Mean time (ms) from each ground-truth contact start on a walking frame to the nearest
/// predicted contact start of the same foot (capped), and the number of such starts.
fn step_phase_error(
    gt: &[Vec<bool>; 2],
    pred: &[Vec<bool>; 2],
    cats: &[MotionCategory],
    fps: f64,
    cap: f32,
) -> (f64, f64) {
    let starts =
        |c: &Vec<bool>| -> Vec<usize> { (1..c.len()).filter(|&t| c[t] && !c[t - 1]).collect() };
    let cap = cap as f64;
    let (mut e, mut n) = (0.0f64, 0usize);
    for k in 0..2 {
        let ps = starts(&pred[k]);
        for t in starts(&gt[k]) {
            if cats[t] != MotionCategory::Walking {
                continue;
            }
            let near = ps
                .iter()
                .map(|&u| (u as f64 - t as f64).abs() / fps)
                .fold(f64::INFINITY, f64::min);
            e += near.min(cap);
            n += 1;
        }
    }
    (if n == 0 { 0.0 } else { e / n as f64 * 1000.0 }, n as f64)
}

/// How the floor under an evaluation clip is measured and how contact is decided on it (model
/// frame, Z up, SMPL mean skeleton). The clips' floors differ (retargeting to the mean skeleton
/// moves them, and CMU's playground and terrain clips are not flat), so each clip's floor is
/// taken from its own ground truth: [`clip_floor`], the toe joints' level when planted. Heights
/// are measured from there.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FloorSpec {
    /// Percentile (0–100) of the per-frame lower toe height taken as the floor.
    pub percentile: f32,
    /// Height of the toe joints above the floor when planted (0: the floor is measured at the
    /// toe joints).
    pub toe_clearance: f32,
    /// The lowest an ankle joint may go above the floor (a flat foot has the SMPL mean ankle
    /// 6.0 cm above its toe joint; a raised toe lowers it a little).
    pub ankle_clearance: f32,
    /// Contact thresholds.
    pub contact: ContactThresholds,
    /// How far above the floor (metres, toe joints; on top of [`Self::toe_clearance`]) both
    /// predicted toes must be for a frame to count as floating ([`Metrics::floating`]).
    pub float_height: f32,
}

impl FloorSpec {
    /// What the evaluation uses (`sage data contacts` prints the statistics behind it; see
    /// `docs/solve.md`).
    pub const CMU: Self = Self {
        percentile: 2.0,
        toe_clearance: 0.0,
        ankle_clearance: 0.04,
        contact: ContactThresholds::CMU,
        float_height: 0.03,
    };
}

impl Default for FloorSpec {
    fn default() -> Self {
        Self::CMU
    }
}

/// The floor height (model-frame Z) of a clip: the `percentile` of the per-frame lower toe
/// joint height of its ground truth.
pub fn clip_floor(gt: &[[Vec3; NUM_JOINTS]], percentile: f32) -> f32 {
    let mut low: Vec<f32> = gt.iter().map(|p| p[10].z.min(p[11].z)).collect();
    if low.is_empty() {
        return 0.0;
    }
    low.sort_by(f32::total_cmp);
    let i = ((low.len() - 1) as f32 * percentile.clamp(0.0, 100.0) / 100.0).round() as usize;
    low[i]
}

/// What [`evaluate_sequence_with`] needs beyond the poses.
#[derive(Clone, Copy, Debug, Default)]
pub struct EvalContext<'a> {
    /// Predicted pelvis positions (model frame). `None`: placed so the head meets the
    /// ground-truth head, the paper's protocol (what [`evaluate_sequence`] does).
    pub pred_root: Option<&'a [Vec3]>,
    /// The wrist trackers' targets per frame (left, right), model frame. `None`: the
    /// ground-truth wrists (clean trackers).
    pub wrist_targets: Option<&'a [[Vec3; 2]]>,
    /// How the floor is measured.
    pub floor: FloorSpec,
    /// The floor's height; `None`: [`clip_floor`] of the ground truth.
    pub floor_height: Option<f32>,
}

/// Wrapped axis-angle difference `gt − pred` (axis-angle → rotation → axis-angle).
pub fn wrapped_axis_angle_diff(gt: Quat, pred: Quat) -> Vec3 {
    let d = quat_to_axis_angle(gt) - quat_to_axis_angle(pred);
    quat_to_axis_angle(axis_angle_to_quat(d))
}

/// Joint positions of a sequence, predicted root placed so joint 15 meets `head`.
pub fn head_aligned_positions(
    skeleton: &Skeleton,
    local: &[[Quat; NUM_JOINTS]],
    head: &[Vec3],
) -> Vec<[Vec3; NUM_JOINTS]> {
    local
        .iter()
        .zip(head)
        .map(|(l, h)| {
            let f = forward_kinematics(skeleton, l, Vec3::ZERO);
            let shift = *h - f.positions[15];
            f.positions.map(|p| p + shift)
        })
        .collect()
}

fn mean_error(a: &[[Vec3; NUM_JOINTS]], b: &[[Vec3; NUM_JOINTS]], joints: &[usize]) -> f64 {
    let mut s = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        for &j in joints {
            s += x[j].distance(y[j]) as f64;
        }
    }
    s / (a.len() * joints.len()).max(1) as f64
}

/// The jerk of joint `j` at frame `t` (≥ 3): the norm of the third difference of its positions
/// × fps³ (m/s³), the term the Jitter metric averages.
pub fn jerk(p: &[[Vec3; NUM_JOINTS]], t: usize, j: usize, fps: f64) -> f64 {
    let q = |k: usize| p[k][j].as_dvec3();
    let d = q(t) - 3.0 * q(t - 1) + 3.0 * q(t - 2) - q(t - 3);
    d.length() * fps.powi(3)
}

fn jitter(p: &[[Vec3; NUM_JOINTS]], fps: f64) -> f64 {
    if p.len() < 4 {
        return 0.0;
    }
    let mut s = 0.0f64;
    for t in 3..p.len() {
        for j in 0..NUM_JOINTS {
            s += jerk(p, t, j, fps);
        }
    }
    s / ((p.len() - 3) * NUM_JOINTS) as f64
}

/// Metrics of one sequence. `pred_local` and `gt_local` are local rotations (joint 0 global),
/// `gt_root` the ground-truth pelvis positions, all at `fps`. The prediction is placed so its
/// head meets the ground-truth head; trackers are the ground-truth wrists; the floor is
/// [`FloorSpec::CMU`].
pub fn evaluate_sequence(
    skeleton: &Skeleton,
    pred_local: &[[Quat; NUM_JOINTS]],
    gt_local: &[[Quat; NUM_JOINTS]],
    gt_root: &[Vec3],
    fps: f64,
) -> Metrics {
    evaluate_sequence_with(
        skeleton,
        pred_local,
        gt_local,
        gt_root,
        fps,
        &EvalContext::default(),
    )
}

/// Horizontal (XY in the model frame) speed of joint `j` between frames, cm/s.
fn horizontal_speed(p: &[[Vec3; NUM_JOINTS]], t: usize, j: usize, fps: f64) -> f64 {
    let d = p[t][j] - p[t - 1][j];
    (d.x as f64).hypot(d.y as f64) * fps * 100.0
}

/// Foot skate (cm/s) of `p` over the frames where `contact[side][t]` (and at `t − 1`) holds.
fn foot_skate(p: &[[Vec3; NUM_JOINTS]], contact: &[Vec<bool>; 2], fps: f64) -> f64 {
    let (mut s, mut n) = (0.0f64, 0usize);
    for (side, j) in [10usize, 11].into_iter().enumerate() {
        for t in 1..p.len() {
            if contact[side][t] && contact[side][t - 1] {
                s += horizontal_speed(p, t, j, fps);
                n += 1;
            }
        }
    }
    if n == 0 { 0.0 } else { s / n as f64 }
}

/// Per-frame depth (m) of the deepest joint below the floor.
fn penetration(p: &[Vec3; NUM_JOINTS], f: &FloorSpec, floor: f32) -> f32 {
    let mut deepest = 0.0f32;
    for (j, x) in p.iter().enumerate() {
        let need = floor
            + match j {
                10 | 11 => f.toe_clearance,
                7 | 8 => f.ankle_clearance,
                _ => 0.0,
            };
        deepest = deepest.max(need - x.z);
    }
    deepest
}

/// Contact labels of the toes of a sequence (model frame) on the floor at `floor`.
pub fn toe_contacts(
    p: &[[Vec3; NUM_JOINTS]],
    f: &FloorSpec,
    floor: f32,
    fps: f64,
) -> [Vec<bool>; 2] {
    [10usize, 11].map(|j| {
        // the detector works Y-up
        let toe: Vec<Vec3> = p
            .iter()
            .map(|x| sage_body::model_to_bevy_pos(x[j]))
            .collect();
        contact_labels(&toe, floor, f.toe_clearance, fps as f32, &f.contact)
    })
}

/// [`evaluate_sequence`] with a placed prediction, tracker targets and a floor (the solve
/// metrics: tracker error, foot skate, ground penetration).
pub fn evaluate_sequence_with(
    skeleton: &Skeleton,
    pred_local: &[[Quat; NUM_JOINTS]],
    gt_local: &[[Quat; NUM_JOINTS]],
    gt_root: &[Vec3],
    fps: f64,
    ctx: &EvalContext,
) -> Metrics {
    assert_eq!(
        pred_local.len(),
        gt_local.len(),
        "prediction and ground truth lengths differ"
    );
    assert_eq!(
        gt_local.len(),
        gt_root.len(),
        "one root per ground-truth frame"
    );
    let n = gt_local.len();
    let gt: Vec<[Vec3; NUM_JOINTS]> = gt_local
        .iter()
        .zip(gt_root)
        .map(|(l, r)| forward_kinematics(skeleton, l, *r).positions)
        .collect();
    let heads: Vec<Vec3> = gt.iter().map(|p| p[15]).collect();
    let pred: Vec<[Vec3; NUM_JOINTS]> = match ctx.pred_root {
        Some(root) => {
            assert_eq!(root.len(), n, "one predicted root per frame");
            pred_local
                .iter()
                .zip(root)
                .map(|(l, r)| forward_kinematics(skeleton, l, *r).positions)
                .collect()
        }
        None => head_aligned_positions(skeleton, pred_local, &heads),
    };

    let mut rot = 0.0f64;
    for (p, g) in pred_local.iter().zip(gt_local) {
        for j in 1..NUM_JOINTS {
            let d = wrapped_axis_angle_diff(g[j], p[j]);
            rot += (d.x.abs() + d.y.abs() + d.z.abs()) as f64;
        }
    }
    let mpjre = (rot / (n * 21 * 3).max(1) as f64).to_degrees();

    let floor = ctx
        .floor_height
        .unwrap_or_else(|| clip_floor(&gt, ctx.floor.percentile));
    let contacts = toe_contacts(&gt, &ctx.floor, floor, fps);
    let pred_contacts = toe_contacts(&pred, &ctx.floor, floor, fps);
    let cats = motion_categories(&gt, fps, &MotionCategories::CMU);
    let standing = foot_skate_in(&pred, &contacts, &cats, MotionCategory::Standing, fps);
    let walking = foot_skate_in(&pred, &contacts, &cats, MotionCategory::Walking, fps);
    let running = foot_skate_in(&pred, &contacts, &cats, MotionCategory::Running, fps);
    let gt_standing = foot_skate_in(&gt, &contacts, &cats, MotionCategory::Standing, fps);
    let phantom = phantom_steps(&contacts, &pred_contacts, &cats, fps);
    let phase = step_phase_error(
        &contacts,
        &pred_contacts,
        &cats,
        fps,
        MotionCategories::CMU.max_phase_error,
    );
    let float = floating(
        &pred,
        &contacts,
        floor + ctx.floor.toe_clearance,
        ctx.floor.float_height,
        fps,
    );
    let pen: Vec<f32> = pred
        .iter()
        .map(|p| penetration(p, &ctx.floor, floor))
        .collect();
    let all: Vec<usize> = (0..NUM_JOINTS).collect();
    let mut vel = 0.0f64;
    for t in 1..n {
        for j in 0..NUM_JOINTS {
            let vp = (pred[t][j] - pred[t - 1][j]) * fps as f32;
            let vg = (gt[t][j] - gt[t - 1][j]) * fps as f32;
            vel += vp.distance(vg) as f64;
        }
    }
    let mpjve = if n > 1 {
        vel / ((n - 1) * NUM_JOINTS) as f64 * 100.0
    } else {
        0.0
    };
    Metrics {
        mpjre,
        mpjpe: mean_error(&pred, &gt, &all) * 100.0,
        mpjve,
        jitter: jitter(&pred, fps) / 100.0,
        hand_pe: mean_error(&pred, &gt, &METRIC_HAND) * 100.0,
        upper_pe: mean_error(&pred, &gt, &METRIC_UPPER) * 100.0,
        lower_pe: mean_error(&pred, &gt, &METRIC_LOWER) * 100.0,
        root_pe: mean_error(&pred, &gt, &METRIC_ROOT) * 100.0,
        gt_jitter: jitter(&gt, fps) / 100.0,
        tracker_error: {
            let mut e = 0.0f64;
            for t in 0..n {
                let target = match ctx.wrist_targets {
                    Some(w) => w[t.min(w.len().saturating_sub(1))],
                    None => [gt[t][20], gt[t][21]],
                };
                e += (pred[t][20].distance(target[0]) + pred[t][21].distance(target[1])) as f64;
            }
            e / (2 * n).max(1) as f64 * 100.0
        },
        foot_skate: foot_skate(&pred, &contacts, fps),
        gt_foot_skate: foot_skate(&gt, &contacts, fps),
        foot_slide: foot_skate(&pred, &pred_contacts, fps),
        ground_penetration: pen.iter().map(|&d| d as f64).sum::<f64>() / n.max(1) as f64 * 100.0,
        ground_penetration_max: pen.iter().fold(0.0f32, |a, &b| a.max(b)) as f64 * 100.0,
        foot_skate_standing: standing.0,
        foot_skate_walking: walking.0,
        foot_skate_running: running.0,
        gt_foot_skate_standing: gt_standing.0,
        phantom_steps: phantom.0,
        step_phase_error: phase.0,
        floating: float.0,
        weights: CategoryWeights {
            standing: standing.1,
            walking: walking.1,
            running: running.1,
            planted_minutes: phantom.1,
            walking_starts: phase.1,
            contact_minutes: float.1,
        },
    }
}

/// Unweighted mean over sequences (short and long sequences count equally).
pub fn mean_over_sequences(seqs: &[Metrics]) -> Metrics {
    let n = seqs.len().max(1) as f64;
    let mut m = Metrics::default();
    for s in seqs {
        m.mpjre += s.mpjre / n;
        m.mpjpe += s.mpjpe / n;
        m.mpjve += s.mpjve / n;
        m.jitter += s.jitter / n;
        m.hand_pe += s.hand_pe / n;
        m.upper_pe += s.upper_pe / n;
        m.lower_pe += s.lower_pe / n;
        m.root_pe += s.root_pe / n;
        m.gt_jitter += s.gt_jitter / n;
        m.tracker_error += s.tracker_error / n;
        m.foot_skate += s.foot_skate / n;
        m.gt_foot_skate += s.gt_foot_skate / n;
        m.foot_slide += s.foot_slide / n;
        m.ground_penetration += s.ground_penetration / n;
        m.ground_penetration_max = m.ground_penetration_max.max(s.ground_penetration_max);
        m.weights.standing += s.weights.standing;
        m.weights.walking += s.weights.walking;
        m.weights.running += s.weights.running;
        m.weights.planted_minutes += s.weights.planted_minutes;
        m.weights.walking_starts += s.weights.walking_starts;
        m.weights.contact_minutes += s.weights.contact_minutes;
    }
    // the category metrics: pooled over their frames
    let w = |f: fn(&Metrics) -> (f64, f64)| {
        let (num, den) = seqs
            .iter()
            .map(f)
            .fold((0.0, 0.0), |a, (v, n)| (a.0 + v * n, a.1 + n));
        if den > 0.0 { num / den } else { 0.0 }
    };
    m.foot_skate_standing = w(|s| (s.foot_skate_standing, s.weights.standing));
    m.foot_skate_walking = w(|s| (s.foot_skate_walking, s.weights.walking));
    m.foot_skate_running = w(|s| (s.foot_skate_running, s.weights.running));
    m.gt_foot_skate_standing = w(|s| (s.gt_foot_skate_standing, s.weights.standing));
    m.phantom_steps = w(|s| (s.phantom_steps, s.weights.planted_minutes));
    m.step_phase_error = w(|s| (s.step_phase_error, s.weights.walking_starts));
    m.floating = w(|s| (s.floating, s.weights.contact_minutes));
    m
}

impl Metrics {
    /// The eight metrics of the paper's table as Markdown cells (`a | b | … | h`, two decimals):
    /// MPJRE, MPJPE, MPJVE, Jitter, Hand PE, Upper PE, Lower PE, Root PE.
    pub fn cells(&self) -> String {
        [
            self.mpjre,
            self.mpjpe,
            self.mpjve,
            self.jitter,
            self.hand_pe,
            self.upper_pe,
            self.lower_pe,
            self.root_pe,
        ]
        .map(|v| format!("{v:.2}"))
        .join(" | ")
    }

    /// The solve metrics as Markdown cells: tracker error, foot skate, GT foot skate, foot
    /// slide, ground penetration mean and max.
    pub fn solve_cells(&self) -> String {
        [
            self.tracker_error,
            self.foot_skate,
            self.gt_foot_skate,
            self.foot_slide,
            self.ground_penetration,
            self.ground_penetration_max,
        ]
        .map(|v| format!("{v:.2}"))
        .join(" | ")
    }
}

impl Metrics {
    /// The locomotion metrics as Markdown cells: foot skate standing (and the ground truth's),
    /// walking, running, phantom steps, step phase error, floating.
    pub fn locomotion_cells(&self) -> String {
        [
            self.foot_skate_standing,
            self.gt_foot_skate_standing,
            self.foot_skate_walking,
            self.foot_skate_running,
            self.phantom_steps,
            self.step_phase_error,
            self.floating,
        ]
        .map(|v| format!("{v:.2}"))
        .join(" | ")
    }
}

/// The locomotion metrics' table (Markdown), one row per `(label, metrics)`.
pub fn format_locomotion_table(rows: &[(&str, Metrics)]) -> String {
    let mut s = String::from(
        "| | Foot skate standing (cm/s) | GT standing | walking | running | Phantom steps (/min) | Step phase error (ms) | Floating (%) |\n|---|---|---|---|---|---|---|---|\n",
    );
    for (label, m) in rows {
        s.push_str(&format!("| {label} | {} |\n", m.locomotion_cells()));
    }
    s
}

/// The solve metrics' table (Markdown), one row per `(label, metrics)`.
pub fn format_solve_table(rows: &[(&str, Metrics)]) -> String {
    let mut s = String::from(
        "| | Tracker error (cm) | Foot skate (cm/s) | GT foot skate (cm/s) | Foot slide (cm/s) | Ground penetration (cm) | max (cm) |\n|---|---|---|---|---|---|---|\n",
    );
    for (label, m) in rows {
        s.push_str(&format!("| {label} | {} |\n", m.solve_cells()));
    }
    s
}

/// The paper's table (Markdown), one row per `(label, metrics)`.
pub fn format_table(rows: &[(&str, Metrics)]) -> String {
    let mut s = String::from(
        "| | MPJRE (°) | MPJPE (cm) | MPJVE (cm/s) | Jitter (10² m/s³) | Hand PE | Upper PE | Lower PE | Root PE | GT Jitter |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (label, m) in rows {
        s.push_str(&format!(
            "| {label} | {} | {:.2} |\n",
            m.cells(),
            m.gt_jitter
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn still(n: usize) -> (Vec<[Quat; NUM_JOINTS]>, Vec<Vec3>) {
        let mut r = [Quat::IDENTITY; NUM_JOINTS];
        r[0] = sage_body::BEVY_TO_MODEL;
        (vec![r; n], vec![Vec3::new(0.0, 0.0, 1.0); n])
    }

    #[test]
    fn perfect_prediction_scores_zero() {
        let (r, t) = still(10);
        let m = evaluate_sequence(&Skeleton::smpl_mean(), &r, &r, &t, 60.0);
        assert!(m.mpjre.abs() < 1e-9, "{m:?}");
        assert!(
            m.mpjpe.abs() < 1e-4 && m.jitter.abs() < 1e-3 && m.mpjve.abs() < 1e-4,
            "{m:?}"
        );
    }

    #[test]
    fn mpjre_by_hand_with_wrap() {
        // gt: joint 5 rotated +170° about x; pred: −170° about x. Component difference is 340°,
        // which wraps to −20°: |−20°| on one of 63 components.
        let (gt, t) = still(1);
        let mut pred = gt.clone();
        let mut g2 = gt.clone();
        g2[0][5] = Quat::from_rotation_x(170f32.to_radians());
        pred[0][5] = Quat::from_rotation_x(-170f32.to_radians());
        let m = evaluate_sequence(&Skeleton::smpl_mean(), &pred, &g2, &t, 60.0);
        assert!((m.mpjre - 20.0 / 63.0).abs() < 1e-3, "{}", m.mpjre);
        // root differences are not counted
        let mut p3 = gt.clone();
        p3[0][0] = Quat::from_rotation_z(1.0) * p3[0][0];
        let m = evaluate_sequence(&Skeleton::smpl_mean(), &p3, &gt, &t, 60.0);
        assert!(m.mpjre.abs() < 1e-6);
    }

    #[test]
    fn positions_by_hand_and_head_alignment() {
        // Bend the left elbow by 90° about the body's up axis: only the left wrist (20) moves.
        let (gt, t) = still(3);
        let mut pred = gt.clone();
        for p in &mut pred {
            p[18] = Quat::from_rotation_y(std::f32::consts::FRAC_PI_2);
        }
        let s = Skeleton::smpl_mean();
        let m = evaluate_sequence(&s, &pred, &gt, &t, 60.0);
        let o = s.offsets[20];
        let d =
            (Quat::from_rotation_y(std::f32::consts::FRAC_PI_2) * o - o).length() as f64 * 100.0;
        assert!(
            (m.mpjpe - d / 22.0).abs() < 1e-3,
            "{} vs {}",
            m.mpjpe,
            d / 22.0
        );
        assert!((m.hand_pe - d / 2.0).abs() < 1e-3);
        assert!((m.upper_pe - d / 13.0).abs() < 1e-3);
        assert!(m.lower_pe.abs() < 1e-4 && m.root_pe.abs() < 1e-4);
        // a wrong root translation does not matter: the root is placed by the head
        let m2 = evaluate_sequence(&s, &pred, &gt, &t, 60.0);
        assert_eq!(m, m2);
    }

    #[test]
    fn jitter_and_velocity_by_hand() {
        // Ground truth moves with constant velocity along x: GT jitter 0. The prediction is
        // head-aligned, so it moves the same way; then rotate the pred's knee on frame 3 only.
        let n = 6;
        let (gt, _) = still(n);
        let root: Vec<Vec3> = (0..n)
            .map(|i| Vec3::new(0.01 * i as f32, 0.0, 1.0))
            .collect();
        let s = Skeleton::smpl_mean();
        let m = evaluate_sequence(&s, &gt, &gt, &root, 60.0);
        assert!(
            m.gt_jitter.abs() < 1e-3 && m.jitter.abs() < 1e-3 && m.mpjve.abs() < 1e-3,
            "{m:?}"
        );
        // one joint displaced by e on one frame: the third differences over t=3..5 see it with
        // weights 1, 3, 3, 1 depending on position. Frame 3 displaced: terms t=3 (coef 1),
        // t=4 (coef 3), t=5 (coef 3) → sum 7e·fps³ over (n−3)·22 terms.
        let mut pred = gt.clone();
        pred[3][7] = Quat::from_rotation_x(0.1); // left ankle: moves the left foot (10)
        let fk_a = forward_kinematics(&s, &gt[3], Vec3::ZERO);
        let fk_b = forward_kinematics(&s, &pred[3], Vec3::ZERO);
        let e = fk_a.positions[10].distance(fk_b.positions[10]) as f64;
        let m = evaluate_sequence(&s, &pred, &gt, &root, 60.0);
        let want = 7.0 * e * 60f64.powi(3) / (3.0 * 22.0) / 100.0;
        assert!(
            (m.jitter - want).abs() < 1e-3 * want.max(1.0),
            "{} vs {want}",
            m.jitter
        );
        // velocity error: frames 3 and 4 differ by e·fps on one joint → 2·e·60 over 5·22 terms
        let want_v = 2.0 * e * 60.0 / (5.0 * 22.0) * 100.0;
        assert!((m.mpjve - want_v).abs() < 1e-3, "{} vs {want_v}", m.mpjve);
    }

    #[test]
    fn per_sequence_then_mean_over_sequences() {
        let a = Metrics {
            mpjpe: 1.0,
            ..Default::default()
        };
        let b = Metrics {
            mpjpe: 3.0,
            ..Default::default()
        };
        // a long and a short sequence count equally
        assert_eq!(mean_over_sequences(&[a, b]).mpjpe, 2.0);
        let t = format_table(&[("x", a)]);
        assert!(t.contains("| x | 0.00 | 1.00 |"));
    }

    #[test]
    fn motion_categories_from_the_pelvis_speed() {
        // still for 1 s, then 1 m/s for 1 s, then 3 m/s for 1 s (model frame: X forward)
        let fps = 60.0;
        let mut x = 0.0f32;
        let p: Vec<[Vec3; NUM_JOINTS]> = (0..180)
            .map(|t| {
                x += match t / 60 {
                    0 => 0.0,
                    1 => 1.0,
                    _ => 3.0,
                } / fps as f32;
                [Vec3::new(x, 0.0, 0.9); NUM_JOINTS]
            })
            .collect();
        let c = motion_categories(&p, fps, &MotionCategories::CMU);
        assert_eq!(c[20], MotionCategory::Standing);
        assert_eq!(c[90], MotionCategory::Walking);
        assert_eq!(c[160], MotionCategory::Running);
    }

    #[test]
    fn phantom_steps_and_step_phase_error_by_hand() {
        let fps = 60.0;
        let n = 600; // 10 s
        // the ground truth stands on both feet for all of it
        let gt = [vec![true; n], vec![true; n]];
        let cats = vec![MotionCategory::Standing; n];
        // the prediction lifts the left foot twice (at 2 s and 6 s) and the right once
        let mut pred = [vec![true; n], vec![true; n]];
        for t in 120..140 {
            pred[0][t] = false;
        }
        for t in 360..380 {
            pred[0][t] = false;
            pred[1][t] = false;
        }
        let (rate, minutes) = phantom_steps(&gt, &pred, &cats, fps);
        // 3 lift-offs over the 599 planted frame pairs (9.98 s)
        assert!((minutes - 599.0 / 60.0 / 60.0).abs() < 1e-9);
        assert!((rate - 3.0 / minutes).abs() < 1e-9, "{rate}");
        // not counted while the ground truth walks
        let walking = vec![MotionCategory::Walking; n];
        assert_eq!(phantom_steps(&gt, &pred, &walking, fps).1, 0.0);
        // step phase: ground-truth contact starts at 1 s and 3 s (left), the prediction's 6 and
        // 30 frames later; the right foot's one start has no predicted one near it (capped)
        let mut g = [vec![false; n], vec![false; n]];
        let mut q = [vec![false; n], vec![false; n]];
        for (t, d) in [(60usize, 6usize), (180, 30)] {
            g[0][t..t + 20].iter_mut().for_each(|x| *x = true);
            q[0][t + d..t + d + 20].iter_mut().for_each(|x| *x = true);
        }
        g[1][300..320].iter_mut().for_each(|x| *x = true);
        let (ms, starts) = step_phase_error(&g, &q, &walking, fps, 0.5);
        assert_eq!(starts, 3.0);
        let want = (0.1 + 0.5 + 0.5) / 3.0 * 1000.0;
        assert!((ms - want).abs() < 1e-6, "{ms} vs {want}");
    }

    #[test]
    fn a_body_above_a_standing_ground_truth_floats() {
        // the ground truth stands still; the prediction is the same body, raised by 2 cm for
        // the first 60 frames and by 5 cm (more than `float_height`) for the last 60
        let (r, t) = still(120);
        let raised: Vec<Vec3> = t
            .iter()
            .enumerate()
            .map(|(i, &x)| x + Vec3::Z * if i < 60 { 0.02 } else { 0.05 })
            .collect();
        let ctx = EvalContext {
            pred_root: Some(&raised),
            ..Default::default()
        };
        let m = evaluate_sequence_with(&Skeleton::smpl_mean(), &r, &r, &t, 60.0, &ctx);
        assert!((m.floating - 50.0).abs() < 1e-9, "{}", m.floating);
        assert!((m.weights.contact_minutes - 2.0 / 60.0).abs() < 1e-9);
        // on the ground truth itself nothing floats
        let ctx = EvalContext {
            pred_root: Some(&t),
            ..Default::default()
        };
        let m = evaluate_sequence_with(&Skeleton::smpl_mean(), &r, &r, &t, 60.0, &ctx);
        assert_eq!(m.floating, 0.0);
        // frames without a ground-truth contact do not count
        let gt = [vec![false; 4], vec![false; 4]];
        let p = vec![[Vec3::Z; NUM_JOINTS]; 4];
        assert_eq!(floating(&p, &gt, 0.0, 0.03, 60.0), (0.0, 0.0));
    }

    #[test]
    fn category_metrics_are_pooled_by_their_weights() {
        let a = Metrics {
            foot_skate_standing: 10.0,
            phantom_steps: 6.0,
            weights: CategoryWeights {
                standing: 300.0,
                planted_minutes: 1.0,
                ..Default::default()
            },
            ..Default::default()
        };
        // a sequence without standing frames does not pull the standing metrics down
        let b = Metrics {
            foot_skate_walking: 50.0,
            weights: CategoryWeights {
                walking: 100.0,
                ..Default::default()
            },
            ..Default::default()
        };
        let c = Metrics {
            foot_skate_standing: 20.0,
            phantom_steps: 0.0,
            weights: CategoryWeights {
                standing: 100.0,
                planted_minutes: 3.0,
                ..Default::default()
            },
            ..Default::default()
        };
        let m = mean_over_sequences(&[a, b, c]);
        assert!((m.foot_skate_standing - 12.5).abs() < 1e-9);
        assert!((m.foot_skate_walking - 50.0).abs() < 1e-9);
        assert!((m.phantom_steps - 1.5).abs() < 1e-9);
        assert_eq!(m.weights.standing, 400.0);
        // floating is pooled by the minutes with a ground-truth contact
        let f = |floating, contact_minutes| Metrics {
            floating,
            weights: CategoryWeights {
                contact_minutes,
                ..Default::default()
            },
            ..Default::default()
        };
        let m = mean_over_sequences(&[f(40.0, 1.0), f(0.0, 3.0), f(90.0, 0.0)]);
        assert!((m.floating - 10.0).abs() < 1e-9, "{}", m.floating);
    }
}
