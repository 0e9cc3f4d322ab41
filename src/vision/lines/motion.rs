//! Three-view motion from line triples, alone or jointly with point
//! correspondences (issue 9; the seed's Taylor–Kriegman path, Appendix A).
//!
//! Unknowns (11): `R_c0_c1`, `R_c0_c2` on SO(3), the unit direction `c1_c0` on S²
//! (it fixes the monocular scale) and `c2_c0` in R³. Perturbations, also the
//! coordinates of the covariance: `R_i ← exp([δθᵢ]×) R_i` (camera-0 axes),
//! `c1 ← normalise(c1 + b1 δc1₁ + b2 δc1₂)` with
//! [`translation_tangent_basis`]`(c1)`, `c2 ← c2 + δc2`; order
//! `[δθ1, δθ2, δc1, δc2]`.
//!
//! Line residual. A triple has six measured degrees of freedom (two per image
//! line) and a 3-D line four, so it carries two independent constraints. We use
//! one line transfer per triple ([`super::transfer`]: the line predicted in view i
//! from views j and k), the view pair chosen with the widest angle between the
//! back-projected planes; the residual is the perpendicular distance of view i's
//! two observed endpoints from the predicted line. The prediction carries the
//! noise of views j and k, so the residual is whitened by its first-order
//! covariance `σ² (I + J_o J_oᵀ)` (`J_o`: derivative with respect to the four
//! perpendicular endpoint offsets of views j and k). This is the line analogue of
//! the Sampson distance: first-order equal to the maximum-likelihood (Taylor–
//! Kriegman) bundle over the 3-D lines, but without four structure unknowns per
//! line, so the normal equations stay 11×11; stacking all three transfers instead
//! would count the two constraints three times and make the covariance
//! over-confident. Lines near an epipolar plane (all three planes nearly one: the
//! seed's "lines through the epipole", e.g. lane edges parallel to the motion) get
//! a large `J_o` and so little weight; below `min_plane_sin` the triple is left out.
//!
//! Point residuals: Sampson distances of pair (0,1) and pair (1,2), the latter with
//! the relative pose `R_c1_c2 = R1ᵀ R2`, `c2_c1 = R1ᵀ (c2 − c1)`.
//!
//! Estimation: Cauchy-weighted Levenberg–Marquardt (IRLS), noise scales per group
//! (lines, points) re-estimated robustly each round, inliers re-selected after each
//! convergence by the studentised residual (leverage-corrected, as the point
//! estimator) and the fit repeated until the inlier set is stable. The covariance
//! is the inverse information at the solution with each group's residual variance.
//! A rotation-only model (all centres equal: `l_i ∝ R_iᵀ R_0 l_0`) competes by GRIC;
//! a rotation left unobserved (smallest eigenvalue of the rotation block of the
//! information with the translation marginalised, relative to the largest) is
//! reported as [`MotionStatus::DegenerateLines`].

use super::{LineObs, LineTriple, ThreeViewPose, transfer, transfer_rotation_only};
use crate::vision::motion::geometry::{essential_from_c0_c1, sampson};
use crate::vision::motion::{
    MotionStatus, UNINFORMATIVE_VARIANCE, pose_error, translation_tangent_basis,
};
use nalgebra::{
    DMatrix, DVector, Matrix2, Matrix3, Matrix4, Matrix5, Rotation3, SMatrix, SVector, Unit,
    UnitQuaternion, Vector2, Vector3, Vector4,
};

type Vec11 = SVector<f64, 11>;
type Mat11 = SMatrix<f64, 11, 11>;

/// Options of [`estimate_three_view`]. Normalised units are pixels divided by
/// the focal length in pixels.
#[derive(Debug, Clone)]
pub struct LineMotionOptions {
    /// A transfer whose two back-projected planes meet at less than this sine is
    /// not used (the line lies nearly in the epipolar plane); a triple with no
    /// usable transfer is left out. Default 5e-3 (0.29°). Above it the whitening
    /// by `J_o` gives a line the weight its conditioning deserves: lane edges and
    /// curbs parallel to the motion are the best observers of the rotation a road
    /// scene has (their images turn with the camera only) and carry the direction
    /// of travel. A floor of 0.02 left them out: lines alone on seed-sr26's first
    /// 199 pairs 0.103° → 0.028° median. The matcher's 2e-3 floor does a little
    /// better on rotation (0.026°) but its near-degenerate transfers lift the
    /// Monte Carlo NEES of points and lines jointly to 4.26, out of the test's
    /// 2.2–4.2 band (5e-3: 4.12, still overconfident; 0.02: 3.23).
    pub min_plane_sin: f64,
    /// Fewer inlier line triples than this (and too few points): status
    /// [`MotionStatus::TooFewInliers`]. Default 8.
    pub min_lines: usize,
    /// Fewer inlier point correspondences than this in either pair (and too few
    /// lines): [`MotionStatus::TooFewInliers`]. Default 15, as the point estimator.
    pub min_points: usize,
    /// Levenberg–Marquardt iteration cap per round.
    pub max_iterations: usize,
    /// Inlier re-selection rounds (each followed by a re-convergence).
    pub max_rounds: usize,
    /// Tail probability of the χ² test on the studentised residual that decides
    /// an inlier (per triple χ²₂, per point χ²₁). Default 1e-3.
    pub outlier_tail: f64,
    /// Lower bound of the noise scales [normalised units]: of the robust weights,
    /// the inlier tests and the covariance, so that a fit not yet converged on
    /// (nearly) noise-free data does not reject the residuals it has yet to fit.
    /// Default 2e-4 (0.14 px at 700 px).
    pub min_sigma: f64,
    /// The rotation is reported unobserved ([`MotionStatus::DegenerateLines`])
    /// when the smallest eigenvalue of its information (translation marginalised,
    /// priors excluded) is below this fraction of the largest, or when the whole
    /// information in correlation form has an eigenvalue below it. Default 1e-6:
    /// an axis known 1000× worse than the best one (well-spread road scenes
    /// measure 1e-4…1e-3 with lines alone, parallel lines 1e-10 and below).
    pub degenerate_ratio: f64,
    /// 1σ per axis [rad] added in quadrature to the variances of δθ1 and δθ2 (see
    /// `MotionOptions::rotation_sigma_floor`: the error common to all features that
    /// does not average out with their number).
    pub rotation_sigma_floor: f64,
    /// The rotation-only model is not fitted (no GRIC) when the median
    /// rotation-only residual of the full model's point inliers at its rotations
    /// exceeds this many point noise σ: the translation is beyond doubt. Lines
    /// alone always go through GRIC; `f64::INFINITY` always does. Default 30.
    pub rotation_model_parallax: f64,
}

impl Default for LineMotionOptions {
    fn default() -> Self {
        Self {
            min_plane_sin: 5e-3,
            min_lines: 8,
            min_points: 15,
            max_iterations: 30,
            max_rounds: 6,
            outlier_tail: 1e-3,
            min_sigma: 2e-4,
            degenerate_ratio: 1e-6,
            rotation_sigma_floor: 0.0,
            rotation_model_parallax: 30.0,
        }
    }
}

/// Input of [`estimate_three_view`].
#[derive(Debug, Clone, Copy)]
pub struct ThreeViewInput<'a> {
    pub lines: &'a [LineTriple],
    /// Point correspondences (ideal normalised coords) of views (0,1) and (1,2); may be empty.
    pub points_01: (&'a [Vector2<f64>], &'a [Vector2<f64>]),
    pub points_12: (&'a [Vector2<f64>], &'a [Vector2<f64>]),
    /// Optional rotation priors (gyro): q_c0_c1, q_c1_c2 with 1σ [rad] per axis.
    pub prior_01: Option<(UnitQuaternion<f64>, f64)>,
    pub prior_12: Option<(UnitQuaternion<f64>, f64)>,
    /// The point estimator found translation in both pairs (its own model
    /// selection, over hundreds of tracks): the rotation-only model does not
    /// compete. Lines parallel to the motion fit it as well as the full model, so
    /// for lines alone GRIC would otherwise count every lane edge as evidence of
    /// a camera at rest.
    pub translation_seen: bool,
}

/// Result of [`estimate_three_view`].
#[derive(Debug, Clone)]
pub struct ThreeViewMotion {
    pub pose: ThreeViewPose,
    /// Covariance of the 11 parameters (δθ1, δθ2 in camera-0 axes: R_true = exp([δθ]×) R_est; δc1 in the tangent basis of
    /// translation_tangent_basis(c1); δc2 3 components), zero-motion / unobserved blocks = UNINFORMATIVE_VARIANCE.
    pub covariance: SMatrix<f64, 11, 11>,
    pub line_inliers: Vec<bool>,
    pub point_inliers_01: Vec<bool>,
    pub point_inliers_12: Vec<bool>,
    pub status: MotionStatus,
    /// RMS of the whitened line residuals of the inliers [normalised units]
    /// (0 without line inliers).
    pub rms_line: f64,
    /// Levenberg–Marquardt iterations (all rounds, both models).
    pub iterations: usize,
}

/// Estimation state (see the module doc).
#[derive(Debug, Clone, Copy)]
struct State {
    r1: Matrix3<f64>,
    r2: Matrix3<f64>,
    c1: Vector3<f64>,
    c2: Vector3<f64>,
}

