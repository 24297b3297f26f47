//! The locomotion state in the plugin, on scripted trackers: a standing player who sways, nods
//! and gestures keeps both feet where they are; a walk steps; a turn on the spot re-plants the
//! feet; a crouch bends the knees with the feet in place; headset noise does not make a
//! standing avatar step. Headless (MinimalPlugins, manual 60 Hz time steps), the shipped
//! weights, the plugin's default settings (`SageAvatar::default()`: `SolveSettings::game()`).
mod common;
use bevy::ecs::system::RunSystemOnce;
use bevy::prelude::*;
use sage_avatar::plugin::prelude::*;
use sage_avatar::plugin::{SpawnSageAvatar, model_head_height};
use sage_body::Joint;
use sage_motion::recording::Recording;

/// The scripted player: a base standing pose (the first frame of the shipped 12_01 recording,
/// moved to the origin and turned to face +Z) changed by `motion(t)`: a translation of the whole
/// body, a yaw about the head, and per-tracker offsets (head, left hand, right hand).
#[derive(Resource, Clone)]
struct Script {
    base: [(Vec3, Quat); 3],
    motion: fn(f32) -> Motion,
    noise: f32,
}

#[derive(Default)]
struct Motion {
    translate: Vec3,
    yaw: f32,
    head_rot: Quat,
    offsets: [Vec3; 3],
}

#[derive(Component)]
struct Scripted(usize);

/// A deterministic hash noise in [−1, 1].
fn noise(seed: u64) -> f32 {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03;
    x ^= x >> 29;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 32;
    (x as f64 / u64::MAX as f64 * 2.0 - 1.0) as f32
}

fn drive(time: Res<Time>, script: Res<Script>, mut q: Query<(&Scripted, &mut Transform)>) {
    let t = time.elapsed_secs();
    let m = (script.motion)(t);
    let frame = (t * 60.0).round() as u64;
    let head = script.base[0].0;
    let turn = Quat::from_rotation_y(m.yaw);
    for (s, mut tf) in &mut q {
        let (p, r) = script.base[s.0];
        // turn about the head's vertical axis, then move
        let rel = p - Vec3::new(head.x, 0.0, head.z);
        let mut pos = turn * rel + Vec3::new(head.x, 0.0, head.z) + m.translate + m.offsets[s.0];
        let mut rot = turn * r;
        if s.0 == 0 {
            rot = turn * m.head_rot * r;
        }
        if script.noise > 0.0 {
            // the headset model's size: 3 mm per axis, 0.5° per axis
            let k = frame * 8 + s.0 as u64 * 101;
            pos += Vec3::new(noise(k), noise(k + 1), noise(k + 2)) * script.noise * 1.7;
            let e = 0.5f32.to_radians() * 1.7;
            rot = Quat::from_euler(
                EulerRot::XYZ,
                noise(k + 3) * e,
                noise(k + 4) * e,
                noise(k + 5) * e,
            ) * rot;
        }
        tf.translation = pos;
        tf.rotation = rot.normalize();
    }
}

fn base_pose() -> [(Vec3, Quat); 3] {
    let rec = Recording::from_path(common::asset("recordings/12_01.sagerec")).unwrap();
    let f = &rec.frames[0];
    let head = f.poses[0].position;
    let f0 = f.poses[0].rotation * Vec3::Z;
    // face +Z, head over the origin, at the model's head height (so the avatar's scale is 1)
    let face = Quat::from_rotation_y(-f0.x.atan2(f0.z));
    let lift = model_head_height() - head.y;
    [0, 1, 2].map(|k| {
        let p = f.poses[k].position - Vec3::new(head.x, 0.0, head.z);
        (
            face * p + Vec3::Y * lift,
            (face * f.poses[k].rotation).normalize(),
        )
    })
}

