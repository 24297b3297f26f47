//! The `Gather` stage: trackers, tracking checks, per-hand loss, calibration, due model steps.

#[allow(unused_imports)]
use super::*;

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

/// Stage 1: sample trackers, check tracking, calibrate, prepare the due model steps.
/// Samples stamped more than this many seconds after the app's clock are dropped.
const FUTURE_LIMIT: f64 = 1.0;
/// A gap between model steps longer than this (seconds) restarts the stream.
const MAX_GAP: f64 = 1.0;

/// What `Gather` reads besides the trackers and avatars: the clock, the settings, the model and
/// the transform helper.
#[derive(bevy::ecs::system::SystemParam)]
pub(crate) struct GatherContext<'w, 's> {
    time: crate::SageTime<'w>,
    settings: Res<'w, SageSettings>,
    model: Option<Res<'w, SageModel>>,
    helper: TransformHelper<'w, 's>,
}

/// The messages `Gather` reads and writes.
#[derive(bevy::ecs::system::SystemParam)]
pub(crate) struct GatherMessages<'w, 's> {
    recalibrate: MessageReader<'w, 's, Recalibrate>,
    moved: MessageReader<'w, 's, TrackingOriginMoved>,
    lost: MessageWriter<'w, TrackingLost>,
    restored: MessageWriter<'w, TrackingRestored>,
    calibrated: MessageWriter<'w, CalibrationDone>,
    teleported: MessageWriter<'w, TeleportDetected>,
}

