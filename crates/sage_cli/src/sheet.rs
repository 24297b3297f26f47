//! `sage eval --sheet CLIP --sheet-out PNG`: a contact sheet of one clip solved two ways (the
//! solve without the locomotion state, and with the settings given): a row of frames each, the
//! ground truth in grey behind, and a top-down view of where each one's toes went.

use anyhow::{Context, Result};
use glam::Vec3;
use plotters::prelude::*;
use sage_body::skeleton::PARENTS;
use sage_body::{NUM_JOINTS, Skeleton, forward_kinematics};
use sage_solve::SolveSettings;
use std::path::Path;

type Frames = Vec<[Vec3; NUM_JOINTS]>;

fn solved(
    model: &sage_model::Engine,
    c: &sage_motion::Clip,
    settings: &SolveSettings,
    seed: u64,
) -> Result<(Frames, Frames)> {
    let r = crate::eval::run_clip(model, c, false, true, seed, Some(settings), 1)?;
    let root = r.root.expect("solved");
    let s = Skeleton::smpl_mean();
    let p = r
        .pred
        .iter()
        .zip(&root)
        .map(|(l, x)| forward_kinematics(&s, l, *x).positions)
        .collect();
    Ok((p, r.gt))
}

/// Draws the sheet.
pub fn draw(
    model: &sage_model::Engine,
    c: &sage_motion::Clip,
    after: &SolveSettings,
    seed: u64,
    out: &Path,
) -> Result<()> {
    let mut before = *after;
    before.locomotion.enabled = false;
    let (pb, gt) = solved(model, c, &before, seed)?;
    let (pa, _) = solved(model, c, after, seed)?;
    crate::plot::init_font();
    let cols = 8usize;
    let n = gt.len();
    let frames: Vec<usize> = (0..cols).map(|i| i * (n - 1) / (cols - 1)).collect();
    let root = BitMapBackend::new(out, (200 * cols as u32, 1060)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, rest) = root.split_vertically(36);
    top.draw(&Text::new(
        format!(
            "{}: the shipped model solved without (top) and with (middle) the locomotion state; grey: the capture",
            c.name
        ),
        (10, 8),
        ("sans-serif", 18).into_font(),
    ))?;
    let (rows, tracks) = rest.split_vertically(2 * 340);
    let panels = rows.split_evenly((2, cols));
    // the view: the body's heading at the first frame faces the camera (model frame, Z up)
    let fwd = {
        let d = gt[0][1] - gt[0][2]; // right hip → left hip: the body's left
        Vec3::new(d.x, d.y, 0.0).normalize_or_zero()
    };
    let side = |p: Vec3, c: Vec3| (p - c).dot(fwd);
    let (blue, orange) = (RGBColor(40, 90, 200), RGBColor(230, 120, 20));
    for (ri, (label, pred, colour)) in [("before", &pb, blue), ("after", &pa, orange)]
        .into_iter()
        .enumerate()
    {
        for (ci, &f) in frames.iter().enumerate() {
            let area = &panels[ri * cols + ci];
            let centre = gt[f][0];
            let floor = gt[f][10]
                .z
                .min(gt[f][11].z)
                .min(pred[f][10].z.min(pred[f][11].z));
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!("{label}, {:.1} s", f as f32 / c.fps),
                    ("sans-serif", 14),
                )
                .margin(4)
                .build_cartesian_2d(-0.7f32..0.7f32, -0.05f32..1.9f32)?;
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(-0.7, 0.0), (0.7, 0.0)],
                BLACK.mix(0.3),
            )))?;
            for (pose, col, w) in [(&gt[f], RGBColor(170, 170, 170), 5), (&pred[f], colour, 3)] {
                for j in 1..NUM_JOINTS {
                    let p = PARENTS[j].expect("parent");
                    let a = (side(pose[p], centre), pose[p].z - floor);
                    let b = (side(pose[j], centre), pose[j].z - floor);
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![a, b],
                        col.stroke_width(w),
                    )))?;
                }
            }
        }
    }
    // where the toes went, from above, over the whole clip
    let halves = tracks.split_evenly((1, 2));
    for (k, (label, pred, colour)) in [("before", &pb, blue), ("after", &pa, orange)]
        .into_iter()
        .enumerate()
    {
        let c0 = gt[0][0];
        let all = gt.iter().chain(pred.iter());
        let (mut lo, mut hi) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
        for p in all {
            for j in [10, 11] {
                lo = lo.min(p[j] - c0);
                hi = hi.max(p[j] - c0);
            }
        }
        let half = 0.5 * (hi - lo).max_element().max(0.4) + 0.05;
        let mid = 0.5 * (lo + hi);
        let path = |pose: &Frames, j: usize| -> f32 {
            pose.windows(2)
                .map(|w| {
                    let d = w[1][j] - w[0][j];
                    d.x.hypot(d.y)
                })
                .sum()
        };
        let mut chart = ChartBuilder::on(&halves[k])
            .caption(
                format!(
                    "{label}: toes from above (path {:.2} / {:.2} m; capture {:.2} / {:.2} m)",
                    path(pred, 10),
                    path(pred, 11),
                    path(&gt, 10),
                    path(&gt, 11)
                ),
                ("sans-serif", 14),
            )
            .margin(8)
            .x_label_area_size(24)
            .y_label_area_size(36)
            .build_cartesian_2d(mid.x - half..mid.x + half, mid.y - half..mid.y + half)?;
        chart.configure_mesh().light_line_style(WHITE).draw()?;
        for (pose, col, w) in [(&gt, RGBColor(170, 170, 170), 4), (pred, colour, 2)] {
            for j in [10, 11] {
                chart.draw_series(std::iter::once(PathElement::new(
                    pose.iter()
                        .map(|p| ((p[j] - c0).x, (p[j] - c0).y))
                        .collect::<Vec<_>>(),
                    col.stroke_width(w),
                )))?;
            }
        }
    }
    root.present()
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}
