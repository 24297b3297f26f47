//! `sage bench`: per-frame streaming latency and multi-avatar throughput of the estimator.

use anyhow::{Context, Result, bail};
use clap::Args;
use sage_model::baseline::RegressionForward;
use sage_model::config::SageConfig;
use sage_model::estimator::{StreamState, reference_windows, step_batch};
use sage_model::fast::{FastModel, Workspace};
use sage_model::model::SageModel;
use sage_motion::features::FEATURE_DIM;
use std::time::Instant;

#[derive(Args)]
pub struct BenchArgs {
    /// A weight file.
    #[arg(long, conflicts_with = "preset")]
    pub weights: Option<std::path::PathBuf>,
    /// A preset with seeded random weights (paper, cpu-256, cpu-128, cpu-64, tiny).
    #[arg(long)]
    pub preset: Option<String>,
    /// Streaming frames timed at batch 1 (after 20 warm-up frames).
    #[arg(long, default_value_t = 300)]
    pub frames: usize,
    /// Batch sizes for the throughput rows.
    #[arg(long, num_args = 0.., default_values_t = [16usize, 64])]
    pub batch: Vec<usize>,
    /// Steps timed per batch size.
    #[arg(long, default_value_t = 20)]
    pub batch_steps: usize,
    /// Also time the candle modules (the training/reference path) on the same windows.
    #[arg(long)]
    pub reference: bool,
    /// Time a grid of small configurations instead (widths × blocks × DDIM steps) and print a
    /// Markdown table.
    #[arg(long)]
    pub grid: bool,
    /// Threads the batched measurements split each batch over (`Engine::step_batch_threads`:
    /// contiguous chunks of streams, bit-identical results); streaming at batch 1 is one
    /// stream, so one thread.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
}

/// Latency statistics in milliseconds.
pub struct Latency {
    pub median: f64,
    pub p99: f64,
    pub mean: f64,
}

fn stats(mut v: Vec<f64>) -> Latency {
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    Latency {
        median: q(0.5),
        p99: q(0.99),
        mean: v.iter().sum::<f64>() / v.len() as f64,
    }
}

/// A plausible tracker feature frame that changes over time (values only matter for timing).
fn frame(i: usize) -> [f32; FEATURE_DIM] {
    let mut f = [0.0f32; FEATURE_DIM];
    for (k, v) in f.iter_mut().enumerate() {
        *v = ((i * 7 + k * 13) as f32 * 0.01).sin() * 0.5;
    }
    f
}

