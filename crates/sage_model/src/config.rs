//! Every size of the model in one place, with presets.

use serde::{Deserialize, Serialize};

/// Transformer-block settings shared by the VQ-VAE stacks and the full-body decoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StackConfig {
    /// Width (model dimension).
    pub width: usize,
    /// Attention heads.
    pub heads: usize,
    /// MLP hidden width.
    pub mlp: usize,
    /// Number of blocks.
    pub layers: usize,
}

/// One disentangled VQ-VAE (upper or lower body).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VqVaeConfig {
    /// Encoder stack.
    pub encoder: StackConfig,
    /// Decoder stack (same width as the encoder).
    pub decoder: StackConfig,
    /// Number of sub-codebooks of the product quantizer.
    pub n_codebooks: usize,
    /// Codes per sub-codebook.
    pub codebook_size: usize,
    /// The official code's CVQ-VAE training extras (training only; inference is unchanged): a
    /// usage EMA per code (decay 0.99), every code pulled towards its closest encoder feature in
    /// the batch with weight `exp(−usage · codes · 10 / (1 − 0.99) − 1e−3)` (a dead code jumps to
    /// the data, a used one stays), and a contrastive cross-entropy term (temperature 0.07) on
    /// sub-books 0 and 1 added to the quantizer loss. `false` in weight files written before it
    /// existed (the shipped v1 was trained without it).
    #[serde(default)]
    pub cvq: bool,
}

/// One latent diffusion model (condition encoder + DiT denoiser).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DiffusionConfig {
    /// Denoiser width (also the condition width).
    pub width: usize,
    /// Attention heads.
    pub heads: usize,
    /// DiT blocks.
    pub blocks: usize,
    /// MLP ratio of the DiT blocks.
    pub mlp_ratio: usize,
    /// Sinusoidal timestep embedding size.
    pub time_dim: usize,
    /// Virtual joints of the condition encoder's 1×1 conv.
    pub cond_joints: usize,
}

/// The full-body decoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DecoderConfig {
    /// Transformer stack.
    pub stack: StackConfig,
    /// Width of the sparse-input encoding.
    pub cond_dim: usize,
    /// Virtual joints of the condition encoder's 1×1 conv.
    pub cond_joints: usize,
}

/// The GRU refiner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RefinerConfig {
    /// GRU hidden size.
    pub hidden: usize,
    /// GRU layers.
    pub layers: usize,
}

/// Sampling settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SamplerConfig {
    /// Training timesteps of the cosine schedule.
    pub train_steps: usize,
    /// DDIM inference steps ("leading" spacing: 5 of 1000 gives 800, 600, 400, 200, 0).
    pub ddim_steps: usize,
    /// Scale of the initial Gaussian latent.
    pub init_noise: f32,
}

/// How the sparse input is expressed before it reaches the networks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Canonicalization {
    /// World-frame positions, as the paper.
    #[default]
    World,
    /// Positions relative to the head's horizontal position at the window's last frame.
    HeadRelative,
    /// Head-relative and rotated so the head's heading at the last frame is fixed.
    HeadRelativeYaw,
}

