//! Prints what a character file contains: `cargo run -p sage_character --example inspect -- FILE`.
fn main() {
    let path = std::env::args().nth(1).expect("usage: inspect FILE");
    let s = sage_character::CharacterSource::from_path(&path).unwrap_or_else(|e| panic!("{e}"));
    println!(
        "{} joints, {} vertices, max weight sum {:.3}, vrm {:?}",
        s.joints.len(),
        s.vertices.len(),
        s.max_weight_sum(),
        s.vrm_version
    );
    for (i, j) in s.joints.iter().enumerate() {
        let (sc, r, t) = j.bind.to_scale_rotation_translation();
        println!(
            "{i:3} {:24} parent {:>3} bind pos {:>7.3} {:>7.3} {:>7.3} scale {:.3} rot {:?} | rest t {:?} r {:?} s {:?} pre_identity {}",
            j.name,
            j.parent.map_or("-".into(), |p| p.to_string()),
            t.x,
            t.y,
            t.z,
            sc.x,
            r,
            j.translation,
            j.rotation,
            j.scale,
            j.pre == glam::Affine3A::IDENTITY
        );
    }
    let mut counts = vec![0usize; s.joints.len()];
    for v in &s.vertices {
        counts[v.joint] += 1;
    }
    println!(
        "vertices by dominant joint: {:?}",
        s.joints
            .iter()
            .zip(&counts)
            .filter(|(_, c)| **c > 0)
            .map(|(j, c)| format!("{}={c}", j.name))
            .collect::<Vec<_>>()
    );
    if let Some(v) = &s.vrm {
        for b in v {
            println!("vrm {} -> node {}", b.bone, b.node);
        }
    }
}
#[allow(dead_code)]
fn _unused() {}
