//! PNG output (plotters, bitmap backend, with an embedded font so no system fonts are needed)
//! and the retarget quality report.

use crate::data::{
    Gathered, LeafSamples, ReportArgs, Samples, gather_quality, import_options, retargeter_for,
};
use anyhow::Result;
use glam::{Quat, Vec3};
use plotters::prelude::*;
use sage_body::skeleton::{JOINT_NAMES, PARENTS};
use sage_body::{NUM_JOINTS, forward_kinematics, global_to_local};
use sage_motion::bvh::Bvh;
use sage_motion::import::walk;
use sage_motion::retarget::{HINGE_MIN_BEND, Retargeter};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

static FONT: &[u8] = include_bytes!("../fonts/DejaVuSansMono.ttf");

/// Registers the embedded font as "sans-serif" (once).
pub fn init_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_err() {
            eprintln!("warning: embedded font did not load; PNG text will be missing");
        }
    });
}

fn quantile(v: &mut [f32], q: f64) -> f32 {
    if v.is_empty() {
        return f32::NAN;
    }
    v.sort_by(f32::total_cmp);
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i]
}

/// Draws source (blue) and retargeted SMPL (orange) skeletons side by side at a few frames, front
/// and side views, each frame turned so the body faces the camera.
pub fn draw_skeletons(
    path: &Path,
    title: &str,
    bvh: &Bvh,
    r: &Retargeter,
    frames: &[usize],
) -> Result<()> {
    init_font();
    let cols = frames.len();
    let root = BitMapBackend::new(path, (360 * cols as u32, 820)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, body) = root.split_vertically(40);
    top.draw(&Text::new(
        title.to_string(),
        (10, 10),
        ("sans-serif", 20).into_font(),
    ))?;
    let rows = body.split_evenly((2, cols));
    for (ci, &f) in frames.iter().enumerate() {
        let src = r.source_positions(bvh, f);
        let (global, root_t) = r.frame_global(bvh, f);
        let fk = forward_kinematics(r.target(), &global_to_local(&global), root_t);
        let fwd = global[0] * Vec3::Z;
        let yaw = fwd.y.atan2(fwd.x);
        // turn so the body's forward is −Y (towards a camera at −Y looking +Y)
        let turn = Quat::from_rotation_z(-std::f32::consts::FRAC_PI_2 - yaw);
        let centre = 0.5 * (fk.positions[1] + fk.positions[2]);
        let hips = |k: usize| src[r.map().source[k].expect("hips mapped")];
        let src_centre = 0.5 * (hips(1) + hips(2));
        for (ri, view) in ["front", "side"].iter().enumerate() {
            let area = &rows[ri * cols + ci];
            let proj = |p: Vec3, c: Vec3, dx: f32| -> (f32, f32) {
                let q = turn * (p - c);
                let h = if ri == 0 { q.x } else { -q.y };
                (h + dx, p.z - c.z + centre.z)
            };
            let mut chart = ChartBuilder::on(area)
                .caption(format!("frame {f} ({view})"), ("sans-serif", 14))
                .margin(4)
                .build_cartesian_2d(-1.2f32..1.2f32, -0.2f32..2.2f32)?;
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(-1.2, 0.0), (1.2, 0.0)],
                BLACK.mix(0.2),
            )))?;
            let blue = RGBColor(40, 90, 200);
            let orange = RGBColor(230, 120, 20);
            // a root joint no SMPL joint follows (Bandai's `joint_Root` at the world origin) is
            // not part of the body: its bone to the hips is not drawn
            let unmapped_root =
                |k: usize| bvh.joints[k].parent.is_none() && !r.map().source.contains(&Some(k));
            for (i, j) in bvh.joints.iter().enumerate() {
                if let Some(p) = j.parent.filter(|&p| !unmapped_root(p)) {
                    let a = proj(src[p], src_centre, -0.55);
                    let b = proj(src[i], src_centre, -0.55);
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![a, b],
                        blue.stroke_width(3),
                    )))?;
                }
            }
            for j in 1..NUM_JOINTS {
                let p = PARENTS[j].expect("parent");
                let a = proj(fk.positions[p], centre, 0.55);
                let b = proj(fk.positions[j], centre, 0.55);
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![a, b],
                    orange.stroke_width(3),
                )))?;
            }
            chart.draw_series(
                fk.positions
                    .iter()
                    .map(|p| Circle::new(proj(*p, centre, 0.55), 3, orange.filled())),
            )?;
        }
    }
    root.present()?;
    Ok(())
}

