//! Relative motion of a camera between two frames from point correspondences.
//!
//! Pipeline of [`estimate_motion`] (inputs: undistorted normalised image
//! coordinates `(x/z, y/z)`, camera frame x right, y down, z forward):
//! 1. MSAC on the essential matrix with the five-point solver (or the seed's
//!    normalised eight-point on 8-point samples), adaptive iteration count, seeded
//!    RNG, Sampson error; with a rotation prior (gyro-predicted rotation) also
//!    two-point translation hypotheses under the prior, and five-point hypotheses
//!    whose rotation is further than the gate from the prior are dropped;
//! 2. a least-squares eight-point re-fit on the inliers (kept when it scores better);
//! 3. decomposition into the four (R, t) and the cheirality vote;
//! 4. Levenberg–Marquardt on the inliers over SO(3) × S² (Sampson distances, plus
//!    the prior term), inliers re-selected once, covariance from the Jacobian
//!    scaled by the residual variance;
//! 5. degeneracy tests: a pure-rotation model (Kabsch) and a homography compete
//!    with E by GRIC; a median derotated parallax below `min_parallax` also means
//!    no translation.
//!
//! Output pose convention (the `georef vo` CSV): `q_c0_c1` rotates camera-1
//! coordinates into camera-0 coordinates; `t_c0` is the unit direction of camera
//! 1's centre in camera-0 coordinates.
//!
//! Covariance: 5×5 over `[δθ (3); δt (2)]`: `δθ` is the small-angle rotation error
//! in camera-0 axes (`R_true = exp([δθ]×) R_est`) and `δt` the translation-direction
//! error in the tangent basis of [`translation_tangent_basis`] at `t_c0`
//! (`t_true ≈ normalise(t + b1 δt₁ + b2 δt₂)`; for forward motion `b1 ≈ x̂`,
//! `b2 ≈ ŷ`). Blocks that the data do not determine (the translation when there is
//! none, everything when there are too few points) are set to
//! [`UNINFORMATIVE_VARIANCE`].

pub mod degeneracy;
pub mod five_point;
pub mod geometry;
pub mod ransac;
pub mod refine;
pub mod smoothing;
pub mod synthetic;

pub use ransac::{DirectionGate, MinimalSolver};
pub use refine::{pose_error, translation_tangent_basis};

use degeneracy::{fit_homography, fit_rotation, gric, transfer_error};
use geometry::{best_decomposition, eight_point, essential_from_c0_c1, sampson, to_c0_c1};
use nalgebra::{Matrix3, Matrix5, Rotation3, Unit, UnitQuaternion, Vector2, Vector3};
use ransac::{RansacParams, RansacPrior, ransac_essential, score};
use refine::{RotationPrior, refine};

/// Variance [rad²] reported for error components the data do not determine.
pub const UNINFORMATIVE_VARIANCE: f64 = 10.0;

/// Transfer-error threshold of the point-to-point models (rotation, homography)
/// relative to the Sampson threshold: a 2-D transfer error over both images' noise
/// has `|e|²/(2σ²) ~ χ²₂`, the Sampson distance `r²/σ² ~ χ²₁`; 1.6 gives both the
/// same false-rejection rate at a 3σ Sampson threshold.
const TRANSFER_THRESHOLD_FACTOR: f64 = 1.6;

/// Externally studentised Sampson residual above which an inlier is dropped after
/// a refinement round (a χ²₁ tail of 5e-4).
const STUDENTIZED_CUTOFF: f64 = 3.5;

