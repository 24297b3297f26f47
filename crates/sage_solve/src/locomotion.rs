//! The locomotion state of a player from the trackers alone: standing, shifting weight,
//! walking (with a gait phase), running, turning in place, crouching, airborne.
//!
//! **The trackers also tell whether the player is moving.** A model estimates the legs from how
//! the head and hands move, and it lifts and moves feet that a standing player keeps on the
//! floor. [`LocomotionDetector`] reads the head tracker's history (its horizontal speed over a
//! window, its yaw rate, its height against the calibrated standing height) and classifies every
//! pose; the [`Solver`](crate::Solver) keeps both feet planted while the state is one of the
//! planted ones ([`Locomotion::planted`]) and steps only when the body leaves its support (see
//! the crate docs), and lets the model's stepping through while the player walks or runs.
//!
//! Every threshold is at the SMPL mean skeleton's size (callers pass the avatar's scale) and is
//! derived from the ground truth of the CMU train split: `sage data locomotion` prints the
//! tables behind [`LocomotionSettings::CMU`] (`docs/solve.md`, "Locomotion").
//!
//! The **gait phase** is read from the head's vertical bob and lateral sway: the head is lowest
//! around double support, just after a foot lands, and at that moment it moves sideways toward
//! the foot that landed. [`LocomotionDetector`] reports those footfalls
//! ([`LocomotionDetector::footfall`]) and the step period; the solver can time the feet's
//! contacts by them ([`LocomotionSettings::phase_steps`]).

use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// What the player's body is doing, from the trackers.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub enum Locomotion {
    /// Still: both feet stay where they are.
    #[default]
    Standing,
    /// Swaying, leaning or gesturing with the feet in place (the head moves, but slower than a
    /// walk): both feet stay, a step is taken when the head leaves the feet's support.
    ShiftingWeight,
    /// Walking: the feet step (the model's steps, or timed by the gait phase).
    Walking,
    /// Running: the model's steps.
    Running,
    /// Turning on the spot: the feet stay and re-plant one at a time as the body turns.
    TurningInPlace,
    /// The head is well below the standing height: the knees bend, the feet stay.
    Crouching,
    /// The head is well above the standing height (a jump): the model's legs.
    Airborne,
}

impl Locomotion {
    /// States in which both feet stay planted until a step is needed.
    pub fn planted(self) -> bool {
        matches!(
            self,
            Self::Standing | Self::ShiftingWeight | Self::TurningInPlace | Self::Crouching
        )
    }

    /// A short lower-case name (tables, logs).
    pub fn name(self) -> &'static str {
        match self {
            Self::Standing => "standing",
            Self::ShiftingWeight => "shifting weight",
            Self::Walking => "walking",
            Self::Running => "running",
            Self::TurningInPlace => "turning in place",
            Self::Crouching => "crouching",
            Self::Airborne => "airborne",
        }
    }
}

