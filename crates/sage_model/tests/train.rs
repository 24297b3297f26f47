//! Training: gradients reach every parameter, a few steps lower the loss, resume is exact.

use candle_core::Tensor;
use sage_model::config::SageConfig;
use sage_model::train::data::WindowSampler;
use sage_model::train::{Stage, StageSchedule, Trainer};
use sage_motion::dataset::Augment;
use std::collections::HashMap;

/// The shipped CMU test clips, imported with the committed quirks table.
fn clips() -> Vec<sage_motion::Clip> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/clips");
    let quirks =
        sage_motion::quirks::Quirks::from_path(root.join("../../data/quirks.toml")).unwrap();
    let opts = sage_motion::import::ImportOptions {
        quirks,
        ..Default::default()
    };
    let walk = sage_motion::import::walk(&[root]).unwrap();
    walk.motion
        .iter()
        .filter_map(
            |f| match sage_motion::import::import_file(f, &opts).unwrap() {
                sage_motion::import::Imported::Clip(c, _, _) => Some(*c),
                _ => None,
            },
        )
        .collect()
}

fn sampler(cfg: &SageConfig) -> WindowSampler {
    WindowSampler::new(
        clips(),
        cfg.window,
        Augment::default(),
        cfg.canonicalization,
    )
}

fn trainer(stage: Stage, weights: Option<&HashMap<String, Tensor>>, steps: usize) -> Trainer {
    trainer_for(&SageConfig::preset("tiny").unwrap(), stage, weights, steps)
}

fn trainer_for(
    cfg: &SageConfig,
    stage: Stage,
    weights: Option<&HashMap<String, Tensor>>,
    steps: usize,
) -> Trainer {
    let mut s = StageSchedule::official(
        stage,
        2,
        steps,
        if stage == Stage::Refiner { 40 } else { 8 },
    );
    s.lr = 1e-3;
    Trainer::new(cfg, weights, stage, s, 10).unwrap()
}

#[test]
fn every_trained_parameter_gets_a_gradient_in_every_stage() {
    for stratified in [true, false] {
        let mut cfg = SageConfig::preset("tiny").unwrap();
        cfg.stratified = stratified; // false: the parallel-diffusion ablation
        every_parameter_gets_a_gradient(&cfg);
    }
}

fn every_parameter_gets_a_gradient(cfg: &SageConfig) {
    let smp = sampler(cfg);
    let mut weights: Option<HashMap<String, Tensor>> = None;
    for stage in Stage::ALL {
        let mut t = trainer_for(cfg, stage, weights.as_ref(), 1);
        let names = t.trained_names();
        assert!(!names.is_empty(), "{stage:?} trains something");
        let (terms, missing) = t.step(&smp).unwrap();
        assert_eq!(
            missing,
            0,
            "{stage:?}: {missing} of {} variables got no gradient",
            names.len()
        );
        assert!(
            terms.iter().all(|(_, v)| v.is_finite()),
            "{stage:?}: {terms:?}"
        );
        weights = Some(t.tensors());
    }
}

#[test]
fn a_few_steps_lower_the_loss() {
    let cfg = SageConfig::preset("tiny").unwrap();
    let smp = sampler(&cfg);
    let mut t = trainer(Stage::VqVaeUpper, None, 40);
    // a fixed held-out batch and fixed randomness, before and after
    let held = smp.batch(32, 12345, &candle_core::Device::Cpu).unwrap();
    let eval = |t: &Trainer| {
        sage_model::train::stages::stage_loss(&t.model, Stage::VqVaeUpper, &held, 1)
            .unwrap()
            .1[0]
            .1
    };
    let before = eval(&t);
    for _ in 0..40 {
        t.step(&smp).unwrap();
    }
    let after = eval(&t);
    assert!(after < 0.8 * before, "loss {before} → {after}");
}

#[test]
fn resume_continues_bit_for_bit() {
    let cfg = SageConfig::preset("tiny").unwrap();
    let smp = sampler(&cfg);
    let mut straight = trainer(Stage::DiffusionUpper, None, 6);
    for _ in 0..6 {
        straight.step(&smp).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("c.safetensors");
    let mut first = trainer(Stage::DiffusionUpper, None, 6);
    for _ in 0..3 {
        first.step(&smp).unwrap();
    }
    first.save_checkpoint(&ck).unwrap();
    drop(first);
    let mut resumed = trainer(Stage::DiffusionUpper, None, 6);
    resumed.load_checkpoint(&ck).unwrap();
    assert_eq!(resumed.step, 3);
    for _ in 0..3 {
        resumed.step(&smp).unwrap();
    }
    let (a, b) = (straight.tensors(), resumed.tensors());
    for (k, v) in &a {
        let x: Vec<f32> = v.flatten_all().unwrap().to_vec1().unwrap();
        let y: Vec<f32> = b[k].flatten_all().unwrap().to_vec1().unwrap();
        assert!(x == y, "{k} differs after resume");
    }
    // a checkpoint of another stage is refused
    let mut other = trainer(Stage::Decoder, None, 6);
    assert!(other.load_checkpoint(&ck).is_err());
}
