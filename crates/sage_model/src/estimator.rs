//! Inference: the streaming [`Estimator`] for online use (one avatar, or many batched with
//! [`step_batch`]) and [`estimate_clip`] for offline use, which batches every window of a clip.
//!
//! As the official inference: the stream starts with the first feature frame repeated to fill
//! the 20-frame window; each new frame slides the window; the upper latent is sampled (DDIM from
//! `N(0, I) × 0.01`), then the lower latent conditioned on it, then the decoder gives 20 frames of
//! which only the last is kept; the refiner GRU carries its state from frame to frame.
//!
//! Sampling is seeded and reproducible: the initial noise of window `i` (the window ending at
//! feature frame `i`) is drawn from its own RNG seeded by `(seed, i)`, so streaming and batched
//! inference see the same noise. (candle's CPU RNG cannot be seeded.)

use crate::POSE_DIM;
use crate::SageConfig;
use crate::fast::{FastModel, Workspace};
use crate::input::canonicalize;
use crate::model::SageModel;
use candle_core::{Result, Tensor};
use glam::{Quat, Vec3};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use sage_body::NUM_JOINTS;
use sage_body::rotation::rot6d_to_quat;
use sage_motion::features::{FEATURE_DIM, SparseFeatures, TrackerFrame, feature_frame};
use std::collections::VecDeque;
use std::sync::Arc;

/// One estimated pose.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseEstimate {
    /// Local rotations of the 22 joints (joint 0 global, model frame).
    pub local_rotations: [Quat; NUM_JOINTS],
    /// The refined 6D output (root 6, then joints 1–21), canonical frame.
    pub rot6d: Vec<f32>,
    /// The decoder's output before the refiner, canonical frame.
    pub unrefined: Vec<f32>,
}

/// The initial noise of window `index`: `(upper, lower)`, each `T/2 × latent`, scaled by the
/// sampler's initial-noise factor.
pub fn window_noise(
    seed: u64,
    index: u64,
    half: usize,
    latent: usize,
    scale: f32,
) -> (Vec<f32>, Vec<f32>) {
    let mix = seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(17);
    let mut rng = rand::rngs::StdRng::seed_from_u64(mix);
    let mut draw = || -> Vec<f32> {
        (0..half * latent)
            .map(|_| {
                let z: f32 = StandardNormal.sample(&mut rng);
                scale * z
            })
            .collect()
    };
    let u = draw();
    let l = draw();
    (u, l)
}

/// Per-stream state.
#[derive(Clone, Debug)]
pub struct StreamState {
    window: VecDeque<[f32; FEATURE_DIM]>,
    frames: u64,
    refiner: Option<Vec<Vec<f32>>>,
    /// The stream switched models: the new refiner's state is warmed up on its first input.
    warm_refiner: bool,
    last_trackers: Option<TrackerFrame>,
    /// Sampling seed.
    pub seed: u64,
    /// Run the refiner (on by default).
    pub use_refiner: bool,
}

impl StreamState {
    /// A fresh stream.
    pub fn new(seed: u64) -> Self {
        Self {
            window: VecDeque::new(),
            frames: 0,
            refiner: None,
            warm_refiner: false,
            last_trackers: None,
            seed,
            use_refiner: true,
        }
    }

    /// Forgets the history (the next frame starts a new stream).
    pub fn reset(&mut self) {
        *self = Self {
            seed: self.seed,
            use_refiner: self.use_refiner,
            ..Self::new(self.seed)
        };
    }