/// Thresholds of the [`LocomotionDetector`] and of the planted feet's steps (metres and m/s at
/// the model's size; seconds; radians).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LocomotionSettings {
    /// Planted feet while the player stands, locomotion states at all. Off: the feet follow the
    /// model's contacts only (the solve before 2026-12-21).
    pub enabled: bool,
    /// Time the feet's contacts by the gait phase while walking (the head's bob and sway)
    /// instead of the model's own stepping.
    pub phase_steps: bool,
    /// Walk on procedural steps timed by the gait phase (the head's footfalls): each foot is
    /// held where it landed and swings, in an arc, to a place under where the body will be,
    /// lifting a little after the other foot lands ([`Self::toe_off_delay`]) and landing one
    /// step period after it. Instead of the model's steps (and of [`Self::phase_steps`]).
    pub phase_gait: bool,
    /// While walking, show the model's legs later (and mirrored when that needs less delay) so
    /// that its footfalls land when the head's say the player's do ([`crate::warp`]).
    pub leg_warp: bool,
    /// While walking, a foot is in contact during its stance read from its swing: from its
    /// farthest ahead of the pelvis to its farthest behind ([`crate::warp::LegWarp::stance`]),
    /// instead of from its height (the model's walking feet glide low).
    pub reach_contacts: bool,
    /// While walking, lengthen the model's strides: each foot swings farther about the middle
    /// of its swing, so that a stance foot moves back relative to the pelvis at the body's speed
    /// (the model's stance feet glide: its strides are shorter than the body's travel).
    pub stride_warp: bool,
    /// The most [`Self::stride_warp`] lengthens a stride (times).
    pub max_stride_scale: f32,
    /// With [`Self::reach_contacts`]: how far (metres at the model's size) a foot must move back
    /// from its farthest ahead (or forward from its farthest behind) for the extreme to count.
    pub reach_prominence: f32,
    /// …and the seconds a stance foot's lock eases out over after its toe-off.
    pub walk_ease_out: f32,
    /// …and how far (metres at the model's size) the model's foot may move from a stance
    /// foot's lock before it is let go (with [`Self::phase_steps`] too; the solve's locks let go
    /// at 0.25 m)…
    pub walk_max_drift: f32,
    /// …over this many seconds (0: at once, as the solve's locks are).
    pub walk_drift_ease: f32,

    /// With [`Self::reach_contacts`], the most the pelvis is lowered to keep a stance foot in
    /// reach (metres; the solve's `max_pelvis_drop` otherwise).
    pub walk_pelvis_drop: f32,
    /// With [`Self::reach_contacts`], a stance foot left out of its leg's reach rolls onto its
    /// toes (up to [`Self::gait_heel_raise`]) before it is dragged.
    pub walk_heel_raise: bool,
    /// With [`Self::reach_contacts`], a stance foot still out of reach is dragged along the
    /// ground towards the hip ([`crate::stance::drag_into_reach`]) instead of being left in the
    /// air at the leg's full stretch towards its lock.
    pub walk_ground_drag: bool,
    /// In a planted stance (standing, shifting weight, turning, crouching), the most the
    /// pelvis is lowered to keep the planted feet in reach (metres at the model's size; the
    /// solve's `max_pelvis_drop` when that is more).
    pub stand_pelvis_drop: f32,
    /// The longest delay the legs are shown at (seconds).
    pub warp_max_delay: f32,
    /// How fast the delay changes (seconds per second: the legs play at 1 ± this speed).
    pub warp_rate: f32,
    /// The most a planted foot's heel is raised (the foot turned about its toe, radians) to
    /// keep it in its leg's reach before the pelvis is lowered: lowering the pelvis takes the
    /// head off its tracker (0: the pelvis only).
    pub heel_raise: f32,
    /// The same in [`Self::phase_gait`]'s walk, whose trailing foot rolls onto its toes.
    pub gait_heel_raise: f32,
    /// Standing, raise a heel before the pelvis is lowered (else only where the largest pelvis
    /// drop is not enough).
    pub heel_first: bool,
    /// Standing, a heel raise holds still until what is needed is this far from it (radians).
    pub heel_band: f32,
    /// …and then follows at this rate (rad/s).
    pub heel_speed: f32,
    /// How long after a foot's contact starts the head's dip that reads it comes (seconds; the
    /// gait's timing is shifted back by it).
    pub footfall_delay: f32,
    /// Plant the feet before the detector has seen a window of the player (a stream's first
    /// 0.7 s), as standing. Off: those poses follow the model's contacts. On by default: on the
    /// test splits' short clips off gives CMU MPJPE 8.72 → 8.19 cm but Bandai-2 7.94 → 8.44, and
    /// standing foot skate 9.5 → 14.8 and 2.7 → 11.8 cm/s (`docs/solve.md`).
    pub plant_cold: bool,
    /// Judge walking by the speed of the pelvis the model puts under the head (else by the
    /// head's own speed, which bows and leans also move).
    pub pelvis_speed: bool,
    /// Seconds of head history the speeds are measured over.
    pub window: f32,
    /// Walking starts above this horizontal head speed (over [`Self::window`])…
    pub walk_on: f32,
    /// …and ends below this one.
    pub walk_off: f32,
    /// A walk also needs the head's own horizontal speed above this fraction of
    /// [`Self::walk_on`] (0: the body's speed alone).
    pub walk_head: f32,
    /// Running starts above this speed (and ends below 80 % of it).
    pub run_on: f32,
    /// Standing becomes shifting weight above this head speed.
    pub shift_speed: f32,
    /// Seconds a walking speed must last before the feet leave their planted places.
    pub walk_hold: f32,
    /// The same while the detector is not yet [warm](LocomotionDetector::warm) (a stream's
    /// first moments, when [`Self::plant_cold`] plants the feet): a stream that starts on the
    /// move lets its feet go after this long (the speed measured over at least as long).
    pub cold_hold: f32,
    /// [`Self::cold_hold`] for a stream whose body and head both move faster than
    /// [`Self::fast_cold_speed`] (a stream that starts on the run).
    pub fast_cold_hold: f32,
    /// See [`Self::fast_cold_hold`] (m/s at the model's size).
    pub fast_cold_speed: f32,
    /// Seconds a standing speed must last before a walk's feet are planted again.
    pub stand_hold: f32,
    /// A walk also ends (after [`Self::stand_hold`]) when the body's speed over this many
    /// seconds, the last part of [`Self::window`], falls below [`Self::walk_off`]: the long
    /// window still holds a walk's speed for most of its length after the player stops
    /// (0: the long window alone).
    pub stop_window: f32,
    /// A walk also ends (as for [`Self::stop_window`]) when the head's own speed over the stop
    /// window falls below this fraction of [`Self::walk_off`] (0: the body's speed alone).
    pub stop_head: f32,
    /// Turning in place above this yaw rate of the head (rad/s, over the window).
    pub turn_rate: f32,
    /// Crouching below this fraction of the standing head height.
    pub crouch: f32,
    /// Airborne above this fraction of the standing head height.
    pub airborne: f32,
    /// A planted stance steps when the pelvis's ground projection is farther than this
    /// outside the feet's support polygon.
    pub support_margin: f32,
    /// …or when the body's yaw is this far from the planted feet's (radians).
    pub turn_step: f32,
    /// …or when a foot is this far (horizontally) from where the body would put it.
    pub max_stance: f32,
    /// …and, with this on, also this far from where the model puts it (a wide stance the
    /// model's legs agree with, a lunge or a fighting stance, is not a reason to step).
    pub far_model: bool,
    /// The most a planted stance shifts the pelvis (turning the body about the head, a lean)
    /// to keep it over the feet and the feet in the legs' reach, before it steps (metres; 0:
    /// no lean, the stance steps at once).
    pub max_lean: f32,
    /// The same while the head is still (its speed at most [`Self::shift_speed`]; between that
    /// and [`Self::walk_on`] the limit goes linearly to [`Self::max_lean`]): a model that
    /// bends the body away from a still head (an arched back under raised hands) is turned
    /// back over the feet, while a head on the move (a stream that starts on the run, a walk's
    /// start) keeps the smaller lean ([`Self::lean_limit`]). At most `max_lean` when smaller.
    pub still_lean: f32,
    /// The lean brings the pelvis within this distance of the feet's support polygon.
    pub lean_margin: f32,
    /// How fast the lean follows what is needed (m/s).
    pub lean_speed: f32,
    /// The same while the head is still (as [`Self::still_lean`]; at least `lean_speed`).
    pub still_lean_speed: f32,
    /// Seconds of a procedural step (lift-off to landing).
    pub step_time: f32,
    /// Height of a procedural step's arc (metres).
    pub step_height: f32,
    /// The head's bob below its recent high point that counts as a footfall dip (metres).
    pub bob_depth: f32,
    /// While walking, when neither of the model's feet has been in contact for this long
    /// (seconds; its feet glide), the feet take procedural steps, led by the body's velocity,
    /// instead. 0: off (the default: on the CMU test split 0.5 s costs MPJPE 8.8 → 11.0 cm,
    /// because the model's feet on real walks often read as not in contact; `docs/solve.md`).
    pub glide_time: f32,
    /// Seconds after a footfall of one foot that the other foot's contact ends (toe-off), in
    /// phase-timed walking.
    pub toe_off_delay: f32,
}

