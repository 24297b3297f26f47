//! The inference engine: the same forward pass as the candle modules, on plain `f32` buffers
//! with the kernels of [`crate::kernels`] (a matrix product against weights transposed once at
//! load, vectorised activations; AVX2+FMA when the CPU has them), for the hot path of a game
//! frame.
//!
//! At batch 1 the networks are small enough that candle's per-operation overhead (a few µs per
//! tensor op, hundreds of ops per frame) dominates; this engine runs the same arithmetic with
//! weights copied once into the kernels' layout and a workspace that is reused between calls, so
//! the per-frame path does no allocation after the first frame. It also computes only what
//! inference keeps: the decoder's last output frame (the transposed convolution's last frame
//! depends on the last latent frame only), and it skips a final DDIM step whose update does not
//! depend on the model. Tests hold it equal to the candle modules (≤ 1e-4).
//!
//! One file per candle module file: `fast/nn.rs` for [`crate::nn`] (the layers),
//! `fast/diffusion.rs` for [`crate::diffusion`], `fast/decoder.rs` for [`crate::decoder`],
//! `fast/refiner.rs` for [`crate::refiner`], `fast/baseline.rs` for [`crate::baseline`], and
//! `fast/model.rs` for [`crate::model`] (the stages and the refiner together).

mod baseline;
mod decoder;
mod diffusion;
mod model;
mod nn;
mod refiner;

pub use baseline::FastRegressor;
pub use model::FastModel;

/// Counting the floating-point work the engine does: 2 FLOPs per multiply-add in its matrix
/// products, attention and time convolutions (elementwise work — norms, activations, softmax,
/// the DDIM update — is not counted; it is a few percent of the products). Off unless a
/// [`flops::count`] is running on the thread; one thread-local check per product otherwise.
pub mod flops {
    use std::cell::Cell;

    thread_local! {
        static COUNT: Cell<Option<u64>> = const { Cell::new(None) };
    }

    /// Adds `n` FLOPs to the running count of this thread, if any.
    #[inline]
    pub(crate) fn add(n: usize) {
        COUNT.with(|c| {
            if let Some(v) = c.get() {
                c.set(Some(v + n as u64));
            }
        });
    }

    /// Runs `f` and returns its result with the FLOPs the engine did in it on this thread.
    pub fn count<R>(f: impl FnOnce() -> R) -> (R, u64) {
        let outer = COUNT.with(|c| c.replace(Some(0)));
        let r = f();
        let n = COUNT.with(|c| c.get()).unwrap_or(0);
        // a count running outside this one goes on with this one's work in it
        COUNT.with(|c| c.set(outer.map(|o| o + n)));
        (r, n)
    }
}

/// Reusable buffers (one per thread of inference).
#[derive(Clone, Debug, Default)]
pub struct Workspace {
    a: Vec<f32>,
    cond: Vec<f32>,
    condp: Vec<f32>,
    cat: Vec<f32>,
    lat_in: Vec<f32>,
    aligned: Vec<f32>,
    h: Vec<f32>,
    n: Vec<f32>,
    qkv: Vec<f32>,
    att: Vec<f32>,
    tmp: Vec<f32>,
    mlp: Vec<f32>,
    x0: Vec<f32>,
    scores: Vec<f32>,
    gi: Vec<f32>,
    gh: Vec<f32>,
}
