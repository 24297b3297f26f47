//! Differentiable pieces for the losses: 6D → rotation matrices (Gram–Schmidt) and forward
//! kinematics on the SMPL mean skeleton, as candle ops.

use candle_core::{D, Device, Result, Tensor};
use sage_body::skeleton::PARENTS;
use sage_body::{NUM_JOINTS, Skeleton};

/// Rotation matrices `(…, 3, 3)` (columns b1, b2, b3) from 6D `(…, 6)`.
pub fn rot6d_to_matrix(x: &Tensor) -> Result<Tensor> {
    let last = x.rank() - 1;
    let a1 = x.narrow(last, 0, 3)?;
    let a2 = x.narrow(last, 3, 3)?;
    let norm = |v: &Tensor| -> Result<Tensor> {
        v.broadcast_div(&(v.sqr()?.sum_keepdim(D::Minus1)? + 1e-12)?.sqrt()?)
    };
    let b1 = norm(&a1)?;
    let dot = (&b1 * &a2)?.sum_keepdim(D::Minus1)?;
    let b2 = norm(&(a2 - b1.broadcast_mul(&dot)?)?)?;
    let c = |v: &Tensor, i: usize| v.narrow(last, i, 1);
    let b3 = Tensor::cat(
        &[
            ((c(&b1, 1)? * c(&b2, 2)?)? - (c(&b1, 2)? * c(&b2, 1)?)?)?,
            ((c(&b1, 2)? * c(&b2, 0)?)? - (c(&b1, 0)? * c(&b2, 2)?)?)?,
            ((c(&b1, 0)? * c(&b2, 1)?)? - (c(&b1, 1)? * c(&b2, 0)?)?)?,
        ],
        last,
    )?;
    // columns → (…, 3 rows, 3 cols)
    Tensor::stack(&[b1, b2, b3], last + 1)
}

/// Joint positions `(B, 22, 3)` relative to the root (at the origin) from local 6D `(B, 22, 6)`.
pub fn fk_positions(rot6d: &Tensor, skeleton: &Skeleton) -> Result<Tensor> {
    let (b, _, _) = rot6d.dims3()?;
    let dev = rot6d.device();
    let r = rot6d_to_matrix(rot6d)?; // (B, 22, 3, 3)
    let offsets: Vec<f32> = skeleton.offsets.iter().flat_map(|o| o.to_array()).collect();
    let off = Tensor::from_vec(offsets, (NUM_JOINTS, 3, 1), dev)?;
    let mut g: Vec<Tensor> = Vec::with_capacity(NUM_JOINTS);
    let mut p: Vec<Tensor> = Vec::with_capacity(NUM_JOINTS);
    for j in 0..NUM_JOINTS {
        let rj = r.narrow(1, j, 1)?.squeeze(1)?; // (B, 3, 3)
        match PARENTS[j] {
            None => {
                g.push(rj);
                p.push(Tensor::zeros((b, 3, 1), candle_core::DType::F32, dev)?);
            }
            Some(pa) => {
                let o = off.narrow(0, j, 1)?.broadcast_as((b, 3, 1))?.contiguous()?;
                let pj = (&p[pa] + g[pa].matmul(&o)?)?;
                g.push(g[pa].matmul(&rj)?);
                p.push(pj);
            }
        }
    }
    Tensor::stack(&p, 1)?.squeeze(3)
}

/// The identity rotation in 6D, `(1, 6)`.
pub fn identity6d(dev: &Device) -> Result<Tensor> {
    Tensor::new(&[[1f32, 0., 0., 0., 1., 0.]], dev)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Quat, Vec3};

    #[test]
    fn matches_sage_body_fk() {
        let s = Skeleton::smpl_mean();
        let mut local = [Quat::IDENTITY; NUM_JOINTS];
        for (j, q) in local.iter_mut().enumerate() {
            *q = Quat::from_euler(glam::EulerRot::XYZ, 0.1 * j as f32, 0.3, -0.2 * j as f32);
        }
        let want = sage_body::forward_kinematics(&s, &local, Vec3::ZERO);
        let v: Vec<f32> = local
            .iter()
            .flat_map(|q| sage_body::rotation::quat_to_rot6d(*q))
            .collect();
        let t = Tensor::from_vec(v, (1, NUM_JOINTS, 6), &Device::Cpu).unwrap();
        let p: Vec<Vec<f32>> = fk_positions(&t, &s)
            .unwrap()
            .squeeze(0)
            .unwrap()
            .to_vec2()
            .unwrap();
        for j in 0..NUM_JOINTS {
            assert!(
                Vec3::from_slice(&p[j]).distance(want.positions[j]) < 1e-5,
                "{j}"
            );
        }
        // matrix columns are the 6D columns
        let m: Vec<Vec<f32>> = rot6d_to_matrix(&t.narrow(1, 3, 1).unwrap().squeeze(1).unwrap())
            .unwrap()
            .squeeze(0)
            .unwrap()
            .to_vec2()
            .unwrap();
        let g = glam::Mat3::from_quat(local[3]);
        assert!((m[0][1] - g.y_axis.x).abs() < 1e-5 && (m[2][0] - g.x_axis.z).abs() < 1e-5);
    }
}