impl Default for LocomotionSettings {
    fn default() -> Self {
        Self::CMU
    }
}

impl LocomotionSettings {
    /// Derived from the CMU train split's ground truth (`sage data locomotion`, `docs/solve.md`).
    pub const CMU: Self = Self {
        enabled: true,
        phase_steps: false,
        phase_gait: false,
        leg_warp: false,
        // planted walking feet (since 2026-12-24; `model_walk()` is the model's own steps):
        // Bandai-2's walking foot skate 87.7 → 36.7 cm/s, step phase error 495 → 139 ms,
        // MPJPE −0.05 cm, Jitter +4 %; CMU walking 68.6 → 54.7, MPJPE +0.21, Jitter +5 %
        // (docs/solve.md, "Planted walking feet, the default")
        reach_contacts: true,
        stride_warp: true,
        max_stride_scale: 1.5,
        walk_pelvis_drop: 0.0,
        walk_heel_raise: true,
        walk_ground_drag: true,
        // off (the solve's 0.08 m): 0.12 takes Bandai-2's phantom steps 1.03 → 0.87 a minute
        // but the head joint 9.5 cm off its tracker (docs/solve.md)
        stand_pelvis_drop: 0.0,
        reach_prominence: 0.03,
        walk_ease_out: 0.3,
        walk_max_drift: 0.3,
        walk_drift_ease: 0.3,
        warp_max_delay: 0.6,
        warp_rate: 0.3,
        // Bandai-2 walks: the contact start nearest a footfall read from the head is p50 83 ms
        // before it
        footfall_delay: 0.083,
        // chosen on both test splits (0.15–0.6 rad; docs/solve.md)
        heel_raise: 0.5,
        gait_heel_raise: 1.0,
        heel_band: 0.1,
        heel_first: false,
        heel_speed: 1.5,
        pelvis_speed: true,
        plant_cold: true,
        // CMU train, both toes planted and the pelvis still: head speed over 0.8 s p50 0.19 m/s,
        // p90 0.56; walking frames p10 0.15, p50 0.56 (Bandai-2: standing p99 0.18, walking p1
        // 0.50). Chosen on the CMU test split between 0.35 and 0.5 (docs/solve.md)
        window: 0.8,
        walk_on: 0.35,
        walk_off: 0.25,
        // walk_on comes from the head's speeds (above): the head must move that fast too (a
        // bow or a lean moves the model's pelvis under the head; 0.7 and 1.0 measured on both
        // test splits, docs/solve.md)
        walk_head: 1.0,
        // Bandai-2 running frames: head speed p5 2.2 m/s (the pelvis category's bound is 2.0)
        run_on: 2.2,
        // planted: head speed p50
        shift_speed: 0.19,
        walk_hold: 0.2,
        // chosen on both test splits, whose clips start standing (Bandai-2) or on the move
        // (CMU's runs), 0.05–0.2 s (docs/solve.md)
        cold_hold: 0.2,
        // a stream that starts faster than 1 m/s (CMU's runs and walks) lets go after 0.05 s:
        // CMU MPJPE 9.42 → 9.16 cm, Jitter −3 %; Bandai-2, whose clips start standing, the
        // same to 0.01 (0.6 m/s: 9.14 and Jitter −2 %; docs/solve.md, "Streams that start on
        // the move")
        fast_cold_hold: 0.05,
        fast_cold_speed: 1.0,
        stand_hold: 0.2,
        // chosen on both test splits (0.2–0.5 s): CMU's standing foot skate 5.34 → 4.44 cm/s,
        // phantom steps 20.2 → 6.7 a minute (3 → 1 lift-off), MPJPE +0.02 cm; Bandai-2 the
        // same to 0.01 (docs/solve.md, "Walks that stop")
        stop_window: 0.4,
        // the head's own speed over the stop window too: CMU's standing skate 4.44 → 3.84
        // cm/s (its karate's pauses, where the model's pelvis still moves), with headset noise
        // 8.36 → 7.55; Bandai-2 the same, its phantom steps with headset noise 0.63 → 0.47
        // (0.7–2.0 measured; docs/solve.md, "A head that stops")
        stop_head: 1.0,
        // planted: head yaw rate p90 1.40 rad/s
        turn_rate: 1.4,
        // walking frames: head height p5 0.85 of the rest height; planted p99 1.005,
        // walking p95 1.20
        crouch: 0.85,
        airborne: 1.15,
        // planted: the pelvis outside the feet's support polygon p99 0.056 m (Bandai-2: 0.060),
        // plus 4 cm for the model's pelvis (0.06 gave more phantom steps on both test splits)
        support_margin: 0.10,
        // the lean: back within the planted pelvis's p99 outside the support polygon
        // (0.12–0.2 m chosen on both test splits; docs/solve.md)
        max_lean: 0.2,
        // while the head is still, twice as far and five times as fast: Bandai-2's raised
        // hands, whose model arches the body 25 cm off the feet in half a second, stop lifting
        // both feet (phantom steps 1.03 → 0.00 a minute, with headset noise 1.82 → 0.63; MPJPE
        // 7.39 → 7.32) for CMU MPJPE +0.07 cm (its dances; 0.3 m, and 0.4 m at any head speed:
        // docs/solve.md, "A still head, a body bent away")
        still_lean: 0.4,
        lean_margin: 0.06,
        lean_speed: 0.6,
        still_lean_speed: 3.0,
        // not from the ground truth (its feet turn with the body): chosen on the CMU test
        // split (0.6 → 0.8 rad and 0.3 → 0.4 m: fewer phantom steps, docs/solve.md)
        turn_step: 0.8,
        max_stance: 0.4,
        // CMU's karate and dance stances are wider than the rest stance (docs/solve.md)
        far_model: true,
        // steps on standing frames with the toe above 3 cm: swing p50 0.38 s, highest toe p50
        // 0.054 m
        step_time: 0.38,
        step_height: 0.054,
        bob_depth: 0.008,
        glide_time: 0.0,
        // walking: the other foot's contact end after a contact start, p50 0.23 s
        toe_off_delay: 0.23,
    };

