//! Weight files: safetensors with the [`SageConfig`] inside, checked name by name on load, and
//! the rename table for checkpoints exported from the official PyTorch code.
//!
//! **Layout.** One tensor per parameter, named `<module>.<path>` with modules `vqvae_upper`,
//! `vqvae_lower`, `diffusion_upper`, `diffusion_lower`, `decoder`, `refiner` (the sections of the
//! official state-dict listing). The metadata key `sage_config` holds the config as JSON and
//! `format` is `sage-weights/1`.
//!
//! **Official names → ours** ([`official_to_ours`]), for a checkpoint whose state dicts were
//! exported to safetensors with the module name as prefix:
//!
//! | official | ours | why |
//! |---|---|---|
//! | `diffusion_{upper,lower}.denoiser_upper.*` | `diffusion_{upper,lower}.denoiser.*` | the official code names both denoisers `denoiser_upper` |
//! | `refiner.refine_net.{weight,bias}_{ih,hh}_l{k}` | `refiner.refine_net.l{k}.{weight,bias}_{ih,hh}_l0` | candle's GRU is one layer; layers are stacked |
//! | `*.pos.0.pe` | — (dropped) | positional encodings are computed, not stored |
//! | everything else | unchanged | |
//!
//! Names are not all: the official denoisers feed `down_dim` with `[condition | latent]`, ours
//! with `[latent | condition]`, so an official checkpoint converted by names alone loads without
//! a complaint and samples wrong latents. [`crate::official::convert`] (`sage convert-official`)
//! also moves those columns; verified against the official code's outputs at every stage
//! (`tests/official.rs`).

use crate::config::SageConfig;
use crate::model::SageModel;
use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use candle_nn::var_builder::SimpleBackend;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::{Arc, Mutex};

/// The `format` metadata value.
pub const FORMAT: &str = "sage-weights/1";

/// Why a weight file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// Cannot read the file.
    #[error("{0}: cannot read: {1}")]
    Io(String, std::io::Error),
    /// Not safetensors, or cut short.
    #[error("{0}: not a valid safetensors file (truncated or corrupt?): {1}")]
    Format(String, String),
    /// No or bad config inside.
    #[error("{0}: {1}")]
    Config(String, String),
    /// Names or shapes do not match the config.
    #[error("{file}: the weights do not match the `{preset}` config:\n{problems}")]
    Mismatch {
        /// File.
        file: String,
        /// Config name.
        preset: String,
        /// One line per problem.
        problems: String,
    },
    /// candle failed building the model.
    #[error("{0}: {1}")]
    Candle(String, candle_core::Error),
}

/// Records requested names and shapes without allocating (every tensor is a broadcast zero).
type Recorded = Arc<Mutex<Vec<(String, Vec<usize>)>>>;

struct ShapeRecorder(Recorded);

impl SimpleBackend for ShapeRecorder {
    fn get(
        &self,
        s: candle_core::Shape,
        name: &str,
        _: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        self.0
            .lock()
            .expect("recorder lock")
            .push((name.to_string(), s.dims().to_vec()));
        Tensor::zeros((), dtype, dev)?.broadcast_as(s)
    }
    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("unchecked get of {name}")
    }
    fn contains_tensor(&self, _: &str) -> bool {
        true
    }
}

/// Every parameter name and shape a config expects, sorted by name.
pub fn expected_tensors(cfg: &SageConfig) -> candle_core::Result<BTreeMap<String, Vec<usize>>> {
    let names = Arc::new(Mutex::new(Vec::new()));
    let vb = VarBuilder::from_backend(
        Box::new(ShapeRecorder(names.clone())),
        DType::F32,
        Device::Cpu,
    );
    // Build the networks only to record what they ask for (no per-step precompute).
    SageModel::new_unprepared(cfg, vb)?;
    let v = names.lock().expect("recorder lock");
    Ok(v.iter().cloned().collect())
}

/// Maps an official checkpoint name (prefixed by its module) to ours; `None` for buffers we
/// compute instead of storing.
pub fn official_to_ours(name: &str) -> Option<String> {
    if name.ends_with(".pos.0.pe") {
        return None;
    }
    let n = name.replace(".denoiser_upper.", ".denoiser.");
    if let Some(rest) = n.strip_prefix("refiner.refine_net.") {
        for kind in ["weight_ih", "weight_hh", "bias_ih", "bias_hh"] {
            if let Some(k) = rest.strip_prefix(&format!("{kind}_l")) {
                return Some(format!("refiner.refine_net.l{k}.{kind}_l0"));
            }
        }
    }
    Some(n)
}

