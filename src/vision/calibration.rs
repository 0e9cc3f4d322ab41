//! Intrinsic calibration from views of a planar circle grid (Heikkilä 2000, as in
//! Randeniya 2007): Zhang's closed-form initialisation from plane homographies,
//! then Levenberg–Marquardt over all intrinsics (fx, fy, cx, cy, k₁, k₂, p₁, p₂)
//! and every view's pose, with the 1σ parameter uncertainties from the Jacobian at
//! the solution scaled by the residual variance.
//!
//! Perspective bias: the centre of an imaged circle is not the image of the
//! circle's centre. [`CentreModel`] chooses how a measured blob centroid is
//! predicted:
//!
//! * `Point` — the projection of the circle centre (biased; for comparison).
//! * `Conic` — Heikkilä's approach: the circle's boundary conic is projected
//!   exactly through the undistorted camera (`C' = H⁻ᵀ·Q·H⁻¹`, H the plane → ideal
//!   image homography), its centre is distorted and mapped to pixels. Exact for
//!   perspective; it neglects how the lens bends the ellipse itself.
//! * `Boundary` (default) — the centroid of the region actually imaged: the
//!   circle's boundary is sampled (48 points), each projected *with* distortion, and
//!   the area centroid of that polygon (Green's theorem) is the prediction. This is
//!   what the grey-level moments measure, so it is also exact under the DVC-1310C's
//!   strong distortion, where the second derivative of the lens map shifts
//!   centroids by up to a few 0.1 px and `Conic` is not enough.
//!
//! The circle radius, needed by `Conic` and `Boundary`, is given or estimated from
//! the blob areas (ratio of measured to predicted areas after a `Point` pass).
//!
//! The optimiser is a small dense LM written here: the `levenberg-marquardt` crate
//! (0.15) is built on nalgebra 0.34 while this crate uses 0.35, and the problem is
//! block-structured (a pose touches one view), which the forward-difference
//! Jacobian below exploits to cost ~ (8 + 6) evaluations of all residuals per
//! iteration.

use crate::sim::target::{CircleGrid, TargetPose};
use crate::vision::CameraModel;
use crate::vision::camera_model::{IntrinsicsSigma, LensModel};
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, SVD, Vector2, Vector3};

/// How a blob centroid is predicted (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum CentreModel {
    Point,
    Conic,
    #[default]
    Boundary,
}

impl CentreModel {
    pub fn name(self) -> &'static str {
        match self {
            Self::Point => "point",
            Self::Conic => "conic",
            Self::Boundary => "boundary",
        }
    }
}

/// Boundary samples of the `Boundary` model.
const BOUNDARY_SAMPLES: usize = 48;