pub fn retarget_report(a: ReportArgs) -> Result<()> {
    let opts = import_options(&a.source)?;
    let w = walk(&a.source.input)?;
    std::fs::create_dir_all(&a.out)?;
    let mut gathered: BTreeMap<String, Gathered> = BTreeMap::new();
    let mut files: BTreeMap<String, Vec<String>> = BTreeMap::new();
    // Per convention: files aligned from a frame of the motion (not the rest pose).
    let mut from_frame: BTreeMap<String, usize> = BTreeMap::new();
    // Files failing the import sanity check, with the reasons.
    let mut insane: Vec<(String, String, Vec<String>)> = Vec::new();
    let mut pictures = Vec::new();
    let mut failed = Vec::new();
    for f in w.motion.iter().filter(|f| f.relative.ends_with(".bvh")) {
        let q = opts.quirks.for_file(&f.relative);
        if q.skip {
            continue;
        }
        let bvh = match Bvh::from_path(&f.path) {
            Ok(b) => b,
            Err(e) => {
                failed.push(format!("{}: {e}", f.relative));
                continue;
            }
        };
        let r = match retargeter_for(
            &bvh,
            opts.map.as_ref(),
            q.reference,
            !a.no_hinge_calibration,
        ) {
            Ok(r) => r,
            Err(e) => {
                failed.push(format!("{}: {e}", f.relative));
                continue;
            }
        };
        let conv = r.map().convention.clone();
        let first = q.drop_first_frames;
        if first >= bvh.num_frames {
            failed.push(format!("{}: no frames after dropping {first}", f.relative));
            continue;
        }
        gather_quality(
            &r,
            &bvh,
            first,
            a.stride,
            gathered.entry(conv.clone()).or_default(),
        );
        if r.reference.frame.is_some() {
            *from_frame.entry(conv.clone()).or_default() += 1;
        }
        let ropts = sage_motion::retarget::RetargetOptions {
            drop_first_frames: first,
            frame_time: q.frame_time,
            ..Default::default()
        };
        let clip = r.clip(&bvh, &f.relative, "", &f.relative, &ropts);
        let check =
            sage_motion::sanity::check_import(&clip, &r, &bvh, q.allow_lying, &Default::default());
        let list = files.entry(conv.clone()).or_default();
        let first_of_conv = list.is_empty();
        if let Err(why) = check {
            insane.push((f.relative.clone(), conv.clone(), why));
        }
        let asked = a.picture.contains(&f.relative);
        if (first_of_conv || asked) && bvh.num_frames > first + 10 {
            let n = bvh.num_frames - first;
            let frames: Vec<usize> = (0..4).map(|k| first + (n - 1) * (2 * k + 1) / 8).collect();
            let png = if first_of_conv {
                a.out.join(format!("{conv}.png"))
            } else {
                let stem = f.relative.trim_end_matches(".bvh").replace('/', "_");
                a.out.join(format!("{stem}.png"))
            };
            let title = format!(
                "{} ({conv}): source (blue) | SMPL-22 retarget (orange)",
                f.relative
            );
            draw_skeletons(&png, &title, &bvh, &r, &frames)?;
            pictures.push((
                conv.clone(),
                png.file_name().unwrap().to_string_lossy().into_owned(),
                f.relative.clone(),
                r.reference.to_string(),
            ));
        }
        list.push(f.relative.clone());
        eprintln!(
            "  measured {} ({conv}; {}; hinge twists {:?})",
            f.relative, r.reference, r.hinge_twists
        );
    }
    // Merge conventions for the overall table.
    let mut all_b: Samples = BTreeMap::new();
    let mut all_l: LeafSamples = BTreeMap::new();
    let mut all_h: LeafSamples = BTreeMap::new();
    for g in gathered.values() {
        for (k, v) in &g.bones {
            all_b.entry(*k).or_default().extend(v);
        }
        for (k, v) in &g.leaves {
            all_l.entry(*k).or_default().extend(v);
        }
        for (k, v) in &g.hinges {
            all_h.entry(*k).or_default().extend(v);
        }
    }
    let nfiles: usize = files.values().map(Vec::len).sum();
    let mut md = String::new();
    writeln!(md, "# Retarget quality\n")?;
    writeln!(
        md,
        "Produced by `sage data retarget-report --input {} --out {} --stride {}`: {nfiles} BVH files, every {}-th source frame (after the quirks table's dropped frames).\n",
        a.source
            .input
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" "),
        a.out.display(),
        a.stride,
        a.stride
    )?;
    writeln!(
        md,
        "For each SMPL bone a → b (b mapped, a its nearest mapped ancestor) and each frame:\n"
    )?;
    writeln!(
        md,
        "- **rest-aligned error**: how far the source segment s(a) → s(b) has turned, seen from the SMPL joint a's frame, since the reference pose (the rest pose, or for rigs whose rest pose is not a body a frame of the motion) — the bone-direction error after the constant alignment (targets: median < 2°, p95 < 8°);"
    )?;
    writeln!(
        md,
        "- **raw error**: angle between the source segment and the SMPL bone in the world; for bones out of the pelvis and spine3 (three children each, one rotation) it includes the constant difference of the two skeletons' rest shapes, shown in its own column;"
    )?;
    writeln!(
        md,
        "- source segments of zero length at rest (CMU clavicles and `Neck`, `LowerBack` start at their parent) are not measured.\n"
    )?;
    writeln!(
        md,
        "Leaf orientation error: angle between the SMPL leaf's global orientation after FK and the source joint's global orientation after the constant alignment (target < 1°).\n"
    )?;
    let pass = |m: f32, p: f32| if m < 2.0 && p < 8.0 { "yes" } else { "**no**" };
    writeln!(md, "## Per bone, all files\n")?;
    writeln!(
        md,
        "| bone (SMPL) | rest-aligned median (°) | p95 (°) | max (°) | target met | raw median (°) | raw p95 (°) | rest-shape difference (°) | samples |\n|---|---|---|---|---|---|---|---|---|"
    )?;
    for ((pa, b), v) in all_b.iter() {
        let mut al: Vec<f32> = v.iter().map(|s| s.aligned).collect();
        let mut raw: Vec<f32> = v.iter().map(|s| s.raw).collect();
        let mut shape: Vec<f32> = v.iter().map(|s| s.rest_shape).collect();
        let (m, p, x) = (
            quantile(&mut al, 0.5),
            quantile(&mut al, 0.95),
            quantile(&mut al, 1.0),
        );
        writeln!(
            md,
            "| {} → {} | {m:.2} | {p:.2} | {x:.2} | {} | {:.2} | {:.2} | {:.1} | {} |",
            JOINT_NAMES[*pa],
            JOINT_NAMES[*b],
            pass(m, p),
            quantile(&mut raw, 0.5),
            quantile(&mut raw, 0.95),
            quantile(&mut shape, 0.5),
            v.len()
        )?;
    }
    writeln!(md, "\n## Leaf orientation, all files\n")?;
    writeln!(
        md,
        "| joint | median (°) | p95 (°) | max (°) | samples |\n|---|---|---|---|---|"
    )?;
    for (j, v) in all_l.iter_mut() {
        let (m, p, x) = (quantile(v, 0.5), quantile(v, 0.95), quantile(v, 1.0));
        writeln!(
            md,
            "| {} | {m:.3} | {p:.3} | {x:.3} | {} |",
            JOINT_NAMES[*j],
            v.len()
        )?;
    }
    writeln!(md, "\n## Knee and elbow hinge axes, all files\n")?;
    writeln!(
        md,
        "In frames where the joint bends more than {HINGE_MIN_BEND:.0}°: the angle between its local rotation axis and SMPL's hinge line (knees: left–right; elbows: up–down of the T-posed arm). Real joints are not perfect hinges (the knee rotates a little, the forearm's twist shows at the elbow), so this is not zero; a wrong twist in the constant alignment (a misread rest pose or reference frame) shows as tens of degrees more than a rig that is read right.\n"
    )?;
    writeln!(
        md,
        "| joint | median (°) | p95 (°) | samples |\n|---|---|---|---|"
    )?;
    for (j, v) in all_h.iter_mut() {
        writeln!(
            md,
            "| {} | {:.1} | {:.1} | {} |",
            JOINT_NAMES[*j],
            quantile(v, 0.5),
            quantile(v, 0.95),
            v.len()
        )?;
    }
    writeln!(md, "\n## Per convention\n")?;
    writeln!(
        md,
        "Reference: how many files were aligned from a frame of the motion because their rest pose is not a standing body (`sage_motion::reference`). Sanity: files whose import fails `sage_motion::sanity::check_import` (listed below).\n"
    )?;
    writeln!(
        md,
        "| convention | files | aligned from a frame | fail the sanity check | worst bone median (°) | worst bone p95 (°) | worst leaf max (°) | knee hinge median (°) | elbow hinge median (°) |\n|---|---|---|---|---|---|---|---|---|"
    )?;
    for (conv, g) in gathered.iter_mut() {
        let mut wm = 0.0f32;
        let mut wp = 0.0f32;
        let mut worst = String::new();
        for ((pa, b), v) in &g.bones {
            let mut al: Vec<f32> = v.iter().map(|s| s.aligned).collect();
            let p = quantile(&mut al, 0.95);
            wm = wm.max(quantile(&mut al, 0.5));
            if p > wp {
                wp = p;
                worst = format!("{} → {}", JOINT_NAMES[*pa], JOINT_NAMES[*b]);
            }
        }
        let mut wl = 0.0f32;
        for v in g.leaves.values_mut() {
            wl = wl.max(quantile(v, 1.0));
        }
        let hinge = |js: [usize; 2]| {
            let mut v: Vec<f32> = js
                .iter()
                .filter_map(|j| g.hinges.get(j))
                .flatten()
                .copied()
                .collect();
            quantile(&mut v, 0.5)
        };
        let (knee, elbow) = (hinge([4, 5]), hinge([18, 19]));
        writeln!(
            md,
            "| {conv} | {} | {} | {} | {wm:.2} | {wp:.2} ({worst}) | {wl:.3} | {knee:.1} | {elbow:.1} |",
            files[conv].len(),
            from_frame.get(conv).copied().unwrap_or(0),
            insane.iter().filter(|x| &x.1 == conv).count(),
        )?;
    }
    writeln!(md, "\n## Sanity check of the imported bodies\n")?;
    if insane.is_empty() {
        writeln!(
            md,
            "Every file passes (head above the pelvis, upright, standing height, feet on the floor, source limb proportions and symmetry)."
        )?;
    } else {
        writeln!(md, "| file | convention | why it fails |\n|---|---|---|")?;
        for (f, conv, why) in &insane {
            writeln!(md, "| `{f}` | {conv} | {} |", why.join("; "))?;
        }
    }
    writeln!(md, "\n## Pictures\n")?;
    for (conv, png, file, reference) in &pictures {
        writeln!(
            md,
            "### {conv}: `{file}`\n\nReference: {reference}.\n\n![{conv}]({png})\n"
        )?;
    }
    if !failed.is_empty() {
        writeln!(md, "\n## Files that could not be measured\n")?;
        for f in &failed {
            writeln!(md, "- {f}")?;
        }
    }
    std::fs::write(a.out.join("README.md"), &md)?;
    println!("{md}");
    Ok(())
}

