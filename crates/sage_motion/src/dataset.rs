//! Datasets of clips: the compact `.sagedata` file, the committed train/test split manifest,
//! statistics, and the augmentations training can switch on.
//!
//! **`.sagedata`** is a [safetensors](https://huggingface.co/docs/safetensors) file (so Python
//! tools can read it too): per clip `i`, `clip{i}.rotations` (N × 22 × 4 f32, local rotation
//! quaternions `x y z w`) and `clip{i}.root` (N × 3 f32, pelvis position, model frame, metres);
//! the metadata key `sagedata` holds a JSON [`DatasetHeader`] (format version, clip names,
//! subjects, sources, fps).

use crate::clip::Clip;
use glam::{Quat, Vec3};
use rand::Rng;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use sage_body::NUM_JOINTS;
use sage_body::skeleton::MIRROR;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Current `.sagedata` format version.
pub const FORMAT_VERSION: u32 = 1;

/// Per-clip metadata stored in the file header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClipInfo {
    /// Clip name.
    pub name: String,
    /// Subject.
    pub subject: String,
    /// Source path.
    pub source: String,
    /// Dataset tag ([`Clip::dataset`]); absent in older files.
    #[serde(default)]
    pub dataset: String,
    /// Frames per second.
    pub fps: f32,
    /// Frame count.
    pub frames: usize,
}

/// The JSON header of a `.sagedata` file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetHeader {
    /// Format version ([`FORMAT_VERSION`]).
    pub version: u32,
    /// Free text: what the data is and where it came from.
    pub description: String,
    /// Clips in file order.
    pub clips: Vec<ClipInfo>,
}

/// A set of clips.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Dataset {
    /// Free text: what the data is and where it came from.
    pub description: String,
    /// The clips.
    pub clips: Vec<Clip>,
}

/// A `.sagedata` problem.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// I/O.
    #[error("{0}: {1}")]
    Io(String, std::io::Error),
    /// Not a valid file.
    #[error("{0}: not a valid .sagedata file: {1}")]
    Format(String, String),
}

fn f32_bytes(v: impl Iterator<Item = f32>) -> Vec<u8> {
    v.flat_map(f32::to_le_bytes).collect()
}