/// Every size of the SAGE model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SageConfig {
    /// Preset name this config came from (informational).
    pub name: String,
    /// Window length in frames (60 fps).
    pub window: usize,
    /// Latent width (product quantizer dimension, `n_codebooks × code width`).
    pub latent_dim: usize,
    /// Upper-body VQ-VAE.
    pub vqvae_upper: VqVaeConfig,
    /// Lower-body VQ-VAE.
    pub vqvae_lower: VqVaeConfig,
    /// Upper-body diffusion.
    pub diffusion_upper: DiffusionConfig,
    /// Lower-body diffusion.
    pub diffusion_lower: DiffusionConfig,
    /// Full-body decoder.
    pub decoder: DecoderConfig,
    /// Refiner.
    pub refiner: RefinerConfig,
    /// Sampler.
    pub sampler: SamplerConfig,
    /// Input canonicalisation.
    #[serde(default)]
    pub canonicalization: Canonicalization,
    /// Diffusion works on `VQ latent / scale` (upper, lower); the decoder receives the sampled
    /// latents times the scale. `[1, 1]` = the official code. Training can set it to the latents'
    /// RMS after the VQ-VAE stages (`sage train --scale-latents`), so the x0 loss is not stuck in
    /// smooth-L1's quadratic regime on small latents.
    #[serde(default = "unit_scale")]
    pub latent_scale: [f32; 2],
    /// Stratified generation (the paper): the lower-body diffusion model is conditioned on the
    /// sampled upper-body latent. `false` is the paper's "parallel" ablation: both latents are
    /// sampled independently from the trackers (the lower model then has the upper model's
    /// structure: no `down_dim_init`, `align_net`).
    #[serde(default = "yes")]
    pub stratified: bool,
    /// `true` (SAGE): separate upper- and lower-body VQ-VAEs and diffusion models. `false`: the
    /// paper's "w/o disentanglement" ablation — one full-body VQ-VAE (all 22 joints, sized by
    /// `vqvae_upper`) and one diffusion model (sized by `diffusion_upper`), stored under the
    /// `vqvae_upper` / `diffusion_upper` names; no lower-body networks, and the decoder takes the
    /// one latent. `stratified` is then meaningless.
    #[serde(default = "yes")]
    pub disentangled: bool,
}

fn unit_scale() -> [f32; 2] {
    [1.0, 1.0]
}

fn yes() -> bool {
    true
}

/// Names of the presets, smallest last.
pub const PRESETS: [&str; 5] = ["paper", "cpu-256", "cpu-128", "cpu-64", "tiny"];

fn stack(width: usize, heads: usize, layers: usize) -> StackConfig {
    StackConfig {
        width,
        heads,
        mlp: 4 * width,
        layers,
    }
}

impl SageConfig {
    /// The official architecture, exactly (SAGE `config_decoder/refiner.yaml`: VQ-VAE 4+4 layers
    /// width 256, diffusion 12 DiT blocks width 512, decoder 4 layers width 256, GRU 2×512).
    pub fn paper() -> Self {
        let vq = VqVaeConfig {
            encoder: stack(256, 4, 4),
            decoder: stack(256, 4, 4),
            n_codebooks: 8,
            codebook_size: 64,
            cvq: true,
        };
        let diff = DiffusionConfig {
            width: 512,
            heads: 8,
            blocks: 12,
            mlp_ratio: 4,
            time_dim: 256,
            cond_joints: 22,
        };
        SageConfig {
            name: "paper".into(),
            window: 20,
            latent_dim: 384,
            vqvae_upper: vq.clone(),
            vqvae_lower: vq,
            diffusion_upper: diff.clone(),
            diffusion_lower: diff,
            decoder: DecoderConfig {
                stack: stack(256, 4, 4),
                cond_dim: 384,
                cond_joints: 22,
            },
            refiner: RefinerConfig {
                hidden: 512,
                layers: 2,
            },
            sampler: SamplerConfig {
                train_steps: 1000,
                ddim_steps: 5,
                init_noise: 0.01,
            },
            canonicalization: Canonicalization::World,
            latent_scale: unit_scale(),
            stratified: true,
            disentangled: true,
        }
    }

    /// A smaller model for the CPU: diffusion and decoder width `w`, `blocks` DiT blocks,
    /// `dec_layers` decoder layers, latent `latent`, refiner hidden `hidden`, `steps` DDIM steps.
    pub fn small(
        name: &str,
        w: usize,
        blocks: usize,
        dec_layers: usize,
        latent: usize,
        hidden: usize,
        steps: usize,
    ) -> Self {
        let heads = (w / 64).max(1);
        let vq = VqVaeConfig {
            encoder: stack(w, heads, 2),
            decoder: stack(w, heads, 2),
            n_codebooks: 8,
            codebook_size: 64,
            cvq: false,
        };
        let diff = DiffusionConfig {
            width: w,
            heads,
            blocks,
            mlp_ratio: 4,
            time_dim: w.min(256),
            cond_joints: 22,
        };
        SageConfig {
            name: name.into(),
            window: 20,
            latent_dim: latent,
            vqvae_upper: vq.clone(),
            vqvae_lower: vq,
            diffusion_upper: diff.clone(),
            diffusion_lower: diff,
            decoder: DecoderConfig {
                stack: stack(w, heads, dec_layers),
                cond_dim: latent,
                cond_joints: 22,
            },
            refiner: RefinerConfig { hidden, layers: 2 },
            sampler: SamplerConfig {
                train_steps: 1000,
                ddim_steps: steps,
                init_noise: 0.01,
            },
            canonicalization: Canonicalization::World,
            latent_scale: unit_scale(),
            stratified: true,
            disentangled: true,
        }
    }

