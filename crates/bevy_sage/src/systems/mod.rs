//! The staged systems of [`crate::SageSystems`], one file per stage:
//!
//! * [`gather`]: `Gather` (trackers, tracking checks, per-hand loss, calibration, due steps);
//! * [`model`]: `Upper`, `Lower`, `Decode`, `Refine` (inline, or all in one async task);
//! * [`solve`]: `Solve` (placement on the rig and the solve stage);
//! * [`apply`]: `Apply` (`BodyPose`, interpolation, the display pass, joint transforms).
//!
//! This file holds what they share: the batch of the frame's model steps and pose helpers.

mod apply;
mod gather;
mod model;
mod solve;

pub(crate) use apply::apply;
pub(crate) use gather::gather;
pub(crate) use model::{InFlight, decode, lower, refine, run_async, upper};
pub(crate) use solve::solve;

use crate::avatar::{
    AvatarJoint, AvatarRuntime, BodyPose, HeadHeight, PoseSource, SageAvatar, SolveGround,
    TimedPose, TrackingStatus, neutral_pose,
};
use crate::tracker::{Tracker, TrackerRole, TrackerSample, TrackerSamples, TrackerSource};
use crate::{
    CalibrationDone, PoseEstimated, Recalibrate, SageModel, SageSettings, TeleportDetected,
    TrackingLost, TrackingOriginMoved, TrackingRestored, model_head_height,
};
use bevy::math::Affine3A;
use bevy::platform::collections::HashMap;
use bevy::prelude::*;
use bevy::tasks::{AsyncComputeTaskPool, Task, block_on};
use bevy::transform::helper::TransformHelper;
use sage_body::{
    Joint, NUM_JOINTS, bevy_to_model_pos, bevy_to_model_rot, forward_kinematics, model_to_bevy_rot,
};
use sage_model::POSE_DIM;
use sage_model::estimator::{PreparedStep, StreamState, pose_from_output};
use sage_model::fast::Workspace;
use sage_motion::features::TrackerFrame;
use sage_solve::{FootClearance, JointTarget, SolveInput};
use std::ops::Range;
use std::sync::Arc;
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
    locomotion: sage_solve::Locomotion,
}

/// The plugin's work counters: this frame's and since start.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Counters {
    pub steps: usize,
    pub model_seconds: f64,
    pub plugin_seconds: f64,
    pub solve_seconds: f64,
    pub total_steps: u64,
    pub total_model_seconds: f64,
    pub total_plugin_seconds: f64,
    pub total_solve_seconds: f64,
}

/// The model inputs of one group's steps, one step after another: tracker windows, and the
/// upper and lower latents (the diffusion's starting noise, sampled in place). Kept from frame
/// to frame and refilled, so a frame allocates nothing once the batch has reached its size.
#[derive(Default)]
pub(crate) struct GroupBuffers {
    /// The group's jobs while `Gather` adds them (moved to [`StepBatch::jobs`] at the end).
    jobs: Vec<Job>,
    windows: Vec<f32>,
    upper: Vec<f32>,
    lower: Vec<f32>,
}

impl GroupBuffers {
    fn clear(&mut self) {
        self.jobs.clear();
        self.windows.clear();
        self.upper.clear();
        self.lower.clear();
    }
}

/// The steps of one model in this frame's batch: a contiguous range of the batch's jobs, and
/// the group's own input buffers (filled by `Gather`, read by the model stages where they are:
/// never copied into a batch-wide buffer).
pub(crate) struct Group {
    /// The engine the jobs were prepared for (the model stages run on it, so a model replaced
    /// mid-frame cannot meet a window of the other model).
    engine: Arc<sage_model::Engine>,
    /// The group's jobs (also its rows of `unrefined` and `refined`).
    jobs: Range<usize>,
    buf: GroupBuffers,
}

/// The model steps of this frame, passed from stage to stage, and timing counters. The jobs are
/// grouped by model (an avatar's own [`crate::AvatarModel`] or the shared one): each group runs
/// as one batch.
#[derive(Resource, Default)]
pub(crate) struct StepBatch {
    pub(crate) jobs: Vec<Job>,
    /// The jobs' groups by model, in the order their first job was prepared.
    groups: Vec<Group>,
    /// Buffers of past frames' groups, for the next groups to reuse (no engine is kept alive
    /// by them).
    spare: Vec<GroupBuffers>,
    unrefined: Vec<f32>,
    refined: Vec<f32>,
    /// The solved pose of every job (`None`: its avatar is gone).
    poses: Vec<Option<StepPose>>,
    /// A workspace per chunk of the batch (the model stages split it over threads).
    wss: Vec<Workspace>,
    /// Work counters (published as [`crate::SageStats`]).
    c: Counters,
}

