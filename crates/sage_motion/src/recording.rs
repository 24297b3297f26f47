//! Tracker recordings: a documented, versioned, timestamped file of head / left hand / right hand
//! poses, optionally with the ground-truth body pose.
//!
//! ## Format (`.sagerec`, version 1)
//!
//! [JSON Lines](https://jsonlines.org): UTF-8, one JSON object per line, so a recorder can append
//! and flush frame by frame and a crash loses at most the line being written.
//!
//! Line 1, the header:
//! ```json
//! {"format":"sage-recording","version":1,"pose_kind":"joint","source":"02_01","description":"..."}
//! ```
//! * `pose_kind`: `"joint"` — each pose is the SMPL joint's own frame (head 15, wrists 20/21), as
//!   synthesised from mocap; or `"device"` — OpenXR view (head) and grip (hands) poses, which the
//!   plugin maps to joint frames by its documented offsets.
//!
//! Every further line, one frame:
//! ```json
//! {"t":0.016667,"head":[px,py,pz,qx,qy,qz,qw],"left":[...],"right":[...],"valid":[true,true,true],
//!  "gt":{"root":[x,y,z],"rot":[[qx,qy,qz,qw], ... 22]}}
//! ```
//! * `t`: seconds since the start, strictly increasing (any rate; not necessarily 60 Hz).
//! * poses: position (metres) and unit quaternion in the **Bevy frame** (right-handed, Y up).
//! * `valid`: per tracker; an invalid pose is kept as written but must not be used.
//! * `gt` (optional): ground truth on the SMPL mean skeleton — 22 local joint rotations, the
//!   root's (joint 0) orientation and position in the Bevy frame.
//!
//! Readers reject a wrong `format`, an unknown `version`, malformed lines, non-finite values,
//! non-unit quaternions on valid poses and non-increasing times, naming the line. A final line
//! cut short (a recorder that died mid-write) is dropped with a warning instead: everything
//! before it is kept.

use crate::clip::Clip;
use glam::{Quat, Vec3};
use sage_body::{
    NUM_JOINTS, Skeleton, bevy_to_model_pos, bevy_to_model_rot, model_to_bevy_pos,
    model_to_bevy_rot,
};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, Write};
use std::path::Path;

/// The `format` tag of line 1.
pub const FORMAT_TAG: &str = "sage-recording";
/// The version this build writes and reads.
pub const VERSION: u32 = 1;

/// What the poses are.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PoseKind {
    /// The SMPL joints' own frames (recordings synthesised from mocap).
    Joint,
    /// OpenXR view / grip poses.
    Device,
}

/// The header line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecordingHeader {
    /// Always [`FORMAT_TAG`].
    pub format: String,
    /// Format version.
    pub version: u32,
    /// What the poses are.
    pub pose_kind: PoseKind,
    /// Where it came from (clip name, device, ...).
    #[serde(default)]
    pub source: String,
    /// Free text.
    #[serde(default)]
    pub description: String,
}

/// A pose in the Bevy frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Position, metres.
    pub position: Vec3,
    /// Orientation.
    pub rotation: Quat,
}

impl Pose {
    fn to_array(self) -> [f32; 7] {
        let (p, q) = (self.position, self.rotation);
        [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
    }
    fn from_array(a: [f32; 7]) -> Self {
        Pose {
            position: Vec3::new(a[0], a[1], a[2]),
            rotation: Quat::from_xyzw(a[3], a[4], a[5], a[6]),
        }
    }
}

/// Ground truth of one frame, Bevy frame.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    /// Root (pelvis) position.
    pub root_position: Vec3,
    /// Local rotations; joint 0 is the root's global orientation in the Bevy frame.
    pub local_rotations: [Quat; NUM_JOINTS],
}

