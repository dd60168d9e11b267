//! Mean and standard deviation over seeds.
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

#[cfg(test)]
mod tests {
    use super::mean_std;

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
