//! Non-linear refinement of the relative pose on the inliers over its 5-DOF
//! manifold — rotation on SO(3), translation direction on the unit sphere —
//! minimising the Sampson distances (Levenberg–Marquardt), with an optional
//! rotation prior term, and the covariance of the result.
//!
//! Parametrisation (the public API's): `R = R_c0_c1` (camera 1 → camera 0) and
//! `c = c1_c0` (unit direction of camera 1's centre in camera 0), `E = Rᵀ [c]×`.
//! Perturbations: `R ← exp([δθ]×) R` with `δθ` in camera-0 axes, and
//! `c ← normalise(c + b1 δt₁ + b2 δt₂)` with the tangent basis of
//! [`translation_tangent_basis`].

use super::geometry::{essential_from_c0_c1, sampson};
use nalgebra::{Matrix3, Matrix5, Rotation3, SMatrix, Vector2, Vector3, Vector5};

/// Orthonormal tangent basis `(b1, b2)` of the unit sphere at `c` (both ⟂ `c`,
/// `b1 × b2 = c`): `b1 = normalise(ŷ × c)`, `b2 = c × b1`, so for forward motion
/// (`c ≈ ẑ`) `b1 ≈ x̂` (right) and `b2 ≈ ŷ` (down); when `|c_y| > 0.9`,
/// `b1 = normalise(c × ẑ)` instead.
pub fn translation_tangent_basis(c: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let b1 = if c.y.abs() > 0.9 {
        c.cross(&Vector3::z())
    } else {
        Vector3::y().cross(c)
    };
    let b1 = b1.normalize();
    let b2 = c.cross(&b1);
    (b1, b2)
}

/// Applies the perturbation `δ = [δθ; δt]` (see the module doc).
pub fn retract(
    r: &Matrix3<f64>,
    c: &Vector3<f64>,
    d: &Vector5<f64>,
) -> (Matrix3<f64>, Vector3<f64>) {
    let (b1, b2) = translation_tangent_basis(c);
    let dr = Rotation3::from_scaled_axis(Vector3::new(d[0], d[1], d[2]));
    let c2 = (c + b1 * d[3] + b2 * d[4]).normalize();
    (dr.matrix() * r, c2)
}

/// Error of an estimate `(r, c)` against the truth `(r_true, c_true)` in the
/// coordinates of the covariance: `[log(R_true Rᵀ)` (camera-0 axes)`, b1·c_true,
/// b2·c_true]` with the tangent basis at `c` — so that `retract(r, c, err) ≈ truth`.
pub fn pose_error(
    r: &Matrix3<f64>,
    c: &Vector3<f64>,
    r_true: &Matrix3<f64>,
    c_true: &Vector3<f64>,
) -> Vector5<f64> {
    let dr = Rotation3::from_matrix_unchecked(r_true * r.transpose()).scaled_axis();
    let (b1, b2) = translation_tangent_basis(c);
    Vector5::new(dr.x, dr.y, dr.z, b1.dot(c_true), b2.dot(c_true))
}

/// Rotation prior `R_c0_c1` with its 1σ [rad] (isotropic).
#[derive(Debug, Clone, Copy)]
pub struct RotationPrior {
    /// Predicted rotation of camera-1 coordinates into camera-0 coordinates.
    pub r_c0_c1: Matrix3<f64>,
    /// 1σ of each small-angle component [rad].
    pub sigma: f64,
}

/// Refined pose with its covariance.
#[derive(Debug, Clone)]
pub struct Refined {
    /// `R_c0_c1`.
    pub r: Matrix3<f64>,
    /// Unit `c1_c0`.
    pub c: Vector3<f64>,
    /// Covariance of `[δθ; δt]` at `(r, c)` (see the module doc).
    pub covariance: Matrix5<f64>,
    /// Residual standard deviation of the Sampson distances (normalised units).
    pub sigma: f64,
    /// LM iterations.
    pub iterations: usize,
    /// Externally studentised residuals `rᵢ / (σ √(1 − hᵢᵢ))` of the correspondences
    /// `idx` (same order), `hᵢᵢ` the leverage (diagonal of the hat matrix): an
    /// outlier that the fit bent itself to (high leverage, small residual) shows here.
    pub studentized: Vec<f64>,
}

