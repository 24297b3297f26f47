//! Diagnostic: latent scale of the trained VQ-VAEs and the diffusion loss against predicting 0.
use candle_core::{DType, Device, Tensor};
use sage_model::train::data::WindowSampler;
use sage_model::train::stages::{Stage, stage_loss};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (cfg, t) = sage_model::io::load_tensors(&args[1], &Device::Cpu)?;
    let model = sage_model::SageModel::new(
        &cfg,
        candle_nn::VarBuilder::from_tensors(t, DType::F32, &Device::Cpu),
    )?;
    let d = sage_motion::dataset::Dataset::load("data/cmu.sagedata")?;
    let m = sage_motion::dataset::SplitManifest::from_path("data/split.toml")
        .map_err(anyhow::Error::msg)?;
    let clips: Vec<_> = m
        .select(&d, Some(sage_motion::dataset::Split::Test))
        .into_iter()
        .cloned()
        .collect();
    let s = WindowSampler::new(
        clips,
        cfg.window,
        sage_motion::dataset::Augment::off(),
        cfg.canonicalization,
    );
    let b = s.batch(256, 1, &Device::Cpu)?;
    for vq in std::iter::once(&model.vqvae_upper).chain(model.vqvae_lower.as_ref()) {
        let part = vq.part();
        let idx = Tensor::from_vec(
            part.joints().iter().map(|&j| j as u32).collect::<Vec<_>>(),
            part.joints().len(),
            &Device::Cpu,
        )?;
        let rot = b.rot6d.index_select(&idx, 2)?;
        let z = vq.encode(&rot, &b.sparse, false)?;
        let q = vq.quantize(&z)?;
        let rms = q.z_q.sqr()?.mean_all()?.sqrt()?.to_scalar::<f32>()?;
        let idxs: Vec<u32> = q.indices.flatten_all()?.to_vec1()?;
        let mut used = std::collections::BTreeSet::new();
        for (k, i) in idxs.iter().enumerate() {
            used.insert((k % 8, *i));
        }
        println!(
            "{part:?}: latent rms {rms:.4}; codes used {} of {}",
            used.len(),
            8 * 64
        );
        let zero = q.z_q.zeros_like()?;
        let trivial = sage_model::train::loss::smooth_l1(&zero, &q.z_q)?.to_scalar::<f32>()?;
        println!("  smooth-L1 of predicting zero: {trivial:.6}");
    }
    for st in [Stage::DiffusionUpper, Stage::DiffusionLower, Stage::Decoder] {
        let (_, terms) = stage_loss(&model, st, &b, 7)?;
        println!("{st:?} on test windows: {terms:?}");
    }
    Ok(())
}
