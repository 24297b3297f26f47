//! Seeded mutation fuzzing of the character path (sage_testkit, as the other readers in
//! docs/reliability.md): glTF JSON, GLB chunks, skins, inverse bind matrices, VRM extensions,
//! then the bone detection (names, VRM, structure), the binding and one retargeted pose with
//! limb goals. Every case: no panic, no hang (5 s), no single allocation above 1 GiB, every
//! error naming the file, and every file that binds drives to a finite pose. `FUZZ_CASES=N`
//! (random mutations per fixture) raises the count for a long run:
//! `FUZZ_CASES=100000 cargo test --release -p sage_character --test fuzz -- --nocapture`;
//! `FUZZ_LAST_CASE=FILE` writes each case there first, so a hang (which aborts) leaves its input.

use glam::{Quat, Vec3};
use sage_body::NUM_JOINTS;
use sage_character::synthetic::{Layout, SyntheticRig};
use sage_character::{CharacterRig, CharacterSource, PoseTargets};
use sage_testkit::{LimitAlloc, fuzz, per_fixture};
use std::time::Duration;

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc::new(1 << 30);

/// Small characters: a named GLB with a VRM 0.x table, a nameless one (the structure path) and
/// a `.gltf` with its buffer as a `data:` URI.
fn fixtures() -> Vec<Vec<u8>> {
    let small = Layout {
        extras: false,
        ..Layout::default()
    };
    let mut vrm = SyntheticRig::humanoid(&small, |b| Some(b.unity_name()));
    vrm.vrm0 = sage_character::bones::VRM_BONES
        .iter()
        .enumerate()
        .filter_map(|(j, name)| {
            let k = vrm.joints.iter().position(|x| x.smpl == Some(j))?;
            Some((name.to_string(), k))
        })
        .collect();
    let mut i = 0;
    let nameless = SyntheticRig::humanoid(
        &Layout {
            arm_angle: 40.0,
            z_up: true,
            ..small
        },
        |_| {
            i += 1;
            Some(format!("Bone.{i:03}"))
        },
    );
    let gltf = SyntheticRig::humanoid(&small, |b| Some(b.unity_name()));
    vec![vrm.to_glb(), nameless.to_glb(), gltf.to_gltf()]
}

fn read(bytes: &[u8]) -> Result<(), String> {
    if let Ok(p) = std::env::var("FUZZ_LAST_CASE") {
        std::fs::write(p, bytes).unwrap(); // the case a hang aborts on, for a look
    }
    let src = CharacterSource::from_slice(bytes, "fuzz.glb", None).map_err(|e| e.to_string())?;
    let rig = CharacterRig::bind(src, None).map_err(|e| e.to_string())?;
    // an accepted file drives: SMPL's rest pose with goals for the limbs
    let rest = [Quat::IDENTITY; NUM_JOINTS];
    let s = rig.skeleton.rest_positions();
    let mut t = PoseTargets::new([s[20], s[21]], [s[7], s[8]]);
    t.floor = Some(s[10].y.min(s[7].y) - rig.soles.toe);
    let pose = rig.pose(&rest, Vec3::ZERO, Some(&t));
    let finite = pose.positions.iter().all(|p| p.is_finite())
        && pose.rotations.iter().all(|q| q.is_finite());
    assert!(finite, "a bound character posed to NaN");
    Ok(())
}

#[test]
fn the_character_path_survives_fuzzing() {
    let f = fixtures();
    let n = per_fixture(4000);
    let r = fuzz(&f, n, 35, Duration::from_secs(5), "fuzz.glb", read);
    r.check(
        "characters (glTF/GLB, skins, VRM, detection, bind, pose)",
        10_000,
        &ALLOC,
    );
}