/// Saves weights (`tensors`: name → tensor) and the config. The [`Provenance`] of a file
/// already at `path` is kept.
pub fn save(
    path: impl AsRef<Path>,
    cfg: &SageConfig,
    tensors: &HashMap<String, Tensor>,
) -> candle_core::Result<()> {
    let json = serde_json::to_string(cfg).map_err(candle_core::Error::msg)?;
    save_with(path.as_ref(), "sage_config", json, tensors)
}

fn save_with(
    path: &Path,
    key: &str,
    json: String,
    tensors: &HashMap<String, Tensor>,
) -> candle_core::Result<()> {
    let mut meta = HashMap::new();
    // weights trained further from a labelled file keep its provenance (a model continued from
    // one trained on non-commercial data is still under that licence)
    if let Ok(old) = std::fs::read(path)
        && let Ok(p) = provenance(&old, "")
    {
        for (k, v) in PROVENANCE_KEYS
            .iter()
            .zip([p.license, p.attribution, p.training_data])
        {
            if let Some(v) = v {
                meta.insert(k.to_string(), v);
            }
        }
    }
    meta.insert("format".to_string(), FORMAT.to_string());
    meta.insert(key.to_string(), json);
    let tmp = path.with_extension("safetensors.tmp");
    let mut sorted: Vec<(&String, &Tensor)> = tensors.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(b.0));
    safetensors::serialize_to_file(sorted, Some(meta), &tmp).map_err(candle_core::Error::wrap)?;
    std::fs::rename(&tmp, path).map_err(candle_core::Error::wrap)
}

/// The metadata keys of a weight file's [`Provenance`], the only ones [`relabel`] writes.
pub const PROVENANCE_KEYS: [&str; 3] = ["license", "attribution", "training_data"];

/// Where a weight file comes from and on what terms: the metadata keys `license` (an SPDX
/// identifier, e.g. `CC-BY-NC-4.0`), `attribution` (the notice the licence asks for) and
/// `training_data`. A file without them is the project's own (MIT OR Apache-2.0, trained on
/// CMU motion, or whatever its maker says): `sage weights label` writes them, for a model
/// trained on data under other terms; `sage train` does not, but keeps those of the file it
/// overwrites ([`save`]: training a labelled model further keeps its label).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Provenance {
    /// The `license` key.
    pub license: Option<String>,
    /// The `attribution` key.
    pub attribution: Option<String>,
    /// The `training_data` key.
    pub training_data: Option<String>,
}

impl Provenance {
    /// Whether the licence forbids commercial use (a Creative Commons `NC` licence).
    pub fn non_commercial(&self) -> bool {
        self.license.as_deref().is_some_and(|l| {
            l.to_ascii_uppercase()
                .split(|c: char| !c.is_ascii_alphanumeric())
                .any(|w| w == "NC")
        })
    }

    /// One line for a log, `None` when the file states nothing.
    pub fn summary(&self) -> Option<String> {
        let parts: Vec<String> = [
            self.license.as_ref().map(|l| format!("licence {l}")),
            self.training_data
                .as_ref()
                .map(|t| format!("trained on {t}")),
            self.attribution.clone(),
        ]
        .into_iter()
        .flatten()
        .collect();
        (!parts.is_empty()).then(|| parts.join("; "))
    }
}

/// Reads a weight file's [`Provenance`] (the metadata only; the tensors are not checked).
pub fn provenance(bytes: &[u8], file: &str) -> Result<Provenance, LoadError> {
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| LoadError::Format(file.into(), e.to_string()))?;
    let m = meta.metadata().clone().unwrap_or_default();
    Ok(Provenance {
        license: m.get("license").cloned(),
        attribution: m.get("attribution").cloned(),
        training_data: m.get("training_data").cloned(),
    })
}

/// A copy of the weight file `bytes` with provenance metadata set (`(key, value)`, keys from
/// [`PROVENANCE_KEYS`]; an empty value removes the key). Every tensor is copied byte for byte;
/// the other metadata (format, config) is kept. The file must be one of ours.
pub fn relabel(bytes: &[u8], file: &str, set: &[(&str, &str)]) -> Result<Vec<u8>, LoadError> {
    weight_kind(bytes, file)?;
    let st = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| LoadError::Format(file.into(), e.to_string()))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| LoadError::Format(file.into(), e.to_string()))?;
    let mut m = meta.metadata().clone().unwrap_or_default();
    for (k, v) in set {
        if !PROVENANCE_KEYS.contains(k) {
            return Err(LoadError::Config(
                file.into(),
                format!(
                    "`{k}` is not a provenance key (one of {})",
                    PROVENANCE_KEYS.join(", ")
                ),
            ));
        }
        if v.is_empty() {
            m.remove(*k);
        } else {
            m.insert(k.to_string(), v.to_string());
        }
    }
    let mut tensors = st.tensors();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    safetensors::serialize(tensors, Some(m))
        .map_err(|e| LoadError::Format(file.into(), e.to_string()))
}

