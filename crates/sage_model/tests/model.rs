//! Shapes, names, weight files, sampling and the streaming / batched estimator.
#![allow(clippy::needless_range_loop)]

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use sage_model::FastModel;
use sage_model::config::Canonicalization;
use sage_model::config::{PRESETS, SageConfig};
use sage_model::estimator::{
    Estimator, StreamState, estimate_clip, estimate_clip_reference, step_batch,
};
use sage_model::fast::Workspace;
use sage_model::io::{
    LoadError, expected_tensors, load, load_engine, official_to_ours, save, varmap_tensors,
};
use sage_model::model::SageModel;
use sage_motion::features::{FEATURE_DIM, SparseFeatures};
use std::collections::BTreeMap;
use std::sync::Arc;

fn tiny() -> (SageModel, candle_nn::VarMap) {
    SageModel::random(&SageConfig::preset("tiny").unwrap(), 7, &Device::Cpu).unwrap()
}

fn engine(m: &SageModel, vm: &candle_nn::VarMap) -> FastModel {
    FastModel::new(&m.config, &varmap_tensors(vm)).unwrap()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
}

mod common;
use common::features;

#[test]
fn every_preset_builds_and_every_module_has_the_right_shapes() {
    for name in PRESETS {
        let cfg = SageConfig::preset(name).unwrap();
        cfg.validate().unwrap();
        // zero weights: shapes only (the paper preset is 137 M parameters)
        let m = SageModel::new(&cfg, VarBuilder::zeros(DType::F32, &Device::Cpu)).unwrap();
        let b = 2;
        let (t, l) = (cfg.window, cfg.latent_dim);
        let sparse = Tensor::zeros((b, t, 3, 18), DType::F32, &Device::Cpu).unwrap();
        for (vq, j) in [(&m.vqvae_upper, 14), (m.vqvae_lower.as_ref().unwrap(), 9)] {
            let rot = Tensor::zeros((b, t, j, 6), DType::F32, &Device::Cpu).unwrap();
            let z = vq.encode(&rot, &sparse, false).unwrap();
            assert_eq!(z.dims(), &[b, t / 2, l], "{name} encoder");
            let q = vq.quantize(&z).unwrap();
            assert_eq!(q.indices.dims(), &[b, t / 2, 8]);
            assert_eq!(
                vq.decode(&q.z_q, false).unwrap().dims(),
                &[b, t, j, 6],
                "{name} vq decoder"
            );
        }
        let noise = Tensor::zeros((b, t / 2, l), DType::F32, &Device::Cpu).unwrap();
        let cu = m.diffusion_upper.condition(&sparse).unwrap();
        let up = m.diffusion_upper.sample(&noise, None, &cu).unwrap();
        assert_eq!(up.dims(), &[b, t / 2, l]);
        let dl = m.diffusion_lower.as_ref().unwrap();
        let cl = dl.condition(&sparse).unwrap();
        let lo = dl.sample(&noise, Some(&up), &cl).unwrap();
        assert_eq!(lo.dims(), &[b, t / 2, l]);
        assert!(
            dl.sample(&noise, None, &cl).is_err(),
            "lower needs the upper latent"
        );
        let y = m.decoder.forward(&up, Some(&lo), &sparse, false).unwrap();
        assert_eq!(y.dims(), &[b, t, 132], "{name} decoder");
        assert_eq!(
            m.decoder
                .forward_last(&up, Some(&lo), &sparse)
                .unwrap()
                .dims(),
            &[b, 132]
        );
        let r = m.refiner.forward_seq(&y).unwrap();
        assert_eq!(r.dims(), &[b, t, 132]);
        // the whole-sequence GRU gives candle-nn's frame-by-frame values
        let stepwise = m.refiner.forward_seq_stepwise(&y).unwrap();
        let d = (&r - &stepwise)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-4, "{name}: refiner paths differ by {d}");
    }
}

