//! Recording an avatar's trackers to a `.sagerec` file (the format `sage_motion::recording`
//! documents and [`crate::RecordingPlayer`] replays).
//!
//! Send [`StartRecording`] to start and [`StopRecording`] to stop; [`RecordingSaved`] reports the
//! result. Every frame with a new tracker sample appends one line and flushes it, so a crash loses
//! at most the line being written. A tracker without a fresh sample is written with its last pose
//! marked invalid. A write that fails (a full disk, a closed stream) ends that recording with
//! the error in [`RecordingSaved`]: the lines flushed before it stay, and nothing else in the
//! app is affected. [`StartRecording::to_writer`] records into any `Write` (a network stream, a
//! buffer) instead of a file.

use crate::tracker::{Tracker, TrackerSamples};
use bevy::prelude::*;
use sage_motion::recording::{
    FORMAT_TAG, Pose, PoseKind, RecordingFrame, RecordingHeader, RecordingWriter, VERSION,
};
use std::io::Write;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// A writer to record into instead of a file (see [`StartRecording::to_writer`]); taken by the
/// first recording that starts with it.
#[derive(Clone)]
pub struct RecordingSink(Arc<Mutex<Option<Box<dyn Write + Send + Sync>>>>);

impl RecordingSink {
    /// Wraps a writer.
    pub fn new(w: impl Write + Send + Sync + 'static) -> Self {
        Self(Arc::new(Mutex::new(Some(Box::new(w)))))
    }
    fn take(&self) -> Option<Box<dyn Write + Send + Sync>> {
        self.0.lock().ok()?.take()
    }
}

impl std::fmt::Debug for RecordingSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RecordingSink")
    }
}

impl PartialEq for RecordingSink {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

/// Start recording `avatar`'s three trackers to `path` (replacing a recording in progress).
#[derive(Message, Clone, Debug, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub struct StartRecording {
    /// The avatar.
    pub avatar: Entity,
    /// The file to write (with a [`Self::sink`], only its name in messages).
    pub path: PathBuf,
    /// Free text for the header.
    pub description: String,
    /// Record into this writer instead of creating `path` (not a reflected field).
    #[reflect(ignore)]
    pub sink: Option<RecordingSink>,
}

impl StartRecording {
    /// Record `avatar` to the file `path`.
    pub fn new(avatar: Entity, path: impl Into<PathBuf>) -> Self {
        Self {
            avatar,
            path: path.into(),
            description: String::new(),
            sink: None,
        }
    }
    /// Record `avatar` into `writer`; `name` stands for it in [`RecordingSaved`] and warnings.
    pub fn to_writer(
        avatar: Entity,
        name: impl Into<PathBuf>,
        writer: impl Write + Send + Sync + 'static,
    ) -> Self {
        Self {
            sink: Some(RecordingSink::new(writer)),
            ..Self::new(avatar, name)
        }
    }
    /// Free text for the header.
    pub fn with_description(mut self, description: impl Into<String>) -> Self {
        self.description = description.into();
        self
    }
}

/// Stop recording `avatar`.
#[derive(Message, Clone, Debug, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub struct StopRecording {
    /// The avatar.
    pub avatar: Entity,
}

/// A recording ended (stopped, replaced, or failed while writing).
#[derive(Message, Clone, Debug, PartialEq, Reflect)]
#[reflect(Debug, PartialEq, Clone)]
pub struct RecordingSaved {
    /// The avatar.
    pub avatar: Entity,
    /// The file.
    pub path: PathBuf,
    /// Frames written.
    pub frames: usize,
    /// What went wrong, if anything (frames written before it are kept).
    pub error: Option<String>,
}

/// An avatar's recording in progress (reflected: its path and frame count; the writer is not a
/// reflected field).
#[derive(Component, Reflect)]
#[reflect(Component, from_reflect = false)]
pub struct TrackerRecorder {
    #[reflect(ignore)]
    writer: RecordingWriter<Box<dyn Write + Send + Sync>>,
    path: PathBuf,
    #[reflect(ignore)]
    start: Option<f64>,
    #[reflect(ignore)]
    last: [Option<(f64, Pose)>; 3],
    /// Frames written so far.
    pub frames: usize,
}

impl TrackerRecorder {
    /// The file being written.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }
}