    /// The tracking origin moved (a teleport, a snap turn, a recenter): every pose of the
    /// history becomes `(rotation · R, rotation · p + translation)` in the model frame, so the
    /// next frame continues the motion instead of arriving as a velocity spike. With the CPU
    /// presets' head-relative, yaw-aligned input a move about the vertical axis leaves the
    /// model's input, and so the estimate, exactly as it was.
    pub fn move_origin(&mut self, rotation: Quat, translation: Vec3) {
        for f in &mut self.window {
            sage_motion::features::move_feature_origin(f, rotation, translation);
        }
        if let Some(t) = &mut self.last_trackers {
            *t = t.moved(rotation, translation);
        }
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The refiner's GRU state per layer (`None` before the first step).
    pub fn refiner_state(&self) -> Option<&[Vec<f32>]> {
        self.refiner.as_deref()
    }

    /// Replaces the refiner's GRU state (for running the refiner elsewhere, e.g. on a worker).
    pub fn set_refiner_state(&mut self, state: Option<Vec<Vec<f32>>>) {
        self.refiner = state;
    }

    /// The stream moves on to another model (a level-of-detail switch, e.g. `cpu-64` near and
    /// `tiny` far): the tracker history is kept, so the new model's first step sees the whole
    /// window of real motion (a longer window is padded with the oldest frame, a shorter one
    /// takes the newest frames); the refiner's GRU state belongs to the old model and is dropped.
    /// The new refiner's state is then warmed up on its first input ([`REFINER_WARM_STEPS`]
    /// steps on that one decoder output, outputs discarded) instead of starting from zero as at
    /// the start of a stream, so its first outputs do not settle visibly over the next frames.
    pub fn switch_model(&mut self) {
        self.refiner = None;
        self.warm_refiner = true;
    }

    fn push(&mut self, f: &[f32; FEATURE_DIM], window: usize) -> Vec<f32> {
        if self.window.is_empty() {
            self.window.push_back(*f);
        }
        // a new stream, or one switched to a model with a longer window: the oldest frame repeated
        while self.window.len() < window.saturating_sub(1) {
            let first = self.window[0];
            self.window.push_front(first);
        }
        self.window.push_back(*f);
        while self.window.len() > window {
            self.window.pop_front();
        }
        self.window.iter().flatten().copied().collect()
    }
}

/// The decoder's last-frame outputs `(B, 132)` computed with the candle modules: the reference
/// the engine is tested against (and the path training evaluates through).
pub fn reference_windows(
    model: &SageModel,
    windows: &[f32],
    b: usize,
    noise_u: &[f32],
    noise_l: &[f32],
) -> Result<Vec<f32>> {
    let cfg = &model.config;
    let (t, half, lat) = (cfg.window, cfg.window / 2, cfg.latent_dim);
    let dev = &model.device;
    let sparse = Tensor::from_slice(windows, (b, t, 3, 18), dev)?;
    let nu = Tensor::from_slice(noise_u, (b, half, lat), dev)?;
    let nl = Tensor::from_slice(noise_l, (b, half, lat), dev)?;
    let (upper, lower) = sample_latents(model, &sparse, &nu, &nl)?;
    model
        .decoder
        .forward_last(&upper, lower.as_ref(), &sparse)?
        .flatten_all()?
        .to_vec1()
}

/// Both sampled latents of windows `sparse (B, T, 3, 18)` from their initial noise, scaled by
/// `SageConfig::latent_scale` (as the decoder takes them); the lower one is `None` for a
/// non-disentangled model.
pub fn sample_latents(
    model: &SageModel,
    sparse: &Tensor,
    noise_u: &Tensor,
    noise_l: &Tensor,
) -> Result<(Tensor, Option<Tensor>)> {
    let cfg = &model.config;
    let cu = model.diffusion_upper.condition(sparse)?;
    let upper = model.diffusion_upper.sample(noise_u, None, &cu)?;
    let lower = match &model.diffusion_lower {
        Some(d) => {
            let cl = d.condition(sparse)?;
            let lower = d.sample(noise_l, cfg.stratified.then_some(&upper), &cl)?;
            Some((lower * cfg.latent_scale[1] as f64)?)
        }
        None => None,
    };
    Ok(((upper * cfg.latent_scale[0] as f64)?, lower))
}

pub(crate) fn to_pose(refined: &[f32], unrefined: &[f32], yaw: f32) -> PoseEstimate {
    let mut local = [Quat::IDENTITY; NUM_JOINTS];
    for (j, q) in local.iter_mut().enumerate() {
        let r: [f32; 6] = refined[6 * j..6 * j + 6].try_into().expect("6 values");
        *q = rot6d_to_quat(&r);
    }
    if yaw != 0.0 {
        local[0] = (Quat::from_rotation_z(yaw) * local[0]).normalize();
    }
    PoseEstimate {
        local_rotations: local,
        rot6d: refined.to_vec(),
        unrefined: unrefined.to_vec(),
    }
}

/// One model step of one stream, prepared by [`StreamState::prepare`]: the canonicalised window,
/// the yaw taken out by the canonicalisation, and this step's initial noise. The plugin runs the
/// stages on many prepared steps at once (upper diffusion → lower diffusion → decoder → refiner).
#[derive(Clone, Debug)]
pub struct PreparedStep {
    /// The canonicalised window `(T, 54)`.
    pub window: Vec<f32>,
    /// The heading removed by the canonicalisation (radians about model Z; 0 unless yaw-aligned).
    pub yaw: f32,
    /// Initial noise of the upper latent `(T/2, latent)`.
    pub noise_upper: Vec<f32>,
    /// Initial noise of the lower latent `(T/2, latent)`.
    pub noise_lower: Vec<f32>,
}

impl StreamState {
    /// First stage of a model step: slides the window by one feature frame, canonicalises it and
    /// draws the step's noise. Non-finite features are refused and leave the state unchanged.
    pub fn prepare(&mut self, cfg: &SageConfig, f: &[f32; FEATURE_DIM]) -> Result<PreparedStep> {
        let noise = (cfg.window / 2, cfg.latent_dim, cfg.sampler.init_noise);
        self.prepare_window(cfg.window, cfg.canonicalization, Some(noise), f)
    }