/// The documented OpenXR device pose → SMPL joint offset of tracker `k` (0 head, 1 left hand,
/// 2 right hand), in the device pose's own frame: `joint = device * offset`. The plugin's
/// `TrackerOffset::openxr_view` / `openxr_grip` are these.
///
/// Head: the view looks along its −Z with +Y up; the SMPL head joint's frame (identity in a
/// standing rest pose, Bevy frame) faces +Z, so the frames differ by a half turn about Y; the
/// head joint sits about 7 cm below and 9 cm behind the point between the eyes.
///
/// Hands: the grip space (OpenXR `…/input/grip/pose`) has its origin at the centre of the fist;
/// ±X is the palm normal, +X out of the back of the right hand and out of the palm of the left;
/// −Z runs along the handle towards the thumb; the fingers point along −Y. The SMPL wrist at
/// rest has the fingers along +X (left) or −X (right), the palm down, the thumb forward (+Z),
/// so its axes in grip coordinates are: left X = −Y, Y = −X, Z = −Z; right X = +Y, Y = +X,
/// Z = −Z. The wrist joint sits about 8 cm behind the fist's centre (+Y).
pub fn openxr_offset(k: usize) -> Pose {
    use glam::Mat3;
    match k {
        0 => Pose {
            position: Vec3::new(0.0, -0.07, 0.09),
            rotation: Quat::from_rotation_y(std::f32::consts::PI),
        },
        _ => {
            let (x, y, z) = if k == 1 {
                (Vec3::NEG_Y, Vec3::NEG_X, Vec3::NEG_Z)
            } else {
                (Vec3::Y, Vec3::X, Vec3::NEG_Z)
            };
            Pose {
                position: Vec3::new(0.0, 0.08, 0.0),
                rotation: Quat::from_mat3(&Mat3::from_cols(x, y, z)),
            }
        }
    }
}

/// One frame.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordingFrame {
    /// Seconds since the start.
    pub time: f64,
    /// Head, left hand, right hand.
    pub poses: [Pose; 3],
    /// Per tracker.
    pub valid: [bool; 3],
    /// Optional ground truth.
    pub ground_truth: Option<GroundTruth>,
}

#[derive(Serialize, Deserialize)]
struct GtLine {
    root: [f32; 3],
    rot: Vec<[f32; 4]>,
}

#[derive(Serialize, Deserialize)]
struct FrameLine {
    t: f64,
    head: [f32; 7],
    left: [f32; 7],
    right: [f32; 7],
    valid: [bool; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    gt: Option<GtLine>,
}

/// A recording.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    /// The header.
    pub header: RecordingHeader,
    /// Frames in time order.
    pub frames: Vec<RecordingFrame>,
    /// Problems tolerated while reading (a cut-off final line).
    pub warnings: Vec<String>,
}

/// A recording that cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("{file}:{line}: {message}")]
pub struct RecordingError {
    /// File name.
    pub file: String,
    /// 1-based line (0: not tied to a line).
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

fn frame_to_line(f: &RecordingFrame) -> FrameLine {
    FrameLine {
        t: f.time,
        head: f.poses[0].to_array(),
        left: f.poses[1].to_array(),
        right: f.poses[2].to_array(),
        valid: f.valid,
        gt: f.ground_truth.as_ref().map(|g| GtLine {
            root: g.root_position.to_array(),
            rot: g.local_rotations.iter().map(|q| q.to_array()).collect(),
        }),
    }
}

fn check_frame(l: &FrameLine) -> Result<RecordingFrame, String> {
    if !l.t.is_finite() {
        return Err("time is not finite".into());
    }
    let poses = [l.head, l.left, l.right].map(Pose::from_array);
    for (k, p) in poses.iter().enumerate() {
        if !(p.position.is_finite() && p.rotation.is_finite()) {
            return Err(format!("pose {k} has a non-finite value"));
        }
        if l.valid[k] && (p.rotation.length() - 1.0).abs() > 1e-3 {
            return Err(format!(
                "pose {k} is valid but its quaternion is not unit length"
            ));
        }
    }
    let ground_truth = match &l.gt {
        None => None,
        Some(g) => {
            if g.rot.len() != NUM_JOINTS {
                return Err(format!(
                    "gt has {} rotations, expected {NUM_JOINTS}",
                    g.rot.len()
                ));
            }
            let root_position = Vec3::from_array(g.root);
            let mut local_rotations = [Quat::IDENTITY; NUM_JOINTS];
            for (j, q) in g.rot.iter().enumerate() {
                let q = Quat::from_array(*q);
                if !q.is_finite() || (q.length() - 1.0).abs() > 1e-3 {
                    return Err(format!("gt rotation {j} is not a unit quaternion"));
                }
                local_rotations[j] = q;
            }
            if !root_position.is_finite() {
                return Err("gt root is not finite".into());
            }
            Some(GroundTruth {
                root_position,
                local_rotations,
            })
        }
    };
    Ok(RecordingFrame {
        time: l.t,
        poses,
        valid: l.valid,
        ground_truth,
    })
}

impl Recording {
    /// An empty recording.
    pub fn new(pose_kind: PoseKind, source: &str, description: &str) -> Self {
        Recording {
            header: RecordingHeader {
                format: FORMAT_TAG.into(),
                version: VERSION,
                pose_kind,
                source: source.into(),
                description: description.into(),
            },
            frames: Vec::new(),
            warnings: Vec::new(),
        }
    }