pub(crate) fn gather(
    ctx: GatherContext,
    mut batch: ResMut<StepBatch>,
    mut trackers: Query<(Entity, &Tracker, &mut TrackerSamples)>,
    mut avatars: Query<(
        Entity,
        &SageAvatar,
        &mut AvatarRuntime,
        Option<&crate::AvatarModel>,
    )>,
    messages: GatherMessages,
    mut model_generation: Local<u64>,
    mut next_lod_phase: Local<HashMap<u32, u32>>,
) {
    let GatherContext {
        time,
        settings,
        model,
        helper,
    } = ctx;
    let GatherMessages {
        mut recalibrate,
        mut moved,
        lost: mut lost_w,
        restored: mut restored_w,
        calibrated: mut calib_w,
        teleported: mut teleport_w,
    } = messages;
    let start = Instant::now();
    batch.clear();
    if model.as_ref().is_some_and(|m| m.is_changed()) {
        *model_generation += 1; // a model inserted or replaced
    }
    let now = time.now();
    let dt = 1.0 / settings.rate;
    apply_origin_moves(&mut moved, &mut trackers, &mut avatars);
    sample_trackers(now, &helper, &mut trackers);
    let roles = tracker_slots(trackers.iter().map(|(e, t, _)| (e, t)));
    let recal: Vec<Entity> = recalibrate.read().map(|m| m.avatar).collect();
    for (avatar, settings_a, mut rt, own_model) in &mut avatars {
        let slots = roles.get(&avatar).copied().unwrap_or_default();
        let bad = tracking_check(&trackers, &slots, settings_a, now);
        report_tracking(avatar, &bad, &mut rt, &mut lost_w, &mut restored_w);
        if !update_status(&bad, &mut rt, now, dt) {
            continue;
        }
        let samples = |role: TrackerRole| slots[role.index()].and_then(|e| trackers.get(e).ok());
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
        let head_now = joint_pose(TrackerRole::Head, now);
        update_hand_loss(&mut rt, &bad, now, head_now, size, &hl);
        let head_y = head_now.0.y - settings_a.floor_height;
        calibrate(
            avatar,
            settings_a,
            &mut rt,
            recal.contains(&avatar),
            now,
            head_y,
            &mut calib_w,
        );
        let Some(engine_arc) =
            choose_engine(&mut rt, own_model, model.as_deref(), *model_generation)
        else {
            continue;
        };
        let engine = &*engine_arc;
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
        // a gap of over MAX_GAP seconds since the last step (a pause, a long hitch) starts a new
        // stream rather than sliding the window through every missed tick
        if let Some(t0) = rt.t0
            && latest - (t0 + rt.next_tick as f64 * dt) > MAX_GAP
        {
            rt.restart();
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
            // an unannounced jump of the head: a teleport by that much
            let head = poses[0].0;
            if let Some(last) = rt.last_head
                && head.distance(last) > settings_a.teleport_distance
            {
                let d = head - last;
                rt.move_origin(Quat::IDENTITY, d, floor);
                teleport_w.write(TeleportDetected {
                    avatar,
                    translation: d,
                });
            }
            rt.last_head = Some(head);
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
                .and_then(|f| engine.prepare(stream, &f));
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
            // level of detail: the window slides, the model runs every n-th tick; avatars at the
            // same rate take turns (a phase dealt round-robin), so a tick carries 1/n of them
            // the phases are dealt per rate (an avatar's turn among those at its rate), and dealt
            // again when its rate changes, so near and far avatars spawned in any order spread
            if !lod_turn(&mut rt, settings_a.model_every, tick, &mut next_lod_phase) {
                continue;
            }
            batch.add(
                &engine_arc,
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
    batch.finish();
    let n = batch.jobs.len();
    batch.count_steps(n);
    batch.plugin_time(start);
}

/// Announced moves of a tracking origin: the avatar's history moves with it (before this
/// frame's samples, which are already at the new origin).
fn apply_origin_moves(
    moved: &mut MessageReader<TrackingOriginMoved>,
    trackers: &mut Query<(Entity, &Tracker, &mut TrackerSamples)>,
    avatars: &mut Query<(
        Entity,
        &SageAvatar,
        &mut AvatarRuntime,
        Option<&crate::AvatarModel>,
    )>,
) {
    for m in moved.read() {
        if !(m.rotation.is_finite() && m.translation.is_finite()) {
            warn!("sage: TrackingOriginMoved with a non-finite move, ignored");
            continue;
        }
        let rotation = m.rotation.normalize();
        for (_, t, mut s) in trackers.iter_mut() {
            if t.avatar == m.avatar {
                s.move_origin(rotation, m.translation, m.before);
            }
        }
        if let Ok((_, a, mut rt, _)) = avatars.get_mut(m.avatar) {
            let floor = a.floor_height;
            rt.move_origin(rotation, m.translation, floor);
        }
    }
}

/// Samples the transform-driven trackers at this frame's time, and drops samples stamped more
/// than [`FUTURE_LIMIT`] ahead of the app's clock (a producer's clock gone wrong), so the
/// trackers' later, good samples are not refused as out of order.
fn sample_trackers(
    now: f64,
    helper: &TransformHelper,
    trackers: &mut Query<(Entity, &Tracker, &mut TrackerSamples)>,
) {
    for (e, t, mut s) in trackers.iter_mut() {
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
    for (_, _, mut s) in trackers.iter_mut() {
        if s.drop_after(now + FUTURE_LIMIT) > 0 {
            warn!("sage: tracker samples stamped over {FUTURE_LIMIT} s ahead of the clock dropped");
        }
    }
}

/// The avatar's trackers that are missing, stale or frozen.
fn tracking_check(
    trackers: &Query<(Entity, &Tracker, &mut TrackerSamples)>,
    slots: &[Option<Entity>; 3],
    a: &SageAvatar,
    now: f64,
) -> Vec<TrackerRole> {
    TrackerRole::ALL
        .into_iter()
        .filter(|role| {
            !slots[role.index()]
                .and_then(|e| trackers.get(e).ok())
                .is_some_and(|(_, _, s)| {
                    s.latest()
                        .is_some_and(|l| l.time >= now - a.lost_after as f64)
                        && s.frozen_for(now) < a.frozen_after as f64
                })
        })
        .collect()
}

/// Messages: each bad tracker reported once (not while waiting for the first samples);
/// restored when all are good again.
fn report_tracking(
    avatar: Entity,
    bad: &[TrackerRole],
    rt: &mut AvatarRuntime,
    lost_w: &mut MessageWriter<TrackingLost>,
    restored_w: &mut MessageWriter<TrackingRestored>,
) {
    let newly: Vec<TrackerRole> = bad
        .iter()
        .copied()
        .filter(|r| !rt.reported[r.index()] && rt.status != TrackingStatus::Waiting)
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
}

/// The tracking status after the check. Returns false when the head is lost (the whole body
/// holds, then eases to neutral; no model step this frame).
fn update_status(bad: &[TrackerRole], rt: &mut AvatarRuntime, now: f64, dt: f64) -> bool {
    if bad.contains(&TrackerRole::Head) {
        if rt.status == TrackingStatus::Tracking {
            rt.status = TrackingStatus::Lost { since: now };
            rt.held = rt.history.back().copied();
            rt.restart();
        }
        return false;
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
    true
}

/// A hand's loss and return (see `HandLoss`): when it goes, the lost time and weight; when it
/// comes back, the pose it was fed, to ease from.
fn update_hand_loss(
    rt: &mut AvatarRuntime,
    bad: &[TrackerRole],
    now: f64,
    head: (Vec3, Quat),
    size: f32,
    hl: &crate::HandLoss,
) {
    for (k, role) in [TrackerRole::LeftHand, TrackerRole::RightHand]
        .into_iter()
        .enumerate()
    {
        let hand_bad = bad.contains(&role);
        let h = &mut rt.hands[k];
        if hand_bad && h.lost.is_none() {
            h.lost = Some((now, h.weight(now, hl)));
            h.back = None;
        } else if !hand_bad && h.lost.is_some() {
            let fed = h.synthesize(now, relaxed_hand(k, head, size), hl);
            let w = h.weight(now, hl);
            h.lost = None;
            h.back = Some((now, fed, w));
            h.last = [None, None];
        } else if let Some((since, _, _)) = h.back
            && now - since > hl.ease_in as f64
        {
            h.back = None;
        }
    }
}

/// The standing calibration of the user's head height (`HeadHeight`).
fn calibrate(
    avatar: Entity,
    a: &SageAvatar,
    rt: &mut AvatarRuntime,
    requested: bool,
    now: f64,
    head_y: f32,
    calib_w: &mut MessageWriter<CalibrationDone>,
) {
    match a.head_height {
        HeadHeight::Given(h) => rt.user_head_height = Some(h),
        HeadHeight::Model => rt.user_head_height = None,
        HeadHeight::Calibrate { .. } => {}
    }
    let HeadHeight::Calibrate { seconds } = a.head_height else {
        return;
    };
    if requested || (rt.user_head_height.is_none() && rt.calibrating.is_none()) {
        rt.calibrating = Some((now, Vec::new()));
    }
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
                    avatar_scale: h / a.rig_head_height(),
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

/// The engine the avatar runs on: its own model, else the shared one (`None`: no model yet).
/// A swap of the shared weights restarts the stream; a switch to or from the avatar's own model
/// (level of detail) keeps the window and blends the pose.
fn choose_engine(
    rt: &mut AvatarRuntime,
    own_model: Option<&crate::AvatarModel>,
    model: Option<&SageModel>,
    model_generation: u64,
) -> Option<Arc<sage_model::Engine>> {
    let (engine_arc, shared) = match (own_model, model) {
        (Some(m), _) => (m.0.clone(), None),
        (None, Some(m)) => (m.0.clone(), Some(model_generation)),
        (None, None) => return None,
    };
    if let Some(on) = &rt.engine {
        match (on.shared, shared) {
            // the shared weights swapped at run time (a reload): the stream starts again on
            // the new engine (its window, noise and refiner state belong to the old one)
            (Some(a), Some(b)) if a != b => {
                rt.restart();
                rt.stream = None;
            }
            // a switch to or from the avatar's own model (level of detail): the window is
            // kept, the refiner starts afresh, and the pose blends (`SageAvatar::model_blend`)
            _ if !Arc::ptr_eq(&on.engine, &engine_arc) => {
                if let Some(s) = rt.stream.as_mut() {
                    s.switch_model();
                }
                rt.blend.pending = true;
            }
            _ => {}
        }
    }
    rt.engine = Some(crate::avatar::RunsOn {
        engine: engine_arc.clone(),
        shared,
    });
    Some(engine_arc)
}

/// Level of detail: whether this tick is the avatar's turn to run the model. The window
/// slides on every tick; the model runs every `every`-th; avatars at the same rate take turns
/// (a phase dealt round-robin per rate, dealt again when the avatar's rate changes), so a tick
/// carries 1/`every` of them and near and far avatars spawned in any order spread.
fn lod_turn(
    rt: &mut AvatarRuntime,
    every: u32,
    tick: u64,
    next_lod_phase: &mut HashMap<u32, u32>,
) -> bool {
    let every = every.max(1);
    if every == 1 {
        return true;
    }
    let phase = match rt.lod_phase {
        Some((e, p)) if e == every => p,
        _ => {
            let next = next_lod_phase.entry(every).or_insert(0);
            let p = *next % every;
            *next = next.wrapping_add(1);
            rt.lod_phase = Some((every, p));
            p
        }
    };
    (tick + u64::from(phase)).is_multiple_of(u64::from(every))
}