/// A loss-curve PNG from a training CSV (`step, epoch, lr, windows_per_s, total, terms…`): every
/// term as a thin line and its moving average as a thick one, log-scaled.
pub fn loss_curve(csv: &Path, png: &Path, title: &str) -> Result<()> {
    init_font();
    let text = std::fs::read_to_string(csv)?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').filter_map(|v| v.parse().ok()).collect())
        .filter(|r: &Vec<f64>| r.len() == header.len())
        .collect();
    if rows.is_empty() {
        return Ok(());
    }
    let terms: Vec<usize> = (4..header.len()).collect();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for r in &rows {
        for &k in &terms {
            if r[k] > 0.0 {
                lo = lo.min(r[k]);
                hi = hi.max(r[k]);
            }
        }
    }
    let steps = rows.last().map(|r| r[0]).unwrap_or(1.0);
    let root = BitMapBackend::new(png, (900, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{title}: training loss"), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(
            0f64..steps.max(1.0),
            (lo.max(1e-8)..hi.max(lo * 1.01)).log_scale(),
        )?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc("loss (log)")
        .y_label_formatter(&|v| format!("{v:.1e}"))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .label_style(("sans-serif", 13))
        .draw()?;
    for (ci, &k) in terms.iter().enumerate() {
        let color = Palette99::pick(ci).to_rgba();
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r[k] > 0.0)
            .map(|r| (r[0], r[k]))
            .collect();
        chart.draw_series(LineSeries::new(pts.clone(), color.mix(0.25)))?;
        let mut ema = pts.first().map(|p| p.1).unwrap_or(0.0);
        let smooth: Vec<(f64, f64)> = pts
            .iter()
            .map(|&(x, y)| {
                ema = 0.95 * ema + 0.05 * y;
                (x, ema)
            })
            .collect();
        chart
            .draw_series(LineSeries::new(smooth, color.stroke_width(2)))?
            .label(header[k].to_string())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()?;
    root.present()?;
    Ok(())
}
