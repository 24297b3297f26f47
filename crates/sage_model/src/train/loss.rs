//! Loss functions (all with a backward pass in candle).

use candle_core::{D, Result, Tensor};

/// PyTorch's `smooth_l1_loss` (β = 1), mean over all elements.
pub fn smooth_l1(pred: &Tensor, target: &Tensor) -> Result<Tensor> {
    let d = (pred - target)?.abs()?;
    let q = d.clamp(0f32, 1f32)?;
    ((q.sqr()? * 0.5)? + (d - q)?)?.mean_all()
}

/// Mean over rows of the L2 norm along the last dimension.
pub fn mean_l2(pred: &Tensor, target: &Tensor) -> Result<Tensor> {
    ((pred - target)?.sqr()?.sum(D::Minus1)? + 1e-12)?
        .sqrt()?
        .mean_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn smooth_l1_by_hand() {
        let p = Tensor::new(&[0.5f32, 3.0, -0.2], &Device::Cpu).unwrap();
        let t = Tensor::new(&[0.0f32, 0.0, 0.0], &Device::Cpu).unwrap();
        // 0.5·0.25 = 0.125 ; 3 − 0.5 = 2.5 ; 0.5·0.04 = 0.02 → mean 0.8817
        let v = smooth_l1(&p, &t).unwrap().to_scalar::<f32>().unwrap();
        assert!((v - (0.125 + 2.5 + 0.02) / 3.0).abs() < 1e-6);
        let a = Tensor::new(&[[3.0f32, 4.0], [0.0, 0.0]], &Device::Cpu).unwrap();
        let z = a.zeros_like().unwrap();
        assert!((mean_l2(&a, &z).unwrap().to_scalar::<f32>().unwrap() - 2.5).abs() < 1e-5);
    }
}
