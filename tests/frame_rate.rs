//! The plugin at the frame rates a struggling VR app can fall to (software rendering ran the VR
//! example at under 1 frame per second): tracking loss is judged on the trackers' own sample
//! times, so moving trackers at 1 and 5 frames per second keep the body tracked, the model keeps
//! stepping and the pose follows.

mod common;

use bevy::prelude::*;
use common::asset;
use sage_avatar::plugin::PoseSource;
use sage_avatar::plugin::prelude::*;
use sage_motion::recording::Recording;
use std::sync::Arc;

/// At `hz` frames per second for 11 s of a recording (salsa): the messages of tracking loss, the
/// model ticks seen after each frame, and the largest distance of the avatar's hands from their
/// trackers' wrists over the last 4 s (hands are exact when tracked).
fn run(hz: f64) -> (usize, Vec<u64>, f32, Vec<f32>) {
    let rec = Arc::new(Recording::from_path(asset("recordings/60_09.sagerec")).unwrap());
    assert!(rec.frames.last().unwrap().time > 11.9);
    let mut app = common::app(hz);
    let (avatar, trackers) = common::spawn_followed(
        &mut app,
        rec,
        SageAvatar::default()
            .with_seed(10)
            .with_head_height(HeadHeight::Model)
            .with_interpolation(false),
    );
    let mut cursor = bevy::ecs::message::MessageCursor::<TrackingLost>::default();
    let mut lost = 0;
    let mut ticks = Vec::new();
    let (mut hand_err, mut head_err) = (0.0f32, Vec::new());
    let frames = (11.0 * hz) as usize;
    for f in 0..frames {
        app.update();
        let m = app.world().resource::<Messages<TrackingLost>>();
        lost += cursor.read(m).count();
        let body = app.world().get::<BodyPose>(avatar).unwrap();
        if body.source == PoseSource::Estimated {
            ticks.push(body.tick);
        }
        if f as f64 >= 7.0 * hz && body.source == PoseSource::Estimated {
            let wrist = |k: usize| {
                let t = app.world().get::<GlobalTransform>(trackers[k]).unwrap();
                t.translation()
            };
            hand_err = hand_err
                .max(body.positions[20].distance(wrist(1)))
                .max(body.positions[21].distance(wrist(2)));
            let head = app.world().get::<GlobalTransform>(trackers[0]).unwrap();
            head_err.push(body.positions[15].distance(head.translation()));
        }
    }
    (lost, ticks, hand_err, head_err)
}

#[test]
fn one_and_five_frames_a_second_keep_tracking() {
    for hz in [1.0, 5.0] {
        let (lost, ticks, hand, mut head) = run(hz);
        head.sort_by(f32::total_cmp);
        let (median, worst) = (head[head.len() / 2], head[head.len() - 1]);
        println!(
            "{hz} Hz: {lost} TrackingLost, {} estimated frames (ticks {:?}…), hands within {hand:.4} m, head joint median {median:.4} m, worst {worst:.3} m",
            ticks.len(),
            &ticks[..ticks.len().min(6)]
        );
        assert_eq!(lost, 0, "{hz} Hz: tracking reported lost");
        // every frame after the model's first window brings new model steps
        let want = (11.0 * hz) as usize - (2.0 * hz) as usize;
        assert!(
            ticks.len() >= want,
            "{hz} Hz: {} estimated frames",
            ticks.len()
        );
        assert!(
            ticks.windows(2).all(|w| w[1] > w[0]),
            "{hz} Hz: the model stopped stepping: {ticks:?}"
        );
        // the pose follows: the hands are on their trackers (the trackers are joint poses here)
        // and the head joint is where the head tracker is, but where the solve lowers the pelvis
        // to keep a planted foot in reach (at most `max_pelvis_drop`, 8 cm; 7 cm on two frames
        // of this salsa at 5 Hz)
        assert!(hand < 0.01, "{hz} Hz: hands {hand} m off");
        assert!(median < 0.005, "{hz} Hz: head joint {median} m off");
        assert!(worst < 0.09, "{hz} Hz: head joint {worst} m off");
    }
}