#[test]
fn paper_preset_matches_the_official_state_dict() {
    let text = include_str!("fixtures/official-state-dict.txt");
    let mut official: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    let mut module = String::new();
    for line in text.lines() {
        if let Some(m) = line.strip_prefix("## ") {
            module = m.split_whitespace().next().unwrap().to_string();
            continue;
        }
        let Some((k, shape)) = line.split_once('\t') else {
            continue;
        };
        let dims: Vec<usize> = shape
            .trim_matches(|c| c == '(' || c == ')')
            .split(',')
            .filter_map(|d| d.trim().parse().ok())
            .collect();
        official.insert(format!("{module}.{k}"), dims);
    }
    assert!(
        official.len() > 600,
        "parsed {} official tensors",
        official.len()
    );
    let ours = expected_tensors(&SageConfig::paper()).unwrap();
    let mut mapped = BTreeMap::new();
    let mut dropped = 0;
    for (k, s) in &official {
        match official_to_ours(k) {
            Some(n) => {
                assert!(
                    mapped.insert(n.clone(), s.clone()).is_none(),
                    "two official names map to {n}"
                );
            }
            None => dropped += 1,
        }
    }
    assert_eq!(
        dropped, 5,
        "positional-encoding buffers: encoder + decoder of each VQ-VAE, and the decoder"
    );
    let missing: Vec<_> = ours.keys().filter(|k| !mapped.contains_key(*k)).collect();
    let extra: Vec<_> = mapped.keys().filter(|k| !ours.contains_key(*k)).collect();
    assert!(missing.is_empty(), "ours but not official: {missing:?}");
    assert!(extra.is_empty(), "official but not ours: {extra:?}");
    for (k, s) in &ours {
        assert_eq!(&mapped[k], s, "shape of {k}");
    }
    // parameter count as stated in the design notes: ≈137.3 M in all
    let total: usize = ours
        .iter()
        .filter(|(k, _)| !k.ends_with("embed_prob"))
        .map(|(_, s)| s.iter().product::<usize>())
        .sum();
    assert!((137_000_000..137_600_000).contains(&total), "{total}");
}

#[test]
fn save_load_round_trip_and_bad_files() {
    let (m, vm) = tiny();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("w.safetensors");
    save(&p, &m.config, &varmap_tensors(&vm)).unwrap();
    let back = load(&p, &Device::Cpu).unwrap();
    assert_eq!(back.config, m.config);
    let f = features(25);
    let a = estimate_clip_reference(&m, &f, 3, 8, true).unwrap();
    let b = estimate_clip_reference(&back, &f, 3, 8, true).unwrap();
    assert_eq!(
        a, b,
        "a loaded model computes exactly what the saved one did"
    );
    let e = load_engine(&p).unwrap();
    assert_eq!(
        estimate_clip(&e, &f, 3, 8, true).unwrap(),
        estimate_clip(&engine(&m, &vm), &f, 3, 8, true).unwrap()
    );

    // truncated
    let bytes = std::fs::read(&p).unwrap();
    let cut = dir.path().join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() - 100]).unwrap();
    let e = load(&cut, &Device::Cpu).unwrap_err();
    assert!(matches!(e, LoadError::Format(..)), "{e}");
    assert!(e.to_string().contains("truncated"));
    // missing file
    assert!(matches!(
        load(dir.path().join("none"), &Device::Cpu),
        Err(LoadError::Io(..))
    ));
    // weights of another config under this config's name: every problem is listed
    let (other, vm2) =
        SageModel::random(&SageConfig::preset("cpu-64").unwrap(), 1, &Device::Cpu).unwrap();
    let wrong = dir.path().join("wrong.safetensors");
    save(&wrong, &m.config, &varmap_tensors(&vm2)).unwrap();
    let e = load(&wrong, &Device::Cpu).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, LoadError::Mismatch { .. }), "{msg}");
    assert!(msg.contains("shape") && msg.contains("decoder."), "{msg}");
    drop(other);
    // a missing tensor is named
    let mut t = varmap_tensors(&vm);
    t.remove("refiner.linear.bias");
    let miss = dir.path().join("miss.safetensors");
    save(&miss, &m.config, &t).unwrap();
    let msg = load(&miss, &Device::Cpu).unwrap_err().to_string();
    assert!(
        msg.contains("missing") && msg.contains("refiner.linear.bias"),
        "{msg}"
    );
    // not a sage file
    let plain = dir.path().join("plain.safetensors");
    safetensors::serialize_to_file(Vec::<(&str, &Tensor)>::new(), None, &plain).unwrap();
    assert!(matches!(
        load(&plain, &Device::Cpu),
        Err(LoadError::Config(..))
    ));
}