fn read_f32(view: &TensorView<'_>) -> Vec<f32> {
    view.data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

impl Dataset {
    /// Total frames.
    pub fn num_frames(&self) -> usize {
        self.clips.iter().map(Clip::num_frames).sum()
    }

    /// Total duration in minutes.
    pub fn minutes(&self) -> f64 {
        self.clips.iter().map(|c| c.duration() as f64).sum::<f64>() / 60.0
    }

    /// The clip with this name.
    pub fn clip(&self, name: &str) -> Option<&Clip> {
        self.clips.iter().find(|c| c.name == name)
    }

    /// Serialises to `.sagedata` bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, String> {
        let header = DatasetHeader {
            version: FORMAT_VERSION,
            description: self.description.clone(),
            clips: self
                .clips
                .iter()
                .map(|c| ClipInfo {
                    name: c.name.clone(),
                    subject: c.subject.clone(),
                    source: c.source.clone(),
                    dataset: c.dataset.clone(),
                    fps: c.fps,
                    frames: c.num_frames(),
                })
                .collect(),
        };
        let mut buffers: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (i, c) in self.clips.iter().enumerate() {
            let n = c.num_frames();
            buffers.push((
                format!("clip{i}.rotations"),
                vec![n, NUM_JOINTS, 4],
                f32_bytes(
                    c.local_rotations
                        .iter()
                        .flatten()
                        .flat_map(|q| q.to_array()),
                ),
            ));
            buffers.push((
                format!("clip{i}.root"),
                vec![n, 3],
                f32_bytes(c.root_translation.iter().flat_map(|t| t.to_array())),
            ));
        }
        let views: Vec<(String, TensorView<'_>)> = buffers
            .iter()
            .map(|(k, s, b)| {
                Ok((
                    k.clone(),
                    TensorView::new(Dtype::F32, s.clone(), b).map_err(|e| e.to_string())?,
                ))
            })
            .collect::<Result<_, String>>()?;
        let meta = HashMap::from([(
            "sagedata".to_string(),
            serde_json::to_string(&header).map_err(|e| e.to_string())?,
        )]);
        safetensors::serialize(views, Some(meta)).map_err(|e| e.to_string())
    }

    /// Writes a `.sagedata` file (to a temporary name first, then renamed into place).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), DatasetError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        let bytes = self
            .to_bytes()
            .map_err(|e| DatasetError::Format(shown.clone(), e))?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| DatasetError::Io(shown.clone(), e))?;
        }
        let tmp = path.with_extension("sagedata.tmp");
        std::fs::write(&tmp, bytes).map_err(|e| DatasetError::Io(shown.clone(), e))?;
        std::fs::rename(&tmp, path).map_err(|e| DatasetError::Io(shown, e))
    }

    /// Parses `.sagedata` bytes; `name` names the source in errors.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Dataset, DatasetError> {
        let bad = |m: String| DatasetError::Format(name.to_string(), m);
        let st = SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| bad(e.to_string()))?;
        let json = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get("sagedata"))
            .ok_or_else(|| bad("no `sagedata` header (is this a weight file?)".into()))?;
        let header: DatasetHeader =
            serde_json::from_str(json).map_err(|e| bad(format!("header: {e}")))?;
        if header.version != FORMAT_VERSION {
            return Err(bad(format!(
                "format version {} (this build reads {FORMAT_VERSION}); re-run `sage data prepare`",
                header.version
            )));
        }
        let mut clips = Vec::with_capacity(header.clips.len());
        for (i, info) in header.clips.iter().enumerate() {
            let get = |k: &str, shape: &[usize]| -> Result<Vec<f32>, DatasetError> {
                let v = st.tensor(k).map_err(|e| bad(format!("{k}: {e}")))?;
                if v.dtype() != Dtype::F32 || v.shape() != shape {
                    return Err(bad(format!(
                        "{k}: {:?} {:?}, expected F32 {shape:?}",
                        v.dtype(),
                        v.shape()
                    )));
                }
                Ok(read_f32(&v))
            };
            let r = get(&format!("clip{i}.rotations"), &[info.frames, NUM_JOINTS, 4])?;
            let t = get(&format!("clip{i}.root"), &[info.frames, 3])?;
            let clip = Clip {
                name: info.name.clone(),
                subject: info.subject.clone(),
                source: info.source.clone(),
                dataset: info.dataset.clone(),
                fps: info.fps,
                local_rotations: r
                    .chunks_exact(NUM_JOINTS * 4)
                    .map(|f| std::array::from_fn(|j| Quat::from_slice(&f[4 * j..])))
                    .collect(),
                root_translation: t.chunks_exact(3).map(Vec3::from_slice).collect(),
            };
            clip.validate().map_err(|e| bad(e.to_string()))?;
            clips.push(clip);
        }
        Ok(Dataset {
            description: header.description,
            clips,
        })
    }

    /// Reads a `.sagedata` file.
    pub fn load(path: impl AsRef<Path>) -> Result<Dataset, DatasetError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| DatasetError::Io(shown.clone(), e))?;
        Dataset::from_bytes(&bytes, &shown)
    }
}

/// Which side of the split a clip is on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training clips.
    Train,
    /// Held-out test clips.
    Test,
}

/// The committed split manifest (`data/split.toml`): test clips by name; every other clip is
/// train. `groups` lists clips that belong together (they must be on one side).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SplitManifest {
    /// What the split is and how it was made.
    #[serde(default)]
    pub description: String,
    /// Names of the held-out test clips.
    pub test: Vec<String>,
    /// Clips that must stay on one side together.
    #[serde(default)]
    pub groups: Vec<Vec<String>>,
}

impl SplitManifest {
    /// Reads a TOML manifest.
    pub fn from_path(path: impl AsRef<Path>) -> Result<SplitManifest, String> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// The side of a clip.
    pub fn side(&self, clip: &str) -> Split {
        if self.test.iter().any(|t| t == clip) {
            Split::Test
        } else {
            Split::Train
        }
    }

    /// Checks that no group is split across sides.
    pub fn check_groups(&self) -> Result<(), String> {
        for g in &self.groups {
            let sides: std::collections::BTreeSet<Split> = g.iter().map(|c| self.side(c)).collect();
            if sides.len() > 1 {
                return Err(format!("group {g:?} is split across train and test"));
            }
        }
        Ok(())
    }

