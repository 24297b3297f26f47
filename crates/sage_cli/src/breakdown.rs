//! `sage eval --solve --breakdown`: where the locomotion metrics come from, by the solve's
//! locomotion state and what each foot did, and where the Jitter comes from, by state and part
//! of the body.

use crate::eval::ClipRun;
use sage_body::{Skeleton, forward_kinematics};
use sage_motion::metrics::{
    FloorSpec, MotionCategories, MotionCategory, jerk, motion_categories, toe_contacts,
};
use sage_solve::{FootTrace, Locomotion};
use std::collections::BTreeMap;

/// Sums of one (state, foot) cell.
#[derive(Clone, Copy, Debug, Default)]
struct Cell {
    /// Foot-frames on the ground truth's standing contact frames, and their speed sum (cm/s).
    standing: (f64, f64),
    /// The same on walking contact frames.
    walking: (f64, f64),
    /// Lift-offs on frames where both ground-truth toes are planted and it stands.
    lifts: f64,
}

/// The parts of the body the Jitter is split into (SMPL-22 joint indices).
const PARTS: [(&str, &[usize]); 4] = [
    ("legs", &[1, 2, 4, 5, 7, 8, 10, 11]),
    ("pelvis and spine", &[0, 3, 6, 9]),
    ("neck and head", &[12, 15]),
    ("arms", &[13, 14, 16, 17, 18, 19, 20, 21]),
];

/// The pooled breakdown over the clips added.
#[derive(Debug, Default)]
pub struct Breakdown {
    cells: BTreeMap<(Locomotion, FootTrace), Cell>,
    /// Per locomotion state: frames with a third difference, and per part of the body the sum
    /// of its joints' jerk (10² m/s³).
    jerk: BTreeMap<Locomotion, (f64, [f64; 4])>,
    /// Frames where both ground-truth toes are planted and it stands.
    planted_frames: f64,
    fps: f64,
}

impl Breakdown {
    /// Adds one solved clip (`r.trace` and `r.root` set).
    pub fn add(&mut self, s: &Skeleton, r: &ClipRun, fps: f64) {
        let (Some(trace), Some(root)) = (&r.trace, &r.root) else {
            return;
        };
        self.fps = fps;
        let pred: Vec<_> = r
            .pred
            .iter()
            .zip(root)
            .map(|(l, p)| forward_kinematics(s, l, *p).positions)
            .collect();
        let spec = FloorSpec::CMU;
        let gc = toe_contacts(&r.gt, &spec, r.floor, fps);
        let pc = toe_contacts(&pred, &spec, r.floor, fps);
        let cats = motion_categories(&r.gt, fps, &MotionCategories::CMU);
        // the Jitter metric's third differences, by the state of the frame they end on
        for t in 3..pred.len() {
            let e = self.jerk.entry(trace[t].0).or_default();
            e.0 += 1.0;
            for (k, (_, joints)) in PARTS.iter().enumerate() {
                for &j in joints.iter() {
                    e.1[k] += jerk(&pred, t, j, fps) / 100.0;
                }
            }
        }
        for t in 1..pred.len() {
            let both = gc[0][t] && gc[1][t] && gc[0][t - 1] && gc[1][t - 1];
            if both && cats[t] == MotionCategory::Standing {
                self.planted_frames += 1.0;
            }
            for (side, j) in [10usize, 11].into_iter().enumerate() {
                let key = (trace[t].0, trace[t].1[side]);
                let cell = self.cells.entry(key).or_default();
                let d = pred[t][j] - pred[t - 1][j];
                let v = (d.x as f64).hypot(d.y as f64) * fps * 100.0;
                if gc[side][t] && gc[side][t - 1] {
                    match cats[t] {
                        MotionCategory::Standing => {
                            cell.standing.0 += 1.0;
                            cell.standing.1 += v;
                        }
                        MotionCategory::Walking => {
                            cell.walking.0 += 1.0;
                            cell.walking.1 += v;
                        }
                        MotionCategory::Running => {}
                    }
                }
                if both && cats[t] == MotionCategory::Standing && pc[side][t - 1] && !pc[side][t] {
                    cell.lifts += 1.0;
                }
            }
        }
    }