    /// [`Self::prepare`] for any model of `window` frames: `noise` is `(T/2, latent, scale)` of
    /// a diffusion model, `None` for one that samples nothing (the noise vectors stay empty).
    pub fn prepare_window(
        &mut self,
        window: usize,
        canonicalization: crate::Canonicalization,
        noise: Option<(usize, usize, f32)>,
        f: &[f32; FEATURE_DIM],
    ) -> Result<PreparedStep> {
        if f.iter().any(|v| !v.is_finite()) {
            candle_core::bail!("non-finite tracker features (state unchanged)");
        }
        let mut window = self.push(f, window);
        let yaw = canonicalize(&mut window, canonicalization);
        let (noise_upper, noise_lower) = match noise {
            Some((half, lat, scale)) => window_noise(self.seed, self.frames, half, lat, scale),
            None => (Vec::new(), Vec::new()),
        };
        self.frames += 1;
        Ok(PreparedStep {
            window,
            yaw,
            noise_upper,
            noise_lower,
        })
    }

    /// The feature frame of a tracker frame (model frame, SMPL joint frames), with velocities
    /// from the previous tracker frame of this stream (zero on the first); remembers the frame.
    /// Non-finite poses are refused and leave the state unchanged.
    pub fn features(&mut self, trackers: &TrackerFrame) -> Result<[f32; FEATURE_DIM]> {
        if !trackers.is_finite() {
            candle_core::bail!("non-finite tracker pose (state unchanged)");
        }
        let prev = self.last_trackers.unwrap_or(*trackers);
        self.last_trackers = Some(*trackers);
        Ok(feature_frame(&prev, trackers))
    }
}

/// Refiner steps run on a switched stream's first decoder output to warm up the new refiner's
/// state ([`StreamState::switch_model`]).
pub const REFINER_WARM_STEPS: usize = 10;

/// The refiner stage for many streams at once: `unrefined (B, 132)` → refined `(B, 132)`, each
/// stream carrying its own GRU state; streams with the refiner off pass through unchanged.
pub fn refine_batch(
    model: &FastModel,
    ws: &mut Workspace,
    states: &mut [&mut StreamState],
    unrefined: &[f32],
) -> Vec<f32> {
    let cfg = &model.config;
    let (b, hid, layers) = (states.len(), cfg.refiner.hidden, cfg.refiner.layers);
    assert_eq!(
        unrefined.len(),
        b * POSE_DIM,
        "one decoder output per stream"
    );
    let mut refined = unrefined.to_vec();
    let idx: Vec<usize> = (0..b).filter(|&i| states[i].use_refiner).collect();
    if idx.is_empty() {
        return refined;
    }
    let x: Vec<f32> = idx
        .iter()
        .flat_map(|&i| unrefined[i * POSE_DIM..(i + 1) * POSE_DIM].iter().copied())
        .collect();
    let mut st: Vec<Vec<f32>> = (0..layers)
        .map(|l| {
            idx.iter()
                .flat_map(|&i| match &states[i].refiner {
                    // a state of another shape (another model's) counts as none
                    Some(s) if s.len() == layers && s[l].len() == hid => s[l].clone(),
                    _ => vec![0.0; hid],
                })
                .collect()
        })
        .collect();
    // streams that just switched models: their new state is warmed up on this input first
    let warm: Vec<usize> = (0..idx.len())
        .filter(|&k| states[idx[k]].warm_refiner && states[idx[k]].refiner.is_none())
        .collect();
    if !warm.is_empty() {
        let xw: Vec<f32> = warm
            .iter()
            .flat_map(|&k| x[k * POSE_DIM..(k + 1) * POSE_DIM].iter().copied())
            .collect();
        let mut sw: Vec<Vec<f32>> = vec![vec![0.0; warm.len() * hid]; layers];
        for _ in 0..REFINER_WARM_STEPS {
            model.refine_step(&xw, warm.len(), &mut sw, ws);
        }
        for (w, &k) in warm.iter().enumerate() {
            for l in 0..layers {
                st[l][k * hid..(k + 1) * hid].copy_from_slice(&sw[l][w * hid..(w + 1) * hid]);
            }
        }
    }
    for &i in &idx {
        states[i].warm_refiner = false;
    }
    let y = model.refine_step(&x, idx.len(), &mut st, ws);
    for (k, &i) in idx.iter().enumerate() {
        refined[i * POSE_DIM..(i + 1) * POSE_DIM]
            .copy_from_slice(&y[k * POSE_DIM..(k + 1) * POSE_DIM]);
        states[i].refiner = Some(
            (0..layers)
                .map(|l| st[l][k * hid..(k + 1) * hid].to_vec())
                .collect(),
        );
    }
    refined
}

/// The pose of one model output: refined and unrefined 6D `(132)` of the canonical frame and the
/// yaw to put back.
pub fn pose_from_output(refined: &[f32], unrefined: &[f32], yaw: f32) -> PoseEstimate {
    to_pose(refined, unrefined, yaw)
}

/// Advances many streams by one frame each, in one batched pass (one avatar per stream): the
/// stages [`StreamState::prepare`], [`FastModel::sample_upper`], [`FastModel::sample_lower`],
/// [`FastModel::decode_last`], [`refine_batch`]. Non-finite input is refused with an error and
/// leaves every stream unchanged. [`crate::Engine::step_batch`] does the same for either kind
/// of model.
pub fn step_batch(
    model: &FastModel,
    ws: &mut Workspace,
    states: &mut [&mut StreamState],
    features: &[[f32; FEATURE_DIM]],
) -> Result<Vec<PoseEstimate>> {
    step_batch_with(model, ws, states, features)
}

/// The stages one model step goes through, for [`step_batch_with`].
pub(crate) trait Stages {
    fn prepare(&self, state: &mut StreamState, f: &[f32; FEATURE_DIM]) -> Result<PreparedStep>;
    fn infer(
        &self,
        windows: &[f32],
        b: usize,
        up: &mut [f32],
        lo: &mut [f32],
        ws: &mut Workspace,
    ) -> Vec<f32>;
    fn refine(
        &self,
        ws: &mut Workspace,
        states: &mut [&mut StreamState],
        unrefined: &[f32],
    ) -> Vec<f32>;
    fn window(&self) -> usize;
}

impl Stages for FastModel {
    fn prepare(&self, state: &mut StreamState, f: &[f32; FEATURE_DIM]) -> Result<PreparedStep> {
        state.prepare(&self.config, f)
    }
    fn infer(
        &self,
        windows: &[f32],
        b: usize,
        up: &mut [f32],
        lo: &mut [f32],
        ws: &mut Workspace,
    ) -> Vec<f32> {
        self.sample_upper(windows, b, up, ws);
        self.sample_lower(windows, b, up, lo, ws);
        self.decode_last(windows, b, up, lo, ws)
    }
    fn refine(
        &self,
        ws: &mut Workspace,
        states: &mut [&mut StreamState],
        unrefined: &[f32],
    ) -> Vec<f32> {
        refine_batch(self, ws, states, unrefined)
    }
    fn window(&self) -> usize {
        self.config.window
    }
}

impl Stages for crate::Engine {
    fn prepare(&self, state: &mut StreamState, f: &[f32; FEATURE_DIM]) -> Result<PreparedStep> {
        crate::Engine::prepare(self, state, f)
    }
    fn infer(
        &self,
        windows: &[f32],
        b: usize,
        up: &mut [f32],
        lo: &mut [f32],
        ws: &mut Workspace,
    ) -> Vec<f32> {
        match self {
            crate::Engine::Sage(m) => m.infer(windows, b, up, lo, ws),
            crate::Engine::Regression(m) => m.forward_last(windows, b, ws),
        }
    }
    fn refine(
        &self,
        ws: &mut Workspace,
        states: &mut [&mut StreamState],
        unrefined: &[f32],
    ) -> Vec<f32> {
        self.refine_batch(ws, states, unrefined)
    }
    fn window(&self) -> usize {
        crate::Engine::window(self)
    }
}

/// A batch's input is one finite feature frame per stream (checked before any stream moves).
pub(crate) fn check_batch(streams: usize, features: &[[f32; FEATURE_DIM]]) -> Result<()> {
    if streams != features.len() {
        candle_core::bail!("{streams} streams but {} feature frames", features.len());
    }
    if let Some(i) = features
        .iter()
        .position(|f| f.iter().any(|v| !v.is_finite()))
    {
        candle_core::bail!("stream {i}: non-finite tracker features (state unchanged)");
    }
    Ok(())
}

pub(crate) fn step_batch_with<M: Stages + ?Sized>(
    model: &M,
    ws: &mut Workspace,
    states: &mut [&mut StreamState],
    features: &[[f32; FEATURE_DIM]],
) -> Result<Vec<PoseEstimate>> {
    check_batch(states.len(), features)?;
    let b = states.len();
    if b == 0 {
        return Ok(Vec::new());
    }
    let mut windows = Vec::with_capacity(b * model.window() * FEATURE_DIM);
    let mut yaws = Vec::with_capacity(b);
    let mut up = Vec::new();
    let mut lo = Vec::new();
    for (s, f) in states.iter_mut().zip(features) {
        let p = model.prepare(s, f)?;
        windows.extend(p.window);
        yaws.push(p.yaw);
        up.extend(p.noise_upper);
        lo.extend(p.noise_lower);
    }
    let unrefined = model.infer(&windows, b, &mut up, &mut lo, ws);
    let refined = model.refine(ws, states, &unrefined);
    Ok((0..b)
        .map(|i| {
            to_pose(
                &refined[i * POSE_DIM..(i + 1) * POSE_DIM],
                &unrefined[i * POSE_DIM..(i + 1) * POSE_DIM],
                yaws[i],
            )
        })
        .collect())
}

/// Streaming inference for one avatar, on either kind of model ([`crate::Engine`]).
#[derive(Clone, Debug)]
pub struct Estimator {
    model: Arc<crate::Engine>,
    ws: Workspace,
    /// The stream state.
    pub state: StreamState,
}

impl Estimator {
    /// A new stream on a SAGE `model`, sampling with `seed` (the engine's weights are copied
    /// once into an [`crate::Engine`]).
    pub fn new(model: Arc<FastModel>, seed: u64) -> Self {
        let engine = Arc::new(crate::Engine::Sage(
            Arc::try_unwrap(model).unwrap_or_else(|m| (*m).clone()),
        ));
        Self::with_engine(engine, seed)
    }

