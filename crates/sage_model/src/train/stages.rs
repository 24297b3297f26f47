//! The losses of every training stage, as the official code computes them (last frame only for
//! the VQ-VAE and decoder stages).
//!
//! Deviations, all for the CPU budget: no dropout (the official blocks use 0.1); the CVQ-VAE
//! extras of the quantizer (contrastive term, online re-initialisation of dead codes) only with
//! `VqVaeConfig::cvq` (on in the `paper` preset, off in the CPU presets the shipped v1 was
//! trained with; `docs/ablations.md` measures both).

use super::data::Batch;
use super::fk::{fk_positions, identity6d};
use super::loss::{mean_l2, smooth_l1};
use crate::POSE_DIM;
use crate::fast::{FastModel, Workspace};
use crate::model::SageModel;
use crate::vqvae::Part;
use candle_core::{D, Device, IndexOp, Result, Tensor};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use sage_body::{NUM_JOINTS, Skeleton};

/// A training stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stage {
    /// Upper-body VQ-VAE.
    VqVaeUpper,
    /// Lower-body VQ-VAE.
    VqVaeLower,
    /// Upper-body diffusion.
    DiffusionUpper,
    /// Lower-body diffusion (conditioned on the frozen upper model's samples).
    DiffusionLower,
    /// Full-body decoder with frozen diffusion models.
    Decoder,
    /// Joint fine-tuning of both diffusion models and the decoder.
    Finetune,
    /// The refiner.
    Refiner,
}

impl Stage {
    /// Every stage in training order.
    pub const ALL: [Stage; 7] = [
        Stage::VqVaeUpper,
        Stage::VqVaeLower,
        Stage::DiffusionUpper,
        Stage::DiffusionLower,
        Stage::Decoder,
        Stage::Finetune,
        Stage::Refiner,
    ];

    /// Short name (file names, logs).
    pub fn name(self) -> &'static str {
        match self {
            Stage::VqVaeUpper => "vqvae-upper",
            Stage::VqVaeLower => "vqvae-lower",
            Stage::DiffusionUpper => "diffusion-upper",
            Stage::DiffusionLower => "diffusion-lower",
            Stage::Decoder => "decoder",
            Stage::Finetune => "finetune",
            Stage::Refiner => "refiner",
        }
    }

    /// Whether the stage exists for `cfg`: the lower-body stages do not when the model is not
    /// disentangled (`SageConfig::disentangled = false`).
    pub fn applies(self, cfg: &crate::SageConfig) -> bool {
        cfg.disentangled || !matches!(self, Stage::VqVaeLower | Stage::DiffusionLower)
    }

    /// Weight-name prefixes this stage trains.
    pub fn trains(self) -> &'static [&'static str] {
        match self {
            Stage::VqVaeUpper => &["vqvae_upper."],
            Stage::VqVaeLower => &["vqvae_lower."],
            Stage::DiffusionUpper => &["diffusion_upper."],
            Stage::DiffusionLower => &["diffusion_lower."],
            Stage::Decoder => &["decoder."],
            Stage::Finetune => &["decoder.", "diffusion_upper.", "diffusion_lower."],
            Stage::Refiner => &["refiner."],
        }
    }
}

fn gaussian_vec(n: usize, scale: f32, rng: &mut impl Rng) -> Vec<f32> {
    (0..n)
        .map(|_| StandardNormal.sample(rng))
        .map(|v: f32| v * scale)
        .collect()
}

fn gaussian(shape: &[usize], rng: &mut impl Rng, dev: &Device) -> Result<Tensor> {
    let n: usize = shape.iter().product();
    Tensor::from_vec(gaussian_vec(n, 1.0, rng), shape, dev)
}

/// The frozen networks a stage does not train, as the fast inference engine: the decoder stage
/// and the lower diffusion stage sample their conditioning latents with it (no autograd graph,
/// the engine's kernels) instead of through candle. `None` computes them with candle, as the
/// trained networks are computed (same values to float rounding; `tests/train.rs` compares).
pub type Frozen<'a> = Option<&'a FastModel>;

