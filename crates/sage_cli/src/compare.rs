//! `sage compare`: one table for many trained models — the eight metrics clean and with the
//! headset model, per-frame latency, parameters and training time — as Markdown and JSON, and
//! a PNG of accuracy against latency.

use crate::eval::{EvalModel, evaluate};
use anyhow::{Context, Result, bail};
use clap::Args;
use plotters::prelude::*;
use sage_motion::dataset::{Dataset, Split, SplitManifest};
use sage_motion::metrics::Metrics;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct CompareArgs {
    /// `LABEL=RUN` where RUN is a training folder (its `weights.safetensors` and `*.done.json`)
    /// or a weight file; append `#no-refiner` to evaluate a SAGE model without its refiner,
    /// `#solve` to score its poses after the solve stage (`sage eval --solve`). Repeat for
    /// every row.
    #[arg(long = "entry", required_unless_present = "from_json")]
    pub entries: Vec<String>,
    /// Redraw the table and chart from an earlier run's `PREFIX.json` instead of evaluating
    /// (nothing is re-measured).
    #[arg(long, conflicts_with = "entries")]
    pub from_json: Option<PathBuf>,
    /// Measure only the given entries and merge them into an earlier run's `PREFIX.json`: a
    /// row with the same label is replaced in place, a new label is appended, the other rows
    /// are kept as they were measured.
    #[arg(long, conflicts_with = "from_json", requires = "entries")]
    pub update: Option<PathBuf>,
    /// Dataset (.sagedata).
    #[arg(long, default_value = "data/cmu.sagedata")]
    pub data: PathBuf,
    /// Split manifest.
    #[arg(long, default_value = "data/split.toml")]
    pub split_file: PathBuf,
    /// Sampling seed.
    #[arg(long, default_value_t = 10)]
    pub seed: u64,
    /// Streaming frames timed per model (batch 1, one thread is what a game gets: set
    /// RAYON_NUM_THREADS=1).
    #[arg(long, default_value_t = 300)]
    pub frames: usize,
    /// Output prefix: writes PREFIX.md, PREFIX.json, PREFIX.png.
    #[arg(long)]
    pub out: PathBuf,
}

/// One row.
#[derive(serde::Serialize, serde::Deserialize)]
struct Row {
    label: String,
    weights: String,
    refiner: bool,
    /// Scored after the solve stage (`#solve`).
    #[serde(default)]
    solve: bool,
    clean: Metrics,
    noisy: Metrics,
    /// Median streaming latency per frame, ms (the inference engine of either kind).
    latency_ms: f64,
    /// Which implementation was timed.
    latency_of: String,
    parameters: usize,
    /// Sum of `seconds_this_run` of the run's `*.done.json` files, minutes (None: unknown).
    training_min: Option<f64>,
}

fn training_minutes(dir: &Path) -> Option<f64> {
    let mut total = 0.0;
    let mut any = false;
    for e in std::fs::read_dir(dir).ok()? {
        let p = e.ok()?.path();
        if p.to_string_lossy().ends_with(".done.json") {
            let v: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(&p).ok()?).ok()?;
            total += v["seconds_this_run"].as_f64()?;
            any = true;
        }
    }
    any.then_some(total / 60.0)
}

fn latency(model: &EvalModel, frames: usize) -> Result<(f64, String)> {
    Ok(match model {
        EvalModel::Sage(m) => (
            crate::bench::streaming_latency(m, frames)?.median,
            "engine".into(),
        ),
        EvalModel::Regression(m) => (
            crate::bench::regression_latency(m, frames)?.median,
            "engine".into(),
        ),
    })
}

fn parameters(model: &EvalModel) -> Result<usize> {
    Ok(model.inference_parameters()?)
}

pub fn run(a: CompareArgs) -> Result<()> {
    let rows = match (&a.from_json, &a.update) {
        (Some(j), _) => read_rows(j)?,
        (None, Some(j)) => merge(read_rows(j)?, measure(&a)?),
        (None, None) => measure(&a)?,
    };
    let md = table(&rows);
    println!("{md}");
    std::fs::write(a.out.with_extension("md"), &md)?;
    if a.from_json.is_none() {
        // (a redraw leaves the measured JSON as it is)
        std::fs::write(
            a.out.with_extension("json"),
            serde_json::to_string_pretty(&rows)?,
        )?;
    }
    chart(&rows, &a.out.with_extension("png"))?;
    Ok(())
}

fn read_rows(j: &Path) -> Result<Vec<Row>> {
    serde_json::from_str(
        &std::fs::read_to_string(j).with_context(|| format!("reading {}", j.display()))?,
    )
    .with_context(|| format!("{}: not a `sage compare` JSON", j.display()))
}

/// `old` with each of `new` replacing the row of the same label, or appended.
fn merge(mut old: Vec<Row>, new: Vec<Row>) -> Vec<Row> {
    for r in new {
        match old.iter_mut().find(|o| o.label == r.label) {
            Some(o) => *o = r,
            None => old.push(r),
        }
    }
    old
}

