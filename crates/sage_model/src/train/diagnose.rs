//! Where a SAGE model loses accuracy: the same held-out windows decoded four ways, each scored by
//! the mean joint position error of the last frame after aligning the heads (what the decoder
//! loss optimises; close to MPJPE without the refiner).
//!
//! 1. **VQ-VAE reconstruction** — each part's VQ-VAE decodes its own quantised ground-truth
//!    latent (the ceiling of the latent spaces; the VQ decoders are not used at inference).
//! 2. **Decoder, oracle latents** — the full-body decoder on the quantised ground-truth latents
//!    (what the model could do with perfect diffusion).
//! 3. **Decoder, sampled latents** — the real pipeline (DDIM samples), no refiner.
//!
//! The difference 3 − 2 is what the latent diffusion costs; 2 is the decoder's own error.

use super::data::Batch;
use super::fk::{fk_positions, identity6d};
use super::stages::quantized_latent;
use crate::model::SageModel;
use candle_core::{Result, Tensor};
use sage_body::Skeleton;
use sage_body::skeleton::LOWER_BODY;

/// Mean position errors (cm) of one decoding, all joints and lower-body joints.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct PosError {
    /// All 22 joints.
    pub all_cm: f64,
    /// The lower-body joints (`sage_body::skeleton::LOWER_BODY`).
    pub lower_cm: f64,
}

/// The decodings of [`diagnose`].
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Diagnosis {
    /// The paper's Table 6 protocol for stratified vs parallel diffusion: the sampled lower
    /// latent decoded by the lower VQ-VAE, lower-body joints relative to the pelvis (root
    /// orientation from the decoding), cm. `None` for a non-disentangled model.
    pub lower_vq_sampled_pelvis_cm: Option<f64>,
    /// The same with the quantised ground-truth lower latent (the VQ-VAE's own ceiling).
    pub lower_vq_oracle_pelvis_cm: Option<f64>,
    /// VQ-VAE reconstruction of the ground truth.
    pub vq_reconstruction: PosError,
    /// Full-body decoder on the quantised ground-truth latents.
    pub decoder_oracle_latents: PosError,
    /// Full-body decoder on sampled latents (inference, no refiner).
    pub decoder_sampled_latents: PosError,
}

/// Head-aligned last-frame position error of `pred (B, 22, 6)` against the batch's truth.
pub fn position_error(pred: &Tensor, batch: &Batch) -> Result<PosError> {
    let s = Skeleton::smpl_mean();
    let p = fk_positions(pred, &s)?;
    let align = |x: &Tensor| -> Result<Tensor> { x.broadcast_sub(&x.narrow(1, 15, 1)?) };
    let d = (align(&p)? - align(&batch.pos_last)?)?
        .sqr()?
        .sum_keepdim(2)?
        .sqrt()?; // (B, 22, 1)
    let idx = Tensor::from_vec(
        LOWER_BODY.iter().map(|&j| j as u32).collect::<Vec<_>>(),
        LOWER_BODY.len(),
        pred.device(),
    )?;
    let all = d.mean_all()?.to_scalar::<f32>()? as f64 * 100.0;
    let lower = d.index_select(&idx, 1)?.mean_all()?.to_scalar::<f32>()? as f64 * 100.0;
    Ok(PosError {
        all_cm: all,
        lower_cm: lower,
    })
}

