//! AMASS `.npz` import, for users who hold AMASS (it is licensed: never commit it).
//!
//! Reads `poses` (N × ≥66 axis-angle, the first 66 values being the root orientation and the 21
//! body joints, as in SMPL-H's 156), `trans` (N × 3) and `mocap_framerate` (scalar), as `f32` or
//! `f64`. Files without `mocap_framerate` (e.g. CMU `shape.npz`) are not motion and are refused with
//! [`AmassError::NotMotion`]. The clip is resampled to 60 fps (stride 2 for 120 fps, as SAGE does).
//!
//! **Pelvis offset.** AMASS `trans` is the body model's origin, not the pelvis. In SMPL the root
//! rotation turns the body about the pelvis joint, so the pelvis sits at `trans + J0`, with `J0`
//! the zero-pose pelvis joint of the body model (betas zero here, as SAGE evaluates), *not*
//! rotated by `root_orient`. [`AmassOptions::pelvis_offset`] defaults to
//! [`DEFAULT_PELVIS_OFFSET`], an approximation of the SMPL-H male zero-beta `J0`; pass your body
//! model's exact value if you have it. Metrics align the root to the head, so this constant only
//! moves clips as a whole.

use crate::clip::{Clip, MODEL_FPS};
use glam::{Quat, Vec3};
use sage_body::NUM_JOINTS;
use sage_body::rotation::axis_angle_to_quat;
use std::io::Read;
use std::path::Path;

/// Approximate zero-beta SMPL-H male pelvis joint in the body model's coordinates (metres).
pub const DEFAULT_PELVIS_OFFSET: Vec3 = Vec3::new(0.0, -0.22, 0.028);

/// Options for [`load_amass_npz`].
#[derive(Clone, Debug)]
pub struct AmassOptions {
    /// `J0`, see the module docs.
    pub pelvis_offset: Vec3,
    /// Output frame rate.
    pub fps: f32,
}

impl Default for AmassOptions {
    fn default() -> Self {
        Self {
            pelvis_offset: DEFAULT_PELVIS_OFFSET,
            fps: MODEL_FPS,
        }
    }
}

/// Why an `.npz` could not be imported.
#[derive(Debug, thiserror::Error)]
pub enum AmassError {
    /// Not readable as a zip of `.npy` arrays.
    #[error("{0}: not a readable .npz: {1}")]
    Format(String, String),
    /// No `mocap_framerate` (a shape file, not motion).
    #[error("{0}: no `mocap_framerate`, not a motion file (e.g. a shape.npz)")]
    NotMotion(String),
    /// An array is missing or has the wrong shape or values.
    #[error("{0}: {1}")]
    Bad(String, String),
}

/// An array's shape and its values as `f64`.
type NpyArray = (Vec<u64>, Vec<f64>);

fn read_array(
    zip: &mut zip::ZipArchive<std::fs::File>,
    name: &str,
    file: &str,
) -> Result<Option<NpyArray>, AmassError> {
    let fmt = |e: String| AmassError::Format(file.to_string(), e);
    let entry = format!("{name}.npy");
    let mut bytes = Vec::new();
    match zip.by_name(&entry) {
        Ok(mut f) => {
            f.read_to_end(&mut bytes)
                .map_err(|e| fmt(format!("{entry}: {e}")))?;
        }
        Err(zip::result::ZipError::FileNotFound) => return Ok(None),
        Err(e) => return Err(fmt(format!("{entry}: {e}"))),
    }
    let npy = npyz::NpyFile::new(&bytes[..]).map_err(|e| fmt(format!("{entry}: {e}")))?;
    let shape = npy.shape().to_vec();
    let values: Vec<f64> = match npy.dtype() {
        npyz::DType::Plain(t) if t.type_char() == npyz::TypeChar::Float && t.size_field() == 8 => {
            npy.into_vec::<f64>()
                .map_err(|e| fmt(format!("{entry}: {e}")))?
        }
        npyz::DType::Plain(t) if t.type_char() == npyz::TypeChar::Float && t.size_field() == 4 => {
            npy.into_vec::<f32>()
                .map_err(|e| fmt(format!("{entry}: {e}")))?
                .into_iter()
                .map(f64::from)
                .collect()
        }
        other => {
            return Err(AmassError::Bad(
                file.to_string(),
                format!(
                    "`{name}` has dtype {}, expected float32 or float64",
                    other.descr()
                ),
            ));
        }
    };
    Ok(Some((shape, values)))
}

