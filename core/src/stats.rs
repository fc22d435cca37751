//! Chi-square quantiles for gating and consistency bounds.

use statrs::distribution::{ChiSquared, ContinuousCDF};

/// The `p` quantile of the chi-square distribution with `dof` degrees of freedom.
pub fn chi2_quantile(p: f64, dof: usize) -> f64 {
    ChiSquared::new(dof as f64).expect("dof > 0").inverse_cdf(p)
}

/// Two-sided `1 - alpha` bounds of the average of `runs` independent chi-square(`dof`)
/// variables (the run-averaged NEES or NIS): `chi2(nN)` quantiles divided by `N`.
pub fn averaged_chi2_bounds(dof: usize, runs: usize, alpha: f64) -> (f64, f64) {
    let k = dof * runs;
    (
        chi2_quantile(alpha / 2.0, k) / runs as f64,
        chi2_quantile(1.0 - alpha / 2.0, k) / runs as f64,
    )
}

/// The median of `v` (sorted in place; NaN last, by `total_cmp`); `v` must not be empty.
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if !n.is_multiple_of(2) {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_quantiles() {
        // Tabulated: chi2(0.95, 1) = 3.841, chi2(0.99, 3) = 11.345, chi2(0.9999, 2) = 18.421.
        assert!((chi2_quantile(0.95, 1) - 3.841_459).abs() < 1e-5);
        assert!((chi2_quantile(0.99, 3) - 11.344_867).abs() < 1e-5);
        assert!((chi2_quantile(0.9999, 2) - 18.420_681).abs() < 1e-5);
        // 30 runs of a 3-dof NEES: chi2(90) quantiles 65.647 and 118.136, divided by 30.
        let (lo, hi) = averaged_chi2_bounds(3, 30, 0.05);
        assert!((lo - 65.6466 / 30.0).abs() < 1e-3, "{lo}");
        assert!((hi - 118.1359 / 30.0).abs() < 1e-3, "{hi}");
    }
}
