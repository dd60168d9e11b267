//! Flow sampling (paper Sec. 4.1): K candidates a_k ~ U(A^i), then
//! Sample: P(k) = F(o, a_k) / sum_j F(o, a_j) = softmax_k(log F(o, a_k)) (max-subtracted),
//! Greedy: k* = argmax_k log F(o, a_k).

use rand::Rng;

use crate::error::{Error, Result};

/// How an agent picks among its candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Mode {
    /// Draw proportional to the flow (training, diversity).
    Sample,
    /// Largest flow (the paper's "test return").
    Greedy,
}

/// Error unless every `low[d] <= high[d]` and both are finite.
pub fn check_box(low: &[f32], high: &[f32]) -> Result<()> {
    crate::error::check_len("action_high (one per action_low)", low.len(), high.len())?;
    for (index, (&l, &h)) in low.iter().zip(high).enumerate() {
        if !(l.is_finite() && h.is_finite() && l <= h) {
            return Err(Error::BadBox { index, low: l, high: h });
        }
    }
    Ok(())
}

/// log mu(A) = sum_d log(high_d - low_d), the log-volume of the box.
pub fn log_volume(low: &[f32], high: &[f32]) -> f64 {
    low.iter().zip(high).map(|(l, h)| ((*h as f64) - (*l as f64)).ln()).sum()
}

/// Fill `out` (`k x dim`) with points uniform in the box.
pub fn fill_uniform(low: &[f32], high: &[f32], out: &mut [f32], rng: &mut impl Rng) {
    for row in out.chunks_exact_mut(low.len().max(1)) {
        for ((x, l), h) in row.iter_mut().zip(low).zip(high) {
            *x = l + (h - l) * rng.gen::<f32>();
        }
    }
}

/// One action uniform in the box (agents without weights).
pub fn uniform_action(low: &[f32], high: &[f32], rng: &mut impl Rng) -> Result<Vec<f32>> {
    check_box(low, high)?;
    let mut a = vec![0.0; low.len()];
    fill_uniform(low, high, &mut a, rng);
    Ok(a)
}

/// Index chosen from log-weights: softmax draw or argmax. `log_w` must be non-empty.
/// NaN entries are never chosen (a NaN can only come from a broken network).
pub fn choose(log_w: &[f32], mode: Mode, rng: &mut impl Rng) -> usize {
    let mut best = 0;
    let mut max = f32::NEG_INFINITY;
    for (k, &l) in log_w.iter().enumerate() {
        if l > max {
            max = l;
            best = k;
        }
    }
    if mode == Mode::Greedy || !max.is_finite() {
        return best;
    }
    let total: f64 = log_w.iter().map(|&l| weight(l, max)).sum();
    let mut u = rng.gen::<f64>() * total;
    for (k, &l) in log_w.iter().enumerate() {
        u -= weight(l, max);
        if u < 0.0 {
            return k;
        }
    }
    best
}

#[inline]
fn weight(l: f32, max: f32) -> f64 {
    if l.is_nan() {
        0.0
    } else {
        ((l - max) as f64).exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn choose_follows_softmax_and_greedy_takes_argmax() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        // Huge offsets check the max-subtraction: weights 1 : e : e^2 / (1+e+e^2).
        let lw = [1000.0f32, 1001.0, 1002.0];
        let z: f64 = lw.iter().map(|l| ((l - 1002.0) as f64).exp()).sum();
        let mut counts = [0usize; 3];
        let draws = 100_000;
        for _ in 0..draws {
            counts[choose(&lw, Mode::Sample, &mut rng)] += 1;
        }
        for k in 0..3 {
            let p = ((lw[k] - 1002.0) as f64).exp() / z;
            let f = counts[k] as f64 / draws as f64;
            assert!((f - p).abs() < 4.0 * (p * (1.0 - p) / draws as f64).sqrt() + 1e-3, "{k}: {f} vs {p}");
        }
        assert_eq!(choose(&lw, Mode::Greedy, &mut rng), 2);
        assert_eq!(choose(&[f32::NAN, 0.0, f32::NEG_INFINITY], Mode::Sample, &mut rng), 1);
    }

    #[test]
    fn uniform_stays_in_box_and_bad_boxes_fail() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..1000 {
            let a = uniform_action(&[-1.0, 2.0], &[1.0, 3.0], &mut rng).unwrap();
            assert!((-1.0..=1.0).contains(&a[0]) && (2.0..=3.0).contains(&a[1]));
        }
        assert!(uniform_action(&[1.0], &[0.0], &mut rng).is_err());
        assert!(uniform_action(&[0.0], &[f32::INFINITY], &mut rng).is_err());
        assert!(uniform_action(&[0.0], &[1.0, 2.0], &mut rng).is_err());
    }
}
