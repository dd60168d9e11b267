//! Test helpers: central finite differences and a tolerance for f32 networks.

/// (f(x + h e_k) - f(x - h e_k)) / 2h.
pub(crate) fn central_diff(f: &dyn Fn(&[f64]) -> f64, x: &[f64], k: usize, h: f64) -> f64 {
    let mut xp = x.to_vec();
    xp[k] += h;
    let lp = f(&xp);
    xp[k] -= 2.0 * h;
    let lm = f(&xp);
    (lp - lm) / (2.0 * h)
}

/// Panics unless the analytic gradient `g` matches the finite difference `fd` (the forward is
/// f32: about 1e-4 of rounding in `fd` at h = 1e-3, far below a wrong factor or sign).
pub(crate) fn close(g: f32, fd: f64, what: &str) {
    let g = f64::from(g);
    assert!((g - fd).abs() <= 2e-3 + 1e-2 * fd.abs(), "{what}: analytic {g} vs finite difference {fd}");
}
