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
                sage_motion::import::Imported::Clip(i) => Some(i.clip),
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
    // the "w/o disentanglement" ablation: one full-body VQ-VAE and one diffusion model
    let mut cfg = SageConfig::preset("tiny").unwrap();
    cfg.disentangled = false;
    every_parameter_gets_a_gradient(&cfg);
}

fn every_parameter_gets_a_gradient(cfg: &SageConfig) {
    let smp = sampler(cfg);
    let mut weights: Option<HashMap<String, Tensor>> = None;
    for stage in Stage::ALL {
        if !stage.applies(cfg) {
            let s = StageSchedule::official(stage, 1, 1, 8);
            assert!(Trainer::new(cfg, weights.as_ref(), stage, s, 10).is_err());
            continue;
        }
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
    let (ck, _) = resumes_exactly(&cfg, Stage::DiffusionUpper);
    // a checkpoint of another stage is refused
    let mut other = trainer(Stage::Decoder, None, 6);
    assert!(
        other
            .load_checkpoint(ck.path().join("c.safetensors").as_path())
            .is_err()
    );
    // with the CVQ extras the usage EMA and the moved codes are in the checkpoint too
    let mut cvq = cfg.clone();
    cvq.vqvae_upper.cvq = true;
    let (_, t) = resumes_exactly(&cvq, Stage::VqVaeUpper);
    let usage = t["vqvae_upper.quantizer.embed_prob"]
        .sum_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(usage > 0.0, "the usage EMA was not updated");
}

/// Trains `stage` 6 steps straight and 3 + checkpoint + resume + 3; asserts every tensor is
/// identical. Returns the folder holding the checkpoint `c.safetensors` and the final tensors.
fn resumes_exactly(cfg: &SageConfig, stage: Stage) -> (tempfile::TempDir, HashMap<String, Tensor>) {
    let smp = sampler(cfg);
    let mut straight = trainer_for(cfg, stage, None, 6);
    for _ in 0..6 {
        straight.step(&smp).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("c.safetensors");
    let mut first = trainer_for(cfg, stage, None, 6);
    for _ in 0..3 {
        first.step(&smp).unwrap();
    }
    first.save_checkpoint(&ck).unwrap();
    drop(first);
    let mut resumed = trainer_for(cfg, stage, None, 6);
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
    (dir, a)
}

#[test]
fn regression_baseline_trains_resumes_and_round_trips() {
    use sage_model::baseline::{RegressionConfig, estimate_clip_regression};
    use sage_model::train::RegressionTrainer;
    let mut cfg = RegressionConfig::preset("regression-64").unwrap();
    cfg.stack.width = 32;
    cfg.stack.mlp = 64;
    cfg.stack.layers = 1;
    let smp = WindowSampler::new(
        clips(),
        cfg.window,
        sage_motion::dataset::Augment::default(),
        cfg.canonicalization,
    );
    let mut sched = StageSchedule::official(Stage::Decoder, 1, 40, 16);
    sched.lr = 1e-3;
    let held = smp.batch(32, 999, &candle_core::Device::Cpu).unwrap();
    let eval = |t: &RegressionTrainer| {
        let b = held.sparse.dim(0).unwrap();
        let pred = t.model.forward(&held.sparse, false).unwrap();
        let target = sage_model::train::stages::last_frame(&held.rot6d)
            .unwrap()
            .reshape((b, 132))
            .unwrap();
        sage_model::train::stages::pose_loss(&pred, &target, &held.pos_last)
            .unwrap()
            .1[0]
            .1
    };
    let mut t = RegressionTrainer::new(&cfg, sched.clone(), 4).unwrap();
    let before = eval(&t);
    for _ in 0..40 {
        let (_, missing) = t.step(&smp).unwrap();
        assert_eq!(missing, 0, "every parameter gets a gradient");
    }
    let after = eval(&t);
    assert!(after < 0.8 * before, "loss {before} → {after}");

    // resume: 3 + checkpoint + 3 steps = 6 straight steps, bit for bit
    let dir = tempfile::tempdir().unwrap();
    let mut straight = RegressionTrainer::new(&cfg, sched.clone(), 5).unwrap();
    let mut first = RegressionTrainer::new(&cfg, sched.clone(), 5).unwrap();
    for _ in 0..3 {
        straight.step(&smp).unwrap();
        first.step(&smp).unwrap();
    }
    let ck = dir.path().join("baseline.ckpt");
    first.save_checkpoint(&ck).unwrap();
    let mut resumed = RegressionTrainer::new(&cfg, sched, 5).unwrap();
    resumed.load_checkpoint(&ck).unwrap();
    for _ in 0..3 {
        straight.step(&smp).unwrap();
        resumed.step(&smp).unwrap();
    }
    let (a, b) = (straight.tensors(), resumed.tensors());
    for (k, v) in &a {
        let d = (v - &b[k]).unwrap().abs().unwrap().max_all().unwrap();
        assert_eq!(d.to_scalar::<f32>().unwrap(), 0.0, "{k}");
    }

    // weight file: kind detected, loads back to the same outputs
    let w = dir.path().join("w.safetensors");
    sage_model::io::save_regression(&w, &cfg, &t.tensors()).unwrap();
    let bytes = std::fs::read(&w).unwrap();
    assert_eq!(
        sage_model::io::weight_kind(&bytes, "w").unwrap(),
        sage_model::io::WeightKind::Regression
    );
    let loaded = sage_model::io::load_regression(&bytes, "w").unwrap();
    assert!(sage_model::io::load_engine(&w).is_err(), "not a SAGE file");
    let f = sage_motion::features::SparseFeatures::from_clip(
        &clips()[0],
        &sage_body::Skeleton::smpl_mean(),
    );
    let p = estimate_clip_regression(&loaded, &f, 7).unwrap();
    let q = estimate_clip_regression(&t.model, &f, 64).unwrap();
    assert_eq!(p.len(), f.num_frames());
    for (x, y) in p.iter().zip(&q) {
        let d = x
            .rot6d
            .iter()
            .zip(&y.rot6d)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(d <= 1e-5, "{d}");
    }
    // truncated file: a clear error, no panic
    std::fs::write(&w, &bytes[..bytes.len() / 2]).unwrap();
    assert!(sage_model::io::load_regression(&std::fs::read(&w).unwrap(), "w").is_err());
}

#[test]
fn diagnosis_scores_the_truth_as_zero_and_runs_on_every_variant() {
    use sage_model::train::diagnose::{diagnose, position_error};
    let cfg = SageConfig::preset("tiny").unwrap();
    let smp = WindowSampler::new(clips(), cfg.window, Augment::off(), cfg.canonicalization);
    let b = smp.batch(16, 3, &candle_core::Device::Cpu).unwrap();
    let truth = sage_model::train::stages::last_frame(&b.rot6d).unwrap();
    let e = position_error(&truth, &b).unwrap();
    assert!(e.all_cm < 1e-3 && e.lower_cm < 1e-3, "{e:?}");
    let rest = sage_model::train::fk::identity6d(&candle_core::Device::Cpu)
        .unwrap()
        .reshape((1, 1, 6))
        .unwrap()
        .broadcast_as((16, 22, 6))
        .unwrap()
        .contiguous()
        .unwrap();
    let e = position_error(&rest, &b).unwrap();
    assert!(
        e.all_cm > 1.0 && e.lower_cm > 1.0,
        "the rest pose is not the motion: {e:?}"
    );
    for disentangled in [true, false] {
        let mut c = cfg.clone();
        c.disentangled = disentangled;
        let (m, _) = sage_model::SageModel::random(&c, 1, &candle_core::Device::Cpu).unwrap();
        let d = diagnose(&m, &b, 1).unwrap();
        for x in [
            d.vq_reconstruction,
            d.decoder_oracle_latents,
            d.decoder_sampled_latents,
        ] {
            assert!(x.all_cm.is_finite() && x.all_cm > 0.0, "{d:?}");
        }
    }
}

#[test]
fn cvq_training_moves_dead_codes_onto_the_data() {
    // with the CVQ extras on, a few VQ-VAE steps bring the codes (initialised in ±1/64, far
    // from most encoder features) next to the data: the mean distance from a code to its
    // nearest encoder feature of a held-out batch drops
    let code_to_data = |cvq: bool| {
        let mut cfg = SageConfig::preset("tiny").unwrap();
        cfg.vqvae_upper.cvq = cvq;
        let smp = sampler(&cfg);
        let mut t = trainer_for(&cfg, Stage::VqVaeUpper, None, 6);
        for _ in 0..6 {
            let (terms, missing) = t.step(&smp).unwrap();
            assert_eq!(missing, 0);
            assert!(terms.iter().all(|(_, v)| v.is_finite()));
        }
        let dev = candle_core::Device::Cpu;
        let batch = smp.batch(64, 3, &dev).unwrap();
        let vq = &t.model.vqvae_upper;
        let joints: Vec<u32> = vq.part().joints().iter().map(|&j| j as u32).collect();
        let rot = batch
            .rot6d
            .index_select(&Tensor::new(joints, &dev).unwrap(), 2)
            .unwrap();
        let q = vq
            .quantize(&vq.encode(&rot, &batch.sparse, false).unwrap())
            .unwrap();
        let n = vq.quantizer.n_codebooks();
        let chunk = cfg.latent_dim / n;
        let mut sum = 0.0;
        for k in 0..n {
            let x = q.features.narrow(1, k * chunk, chunk).unwrap();
            let e = vq.quantizer.codebook(k);
            let d = x
                .unsqueeze(0)
                .unwrap()
                .broadcast_sub(&e.unsqueeze(1).unwrap())
                .unwrap()
                .sqr()
                .unwrap()
                .sum(2)
                .unwrap(); // (codes, N)
            sum += d
                .min(1)
                .unwrap()
                .mean_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
        }
        sum / n as f32
    };
    let (off, on) = (code_to_data(false), code_to_data(true));
    eprintln!("code-to-data distance: {on} with CVQ, {off} without");
    assert!(
        on < 0.5 * off,
        "code-to-data distance: {on} with CVQ, {off} without"
    );
}

/// Several datasets in one run: each tag gets the stated share of windows whatever its size,
/// clips within a tag still in proportion to their windows, and a mix that leaves a tag out is
/// an error.
#[test]
fn mixing_weights_are_honoured() {
    use rand::SeedableRng;
    use std::collections::BTreeMap;
    let base = clips();
    assert!(base.len() >= 3);
    // tag "big": every shipped clip; tag "small": one short clip, far fewer windows
    let mut all: Vec<sage_motion::Clip> = base
        .iter()
        .cloned()
        .map(|mut c| {
            c.dataset = "big".into();
            c
        })
        .collect();
    let mut small = base[0].slice(0..base[0].num_frames().min(100));
    small.name = "small_0".into();
    small.dataset = "small".into();
    all.push(small);
    let cfg = SageConfig::preset("tiny").unwrap();
    let plain = WindowSampler::new(
        all.clone(),
        cfg.window,
        Augment::off(),
        cfg.canonicalization,
    );
    let natural = plain.dataset_shares()["small"];
    assert!(natural < 0.2, "{natural}");
    let mix = BTreeMap::from([("big".to_string(), 1.0), ("small".to_string(), 3.0)]);
    let mixed = plain.clone().with_mix(&mix).unwrap();
    assert!((mixed.dataset_shares()["small"] - 0.75).abs() < 1e-9);
    // draw: the observed share is the stated one
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let n = 20_000;
    let mut per_clip = vec![0usize; mixed.num_clips()];
    for _ in 0..n {
        per_clip[mixed.pick_clip(&mut rng)] += 1;
    }
    let small_idx = mixed
        .clips()
        .iter()
        .position(|c| c.dataset == "small")
        .unwrap();
    let share = per_clip[small_idx] as f64 / n as f64;
    assert!((share - 0.75).abs() < 0.015, "small got {share}");
    // within "big", the two longest clips keep their length ratio
    let big: Vec<usize> = (0..mixed.num_clips()).filter(|&i| i != small_idx).collect();
    let (a, b) = (big[0], big[1]);
    let len = |i: usize| (mixed.clips()[i].num_frames() - cfg.window - 1) as f64;
    let want = len(a) / len(b);
    let got = per_clip[a] as f64 / per_clip[b] as f64;
    assert!((got / want - 1.0).abs() < 0.2, "ratio {got} vs {want}");
    // a mix that does not name every tag, and a zero mix, are errors
    let e = plain
        .clone()
        .with_mix(&BTreeMap::from([("big".to_string(), 1.0)]))
        .unwrap_err();
    assert!(e.contains("`small`"), "{e}");
    assert!(
        plain
            .with_mix(&BTreeMap::from([
                ("big".to_string(), 0.0),
                ("small".to_string(), 0.0)
            ]))
            .is_err()
    );
}

fn all_values(t: &HashMap<String, Tensor>) -> Vec<(String, Vec<f32>)> {
    let mut v: Vec<(String, Vec<f32>)> = t
        .iter()
        .map(|(k, x)| (k.clone(), x.flatten_all().unwrap().to_vec1().unwrap()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Trains `stage` `steps` steps with `shards` from `weights`; returns every tensor.
fn train_sharded(
    cfg: &SageConfig,
    stage: Stage,
    weights: Option<&HashMap<String, Tensor>>,
    shards: sage_model::train::Shards,
    steps: usize,
) -> HashMap<String, Tensor> {
    let smp = sampler(cfg);
    let mut t = trainer_for(cfg, stage, weights, steps);
    t.set_shards(shards);
    for _ in 0..steps {
        let (terms, missing) = t.step(&smp).unwrap();
        assert_eq!(missing, 0, "{stage:?}");
        assert!(terms.iter().all(|(_, v)| v.is_finite()));
    }
    t.tensors()
}

#[test]
fn shards_depend_on_their_count_not_on_the_threads() {
    use sage_model::train::Shards;
    let cfg = SageConfig::preset("tiny").unwrap();
    for stage in [Stage::VqVaeUpper, Stage::DiffusionUpper] {
        let one = |threads| Shards { count: 1, threads };
        let two = |threads| Shards { count: 2, threads };
        // one shard on any number of threads is the unsharded step, bit for bit
        let plain = {
            let smp = sampler(&cfg);
            let mut t = trainer_for(&cfg, stage, None, 3);
            for _ in 0..3 {
                t.step(&smp).unwrap();
            }
            all_values(&t.tensors())
        };
        assert!(plain == all_values(&train_sharded(&cfg, stage, None, one(1), 3)));
        assert!(plain == all_values(&train_sharded(&cfg, stage, None, one(2), 3)));
        // two shards: the same on one thread and on two, and a different run than one shard
        let a = all_values(&train_sharded(&cfg, stage, None, two(1), 3));
        let b = all_values(&train_sharded(&cfg, stage, None, two(2), 3));
        assert!(
            a == b,
            "{stage:?}: two shards differ between one and two threads"
        );
        assert!(a != plain, "{stage:?}: two shards changed nothing");
    }
}

#[test]
fn the_frozen_engine_gives_the_candle_samples_losses() {
    // the decoder and lower-diffusion stages on trained-looking (a few steps) earlier stages:
    // their losses with the frozen samples from the fast engine and from candle agree
    let cfg = SageConfig::preset("tiny").unwrap();
    let smp = sampler(&cfg);
    let mut weights: Option<HashMap<String, Tensor>> = None;
    let mut differ = 0;
    for stage in Stage::ALL {
        if matches!(stage, Stage::DiffusionLower | Stage::Decoder) {
            let mut a = trainer_for(&cfg, stage, weights.as_ref(), 2);
            let mut b = trainer_for(&cfg, stage, weights.as_ref(), 2);
            b.set_frozen_engine(false).unwrap();
            for _ in 0..2 {
                let (ta, _) = a.step(&smp).unwrap();
                let (tb, _) = b.step(&smp).unwrap();
                let (la, lb) = (ta[0].1, tb[0].1);
                assert!(
                    (la - lb).abs() <= 1e-4 * lb.abs().max(1e-3),
                    "{stage:?}: engine {la} vs candle {lb}"
                );
                differ += usize::from(la != lb);
            }
        }
        if stage == Stage::Refiner {
            break;
        }
        let mut t = trainer_for(&cfg, stage, weights.as_ref(), 2);
        for _ in 0..2 {
            t.step(&smp).unwrap();
        }
        weights = Some(t.tensors());
    }
    // the two paths are different arithmetic (rounding shows in the last bits): both ran
    assert!(
        differ > 0,
        "the engine and candle gave bit-identical losses: one path twice?"
    );
}

#[test]
fn official_init_sets_only_the_stacks_linear_layers() {
    use sage_model::train::{StackInit, is_stack_linear};
    assert!(is_stack_linear(
        "diffusion_upper.denoiser.blocks.3.attn.qkv.weight"
    ));
    assert!(is_stack_linear(
        "diffusion_upper.denoiser.blocks.3.adaLN_modulation.1.bias"
    ));
    assert!(is_stack_linear(
        "decoder.decoder_stacks.0.blocks.1.mlp.2.weight"
    ));
    assert!(is_stack_linear(
        "diffusion_lower.denoiser.embed_timestep.mlp.0.weight"
    ));
    assert!(!is_stack_linear(
        "decoder.decoder_stacks.0.blocks.1.ln1.weight"
    ));
    assert!(!is_stack_linear("decoder.cond_encoder2.weight"));
    assert!(!is_stack_linear(
        "vqvae_upper.quantizer.embeddings.0.weight"
    ));
    let cfg = SageConfig::preset("cpu-64").unwrap();
    let mut t = trainer_for(&cfg, Stage::DiffusionUpper, None, 1);
    let before = t.tensors();
    assert_eq!(t.init_stacks(StackInit::Pytorch, 3).unwrap(), 0);
    let n = t.init_stacks(StackInit::Official, 3).unwrap();
    let after = t.tensors();
    assert!(n > 20, "{n} tensors");
    let mut weights = Vec::new();
    for (k, v) in &after {
        let x: Vec<f32> = v.flatten_all().unwrap().to_vec1().unwrap();
        let y: Vec<f32> = before[k].flatten_all().unwrap().to_vec1().unwrap();
        let stack = k.starts_with("diffusion_upper.") && is_stack_linear(k);
        if !stack {
            assert!(x == y, "{k} changed");
        } else if k.ends_with(".bias") {
            assert!(x.iter().all(|&b| b == 0.0), "{k} not zero");
        } else {
            weights.extend(x);
        }
    }
    let m = weights.iter().sum::<f32>() / weights.len() as f32;
    let sd = (weights.iter().map(|w| (w - m) * (w - m)).sum::<f32>() / weights.len() as f32).sqrt();
    assert!(
        m.abs() < 1e-3 && (sd - 0.02).abs() < 1e-3,
        "mean {m}, sd {sd}"
    );
}
