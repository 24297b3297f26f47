//! Rotation conversions: 6D `[c0 | c1]` (first two matrix columns, decoded by Gram–Schmidt),
//! 3×3 matrices, unit quaternions and axis-angle vectors.
//!
//! Single values use glam types; the `*_slice` / batch functions work on flat `f32` buffers
//! (6, 9, 4 or 3 values per rotation, row-major for matrices) as tensors store them.

use glam::{Mat3, Quat, Vec3};

/// 6D representation of a rotation matrix: its first two columns, `[c0.x, c0.y, c0.z, c1.x, c1.y, c1.z]`.
pub fn mat3_to_rot6d(m: Mat3) -> [f32; 6] {
    [
        m.x_axis.x, m.x_axis.y, m.x_axis.z, m.y_axis.x, m.y_axis.y, m.y_axis.z,
    ]
}

/// Rotation matrix from 6D by Gram–Schmidt: `b1 = normalize(a1)`,
/// `b2 = normalize(a2 − (b1·a2) b1)`, `b3 = b1 × b2`, columns `[b1, b2, b3]`.
///
/// Degenerate input (a zero or NaN column, or parallel columns) gives the identity rather than
/// NaN, so a bad network output never poisons a pose.
pub fn rot6d_to_mat3(r: &[f32; 6]) -> Mat3 {
    let a1 = Vec3::new(r[0], r[1], r[2]);
    let a2 = Vec3::new(r[3], r[4], r[5]);
    let Some(b1) = a1.try_normalize() else {
        return Mat3::IDENTITY;
    };
    let Some(b2) = (a2 - b1.dot(a2) * b1).try_normalize() else {
        return Mat3::IDENTITY;
    };
    Mat3::from_cols(b1, b2, b1.cross(b2))
}

/// 6D of a unit quaternion.
pub fn quat_to_rot6d(q: Quat) -> [f32; 6] {
    mat3_to_rot6d(Mat3::from_quat(q))
}

/// Unit quaternion from 6D (Gram–Schmidt first).
pub fn rot6d_to_quat(r: &[f32; 6]) -> Quat {
    Quat::from_mat3(&rot6d_to_mat3(r)).normalize()
}

/// Axis-angle vector (axis × angle in radians, angle in `[0, π]`) of a unit quaternion.
pub fn quat_to_axis_angle(q: Quat) -> Vec3 {
    // Pick the hemisphere with w >= 0 so the angle is in [0, π].
    let q = if q.w < 0.0 { -q } else { q };
    let v = Vec3::new(q.x, q.y, q.z);
    let s = v.length();
    if s < 1e-8 {
        // small-angle limit: angle ≈ 2 s, axis-angle ≈ 2 v
        return 2.0 * v;
    }
    let angle = 2.0 * s.atan2(q.w);
    v * (angle / s)
}

/// Unit quaternion of an axis-angle vector.
pub fn axis_angle_to_quat(aa: Vec3) -> Quat {
    let angle = aa.length();
    if angle < 1e-8 {
        return Quat::from_xyzw(0.5 * aa.x, 0.5 * aa.y, 0.5 * aa.z, 1.0).normalize();
    }
    Quat::from_axis_angle(aa / angle, angle)
}

/// Axis-angle vector of a rotation matrix.
pub fn mat3_to_axis_angle(m: Mat3) -> Vec3 {
    quat_to_axis_angle(Quat::from_mat3(&m).normalize())
}

/// Rotation matrix of an axis-angle vector.
pub fn axis_angle_to_mat3(aa: Vec3) -> Mat3 {
    Mat3::from_quat(axis_angle_to_quat(aa))
}

/// Geodesic angle (radians, in `[0, π]`) between two unit quaternions.
pub fn angle_between(a: Quat, b: Quat) -> f32 {
    // atan2 of the relative rotation's vector and scalar parts: accurate for small angles too,
    // unlike acos of the dot product.
    let r = a.conjugate() * b;
    2.0 * Vec3::new(r.x, r.y, r.z).length().atan2(r.w.abs())
}

/// The smallest rotation taking direction `from` to direction `to` (both non-zero).
pub fn swing_between(from: Vec3, to: Vec3) -> Quat {
    match (from.try_normalize(), to.try_normalize()) {
        (Some(f), Some(t)) => Quat::from_rotation_arc(f, t),
        _ => Quat::IDENTITY,
    }
}