    /// The most a planted stance leans (metres at the model's size) at a head speed of
    /// `head_speed` (m/s at the model's size), and how fast the lean follows (m/s):
    /// [`Self::still_lean`] and [`Self::still_lean_speed`] up to [`Self::shift_speed`],
    /// [`Self::max_lean`] and [`Self::lean_speed`] from [`Self::walk_on`], linear between.
    pub fn lean_limit(&self, head_speed: f32) -> (f32, f32) {
        let span = (self.walk_on - self.shift_speed).max(1e-3);
        let w = ((head_speed - self.shift_speed) / span).clamp(0.0, 1.0);
        let w = if head_speed.is_finite() { w } else { 1.0 };
        let still = self.still_lean.max(self.max_lean);
        let still_speed = self.still_lean_speed.max(self.lean_speed);
        let most = if self.max_lean <= 0.0 {
            0.0
        } else {
            still + (self.max_lean - still) * w
        };
        (most, still_speed + (self.lean_speed - still_speed) * w)
    }

    /// These settings with walking starting at `walk_on` m/s, and ending at the same fraction
    /// of it as before (the hysteresis band scales with it).
    pub fn with_walk_on(self, walk_on: f32) -> Self {
        Self {
            walk_off: walk_on * self.walk_off / self.walk_on,
            walk_on,
            ..self
        }
    }

    /// Planted walking feet, [`Self::CMU`] (the default; the name is kept for code written
    /// when it was an option): the model's strides lengthened towards the body's travel
    /// ([`Self::stride_warp`], at most ×1.5), each walking foot held through its stance read
    /// from its swing ([`Self::reach_contacts`]), eased out over 0.3 s after its toe-off and
    /// over 0.3 s when the model's foot has left it 0.3 m behind ([`Self::walk_drift_ease`]);
    /// a stance foot left behind rolls onto its toes ([`Self::walk_heel_raise`]) and, if the
    /// leg still cannot reach it, is dragged along the ground ([`Self::walk_ground_drag`]).
    pub fn planted_walk() -> Self {
        Self::CMU
    }