/// Runs `seconds` of the script; returns every model step's pose after calibration.
fn run(
    motion: fn(f32) -> Motion,
    noise: f32,
    seconds: f32,
    settings: fn(SageAvatar) -> SageAvatar,
) -> Vec<BodyPose> {
    let mut app = common::app(60.0);
    app.insert_resource(Script {
        base: base_pose(),
        motion,
        noise,
    });
    app.add_systems(Update, drive.before(SageSystems::Gather));
    let avatar = app
        .world_mut()
        .run_system_once(move |mut commands: Commands| {
            let a = commands
                .spawn_sage_avatar(settings(SageAvatar::default()))
                .root;
            for role in TrackerRole::ALL {
                commands.spawn((
                    Transform::default(),
                    Tracker::new(role, a),
                    Scripted(role.index()),
                ));
            }
            a
        })
        .unwrap();
    let mut poses: Vec<BodyPose> = Vec::new();
    let mut calibrated = false;
    for _ in 0..(seconds * 60.0) as usize {
        app.update();
        if !calibrated {
            let done = app.world().resource::<Messages<CalibrationDone>>();
            calibrated = !done.is_empty();
        }
        if calibrated
            && let Some(b) = app.world().get::<BodyPose>(avatar)
            && poses.last().is_none_or(|p| p.tick != b.tick)
        {
            poses.push(b.clone());
        }
    }
    assert!(calibrated, "no calibration");
    for p in &poses {
        assert!(p.positions.iter().all(|x| x.is_finite()), "NaN");
    }
    poses
}

/// Total path (metres) of the toe and ankle joints of each foot over the poses.
fn foot_paths(poses: &[BodyPose]) -> [f32; 2] {
    let joints = [
        [Joint::LeftFoot, Joint::LeftAnkle],
        [Joint::RightFoot, Joint::RightAnkle],
    ];
    joints.map(|js| {
        js.iter()
            .map(|j| {
                poses
                    .windows(2)
                    .map(|w| w[0].position(*j).distance(w[1].position(*j)))
                    .sum::<f32>()
            })
            .fold(0.0f32, f32::max)
    })
}

/// Standing: ±3 cm of head sway, nodding, both hands gesturing (waving, pointing).
fn standing(t: f32) -> Motion {
    let stand = (t - 1.5).max(0.0);
    Motion {
        offsets: [
            Vec3::new(0.03 * (stand * 1.7).sin(), 0.0, 0.02 * (stand * 1.1).sin()),
            Vec3::new(
                0.1 * (stand * 3.0).sin(),
                0.15 * (stand * 2.0).sin().abs(),
                0.12 * (stand * 1.3).sin(),
            ),
            Vec3::new(
                -0.08 * (stand * 2.5).cos(),
                0.2 * (stand * 1.6).sin(),
                0.15 * (stand * 0.9).sin(),
            ),
        ],
        head_rot: Quat::from_rotation_x(0.25 * (stand * 2.2).sin())
            * Quat::from_rotation_y(0.3 * (stand * 0.7).sin()),
        ..Default::default()
    }
}

#[test]
fn standing_and_gesturing_keeps_both_feet_still() {
    let poses = run(standing, 0.0, 11.5, |a| a);
    assert!(poses.len() > 500, "{} poses", poses.len());
    let paths = foot_paths(&poses);
    let states: std::collections::BTreeSet<_> = poses.iter().map(|p| p.locomotion).collect();
    println!("standing: foot paths {paths:?} m, states {states:?}");
    assert!(paths[0] < 0.01 && paths[1] < 0.01, "{paths:?}");
    assert!(poses.iter().all(|p| p.locomotion.planted()), "{states:?}");
}

#[test]
fn standing_with_headset_noise_keeps_both_feet_still() {
    let poses = run(standing, 0.003, 11.5, |a| a);
    let paths = foot_paths(&poses);
    println!("standing with noise: foot paths {paths:?} m");
    assert!(paths[0] < 0.01 && paths[1] < 0.01, "{paths:?}");
}

/// 2 s standing, then 3 m forward at 1 m/s with a 2 cm head bob at the step rate (0.55 s),
/// hands swinging, then standing.
fn walking(t: f32) -> Motion {
    let w = (t - 2.0).clamp(0.0, 3.0);
    let moving = t > 2.0 && t < 5.0;
    let phase = std::f32::consts::PI * w / 0.55;
    let bob = if moving {
        -0.02 * (2.0 * phase).cos().abs()
    } else {
        0.0
    };
    let sway = if moving { 0.02 * phase.sin() } else { 0.0 };
    let swing = if moving { 0.15 * phase.sin() } else { 0.0 };
    Motion {
        translate: Vec3::new(sway, bob, w),
        offsets: [Vec3::ZERO, Vec3::Z * swing, -Vec3::Z * swing],
        ..Default::default()
    }
}

