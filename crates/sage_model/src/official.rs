//! Converting a checkpoint of the official SAGE PyTorch code into a weight file of ours
//! (`sage convert-official`).
//!
//! The input is the official modules' `state_dict()`s in one safetensors file, each name
//! prefixed by its module (`vqvae_upper`, `vqvae_lower`, `diffusion_upper`, `diffusion_lower`,
//! `decoder`, `refiner`); the README shows the three lines of Python that export it from the
//! official `.pt` files. Conversion is by name **and** by tensor:
//!
//! * names through [`crate::io::official_to_ours`] (`denoiser_upper` → `denoiser`, the GRU's
//!   layers stacked, the stored positional encodings dropped);
//! * **`down_dim`'s input order.** The official denoisers compute `down_dim(cat(condition,
//!   latent))`; ours reads `[latent | condition]`. So the columns of
//!   `diffusion_{upper,lower}.denoiser.down_dim.weight` (`W × (W + L)`: the condition's `W`
//!   first) are moved, the latent's `L` in front; the bias is unchanged. Verified against the
//!   official code's own outputs at every stage (`tests/official.rs` on the `official-tiny`
//!   fixture: ≤ 1e-6; converted by names alone, the upper latent is off by 0.25);
//! * every tensor the config needs must be there with its shape, and every official tensor must
//!   have a place: what cannot be mapped is refused, listed name by name.

use crate::SageConfig;
use candle_core::{D, Tensor};
use std::collections::{BTreeMap, HashMap};

/// Why an official checkpoint cannot be converted.
#[derive(Debug, thiserror::Error)]
pub enum ConvertError {
    /// Names or shapes that do not fit the config, one line each.
    #[error("the official checkpoint does not fit the `{preset}` config:\n{problems}")]
    Mismatch {
        /// The config's name.
        preset: String,
        /// One line per problem.
        problems: String,
    },
    /// candle failed on a tensor.
    #[error("{0}")]
    Candle(#[from] candle_core::Error),
}

/// What a conversion did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ConvertReport {
    /// Tensors written.
    pub converted: usize,
    /// Official tensors dropped (computed buffers), by official name.
    pub dropped: Vec<String>,
    /// Tensors whose columns were reordered (ours names).
    pub reordered: Vec<String>,
}

/// Whether a tensor of ours is a denoiser's `down_dim` weight (its columns are reordered).
pub fn is_down_dim(ours: &str) -> bool {
    ours.starts_with("diffusion_") && ours.ends_with(".denoiser.down_dim.weight")
}

/// `down_dim.weight` `(W, W + L)` with official columns `[cond (W) | latent (L)]` → ours
/// `[latent | cond]`.
pub fn reorder_down_dim(w: &Tensor, width: usize) -> candle_core::Result<Tensor> {
    let cols = w.dim(D::Minus1)?;
    if cols <= width {
        candle_core::bail!("down_dim has {cols} input columns, not more than the width {width}");
    }
    let cond = w.narrow(1, 0, width)?;
    let latent = w.narrow(1, width, cols - width)?;
    Tensor::cat(&[&latent, &cond], 1)?.contiguous()
}

/// Converts official tensors (module-prefixed names) to ours for `cfg`. With `reorder` false the
/// `down_dim` columns are left as they are: only for showing what the reorder fixes.
pub fn convert(
    official: &HashMap<String, Tensor>,
    cfg: &SageConfig,
    reorder: bool,
) -> Result<(HashMap<String, Tensor>, ConvertReport), ConvertError> {
    let expected = crate::io::expected_tensors(cfg)?;
    let mut out = HashMap::new();
    let mut report = ConvertReport::default();
    let mut problems = Vec::new();
    let mut names: Vec<&String> = official.keys().collect();
    names.sort();
    let mut source: BTreeMap<String, String> = BTreeMap::new();
    for name in names {
        let t = &official[name];
        let Some(ours) = crate::io::official_to_ours(name) else {
            report.dropped.push(name.clone());
            continue;
        };
        let Some(want) = expected.get(&ours) else {
            problems.push(format!(
                "  `{name}` {:?}: no tensor `{ours}` in the config",
                t.dims()
            ));
            continue;
        };
        if let Some(prev) = source.insert(ours.clone(), name.clone()) {
            problems.push(format!("  `{name}` and `{prev}` both map to `{ours}`"));
            continue;
        }
        if t.dims() != want.as_slice() {
            problems.push(format!(
                "  `{name}` is {:?}, the config wants {want:?} for `{ours}`",
                t.dims()
            ));
            continue;
        }
        let t = if reorder && is_down_dim(&ours) {
            let width = if ours.starts_with("diffusion_upper") {
                cfg.diffusion_upper.width
            } else {
                cfg.diffusion_lower.width
            };
            report.reordered.push(ours.clone());
            reorder_down_dim(t, width)?
        } else {
            t.clone()
        };
        out.insert(ours, t);
    }
    for (k, s) in &expected {
        if !out.contains_key(k) && !source.contains_key(k) {
            problems.push(format!("  missing `{k}` {s:?}"));
        }
    }
    if !problems.is_empty() {
        let n = problems.len();
        if n > 40 {
            problems.truncate(40);
            problems.push(format!("  ... and {} more", n - 40));
        }
        return Err(ConvertError::Mismatch {
            preset: cfg.name.clone(),
            problems: problems.join("\n"),
        });
    }
    report.converted = out.len();
    Ok((out, report))
}