    /// A new stream on any engine (SAGE or the regression baseline), sampling with `seed`.
    pub fn with_engine(model: Arc<crate::Engine>, seed: u64) -> Self {
        Self {
            model,
            ws: Workspace::default(),
            state: StreamState::new(seed),
        }
    }

    /// The engine.
    pub fn engine(&self) -> &crate::Engine {
        &self.model
    }

    /// One feature frame in, one pose out.
    pub fn push_features(&mut self, f: &[f32; FEATURE_DIM]) -> Result<PoseEstimate> {
        let mut v = step_batch_with(
            &*self.model,
            &mut self.ws,
            &mut [&mut self.state],
            std::slice::from_ref(f),
        )?;
        Ok(v.pop().expect("one pose"))
    }

    /// One tracker frame (model frame, SMPL joint frames) in, one pose out. The first frame of a
    /// stream has zero velocities.
    pub fn push(&mut self, trackers: &TrackerFrame) -> Result<PoseEstimate> {
        let saved = self.state.last_trackers;
        let f = self.state.features(trackers)?;
        self.push_features(&f)
            .inspect_err(|_| self.state.last_trackers = saved)
    }

    /// Forgets the history.
    pub fn reset(&mut self) {
        self.state.reset();
    }
}

/// The canonicalised windows `(B, T, 54)` ending at frames `range` of a feature sequence (the
/// first frame repeated in front) and the yaw each canonicalisation took out.
pub fn feature_windows(
    window: usize,
    canonicalization: crate::Canonicalization,
    features: &SparseFeatures,
    range: std::ops::Range<usize>,
) -> (Vec<f32>, Vec<f32>) {
    let t = window;
    let frame = |i: isize| -> &[f32] { features.frame(i.max(0) as usize) };
    let mut windows = Vec::with_capacity(range.len() * t * FEATURE_DIM);
    let mut yaws = Vec::with_capacity(range.len());
    for i in range {
        let mut w: Vec<f32> = (0..t)
            .flat_map(|k| {
                frame(i as isize + k as isize + 1 - t as isize)
                    .iter()
                    .copied()
            })
            .collect();
        yaws.push(canonicalize(&mut w, canonicalization));
        windows.extend(w);
    }
    (windows, yaws)
}

/// The windows of a feature sequence (first frame repeated in front) and their noise, for
/// windows `range`.
fn clip_windows(
    cfg: &crate::SageConfig,
    features: &SparseFeatures,
    seed: u64,
    range: std::ops::Range<usize>,
) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let (half, lat) = (cfg.window / 2, cfg.latent_dim);
    let b = range.len();
    let mut nu = Vec::with_capacity(b * half * lat);
    let mut nl = Vec::with_capacity(b * half * lat);
    for i in range.clone() {
        let (u, l) = window_noise(seed, i as u64, half, lat, cfg.sampler.init_noise);
        nu.extend(u);
        nl.extend(l);
    }
    let (windows, yaws) = feature_windows(cfg.window, cfg.canonicalization, features, range);
    (windows, nu, nl, yaws)
}

