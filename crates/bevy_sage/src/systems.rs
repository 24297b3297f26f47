//! The staged systems of [`crate::SageSystems`].

use crate::avatar::{
    AvatarJoint, AvatarRuntime, BodyPose, HeadHeight, PoseSource, SageAvatar, SolveGround,
    TimedPose, TrackingStatus, neutral_pose,
};
use crate::mannequin::{ANKLE_CLEARANCE, TOE_CLEARANCE};
use crate::tracker::{Tracker, TrackerRole, TrackerSample, TrackerSamples, TrackerSource};
use crate::{
    CalibrationDone, PoseEstimated, Recalibrate, SageModel, SageSettings, TrackingLost,
    TrackingRestored, model_head_height, rig_head_height,
};
use bevy::math::Affine3A;
use bevy::platform::collections::HashMap;
use bevy::prelude::*;
use bevy::tasks::{AsyncComputeTaskPool, Task, block_on};
use bevy::transform::helper::TransformHelper;
use sage_body::{
    Joint, NUM_JOINTS, bevy_to_model_pos, bevy_to_model_rot, forward_kinematics,
    model_to_bevy_rot,
};
use sage_model::estimator::{PreparedStep, StreamState, pose_from_output, refine_batch};
use sage_solve::{FootClearance, JointTarget, SolveInput};
use sage_model::fast::Workspace;
use sage_motion::features::TrackerFrame;
use std::time::Instant;

/// One prepared model step.
#[derive(Clone, Debug)]
pub(crate) struct Job {
    avatar: Entity,
    tick: u64,
    time: f64,
    yaw: f32,
    /// Tracked head joint at the step's time (Bevy world).
    head: Vec3,
    /// The joint poses fed to the model at the step's time (head, left wrist, right wrist;
    /// Bevy world; a lost hand's synthesized pose): the solve stage's targets.
    trackers: [(Vec3, Quat); 3],
    /// The arms' IK weights at the step's time (a lost hand eases to 0).
    hand_weight: [f32; 2],
    /// The avatar's n-th step this frame (the refiner runs round by round).
    round: usize,
}

/// One model step's pose after the solve stage.
#[derive(Clone, Debug)]
pub(crate) struct StepPose {
    est: sage_model::PoseEstimate,
    local: [Quat; NUM_JOINTS],
    global: [Quat; NUM_JOINTS],
    positions: [Vec3; NUM_JOINTS],
    pelvis: Vec3,
    raw_local: [Quat; NUM_JOINTS],
    raw_positions: [Vec3; NUM_JOINTS],
    contact: [bool; 2],
    pelvis_drop: f32,
}

/// The model steps of this frame, passed from stage to stage, and timing counters.
#[derive(Resource, Default)]
pub struct StepBatch {
    pub(crate) jobs: Vec<Job>,
    windows: Vec<f32>,
    upper: Vec<f32>,
    lower: Vec<f32>,
    unrefined: Vec<f32>,
    refined: Vec<f32>,
    /// The solved pose of every job (`None`: its avatar is gone).
    poses: Vec<Option<StepPose>>,
    ws: Workspace,
    /// Model steps run this frame (all avatars).
    pub steps: usize,
    /// Seconds spent in the model stages (upper, lower, decode, refine) this frame.
    pub model_seconds: f64,
    /// Seconds spent in the plugin's own work (gather, solve, apply) this frame.
    pub plugin_seconds: f64,
    /// Seconds of that in the solve stage (pose placement and the solve of new model steps).
    pub solve_seconds: f64,
    /// Model steps since start.
    pub total_steps: u64,
    /// Seconds in the model stages since start.
    pub total_model_seconds: f64,
    /// Seconds in gather + solve + apply since start.
    pub total_plugin_seconds: f64,
    /// Seconds in the solve stage since start.
    pub total_solve_seconds: f64,
}

impl StepBatch {
    fn clear(&mut self) {
        self.jobs.clear();
        self.windows.clear();
        self.upper.clear();
        self.lower.clear();
        self.unrefined.clear();
        self.refined.clear();
        self.poses.clear();
        self.steps = 0;
        self.model_seconds = 0.0;
        self.plugin_seconds = 0.0;
        self.solve_seconds = 0.0;
    }
    fn add(&mut self, job: Job, p: PreparedStep) {
        self.windows.extend(p.window);
        self.upper.extend(p.noise_upper);
        self.lower.extend(p.noise_lower);
        self.jobs.push(job);
    }
    fn model_time(&mut self, t: Instant) {
        let s = t.elapsed().as_secs_f64();
        self.model_seconds += s;
        self.total_model_seconds += s;
    }
    fn plugin_time(&mut self, t: Instant) {
        let s = t.elapsed().as_secs_f64();
        self.plugin_seconds += s;
        self.total_plugin_seconds += s;
    }
}