fn residuals(
    r: &Matrix3<f64>,
    c: &Vector3<f64>,
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    idx: &[usize],
    out: &mut Vec<f64>,
) {
    let e = essential_from_c0_c1(r, c);
    out.clear();
    out.extend(idx.iter().map(|&i| sampson(&e, &x0[i], &x1[i])));
}

fn prior_residual(r: &Matrix3<f64>, p: &RotationPrior) -> Vector3<f64> {
    Rotation3::from_matrix_unchecked(r * p.r_c0_c1.transpose()).scaled_axis() / p.sigma
}

/// Numerical Jacobian (central differences) of the Sampson residuals, `n×5` rows.
fn jacobian(
    r: &Matrix3<f64>,
    c: &Vector3<f64>,
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    idx: &[usize],
    jac: &mut Vec<[f64; 5]>,
) {
    const H: f64 = 1e-7;
    jac.clear();
    jac.resize(idx.len(), [0.0; 5]);
    let mut rp = Vec::with_capacity(idx.len());
    let mut rm = Vec::with_capacity(idx.len());
    for k in 0..5 {
        let mut d = Vector5::zeros();
        d[k] = H;
        let (r1, c1) = retract(r, c, &d);
        residuals(&r1, &c1, x0, x1, idx, &mut rp);
        let (r2, c2) = retract(r, c, &(-d));
        residuals(&r2, &c2, x0, x1, idx, &mut rm);
        for i in 0..idx.len() {
            jac[i][k] = (rp[i] - rm[i]) / (2.0 * H);
        }
    }
}

fn prior_jacobian(r: &Matrix3<f64>, p: &RotationPrior) -> SMatrix<f64, 3, 5> {
    const H: f64 = 1e-7;
    let mut j = SMatrix::<f64, 3, 5>::zeros();
    let c = Vector3::z();
    for k in 0..3 {
        let mut d = Vector5::zeros();
        d[k] = H;
        let (r1, _) = retract(r, &c, &d);
        let (r2, _) = retract(r, &c, &(-d));
        let col = (prior_residual(&r1, p) - prior_residual(&r2, p)) / (2.0 * H);
        j.set_column(k, &col);
    }
    j
}

