//! `sage data locomotion`: the ground truth behind the locomotion state's thresholds
//! (`sage_solve::locomotion`, `docs/solve.md`): pelvis speeds by category, the head's speed, yaw
//! rate, height and place over the feet while both feet are planted, the head's bob and sway
//! against the feet's contacts, and what the detector makes of the ground truth's own heads.

use crate::data::StatsArgs;
use anyhow::Result;
use glam::{Quat, Vec2, Vec3};
use sage_body::{NUM_JOINTS, Skeleton, forward_kinematics};
use sage_motion::dataset::{Dataset, Split};
use sage_motion::metrics::{
    FloorSpec, MotionCategories, MotionCategory, clip_floor, motion_categories, toe_contacts,
};
use sage_solve::locomotion::{Locomotion, LocomotionDetector, LocomotionSettings};
use sage_solve::stance::outside_distance;
use std::collections::BTreeMap;

/// Percentiles of `v` as Markdown cells (`a | b | …`).
fn pct(v: &mut [f32], ps: &[f32]) -> String {
    crate::data::percentile_values(v, ps)
        .iter()
        .map(|x| format!("{x:.3}"))
        .collect::<Vec<_>>()
        .join(" | ")
}

/// `sage data locomotion` arguments.
#[derive(clap::Args)]
pub struct LocomotionArgs {
    #[command(flatten)]
    pub stats: StatsArgs,
    /// Try the detector with this walking speed (m/s) instead of `LocomotionSettings::CMU`'s.
    #[arg(long)]
    pub walk_on: Option<f32>,
    /// …this walk hold (s).
    #[arg(long)]
    pub walk_hold: Option<f32>,
    /// …this speed window (s).
    #[arg(long)]
    pub window: Option<f32>,
}