/// Options of [`estimate_motion`].
#[derive(Debug, Clone)]
pub struct MotionOptions {
    /// Inlier threshold on the |Sampson distance|, in normalised image units
    /// (pixels divided by the focal length in pixels). Default 2e-3: 1.4 px at
    /// f = 700 px, about 3σ for 0.5 px noise.
    pub threshold: f64,
    /// Maximum RANSAC samples.
    pub max_iterations: usize,
    /// RANSAC confidence of having drawn one all-inlier sample.
    pub confidence: f64,
    /// Fewer inliers than this: status [`MotionStatus::TooFewInliers`].
    pub min_inliers: usize,
    /// Gyro-predicted `q_c0_c1` and its 1σ [rad] per axis: RANSAC hypotheses
    /// gate and two-point sampler, and a prior term in the refinement.
    pub rotation_prior: Option<(UnitQuaternion<f64>, f64)>,
    /// RANSAC drops five-point hypotheses whose rotation is further than
    /// `prior_gate_sigmas · σ + prior_gate_floor_rad` from the prior.
    pub prior_gate_sigmas: f64,
    /// See `prior_gate_sigmas` [rad].
    pub prior_gate_floor_rad: f64,
    /// Where camera 1's centre is expected (a road vehicle's camera keeps moving
    /// along its recent direction): RANSAC hypotheses outside the cone are dropped,
    /// and a refined direction outside it is [`MotionStatus::InconsistentDirection`].
    pub direction_gate: Option<DirectionGate>,
    /// Seed of the deterministic RANSAC RNG.
    pub seed: u64,
    /// Minimal solver for the RANSAC hypotheses.
    pub solver: MinimalSolver,
    /// Run the non-linear refinement (else the covariance is uninformative).
    pub refine: bool,
    /// Levenberg–Marquardt iteration cap.
    pub max_refine_iterations: usize,
    /// Median parallax after derotation by the rotation-only fit below which the
    /// motion is reported as [`MotionStatus::NoTranslation`] [normalised units;
    /// default 1e-3: 0.7 px at f = 700 px].
    pub min_parallax: f64,
    /// Planar: the homography must be preferred by GRIC and explain at least this
    /// fraction of the essential-matrix inliers.
    pub planar_inlier_ratio: f64,
    /// 1σ per axis added in quadrature to the rotation covariance [rad per unit of
    /// normalised image coordinates, i.e. a shift common to all tracks]. The
    /// residual-based covariance assumes independent track errors; the shared part
    /// (texture, exposure and pyramid effects that move every track alike) does not
    /// average out with the number of tracks. See `rotation_floor_px` in docs/vision.md
    /// for how it was measured.
    pub rotation_sigma_floor: f64,
}

impl Default for MotionOptions {
    fn default() -> Self {
        Self {
            threshold: 2e-3,
            max_iterations: 1000,
            confidence: 0.999,
            min_inliers: 15,
            rotation_prior: None,
            prior_gate_sigmas: 5.0,
            prior_gate_floor_rad: 0.5f64.to_radians(),
            direction_gate: None,
            seed: 0x005e_ed0f_e55e,
            solver: MinimalSolver::FivePoint,
            refine: true,
            max_refine_iterations: 20,
            min_parallax: 1e-3,
            planar_inlier_ratio: 0.9,
            rotation_sigma_floor: 0.0,
        }
    }
}

/// Outcome class of [`estimate_motion`]; `Display` gives the CSV word.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotionStatus {
    /// A well-determined rotation and translation direction.
    Ok,
    /// The parallax is too small for a translation direction: the rotation is
    /// the rotation-only fit, the translation is not determined.
    NoTranslation,
    /// A homography explains the inliers (planar scene): the pose is the
    /// essential-matrix estimate, which may be the wrong one of the two planar
    /// solutions; the homography is not decomposed.
    Planar,
    /// Not enough correspondences or inliers.
    TooFewInliers,
    /// Three-view line motion: the inlier lines leave a rotation unobserved (all
    /// parallel in 3-D, or all in one plane through the cameras) and the points do
    /// not make up for it; the pose is reported with its (large) covariance.
    DegenerateLines,
    /// The translation direction is far from where the camera was heading (see
    /// [`MotionOptions::direction_gate`]): most likely the features of a moving
    /// object outvoted a thinned-out background. Not to be used.
    InconsistentDirection,
}

impl MotionStatus {
    /// The CSV word.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::NoTranslation => "no translation",
            Self::Planar => "planar",
            Self::TooFewInliers => "too few inliers",
            Self::DegenerateLines => "degenerate lines",
            Self::InconsistentDirection => "inconsistent direction",
        }
    }
}

impl std::fmt::Display for MotionStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Relative pose of camera frame 1 in camera frame 0.
#[derive(Debug, Clone)]
pub struct RelativeMotion {
    /// Rotates camera-1 coordinates into camera-0 coordinates.
    pub q_c0_c1: UnitQuaternion<f64>,
    /// Unit direction of camera 1's centre in camera-0 coordinates.
    pub t_c0: Unit<Vector3<f64>>,
    /// Inlier mask over the input correspondences.
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub n_inliers: usize,
    /// Covariance of `[δθ (3, camera-0 axes); δt (2, tangent basis)]` (module doc).
    pub covariance: Matrix5<f64>,
    /// Degenerate case detected, or `Ok`.
    pub status: MotionStatus,
}