impl AvatarRuntime {
    /// Starts a new stream at the next valid input (after a loss, a calibration, a seek).
    pub fn restart(&mut self) {
        self.generation += 1;
        self.t0 = None;
        self.next_tick = 0;
        if let Some(s) = self.stream.as_mut() {
            s.reset();
        }
        self.solver.reset();
        self.last_solve = None;
    }
}

/// The neutral pose's wrists relative to the head joint, facing +Z, on the model's skeleton:
/// `(offset, wrist rotation)` for the left and right hand (the relaxed place of a lost hand).
fn relaxed_hands() -> [(Vec3, Quat); 2] {
    static R: std::sync::OnceLock<[(Vec3, Quat); 2]> = std::sync::OnceLock::new();
    *R.get_or_init(|| {
        let f = forward_kinematics(
            &sage_body::Skeleton::smpl_mean(),
            &neutral_pose(Quat::IDENTITY),
            Vec3::ZERO,
        );
        let head = f.positions[sage_body::Joint::Head.index()];
        [sage_body::Joint::LeftWrist, sage_body::Joint::RightWrist]
            .map(|j| (f.positions[j.index()] - head, f.global_rotations[j.index()]))
    })
}

/// The relaxed place of hand `k` for a head pose, at the user's size `size` (user / model).
fn relaxed_hand(k: usize, head: (Vec3, Quat), size: f32) -> (Vec3, Quat) {
    let fwd = head.1 * Vec3::Z;
    let yaw = if fwd.x.abs() + fwd.z.abs() > 1e-4 {
        Quat::from_rotation_y(fwd.x.atan2(fwd.z))
    } else {
        Quat::IDENTITY
    };
    let (off, rot) = relaxed_hands()[k];
    (head.0 + yaw * off * size, (yaw * rot).normalize())
}

fn ease(u: f32) -> f32 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

fn median(v: &mut [f32]) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

