//! Training windows: random 20-frame crops of the training clips, augmented on the fly
//! (speed, mirror, yaw), turned into the model's inputs and targets.
//!
//! A window ending at frame `t` needs frames `t−20..=t` of the clip (one before the window for
//! the velocities). Each window draws its own augmentation, so an epoch sees every clip many
//! times in different variants, as the official `TRAIN_DATASET_REPEAT_TIMES` does with crops.

use crate::POSE_DIM;
use crate::config::Canonicalization;
use crate::input::canonicalize;
use candle_core::{Device, Result, Tensor};
use glam::{Quat, Vec3};
use rand::{Rng, SeedableRng};
use sage_body::rotation::{quat_to_rot6d, rot6d_to_quat};
use sage_body::{NUM_JOINTS, Skeleton};
use sage_motion::Clip;
use sage_motion::dataset::{Augment, change_speed, mirror, rotate_yaw};
use sage_motion::features::{FEATURE_DIM, SparseFeatures};
use std::collections::BTreeMap;

/// A batch of windows.
#[derive(Clone, Debug)]
pub struct Batch {
    /// Sparse input `(B, T, 3, 18)`, canonicalised.
    pub sparse: Tensor,
    /// Local 6D rotations `(B, T, 22, 6)` (root orientation canonicalised like the input).
    pub rot6d: Tensor,
    /// Ground-truth joint positions of the last frame relative to the root `(B, 22, 3)`.
    pub pos_last: Tensor,
    /// Ground-truth tracker positions of the last frame `(B, 3, 3)`: head, left, right wrist,
    /// canonicalised.
    pub trackers_last: Tensor,
}

/// Samples windows from clips.
#[derive(Clone, Debug)]
pub struct WindowSampler {
    clips: Vec<Clip>,
    weights: Vec<f64>,
    /// Set by [`Self::with_mix`]: per-dataset shares are in force.
    mixed: bool,
    /// Usable windows of all clips (every start frame once).
    windows_total: usize,
    /// Window length.
    pub window: usize,
    /// Augmentations.
    pub augment: Augment,
    /// Input canonicalisation.
    pub canonicalization: Canonicalization,
    skeleton: Skeleton,
}

impl WindowSampler {
    /// Clips shorter than the window + 1 are dropped. Clips are drawn in proportion to their
    /// usable windows.
    pub fn new(
        clips: Vec<Clip>,
        window: usize,
        augment: Augment,
        canonicalization: Canonicalization,
    ) -> Self {
        let clips: Vec<Clip> = clips
            .into_iter()
            .filter(|c| c.num_frames() > window + 2)
            .collect();
        let weights = clips
            .iter()
            .map(|c| (c.num_frames() - window - 1) as f64)
            .collect();
        let windows_total = clips.iter().map(|c| c.num_frames() - window - 1).sum();
        Self {
            clips,
            weights,
            mixed: false,
            windows_total,
            window,
            augment,
            canonicalization,
            skeleton: Skeleton::smpl_mean(),
        }
    }

    /// Number of clips.
    pub fn num_clips(&self) -> usize {
        self.clips.len()
    }

    /// The clips windows are drawn from.
    pub fn clips(&self) -> &[Clip] {
        &self.clips
    }