/// One view: the measured centroid and area of every circle, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewObservation {
    pub centres_px: Vec<Vector2<f64>>,
    pub areas_px: Vec<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationOptions {
    pub centre_model: CentreModel,
    pub lens: LensModel,
    /// Circle radius [m]; `None`: estimated from the blob areas.
    pub radius_m: Option<f64>,
    pub max_iterations: usize,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        Self {
            centre_model: CentreModel::Boundary,
            lens: LensModel::Inverse,
            radius_m: None,
            max_iterations: 100,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationResult {
    pub camera: CameraModel,
    pub sigma: IntrinsicsSigma,
    /// RMS of the reprojection error distance over all points [px]:
    /// √(Σ|e|²/N_points).
    pub rms_px: f64,
    pub per_view_rms_px: Vec<f64>,
    pub poses: Vec<TargetPose>,
    pub radius_m: f64,
    pub points: usize,
    pub iterations: usize,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("need at least 3 views, got {0}")]
    TooFewViews(usize),
    #[error("view {0}: {1} centres for a {2}-circle grid")]
    BadView(usize, usize, usize),
    #[error("the closed-form initialisation failed: {0}")]
    Init(&'static str),
    #[error("the optimisation failed: {0}")]
    Solve(&'static str),
}

// ---------------------------------------------------------------- projection

/// Ideal normalized → pixel, without the image-bounds test of `project`.
fn to_pixel(cam: &CameraModel, ideal: Vector2<f64>) -> Option<Vector2<f64>> {
    cam.distort(ideal).map(|d| cam.normalized_to_pixel(d))
}

fn ideal_of(p_c: &Vector3<f64>) -> Option<Vector2<f64>> {
    (p_c.z > 1e-9).then(|| Vector2::new(p_c.x / p_c.z, p_c.y / p_c.z))
}

/// Pixel image of a target-plane point.
fn project_point(cam: &CameraModel, pose: &TargetPose, p_t: &Vector3<f64>) -> Option<Vector2<f64>> {
    to_pixel(cam, ideal_of(&pose.to_camera(p_t))?)
}

/// Heikkilä: centre of the image conic of the circle (undistorted camera), then
/// distorted.
fn conic_centre(
    cam: &CameraModel,
    pose: &TargetPose,
    c_t: &Vector3<f64>,
    r: f64,
) -> Option<Vector2<f64>> {
    let rm = pose.r_ct.matrix();
    // Plane (X, Y, 1) → ideal homogeneous image point.
    let h = Matrix3::from_columns(&[rm.column(0).into(), rm.column(1).into(), pose.t_c]);
    let (x0, y0) = (c_t.x, c_t.y);
    let q = Matrix3::new(
        1.0,
        0.0,
        -x0,
        0.0,
        1.0,
        -y0,
        -x0,
        -y0,
        x0 * x0 + y0 * y0 - r * r,
    );
    let hi = h.try_inverse()?;
    let c = hi.transpose() * q * hi;
    let a = nalgebra::Matrix2::new(c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]);
    let centre = -(a.try_inverse()? * Vector2::new(c[(0, 2)], c[(1, 2)]));
    to_pixel(cam, centre)
}

/// Area centroid (and area) of the distorted image of the circle boundary.
fn boundary_centroid(
    cam: &CameraModel,
    pose: &TargetPose,
    c_t: &Vector3<f64>,
    r: f64,
) -> Option<(Vector2<f64>, f64)> {
    let mut pts = [Vector2::zeros(); BOUNDARY_SAMPLES];
    for (k, p) in pts.iter_mut().enumerate() {
        let a = k as f64 * std::f64::consts::TAU / BOUNDARY_SAMPLES as f64;
        *p = project_point(cam, pose, &(c_t + Vector3::new(a.cos(), a.sin(), 0.0) * r))?;
    }
    // Shoelace (about the first point, for conditioning) over all vertices and
    // over every other one; the polygon's error is O(1/N²) for a smooth boundary,
    // so Richardson's (4·c_N − c_{N/2})/3 removes its leading term.
    let o = pts[0];
    let shoelace = |stride: usize| -> Option<(Vector2<f64>, f64)> {
        let (mut a2, mut cx, mut cy) = (0.0, 0.0, 0.0);
        let n = BOUNDARY_SAMPLES / stride;
        for k in 0..n {
            let (p, q) = (pts[k * stride] - o, pts[((k + 1) % n) * stride] - o);
            let cr = p.x * q.y - q.x * p.y;
            a2 += cr;
            cx += (p.x + q.x) * cr;
            cy += (p.y + q.y) * cr;
        }
        (a2.abs() > 1e-12).then(|| (Vector2::new(cx, cy) / (3.0 * a2), 0.5 * a2.abs()))
    };
    let (c1, a1) = shoelace(1)?;
    let (c2, a2) = shoelace(2)?;
    Some((o + (4.0 * c1 - c2) / 3.0, (4.0 * a1 - a2) / 3.0))
}

/// Predicted measured centroid of circle `c_t` under `model`.
pub fn predict_centre(
    cam: &CameraModel,
    pose: &TargetPose,
    c_t: &Vector3<f64>,
    radius_m: f64,
    model: CentreModel,
) -> Option<Vector2<f64>> {
    match model {
        CentreModel::Point => project_point(cam, pose, c_t),
        CentreModel::Conic => conic_centre(cam, pose, c_t, radius_m),
        CentreModel::Boundary => boundary_centroid(cam, pose, c_t, radius_m).map(|(c, _)| c),
    }
}

// ---------------------------------------------------------------- parameters

const N_INTR: usize = 8;

fn camera_from(params: &[f64], w: usize, h: usize, lens: LensModel) -> CameraModel {
    CameraModel {
        width: w,
        height: h,
        fx: params[0],
        fy: params[1],
        cx: params[2],
        cy: params[3],
        k1: params[4],
        k2: params[5],
        p1: params[6],
        p2: params[7],
        lens,
    }
}

fn pose_from(p: &[f64]) -> TargetPose {
    TargetPose {
        r_ct: Rotation3::from_scaled_axis(Vector3::new(p[0], p[1], p[2])),
        t_c: Vector3::new(p[3], p[4], p[5]),
    }
}

fn pose_params(pose: &TargetPose) -> [f64; 6] {
    let r = pose.r_ct.scaled_axis();
    [r.x, r.y, r.z, pose.t_c.x, pose.t_c.y, pose.t_c.z]
}

/// Residual space.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Space {
    /// Pixel errors of the predicted centroids (the final problem).
    Pixel(CentreModel),
    /// Errors in the ideal image plane (scaled by fx, fy to ~pixels) of the
    /// undistorted measurements against the projected centres: closed form for the
    /// inverse (Table 7) model and well behaved from a zero-distortion start, so
    /// it is the first stage for that model.
    Ideal,
}

struct Problem<'a> {
    obs: &'a [ViewObservation],
    grid_t: Vec<Vector3<f64>>,
    width: usize,
    height: usize,
    lens: LensModel,
    radius_m: f64,
}

