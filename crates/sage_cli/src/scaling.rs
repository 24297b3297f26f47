//! `sage scaling`: the data-scaling study's table and chart from the evaluation JSON files
//! `scripts/data-scaling.sh` writes (`<model>-b<percent>-<test set>[-noise|-solve].json`, e.g.
//! `sage-b25-bandai2-noise.json`; `b0` is the CMU-only model). Two kinds of run beside the plain
//! ones get rows of their own when their files exist: the stated 1 : 1 mix (`mixsage-b100-…`)
//! and the longer schedules (`sage-b100-x2-…`, `sage-b100-x4-…`: `--max-data-scale 2` or 4).

use anyhow::{Context, Result, bail};
use clap::Args;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Arguments of `sage scaling`.
#[derive(Args, Debug)]
pub struct ScalingArgs {
    /// Folder of evaluation JSON files.
    #[arg(long, default_value = "docs/data-scaling")]
    pub dir: PathBuf,
    /// Minutes of training motion per Bandai-2 share, `PERCENT=MINUTES,…` (what `sage train`
    /// prints per dataset for each `--subset`).
    #[arg(long, default_value = "0=27.95,25=75.75,50=123.55,100=219.06")]
    pub minutes: String,
    /// The chart (PNG).
    #[arg(long)]
    pub chart: Option<PathBuf>,
    /// Write the markdown table here too (it is always printed).
    #[arg(long)]
    pub table: Option<PathBuf>,
    /// Leave these clips out of every mean, `CLIP,…` (recomputed from a file's per-clip rows,
    /// as `sage eval` averages them: one weight per clip). A file without per-clip rows (the
    /// Bandai-2 ones: means only) is used as it is, but a file that has rows and lacks a named
    /// clip is an error. E.g. `--without 09_10`: the CMU test split without the clip whose
    /// glitch `data/quirks.toml` mends, the same on either preparation of the split.
    #[arg(long, value_delimiter = ',')]
    pub without: Vec<String>,
    /// Only this test split's columns (`cmu` or `bandai2`).
    #[arg(long)]
    pub set: Option<String>,
}

/// The two models of the study, as named in the files.
const MODELS: [(&str, &str); 2] = [("sage", "SAGE cpu-64"), ("base", "regression baseline")];
/// The two test splits.
const SETS: [(&str, &str); 2] = [("cmu", "CMU test"), ("bandai2", "Bandai-2 test")];
/// The evaluation variants.
const VARIANTS: [(&str, &str); 3] = [("", "clean"), ("-noise", "headset"), ("-solve", "solved")];
/// The kinds of run: (key, file-name prefix, file-name suffix after the size, row label).
/// The plain runs draw windows as if the datasets were one, at the shipped schedule's steps.
/// `v2c…` is SAGE trained with the v2c recipe (E4's diffusion schedule, `docs/training.md`).
const KINDS: [(&str, &str, &str, &str); 5] = [
    ("", "", "", ""),
    ("mix", "mix", "", ", mix 1 : 1"),
    ("x2", "", "-x2", ", 2× schedule"),
    ("x4", "", "-x4", ", 4× schedule"),
    ("v2c", "v2c", "", ", v2c recipe"),
];

/// One evaluation's means.
type Means = BTreeMap<String, f64>;

fn numbers(m: &serde_json::Map<String, serde_json::Value>) -> Means {
    m.iter()
        .filter_map(|(k, v)| Some((k.clone(), v.as_f64()?)))
        .collect()
}