/// Decoder outputs `(N × 132)` and yaws of every window of a sequence, `batch` windows at a time.
pub(crate) fn clip_outputs(
    cfg: &crate::SageConfig,
    features: &SparseFeatures,
    seed: u64,
    batch: usize,
    mut infer: impl FnMut(&[f32], usize, &[f32], &[f32]) -> Result<Vec<f32>>,
) -> Result<(Vec<f32>, Vec<f32>)> {
    if features.data.iter().any(|v| !v.is_finite()) {
        candle_core::bail!("non-finite features");
    }
    let n = features.num_frames();
    let mut unrefined = Vec::with_capacity(n * POSE_DIM);
    let mut yaws = Vec::with_capacity(n);
    let mut start = 0;
    while start < n {
        let b = batch.max(1).min(n - start);
        let (windows, nu, nl, y) = clip_windows(cfg, features, seed, start..start + b);
        unrefined.extend(infer(&windows, b, &nu, &nl)?);
        yaws.extend(y);
        start += b;
    }
    Ok((unrefined, yaws))
}

fn poses(refined: &[f32], unrefined: &[f32], yaws: &[f32]) -> Vec<PoseEstimate> {
    (0..yaws.len())
        .map(|i| {
            to_pose(
                &refined[i * POSE_DIM..(i + 1) * POSE_DIM],
                &unrefined[i * POSE_DIM..(i + 1) * POSE_DIM],
                yaws[i],
            )
        })
        .collect()
}