impl StepBatch {
    fn clear(&mut self) {
        self.jobs.clear();
        let spare = self.groups.drain(..).map(|g| g.buf);
        self.spare.extend(spare);
        self.unrefined.clear();
        self.refined.clear();
        self.poses.clear();
        self.c.steps = 0;
        self.c.model_seconds = 0.0;
        self.c.plugin_seconds = 0.0;
        self.c.solve_seconds = 0.0;
    }
    /// The work counters.
    pub(crate) fn counters(&self) -> Counters {
        self.c
    }
    fn count_steps(&mut self, n: usize) {
        self.c.steps = n;
        self.c.total_steps += n as u64;
    }
    fn solve_time(&mut self, s: f64) {
        self.c.solve_seconds += s;
        self.c.total_solve_seconds += s;
    }
    /// Adds a prepared step of `engine`'s to its group (a new group takes spare buffers).
    fn add(&mut self, engine: &Arc<sage_model::Engine>, job: Job, p: PreparedStep) {
        let i = match self
            .groups
            .iter()
            .position(|g| Arc::ptr_eq(&g.engine, engine))
        {
            Some(i) => i,
            None => {
                let mut buf = self.spare.pop().unwrap_or_default();
                buf.clear();
                self.groups.push(Group {
                    engine: engine.clone(),
                    jobs: 0..0,
                    buf,
                });
                self.groups.len() - 1
            }
        };
        let b = &mut self.groups[i].buf;
        b.windows.extend(p.window);
        b.upper.extend(p.noise_upper);
        b.lower.extend(p.noise_lower);
        b.jobs.push(job);
    }
    /// Lays the groups' jobs out one group after the other in [`Self::jobs`] (their inputs stay
    /// in the groups' buffers).
    fn finish(&mut self) {
        for g in &mut self.groups {
            g.jobs = self.jobs.len()..self.jobs.len() + g.buf.jobs.len();
            self.jobs.append(&mut g.buf.jobs);
        }
    }
    /// Takes back the buffers of groups that have been through the model (async mode).
    fn recycle(&mut self, groups: Vec<Group>) {
        self.spare.extend(groups.into_iter().map(|g| g.buf));
    }
    fn model_time(&mut self, t: Instant) {
        self.model_seconds(t.elapsed().as_secs_f64());
    }
    fn model_seconds(&mut self, s: f64) {
        self.c.model_seconds += s;
        self.c.total_model_seconds += s;
    }
    fn plugin_time(&mut self, t: Instant) {
        let s = t.elapsed().as_secs_f64();
        self.c.plugin_seconds += s;
        self.c.total_plugin_seconds += s;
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
        self.last_head = None;
        self.last_solve = None;
        self.blend = Default::default();
    }
}

/// Each avatar's tracker entities by role (head, left, right); the first one of a role wins.
fn tracker_slots<'a>(
    trackers: impl Iterator<Item = (Entity, &'a Tracker)>,
) -> HashMap<Entity, [Option<Entity>; 3]> {
    let mut roles: HashMap<Entity, [Option<Entity>; 3]> = HashMap::default();
    for (e, t) in trackers {
        let slot = &mut roles.entry(t.avatar).or_default()[t.role.index()];
        if slot.is_none() {
            *slot = Some(e);
        }
    }
    roles
}

fn median(v: &mut [f32]) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

fn smoothstep(u: f32) -> f32 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// The avatar's scale relative to its rig.
pub(crate) fn avatar_scale(a: &SageAvatar, rt: &AvatarRuntime) -> f32 {
    rt.user_head_height.unwrap_or_else(model_head_height) / a.rig_head_height()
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
    let lowest = (y(10).min(y(11)) - a.feet.toe * scale).min(y(7).min(y(8)) - a.feet.ankle * scale);
    if lowest < a.floor_height {
        pelvis + Vec3::Y * (a.floor_height - lowest)
    } else {
        pelvis
    }
}

/// The rig's rest pelvis height above its soles (unscaled).
fn rest_pelvis_height(a: &SageAvatar) -> f32 {
    let rest = a.rig.rest_positions();
    -(rest[10].y.min(rest[11].y)) + a.feet.toe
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
