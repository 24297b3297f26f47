//! Level of detail per avatar (`SageAvatar::model_every`): the model runs on every n-th tick,
//! the window still slides every tick, and changing it at run time moves the shown pose on
//! smoothly (the display delay eases; the shown time never stands still or jumps).

use bevy::prelude::*;
use sage_avatar::plugin::{AvatarJoint, AvatarRuntime, BodyPose, PoseSource, SageAvatar};

mod common;

/// What a frame shows (the joint transforms, by joint) and the newest model step behind it.
struct Frame {
    shown: [Quat; 22],
    step: BodyPose,
    steps: u64,
}

/// The angle between two rotations (radians), well conditioned for small angles
/// (`Quat::angle_between` goes through `acos` and cannot tell angles under ~1e-3 apart).
fn angle(p: Quat, q: Quat) -> f32 {
    2.0 * (p.inverse() * q).xyz().length().min(1.0).asin()
}

/// Largest joint rotation change between two shown poses (radians).
fn change(a: &Frame, b: &Frame) -> f32 {
    a.shown
        .iter()
        .zip(&b.shown)
        .map(|(p, q)| angle(*p, *q))
        .fold(0.0, f32::max)
}

/// The legs' joints (hips, knees, ankles, feet): shown as the model's interpolated pose, which
/// the display pass (hands and head at this frame's trackers) does not touch.
const LEGS: [usize; 8] = [1, 2, 4, 5, 7, 8, 10, 11];

/// Largest change of the legs' rotations between two shown poses (radians).
fn legs_change(a: &Frame, b: &Frame) -> f32 {
    LEGS.iter()
        .map(|&j| angle(a.shown[j], b.shown[j]))
        .fold(0.0, f32::max)
}

/// Runs `frames` frames at 60 Hz with `model_every` set per frame by `every`.
fn run(frames: usize, every: impl Fn(usize) -> u32) -> Vec<Frame> {
    let mut app = common::app(60.0);
    let avatar = common::spawn_played_avatar(&mut app, "12_01");
    let mut out = Vec::new();
    for f in 0..frames {
        app.world_mut()
            .get_mut::<SageAvatar>(avatar)
            .unwrap()
            .model_every = every(f);
        app.update();
        let w = app.world_mut();
        let mut shown = [Quat::IDENTITY; 22];
        for (j, tf) in w.query::<(&AvatarJoint, &Transform)>().iter(w) {
            if j.avatar == avatar {
                shown[j.joint.index()] = tf.rotation;
            }
        }
        out.push(Frame {
            shown,
            step: w.get::<BodyPose>(avatar).unwrap().clone(),
            steps: w.get::<AvatarRuntime>(avatar).unwrap().steps(),
        });
    }
    out
}

#[test]
fn a_far_avatar_steps_at_half_rate_and_switching_moves_on_smoothly() {
    // 60 Hz for 1.5 s, 30 Hz for 2 s, 60 Hz again for 1.5 s
    let every = |f: usize| if (90..210).contains(&f) { 2 } else { 1 };
    let lod = run(300, every);
    let steps = |from: usize, to: usize| lod[to].steps - lod[from].steps;
    // the model's cost: one step per tick at 60 Hz, one per two ticks at 30 Hz
    assert!(
        (58..=62).contains(&steps(20, 80)),
        "60 Hz: {}",
        steps(20, 80)
    );
    assert!(
        (28..=32).contains(&steps(140, 200)),
        "30 Hz: {}",
        steps(140, 200)
    );
    assert!(
        (58..=62).contains(&steps(230, 290)),
        "60 Hz again: {}",
        steps(230, 290)
    );
    for (f, fr) in lod.iter().enumerate().skip(30) {
        assert_eq!(fr.step.source, PoseSource::Estimated, "frame {f}");
        assert!(fr.shown.iter().all(|q| q.is_finite()), "frame {f}");
    }
    // the legs (the model's interpolated pose) move every frame, across both switches: the
    // shown time never stands still (what an instant change of the display delay from one
    // step to two would do)
    for (f, w) in lod.windows(2).enumerate().skip(30) {
        let c = legs_change(&w[0], &w[1]);
        assert!(
            c > 1e-6,
            "frame {}: the shown legs stood still ({c})",
            f + 1
        );
    }
    let changes: Vec<f32> = lod.windows(2).map(|w| change(&w[0], &w[1])).collect();
    // and it never leaps: no frame's change is more than twice the largest of the same clip
    // shown at a constant 60 Hz (a jump of the shown time by two steps would be)
    let reference = run(300, |_| 1);
    let ref_max = reference
        .windows(2)
        .skip(30)
        .map(|w| change(&w[0], &w[1]))
        .fold(0.0, f32::max);
    let worst = changes[30..].iter().copied().fold(0.0, f32::max);
    assert!(
        worst <= 2.0 * ref_max,
        "largest change {worst} rad against {ref_max} at a constant rate"
    );
}

