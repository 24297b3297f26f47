//! The model stages: `Upper`, `Lower`, `Decode`, `Refine`, inline or in one async task.

#[allow(unused_imports)]
use super::*;

/// Runs a model stage on this frame's steps (if there are any), on the engine they were
/// prepared for, timing it.
fn model_stage(
    mut batch: ResMut<StepBatch>,
    f: impl FnOnce(&sage_model::Engine, &mut StepBatch, usize),
) {
    let (Some(engine), n) = (batch.engine.clone(), batch.jobs.len()) else {
        return;
    };
    if n == 0 {
        return;
    }
    let start = Instant::now();
    f(&engine, &mut batch, n);
    batch.model_time(start);
}

/// Stage 2: upper-body latent diffusion of every prepared step.
pub(crate) fn upper(batch: ResMut<StepBatch>) {
    model_stage(batch, |m, b, n| {
        m.sample_upper(&b.windows, n, &mut b.upper, &mut b.ws)
    });
}

/// Stage 3: lower-body latent diffusion, conditioned on the upper latents.
pub(crate) fn lower(batch: ResMut<StepBatch>) {
    model_stage(batch, |m, b, n| {
        m.sample_lower(&b.windows, n, &b.upper, &mut b.lower, &mut b.ws)
    });
}

/// Stage 4: the full-body decoder.
pub(crate) fn decode(batch: ResMut<StepBatch>) {
    model_stage(batch, |m, b, n| {
        b.unrefined = m.decode_last(&b.windows, n, &b.upper, &b.lower, &mut b.ws);
    });
}

/// The refiner over this frame's steps, round by round (an avatar's steps in order), each round
/// batching every avatar.
fn refine_rounds(
    model: &sage_model::Engine,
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
        let y = model.refine_batch(ws, &mut st, &x);
        for (k, &i) in idx.iter().enumerate() {
            refined[i * 132..(i + 1) * 132].copy_from_slice(&y[k * 132..(k + 1) * 132]);
        }
    }
    refined
}

/// Stage 5: the refiner, round by round (an avatar's steps of this frame in order), each round
/// batching every avatar.
pub(crate) fn refine(batch: ResMut<StepBatch>, mut avatars: Query<(Entity, &mut AvatarRuntime)>) {
    model_stage(batch, |m, b, _| {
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
    mut batch: ResMut<StepBatch>,
    mut inflight: ResMut<InFlight>,
    mut avatars: Query<(Entity, &mut AvatarRuntime)>,
) {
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
    if let (false, Some(model)) = (jobs.is_empty(), b.engine.clone()) {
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
            b.model_seconds(p.seconds);
            inflight.ws.get_or_insert(p.ws);
        }
        None => b.jobs.clear(),
    }
    batch.plugin_time(start);
}