/// Streaming latency at batch 1, ms per frame.
pub fn streaming_latency(model: &FastModel, frames: usize) -> Result<Latency> {
    let mut s = StreamState::new(1);
    let mut ws = Workspace::default();
    for i in 0..20 {
        step_batch(model, &mut ws, &mut [&mut s], &[frame(i)])?;
    }
    let mut times = Vec::with_capacity(frames);
    for i in 0..frames {
        let t = Instant::now();
        step_batch(model, &mut ws, &mut [&mut s], &[frame(20 + i)])?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(stats(times))
}

/// FLOPs of one streaming step at batch 1 (counted by the engine, `sage_model::fast::flops`).
pub fn flops_per_frame(model: &FastModel) -> Result<u64> {
    let mut s = StreamState::new(1);
    let mut ws = Workspace::default();
    for i in 0..3 {
        step_batch(model, &mut ws, &mut [&mut s], &[frame(i)])?;
    }
    let (r, n) =
        sage_model::fast::flops::count(|| step_batch(model, &mut ws, &mut [&mut s], &[frame(3)]));
    r?;
    Ok(n)
}

/// One core's single-precision peak, GFLOP/s, and how it was derived: the widest vector unit
/// the engine's own kernels use (`sage_model::kernels`: AVX2 + FMA; `gemm`, which multiplies
/// weights over 1 MiB, may use AVX-512 where there is one), × 2 FMA units × 2 FLOPs per lane
/// (without FMA: an add and a multiply unit) × the clock (the CPU's rated maximum where the OS
/// says, else the current reading of /proc/cpuinfo). A virtual machine's /proc/cpuinfo gives the
/// nominal clock, and the core may run faster (turbo): where it can, the peak is also measured —
/// a loop of independent FMAs on all 16 vector registers' worth of accumulators — and the larger
/// of the two is the peak, so a fraction of it never exceeds 100 % because the clock was misread.
pub fn core_peak() -> (f64, String) {
    // (f32 lanes, FLOPs per lane per cycle: 2 FMA units × 2, or an add and a multiply unit)
    #[cfg(target_arch = "x86_64")]
    let (lanes, per_lane, isa) =
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            (8.0, 4.0, "AVX2+FMA: 8 f32 lanes, 2 FMA units")
        } else if is_x86_feature_detected!("avx") {
            (8.0, 2.0, "AVX: 8 f32 lanes, an add and a multiply unit")
        } else {
            (4.0, 2.0, "SSE: 4 f32 lanes, an add and a multiply unit")
        };
    #[cfg(not(target_arch = "x86_64"))]
    let (lanes, per_lane, isa) = (4.0, 4.0, "128-bit vectors with FMA assumed");
    let max_khz = std::fs::read_to_string("/sys/devices/system/cpu/cpu0/cpufreq/cpuinfo_max_freq")
        .ok()
        .and_then(|s| s.trim().parse::<f64>().ok());
    let (ghz, clock) = match max_khz {
        Some(k) => (k / 1e6, "rated maximum (cpufreq)"),
        None => {
            let mhz = std::fs::read_to_string("/proc/cpuinfo")
                .ok()
                .and_then(|s| {
                    s.lines()
                        .find(|l| l.starts_with("cpu MHz"))
                        .and_then(|l| l.split(':').nth(1))
                        .and_then(|v| v.trim().parse::<f64>().ok())
                })
                .unwrap_or(2000.0);
            (mhz / 1e3, "current clock (/proc/cpuinfo; no cpufreq)")
        }
    };
    let per_cycle = lanes * per_lane;
    let nominal = per_cycle * ghz;
    let how = format!("{isa} → {per_cycle:.0} FLOP/cycle × {ghz:.2} GHz ({clock})");
    match measured_fma_peak() {
        Some(m) if m > nominal => (
            m,
            format!(
                "measured: a loop of independent FMAs, so {:.2} GHz; the nominal {nominal:.1} is {how}",
                m / per_cycle
            ),
        ),
        Some(m) => (nominal, format!("{how}; a loop of FMAs measured {m:.1}")),
        None => (nominal, how),
    }
}

/// GFLOP/s of a loop of independent AVX2 FMAs on one thread (best of 3 runs of about 30 ms),
/// where the CPU has AVX2 and FMA.
fn measured_fma_peak() -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
        const ITERS: usize = 2_000_000;
        let mut best: f64 = 0.0;
        for _ in 0..3 {
            let t = std::time::Instant::now();
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            std::hint::black_box(unsafe { fma_loop(std::hint::black_box(ITERS)) });
            let flops = (ITERS * FMA_CHAINS * 8 * 2) as f64;
            best = best.max(flops / t.elapsed().as_secs_f64() / 1e9);
        }
        return Some(best);
    }
    None
}

/// Independent FMA chains in [`fma_loop`]: enough to cover an FMA's latency on two units.
#[cfg(target_arch = "x86_64")]
const FMA_CHAINS: usize = 12;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_loop(iters: usize) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm256_set1_ps(0.999_999);
    let b = _mm256_set1_ps(1e-7);
    let mut acc = [_mm256_set1_ps(1.0); FMA_CHAINS];
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm256_fmadd_ps(*v, a, b);
        }
    }
    let mut s = _mm256_setzero_ps();
    for v in acc {
        s = _mm256_add_ps(s, v);
    }
    let mut out = [0f32; 8];
    // SAFETY: `out` holds 8 floats.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), s) };
    out.iter().sum()
}

/// Throughput with `b` avatars, the batch split over `threads`: (ms per step, avatar-frames
/// per second).
pub fn throughput(model: &FastModel, b: usize, steps: usize, threads: usize) -> Result<(f64, f64)> {
    let mut states: Vec<StreamState> = (0..b).map(|i| StreamState::new(i as u64)).collect();
    let engine = sage_model::Engine::from(model.clone());
    let mut wss = Vec::new();
    let mut run = |i: usize| -> Result<()> {
        let mut refs: Vec<&mut StreamState> = states.iter_mut().collect();
        let frames: Vec<[f32; FEATURE_DIM]> = (0..b).map(|k| frame(i + k)).collect();
        engine.step_batch_threads(&mut wss, &mut refs, &frames, threads)?;
        Ok(())
    };
    for i in 0..3 {
        run(i)?;
    }
    let t = Instant::now();
    for i in 0..steps {
        run(3 + i)?;
    }
    let ms = t.elapsed().as_secs_f64() * 1e3 / steps as f64;
    Ok((ms, b as f64 * 1e3 / ms))
}