    /// Duration in seconds (last minus first time stamp).
    pub fn duration(&self) -> f64 {
        match (self.frames.first(), self.frames.last()) {
            (Some(a), Some(b)) => b.time - a.time,
            _ => 0.0,
        }
    }

    /// Writes the recording.
    pub fn write(&self, w: &mut impl Write) -> std::io::Result<()> {
        serde_json::to_writer(&mut *w, &self.header)?;
        w.write_all(b"\n")?;
        for f in &self.frames {
            serde_json::to_writer(&mut *w, &frame_to_line(f))?;
            w.write_all(b"\n")?;
        }
        Ok(())
    }

    /// Saves to a file.
    pub fn save(&self, path: impl AsRef<Path>) -> std::io::Result<()> {
        let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
        self.write(&mut w)?;
        w.flush()
    }

    /// Reads a recording; `file` names it in errors.
    pub fn read(r: impl BufRead, file: &str) -> Result<Recording, RecordingError> {
        let err = |line: usize, message: String| RecordingError {
            file: file.into(),
            line,
            message,
        };
        let lines: Vec<String> = r
            .lines()
            .collect::<Result<_, _>>()
            .map_err(|e| err(0, e.to_string()))?;
        let first = lines.first().ok_or_else(|| err(1, "empty file".into()))?;
        let header: RecordingHeader =
            serde_json::from_str(first).map_err(|e| err(1, format!("bad header: {e}")))?;
        if header.format != FORMAT_TAG {
            return Err(err(
                1,
                format!("format is `{}`, expected `{FORMAT_TAG}`", header.format),
            ));
        }
        if header.version != VERSION {
            return Err(err(
                1,
                format!(
                    "version {} is not supported (this build reads {VERSION})",
                    header.version
                ),
            ));
        }
        let mut rec = Recording {
            header,
            frames: Vec::new(),
            warnings: Vec::new(),
        };
        let n = lines.len();
        for (i, text) in lines.iter().enumerate().skip(1) {
            let line_no = i + 1;
            if text.trim().is_empty() {
                continue;
            }
            let parsed: FrameLine = match serde_json::from_str(text) {
                Ok(p) => p,
                Err(e) if i == n - 1 && e.is_eof() => {
                    rec.warnings.push(format!(
                        "{file}:{line_no}: last line is cut short (recorder stopped mid-write); dropped it, kept {} frames",
                        rec.frames.len()
                    ));
                    break;
                }
                Err(e) => return Err(err(line_no, format!("bad frame: {e}"))),
            };
            let frame = check_frame(&parsed).map_err(|m| err(line_no, m))?;
            if let Some(prev) = rec.frames.last()
                && frame.time <= prev.time
            {
                return Err(err(
                    line_no,
                    format!(
                        "time {} does not increase (previous {})",
                        frame.time, prev.time
                    ),
                ));
            }
            rec.frames.push(frame);
        }
        Ok(rec)
    }