/// Loads an AMASS `.npz` into a 60 fps clip named `name`.
pub fn load_amass_npz(
    path: impl AsRef<Path>,
    name: &str,
    subject: &str,
    opts: &AmassOptions,
) -> Result<Clip, AmassError> {
    let path = path.as_ref();
    let file = path.display().to_string();
    let f =
        std::fs::File::open(path).map_err(|e| AmassError::Format(file.clone(), e.to_string()))?;
    let mut zip =
        zip::ZipArchive::new(f).map_err(|e| AmassError::Format(file.clone(), e.to_string()))?;
    let bad = |m: String| AmassError::Bad(file.clone(), m);
    let Some((_, fr)) = read_array(&mut zip, "mocap_framerate", &file)? else {
        return Err(AmassError::NotMotion(file));
    };
    let fps = *fr
        .first()
        .ok_or_else(|| bad("`mocap_framerate` is empty".into()))?;
    if !(fps.is_finite() && fps > 0.0) {
        return Err(bad(format!("`mocap_framerate` is {fps}")));
    }
    let (ps, poses) =
        read_array(&mut zip, "poses", &file)?.ok_or_else(|| bad("no `poses` array".into()))?;
    let (ts, trans) =
        read_array(&mut zip, "trans", &file)?.ok_or_else(|| bad("no `trans` array".into()))?;
    if ps.len() != 2 || ps[1] < 66 {
        return Err(bad(format!("`poses` has shape {ps:?}, expected (N, >=66)")));
    }
    if ts.len() != 2 || ts[1] != 3 || ts[0] != ps[0] {
        return Err(bad(format!(
            "`trans` has shape {ts:?}, expected ({}, 3)",
            ps[0]
        )));
    }
    let n = ps[0] as usize;
    let width = ps[1] as usize;
    if n == 0 {
        return Err(bad("no frames".into()));
    }
    if poses.iter().chain(&trans).any(|v| !v.is_finite()) {
        return Err(bad("non-finite values in `poses` or `trans`".into()));
    }
    let mut rots = Vec::with_capacity(n);
    let mut root = Vec::with_capacity(n);
    for i in 0..n {
        let row = &poses[i * width..i * width + 66];
        let mut r = [Quat::IDENTITY; NUM_JOINTS];
        for (j, q) in r.iter_mut().enumerate() {
            let aa = Vec3::new(
                row[3 * j] as f32,
                row[3 * j + 1] as f32,
                row[3 * j + 2] as f32,
            );
            *q = axis_angle_to_quat(aa);
        }
        rots.push(r);
        let t = Vec3::new(
            trans[3 * i] as f32,
            trans[3 * i + 1] as f32,
            trans[3 * i + 2] as f32,
        );
        root.push(t + opts.pelvis_offset);
    }
    let clip = Clip {
        name: name.to_string(),
        subject: subject.to_string(),
        source: file,
        dataset: String::new(),
        fps: fps as f32,
        local_rotations: rots,
        root_translation: root,
    };
    // SAGE subsamples by an integer stride round(fr / 60); do the same when it is exact.
    let stride = (fps / opts.fps as f64).round() as usize;
    if stride >= 1 && ((fps / stride as f64) - opts.fps as f64).abs() < 1e-3 {
        let idx: Vec<usize> = (0..n).step_by(stride).collect();
        return Ok(Clip {
            fps: opts.fps,
            local_rotations: idx.iter().map(|&i| clip.local_rotations[i]).collect(),
            root_translation: idx.iter().map(|&i| clip.root_translation[i]).collect(),
            ..clip
        });
    }
    Ok(clip.resample(opts.fps))
}

/// Writes a minimal AMASS-style `.npz` (`poses` N×156 f64, `trans` N×3 f64, `mocap_framerate`);
/// for tests and for exporting clips to Python tools.
pub fn write_amass_npz(
    path: impl AsRef<Path>,
    clip: &Clip,
    pelvis_offset: Vec3,
) -> std::io::Result<()> {
    use npyz::WriterBuilder;
    use std::io::Write;
    let n = clip.num_frames() as u64;
    let mut poses = Vec::with_capacity(clip.num_frames() * 156);
    let mut trans = Vec::with_capacity(clip.num_frames() * 3);
    for (r, t) in clip.local_rotations.iter().zip(&clip.root_translation) {
        for q in r {
            let aa = sage_body::rotation::quat_to_axis_angle(*q);
            poses.extend([aa.x as f64, aa.y as f64, aa.z as f64]);
        }
        poses.extend(std::iter::repeat_n(0.0f64, 156 - 66));
        let o = *t - pelvis_offset;
        trans.extend([o.x as f64, o.y as f64, o.z as f64]);
    }
    let npy = |shape: &[u64], data: &[f64]| -> std::io::Result<Vec<u8>> {
        let mut buf = Vec::new();
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(shape)
            .writer(&mut buf)
            .begin_nd()?;
        w.extend(data.iter().copied())?;
        w.finish()?;
        Ok(buf)
    };
    let f = std::fs::File::create(path)?;
    let mut z = zip::ZipWriter::new(f);
    let opts = zip::write::SimpleFileOptions::default();
    for (name, bytes) in [
        ("poses.npy", npy(&[n, 156], &poses)?),
        ("trans.npy", npy(&[n, 3], &trans)?),
        ("mocap_framerate.npy", npy(&[], &[clip.fps as f64])?),
    ] {
        z.start_file(name, opts).map_err(std::io::Error::other)?;
        z.write_all(&bytes)?;
    }
    z.finish().map_err(std::io::Error::other)?;
    Ok(())
}