/// Runs the three decodings on `batch` (built without augmentation from held-out clips).
pub fn diagnose(model: &SageModel, batch: &Batch, seed: u64) -> Result<Diagnosis> {
    let cfg = &model.config;
    let b = batch.sparse.dim(0)?;
    let dev = batch.sparse.device();
    // 1. each VQ-VAE on its own latent; joints of no part (none for SAGE's split) stay identity
    let mut full = identity6d(dev)?
        .reshape((1, 1, 6))?
        .broadcast_as((b, sage_body::NUM_JOINTS, 6))?
        .contiguous()?;
    let mut parts = vec![(&model.vqvae_upper, false)];
    if let Some(l) = &model.vqvae_lower {
        parts.push((l, true));
    }
    let mut latents = Vec::new();
    for (vq, lower) in parts {
        let z = quantized_latent(model, lower, batch)?;
        let rec = vq.decode(&z, false)?; // (B, T, J, 6)
        let t = rec.dim(1)?;
        let rec = rec.narrow(1, t - 1, 1)?.squeeze(1)?;
        // scatter the part's joints into the full body (the root from the upper part)
        let joints = vq.part().joints();
        let mut cols: Vec<Tensor> = (0..sage_body::NUM_JOINTS)
            .map(|j| full.narrow(1, j, 1))
            .collect::<Result<_>>()?;
        for (k, &j) in joints.iter().enumerate() {
            if !(lower && j == 0) {
                cols[j] = rec.narrow(1, k, 1)?;
            }
        }
        full = Tensor::cat(&cols, 1)?;
        latents.push(z);
    }
    let vq_reconstruction = position_error(&full, batch)?;
    // 2. decoder on the oracle latents (the decoder takes quantised latents as they are: the
    // diffusion space is latent / latent_scale, multiplied back before decoding)
    let up = latents[0].clone();
    let lo = latents.get(1).cloned();
    let y = model
        .decoder
        .forward(&up, lo.as_ref(), &batch.sparse, false)?;
    let t = y.dim(1)?;
    let oracle = y
        .narrow(1, t - 1, 1)?
        .squeeze(1)?
        .reshape((b, sage_body::NUM_JOINTS, 6))?;
    let decoder_oracle_latents = position_error(&oracle, batch)?;
    // 3. the real pipeline (the latents sampled once, for 3 and 4)
    let (half, lat) = (cfg.window / 2, cfg.latent_dim);
    let mut nu = Vec::with_capacity(b * half * lat);
    let mut nl = Vec::with_capacity(b * half * lat);
    for i in 0..b {
        let (u, l) =
            crate::estimator::window_noise(seed, i as u64, half, lat, cfg.sampler.init_noise);
        nu.extend(u);
        nl.extend(l);
    }
    let nu = Tensor::from_vec(nu, (b, half, lat), dev)?;
    let nl = Tensor::from_vec(nl, (b, half, lat), dev)?;
    let (up, lo) = crate::estimator::sample_latents(model, &batch.sparse, &nu, &nl)?;
    let sampled = model
        .decoder
        .forward_last(&up, lo.as_ref(), &batch.sparse)?
        .reshape((b, sage_body::NUM_JOINTS, 6))?;
    let decoder_sampled_latents = position_error(&sampled, batch)?;
    // 4. Table 6: the lower VQ-VAE decodes the sampled and the ground-truth lower latent
    let table6 = match (&model.vqvae_lower, &lo, latents.get(1)) {
        (Some(vq), Some(lo), Some(truth)) => Some((
            lower_pelvis_error(vq, lo, batch)?,
            lower_pelvis_error(vq, truth, batch)?,
        )),
        _ => None,
    };
    let (lower_vq_sampled_pelvis_cm, lower_vq_oracle_pelvis_cm) = match table6 {
        Some((s, o)) => (Some(s), Some(o)),
        None => (None, None),
    };
    Ok(Diagnosis {
        lower_vq_sampled_pelvis_cm,
        lower_vq_oracle_pelvis_cm,
        vq_reconstruction,
        decoder_oracle_latents,
        decoder_sampled_latents,
    })
}

/// Lower-body joint error relative to the pelvis (cm) of the lower VQ-VAE's decoding of `z`.
fn lower_pelvis_error(vq: &crate::vqvae::VqVae, z: &Tensor, batch: &Batch) -> Result<f64> {
    let dev = batch.sparse.device();
    let rec = vq.decode(z, false)?;
    let t = rec.dim(1)?;
    let rec = rec.narrow(1, t - 1, 1)?.squeeze(1)?;
    let full = super::stages::fill_identity(&rec, &LOWER_BODY)?;
    let p = fk_positions(&full, &Skeleton::smpl_mean())?;
    let idx = Tensor::from_vec(
        LOWER_BODY.iter().map(|&j| j as u32).collect::<Vec<_>>(),
        LOWER_BODY.len(),
        dev,
    )?;
    let d = (p.index_select(&idx, 1)? - batch.pos_last.index_select(&idx, 1)?)?
        .sqr()?
        .sum_keepdim(2)?
        .sqrt()?;
    Ok(d.mean_all()?.to_scalar::<f32>()? as f64 * 100.0)
}