/// Offline inference of a whole feature sequence: every window batched (`batch` at a time), then
/// the refiner over the sequence. Equal to pushing the frames one by one with the same seed
/// (it is [`crate::lod::estimate_clip_every`] with a model step on every frame).
pub fn estimate_clip(
    model: &FastModel,
    features: &SparseFeatures,
    seed: u64,
    batch: usize,
    use_refiner: bool,
) -> Result<Vec<PoseEstimate>> {
    crate::lod::estimate_clip_every(model, features, seed, batch, use_refiner, 1)
}

/// [`estimate_clip`] on the candle modules (the reference path): for tests and for evaluating
/// a model being trained.
pub fn estimate_clip_reference(
    model: &SageModel,
    features: &SparseFeatures,
    seed: u64,
    batch: usize,
    use_refiner: bool,
) -> Result<Vec<PoseEstimate>> {
    let (unrefined, yaws) = clip_outputs(&model.config, features, seed, batch, |w, b, nu, nl| {
        reference_windows(model, w, b, nu, nl)
    })?;
    let n = yaws.len();
    let refined: Vec<f32> = if use_refiner && n > 0 {
        let x = Tensor::from_vec(unrefined.clone(), (1, n, POSE_DIM), &model.device)?;
        model.refiner.forward_seq(&x)?.flatten_all()?.to_vec1()?
    } else {
        unrefined.clone()
    };
    Ok(poses(&refined, &unrefined, &yaws))
}