    /// Mixes datasets: each dataset tag ([`Clip::dataset`]) gets `mix[tag] / Σ mix` of the
    /// windows, and within a tag clips are drawn in proportion to their usable windows (as
    /// without a mix). Every tag among the clips must be in `mix` with a weight ≥ 0, and at
    /// least one weight must be > 0. With weights proportional to each tag's windows this is
    /// the same as no mix.
    pub fn with_mix(mut self, mix: &BTreeMap<String, f64>) -> std::result::Result<Self, String> {
        let mut per_tag: BTreeMap<&str, f64> = BTreeMap::new();
        for (c, w) in self.clips.iter().zip(&self.weights) {
            *per_tag.entry(c.dataset.as_str()).or_default() += w;
        }
        for tag in per_tag.keys() {
            match mix.get(*tag) {
                Some(w) if w.is_finite() && *w >= 0.0 => {}
                Some(w) => return Err(format!("mix weight of `{tag}` is {w}; it must be ≥ 0")),
                None => {
                    return Err(format!(
                        "the clips include dataset `{tag}`, which the mix does not name (mix: {})",
                        mix.keys().cloned().collect::<Vec<_>>().join(", ")
                    ));
                }
            }
        }
        let total: f64 = per_tag.keys().map(|t| mix[*t]).sum();
        if total <= 0.0 {
            return Err("every mix weight is 0".into());
        }
        let scale: BTreeMap<String, f64> = per_tag
            .iter()
            .map(|(t, windows)| (t.to_string(), mix[*t] / total / windows))
            .collect();
        for (c, w) in self.clips.iter().zip(self.weights.iter_mut()) {
            *w *= scale[&c.dataset];
        }
        self.mixed = true;
        Ok(self)
    }

    /// The share of windows each dataset tag gets.
    pub fn dataset_shares(&self) -> BTreeMap<String, f64> {
        let total: f64 = self.weights.iter().sum();
        let mut out: BTreeMap<String, f64> = BTreeMap::new();
        for (c, w) in self.clips.iter().zip(&self.weights) {
            *out.entry(c.dataset.clone()).or_default() += w / total;
        }
        out
    }

    /// The index of the clip the next window comes from (what [`Self::window`] draws first).
    pub fn pick_clip(&self, rng: &mut impl Rng) -> usize {
        let total: f64 = self.weights.iter().sum();
        let mut pick = rng.random_range(0.0..total);
        let mut ci = 0;
        while ci + 1 < self.weights.len() && pick >= self.weights[ci] {
            pick -= self.weights[ci];
            ci += 1;
        }
        ci
    }

    /// Windows in one pass over the data (every start frame once).
    pub fn windows_per_epoch(&self) -> usize {
        self.windows_total
    }

    /// One augmented window: `(features T×54, rot6d T×22×6, positions rel. root 22×3, trackers 3×3)`.
    pub fn window(&self, rng: &mut impl Rng) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
        let ci = self.pick_clip(rng);
        let clip = &self.clips[ci];
        let t = self.window;
        let a = &self.augment;
        let speed = if a.speed[1] > a.speed[0] {
            rng.random_range(a.speed[0]..=a.speed[1])
        } else {
            1.0
        };
        // raw frames needed for t + 1 output frames at this speed
        let need = (((t + 1) as f32 * speed).ceil() as usize + 1).min(clip.num_frames());
        let start = rng.random_range(0..=clip.num_frames() - need);
        let mut seg = clip.slice(start..start + need);
        if (speed - 1.0).abs() > 1e-6 {
            seg = change_speed(&seg, speed);
        }
        let seg = seg.slice(0..(t + 1).min(seg.num_frames()));
        let mut seg = if a.mirror_prob > 0.0 && rng.random::<f32>() < a.mirror_prob {
            mirror(&seg)
        } else {
            seg
        };
        if a.yaw_deg > 0.0 {
            seg = rotate_yaw(&seg, rng.random_range(-a.yaw_deg..=a.yaw_deg).to_radians());
        }
        // pad at the front if a fast speed made the segment short (rare, very short clips)
        while seg.num_frames() < t + 1 {
            seg.local_rotations.insert(0, seg.local_rotations[0]);
            seg.root_translation.insert(0, seg.root_translation[0]);
        }
        let feats = SparseFeatures::from_clip(&seg, &self.skeleton); // t frames
        let mut f = feats.data;
        let yaw = canonicalize(&mut f, self.canonicalization);
        let turn = Quat::from_rotation_z(-yaw);
        let mut rot = Vec::with_capacity(t * NUM_JOINTS * 6);
        for r in &seg.local_rotations[1..] {
            for (j, q) in r.iter().enumerate() {
                let q = if j == 0 { turn * *q } else { *q };
                rot.extend(quat_to_rot6d(q));
            }
        }
        let last = seg.local_rotations[t];
        let mut l = last;
        l[0] = turn * l[0];
        let fk = sage_body::forward_kinematics(&self.skeleton, &l, Vec3::ZERO);
        let pos: Vec<f32> = fk.positions.iter().flat_map(|p| p.to_array()).collect();
        let lf = &f[(t - 1) * FEATURE_DIM..t * FEATURE_DIM];
        let trackers: Vec<f32> = (0..3)
            .flat_map(|k| lf[k * 18 + 12..k * 18 + 15].to_vec())
            .collect();
        (f, rot, pos, trackers)
    }

    /// A batch of `b` windows drawn with the RNG seeded by `seed` (so step `k` of a run is the
    /// same batch whenever it is drawn: resumable, reproducible).
    pub fn batch(&self, b: usize, seed: u64, dev: &Device) -> Result<Batch> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let (mut f, mut r, mut p, mut k) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for _ in 0..b {
            let (a, bb, c, d) = self.window(&mut rng);
            f.extend(a);
            r.extend(bb);
            p.extend(c);
            k.extend(d);
        }
        let t = self.window;
        Ok(Batch {
            sparse: Tensor::from_vec(f, (b, t, 3, 18), dev)?,
            rot6d: Tensor::from_vec(r, (b, t, NUM_JOINTS, 6), dev)?,
            pos_last: Tensor::from_vec(p, (b, NUM_JOINTS, 3), dev)?,
            trackers_last: Tensor::from_vec(k, (b, 3, 3), dev)?,
        })
    }
}