fn threads() -> String {
    std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default (physical cores)".into())
}

pub fn run(a: BenchArgs) -> Result<()> {
    let dev = candle_core::Device::Cpu;
    if a.grid {
        return grid(&a);
    }
    if let Some(w) = &a.weights {
        crate::weights::note_provenance(w);
        let file = w.display().to_string();
        let bytes = std::fs::read(w).with_context(|| format!("reading {file}"))?;
        if sage_model::io::weight_kind(&bytes, &file)? == sage_model::io::WeightKind::Regression {
            return regression(&bytes, &a, &file);
        }
    }
    let (cfg, tensors, what) = match (&a.weights, &a.preset) {
        (Some(w), _) => {
            let (c, t) = sage_model::io::load_tensors(w, &dev)?;
            (c, t, format!("weights {}", w.display()))
        }
        (None, Some(p)) => {
            let cfg = SageConfig::preset(p).with_context(|| {
                format!(
                    "unknown preset `{p}` (try {:?})",
                    sage_model::config::PRESETS
                )
            })?;
            let (_, vm) = SageModel::random(&cfg, 10, &dev)?;
            (
                cfg,
                sage_model::io::varmap_tensors(&vm),
                format!("preset {p}, random weights"),
            )
        }
        (None, None) => bail!("give --weights or --preset"),
    };
    let model = FastModel::new(&cfg, &tensors)?;
    let params = sage_model::io::inference_parameters(&cfg)?;
    println!(
        "{what}: {:.2} M inference parameters, {} denoiser evaluations per part, RAYON_NUM_THREADS={}",
        params as f64 / 1e6,
        model.evaluations(),
        threads()
    );
    if a.reference {
        let reference = SageModel::new(
            &cfg,
            candle_nn::VarBuilder::from_tensors(tensors.clone(), candle_core::DType::F32, &dev),
        )?;
        reference_times(&reference, a.frames.min(100), &a.batch)?;
    }
    let fl = flops_per_frame(&model)? as f64;
    let (peak, how) = core_peak();
    println!(
        "work: {:.2} MFLOP per frame (matrix products, attention, convolutions; counted by the engine)",
        fl / 1e6
    );
    println!("one core's peak: {peak:.1} GFLOP/s ({how})");
    println!("kernels: {}", sage_model::kernels::kernel_isa());
    let l = streaming_latency(&model, a.frames)?;
    let rate = |ms: f64| fl / (ms * 1e-3) / 1e9;
    println!(
        "streaming, batch 1: median {:.2} ms, p99 {:.2} ms, mean {:.2} ms per frame ({} frames) = {:.2} GFLOP/s, {:.1} % of one core's peak",
        l.median,
        l.p99,
        l.mean,
        a.frames,
        rate(l.median),
        100.0 * rate(l.median) / peak
    );
    for &b in &a.batch {
        let (ms, fps) = throughput(&model, b, a.batch_steps, a.threads)?;
        let g = rate(1e3 / fps);
        let cores = a.threads.clamp(1, b) as f64;
        println!(
            "batch {b:>3}, {} thread(s): {ms:.1} ms per step = {fps:.0} avatar-frames/s ({:.2} ms per avatar-frame) = {g:.2} GFLOP/s, {:.1} % of {} core(s)' peak",
            a.threads,
            1e3 / fps,
            100.0 * g / (peak * cores),
            cores
        );
    }
    Ok(())
}

