//! Official checkpoints load right: `official::convert` on the `official-tiny` fixture (a
//! reduced-size state dict with seeded random weights, run through the official SAGE code at
//! zero initial noise; `fixtures/official-tiny/README.md`), then every stage of our engine and
//! of the candle modules equals the official outputs.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use sage_model::estimator::{feature_windows, sample_latents};
use sage_model::fast::Workspace;
use sage_model::official::{ConvertError, convert};
use sage_model::{FastModel, SageConfig, SageModel};
use sage_motion::features::SparseFeatures;
use std::collections::HashMap;
use std::path::PathBuf;

const TOL: f32 = 1e-5;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/official-tiny")
        .join(name)
}

fn npy(name: &str) -> Vec<f32> {
    Tensor::read_npy(fixture(name))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

fn config() -> SageConfig {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("config.json")).unwrap()).unwrap();
    serde_json::from_value(v["sage_config"].clone()).unwrap()
}

fn official() -> HashMap<String, Tensor> {
    candle_core::safetensors::load(fixture("official_state_dict.safetensors"), &Device::Cpu)
        .unwrap()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// The official pipeline's stages with our engine: (upper, lower from our upper, lower from
/// the official upper, decoder from the official latents, refined from the official decoder out).
fn engine_stages(t: &HashMap<String, Tensor>, cfg: &SageConfig) -> [Vec<f32>; 5] {
    let m = FastModel::new(cfg, t).unwrap();
    let x = npy("input_features.npy");
    let n = x.len() / 54;
    let f = SparseFeatures { data: x };
    let (w, _) = feature_windows(cfg.window, cfg.canonicalization, &f, 0..n);
    let mut ws = Workspace::default();
    let size = n * cfg.window / 2 * cfg.latent_dim;
    let mut up = vec![0.0; size];
    m.sample_upper(&w, n, &mut up, &mut ws);
    let mut lo = vec![0.0; size];
    m.sample_lower(&w, n, &up, &mut lo, &mut ws);
    let (off_up, off_lo) = (npy("upper_latent.npy"), npy("lower_latent.npy"));
    let mut lo_from_official = vec![0.0; size];
    m.sample_lower(&w, n, &off_up, &mut lo_from_official, &mut ws);
    let dec = m.decode_last(&w, n, &off_up, &off_lo, &mut ws);
    let off_dec = npy("decoder_out.npy");
    let mut st = vec![vec![0.0; cfg.refiner.hidden]; cfg.refiner.layers];
    let refined: Vec<f32> = (0..n)
        .flat_map(|i| m.refine_step(&off_dec[i * 132..(i + 1) * 132], 1, &mut st, &mut ws))
        .collect();
    [up, lo, lo_from_official, dec, refined]
}

#[test]
fn converted_official_weights_reproduce_every_official_stage() {
    let cfg = config();
    let (ours, report) = convert(&official(), &cfg, true).unwrap();
    assert_eq!(report.reordered.len(), 2, "{:?}", report.reordered);
    assert_eq!(
        report.dropped.len(),
        5,
        "the five stored positional encodings"
    );
    let [up, lo, lo_o, dec, refined] = engine_stages(&ours, &cfg);
    let d_up = max_diff(&up, &npy("upper_latent.npy"));
    let d_lo = max_diff(&lo, &npy("lower_latent.npy"));
    let d_lo_o = max_diff(&lo_o, &npy("lower_latent.npy"));
    let d_dec = max_diff(&dec, &npy("decoder_out.npy"));
    let d_ref = max_diff(&refined, &npy("refined_out.npy"));
    println!(
        "engine vs official: upper {d_up:.1e}, lower {d_lo:.1e} ({d_lo_o:.1e} from the official upper), decoder {d_dec:.1e}, refined {d_ref:.1e}"
    );
    for (what, d) in [
        ("upper latent", d_up),
        ("lower latent", d_lo),
        ("lower latent from the official upper", d_lo_o),
        ("decoder", d_dec),
        ("refiner", d_ref),
    ] {
        assert!(d <= TOL, "{what}: {d}");
    }
    // the candle modules (training's path) agree too
    let vb = VarBuilder::from_tensors(ours, DType::F32, &Device::Cpu);
    let m = SageModel::new(&cfg, vb).unwrap();
    let x = npy("input_features.npy");
    let n = x.len() / 54;
    let sparse = Tensor::from_vec(
        feature_windows(
            cfg.window,
            cfg.canonicalization,
            &SparseFeatures { data: x },
            0..n,
        )
        .0,
        (n, cfg.window, 3, 18),
        &Device::Cpu,
    )
    .unwrap();
    let z = Tensor::zeros(
        (n, cfg.window / 2, cfg.latent_dim),
        DType::F32,
        &Device::Cpu,
    )
    .unwrap();
    let (u, l) = sample_latents(&m, &sparse, &z, &z).unwrap();
    let u: Vec<f32> = u.flatten_all().unwrap().to_vec1().unwrap();
    let l: Vec<f32> = l.unwrap().flatten_all().unwrap().to_vec1().unwrap();
    assert!(max_diff(&u, &npy("upper_latent.npy")) <= TOL);
    assert!(max_diff(&l, &npy("lower_latent.npy")) <= TOL);
}

/// The test can catch a regression: converted by names alone (no `down_dim` reorder), the
/// latents miss the official ones by far more than the tolerance.
#[test]
fn without_the_down_dim_reorder_the_latents_are_wrong() {
    let cfg = config();
    let (ours, report) = convert(&official(), &cfg, false).unwrap();
    assert!(report.reordered.is_empty());
    let [up, lo, ..] = engine_stages(&ours, &cfg);
    let d_up = max_diff(&up, &npy("upper_latent.npy"));
    let d_lo = max_diff(&lo, &npy("lower_latent.npy"));
    println!("names only: upper {d_up:.2e}, lower {d_lo:.2e}");
    assert!(d_up > 100.0 * TOL && d_lo > 100.0 * TOL, "{d_up} {d_lo}");
}

#[test]
fn what_cannot_be_mapped_is_refused_by_name() {
    let cfg = config();
    let mut t = official();
    t.remove("decoder.cond_encoder2.weight");
    t.insert(
        "decoder.extra_head.weight".into(),
        Tensor::zeros((2, 2), DType::F32, &Device::Cpu).unwrap(),
    );
    let w = t["refiner.refine_net.weight_ih_l0"].clone();
    t.insert(
        "refiner.refine_net.weight_ih_l0".into(),
        w.narrow(1, 0, 100).unwrap(),
    );
    let e = convert(&t, &cfg, true).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, ConvertError::Mismatch { .. }));
    assert!(
        msg.contains("missing `decoder.cond_encoder2.weight`"),
        "{msg}"
    );
    assert!(msg.contains("`decoder.extra_head.weight`"), "{msg}");
    assert!(
        msg.contains("`refiner.refine_net.weight_ih_l0` is [192, 100]"),
        "{msg}"
    );
}
