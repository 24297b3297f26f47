//! Seeded mutation fuzzing of the weight-file readers (sage_testkit): a SAGE weight file and a
//! regression-baseline one (random-initialised tiny models: the reader is under test, not the
//! weights), through `Engine::load_from_bytes` (kind detection, config, every tensor's shape)
//! and, for what it accepts, one estimator step. No panic, no hang, no allocation above 1 GiB
//! from a size field, every error naming the file.

use sage_model::Engine;
use sage_model::baseline::{RegressionConfig, Regressor};
use sage_model::config::SageConfig;
use sage_model::io::{save, save_regression, varmap_tensors};
use sage_model::model::SageModel;
use sage_testkit::{LimitAlloc, fuzz, per_fixture};
use std::time::Duration;

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc::new(1 << 30);

fn fixtures() -> Vec<Vec<u8>> {
    let dir = tempfile::tempdir().unwrap();
    let dev = candle_core::Device::Cpu;
    let cfg = SageConfig::preset("tiny").unwrap();
    let (_, vm) = SageModel::random(&cfg, 3, &dev).unwrap();
    let a = dir.path().join("sage.safetensors");
    save(&a, &cfg, &varmap_tensors(&vm)).unwrap();
    let mut rc = RegressionConfig::preset("regression-64").unwrap();
    rc.stack.width = 16;
    rc.stack.heads = 2;
    rc.stack.mlp = 32;
    rc.stack.layers = 1;
    let (_, vm) = Regressor::random(&rc, 3, &dev).unwrap();
    let b = dir.path().join("base.safetensors");
    save_regression(&b, &rc, &varmap_tensors(&vm)).unwrap();
    vec![std::fs::read(a).unwrap(), std::fs::read(b).unwrap()]
}

#[test]
fn weight_files() {
    let f = fixtures();
    for (i, x) in f.iter().enumerate() {
        assert!(
            Engine::load_from_bytes(x, "fuzz.safetensors").is_ok(),
            "fixture {i} loads"
        );
    }
    let r = fuzz(
        &f,
        per_fixture(4000),
        21,
        Duration::from_secs(10),
        "fuzz.safetensors",
        |b| {
            let e = Engine::load_from_bytes(b, "fuzz.safetensors").map_err(|e| e.to_string())?;
            // what loads must also run
            let mut est = sage_model::Estimator::with_engine(std::sync::Arc::new(e), 1);
            let frame = sage_motion::features::TrackerFrame {
                rotations: [glam::Quat::IDENTITY; 3],
                positions: [
                    glam::Vec3::new(0.0, 1.6, 0.0),
                    glam::Vec3::new(0.3, 1.0, 0.0),
                    glam::Vec3::new(-0.3, 1.0, 0.0),
                ],
            };
            let _ = est.push(&frame);
            Ok(())
        },
    );
    r.check("weights", 10_000, &ALLOC);
}