/// Stage 1: sample trackers, check tracking, calibrate, prepare the due model steps.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gather(
    time: Res<Time>,
    settings: Res<SageSettings>,
    model: Option<Res<SageModel>>,
    mut batch: ResMut<StepBatch>,
    helper: TransformHelper,
    mut trackers: Query<(Entity, &Tracker, &mut TrackerSamples)>,
    mut avatars: Query<(Entity, &SageAvatar, &mut AvatarRuntime)>,
    mut recalibrate: MessageReader<Recalibrate>,
    mut lost_w: MessageWriter<TrackingLost>,
    mut restored_w: MessageWriter<TrackingRestored>,
    mut calib_w: MessageWriter<CalibrationDone>,
) {
    let start = Instant::now();
    batch.clear();
    let now = time.elapsed_secs_f64();
    let dt = 1.0 / settings.rate;
    // sample the transform-driven trackers at this frame's time
    for (e, t, mut s) in &mut trackers {
        if t.source == TrackerSource::Transform
            && let Ok(g) = helper.compute_global_transform(e)
        {
            let (_, rotation, position) = g.to_scale_rotation_translation();
            // a refused sample (non-finite, same time) is counted and dropped
            let _ = s.push(TrackerSample {
                time: now,
                position,
                rotation,
            });
        }
    }
    let mut roles: HashMap<Entity, [Option<Entity>; 3]> = HashMap::default();
    for (e, t, _) in &trackers {
        let slot = &mut roles.entry(t.avatar).or_default()[t.role.index()];
        if slot.is_none() {
            *slot = Some(e);
        }
    }
    let recal: Vec<Entity> = recalibrate.read().map(|m| m.avatar).collect();
    for (avatar, settings_a, mut rt) in &mut avatars {
        let slots = roles.get(&avatar).copied().unwrap_or_default();
        // tracking check
        let mut bad = Vec::new();
        for role in TrackerRole::ALL {
            let ok = slots[role.index()]
                .and_then(|e| trackers.get(e).ok())
                .is_some_and(|(_, _, s)| {
                    s.latest()
                        .is_some_and(|l| l.time >= now - settings_a.lost_after as f64)
                        && s.frozen_for(now) < settings_a.frozen_after as f64
                });
            if !ok {
                bad.push(role);
            }
        }
        // messages: each bad tracker reported once; restored when all are good again
        let newly: Vec<TrackerRole> = bad
            .iter()
            .copied()
            .filter(|r| !rt.reported[r.index()])
            .collect();
        if !newly.is_empty() {
            for r in &newly {
                rt.reported[r.index()] = true;
            }
            lost_w.write(TrackingLost {
                avatar,
                trackers: newly,
            });
        }
        if bad.is_empty() && rt.reported.iter().any(|r| *r) {
            rt.reported = [false; 3];
            restored_w.write(TrackingRestored { avatar });
        }
        if bad.contains(&TrackerRole::Head) {
            // a lost head: the whole body holds, then eases to neutral
            if rt.status == TrackingStatus::Tracking {
                rt.status = TrackingStatus::Lost { since: now };
                rt.held = rt.history.back().copied();
                rt.restart();
            }
            continue;
        }
        match rt.status {
            TrackingStatus::Lost { .. } => {
                // blend from what is shown now into the new estimates
                rt.held = None;
                let shown = rt.last_shown;
                rt.history.clear();
                if let Some(mut p) = shown {
                    p.time = now - dt;
                    rt.history.push_back(p);
                }
                rt.status = TrackingStatus::Tracking;
            }
            TrackingStatus::Waiting => rt.status = TrackingStatus::Tracking,
            TrackingStatus::Tracking => {}
        }
        let samples = |role: TrackerRole| {
            slots[role.index()].and_then(|e| trackers.get(e).ok())
        };
        // only called for trackers that passed the check (they have samples)
        let joint_pose = |role: TrackerRole, t: f64| -> (Vec3, Quat) {
            match samples(role).and_then(|(_, tr, s)| Some((tr, s.sample_at(t)?))) {
                Some((tr, (p, q))) => tr.offset.apply(p, q),
                None => (Vec3::ZERO, Quat::IDENTITY),
            }
        };
        // hands: lost ones are synthesized (see `HandLoss`)
        let hl = settings_a.hand_loss;
        let size = 1.0 / rt.input_scale();
        for (k, role) in [TrackerRole::LeftHand, TrackerRole::RightHand]
            .into_iter()
            .enumerate()
        {
            let hand_bad = bad.contains(&role);
            let h = &mut rt.hands[k];
            if hand_bad && h.lost.is_none() {
                h.lost = Some((now, h.weight(now, &hl)));
                h.back = None;
            } else if !hand_bad && h.lost.is_some() {
                let head = joint_pose(TrackerRole::Head, now);
                let fed = h.synthesize(now, relaxed_hand(k, head, size), &hl);
                let w = h.weight(now, &hl);
                h.lost = None;
                h.back = Some((now, fed, w));
                h.last = [None, None];
            } else if let Some((since, _, _)) = h.back
                && now - since > hl.ease_in as f64
            {
                h.back = None;
            }
        }
        // calibration
        match settings_a.head_height {
            HeadHeight::Given(h) => rt.user_head_height = Some(h),
            HeadHeight::Model => rt.user_head_height = None,
            HeadHeight::Calibrate { .. } => {}
        }
        if let HeadHeight::Calibrate { seconds } = settings_a.head_height {
            if recal.contains(&avatar)
                || (rt.user_head_height.is_none() && rt.calibrating.is_none())
            {
                rt.calibrating = Some((now, Vec::new()));
            }
            let head_y = joint_pose(TrackerRole::Head, now).0.y - settings_a.floor_height;
            if let Some((since, mut heights)) = rt.calibrating.take() {
                heights.push(head_y);
                if now - since >= seconds as f64 && heights.len() >= 3 {
                    let h = median(&mut heights);
                    if h > 0.3 {
                        rt.user_head_height = Some(h);
                        rt.restart();
                        calib_w.write(CalibrationDone {
                            avatar,
                            head_height: h,
                            avatar_scale: h / rig_head_height(&settings_a.rig),
                        });
                    } else {
                        warn!(
                            "sage: calibration of {avatar} gave a head height of {h:.2} m (floor set right?); retrying"
                        );
                        rt.calibrating = Some((now, Vec::new()));
                    }
                } else {
                    rt.calibrating = Some((since, heights));
                }
            }
        }
        let Some(model) = model.as_ref() else {
            continue;
        };
        let cfg = &model.0.config;
        // the model waits for the head, and for a hand only while its samples keep coming
        // (a hand silent for more than two model steps is extrapolated until it counts as
        // lost, instead of stalling the whole body)
        let newest = |r: TrackerRole| samples(r).and_then(|(_, _, s)| s.latest()).map(|l| l.time);
        let latest = TrackerRole::ALL
            .iter()
            .filter(|r| !bad.contains(r))
            .filter_map(|&r| newest(r))
            .filter(|&t| t >= now - 2.0 * dt - 1e-9)
            .fold(f64::INFINITY, f64::min)
            .min(newest(TrackerRole::Head).unwrap_or(f64::INFINITY));
        let hand_newest = [TrackerRole::LeftHand, TrackerRole::RightHand]
            .map(|r| newest(r).unwrap_or(f64::NEG_INFINITY));
        if !latest.is_finite() {
            continue;
        }
        let t0 = *rt.t0.get_or_insert(latest);
        let scale = rt.input_scale();
        let floor = settings_a.floor_height;
        let seed = settings_a.seed;
        let stream = rt.stream.get_or_insert_with(|| StreamState::new(seed));
        stream.use_refiner = settings_a.use_refiner;
        let mut due = Vec::new();
        let mut k = rt.next_tick;
        while t0 + k as f64 * dt <= latest + 1e-9 {
            due.push(k);
            k += 1;
        }
        rt.next_tick = k;
        let skip = due.len().saturating_sub(settings.max_catch_up);
        rt.skipped += skip as u64;
        let mut round = 0;
        for (n, &tick) in due.iter().enumerate() {
            let t = t0 + tick as f64 * dt;
            let mut poses = TrackerRole::ALL.map(|r| joint_pose(r, t));
            let mut hand_weight = [1.0f32; 2];
            for k in 0..2 {
                let h = &mut rt.hands[k];
                if h.lost.is_some() || t > hand_newest[k] + 1e-9 {
                    // lost, or silent past its newest sample: extrapolated
                    poses[k + 1] = h.synthesize(t, relaxed_hand(k, poses[0], size), &hl);
                } else {
                    let real = poses[k + 1];
                    h.push(t, real.0, real.1);
                    if let Some((since, fed, _)) = h.back {
                        let u = ease((t - since) as f32 / hl.ease_in.max(1e-3));
                        poses[k + 1] = (fed.0.lerp(real.0, u), fed.1.slerp(real.1, u).normalize());
                    }
                }
                hand_weight[k] = h.weight(t, &hl);
            }
            let frame = TrackerFrame {
                rotations: poses.map(|(_, q)| bevy_to_model_rot(q)),
                positions: poses.map(|(p, _)| bevy_to_model_pos(p - Vec3::Y * floor) * scale),
            };
            let stream = rt.stream.as_mut().expect("set above");
            let prepared = stream
                .features(&frame)
                .and_then(|f| stream.prepare(cfg, &f));
            let prepared = match prepared {
                Ok(p) => p,
                Err(e) => {
                    warn!("sage: {avatar}: {e}");
                    continue;
                }
            };
            if n < skip {
                continue; // a hitch: the window slides, the model does not run
            }
            batch.add(
                Job {
                    avatar,
                    tick,
                    time: t,
                    yaw: prepared.yaw,
                    head: poses[0].0,
                    trackers: poses,
                    hand_weight,
                    round,
                },
                prepared,
            );
            round += 1;
        }
    }
    batch.steps = batch.jobs.len();
    batch.total_steps += batch.steps as u64;
    batch.plugin_time(start);
}

