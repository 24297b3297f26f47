//! The accuracy of a reduced model rate, offline: the plugin's level of detail
//! (`SageAvatar::model_every = n`) runs the model on every n-th frame while the input window
//! still slides every frame, steps the refiner only on those frames, and shows the frames in
//! between interpolated between the model steps around them. [`estimate_clip_every`] does the
//! same on a whole clip, with the noise of every model step the one the full-rate run gives the
//! same frame (matched seeds), so the difference to [`crate::estimate_clip`] is the rate alone.

use crate::POSE_DIM;
use crate::estimator::{PoseEstimate, clip_outputs, to_pose};
use crate::fast::{FastModel, Workspace};
use candle_core::Result;
use sage_motion::features::SparseFeatures;

/// The frames of `n` that are model steps at one step every `every` frames: 0, every, 2·every, …
pub fn model_frames(n: usize, every: usize) -> impl Iterator<Item = usize> {
    (0..n).step_by(every.max(1))
}

/// [`crate::estimate_clip`] at one model step every `every` frames: the windows of the step
/// frames (each with its full-rate noise), the refiner over the steps only, and every other
/// frame interpolated ([`interpolate_steps`]). `every = 1` is exactly [`crate::estimate_clip`].
pub fn estimate_clip_every(
    model: &FastModel,
    features: &SparseFeatures,
    seed: u64,
    batch: usize,
    use_refiner: bool,
    every: usize,
) -> Result<Vec<PoseEstimate>> {
    let cfg = &model.config;
    let mut ws = Workspace::default();
    // every window is computed (offline, batched); a window's result depends only on its own
    // frames and noise, so the step frames' are what a stream running at 1/every would get
    let (unrefined, yaws) = clip_outputs(cfg, features, seed, batch, |w, b, nu, nl| {
        Ok(model.infer_windows(w, b, nu, nl, &mut ws))
    })?;
    let mut st: Vec<Vec<f32>> = vec![vec![0.0; cfg.refiner.hidden]; cfg.refiner.layers];
    let steps: Vec<(usize, PoseEstimate)> = model_frames(yaws.len(), every)
        .map(|i| {
            let u = &unrefined[i * POSE_DIM..(i + 1) * POSE_DIM];
            let r = if use_refiner {
                model.refine_step(u, 1, &mut st, &mut ws)
            } else {
                u.to_vec()
            };
            (i, to_pose(&r, u, yaws[i]))
        })
        .collect();
    Ok(interpolate_steps(&steps, yaws.len()))
}

/// `n` frames from the model steps `(frame, pose)` (frames increasing): a step frame is its
/// pose; a frame between two steps has every joint's rotation interpolated (slerp) by its place
/// between them, and the 6D outputs of the earlier step; frames after the last step hold it.
pub fn interpolate_steps(steps: &[(usize, PoseEstimate)], n: usize) -> Vec<PoseEstimate> {
    let mut out = Vec::with_capacity(n);
    for w in 0..steps.len() {
        let (i, ref p) = steps[w];
        match steps.get(w + 1) {
            Some((j, q)) => {
                out.push(p.clone());
                for f in i + 1..*j {
                    let t = (f - i) as f32 / (j - i) as f32;
                    let mut e = p.clone();
                    for (a, b) in e.local_rotations.iter_mut().zip(&q.local_rotations) {
                        *a = a.slerp(*b, t).normalize();
                    }
                    out.push(e);
                }
            }
            None => out.extend(std::iter::repeat_n(p.clone(), n.saturating_sub(i))),
        }
    }
    out.truncate(n);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SageConfig;
    use candle_core::Device;
    use glam::Quat;

    #[test]
    fn every_frame_is_the_full_rate_estimate_and_two_interpolates_between_steps() {
        let cfg = SageConfig::preset("tiny").unwrap();
        let (_, vm) = crate::model::SageModel::random(&cfg, 3, &Device::Cpu).unwrap();
        let model = FastModel::new(&cfg, &crate::io::varmap_tensors(&vm)).unwrap();
        let n = 40;
        let data: Vec<f32> = (0..n * 54)
            .map(|i| ((i * 37) % 101) as f32 * 0.01)
            .collect();
        let f = SparseFeatures { data };
        // every = 1 is the full-rate estimate: what a stream pushed frame by frame gives
        let full = estimate_clip_every(&model, &f, 7, 16, true, 1).unwrap();
        assert_eq!(full.len(), n);
        let mut stream = crate::Estimator::new(std::sync::Arc::new(model.clone()), 7);
        for (i, q) in full.iter().enumerate() {
            let frame: [f32; 54] = f.frame(i).try_into().unwrap();
            let p = stream.push_features(&frame).unwrap();
            let d = p
                .rot6d
                .iter()
                .zip(&q.rot6d)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max);
            assert!(
                d <= 1e-5,
                "every = 1: frame {i} differs by {d} from the stream"
            );
        }
        let half = estimate_clip_every(&model, &f, 7, 16, true, 2).unwrap();
        assert_eq!(half.len(), n);
        // frame 0 is a step with the refiner's first step: the same as at full rate
        assert_eq!(half[0], full[0]);
        // the refiner steps only on the model frames, so later steps differ from full rate, and
        // a frame between two steps lies halfway between them, joint by joint
        for f in (1..n - 1).step_by(2) {
            for j in 0..22 {
                let (a, b, m) = (
                    half[f - 1].local_rotations[j],
                    half[f + 1].local_rotations[j],
                    half[f].local_rotations[j],
                );
                let want: Quat = a.slerp(b, 0.5);
                // 2·asin|(w⁻¹m).xyz|: well conditioned (angle_between's acos is not below 3e-4)
                let d = 2.0 * (want.inverse() * m).xyz().length().min(1.0).asin();
                assert!(d < 1e-5, "frame {f} joint {j}: {d} rad from halfway");
            }
        }
        // the last frame (odd) holds the last step
        assert_eq!(half[n - 1].local_rotations, half[n - 2].local_rotations);
    }
}