/// Intermediate figures of one [`estimate_motion_with_diagnostics`] call.
#[derive(Debug, Clone, Default)]
pub struct MotionDiagnostics {
    /// Correspondences with finite coordinates.
    pub n_valid: usize,
    /// RANSAC samples drawn.
    pub ransac_iterations: usize,
    /// Inliers of the essential matrix after refinement.
    pub n_inliers_essential: usize,
    /// Inliers of the rotation-only model.
    pub n_inliers_rotation: usize,
    /// Inliers of the homography.
    pub n_inliers_homography: usize,
    /// GRIC of E, pure rotation and homography (`NaN`-free; `f64::INFINITY` when
    /// the model could not be fitted).
    pub gric: [f64; 3],
    /// Median transfer error of the E inliers under the rotation-only fit [normalised].
    pub median_parallax: f64,
    /// Residual standard deviation of the Sampson distances [normalised].
    pub sigma: f64,
    /// Levenberg–Marquardt iterations (all rounds).
    pub refine_iterations: usize,
}

/// Estimates the relative motion; see the module doc. Never returns NaN.
pub fn estimate_motion(
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    opts: &MotionOptions,
) -> RelativeMotion {
    estimate_motion_with_diagnostics(x0, x1, opts).0
}

fn uninformative_covariance(rot_sigma: Option<f64>) -> Matrix5<f64> {
    let mut p = Matrix5::identity() * UNINFORMATIVE_VARIANCE;
    if let Some(s) = rot_sigma {
        for k in 0..3 {
            p[(k, k)] = s * s;
        }
    }
    p
}

fn finite_motion(m: &RelativeMotion) -> bool {
    m.q_c0_c1.coords.iter().all(|v| v.is_finite())
        && m.t_c0.iter().all(|v| v.is_finite())
        && m.covariance.iter().all(|v| v.is_finite())
}

/// Rotation-only refinement: Gauss–Newton on the transfer errors `x0 − π(R x1)` of
/// `idx` (plus the prior term), perturbation `R ← exp([δθ]×) R`. Returns the rotation
/// and its 3×3 covariance (residual variance from `Σ|e|²/(2n − 3)`).
fn refine_rotation(
    r0: &Matrix3<f64>,
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    idx: &[usize],
    prior: Option<&RotationPrior>,
) -> Option<(Matrix3<f64>, nalgebra::Matrix3<f64>)> {
    if idx.len() < 3 {
        return None;
    }
    let res = |r: &Matrix3<f64>, i: usize| -> Vector2<f64> {
        let p = r * geometry::homog(&x1[i]);
        if p.z > 1e-9 {
            x0[i] - Vector2::new(p.x / p.z, p.y / p.z)
        } else {
            Vector2::new(1e3, 1e3)
        }
    };
    let mut r = *r0;
    let dof = (2 * idx.len() - 3) as f64;
    let mut info = Matrix3::zeros();
    for _ in 0..5 {
        let s2 = (idx.iter().map(|&i| res(&r, i).norm_squared()).sum::<f64>() / dof).max(1e-24);
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        const H: f64 = 1e-7;
        for &i in idx {
            let e = res(&r, i);
            let mut j = nalgebra::Matrix2x3::zeros();
            for k in 0..3 {
                let mut d = Vector3::zeros();
                d[k] = H;
                let rp = Rotation3::from_scaled_axis(d).matrix() * r;
                let rm = Rotation3::from_scaled_axis(-d).matrix() * r;
                j.set_column(k, &((res(&rp, i) - res(&rm, i)) / (2.0 * H)));
            }
            h += j.transpose() * j / s2;
            g += j.transpose() * e / s2;
        }
        if let Some(p) = prior {
            let rp = Rotation3::from_matrix_unchecked(r * p.r_c0_c1.transpose()).scaled_axis();
            h += Matrix3::identity() / (p.sigma * p.sigma);
            g += rp / (p.sigma * p.sigma);
        }
        info = h;
        let d = h.cholesky()?.solve(&(-g));
        r = Rotation3::from_scaled_axis(d).matrix() * r;
        if d.norm() < 1e-12 {
            break;
        }
    }
    let cov = info.try_inverse()?;
    Some((r, (cov + cov.transpose()) * 0.5))
}