impl State {
    fn pose(&self) -> ThreeViewPose {
        ThreeViewPose {
            r_c0_c1: Rotation3::from_matrix_unchecked(self.r1),
            r_c0_c2: Rotation3::from_matrix_unchecked(self.r2),
            c1_c0: self.c1,
            c2_c0: self.c2,
        }
    }

    fn retract(&self, d: &Vec11) -> State {
        let exp = |v: Vector3<f64>| *Rotation3::from_scaled_axis(v).matrix();
        let c1 = if self.c1.norm() > 0.0 {
            let (b1, b2) = translation_tangent_basis(&self.c1);
            (self.c1 + b1 * d[6] + b2 * d[7]).normalize()
        } else {
            self.c1
        };
        State {
            r1: exp(d.fixed_rows::<3>(0).into_owned()) * self.r1,
            r2: exp(d.fixed_rows::<3>(3).into_owned()) * self.r2,
            c1,
            c2: self.c2 + d.fixed_rows::<3>(8),
        }
    }

    /// Pose of pair (1,2) in the `RelativeMotion` conventions: `R_c1_c2` and camera
    /// 2's centre in camera 1 (not normalised).
    fn pair12(&self) -> (Matrix3<f64>, Vector3<f64>) {
        (
            self.r1.transpose() * self.r2,
            self.r1.transpose() * (self.c2 - self.c1),
        )
    }
}

/// `log` of a rotation matrix as a rotation vector; robust near the identity
/// (where `acos` of a trace rounded above 3 would give NaN).
pub(crate) fn log_so3(m: &Matrix3<f64>) -> Vector3<f64> {
    let w = Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    ) * 0.5;
    let s = w.norm();
    let c = (0.5 * (m.trace() - 1.0)).clamp(-1.0, 1.0);
    let angle = s.atan2(c);
    if s < 1e-12 {
        if c > 0.0 {
            return w;
        }
        // Half a turn: the axis from the symmetric part.
        return Rotation3::from_matrix(m).scaled_axis();
    }
    w * (angle / s)
}

/// One residual block.
#[derive(Debug, Clone, Copy)]
enum Kind {
    /// Triple `t` transferred into view `i` (2 residuals).
    Line {
        t: usize,
        i: usize,
    },
    /// Triple `t` under the rotation-only model: view 0 transferred into views 1, 2 (4).
    RotLine {
        t: usize,
    },
    /// Sampson distance of point `p` of pair (0,1) / (1,2) (1).
    P01(usize),
    P12(usize),
    /// Rotation-only transfer error of point `p` of pair (0,1) / (1,2) (2).
    RotP01(usize),
    RotP12(usize),
}

#[derive(Debug, Clone, Copy)]
struct Block {
    kind: Kind,
    /// Whitening `L⁻¹` of the residual's covariance `σ² L Lᵀ` (top-left `dim`).
    w: Matrix4<f64>,
}

impl Block {
    fn new(kind: Kind) -> Self {
        Block {
            kind,
            w: Matrix4::identity(),
        }
    }
    fn dim(&self) -> usize {
        match self.kind {
            Kind::Line { .. } | Kind::RotP01(_) | Kind::RotP12(_) => 2,
            Kind::RotLine { .. } => 4,
            Kind::P01(_) | Kind::P12(_) => 1,
        }
    }
    /// 0 lines, 1 points.
    fn group(&self) -> usize {
        match self.kind {
            Kind::Line { .. } | Kind::RotLine { .. } => 0,
            _ => 1,
        }
    }
}

/// Median of χ²_k for k = 1, 2, 4 (robust scale from the median of `|r|²`).
fn chi2_median(k: usize) -> f64 {
    match k {
        1 => 0.4549,
        2 => 1.3863,
        _ => 3.3567,
    }
}

/// Upper χ²_k quantile at tail probability `p` (k = 1, 2, 4), for the inlier tests.
fn chi2_quantile(k: usize, p: f64) -> f64 {
    let p = p.clamp(1e-12, 0.5);
    match k {
        // 2 dof: exact; 4 dof: solve e^{-x/2}(1 + x/2) = p by Newton; 1 dof: the
        // normal quantile squared (Acklam-free: a few Newton steps on erfc).
        2 => -2.0 * p.ln(),
        4 => {
            let mut x = -2.0 * p.ln() + 2.0;
            for _ in 0..30 {
                let f = (-x / 2.0).exp() * (1.0 + x / 2.0) - p;
                let df = -(-x / 2.0).exp() * x / 4.0;
                x -= f / df;
            }
            x
        }
        _ => {
            // P(|z| > q) = p with q² ~ χ²₁; bisection on the normal tail.
            let (mut lo, mut hi) = (0.0f64, 40.0f64);
            for _ in 0..100 {
                let mid = 0.5 * (lo + hi);
                if erfc(mid / std::f64::consts::SQRT_2) > p {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            lo * lo
        }
    }
}

/// Complementary error function (Numerical Recipes' Chebyshev fit, |ε| < 1.2e-7).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// Problem data shared by all evaluations.
struct Ctx<'a> {
    input: &'a ThreeViewInput<'a>,
    /// Homogeneous image lines of each triple (distance-normalised).
    lines: Vec<[Vector3<f64>; 3]>,
    prior_01: Option<(Matrix3<f64>, f64)>,
    prior_12: Option<(Matrix3<f64>, f64)>,
}

/// Residual used when a prediction fails (line through the centre): large and
/// constant, so the Cauchy weight drops it.
const FAILED: f64 = 1.0;
/// Perpendicular offset used to differentiate a transfer by its observations.
const OBS_STEP: f64 = 1e-6;

impl Ctx<'_> {
    fn other_views(i: usize) -> (usize, usize) {
        match i {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        }
    }

    /// Endpoint distances of view i's observation from the line transferred from
    /// the lines `lj`, `lk` of views j, k.
    fn line_res(
        &self,
        pose: &ThreeViewPose,
        t: usize,
        i: usize,
        lj: &Vector3<f64>,
        lk: &Vector3<f64>,
    ) -> Vector2<f64> {
        let (j, k) = Self::other_views(i);
        let (l, _) = transfer(pose, i, j, lj, k, lk);
        self.input.lines[t].obs[i]
            .endpoint_distances(&l)
            .map_or(Vector2::new(FAILED, FAILED), |d| Vector2::new(d[0], d[1]))
    }

    fn rot_line_res(&self, pose: &ThreeViewPose, t: usize, l0: &Vector3<f64>) -> Vector4<f64> {
        let mut r = Vector4::zeros();
        for i in 1..3 {
            let l = transfer_rotation_only(pose, i, 0, l0);
            let d = self.input.lines[t].obs[i]
                .endpoint_distances(&l)
                .unwrap_or([FAILED, FAILED]);
            r[2 * (i - 1)] = d[0];
            r[2 * (i - 1) + 1] = d[1];
        }
        r
    }

    /// The homogeneous line of view `v` of triple `t` with endpoint `e` (0: a,
    /// 1: b) moved by `h` along the line's normal.
    fn perturbed_line(&self, t: usize, v: usize, e: usize, h: f64) -> Vector3<f64> {
        let o = self.input.lines[t].obs[v];
        let n = self.lines[t][v].xy();
        let mut o2 = o;
        if e == 0 {
            o2.a += n * h;
        } else {
            o2.b += n * h;
        }
        o2.line()
    }

    /// Recomputes the whitening of a block at `s` (lines only; points are white).
    fn whiten(&self, s: &State, b: &mut Block) {
        let pose = s.pose();
        match b.kind {
            Kind::Line { t, i } => {
                let (j, k) = Self::other_views(i);
                let l = &self.lines[t];
                let r0 = self.line_res(&pose, t, i, &l[j], &l[k]);
                let mut jo = SMatrix::<f64, 2, 4>::zeros();
                for e in 0..2 {
                    let lj = self.perturbed_line(t, j, e, OBS_STEP);
                    jo.set_column(
                        e,
                        &((self.line_res(&pose, t, i, &lj, &l[k]) - r0) / OBS_STEP),
                    );
                    let lk = self.perturbed_line(t, k, e, OBS_STEP);
                    jo.set_column(
                        2 + e,
                        &((self.line_res(&pose, t, i, &l[j], &lk) - r0) / OBS_STEP),
                    );
                }
                let c = Matrix2::identity() + jo * jo.transpose();
                let w = c
                    .cholesky()
                    .and_then(|ch| ch.l().try_inverse())
                    .unwrap_or_else(|| Matrix2::identity() * 1e-6);
                b.w = Matrix4::identity();
                b.w.fixed_view_mut::<2, 2>(0, 0).copy_from(&w);
            }
            Kind::RotLine { t } => {
                let l0 = self.lines[t][0];
                let r0 = self.rot_line_res(&pose, t, &l0);
                let mut jo = SMatrix::<f64, 4, 2>::zeros();
                for e in 0..2 {
                    let lp = self.perturbed_line(t, 0, e, OBS_STEP);
                    jo.set_column(e, &((self.rot_line_res(&pose, t, &lp) - r0) / OBS_STEP));
                }
                let c = Matrix4::identity() + jo * jo.transpose();
                b.w = c
                    .cholesky()
                    .and_then(|ch| ch.l().try_inverse())
                    .unwrap_or_else(|| Matrix4::identity() * 1e-6);
            }
            _ => {}
        }
    }

    /// Whitened residuals of all blocks at `s`, appended to `out`.
    fn residuals(&self, s: &State, blocks: &[Block], out: &mut Vec<f64>) {
        out.clear();
        let pose = s.pose();
        let e01 = essential_from_c0_c1(&s.r1, &s.c1);
        let (r12, c12) = s.pair12();
        let e12 = essential_from_c0_c1(&r12, &c12);
        let (x0, x1) = self.input.points_01;
        let (y1, y2) = self.input.points_12;
        let derot = |r: &Matrix3<f64>, a: &Vector2<f64>, b: &Vector2<f64>| -> Vector2<f64> {
            let p = r * Vector3::new(b.x, b.y, 1.0);
            if p.z > 1e-9 {
                (a - p.xy() / p.z) / std::f64::consts::SQRT_2
            } else {
                Vector2::new(FAILED, FAILED)
            }
        };
        for b in blocks {
            match b.kind {
                Kind::Line { t, i } => {
                    let (j, k) = Self::other_views(i);
                    let l = &self.lines[t];
                    let r = self.line_res(&pose, t, i, &l[j], &l[k]);
                    let w = b.w.fixed_view::<2, 2>(0, 0) * r;
                    out.extend_from_slice(w.as_slice());
                }
                Kind::RotLine { t } => {
                    let r = b.w * self.rot_line_res(&pose, t, &self.lines[t][0]);
                    out.extend_from_slice(r.as_slice());
                }
                Kind::P01(p) => out.push(sampson(&e01, &x0[p], &x1[p])),
                Kind::P12(p) => out.push(sampson(&e12, &y1[p], &y2[p])),
                Kind::RotP01(p) => out.extend_from_slice(derot(&s.r1, &x0[p], &x1[p]).as_slice()),
                Kind::RotP12(p) => out.extend_from_slice(derot(&r12, &y1[p], &y2[p]).as_slice()),
            }
        }
    }

    /// Prior residuals (already divided by their σ), 3 or 6 values.
    fn prior_res(&self, s: &State, out: &mut Vec<f64>) {
        out.clear();
        if let Some((rp, sg)) = &self.prior_01 {
            out.extend_from_slice((log_so3(&(s.r1 * rp.transpose())) / *sg).as_slice());
        }
        if let Some((rp, sg)) = &self.prior_12 {
            let r12 = s.r1.transpose() * s.r2;
            out.extend_from_slice((log_so3(&(r12 * rp.transpose())) / *sg).as_slice());
        }
    }
}

