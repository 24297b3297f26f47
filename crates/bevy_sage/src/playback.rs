//! Replaying a tracker recording (`.sagerec`) through [`Tracker`] entities.
//!
//! The [`RecordingPlayer`] moves three tracker entities along the recording (their `Transform`s,
//! for display) and pushes the recording's own frames, with their timestamps mapped onto the
//! app's clock, into the trackers' [`TrackerSamples`]: the model then resamples the recording
//! itself, so the avatar is the same whatever the frame rate.

use crate::avatar::AvatarRuntime;
use crate::tracker::{Tracker, TrackerRole, TrackerSample, TrackerSamples, TrackerSource};
use bevy::prelude::*;
use sage_motion::recording::{Pose, Recording, RecordingFrame};
use std::sync::Arc;

/// Plays a recording into three trackers.
///
/// Reflected: speed, pause, looping and the position can be watched and changed in an
/// inspector (the recording itself is not a reflected field).
#[derive(Component, Clone, Debug, Reflect)]
#[reflect(Component, Debug, Clone, from_reflect = false)]
pub struct RecordingPlayer {
    /// The recording.
    #[reflect(ignore)]
    pub recording: Arc<Recording>,
    /// Head, left hand, right hand tracker entities.
    pub trackers: [Entity; 3],
    /// The avatar the trackers feed (its stream restarts on a seek or loop).
    pub avatar: Entity,
    /// Playback speed (1 = real time).
    pub speed: f64,
    /// Paused: the trackers hold still (and the avatar eventually reports them frozen).
    pub paused: bool,
    /// Start again at the end.
    pub looping: bool,
    /// Playback position, seconds of recording time.
    position: f64,
    /// Next recording frame to push.
    #[reflect(ignore)]
    next: usize,
    /// App time at which recording time 0 plays (re-anchored on pause, speed change, seek).
    #[reflect(ignore)]
    origin: Option<f64>,
    #[reflect(ignore)]
    anchor_speed: f64,
    #[reflect(ignore)]
    pending_seek: Option<f64>,
}

impl RecordingPlayer {
    /// A player of `recording` into `trackers` (head, left, right) feeding `avatar`.
    pub fn new(recording: Arc<Recording>, trackers: [Entity; 3], avatar: Entity) -> Self {
        let start = recording.frames.first().map_or(0.0, |f| f.time);
        Self {
            recording,
            trackers,
            avatar,
            speed: 1.0,
            paused: false,
            looping: true,
            position: start,
            next: 0,
            origin: None,
            anchor_speed: 1.0,
            pending_seek: None,
        }
    }

    /// Playback position (recording seconds).
    pub fn position(&self) -> f64 {
        self.position
    }

    /// Jumps to `t` (recording seconds); the avatar starts a new stream there.
    pub fn seek(&mut self, t: f64) {
        self.pending_seek = Some(t);
    }

    /// The recording frame at or just before the playback position.
    pub fn current_frame(&self) -> Option<&RecordingFrame> {
        let f = &self.recording.frames;
        let i = f.partition_point(|x| x.time <= self.position);
        f.get(i.saturating_sub(1))
    }

    /// The recording time that plays at app time `t` on the current pass (`None` before the
    /// player first ran).
    pub fn recording_time_at(&self, t: f64) -> Option<f64> {
        self.origin.map(|o| (t - o) * self.anchor_speed)
    }

    /// Whether the end was reached (and not looping).
    pub fn finished(&self) -> bool {
        !self.looping && self.next >= self.recording.frames.len()
    }
}