    /// A Markdown table: per (state, foot) the share of the standing contact foot-frames, their
    /// mean skate and share of the skate sum, the phantom lift-offs, and the walking frames'.
    pub fn table(&self) -> String {
        let tot = |f: fn(&Cell) -> f64| self.cells.values().map(f).sum::<f64>().max(1e-9);
        let (sn, ss) = (tot(|c| c.standing.0), tot(|c| c.standing.1));
        let (wn, ws) = (tot(|c| c.walking.0), tot(|c| c.walking.1));
        let lifts = tot(|c| c.lifts);
        let minutes = (self.planted_frames / self.fps.max(1.0) / 60.0).max(1e-9);
        let mut out = format!(
            "Breakdown, pooled over frames (standing: {:.0} foot-frames, {:.2} cm/s; walking: {:.0}, {:.2} cm/s; phantom steps {:.2}/min over {:.2} min)\n\n",
            sn,
            ss / sn,
            wn,
            ws / wn,
            lifts / minutes,
            minutes
        );
        out += "| state | foot | standing frames % | standing skate cm/s | share of standing skate % | phantom /min | walking frames % | walking skate cm/s | share of walking skate % |\n|---|---|---|---|---|---|---|---|---|\n";
        for ((l, f), c) in &self.cells {
            if c.standing.0 == 0.0 && c.walking.0 == 0.0 && c.lifts == 0.0 {
                continue;
            }
            let mean = |x: (f64, f64)| if x.0 > 0.0 { x.1 / x.0 } else { 0.0 };
            out += &format!(
                "| {} | {} | {:.1} | {:.2} | {:.1} | {:.2} | {:.1} | {:.2} | {:.1} |\n",
                l.name(),
                f,
                100.0 * c.standing.0 / sn,
                mean(c.standing),
                100.0 * c.standing.1 / ss,
                c.lifts / minutes,
                100.0 * c.walking.0 / wn,
                mean(c.walking),
                100.0 * c.walking.1 / ws,
            );
        }
        // the Jitter, pooled over frames, split by state and part: the cells add up to it
        let frames = self.jerk.values().map(|e| e.0).sum::<f64>().max(1e-9);
        let per = frames * sage_body::NUM_JOINTS as f64;
        let total = self
            .jerk
            .values()
            .map(|e| e.1.iter().sum::<f64>())
            .sum::<f64>();
        out += &format!(
            "\nJitter, pooled over frames: {:.2} (10² m/s³), by the solve's state and part of the body (the cells add up to it)\n\n| state | frames % |",
            total / per
        );
        for (name, _) in PARTS {
            out += &format!(" {name} |");
        }
        out += " all |\n|---|---|---|---|---|---|---|\n";
        for (l, (n, sums)) in &self.jerk {
            out += &format!("| {} | {:.1} |", l.name(), 100.0 * n / frames);
            for x in sums {
                out += &format!(" {:.2} |", x / per);
            }
            out += &format!(" {:.2} |\n", sums.iter().sum::<f64>() / per);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Quat, Vec3};
    use sage_body::NUM_JOINTS;
    use sage_solve::stance::StepReason;

    #[test]
    fn skate_and_lift_offs_go_to_the_state_and_foot_they_happened_in() {
        // the ground truth stands still for 2 s; the prediction is the same pose, except that
        // its left foot is lifted 10 cm and carried 20 cm forward over frames 60..90 (a
        // procedural step), its right foot held
        let s = Skeleton::smpl_mean();
        let rest = [Quat::IDENTITY; NUM_JOINTS];
        let rel = forward_kinematics(&s, &rest, Vec3::ZERO).positions;
        let root = Vec3::new(0.0, 0.0, -rel[10].z.min(rel[11].z));
        let n = 120;
        let gt: Vec<_> = (0..n)
            .map(|_| forward_kinematics(&s, &rest, root).positions)
            .collect();
        let mut pred_local = vec![rest; n];
        let mut trace = vec![(Locomotion::Standing, [FootTrace::Planted; 2]); n];
        for t in 60..90 {
            // a hip swing moves the left toe (model frame, Z up)
            let u = (t - 59) as f32 / 30.0;
            pred_local[t][1] = Quat::from_rotation_x(-0.4 * (std::f32::consts::PI * u).sin());
            trace[t].1[0] = FootTrace::Stepping(StepReason::Reach);
        }
        let r = ClipRun {
            pred: pred_local,
            root: Some(vec![root; n]),
            wrists: vec![[Vec3::ZERO; 2]; n],
            gt,
            floor: 0.0,
            trace: Some(trace),
        };
        let mut b = Breakdown::default();
        b.add(&s, &r, 60.0);
        let planted = b.cells[&(Locomotion::Standing, FootTrace::Planted)];
        let step = b.cells[&(Locomotion::Standing, FootTrace::Stepping(StepReason::Reach))];
        assert_eq!(planted.standing.0 + step.standing.0, 2.0 * (n - 1) as f64);
        assert_eq!(step.standing.0, 30.0);
        assert!(planted.standing.1 < 1e-6, "{planted:?}");
        assert!(step.standing.1 > 0.0 && step.lifts == 1.0, "{step:?}");
        assert_eq!(planted.lifts, 0.0);
        let t = b.table();
        assert!(t.contains("| standing | stepping (reach) | 12.6 |"), "{t}");
        // only the left leg moves: all of the jerk is in the legs
        let (frames, parts) = b.jerk[&Locomotion::Standing];
        assert_eq!(frames, (n - 3) as f64);
        assert!(
            parts[0] > 0.0 && parts[1..].iter().all(|x| *x < 1e-9),
            "{parts:?}"
        );
        assert!(t.contains("| standing | 100.0 |"), "{t}");
    }
}