fn pv_nc(bytes: &[u8]) -> sage_model::io::Provenance {
    sage_model::io::provenance(bytes, "nc").unwrap()
}

/// `sage weights label`: provenance metadata is written and read back, every tensor and the
/// config are kept byte for byte, and only provenance keys are accepted.
#[test]
fn relabel_sets_provenance_and_keeps_the_tensors() {
    use sage_model::io::{Provenance, provenance, relabel};
    let (m, vm) = tiny();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("w.safetensors");
    save(&p, &m.config, &varmap_tensors(&vm)).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    assert_eq!(provenance(&bytes, "w").unwrap(), Provenance::default());
    assert_eq!(Provenance::default().summary(), None);

    let nc = relabel(
        &bytes,
        "w",
        &[
            ("license", "CC-BY-NC-4.0"),
            ("attribution", "Some Dataset by Someone, CC BY-NC 4.0"),
            ("training_data", "CMU + Some Dataset"),
        ],
    )
    .unwrap();
    let pv = provenance(&nc, "nc").unwrap();
    assert_eq!(pv.license.as_deref(), Some("CC-BY-NC-4.0"));
    assert!(pv.non_commercial());
    let line = pv.summary().unwrap();
    assert!(
        line.contains("licence CC-BY-NC-4.0") && line.contains("trained on CMU + Some Dataset"),
        "{line}"
    );
    let a = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let b = safetensors::SafeTensors::deserialize(&nc).unwrap();
    assert_eq!(a.len(), b.len());
    for (name, t) in a.tensors() {
        let u = b.tensor(&name).unwrap();
        assert_eq!(
            (t.dtype(), t.shape(), t.data()),
            (u.dtype(), u.shape(), u.data()),
            "{name}"
        );
    }
    let q = dir.path().join("nc.safetensors");
    std::fs::write(&q, &nc).unwrap();
    assert_eq!(load(&q, &Device::Cpu).unwrap().config, m.config);
    // training further into the labelled file (a save over it) keeps the label
    save(&q, &m.config, &varmap_tensors(&vm)).unwrap();
    assert_eq!(
        provenance(&std::fs::read(&q).unwrap(), "nc").unwrap(),
        pv_nc(&nc)
    );

    // an empty value removes a key; other licences are not non-commercial
    let mit = relabel(
        &nc,
        "nc",
        &[("license", "MIT OR Apache-2.0"), ("attribution", "")],
    )
    .unwrap();
    let pv = provenance(&mit, "mit").unwrap();
    assert!(!pv.non_commercial() && pv.attribution.is_none(), "{pv:?}");
    assert_eq!(pv.training_data.as_deref(), Some("CMU + Some Dataset"));
    // the config cannot be replaced this way, nor can a file that is not ours be labelled
    let e = relabel(&bytes, "w", &[("sage_config", "{}")]).unwrap_err();
    assert!(e.to_string().contains("not a provenance key"), "{e}");
    let plain = safetensors::serialize(Vec::<(&str, &Tensor)>::new(), None).unwrap();
    assert!(matches!(
        relabel(&plain, "plain", &[]),
        Err(LoadError::Config(..))
    ));
}

