//! Seeded mutation fuzzing of every sage_motion reader over committed fixtures (sage_testkit):
//! BVH (parse, then the whole import: detection, retarget, sanity check), tracker recordings,
//! `.sagedata` datasets, AMASS `.npz`, skeleton map files, `data/quirks.toml` and
//! `data/split.toml`. Every case: no panic, no hang (5 s), no single allocation above 1 GiB,
//! every error naming the file. ≥ 10,000 cases per reader here; `FUZZ_CASES=N` (random
//! mutations per fixture) raises it for a long run:
//! `FUZZ_CASES=200000 cargo test --release -p sage_motion --test fuzz -- --nocapture`.

use sage_testkit::{LimitAlloc, fuzz, per_fixture};
use std::path::{Path, PathBuf};
use std::time::Duration;

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc::new(1 << 30);

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn read(p: impl AsRef<Path>) -> Vec<u8> {
    std::fs::read(root().join(p)).unwrap()
}

/// The first `lines` lines of a file.
fn head(bytes: &[u8], lines: usize) -> Vec<u8> {
    let mut n = 0;
    for (i, &b) in bytes.iter().enumerate() {
        if b == b'\n' {
            n += 1;
            if n == lines {
                return bytes[..=i].to_vec();
            }
        }
    }
    bytes.to_vec()
}

/// A temporary file per reader (readers that take paths), in a folder of its own that is
/// removed when the returned guard drops (at the end of the test).
fn scratch(name: &str) -> (tempfile::TempDir, PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join(name);
    (d, p)
}

/// A clip cut to its hierarchy and first `frames` frames (its `Frames:` line made to agree).
fn cut_clip(bytes: &[u8], frames: usize) -> Vec<u8> {
    let text = std::str::from_utf8(bytes).unwrap();
    let mut out = String::new();
    let mut lines = text.lines();
    for l in lines.by_ref() {
        if l.trim_start().starts_with("Frames:") {
            out += &format!("Frames: {frames}\n");
            break;
        }
        out += l;
        out.push('\n');
    }
    for l in lines.take(frames + 1) {
        out += l;
        out.push('\n');
    }
    out.into_bytes()
}

/// Small real BVH files: three CMU clips (two skeleton conventions) cut to 40 frames, and a
/// synthetic Mixamo hierarchy of the map tests (no frames: refused after the hierarchy is read).
fn bvh_fixtures() -> Vec<Vec<u8>> {
    let mut v = Vec::new();
    for dir in [
        "assets/clips/mb_subjects01-09/07",
        "assets/clips/daz_subjects10-16",
    ] {
        let mut files: Vec<PathBuf> = walk(&root().join(dir));
        files.sort();
        for f in files.into_iter().take(2) {
            v.push(cut_clip(&std::fs::read(f).unwrap(), 40));
        }
    }
    let dir = root().join("crates/sage_motion/tests/fixtures/hierarchies");
    v.push(std::fs::read(dir.join("mixamo.bvh")).unwrap());
    v
}

fn walk(d: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(d).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else if p.extension().is_some_and(|e| e == "bvh") {
            out.push(p);
        }
    }
    out
}

fn import_bvh(bytes: &[u8], path: &Path) -> Result<(), String> {
    std::fs::write(path, bytes).map_err(|e| e.to_string())?;
    let text = std::str::from_utf8(bytes).map_err(|e| format!("fuzz.bvh: {e}"))?;
    sage_motion::bvh::Bvh::parse(text, "fuzz.bvh").map_err(|e| e.to_string())?;
    let found = sage_motion::import::FoundFile {
        path: path.to_path_buf(),
        relative: "fuzz.bvh".into(),
    };
    sage_motion::import::import_file(&found, &Default::default()).map(|_| ())
}

#[test]
fn bvh_reader_and_import() {
    let (_dir_path, path) = scratch("fuzz.bvh");
    let r = fuzz(
        &bvh_fixtures(),
        per_fixture(1500),
        11,
        Duration::from_secs(5),
        "fuzz.bvh",
        |b| import_bvh(b, &path),
    );
    r.check("BVH", 10_000, &ALLOC);
}

/// Found by the long run: a clip that retargets to a non-finite value (a huge root position)
/// was refused with a message naming the clip but not the file.
#[test]
fn an_import_that_turns_non_finite_names_the_file() {
    let (_dir_path, path) = scratch("huge.bvh");
    let text = String::from_utf8(bvh_fixtures()[0].clone()).unwrap();
    // the first motion line's first value (the root's X position) → 3e38
    let motion = text.find("Frame Time:").unwrap();
    let line = motion + text[motion..].find('\n').unwrap() + 1;
    let end = line + text[line..].find(|c: char| c.is_whitespace()).unwrap();
    let bad = format!("{}3e38{}", &text[..line], &text[end..]);
    std::fs::write(&path, &bad).unwrap();
    let found = sage_motion::import::FoundFile {
        path: path.clone(),
        relative: "huge.bvh".into(),
    };
    let e = match sage_motion::import::import_file(&found, &Default::default()) {
        Err(e) => e,
        Ok(_) => panic!("a 3e38 m root position imported"),
    };
    assert!(e.contains("huge.bvh"), "{e}");
}