/// Flat batch: quaternions `[x, y, z, w]×n` → 6D `×n`.
pub fn quats_to_rot6d_slice(quats: &[f32], out: &mut [f32]) {
    assert_eq!(
        quats.len() / 4 * 6,
        out.len(),
        "need 6 outputs per quaternion"
    );
    for (q, o) in quats.chunks_exact(4).zip(out.chunks_exact_mut(6)) {
        o.copy_from_slice(&quat_to_rot6d(Quat::from_slice(q)));
    }
}

/// Flat batch: 6D `×n` → quaternions `[x, y, z, w]×n`.
pub fn rot6d_to_quats_slice(r6: &[f32], out: &mut [f32]) {
    assert_eq!(
        r6.len() / 6 * 4,
        out.len(),
        "need 4 outputs per 6D rotation"
    );
    for (r, o) in r6.chunks_exact(6).zip(out.chunks_exact_mut(4)) {
        let r: &[f32; 6] = r.try_into().expect("chunk of 6");
        rot6d_to_quat(r).write_to_slice(o);
    }
}

/// Flat batch: 6D `×n` → row-major 3×3 matrices `×n`.
pub fn rot6d_to_mat3_slice(r6: &[f32], out: &mut [f32]) {
    assert_eq!(
        r6.len() / 6 * 9,
        out.len(),
        "need 9 outputs per 6D rotation"
    );
    for (r, o) in r6.chunks_exact(6).zip(out.chunks_exact_mut(9)) {
        let r: &[f32; 6] = r.try_into().expect("chunk of 6");
        o.copy_from_slice(&rot6d_to_mat3(r).transpose().to_cols_array());
    }
}

/// Flat batch: row-major 3×3 matrices `×n` → 6D `×n`.
pub fn mat3_to_rot6d_slice(m: &[f32], out: &mut [f32]) {
    assert_eq!(m.len() / 9 * 6, out.len(), "need 6 outputs per matrix");
    for (r, o) in m.chunks_exact(9).zip(out.chunks_exact_mut(6)) {
        let rows: &[f32; 9] = r.try_into().expect("chunk of 9");
        o.copy_from_slice(&mat3_to_rot6d(Mat3::from_cols_array(rows).transpose()));
    }
}

/// Flat batch: axis-angle `×n` → 6D `×n`.
pub fn axis_angle_to_rot6d_slice(aa: &[f32], out: &mut [f32]) {
    assert_eq!(aa.len() / 3 * 6, out.len(), "need 6 outputs per axis-angle");
    for (a, o) in aa.chunks_exact(3).zip(out.chunks_exact_mut(6)) {
        o.copy_from_slice(&quat_to_rot6d(axis_angle_to_quat(Vec3::from_slice(a))));
    }
}