/// Contact starts per foot and the worst slide of a planted foot (metres).
fn steps(poses: &[BodyPose]) -> (Vec<(usize, usize)>, f32) {
    let mut starts = Vec::new();
    let mut worst = 0.0f32;
    for k in 0..2 {
        let toe = [Joint::LeftFoot, Joint::RightFoot][k];
        let mut planted_at: Option<Vec3> = None;
        for (i, p) in poses.iter().enumerate() {
            if p.foot_contact[k] {
                let at = *planted_at.get_or_insert(p.position(toe));
                let d = p.position(toe) - at;
                worst = worst.max(Vec2::new(d.x, d.z).length());
                if i > 0 && !poses[i - 1].foot_contact[k] {
                    starts.push((i, k));
                }
            } else {
                planted_at = None;
            }
        }
    }
    starts.sort();
    (starts, worst)
}

#[test]
fn walking_takes_alternating_steps_and_planted_feet_do_not_slide() {
    // the plugin's defaults (planted walking feet: the model's strides lengthened, each stance
    // held from its swing, a foot left behind rolled onto its toes or dragged along the
    // ground): on this scripted walk (a head gliding at 1 m/s with a bob, hands swinging) at
    // least 4 alternating steps, no planted foot sliding, the body carried along, a foot on the
    // floor (measured 2026-12-24: 7 contact starts, 7 alternating, worst slide 1.0 cm, both
    // feet up in 0 % of the poses)
    let w = walk_with("defaults", |a| a);
    assert!(w.alternating >= 4, "{:?}", w.starts);
    assert!(w.slide < 0.03, "a planted foot slid {} m", w.slide);
    assert!(w.moved > 2.5, "the body moved {} m", w.moved);
    assert!(
        w.floating < 0.1,
        "both feet off the floor in {} of the poses",
        w.floating
    );
    assert!(w.walked > 120, "{} poses in the walking state", w.walked);
}

/// [`walking`], then standing and gesturing as [`standing`] from 5.5 s (a tracker that holds
/// perfectly still is taken for a stalled one).
fn walking_then_standing(t: f32) -> Motion {
    let mut m = walking(t);
    if t > 5.5 {
        let s = standing(t - 4.0);
        for k in 0..3 {
            m.offsets[k] += s.offsets[k];
        }
        m.head_rot = s.head_rot;
    }
    m
}

#[test]
fn a_walk_that_stops_sets_both_feet_down_and_keeps_them_there() {
    // the scripted walk, then 5 s standing and gesturing: once the walk has ended (the state
    // planted), the feet come down where they are and stay there, on the floor (measured
    // 2026-12-24: foot paths 5 and 4 mm, highest toe joint 3.3 cm; the solve before the "down"
    // steps lost their arc passes too: this walk ends with both feet on the floor, and the
    // arc is tested in `sage_solve`'s `a_foot_coming_down_where_it_is_is_not_lifted`)
    let poses = run(walking_then_standing, 0.0, 11.0, |a| a);
    let ended = 1 + poses
        .iter()
        .rposition(|p| p.locomotion == Locomotion::Walking)
        .expect("it walks");

    // the walk must have ended before the last 2.5 s
    assert!(
        ended + 150 < poses.len(),
        "ended at pose {ended} of {}",
        poses.len()
    );
    // half a step's time to come down, then still
    let after = &poses[ended + 12..];
    let paths = foot_paths(after);
    let highest = after
        .iter()
        .map(|p| {
            p.position(Joint::LeftFoot)
                .y
                .max(p.position(Joint::RightFoot).y)
        })
        .fold(0.0f32, f32::max);
    println!(
        "a walk that stops: planted from pose {ended}, then foot paths {paths:?} m, highest toe {highest:.3} m"
    );
    assert!(after.iter().all(|p| p.locomotion.planted()));
    assert!(paths[0] < 0.01 && paths[1] < 0.01, "{paths:?}");
    assert!(highest < 0.06, "a toe {highest} m up");
}