/// Runs a model stage on this frame's steps (if there are any and a model), timing it.
fn model_stage(
    model: Option<Res<SageModel>>,
    mut batch: ResMut<StepBatch>,
    f: impl FnOnce(&sage_model::FastModel, &mut StepBatch, usize),
) {
    let (Some(model), n) = (model, batch.jobs.len()) else {
        return;
    };
    if n == 0 {
        return;
    }
    let start = Instant::now();
    f(&model.0, &mut batch, n);
    batch.model_time(start);
}

/// Stage 2: upper-body latent diffusion of every prepared step.
pub(crate) fn upper(model: Option<Res<SageModel>>, batch: ResMut<StepBatch>) {
    model_stage(model, batch, |m, b, n| {
        m.sample_upper(&b.windows, n, &mut b.upper, &mut b.ws)
    });
}

/// Stage 3: lower-body latent diffusion, conditioned on the upper latents.
pub(crate) fn lower(model: Option<Res<SageModel>>, batch: ResMut<StepBatch>) {
    model_stage(model, batch, |m, b, n| {
        m.sample_lower(&b.windows, n, &b.upper, &mut b.lower, &mut b.ws)
    });
}

/// Stage 4: the full-body decoder.
pub(crate) fn decode(model: Option<Res<SageModel>>, batch: ResMut<StepBatch>) {
    model_stage(model, batch, |m, b, n| {
        b.unrefined = m.decode_last(&b.windows, n, &b.upper, &b.lower, &mut b.ws);
    });
}

