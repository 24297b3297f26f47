//! The whole SAGE model: two VQ-VAEs (training only), two latent diffusion models, the
//! full-body decoder and the refiner.

use crate::config::SageConfig;
use crate::decoder::FullBodyDecoder;
use crate::diffusion::LatentDiffusion;
use crate::refiner::Refiner;
use crate::vqvae::{Part, VqVae};
use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::SeedableRng;
use rand_distr::Distribution;

/// All networks of one configuration.
#[derive(Clone, Debug)]
pub struct SageModel {
    /// The configuration.
    pub config: SageConfig,
    /// Upper-body VQ-VAE (`vqvae_upper.`); the full-body one when not disentangled.
    pub vqvae_upper: VqVae,
    /// Lower-body VQ-VAE (`vqvae_lower.`); `None` when not disentangled.
    pub vqvae_lower: Option<VqVae>,
    /// Upper-body diffusion (`diffusion_upper.`); the full-body one when not disentangled.
    pub diffusion_upper: LatentDiffusion,
    /// Lower-body diffusion (`diffusion_lower.`); `None` when not disentangled.
    pub diffusion_lower: Option<LatentDiffusion>,
    /// Full-body decoder (`decoder.`).
    pub decoder: FullBodyDecoder,
    /// Refiner (`refiner.`).
    pub refiner: Refiner,
    /// Device.
    pub device: Device,
}

impl SageModel {
    /// Builds every network from `vb` (names as in [`crate::io`]) and precomputes the
    /// per-step diffusion modulations.
    pub fn new(config: &SageConfig, vb: VarBuilder) -> Result<Self> {
        let mut m = Self::new_unprepared(config, vb)?;
        m.prepare()?;
        Ok(m)
    }

    /// Recomputes everything derived from the weights (call after the weights change).
    pub fn prepare(&mut self) -> Result<()> {
        self.diffusion_upper.precompute()?;
        match &mut self.diffusion_lower {
            Some(d) => d.precompute(),
            None => Ok(()),
        }
    }

    /// Builds every network without precomputing (for training, or to list the parameters).
    pub fn new_unprepared(config: &SageConfig, vb: VarBuilder) -> Result<Self> {
        config.validate().map_err(candle_core::Error::msg)?;
        Ok(Self {
            vqvae_upper: VqVae::new(
                config,
                if config.disentangled {
                    Part::Upper
                } else {
                    Part::Full
                },
                vb.pp("vqvae_upper"),
            )?,
            vqvae_lower: config
                .disentangled
                .then(|| VqVae::new(config, Part::Lower, vb.pp("vqvae_lower")))
                .transpose()?,
            diffusion_upper: LatentDiffusion::new(config, false, vb.pp("diffusion_upper"))?,
            diffusion_lower: config
                .disentangled
                .then(|| LatentDiffusion::new(config, true, vb.pp("diffusion_lower")))
                .transpose()?,
            decoder: FullBodyDecoder::new(config, vb.pp("decoder"))?,
            refiner: Refiner::new(config, vb.pp("refiner"))?,
            device: vb.device().clone(),
            config: config.clone(),
        })
    }

    /// A model with seeded random weights (candle's own CPU initialisers cannot be seeded), and
    /// the `VarMap` holding them (for training or saving).
    pub fn random(config: &SageConfig, seed: u64, device: &Device) -> Result<(Self, VarMap)> {
        let varmap = VarMap::new();
        {
            let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
            SageModel::new(config, vb)?; // registers every variable
        }
        seeded_init(&varmap, seed)?;
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        Ok((SageModel::new(config, vb)?, varmap))
    }

    /// Parameter count of the networks used at inference (diffusion ×2, decoder, refiner) and
    /// of the VQ-VAEs.
    pub fn parameter_counts(varmap: &VarMap) -> (usize, usize) {
        let data = varmap.data().lock().expect("varmap lock");
        let mut inference = 0;
        let mut vq = 0;
        for (k, v) in data.iter() {
            let n = v.as_tensor().elem_count();
            if k.starts_with("vqvae_") {
                if !k.ends_with("embed_prob") {
                    vq += n;
                }
            } else {
                inference += n;
            }
        }
        (inference, vq)
    }
}

/// PyTorch-like seeded initialisation of every variable, in name order: weights
/// `U(±1/√fan_in)`, biases `U(±1/√fan_in)` of their layer, layer-norm weights 1 and biases 0,
/// codebooks `U(±1/codebook size)`, timestep-MLP weights `N(0, 0.02)`, usage buffers 0.
pub fn seeded_init(varmap: &VarMap, seed: u64) -> Result<()> {
    let data = varmap.data().lock().expect("varmap lock");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let fan_in_of = |name: &str| -> usize {
        let w = name.strip_suffix("bias").map(|p| format!("{p}weight"));
        let w = w
            .as_deref()
            .unwrap_or(name)
            .replace("bias_ih_l0", "weight_ih_l0")
            .replace("bias_hh_l0", "weight_hh_l0");
        data.get(&w)
            .map(|v| v.dims().iter().skip(1).product::<usize>().max(1))
            .unwrap_or(1)
    };
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let n: usize = dims.iter().product();
        let is_ln = name.contains(".ln") || name.contains("ln_f.");
        let values: Vec<f32> = if name.ends_with("embed_prob") {
            vec![0.0; n]
        } else if is_ln && name.ends_with("weight") {
            vec![1.0; n]
        } else if is_ln && name.ends_with("bias") {
            vec![0.0; n]
        } else if name.contains("quantizer.embeddings") {
            let k = 1.0 / dims[0] as f32;
            let u = rand_distr::Uniform::new_inclusive(-k, k).expect("bounds");
            (0..n).map(|_| u.sample(&mut rng)).collect()
        } else if name.contains("embed_timestep") && name.ends_with("weight") {
            let g = rand_distr::Normal::new(0.0f32, 0.02).expect("sigma");
            (0..n).map(|_| g.sample(&mut rng)).collect()
        } else {
            let fan_in = if name.contains("weight") {
                dims.iter().skip(1).product::<usize>().max(1)
            } else {
                fan_in_of(name)
            };
            let k = 1.0 / (fan_in as f32).sqrt();
            let u = rand_distr::Uniform::new_inclusive(-k, k).expect("bounds");
            (0..n).map(|_| u.sample(&mut rng)).collect()
        };
        var.set(&Tensor::from_vec(values, dims, var.device())?)?;
    }
    Ok(())
}