/// Spawns one played avatar per `(clip, model_every)`, warms the window up (30 ticks), then
/// runs one second at 60 Hz. Returns, for the avatars at `model_every = 2`, how many of them ran
/// the model on each tick, and each one's model steps in that second.
fn far_steps_per_tick(spawn: &[(&str, u32)]) -> (Vec<usize>, Vec<u64>) {
    let mut app = common::app(60.0);
    let avatars: Vec<(Entity, u32)> = spawn
        .iter()
        .map(|&(c, every)| (common::spawn_played_avatar(&mut app, c), every))
        .collect();
    for &(a, every) in &avatars {
        app.world_mut()
            .get_mut::<SageAvatar>(a)
            .unwrap()
            .model_every = every;
    }
    let far: Vec<Entity> = avatars
        .iter()
        .filter(|(_, e)| *e == 2)
        .map(|(a, _)| *a)
        .collect();
    let steps = |app: &App| -> Vec<u64> {
        far.iter()
            .map(|&a| app.world().get::<AvatarRuntime>(a).unwrap().steps())
            .collect()
    };
    for _ in 0..30 {
        app.update(); // warm up: the window fills
    }
    let (start, mut before) = (steps(&app), steps(&app));
    let mut per_tick = Vec::new();
    for _ in 0..60 {
        app.update();
        let now = steps(&app);
        per_tick.push(now.iter().zip(&before).filter(|(n, b)| n > b).count());
        before = now;
    }
    let per_second = before.iter().zip(&start).map(|(n, s)| n - s).collect();
    (per_tick, per_second)
}

/// Asserts that the far avatars (half rate) split evenly over the ticks and each still steps
/// 30 times a second.
fn assert_turns(far: usize, per_tick: &[usize], per_second: &[u64]) {
    println!("far avatars' model steps per tick: {per_tick:?}");
    let most = *per_tick.iter().max().unwrap();
    assert!(
        most <= far / 2,
        "the far avatars do not take turns: {per_tick:?}"
    );
    assert!(
        per_tick.iter().all(|&n| n > 0),
        "a tick with no step: {per_tick:?}"
    );
    for (a, n) in per_second.iter().enumerate() {
        assert!(
            (29..=31).contains(n),
            "far avatar {a}: {n} steps in a second"
        );
    }
}

/// Avatars at the same reduced rate take turns: with six avatars at 30 Hz, every tick runs the
/// model for about half of them (not six on even ticks and none on odd ones), and each still
/// steps 30 times a second.
#[test]
fn far_avatars_take_turns() {
    let clips = ["12_01", "05_09", "60_09", "12_01", "05_09", "60_09"];
    let spawn: Vec<(&str, u32)> = clips.iter().map(|&c| (c, 2)).collect();
    let (per_tick, per_second) = far_steps_per_tick(&spawn);
    assert_turns(6, &per_tick, &per_second);
}

/// The turns are dealt among the avatars at the same rate: near and far avatars spawned
/// alternately (a lobby in join order) still spread the far ones over both ticks. Dealt over
/// all avatars, every far one would get an odd turn and all four would step on the same tick.
#[test]
fn far_avatars_take_turns_whatever_the_spawn_order() {
    let clips = [
        "12_01", "05_09", "60_09", "12_01", "05_09", "60_09", "12_01", "05_09",
    ];
    let spawn: Vec<(&str, u32)> = clips
        .iter()
        .enumerate()
        .map(|(i, &c)| (c, if i % 2 == 1 { 2 } else { 1 }))
        .collect();
    let (per_tick, per_second) = far_steps_per_tick(&spawn);
    assert_turns(4, &per_tick, &per_second);
}