/// The refiner over this frame's steps, round by round (an avatar's steps in order), each round
/// batching every avatar.
fn refine_rounds(
    model: &sage_model::FastModel,
    ws: &mut Workspace,
    jobs: &[Job],
    unrefined: &[f32],
    states: &mut HashMap<Entity, &mut StreamState>,
) -> Vec<f32> {
    let n = jobs.len();
    let mut refined = unrefined.to_vec();
    let rounds = jobs.iter().map(|j| j.round).max().map_or(0, |r| r + 1);
    for r in 0..rounds {
        let idx: Vec<usize> = (0..n).filter(|&i| jobs[i].round == r).collect();
        let mut order: Vec<(usize, &mut StreamState)> = states
            .iter_mut()
            .filter_map(|(e, s)| {
                let k = idx.iter().position(|&i| jobs[i].avatar == *e)?;
                Some((k, &mut **s))
            })
            .collect();
        order.sort_by_key(|(k, _)| *k);
        if order.len() != idx.len() {
            continue; // an avatar vanished mid-frame
        }
        let mut st: Vec<&mut StreamState> = order.into_iter().map(|(_, s)| s).collect();
        let x: Vec<f32> = idx
            .iter()
            .flat_map(|&i| unrefined[i * 132..(i + 1) * 132].iter().copied())
            .collect();
        let y = refine_batch(model, ws, &mut st, &x);
        for (k, &i) in idx.iter().enumerate() {
            refined[i * 132..(i + 1) * 132].copy_from_slice(&y[k * 132..(k + 1) * 132]);
        }
    }
    refined
}

/// Stage 5: the refiner, round by round (an avatar's steps of this frame in order), each round
/// batching every avatar.
pub(crate) fn refine(
    model: Option<Res<SageModel>>,
    batch: ResMut<StepBatch>,
    mut avatars: Query<(Entity, &mut AvatarRuntime)>,
) {
    model_stage(model, batch, |m, b, _| {
        let mut rts: HashMap<Entity, Mut<AvatarRuntime>> = avatars.iter_mut().collect();
        let mut states: HashMap<Entity, &mut StreamState> = rts
            .iter_mut()
            .filter_map(|(e, rt)| Some((*e, rt.stream.as_mut()?)))
            .collect();
        b.refined = refine_rounds(m, &mut b.ws, &b.jobs, &b.unrefined, &mut states);
    });
}

/// A GRU state per refiner layer.
type RefinerState = Vec<Vec<f32>>;

/// What an inference task returns.
pub(crate) struct StepResult {
    jobs: Vec<Job>,
    unrefined: Vec<f32>,
    refined: Vec<f32>,
    /// Refiner states after the task, per avatar, with the stream generation they belong to.
    refiner: Vec<(Entity, u64, Option<RefinerState>)>,
    seconds: f64,
    ws: Workspace,
}

/// The inference task in flight (async mode) and a spare workspace.
#[derive(Resource, Default)]
pub(crate) struct InFlight {
    task: Option<Task<StepResult>>,
    ws: Option<Workspace>,
}

/// Async mode, in [`crate::SageSystems::Upper`]: collects the previous frame's task (waiting for
/// it if it is still running), hands its results to `Apply`, and starts this frame's steps on
/// the `AsyncComputeTaskPool`: all four model stages in one task, one frame of latency.
pub(crate) fn run_async(
    model: Option<Res<SageModel>>,
    mut batch: ResMut<StepBatch>,
    mut inflight: ResMut<InFlight>,
    mut avatars: Query<(Entity, &mut AvatarRuntime)>,
) {
    let Some(model) = model else {
        return;
    };
    let start = Instant::now();
    let previous = inflight.task.take().map(block_on);
    // the refiner state moves on from the previous task's
    if let Some(p) = &previous {
        for (e, generation, state) in &p.refiner {
            if let Ok((_, mut rt)) = avatars.get_mut(*e)
                && rt.generation == *generation
                && let Some(s) = rt.stream.as_mut()
            {
                s.set_refiner_state(state.clone());
            }
        }
    }
    let b = &mut *batch;
    let jobs = std::mem::take(&mut b.jobs);
    if !jobs.is_empty() {
        let windows = std::mem::take(&mut b.windows);
        let mut up = std::mem::take(&mut b.upper);
        let mut lo = std::mem::take(&mut b.lower);
        let mut states: HashMap<Entity, (u64, StreamState)> = HashMap::default();
        for j in &jobs {
            if let Ok((_, rt)) = avatars.get(j.avatar)
                && let Some(s) = &rt.stream
            {
                states.insert(j.avatar, (rt.generation, s.clone()));
            }
        }
        let model = model.0.clone();
        let mut ws = inflight.ws.take().unwrap_or_default();
        inflight.task = Some(AsyncComputeTaskPool::get().spawn(async move {
            let t = Instant::now();
            let n = jobs.len();
            model.sample_upper(&windows, n, &mut up, &mut ws);
            model.sample_lower(&windows, n, &up, &mut lo, &mut ws);
            let unrefined = model.decode_last(&windows, n, &up, &lo, &mut ws);
            let refined = {
                let mut refs: HashMap<Entity, &mut StreamState> =
                    states.iter_mut().map(|(e, (_, s))| (*e, s)).collect();
                refine_rounds(&model, &mut ws, &jobs, &unrefined, &mut refs)
            };
            let refiner = states
                .into_iter()
                .map(|(e, (g, s))| (e, g, s.refiner_state().map(|r| r.to_vec())))
                .collect();
            StepResult {
                jobs,
                unrefined,
                refined,
                refiner,
                seconds: t.elapsed().as_secs_f64(),
                ws,
            }
        }));
    }
    // Apply shows the previous frame's steps
    match previous {
        Some(p) => {
            b.jobs = p.jobs;
            b.unrefined = p.unrefined;
            b.refined = p.refined;
            b.model_seconds += p.seconds;
            b.total_model_seconds += p.seconds;
            inflight.ws.get_or_insert(p.ws);
        }
        None => b.jobs.clear(),
    }
    batch.plugin_time(start);
}