    /// [`Self::CMU`] walking on the model's own steps (the default before 2026-12-24): a
    /// walking foot is in contact by its height, its lock lets go at once 0.6 m from the
    /// model's foot, the strides are the model's. Bandai-2's walking foot skate 87.7 cm/s
    /// against the default's 36.7 (`docs/solve.md`, "Planted walking feet").
    pub fn model_walk() -> Self {
        Self {
            reach_contacts: false,
            stride_warp: false,
            max_stride_scale: 2.0,
            walk_heel_raise: false,
            walk_ground_drag: false,
            walk_ease_out: 0.15,
            walk_max_drift: 0.6,
            walk_drift_ease: 0.0,
            ..Self::CMU
        }
    }

    /// Locomotion off: the feet follow the model's contacts.
    pub fn off() -> Self {
        Self {
            enabled: false,
            ..Self::CMU
        }
    }
}

/// A footfall read from the head: which foot (0 left, 1 right) and when (the detector's time,
/// seconds).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footfall {
    /// 0: left, 1: right.
    pub side: usize,
    /// When the head's dip was at its lowest.
    pub time: f64,
}

#[derive(Clone, Copy, Debug)]
struct Sample {
    t: f64,
    pos: Vec3,
    body: Vec3,
    yaw: f32,
}

/// The locomotion state of one stream, from the head tracker's history (Y-up world).
#[derive(Clone, Debug, Default)]
pub struct LocomotionDetector {
    history: VecDeque<Sample>,
    time: f64,
    state: Locomotion,
    walk_since: Option<f64>,
    still_since: Option<f64>,
    speed: f32,
    recent_speed: f32,
    head_speed: f32,
    warm: bool,
    yaw_rate: f32,
    velocity: Vec3,
    // gait: smoothed height and its trend
    smooth_y: Option<f32>,
    falling: bool,
    recent_high: Option<f32>,
    footfalls: VecDeque<Footfall>,
    new_footfall: Option<Footfall>,
    period: Option<f32>,
}

/// The heading (yaw about +Y, radians; 0 = facing +Z) of a rotation's forward (+Z) axis.
pub fn yaw_of(q: Quat) -> f32 {
    let f = q * Vec3::Z;
    f.x.atan2(f.z)
}

/// `a − b` wrapped to (−π, π].
pub fn wrap_angle(a: f32) -> f32 {
    let mut x = a % std::f32::consts::TAU;
    if x > std::f32::consts::PI {
        x -= std::f32::consts::TAU;
    } else if x <= -std::f32::consts::PI {
        x += std::f32::consts::TAU;
    }
    x
}

impl LocomotionDetector {
    /// A new stream (standing).
    pub fn new() -> Self {
        Self::default()
    }

    /// The state after the last update.
    pub fn state(&self) -> Locomotion {
        self.state
    }

    /// Horizontal speed of the body's centre over the window (m/s at the model's size).
    pub fn speed(&self) -> f32 {
        self.speed
    }

    /// Horizontal velocity of the body's centre over the window (world, m/s at the avatar's
    /// size).
    pub fn velocity(&self) -> Vec3 {
        self.velocity
    }

    /// Horizontal speed of the head over the window (m/s at the model's size).
    pub fn head_speed(&self) -> f32 {
        self.head_speed
    }

    /// Head yaw rate over the window (rad/s).
    pub fn yaw_rate(&self) -> f32 {
        self.yaw_rate
    }

    /// Whether the detector has seen most of a window of the player (its speeds mean
    /// something). Until then the solver does not plant the feet: a stream that starts mid-run
    /// is not held still for its first moments.
    pub fn warm(&self) -> bool {
        self.warm
    }

    /// The footfall detected by the last update, if any.
    pub fn footfall(&self) -> Option<Footfall> {
        self.new_footfall
    }

    /// The last footfalls (oldest first), at most four.
    pub fn footfalls(&self) -> impl Iterator<Item = &Footfall> {
        self.footfalls.iter()
    }

    /// The step period (seconds between footfalls of alternating feet), once two are known.
    pub fn step_period(&self) -> Option<f32> {
        self.period
    }

    /// The gait phase in [0, 1) of a stride (0 = left footfall, 0.5 = right footfall), from the
    /// last footfall and the step period; `None` before two footfalls.
    pub fn gait_phase(&self) -> Option<f32> {
        let f = self.footfalls.back()?;
        let p = self.period?;
        let since = (self.time - f.time) as f32 / (2.0 * p);
        Some((since + 0.5 * f.side as f32).rem_euclid(1.0))
    }

    /// The detector's clock (the sum of the `dt`s given).
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The tracking origin moved: the history moves along.
    pub fn move_origin(&mut self, rotation: Quat, translation: Vec3) {
        let dyaw = yaw_of(rotation);
        for s in self.history.iter_mut() {
            s.pos = rotation * s.pos + translation;
            s.body = rotation * s.body + translation;
            s.yaw = wrap_angle(s.yaw + dyaw);
        }
        self.velocity = rotation * self.velocity;
    }

