//! A body pose packed for the network: what a multiplayer game replicates per avatar and frame.
//!
//! [`PackedPose`] holds the pelvis position as three `f32` (12 bytes) and the 22 local joint
//! rotations (joint 0 global) as *smallest-three* quaternions: the component of largest
//! magnitude is dropped (its sign made positive, since `q` and `−q` are the same rotation) and
//! the other three, each within ±1/√2, are stored as 15-bit integers beside the 2-bit index of
//! the dropped one — 47 bits in 6 bytes per joint. **144 bytes per frame** in all
//! ([`PackedPose::BYTES`]); at 60 Hz that is 8.6 kB/s per avatar before any compression or delta
//! coding. The quantisation step is √2 / 32,767 ≈ 4.3·10⁻⁵ per component, so a joint comes back
//! within 1.5·10⁻⁴ rad (0.009°) of what was packed (the tested bound; measured worst 1.40·10⁻⁴
//! rad over 100,000 random rotations); the pelvis is exact.
//!
//! Non-finite rotations pack as the identity and non-finite positions as zero, so a receiver
//! never sees NaN; any 144 bytes unpack to finite, unit quaternions (bytes from the network are
//! untrusted).

use crate::skeleton::NUM_JOINTS;
use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

/// Largest magnitude of the three stored components: 1/√2.
const RANGE: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// Largest stored integer (15 bits, signed).
const STEPS: f32 = 16_383.0;

/// A body pose in [`PackedPose::BYTES`] bytes (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PackedPose {
    /// Pelvis position (world, metres).
    pub pelvis: [f32; 3],
    /// Per joint: three 15-bit components and the 2-bit index of the dropped one, little endian.
    pub joints: [[u8; 6]; NUM_JOINTS],
}

/// Why bytes are not a packed pose.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PackedPoseError {
    /// How many bytes were given.
    pub len: usize,
}

impl std::fmt::Display for PackedPoseError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "a packed pose is {} bytes, got {}",
            PackedPose::BYTES,
            self.len
        )
    }
}

impl std::error::Error for PackedPoseError {}

fn pack_quat(q: Quat) -> [u8; 6] {
    // scaled by its largest component first, so huge (1e30) quaternions do not overflow
    let m = q.to_array().iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let q = if q.is_finite() && m > 1e-30 {
        normalized_or_identity(q / m)
    } else {
        Quat::IDENTITY
    };
    let c = q.to_array();
    let mut big = 0;
    for i in 1..4 {
        if c[i].abs() > c[big].abs() {
            big = i;
        }
    }
    let sign = if c[big] < 0.0 { -1.0 } else { 1.0 };
    let mut bits: u64 = big as u64;
    let mut shift = 2;
    for (i, v) in c.iter().enumerate() {
        if i == big {
            continue;
        }
        let n = ((v * sign / RANGE).clamp(-1.0, 1.0) * STEPS).round() as i32;
        bits |= ((n as u64) & 0x7FFF) << shift;
        shift += 15;
    }
    let b = bits.to_le_bytes();
    [b[0], b[1], b[2], b[3], b[4], b[5]]
}

fn unpack_quat(b: [u8; 6]) -> Quat {
    let mut a = [0u8; 8];
    a[..6].copy_from_slice(&b);
    let bits = u64::from_le_bytes(a);
    let big = (bits & 3) as usize;
    let mut c = [0.0f32; 4];
    let mut shift = 2;
    let mut sum = 0.0;
    for (i, v) in c.iter_mut().enumerate() {
        if i == big {
            continue;
        }
        let raw = ((bits >> shift) & 0x7FFF) as i32;
        let n = if raw >= 0x4000 { raw - 0x8000 } else { raw }; // sign-extend 15 bits
        *v = n as f32 / STEPS * RANGE;
        sum += *v * *v;
        shift += 15;
    }
    c[big] = (1.0 - sum).max(0.0).sqrt();
    let q = Quat::from_array(c);
    // arbitrary bytes can leave |q| ≠ 1 (the three stored components over 1 in sum)
    normalized_or_identity(q)
}

/// `q / |q|`, or the identity when that is not finite.
fn normalized_or_identity(q: Quat) -> Quat {
    let l = q.length();
    if l.is_finite() && l > 1e-6 {
        q / l
    } else {
        Quat::IDENTITY
    }
}

impl PackedPose {
    /// Size of [`Self::to_bytes`].
    pub const BYTES: usize = 12 + 6 * NUM_JOINTS;

    /// Packs local rotations (joint 0 global) and the pelvis position.
    pub fn pack(local_rotations: &[Quat; NUM_JOINTS], pelvis: Vec3) -> Self {
        let pelvis = if pelvis.is_finite() {
            pelvis
        } else {
            Vec3::ZERO
        };
        Self {
            pelvis: pelvis.to_array(),
            joints: local_rotations.map(pack_quat),
        }
    }

    /// The rotations (unit, finite) and pelvis position back.
    pub fn unpack(&self) -> ([Quat; NUM_JOINTS], Vec3) {
        let p = Vec3::from_array(self.pelvis);
        (
            self.joints.map(unpack_quat),
            if p.is_finite() { p } else { Vec3::ZERO },
        )
    }