#[test]
fn walking_on_the_models_steps_does_not_slide_a_planted_foot() {
    // `LocomotionSettings::model_walk()` (the default before 2026-12-24): the model's feet
    // glide on this walk, so few contacts come (2 alternating, measured 2026-12-24); what must
    // hold is that the body follows and a planted foot stays put
    let Walked { slide, moved, .. } = walk_with("model_walk()", |a| {
        let mut s = a.solve;
        s.locomotion = sage_avatar::plugin::LocomotionSettings::model_walk();
        a.with_solve(s)
    });
    assert!(slide < 0.03, "a planted foot slid {slide} m");
    assert!(moved > 2.5, "the body moved {moved} m");
}

#[test]
fn walking_on_procedural_steps_alternates() {
    // with `glide_time` on (the feet step procedurally when the model's glide): alternating
    // steps, no planted foot sliding
    let poses = run(walking, 0.0, 6.5, |a| {
        let mut s = a.solve;
        s.locomotion.glide_time = 0.5;
        a.with_solve(s)
    });
    let (starts, slide) = steps(&poses);
    let alternating = starts.windows(2).filter(|w| w[0].1 != w[1].1).count() + 1;
    println!(
        "walking (procedural steps): {} contact starts, {alternating} alternating, worst planted slide {slide:.3} m",
        starts.len()
    );
    assert!(alternating >= 4, "{starts:?}");
    assert!(slide < 0.03, "a planted foot slid {slide} m");
}

/// The share of the poses with both toe joints more than 6 cm above the floor (the toe joint
/// sits ~3 cm above the sole: `tests/readme.rs` asks the same of the README's walk).
fn floating(poses: &[BodyPose]) -> f32 {
    let up = poses
        .iter()
        .filter(|p| {
            let y = |j: Joint| p.position(j).y;
            y(Joint::LeftFoot).min(y(Joint::RightFoot)) >= 0.06
        })
        .count();
    up as f32 / poses.len().max(1) as f32
}

/// What [`walk_with`] measured of a scripted walk.
struct Walked {
    /// Contact starts (pose index, foot).
    starts: Vec<(usize, usize)>,
    /// Contact starts on the other foot than the one before, plus one.
    alternating: usize,
    /// The worst slide of a planted foot (metres).
    slide: f32,
    /// How far the pelvis moved forward (metres).
    moved: f32,
    /// The share of the poses with both feet off the floor.
    floating: f32,
    /// Poses in the walking state.
    walked: usize,
}

/// The scripted walk with the avatar's settings changed by `settings` (printed as `what`).
fn walk_with(what: &str, settings: fn(SageAvatar) -> SageAvatar) -> Walked {
    let poses = run(walking, 0.0, 6.5, settings);
    let (starts, slide) = steps(&poses);
    let alternating = starts.windows(2).filter(|w| w[0].1 != w[1].1).count() + 1;
    let moved =
        poses.last().unwrap().position(Joint::Pelvis).z - poses[0].position(Joint::Pelvis).z;
    let floating = floating(&poses);
    let walked = poses
        .iter()
        .filter(|p| p.locomotion == Locomotion::Walking)
        .count();
    println!(
        "walking ({what}): {} contact starts, {alternating} alternating, worst planted slide {slide:.3} m, pelvis moved {moved:.2} m, both feet off the floor in {:.0} % of the poses",
        starts.len(),
        floating * 100.0
    );
    Walked {
        starts,
        alternating,
        slide,
        moved,
        floating,
        walked,
    }
}

#[test]
fn walking_on_the_gait_phase_alternates() {
    // with `phase_gait` on (steps timed by the head's bob and sway): alternating steps, no
    // planted foot sliding, the body carried along
    let Walked {
        starts,
        alternating,
        slide,
        moved,
        ..
    } = walk_with("gait phase", |a| {
        let mut s = a.solve;
        s.locomotion.phase_gait = true;
        a.with_solve(s)
    });
    assert!(alternating >= 4, "{starts:?}");
    assert!(slide < 0.03, "a planted foot slid {slide} m");
    assert!(moved > 2.5, "the body moved {moved} m");
}

