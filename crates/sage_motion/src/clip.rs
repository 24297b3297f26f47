//! The motion clip every importer produces: SMPL-22 local rotations and the pelvis position in
//! the model frame (Z up, metres), at a fixed frame rate (60 fps after import).

use glam::{Quat, Vec3};
use sage_body::{FkFrame, NUM_JOINTS, Skeleton, forward_kinematics_clip};
use serde::{Deserialize, Serialize};

/// The frame rate SAGE works at.
pub const MODEL_FPS: f32 = 60.0;

/// A motion clip on the SMPL-22 skeleton.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Clip {
    /// Clip name, unique within a dataset (for CMU: the trial id, e.g. `02_01`).
    pub name: String,
    /// Subject or performer (for CMU: the subject number, e.g. `02`).
    pub subject: String,
    /// Where it came from (a path relative to the import root, or a description).
    pub source: String,
    /// The dataset it belongs to (`sage data prepare --tag`, e.g. `cmu`, `bandai2`): statistics
    /// and training mix by it. Empty in files written before tags existed.
    #[serde(default)]
    pub dataset: String,
    /// Frames per second.
    pub fps: f32,
    /// Local (parent-relative) joint rotations per frame; joint 0 is the global root orientation.
    pub local_rotations: Vec<[Quat; NUM_JOINTS]>,
    /// Pelvis (joint 0) position per frame in the model frame, metres.
    pub root_translation: Vec<Vec3>,
}

/// A clip that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClipError {
    /// Rotation and translation counts differ.
    #[error("clip `{0}`: {1} rotation frames but {2} translation frames")]
    LengthMismatch(String, usize, usize),
    /// A value is NaN or infinite, or a quaternion is not unit length.
    #[error("clip `{0}`: frame {1} has a non-finite or non-unit value")]
    BadValue(String, usize),
    /// The frame rate is not positive.
    #[error("clip `{0}`: frame rate {1} is not positive")]
    BadFps(String, f32),
}

impl Clip {
    /// Number of frames.
    pub fn num_frames(&self) -> usize {
        self.local_rotations.len()
    }

    /// Duration in seconds (`frames / fps`).
    pub fn duration(&self) -> f32 {
        self.num_frames() as f32 / self.fps
    }

    /// Checks lengths, frame rate and that every value is finite and every rotation unit length.
    pub fn validate(&self) -> Result<(), ClipError> {
        if self.local_rotations.len() != self.root_translation.len() {
            return Err(ClipError::LengthMismatch(
                self.name.clone(),
                self.local_rotations.len(),
                self.root_translation.len(),
            ));
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(ClipError::BadFps(self.name.clone(), self.fps));
        }
        for (f, (r, t)) in self
            .local_rotations
            .iter()
            .zip(&self.root_translation)
            .enumerate()
        {
            let ok = t.is_finite()
                && r.iter()
                    .all(|q| q.is_finite() && (q.length_squared() - 1.0).abs() < 1e-3);
            if !ok {
                return Err(ClipError::BadValue(self.name.clone(), f));
            }
        }
        Ok(())
    }

    /// Forward kinematics of every frame.
    pub fn fk(&self, skeleton: &Skeleton) -> Vec<FkFrame> {
        forward_kinematics_clip(skeleton, &self.local_rotations, &self.root_translation)
    }

    /// Frames `range` as a new clip (same name).
    pub fn slice(&self, range: std::ops::Range<usize>) -> Clip {
        Clip {
            local_rotations: self.local_rotations[range.clone()].to_vec(),
            root_translation: self.root_translation[range].to_vec(),
            ..self.clone()
        }
    }

    /// The pose at time `t` seconds (clamped to the clip), slerp/lerp between frames.
    pub fn sample(&self, t: f32) -> ([Quat; NUM_JOINTS], Vec3) {
        let n = self.num_frames();
        let x = (t * self.fps).clamp(0.0, (n - 1) as f32);
        let i = (x.floor() as usize).min(n - 1);
        let k = (i + 1).min(n - 1);
        let a = x - i as f32;
        let (r0, r1) = (&self.local_rotations[i], &self.local_rotations[k]);
        let mut r = [Quat::IDENTITY; NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            r[j] = r0[j].slerp(r1[j], a).normalize();
        }
        (
            r,
            self.root_translation[i].lerp(self.root_translation[k], a),
        )
    }

    /// Resampled to `fps` by time: slerp for rotations, linear for the translation. The output
    /// covers `[0, duration of the first to last frame]`; frame `k` is at `k / fps` seconds.
    pub fn resample(&self, fps: f32) -> Clip {
        let n = self.num_frames();
        if n == 0 || (fps - self.fps).abs() < 1e-6 {
            return Clip {
                fps,
                ..self.clone()
            };
        }
        let span = (n - 1) as f64 / self.fps as f64;
        let out_n = (span * fps as f64 + 1e-6).floor() as usize + 1;
        let mut rots = Vec::with_capacity(out_n);
        let mut trans = Vec::with_capacity(out_n);
        for k in 0..out_n {
            let (r, t) = self.sample(k as f32 / fps);
            rots.push(r);
            trans.push(t);
        }
        Clip {
            fps,
            local_rotations: rots,
            root_translation: trans,
            ..self.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(n: usize, fps: f32) -> Clip {
        Clip {
            name: "ramp".into(),
            subject: "s".into(),
            source: "test".into(),
            dataset: String::new(),
            fps,
            local_rotations: (0..n)
                .map(|i| {
                    let mut r = [Quat::IDENTITY; NUM_JOINTS];
                    r[18] = Quat::from_rotation_y(0.01 * i as f32);
                    r
                })
                .collect(),
            root_translation: (0..n).map(|i| Vec3::new(i as f32, 0.0, 1.0)).collect(),
        }
    }

    #[test]
    fn resample_120_to_60_takes_every_other_frame() {
        let c = ramp(11, 120.0);
        let r = c.resample(60.0);
        assert_eq!(r.num_frames(), 6);
        for k in 0..6 {
            assert!(r.root_translation[k].abs_diff_eq(c.root_translation[2 * k], 1e-5));
            assert!(r.local_rotations[k][18].abs_diff_eq(c.local_rotations[2 * k][18], 1e-5));
        }
        r.validate().unwrap();
    }

    #[test]
    fn resample_interpolates_between_frames() {
        let c = ramp(4, 30.0);
        let r = c.resample(60.0);
        assert_eq!(r.num_frames(), 7);
        assert!(r.root_translation[1].abs_diff_eq(Vec3::new(0.5, 0.0, 1.0), 1e-5));
        let want = Quat::from_rotation_y(0.005);
        assert!(r.local_rotations[1][18].abs_diff_eq(want, 1e-5));
    }

    #[test]
    fn validate_catches_bad_values() {
        let mut c = ramp(3, 60.0);
        c.root_translation[1].x = f32::NAN;
        assert_eq!(c.validate(), Err(ClipError::BadValue("ramp".into(), 1)));
        let mut c = ramp(3, 60.0);
        c.root_translation.pop();
        assert!(matches!(c.validate(), Err(ClipError::LengthMismatch(..))));
        let mut c = ramp(3, 60.0);
        c.local_rotations[2][3] = Quat::from_xyzw(0.0, 0.0, 0.0, 2.0);
        assert!(c.validate().is_err());
    }
}