    /// Reads a file.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Recording, RecordingError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        let f = std::fs::File::open(path).map_err(|e| RecordingError {
            file: shown.clone(),
            line: 0,
            message: e.to_string(),
        })?;
        Recording::read(std::io::BufReader::new(f), &shown)
    }

    /// The tracked joints at `fps` from the first frame's time to the last (model frame, SMPL
    /// joint frames: device poses go through [`openxr_offset`]), each tracker interpolated
    /// between its valid samples (linearly, rotations by slerp) and held before the first and
    /// after the last. `None` if a tracker has no valid sample at all.
    pub fn tracker_frames(&self, fps: f64) -> Option<Vec<crate::features::TrackerFrame>> {
        let (t0, t1) = (self.frames.first()?.time, self.frames.last()?.time);
        let samples: Vec<Vec<(f64, Pose)>> = (0..3)
            .map(|k| {
                self.frames
                    .iter()
                    .filter(|f| f.valid[k])
                    .map(|f| {
                        let p = f.poses[k];
                        let p = match self.header.pose_kind {
                            PoseKind::Joint => p,
                            PoseKind::Device => {
                                let o = openxr_offset(k);
                                Pose {
                                    position: p.position + p.rotation * o.position,
                                    rotation: (p.rotation * o.rotation).normalize(),
                                }
                            }
                        };
                        (f.time, p)
                    })
                    .collect()
            })
            .collect();
        if samples.iter().any(|s| s.is_empty()) {
            return None;
        }
        let at = |s: &[(f64, Pose)], t: f64| -> Pose {
            let i = s.partition_point(|(ti, _)| *ti <= t);
            if i == 0 {
                return s[0].1;
            }
            if i == s.len() {
                return s[i - 1].1;
            }
            let ((ta, a), (tb, b)) = (s[i - 1], s[i]);
            let u = ((t - ta) / (tb - ta).max(1e-12)) as f32;
            Pose {
                position: a.position.lerp(b.position, u),
                rotation: a
                    .rotation
                    .normalize()
                    .slerp(b.rotation.normalize(), u)
                    .normalize(),
            }
        };
        let n = ((t1 - t0) * fps + 1e-6).floor() as usize + 1;
        Some(
            (0..n)
                .map(|i| {
                    let t = t0 + i as f64 / fps;
                    let p: [Pose; 3] = std::array::from_fn(|k| at(&samples[k], t));
                    crate::features::TrackerFrame {
                        rotations: p.map(|p| bevy_to_model_rot(p.rotation)),
                        positions: p.map(|p| bevy_to_model_pos(p.position)),
                    }
                })
                .collect(),
        )
    }

    /// A `joint` recording of a clip: the SMPL joints 15/20/21 (FK on the mean skeleton) and the
    /// ground truth, converted to the Bevy frame; time stamps `k / fps`.
    pub fn from_clip(clip: &Clip, skeleton: &Skeleton) -> Recording {
        let mut rec = Recording::new(
            PoseKind::Joint,
            &clip.name,
            &format!("synthesised from clip {} ({})", clip.name, clip.source),
        );
        for (k, f) in clip.fk(skeleton).iter().enumerate() {
            let poses = sage_body::skeleton::TRACKER_JOINTS.map(|j| Pose {
                position: model_to_bevy_pos(f.positions[j]),
                rotation: model_to_bevy_rot(f.global_rotations[j]),
            });
            let mut local = clip.local_rotations[k];
            local[0] = model_to_bevy_rot(local[0]);
            rec.frames.push(RecordingFrame {
                time: k as f64 / clip.fps as f64,
                poses,
                valid: [true; 3],
                ground_truth: Some(GroundTruth {
                    root_position: model_to_bevy_pos(clip.root_translation[k]),
                    local_rotations: local,
                }),
            });
        }
        rec
    }

    /// The ground truth as a model-frame clip, if every frame has it (time stamps are assumed to
    /// be at `fps`; resample first otherwise).
    pub fn ground_truth_clip(&self, fps: f32) -> Option<Clip> {
        let mut rots = Vec::with_capacity(self.frames.len());
        let mut trans = Vec::with_capacity(self.frames.len());
        for f in &self.frames {
            let g = f.ground_truth.as_ref()?;
            let mut r = g.local_rotations;
            r[0] = bevy_to_model_rot(r[0]);
            rots.push(r);
            trans.push(bevy_to_model_pos(g.root_position));
        }
        Some(Clip {
            name: self.header.source.clone(),
            subject: String::new(),
            source: self.header.description.clone(),
            dataset: String::new(),
            fps,
            local_rotations: rots,
            root_translation: trans,
        })
    }
}

/// Appends frames to a recording file as they come, flushing every frame, so a crash loses at
/// most the frame being written.
pub struct RecordingWriter<W: Write> {
    w: W,
    last_time: Option<f64>,
}

impl RecordingWriter<std::io::BufWriter<std::fs::File>> {
    /// Creates the file and writes the header.
    pub fn create(path: impl AsRef<Path>, header: &RecordingHeader) -> std::io::Result<Self> {
        RecordingWriter::new(
            std::io::BufWriter::new(std::fs::File::create(path)?),
            header,
        )
    }
}

impl<W: Write> RecordingWriter<W> {
    /// Writes the header to `w`.
    pub fn new(mut w: W, header: &RecordingHeader) -> std::io::Result<Self> {
        serde_json::to_writer(&mut w, header)?;
        w.write_all(b"\n")?;
        w.flush()?;
        Ok(Self { w, last_time: None })
    }