    /// The clips of `dataset` on `side` (`None`: all).
    pub fn select<'a>(&self, dataset: &'a Dataset, side: Option<Split>) -> Vec<&'a Clip> {
        dataset
            .clips
            .iter()
            .filter(|c| side.is_none_or(|s| self.side(&c.name) == s))
            .collect()
    }

    /// Makes a split: whole groups, in a seeded random order, are held out per subject while the
    /// subject's test frames stay within 125% of `fraction` of its frames, until they reach 85% of
    /// it (the smallest group if every group is larger); subjects with fewer than 3 groups stay in
    /// train. Deterministic for a given `seed`. `groups` are clips that belong together; every other clip is its own group.
    pub fn make(
        dataset: &Dataset,
        groups: Vec<Vec<String>>,
        fraction: f64,
        seed: u64,
    ) -> SplitManifest {
        Self::make_by(dataset, groups, fraction, seed, |c| c.subject.clone())
    }

    /// [`Self::make`] balanced over another key than the subject: `key` gives each clip's
    /// stratum (e.g. [`name_stem`] for Bandai-Namco's `{content}_{style}_{id}` names), and about
    /// `fraction` of every stratum's frames is held out.
    pub fn make_by(
        dataset: &Dataset,
        groups: Vec<Vec<String>>,
        fraction: f64,
        seed: u64,
        key: impl Fn(&Clip) -> String,
    ) -> SplitManifest {
        use rand::SeedableRng;
        use rand::seq::SliceRandom;
        let frames: HashMap<&str, usize> = dataset
            .clips
            .iter()
            .map(|c| (c.name.as_str(), c.num_frames()))
            .collect();
        let subject: HashMap<&str, String> = dataset
            .clips
            .iter()
            .map(|c| (c.name.as_str(), key(c)))
            .collect();
        let mut all_groups: Vec<Vec<String>> = groups
            .iter()
            .map(|g| {
                g.iter()
                    .filter(|c| frames.contains_key(c.as_str()))
                    .cloned()
                    .collect::<Vec<_>>()
            })
            .filter(|g| !g.is_empty())
            .collect();
        for c in &dataset.clips {
            if !all_groups.iter().any(|g| g.contains(&c.name)) {
                all_groups.push(vec![c.name.clone()]);
            }
        }
        // Groups by "subject key": the sorted set of subjects in the group.
        let mut by_subject: BTreeMap<String, Vec<Vec<String>>> = BTreeMap::new();
        for g in all_groups {
            let mut subs: Vec<&str> = g.iter().map(|c| subject[c.as_str()].as_str()).collect();
            subs.sort();
            subs.dedup();
            by_subject.entry(subs.join("+")).or_default().push(g);
        }
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut test = Vec::new();
        for (_, mut gs) in by_subject {
            if gs.len() < 3 {
                continue;
            }
            gs.sort();
            gs.shuffle(&mut rng);
            let total: usize = gs.iter().flatten().map(|c| frames[c.as_str()]).sum();
            let target = fraction * total as f64;
            let size = |g: &Vec<String>| g.iter().map(|c| frames[c.as_str()]).sum::<usize>();
            let mut held = 0usize;
            let mut chosen = vec![false; gs.len()];
            for (i, g) in gs.iter().enumerate() {
                if held as f64 >= 0.85 * target {
                    break;
                }
                if (held + size(g)) as f64 <= 1.25 * target {
                    held += size(g);
                    chosen[i] = true;
                }
            }
            if held == 0 {
                // every group is bigger than the target: hold out the smallest one
                let i = (0..gs.len())
                    .min_by_key(|&i| size(&gs[i]))
                    .expect("at least 3 groups");
                chosen[i] = true;
            }
            for (g, c) in gs.into_iter().zip(chosen) {
                if c {
                    test.extend(g);
                }
            }
        }
        test.sort();
        SplitManifest {
            description: String::new(),
            test,
            groups,
        }
    }
}

/// Augmentations training can switch on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Augment {
    /// Probability of a left/right mirror.
    pub mirror_prob: f32,
    /// Random yaw about the vertical axis, uniform in ±this many degrees (0 = off).
    pub yaw_deg: f32,
    /// Speed factor range (`[1, 1]` = off).
    pub speed: [f32; 2],
}

impl Default for Augment {
    fn default() -> Self {
        Self {
            mirror_prob: 0.5,
            yaw_deg: 180.0,
            speed: [0.8, 1.2],
        }
    }
}

impl Augment {
    /// No augmentation.
    pub fn off() -> Self {
        Self {
            mirror_prob: 0.0,
            yaw_deg: 0.0,
            speed: [1.0, 1.0],
        }
    }