/// Levenberg–Marquardt on `Σ (rᵢ/σ)² + |log(R R_priorᵀ)|²/σ_p²` over the
/// correspondences `idx`, from `(r, c)`. `σ` is the residual standard deviation,
/// re-estimated from the current residuals (`Σ rᵢ² / (n − 5)`) before the solve and
/// for the covariance, `P = (Jᵀ J / σ² + J_pᵀ J_p)⁻¹`. `None` when `n < 6` or the
/// normal matrix is singular.
pub fn refine(
    r0: &Matrix3<f64>,
    c0: &Vector3<f64>,
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    idx: &[usize],
    prior: Option<&RotationPrior>,
    max_iterations: usize,
) -> Option<Refined> {
    let n = idx.len();
    if n < 6 {
        return None;
    }
    let mut res = Vec::with_capacity(n);
    let mut jac = Vec::with_capacity(n);
    let sigma_of = |res: &[f64]| -> f64 {
        (res.iter().map(|v| v * v).sum::<f64>() / (n - 5) as f64)
            .sqrt()
            .max(1e-12)
    };
    let (mut r, mut c) = (*r0, c0.normalize());
    residuals(&r, &c, x0, x1, idx, &mut res);
    let sigma0 = sigma_of(&res);
    let cost_of = |res: &[f64], r: &Matrix3<f64>| -> f64 {
        let d: f64 = res.iter().map(|v| v * v).sum::<f64>() / (sigma0 * sigma0);
        d + prior.map_or(0.0, |p| prior_residual(r, p).norm_squared())
    };
    let mut cost = cost_of(&res, &r);
    let mut lambda = 1e-3;
    let mut iterations = 0;
    for _ in 0..max_iterations {
        iterations += 1;
        jacobian(&r, &c, x0, x1, idx, &mut jac);
        let mut h = Matrix5::zeros();
        let mut g = Vector5::zeros();
        for (row, ri) in jac.iter().zip(&res) {
            let jr = Vector5::from_column_slice(row);
            h += jr * jr.transpose();
            g += jr * *ri;
        }
        h /= sigma0 * sigma0;
        g /= sigma0 * sigma0;
        if let Some(p) = prior {
            let jp = prior_jacobian(&r, p);
            let rp = prior_residual(&r, p);
            h += jp.transpose() * jp;
            g += jp.transpose() * rp;
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut ha = h;
            for k in 0..5 {
                ha[(k, k)] += lambda * h[(k, k)].max(1e-12);
            }
            let Some(d) = ha.cholesky().map(|ch| ch.solve(&(-g))) else {
                lambda *= 10.0;
                continue;
            };
            let (r2, c2) = retract(&r, &c, &d);
            let mut res2 = Vec::with_capacity(n);
            residuals(&r2, &c2, x0, x1, idx, &mut res2);
            let cost2 = cost_of(&res2, &r2);
            if cost2.is_finite() && cost2 <= cost {
                let small = d.norm() < 1e-10 || (cost - cost2) <= 1e-12 * cost;
                r = r2;
                c = c2;
                res = res2;
                cost = cost2;
                lambda = (lambda * 0.1).max(1e-9);
                improved = !small;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    // Covariance at the solution with the final residual scale.
    let sigma = sigma_of(&res);
    jacobian(&r, &c, x0, x1, idx, &mut jac);
    let mut info = Matrix5::zeros();
    for row in &jac {
        let jr = Vector5::from_column_slice(row);
        info += jr * jr.transpose();
    }
    info /= sigma * sigma;
    if let Some(p) = prior {
        let jp = prior_jacobian(&r, p);
        info += jp.transpose() * jp;
    }
    let cov = info.try_inverse()?;
    let cov = (cov + cov.transpose()) * 0.5;
    let studentized = jac
        .iter()
        .zip(&res)
        .map(|(row, ri)| {
            let jr = Vector5::from_column_slice(row);
            let h = ((jr.transpose() * cov * jr)[(0, 0)] / (sigma * sigma)).clamp(0.0, 0.999);
            ri / (sigma * (1.0 - h).sqrt())
        })
        .collect();
    (cov.iter().all(|v| v.is_finite()) && (0..5).all(|k| cov[(k, k)] > 0.0)).then_some(Refined {
        r,
        c,
        covariance: cov,
        sigma,
        iterations,
        studentized,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tangent_basis_is_orthonormal_and_right_handed() {
        for c in [
            Vector3::z(),
            Vector3::y(),
            -Vector3::y(),
            Vector3::new(0.3, -0.5, 0.8).normalize(),
            Vector3::x(),
        ] {
            let (b1, b2) = translation_tangent_basis(&c);
            assert!(
                b1.dot(&c).abs() < 1e-12 && b2.dot(&c).abs() < 1e-12 && b1.dot(&b2).abs() < 1e-12
            );
            assert!((b1.norm() - 1.0).abs() < 1e-12 && (b2.norm() - 1.0).abs() < 1e-12);
            assert!((b1.cross(&b2) - c).norm() < 1e-12);
        }
        let (b1, b2) = translation_tangent_basis(&Vector3::z());
        assert!((b1 - Vector3::x()).norm() < 1e-12 && (b2 - Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn pose_error_inverts_retract() {
        let r = *Rotation3::from_euler_angles(0.1, 0.2, -0.3).matrix();
        let c = Vector3::new(0.1, 0.2, 0.9).normalize();
        let d = Vector5::new(1e-4, -2e-4, 3e-4, 2e-4, -1e-4);
        let (r2, c2) = retract(&r, &c, &d);
        let e = pose_error(&r, &c, &r2, &c2);
        assert!((e - d).norm() < 1e-7, "{e} vs {d}");
    }
}