fn smoothstep(u: f32) -> f32 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// The avatar's scale relative to its rig.
fn avatar_scale(a: &SageAvatar, rt: &AvatarRuntime) -> f32 {
    rt.user_head_height.unwrap_or_else(model_head_height) / rig_head_height(&a.rig)
}

/// FK of a display pose on the avatar's scaled rig: global rotations and positions (world).
fn pose_fk(
    a: &SageAvatar,
    scale: f32,
    local: &[Quat; NUM_JOINTS],
    pelvis: Vec3,
) -> ([Quat; NUM_JOINTS], [Vec3; NUM_JOINTS]) {
    let fk = forward_kinematics(&a.rig.scaled(scale), local, pelvis);
    (fk.global_rotations, fk.positions)
}

/// Raises the pelvis so the lowest foot (sole under the toe and ankle joints) is on the floor.
/// `rel` are the joint positions relative to the pelvis (FK at the origin).
fn keep_above_floor(a: &SageAvatar, scale: f32, rel: &[Vec3; NUM_JOINTS], pelvis: Vec3) -> Vec3 {
    let y = |j: usize| rel[j].y + pelvis.y;
    let lowest =
        (y(10).min(y(11)) - TOE_CLEARANCE * scale).min(y(7).min(y(8)) - ANKLE_CLEARANCE * scale);
    if lowest < a.floor_height {
        pelvis + Vec3::Y * (a.floor_height - lowest)
    } else {
        pelvis
    }
}

/// Stage 6: place every new pose on its avatar's scaled rig (the estimated head meets the tracked
/// head) and run the solve stage on it.
pub(crate) fn solve(
    settings: Res<SageSettings>,
    mut batch: ResMut<StepBatch>,
    mut avatars: Query<(&SageAvatar, &mut AvatarRuntime, Option<&SolveGround>)>,
) {
    let start = Instant::now();
    let b = &mut *batch;
    b.poses.clear();
    for (i, job) in b.jobs.iter().enumerate() {
        let Ok((a, mut rt, ground)) = avatars.get_mut(job.avatar) else {
            b.poses.push(None);
            continue;
        };
        if b.refined.len() < (i + 1) * 132 || b.unrefined.len() < (i + 1) * 132 {
            b.poses.push(None);
            continue;
        }
        let est = pose_from_output(
            &b.refined[i * 132..(i + 1) * 132],
            &b.unrefined[i * 132..(i + 1) * 132],
            job.yaw,
        );
        let mut local = est.local_rotations;
        local[0] = model_to_bevy_rot(local[0]);
        let scale = avatar_scale(a, &rt);
        // the estimated head meets the tracked head
        let (global, rel) = pose_fk(a, scale, &local, Vec3::ZERO);
        let at_head = job.head - rel[Joint::Head.index()];
        let raw_pelvis = keep_above_floor(a, scale, &rel, at_head);
        let raw_positions = rel.map(|p| p + raw_pelvis);
        let s = &a.solve;
        let on = s.hands || s.feet || s.head_rotation || s.filter.is_some();
        let pose = if on {
            let rig = a.rig.scaled(scale);
            let dt = rt
                .last_solve
                .map_or(1.0 / settings.rate as f32, |t| (job.time - t) as f32);
            rt.last_solve = Some(job.time);
            let target = |k: usize, weight: f32| JointTarget {
                position: job.trackers[k].0,
                rotation: job.trackers[k].1,
                weight,
            };
            let input = SolveInput {
                skeleton: &rig,
                scale: scale * rig_head_height(&a.rig) / model_head_height(),
                local,
                pelvis: if s.feet { at_head } else { raw_pelvis },
                head: Some(target(0, 1.0)),
                wrists: [target(1, job.hand_weight[0]), target(2, job.hand_weight[1])].map(Some),
                feet: FootClearance {
                    toe: TOE_CLEARANCE * scale,
                    ankle: ANKLE_CLEARANCE * scale,
                },
                dt,
            };
            let flat = sage_body::ground::FlatGround {
                height: a.floor_height,
            };
            let g: &dyn sage_body::ground::Ground = match ground {
                Some(g) => g,
                None => &flat,
            };
            let out = rt.solver.solve(&input, g, s);
            StepPose {
                est,
                local: out.local,
                global: out.global,
                positions: out.positions,
                pelvis: out.pelvis,
                raw_local: local,
                raw_positions,
                contact: out.contact,
                pelvis_drop: out.pelvis_drop,
            }
        } else {
            StepPose {
                est,
                local,
                global,
                positions: raw_positions,
                pelvis: raw_pelvis,
                raw_local: local,
                raw_positions,
                contact: [false; 2],
                pelvis_drop: 0.0,
            }
        };
        b.poses.push(Some(pose));
    }
    let secs = start.elapsed().as_secs_f64();
    batch.solve_seconds += secs;
    batch.total_solve_seconds += secs;
    batch.plugin_time(start);
}