/// Rounds of [`polish`].
const POLISH_ROUNDS: usize = 3;
/// Levenberg–Marquardt iterations per [`polish`] round.
const POLISH_LM_ITERATIONS: usize = 5;

/// Sampson refinement of hypothesis `e` on its inliers, re-scored, repeated
/// while the MSAC cost falls. Returns `(e, cost, mask, n_inliers)`, or `None`
/// when `e` does not decompose or has too few inliers to refine.
fn polish(
    e: &Matrix3<f64>,
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    valid: &[usize],
    th: f64,
) -> Option<(Matrix3<f64>, f64, Vec<bool>, usize)> {
    let (mut cost, mut mask, mut n) = score(e, x0, x1, valid, th);
    let mut e = *e;
    for _ in 0..POLISH_ROUNDS {
        let idx: Vec<usize> = valid.iter().copied().filter(|&i| mask[i]).collect();
        if idx.len() < 16 {
            break;
        }
        let Some((r10, t1, _)) = best_decomposition(&e, x0, x1, &idx) else {
            break;
        };
        let (r, c) = to_c0_c1(&r10, &t1);
        let Some(rf) = refine(&r, &c, x0, x1, &idx, None, POLISH_LM_ITERATIONS) else {
            break;
        };
        let e2 = essential_from_c0_c1(&rf.r, &rf.c);
        let (c2, m2, n2) = score(&e2, x0, x1, valid, th);
        if c2 >= cost {
            break;
        }
        (e, cost, mask, n) = (e2, c2, m2, n2);
    }
    Some((e, cost, mask, n))
}