/// A file's means, or with `without` named, the mean of its other clips' rows.
fn read_means(p: &Path, without: &[String]) -> Result<Means> {
    let v: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
    )
    .with_context(|| format!("{}: not JSON", p.display()))?;
    let m = v["mean"]
        .as_object()
        .with_context(|| format!("{}: no `mean` object", p.display()))?;
    let rows = match v["per_sequence"].as_array() {
        Some(rows) if !without.is_empty() => rows,
        _ => return Ok(numbers(m)),
    };
    let mut kept: Vec<Means> = Vec::new();
    let mut dropped = 0;
    for r in rows {
        let (name, values) = (r[0].as_str(), r[1].as_object());
        let (Some(name), Some(values)) = (name, values) else {
            bail!("{}: a per-clip row is not [name, {{…}}]", p.display());
        };
        if without.iter().any(|w| w == name) {
            dropped += 1;
        } else {
            kept.push(numbers(values));
        }
    }
    if dropped != without.len() {
        bail!(
            "{}: --without names {} clip(s), {dropped} found in its rows",
            p.display(),
            without.len()
        );
    }
    if kept.is_empty() {
        bail!("{}: no clip is left", p.display());
    }
    let mut out = Means::new();
    for k in m.keys() {
        let vals: Vec<f64> = kept.iter().filter_map(|r| r.get(k).copied()).collect();
        if vals.len() == kept.len() {
            out.insert(k.clone(), vals.iter().sum::<f64>() / vals.len() as f64);
        }
    }
    Ok(out)
}

fn parse_minutes(s: &str) -> Result<Vec<(u32, f64)>> {
    let mut out = Vec::new();
    for part in s.split(',').filter(|p| !p.trim().is_empty()) {
        let (p, m) = part
            .split_once('=')
            .with_context(|| format!("--minutes: `{part}` is not PERCENT=MINUTES"))?;
        out.push((p.trim().parse()?, m.trim().parse()?));
    }
    if out.is_empty() {
        bail!("--minutes names no data size");
    }
    out.sort_by_key(|x| x.0);
    Ok(out)
}

/// Every evaluation found: (model, percent, kind, set, variant) → means.
type Found = BTreeMap<(String, u32, String, String, String), Means>;

fn gather(dir: &Path, sizes: &[(u32, f64)], without: &[String]) -> Result<Found> {
    let mut found = Found::new();
    for (m, _) in MODELS {
        for (p, _) in sizes {
            for (kind, pre, post, _) in KINDS {
                for (s, _) in SETS {
                    for (v, _) in VARIANTS {
                        let f = dir.join(format!("{pre}{m}-b{p}{post}-{s}{v}.json"));
                        if f.exists() {
                            let key = (m.into(), *p, kind.into(), s.into(), v.into());
                            found.insert(key, read_means(&f, without)?);
                        }
                    }
                }
            }
        }
    }
    Ok(found)
}

/// The columns of each test split: (variant, metric, header).
const COLUMNS: [(&str, &str, &str); 6] = [
    ("", "mpjpe", "MPJPE"),
    ("", "lower_pe", "Lower PE"),
    ("", "hand_pe", "Hand PE"),
    ("", "jitter", "Jitter"),
    ("-noise", "mpjpe", "MPJPE headset"),
    ("-solve", "mpjpe", "MPJPE solved"),
];

/// The markdown table: one row per model × size (and per mixed, 2× or 4× run found), MPJPE and
/// Lower PE on the test splits in `sets` (both when `None`), clean, with the headset model and
/// solved; Hand PE and Jitter clean. `—` where no file exists.
pub fn table(found: &Found, sizes: &[(u32, f64)], sets: Option<&str>) -> String {
    let sets: Vec<(&str, &str)> = SETS
        .into_iter()
        .filter(|(s, _)| sets.is_none_or(|x| x == *s))
        .collect();
    let mut md = String::from("| model | training data | motion (min) |");
    let mut rule = String::from("|---|---|---|");
    for (_, title) in &sets {
        let title = title.trim_end_matches(" test");
        for (_, _, h) in COLUMNS {
            md += &format!(" {title} {h} |");
            rule += "---|";
        }
    }
    md += &format!("\n{rule}\n");
    let cell = |m: &str, p: u32, kind: &str, s: &str, v: &str, k: &str| -> String {
        found
            .get(&(m.into(), p, kind.into(), s.into(), v.into()))
            .and_then(|x| x.get(k))
            .map_or("—".into(), |x| format!("{x:.2}"))
    };
    for (m, name) in MODELS {
        for (kind, _, _, label) in KINDS {
            for &(p, min) in sizes {
                // the plain runs always have a row; a mixed or longer run only where one was evaluated
                let any = found.keys().any(|x| x.0 == m && x.1 == p && x.2 == kind);
                if !kind.is_empty() && !any {
                    continue;
                }
                let data = if p == 0 {
                    "CMU".to_string()
                } else {
                    format!("CMU + {p} % Bandai-2")
                };
                md += &format!("| {name} | {data}{label} | {min:.1} |");
                for (s, _) in &sets {
                    for (v, k, _) in COLUMNS {
                        md += &format!(" {} |", cell(m, p, kind, s, v, k));
                    }
                }
                md.push('\n');
            }
        }
    }
    md
}