#[test]
fn engine_equals_the_candle_modules() {
    for (name, canon, scale) in [
        ("tiny", Canonicalization::World, [1.0, 1.0]),
        ("cpu-64", Canonicalization::World, [1.0, 1.0]),
        ("tiny", Canonicalization::HeadRelativeYaw, [0.1, 0.3]),
        // width 320: MLP weights of 1.6 MiB, over 1 MiB, so the engine multiplies them through gemm
        ("wide", Canonicalization::World, [1.0, 1.0]),
    ] {
        let mut cfg = match name {
            "wide" => SageConfig::small("wide", 320, 1, 1, 64, 64, 3),
            _ => SageConfig::preset(name).unwrap(),
        };
        cfg.canonicalization = canon;
        cfg.latent_scale = scale;
        let (m, vm) = SageModel::random(&cfg, 3, &Device::Cpu).unwrap();
        let e = engine(&m, &vm);
        // the wide model: a few frames (its candle reference is slow in a test build)
        let f = features(if name == "wide" { 6 } else { 24 });
        let a = estimate_clip_reference(&m, &f, 5, 7, true).unwrap();
        let b = estimate_clip(&e, &f, 5, 7, true).unwrap();
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            let du = max_diff(&x.unrefined, &y.unrefined);
            let dr = max_diff(&x.rot6d, &y.rot6d);
            assert!(
                du <= 1e-4 && dr <= 1e-4,
                "{name} {canon:?} frame {i}: decoder {du}, refined {dr}"
            );
        }
        // the outputs are not trivially constant
        assert!(b.len() >= 5, "{name}: {} frames", b.len());
        assert!(max_diff(&b[0].unrefined, &b[b.len() - 1].unrefined) > 1e-4);
    }
}