/// Runs the study on the train split of `a.data`.
pub fn run(args: LocomotionArgs) -> Result<()> {
    let a = &args.stats;
    let mut loco = LocomotionSettings::CMU;
    if let Some(v) = args.walk_on {
        loco = loco.with_walk_on(v);
    }
    if let Some(v) = args.walk_hold {
        loco.walk_hold = v;
    }
    if let Some(v) = args.window {
        loco.window = v;
    }
    let d = Dataset::load(&a.data)?;
    let split = crate::data::load_split(&a.split)?;
    let clips = split.select(&d, Some(Split::Train));
    let s = Skeleton::smpl_mean();
    let spec = FloorSpec::CMU;
    let cats_spec = MotionCategories::CMU;
    let rest = forward_kinematics(&s, &[Quat::IDENTITY; NUM_JOINTS], Vec3::ZERO).positions;
    let standing_h = rest[15].y - rest[10].y.min(rest[11].y);

    let mut root_speed = Vec::new();
    let mut cat_frames: BTreeMap<&str, usize> = BTreeMap::new();
    // both feet planted
    let (mut p_speed, mut p_yaw, mut p_out, mut p_height) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut head_speed_by_cat: BTreeMap<&str, Vec<f32>> = BTreeMap::new();
    // the detector on the ground truth's heads: frames per (GT category, detected state)
    let mut confusion: BTreeMap<(&str, &str), usize> = BTreeMap::new();
    let mut planted_lifts = 0usize;
    let mut planted_frames = 0usize;
    // gait
    let (mut ff_offset, mut ff_side_ok, mut ff_n) = (Vec::new(), 0usize, 0usize);
    let mut toe_off = Vec::new();
    let mut step_gap = Vec::new();
    // standing steps: swing durations and heights
    let (mut swing_t, mut swing_h) = (Vec::new(), Vec::new());
    let mut minutes = 0.0f64;
    let mut p_pelvis_out = Vec::new();
    let mut heights: BTreeMap<&str, Vec<f32>> = BTreeMap::new();
    let (mut real_t, mut real_h) = (Vec::new(), Vec::new());
    for c in &clips {
        let fps = c.fps as f64;
        let fk: Vec<_> = c
            .local_rotations
            .iter()
            .zip(&c.root_translation)
            .map(|(l, r)| forward_kinematics(&s, l, *r))
            .collect();
        let p: Vec<[Vec3; NUM_JOINTS]> = fk.iter().map(|f| f.positions).collect();
        let n = p.len();
        if n < 10 {
            continue;
        }
        minutes += n as f64 / fps / 60.0;
        let floor = clip_floor(&p, spec.percentile);
        let contacts = toe_contacts(&p, &spec, floor, fps);
        let cats = motion_categories(&p, fps, &cats_spec);
        let half = (cats_spec.window as f64 * fps / 2.0).round() as usize;
        for t in 0..n {
            let a = t.saturating_sub(half);
            let b = (t + half).min(n - 1);
            let d = p[b][0] - p[a][0];
            root_speed.push((d.x.hypot(d.y) as f64 * fps / (b - a).max(1) as f64) as f32);
            *cat_frames.entry(cat_name(cats[t])).or_default() += 1;
        }
        // the head tracker's view (Y up), through the detector
        let mut det = LocomotionDetector::new();
        let w = (loco.window as f64 * fps).round() as usize;
        let dt = (1.0 / fps) as f32;
        let bevy = |x: Vec3| sage_body::model_to_bevy_pos(x);
        let mut states = Vec::with_capacity(n);
        let mut falls = Vec::new();
        for t in 0..n {
            let head = bevy(p[t][15]);
            let rot = sage_body::model_to_bevy_rot(fk[t].global_rotations[15]);
            let body = if loco.pelvis_speed {
                bevy(p[t][0])
            } else {
                head
            };
            let st = det.update(head, rot, body, floor, standing_h, dt, 1.0, &loco);
            states.push(st);
            if let Some(f) = det.footfall() {
                falls.push((f.side, (f.time * fps).round() as usize));
            }
            // both toes planted while the pelvis is still (the double support of a walk is not
            // standing)
            let both = contacts[0][t] && contacts[1][t] && cats[t] == MotionCategory::Standing;
            heights
                .entry(cat_name(cats[t]))
                .or_default()
                .push((p[t][15].z - floor) / standing_h);
            *confusion.entry((cat_name(cats[t]), st.name())).or_default() += 1;
            if t >= w {
                let dh = bevy(p[t][15]) - bevy(p[t - w][15]);
                let sp = Vec2::new(dh.x, dh.z).length() * fps as f32 / w as f32;
                head_speed_by_cat
                    .entry(cat_name(cats[t]))
                    .or_default()
                    .push(sp);
                if both {
                    p_speed.push(sp);
                    let yaw = |k: usize| {
                        sage_solve::locomotion::yaw_of(sage_body::model_to_bevy_rot(
                            fk[k].global_rotations[15],
                        ))
                    };
                    p_yaw.push(
                        (sage_solve::locomotion::wrap_angle(yaw(t) - yaw(t - w))
                            / (w as f32 / fps as f32))
                            .abs(),
                    );
                }
            }
            if both {
                let pts: Vec<Vec2> = [10, 7, 11, 8]
                    .iter()
                    .map(|&j| Vec2::new(p[t][j].x, p[t][j].y))
                    .collect();
                p_out.push(outside_distance(&pts, Vec2::new(p[t][15].x, p[t][15].y)));
                p_pelvis_out.push(outside_distance(&pts, Vec2::new(p[t][0].x, p[t][0].y)));
                p_height.push((p[t][15].z - floor) / standing_h);
            }
            if t > 0 && both && contacts[0][t - 1] && contacts[1][t - 1] {
                planted_frames += 1;
                if states[t].planted() != states[t - 1].planted() && !states[t].planted() {
                    planted_lifts += 1;
                }
            }
        }
        // gait: footfalls against the contact starts on walking frames
        let starts = |k: usize| -> Vec<usize> {
            (1..n)
                .filter(|&t| contacts[k][t] && !contacts[k][t - 1])
                .collect()
        };
        let ends = |k: usize| -> Vec<usize> {
            (1..n)
                .filter(|&t| !contacts[k][t] && contacts[k][t - 1])
                .collect()
        };
        let st = [starts(0), starts(1)];
        let en = [ends(0), ends(1)];
        for &(side, t) in &falls {
            if t >= n || cats[t] != MotionCategory::Walking {
                continue;
            }
            // the nearest contact start of either foot
            let near = |k: usize| {
                st[k]
                    .iter()
                    .map(|&u| u as i64 - t as i64)
                    .min_by_key(|x| x.abs())
            };
            let (a, b) = (near(side), near(1 - side));
            if let Some(a) = a {
                ff_n += 1;
                if b.is_none_or(|b| a.abs() <= b.abs()) {
                    ff_side_ok += 1;
                }
                if a.abs() as f64 <= 0.5 * fps {
                    ff_offset.push((a as f64 / fps) as f32);
                }
            }
        }
        for k in 0..2 {
            for &t in &st[k] {
                if cats[t] != MotionCategory::Walking {
                    continue;
                }
                // the other foot's contact ends after this one lands
                if let Some(&e) = en[1 - k].iter().find(|&&e| e >= t)
                    && ((e - t) as f64) < 0.6 * fps
                {
                    toe_off.push(((e - t) as f64 / fps) as f32);
                }
                // the other foot's next contact start
                if let Some(&u) = st[1 - k].iter().find(|&&u| u > t)
                    && ((u - t) as f64) < 1.0 * fps
                {
                    step_gap.push(((u - t) as f64 / fps) as f32);
                }
            }
            // swings on standing frames: lift-off to landing
            for &e in &en[k] {
                if cats[e] != MotionCategory::Standing {
                    continue;
                }
                if let Some(&u) = st[k].iter().find(|&&u| u > e)
                    && ((u - e) as f64) < 1.5 * fps
                {
                    swing_t.push(((u - e) as f64 / fps) as f32);
                    let toe = [10, 11][k];
                    let h = (e..=u).map(|t| p[t][toe].z - floor).fold(0.0f32, f32::max);
                    swing_h.push(h);
                    if h > 0.03 {
                        real_t.push(((u - e) as f64 / fps) as f32);
                        real_h.push(h);
                    }
                }
            }
        }
    }
    let ps = [50.0, 90.0, 95.0, 99.0];
    println!(
        "train split of {}: {} clips, {:.1} min",
        a.data.display(),
        clips.len(),
        minutes
    );
    println!(
        "\npelvis speed over a centred {} s window (m/s), all frames:",
        cats_spec.window
    );
    println!("| p10 | p25 | p50 | p75 | p90 | p95 | p99 |\n|---|---|---|---|---|---|---|");
    println!(
        "| {} |",
        pct(&mut root_speed, &[10.0, 25.0, 50.0, 75.0, 90.0, 95.0, 99.0])
    );
    let total: usize = cat_frames.values().sum();
    println!(
        "\ncategories ({:?}): {}",
        cats_spec,
        cat_frames
            .iter()
            .map(|(k, v)| format!("{k} {:.1} %", 100.0 * *v as f64 / total.max(1) as f64))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "\nboth toes planted on standing frames ({} frames):\n| quantity | p50 | p90 | p95 | p99 |\n|---|---|---|---|---|",
        p_out.len()
    );
    println!(
        "| head speed over {} s (m/s) | {} |",
        loco.window,
        pct(&mut p_speed, &ps)
    );
    println!("| head yaw rate (rad/s) | {} |", pct(&mut p_yaw, &ps));
    println!(
        "| head outside the feet's support polygon (m) | {} |",
        pct(&mut p_out, &ps)
    );
    println!(
        "| pelvis outside the feet's support polygon (m) | {} |",
        pct(&mut p_pelvis_out, &ps)
    );
    println!(
        "| head height / rest standing height | {} |",
        pct(&mut p_height, &[1.0, 5.0, 50.0, 99.0])
    );
    println!("(the last row: p1 | p5 | p50 | p99)");
    println!(
        "\nhead speed over {} s by pelvis category (m/s):\n| category | p1 | p5 | p10 | p50 | p90 | p99 |\n|---|---|---|---|---|---|---|",
        loco.window
    );
    for (k, v) in head_speed_by_cat.iter_mut() {
        println!("| {k} | {} |", pct(v, &[1.0, 5.0, 10.0, 50.0, 90.0, 99.0]));
    }
    println!(
        "\nthe detector (LocomotionSettings::CMU) on the ground truth's heads: share of each category's frames"
    );
    let states = [
        Locomotion::Standing,
        Locomotion::ShiftingWeight,
        Locomotion::TurningInPlace,
        Locomotion::Crouching,
        Locomotion::Walking,
        Locomotion::Running,
        Locomotion::Airborne,
    ];
    println!(
        "| category | {} |\n|---|{}",
        states.map(|s| s.name()).join(" | "),
        "---|".repeat(states.len())
    );
    for cat in ["standing", "walking", "running"] {
        let tot: usize = states
            .iter()
            .map(|s| confusion.get(&(cat, s.name())).copied().unwrap_or(0))
            .sum();
        println!(
            "| {cat} | {} |",
            states
                .map(|s| format!(
                    "{:.1} %",
                    100.0 * confusion.get(&(cat, s.name())).copied().unwrap_or(0) as f64
                        / tot.max(1) as f64
                ))
                .join(" | ")
        );
    }
    println!(
        "planted → moving switches on frames with both toes planted: {:.2} per minute",
        planted_lifts as f64 / (planted_frames as f64 / 60.0 / 60.0).max(1e-9)
    );
    println!(
        "\ngait (walking frames): {} footfalls read from the head; the nearest contact start is the foot the sway names in {:.1} %",
        ff_n,
        100.0 * ff_side_ok as f64 / ff_n.max(1) as f64
    );
    let ps5 = [10.0, 25.0, 50.0, 75.0, 90.0];
    println!("| quantity (s) | p10 | p25 | p50 | p75 | p90 |\n|---|---|---|---|---|---|");
    println!(
        "| that foot's contact start − the footfall | {} |",
        pct(&mut ff_offset, &ps5)
    );
    println!(
        "| the other foot's contact end − a contact start (toe-off delay) | {} |",
        pct(&mut toe_off, &ps5)
    );
    println!(
        "| the other foot's next contact start − a contact start (step period) | {} |",
        pct(&mut step_gap, &ps5)
    );
    println!(
        "\nsteps on standing frames ({}): | quantity | p10 | p25 | p50 | p75 | p90 |",
        swing_t.len()
    );
    println!("| swing duration (s) | {} |", pct(&mut swing_t, &ps5));
    println!(
        "| highest toe above the floor (m) | {} |",
        pct(&mut swing_h, &ps5)
    );
    println!(
        "| swing duration, toe higher than 3 cm ({}) | {} |",
        real_t.len(),
        pct(&mut real_t, &ps5)
    );
    println!(
        "| highest toe, toe higher than 3 cm (m) | {} |",
        pct(&mut real_h, &ps5)
    );
    println!(
        "\nhead height / rest standing height by category:\n| category | p1 | p5 | p50 | p95 | p99 |\n|---|---|---|---|---|---|"
    );
    for (k, v) in heights.iter_mut() {
        println!("| {k} | {} |", pct(v, &[1.0, 5.0, 50.0, 95.0, 99.0]));
    }
    Ok(())
}

fn cat_name(c: MotionCategory) -> &'static str {
    match c {
        MotionCategory::Standing => "standing",
        MotionCategory::Walking => "walking",
        MotionCategory::Running => "running",
    }
}
