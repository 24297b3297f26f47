//! `sage scaling`: the data-scaling study's table and chart from the evaluation JSON files
//! `scripts/data-scaling.sh` writes (`<model>-b<percent>-<test set>[-noise|-solve].json`, e.g.
//! `sage-b25-bandai2-noise.json`; `b0` is the CMU-only model).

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
}

/// The two models of the study, as named in the files.
const MODELS: [(&str, &str); 2] = [("sage", "SAGE cpu-64"), ("base", "regression baseline")];
/// The two test splits.
const SETS: [(&str, &str); 2] = [("cmu", "CMU test"), ("bandai2", "Bandai-2 test")];
/// The evaluation variants.
const VARIANTS: [(&str, &str); 3] = [("", "clean"), ("-noise", "headset"), ("-solve", "solved")];

/// One evaluation's means.
type Means = BTreeMap<String, f64>;

fn read_means(p: &Path) -> Result<Means> {
    let v: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
    )
    .with_context(|| format!("{}: not JSON", p.display()))?;
    let m = v["mean"]
        .as_object()
        .with_context(|| format!("{}: no `mean` object", p.display()))?;
    Ok(m.iter()
        .filter_map(|(k, v)| Some((k.clone(), v.as_f64()?)))
        .collect())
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

/// Every evaluation found: (model, percent, set, variant) → means.
type Found = BTreeMap<(String, u32, String, String), Means>;

fn gather(dir: &Path, sizes: &[(u32, f64)]) -> Result<Found> {
    let mut found = Found::new();
    for (m, _) in MODELS {
        for (p, _) in sizes {
            for (s, _) in SETS {
                for (v, _) in VARIANTS {
                    let f = dir.join(format!("{m}-b{p}-{s}{v}.json"));
                    if f.exists() {
                        found.insert((m.into(), *p, s.into(), v.into()), read_means(&f)?);
                    }
                }
            }
        }
    }
    Ok(found)
}

/// The markdown table: one row per model × size, MPJPE and Lower PE on both test splits, clean,
/// with the headset model and solved; Hand PE and Jitter clean. `—` where no file exists.
pub fn table(found: &Found, sizes: &[(u32, f64)]) -> String {
    let mut md = String::from(
        "| model | training data | motion (min) | CMU MPJPE | CMU Lower PE | CMU Hand PE | CMU Jitter | CMU MPJPE headset | CMU MPJPE solved | Bandai-2 MPJPE | Bandai-2 Lower PE | Bandai-2 Hand PE | Bandai-2 Jitter | Bandai-2 MPJPE headset | Bandai-2 MPJPE solved |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let cell = |m: &str, p: u32, s: &str, v: &str, k: &str| -> String {
        found
            .get(&(m.to_string(), p, s.to_string(), v.to_string()))
            .and_then(|x| x.get(k))
            .map_or("—".into(), |x| format!("{x:.2}"))
    };
    for (m, name) in MODELS {
        for &(p, min) in sizes {
            let data = if p == 0 {
                "CMU".to_string()
            } else {
                format!("CMU + {p} % Bandai-2")
            };
            md += &format!("| {name} | {data} | {min:.1} |");
            for (s, _) in SETS {
                for (v, k) in [
                    ("", "mpjpe"),
                    ("", "lower_pe"),
                    ("", "hand_pe"),
                    ("", "jitter"),
                    ("-noise", "mpjpe"),
                    ("-solve", "mpjpe"),
                ] {
                    md += &format!(" {} |", cell(m, p, s, v, k));
                }
            }
            md.push('\n');
        }
    }
    md
}

/// The chart: MPJPE (solid) and Lower PE (dashed) against minutes of training motion, one
/// panel per test split, one colour per model (clean inputs, as the paper's protocol).
pub fn chart(found: &Found, sizes: &[(u32, f64)], png: &Path) -> Result<()> {
    crate::plot::init_font();
    let root = BitMapBackend::new(png, (1200, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((1, 2));
    let xmax = sizes.iter().map(|s| s.1).fold(0.0, f64::max) * 1.08;
    let colours = [RGBColor(31, 119, 180), RGBColor(214, 96, 39)];
    for (panel, (s, title)) in panels.iter().zip(SETS) {
        let mut ymax: f64 = 1.0;
        for ((_, _, set, v), means) in found {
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
                        let x = found.get(&(m.to_string(), p, s.to_string(), String::new()))?;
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
            }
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
    let found = gather(&a.dir, &sizes)?;
    if found.is_empty() {
        bail!(
            "no `<sage|base>-b<percent>-<cmu|bandai2>[-noise|-solve].json` in {}",
            a.dir.display()
        );
    }
    let md = table(&found, &sizes);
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
        let found = gather(dir.path(), &sizes).unwrap();
        assert_eq!(found.len(), 2);
        let md = table(&found, &sizes);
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
}