/// Evaluates and times every entry.
fn measure(a: &CompareArgs) -> Result<Vec<Row>> {
    let d = Dataset::load(&a.data).with_context(|| format!("loading {}", a.data.display()))?;
    let m = SplitManifest::from_path(&a.split_file).map_err(anyhow::Error::msg)?;
    let clips = m.select(&d, Some(Split::Test));
    let mut rows = Vec::new();
    for e in &a.entries {
        let Some((label, rest)) = e.split_once('=') else {
            bail!("--entry takes LABEL=RUN, got `{e}`");
        };
        // suffixes in any order: #no-refiner, #solve
        let mut path = rest;
        let (mut refiner, mut solve) = (true, false);
        loop {
            if let Some(p) = path.strip_suffix("#no-refiner") {
                (path, refiner) = (p, false);
            } else if let Some(p) = path.strip_suffix("#solve") {
                (path, solve) = (p, true);
            } else {
                break;
            }
        }
        let path = PathBuf::from(path);
        let settings = solve.then(sage_solve::SolveSettings::default);
        let (weights, dir) = if path.is_dir() {
            (path.join("weights.safetensors"), Some(path.clone()))
        } else {
            (path.clone(), path.parent().map(Path::to_path_buf))
        };
        crate::weights::note_provenance(&weights);
        let model = EvalModel::load(&weights)?;
        eprintln!("{label}: evaluating {}", weights.display());
        let (_, clean) = evaluate(
            &model,
            &clips,
            false,
            refiner,
            a.seed,
            settings.as_ref(),
            1,
            None,
        )?;
        let (_, noisy) = evaluate(
            &model,
            &clips,
            true,
            refiner,
            a.seed,
            settings.as_ref(),
            1,
            None,
        )?;
        let (latency_ms, latency_of) = latency(&model, a.frames)?;
        rows.push(Row {
            label: label.to_string(),
            weights: weights.display().to_string(),
            refiner,
            solve,
            clean,
            noisy,
            latency_ms,
            latency_of,
            parameters: parameters(&model)?,
            training_min: dir.as_deref().and_then(training_minutes),
        });
    }
    Ok(rows)
}

fn table(rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| model | trackers | MPJRE (°) | MPJPE (cm) | MPJVE (cm/s) | Jitter | Hand PE | Upper PE | Lower PE | Root PE | latency (ms/frame) | parameters | training (min) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        for (which, m) in [("clean", &r.clean), ("headset noise", &r.noisy)] {
            let _ = writeln!(
                s,
                "| {} | {which} | {} | {:.2} ({}) | {:.2} M | {} |",
                r.label,
                m.cells(),
                r.latency_ms,
                r.latency_of,
                r.parameters as f64 / 1e6,
                r.training_min
                    .map(|t| format!("{t:.0}"))
                    .unwrap_or_else(|| "—".into()),
            );
        }
    }
    if let Some(r) = rows.first() {
        let _ = writeln!(s, "\nGround-truth jitter: {:.2}.", r.clean.gt_jitter);
    }
    // the solve metrics (rows measured before they existed read 0 and are left out)
    let measured: Vec<&Row> = rows
        .iter()
        .filter(|r| r.solve || r.clean.tracker_error > 0.0)
        .collect();
    if !measured.is_empty() {
        let _ = writeln!(
            s,
            "\n| model | trackers | tracker error (cm) | foot skate (cm/s) | GT foot skate (cm/s) | foot slide (cm/s) | ground penetration (cm) | max (cm) |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
        for r in &measured {
            for (which, m) in [("clean", &r.clean), ("headset noise", &r.noisy)] {
                let _ = writeln!(s, "| {} | {which} | {} |", r.label, m.solve_cells());
            }
        }
        // the locomotion metrics (rows measured before they existed read 0 and are left out)
        let loco: Vec<&&Row> = measured
            .iter()
            .filter(|r| r.clean.weights.planted_minutes > 0.0)
            .collect();
        if !loco.is_empty() {
            let _ = writeln!(
                s,
                "\n| model | trackers | foot skate standing (cm/s) | GT standing (cm/s) | walking (cm/s) | running (cm/s) | phantom steps (/min) | step phase error (ms) |"
            );
            let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
            for r in loco {
                for (which, m) in [("clean", &r.clean), ("headset noise", &r.noisy)] {
                    let _ = writeln!(s, "| {} | {which} | {} |", r.label, m.locomotion_cells());
                }
            }
        }
    }
    s
}

/// Tableau's twenty colours: the ten strong ones, then their light partners, then repeating.
fn colour(i: usize) -> RGBAColor {
    const C: [(u8, u8, u8); 20] = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
        (174, 199, 232),
        (255, 187, 120),
        (152, 223, 138),
        (255, 152, 150),
        (197, 176, 213),
        (196, 156, 148),
        (247, 182, 210),
        (199, 199, 199),
        (219, 219, 141),
        (158, 218, 229),
    ];
    let (r, g, b) = C[i % C.len()];
    RGBColor(r, g, b).to_rgba()
}

