//! Adam (Kingma & Ba) with bias correction over a flat parameter slice, preceded by
//! optional global-norm clipping: g <- g * min(1, c / ||g||_2);
//! m <- b1 m + (1-b1) g, v <- b2 v + (1-b2) g^2,
//! theta <- theta - lr * (m / (1-b1^t)) / (sqrt(v / (1-b2^t)) + eps).

/// Adam hyper-parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay (0.9).
    pub beta1: f32,
    /// Second-moment decay (0.999).
    pub beta2: f32,
    /// Denominator epsilon (1e-8).
    pub eps: f32,
    /// Global L2 norm the gradient is clipped to; `None` = no clipping.
    pub max_grad_norm: Option<f32>,
}

impl AdamConfig {
    /// PyTorch defaults with the given learning rate, no clipping.
    pub fn with_lr(lr: f32) -> Self {
        Self { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, max_grad_norm: None }
    }
}

/// Adam state for one parameter vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    /// Hyper-parameters.
    pub config: AdamConfig,
    /// First moments.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
    /// Steps taken.
    pub t: u64,
}

impl Adam {
    /// Fresh state for `n` parameters.
    pub fn new(config: AdamConfig, n: usize) -> Self {
        Self { config, m: vec![0.0; n], v: vec![0.0; n], t: 0 }
    }

    /// One update of `params` with `grads` (clipped in place). Returns the gradient's
    /// global norm before clipping.
    pub fn step(&mut self, params: &mut [f32], grads: &mut [f32]) -> f32 {
        assert_eq!(params.len(), self.m.len(), "adam: params length");
        assert_eq!(grads.len(), self.m.len(), "adam: grads length");
        let norm = grads.iter().map(|g| (*g as f64) * (*g as f64)).sum::<f64>().sqrt() as f32;
        if let Some(c) = self.config.max_grad_norm {
            if norm > c && norm > 0.0 {
                let s = c / norm;
                grads.iter_mut().for_each(|g| *g *= s);
            }
        }
        self.t += 1;
        let AdamConfig { lr, beta1: b1, beta2: b2, eps, .. } = self.config;
        let t = self.t as i32;
        let c1 = 1.0 - (b1 as f64).powi(t);
        let c2 = 1.0 - (b2 as f64).powi(t);
        let step = (lr as f64 / c1) as f32;
        let c2s = c2.sqrt() as f32;
        for (((p, g), m), v) in params.iter_mut().zip(grads.iter()).zip(&mut self.m).zip(&mut self.v) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= step * *m / (v.sqrt() / c2s + eps);
        }
        norm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_by_lr_in_sign_direction() {
        // After one step m_hat = g, v_hat = g^2, so the update is lr * g / (|g| + eps).
        let mut a = Adam::new(AdamConfig::with_lr(0.1), 2);
        let mut p = vec![1.0, -1.0];
        let mut g = vec![3.0, -0.5];
        a.step(&mut p, &mut g);
        assert!((p[0] - 0.9).abs() < 1e-6 && (p[1] + 0.9).abs() < 1e-6, "{p:?}");
    }

    #[test]
    fn clipping_rescales_to_max_norm() {
        let mut cfg = AdamConfig::with_lr(0.1);
        cfg.max_grad_norm = Some(1.0);
        let mut a = Adam::new(cfg, 2);
        let mut p = vec![0.0, 0.0];
        let mut g = vec![3.0, 4.0];
        assert_eq!(a.step(&mut p, &mut g), 5.0);
        assert!((g[0] - 0.6).abs() < 1e-6 && (g[1] - 0.8).abs() < 1e-6);
    }

    #[test]
    fn minimises_a_quadratic() {
        let mut a = Adam::new(AdamConfig::with_lr(0.05), 1);
        let mut p = vec![3.0f32];
        for _ in 0..500 {
            let mut g = vec![2.0 * (p[0] - 1.0)];
            a.step(&mut p, &mut g);
        }
        assert!((p[0] - 1.0).abs() < 1e-2, "{p:?}");
    }
}