/// Flat batch: 6D `×n` → axis-angle `×n`.
pub fn rot6d_to_axis_angle_slice(r6: &[f32], out: &mut [f32]) {
    assert_eq!(
        r6.len() / 6 * 3,
        out.len(),
        "need 3 outputs per 6D rotation"
    );
    for (r, o) in r6.chunks_exact(6).zip(out.chunks_exact_mut(3)) {
        let r: &[f32; 6] = r.try_into().expect("chunk of 6");
        quat_to_axis_angle(rot6d_to_quat(r)).write_to_slice(o);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_quats() -> Vec<Quat> {
        let mut v = vec![Quat::IDENTITY, Quat::from_rotation_x(std::f32::consts::PI)];
        let mut s = 12345u32;
        let mut next = || {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            (s >> 8) as f32 / (1 << 24) as f32 * 2.0 - 1.0
        };
        for _ in 0..200 {
            let q = Quat::from_xyzw(next(), next(), next(), next());
            if q.length() > 0.1 {
                v.push(q.normalize());
            }
        }
        v
    }

    fn same_rotation(a: Quat, b: Quat, tol: f32) -> bool {
        angle_between(a, b) < tol
    }

    #[test]
    fn rot6d_round_trip() {
        for q in sample_quats() {
            let r = quat_to_rot6d(q);
            assert!(same_rotation(rot6d_to_quat(&r), q, 1e-3), "{q:?}");
            let m = Mat3::from_quat(q);
            assert!(rot6d_to_mat3(&mat3_to_rot6d(m)).abs_diff_eq(m, 1e-5));
        }
    }

    #[test]
    fn rot6d_is_first_two_columns() {
        let m = Mat3::from_rotation_z(0.5);
        let r = mat3_to_rot6d(m);
        // column 0 of Rz(θ) = (cos, sin, 0); column 1 = (−sin, cos, 0)
        let (s, c) = 0.5f32.sin_cos();
        let want = [c, s, 0.0, -s, c, 0.0];
        for k in 0..6 {
            assert!((r[k] - want[k]).abs() < 1e-6);
        }
    }

    #[test]
    fn gram_schmidt_orthonormalises_and_degenerate_is_identity() {
        // un-normalised, non-orthogonal columns
        let m = rot6d_to_mat3(&[2.0, 0.0, 0.0, 1.0, 3.0, 0.0]);
        assert!(m.abs_diff_eq(Mat3::IDENTITY, 1e-6));
        assert_eq!(rot6d_to_mat3(&[0.0; 6]), Mat3::IDENTITY);
        assert_eq!(
            rot6d_to_mat3(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]),
            Mat3::IDENTITY
        );
        assert_eq!(
            rot6d_to_mat3(&[f32::NAN, 0.0, 0.0, 0.0, 1.0, 0.0]),
            Mat3::IDENTITY
        );
    }

    #[test]
    fn axis_angle_round_trip() {
        for q in sample_quats() {
            let aa = quat_to_axis_angle(q);
            assert!(aa.length() <= std::f32::consts::PI + 1e-5);
            assert!(same_rotation(axis_angle_to_quat(aa), q, 1e-3));
        }
        let aa = Vec3::new(0.0, 0.0, 1.0);
        let q = axis_angle_to_quat(aa);
        assert!(same_rotation(q, Quat::from_rotation_z(1.0), 1e-6));
        assert!(quat_to_axis_angle(q).abs_diff_eq(aa, 1e-6));
        assert!(quat_to_axis_angle(-q).abs_diff_eq(aa, 1e-6));
        let m = axis_angle_to_mat3(aa);
        assert!(mat3_to_axis_angle(m).abs_diff_eq(aa, 1e-5));
    }

    #[test]
    fn batch_functions_match_single() {
        let qs = sample_quats();
        let flat: Vec<f32> = qs.iter().flat_map(|q| q.to_array()).collect();
        let mut r6 = vec![0.0; qs.len() * 6];
        quats_to_rot6d_slice(&flat, &mut r6);
        let mut back = vec![0.0; qs.len() * 4];
        rot6d_to_quats_slice(&r6, &mut back);
        let mut mats = vec![0.0; qs.len() * 9];
        rot6d_to_mat3_slice(&r6, &mut mats);
        let mut r6b = vec![0.0; qs.len() * 6];
        mat3_to_rot6d_slice(&mats, &mut r6b);
        let mut aa = vec![0.0; qs.len() * 3];
        rot6d_to_axis_angle_slice(&r6, &mut aa);
        let mut r6c = vec![0.0; qs.len() * 6];
        axis_angle_to_rot6d_slice(&aa, &mut r6c);
        for (i, q) in qs.iter().enumerate() {
            assert!(same_rotation(Quat::from_slice(&back[i * 4..]), *q, 1e-3));
            let m = Mat3::from_quat(*q);
            // row-major: element (row 0, col 1) is m.y_axis.x
            assert!((mats[i * 9 + 1] - m.y_axis.x).abs() < 1e-5);
            for k in 0..6 {
                assert!((r6b[i * 6 + k] - r6[i * 6 + k]).abs() < 1e-5);
                assert!((r6c[i * 6 + k] - r6[i * 6 + k]).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn swing_takes_from_to_to() {
        let f = Vec3::new(1.0, 2.0, 0.5);
        let t = Vec3::new(-0.3, 0.1, 2.0);
        let q = swing_between(f, t);
        assert!((q * f.normalize()).abs_diff_eq(t.normalize(), 1e-5));
        assert_eq!(swing_between(Vec3::ZERO, t), Quat::IDENTITY);
    }
}