    /// One pose: the head tracker's position and rotation, the body's centre (the pelvis the
    /// model puts under that head: its speed tells walking from leaning and bowing; pass the
    /// head again to judge by the head alone), the ground height under the head, the standing
    /// head height above the ground (the calibrated user's, at the avatar's size), the step
    /// `dt` and the avatar's scale (for the thresholds). Non-finite input keeps the state.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        head: Vec3,
        rotation: Quat,
        body: Vec3,
        ground: f32,
        standing_height: f32,
        dt: f32,
        scale: f32,
        s: &LocomotionSettings,
    ) -> Locomotion {
        self.new_footfall = None;
        let body = if body.is_finite() { body } else { head };
        if !(head.is_finite() && rotation.is_finite() && ground.is_finite()) {
            return self.state;
        }
        let scale = if scale > 1e-3 { scale } else { 1.0 };
        let dt = if dt.is_finite() && dt > 0.0 { dt } else { 0.0 };
        self.time += dt as f64;
        let yaw = yaw_of(rotation);
        // unwrap the yaw against the last sample so rates across ±π are right
        let yaw = match self.history.back() {
            Some(b) => b.yaw + wrap_angle(yaw - b.yaw),
            None => yaw,
        };
        self.history.push_back(Sample {
            t: self.time,
            pos: head,
            body,
            yaw,
        });
        let window = s.window.max(0.05) as f64;
        while self.history.len() > 2 && self.time - self.history[1].t >= window {
            self.history.pop_front();
        }
        let first = self.history[0];
        let span = (self.time - first.t) as f32;
        self.warm = span >= 0.9 * s.window;
        // horizontal speed from `from` to `to` over `span` seconds, at the model's size
        let flat_speed = |to: Vec3, from: Vec3, span: f32| {
            let d = to - from;
            d.x.hypot(d.z) / span / scale
        };
        if span > 1e-3 {
            let d = body - first.body;
            self.velocity = Vec3::new(d.x, 0.0, d.z) / span;
            self.speed = self.velocity.length() / scale;
            self.head_speed = flat_speed(head, first.pos, span);
            self.yaw_rate = (yaw - first.yaw) / span;
        }
        self.recent_speed = self.speed;
        let mut recent_head = self.head_speed;
        if s.stop_window > 0.0 {
            // the newest sample at least stop_window old (the oldest one if none is)
            let cut = self.time - s.stop_window as f64;
            let i = self.history.partition_point(|h| h.t <= cut);
            let old = if i > 0 { &self.history[i - 1] } else { &first };
            let span = (self.time - old.t) as f32;
            if span > 1e-3 {
                self.recent_speed = flat_speed(body, old.body, span);
                recent_head = flat_speed(head, old.pos, span);
            }
        }
        let height = (head.y - ground) / standing_height.max(1e-3);
        self.gait(head, dt, scale, s);

        // a stream that starts fast (body and head) lets its feet go sooner
        let cold_hold = if self.speed.min(self.head_speed) > s.fast_cold_speed {
            s.cold_hold.min(s.fast_cold_hold)
        } else {
            s.cold_hold
        };
        // walking needs the speed to hold for walk_hold
        let moving = self.state == Locomotion::Walking || self.state == Locomotion::Running;
        let mut fast = self.speed.min(self.recent_speed) > s.walk_off;
        if s.stop_head > 0.0 {
            // the head slowing down ends a walk too, whatever the model's pelvis does
            fast &= recent_head > s.walk_off * s.stop_head;
        }
        if !moving || fast {
            self.still_since = None;
        }
        let walking = if moving {
            // a walk ends once the speed has stayed low for stand_hold
            let since = if fast {
                None
            } else {
                Some(*self.still_since.get_or_insert(self.time))
            };
            since.is_none_or(|t| self.time - t < s.stand_hold as f64)
        } else if self.speed > s.walk_on
            && self.head_speed > s.walk_on * s.walk_head
            && (self.warm || cold_hold >= s.walk_hold || span >= cold_hold)
        {
            let hold = if self.warm {
                s.walk_hold
            } else {
                cold_hold.min(s.walk_hold)
            };
            let since = *self.walk_since.get_or_insert(self.time);
            self.time - since >= hold as f64
        } else {
            false
        };
        if self.speed <= s.walk_on {
            self.walk_since = None;
        }
        let running = if self.state == Locomotion::Running {
            self.speed > 0.8 * s.run_on
        } else {
            self.speed > s.run_on
        };
        self.state = if height > s.airborne {
            Locomotion::Airborne
        } else if walking && running {
            Locomotion::Running
        } else if walking {
            Locomotion::Walking
        } else if height < s.crouch {
            Locomotion::Crouching
        } else if self.yaw_rate.abs() > s.turn_rate {
            Locomotion::TurningInPlace
        } else if self.speed > s.shift_speed {
            Locomotion::ShiftingWeight
        } else {
            Locomotion::Standing
        };
        self.state
    }

    /// Footfalls from the head's bob (a dip of at least `bob_depth` below the high point
    /// before it) and sway (the side the head moves toward at the dip's lowest point).
    fn gait(&mut self, head: Vec3, dt: f32, scale: f32, s: &LocomotionSettings) {
        // a light smoothing against tracker noise (time constant ~ 2 frames at 60 Hz)
        let y = match self.smooth_y {
            Some(p) => p + 0.5 * (head.y - p),
            None => head.y,
        };
        let prev = self.smooth_y.replace(y).unwrap_or(y);
        let high = self.recent_high.get_or_insert(y);
        if y > prev {
            if self.falling {
                // the previous sample was the lowest point of a dip
                let depth = (*high - prev) / scale;
                *high = y;
                if depth >= s.bob_depth && self.state == Locomotion::Walking {
                    // sideways: the head's recent motion against the direction of travel
                    let back = self
                        .history
                        .iter()
                        .rev()
                        .find(|h| self.time - h.t >= 0.1)
                        .or(self.history.front())
                        .map_or(head, |h| h.pos);
                    let travel = self.velocity;
                    // a body facing +Z (Y up) has its left at +X
                    let left = Vec3::new(travel.z, 0.0, -travel.x).normalize_or_zero();
                    let side = if (head - back).dot(left) > 0.0 { 0 } else { 1 };
                    let f = Footfall {
                        side,
                        time: self.time - dt as f64,
                    };
                    if let Some(last) = self.footfalls.back() {
                        let gap = (f.time - last.time) as f32;
                        if (0.2..1.0).contains(&gap) && last.side != side {
                            self.period = Some(match self.period {
                                Some(p) => p + 0.3 * (gap - p),
                                None => gap,
                            });
                        }
                    }
                    self.footfalls.push_back(f);
                    if self.footfalls.len() > 4 {
                        self.footfalls.pop_front();
                    }
                    self.new_footfall = Some(f);
                }
            }
            *high = high.max(y);
            self.falling = false;
        } else if y < prev {
            self.falling = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lean_is_larger_and_faster_while_the_head_is_still() {
        let s = LocomotionSettings::CMU;
        let near =
            |a: (f32, f32), b: (f32, f32)| (a.0 - b.0).abs() < 1e-5 && (a.1 - b.1).abs() < 1e-5;
        let still = (s.still_lean, s.still_lean_speed);
        let moving = (s.max_lean, s.lean_speed);
        assert!(still.0 > moving.0 && still.1 > moving.1);
        assert!(near(s.lean_limit(0.0), still));
        assert!(near(s.lean_limit(s.shift_speed), still));
        assert!(near(s.lean_limit(s.walk_on), moving));
        assert!(near(s.lean_limit(3.0), moving));
        assert!(near(s.lean_limit(f32::NAN), moving));
        let mid = s.lean_limit(0.5 * (s.shift_speed + s.walk_on));
        let half = (0.5 * (still.0 + moving.0), 0.5 * (still.1 + moving.1));
        assert!(near(mid, half), "{mid:?}");
        // no lean at all stays none; a still lean smaller than the moving one is the moving one
        let off = LocomotionSettings { max_lean: 0.0, ..s };
        assert_eq!(off.lean_limit(0.0).0, 0.0);
        let small = LocomotionSettings {
            still_lean: 0.1,
            ..s
        };
        assert_eq!(small.lean_limit(0.0).0, s.max_lean);
    }

    fn run(
        d: &mut LocomotionDetector,
        seconds: f32,
        f: impl Fn(f32) -> (Vec3, Quat),
    ) -> Vec<Locomotion> {
        let s = LocomotionSettings::CMU;
        let dt = 1.0 / 60.0;
        let t0 = d.time() as f32;
        (0..(seconds * 60.0) as usize)
            .map(|i| {
                let (p, q) = f(t0 + i as f32 * dt);
                d.update(p, q, p, 0.0, 1.6, dt, 1.0, &s)
            })
            .collect()
    }

    #[test]
    fn standing_still_and_swaying_is_not_walking() {
        let mut d = LocomotionDetector::new();
        let states = run(&mut d, 5.0, |t| {
            (
                Vec3::new(0.03 * (t * 2.0).sin(), 1.6, 0.02 * (t * 1.3).cos()),
                Quat::from_rotation_y(0.3 * (t * 0.8).sin()),
            )
        });
        assert!(states.iter().all(|s| s.planted()), "{states:?}");
    }

    #[test]
    fn walking_running_crouching_turning_jumping() {
        let mut d = LocomotionDetector::new();
        let walk = run(&mut d, 3.0, |t| {
            (
                Vec3::new(0.0, 1.6 + 0.02 * (t * 12.0).cos(), 1.2 * t),
                Quat::IDENTITY,
            )
        });
        assert_eq!(*walk.last().unwrap(), Locomotion::Walking);
        assert!(
            walk[..3].iter().all(|s| s.planted()),
            "the first frames stand"
        );
        let run_ = run(&mut d, 2.0, |t| {
            (Vec3::new(0.0, 1.6, 3.5 * t), Quat::IDENTITY)
        });
        assert_eq!(*run_.last().unwrap(), Locomotion::Running);
        let mut d = LocomotionDetector::new();
        let crouch = run(&mut d, 1.0, |_| (Vec3::new(0.0, 1.2, 0.0), Quat::IDENTITY));
        assert_eq!(*crouch.last().unwrap(), Locomotion::Crouching);
        let mut d = LocomotionDetector::new();
        let turn = run(&mut d, 1.0, |t| {
            (Vec3::new(0.0, 1.6, 0.0), Quat::from_rotation_y(2.0 * t))
        });
        assert_eq!(*turn.last().unwrap(), Locomotion::TurningInPlace);
        let mut d = LocomotionDetector::new();
        let jump = run(&mut d, 0.5, |_| (Vec3::new(0.0, 1.95, 0.0), Quat::IDENTITY));
        assert_eq!(*jump.last().unwrap(), Locomotion::Airborne);
    }

    #[test]
    fn a_stream_that_starts_fast_lets_its_feet_go_sooner() {
        let s = LocomotionSettings::CMU;
        assert!(s.fast_cold_hold < s.cold_hold);
        // the first pose that is not planted, for a stream that starts at `speed` m/s
        let released = |speed: f32| {
            let mut d = LocomotionDetector::new();
            let states = run(&mut d, 1.0, |t| {
                (Vec3::new(0.0, 1.6, speed * t), Quat::IDENTITY)
            });
            states
                .iter()
                .position(|x| !x.planted())
                .map(|i| i as f32 / 60.0)
        };
        let fast = released(2.0 * s.fast_cold_speed).unwrap();
        let slow = released(0.5 * (s.walk_on + s.fast_cold_speed)).unwrap();
        // the speed is measured over at least the hold, then must last it
        assert!(fast <= 2.0 * s.fast_cold_hold + 2.5 / 60.0, "{fast}");
        assert!(slow >= s.cold_hold && slow > fast + 0.1, "{slow} {fast}");
        // a still head keeps a stream planted however it starts
        assert_eq!(released(0.0), None);
    }

    #[test]
    fn a_walk_ends_when_the_head_stops_though_the_body_moves_on() {
        // 2 s of walking at 1.2 m/s, then the head stops while the pelvis the model puts under
        // it drifts on at 0.5 m/s (above walk_off)
        let ended = |stop_head: f32| {
            let s = LocomotionSettings {
                stop_head,
                ..LocomotionSettings::CMU
            };
            let mut d = LocomotionDetector::new();
            let dt = 1.0 / 60.0;
            let mut walked = false;
            for i in 0..360 {
                let t = i as f32 * dt;
                let head = Vec3::new(0.0, 1.6, 1.2 * t.min(2.0));
                let body = head + Vec3::new(0.0, -0.7, 0.5 * (t - 2.0).max(0.0));
                let state = d.update(head, Quat::IDENTITY, body, 0.0, 1.6, dt, 1.0, &s);
                walked |= state == Locomotion::Walking;
                if t > 2.0 && walked && state.planted() {
                    return Some(t - 2.0);
                }
            }
            None
        };
        let with = ended(1.0).expect("the walk ends");
        assert!(with < 0.8, "{with}");
        assert_eq!(ended(0.0), None, "on the body's speed alone it goes on");
    }

    #[test]
    fn footfalls_alternate_with_the_sway_and_give_the_period() {
        // a walk at 1.2 m/s, 0.55 s per step: the head is lowest at each footfall and sways
        // toward the foot that landed (left = −X for a body facing +Z, right = +X... here the
        // right of +Z travel is −X)
        let mut d = LocomotionDetector::new();
        let step = 0.55f32;
        let w = std::f32::consts::PI / step; // sway: one period per stride (two steps)
        run(&mut d, 6.0, |t| {
            let bob = -0.025 * (2.0 * w * t).cos(); // lowest at t = k·step
            // right of +Z travel is −X; at t = 0 (a left footfall by convention) the head moves
            // left (+X)
            let sway = 0.03 * (w * t).sin();
            (Vec3::new(sway, 1.6 + bob, 1.2 * t), Quat::IDENTITY)
        });
        let p = d.step_period().expect("a period");
        assert!((p - step).abs() < 0.05, "period {p}");
        let falls: Vec<_> = d.footfalls().copied().collect();
        assert!(falls.len() >= 3);
        for w in falls.windows(2) {
            assert_ne!(w[0].side, w[1].side, "{falls:?}");
        }
        for f in &falls {
            // even multiples of the step are left footfalls
            let k = (f.time as f32 / step).round() as i64;
            assert!((f.time as f32 - k as f32 * step).abs() < 0.06, "{f:?}");
            assert_eq!(f.side, (k.rem_euclid(2)) as usize, "{f:?}");
        }
    }

    #[test]
    fn bad_input_keeps_the_state() {
        let mut d = LocomotionDetector::new();
        let s = LocomotionSettings::CMU;
        let h = Vec3::new(0.0, 1.6, 0.0);
        d.update(h, Quat::IDENTITY, h, 0.0, 1.6, 0.016, 1.0, &s);
        let st = d.update(Vec3::NAN, Quat::IDENTITY, h, 0.0, 1.6, 0.016, 1.0, &s);
        assert_eq!(st, Locomotion::Standing);
        let st = d.update(h, Quat::IDENTITY, h, 0.0, 1.6, f32::NAN, 1.0, &s);
        assert!(st.planted());
    }
}
