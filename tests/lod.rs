//! Level of detail per avatar: the rate (`SageAvatar::model_every`: the model runs on every
//! n-th tick, the window still slides every tick, and changing it at run time moves the shown
//! pose on smoothly — the display delay eases; the shown time never stands still or jumps) and
//! the model (`AvatarModel`: avatars on different weights share a frame as each would run alone,
//! and a switch at run time blends instead of jumping).

use bevy::prelude::*;
use sage_avatar::plugin::{
    AvatarJoint, AvatarModel, AvatarRuntime, BodyPose, PoseSource, SageAvatar,
};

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
    run_with(frames, |f, w, a| {
        w.get_mut::<SageAvatar>(a).unwrap().model_every = every(f);
    })
}

/// Runs `frames` frames at 60 Hz of one avatar on 12_01, calling `before(frame, world, avatar)`
/// before each update.
fn run_with(frames: usize, before: impl Fn(usize, &mut World, Entity)) -> Vec<Frame> {
    let mut app = common::app(60.0);
    let avatar = common::spawn_played_avatar(&mut app, "12_01");
    let mut out = Vec::new();
    for f in 0..frames {
        before(f, app.world_mut(), avatar);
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

/// Avatars on different models share a frame (one batch per model) and each moves exactly as it
/// would in an app of its own: a near avatar on the shared `cpu-64` weights and a far one on its
/// own `tiny` (`AvatarModel`) give, frame by frame, the very poses each gives alone; with async
/// inference, the same poses one frame later.
#[test]
fn avatars_on_two_models_in_one_frame_move_as_each_would_alone() {
    let mut mixed = common::app(60.0);
    let near = common::spawn_played_avatar(&mut mixed, "12_01");
    let far = common::spawn_played_avatar(&mut mixed, "05_09");
    mixed
        .world_mut()
        .entity_mut(far)
        .insert(AvatarModel(common::tiny_engine()));
    let mut near_alone = common::app(60.0);
    let near2 = common::spawn_played_avatar(&mut near_alone, "12_01");
    let mut far_alone = common::app_on(60.0, common::tiny_engine(), |p| p);
    let far2 = common::spawn_played_avatar(&mut far_alone, "05_09");
    // the same mix with the model stages in the async task: the same poses, one frame later
    let mut mixed_async = common::app_with(60.0, |p| p.with_async_inference(true));
    let near4 = common::spawn_played_avatar(&mut mixed_async, "12_01");
    let far4 = common::spawn_played_avatar(&mut mixed_async, "05_09");
    mixed_async
        .world_mut()
        .entity_mut(far4)
        .insert(AvatarModel(common::tiny_engine()));
    let pose = |app: &App, e: Entity| app.world().get::<BodyPose>(e).unwrap().clone();
    let mut estimated = 0;
    let mut previous: Option<[BodyPose; 2]> = None;
    for f in 0..90 {
        for app in [
            &mut mixed,
            &mut near_alone,
            &mut far_alone,
            &mut mixed_async,
        ] {
            app.update();
        }
        if let Some(prev) = &previous {
            for (a, b) in prev
                .iter()
                .zip([pose(&mixed_async, near4), pose(&mixed_async, far4)])
            {
                assert_eq!(a.tick, b.tick, "async, frame {f}");
                assert_eq!(a.source, b.source, "async, frame {f}");
                assert_eq!(a.local_rotations, b.local_rotations, "async, frame {f}");
            }
        }
        previous = Some([pose(&mixed, near), pose(&mixed, far)]);
        for (a, b) in [
            (pose(&mixed, near), pose(&near_alone, near2)),
            (pose(&mixed, far), pose(&far_alone, far2)),
        ] {
            assert_eq!(a.source, b.source, "frame {f}");
            assert_eq!(a.tick, b.tick, "frame {f}");
            assert_eq!(a.local_rotations, b.local_rotations, "frame {f}");
            assert_eq!(a.positions, b.positions, "frame {f}");
            estimated += usize::from(a.source == PoseSource::Estimated);
        }
    }
    assert!(estimated > 150, "only {estimated} estimated poses compared");
    // and the two models do give different poses (the far avatar really ran on tiny)
    let mut on_cpu64 = common::app(60.0);
    let far3 = common::spawn_played_avatar(&mut on_cpu64, "05_09");
    for _ in 0..90 {
        on_cpu64.update();
    }
    assert_ne!(
        pose(&mixed, far).local_rotations,
        pose(&on_cpu64, far3).local_rotations
    );
}

/// A switch of an avatar's model at run time (`cpu-64` → its own `tiny` at 2 s, back to the
/// shared `cpu-64` at 3.5 s) keeps the stream (a model step on every tick, no restart) and,
/// blended (`SageAvatar::model_blend`, 0.3 s), shows no jump: no frame's change of the shown
/// legs is larger than the largest of the same clip on either model alone. Switched at once
/// (`model_blend = 0`) it is a jump, so the blend is what keeps it smooth.
/// The model's own walking steps (`LocomotionSettings::model_walk()`) for the switching test:
/// its reference is the largest change of the legs per frame on either model alone, and the
/// default planted walking feet turn an ankle by up to 0.18 rad a frame at toe-off on 12_01
/// (the model's own steps: 0.06; measured 2026-12-24), which leaves an unblended switch
/// (0.44 rad) less than 4 times that.
fn model_walk(w: &mut World, a: Entity) {
    let mut avatar = w.get_mut::<SageAvatar>(a).unwrap();
    avatar.solve.locomotion = sage_avatar::plugin::LocomotionSettings::model_walk();
}

#[test]
fn switching_an_avatars_model_blends_without_a_jump() {
    let switched = |blend: f32| {
        run_with(300, move |f, w, a| {
            if f == 0 {
                model_walk(w, a);
            }
            w.get_mut::<SageAvatar>(a).unwrap().model_blend = blend;
            if f == 120 {
                w.entity_mut(a).insert(AvatarModel(common::tiny_engine()));
            }
            if f == 210 {
                w.entity_mut(a).remove::<AvatarModel>();
            }
        })
    };
    let largest = |run: &[Frame], frames: std::ops::Range<usize>| {
        run.windows(2)
            .enumerate()
            .filter(|(f, _)| frames.contains(&(f + 1)))
            .map(|(_, w)| legs_change(&w[0], &w[1]))
            .fold(0.0, f32::max)
    };
    let on_cpu64 = run_with(300, |f, w, a| {
        if f == 0 {
            model_walk(w, a);
        }
    });
    let on_tiny = run_with(300, |f, w, a| {
        if f == 0 {
            model_walk(w, a);
            w.entity_mut(a).insert(AvatarModel(common::tiny_engine()));
        }
    });
    // 12_01 loops after 4.3 s (a jump in the recording itself), so frames 30..250
    let reference = largest(&on_cpu64, 30..250).max(largest(&on_tiny, 30..250));
    let blended = switched(0.3);
    let abrupt = switched(0.0);
    // the stream goes on through both switches: one model step per tick, always estimated
    let steps = blended[260].steps - blended[100].steps;
    assert_eq!(steps, 160, "model steps from frame 100 to 260");
    for (f, fr) in blended.iter().enumerate().skip(30) {
        assert_eq!(fr.step.source, PoseSource::Estimated, "frame {f}");
    }
    let at_switch = |run: &[Frame]| largest(run, 120..135).max(largest(run, 210..225));
    let (smooth, jump) = (at_switch(&blended), at_switch(&abrupt));
    let worst = largest(&blended, 30..250);
    println!(
        "legs' largest change per frame: on either model alone {reference:.4} rad; \
         at the switches blended {smooth:.4}, at once {jump:.4}; blended run overall {worst:.4}"
    );
    assert!(
        worst <= 1.5 * reference,
        "blended: a change of {worst} rad against {reference} on either model alone"
    );
    assert!(
        jump > 4.0 * reference,
        "switched at once, the change ({jump} rad) is no jump against {reference}: the test \
         cannot tell a blend from none"
    );
    // and after the blend the avatar shows the new model's pose: the same as tiny alone
    // (the window is the same; only the refiner started afresh at the switch)
    let legs_apart = |a: &Frame, b: &Frame| legs_change(a, b);
    assert!(
        legs_apart(&blended[200], &on_tiny[200]) < legs_apart(&blended[200], &on_cpu64[200]),
        "at frame 200 the avatar is nearer cpu-64's pose than tiny's"
    );
}