    /// Applies a random draw of every enabled augmentation.
    pub fn apply(&self, clip: &Clip, rng: &mut impl Rng) -> Clip {
        let mut c = if self.speed[1] > self.speed[0] {
            change_speed(clip, rng.random_range(self.speed[0]..=self.speed[1]))
        } else {
            clip.clone()
        };
        if self.mirror_prob > 0.0 && rng.random::<f32>() < self.mirror_prob {
            c = mirror(&c);
        }
        if self.yaw_deg > 0.0 {
            c = rotate_yaw(
                &c,
                rng.random_range(-self.yaw_deg..=self.yaw_deg).to_radians(),
            );
        }
        c
    }
}

/// Left/right mirror across the model frame's YZ plane (x ↦ −x): left and right joints swap and
/// every rotation `(x, y, z, w)` becomes `(x, −y, −z, w)` (reflection conjugation, both in the
/// world and in SMPL's body frame, whose X axis is the body's left).
pub fn mirror(clip: &Clip) -> Clip {
    let m = |q: Quat| Quat::from_xyzw(q.x, -q.y, -q.z, q.w);
    Clip {
        name: format!("{}~mirror", clip.name),
        local_rotations: clip
            .local_rotations
            .iter()
            .map(|r| std::array::from_fn(|j| m(r[MIRROR[j]])))
            .collect(),
        root_translation: clip
            .root_translation
            .iter()
            .map(|t| Vec3::new(-t.x, t.y, t.z))
            .collect(),
        ..clip.clone()
    }
}

/// Rotation by `angle` radians about the model frame's vertical (Z) axis through the origin.
pub fn rotate_yaw(clip: &Clip, angle: f32) -> Clip {
    let q = Quat::from_rotation_z(angle);
    Clip {
        local_rotations: clip
            .local_rotations
            .iter()
            .map(|r| {
                let mut r = *r;
                r[0] = (q * r[0]).normalize();
                r
            })
            .collect(),
        root_translation: clip.root_translation.iter().map(|t| q * *t).collect(),
        ..clip.clone()
    }
}

/// Plays the clip `factor` times faster (resampled by slerp; the frame rate stays).
pub fn change_speed(clip: &Clip, factor: f32) -> Clip {
    let slowed = Clip {
        fps: clip.fps * factor,
        ..clip.clone()
    };
    slowed.resample(clip.fps)
}

/// Minutes and clips of one group of clips.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Tally {
    /// Clip count.
    pub clips: usize,
    /// Frame count.
    pub frames: usize,
    /// Minutes.
    pub minutes: f64,
}

impl Tally {
    fn add(&mut self, c: &Clip) {
        self.clips += 1;
        self.frames += c.num_frames();
        self.minutes += c.duration() as f64 / 60.0;
    }
}

/// Statistics per split and per subject.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Stats {
    /// Per split.
    pub per_split: BTreeMap<Split, Tally>,
    /// Per subject and split.
    pub per_subject: BTreeMap<String, BTreeMap<Split, Tally>>,
    /// Per dataset tag ([`Clip::dataset`]; `""` untagged) and split.
    pub per_source: BTreeMap<String, BTreeMap<Split, Tally>>,
}

/// A clip name without its trailing `_<digits>` (`dataset-2_walk_normal_012` →
/// `dataset-2_walk_normal`): the content × style stratum of Bandai-Namco names.
pub fn name_stem(c: &Clip) -> String {
    match c.name.rsplit_once('_') {
        Some((stem, id)) if !id.is_empty() && id.chars().all(|x| x.is_ascii_digit()) => {
            stem.to_string()
        }
        _ => c.name.clone(),
    }
}