#[test]
fn parallel_diffusion_ablation_drops_the_upper_input_and_engine_still_equals_candle() {
    let mut cfg = SageConfig::preset("tiny").unwrap();
    cfg.stratified = false;
    let names = sage_model::io::expected_tensors(&cfg).unwrap();
    assert!(
        !names
            .keys()
            .any(|k| k.contains("diffusion_lower.denoiser.down_dim_init"))
    );
    assert!(!names.keys().any(|k| k.contains("upper_align_net")));
    assert!(names.contains_key("diffusion_lower.denoiser.align_net.weight"));
    let official = sage_model::io::expected_tensors(&SageConfig::preset("tiny").unwrap()).unwrap();
    assert!(official.contains_key("diffusion_lower.denoiser.down_dim_init.weight"));
    let (m, vm) = SageModel::random(&cfg, 3, &Device::Cpu).unwrap();
    let e = engine(&m, &vm);
    let f = features(16);
    let a = estimate_clip_reference(&m, &f, 5, 7, true).unwrap();
    let b = estimate_clip(&e, &f, 5, 7, true).unwrap();
    for (x, y) in a.iter().zip(&b) {
        assert!(max_diff(&x.rot6d, &y.rot6d) <= 1e-4);
    }
    // the config (and so the weight file) records it; old files without the field are stratified
    let json = serde_json::to_string(&cfg).unwrap();
    assert!(json.contains("\"stratified\":false"));
    let mut v: serde_json::Value =
        serde_json::to_value(SageConfig::preset("tiny").unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("stratified");
    let old: SageConfig = serde_json::from_value(v).unwrap();
    assert!(old.stratified);
}

#[test]
fn non_disentangled_ablation_has_one_vqvae_and_one_diffusion_and_engine_equals_candle() {
    let mut cfg = SageConfig::preset("tiny").unwrap();
    cfg.disentangled = false;
    let names = sage_model::io::expected_tensors(&cfg).unwrap();
    assert!(!names.keys().any(|k| k.starts_with("vqvae_lower.")));
    assert!(!names.keys().any(|k| k.starts_with("diffusion_lower.")));
    // the full-body VQ-VAE decodes all 22 joints; the decoder takes one latent
    let w = cfg.vqvae_upper.encoder.width;
    assert_eq!(names["vqvae_upper.reg_body.2.weight"], vec![22 * 6, w]);
    assert_eq!(
        names["decoder.post_quant_emb.weight"],
        vec![
            cfg.decoder.stack.width,
            cfg.decoder.cond_dim + cfg.latent_dim
        ]
    );
    let (m, vm) = SageModel::random(&cfg, 3, &Device::Cpu).unwrap();
    let e = engine(&m, &vm);
    let f = features(16);
    let a = estimate_clip_reference(&m, &f, 5, 7, true).unwrap();
    let b = estimate_clip(&e, &f, 5, 7, true).unwrap();
    for (x, y) in a.iter().zip(&b) {
        assert!(max_diff(&x.rot6d, &y.rot6d) <= 1e-4);
    }
    let mut v: serde_json::Value =
        serde_json::to_value(SageConfig::preset("tiny").unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("disentangled");
    let old: SageConfig = serde_json::from_value(v).unwrap();
    assert!(old.disentangled, "old files are disentangled");
}

#[test]
fn streaming_push_equals_batched_clip() {
    let (m, vm) = tiny();
    let m = Arc::new(engine(&m, &vm));
    let f = features(30);
    let batched = estimate_clip(&m, &f, 11, 16, true).unwrap();
    let mut est = Estimator::new(m.clone(), 11);
    for i in 0..f.num_frames() {
        let frame: [f32; FEATURE_DIM] = f.frame(i).try_into().unwrap();
        let p = est.push_features(&frame).unwrap();
        let q = &batched[i];
        let d = p
            .rot6d
            .iter()
            .zip(&q.rot6d)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(d <= 1e-5, "frame {i}: max diff {d}");
    }
    // same seed, same result; another seed, another result
    let again = estimate_clip(&m, &f, 11, 5, true).unwrap();
    for (a, b) in again.iter().zip(&batched) {
        let d = a
            .rot6d
            .iter()
            .zip(&b.rot6d)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(d <= 1e-5);
    }
    let other = estimate_clip(&m, &f, 12, 16, true).unwrap();
    assert_ne!(other[5].unrefined, batched[5].unrefined);
}

#[test]
fn many_streams_batched_equal_their_single_runs() {
    let (m, vm) = tiny();
    let m = engine(&m, &vm);
    let mut ws = Workspace::default();
    let fa = features(12);
    let fb = SparseFeatures {
        data: fa.data.iter().map(|v| v * 0.9).collect(),
    };
    let single = |f: &SparseFeatures, seed| estimate_clip(&m, f, seed, 4, true).unwrap();
    let (ra, rb) = (single(&fa, 1), single(&fb, 2));
    let (mut sa, mut sb) = (StreamState::new(1), StreamState::new(2));
    for i in 0..12 {
        let a: [f32; FEATURE_DIM] = fa.frame(i).try_into().unwrap();
        let b: [f32; FEATURE_DIM] = fb.frame(i).try_into().unwrap();
        let out = step_batch(&m, &mut ws, &mut [&mut sa, &mut sb], &[a, b]).unwrap();
        for (o, r) in out.iter().zip([&ra[i], &rb[i]]) {
            let d = o
                .rot6d
                .iter()
                .zip(&r.rot6d)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(d <= 1e-5, "frame {i}: {d}");
        }
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let (m, vm) = tiny();
    let mut est = Estimator::new(Arc::new(engine(&m, &vm)), 0);
    let mut f = [0.0f32; FEATURE_DIM];
    f[3] = f32::NAN;
    assert!(est.push_features(&f).is_err());
    assert_eq!(est.state.frames(), 0, "nothing was consumed");
}

#[test]
fn quantizer_picks_the_nearest_code_and_passes_gradients_straight_through() {
    let (m, _) = tiny();
    let q = &m.vqvae_upper.quantizer;
    let book = q.codebook(0).clone(); // (64, chunk)
    let chunk = book.dim(1).unwrap();
    // rows = code 5 and code 17 plus a little noise
    let pick = Tensor::new(&[5u32, 17], &Device::Cpu).unwrap();
    let x = (book.index_select(&pick, 0).unwrap() + 1e-4).unwrap();
    let idx: Vec<u32> = q.nearest(&x, 0).unwrap().to_vec1().unwrap();
    assert_eq!(idx, vec![5, 17]);
    // brute force on random rows
    let r = Tensor::randn(0f32, 0.02, (10, chunk), &Device::Cpu).unwrap();
    let got: Vec<u32> = q.nearest(&r, 0).unwrap().to_vec1().unwrap();
    let rows: Vec<Vec<f32>> = r.to_vec2().unwrap();
    let codes: Vec<Vec<f32>> = book.to_vec2().unwrap();
    for (row, g) in rows.iter().zip(got) {
        let d = |c: &Vec<f32>| {
            c.iter()
                .zip(row)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f32>()
        };
        let best = (0..codes.len())
            .min_by(|&a, &b| d(&codes[a]).total_cmp(&d(&codes[b])))
            .unwrap();
        assert!((d(&codes[best]) - d(&codes[g as usize])).abs() < 1e-9);
    }
    // straight-through: d(sum z_q)/dz = 1 everywhere
    let lat = m.config.latent_dim;
    let z = candle_core::Var::from_tensor(
        &Tensor::randn(0f32, 0.02, (1, 2, lat), &Device::Cpu).unwrap(),
    )
    .unwrap();
    let out = q.forward(z.as_tensor()).unwrap();
    let grads = out.z_q.sum_all().unwrap().backward().unwrap();
    let g: Vec<f32> = grads
        .get(&z)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    assert!(g.iter().all(|v| (v - 1.0).abs() < 1e-6));
    // the forward value is the codes
    let zq: Vec<f32> = out.z_q.flatten_all().unwrap().to_vec1().unwrap();
    let i: Vec<u32> = out.indices.flatten_all().unwrap().to_vec1().unwrap();
    let first: Vec<f32> = q.codebook(0).get(i[0] as usize).unwrap().to_vec1().unwrap();
    for k in 0..chunk {
        assert!((zq[k] - first[k]).abs() < 1e-6);
    }
}

#[test]
fn up_conv_equals_candles_transposed_convolution() {
    let (m, vm) = tiny();
    drop(m);
    let data = vm.data().lock().unwrap();
    let w = data["decoder.decoder_stacks.0.up_conv.conv.weight"]
        .as_tensor()
        .clone();
    let b = data["decoder.decoder_stacks.0.up_conv.conv.bias"]
        .as_tensor()
        .clone();
    drop(data);
    let c = w.dim(0).unwrap();
    let x = Tensor::randn(0f32, 1.0, (2, 10, c), &Device::Cpu).unwrap();
    let ours = {
        let mut hm = std::collections::HashMap::new();
        hm.insert("weight".to_string(), w.clone());
        hm.insert("bias".to_string(), b.clone());
        let vb = VarBuilder::from_tensors(hm, DType::F32, &Device::Cpu);
        sage_model::nn::UpConv::new(c, vb)
            .unwrap()
            .forward(&x)
            .unwrap()
    };
    let reference = x
        .transpose(1, 2)
        .unwrap()
        .conv_transpose1d(&w, 0, 0, 2, 1, 1)
        .unwrap(); // (B, C, 21)
    let reference = reference
        .broadcast_add(&b.unsqueeze(1).unwrap())
        .unwrap()
        .narrow(2, 1, 20)
        .unwrap()
        .transpose(1, 2)
        .unwrap();
    let d = (ours - reference)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(d < 1e-5, "{d}");
}