/// Which parameters move: an orthonormal basis of the free directions in the
/// 11-D perturbation space.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    /// All 11.
    Full,
    /// No lines: the distance |c2 − c1| is not observed, held fixed (10).
    PointsOnly,
    /// Rotation-only model (6).
    Rotation,
}

fn basis(mode: Mode, s: &State) -> Vec<Vec11> {
    let unit = |k: usize| {
        let mut v = Vec11::zeros();
        v[k] = 1.0;
        v
    };
    match mode {
        Mode::Full => (0..11).map(unit).collect(),
        Mode::Rotation => (0..6).map(unit).collect(),
        Mode::PointsOnly => {
            let d = s.c2 - s.c1;
            let u = if d.norm() > 1e-12 {
                d.normalize()
            } else {
                Vector3::z()
            };
            let (b1, b2) = translation_tangent_basis(&u);
            let mut cols: Vec<Vec11> = (0..8).map(unit).collect();
            for b in [b1, b2] {
                let mut v = Vec11::zeros();
                v.fixed_rows_mut::<3>(8).copy_from(&b);
                cols.push(v);
            }
            cols
        }
    }
}

/// Robust σ per group from the median of the blocks' `|r|²`.
fn robust_sigmas(blocks: &[Block], res: &[f64], floor: f64) -> [f64; 2] {
    let mut q: [Vec<f64>; 2] = [vec![], vec![]];
    let mut off = 0;
    for b in blocks {
        let d = b.dim();
        let r2: f64 = res[off..off + d].iter().map(|v| v * v).sum();
        q[b.group()].push(r2 / chi2_median(d));
        off += d;
    }
    let mut out = [floor; 2];
    for g in 0..2 {
        if !q[g].is_empty() {
            let k = q[g].len() / 2;
            let (_, m, _) = q[g].select_nth_unstable_by(k, f64::total_cmp);
            out[g] = m.sqrt().max(floor);
        }
    }
    out
}

/// Lines count as parallel when the smallest eigenvalue of `Σ m mᵀ` over their
/// planes' normals is below this fraction of the middle one (about sin² 2°).
const PARALLEL_SPREAD: f64 = 1e-3;

/// Cauchy scale in units of σ (95 % efficiency).
const CAUCHY_C: f64 = 2.3849;

struct Fit {
    state: State,
    iterations: usize,
}

/// First-order change of every view under one of the 11 perturbation
/// coordinates: `δθ_v` (camera-0 axes) and `δc_v` per view, view 0 fixed.
type ViewDirs = ([Vector3<f64>; 3], [Vector3<f64>; 3]);

fn view_dirs(s: &State) -> [ViewDirs; 11] {
    let z = Vector3::zeros();
    let mut out = [([z; 3], [z; 3]); 11];
    let e = |k: usize| Vector3::ith(k, 1.0);
    for k in 0..3 {
        out[k].0[1] = e(k);
        out[3 + k].0[2] = e(k);
        out[8 + k].1[2] = e(k);
    }
    // `retract` leaves a zero c1 alone; a unit c1 moves along its tangent basis.
    if s.c1.norm() > 0.0 {
        let (b1, b2) = translation_tangent_basis(&s.c1);
        out[6].1[1] = b1;
        out[7].1[1] = b2;
    }
    out
}

/// An essential matrix, its derivatives by the 11 coordinates and which of them
/// are not zero.
type Essential = (Matrix3<f64>, [Matrix3<f64>; 11], [bool; 11]);

/// Essential matrix of views (a, b), `E = R_bᵀ [c_b − c_a]× R_a` (maps a's rays
/// to b's epipolar lines; equal to `essential_from_c0_c1` of the relative pose),
/// and its derivative along each of the 11 coordinates.
fn essential_and_derivatives(
    views: &[(Matrix3<f64>, Vector3<f64>); 3],
    dirs: &[ViewDirs; 11],
    a: usize,
    b: usize,
) -> Essential {
    let (ra, ca) = views[a];
    let (rb, cb) = views[b];
    let d = (cb - ca).cross_matrix();
    let e = rb.transpose() * d * ra;
    let mut de = [Matrix3::zeros(); 11];
    let mut moves = [false; 11];
    for (p, (dth, dc)) in dirs.iter().enumerate() {
        // Most coordinates leave a pair alone (pair (0,1): 5 of 11).
        moves[p] = [dth[a], dth[b], dc[a], dc[b]]
            .iter()
            .any(|v| *v != Vector3::zeros());
        // dR = [δθ]× R for both views, d(c_b − c_a) = δc_b − δc_a.
        de[p] = rb.transpose()
            * (-dth[b].cross_matrix() * d
                + (dc[b] - dc[a]).cross_matrix()
                + d * dth[a].cross_matrix())
            * ra;
    }
    (e, de, moves)
}

/// Gradient of the Sampson distance (as [`sampson`]) by the 11 coordinates.
fn sampson_gradient(ess: &Essential, x0: &Vector2<f64>, x1: &Vector2<f64>) -> Vec11 {
    let (e, de, moves) = ess;
    let h0 = Vector3::new(x0.x, x0.y, 1.0);
    let h1 = Vector3::new(x1.x, x1.y, 1.0);
    let l1 = e * h0;
    let l0 = e.transpose() * h1;
    let alg = h1.dot(&l1);
    let g2 = l1.x * l1.x + l1.y * l1.y + l0.x * l0.x + l0.y * l0.y;
    let mut out = Vec11::zeros();
    if g2 <= 0.0 {
        return out;
    }
    let g = g2.sqrt();
    for (p, dep) in de.iter().enumerate() {
        if !moves[p] {
            continue;
        }
        let dl1 = dep * h0;
        let dl0 = dep.transpose() * h1;
        let dalg = h1.dot(&dl1);
        let dg2 = 2.0 * (l1.x * dl1.x + l1.y * dl1.y + l0.x * dl0.x + l0.y * dl0.y);
        out[p] = dalg / g - alg * dg2 / (2.0 * g2 * g);
    }
    out
}

/// Derivatives of the two endpoint distances of `o` from the line `l` given the
/// line's derivatives `dl`; zero where the residual is the constant [`FAILED`].
fn endpoint_gradient(o: &LineObs, l: &Vector3<f64>, dl: &[Vector3<f64>; 11]) -> [Vec11; 2] {
    let n = l.xy().norm();
    let mut out = [Vec11::zeros(); 2];
    if n.is_nan() || n <= 1e-300 {
        return out;
    }
    let hs = [
        Vector3::new(o.a.x, o.a.y, 1.0),
        Vector3::new(o.b.x, o.b.y, 1.0),
    ];
    for (p, dlp) in dl.iter().enumerate() {
        let dn_over_n = (l.x * dlp.x + l.y * dlp.y) / (n * n);
        for (row, h) in out.iter_mut().zip(&hs) {
            row[p] = (dlp.dot(h) - l.dot(h) * dn_over_n) / n;
        }
    }
    out
}