/// Two panels (MPJPE, Lower PE) against latency on a log axis; each model a numbered colour,
/// dot = clean trackers, cross = headset noise; the key on the right.
fn chart(rows: &[Row], png: &Path) -> Result<()> {
    crate::plot::init_font();
    let lat = |r: &Row| r.latency_ms.max(0.01);
    let xmin = rows.iter().map(lat).fold(f64::INFINITY, f64::min) / 1.6;
    let xmax = rows.iter().map(lat).fold(0.0, f64::max) * 1.6;
    let ticks: Vec<f64> = [
        0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0,
    ]
    .into_iter()
    .filter(|t| (xmin..=xmax).contains(t))
    .collect();
    // the key is as wide as its longest label (~7.5 px per character at 13 px)
    let longest = rows
        .iter()
        .map(|r| r.label.chars().count())
        .max()
        .unwrap_or(0);
    let key_width = (40 + longest as u32 * 15 / 2).max(380);
    let root = BitMapBackend::new(png, (900 + key_width, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let (plots, key) = root.split_horizontally(900);
    let (left, right) = plots.split_horizontally(450);
    type Pick = fn(&Metrics) -> f64;
    let panels: [(&_, &str, Pick); 2] = [
        (&left, "MPJPE, cm", |m| m.mpjpe),
        (&right, "Lower PE, cm", |m| m.lower_pe),
    ];
    for (area, what, pick) in panels {
        let ys: Vec<f64> = rows
            .iter()
            .flat_map(|r| [pick(&r.clean), pick(&r.noisy)])
            .collect();
        let ymin = ys.iter().copied().fold(f64::INFINITY, f64::min) * 0.93;
        let ymax = ys.iter().copied().fold(0.0, f64::max) * 1.05;
        let mut c = ChartBuilder::on(area)
            .caption(format!("{what} vs latency"), ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(
                (xmin..xmax).log_scale().with_key_points(ticks.clone()),
                ymin..ymax,
            )?;
        c.configure_mesh()
            .x_desc("median ms per frame, batch 1, one thread (log)")
            .x_label_formatter(&|v| format!("{v}"))
            .y_desc(format!("{what} (lower is better)"))
            .label_style(("sans-serif", 12))
            .draw()?;
        for (i, r) in rows.iter().enumerate() {
            let color = colour(i);
            let (x, y0, y1) = (lat(r), pick(&r.clean), pick(&r.noisy));
            c.draw_series([PathElement::new(vec![(x, y0), (x, y1)], color.mix(0.5))])?;
            c.draw_series([Circle::new((x, y0), 5, color.filled())])?;
            c.draw_series([Cross::new((x, y1), 5, color.stroke_width(2))])?;
            c.draw_series([EmptyElement::at((x, y0))
                + Text::new(format!("{}", i + 1), (7, -6), ("sans-serif", 13))])?;
        }
    }
    key.draw(&Text::new(
        "dot: clean trackers, cross: headset noise",
        (10, 24),
        ("sans-serif", 13).into_font(),
    ))?;
    for (i, r) in rows.iter().enumerate() {
        let color = colour(i);
        let y = 56 + 24 * i as i32;
        key.draw(&Circle::new((16, y), 5, color.filled()))?;
        key.draw(&Text::new(
            format!("{}  {}", i + 1, r.label),
            (28, y - 7),
            ("sans-serif", 13).into_font(),
        ))?;
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(i: usize) -> Row {
        let m = Metrics {
            mpjpe: 6.0 + i as f64,
            lower_pe: 12.0 + i as f64,
            ..Default::default()
        };
        Row {
            label: format!("model {i}"),
            weights: String::new(),
            refiner: true,
            solve: false,
            clean: m,
            noisy: Metrics {
                mpjpe: m.mpjpe + 0.2,
                lower_pe: m.lower_pe + 0.1,
                ..m
            },
            latency_ms: 0.3 * (i + 1) as f64,
            latency_of: "engine".into(),
            parameters: 1000,
            training_min: None,
        }
    }

    #[test]
    fn the_chart_renders_every_row() {
        let rows: Vec<Row> = (0..12).map(row).collect();
        let png = std::env::temp_dir().join(format!("sage-chart-{}.png", std::process::id()));
        chart(&rows, &png).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        std::fs::remove_file(&png).ok();
        assert_eq!(&bytes[1..4], b"PNG");
        assert!(bytes.len() > 10_000, "{} bytes", bytes.len());
    }

    #[test]
    fn an_update_replaces_rows_in_place_and_appends_new_labels() {
        let mut again = row(1);
        again.latency_ms = 9.0;
        let merged = merge((0..3).map(row).collect(), vec![again, row(7)]);
        let labels: Vec<&str> = merged.iter().map(|r| r.label.as_str()).collect();
        assert_eq!(labels, ["model 0", "model 1", "model 2", "model 7"]);
        assert_eq!(merged[1].latency_ms, 9.0);
        assert_eq!(merged[0].latency_ms, row(0).latency_ms);
    }
}
