//! Camera pose from known 3-D points and their pixels (perspective-n-point).
//!
//! Frames: `l` is the survey frame (a local Cartesian NED frame), `c` the camera
//! (x right, y down, z forward). The pose is `C_lc` (maps camera coordinates into
//! `l`) and the optical centre `p_l`: a point X_l is seen at
//! `p_c = C_lcᵀ (X_l − p_l)`.
//!
//! Method: the control points of the tape marks lie on the road, close to one
//! plane, so the pose is initialised from the plane-to-image homography of the
//! undistorted points (Zhang's decomposition with K = I), then refined by
//! Gauss–Newton with a Levenberg damping on the pixel reprojection error through
//! the full lens model, perturbing `C_lc ← C_lc·Exp(δθ)` (δθ in camera axes) and
//! `p_l ← p_l + δp`. The covariance at the solution is split into the part from
//! pixel noise, σ²(JᵀJ)⁻¹, and the part from the survey's coordinate noise,
//! (JᵀJ)⁻¹Jᵀ·S·J(JᵀJ)⁻¹ with S the pixel covariance the survey noise induces
//! (∂u/∂X = −∂u/∂p): the two behave differently when frames are combined (the
//! survey's errors are the same in every frame that sees a point).

use super::so3;
use crate::vision::CameraModel;
use nalgebra::{DMatrix, Matrix3, Matrix6, SVD, Vector2, Vector3, Vector6};

/// A solved camera pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpPose {
    /// `C_lc`: camera → survey frame.
    pub c_lc: Matrix3<f64>,
    /// Optical centre in the survey frame [m].
    pub p_l: Vector3<f64>,
    /// Covariance of (δθ [rad, camera axes], δp [m, `l` axes]) from the pixel
    /// noise and from the survey noise.
    pub cov_pixel: Matrix6<f64>,
    pub cov_survey: Matrix6<f64>,
    /// Reprojection RMS at the solution [px].
    pub rms_px: f64,
    pub iterations: usize,
}

impl PnpPose {
    pub fn cov(&self) -> Matrix6<f64> {
        self.cov_pixel + self.cov_survey
    }
}

/// Why no pose.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PnpError {
    #[error("{0} points, at least 6 needed")]
    TooFew(usize),
    #[error("the points are degenerate (collinear, or the homography failed)")]
    Degenerate,
    #[error("a point projects behind the camera or outside the lens model")]
    Projection,
    #[error("Gauss–Newton did not converge (RMS {0:.3} px)")]
    NoConvergence(f64),
}

/// Pixel of `p_c` through the lens, without the image-bounds test.
fn pixel(cam: &CameraModel, p_c: &Vector3<f64>) -> Option<Vector2<f64>> {
    if p_c.z <= 1e-6 {
        return None;
    }
    cam.distort(Vector2::new(p_c.x / p_c.z, p_c.y / p_c.z))
        .map(|d| cam.normalized_to_pixel(d))
}

/// Pixel of the survey-frame point `x_l` seen from the pose.
pub fn project(
    cam: &CameraModel,
    c_lc: &Matrix3<f64>,
    p_l: &Vector3<f64>,
    x_l: &Vector3<f64>,
) -> Option<Vector2<f64>> {
    pixel(cam, &(c_lc.transpose() * (x_l - p_l)))
}

/// Initial pose from the homography of the best-fit plane of `pts`.
pub fn homography_pose(
    cam: &CameraModel,
    pts: &[Vector3<f64>],
    px: &[Vector2<f64>],
) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let n = pts.len();
    if n < 4 {
        return None;
    }
    let m = pts.iter().sum::<Vector3<f64>>() / n as f64;
    let mut scatter = Matrix3::zeros();
    for p in pts {
        scatter += (p - m) * (p - m).transpose();
    }
    let eig = scatter.symmetric_eigen();
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let a1: Vector3<f64> = eig.eigenvectors.column(idx[0]).into_owned();
    let a2: Vector3<f64> = eig.eigenvectors.column(idx[1]).into_owned();
    // Collinear points: no plane.
    if eig.eigenvalues[idx[1]] < 1e-6 * eig.eigenvalues[idx[0]] {
        return None;
    }
    let a = Matrix3::from_columns(&[a1, a2, a1.cross(&a2)]);
    let plane: Vec<Vector2<f64>> = pts
        .iter()
        .map(|p| {
            let q = a.transpose() * (p - m);
            Vector2::new(q.x, q.y)
        })
        .collect();
    let ideal: Vec<Vector2<f64>> = px
        .iter()
        .map(|u| cam.undistort(cam.pixel_to_normalized(*u)))
        .collect();
    let all: Vec<usize> = (0..n).collect();
    // ideal ∝ H · plane.
    let h = crate::vision::motion::degeneracy::homography_dlt(&ideal, &plane, &all)?;
    let mut lam = 1.0 / h.column(0).norm();
    if (h.column(2) * lam).z < 0.0 {
        lam = -lam;
    }
    let r1: Vector3<f64> = h.column(0) * lam;
    let r2: Vector3<f64> = h.column(1) * lam;
    let t: Vector3<f64> = h.column(2) * lam;
    let svd = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]).svd(true, true);
    let mut r_cp = svd.u? * svd.v_t?;
    if r_cp.determinant() < 0.0 {
        r_cp = -r_cp;
    }
    // p_c = R_cp·Aᵀ(X − m) + t  ⇒  C_lc = A·R_cpᵀ, p_l = m − C_lc·t.
    let c_lc = a * r_cp.transpose();
    Some((c_lc, m - c_lc * t))
}