/// Upper (and, for `Some(noise_lower)`, lower) latents sampled by the frozen diffusion models of
/// `engine` from their initial noise (already times `init_noise`), `(B, T/2, latent)` each.
fn engine_samples(
    engine: &FastModel,
    batch: &Batch,
    noise_upper: Vec<f32>,
    noise_lower: Option<Vec<f32>>,
) -> Result<(Tensor, Option<Tensor>)> {
    let cfg = &engine.config;
    let b = batch.sparse.dim(0)?;
    let windows: Vec<f32> = batch.sparse.flatten_all()?.to_vec1()?;
    let mut ws = Workspace::default();
    let mut up = noise_upper;
    engine.sample_upper(&windows, b, &mut up, &mut ws);
    let lo = noise_lower.map(|mut l| {
        engine.sample_lower(&windows, b, &up, &mut l, &mut ws);
        l
    });
    let shape = (b, cfg.window / 2, cfg.latent_dim);
    let dev = batch.sparse.device();
    Ok((
        Tensor::from_vec(up, shape, dev)?,
        lo.map(|l| Tensor::from_vec(l, shape, dev)).transpose()?,
    ))
}

fn joint_index(joints: &[usize], dev: &Device) -> Result<Tensor> {
    Tensor::from_vec(
        joints.iter().map(|&j| j as u32).collect::<Vec<_>>(),
        joints.len(),
        dev,
    )
}

/// The last frame `(B, 22, 6)` of `(B, T, 22, 6)` rotations.
pub fn last_frame(rot6d: &Tensor) -> Result<Tensor> {
    let t = rot6d.dim(1)?;
    rot6d.narrow(1, t - 1, 1)?.squeeze(1)
}

/// Full-body `(B, 22, 6)` from a part's `(B, J, 6)` joints, identity rotations elsewhere.
pub fn fill_identity(part: &Tensor, joints: &[usize]) -> Result<Tensor> {
    let b = part.dim(0)?;
    let id = identity6d(part.device())?
        .reshape((1, 1, 6))?
        .broadcast_as((b, 1, 6))?;
    let slices: Vec<Tensor> = (0..NUM_JOINTS)
        .map(|j| match joints.iter().position(|&x| x == j) {
            Some(k) => part.narrow(1, k, 1),
            None => Ok(id.clone()),
        })
        .collect::<Result<_>>()?;
    Tensor::cat(&slices, 1)
}

