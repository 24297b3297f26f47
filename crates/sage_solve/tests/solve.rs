//! The solve pass on scripted poses: ground, foot locks, wrists, switches.
#![allow(clippy::needless_range_loop)]

use glam::{Quat, Vec2, Vec3};
use sage_body::ground::{FlatGround, Ground, GroundPiece, PlanarGround};
use sage_body::rotation::angle_between;
use sage_body::{Joint, NUM_JOINTS, Skeleton, forward_kinematics};
use sage_solve::{FootClearance, JointTarget, SolveInput, SolveSettings, Solver};

const FEET: FootClearance = FootClearance {
    toe: 0.045,
    ankle: 0.08,
};

/// Arms down, knees slightly bent: a standing pose (Y-up, facing +Z).
fn standing() -> [Quat; NUM_JOINTS] {
    let mut q = [Quat::IDENTITY; NUM_JOINTS];
    q[Joint::LeftShoulder.index()] = Quat::from_rotation_z(-1.2);
    q[Joint::RightShoulder.index()] = Quat::from_rotation_z(1.2);
    q[Joint::LeftElbow.index()] = Quat::from_rotation_y(-0.3);
    q[Joint::RightElbow.index()] = Quat::from_rotation_y(0.3);
    q[Joint::LeftHip.index()] = Quat::from_rotation_x(-0.1);
    q[Joint::RightHip.index()] = Quat::from_rotation_x(-0.1);
    q[Joint::LeftKnee.index()] = Quat::from_rotation_x(0.2);
    q[Joint::RightKnee.index()] = Quat::from_rotation_x(0.2);
    q[Joint::LeftAnkle.index()] = Quat::from_rotation_x(-0.1);
    q[Joint::RightAnkle.index()] = Quat::from_rotation_x(-0.1);
    q
}

/// The pelvis height at which the standing pose's lowest toe is `above` over the sole level 0.
fn pelvis_height(s: &Skeleton, local: &[Quat; NUM_JOINTS], above: f32) -> f32 {
    let f = forward_kinematics(s, local, Vec3::ZERO);
    let toe = f.positions[10].y.min(f.positions[11].y);
    -toe + FEET.toe + above
}

fn input<'a>(s: &'a Skeleton, local: [Quat; NUM_JOINTS], pelvis: Vec3) -> SolveInput<'a> {
    SolveInput {
        skeleton: s,
        scale: 1.0,
        local,
        pelvis,
        head: None,
        wrists: [None, None],
        feet: FEET,
        dt: 1.0 / 60.0,
    }
}

fn assert_above(g: &dyn Ground, p: &[Vec3; NUM_JOINTS], what: &str) {
    for (j, x) in p.iter().enumerate() {
        let floor = g.height(x.x, x.z);
        let need = match j {
            10 | 11 => floor + FEET.toe,
            7 | 8 => floor + FEET.ankle,
            _ => floor,
        };
        assert!(
            x.y >= need - 1e-4,
            "{what}: joint {j} at {} below {need}",
            x.y
        );
    }
}

#[test]
fn no_joint_below_a_sloped_or_stepped_ground() {
    let s = Skeleton::smpl_mean();
    let local = standing();
    // the model's feet 3 cm into the floor
    let h = pelvis_height(&s, &local, -0.03);
    let slope = 8f32.to_radians();
    let grounds = [
        (
            "slope",
            PlanarGround {
                base: FlatGround { height: -10.0 },
                pieces: vec![GroundPiece {
                    min: Vec2::splat(-10.0),
                    max: Vec2::splat(10.0),
                    point: Vec3::ZERO,
                    normal: Vec3::new(0.0, slope.cos(), -slope.sin()),
                }],
            },
        ),
        (
            "step",
            PlanarGround {
                base: FlatGround { height: 0.0 },
                // a 15 cm step under the left foot only
                pieces: vec![GroundPiece::flat(
                    Vec2::new(0.0, -1.0),
                    Vec2::new(1.0, 1.0),
                    0.15,
                )],
            },
        ),
    ];
    for (name, g) in &grounds {
        let mut solver = Solver::new();
        let settings = SolveSettings::default();
        for frame in 0..120 {
            // walk slowly forward over the ground
            let pelvis = Vec3::new(0.0, h, -0.3 + 0.005 * frame as f32);
            let out = solver.solve(&input(&s, local, pelvis), g, &settings);
            assert_above(g, &out.positions, &format!("{name} frame {frame}"));
            assert!(out.local.iter().all(|q| q.is_finite()));
        }
    }
}