/// Stacked pixel residuals (measured − predicted) and the 2N × 6 Jacobian of the
/// prediction with respect to (δθ, δp), by central differences (the lens model's
/// inverse is iterative).
fn linearise(
    cam: &CameraModel,
    c_lc: &Matrix3<f64>,
    p_l: &Vector3<f64>,
    pts: &[Vector3<f64>],
    px: &[Vector2<f64>],
) -> Option<(Vec<f64>, DMatrix<f64>)> {
    let n = pts.len();
    let mut res = Vec::with_capacity(2 * n);
    let mut jac = DMatrix::zeros(2 * n, 6);
    for (i, (x, u)) in pts.iter().zip(px).enumerate() {
        let pred = project(cam, c_lc, p_l, x)?;
        res.push(u.x - pred.x);
        res.push(u.y - pred.y);
        for k in 0..6 {
            let h = if k < 3 { 1e-7 } else { 1e-6 };
            let mut d = Vector6::zeros();
            d[k] = h;
            let plus = perturb(c_lc, p_l, &d);
            d[k] = -h;
            let minus = perturb(c_lc, p_l, &d);
            let a = project(cam, &plus.0, &plus.1, x)?;
            let b = project(cam, &minus.0, &minus.1, x)?;
            let g = (a - b) / (2.0 * h);
            jac[(2 * i, k)] = g.x;
            jac[(2 * i + 1, k)] = g.y;
        }
    }
    Some((res, jac))
}

fn perturb(
    c_lc: &Matrix3<f64>,
    p_l: &Vector3<f64>,
    d: &Vector6<f64>,
) -> (Matrix3<f64>, Vector3<f64>) {
    (
        c_lc * so3::exp(&Vector3::new(d[0], d[1], d[2])),
        p_l + Vector3::new(d[3], d[4], d[5]),
    )
}