/// Per-state quantities shared by the analytic gradients of all blocks.
struct Linearisation {
    views: [(Matrix3<f64>, Vector3<f64>); 3],
    dirs: [ViewDirs; 11],
    e01: Essential,
    e12: Essential,
}

impl Linearisation {
    fn new(s: &State) -> Self {
        let views = [
            (Matrix3::identity(), Vector3::zeros()),
            (s.r1, s.c1),
            (s.r2, s.c2),
        ];
        let dirs = view_dirs(s);
        Linearisation {
            e01: essential_and_derivatives(&views, &dirs, 0, 1),
            e12: essential_and_derivatives(&views, &dirs, 1, 2),
            views,
            dirs,
        }
    }
}

impl Ctx<'_> {
    /// Analytic gradients (by the 11 coordinates) of the whitened residuals of
    /// block `b` at the linearisation point, one per residual row (`b.dim()`).
    fn block_gradient(&self, lin: &Linearisation, b: &Block, out: &mut [Vec11; 4]) {
        let v = &lin.views;
        let derot = |p: &Vector3<f64>, dp: &[Vector3<f64>; 11]| -> [Vec11; 2] {
            let mut g = [Vec11::zeros(); 2];
            if p.z > 1e-9 {
                for (k, d) in dp.iter().enumerate() {
                    let q = (d.xy() - p.xy() * (d.z / p.z)) / (p.z * -std::f64::consts::SQRT_2);
                    g[0][k] = q.x;
                    g[1][k] = q.y;
                }
            }
            g
        };
        match b.kind {
            Kind::Line { t, i } => {
                let (j, k) = Self::other_views(i);
                let ((ri, ci), (rj, cj), (rk, ck)) = (v[i], v[j], v[k]);
                let mj = rj * self.lines[t][j];
                let mk = rk * self.lines[t][k];
                let (bj, bk) = (cj - ci, ck - ci);
                let (ej, ek) = (mj.dot(&bj), mk.dot(&bk));
                let mom = mj * ek - mk * ej;
                let l = ri.transpose() * mom;
                let mut dl = [Vector3::zeros(); 11];
                for (p, (dth, dc)) in lin.dirs.iter().enumerate() {
                    let dmj = dth[j].cross(&mj);
                    let dmk = dth[k].cross(&mk);
                    let dej = dmj.dot(&bj) + mj.dot(&(dc[j] - dc[i]));
                    let dek = dmk.dot(&bk) + mk.dot(&(dc[k] - dc[i]));
                    let dmom = dmj * ek + mj * dek - dmk * ej - mk * dej;
                    // d(R_iᵀ M) = R_iᵀ (dM − δθ_i × M).
                    dl[p] = ri.transpose() * (dmom - dth[i].cross(&mom));
                }
                let g = endpoint_gradient(&self.input.lines[t].obs[i], &l, &dl);
                for (r, o) in out.iter_mut().take(2).enumerate() {
                    *o = g[0] * b.w[(r, 0)] + g[1] * b.w[(r, 1)];
                }
            }
            Kind::RotLine { t } => {
                let l0 = self.lines[t][0];
                let mut g = [Vec11::zeros(); 4];
                for i in 1..3 {
                    let ri = v[i].0;
                    let l = ri.transpose() * l0;
                    let dl = lin
                        .dirs
                        .map(|(dth, _)| -(ri.transpose() * dth[i].cross(&l0)));
                    let gi = endpoint_gradient(&self.input.lines[t].obs[i], &l, &dl);
                    g[2 * (i - 1)] = gi[0];
                    g[2 * (i - 1) + 1] = gi[1];
                }
                for (r, o) in out.iter_mut().enumerate() {
                    *o = g[0] * b.w[(r, 0)]
                        + g[1] * b.w[(r, 1)]
                        + g[2] * b.w[(r, 2)]
                        + g[3] * b.w[(r, 3)];
                }
            }
            Kind::P01(p) => {
                let (x0, x1) = self.input.points_01;
                out[0] = sampson_gradient(&lin.e01, &x0[p], &x1[p]);
            }
            Kind::P12(p) => {
                let (y1, y2) = self.input.points_12;
                out[0] = sampson_gradient(&lin.e12, &y1[p], &y2[p]);
            }
            Kind::RotP01(p) => {
                let x1 = self.input.points_01.1[p];
                let q = v[1].0 * Vector3::new(x1.x, x1.y, 1.0);
                let dq = lin.dirs.map(|(dth, _)| dth[1].cross(&q));
                let g = derot(&q, &dq);
                out[0] = g[0];
                out[1] = g[1];
            }
            Kind::RotP12(p) => {
                let y2 = self.input.points_12.1[p];
                let (r1, r2) = (v[1].0, v[2].0);
                let q2 = r2 * Vector3::new(y2.x, y2.y, 1.0);
                let q = r1.transpose() * q2;
                // d(R1ᵀ R2) x = R1ᵀ ((δθ2 − δθ1) × R2 x).
                let dq = lin
                    .dirs
                    .map(|(dth, _)| r1.transpose() * (dth[2] - dth[1]).cross(&q2));
                let g = derot(&q, &dq);
                out[0] = g[0];
                out[1] = g[1];
            }
        }
    }
}

/// Jacobian of all residuals (rows) along the basis columns, analytic.
fn jacobian(ctx: &Ctx, s: &State, blocks: &[Block], basis: &[Vec11], r0: &[f64]) -> DMatrix<f64> {
    let lin = Linearisation::new(s);
    let mut j = DMatrix::zeros(r0.len(), basis.len());
    let mut g = [Vec11::zeros(); 4];
    let mut row = 0;
    for b in blocks {
        ctx.block_gradient(&lin, b, &mut g);
        for gr in g.iter().take(b.dim()) {
            for (k, col) in basis.iter().enumerate() {
                j[(row, k)] = gr.dot(col);
            }
            row += 1;
        }
    }
    j
}

/// `JᵀJ` and `Jᵀr` over the basis columns of the row-scaled residuals
/// (`sc`: per-row scale), accumulated block by block in 11×11 (no Jacobian
/// matrix), then projected onto the basis.
fn normal_equations(
    ctx: &Ctx,
    s: &State,
    blocks: &[Block],
    basis: &[Vec11],
    res: &[f64],
    sc: &[f64],
) -> (DMatrix<f64>, DVector<f64>) {
    let lin = Linearisation::new(s);
    let mut h = Mat11::zeros();
    let mut g = Vec11::zeros();
    let mut gr = [Vec11::zeros(); 4];
    let mut row = 0;
    for b in blocks {
        ctx.block_gradient(&lin, b, &mut gr);
        for r in gr.iter().take(b.dim()) {
            let js = r * sc[row];
            h.ger(1.0, &js, &js, 1.0);
            g += js * (res[row] * sc[row]);
            row += 1;
        }
    }
    let m = basis.len();
    let bm = SMatrix::<f64, 11, 11>::from_fn(|i, k| if k < m { basis[k][i] } else { 0.0 });
    let hr = bm.transpose() * h * bm;
    let gg = bm.transpose() * g;
    (
        DMatrix::from_fn(m, m, |i, k| hr[(i, k)]),
        DVector::from_fn(m, |i, _| gg[i]),
    )
}

/// Numerical Jacobian (central differences): the oracle of the analytic one.
#[cfg(test)]
fn jacobian_numeric(
    ctx: &Ctx,
    s: &State,
    blocks: &[Block],
    basis: &[Vec11],
    r0: &[f64],
) -> DMatrix<f64> {
    const H: f64 = 1e-6;
    let mut j = DMatrix::zeros(r0.len(), basis.len());
    let mut rp = Vec::with_capacity(r0.len());
    let mut rm = Vec::with_capacity(r0.len());
    for (k, col) in basis.iter().enumerate() {
        ctx.residuals(&s.retract(&(col * H)), blocks, &mut rp);
        ctx.residuals(&s.retract(&(col * -H)), blocks, &mut rm);
        for (row, (a, b)) in rp.iter().zip(&rm).enumerate() {
            j[(row, k)] = (a - b) / (2.0 * H);
        }
    }
    j
}

fn prior_jacobian(ctx: &Ctx, s: &State, basis: &[Vec11], p0: &[f64]) -> DMatrix<f64> {
    const H: f64 = 1e-7;
    let mut j = DMatrix::zeros(p0.len(), basis.len());
    let mut pp = Vec::new();
    for (k, col) in basis.iter().enumerate() {
        ctx.prior_res(&s.retract(&(col * H)), &mut pp);
        for (row, (a, b)) in pp.iter().zip(p0).enumerate() {
            j[(row, k)] = (a - b) / H;
        }
    }
    j
}

/// Per-row scale `√w / σ_group` of the robust cost at residuals `res`.
fn row_scales(blocks: &[Block], res: &[f64], sigma: &[f64; 2], robust: bool) -> (Vec<f64>, f64) {
    let mut sc = Vec::with_capacity(res.len());
    let mut cost = 0.0;
    let mut off = 0;
    for b in blocks {
        let d = b.dim();
        let s2 = sigma[b.group()].powi(2);
        let x: f64 = res[off..off + d].iter().map(|v| v * v).sum::<f64>() / s2;
        let c2 = CAUCHY_C * CAUCHY_C;
        let (w, rho) = if robust {
            (1.0 / (1.0 + x / c2), c2 * (x / c2).ln_1p())
        } else {
            (1.0, x)
        };
        cost += rho;
        let f = (w / s2).sqrt();
        sc.extend(std::iter::repeat_n(f, d));
        off += d;
    }
    (sc, cost)
}