/// Counts clips, frames and minutes per split, per subject and per dataset tag.
pub fn stats(dataset: &Dataset, split: &SplitManifest) -> Stats {
    let mut s = Stats::default();
    for c in &dataset.clips {
        let side = split.side(&c.name);
        s.per_split.entry(side).or_default().add(c);
        s.per_subject
            .entry(c.subject.clone())
            .or_default()
            .entry(side)
            .or_default()
            .add(c);
        s.per_source
            .entry(c.dataset.clone())
            .or_default()
            .entry(side)
            .or_default()
            .add(c);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use sage_body::Skeleton;

    fn clip(name: &str, subject: &str, n: usize) -> Clip {
        Clip {
            name: name.into(),
            subject: subject.into(),
            source: "t".into(),
            dataset: String::new(),
            fps: 60.0,
            local_rotations: (0..n)
                .map(|i| {
                    std::array::from_fn(|j| {
                        Quat::from_euler(
                            glam::EulerRot::XYZ,
                            0.01 * (i + j) as f32,
                            0.2,
                            -0.1 * j as f32,
                        )
                    })
                })
                .collect(),
            root_translation: (0..n)
                .map(|i| Vec3::new(0.01 * i as f32, 0.3, 0.9))
                .collect(),
        }
    }

    #[test]
    fn save_load_round_trip_and_bad_files() {
        let d = Dataset {
            description: "test".into(),
            clips: vec![clip("a", "01", 5), clip("b", "02", 3)],
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.sagedata");
        d.save(&p).unwrap();
        let back = Dataset::load(&p).unwrap();
        assert_eq!(back, d);
        let bytes = std::fs::read(&p).unwrap();
        assert!(Dataset::from_bytes(&bytes[..bytes.len() / 2], "half").is_err());
        assert!(Dataset::from_bytes(b"nonsense", "junk").is_err());
        assert!(matches!(
            Dataset::load(dir.path().join("missing")),
            Err(DatasetError::Io(..))
        ));
    }

    #[test]
    fn mirror_swaps_sides_and_reflects_positions() {
        let c = clip("a", "01", 4);
        let m = mirror(&c);
        // a left/right symmetric skeleton, so mirrored FK must be exactly the reflection
        let base = Skeleton::smpl_mean();
        let flip = |v: Vec3| Vec3::new(-v.x, v.y, v.z);
        let s = Skeleton::from_offsets(std::array::from_fn(|j| {
            0.5 * (base.offsets[j] + flip(base.offsets[MIRROR[j]]))
        }));
        let (f, g) = (c.fk(&s), m.fk(&s));
        for t in 0..4 {
            for j in 0..NUM_JOINTS {
                let p = f[t].positions[MIRROR[j]];
                let want = Vec3::new(-p.x, p.y, p.z);
                assert!(g[t].positions[j].distance(want) < 1e-5, "{j}");
            }
        }
        // twice is the identity
        let mm = mirror(&m);
        for (a, b) in mm.local_rotations.iter().zip(&c.local_rotations) {
            for j in 0..NUM_JOINTS {
                assert!(a[j].abs_diff_eq(b[j], 1e-6));
            }
        }
    }

    #[test]
    fn yaw_keeps_height_and_relative_pose() {
        let c = clip("a", "01", 3);
        let r = rotate_yaw(&c, 1.0);
        let s = Skeleton::smpl_mean();
        let (f, g) = (c.fk(&s), r.fk(&s));
        for j in 0..NUM_JOINTS {
            assert!((f[1].positions[j].z - g[1].positions[j].z).abs() < 1e-5);
            let d0 = f[1].positions[j] - f[1].positions[0];
            let d1 = g[1].positions[j] - g[1].positions[0];
            assert!((d0.length() - d1.length()).abs() < 1e-5);
        }
    }

    #[test]
    fn speed_changes_length() {
        let c = clip("a", "01", 61);
        assert_eq!(change_speed(&c, 2.0).num_frames(), 31);
        assert_eq!(change_speed(&c, 0.5).num_frames(), 121);
        let a = Augment::default().apply(&c, &mut rand::rngs::StdRng::seed_from_u64(1));
        a.validate().unwrap();
    }

    #[test]
    fn split_keeps_groups_together_and_holds_out_about_a_tenth() {
        let mut clips = Vec::new();
        for s in ["01", "02"] {
            for k in 0..10 {
                clips.push(clip(&format!("{s}_{k:02}"), s, 100));
            }
        }
        for k in 0..5 {
            clips.push(clip(&format!("60_{k:02}"), "60", 100));
            clips.push(clip(&format!("61_{k:02}"), "61", 100));
        }
        let d = Dataset {
            description: String::new(),
            clips,
        };
        let groups: Vec<Vec<String>> = (0..5)
            .map(|k| vec![format!("60_{k:02}"), format!("61_{k:02}")])
            .collect();
        let m = SplitManifest::make(&d, groups, 0.1, 7);
        m.check_groups().unwrap();
        let st = stats(&d, &m);
        let test = st.per_split[&Split::Test].frames as f64 / d.num_frames() as f64;
        assert!((0.08..0.25).contains(&test), "{test}");
        for s in ["01", "02"] {
            assert!(
                st.per_subject[s].contains_key(&Split::Test),
                "{s} has test clips"
            );
        }
        // the pair subjects are held out together
        assert_eq!(
            st.per_subject["60"].get(&Split::Test).map(|t| t.clips),
            st.per_subject["61"].get(&Split::Test).map(|t| t.clips)
        );
        // deterministic
        assert_eq!(m, SplitManifest::make(&d, m.groups.clone(), 0.1, 7));
    }
}