    /// Number of latents the decoder takes (2 disentangled, 1 not).
    pub fn n_latents(&self) -> usize {
        if self.disentangled { 2 } else { 1 }
    }

    /// A preset by name (see [`PRESETS`]).
    pub fn preset(name: &str) -> Option<Self> {
        Some(match name {
            "paper" => Self::paper(),
            // The CPU presets default to head-relative, yaw-aligned input: exactly invariant to
            // where the player stands and faces, and the best of the three on our data
            // (docs/training.md, "Input canonicalisation"); `paper` keeps the paper's world frame.
            "cpu-256" => Self::small("cpu-256", 256, 4, 2, 192, 256, 5).vr_input(),
            "cpu-128" => Self::small("cpu-128", 128, 3, 2, 128, 256, 5).vr_input(),
            "cpu-64" => Self::small("cpu-64", 64, 2, 1, 96, 128, 5).vr_input(),
            "tiny" => Self::small("tiny", 32, 1, 1, 32, 32, 3),
            _ => return None,
        })
    }

    fn vr_input(mut self) -> Self {
        self.canonicalization = Canonicalization::HeadRelativeYaw;
        self
    }

    /// Checks the sizes fit together.
    pub fn validate(&self) -> Result<(), String> {
        let mut errs = Vec::new();
        if self.window < 2 || !self.window.is_multiple_of(2) {
            errs.push(format!(
                "window {} must be even and ≥ 2 (the VQ-VAE halves it)",
                self.window
            ));
        }
        for (n, v) in [
            ("vqvae_upper", &self.vqvae_upper),
            ("vqvae_lower", &self.vqvae_lower),
        ] {
            if !self.latent_dim.is_multiple_of(v.n_codebooks) {
                errs.push(format!(
                    "{n}: latent_dim {} not divisible by {} codebooks",
                    self.latent_dim, v.n_codebooks
                ));
            }
            for s in [&v.encoder, &v.decoder] {
                if !s.width.is_multiple_of(s.heads) {
                    errs.push(format!(
                        "{n}: width {} not divisible by {} heads",
                        s.width, s.heads
                    ));
                }
            }
            if v.encoder.width != v.decoder.width {
                errs.push(format!("{n}: encoder and decoder widths differ"));
            }
        }
        for (n, d) in [
            ("diffusion_upper", &self.diffusion_upper),
            ("diffusion_lower", &self.diffusion_lower),
        ] {
            if !d.width.is_multiple_of(d.heads) {
                errs.push(format!(
                    "{n}: width {} not divisible by {} heads",
                    d.width, d.heads
                ));
            }
            if !d.time_dim.is_multiple_of(2) {
                errs.push(format!("{n}: time_dim must be even"));
            }
        }
        if !self
            .decoder
            .stack
            .width
            .is_multiple_of(self.decoder.stack.heads)
        {
            errs.push("decoder: width not divisible by heads".into());
        }
        if self.sampler.ddim_steps < 2 || self.sampler.ddim_steps > self.sampler.train_steps {
            // With "leading" spacing one step is t = 0 alone, whose x0-prediction update returns
            // its input: the model would never be used.
            errs.push("sampler: ddim_steps must be in 2..=train_steps (a single leading-spaced step is t = 0, which ignores the model)".into());
        }
        if errs.is_empty() {
            Ok(())
        } else {
            Err(errs.join("; "))
        }
    }
}
