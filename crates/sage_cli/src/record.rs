//! `sage record ...`: tracker recordings.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use sage_body::Skeleton;
use sage_motion::dataset::Dataset;
use sage_motion::recording::Recording;
use std::path::PathBuf;

/// Recording commands.
#[derive(Subcommand)]
pub enum RecordCommand {
    /// Write `joint` tracker recordings (with ground truth) from clips of a .sagedata file.
    FromClip(FromClipArgs),
    /// Check a recording and print what is in it.
    Info {
        /// A .sagerec file.
        file: PathBuf,
    },
}

#[derive(Args)]
pub struct FromClipArgs {
    /// A .sagedata file.
    #[arg(long)]
    pub data: PathBuf,
    /// Clip names (default: every clip).
    #[arg(long, num_args = 1..)]
    pub clip: Vec<String>,
    /// Keep at most this many seconds from the start of each clip.
    #[arg(long)]
    pub seconds: Option<f32>,
    /// Output folder (one `<clip>.sagerec` per clip).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(cmd: RecordCommand) -> Result<()> {
    match cmd {
        RecordCommand::FromClip(a) => {
            let d = Dataset::load(&a.data)?;
            let names: Vec<String> = if a.clip.is_empty() {
                d.clips.iter().map(|c| c.name.clone()).collect()
            } else {
                a.clip.clone()
            };
            std::fs::create_dir_all(&a.out)?;
            for n in names {
                let Some(c) = d.clip(&n) else {
                    bail!("no clip `{n}` in {}", a.data.display())
                };
                let c = match a.seconds {
                    Some(s) => c.slice(0..((s * c.fps) as usize).min(c.num_frames())),
                    None => c.clone(),
                };
                let rec = Recording::from_clip(&c, &Skeleton::smpl_mean());
                let p = a.out.join(format!("{n}.sagerec"));
                rec.save(&p)
                    .with_context(|| format!("writing {}", p.display()))?;
                println!(
                    "wrote {} ({} frames, {:.1} s)",
                    p.display(),
                    rec.frames.len(),
                    rec.duration()
                );
            }
            Ok(())
        }
        RecordCommand::Info { file } => {
            let r = Recording::from_path(&file)?;
            for w in &r.warnings {
                eprintln!("warning: {w}");
            }
            let gt = r.frames.iter().filter(|f| f.ground_truth.is_some()).count();
            let invalid: usize = r
                .frames
                .iter()
                .map(|f| f.valid.iter().filter(|v| !**v).count())
                .sum();
            println!(
                "{}: version {}, pose kind {:?}, source `{}`, {} frames over {:.2} s ({:.1} Hz mean), {gt} with ground truth, {invalid} invalid tracker poses",
                file.display(),
                r.header.version,
                r.header.pose_kind,
                r.header.source,
                r.frames.len(),
                r.duration(),
                if r.duration() > 0.0 {
                    (r.frames.len() - 1) as f64 / r.duration()
                } else {
                    0.0
                }
            );
            Ok(())
        }
    }
}
