//! Rotations: Log/Exp through the quaternion (finite at the identity), SLERP
//! (the seed's Eq. 6-1), and the weighted mean of noisy rotations.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Exp: rotation vector → rotation matrix.
pub fn exp(phi: &Vector3<f64>) -> Matrix3<f64> {
    *Rotation3::from_scaled_axis(*phi).matrix()
}

/// Log: rotation matrix → rotation vector (angle in [0, π]). Through the unit
/// quaternion, which stays finite (and exact to first order) at the identity.
pub fn log(r: &Matrix3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_matrix(r);
    let (w, v) = (q.w, q.imag());
    let (w, v) = if w < 0.0 { (-w, -v) } else { (w, v) };
    let s = v.norm();
    if s < 1e-12 {
        return v * 2.0;
    }
    v * (2.0 * s.atan2(w) / s)
}

/// SLERP between two rotations: `u` = 0 gives `a`, 1 gives `b` (Eq. 6-1, the
/// shorter arc).
pub fn slerp(a: &Matrix3<f64>, b: &Matrix3<f64>, u: f64) -> Matrix3<f64> {
    a * exp(&(log(&(a.transpose() * b)) * u))
}

/// A weighted mean of rotations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotationMean {
    pub r: Matrix3<f64>,
    /// `(Σ Wₖ)⁻¹` in the right tangent space of `r` (`R = r·Exp(ε)`) [rad²].
    pub cov: Matrix3<f64>,
    pub iterations: usize,
}

/// The rotation R̂ minimising Σₖ Log(R̂ᵀRₖ)ᵀ Wₖ Log(R̂ᵀRₖ), `Wₖ = covₖ⁻¹` with each
/// `covₖ` in the right tangent space of its Rₖ, by Gauss–Newton on the rotation
/// vector (the residual's Jacobian is −I to first order in the residual, which
/// is what the mrad scatter of the calibration allows). `None` when empty or a
/// covariance is singular.
pub fn weighted_mean(obs: &[(Matrix3<f64>, Matrix3<f64>)]) -> Option<RotationMean> {
    let first = obs.first()?;
    let w: Vec<Matrix3<f64>> = obs
        .iter()
        .map(|(_, c)| c.try_inverse())
        .collect::<Option<_>>()?;
    let info: Matrix3<f64> = w.iter().sum();
    let cov = info.try_inverse()?;
    let mut r = first.0;
    let mut iterations = 0;
    for _ in 0..50 {
        iterations += 1;
        let g: Vector3<f64> = obs
            .iter()
            .zip(&w)
            .map(|((rk, _), wk)| wk * log(&(r.transpose() * rk)))
            .sum();
        let delta = cov * g;
        r *= exp(&delta);
        if delta.norm() < 1e-13 {
            break;
        }
    }
    Some(RotationMean { r, cov, iterations })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn log_exp_round_trip_and_identity() {
        assert_eq!(log(&Matrix3::identity()), Vector3::zeros());
        for phi in [
            Vector3::new(1e-9, -2e-9, 0.0),
            Vector3::new(0.3, -0.2, 1.1),
            Vector3::new(0.0, 0.0, 3.0),
        ] {
            assert!((log(&exp(&phi)) - phi).norm() < 1e-12, "{phi}");
        }
        let a = exp(&Vector3::new(0.1, 0.2, -0.3));
        let b = exp(&Vector3::new(-0.2, 0.1, 0.4));
        assert!((slerp(&a, &b, 0.0) - a).norm() < 1e-12);
        assert!((slerp(&a, &b, 1.0) - b).norm() < 1e-12);
        // Halfway: equal angles to both ends.
        let m = slerp(&a, &b, 0.5);
        let (da, db) = (
            log(&(a.transpose() * m)).norm(),
            log(&(m.transpose() * b)).norm(),
        );
        assert!((da - db).abs() < 1e-12);
    }

    #[test]
    fn weighted_mean_recovers_a_rotation_with_consistent_covariance() {
        let truth = exp(&Vector3::new(-0.033, 0.011, -0.083));
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let sig = [1e-3, 3e-3, 2e-3];
        let mut nees = 0.0;
        let trials = 300;
        for _ in 0..trials {
            let obs: Vec<_> = (0..8)
                .map(|_| {
                    let e = Vector3::from_fn(|i, _| {
                        sig[i]
                            * <StandardNormal as Distribution<f64>>::sample(
                                &StandardNormal,
                                &mut rng,
                            )
                    });
                    let c = Matrix3::from_diagonal(&Vector3::from(sig).map(|s| s * s));
                    (truth * exp(&e), c)
                })
                .collect();
            let m = weighted_mean(&obs).unwrap();
            let e = log(&(truth.transpose() * m.r));
            nees += e.dot(&(m.cov.try_inverse().unwrap() * e));
        }
        // Mean NEES of a consistent 3-D estimate is 3 (±0.3 for 300 trials).
        let mean = nees / trials as f64;
        assert!((mean - 3.0).abs() < 0.45, "mean NEES {mean}");
    }
}
