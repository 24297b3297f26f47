//! The model stages: `Upper`, `Lower`, `Decode`, `Refine`, inline or in one async task. The
//! first three split the frame's batch of steps into contiguous chunks run in parallel
//! ([`SageSettings::model_threads`]); the engine's results do not depend on the split
//! (bit-identical for any chunk count), so neither does any pose.

#[allow(unused_imports)]
use super::*;
use bevy::tasks::ComputeTaskPool;

/// The chunks `n` steps split into: `model_threads`, or when it is 0 the machine's cores
/// (`available_parallelism`, asked once: on Linux it reads the cgroup quota files, too slow for
/// three stages a frame); one step per chunk at least.
pub(crate) fn chunk_ranges(model_threads: usize, n: usize) -> Vec<Range<usize>> {
    let threads = match model_threads {
        0 => cores(),
        t => t,
    };
    sage_model::split_ranges(n, threads)
}

/// The machine's cores (`available_parallelism`, asked once).
fn cores() -> usize {
    static CORES: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, |c| c.get()))
}

/// The plugin's own worker threads for the chunks beyond the first (the calling thread runs
/// that one): cores − 1 of them (at least one), started on first use and parked between frames.
/// A pool of its own, so the model neither waits for a game's work on rayon's global pool nor
/// holds it up. `None` if the OS would not start them (the chunks then run on scoped threads).
fn workers() -> Option<&'static rayon::ThreadPool> {
    static POOL: std::sync::OnceLock<Option<rayon::ThreadPool>> = std::sync::OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(cores().saturating_sub(1).max(1))
            .thread_name(|i| format!("sage-model-{i}"))
            .build()
            .map_err(|e| {
                bevy::log::warn!("sage: no model worker threads ({e}); scoped threads instead")
            })
            .ok()
    })
    .as_ref()
}

/// Where a system's chunks run: the `ComputeTaskPool` when it has a thread per chunk, else
/// the plugin's worker threads ([`workers`]). (Bevy's default pools give the compute pool one
/// thread on a 2-core machine — the rest go to the IO and async pools — and the system itself
/// runs on it, so tasks on that pool would run one after the other: measured, no faster than
/// one chunk.)
fn exec_for(chunks: usize) -> Exec {
    match ComputeTaskPool::try_get() {
        Some(pool) if pool.thread_num() >= chunks => Exec::Pool,
        _ => Exec::Threads,
    }
}

/// Where the chunks of a stage run.
#[derive(Clone, Copy)]
enum Exec {
    /// Tasks on the `ComputeTaskPool` (from a system: while it waits, the system's thread
    /// works on the pool's tasks, as `par_iter` does).
    Pool,
    /// The plugin's worker threads ([`workers`]), the calling thread running the first chunk:
    /// also from inside the async inference task, which must not tick the compute pool — it
    /// could pick up the system that waits for this very task. (Until 2026-12-18 these were
    /// OS threads started for every stage of every frame: three starts a frame, and 16 avatars'
    /// model time a tick 3.6–4.3 ms against 3.5–3.7 on parked workers: docs/latency.md.)
    Threads,
}

/// Runs `f` on every part: inline for one part, else in parallel ([`Exec`]).
fn run_parts<T: Send>(exec: Exec, parts: Vec<T>, f: impl Fn(T) + Sync) {
    if parts.len() <= 1 {
        return parts.into_iter().for_each(f);
    }
    let f = &f;
    match (exec, ComputeTaskPool::try_get()) {
        (Exec::Pool, Some(pool)) => {
            pool.scope(|s| {
                for p in parts {
                    s.spawn(async move { f(p) });
                }
            });
        }
        _ => {
            let mut rest = parts.into_iter();
            let first = rest.next();
            let here = move || first.into_iter().for_each(f);
            match workers() {
                Some(pool) => pool.in_place_scope(|s| {
                    rest.for_each(|p| s.spawn(move |_| f(p)));
                    here();
                }),
                None => std::thread::scope(|s| {
                    rest.for_each(|p| drop(s.spawn(move || f(p))));
                    here();
                }),
            }
        }
    }
}

/// `buf` (`stride` values per step) cut at the chunk boundaries.
fn split_ref<'a>(buf: &'a [f32], ranges: &[Range<usize>], stride: usize) -> Vec<&'a [f32]> {
    ranges
        .iter()
        .map(|r| &buf[r.start * stride..r.end * stride])
        .collect()
}

/// `buf` (`stride` values per step) cut at the chunk boundaries, mutably.
fn split_mut<'a>(
    mut buf: &'a mut [f32],
    ranges: &[Range<usize>],
    stride: usize,
) -> Vec<&'a mut [f32]> {
    let mut out = Vec::with_capacity(ranges.len());
    for r in ranges {
        let (part, rest) = std::mem::take(&mut buf).split_at_mut(r.len() * stride);
        out.push(part);
        buf = rest;
    }
    out
}