#[cfg(test)]
mod switch_tests {
    use super::*;
    use candle_core::Device;

    fn frame(v: f32) -> [f32; FEATURE_DIM] {
        [v; FEATURE_DIM]
    }

    /// The frames of a pushed window, by their (constant) value.
    fn values(w: &[f32]) -> Vec<f32> {
        w.chunks(FEATURE_DIM).map(|f| f[0]).collect()
    }

    /// A new stream repeats its first frame; a stream switched to a longer window repeats its
    /// oldest frame in front; a shorter window keeps the newest frames.
    #[test]
    fn the_window_keeps_its_history_across_window_lengths() {
        let mut s = StreamState::new(1);
        assert_eq!(values(&s.push(&frame(1.0), 4)), [1.0, 1.0, 1.0, 1.0]);
        assert_eq!(values(&s.push(&frame(2.0), 4)), [1.0, 1.0, 1.0, 2.0]);
        s.switch_model();
        assert_eq!(
            values(&s.push(&frame(3.0), 6)),
            [1.0, 1.0, 1.0, 1.0, 2.0, 3.0]
        );
        assert_eq!(values(&s.push(&frame(4.0), 3)), [2.0, 3.0, 4.0]);
    }

    /// After a switch the new refiner's state is warmed on the first input
    /// ([`REFINER_WARM_STEPS`] steps, then the real one), not started from zero: the output
    /// equals the last of `REFINER_WARM_STEPS + 1` cold steps on that input, differs from one
    /// cold step, and the next frame steps on normally.
    #[test]
    fn a_switched_stream_warms_its_new_refiner() {
        let cfg = SageConfig::preset("tiny").unwrap();
        let (_, vm) = crate::model::SageModel::random(&cfg, 5, &Device::Cpu).unwrap();
        let model = FastModel::new(&cfg, &crate::io::varmap_tensors(&vm)).unwrap();
        let mut ws = Workspace::default();
        let x: Vec<f32> = (0..POSE_DIM).map(|i| (i as f32 * 0.37).sin()).collect();
        let cold = |steps: usize, ws: &mut Workspace| {
            let mut s = StreamState::new(1);
            let mut y = Vec::new();
            for _ in 0..steps {
                y = refine_batch(&model, ws, &mut [&mut s], &x);
            }
            y
        };
        let one = cold(1, &mut ws);
        let warmed_ref = cold(REFINER_WARM_STEPS + 1, &mut ws);
        let mut s = StreamState::new(1);
        refine_batch(&model, &mut ws, &mut [&mut s], &x); // a state of the "old" model
        s.switch_model();
        assert!(s.refiner_state().is_none());
        let warmed = refine_batch(&model, &mut ws, &mut [&mut s], &x);
        let diff = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0, f32::max)
        };
        assert!(
            diff(&warmed, &warmed_ref) <= 1e-6,
            "{}",
            diff(&warmed, &warmed_ref)
        );
        assert!(diff(&warmed, &one) > 1e-4, "warming changed nothing");
        // only once: the next step goes on from the warmed state
        let next = refine_batch(&model, &mut ws, &mut [&mut s], &x);
        let next_ref = cold(REFINER_WARM_STEPS + 2, &mut ws);
        assert!(diff(&next, &next_ref) <= 1e-6);
    }
}