/// The chart: MPJPE (solid) and Lower PE (dashed) against minutes of training motion, one
/// panel per test split, one colour per model (clean inputs, as the paper's protocol); the runs
/// of the longer schedules as markers at their size (2×: triangle, 4×: cross), and the v2c
/// recipe's (square).
pub fn chart(found: &Found, sizes: &[(u32, f64)], png: &Path) -> Result<()> {
    crate::plot::init_font();
    let root = BitMapBackend::new(png, (1200, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((1, 2));
    let xmax = sizes.iter().map(|s| s.1).fold(0.0, f64::max) * 1.08;
    let colours = [RGBColor(31, 119, 180), RGBColor(214, 96, 39)];
    for (panel, (s, title)) in panels.iter().zip(SETS) {
        let mut ymax: f64 = 1.0;
        for ((_, _, _, set, v), means) in found {
            if set == s && v.is_empty() {
                for k in ["mpjpe", "lower_pe"] {
                    ymax = ymax.max(means.get(k).copied().unwrap_or(0.0));
                }
            }
        }
        let mut c = ChartBuilder::on(panel)
            .caption(
                format!("{title} split: error vs training motion"),
                ("sans-serif", 19),
            )
            .margin(14)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..xmax, 0f64..(ymax * 1.15).ceil())?;
        c.configure_mesh()
            .x_desc("minutes of training motion (CMU 27.9 + Bandai-2)")
            .y_desc("cm")
            .label_style(("sans-serif", 13))
            .draw()?;
        for ((m, name), colour) in MODELS.iter().zip(colours) {
            for (k, label, dashed) in [("mpjpe", "MPJPE", false), ("lower_pe", "Lower PE", true)] {
                let pts: Vec<(f64, f64)> = sizes
                    .iter()
                    .filter_map(|&(p, min)| {
                        let key = (m.to_string(), p, String::new(), s.into(), String::new());
                        let x = found.get(&key)?;
                        Some((min, *x.get(k)?))
                    })
                    .collect();
                if pts.is_empty() {
                    continue;
                }
                // MPJPE: thick line, filled dots; Lower PE: thin dashed line, open dots
                let width = if dashed { 1 } else { 3 };
                let style = colour.stroke_width(width);
                let series = if dashed {
                    c.draw_series(DashedLineSeries::new(pts.clone(), 8, 5, style))?
                } else {
                    c.draw_series(LineSeries::new(pts.clone(), style))?
                };
                series
                    .label(format!("{name}: {label}"))
                    .legend(move |(x, y)| {
                        let dot = if dashed {
                            colour.stroke_width(2)
                        } else {
                            colour.filled()
                        };
                        EmptyElement::at((x, y))
                            + PathElement::new(vec![(0, 0), (22, 0)], colour.stroke_width(width))
                            + Circle::new((11, 0), 4, dot)
                    });
                let dot = if dashed {
                    colour.stroke_width(2)
                } else {
                    colour.filled()
                };
                c.draw_series(pts.iter().map(|&p| Circle::new(p, 5, dot)))?;
                // the longer schedules: a marker at their size (the legend names them below)
                for kind in ["x2", "x4", "v2c"] {
                    let pts: Vec<(f64, f64)> = sizes
                        .iter()
                        .filter_map(|&(p, min)| {
                            let key = (m.to_string(), p, kind.into(), s.into(), String::new());
                            Some((min, *found.get(&key)?.get(k)?))
                        })
                        .collect();
                    if pts.is_empty() {
                        continue;
                    }
                    let style = colour.stroke_width(3);
                    match kind {
                        "x2" => {
                            c.draw_series(pts.iter().map(|&p| TriangleMarker::new(p, 8, style)))?;
                        }
                        "x4" => {
                            c.draw_series(pts.iter().map(|&p| Cross::new(p, 7, style)))?;
                        }
                        _ => {
                            c.draw_series(pts.iter().map(|&p| {
                                EmptyElement::at(p) + Rectangle::new([(-6, -6), (6, 6)], style)
                            }))?;
                        }
                    }
                }
            }
        }
        // one legend entry per longer schedule drawn in this panel (the colour names the model)
        let none = std::iter::empty::<Circle<(f64, f64), i32>>;
        let drawn = |kind: &str| {
            found
                .keys()
                .any(|(_, _, k, set, v)| k == kind && set == s && v.is_empty())
        };
        if drawn("x2") {
            c.draw_series(none())?
                .label("2× schedule (MPJPE, Lower PE; colour: model)")
                .legend(|(x, y)| TriangleMarker::new((x + 11, y), 6, BLACK.stroke_width(2)));
        }
        if drawn("x4") {
            c.draw_series(none())?
                .label("4× schedule (MPJPE, Lower PE; colour: model)")
                .legend(|(x, y)| Cross::new((x + 11, y), 5, BLACK.stroke_width(2)));
        }
        if drawn("v2c") {
            c.draw_series(none())?
                .label("v2c recipe (MPJPE, Lower PE; colour: model)")
                .legend(|(x, y)| {
                    EmptyElement::at((x + 11, y))
                        + Rectangle::new([(-5, -5), (5, 5)], BLACK.stroke_width(2))
                });
        }
        // where the lines are not: CMU's errors sit high, Bandai-2's fall to the right
        let corner = if s == "cmu" {
            SeriesLabelPosition::LowerRight
        } else {
            SeriesLabelPosition::UpperRight
        };
        c.configure_series_labels()
            .position(corner)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()?;
    }
    root.present()?;
    Ok(())
}

/// `sage scaling`.
pub fn run(a: ScalingArgs) -> Result<()> {
    let sizes = parse_minutes(&a.minutes)?;
    if let Some(s) = &a.set
        && !SETS.iter().any(|x| x.0 == s)
    {
        bail!("--set {s}: not one of cmu, bandai2");
    }
    let found = gather(&a.dir, &sizes, &a.without)?;
    if found.is_empty() {
        bail!(
            "no `<sage|base>-b<percent>-<cmu|bandai2>[-noise|-solve].json` in {}",
            a.dir.display()
        );
    }
    let md = table(&found, &sizes, a.set.as_deref());
    println!("{md}");
    if let Some(t) = &a.table {
        std::fs::write(t, &md)?;
    }
    if let Some(png) = &a.chart {
        chart(&found, &sizes, png)?;
        println!("chart: {}", png.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_reads_the_files_and_marks_missing_ones() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, mpjpe: f64| {
            std::fs::write(
                dir.path().join(name),
                format!(r#"{{"label":"x","mean":{{"mpjpe":{mpjpe},"lower_pe":2.5}}}}"#),
            )
            .unwrap();
        };
        write("sage-b0-cmu.json", 9.05);
        write("base-b100-bandai2-solve.json", 7.125);
        let sizes = parse_minutes("0=27.95,100=219.06").unwrap();
        let found = gather(dir.path(), &sizes, &[]).unwrap();
        assert_eq!(found.len(), 2);
        let md = table(&found, &sizes, None);
        assert!(!md.contains("4×") && !md.contains("mix"), "{md}");
        let sage0 = md
            .lines()
            .find(|l| l.starts_with("| SAGE cpu-64 | CMU |"))
            .unwrap();
        assert!(sage0.contains("| 9.05 | 2.50 |"), "{sage0}");
        let base100 = md
            .lines()
            .find(|l| l.starts_with("| regression baseline | CMU + 100 %"))
            .unwrap();
        assert!(
            base100.ends_with("| 7.12 |") || base100.ends_with("| 7.13 |"),
            "{base100}"
        );
        assert_eq!(base100.matches('—').count(), 11, "{base100}");
        let png = dir.path().join("c.png");
        chart(&found, &sizes, &png).unwrap();
        assert!(std::fs::metadata(&png).unwrap().len() > 1000);
        assert!(parse_minutes("25").is_err());
    }

    #[test]
    fn clips_left_out_are_averaged_away_and_runs_of_other_kinds_get_rows() {
        let dir = tempfile::tempdir().unwrap();
        // two clips, as `sage eval --json` writes them; the mean is over clips
        let rows = r#"{"label":"x","mean":{"mpjpe":6.0,"jitter":20.0},
            "per_sequence":[["01_01",{"mpjpe":4.0,"jitter":10.0}],["09_10",{"mpjpe":8.0,"jitter":30.0}]]}"#;
        std::fs::write(dir.path().join("sage-b100-x4-cmu.json"), rows).unwrap();
        std::fs::write(dir.path().join("mixbase-b100-cmu.json"), rows).unwrap();
        std::fs::write(
            dir.path().join("base-b100-x2-cmu.json"),
            r#"{"label":"x","mean":{"mpjpe":5.25}}"#,
        )
        .unwrap();
        // a run of the v2c recipe
        std::fs::write(
            dir.path().join("v2csage-b100-bandai2.json"),
            r#"{"label":"x","mean":{"mpjpe":3.8}}"#,
        )
        .unwrap();
        // means only (Bandai-2): used as it is
        std::fs::write(
            dir.path().join("sage-b100-x4-bandai2.json"),
            r#"{"label":"x","mean":{"mpjpe":3.5}}"#,
        )
        .unwrap();
        let sizes = parse_minutes("0=27.95,100=219.06").unwrap();
        let all = gather(dir.path(), &sizes, &[]).unwrap();
        let key =
            |m: &str, kind: &str, s: &str| (m.into(), 100, kind.into(), s.into(), String::new());
        assert_eq!(all[&key("sage", "x4", "cmu")]["mpjpe"], 6.0);
        let without = gather(dir.path(), &sizes, &["09_10".into()]).unwrap();
        assert_eq!(without[&key("sage", "x4", "cmu")]["mpjpe"], 4.0);
        assert_eq!(without[&key("sage", "x4", "cmu")]["jitter"], 10.0);
        assert_eq!(without[&key("base", "mix", "cmu")]["mpjpe"], 4.0);
        assert_eq!(without[&key("sage", "x4", "bandai2")]["mpjpe"], 3.5);
        assert_eq!(without[&key("sage", "v2c", "bandai2")]["mpjpe"], 3.8);
        let v2c = table(&without, &sizes, Some("bandai2"));
        assert!(
            v2c.lines().any(|l| l
                .starts_with("| SAGE cpu-64 | CMU + 100 % Bandai-2, v2c recipe | 219.1 | 3.80 |")),
            "{v2c}"
        );
        // a clip a file with rows does not hold is an error, not a silent full mean
        let err = gather(dir.path(), &sizes, &["99_99".into()]).unwrap_err();
        assert!(format!("{err:#}").contains("1 clip(s), 0 found"), "{err:#}");
        let md = table(&without, &sizes, Some("cmu"));
        let x4 = md
            .lines()
            .find(|l| l.starts_with("| SAGE cpu-64 | CMU + 100 % Bandai-2, 4× schedule |"))
            .unwrap();
        assert!(x4.contains("| 4.00 | — | — | 10.00 |"), "{x4}");
        assert!(md.contains("| regression baseline | CMU + 100 % Bandai-2, mix 1 : 1 |"));
        let x2 = md
            .lines()
            .find(|l| l.starts_with("| regression baseline | CMU + 100 % Bandai-2, 2× schedule |"))
            .unwrap();
        assert!(x2.contains("| 5.25 | — |"), "{x2}");
        assert!(
            !md.contains("SAGE cpu-64 | CMU + 100 % Bandai-2, 2×"),
            "{md}"
        );
        assert!(!md.contains("Bandai-2 MPJPE"), "{md}");
        let png = dir.path().join("c.png");
        chart(&without, &sizes, &png).unwrap();
    }
}