    /// The wire form: the pelvis as three little-endian `f32`, then the joints.
    pub fn to_bytes(&self) -> [u8; Self::BYTES] {
        let mut out = [0u8; Self::BYTES];
        for (k, v) in self.pelvis.iter().enumerate() {
            out[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
        for (j, b) in self.joints.iter().enumerate() {
            out[12 + 6 * j..18 + 6 * j].copy_from_slice(b);
        }
        out
    }

    /// Reads [`Self::to_bytes`]; any bytes of the right length are a pose.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, PackedPoseError> {
        if bytes.len() != Self::BYTES {
            return Err(PackedPoseError { len: bytes.len() });
        }
        let mut pelvis = [0.0f32; 3];
        for (k, v) in pelvis.iter_mut().enumerate() {
            *v = f32::from_le_bytes(bytes[4 * k..4 * k + 4].try_into().expect("4 bytes"));
        }
        let mut joints = [[0u8; 6]; NUM_JOINTS];
        for (j, b) in joints.iter_mut().enumerate() {
            b.copy_from_slice(&bytes[12 + 6 * j..18 + 6 * j]);
        }
        Ok(Self { pelvis, joints })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use sage_testkit::Rng;

    /// Uniform in [−1, 1).
    fn signed(rng: &mut Rng) -> f32 {
        (rng.unit() * 2.0 - 1.0) as f32
    }

    fn angle(a: Quat, b: Quat) -> f32 {
        // robust for tiny angles (acos of the dot is not)
        let d = (a.conjugate() * b).normalize();
        2.0 * d.xyz().length().atan2(d.w.abs())
    }

    #[test]
    fn round_trip_error_is_within_the_stated_bound() {
        let mut rng = Rng::new(7);
        let mut worst = 0.0f32;
        let mut special = vec![
            Quat::IDENTITY,
            -Quat::IDENTITY,
            Quat::from_xyzw(0.5, 0.5, 0.5, 0.5),
            Quat::from_xyzw(-0.5, 0.5, -0.5, 0.5),
            Quat::from_xyzw(RANGE, 0.0, 0.0, RANGE), // a tie for the largest component
            Quat::from_xyzw(0.0, -RANGE, RANGE, 0.0),
            Quat::from_rotation_y(std::f32::consts::PI),
        ];
        for _ in 0..100_000 {
            special.push(
                Quat::from_xyzw(
                    signed(&mut rng),
                    signed(&mut rng),
                    signed(&mut rng),
                    signed(&mut rng),
                )
                .normalize(),
            );
        }
        for chunk in special.chunks(NUM_JOINTS) {
            let mut q = [Quat::IDENTITY; NUM_JOINTS];
            q[..chunk.len()].copy_from_slice(chunk);
            let pelvis = Vec3::new(123.456, -0.001, 7.0);
            let packed = PackedPose::pack(&q, pelvis);
            let back = PackedPose::from_bytes(&packed.to_bytes()).unwrap();
            assert_eq!(back, packed);
            let (r, p) = back.unpack();
            assert_eq!(p, pelvis);
            for j in 0..NUM_JOINTS {
                assert!((r[j].length() - 1.0).abs() < 1e-6);
                worst = worst.max(angle(q[j], r[j]));
            }
        }
        println!("worst round-trip error {worst:e} rad");
        assert!(worst < 1.5e-4, "{worst} rad");
        assert!(worst > 0.0, "quantised, so not exact");
    }

    #[test]
    fn size_is_144_bytes_and_serde_keeps_it() {
        assert_eq!(PackedPose::BYTES, 144);
        let p = PackedPose::pack(&[Quat::from_rotation_x(0.3); NUM_JOINTS], Vec3::ONE);
        let json = serde_json::to_string(&p).unwrap();
        let back: PackedPose = serde_json::from_str(&json).unwrap();
        assert_eq!(back, p);
        assert_eq!(
            PackedPose::from_bytes(&[0u8; 10]),
            Err(PackedPoseError { len: 10 })
        );
    }

    #[test]
    fn bad_input_never_gives_nan() {
        let mut q = [Quat::IDENTITY; NUM_JOINTS];
        q[0] = Quat::from_xyzw(f32::NAN, 0.0, 0.0, 1.0);
        q[1] = Quat::from_xyzw(0.0, 0.0, 0.0, 0.0);
        q[2] = Quat::from_xyzw(1e30, 1e30, 0.0, 0.0);
        let (r, p) = PackedPose::pack(&q, Vec3::splat(f32::INFINITY)).unpack();
        assert_eq!(p, Vec3::ZERO);
        assert_eq!(r[0], Quat::IDENTITY);
        assert_eq!(r[1], Quat::IDENTITY);
        assert!(angle(r[2], Quat::from_xyzw(RANGE, RANGE, 0.0, 0.0)) < 1.5e-4);
        // any bytes at all: finite unit rotations
        let mut rng = Rng::new(3);
        for _ in 0..10_000 {
            let bytes: Vec<u8> = (0..PackedPose::BYTES)
                .map(|_| rng.next_u64() as u8)
                .collect();
            let (r, _) = PackedPose::from_bytes(&bytes).unwrap().unpack();
            for q in r {
                assert!(q.is_finite() && (q.length() - 1.0).abs() < 1e-5, "{q}");
            }
        }
    }
}