/// The metadata key holding a regression baseline's config (instead of `sage_config`).
pub const REGRESSION_KEY: &str = "regression_config";

/// What a weight file holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightKind {
    /// A SAGE model (`sage_config`).
    Sage,
    /// The regression baseline (`regression_config`, [`crate::baseline`]).
    Regression,
}

/// Tells a SAGE weight file from a regression-baseline one by its metadata.
pub fn weight_kind(bytes: &[u8], file: &str) -> Result<WeightKind, LoadError> {
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| LoadError::Format(file.into(), e.to_string()))?;
    let m = meta.metadata().clone().unwrap_or_default();
    if m.contains_key("sage_config") {
        Ok(WeightKind::Sage)
    } else if m.contains_key(REGRESSION_KEY) {
        Ok(WeightKind::Regression)
    } else {
        Err(LoadError::Config(
            file.into(),
            "neither `sage_config` nor `regression_config` in the metadata: not a sage weight file"
                .into(),
        ))
    }
}

/// Saves the regression baseline's weights and config (keeping the [`Provenance`] of a file
/// already at `path`, as [`save`] does).
pub fn save_regression(
    path: impl AsRef<Path>,
    cfg: &crate::baseline::RegressionConfig,
    tensors: &HashMap<String, Tensor>,
) -> candle_core::Result<()> {
    let json = serde_json::to_string(cfg).map_err(candle_core::Error::msg)?;
    save_with(path.as_ref(), REGRESSION_KEY, json, tensors)
}

/// Loads a regression-baseline weight file (every tensor the config needs must be there).
pub fn load_regression(bytes: &[u8], file: &str) -> Result<crate::baseline::Regressor, LoadError> {
    let (cfg, t) = regression_parts(bytes, file)?;
    let vb = VarBuilder::from_tensors(t, DType::F32, &Device::Cpu);
    crate::baseline::Regressor::new(&cfg, vb).map_err(|e| LoadError::Candle(file.into(), e))
}

/// [`load_regression`] into the baseline's inference engine (what `sage eval`, `sage bench` and
/// `sage compare` run).
pub fn load_regression_engine(
    bytes: &[u8],
    file: &str,
) -> Result<crate::fast::FastRegressor, LoadError> {
    let (cfg, t) = regression_parts(bytes, file)?;
    // build the candle module first: it checks every tensor's shape
    let vb = VarBuilder::from_tensors(t.clone(), DType::F32, &Device::Cpu);
    crate::baseline::Regressor::new(&cfg, vb).map_err(|e| LoadError::Candle(file.into(), e))?;
    crate::fast::FastRegressor::new(&cfg, &t).map_err(|e| LoadError::Candle(file.into(), e))
}

fn regression_parts(
    bytes: &[u8],
    file: &str,
) -> Result<(crate::baseline::RegressionConfig, HashMap<String, Tensor>), LoadError> {
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| LoadError::Format(file.into(), e.to_string()))?;
    let m = meta.metadata().clone().unwrap_or_default();
    let json = m.get(REGRESSION_KEY).ok_or_else(|| {
        LoadError::Config(file.into(), "no `regression_config` in the metadata".into())
    })?;
    let cfg: crate::baseline::RegressionConfig = serde_json::from_str(json)
        .map_err(|e| LoadError::Config(file.into(), format!("bad `regression_config`: {e}")))?;
    cfg.validate()
        .map_err(|e| LoadError::Config(file.into(), format!("invalid config: {e}")))?;
    let t = candle_core::safetensors::load_buffer(bytes, &Device::Cpu)
        .map_err(|e| LoadError::Candle(file.into(), e))?;
    Ok((cfg, t))
}

/// The values of every variable of a `VarMap`.
pub fn varmap_tensors(varmap: &candle_nn::VarMap) -> HashMap<String, Tensor> {
    varmap
        .data()
        .lock()
        .expect("varmap lock")
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect()
}

/// Parameter count of the networks used at inference (everything but the VQ-VAEs).
pub fn inference_parameters(cfg: &SageConfig) -> candle_core::Result<usize> {
    Ok(expected_tensors(cfg)?
        .iter()
        .filter(|(k, _)| !k.starts_with("vqvae_"))
        .map(|(_, s)| s.iter().product::<usize>())
        .sum())
}