fn recording_fixture() -> Vec<Vec<u8>> {
    let r = read("assets/recordings/12_01.sagerec");
    vec![head(&r, 12), head(&r, 40)]
}

#[test]
fn recording_reader() {
    let r = fuzz(
        &recording_fixture(),
        per_fixture(5000),
        12,
        Duration::from_secs(5),
        "fuzz.sagerec",
        |b| {
            sage_motion::recording::Recording::read(std::io::Cursor::new(b), "fuzz.sagerec")
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    );
    r.check("recording", 10_000, &ALLOC);
}

fn dataset_fixture() -> Vec<Vec<u8>> {
    let rec = sage_motion::recording::Recording::from_path(
        root().join("assets/recordings/12_01.sagerec"),
    )
    .unwrap();
    let mut clip = rec.ground_truth_clip(60.0).unwrap();
    clip.local_rotations.truncate(30);
    clip.root_translation.truncate(30);
    let ds = sage_motion::dataset::Dataset {
        description: "fuzz fixture".into(),
        clips: vec![clip],
    };
    vec![ds.to_bytes().unwrap()]
}

#[test]
fn dataset_reader() {
    let r = fuzz(
        &dataset_fixture(),
        per_fixture(10_000),
        13,
        Duration::from_secs(5),
        "fuzz.sagedata",
        |b| {
            sage_motion::dataset::Dataset::from_bytes(b, "fuzz.sagedata")
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    );
    r.check("sagedata", 10_000, &ALLOC);
}

#[test]
fn amass_npz_reader() {
    let rec = sage_motion::recording::Recording::from_path(
        root().join("assets/recordings/12_01.sagerec"),
    )
    .unwrap();
    let mut clip = rec.ground_truth_clip(120.0).unwrap();
    clip.local_rotations.truncate(8);
    clip.root_translation.truncate(8);
    let (_dir_src, src) = scratch("fixture.npz");
    sage_motion::amass::write_amass_npz(&src, &clip, glam::Vec3::ZERO).unwrap();
    let fixture = std::fs::read(&src).unwrap();
    let (_dir_path, path) = scratch("fuzz_poses.npz");
    let opts = sage_motion::amass::AmassOptions::default();
    let r = fuzz(
        &[fixture],
        per_fixture(7000),
        14,
        Duration::from_secs(5),
        "fuzz_poses.npz",
        |b| {
            std::fs::write(&path, b).map_err(|e| e.to_string())?;
            sage_motion::amass::load_amass_npz(&path, "fuzz", "s", &opts)
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    );
    r.check("AMASS npz", 10_000, &ALLOC);
}

#[test]
fn map_quirks_and_split_files() {
    let map = b"name = \"fuzz\"\nreference = \"auto\"\n[joints]\npelvis = \"Hips\"\nleft_hip = \"LeftUpLeg\"\nright_hip = \"RightUpLeg\"\nleft_knee = \"LeftLeg\"\n".to_vec();
    let (_dir_path, path) = scratch("fuzz-map.toml");
    let r = fuzz(
        &[map],
        per_fixture(10_000),
        15,
        Duration::from_secs(5),
        "fuzz-map.toml",
        |b| {
            std::fs::write(&path, b).map_err(|e| e.to_string())?;
            let m =
                sage_motion::skeleton_map::MapFile::from_path(&path).map_err(|e| e.to_string())?;
            // and resolved against a hierarchy
            let bvh = sage_motion::bvh::Bvh::parse(
                std::str::from_utf8(&bvh_fixtures()[1]).unwrap(),
                "fixture.bvh",
            )
            .unwrap();
            let _ = m.resolve(&bvh);
            Ok(())
        },
    );
    r.check("map file", 10_000, &ALLOC);

    let quirks = head(&read("data/quirks.toml"), 60);
    let r = fuzz(
        &[quirks],
        per_fixture(10_000),
        16,
        Duration::from_secs(5),
        "fuzz-quirks.toml",
        |b| {
            let text = std::str::from_utf8(b).map_err(|e| format!("fuzz-quirks.toml: {e}"))?;
            sage_motion::quirks::Quirks::from_toml(text, "fuzz-quirks.toml")
                .map(|_| ())
                .map_err(|e| format!("fuzz-quirks.toml: {e}"))
        },
    );
    r.check("quirks table", 10_000, &ALLOC);

    let split = head(&read("data/split.toml"), 40);
    let (_dir_path, path) = scratch("fuzz-split.toml");
    let r = fuzz(
        &[split],
        per_fixture(10_000),
        17,
        Duration::from_secs(5),
        "fuzz-split.toml",
        |b| {
            std::fs::write(&path, b).map_err(|e| e.to_string())?;
            let m = sage_motion::dataset::SplitManifest::from_path(&path)?;
            m.check_groups()
                .map_err(|e| format!("fuzz-split.toml: {e}"))
        },
    );
    r.check("split manifest", 10_000, &ALLOC);
}

#[test]
fn the_bvh_fixtures_import_as_they_are() {
    let (_dir_path, path) = scratch("as-is.bvh");
    for (i, f) in bvh_fixtures().iter().enumerate().take(3) {
        let r = import_bvh(f, &path);
        assert!(r.is_ok(), "fixture {i}: {r:?}");
    }
}
