//! Importing a tree of motion files (BVH, AMASS `.npz`) into clips, with quirks and skeleton maps.

use crate::amass::{AmassError, AmassOptions, load_amass_npz};
use crate::bvh::Bvh;
use crate::clip::{Clip, MODEL_FPS};
use crate::quirks::Quirks;
use crate::retarget::{RetargetOptions, retarget_bvh};
use crate::skeleton_map::{MapFile, detect};
use std::path::{Path, PathBuf};

/// A motion file found under an input root.
#[derive(Clone, Debug, PartialEq)]
pub struct FoundFile {
    /// Full path.
    pub path: PathBuf,
    /// Path relative to its input root, '/' separated (what quirks and the split match on).
    pub relative: String,
}

/// Files walked: motion files, and everything else with a note.
#[derive(Clone, Debug, Default)]
pub struct Walk {
    /// `.bvh` and `.npz` files, sorted by relative path.
    pub motion: Vec<FoundFile>,
    /// Other files (skipped).
    pub skipped: Vec<FoundFile>,
}

fn walk_dir(root: &Path, dir: &Path, out: &mut Walk) -> std::io::Result<()> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)?.collect::<Result<_, _>>()?;
    entries.sort_by_key(|e| e.file_name());
    for e in entries {
        let p = e.path();
        if e.file_type()?.is_dir() {
            walk_dir(root, &p, out)?;
        } else {
            push_file(root, &p, out);
        }
    }
    Ok(())
}

fn push_file(root: &Path, p: &Path, out: &mut Walk) {
    let rel = p
        .strip_prefix(root)
        .unwrap_or(p)
        .components()
        .map(|c| c.as_os_str().to_string_lossy())
        .collect::<Vec<_>>()
        .join("/");
    let f = FoundFile {
        path: p.to_path_buf(),
        relative: rel,
    };
    let ext = p
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    match ext.as_deref() {
        Some("bvh") | Some("npz") => out.motion.push(f),
        _ => out.skipped.push(f),
    }
}

/// Walks files and directories. A directory is its own root; a file's root is its parent.
pub fn walk(inputs: &[PathBuf]) -> std::io::Result<Walk> {
    let mut out = Walk::default();
    for input in inputs {
        if input.is_dir() {
            walk_dir(input, input, &mut out)?;
        } else if input.is_file() {
            push_file(input.parent().unwrap_or(Path::new("")), input, &mut out);
        } else {
            return Err(std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("{}: no such file or directory", input.display()),
            ));
        }
    }
    out.motion.sort_by(|a, b| a.relative.cmp(&b.relative));
    Ok(out)
}

/// Import settings.
#[derive(Clone, Debug, Default)]
pub struct ImportOptions {
    /// Quirks table.
    pub quirks: Quirks,
    /// A map file to use instead of detection.
    pub map: Option<MapFile>,
    /// AMASS options.
    pub amass: AmassOptions,
}

/// A clip an import produced, and what the import knows about it.
#[derive(Debug)]
pub struct ImportedClip {
    /// The clip (SMPL-22, 60 fps).
    pub clip: Clip,
    /// Skeleton convention or map file used (`amass` for AMASS files).
    pub convention: String,
    /// Reasons of the quirks rows applied.
    pub quirks: Vec<String>,
    /// The retarget's reference pose, described (empty for AMASS).
    pub reference: String,
    /// Why the result is implausible ([`crate::sanity::check_import`]); empty: it passed.
    pub problems: Vec<String>,
}

/// The result of importing one file.
#[derive(Debug)]
pub enum Imported {
    /// A clip (which may have failed the sanity check: see [`ImportedClip::problems`]).
    Clip(Box<ImportedClip>),
    /// Not motion (e.g. an AMASS shape file) or skipped by a quirk; the reason.
    Skipped(String),
}

/// Clip name and subject from a file: CMU `NN_MM` names give subject `NN`; otherwise the parent
/// directory names the subject.
pub fn name_and_subject(relative: &str) -> (String, String) {
    let path = Path::new(relative);
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    if let Some((a, b)) = stem.split_once('_')
        && !a.is_empty()
        && a.chars().all(|c| c.is_ascii_digit())
        && b.chars().all(|c| c.is_ascii_digit())
    {
        return (stem.clone(), a.to_string());
    }
    let parent = path
        .parent()
        .and_then(|p| p.file_name())
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "unknown".into());
    let name = relative
        .trim_end_matches(".npz")
        .trim_end_matches(".bvh")
        .replace('/', "_");
    (name, parent)
}

/// Imports one file.
pub fn import_file(file: &FoundFile, opts: &ImportOptions) -> Result<Imported, String> {
    let q = opts.quirks.for_file(&file.relative);
    if q.skip {
        return Ok(Imported::Skipped(q.reasons.join("; ")));
    }
    let (name, subject) = name_and_subject(&file.relative);
    let is_npz = file.relative.to_ascii_lowercase().ends_with(".npz");
    if is_npz {
        return match load_amass_npz(&file.path, &name, &subject, &opts.amass) {
            Ok(c) => {
                let problems = crate::sanity::check_clip(&c, q.allow_lying, &Default::default())
                    .err()
                    .unwrap_or_default();
                Ok(Imported::Clip(Box::new(ImportedClip {
                    clip: c,
                    convention: "amass".into(),
                    quirks: q.reasons,
                    reference: String::new(),
                    problems,
                })))
            }
            Err(AmassError::NotMotion(m)) => Ok(Imported::Skipped(m.to_string())),
            Err(e) => Err(e.to_string()),
        };
    }
    let bvh = Bvh::from_path(&file.path).map_err(|e| e.to_string())?;
    let map = match &opts.map {
        Some(m) => m.resolve(&bvh),
        None => detect(&bvh),
    }
    .map_err(|e| format!("{}: {e}", file.path.display()))?;
    let convention = map.convention.clone();
    let ropts = RetargetOptions {
        drop_first_frames: q.drop_first_frames,
        frame_time: q.frame_time,
        fps: MODEL_FPS,
        reference: q
            .reference
            .or(opts.map.as_ref().and_then(|m| m.reference))
            .unwrap_or_default(),
    };
    let (clip, r) = retarget_bvh(&bvh, map, &name, &subject, &file.relative, &ropts)
        .map_err(|e| format!("{}: {e}", file.path.display()))?;
    clip.validate()
        .map_err(|e| format!("{}: {e}", file.path.display()))?;
    let problems = crate::sanity::check_import(&clip, &r, &bvh, q.allow_lying, &Default::default())
        .err()
        .unwrap_or_default();
    Ok(Imported::Clip(Box::new(ImportedClip {
        clip,
        convention,
        quirks: q.reasons,
        reference: r.reference.to_string(),
        problems,
    })))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert_eq!(
            name_and_subject("mb/02/02_01.bvh"),
            ("02_01".into(), "02".into())
        );
        assert_eq!(
            name_and_subject("ACCAD/Female1/B3_walk_poses.npz"),
            ("ACCAD_Female1_B3_walk_poses".into(), "Female1".into())
        );
    }
}