fn header(kind: PoseKind, description: &str) -> RecordingHeader {
    RecordingHeader {
        format: FORMAT_TAG.into(),
        version: VERSION,
        pose_kind: kind,
        source: "bevy_sage".into(),
        description: description.into(),
    }
}

/// Handles start/stop requests and appends this frame's samples (runs after
/// [`crate::SageSystems::Gather`] has sampled the trackers).
pub(crate) fn record_trackers(
    mut commands: Commands,
    mut start: MessageReader<StartRecording>,
    mut stop: MessageReader<StopRecording>,
    mut saved: MessageWriter<RecordingSaved>,
    mut recorders: Query<(Entity, &mut TrackerRecorder)>,
    trackers: Query<(&Tracker, &TrackerSamples)>,
) {
    let mut finish =
        |commands: &mut Commands, e: Entity, r: &TrackerRecorder, error: Option<String>| {
            commands.entity(e).remove::<TrackerRecorder>();
            saved.write(RecordingSaved {
                avatar: e,
                path: r.path.clone(),
                frames: r.frames,
                error,
            });
        };
    let mut stopped = Vec::new();
    for s in stop.read() {
        if let Ok((e, r)) = recorders.get(s.avatar) {
            finish(&mut commands, e, r, None);
            stopped.push(e);
        }
    }
    // this frame's samples
    for (e, mut r) in &mut recorders {
        if stopped.contains(&e) {
            continue;
        }
        let mut slots: [Option<&TrackerSamples>; 3] = [None; 3];
        for (t, s) in &trackers {
            if t.avatar == e {
                slots[t.role.index()].get_or_insert(s);
            }
        }
        let newest = slots
            .iter()
            .filter_map(|s| s.and_then(|s| s.latest()).map(|l| l.time))
            .fold(f64::NEG_INFINITY, f64::max);
        if !newest.is_finite() || r.last.iter().flatten().any(|(t, _)| *t >= newest) {
            continue; // nothing new this frame
        }
        let start = *r.start.get_or_insert(newest);
        let mut valid = [false; 3];
        let mut poses = [Pose {
            position: Vec3::ZERO,
            rotation: Quat::IDENTITY,
        }; 3];
        for k in 0..3 {
            if let Some(l) = slots[k].and_then(|s| s.latest()) {
                let p = Pose {
                    position: l.position,
                    rotation: l.rotation,
                };
                valid[k] = r.last[k].is_none_or(|(t, _)| l.time > t);
                r.last[k] = Some((l.time, p));
            }
            if let Some((_, p)) = r.last[k] {
                poses[k] = p;
            }
        }
        let frame = RecordingFrame {
            time: newest - start,
            poses,
            valid,
            ground_truth: None,
        };
        match r.writer.push(&frame) {
            Ok(()) => r.frames += 1,
            Err(err) => {
                let msg = format!("writing {}: {err}", r.path.display());
                warn!("sage: {msg}");
                finish(&mut commands, e, &r, Some(msg));
                stopped.push(e);
            }
        }
    }
    let mut failed = Vec::new();
    for s in start.read() {
        let kind = trackers
            .iter()
            .find(|(t, _)| t.avatar == s.avatar)
            .map_or(PoseKind::Joint, |(t, _)| t.kind);
        if let Ok((e, r)) = recorders.get(s.avatar)
            && !stopped.contains(&e)
        {
            finish(&mut commands, e, r, None);
        }
        let opened: std::io::Result<Box<dyn Write + Send + Sync>> = match &s.sink {
            Some(sink) => sink.take().ok_or_else(|| {
                std::io::Error::other("its writer was already taken by another recording")
            }),
            None => std::fs::File::create(&s.path)
                .map(|f| Box::new(std::io::BufWriter::new(f)) as Box<dyn Write + Send + Sync>),
        };
        match opened.and_then(|w| RecordingWriter::new(w, &header(kind, &s.description))) {
            Ok(writer) => {
                commands.entity(s.avatar).insert(TrackerRecorder {
                    writer,
                    path: s.path.clone(),
                    start: None,
                    last: [None; 3],
                    frames: 0,
                });
            }
            Err(err) => {
                failed.push(RecordingSaved {
                    avatar: s.avatar,
                    path: s.path.clone(),
                    frames: 0,
                    error: Some(format!("creating {}: {err}", s.path.display())),
                });
            }
        }
    }
    saved.write_batch(failed);
}