#[test]
fn a_locked_foot_drifts_under_a_millimetre() {
    let s = Skeleton::smpl_mean();
    let local = standing();
    let h = pelvis_height(&s, &local, 0.0);
    let g = FlatGround { height: 0.0 };
    let mut solver = Solver::new();
    let settings = SolveSettings::default();
    let mut locked: [Option<Vec3>; 2] = [None, None];
    let mut drift = [0.0f32; 2];
    // the model's body (and feet) slides 2 mm per step for 40 steps: feet stay planted
    for frame in 0..40 {
        let pelvis = Vec3::new(0.002 * frame as f32, h, 0.0);
        let out = solver.solve(&input(&s, local, pelvis), &g, &settings);
        assert_eq!(out.contact, [true, true], "frame {frame}");
        if frame >= 10 {
            for (k, toe) in [10, 11].into_iter().enumerate() {
                let l = *locked[k].get_or_insert(out.positions[toe]);
                drift[k] = drift[k].max(l.distance(out.positions[toe]));
            }
        }
    }
    assert!(drift[0] < 1e-3 && drift[1] < 1e-3, "drift {drift:?}");
}

#[test]
fn wrists_meet_their_targets_and_solve_off_changes_nothing() {
    let s = Skeleton::smpl_mean();
    let local = standing();
    let h = pelvis_height(&s, &local, 0.0);
    let pelvis = Vec3::new(0.0, h, 0.0);
    let g = FlatGround::default();
    let fk = forward_kinematics(&s, &local, pelvis);
    let shoulder = [fk.positions[16], fk.positions[17]];
    let mut worst_p = 0.0f32;
    let mut worst_r = 0.0f32;
    let mut seed = 5u64;
    let mut r = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    };
    let mut solver = Solver::new();
    for _ in 0..500 {
        let mut wrists = [None, None];
        for k in 0..2 {
            let dir =
                Vec3::new(r() * 0.5 + if k == 0 { 0.5 } else { -0.5 }, r(), r() + 0.5).normalize();
            wrists[k] = Some(JointTarget {
                position: shoulder[k] + dir * (0.15 + 0.35 * r().abs()),
                rotation: Quat::from_scaled_axis(Vec3::new(r(), r(), r()) * 2.0),
                weight: 1.0,
            });
        }
        let mut inp = input(&s, local, pelvis);
        inp.wrists = wrists;
        let out = solver.solve(&inp, &g, &SolveSettings::default());
        for k in 0..2 {
            let t = wrists[k].unwrap();
            worst_p = worst_p.max(out.positions[20 + k].distance(t.position));
            worst_r = worst_r.max(angle_between(out.global[20 + k], t.rotation));
        }
        // solve off: exactly the input
        let off = Solver::new().solve(&inp, &g, &SolveSettings::off());
        assert_eq!(off.pelvis, pelvis);
        for j in 0..NUM_JOINTS {
            assert!(angle_between(off.local[j], local[j]) < 1e-6, "joint {j}");
        }
    }
    assert!(worst_p <= 1e-3, "worst wrist position error {worst_p}");
    assert!(
        worst_r <= 0.5f32.to_radians(),
        "worst wrist rotation error {worst_r}"
    );
}

#[test]
fn collar_assist_extends_the_reach() {
    let s = Skeleton::smpl_mean();
    let local = standing();
    let pelvis = Vec3::new(0.0, pelvis_height(&s, &local, 0.0), 0.0);
    let fk = forward_kinematics(&s, &local, pelvis);
    let arm =
        fk.positions[16].distance(fk.positions[18]) + fk.positions[18].distance(fk.positions[20]);
    // straight forward, 4 cm beyond the arm
    let target = fk.positions[16] + Vec3::Z * (arm + 0.04);
    let mut inp = input(&s, local, pelvis);
    inp.wrists[0] = Some(JointTarget {
        position: target,
        rotation: Quat::IDENTITY,
        weight: 1.0,
    });
    let g = FlatGround::default();
    let on = Solver::new().solve(&inp, &g, &SolveSettings::default());
    let off = Solver::new().solve(
        &inp,
        &g,
        &SolveSettings {
            collar_assist: false,
            ..SolveSettings::default()
        },
    );
    assert!(
        on.positions[20].distance(target) < 1e-3,
        "{}",
        on.positions[20].distance(target)
    );
    assert!(off.positions[20].distance(target) > 0.03);
}