#[test]
fn walking_on_the_feet_swing_reports_dragged_feet_as_not_planted() {
    // the defaults without `stride_warp` (a walking foot's contact from its swing relative to
    // the pelvis, not from its height; the model's strides as they are): the model's gliding
    // feet are held through their stance. A foot the leg cannot keep at its lock is dragged
    // and reported as not planted; what must hold is that a foot reported planted does not
    // slide
    let Walked {
        starts,
        slide,
        moved,
        ..
    } = walk_with("the feet's swing", |a| {
        let mut s = a.solve;
        s.locomotion.stride_warp = false;
        a.with_solve(s)
    });
    assert!(!starts.is_empty(), "no stance held at all");
    assert!(slide < 0.03, "a planted foot slid {slide} m");
    assert!(moved > 2.5, "the body moved {moved} m");
}

/// 1.5 s standing, then a 180° turn on the spot over 3 s, then standing.
fn turning(t: f32) -> Motion {
    let u = ((t - 1.5) / 3.0).clamp(0.0, 1.0);
    Motion {
        yaw: std::f32::consts::PI * u * u * (3.0 - 2.0 * u),
        ..Default::default()
    }
}

#[test]
fn turning_on_the_spot_replants_the_feet_and_the_pelvis_follows() {
    let poses = run(turning, 0.0, 6.5, |a| a);
    let (starts, _) = steps(&poses);
    let yaw = |p: &BodyPose| {
        let f = p.rotation(Joint::Pelvis) * Vec3::Z;
        f.x.atan2(f.z)
    };
    let turned = sage_solve::locomotion::wrap_angle(yaw(poses.last().unwrap()) - yaw(&poses[0]));
    // the feet's own turn
    let foot_yaw = |p: &BodyPose, j: Joint| {
        let d = p.position(j)
            - p.position([Joint::LeftAnkle, Joint::RightAnkle][(j == Joint::RightFoot) as usize]);
        d.x.atan2(d.z)
    };
    let feet_turn = [Joint::LeftFoot, Joint::RightFoot].map(|j| {
        sage_solve::locomotion::wrap_angle(
            foot_yaw(poses.last().unwrap(), j) - foot_yaw(&poses[0], j),
        )
        .abs()
    });
    println!(
        "turning: {} contact starts, pelvis turned {:.0}°, feet turned {:.0}° / {:.0}°",
        starts.len(),
        turned.to_degrees(),
        feet_turn[0].to_degrees(),
        feet_turn[1].to_degrees()
    );
    assert!(starts.len() >= 2, "{starts:?}");
    assert!(
        turned.abs() > 150f32.to_radians(),
        "pelvis turned {}°",
        turned.to_degrees()
    );
    assert!(
        feet_turn.iter().all(|a| *a > 120f32.to_radians()),
        "{feet_turn:?}"
    );
}

/// 1.5 s standing, then 40 cm down over 1 s, held.
fn crouching(t: f32) -> Motion {
    let u = (t - 1.5).clamp(0.0, 1.0);
    let d = -0.4 * u * u * (3.0 - 2.0 * u);
    Motion {
        translate: Vec3::new(0.0, d, 0.0),
        ..Default::default()
    }
}

#[test]
fn crouching_bends_the_knees_and_the_feet_stay() {
    let poses = run(crouching, 0.0, 5.0, |a| a);
    let knee = |p: &BodyPose, side: usize| {
        let [h, k, a] = [
            [Joint::LeftHip, Joint::LeftKnee, Joint::LeftAnkle],
            [Joint::RightHip, Joint::RightKnee, Joint::RightAnkle],
        ][side];
        (p.position(h) - p.position(k)).angle_between(p.position(a) - p.position(k))
    };
    let (first, last) = (&poses[0], poses.last().unwrap());
    let bend = [0, 1].map(|s| (knee(first, s) - knee(last, s)).to_degrees());
    let paths = foot_paths(&poses);
    println!(
        "crouching: knees bent by {bend:?}°, foot paths {paths:?} m, state {:?}",
        last.locomotion
    );
    assert!(bend.iter().all(|b| *b > 25.0), "{bend:?}");
    assert!(paths[0] < 0.02 && paths[1] < 0.02, "{paths:?}");
    assert_eq!(last.locomotion, Locomotion::Crouching);
}
