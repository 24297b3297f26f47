//! Per-file quirks of motion files, as data: a committed TOML table (`data/quirks.toml` in the
//! repository), not special cases in code.
//!
//! ```toml
//! [[quirk]]
//! files = "mb_subjects01-09/*/*.bvh"  # glob on the path relative to the import root ('/' separated)
//! drop_first_frames = 1               # e.g. a synthetic T-pose frame added by a converter
//! reason = "cgspeed MotionBuilder conversion: frame 1 is a synthetic T-pose"
//!
//! [[quirk]]
//! files = "daz_subjects10-16/16/16_0[12].bvh"
//! frame_time = 0.008333333            # the header's frame time is wrong
//! reason = "raw amc2bvh output: header says 30 fps, capture is 120 fps"
//! ```
//!
//! Other keys: `skip = true`, `allow_lying = true` (the clip really lies down; the sanity check
//! lets it through), `reference = "rest" | "auto" | <frame>` (the retarget's reference pose, see
//! [`crate::reference`]).
//!
//! Every quirk whose glob matches applies, in file order; later values override earlier ones.

use crate::reference::Reference;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One row of the quirks table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Quirk {
    /// Glob on the path relative to the import root.
    pub files: String,
    /// Frames to drop at the start.
    #[serde(default)]
    pub drop_first_frames: Option<usize>,
    /// Seconds per frame to use instead of the header's.
    #[serde(default)]
    pub frame_time: Option<f64>,
    /// Skip the file entirely.
    #[serde(default)]
    pub skip: bool,
    /// The clip really lies down or turns upside down for a while (floor work, rolls): the
    /// import's sanity check lets that through.
    #[serde(default)]
    pub allow_lying: bool,
    /// The reference pose the retarget aligns from (`"auto"`, `"rest"` or a frame number; see
    /// [`crate::reference`]).
    #[serde(default)]
    pub reference: Option<Reference>,
    /// Why (shown in import logs).
    pub reason: String,
}

/// The quirks table.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Quirks {
    /// Rows in file order.
    #[serde(default, rename = "quirk")]
    pub quirks: Vec<Quirk>,
}

/// What the table says about one file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Applied {
    /// Frames to drop at the start.
    pub drop_first_frames: usize,
    /// Frame time override.
    pub frame_time: Option<f64>,
    /// Skip the file.
    pub skip: bool,
    /// Sustained lying or upside-down poses are expected.
    pub allow_lying: bool,
    /// Reference pose, if a row names one.
    pub reference: Option<Reference>,
    /// Reasons of every matching row.
    pub reasons: Vec<String>,
}

/// A bad quirks table.
#[derive(Debug, thiserror::Error)]
pub enum QuirksError {
    /// Read or parse failure.
    #[error("quirks table {0}: {1}")]
    Parse(String, String),
    /// A glob does not compile.
    #[error("quirks table: bad glob `{0}`: {1}")]
    Glob(String, String),
}

impl Quirks {
    /// Parses a TOML table and checks every glob.
    pub fn from_toml(text: &str, name: &str) -> Result<Quirks, QuirksError> {
        let q: Quirks =
            toml::from_str(text).map_err(|e| QuirksError::Parse(name.into(), e.to_string()))?;
        for row in &q.quirks {
            glob::Pattern::new(&row.files)
                .map_err(|e| QuirksError::Glob(row.files.clone(), e.to_string()))?;
        }
        Ok(q)
    }

    /// Reads a TOML table.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Quirks, QuirksError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|e| QuirksError::Parse(path.display().to_string(), e.to_string()))?;
        Quirks::from_toml(&text, &path.display().to_string())
    }

    /// What applies to `relative_path` ('/' separated, relative to the import root).
    pub fn for_file(&self, relative_path: &str) -> Applied {
        let mut a = Applied::default();
        let opts = glob::MatchOptions {
            case_sensitive: true,
            require_literal_separator: true,
            require_literal_leading_dot: false,
        };
        for row in &self.quirks {
            let Ok(p) = glob::Pattern::new(&row.files) else {
                continue;
            };
            if p.matches_with(relative_path, opts) {
                if let Some(d) = row.drop_first_frames {
                    a.drop_first_frames = d;
                }
                if row.frame_time.is_some() {
                    a.frame_time = row.frame_time;
                }
                a.skip |= row.skip;
                a.allow_lying |= row.allow_lying;
                if row.reference.is_some() {
                    a.reference = row.reference;
                }
                a.reasons.push(row.reason.clone());
            }
        }
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globs_match_and_later_rows_override() {
        let q = Quirks::from_toml(
            r#"
            [[quirk]]
            files = "mb/*/*.bvh"
            drop_first_frames = 1
            reason = "t-pose"
            [[quirk]]
            files = "mb/16/16_0[12].bvh"
            frame_time = 0.008333
            drop_first_frames = 0
            reason = "fps"
            "#,
            "test",
        )
        .unwrap();
        let a = q.for_file("mb/02/02_01.bvh");
        assert_eq!(a.drop_first_frames, 1);
        assert_eq!(a.frame_time, None);
        let b = q.for_file("mb/16/16_02.bvh");
        assert_eq!((b.drop_first_frames, b.frame_time), (0, Some(0.008333)));
        assert_eq!(b.reasons.len(), 2);
        assert_eq!(q.for_file("other/x.bvh"), Applied::default());
    }

    #[test]
    fn bad_tables_are_errors() {
        assert!(Quirks::from_toml("[[quirk]]\nfiles = \"[\"\nreason = \"x\"\n", "t").is_err());
        assert!(Quirks::from_toml("[[quirk]]\nfile = \"a\"\nreason = \"x\"\n", "t").is_err());
    }
}