/// Named loss terms (for the log) and the total.
pub type Terms = Vec<(&'static str, f32)>;

fn scalar(t: &Tensor) -> Result<f32> {
    t.to_scalar::<f32>()
}

/// Stage loss on one batch. `seed` drives every random choice (masks, timesteps, noise).
pub fn stage_loss(
    model: &SageModel,
    stage: Stage,
    batch: &Batch,
    seed: u64,
) -> Result<(Tensor, Terms)> {
    stage_loss_codes(model, stage, batch, seed, None).map(|(l, t, _)| (l, t))
}

/// [`stage_loss`], plus the VQ-VAE stages' codes (for the CVQ update); `frozen` computes the
/// frozen diffusion samples of the lower-diffusion and decoder stages (ignored by the others).
pub fn stage_loss_codes(
    model: &SageModel,
    stage: Stage,
    batch: &Batch,
    seed: u64,
    frozen: Frozen,
) -> Result<(Tensor, Terms, Option<VqCodes>)> {
    let vq = |part| vqvae_loss(model, part, batch, seed).map(|(l, t, c)| (l, t, Some(c)));
    let other = |r: Result<(Tensor, Terms)>| r.map(|(l, t)| (l, t, None));
    match stage {
        Stage::VqVaeUpper => vq(model.vqvae_upper.part()),
        Stage::VqVaeLower => vq(Part::Lower),
        Stage::DiffusionUpper => other(diffusion_loss(model, false, batch, seed, None)),
        Stage::DiffusionLower => other(diffusion_loss(model, true, batch, seed, frozen)),
        Stage::Decoder => other(decoder_loss(model, batch, seed, false, frozen)),
        Stage::Finetune => other(decoder_loss(model, batch, seed, true, None)),
        Stage::Refiner => candle_core::bail!("the refiner trains on sequences: use refiner_loss"),
    }
}

/// A VQ-VAE step's codes: the encoder features and code indices (for the CVQ update).
#[derive(Clone, Debug)]
pub struct VqCodes {
    /// Encoder features `(N, latent)`, detached.
    pub features: Tensor,
    /// Code indices `(N, n_codebooks)`.
    pub indices: Tensor,
}

fn vqvae_loss(
    model: &SageModel,
    part: Part,
    batch: &Batch,
    seed: u64,
) -> Result<(Tensor, Terms, VqCodes)> {
    let dev = batch.sparse.device();
    let vq = if part == Part::Lower {
        lower_vq(model)?
    } else {
        &model.vqvae_upper
    };
    let joints = part.joints();
    let (b, t) = (batch.sparse.dim(0)?, batch.sparse.dim(1)?);
    let j = joints.len();
    let idx = joint_index(joints, dev)?;
    let target = batch.rot6d.index_select(&idx, 2)?; // (B, T, J, 6)
    // input masking: every non-root joint, with probability 0.5, for the whole window → 0.01
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mask: Vec<f32> = (0..b * j)
        .map(|k| {
            if k % j != 0 && rng.random::<f32>() < 0.5 {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    let m = Tensor::from_vec(mask, (b, 1, j, 1), dev)?.broadcast_as((b, t, j, 6))?;
    let input = (target.broadcast_mul(&(1.0 - &m)?)? + (&m * 0.01)?)?;
    let z = vq.encode(&input, &batch.sparse, true)?;
    let q = vq.quantize_train(&z)?;
    let codes = VqCodes {
        features: q.features.clone(),
        indices: q.indices.flatten_to(1)?,
    };
    let pred = vq.decode(&q.z_q, true)?; // (B, T, J, 6)
    let pred_last = pred.narrow(1, t - 1, 1)?.squeeze(1)?; // (B, J, 6)
    let tgt_last = target.narrow(1, t - 1, 1)?.squeeze(1)?;
    let rot = ((smooth_l1(&pred_last.narrow(1, 0, 1)?, &tgt_last.narrow(1, 0, 1)?)? * 0.2)?
        + smooth_l1(
            &pred_last.narrow(1, 1, j - 1)?,
            &tgt_last.narrow(1, 1, j - 1)?,
        )?)?;
    let s = Skeleton::smpl_mean();
    let pred_pos = fk_positions(&fill_identity(&pred_last, joints)?, &s)?;
    let gt_pos = fk_positions(&fill_identity(&tgt_last, joints)?, &s)?.detach();
    let fk = smooth_l1(
        &pred_pos.index_select(&idx, 1)?,
        &gt_pos.index_select(&idx, 1)?,
    )?;
    let mut total = ((rot.clone() + (&q.loss * 0.25)?)? + (&fk * 5.0)?)?;
    let mut terms = vec![
        ("rot", scalar(&rot)?),
        ("vq", scalar(&q.loss)?),
        ("fk", scalar(&fk)?),
    ];
    if part != Part::Lower {
        // hands after aligning the predicted head (15) with the tracked head
        let head = batch.trackers_last.i((.., 0..1, ..))?; // (B, 1, 3)
        let shift = (head - pred_pos.narrow(1, 15, 1)?)?;
        let hands = pred_pos
            .index_select(&joint_index(&[20, 21], dev)?, 1)?
            .broadcast_add(&shift)?;
        let hand = smooth_l1(&hands, &batch.trackers_last.i((.., 1..3, ..))?)?;
        total = (total + (&hand * 5.0)?)?;
        terms.push(("hand", scalar(&hand)?));
    }
    terms.insert(0, ("total", scalar(&total)?));
    Ok((total, terms, codes))
}

fn lower_vq(model: &SageModel) -> Result<&crate::vqvae::VqVae> {
    model
        .vqvae_lower
        .as_ref()
        .ok_or_else(|| candle_core::Error::msg("a non-disentangled model has no lower VQ-VAE"))
}

fn lower_diffusion(model: &SageModel) -> Result<&crate::diffusion::LatentDiffusion> {
    model.diffusion_lower.as_ref().ok_or_else(|| {
        candle_core::Error::msg("a non-disentangled model has no lower diffusion model")
    })
}

/// Quantised VQ latent `(B, T/2, latent)` of one part of the batch (frozen VQ-VAE, no masking).
pub fn quantized_latent(model: &SageModel, lower: bool, batch: &Batch) -> Result<Tensor> {
    let vq = if lower {
        lower_vq(model)?
    } else {
        &model.vqvae_upper
    };
    let part = vq.part();
    let rot = batch
        .rot6d
        .index_select(&joint_index(part.joints(), batch.sparse.device())?, 2)?;
    Ok(vq
        .quantize(&vq.encode(&rot, &batch.sparse, false)?)?
        .z_q
        .detach())
}

/// The diffusion target: the quantised latent divided by `SageConfig::latent_scale`.
fn target_latent(model: &SageModel, lower: bool, batch: &Batch) -> Result<Tensor> {
    let scale = model.config.latent_scale[usize::from(lower)];
    if scale == 0.0 {
        candle_core::bail!(
            "latent_scale is 0 (the no-latent control): the diffusion stages cannot be trained"
        );
    }
    quantized_latent(model, lower, batch)? / scale as f64
}

/// Root mean square of the quantised latents of one part over a batch (to set
/// `SageConfig::latent_scale`).
pub fn latent_rms(model: &SageModel, lower: bool, batch: &Batch) -> Result<f32> {
    quantized_latent(model, lower, batch)?
        .sqr()?
        .mean_all()?
        .sqrt()?
        .to_scalar::<f32>()
}

/// Two of the 22 virtual joints of every sample set to 0.01 (official `mask_num: 2`).
fn cond_mask(b: usize, joints: usize, rng: &mut impl Rng, dev: &Device) -> Result<Tensor> {
    let mut m = vec![0f32; b * joints];
    for s in 0..b {
        let a = rng.random_range(0..joints);
        let mut c = rng.random_range(0..joints - 1);
        if c >= a {
            c += 1;
        }
        m[s * joints + a] = 1.0;
        m[s * joints + c] = 1.0;
    }
    Tensor::from_vec(m, (b, joints), dev)
}

/// The upper latent sampled by the frozen upper model (full DDIM, no gradient).
fn sampled_upper(
    model: &SageModel,
    batch: &Batch,
    rng: &mut impl Rng,
    frozen: Frozen,
) -> Result<Tensor> {
    let cfg = &model.config;
    let b = batch.sparse.dim(0)?;
    let dev = batch.sparse.device();
    let n = b * cfg.window / 2 * cfg.latent_dim;
    if let Some(engine) = frozen {
        let noise = gaussian_vec(n, cfg.sampler.init_noise, rng);
        return Ok(engine_samples(engine, batch, noise, None)?.0);
    }
    let noise = (gaussian(&[b, cfg.window / 2, cfg.latent_dim], rng, dev)?
        * cfg.sampler.init_noise as f64)?;
    let c = model.diffusion_upper.condition(&batch.sparse)?;
    Ok(model.diffusion_upper.sample(&noise, None, &c)?.detach())
}

fn diffusion_loss(
    model: &SageModel,
    lower: bool,
    batch: &Batch,
    seed: u64,
    frozen: Frozen,
) -> Result<(Tensor, Terms)> {
    let cfg = &model.config;
    let dev = batch.sparse.device();
    let b = batch.sparse.dim(0)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let z = target_latent(model, lower, batch)?;
    let diff = if lower {
        lower_diffusion(model)?
    } else {
        &model.diffusion_upper
    };
    let upper = if lower && model.config.stratified {
        Some(sampled_upper(model, batch, &mut rng, frozen)?)
    } else {
        None
    };
    let ts: Vec<usize> = (0..b)
        .map(|_| rng.random_range(0..cfg.sampler.train_steps))
        .collect();
    let (ca, cb): (Vec<f32>, Vec<f32>) = ts
        .iter()
        .map(|&t| {
            let (a, s) = diff.schedule().noise_coefficients(t);
            (a as f32, s as f32)
        })
        .unzip();
    let eps = gaussian(z.dims(), &mut rng, dev)?;
    let x_t = (z.broadcast_mul(&Tensor::from_vec(ca, (b, 1, 1), dev)?)?
        + eps.broadcast_mul(&Tensor::from_vec(cb, (b, 1, 1), dev)?)?)?;
    let joints = if lower {
        cfg.diffusion_lower.cond_joints
    } else {
        cfg.diffusion_upper.cond_joints
    };
    let mask = cond_mask(b, joints, &mut rng, dev)?;
    let cond = diff.condition_masked(&batch.sparse, Some(&mask))?;
    let tf: Vec<f32> = ts.iter().map(|&t| t as f32).collect();
    let x0 = diff.predict_x0(&x_t, &tf, upper.as_ref(), &cond, true)?;
    let loss = smooth_l1(&x0, &z)?;
    Ok((loss.clone(), vec![("total", scalar(&loss)?)]))
}

/// The decoder loss on the last frame: 0.02 × root 6D L2 + 1.0 × joint 6D L2 + 5.0 × L2 of
/// head-aligned positions.
pub fn pose_loss(pred: &Tensor, target: &Tensor, gt_pos: &Tensor) -> Result<(Tensor, Terms)> {
    let b = pred.dim(0)?;
    let p = pred.reshape((b, NUM_JOINTS, 6))?;
    let t = target.reshape((b, NUM_JOINTS, 6))?;
    let root = mean_l2(&p.narrow(1, 0, 1)?, &t.narrow(1, 0, 1)?)?;
    let joints = mean_l2(
        &p.narrow(1, 1, NUM_JOINTS - 1)?,
        &t.narrow(1, 1, NUM_JOINTS - 1)?,
    )?;
    let pos = fk_positions(&p, &Skeleton::smpl_mean())?;
    let align = |x: &Tensor| -> Result<Tensor> { x.broadcast_sub(&x.narrow(1, 15, 1)?) };
    let posl = mean_l2(&align(&pos)?, &align(gt_pos)?)?;
    let total = (((root.clone() * 0.02)? + joints.clone())? + (posl.clone() * 5.0)?)?;
    Ok((
        total.clone(),
        vec![
            ("total", scalar(&total)?),
            ("root", scalar(&root)?),
            ("joints", scalar(&joints)?),
            ("pos", scalar(&posl)?),
        ],
    ))
}

fn decoder_loss(
    model: &SageModel,
    batch: &Batch,
    seed: u64,
    finetune: bool,
    frozen: Frozen,
) -> Result<(Tensor, Terms)> {
    let cfg = &model.config;
    let b = batch.sparse.dim(0)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let shape = [b, cfg.window / 2, cfg.latent_dim];
    let n = shape.iter().product();
    let (nu, nl) = (
        gaussian_vec(n, cfg.sampler.init_noise, &mut rng),
        gaussian_vec(n, cfg.sampler.init_noise, &mut rng),
    );
    let [su, sl] = cfg.latent_scale;
    let (up, lo) = match frozen.filter(|_| !finetune) {
        Some(engine) => engine_samples(engine, batch, nu, cfg.disentangled.then_some(nl))?,
        None => sampled_both(model, batch, finetune, nu, nl)?,
    };
    let lo = lo.map(|l| l * sl as f64).transpose()?;
    let y = model
        .decoder
        .forward(&(up * su as f64)?, lo.as_ref(), &batch.sparse, true)?;
    let t = y.dim(1)?;
    let pred = y.narrow(1, t - 1, 1)?.squeeze(1)?; // (B, 132)
    let target = last_frame(&batch.rot6d)?.reshape((b, POSE_DIM))?;
    pose_loss(&pred, &target, &batch.pos_last)
}

/// Both parts' latents sampled by candle, with gradients through the DDIM chains when
/// `finetune`.
fn sampled_both(
    model: &SageModel,
    batch: &Batch,
    finetune: bool,
    nu: Vec<f32>,
    nl: Vec<f32>,
) -> Result<(Tensor, Option<Tensor>)> {
    let cfg = &model.config;
    let dev = batch.sparse.device();
    let shape = (batch.sparse.dim(0)?, cfg.window / 2, cfg.latent_dim);
    let nu = Tensor::from_vec(nu, shape, dev)?;
    let nl = Tensor::from_vec(nl, shape, dev)?;
    let cu = model.diffusion_upper.condition(&batch.sparse)?;
    let up = if finetune {
        model.diffusion_upper.sample_with_grad(&nu, None, &cu)?
    } else {
        model.diffusion_upper.sample(&nu, None, &cu)?.detach()
    };
    let lo = match &model.diffusion_lower {
        Some(d) => {
            let cl = d.condition(&batch.sparse)?;
            let upper = model.config.stratified.then_some(&up);
            Some(if finetune {
                d.sample_with_grad(&nl, upper, &cl)?
            } else {
                d.sample(&nl, upper, &cl)?.detach()
            })
        }
        None => None,
    };
    Ok((up, lo))
}

/// The refiner loss on one sequence: `pred (N, 132)` refined, `target (N, 132)`, positions from
/// FK of both. Weights as the official config: 0.01 recon + 60 velocity + 20 stride-3 velocity
/// + 0.01 FK + 0.01 head-aligned head/hands + 0.03 jerk.
pub fn refiner_loss(pred: &Tensor, target: &Tensor) -> Result<(Tensor, Terms)> {
    let n = pred.dim(0)?;
    let s = Skeleton::smpl_mean();
    let recon = smooth_l1(pred, target)?;
    let d = |x: &Tensor, k: usize| -> Result<Tensor> {
        x.narrow(0, k, n - k)? - x.narrow(0, 0, n - k)?
    };
    let vel = smooth_l1(&d(pred, 1)?, &d(target, 1)?)?;
    let vel3 = smooth_l1(&d(pred, 3)?, &d(target, 3)?)?;
    let pp = fk_positions(&pred.reshape((n, NUM_JOINTS, 6))?, &s)?;
    let tp = fk_positions(&target.reshape((n, NUM_JOINTS, 6))?, &s)?.detach();
    let fk = mean_l2(&pp, &tp)?;
    let idx = joint_index(&[15, 20, 21], pred.device())?;
    let align = |x: &Tensor| -> Result<Tensor> { x.broadcast_sub(&x.narrow(1, 15, 1)?) };
    let hands = smooth_l1(
        &align(&pp)?.index_select(&idx, 1)?,
        &align(&tp)?.index_select(&idx, 1)?,
    )?;
    let j1 = d(&pp, 1)?;
    let j2 = (j1.narrow(0, 1, n - 2)? - j1.narrow(0, 0, n - 2)?)?;
    let j3 = (j2.narrow(0, 1, n - 3)? - j2.narrow(0, 0, n - 3)?)?;
    let jerk = (j3.sqr()?.sum(D::Minus1)? + 1e-12)?.sqrt()?.mean_all()?;
    let total = ((((((recon.clone() * 0.01)? + (vel.clone() * 60.0)?)?
        + (vel3.clone() * 20.0)?)?
        + (fk.clone() * 0.01)?)?
        + (hands.clone() * 0.01)?)?
        + (jerk.clone() * 0.03)?)?;
    let terms = vec![
        ("total", scalar(&total)?),
        ("recon", scalar(&recon)?),
        ("vel", scalar(&vel)?),
        ("vel3", scalar(&vel3)?),
        ("fk", scalar(&fk)?),
        ("hands", scalar(&hands)?),
        ("jerk", scalar(&jerk)?),
    ];
    Ok((total, terms))
}