/// Streaming latency of the regression baseline at batch 1, ms per frame: candle modules (it
/// has no hand-written engine), window assembly and canonicalisation included.
pub fn regression_latency<M: RegressionForward + ?Sized>(
    model: &M,
    frames: usize,
) -> Result<Latency> {
    let cfg = model.config();
    let t = cfg.window;
    let mut window: std::collections::VecDeque<[f32; FEATURE_DIM]> =
        std::iter::repeat_n(frame(0), t).collect();
    let mut ws = sage_model::fast::Workspace::default();
    let mut step = |i: usize| -> Result<()> {
        window.pop_front();
        window.push_back(frame(i));
        let mut w: Vec<f32> = window.iter().flatten().copied().collect();
        sage_model::input::canonicalize(&mut w, cfg.canonicalization);
        model.last_frames(&w, 1, &mut ws)?;
        Ok(())
    };
    for i in 0..20 {
        step(i)?;
    }
    let mut times = Vec::with_capacity(frames);
    for i in 0..frames {
        let t0 = Instant::now();
        step(20 + i)?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    Ok(stats(times))
}

/// `sage bench` of a regression-baseline weight file: its engine (as SAGE's), with `--reference`
/// also the candle module.
fn regression(bytes: &[u8], a: &BenchArgs, file: &str) -> Result<()> {
    let engine = sage_model::io::load_regression_engine(bytes, file)?;
    let cfg = &engine.config;
    let t = cfg.window;
    println!(
        "regression baseline {file}: {:.2} M parameters, RAYON_NUM_THREADS={}",
        cfg.parameters()? as f64 / 1e6,
        threads()
    );
    let candle = if a.reference {
        Some(sage_model::io::load_regression(bytes, file)?)
    } else {
        None
    };
    let paths: [(&str, Option<&dyn RegressionForward>); 2] = [
        ("engine", Some(&engine)),
        (
            "candle modules (reference)",
            candle.as_ref().map(|c| c as _),
        ),
    ];
    for (what, model) in paths {
        let Some(model) = model else { continue };
        let l = regression_latency(model, a.frames)?;
        println!(
            "{what}, streaming, batch 1: median {:.2} ms, p99 {:.2} ms, mean {:.2} ms per frame ({} frames)",
            l.median, l.p99, l.mean, a.frames
        );
        for &b in &a.batch {
            let x: Vec<f32> = (0..b * t).flat_map(frame).collect();
            let mut ws = sage_model::fast::Workspace::default();
            model.last_frames(&x, b, &mut ws)?;
            let t0 = Instant::now();
            for _ in 0..a.batch_steps {
                model.last_frames(&x, b, &mut ws)?;
            }
            let ms = t0.elapsed().as_secs_f64() * 1e3 / a.batch_steps as f64;
            println!(
                "{what}, batch {b:>3}: {ms:.1} ms per step ({:.2} ms per avatar-frame)",
                ms / b as f64
            );
        }
    }
    Ok(())
}

fn reference_times(model: &SageModel, n: usize, batches: &[usize]) -> Result<()> {
    let cfg = &model.config;
    let (t, h, l) = (cfg.window, cfg.window / 2, cfg.latent_dim);
    for &b in std::iter::once(&1usize).chain(batches) {
        let windows: Vec<f32> = (0..b * t).flat_map(frame).collect();
        let noise = vec![0.01f32; b * h * l];
        let runs = if b == 1 { n } else { (n / 10).max(3) };
        let mut times = Vec::with_capacity(runs);
        for _ in 0..runs {
            let t0 = Instant::now();
            let y = reference_windows(model, &windows, b, &noise, &noise)?;
            let mut st = model.refiner.zero_state(b, &model.device)?;
            model
                .refiner
                .step(
                    &candle_core::Tensor::from_vec(y, (b, sage_model::POSE_DIM), &model.device)?,
                    &mut st,
                )?
                .to_vec2::<f32>()?;
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        let s = stats(times);
        println!(
            "candle modules (reference), batch {b:>3}: median {:.2} ms per step ({:.2} ms per avatar-frame)",
            s.median,
            s.median / b as f64
        );
    }
    Ok(())
}

fn grid(a: &BenchArgs) -> Result<()> {
    let dev = candle_core::Device::Cpu;
    println!(
        "RAYON_NUM_THREADS={}; streaming batch 1, {} frames per row; seeded random weights\n",
        threads(),
        a.frames
    );
    println!(
        "| width | DiT blocks | decoder layers | DDIM steps (evaluations) | inference params (M) | median (ms) | p99 (ms) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for &w in &[64usize, 128, 256] {
        for &blocks in &[1usize, 2, 4, 6] {
            for &steps in &[2usize, 3, 5] {
                let cfg = SageConfig::small(
                    &format!("w{w}-b{blocks}-s{steps}"),
                    w,
                    blocks,
                    2,
                    w.min(192),
                    256,
                    steps,
                );
                let (_, vm) = SageModel::random(&cfg, 10, &dev)?;
                let (params, _) = SageModel::parameter_counts(&vm);
                let m = FastModel::new(&cfg, &sage_model::io::varmap_tensors(&vm))?;
                let l = streaming_latency(&m, a.frames)?;
                println!(
                    "| {w} | {blocks} | 2 | {steps} ({}) | {:.2} | {:.2} | {:.2} |",
                    m.evaluations(),
                    params as f64 / 1e6,
                    l.median,
                    l.p99
                );
            }
        }
    }
    Ok(())
}