/// Spawns three trackers fed by `recording` for `avatar` and the player driving them; returns
/// the player entity. The trackers take the recording's pose kind with its default offsets.
pub fn spawn_playback_trackers(
    commands: &mut Commands,
    avatar: Entity,
    recording: Arc<Recording>,
) -> Entity {
    let kind = recording.header.pose_kind;
    let trackers = TrackerRole::ALL.map(|role| {
        commands
            .spawn((
                Name::new(format!("{role:?} tracker (playback)")),
                Transform::default(),
                Tracker::new(role, avatar)
                    .with_kind(kind)
                    .with_source(TrackerSource::Samples),
            ))
            .id()
    });
    commands
        .spawn((
            Name::new(format!("player {}", recording.header.source)),
            RecordingPlayer::new(recording, trackers, avatar),
        ))
        .id()
}

fn lerp_pose(a: &Pose, b: &Pose, u: f32) -> Pose {
    Pose {
        position: a.position.lerp(b.position, u),
        rotation: a.rotation.slerp(b.rotation, u).normalize(),
    }
}

/// Advances every player and feeds its trackers (runs before [`crate::SageSystems::Gather`]).
pub(crate) fn drive_players(
    time: crate::SageTime,
    mut players: Query<&mut RecordingPlayer>,
    mut trackers: Query<(&mut Transform, &mut TrackerSamples)>,
    mut avatars: Query<&mut AvatarRuntime>,
) {
    let now = time.now();
    for mut p in &mut players {
        let p = &mut *p;
        let frames = &p.recording.frames;
        let (Some(first), Some(last)) = (frames.first(), frames.last()) else {
            continue;
        };
        let (t_first, t_last) = (first.time, last.time);
        let speed = p.speed.max(1e-6);
        let mut restart = false;
        if let Some(t) = p.pending_seek.take() {
            p.position = t.clamp(t_first, t_last);
            p.next = frames.partition_point(|f| f.time < p.position);
            p.origin = None;
            restart = true;
        }
        match p.origin {
            None => {
                p.origin = Some(now - p.position / speed);
                p.anchor_speed = speed;
            }
            Some(o) if p.paused || speed != p.anchor_speed => {
                // re-anchor so the position continues from where it is
                let _ = o;
                p.origin = Some(now - p.position / speed);
                p.anchor_speed = speed;
            }
            Some(_) => {}
        }
        let origin = p.origin.expect("set above");
        if !p.paused {
            p.position = (now - origin) * speed;
        }
        if p.position > t_last {
            if p.looping {
                p.position = t_first;
                p.next = 0;
                p.origin = Some(now - t_first / speed);
                restart = true;
            } else {
                p.position = t_last;
            }
        }
        if restart {
            for &e in &p.trackers {
                if let Ok((_, mut s)) = trackers.get_mut(e) {
                    s.clear();
                }
            }
            if let Ok(mut rt) = avatars.get_mut(p.avatar) {
                rt.restart();
            }
        }
        let origin = p.origin.expect("set above");
        // push the recording's own frames up to the position, on the app's clock
        while p.next < frames.len() && frames[p.next].time <= p.position + 1e-9 {
            let f = &frames[p.next];
            let t = origin + f.time / speed;
            for (k, &e) in p.trackers.iter().enumerate() {
                if f.valid[k]
                    && let Ok((_, mut s)) = trackers.get_mut(e)
                {
                    let _ = s.push(TrackerSample {
                        time: t,
                        position: f.poses[k].position,
                        rotation: f.poses[k].rotation,
                    });
                }
            }
            p.next += 1;
        }
        // the entities follow the recording (for display)
        let i = frames.partition_point(|f| f.time <= p.position);
        let (a, b) = (
            &frames[i.saturating_sub(1)],
            &frames[i.min(frames.len() - 1)],
        );
        let u = if b.time > a.time {
            ((p.position - a.time) / (b.time - a.time)).clamp(0.0, 1.0) as f32
        } else {
            0.0
        };
        for (k, &e) in p.trackers.iter().enumerate() {
            if let Ok((mut tf, _)) = trackers.get_mut(e) {
                let pose = lerp_pose(&a.poses[k], &b.poses[k], u);
                tf.translation = pose.position;
                tf.rotation = pose.rotation;
            }
        }
    }
}
