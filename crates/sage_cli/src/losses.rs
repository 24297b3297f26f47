//! `sage losses`: several training runs' loss curves of one stage in one chart (before and
//! after a change, two seeds, two schedules), against the step.

use anyhow::{Context, Result, bail};
use plotters::prelude::*;
use std::path::PathBuf;

/// Arguments of `sage losses`.
#[derive(clap::Args, Debug)]
pub struct LossesArgs {
    /// A run's loss CSV (`<out>/<stage>.csv` of `sage train`) as `LABEL=PATH`; repeat.
    #[arg(long = "run", value_name = "LABEL=CSV", required = true)]
    pub runs: Vec<String>,
    /// The column to draw (a loss term of the CSV's header).
    #[arg(long, default_value = "total")]
    pub term: String,
    /// Chart title.
    #[arg(long, default_value = "training loss")]
    pub title: String,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
}

/// One run's curve.
struct Curve {
    label: String,
    /// (step, loss).
    points: Vec<(f64, f64)>,
}

fn read(label: &str, path: &std::path::Path, term: &str) -> Result<Curve> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{}: no column `{name}`", path.display()))
    };
    let (k_step, k_term) = (col("step")?, col(term)?);
    let mut points = Vec::new();
    for (n, line) in lines.enumerate() {
        let v: Vec<f64> = line.split(',').filter_map(|x| x.parse().ok()).collect();
        if v.len() != header.len() {
            bail!(
                "{}: line {} has {} values, not {}",
                path.display(),
                n + 2,
                v.len(),
                header.len()
            );
        }
        points.push((v[k_step], v[k_term]));
    }
    if points.is_empty() {
        bail!("{}: no rows", path.display());
    }
    Ok(Curve {
        label: label.to_string(),
        points,
    })
}

/// A loss value with three or four significant digits (`0.0123` → `1.23e-2`).
fn short(x: f64) -> String {
    if x >= 0.01 {
        format!("{x:.4}")
    } else {
        format!("{x:.3e}")
    }
}

/// Centred moving average of the loss over 25 steps (fewer at the ends): no lag, so runs can
/// be compared step for step.
fn smooth(points: &[(f64, f64)]) -> Vec<f64> {
    const HALF: usize = 12;
    (0..points.len())
        .map(|i| {
            let w = &points[i.saturating_sub(HALF)..(i + HALF + 1).min(points.len())];
            w.iter().map(|p| p.1).sum::<f64>() / w.len() as f64
        })
        .collect()
}

/// Runs `sage losses`.
pub fn run(a: LossesArgs) -> Result<()> {
    crate::plot::init_font();
    let curves: Vec<Curve> = a
        .runs
        .iter()
        .map(|r| {
            let (label, path) = r
                .split_once('=')
                .with_context(|| format!("--run {r}: expected LABEL=CSV"))?;
            read(label, std::path::Path::new(path), &a.term)
        })
        .collect::<Result<_>>()?;
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for c in &curves {
        for p in &c.points {
            if p.1 > 0.0 {
                lo = lo.min(p.1);
                hi = hi.max(p.1);
            }
        }
    }
    if !lo.is_finite() {
        bail!("no positive loss values to draw on a log scale");
    }
    let max_step = curves
        .iter()
        .map(|c| c.points.last().map_or(1.0, |p| p.0))
        .fold(1.0, f64::max);
    // log10 of the loss on a linear axis, labelled with the loss itself: plotters' log axis
    // draws no labels over a range of less than a decade, which is what two runs of one stage
    // usually span
    let (ly0, ly1) = (lo.log10(), hi.max(lo * 1.01).log10());
    let pad = 0.03 * (ly1 - ly0);
    let root = BitMapBackend::new(&a.out, (900, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{}: {}", a.title, a.term), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(70)
        .build_cartesian_2d(0f64..max_step, (ly0 - pad)..(ly1 + pad))?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc(format!("{} (log scale)", a.term))
        .y_label_formatter(&|v| short(10f64.powf(*v)))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .label_style(("sans-serif", 13))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    let log = |v: f64| v.max(lo).log10();
    for (i, c) in curves.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let raw: Vec<(f64, f64)> = c.points.iter().map(|p| (p.0, log(p.1))).collect();
        chart.draw_series(LineSeries::new(raw, color.mix(0.2)))?;
        let s: Vec<(f64, f64)> = c
            .points
            .iter()
            .zip(smooth(&c.points))
            .map(|(p, v)| (p.0, log(v)))
            .collect();
        let last = smooth(&c.points).last().copied().unwrap_or(0.0);
        chart
            .draw_series(LineSeries::new(s, color.stroke_width(2)))?
            .label(format!("{} (last moving average {})", c.label, short(last)))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
            });
        println!(
            "{}: {} steps, last moving average {last:.5}",
            c.label,
            c.points.len()
        );
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()?;
    root.present()?;
    println!("wrote {}", a.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_a_training_csv_and_rejects_a_bad_one() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("decoder.csv");
        std::fs::write(
            &p,
            "step,epoch,lr,windows_per_s,total,root\n1,0,1e-4,100,2.0,1.0\n2,0,1e-4,50,1.0,0.5\n",
        )
        .unwrap();
        let c = read("a", &p, "total").unwrap();
        assert_eq!(c.points.len(), 2);
        assert_eq!(c.points[1], (2.0, 1.0));
        assert_eq!(smooth(&c.points), vec![1.5, 1.5]);
        assert!(read("a", &p, "nope").is_err());
        let out = dir.path().join("o.png");
        run(LossesArgs {
            runs: vec![format!("a={}", p.display()), format!("b={}", p.display())],
            term: "root".into(),
            title: "t".into(),
            out: out.clone(),
        })
        .unwrap();
        assert!(std::fs::metadata(&out).unwrap().len() > 1000);
        std::fs::write(&p, "step,epoch,lr,windows_per_s,total\n1,0,1e-4\n").unwrap();
        assert!(read("a", &p, "total").is_err());
        assert!(
            run(LossesArgs {
                runs: vec!["no-equals-sign".into()],
                term: "total".into(),
                title: "t".into(),
                out,
            })
            .is_err()
        );
    }
}
