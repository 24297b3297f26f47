//! AMASS `.npz` import on synthetic files the test writes.

use glam::{Quat, Vec3};
use sage_body::NUM_JOINTS;
use sage_motion::Clip;
use sage_motion::amass::{AmassError, AmassOptions, load_amass_npz, write_amass_npz};

fn clip(fps: f32, n: usize) -> Clip {
    Clip {
        name: "a".into(),
        subject: "s".into(),
        source: "t".into(),
        dataset: String::new(),
        fps,
        local_rotations: (0..n)
            .map(|i| {
                std::array::from_fn(|j| {
                    Quat::from_rotation_y(0.01 * (i * j) as f32) * Quat::from_rotation_x(0.1)
                })
            })
            .collect(),
        root_translation: (0..n)
            .map(|i| Vec3::new(0.01 * i as f32, 0.5, 0.9))
            .collect(),
    }
}

#[test]
fn synthetic_npz_round_trips_and_120fps_takes_every_other_frame() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("walk_poses.npz");
    let c = clip(120.0, 21);
    let offset = Vec3::new(0.001, -0.2, 0.03);
    write_amass_npz(&p, &c, offset).unwrap();
    let opts = AmassOptions {
        pelvis_offset: offset,
        ..Default::default()
    };
    let back = load_amass_npz(&p, "walk", "S1", &opts).unwrap();
    assert_eq!(back.fps, 60.0);
    assert_eq!(back.num_frames(), 11);
    for k in 0..11 {
        for j in 0..NUM_JOINTS {
            let a = back.local_rotations[k][j];
            let b = c.local_rotations[2 * k][j];
            assert!(
                sage_body::rotation::angle_between(a, b) < 1e-5,
                "frame {k} joint {j}"
            );
        }
        // pelvis = trans + J0 (not rotated by the root orientation)
        assert!(back.root_translation[k].distance(c.root_translation[2 * k]) < 1e-6);
    }
    // the default offset differs from the one written: the whole clip moves by the difference
    let d = load_amass_npz(&p, "walk", "S1", &AmassOptions::default()).unwrap();
    let shift = sage_motion::amass::DEFAULT_PELVIS_OFFSET - offset;
    assert!(d.root_translation[3].distance(back.root_translation[3] + shift) < 1e-6);
}

#[test]
fn other_rates_are_resampled() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.npz");
    write_amass_npz(&p, &clip(100.0, 11), Vec3::ZERO).unwrap();
    let back = load_amass_npz(&p, "x", "s", &AmassOptions::default()).unwrap();
    assert_eq!(back.fps, 60.0);
    assert_eq!(back.num_frames(), 7); // 0.1 s span at 60 fps
}

#[test]
fn malformed_files_give_errors() {
    let dir = tempfile::tempdir().unwrap();
    // not a zip
    let p = dir.path().join("junk.npz");
    std::fs::write(&p, b"definitely not a zip").unwrap();
    assert!(matches!(
        load_amass_npz(&p, "j", "s", &AmassOptions::default()),
        Err(AmassError::Format(..))
    ));
    // truncated zip
    let good = dir.path().join("good.npz");
    write_amass_npz(&good, &clip(60.0, 5), Vec3::ZERO).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let cut = dir.path().join("cut.npz");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert!(load_amass_npz(&cut, "c", "s", &AmassOptions::default()).is_err());
    // a shape file: no mocap_framerate → not motion
    let shape = dir.path().join("shape.npz");
    {
        use std::io::Write;
        let mut z = zip::ZipWriter::new(std::fs::File::create(&shape).unwrap());
        z.start_file("betas.npy", zip::write::SimpleFileOptions::default())
            .unwrap();
        use npyz::WriterBuilder;
        let mut buf = Vec::new();
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&[16])
            .writer(&mut buf)
            .begin_nd()
            .unwrap();
        w.extend([0.0f64; 16]).unwrap();
        w.finish().unwrap();
        z.write_all(&buf).unwrap();
        z.finish().unwrap();
    }
    assert!(matches!(
        load_amass_npz(&shape, "s", "s", &AmassOptions::default()),
        Err(AmassError::NotMotion(..))
    ));
    // missing file
    assert!(
        load_amass_npz(
            dir.path().join("missing.npz"),
            "m",
            "s",
            &AmassOptions::default()
        )
        .is_err()
    );
}