impl WindowSampler {
    /// A sequence for the refiner: `len` consecutive windows of one augmented clip segment —
    /// `(windows len×T×54, targets len×132)`, each target the last frame of its window in that
    /// window's canonical frame. Deterministic in `seed`.
    pub fn sequence(&self, len: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let t = self.window;
        // the longest clip segment available, up to len + t frames
        // uniform over clips without a mix (as always); under a mix, drawn as for windows
        let ci = if self.mixed {
            self.pick_clip(&mut rng)
        } else {
            rng.random_range(0..self.clips.len())
        };
        let clip = &self.clips[ci];
        let n = (len + t).min(clip.num_frames());
        let start = rng.random_range(0..=clip.num_frames() - n);
        let mut seg = clip.slice(start..start + n);
        let a = &self.augment;
        if a.mirror_prob > 0.0 && rng.random::<f32>() < a.mirror_prob {
            seg = mirror(&seg);
        }
        if a.yaw_deg > 0.0 {
            seg = rotate_yaw(&seg, rng.random_range(-a.yaw_deg..=a.yaw_deg).to_radians());
        }
        let feats = SparseFeatures::from_clip(&seg, &self.skeleton); // n − 1 frames
        let m = feats.num_frames();
        let mut windows = Vec::with_capacity(m * t * FEATURE_DIM);
        let mut targets = Vec::with_capacity(m * POSE_DIM);
        for i in 0..m {
            let mut w: Vec<f32> = (0..t)
                .flat_map(|k| feats.frame((i + k + 1).saturating_sub(t)).to_vec())
                .collect();
            let yaw = canonicalize(&mut w, self.canonicalization);
            windows.extend(w);
            let turn = Quat::from_rotation_z(-yaw);
            for (j, q) in seg.local_rotations[i + 1].iter().enumerate() {
                let q = if j == 0 { turn * *q } else { *q };
                targets.extend(quat_to_rot6d(q));
            }
        }
        (windows, targets)
    }
}

/// Decodes a 132-D 6D pose into quaternions (for evaluation).
pub fn rot6d_to_quats(v: &[f32]) -> [Quat; NUM_JOINTS] {
    std::array::from_fn(|j| {
        let r: [f32; 6] = v[6 * j..6 * j + 6].try_into().expect("6 values");
        rot6d_to_quat(&r)
    })
}