/// A player standing still (the head tracker fixed) whose model bows: the spine bends forward
/// by up to 0.5 rad and the model's pelvis, placed under the tracked head, swings back off the
/// feet. Returns the feet's total paths, the steps taken, the head's worst distance from its
/// tracker and the pelvis's worst distance outside the feet's support.
fn bow(max_lean: f32) -> ([f32; 2], u64, f32, f32) {
    let s = Skeleton::smpl_mean();
    let g = FlatGround { height: 0.0 };
    let mut settings = SolveSettings::default();
    settings.locomotion.max_lean = max_lean;
    let mut solver = Solver::new();
    let rest = standing();
    let h = pelvis_height(&s, &rest, 0.0);
    let head = forward_kinematics(&s, &rest, Vec3::new(0.0, h, 0.0)).positions[Joint::Head.index()];
    let (mut path, mut last) = ([0.0f32; 2], [None::<Vec3>; 2]);
    let (mut head_err, mut outside) = (0.0f32, 0.0f32);
    for frame in 0..240 {
        let t = frame as f32 / 60.0;
        let u = (t / 2.0).clamp(0.0, 1.0);
        let mut local = rest;
        local[Joint::Spine1.index()] = Quat::from_rotation_x(0.5 * u * u * (3.0 - 2.0 * u));
        // the model's pelvis under the tracked head
        let rel = forward_kinematics(&s, &local, Vec3::ZERO).positions[Joint::Head.index()];
        let mut inp = input(&s, local, head - rel);
        inp.head = Some(JointTarget {
            position: head,
            rotation: Quat::IDENTITY,
            weight: 1.0,
        });
        let out = solver.solve(&inp, &g, &settings);
        if frame >= 60 {
            for (k, j) in [10, 11].into_iter().enumerate() {
                if let Some(l) = last[k] {
                    path[k] += out.positions[j].distance(l);
                }
                last[k] = Some(out.positions[j]);
            }
        }
        head_err = head_err.max(out.positions[Joint::Head.index()].distance(head));
        let pts: Vec<Vec2> = [7, 8, 10, 11]
            .map(|j| Vec2::new(out.positions[j].x, out.positions[j].z))
            .to_vec();
        let pelvis = Vec2::new(out.pelvis.x, out.pelvis.z);
        outside = outside.max(sage_solve::stance::outside_distance(&pts, pelvis));
    }
    (path, solver.steps_taken(), head_err, outside)
}

#[test]
fn a_bow_leans_the_body_over_planted_feet_instead_of_stepping() {
    // without the lean the pelvis leaves the support and the stance steps
    let (_, steps, head0, out) = bow(0.0);
    assert!(
        steps > 0 && out > 0.1,
        "no lean: {steps} steps, pelvis {out} m outside"
    );
    // with it: no step, the feet still, the pelvis back over the feet; the lean turns the body
    // about the head, so the head is no farther from its tracker (the legs' pelvis drop,
    // which both do, moves it)
    let (path, steps, head, out) = bow(SolveSettings::default().locomotion.max_lean);
    assert_eq!(steps, 0);
    assert!(path[0] < 0.005 && path[1] < 0.005, "{path:?}");
    assert!(out < 0.07, "pelvis {out} m outside the support");
    assert!(
        head <= head0 + 1e-3,
        "the head {head} m off its tracker, {head0} without the lean"
    );
}

#[test]
fn without_the_locomotion_state_the_walking_settings_change_nothing() {
    // a gliding, swinging walk with the head tracked: with `enabled` off, the planted-walk,
    // phase and gait settings must leave the solve as it was before the locomotion state
    let s = Skeleton::smpl_mean();
    let g = FlatGround { height: 0.0 };
    let run = |loco: sage_solve::LocomotionSettings| {
        let mut solver = Solver::new();
        let settings = SolveSettings {
            locomotion: loco,
            ..SolveSettings::default()
        };
        let mut out = Vec::new();
        for frame in 0..240 {
            let t = frame as f32 / 60.0;
            let mut local = standing();
            let swing = 0.4 * (t * 6.0).sin();
            local[Joint::LeftHip.index()] = Quat::from_rotation_x(-0.1 + swing);
            local[Joint::RightHip.index()] = Quat::from_rotation_x(-0.1 - swing);
            let h = pelvis_height(&s, &local, 0.01);
            let pelvis = Vec3::new(0.0, h, 1.2 * t);
            let head = forward_kinematics(&s, &local, pelvis).positions[Joint::Head.index()];
            let mut inp = input(&s, local, pelvis);
            inp.head = Some(JointTarget {
                position: head,
                rotation: Quat::IDENTITY,
                weight: 1.0,
            });
            let o = solver.solve(&inp, &g, &settings);
            out.push((o.positions, o.contact));
        }
        out
    };
    let off = sage_solve::LocomotionSettings::off();
    let plain = run(sage_solve::LocomotionSettings {
        reach_contacts: false,
        stride_warp: false,
        phase_steps: false,
        phase_gait: false,
        leg_warp: false,
        ..off
    });
    for (what, on) in [
        (
            "planted walk",
            sage_solve::LocomotionSettings {
                enabled: false,
                ..sage_solve::LocomotionSettings::planted_walk()
            },
        ),
        (
            "phase and gait",
            sage_solve::LocomotionSettings {
                phase_steps: true,
                phase_gait: true,
                leg_warp: true,
                reach_contacts: true,
                stride_warp: true,
                ..off
            },
        ),
    ] {
        assert!(
            on.reach_contacts && on.stride_warp,
            "the defaults walk planted"
        );
        assert_eq!(run(on), plain, "{what}");
    }
}