    /// Appends one frame. Frames whose time does not increase, or with non-finite values, are
    /// refused with an `InvalidInput` error and nothing is written.
    pub fn push(&mut self, frame: &RecordingFrame) -> std::io::Result<()> {
        let line = frame_to_line(frame);
        check_frame(&line).map_err(|m| std::io::Error::new(std::io::ErrorKind::InvalidInput, m))?;
        if self.last_time.is_some_and(|t| frame.time <= t) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "time does not increase",
            ));
        }
        serde_json::to_writer(&mut self.w, &line)?;
        self.w.write_all(b"\n")?;
        self.w.flush()?;
        self.last_time = Some(frame.time);
        Ok(())
    }

    /// Flushes and returns the writer.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.w.flush()?;
        Ok(self.w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clip() -> Clip {
        Clip {
            name: "c".into(),
            subject: "s".into(),
            source: "test".into(),
            dataset: String::new(),
            fps: 60.0,
            local_rotations: (0..5)
                .map(|i| {
                    let mut r = [Quat::IDENTITY; NUM_JOINTS];
                    r[0] = Quat::from_rotation_z(0.1 * i as f32) * sage_body::BEVY_TO_MODEL;
                    r[16] = Quat::from_rotation_x(0.2);
                    r
                })
                .collect(),
            root_translation: (0..5)
                .map(|i| Vec3::new(0.1 * i as f32, 0.0, 0.95))
                .collect(),
        }
    }

    #[test]
    fn round_trip_and_ground_truth_back_to_model_frame() {
        let c = clip();
        let rec = Recording::from_clip(&c, &Skeleton::smpl_mean());
        let mut buf = Vec::new();
        rec.write(&mut buf).unwrap();
        let back = Recording::read(&buf[..], "mem").unwrap();
        assert_eq!(back, rec);
        // standing upright in the Bevy frame: head above pelvis along +Y
        let f0 = &rec.frames[0];
        assert!(f0.poses[0].position.y > 1.5);
        let gt = back.ground_truth_clip(60.0).unwrap();
        for (a, b) in gt.local_rotations.iter().zip(&c.local_rotations) {
            for j in 0..NUM_JOINTS {
                assert!(a[j].abs_diff_eq(b[j], 1e-5) || a[j].abs_diff_eq(-b[j], 1e-5));
            }
        }
        for (a, b) in gt.root_translation.iter().zip(&c.root_translation) {
            assert!(a.abs_diff_eq(*b, 1e-6));
        }
    }

    #[test]
    fn bad_files_are_rejected_with_line_numbers() {
        let rec = Recording::from_clip(&clip(), &Skeleton::smpl_mean());
        let mut buf = Vec::new();
        rec.write(&mut buf).unwrap();
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let read = |s: String| Recording::read(s.as_bytes(), "r.sagerec");
        // wrong format tag
        let e = read(text.replacen(FORMAT_TAG, "other", 1)).unwrap_err();
        assert_eq!(e.line, 1);
        // future version
        let e = read(text.replacen("\"version\":1", "\"version\":9", 1)).unwrap_err();
        assert!(e.message.contains("version 9"));
        // garbage in a middle line
        let mut l = lines.clone();
        l[2] = "{not json}";
        let e = read(l.join("\n")).unwrap_err();
        assert_eq!(e.line, 3);
        // time going backwards
        let mut l: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        l[3] = l[3].replacen("\"t\":0.033333335", "\"t\":0.0", 1).replacen(
            "\"t\":0.03333333333333333",
            "\"t\":0.0",
            1,
        );
        let e = read(l.join("\n")).unwrap_err();
        assert!(e.message.contains("does not increase"), "{e}");
        // NaN is not JSON; a null position is a type error
        let mut l: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        l[1] = l[1].replacen("\"head\":[", "\"head\":[null,", 1);
        assert!(read(l.join("\n")).is_err());
        // empty file
        assert_eq!(read(String::new()).unwrap_err().line, 1);
    }

    #[test]
    fn cut_off_last_line_keeps_everything_before_it() {
        let rec = Recording::from_clip(&clip(), &Skeleton::smpl_mean());
        let mut buf = Vec::new();
        rec.write(&mut buf).unwrap();
        let cut = &buf[..buf.len() - 40];
        let back = Recording::read(cut, "r").unwrap();
        assert_eq!(back.frames.len(), rec.frames.len() - 1);
        assert_eq!(back.frames[..], rec.frames[..rec.frames.len() - 1]);
        assert_eq!(back.warnings.len(), 1);
    }

    #[test]
    fn streaming_writer_refuses_bad_frames_and_keeps_good_ones() {
        let rec = Recording::from_clip(&clip(), &Skeleton::smpl_mean());
        let mut w = RecordingWriter::new(Vec::new(), &rec.header).unwrap();
        w.push(&rec.frames[0]).unwrap();
        assert!(w.push(&rec.frames[0]).is_err()); // same time
        let mut bad = rec.frames[1].clone();
        bad.poses[1].position.x = f32::NAN;
        assert!(w.push(&bad).is_err());
        w.push(&rec.frames[1]).unwrap();
        let bytes = w.finish().unwrap();
        let back = Recording::read(&bytes[..], "w").unwrap();
        assert_eq!(back.frames, rec.frames[..2]);
    }
}