/// Stage 7: update [`BodyPose`], then write every avatar's joints for this frame's time.
#[allow(clippy::type_complexity)]
pub(crate) fn apply(
    time: Res<Time>,
    settings: Res<SageSettings>,
    mut batch: ResMut<StepBatch>,
    mut avatars: Query<(
        Entity,
        &SageAvatar,
        &mut AvatarRuntime,
        &mut BodyPose,
        Option<&GlobalTransform>,
    )>,
    mut joints: Query<(&AvatarJoint, &mut Transform)>,
    trackers: Query<(Entity, &Tracker, &TrackerSamples)>,
    mut estimated: MessageWriter<PoseEstimated>,
) {
    let start = Instant::now();
    let now = time.elapsed_secs_f64();
    let dt = 1.0 / settings.rate;
    let mut roles: HashMap<Entity, [Option<Entity>; 3]> = HashMap::default();
    for (e, t, _) in &trackers {
        let slot = &mut roles.entry(t.avatar).or_default()[t.role.index()];
        if slot.is_none() {
            *slot = Some(e);
        }
    }
    let b = &*batch;
    for (job, pose) in b.jobs.iter().zip(&b.poses) {
        let Some(pose) = pose else { continue };
        let Ok((_, _, mut rt, mut body, _)) = avatars.get_mut(job.avatar) else {
            continue;
        };
        *body = BodyPose {
            tick: job.tick,
            time: job.time,
            source: PoseSource::Estimated,
            local_rotations: pose.local,
            global_rotations: pose.global,
            positions: pose.positions,
            raw_local_rotations: pose.raw_local,
            raw_positions: pose.raw_positions,
            foot_contact: pose.contact,
            pelvis_drop: pose.pelvis_drop,
            estimate: Some(pose.est.clone()),
        };
        estimated.write(PoseEstimated {
            avatar: job.avatar,
            pose: body.clone(),
        });
        rt.history.push_back(TimedPose {
            time: job.time,
            pelvis: pose.pelvis,
            local: pose.local,
        });
        while rt.history.len() > 3 {
            rt.history.pop_front();
        }
        rt.steps += 1;
    }
    // the pose to show this frame, per avatar
    let mut shown: HashMap<Entity, (TimedPose, f32, Affine3A)> = HashMap::default();
    for (e, a, mut rt, mut body, g) in &mut avatars {
        let scale = avatar_scale(a, &rt);
        let pose = match rt.status {
            TrackingStatus::Lost { since } => {
                let Some(held) = rt.held else { continue };
                let el = (now - since) as f32;
                if el <= a.hold_for {
                    body.source = PoseSource::Holding;
                    held
                } else {
                    let u = smoothstep((el - a.hold_for) / a.ease_for.max(1e-3));
                    let fwd = held.local[0] * Vec3::Z;
                    let yaw = Quat::from_rotation_y(fwd.x.atan2(fwd.z));
                    let n = neutral_pose(yaw);
                    let mut local = held.local;
                    for j in 0..NUM_JOINTS {
                        local[j] = held.local[j].slerp(n[j], u).normalize();
                    }
                    let stand = a.floor_height + rest_pelvis_height(a) * scale;
                    let mut pelvis = held.pelvis;
                    pelvis.y += (stand - pelvis.y) * u;
                    let (global, rel) = pose_fk(a, scale, &local, Vec3::ZERO);
                    let pelvis = keep_above_floor(a, scale, &rel, pelvis);
                    let positions = rel.map(|p| p + pelvis);
                    body.source = PoseSource::Neutral(u);
                    body.local_rotations = local;
                    body.global_rotations = global;
                    body.positions = positions;
                    TimedPose {
                        time: now,
                        pelvis,
                        local,
                    }
                }
            }
            _ => {
                let Some(last) = rt.history.back().copied() else {
                    continue;
                };
                let mut pose = if a.interpolate {
                    interpolate(&rt.history, now - dt).unwrap_or(last)
                } else {
                    last
                };
                // the display pass: hands and head at the trackers' poses of this frame
                if a.interpolate
                    && (a.solve.hands || a.solve.head_rotation)
                    && rt.status == TrackingStatus::Tracking
                {
                    let slots = roles.get(&e).copied().unwrap_or_default();
                    let at = |k: usize| {
                        let (_, tr, s) = trackers.get(slots[k]?).ok()?;
                        let (p, q) = s.sample_at(now)?;
                        Some(tr.offset.apply(p, q))
                    };
                    let weights = rt.hand_weights(now, &a.hand_loss);
                    let lost = rt.hands_lost();
                    let target = |k: usize, w: f32| {
                        at(k).map(|(position, rotation)| JointTarget {
                            position,
                            rotation,
                            weight: w,
                        })
                    };
                    let input = SolveInput {
                        skeleton: &a.rig.scaled(scale),
                        scale,
                        local: pose.local,
                        pelvis: pose.pelvis,
                        head: target(0, 1.0),
                        wrists: [0, 1].map(|k| {
                            if lost[k] {
                                None
                            } else {
                                target(k + 1, weights[k])
                            }
                        }),
                        feet: FootClearance {
                            toe: TOE_CLEARANCE * scale,
                            ankle: ANKLE_CLEARANCE * scale,
                        },
                        dt: dt as f32,
                    };
                    let display = sage_solve::SolveSettings {
                        feet: false,
                        filter: None,
                        ..a.solve
                    };
                    let flat = sage_body::ground::FlatGround::default();
                    let out = sage_solve::Solver::new().solve(&input, &flat, &display);
                    pose.local = out.local;
                }
                pose
            }
        };
        rt.last_shown = Some(pose);
        let affine = g.map_or(Affine3A::IDENTITY, |g| g.affine());
        shown.insert(e, (pose, scale, affine));
    }
    for (j, mut tf) in &mut joints {
        let Some((pose, scale, affine)) = shown.get(&j.avatar) else {
            continue;
        };
        if j.joint == 0 {
            let inv = affine.inverse();
            let (_, parent_rot, _) = affine.to_scale_rotation_translation();
            tf.translation = inv.transform_point3(pose.pelvis);
            tf.rotation = (parent_rot.inverse() * pose.local[0]).normalize();
            tf.scale = Vec3::splat(*scale);
        } else if j.joint < NUM_JOINTS {
            tf.rotation = pose.local[j.joint];
        }
    }
    batch.plugin_time(start);
}