/// [`estimate_motion`] with the intermediate figures.
pub fn estimate_motion_with_diagnostics(
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    opts: &MotionOptions,
) -> (RelativeMotion, MotionDiagnostics) {
    let n = x0.len().min(x1.len());
    let valid: Vec<usize> = (0..n)
        .filter(|&i| {
            x0[i]
                .iter()
                .chain(x1[i].iter())
                .all(|v| v.is_finite() && v.abs() < 1e6)
        })
        .collect();
    let mut diag = MotionDiagnostics {
        n_valid: valid.len(),
        gric: [f64::INFINITY; 3],
        ..Default::default()
    };
    let prior = opts
        .rotation_prior
        .filter(|(q, s)| q.coords.iter().all(|v| v.is_finite()) && s.is_finite() && *s > 0.0)
        .map(|(q, s)| RotationPrior {
            r_c0_c1: q.to_rotation_matrix().into_inner(),
            sigma: s,
        });
    let fallback = |inliers: Vec<bool>| -> RelativeMotion {
        let n_inliers = inliers.iter().filter(|b| **b).count();
        RelativeMotion {
            q_c0_c1: prior.map_or_else(UnitQuaternion::identity, |p| {
                UnitQuaternion::from_matrix(&p.r_c0_c1)
            }),
            t_c0: Unit::new_unchecked(Vector3::z()),
            inliers,
            n_inliers,
            covariance: uninformative_covariance(prior.map(|p| p.sigma)),
            status: MotionStatus::TooFewInliers,
        }
    };
    let th = opts.threshold.abs().max(1e-12);
    let min_sample = match opts.solver {
        MinimalSolver::FivePoint => 5,
        MinimalSolver::EightPoint => 8,
    };
    if valid.len() < min_sample.max(6) {
        return (fallback(vec![false; n]), diag);
    }

    // Pure-rotation competitor (cheap; needed by the degeneracy test).
    let th_transfer = th * TRANSFER_THRESHOLD_FACTOR;
    let rot = fit_rotation(
        x0,
        x1,
        &valid,
        th_transfer,
        opts.seed ^ 0x0123_4567,
        prior.map(|p| p.r_c0_c1),
    );

    let params = RansacParams {
        threshold: th,
        max_iterations: opts.max_iterations.max(1),
        confidence: opts.confidence.clamp(0.5, 1.0 - 1e-12),
        seed: opts.seed,
        solver: opts.solver,
        direction_gate: opts.direction_gate,
    };
    let rprior = prior.map(|p| RansacPrior {
        r_c0_c1: p.r_c0_c1,
        gate_rad: opts.prior_gate_sigmas * p.sigma + opts.prior_gate_floor_rad,
    });
    let ransac = ransac_essential(x0, x1, &valid, &params, rprior.as_ref());
    let Some(rs) = ransac else {
        return (fallback(vec![false; n]), diag);
    };
    diag.ransac_iterations = rs.iterations;

    // The best few distinct hypotheses are each polished (Sampson refinement on
    // their inliers, re-scored) and the lowest polished cost wins: a minimal
    // sample fits its own noise, and under forward motion the best raw
    // hypothesis can lie in the wrong basin of the rotation–translation valley
    // (0.26° off, found by proptest in CI). Local optimisation as in Chum, Matas
    // & Kittler's LO-RANSAC, applied after sampling so the loop stays cheap.
    let (mut e, mut mask, mut n_in, mut best_cost) = (rs.e, rs.inliers, rs.n_inliers, rs.cost);
    for (_, cand) in &rs.candidates {
        if let Some((pe, pc, pm, pn)) = polish(cand, x0, x1, &valid, th)
            && pc < best_cost
        {
            (e, best_cost, mask, n_in) = (pe, pc, pm, pn);
        }
    }

    // Least-squares eight-point re-fit on the inliers.
    if n_in >= 8 {
        let (a, b): (Vec<_>, Vec<_>) = (0..n).filter(|&i| mask[i]).map(|i| (x0[i], x1[i])).unzip();
        if let Some(e8) = eight_point(&a, &b) {
            let (c8, m8, k8) = score(&e8, x0, x1, &valid, th);
            if c8 < best_cost {
                e = e8;
                mask = m8;
                n_in = k8;
            }
        }
    }
    let idx: Vec<usize> = (0..n).filter(|&i| mask[i]).collect();
    let Some((r10, t1, _)) = best_decomposition(&e, x0, x1, &idx) else {
        return (fallback(mask), diag);
    };
    let (mut r, mut c) = to_c0_c1(&r10, &t1);
    let mut cov: Option<Matrix5<f64>> = None;
    let mut sigma = {
        let s: f64 = idx
            .iter()
            .map(|&i| sampson(&e, &x0[i], &x1[i]).powi(2))
            .sum();
        (s / (idx.len().saturating_sub(5).max(1)) as f64).sqrt()
    };
    if opts.refine {
        let mut idx = idx.clone();
        for _round in 0..4 {
            let Some(rf) = refine(
                &r,
                &c,
                x0,
                x1,
                &idx,
                prior.as_ref(),
                opts.max_refine_iterations,
            ) else {
                break;
            };
            diag.refine_iterations += rf.iterations;
            r = rf.r;
            c = rf.c;
            cov = Some(rf.covariance);
            sigma = rf.sigma;
            let (_, mut m2, _) = score(&essential_from_c0_c1(&r, &c), x0, x1, &valid, th);
            // Leverage check: drop correspondences whose leave-one-out residual is
            // far out although the fitted one is small (the fit bent to them).
            for (k, &i) in idx.iter().enumerate() {
                if rf.studentized[k].abs() > STUDENTIZED_CUTOFF {
                    m2[i] = false;
                }
            }
            let same = m2 == mask;
            mask = m2;
            idx = (0..n).filter(|&i| mask[i]).collect();
            n_in = idx.len();
            if same {
                break;
            }
        }
    }
    diag.n_inliers_essential = n_in;
    diag.sigma = sigma;

    // Model selection. Noise scale: robust (median) from the E inliers' Sampson
    // distances, floored so that noise-free data do not make every model "bad".
    let e_fin = essential_from_c0_c1(&r, &c);
    let mut r2: Vec<f64> = (0..n)
        .filter(|&i| mask[i])
        .map(|i| sampson(&e_fin, &x0[i], &x1[i]).powi(2))
        .collect();
    r2.sort_by(f64::total_cmp);
    let med = r2.get(r2.len() / 2).copied().unwrap_or(0.0);
    let s2 = (med / 0.455).max((th / 30.0).powi(2));
    // GRIC over the E inliers: outliers of every model would otherwise favour the
    // model with the lower cap (E) by their sheer number.
    let gidx: Vec<usize> = (0..n).filter(|&i| mask[i]).collect();
    let nv = gidx.len().max(1);
    let g_e = gric(
        gidx.iter()
            .map(|&i| sampson(&e_fin, &x0[i], &x1[i]).powi(2) / s2),
        nv,
        3,
        5,
    );
    let g_r = rot.as_ref().map_or(f64::INFINITY, |m| {
        gric(
            gidx.iter()
                .map(|&i| transfer_error(&m.m, &x0[i], &x1[i]).powi(2) / (2.0 * s2)),
            nv,
            2,
            3,
        )
    });
    let mut parallax: Vec<f64> = rot.as_ref().map_or_else(Vec::new, |m| {
        (0..n)
            .filter(|&i| mask[i])
            .map(|i| transfer_error(&m.m, &x0[i], &x1[i]))
            .collect()
    });
    parallax.sort_by(f64::total_cmp);
    diag.median_parallax = parallax
        .get(parallax.len() / 2)
        .copied()
        .unwrap_or(f64::INFINITY);
    diag.n_inliers_rotation = rot.as_ref().map_or(0, |m| m.n_inliers);
    let no_translation = rot
        .as_ref()
        .is_some_and(|m| m.n_inliers >= opts.min_inliers)
        && (g_r < g_e || diag.median_parallax < opts.min_parallax);

    let mut status = MotionStatus::Ok;
    let mut g_h = f64::INFINITY;
    if no_translation {
        status = MotionStatus::NoTranslation;
    } else {
        let h = fit_homography(x0, x1, &valid, th_transfer, opts.seed ^ 0x89ab_cdef);
        if let Some(h) = &h {
            g_h = gric(
                gidx.iter()
                    .map(|&i| transfer_error(&h.m, &x0[i], &x1[i]).powi(2) / (2.0 * s2)),
                nv,
                2,
                8,
            );
            diag.n_inliers_homography = h.n_inliers;
            let explained = (0..n).filter(|&i| mask[i] && h.inliers[i]).count();
            if g_h < g_e && explained as f64 >= opts.planar_inlier_ratio * n_in as f64 {
                status = MotionStatus::Planar;
            }
        }
    }
    diag.gric = [g_e, g_r, g_h];
    if n_in < opts.min_inliers && status != MotionStatus::NoTranslation {
        // Too few to trust: the prior (or identity) with an uninformative
        // covariance, never a pose fitted to a handful of points.
        return (fallback(mask), diag);
    }

    if status == MotionStatus::Ok && opts.direction_gate.is_some_and(|g| !g.admits(&c)) {
        status = MotionStatus::InconsistentDirection;
    }
    if !r.iter().chain(c.iter()).all(|v| v.is_finite()) {
        // `from_matrix` below iterates, and never ends on a non-finite matrix.
        return (fallback(vec![false; n]), diag);
    }
    let mut out = RelativeMotion {
        q_c0_c1: UnitQuaternion::from_matrix(&r),
        t_c0: Unit::new_normalize(c),
        inliers: mask,
        n_inliers: n_in,
        covariance: cov.unwrap_or_else(|| uninformative_covariance(None)),
        status,
    };
    if status == MotionStatus::NoTranslation
        && let Some(m) = &rot
    {
        let ridx: Vec<usize> = (0..n).filter(|&i| m.inliers[i]).collect();
        let (rr, rc) = refine_rotation(&m.m, x0, x1, &ridx, prior.as_ref())
            .filter(|(rr, _)| rr.iter().all(|v| v.is_finite()))
            .unwrap_or((m.m, Matrix3::identity() * UNINFORMATIVE_VARIANCE));
        out.q_c0_c1 = UnitQuaternion::from_matrix(&rr);
        let mut p = uninformative_covariance(None);
        p.fixed_view_mut::<3, 3>(0, 0).copy_from(&rc);
        out.covariance = p;
        out.inliers = m.inliers.clone();
        out.n_inliers = m.n_inliers;
    }
    if !finite_motion(&out) {
        return (fallback(vec![false; n]), diag);
    }
    let floor = opts.rotation_sigma_floor.powi(2);
    if floor.is_finite() && floor > 0.0 {
        for k in 0..3 {
            out.covariance[(k, k)] += floor;
        }
    }
    (out, diag)
}

#[cfg(test)]
mod tests;