impl Problem<'_> {
    fn n_params(&self) -> usize {
        N_INTR + 6 * self.obs.len()
    }

    /// Residuals of view `v` into `out` (2 per point); `false` if any prediction
    /// failed.
    fn view_residuals(&self, params: &[f64], v: usize, space: Space, out: &mut [f64]) -> bool {
        let cam = camera_from(params, self.width, self.height, self.lens);
        let pose = pose_from(&params[N_INTR + 6 * v..N_INTR + 6 * v + 6]);
        for (k, (c_t, m)) in self.grid_t.iter().zip(&self.obs[v].centres_px).enumerate() {
            let e = match space {
                Space::Pixel(model) => {
                    match predict_centre(&cam, &pose, c_t, self.radius_m, model) {
                        Some(p) => p - m,
                        None => return false,
                    }
                }
                Space::Ideal => {
                    let Some(pred) = ideal_of(&pose.to_camera(c_t)) else {
                        return false;
                    };
                    let meas = cam.undistort(cam.pixel_to_normalized(*m));
                    let d = pred - meas;
                    Vector2::new(d.x * cam.fx, d.y * cam.fy)
                }
            };
            if !(e.x.is_finite() && e.y.is_finite()) {
                return false;
            }
            out[2 * k] = e.x;
            out[2 * k + 1] = e.y;
        }
        true
    }

    fn residuals(&self, params: &[f64], space: Space) -> Option<Vec<f64>> {
        let n = 2 * self.grid_t.len();
        let mut r = vec![0.0; n * self.obs.len()];
        for v in 0..self.obs.len() {
            if !self.view_residuals(params, v, space, &mut r[v * n..(v + 1) * n]) {
                return None;
            }
        }
        Some(r)
    }

    /// Forward-difference Jacobian; a pose parameter only touches its own view.
    fn jacobian(&self, params: &[f64], r0: &[f64], space: Space) -> Option<DMatrix<f64>> {
        let n = 2 * self.grid_t.len();
        let mut j = DMatrix::zeros(r0.len(), self.n_params());
        let mut p = params.to_vec();
        let step = |x: f64, k: usize| -> f64 {
            match k {
                0..=3 => 1e-6 * x.abs().max(1.0),
                4..=7 => 1e-7 * x.abs().max(1.0),
                _ => match (k - N_INTR) % 6 {
                    0..=2 => 1e-7,
                    _ => 1e-7 * x.abs().max(0.1),
                },
            }
        };
        for k in 0..N_INTR {
            let hk = step(params[k], k);
            p[k] = params[k] + hk;
            let r1 = self.residuals(&p, space)?;
            p[k] = params[k];
            for (i, (a, b)) in r1.iter().zip(r0).enumerate() {
                j[(i, k)] = (a - b) / hk;
            }
        }
        let mut buf = vec![0.0; n];
        for v in 0..self.obs.len() {
            for q in 0..6 {
                let k = N_INTR + 6 * v + q;
                let hk = step(params[k], k);
                p[k] = params[k] + hk;
                let ok = self.view_residuals(&p, v, space, &mut buf);
                p[k] = params[k];
                if !ok {
                    return None;
                }
                for i in 0..n {
                    j[(v * n + i, k)] = (buf[i] - r0[v * n + i]) / hk;
                }
            }
        }
        Some(j)
    }

    /// Levenberg–Marquardt with Marquardt's diagonal scaling. Returns the number
    /// of iterations.
    fn solve(
        &self,
        params: &mut Vec<f64>,
        space: Space,
        max_iter: usize,
    ) -> Result<usize, CalibrationError> {
        let mut r = self
            .residuals(params, space)
            .ok_or(CalibrationError::Solve(
                "the initial guess does not project",
            ))?;
        let mut cost: f64 = r.iter().map(|x| x * x).sum();
        let mut lambda = 1e-3;
        let mut it = 0;
        while it < max_iter {
            it += 1;
            let j = self
                .jacobian(params, &r, space)
                .ok_or(CalibrationError::Solve(
                    "a Jacobian evaluation left the lens model",
                ))?;
            let jt = j.transpose();
            let jtj = &jt * &j;
            let g = &jt * DVector::from_column_slice(&r);
            let mut improved = false;
            for _ in 0..12 {
                let mut a = jtj.clone();
                for d in 0..a.nrows() {
                    a[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
                }
                let Some(delta) = a.cholesky().map(|c| c.solve(&(-&g))) else {
                    lambda *= 10.0;
                    continue;
                };
                let cand: Vec<f64> = params
                    .iter()
                    .zip(delta.iter())
                    .map(|(p, d)| p + d)
                    .collect();
                if let Some(rc) = self.residuals(&cand, space) {
                    let cc: f64 = rc.iter().map(|x| x * x).sum();
                    if cc < cost {
                        let rel = (cost - cc) / cost.max(1e-300);
                        *params = cand;
                        r = rc;
                        cost = cc;
                        lambda = (lambda * 0.2).max(1e-12);
                        improved = true;
                        if rel < 1e-12 {
                            return Ok(it);
                        }
                        break;
                    }
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        Ok(it)
    }
}

// ---------------------------------------------------------------- closed form

/// DLT homography (with Hartley normalisation) mapping plane (X, Y, 1) to pixels.
fn homography(plane: &[Vector2<f64>], img: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    let norm = |pts: &[Vector2<f64>]| -> Matrix3<f64> {
        let n = pts.len() as f64;
        let m = pts.iter().sum::<Vector2<f64>>() / n;
        let d = pts.iter().map(|p| (p - m).norm()).sum::<f64>() / n;
        let s = std::f64::consts::SQRT_2 / d.max(1e-12);
        Matrix3::new(s, 0.0, -s * m.x, 0.0, s, -s * m.y, 0.0, 0.0, 1.0)
    };
    let (ta, tb) = (norm(plane), norm(img));
    let mut a = DMatrix::zeros(2 * plane.len(), 9);
    for (k, (p, q)) in plane.iter().zip(img).enumerate() {
        let p = ta * Vector3::new(p.x, p.y, 1.0);
        let q = tb * Vector3::new(q.x, q.y, 1.0);
        let (x, y, u, v) = (p.x, p.y, q.x, q.y);
        let r0 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r1 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for c in 0..9 {
            a[(2 * k, c)] = r0[c];
            a[(2 * k + 1, c)] = r1[c];
        }
    }
    let h = smallest_right_singular(&(a.transpose() * &a))?;
    let hn = Matrix3::from_row_slice(h.as_slice());
    let hm = tb.try_inverse()? * hn * ta;
    Some(hm / hm[(2, 2)])
}

/// Unit vector minimising |A x| for symmetric PSD `ata` = AᵀA.
fn smallest_right_singular(ata: &DMatrix<f64>) -> Option<DVector<f64>> {
    let eig = ata.clone().symmetric_eigen();
    let k = eig.eigenvalues.imin();
    Some(eig.eigenvectors.column(k).into_owned())
}

/// Zhang (2000) with the zero-skew constraint: fx, fy, cx, cy from ≥ 3
/// homographies; falls back to a known principal point (image centre) when the
/// general solution is not a valid camera.
fn zhang_intrinsics(hs: &[Matrix3<f64>], w: usize, h: usize) -> Option<[f64; 4]> {
    let vij = |hm: &Matrix3<f64>, i: usize, j: usize| -> [f64; 6] {
        let (a, b) = (hm.column(i), hm.column(j));
        [
            a[0] * b[0],
            a[0] * b[1] + a[1] * b[0],
            a[1] * b[1],
            a[2] * b[0] + a[0] * b[2],
            a[2] * b[1] + a[1] * b[2],
            a[2] * b[2],
        ]
    };
    // Pixel coordinates centred and scaled for conditioning.
    let s = (w.max(h) as f64).recip();
    let (c0x, c0y) = (0.5 * (w as f64 - 1.0), 0.5 * (h as f64 - 1.0));
    let t = Matrix3::new(s, 0.0, -s * c0x, 0.0, s, -s * c0y, 0.0, 0.0, 1.0);
    let hn: Vec<Matrix3<f64>> = hs.iter().map(|hm| t * hm).collect();
    let general = || -> Option<[f64; 4]> {
        let mut a = DMatrix::zeros(2 * hn.len() + 1, 6);
        for (k, hm) in hn.iter().enumerate() {
            let v12 = vij(hm, 0, 1);
            let (v11, v22) = (vij(hm, 0, 0), vij(hm, 1, 1));
            for c in 0..6 {
                a[(2 * k, c)] = v12[c];
                a[(2 * k + 1, c)] = v11[c] - v22[c];
            }
        }
        a[(2 * hn.len(), 1)] = 10.0; // B12 = 0: zero skew
        let b = smallest_right_singular(&(a.transpose() * &a))?;
        let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
        let den = b11 * b22 - b12 * b12;
        let v0 = (b12 * b13 - b11 * b23) / den;
        let lam = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
        let alpha2 = lam / b11;
        let beta2 = lam * b11 / den;
        if !(alpha2 > 0.0 && beta2 > 0.0) {
            return None;
        }
        let (alpha, beta) = (alpha2.sqrt(), beta2.sqrt());
        let u0 = -b13 * alpha2 / lam;
        Some([alpha / s, beta / s, u0 / s + c0x, v0 / s + c0y])
    };
    let centred = || -> Option<[f64; 4]> {
        // Principal point at the centre: B = diag(1/fx², 1/fy², 1) in centred units.
        let mut a = DMatrix::zeros(2 * hn.len(), 2);
        let mut rhs = DVector::zeros(2 * hn.len());
        for (k, hm) in hn.iter().enumerate() {
            let (h1, h2) = (hm.column(0), hm.column(1));
            a[(2 * k, 0)] = h1[0] * h2[0];
            a[(2 * k, 1)] = h1[1] * h2[1];
            rhs[2 * k] = -h1[2] * h2[2];
            a[(2 * k + 1, 0)] = h1[0] * h1[0] - h2[0] * h2[0];
            a[(2 * k + 1, 1)] = h1[1] * h1[1] - h2[1] * h2[1];
            rhs[2 * k + 1] = -(h1[2] * h1[2] - h2[2] * h2[2]);
        }
        let x = SVD::new(a, true, true).solve(&rhs, 1e-15).ok()?;
        (x[0] > 0.0 && x[1] > 0.0)
            .then(|| [x[0].sqrt().recip() / s, x[1].sqrt().recip() / s, c0x, c0y])
    };
    let valid = |k: &[f64; 4]| {
        k.iter().all(|v| v.is_finite())
            && (0.0..w as f64).contains(&k[2])
            && (0.0..h as f64).contains(&k[3])
            && (k[0] / k[1]).abs() > 0.2
            && (k[0] / k[1]).abs() < 5.0
    };
    general().filter(valid).or_else(|| centred().filter(valid))
}

/// Pose from a homography and intrinsics (r₁, r₂ from K⁻¹H, nearest rotation).
fn pose_from_homography(hm: &Matrix3<f64>, k: &[f64; 4]) -> Option<TargetPose> {
    let kinv = Matrix3::new(k[0], 0.0, k[2], 0.0, k[1], k[3], 0.0, 0.0, 1.0).try_inverse()?;
    let m = kinv * hm;
    let mut lam = 1.0 / m.column(0).norm();
    if (m.column(2) * lam).z < 0.0 {
        lam = -lam;
    }
    let r1: Vector3<f64> = m.column(0) * lam;
    let r2: Vector3<f64> = m.column(1) * lam;
    let t = m.column(2) * lam;
    let r = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
    let svd = r.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut rot = u * vt;
    if rot.determinant() < 0.0 {
        rot = -rot;
    }
    Some(TargetPose {
        r_ct: Rotation3::from_matrix_unchecked(rot),
        t_c: t,
    })
}

// ---------------------------------------------------------------- driver

/// Calibrates from `obs` (one entry per view, centres row-major over `grid`).
/// `grid.radius_m` is ignored; `opts.radius_m` or the area estimate is used.
pub fn calibrate(
    obs: &[ViewObservation],
    grid: &CircleGrid,
    width: usize,
    height: usize,
    opts: &CalibrationOptions,
) -> Result<CalibrationResult, CalibrationError> {
    let n = grid.rows * grid.cols;
    if obs.len() < 3 {
        return Err(CalibrationError::TooFewViews(obs.len()));
    }
    for (v, o) in obs.iter().enumerate() {
        if o.centres_px.len() != n || o.areas_px.len() != n {
            return Err(CalibrationError::BadView(v, o.centres_px.len(), n));
        }
    }
    let grid_t = grid.centres_t();
    let plane: Vec<Vector2<f64>> = grid_t.iter().map(|p| p.xy()).collect();
    let hs: Vec<Matrix3<f64>> = obs
        .iter()
        .map(|o| homography(&plane, &o.centres_px))
        .collect::<Option<_>>()
        .ok_or(CalibrationError::Init("a homography is degenerate"))?;
    let mut problem = Problem {
        obs,
        grid_t,
        width,
        height,
        lens: opts.lens,
        radius_m: opts.radius_m.unwrap_or(0.25 * grid.spacing_m),
    };
    // Start: Zhang's closed form when it gives a valid camera. Under strong
    // distortion (the DVC-1310C's 3.5× barrel) the homographies are not those of
    // any pinhole and it fails; then focal lengths f = fx = fy on a log grid with
    // the principal point at the image centre are tried, each refined for a few
    // iterations, and the lowest cost wins. Distortion starts at zero.
    let centre = (0.5 * (width as f64 - 1.0), 0.5 * (height as f64 - 1.0));
    let scale = width.max(height) as f64;
    let mut starts: Vec<[f64; 4]> = zhang_intrinsics(&hs, width, height).into_iter().collect();
    if starts.is_empty() {
        starts.extend((0..10).map(|k| {
            let f = scale * 0.5 * 1.5f64.powi(k);
            [f, f, centre.0, centre.1]
        }));
    }
    let first = if opts.lens == LensModel::Inverse {
        Space::Ideal
    } else {
        Space::Pixel(CentreModel::Point)
    };
    let mut best: Option<(f64, Vec<f64>)> = None;
    for k in &starts {
        let mut p = vec![k[0], k[1], k[2], k[3], 0.0, 0.0, 0.0, 0.0];
        let mut ok = true;
        for hm in &hs {
            match pose_from_homography(hm, k) {
                Some(pose) => p.extend_from_slice(&pose_params(&pose)),
                None => ok = false,
            }
        }
        if !ok || (starts.len() > 1 && problem.solve(&mut p, first, 10).is_err()) {
            continue;
        }
        if let Some(r) = problem.residuals(&p, first) {
            let cost: f64 = r.iter().map(|x| x * x).sum();
            if best.as_ref().is_none_or(|(c, _)| cost < *c) {
                best = Some((cost, p));
            }
        }
    }
    let Some((_, mut params)) = best else {
        return Err(CalibrationError::Init(
            "no starting camera projects the views",
        ));
    };
    let mut iterations = 0;
    if opts.lens == LensModel::Inverse {
        iterations += problem.solve(&mut params, Space::Ideal, opts.max_iterations)?;
    }
    iterations += problem.solve(
        &mut params,
        Space::Pixel(CentreModel::Point),
        opts.max_iterations,
    )?;
    if opts.centre_model != CentreModel::Point {
        if opts.radius_m.is_none() {
            problem.radius_m =
                estimate_radius(&problem, &params).ok_or(CalibrationError::Solve(
                    "the circle radius could not be estimated from the blob areas",
                ))?;
        }
        iterations += problem.solve(
            &mut params,
            Space::Pixel(opts.centre_model),
            opts.max_iterations,
        )?;
    }
    let space = Space::Pixel(opts.centre_model);
    let r = problem
        .residuals(&params, space)
        .ok_or(CalibrationError::Solve("the solution does not project"))?;
    let j = problem
        .jacobian(&params, &r, space)
        .ok_or(CalibrationError::Solve("the solution's Jacobian failed"))?;
    let dof = r.len().saturating_sub(params.len()).max(1);
    let ssr: f64 = r.iter().map(|x| x * x).sum();
    let cov = (j.transpose() * &j)
        .try_inverse()
        .ok_or(CalibrationError::Solve("the normal matrix is singular"))?
        * (ssr / dof as f64);
    let sd = |k: usize| cov[(k, k)].max(0.0).sqrt();
    let points = n * obs.len();
    let per_view_rms_px = r
        .chunks(2 * n)
        .map(|c| (c.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt())
        .collect();
    Ok(CalibrationResult {
        camera: camera_from(&params, width, height, opts.lens),
        sigma: IntrinsicsSigma {
            fx_px: sd(0),
            fy_px: sd(1),
            cx_px: sd(2),
            cy_px: sd(3),
            k1: sd(4),
            k2: sd(5),
            p1: sd(6),
            p2: sd(7),
        },
        rms_px: (ssr / points as f64).sqrt(),
        per_view_rms_px,
        poses: (0..obs.len())
            .map(|v| pose_from(&params[N_INTR + 6 * v..N_INTR + 6 * v + 6]))
            .collect(),
        radius_m: problem.radius_m,
        points,
        iterations,
    })
}

/// Radius from the median ratio of measured blob areas to the areas predicted
/// for a reference radius (area ∝ r² for small circles).
fn estimate_radius(problem: &Problem<'_>, params: &[f64]) -> Option<f64> {
    let r_ref = problem.radius_m;
    let cam = camera_from(params, problem.width, problem.height, problem.lens);
    let mut ratios = Vec::new();
    for (v, o) in problem.obs.iter().enumerate() {
        let pose = pose_from(&params[N_INTR + 6 * v..N_INTR + 6 * v + 6]);
        for (c_t, a) in problem.grid_t.iter().zip(&o.areas_px) {
            let (_, pred) = boundary_centroid(&cam, &pose, c_t, r_ref)?;
            ratios.push(a / pred);
        }
    }
    ratios.sort_by(f64::total_cmp);
    let med = *ratios.get(ratios.len() / 2)?;
    (med > 0.0 && med.is_finite()).then(|| r_ref * med.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::target::{TargetRender, render_target, standard_views};
    use crate::vision::blobs::{BlobParams, detect_dark_blobs, order_grid};

    fn observe(cam: &CameraModel, grid: &CircleGrid, pose: &TargetPose) -> ViewObservation {
        let img = render_target(cam, grid, pose, &TargetRender::default());
        let blobs = detect_dark_blobs(&img, cam.width, cam.height, &BlobParams::default());
        let centres: Vec<Vector2<f64>> = blobs.iter().map(|b| b.centre).collect();
        let order = order_grid(&centres, grid.rows, grid.cols).unwrap();
        ViewObservation {
            centres_px: order.iter().map(|&k| blobs[k].centre).collect(),
            areas_px: order.iter().map(|&k| blobs[k].area_px).collect(),
        }
    }

    #[test]
    fn homography_and_zhang_recover_a_pinhole_exactly() {
        let cam = CameraModel {
            cx: 330.0,
            cy: 228.0,
            fy: 610.0,
            ..CameraModel::pinhole(640, 480, 600.0)
        };
        let grid = CircleGrid {
            rows: 5,
            cols: 6,
            spacing_m: 0.05,
            radius_m: 0.01,
        };
        let views = standard_views(&cam, &grid, 5);
        let plane: Vec<Vector2<f64>> = grid.centres_t().iter().map(|p| p.xy()).collect();
        let hs: Vec<Matrix3<f64>> = views
            .iter()
            .map(|pose| {
                let img: Vec<Vector2<f64>> = grid
                    .centres_t()
                    .iter()
                    .map(|p| project_point(&cam, pose, p).unwrap())
                    .collect();
                homography(&plane, &img).unwrap()
            })
            .collect();
        let k = zhang_intrinsics(&hs, 640, 480).unwrap();
        for (a, b) in k.iter().zip([600.0, 610.0, 330.0, 228.0]) {
            assert!((a - b).abs() < 1e-6 * b, "{k:?}");
        }
        let pose = pose_from_homography(&hs[0], &k).unwrap();
        assert!((pose.t_c - views[0].t_c).norm() < 1e-8);
        assert!((pose.r_ct.matrix() - views[0].r_ct.matrix()).norm() < 1e-8);
    }

    #[test]
    fn conic_centre_is_the_exact_ellipse_centre_for_a_pinhole() {
        // A tilted circle, many boundary points: the polygon centroid of the image
        // converges to the conic's centre, which differs from the projected centre.
        let cam = CameraModel::pinhole(2000, 2000, 2000.0);
        let pose = TargetPose {
            r_ct: Rotation3::from_euler_angles(0.8, 0.3, 0.0),
            t_c: Vector3::new(-0.05, 0.02, 0.4),
        };
        let c_t = Vector3::new(0.03, -0.02, 0.0);
        let r = 0.02;
        let conic = conic_centre(&cam, &pose, &c_t, r).unwrap();
        let point = project_point(&cam, &pose, &c_t).unwrap();
        // Ellipse centre: midpoint of the boundary's extreme points along u and v
        // (for an ellipse the bounding box is centred on its centre).
        let pts: Vec<Vector2<f64>> = (0..20_000)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 20_000.0;
                project_point(
                    &cam,
                    &pose,
                    &(c_t + Vector3::new(a.cos(), a.sin(), 0.0) * r),
                )
                .unwrap()
            })
            .collect();
        let (umin, umax) = pts
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.x), b.max(p.x)));
        let (vmin, vmax) = pts
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.y), b.max(p.y)));
        let bbox = Vector2::new(0.5 * (umin + umax), 0.5 * (vmin + vmax));
        assert!((conic - bbox).norm() < 1e-3, "{conic} vs {bbox}");
        assert!(
            (conic - point).norm() > 0.2,
            "bias {}",
            (conic - point).norm()
        );
        // Without distortion the boundary centroid is the conic centre.
        let (b, _) = boundary_centroid(&cam, &pose, &c_t, r).unwrap();
        assert!((b - conic).norm() < 1e-3, "{b} vs {conic}");
    }

    #[test]
    fn the_boundary_model_predicts_rendered_dvc_centroids_and_the_point_model_does_not() {
        let cam = CameraModel::dvc1310c();
        let grid = CircleGrid {
            rows: 7,
            cols: 9,
            spacing_m: 0.03,
            radius_m: 0.009,
        };
        // A 45° view (index 5 of the standard set).
        let pose = standard_views(&cam, &grid, 6)[5];
        let o = observe(&cam, &grid, &pose);
        let err = |model| {
            let e: Vec<f64> = grid
                .centres_t()
                .iter()
                .zip(&o.centres_px)
                .map(|(c, m)| {
                    (predict_centre(&cam, &pose, c, grid.radius_m, model).unwrap() - m).norm()
                })
                .collect();
            let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
            (rms, e.iter().copied().fold(0.0, f64::max))
        };
        let (point, conic, boundary) = (
            err(CentreModel::Point),
            err(CentreModel::Conic),
            err(CentreModel::Boundary),
        );
        eprintln!(
            "centroid errors (rms, max) px: point {point:?}, conic {conic:?}, boundary {boundary:?}"
        );
        assert!(point.1 > 0.1, "the bias should be visible: {point:?}");
        assert!(boundary.0 < 0.03 && boundary.1 < 0.08, "{boundary:?}");
        assert!(boundary.0 < 0.5 * point.0);
    }
}