/// The rig's rest pelvis height above its soles (unscaled).
fn rest_pelvis_height(a: &SageAvatar) -> f32 {
    let rest = a.rig.rest_positions();
    -(rest[10].y.min(rest[11].y)) + TOE_CLEARANCE
}

/// The pose at `t` between the model steps around it.
fn interpolate(history: &std::collections::VecDeque<TimedPose>, t: f64) -> Option<TimedPose> {
    let first = history.front()?;
    if t <= first.time {
        return Some(*first);
    }
    let i = history.iter().position(|p| p.time > t)?;
    let (a, b) = (history[i - 1], history[i]);
    let u = ((t - a.time) / (b.time - a.time)) as f32;
    let mut local = a.local;
    for (j, q) in local.iter_mut().enumerate() {
        *q = a.local[j].slerp(b.local[j], u).normalize();
    }
    Some(TimedPose {
        time: t,
        pelvis: a.pelvis.lerp(b.pelvis, u),
        local,
    })
}

/// Run condition: the model stages run inline (not in an async task).
pub(crate) fn inline(settings: Res<SageSettings>) -> bool {
    !settings.async_inference
}

/// Run condition: the model stages run in an async task.
pub(crate) fn in_task(settings: Res<SageSettings>) -> bool {
    settings.async_inference
}