/// The buffers of `n` steps, per step: windows, upper latents, lower latents.
fn strides(windows: &[f32], upper: &[f32], lower: &[f32], n: usize) -> (usize, usize, usize) {
    (windows.len() / n, upper.len() / n, lower.len() / n)
}

/// The three sampling and decoding stages of one group's steps (all in one pass per chunk, on
/// the plugin's workers: [`Exec::Threads`]), writing the decoder's outputs `(n, 132)` to
/// `unrefined`: what the async task runs.
fn infer_chunked(g: &mut Group, unrefined: &mut [f32], threads: usize, wss: &mut Vec<Workspace>) {
    let ranges = chunk_ranges(threads, g.jobs.len());
    if wss.len() < ranges.len() {
        wss.resize_with(ranges.len(), Workspace::default);
    }
    let Group { engine, buf, .. } = g;
    for_each_part(Exec::Threads, buf, unrefined, wss, &ranges, |p| {
        engine.sample_upper(p.windows, p.n, p.upper, p.ws);
        engine.sample_lower(p.windows, p.n, p.upper, p.lower, p.ws);
        p.unrefined
            .copy_from_slice(&engine.decode_last(p.windows, p.n, p.upper, p.lower, p.ws));
    });
}

/// Runs a model stage on this frame's steps (if there are any), group by group on the engine
/// each group was prepared for, each group split into chunks (with a workspace each), timing it.
fn model_stage(
    mut batch: ResMut<StepBatch>,
    settings: &SageSettings,
    f: impl Fn(&sage_model::Engine, Part) + Sync,
) {
    if batch.jobs.is_empty() {
        return;
    }
    let start = Instant::now();
    let b = &mut *batch;
    b.unrefined.resize(b.jobs.len() * POSE_DIM, 0.0);
    let StepBatch {
        groups,
        unrefined,
        wss,
        ..
    } = b;
    for g in groups.iter_mut() {
        let ranges = chunk_ranges(settings.model_threads, g.jobs.len());
        if wss.len() < ranges.len() {
            wss.resize_with(ranges.len(), Workspace::default);
        }
        let rows = &mut unrefined[g.jobs.start * POSE_DIM..g.jobs.end * POSE_DIM];
        let Group { engine, buf, .. } = g;
        let exec = exec_for(ranges.len());
        for_each_part(exec, buf, rows, wss, &ranges, |p| f(engine, p));
    }
    batch.model_time(start);
}

/// One chunk of the batch as a stage sees it.
struct Part<'a> {
    /// Steps in the chunk.
    n: usize,
    windows: &'a [f32],
    upper: &'a mut [f32],
    lower: &'a mut [f32],
    unrefined: &'a mut [f32],
    ws: &'a mut Workspace,
}

/// Runs `f` on every chunk `r` of a group's buffers and its rows of `unrefined`, in parallel
/// (where `exec` says): the chunks' slices of every buffer, each with its own workspace.
fn for_each_part(
    exec: Exec,
    buf: &mut GroupBuffers,
    unrefined: &mut [f32],
    wss: &mut [Workspace],
    r: &[Range<usize>],
    f: impl Fn(Part) + Sync,
) {
    let n = unrefined.len() / POSE_DIM;
    if n == 0 {
        return;
    }
    let GroupBuffers {
        windows,
        upper,
        lower,
        ..
    } = buf;
    let (sw, su, sl) = strides(windows, upper, lower, n);
    let parts: Vec<Part> = split_ref(windows, r, sw)
        .into_iter()
        .zip(split_mut(upper, r, su))
        .zip(split_mut(lower, r, sl))
        .zip(split_mut(unrefined, r, POSE_DIM))
        .zip(wss.iter_mut())
        .map(|((((windows, upper), lower), unrefined), ws)| Part {
            n: unrefined.len() / POSE_DIM,
            windows,
            upper,
            lower,
            unrefined,
            ws,
        })
        .collect();
    run_parts(exec, parts, f);
}

/// Stage 2: upper-body latent diffusion of every prepared step.
pub(crate) fn upper(batch: ResMut<StepBatch>, settings: Res<SageSettings>) {
    model_stage(batch, &settings, |m, p| {
        m.sample_upper(p.windows, p.n, p.upper, p.ws)
    });
}

/// Stage 3: lower-body latent diffusion, conditioned on the upper latents.
pub(crate) fn lower(batch: ResMut<StepBatch>, settings: Res<SageSettings>) {
    model_stage(batch, &settings, |m, p| {
        m.sample_lower(p.windows, p.n, p.upper, p.lower, p.ws)
    });
}

