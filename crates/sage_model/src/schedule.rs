//! The noise schedule and the DDIM sampler, as `diffusers.DDIMScheduler` with SAGE's settings:
//! `squaredcos_cap_v2` betas over 1000 training steps, x0-prediction, `set_alpha_to_one = false`,
//! `steps_offset = 0`, "leading" timestep spacing, eta 0, no clipping.

/// Cumulative products `ᾱ_t` of the cosine schedule.
#[derive(Clone, Debug, PartialEq)]
pub struct Schedule {
    /// `ᾱ_t`, `t = 0..train_steps`.
    pub alphas_cumprod: Vec<f64>,
    /// The DDIM timesteps, descending (e.g. `[800, 600, 400, 200, 0]`).
    pub timesteps: Vec<usize>,
}

fn alpha_bar(t: f64) -> f64 {
    ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
        .cos()
        .powi(2)
}

impl Schedule {
    /// The schedule for `train_steps` and `ddim_steps`.
    pub fn new(train_steps: usize, ddim_steps: usize) -> Self {
        let n = train_steps as f64;
        let mut ac = Vec::with_capacity(train_steps);
        let mut prod = 1.0;
        for i in 0..train_steps {
            let beta = (1.0 - alpha_bar((i + 1) as f64 / n) / alpha_bar(i as f64 / n)).min(0.999);
            prod *= 1.0 - beta;
            ac.push(prod);
        }
        let ratio = train_steps / ddim_steps;
        let timesteps = (0..ddim_steps).rev().map(|i| i * ratio).collect();
        Self {
            alphas_cumprod: ac,
            timesteps,
        }
    }

    /// `ᾱ` of the step before `t` in the DDIM sequence (`ᾱ_0` past the end, since
    /// `set_alpha_to_one` is false).
    pub fn alpha_prev(&self, step: usize) -> f64 {
        match self.timesteps.get(step + 1) {
            Some(&p) => self.alphas_cumprod[p],
            None => self.alphas_cumprod[0],
        }
    }

    /// Coefficients `(a, b)` of one DDIM step with x0-prediction and eta 0:
    /// `x_prev = a · x0 + b · x_t`, where `eps = (x_t − √ᾱ_t x0) / √(1 − ᾱ_t)` and
    /// `x_prev = √ᾱ_prev x0 + √(1 − ᾱ_prev) eps`.
    pub fn ddim_coefficients(&self, step: usize) -> (f64, f64) {
        let at = self.alphas_cumprod[self.timesteps[step]];
        let ap = self.alpha_prev(step);
        let b = ((1.0 - ap) / (1.0 - at)).sqrt();
        let a = ap.sqrt() - b * at.sqrt();
        (a, b)
    }

    /// Coefficients `(√ᾱ_t, √(1 − ᾱ_t))` of `add_noise` at training timestep `t`.
    pub fn noise_coefficients(&self, t: usize) -> (f64, f64) {
        let a = self.alphas_cumprod[t];
        (a.sqrt(), (1.0 - a).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leading_timesteps() {
        assert_eq!(
            Schedule::new(1000, 5).timesteps,
            vec![800, 600, 400, 200, 0]
        );
        assert_eq!(Schedule::new(1000, 3).timesteps, vec![666, 333, 0]);
        assert_eq!(Schedule::new(1000, 1).timesteps, vec![0]);
    }

    #[test]
    fn cosine_schedule_by_hand() {
        let s = Schedule::new(1000, 5);
        // ᾱ_0 = 1 − β_0, β_0 = 1 − ᾱ(1/1000)/ᾱ(0)
        let f = |t: f64| {
            ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
                .cos()
                .powi(2)
        };
        assert!((s.alphas_cumprod[0] - f(0.001) / f(0.0)).abs() < 1e-12);
        // the product telescopes while no β is clipped: ᾱ_t = ᾱ((t+1)/T) / ᾱ(0)
        assert!((s.alphas_cumprod[500] - f(0.501) / f(0.0)).abs() < 1e-9);
        assert!((s.alphas_cumprod[800] - f(0.801) / f(0.0)).abs() < 1e-9);
        // by hand: cos²(0.809/1.008 · π/2) / cos²(0.008/1.008 · π/2) = 0.09314 / 0.99984 ≈ 0.0931
        assert!(
            (s.alphas_cumprod[800] - 0.0931).abs() < 2e-4,
            "{}",
            s.alphas_cumprod[800]
        );
        assert!(s.alphas_cumprod[0] > 0.9999);
        // monotone decreasing
        assert!(s.alphas_cumprod.windows(2).all(|w| w[1] < w[0]));
    }

    #[test]
    fn ddim_step_arithmetic() {
        let s = Schedule::new(1000, 5);
        // step 0: t = 800 → prev 600
        let (at, ap) = (s.alphas_cumprod[800], s.alphas_cumprod[600]);
        let (a, b) = s.ddim_coefficients(0);
        let (x0, xt) = (0.7f64, -1.3f64);
        let eps = (xt - at.sqrt() * x0) / (1.0 - at).sqrt();
        let want = ap.sqrt() * x0 + (1.0 - ap).sqrt() * eps;
        assert!((a * x0 + b * xt - want).abs() < 1e-12);
        // last step: t = 0 → ᾱ_prev = ᾱ_0 (set_alpha_to_one = false): a tiny re-noising
        let (a, b) = s.ddim_coefficients(4);
        assert!((b - 1.0).abs() < 1e-12 && a.abs() < 1e-12, "({a}, {b})");
        // noise coefficients square-sum to one
        let (c0, c1) = s.noise_coefficients(321);
        assert!((c0 * c0 + c1 * c1 - 1.0).abs() < 1e-12);
    }
}
