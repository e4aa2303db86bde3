//! What a published scalar sigma means. A 3-D error (the tumour's, the corneal centre's) or
//! a 2-D one (the axis's) has a covariance, but the gate compares one distance with one
//! tolerance. The scalar σ published for it is half the radius that holds the error with
//! the probability of ±2σ in one dimension (95.45 %): `‖e‖ ≤ 2σ` is the same promise for a
//! distance as for a single coordinate, whatever the covariance's shape. √trace, the RMS
//! distance, would promise 95 % for an elongated ellipsoid but 99.3 % for a round one.

use nalgebra::Matrix3;

/// Probability of |z| ≤ 2 for a standard normal z.
pub const TWO_SIGMA: f64 = 0.954_499_7;

/// The σ of the distance ‖e‖ for e ~ N(0, cov): P(‖e‖ ≤ 2σ) = 95.45 %.
///
/// ‖e‖² is a weighted sum of χ²₁ variables (weights: the eigenvalues λ); it is matched in
/// mean and variance by a·χ²_ν with a = Σλ²/Σλ and ν = (Σλ)²/Σλ² (Satterthwaite), whose
/// quantile comes from the Wilson–Hilferty cube, corrected to the exact quantiles at 1, 2
/// and 3 degrees of freedom (4.000, 6.180, 8.025) to 0.05 %.
pub fn radial_sigma(cov: &Matrix3<f64>) -> f64 {
    let sym = (cov + cov.transpose()) / 2.0;
    let sum = sym.trace();
    // Σλ² of a symmetric matrix is its squared Frobenius norm.
    let sum_sq = sym.norm_squared();
    if !(sum > 0.0 && sum_sq > 0.0) {
        return 0.0;
    }
    let scale = sum_sq / sum;
    let dof = sum * sum / sum_sq;
    (scale * chi_squared_two_sigma(dof)).sqrt() / 2.0
}

/// The 95.45 % quantile of χ²_ν, ν in [1, 3].
fn chi_squared_two_sigma(dof: f64) -> f64 {
    // z of the one-sided 95.45 % point of the standard normal.
    const Z: f64 = 1.690_6;
    let h = 2.0 / (9.0 * dof);
    let cube = (1.0 - h + Z * h.sqrt()).powi(3);
    dof * cube * (1.0 + 0.0243 / dof.powf(1.5))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig::noise::Rng;

    #[test]
    fn exact_for_one_two_and_three_equal_axes() {
        for (dof, exact) in [(1, 4.0), (2, 6.180), (3, 8.025)] {
            let mut cov = Matrix3::zeros();
            for k in 0..dof {
                cov[(k, k)] = 0.25;
            }
            let expected = (0.25f64 * exact).sqrt() / 2.0;
            let got = radial_sigma(&cov);
            assert!(
                (got / expected - 1.0).abs() < 5e-4,
                "{dof}: {got} vs {expected}"
            );
        }
    }

    #[test]
    fn holds_two_sigma_of_an_elongated_tilted_error() {
        // Axes of sigma 3, 1 and 0.3, turned off the coordinate axes.
        let turn = nalgebra::Rotation3::from_euler_angles(0.4, -0.7, 1.1);
        let axes = Matrix3::from_diagonal(&nalgebra::Vector3::new(9.0, 1.0, 0.09));
        let cov = turn.matrix() * axes * turn.matrix().transpose();
        let root = cov.cholesky().unwrap().l();
        let sigma = radial_sigma(&cov);
        let mut rng = Rng::new(7);
        let n = 200_000;
        let inside = (0..n)
            .filter(|_| {
                let z = nalgebra::Vector3::new(rng.normal(), rng.normal(), rng.normal());
                (root * z).norm() <= 2.0 * sigma
            })
            .count();
        let share = inside as f64 / n as f64;
        // The moment match is an approximation between the exact equal-axes cases.
        assert!((share - TWO_SIGMA).abs() < 0.004, "{share}");
    }

    #[test]
    fn no_error_no_sigma() {
        assert_eq!(radial_sigma(&Matrix3::zeros()), 0.0);
    }
}
