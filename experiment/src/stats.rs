//! Mean and standard deviation over seeds, and the 95 % Student-t interval of a mean.
//!
//! The std is the population one (divide by n, numpy's default `np.std`), which is what
//! PyMARL-style result scripts report; with 3 seeds the sample std (n - 1) is 1.22 x larger.

/// Mean and population standard deviation of the finite values of `v`; `None` when none is finite.
pub fn mean_std(v: &[f64]) -> Option<(f64, f64)> {
    let x: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if x.is_empty() {
        return None;
    }
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|a| (a - mean) * (a - mean)).sum::<f64>() / n;
    Some((mean, var.sqrt()))
}

/// Two-sided 95 % quantiles of Student's t with 1..=30 degrees of freedom (t_{0.975, df}).
const T975: [f64; 30] = [
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074,
    2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
];

/// Mean of the finite values of `v` and the half-width of its 95 % Student-t interval over
/// them (sample std, n - 1 degrees of freedom; 1.96 beyond 30); `None` with fewer than 2.
pub fn t_interval(v: &[f64]) -> Option<(f64, f64)> {
    let x: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if x.len() < 2 {
        return None;
    }
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let sample_var = x.iter().map(|a| (a - mean) * (a - mean)).sum::<f64>() / (n - 1.0);
    let t = T975.get(x.len() - 2).copied().unwrap_or(1.96);
    Some((mean, t * (sample_var / n).sqrt()))
}

#[cfg(test)]
mod tests {
    use super::{mean_std, t_interval};

    #[test]
    fn t_intervals_of_small_samples() {
        // 1, 2, 3: sample std 1, standard error 1/sqrt(3), t(2 df) = 4.303 -> 2.484.
        let (m, h) = t_interval(&[1.0, 2.0, 3.0]).unwrap();
        assert!((m - 2.0).abs() < 1e-12);
        assert!((h - 4.303 / 3f64.sqrt()).abs() < 1e-9, "{h}");
        // Five seeds 0, 1, 2, 3, 4: std sqrt(2.5), t(4 df) = 2.776 -> 1.963.
        let (_, h) = t_interval(&[0.0, 1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!((h - 2.776 * (2.5f64 / 5.0).sqrt()).abs() < 1e-9, "{h}");
        // One finite value has no interval; NaN is left out.
        assert_eq!(t_interval(&[1.0, f64::NAN]), None);
        // 40 values: the normal quantile.
        let v: Vec<f64> = (0..40).map(f64::from).collect();
        let (_, h) = t_interval(&v).unwrap();
        let sd = (v.iter().map(|x| (x - 19.5) * (x - 19.5)).sum::<f64>() / 39.0).sqrt();
        assert!((h - 1.96 * sd / 40f64.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn mean_and_population_std() {
        // 1, 2, 3: mean 2, squared deviations 1 + 0 + 1 = 2, / 3 -> std sqrt(2/3) = 0.8165.
        let (m, s) = mean_std(&[1.0, 2.0, 3.0]).unwrap();
        assert!((m - 2.0).abs() < 1e-12);
        assert!((s - (2.0f64 / 3.0).sqrt()).abs() < 1e-12);
        // One value: std 0; NaN (a run not evaluated) is left out, not averaged as 0.
        assert_eq!(mean_std(&[5.0, f64::NAN]), Some((5.0, 0.0)));
        assert_eq!(mean_std(&[f64::NAN]), None);
        assert_eq!(mean_std(&[]), None);
    }
}