/// Reads the config of a weight file without building the model.
pub fn read_config(bytes: &[u8], file: &str) -> Result<SageConfig, LoadError> {
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| LoadError::Format(file.into(), e.to_string()))?;
    let m = meta.metadata().as_ref().ok_or_else(|| {
        LoadError::Config(file.into(), "no metadata: not a sage weight file".into())
    })?;
    let json = m.get("sage_config").ok_or_else(|| {
        LoadError::Config(
            file.into(),
            "no `sage_config` in the metadata: not a sage weight file".into(),
        )
    })?;
    let cfg: SageConfig = serde_json::from_str(json)
        .map_err(|e| LoadError::Config(file.into(), format!("bad `sage_config`: {e}")))?;
    cfg.validate()
        .map_err(|e| LoadError::Config(file.into(), format!("invalid config: {e}")))?;
    Ok(cfg)
}

/// Checks names and shapes of the tensors in `bytes` against `cfg`.
pub fn check(bytes: &[u8], cfg: &SageConfig, file: &str) -> Result<(), LoadError> {
    let st = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| LoadError::Format(file.into(), e.to_string()))?;
    let expected = expected_tensors(cfg).map_err(|e| LoadError::Candle(file.into(), e))?;
    let have: BTreeMap<String, Vec<usize>> = st
        .tensors()
        .into_iter()
        .map(|(k, v)| (k, v.shape().to_vec()))
        .collect();
    let mut problems = Vec::new();
    for (k, s) in &expected {
        match have.get(k) {
            None => problems.push(format!("  missing   {k} {s:?}")),
            Some(h) if h != s => problems.push(format!(
                "  shape     {k}: file has {h:?}, config needs {s:?}"
            )),
            _ => {}
        }
    }
    for (k, s) in &have {
        if !expected.contains_key(k) {
            problems.push(format!("  unexpected {k} {s:?}"));
        }
    }
    for (k, v) in st.tensors() {
        if v.dtype() != safetensors::Dtype::F32 && expected.contains_key(&k) {
            problems.push(format!("  dtype     {k}: {:?}, expected F32", v.dtype()));
        }
    }
    if problems.is_empty() {
        Ok(())
    } else {
        let n = problems.len();
        if n > 40 {
            problems.truncate(40);
            problems.push(format!("  ... and {} more", n - 40));
        }
        Err(LoadError::Mismatch {
            file: file.into(),
            preset: cfg.name.clone(),
            problems: problems.join("\n"),
        })
    }
}

/// Reads a weight file: its config and every tensor, checked against the config.
pub fn load_tensors(
    path: impl AsRef<Path>,
    device: &Device,
) -> Result<(SageConfig, HashMap<String, Tensor>), LoadError> {
    let path = path.as_ref();
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| LoadError::Io(file.clone(), e))?;
    tensors_from_bytes(&bytes, &file, device)
}

/// [`load_tensors`] from bytes; `file` names the source in errors.
pub fn tensors_from_bytes(
    bytes: &[u8],
    file: &str,
    device: &Device,
) -> Result<(SageConfig, HashMap<String, Tensor>), LoadError> {
    let cfg = read_config(bytes, file)?;
    check(bytes, &cfg, file)?;
    let t = candle_core::safetensors::load_buffer(bytes, device)
        .map_err(|e| LoadError::Candle(file.into(), e))?;
    Ok((cfg, t))
}

/// Loads a weight file as candle modules (for training, and as the reference path).
pub fn load(path: impl AsRef<Path>, device: &Device) -> Result<SageModel, LoadError> {
    let path = path.as_ref();
    let (cfg, t) = load_tensors(path, device)?;
    let vb = VarBuilder::from_tensors(t, DType::F32, device);
    SageModel::new(&cfg, vb).map_err(|e| LoadError::Candle(path.display().to_string(), e))
}

/// Loads weights from bytes into the inference engine; `file` names the source in errors.
pub fn load_engine_from_bytes(
    bytes: &[u8],
    file: &str,
) -> Result<crate::fast::FastModel, LoadError> {
    let (cfg, t) = tensors_from_bytes(bytes, file, &Device::Cpu)?;
    crate::fast::FastModel::new(&cfg, &t).map_err(|e| LoadError::Candle(file.into(), e))
}

/// Loads a weight file into the inference engine.
pub fn load_engine(path: impl AsRef<Path>) -> Result<crate::fast::FastModel, LoadError> {
    let path = path.as_ref();
    let (cfg, t) = load_tensors(path, &Device::Cpu)?;
    crate::fast::FastModel::new(&cfg, &t)
        .map_err(|e| LoadError::Candle(path.display().to_string(), e))
}