/// Solves the pose of the camera seeing survey-frame points `pts` at pixels `px`
/// (distorted, the lens of `cam`). `sigma_px`: pixel noise (1σ, each axis);
/// `survey_sigma_m`: noise of each surveyed coordinate. `init`: a starting pose,
/// else the homography's.
pub fn solve_pnp(
    cam: &CameraModel,
    pts: &[Vector3<f64>],
    px: &[Vector2<f64>],
    sigma_px: f64,
    survey_sigma_m: f64,
    init: Option<(Matrix3<f64>, Vector3<f64>)>,
) -> Result<PnpPose, PnpError> {
    let n = pts.len();
    if n < 6 || px.len() != n {
        return Err(PnpError::TooFew(n.min(px.len())));
    }
    let (mut c_lc, mut p_l) = match init {
        Some(x) => x,
        None => homography_pose(cam, pts, px).ok_or(PnpError::Degenerate)?,
    };
    let cost = |r: &[f64]| r.iter().map(|x| x * x).sum::<f64>();
    let (mut res, mut jac) = linearise(cam, &c_lc, &p_l, pts, px).ok_or(PnpError::Projection)?;
    let mut lambda = 1e-6;
    let mut iterations = 0;
    let mut converged = false;
    for _ in 0..60 {
        iterations += 1;
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * DMatrix::from_column_slice(2 * n, 1, &res);
        let mut a = jtj.clone();
        for k in 0..6 {
            a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
        }
        let Some(step) = SVD::new(a, true, true).solve(&jtr, 1e-18).ok() else {
            return Err(PnpError::Degenerate);
        };
        let d = Vector6::from_fn(|k, _| step[k]);
        let (c_try, p_try) = perturb(&c_lc, &p_l, &d);
        match linearise(cam, &c_try, &p_try, pts, px) {
            Some((r2, j2)) if cost(&r2) <= cost(&res) => {
                (c_lc, p_l, res, jac) = (c_try, p_try, r2, j2);
                lambda = (lambda * 0.1).max(1e-12);
                if d.fixed_rows::<3>(0).norm() < 1e-11 && d.fixed_rows::<3>(3).norm() < 1e-9 {
                    converged = true;
                    break;
                }
            }
            _ => {
                lambda *= 10.0;
                if lambda > 1e8 {
                    converged = d.norm() < 1e-8;
                    break;
                }
            }
        }
    }
    let rms = (cost(&res) / n as f64).sqrt();
    if !converged {
        return Err(PnpError::NoConvergence(rms));
    }
    // Re-orthonormalise (products of Exp drift at 1e-16 per step).
    let svd = c_lc.svd(true, true);
    if let (Some(u), Some(vt)) = (svd.u, svd.v_t) {
        c_lc = u * vt;
    }
    let jtj = Matrix6::from_fn(|r, c| jac.column(r).dot(&jac.column(c)));
    let inv = jtj.try_inverse().ok_or(PnpError::Degenerate)?;
    let cov_pixel = inv * (sigma_px * sigma_px);
    // Survey: pixel covariance per point is J_p Σ_X J_pᵀ (J_X = −J_p).
    let mut jt_s_j = Matrix6::zeros();
    let s2 = survey_sigma_m * survey_sigma_m;
    for i in 0..n {
        let jp = nalgebra::Matrix2x3::from_fn(|r, c| jac[(2 * i + r, 3 + c)]);
        let s = jp * jp.transpose() * s2;
        let ji = nalgebra::Matrix2x6::from_fn(|r, c| jac[(2 * i + r, c)]);
        jt_s_j += ji.transpose() * s * ji;
    }
    let cov_survey = inv * jt_s_j * inv;
    Ok(PnpPose {
        c_lc,
        p_l,
        cov_pixel,
        cov_survey,
        rms_px: rms,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    /// Three marks of four points on a gently banked road, seen from 2.3 m up.
    fn scene() -> (CameraModel, Matrix3<f64>, Vector3<f64>, Vec<Vector3<f64>>) {
        let cam = CameraModel::dvc1310c();
        let mut pts = Vec::new();
        for (k, s) in [12.5, 16.0, 19.5].iter().enumerate() {
            for w in [-1.65, -0.55, 0.55, 1.65] {
                // x north (ahead), y east (right), z down; a slight bank and grade.
                pts.push(Vector3::new(*s, w, 0.03 * w - 0.02 * s + 0.001 * k as f64));
            }
        }
        // Camera axes → l: z forward = north, x right = east, y down = down, then
        // the Table 8 mount's few degrees.
        let c_lv = so3::exp(&Vector3::new(-0.03, 0.01, -0.08));
        let c_lc = c_lv * crate::sim::camera::c_vc_axes();
        (cam, c_lc, Vector3::new(0.0, 0.0, -2.29), pts)
    }

    #[test]
    fn exact_points_give_the_exact_pose_from_the_homography() {
        let (cam, c_lc, p_l, pts) = scene();
        let px: Vec<_> = pts
            .iter()
            .map(|x| project(&cam, &c_lc, &p_l, x).unwrap())
            .collect();
        for u in &px {
            assert!(cam.in_image(*u), "{u}");
        }
        let init = homography_pose(&cam, &pts, &px).unwrap();
        // Off the best plane by millimetres: the homography is already close.
        assert!(so3::log(&(c_lc.transpose() * init.0)).norm() < 0.02);
        let sol = solve_pnp(&cam, &pts, &px, 0.1, 0.002, None).unwrap();
        assert!(so3::log(&(c_lc.transpose() * sol.c_lc)).norm() < 1e-9);
        assert!((sol.p_l - p_l).norm() < 1e-7, "{}", sol.p_l);
        assert!(sol.rms_px < 1e-6);
    }

    #[test]
    fn noisy_points_scatter_as_the_covariance_says() {
        let (cam, c_lc, p_l, pts) = scene();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut g = || -> f64 { StandardNormal.sample(&mut rng) };
        let (sig_px, sig_m) = (0.2, 0.002);
        let trials = 200;
        let mut nees = 0.0;
        for _ in 0..trials {
            // Survey noise moves the points the solver is given; pixel noise the
            // measurements of the true points.
            let given: Vec<_> = pts
                .iter()
                .map(|x| x + Vector3::new(g(), g(), g()) * sig_m)
                .collect();
            let px: Vec<_> = pts
                .iter()
                .map(|x| project(&cam, &c_lc, &p_l, x).unwrap() + Vector2::new(g(), g()) * sig_px)
                .collect();
            let sol = solve_pnp(&cam, &given, &px, sig_px, sig_m, None).unwrap();
            let e = so3::log(&(c_lc.transpose() * sol.c_lc));
            let dp = sol.p_l - p_l;
            let err = Vector6::new(e.x, e.y, e.z, dp.x, dp.y, dp.z);
            nees += err.dot(&(sol.cov().try_inverse().unwrap() * err));
        }
        let mean = nees / trials as f64;
        // Consistent: mean NEES of a 6-D error is 6 (±0.35 for 200 trials).
        assert!((mean - 6.0).abs() < 1.2, "mean NEES {mean}");
    }

    #[test]
    fn collinear_points_are_refused() {
        let (cam, c_lc, p_l, pts) = scene();
        let line: Vec<_> = pts[..4].iter().chain(&pts[..4]).copied().collect();
        let px: Vec<_> = line
            .iter()
            .map(|x| project(&cam, &c_lc, &p_l, x).unwrap())
            .collect();
        assert!(solve_pnp(&cam, &line, &px, 0.1, 0.002, None).is_err());
    }
}