fn cost_of(ctx: &Ctx, s: &State, blocks: &[Block], sigma: &[f64; 2], buf: &mut Vec<f64>) -> f64 {
    ctx.residuals(s, blocks, buf);
    let (_, c) = row_scales(blocks, buf, sigma, true);
    let mut p = Vec::new();
    ctx.prior_res(s, &mut p);
    c + p.iter().map(|v| v * v).sum::<f64>()
}

/// Cauchy-IRLS Levenberg–Marquardt over the free directions of `mode`.
fn lm(
    ctx: &Ctx,
    s0: State,
    blocks: &mut [Block],
    mode: Mode,
    sigma: &[f64; 2],
    max_iter: usize,
) -> Fit {
    let mut s = s0;
    let mut lambda = 1e-3;
    let mut iterations = 0;
    let mut res = Vec::new();
    let mut pr = Vec::new();
    let mut trial = Vec::new();
    // Whitening fixed for the whole solve (refreshed between rounds): IRLS-style,
    // so that the solver cannot lower the cost by inflating the predictions'
    // uncertainty, and five times cheaper per iteration.
    for b in blocks.iter_mut() {
        ctx.whiten(&s, b);
    }
    for _ in 0..max_iter {
        iterations += 1;
        let bs = basis(mode, &s);
        ctx.residuals(&s, blocks, &mut res);
        let (sc, dcost) = row_scales(blocks, &res, sigma, true);
        ctx.prior_res(&s, &mut pr);
        let cost = dcost + pr.iter().map(|v| v * v).sum::<f64>();
        let (mut h, mut g) = normal_equations(ctx, &s, blocks, &bs, &res, &sc);
        if !pr.is_empty() {
            let jp = prior_jacobian(ctx, &s, &bs, &pr);
            h += jp.tr_mul(&jp);
            g += jp.tr_mul(&DVector::from_column_slice(&pr));
        }
        let m = bs.len();
        let mut improved = false;
        for _ in 0..8 {
            let mut ha = h.clone();
            for k in 0..m {
                ha[(k, k)] += lambda * h[(k, k)].max(1e-12);
            }
            let Some(d) = ha.cholesky().map(|ch| ch.solve(&(-&g))) else {
                lambda *= 10.0;
                continue;
            };
            let mut step = Vec11::zeros();
            for (k, col) in bs.iter().enumerate() {
                step += col * d[k];
            }
            let s2 = s.retract(&step);
            let c2 = cost_of(ctx, &s2, blocks, sigma, &mut trial);
            if c2.is_finite() && c2 <= cost {
                // A decrease of 1e-6 of the cost moves the estimate by ~1e-3 σ: converged.
                let small = d.norm() < 1e-9 || (cost - c2) <= 1e-6 * cost;
                s = s2;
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
    Fit {
        state: s,
        iterations,
    }
}

/// Covariance and residual figures of a converged fit on `blocks` (plain least
/// squares, σ per group from the residuals with the degrees of freedom removed).
struct Cov {
    /// Inverse information over the free basis.
    p_red: DMatrix<f64>,
    /// Information without priors, over the free basis.
    info_data: DMatrix<f64>,
    basis: Vec<Vec11>,
    sigma: [f64; 2],
    /// Studentised `|r|²/σ²` per block.
    studentized: Vec<f64>,
}

fn covariance(
    ctx: &Ctx,
    s: &State,
    blocks: &mut [Block],
    mode: Mode,
    floor: f64,
    rest: &mut [Block],
) -> Option<(Cov, Vec<f64>)> {
    for b in blocks.iter_mut().chain(rest.iter_mut()) {
        ctx.whiten(s, b);
    }
    let bs = basis(mode, s);
    let m = bs.len();
    let mut res = Vec::new();
    ctx.residuals(s, blocks, &mut res);
    let mut ss = [0.0; 2];
    let mut nn = [0usize; 2];
    let mut off = 0;
    for b in blocks.iter() {
        let d = b.dim();
        ss[b.group()] += res[off..off + d].iter().map(|v| v * v).sum::<f64>();
        nn[b.group()] += d;
        off += d;
    }
    let ntot = (nn[0] + nn[1]) as f64;
    if ntot <= m as f64 {
        return None;
    }
    let mut sigma = [floor; 2];
    for g in 0..2 {
        if nn[g] > 0 {
            // Each group carries its share of the m fitted degrees of freedom.
            let dof = nn[g] as f64 * (1.0 - m as f64 / ntot);
            sigma[g] = (ss[g] / dof).sqrt().max(floor);
        }
    }
    let mut j = jacobian(ctx, s, blocks, &bs, &res);
    let (sc, _) = row_scales(blocks, &res, &sigma, false);
    for (row, f) in sc.iter().enumerate() {
        j.row_mut(row).scale_mut(*f);
    }
    let info_data = j.tr_mul(&j);
    let mut info = info_data.clone();
    let mut pr = Vec::new();
    ctx.prior_res(s, &mut pr);
    if !pr.is_empty() {
        let jp = prior_jacobian(ctx, s, &bs, &pr);
        info += jp.tr_mul(&jp);
    }
    let p_red = bounded_inverse(&info)?;
    // Studentised residuals: inside the fit `rᵀ(I − Hᵢᵢ)⁻¹r`, outside `rᵀ(I + Hᵢᵢ)⁻¹r`
    // with Hᵢᵢ = Jᵢ P Jᵢᵀ in whitened-σ units.
    let mut stud = Vec::with_capacity(blocks.len() + rest.len());
    let mut off = 0;
    for b in blocks.iter() {
        let d = b.dim();
        let jb = j.rows(off, d);
        if d == 1 {
            let h = (jb.row(0) * &p_red * jb.row(0).transpose())[(0, 0)];
            let r = res[off] / sigma[b.group()];
            stud.push(r * r / (1.0 - h.clamp(0.0, 0.99)));
            off += 1;
            continue;
        }
        let hb = jb * &p_red * jb.transpose();
        let rb = DVector::from_iterator(d, res[off..off + d].iter().map(|v| v / sigma[b.group()]));
        // Leverage capped below 1: a residual the fit is pinned to (a few lines
        // carrying one parameter) is not an outlier because of it.
        let e = ((&hb + hb.transpose()) * 0.5).symmetric_eigen();
        let proj = e.eigenvectors.transpose() * &rb;
        stud.push(
            proj.iter()
                .zip(e.eigenvalues.iter())
                .map(|(p, l)| p * p / (1.0 - l.clamp(0.0, 0.99)))
                .sum(),
        );
        off += d;
    }
    let mut rres = Vec::new();
    ctx.residuals(s, rest, &mut rres);
    if !rest.is_empty() {
        let mut jr = jacobian(ctx, s, rest, &bs, &rres);
        let (sc, _) = row_scales(rest, &rres, &sigma, false);
        for (row, f) in sc.iter().enumerate() {
            jr.row_mut(row).scale_mut(*f);
        }
        let mut off = 0;
        for b in rest.iter() {
            let d = b.dim();
            let jb = jr.rows(off, d);
            let hb = jb * &p_red * jb.transpose();
            let rb =
                DVector::from_iterator(d, rres[off..off + d].iter().map(|v| v / sigma[b.group()]));
            let a = DMatrix::identity(d, d) + hb;
            stud.push(
                a.cholesky()
                    .map_or(f64::INFINITY, |ch| rb.dot(&ch.solve(&rb))),
            );
            off += d;
        }
    }
    Some((
        Cov {
            p_red,
            info_data,
            basis: bs,
            sigma,
            studentized: stud,
        },
        res,
    ))
}

/// Inverse of a symmetric information matrix; directions it does not determine
/// (eigenvalue below 1e-12 of the largest, or variance above
/// [`UNINFORMATIVE_VARIANCE`]) get that variance instead of a numerical blow-up.
fn bounded_inverse(info: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let sym = (info + info.transpose()) * 0.5;
    let e = sym.symmetric_eigen();
    let max = e.eigenvalues.max();
    if !(max.is_finite() && max > 0.0) {
        return None;
    }
    let inv = e.eigenvalues.map(|l| {
        if l > max * 1e-12 {
            (1.0 / l).min(UNINFORMATIVE_VARIANCE)
        } else {
            UNINFORMATIVE_VARIANCE
        }
    });
    Some(&e.eigenvectors * DMatrix::from_diagonal(&inv) * e.eigenvectors.transpose())
}

/// The view to transfer triple `t` into: the one whose two others have the
/// widest angle between their back-projected planes (it depends on the rotations
/// only); `None` below `min_sin`.
fn select_view(ctx: &Ctx, pose: &ThreeViewPose, t: usize, min_sin: f64) -> Option<usize> {
    let l = &ctx.lines[t];
    (0..3)
        .map(|i| {
            let (j, k) = Ctx::other_views(i);
            (i, transfer(pose, i, j, &l[j], k, &l[k]).1)
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .filter(|(_, sin)| *sin >= min_sin)
        .map(|(i, _)| i)
}

/// Largest `|r|²/σ²` of the whitened transfers of triple `t` into each of its
/// views (those with usable planes). The fit uses one transfer per triple; an
/// outlier in a single view can hide behind an ill-conditioned prediction there,
/// but not in all three.
fn triple_consistency(ctx: &Ctx, s: &State, t: usize, min_sin: f64, sigma: f64) -> f64 {
    let pose = s.pose();
    let l = &ctx.lines[t];
    let mut worst: f64 = 0.0;
    let mut res = Vec::with_capacity(2);
    for i in 0..3 {
        let (j, k) = Ctx::other_views(i);
        if transfer(&pose, i, j, &l[j], k, &l[k]).1 < min_sin {
            continue;
        }
        let mut b = [Block::new(Kind::Line { t, i })];
        ctx.whiten(s, &mut b[0]);
        ctx.residuals(s, &b, &mut res);
        worst = worst.max(res.iter().map(|v| v * v).sum::<f64>() / (sigma * sigma));
    }
    worst
}

/// Outcome of the robust fit of one model.
struct ModelFit {
    state: State,
    cov: Cov,
    /// Blocks in the final fit.
    inliers: Vec<Block>,
    iterations: usize,
}

/// Robust fit of one model: annealed Cauchy LM, then inlier re-selection by the
/// studentised residual and re-convergence until the inlier set is stable.
fn robust_fit(
    ctx: &Ctx,
    s0: State,
    candidates: Vec<Block>,
    mode: Mode,
    opts: &LineMotionOptions,
) -> Option<ModelFit> {
    let mut all = candidates;
    let mut s = s0;
    for b in all.iter_mut() {
        ctx.whiten(&s, b);
    }
    let mut res = Vec::new();
    ctx.residuals(&s, &all, &mut res);
    let mut sigma = robust_sigmas(&all, &res, opts.min_sigma);
    let mut active: Vec<bool> = vec![true; all.len()];
    let mut iterations = 0;
    let mut last: Option<(Cov, Vec<Block>)> = None;
    for round in 0..opts.max_rounds.max(1) {
        // The transfer view and the usability of each triple at the current
        // rotations (a lane edge parallel to the motion shows as one only once
        // the rotations are about right).
        let usable: Vec<bool> = all
            .iter_mut()
            .map(|b| match b.kind {
                Kind::Line { t, .. } => select_view(ctx, &s.pose(), t, opts.min_plane_sin)
                    .map(|i| b.kind = Kind::Line { t, i })
                    .is_some(),
                _ => true,
            })
            .collect();
        for (a, u) in active.iter_mut().zip(&usable) {
            *a = *a && *u;
        }
        let mut act: Vec<Block> = all
            .iter()
            .zip(&active)
            .filter(|(_, a)| **a)
            .map(|(b, _)| *b)
            .collect();
        let fit = lm(ctx, s, &mut act, mode, &sigma, opts.max_iterations.max(1));
        iterations += fit.iterations;
        s = fit.state;
        // Robust scale over all candidates at the new solution, for the next
        // round's Cauchy weights.
        for b in all.iter_mut() {
            ctx.whiten(&s, b);
        }
        ctx.residuals(&s, &all, &mut res);
        let robust = robust_sigmas(&all, &res, opts.min_sigma);
        let mut inside: Vec<Block> = Vec::new();
        let mut outside: Vec<Block> = Vec::new();
        let mut order = Vec::new();
        for (k, b) in all.iter().enumerate() {
            if active[k] {
                inside.push(*b);
                order.push((true, k));
            }
        }
        for (k, b) in all.iter().enumerate() {
            if !active[k] {
                outside.push(*b);
                order.push((false, k));
            }
        }
        let (cov, _) = covariance(ctx, &s, &mut inside, mode, opts.min_sigma, &mut outside)?;
        // Test against the robust scale: the fitted one is inflated by the
        // outliers still inside.
        let cuts = [1, 2, 4].map(|d| chi2_quantile(d, opts.outlier_tail));
        let mut new_active = vec![false; all.len()];
        for (n, (_, k)) in order.iter().enumerate() {
            let b = &all[*k];
            let g = b.group();
            let scale = (cov.sigma[g] / robust[g]).powi(2);
            let q = cov.studentized[n] * scale;
            let cut = cuts[b.dim().min(3) - 1];
            new_active[*k] = usable[*k]
                && q < cut
                && match b.kind {
                    Kind::Line { t, .. } => {
                        triple_consistency(ctx, &s, t, opts.min_plane_sin, robust[g]) < cut
                    }
                    _ => true,
                };
        }
        sigma = robust;
        let stable = new_active == active && round > 0;
        active = new_active;
        last = Some((cov, inside));
        if stable {
            break;
        }
    }
    // Final fit on the final inlier set if it changed after the last solve.
    let mut fin: Vec<Block> = all
        .iter()
        .zip(&active)
        .filter(|(_, a)| **a)
        .map(|(b, _)| *b)
        .collect();
    let same = last.as_ref().is_some_and(|(_, ins)| ins.len() == fin.len());
    let cov = if same {
        last.map(|(c, _)| c)?
    } else {
        let fit = lm(ctx, s, &mut fin, mode, &sigma, opts.max_iterations.max(1));
        iterations += fit.iterations;
        s = fit.state;
        covariance(ctx, &s, &mut fin, mode, opts.min_sigma, &mut [])?.0
    };
    Some(ModelFit {
        state: s,
        cov,
        inliers: fin,
        iterations,
    })
}

/// Torr's GRIC summand set: `Σ min(x, 2 (r − d)) + ln(r) d n`, data dimension `r`,
/// model manifold dimension `d`; the caller adds `ln(r n) k`.
fn gric_data(x: impl Iterator<Item = f64>, r: f64, d: f64) -> (f64, usize) {
    let cap = 2.0 * (r - d);
    let mut n = 0;
    let s: f64 = x
        .map(|v| {
            n += 1;
            v.min(cap)
        })
        .sum();
    (s + r.ln() * d * n as f64, n)
}

/// Estimates the three-view motion from `init`; see the module doc. Never NaN.
pub fn estimate_three_view(
    input: &ThreeViewInput,
    init: &ThreeViewPose,
    opts: &LineMotionOptions,
) -> ThreeViewMotion {
    let finite2 = |v: &Vector2<f64>| v.iter().all(|x| x.is_finite() && x.abs() < 1e6);
    let prior = |p: Option<(UnitQuaternion<f64>, f64)>| {
        p.filter(|(q, s)| q.coords.iter().all(|v| v.is_finite()) && s.is_finite() && *s > 0.0)
            .map(|(q, s)| (q.to_rotation_matrix().into_inner(), s))
    };
    let ctx = Ctx {
        input,
        lines: input
            .lines
            .iter()
            .map(|t| [t.obs[0].line(), t.obs[1].line(), t.obs[2].line()])
            .collect(),
        prior_01: prior(input.prior_01),
        prior_12: prior(input.prior_12),
    };
    let n_l = input.lines.len();
    let n01 = input.points_01.0.len().min(input.points_01.1.len());
    let n12 = input.points_12.0.len().min(input.points_12.1.len());
    let line_ok: Vec<bool> = input
        .lines
        .iter()
        .zip(&ctx.lines)
        .map(|(t, l)| {
            t.obs
                .iter()
                .all(|o| finite2(&o.a) && finite2(&o.b) && (o.b - o.a).norm() > 1e-9)
                && l.iter().all(|v| v.iter().all(|x| x.is_finite()))
        })
        .collect();
    let p01_ok: Vec<usize> = (0..n01)
        .filter(|&p| finite2(&input.points_01.0[p]) && finite2(&input.points_01.1[p]))
        .collect();
    let p12_ok: Vec<usize> = (0..n12)
        .filter(|&p| finite2(&input.points_12.0[p]) && finite2(&input.points_12.1[p]))
        .collect();

    let orth = |m: &Matrix3<f64>| {
        if m.iter().all(|v| v.is_finite()) {
            *Rotation3::from_matrix(m).matrix()
        } else {
            Matrix3::identity()
        }
    };
    let mut s0 = State {
        r1: orth(init.r_c0_c1.matrix()),
        r2: orth(init.r_c0_c2.matrix()),
        c1: init.c1_c0,
        c2: init.c2_c0,
    };
    let n1 = s0.c1.norm();
    if n1.is_finite() && n1 > 1e-9 && s0.c2.iter().all(|v| v.is_finite()) {
        s0.c1 /= n1;
        s0.c2 /= n1;
    } else {
        s0.c1 = Vector3::z();
        s0.c2 = 2.0 * Vector3::z();
    }

    let fallback = |iterations: usize| -> ThreeViewMotion {
        let mut cov = Mat11::identity() * UNINFORMATIVE_VARIANCE;
        if let Some((_, sg)) = ctx.prior_01 {
            for k in 0..3 {
                cov[(k, k)] = sg * sg;
            }
        }
        let (r1, r2) = match (ctx.prior_01, ctx.prior_12) {
            (Some((a, _)), Some((b, _))) => (a, a * b),
            _ => (s0.r1, s0.r2),
        };
        ThreeViewMotion {
            pose: State { r1, r2, ..s0 }.pose(),
            covariance: cov,
            line_inliers: vec![false; n_l],
            point_inliers_01: vec![false; n01],
            point_inliers_12: vec![false; n12],
            status: MotionStatus::TooFewInliers,
            rms_line: 0.0,
            iterations,
        }
    };

    // The rotation-only model (all centres equal) competes with the full one.
    let mut rot_blocks: Vec<Block> = (0..n_l)
        .filter(|&t| line_ok[t])
        .map(|t| Block::new(Kind::RotLine { t }))
        .collect();
    rot_blocks.extend(p01_ok.iter().map(|&p| Block::new(Kind::RotP01(p))));
    rot_blocks.extend(p12_ok.iter().map(|&p| Block::new(Kind::RotP12(p))));

    // Full model: one transfer per usable triple (re-selected each round).
    let pose0 = s0.pose();
    let mut full_blocks = Vec::new();
    for (t, ok) in line_ok.iter().enumerate() {
        if *ok && let Some(i) = select_view(&ctx, &pose0, t, opts.min_plane_sin) {
            full_blocks.push(Block::new(Kind::Line { t, i }));
        }
    }
    let has_lines = full_blocks.len() >= opts.min_lines;
    let mode = if has_lines {
        Mode::Full
    } else {
        Mode::PointsOnly
    };
    if !has_lines {
        full_blocks.clear();
    }
    full_blocks.extend(p01_ok.iter().map(|&p| Block::new(Kind::P01(p))));
    full_blocks.extend(p12_ok.iter().map(|&p| Block::new(Kind::P12(p))));
    let points_possible = p01_ok.len() >= opts.min_points && p12_ok.len() >= opts.min_points;

    let mut iterations = 0;
    let full = if has_lines || points_possible {
        robust_fit(&ctx, s0, full_blocks, mode, opts)
    } else {
        None
    };
    iterations += full.as_ref().map_or(0, |f| f.iterations);
    // The rotation-only fit (as costly as the full one) is skipped when the
    // points show translation beyond doubt: their rotation-only residuals at the
    // full model's rotations, median over the inliers, many noise σ.
    let clearly_moving = full.as_ref().is_some_and(|f| {
        let mut q = Vec::new();
        let (r12, _) = f.state.pair12();
        let derot = |r: &Matrix3<f64>, a: &Vector2<f64>, b: &Vector2<f64>| {
            let p = r * Vector3::new(b.x, b.y, 1.0);
            if p.z > 1e-9 {
                (a - p.xy() / p.z).norm() / 2.0
            } else {
                f64::INFINITY
            }
        };
        for b in &f.inliers {
            match b.kind {
                Kind::P01(p) => q.push(derot(
                    &f.state.r1,
                    &input.points_01.0[p],
                    &input.points_01.1[p],
                )),
                Kind::P12(p) => q.push(derot(&r12, &input.points_12.0[p], &input.points_12.1[p])),
                _ => {}
            }
        }
        if q.len() < 2 * opts.min_points {
            return false;
        }
        let k = q.len() / 2;
        let (_, med, _) = q.select_nth_unstable_by(k, f64::total_cmp);
        *med > opts.rotation_model_parallax * f.cov.sigma[1]
    });
    // Nor when the point estimator saw translation (`translation_seen`): lines
    // parallel to the motion would otherwise vote for a camera at rest.
    let rot = if rot_blocks.len() >= 3
        && !clearly_moving
        && !(input.translation_seen && full.is_some())
    {
        robust_fit(&ctx, s0, rot_blocks, Mode::Rotation, opts)
    } else {
        None
    };
    iterations += rot.as_ref().map_or(0, |f| f.iterations);

    let count = |fit: &ModelFit| -> [usize; 3] {
        let mut c = [0; 3];
        for b in &fit.inliers {
            match b.kind {
                Kind::Line { .. } | Kind::RotLine { .. } => c[0] += 1,
                Kind::P01(_) | Kind::RotP01(_) => c[1] += 1,
                Kind::P12(_) | Kind::RotP12(_) => c[2] += 1,
            }
        }
        c
    };
    let enough = |c: [usize; 3]| {
        c[0] >= opts.min_lines || (c[1] >= opts.min_points && c[2] >= opts.min_points)
    };

    // Model selection by GRIC over the correspondences both models see; the
    // noise scale is the full model's (the larger model's residual is noise).
    let use_rotation = match (&full, &rot) {
        (None, Some(r)) => enough(count(r)),
        (Some(_), None) | (None, None) => false,
        (Some(f), Some(r)) => {
            if !enough(count(f)) {
                enough(count(r))
            } else {
                let sig = f.cov.sigma;
                let mut res = Vec::new();
                let mut fb: Vec<Block> = f.inliers.clone();
                for b in fb.iter_mut() {
                    ctx.whiten(&f.state, b);
                }
                ctx.residuals(&f.state, &fb, &mut res);
                let mut rb: Vec<Block> = Vec::new();
                // Rotation-model blocks of the full model's inliers.
                for b in &fb {
                    rb.push(Block::new(match b.kind {
                        Kind::Line { t, .. } => Kind::RotLine { t },
                        Kind::P01(p) => Kind::RotP01(p),
                        Kind::P12(p) => Kind::RotP12(p),
                        k => k,
                    }));
                }
                for b in rb.iter_mut() {
                    ctx.whiten(&r.state, b);
                }
                let mut rres = Vec::new();
                ctx.residuals(&r.state, &rb, &mut rres);
                let xs = |blocks: &[Block], res: &[f64], g: usize| -> Vec<f64> {
                    let mut off = 0;
                    let mut out = vec![];
                    for b in blocks {
                        let d = b.dim();
                        if b.group() == g {
                            out.push(
                                res[off..off + d].iter().map(|v| v * v).sum::<f64>()
                                    / sig[g].powi(2),
                            );
                        }
                        off += d;
                    }
                    out
                };
                let (gl_f, nl) = gric_data(xs(&fb, &res, 0).into_iter(), 6.0, 4.0);
                let (gp_f, np) = gric_data(xs(&fb, &res, 1).into_iter(), 4.0, 3.0);
                let (gl_r, _) = gric_data(xs(&rb, &rres, 0).into_iter(), 6.0, 2.0);
                let (gp_r, _) = gric_data(xs(&rb, &rres, 1).into_iter(), 4.0, 2.0);
                let rn = (6 * nl + 4 * np).max(1) as f64;
                let k_full = if mode == Mode::Full { 11.0 } else { 10.0 };
                let g_full = gl_f + gp_f + rn.ln() * k_full;
                let g_rot = gl_r + gp_r + rn.ln() * 6.0;
                g_rot < g_full && enough(count(r))
            }
        }
    };
    let chosen = if use_rotation { rot } else { full };
    let Some(fit) = chosen else {
        return fallback(iterations);
    };
    let c = count(&fit);
    if !enough(c) {
        return fallback(iterations);
    }
    let model_mode = if use_rotation { Mode::Rotation } else { mode };

    // Covariance in the 11 coordinates: the free directions from the fit, the
    // others uninformative.
    let m = fit.cov.basis.len();
    let mut b = DMatrix::zeros(11, m);
    for (k, col) in fit.cov.basis.iter().enumerate() {
        b.set_column(k, col);
    }
    let pf = &b * &fit.cov.p_red * b.transpose();
    let mut cov = Mat11::from_fn(|i, j| pf[(i, j)]);
    let comp = Mat11::identity() - Mat11::from_fn(|i, j| (&b * b.transpose())[(i, j)]);
    cov += comp * UNINFORMATIVE_VARIANCE;
    let floor = opts.rotation_sigma_floor.powi(2);
    if floor.is_finite() && floor > 0.0 {
        for k in 0..6 {
            cov[(k, k)] += floor;
        }
    }
    cov = (cov + cov.transpose()) * 0.5;

    // Degeneracy: rotation information with the translation marginalised.
    let info = &fit.cov.info_data;
    let nr = 6.min(m);
    let a = info.view((0, 0), (nr, nr)).into_owned();
    let schur = if m > nr {
        let bm = info.view((0, nr), (nr, m - nr)).into_owned();
        let cm = info.view((nr, nr), (m - nr, m - nr)).into_owned();
        cm.clone()
            .cholesky()
            .map(|ch| &a - &bm * ch.solve(&bm.transpose()))
    } else {
        Some(a)
    };
    let rot_degenerate = schur.is_none_or(|s| {
        let ev = s.symmetric_eigen().eigenvalues;
        let max = ev.max();
        !(max > 0.0 && ev.min() > opts.degenerate_ratio * max)
    });
    // Any other unobserved combination (e.g. parallel lines leave the motion along
    // them unobserved): the information in correlation form, so that the units of
    // rotations and translations do not matter.
    let dg = info.diagonal();
    let dmax = dg.max();
    let any_degenerate = !(dmax > 0.0 && dg.min() > dmax * 1e-12) || {
        let s = dg.map(|v| 1.0 / v.sqrt());
        let corr = DMatrix::from_fn(m, m, |i, j| info[(i, j)] * s[i] * s[j]);
        corr.symmetric_eigen().eigenvalues.min() < opts.degenerate_ratio
    };
    // Parallel lines, checked directly: one direction perpendicular to every
    // back-projected plane (the normals `R_i l_i` in camera 0) — the smallest
    // eigenvalue of `Σ m mᵀ` over the inlier triples' planes vanishes next to the
    // middle one — and the points cannot carry the motion alone. (Per-line 3-D
    // directions would be too noisy: the planes of one line nearly coincide.)
    let parallel = {
        let pose = fit.state.pose();
        let mut d = Matrix3::zeros();
        let mut n = 0;
        for bl in &fit.inliers {
            if let Kind::Line { t, .. } | Kind::RotLine { t } = bl.kind {
                for v in 0..3 {
                    let m = pose.view(v).0 * ctx.lines[t][v];
                    d += m * m.transpose();
                }
                n += 1;
            }
        }
        let ev = d.symmetric_eigenvalues();
        let mut e = [ev[0], ev[1], ev[2]];
        e.sort_by(f64::total_cmp);
        n > 0 && e[0] < PARALLEL_SPREAD * e[1] && !points_possible
    };
    let degenerate = rot_degenerate || any_degenerate || parallel;

    let mut state = fit.state;
    let status = if degenerate {
        MotionStatus::DegenerateLines
    } else if use_rotation {
        MotionStatus::NoTranslation
    } else {
        MotionStatus::Ok
    };
    if model_mode == Mode::Rotation {
        state.c1 = Vector3::zeros();
        state.c2 = Vector3::zeros();
    }
    let mut line_inliers = vec![false; n_l];
    let mut pi01 = vec![false; n01];
    let mut pi12 = vec![false; n12];
    let mut ss = 0.0;
    let mut nl = 0usize;
    let mut lb: Vec<Block> = fit
        .inliers
        .iter()
        .copied()
        .filter(|b| b.group() == 0)
        .collect();
    for bl in &fit.inliers {
        match bl.kind {
            Kind::Line { t, .. } | Kind::RotLine { t } => line_inliers[t] = true,
            Kind::P01(p) | Kind::RotP01(p) => pi01[p] = true,
            Kind::P12(p) | Kind::RotP12(p) => pi12[p] = true,
        }
    }
    if !lb.is_empty() {
        for bl in lb.iter_mut() {
            ctx.whiten(&fit.state, bl);
        }
        let mut res = Vec::new();
        ctx.residuals(&fit.state, &lb, &mut res);
        ss = res.iter().map(|v| v * v).sum();
        nl = res.len();
    }
    let out = ThreeViewMotion {
        pose: state.pose(),
        covariance: cov,
        line_inliers,
        point_inliers_01: pi01,
        point_inliers_12: pi12,
        status,
        rms_line: if nl > 0 { (ss / nl as f64).sqrt() } else { 0.0 },
        iterations,
    };
    if out.covariance.iter().all(|v| v.is_finite())
        && out.pose.r_c0_c1.matrix().iter().all(|v| v.is_finite())
        && out.pose.r_c0_c2.matrix().iter().all(|v| v.is_finite())
        && out.pose.c2_c0.iter().all(|v| v.is_finite())
    {
        out
    } else {
        fallback(iterations)
    }
}

impl ThreeViewMotion {
    fn state(&self) -> State {
        State {
            r1: *self.pose.r_c0_c1.matrix(),
            r2: *self.pose.r_c0_c2.matrix(),
            c1: self.pose.c1_c0,
            c2: self.pose.c2_c0,
        }
    }

    fn moved(&self) -> bool {
        self.pose.c1_c0.norm() > 0.0
    }

    /// Pair (0,1) and pair (1,2) in exactly the RelativeMotion conventions (q_c0_c1 rotates camera-1 coords into camera-0
    /// coords; unit direction of camera 1's centre in camera 0; 5×5 covariance [δθ; δt] as RelativeMotion documents),
    /// the (1,2) one with its covariance propagated through the Jacobian of the composition.
    pub fn pair_01(&self) -> PairMotion {
        let idx = [0, 1, 2, 6, 7];
        let p = Matrix5::from_fn(|i, j| self.covariance[(idx[i], idx[j])]);
        let t = if self.moved() {
            Unit::new_normalize(self.pose.c1_c0)
        } else {
            Unit::new_unchecked(Vector3::z())
        };
        PairMotion {
            q_c0_c1: UnitQuaternion::from_rotation_matrix(&self.pose.r_c0_c1),
            t_c0: t,
            covariance: p,
        }
    }

    /// See [`Self::pair_01`]: `q_c1_c2` rotates camera-2 coordinates into camera-1
    /// coordinates, the direction is camera 2's centre in camera 1.
    pub fn pair_12(&self) -> PairMotion {
        let s = self.state();
        let (r12, c12) = s.pair12();
        let moved = self.moved() && c12.norm() > 1e-12;
        let t12 = if moved { c12.normalize() } else { Vector3::z() };
        // Jacobian of the (1,2) error coordinates by the 11 parameters.
        const H: f64 = 1e-6;
        let mut j = SMatrix::<f64, 5, 11>::zeros();
        for k in 0..11 {
            let mut d = Vec11::zeros();
            d[k] = H;
            let e = |d: &Vec11| {
                let (r, c) = s.retract(d).pair12();
                let c = if moved { c.normalize() } else { t12 };
                pose_error(&r12, &t12, &r, &c)
            };
            j.set_column(k, &((e(&d) - e(&(-d))) / (2.0 * H)));
        }
        let mut p = j * self.covariance * j.transpose();
        if !moved || self.status == MotionStatus::TooFewInliers {
            // Direction undetermined: no leakage of the placeholder variance.
            for a in 0..5 {
                for b in 3..5 {
                    p[(a, b)] = 0.0;
                    p[(b, a)] = 0.0;
                }
            }
            p[(3, 3)] = UNINFORMATIVE_VARIANCE;
            p[(4, 4)] = UNINFORMATIVE_VARIANCE;
        }
        if self.status == MotionStatus::TooFewInliers {
            // The rotation blocks are placeholders too (or the prior's σ).
            let sg = self.covariance[(3, 3)].max(self.covariance[(0, 0)]);
            for a in 0..3 {
                for b in 0..3 {
                    p[(a, b)] = if a == b { sg } else { 0.0 };
                }
            }
        }
        // Closed form: `from_matrix` iterates, and never ends on a non-finite matrix.
        let q12 = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r12));
        PairMotion {
            q_c0_c1: UnitQuaternion::new_normalize(q12.into_inner()),
            t_c0: Unit::new_unchecked(t12),
            covariance: (p + p.transpose()) * 0.5,
        }
    }
}

/// One pair's motion in the [`crate::vision::motion::RelativeMotion`] conventions: `q_c0_c1` rotates
/// camera-1 coordinates into camera-0 coordinates, `t_c0` is the unit direction of
/// camera 1's centre in camera 0, `covariance` is that of `[δθ; δt]`
/// ([`crate::vision::motion::pose_error`]'s coordinates at this estimate).
#[derive(Debug, Clone, Copy)]
pub struct PairMotion {
    pub q_c0_c1: UnitQuaternion<f64>,
    pub t_c0: Unit<Vector3<f64>>,
    pub covariance: Matrix5<f64>,
}

/// Fuses two estimates of the same pair: the window `(k−1, k, k+1)` gives pair
/// `(k, k+1)` as its second pair and the window `(k, k+1, k+2)` as its first.
/// Their errors are correlated (the windows share frames `k` and `k+1`, so the same
/// segments and tracks), by an amount nobody knows, so this is covariance
/// intersection with ω = ½: the information-weighted mean in the tangent space at
/// `a` (the mean independent errors would give), with covariance `2 (I_a + I_b)⁻¹`,
/// which is consistent whatever the correlation: the same estimate twice gives its
/// own `P` back, not `P / 2`. `None` when either covariance
/// is not positive definite or anything is not finite.
///
/// There is no consistency gate: when the two disagree, one window's third frame
/// went wrong and nothing here tells which. Measured on KITTI stride 3 (lines
/// alone), a χ²₃ 99.9 % gate on these covariances (NEES mean ≈ 9, overconfident)
/// refused 3 of 15 pairs and kept the worse estimate in them: max error 2.08°
/// against 0.36° fused.
pub fn fuse_pair_estimates(a: &PairMotion, b: &PairMotion) -> Option<PairMotion> {
    let (ra, rb) = (
        a.q_c0_c1.to_rotation_matrix(),
        b.q_c0_c1.to_rotation_matrix(),
    );
    let e = pose_error(ra.matrix(), &a.t_c0, rb.matrix(), &b.t_c0);
    let info_a = a.covariance.cholesky()?.inverse();
    let info_b = b.covariance.cholesky()?.inverse();
    let sum = (info_a + info_b).cholesky()?;
    let d = sum.solve(&(info_b * e));
    let p = sum.inverse() * 2.0;
    let (r, c) = crate::vision::motion::refine::retract(ra.matrix(), &a.t_c0, &d);
    let finite = r
        .iter()
        .chain(c.iter())
        .chain(p.iter())
        .all(|v| v.is_finite());
    finite.then(|| PairMotion {
        // `retract` gives an orthonormal matrix (exp of a finite rotation vector
        // times a rotation); `from_rotation_matrix` is closed-form, unlike
        // `from_matrix`, which iterates.
        q_c0_c1: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        t_c0: Unit::new_normalize(c),
        covariance: (p + p.transpose()) * 0.5,
    })
}

#[cfg(test)]
mod tests;