/// Stage 4: the full-body decoder.
pub(crate) fn decode(batch: ResMut<StepBatch>, settings: Res<SageSettings>) {
    model_stage(batch, &settings, |m, p| {
        let out = m.decode_last(p.windows, p.n, p.upper, p.lower, p.ws);
        p.unrefined.copy_from_slice(&out);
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
    let mut refined = unrefined[..n * POSE_DIM].to_vec();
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
            .flat_map(|&i| unrefined[i * POSE_DIM..(i + 1) * POSE_DIM].iter().copied())
            .collect();
        let y = model.refine_batch(ws, &mut st, &x);
        for (k, &i) in idx.iter().enumerate() {
            refined[i * POSE_DIM..(i + 1) * POSE_DIM]
                .copy_from_slice(&y[k * POSE_DIM..(k + 1) * POSE_DIM]);
        }
    }
    refined
}

/// Stage 5: the refiner, round by round (an avatar's steps of this frame in order), each round
/// batching every avatar, on one thread (a GRU step is ~2 % of a model step's work).
pub(crate) fn refine(
    mut batch: ResMut<StepBatch>,
    mut avatars: Query<(Entity, &mut AvatarRuntime)>,
) {
    if batch.jobs.is_empty() {
        return;
    }
    let start = Instant::now();
    let b = &mut *batch;
    let mut rts: HashMap<Entity, Mut<AvatarRuntime>> = avatars.iter_mut().collect();
    let mut states: HashMap<Entity, &mut StreamState> = rts
        .iter_mut()
        .filter_map(|(e, rt)| Some((*e, rt.stream.as_mut()?)))
        .collect();
    b.refined = refine_groups(&b.groups, &mut b.wss, &b.jobs, &b.unrefined, &mut states);
    batch.model_time(start);
}

/// [`refine_rounds`] group by group, each on its own engine: the refined outputs of every job.
fn refine_groups(
    groups: &[Group],
    wss: &mut Vec<Workspace>,
    jobs: &[Job],
    unrefined: &[f32],
    states: &mut HashMap<Entity, &mut StreamState>,
) -> Vec<f32> {
    if wss.is_empty() {
        wss.push(Workspace::default());
    }
    let mut refined = unrefined.to_vec();
    for g in groups {
        let rows = g.jobs.start * POSE_DIM..g.jobs.end * POSE_DIM;
        let y = refine_rounds(
            &g.engine,
            &mut wss[0],
            &jobs[g.jobs.clone()],
            &unrefined[rows.clone()],
            states,
        );
        refined[rows].copy_from_slice(&y);
    }
    refined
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
    wss: Vec<Workspace>,
    /// The task's groups, for their buffers to be reused.
    groups: Vec<Group>,
}

/// The inference task in flight (async mode) and a spare workspace.
#[derive(Resource, Default)]
pub(crate) struct InFlight {
    task: Option<Task<StepResult>>,
    wss: Option<Vec<Workspace>>,
}

/// Async mode, in [`crate::SageSystems::Upper`]: collects the previous frame's task (waiting for
/// it if it is still running), hands its results to `Apply`, and starts this frame's steps on
/// the `AsyncComputeTaskPool`: all four model stages in one task, one frame of latency.
pub(crate) fn run_async(
    mut batch: ResMut<StepBatch>,
    settings: Res<SageSettings>,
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
    let mut groups = std::mem::take(&mut b.groups);
    if !jobs.is_empty() {
        let mut states: HashMap<Entity, (u64, StreamState)> = HashMap::default();
        for j in &jobs {
            if let Ok((_, rt)) = avatars.get(j.avatar)
                && let Some(s) = &rt.stream
            {
                states.insert(j.avatar, (rt.generation, s.clone()));
            }
        }
        let mut wss = inflight.wss.take().unwrap_or_default();
        let threads = settings.model_threads;
        inflight.task = Some(AsyncComputeTaskPool::get().spawn(async move {
            let t = Instant::now();
            let mut unrefined = vec![0.0; jobs.len() * POSE_DIM];
            for g in &mut groups {
                let rows = g.jobs.start * POSE_DIM..g.jobs.end * POSE_DIM;
                infer_chunked(g, &mut unrefined[rows], threads, &mut wss);
            }
            let refined = {
                let mut refs: HashMap<Entity, &mut StreamState> =
                    states.iter_mut().map(|(e, (_, s))| (*e, s)).collect();
                refine_groups(&groups, &mut wss, &jobs, &unrefined, &mut refs)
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
                wss,
                groups,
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
            inflight.wss.get_or_insert(p.wss);
            b.recycle(p.groups);
        }
        None => b.jobs.clear(),
    }
    batch.plugin_time(start);
}
