//! The estimator seam: [`Engine`] runs either kind of weight file the project writes, and its
//! staged streaming path (what the plugin runs) equals its offline path.

use candle_core::Device;
use sage_model::baseline::{RegressionConfig, Regressor, estimate_clip_regression};
use sage_model::estimator::{Estimator, estimate_clip};
use sage_model::io::{WeightKind, save, save_regression, varmap_tensors};
use sage_model::{Engine, FastModel, SageConfig, SageModel};
use sage_motion::features::FEATURE_DIM;
use std::sync::Arc;

mod common;
use common::features;

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// A regression-64 baseline with seeded weights, written as `sage train baseline` writes it.
fn regression_file(dir: &std::path::Path) -> (std::path::PathBuf, Regressor) {
    let cfg = RegressionConfig::preset("regression-64").unwrap();
    let (m, vm) = Regressor::random(&cfg, 3, &Device::Cpu).unwrap();
    let p = dir.join("baseline.safetensors");
    save_regression(&p, &cfg, &varmap_tensors(&vm)).unwrap();
    (p, m)
}

#[test]
fn a_regression_file_streams_as_it_evaluates_offline() {
    let dir = tempfile::tempdir().unwrap();
    let (path, candle) = regression_file(dir.path());
    let engine = Arc::new(Engine::load(&path).unwrap());
    assert_eq!(engine.kind(), WeightKind::Regression);
    assert_eq!(engine.name(), "regression-64");
    assert!(!engine.has_refiner());
    let f = features(40);
    let offline = engine.estimate_clip(&f, 0, 16, true).unwrap();
    // the candle module (the reference) gives the same poses
    let reference = estimate_clip_regression(&candle, &f, 16).unwrap();
    for (a, b) in offline.iter().zip(&reference) {
        assert!(max_diff(&a.rot6d, &b.rot6d) < 1e-4);
    }
    // streaming through the stages, frame by frame, is the offline result
    let mut est = Estimator::with_engine(engine.clone(), 5);
    for (i, want) in offline.iter().enumerate() {
        let frame: [f32; FEATURE_DIM] = f.frame(i).try_into().unwrap();
        let got = est.push_features(&frame).unwrap();
        let d = max_diff(&got.rot6d, &want.rot6d);
        assert!(d < 1e-5, "frame {i}: {d}");
        // no refiner: the output is the decoder's
        assert_eq!(got.rot6d, got.unrefined);
    }
    // and the output moves with the input (a pass-through would not)
    assert!(max_diff(&offline[0].rot6d, &offline[39].rot6d) > 1e-3);
}

#[test]
fn a_sage_file_goes_through_the_engine_unchanged() {
    let cfg = SageConfig::preset("tiny").unwrap();
    let (m, vm) = SageModel::random(&cfg, 7, &Device::Cpu).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sage.safetensors");
    save(&path, &cfg, &varmap_tensors(&vm)).unwrap();
    let engine = Arc::new(Engine::load(&path).unwrap());
    assert_eq!(engine.kind(), WeightKind::Sage);
    assert!(engine.has_refiner());
    let fast = FastModel::new(&m.config, &varmap_tensors(&vm)).unwrap();
    let f = features(30);
    let want = estimate_clip(&fast, &f, 9, 8, true).unwrap();
    let got = engine.estimate_clip(&f, 9, 8, true).unwrap();
    let mut est = Estimator::with_engine(engine, 9);
    for i in 0..30 {
        assert_eq!(got[i].rot6d, want[i].rot6d);
        let frame: [f32; FEATURE_DIM] = f.frame(i).try_into().unwrap();
        let s = est.push_features(&frame).unwrap();
        let d = max_diff(&s.rot6d, &want[i].rot6d);
        assert!(d < 1e-4, "frame {i}: {d}");
    }
}

#[test]
fn files_that_are_neither_kind_are_refused() {
    let e = Engine::load_from_bytes(b"not a weight file", "junk").unwrap_err();
    assert!(e.to_string().contains("junk"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let e = Engine::load(dir.path().join("missing.safetensors")).unwrap_err();
    assert!(e.to_string().contains("cannot read"), "{e}");
}
