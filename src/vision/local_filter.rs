//! The seed's decentralised vision architecture (Randeniya 2007, §5.1 and §5.3): the
//! visual-odometry rows pass through a vision-only local filter before the master (our
//! INS error-state filter) sees them. [`decentralise`] turns the `rel.csv` rows into
//! filtered rows of the same type, so the same master runs on either input.
//!
//! **What is filtered.** The local filter is the seed's [`VisionLocalKf`] on
//! `X = [T, Ṫ, q]`. Its "constant" model only makes sense for quantities that stay
//! constant while the van drives steadily, and the frame interval of `georef vo`
//! varies (0.37–0.62 s), so each row `(R_c0c1, u_c0)` over `Δt = t1 − t0` is first
//! made interval-free:
//! * `q = Exp(ω · 1 s)` with `ω = Log(R_c0c1)/Δt`, the mean rotation rate in camera
//!   axes (constant on a steady curve);
//! * `T = Exp(−½ Log R_c0c1) u_c0`, the travel direction in the camera frame half way
//!   between the two frames: on a circular arc the chord is parallel to the tangent at
//!   its middle, so `T` is the same for any interval.
//!
//! The filtered values are mapped back with the row's own `Δt`. Optionally the seed's
//! causal moving median (outliers) and moving average (§7) run on `[ω, T]` before the
//! local filter. A χ² gate on the local innovation (not in the seed) keeps a wrong
//! match set out of the local state, where it would be smeared over the following
//! rows; a refused row is not handed to the master.
//!
//! **Covariance for the master.** Each output carries two 5×5 covariances of the
//! master's residual (rotation vector of `R_c0c1` in camera-0 axes, then two angles of
//! the direction in the tangent plane at `u_c0`), both mapped from the local filter's
//! 10-state covariance through the exact output map (central differences, so the unit
//! norms of `q` and `T` and the `Δt` scaling are accounted for):
//! * [`FilteredPose::cov`]: the error of this one output (`J P Jᵀ`);
//! * [`FilteredPose::cov_long_run`]: the long-run (zero-frequency) covariance of the
//!   output errors, `Σ = Σⱼ E[e_k e_{k−j}ᵀ]`. Consecutive outputs share all earlier
//!   measurements, so their errors are correlated: with the filter's error recursion
//!   `e_k = A e_{k−1} + η_k`, `A = (I − KH)Φ`, the sum over all lags is
//!   `(I − A)⁻¹P + P(I − A)⁻ᵀ − P` (computed with this step's gain).
//!
//! The master is given `Σ` (inflation of R by the correlation), not `P`. Why this and
//! not the alternatives of decentralised-filter theory:
//! * the seed hands the local output over as independent measurements with a tuned R;
//!   with `P` as R that counts each raw measurement about 1/K times, a filter that
//!   is overconfident by that factor over any span longer than the local filter's
//!   time constant (and a 60 s outage is far longer);
//! * Carlson's federated filter shares information by resetting the local filters
//!   from the master's fused estimate; here the local states (relative motion of
//!   frame pairs) are not master states, so there is nothing to reset them to;
//! * removing the local prior exactly (the information-filter difference
//!   `R_eq⁻¹ = P⁻¹ − P⁻⁻¹`, Drummond's "tracklets") gives back, for `H = I`, exactly the
//!   raw measurement: the pre-stage would be a no-op.
//!
//! With `Σ`, N successive outputs carry the information of N independent measurements
//! of covariance `Σ` — what they truly hold over spans longer than the correlation
//! time — while the high-frequency noise is still filtered out. For unit-DC-gain
//! filters the measurement-noise part of `Σ` is the raw noise itself, so the local
//! filter cannot add information; it adds the lag of its constant model. Measured on
//! the acceptance captures (`georef vo` rows: heavy-tailed errors, median direction
//! error 0.06°, 95th percentile 0.2–2°), the master's own gate against the INS
//! prediction rejects outliers better than this constant-motion model, so the
//! centralised architecture stays the default.
//!
//! The master takes one rotation and one direction σ for all rows
//! (`VisionAidingParams`), so [`Decentralised::rotation_sigma`] and
//! [`Decentralised::direction_sigma`] are the medians over the filtered rows of the
//! largest standard deviation of `Σ`'s rotation and direction blocks (the local
//! filter is at steady state within a few rows; the spread is printed).

use crate::filter::measurements::RelativePose;
use crate::vision::motion::smoothing::{LocalKfParams, MedianMovingAverage, VisionLocalKf};
use nalgebra::{Quaternion, SMatrix, SVector, SymmetricEigen, UnitQuaternion, Vector3};

type Mat10 = SMatrix<f64, 10, 10>;
type Vec10 = SVector<f64, 10>;
/// Covariance of a relative-pose residual: rotation vector (3), direction angles (2).
pub type Matrix5 = SMatrix<f64, 5, 5>;

/// Settings of the vision-only local filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalFilterParams {
    /// Window of the moving median on `[ω, T]` (1: off).
    pub median_window: usize,
    /// Window of the moving average after the median (1: off).
    pub average_window: usize,
    /// Random-walk density of the rotation rate ω, i.e. the angular acceleration
    /// [rad²/s³].
    pub angular_accel_psd: f64,
    /// Random-walk density of the rate of the unit travel direction [1/s³].
    pub direction_rate_psd: f64,
    /// A row that does not start where the previous one ended, or comes later than
    /// this after it [s], restarts the local filter.
    pub max_gap_s: f64,
    /// Probability of the local filter's χ² innovation gate (7 dof; 1: off). A row
    /// it refuses is not handed to the master; three in a row restart the filter.
    pub gate_probability: f64,
}

impl Default for LocalFilterParams {
    fn default() -> Self {
        Self {
            median_window: 1,
            average_window: 1,
            // A van's yaw rate changes by ~0.05 rad/s per second entering a curve.
            angular_accel_psd: 0.05f64.powi(2),
            // Travel direction against the camera changes with slip and pitch only:
            // ~1 mrad/s per second.
            direction_rate_psd: 1e-6,
            max_gap_s: 2.0,
            gate_probability: 0.9999,
        }
    }
}

/// One row after the local filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilteredPose {
    /// The filtered relative pose (same epochs as the input row).
    pub rel: RelativePose,
    /// Covariance of this output's error (module doc) [rad²].
    pub cov: Matrix5,
    /// Long-run covariance of the output errors (module doc): what the master uses.
    pub cov_long_run: Matrix5,
    pub kind: RowKind,
}

/// What the local filter did with a row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RowKind {
    Filtered,
    /// Passed through unchanged (no direction measured, or no interval), with the raw
    /// noise as covariance.
    PassedThrough,
    /// Refused by the local filter's innovation gate: not handed to the master.
    Rejected,
}

/// Output of [`decentralise`].
#[derive(Debug, Clone, PartialEq)]
pub struct Decentralised {
    pub poses: Vec<FilteredPose>,
    /// Rotation 1σ per axis for the master [rad] (module doc).
    pub rotation_sigma: f64,
    /// Direction 1σ per axis for the master [rad].
    pub direction_sigma: f64,
    /// Starts of the local filter (the first row and every break in the chain).
    pub starts: usize,
    /// Rows passed through without filtering.
    pub passed_through: usize,
    /// Rows refused by the local gate.
    pub rejected: usize,
    /// 10th and 90th percentiles of the per-row rotation and direction σ [rad].
    pub rotation_sigma_p10_p90: (f64, f64),
    pub direction_sigma_p10_p90: (f64, f64),
}

impl Decentralised {
    /// The rows the master receives.
    pub fn relative_poses(&self) -> Vec<RelativePose> {
        self.poses
            .iter()
            .filter(|p| p.kind != RowKind::Rejected)
            .map(|p| p.rel)
            .collect()
    }
}

/// The master's residual geometry for one output: `R_c0c1` and the unit direction.
fn output_of(x: &Vec10, dt: f64) -> (UnitQuaternion<f64>, Vector3<f64>) {
    let d = x.fixed_rows::<3>(0).normalize();
    let q = UnitQuaternion::from_quaternion(Quaternion::new(x[6], x[7], x[8], x[9]));
    let w = q.scaled_axis();
    (
        UnitQuaternion::from_scaled_axis(w * dt),
        UnitQuaternion::from_scaled_axis(w * (0.5 * dt)) * d,
    )
}

/// An orthonormal basis of the plane perpendicular to the unit vector `u`.
fn tangent_basis(u: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let seed = if u.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let b1 = u.cross(&seed).normalize();
    (b1, u.cross(&b1))
}

/// Jacobian of the residual `[Log(R(x) R(x̂)ᵀ), Bᵀ u(x)]` at `x̂` (central differences).
fn output_jacobian(x: &Vec10, dt: f64) -> SMatrix<f64, 5, 10> {
    let (q0, u0) = output_of(x, dt);
    let (b1, b2) = tangent_basis(&u0);
    let res = |xp: &Vec10| {
        let (q, u) = output_of(xp, dt);
        let r = (q * q0.inverse()).scaled_axis();
        SVector::<f64, 5>::new(r.x, r.y, r.z, b1.dot(&u), b2.dot(&u))
    };
    let h = 1e-6;
    let mut j = SMatrix::<f64, 5, 10>::zeros();
    for k in 0..10 {
        let mut xp = *x;
        let mut xm = *x;
        xp[k] += h;
        xm[k] -= h;
        j.set_column(k, &((res(&xp) - res(&xm)) / (2.0 * h)));
    }
    j
}

fn state_of(kf: &VisionLocalKf) -> Vec10 {
    let mut x = Vec10::zeros();
    x.fixed_rows_mut::<3>(0).copy_from(&kf.translation());
    x.fixed_rows_mut::<3>(3).copy_from(&kf.rate());
    let c = kf.orientation().coords; // (x, y, z, w)
    x[6] = c.w;
    x[7] = c.x;
    x[8] = c.y;
    x[9] = c.z;
    x
}

/// `H` of the local filter (`Y = [T, q]`).
fn local_h() -> SMatrix<f64, 7, 10> {
    let mut h = SMatrix::<f64, 7, 10>::zeros();
    for k in 0..3 {
        h[(k, k)] = 1.0;
    }
    for k in 0..4 {
        h[(3 + k, 6 + k)] = 1.0;
    }
    h
}

/// Long-run covariance `(I − A)⁻¹P + P(I − A)⁻ᵀ − P` of the filter's error sequence,
/// `A = (I − KH)Φ` with the gain of this step (module doc). `None` when `I − A` is
/// singular (no gain).
fn long_run(p_prior: &Mat10, p_post: &Mat10, dt: f64, r: &SMatrix<f64, 7, 7>) -> Option<Mat10> {
    let h = local_h();
    let s = h * p_prior * h.transpose() + r;
    let k = p_prior * h.transpose() * s.try_inverse()?;
    let mut phi = Mat10::identity();
    for i in 0..3 {
        phi[(i, 3 + i)] = dt;
    }
    let a = (Mat10::identity() - k * h) * phi;
    let x = (Mat10::identity() - a).try_inverse()?;
    let sigma = x * p_post + p_post * x.transpose() - p_post;
    Some(0.5 * (sigma + sigma.transpose()))
}

/// NIS of the measurement `Y = [T, q]` against the predicted state (the quaternion
/// sign-aligned as the update does).
fn innovation_nis(
    kf: &VisionLocalKf,
    t: &Vector3<f64>,
    q: &UnitQuaternion<f64>,
    r: &SMatrix<f64, 7, 7>,
) -> f64 {
    let x = state_of(kf);
    let c = q.coords;
    let mut qm = nalgebra::Vector4::new(c.w, c.x, c.y, c.z);
    if qm.dot(&x.fixed_rows::<4>(6)) < 0.0 {
        qm = -qm;
    }
    let mut y = SVector::<f64, 7>::zeros();
    y.fixed_rows_mut::<3>(0).copy_from(t);
    y.fixed_rows_mut::<4>(3).copy_from(&qm);
    let h = local_h();
    let nu = y - h * x;
    let s = h * kf.covariance() * h.transpose() + r;
    s.try_inverse()
        .map_or(f64::INFINITY, |si| (nu.transpose() * si * nu)[0])
}

/// Largest standard deviation of a symmetric block.
fn max_sigma(m: nalgebra::DMatrix<f64>) -> f64 {
    SymmetricEigen::new(m).eigenvalues.max().max(0.0).sqrt()
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

/// One chain of consecutive rows through the local filter.
struct Chain {
    kf: VisionLocalKf,
    mma: MedianMovingAverage<6>,
    /// Mid-interval time of the last filtered row [s].
    t_mid: f64,
    /// End of the last row [s].
    t1: f64,
    /// Rows refused in a row.
    refused: u32,
}

/// Runs `rows` (sorted by time) through the vision-only local filter. `rotation_sigma`
/// and `direction_sigma` [rad] are the raw rows' noise (1σ per axis), the local
/// filter's measurement noise. See the module doc for what comes out.
pub fn decentralise(
    rows: &[RelativePose],
    rotation_sigma: f64,
    direction_sigma: f64,
    params: &LocalFilterParams,
) -> Decentralised {
    let raw_cov = {
        let mut c = Matrix5::zeros();
        for k in 0..3 {
            c[(k, k)] = rotation_sigma.powi(2);
        }
        for k in 3..5 {
            c[(k, k)] = direction_sigma.powi(2);
        }
        c
    };
    let r_t = direction_sigma.powi(2);
    let mut chain: Option<Chain> = None;
    let mut poses = Vec::with_capacity(rows.len());
    let (mut starts, mut passed_through, mut rejected) = (0, 0, 0);
    let gate = if params.gate_probability < 1.0 {
        crate::filter::measurements::chi2_gate(7, params.gate_probability)
    } else {
        f64::INFINITY
    };
    for rel in rows {
        let dt = rel.t1 - rel.t0;
        let dir = rel.t_c0.filter(|t| t.norm() > 0.5);
        let (Some(u), true) = (dir, dt > 1e-6) else {
            // Nothing for the local filter (it predicts across the row): the master
            // applies the rotation alone.
            passed_through += 1;
            if let Some(c) = chain.as_mut() {
                c.t1 = rel.t1;
            }
            poses.push(FilteredPose {
                rel: *rel,
                cov: raw_cov,
                cov_long_run: raw_cov,
                kind: RowKind::PassedThrough,
            });
            continue;
        };
        let phi = rel.q_c0_c1.scaled_axis();
        let w = phi / dt;
        let d = UnitQuaternion::from_scaled_axis(-0.5 * phi) * u.normalize();
        let t_mid = 0.5 * (rel.t0 + rel.t1);
        let continues = chain.as_ref().is_some_and(|c| {
            (rel.t0 - c.t1).abs() < 1e-3 && t_mid - c.t_mid < params.max_gap_s && c.refused < 3
        });
        // ω's measurement noise: σ/Δt per axis; the quaternion's vector part is ω/2.
        let r_q = (rotation_sigma / (2.0 * dt)).powi(2);
        let kf_params = LocalKfParams {
            q_rate: params.direction_rate_psd,
            q_quat: params.angular_accel_psd / 4.0,
            r_translation: r_t,
            r_quat: r_q,
        };
        if !continues {
            starts += 1;
            chain = None;
        }
        let mut r7 = SMatrix::<f64, 7, 7>::zeros();
        for k in 0..3 {
            r7[(k, k)] = r_t;
        }
        for k in 3..7 {
            r7[(k, k)] = r_q;
        }
        let (kf, sigma_lr) = match chain.as_mut() {
            None => {
                let mut mma = MedianMovingAverage::new(params.median_window, params.average_window);
                let s = mma.push([w.x, w.y, w.z, d.x, d.y, d.z]);
                let dm = Vector3::new(s[3], s[4], s[5]).normalize();
                let qm = UnitQuaternion::from_scaled_axis(Vector3::new(s[0], s[1], s[2]));
                // Starts at the first measurement with its own noise; the direction
                // rate is unknown to ~10 mrad/s.
                let kf = VisionLocalKf::new(dm, qm, r_t, 1e-4, r_q, kf_params);
                let p = *kf.covariance();
                let c = chain.insert(Chain {
                    kf,
                    mma,
                    t_mid,
                    t1: rel.t1,
                    refused: 0,
                });
                (&c.kf, p)
            }
            Some(c) => {
                let s = c.mma.push([w.x, w.y, w.z, d.x, d.y, d.z]);
                let dm = Vector3::new(s[3], s[4], s[5]).normalize();
                let qm = UnitQuaternion::from_scaled_axis(Vector3::new(s[0], s[1], s[2]));
                let step = t_mid - c.t_mid;
                *c.kf.params_mut() = kf_params;
                c.kf.predict(step, None);
                let p_prior = *c.kf.covariance();
                c.t_mid = t_mid;
                c.t1 = rel.t1;
                if innovation_nis(&c.kf, &dm, &qm, &r7) > gate {
                    // The constant-motion prediction and this row disagree beyond
                    // the noise: a wrong match set, most likely.
                    c.refused += 1;
                    rejected += 1;
                    poses.push(FilteredPose {
                        rel: *rel,
                        cov: raw_cov,
                        cov_long_run: raw_cov,
                        kind: RowKind::Rejected,
                    });
                    continue;
                }
                c.refused = 0;
                c.kf.update(&dm, &qm);
                let p_post = *c.kf.covariance();
                let lr = long_run(&p_prior, &p_post, step, &r7).unwrap_or(p_post);
                (&c.kf, lr)
            }
        };
        let x = state_of(kf);
        let j = output_jacobian(&x, dt);
        let cov = j * kf.covariance() * j.transpose();
        let mut cov_lr = j * sigma_lr * j.transpose();
        if SymmetricEigen::new(cov_lr).eigenvalues.min() < 0.0 {
            cov_lr = cov; // not at steady state: no correlation estimate
        }
        let (q_out, u_out) = output_of(&x, dt);
        poses.push(FilteredPose {
            rel: RelativePose {
                t0: rel.t0,
                t1: rel.t1,
                q_c0_c1: q_out,
                t_c0: Some(u_out),
            },
            cov: 0.5 * (cov + cov.transpose()),
            cov_long_run: 0.5 * (cov_lr + cov_lr.transpose()),
            kind: RowKind::Filtered,
        });
    }
    let mut rot: Vec<f64> = Vec::new();
    let mut dir: Vec<f64> = Vec::new();
    for p in poses.iter().filter(|p| p.kind == RowKind::Filtered) {
        rot.push(max_sigma(p.cov_long_run.view((0, 0), (3, 3)).into_owned()));
        dir.push(max_sigma(p.cov_long_run.view((3, 3), (2, 2)).into_owned()));
    }
    rot.sort_by(f64::total_cmp);
    dir.sort_by(f64::total_cmp);
    let or_raw = |v: f64, raw: f64| if v.is_finite() { v } else { raw };
    Decentralised {
        rotation_sigma: or_raw(percentile(&rot, 0.5), rotation_sigma),
        direction_sigma: or_raw(percentile(&dir, 0.5), direction_sigma),
        rotation_sigma_p10_p90: (percentile(&rot, 0.1), percentile(&rot, 0.9)),
        direction_sigma_p10_p90: (percentile(&dir, 0.1), percentile(&dir, 0.9)),
        poses,
        starts,
        passed_through,
        rejected,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal, Uniform};

    const ROT_SIGMA: f64 = 0.01 * std::f64::consts::PI / 180.0;
    const DIR_SIGMA: f64 = 0.5 * std::f64::consts::PI / 180.0;

    /// A true relative pose and the raw row measured from it.
    struct Row {
        truth: RelativePose,
        meas: RelativePose,
    }

    /// `n` rows at frame intervals uniform in 0.37–0.62 s (those of `georef vo` on the
    /// acceptance captures). The true rotation rate ω and travel direction T follow
    /// the local filter's own model with densities `accel_psd`, `dir_psd` (0: constant
    /// motion); each row gets rotation and direction noise of `ROT_SIGMA`, `DIR_SIGMA`.
    fn simulate(n: usize, accel_psd: f64, dir_psd: f64, seed: u64) -> Vec<Row> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let g = Normal::new(0.0, 1.0).expect("valid");
        let interval = Uniform::new(0.37, 0.62).expect("valid");
        let mut w = Vector3::new(0.002, -0.004, 0.05); // slight pitch, 0.05 rad/s turn
        let mut d = Vector3::new(0.08, 0.014, 0.9966).normalize();
        let mut d_rate = Vector3::<f64>::zeros();
        let mut t0 = 1000.0;
        let mut t_mid_prev: Option<f64> = None;
        let mut rows = Vec::with_capacity(n);
        for _ in 0..n {
            let dt = interval.sample(&mut rng);
            let t_mid = t0 + 0.5 * dt;
            if let Some(tp) = t_mid_prev {
                let s = t_mid - tp;
                w += Vector3::from_fn(|_, _| g.sample(&mut rng)) * (accel_psd * s).sqrt();
                // Exact discrete constant-velocity noise per axis.
                for k in 0..3 {
                    let (a, b) = (g.sample(&mut rng), g.sample(&mut rng));
                    let q = dir_psd;
                    let (p11, p12, p22) = (q * s.powi(3) / 3.0, q * s * s / 2.0, q * s);
                    let l11 = p11.sqrt();
                    let (l21, l22) = if l11 > 0.0 {
                        (p12 / l11, (p22 - (p12 / l11).powi(2)).max(0.0).sqrt())
                    } else {
                        (0.0, 0.0)
                    };
                    d[k] += s * d_rate[k] + l11 * a;
                    d_rate[k] += l21 * a + l22 * b;
                }
            }
            // Stay on the unit sphere: the model's noise in the tangent plane.
            d = d.normalize();
            d_rate -= d * d.dot(&d_rate);
            t_mid_prev = Some(t_mid);
            let q_true = UnitQuaternion::from_scaled_axis(w * dt);
            let u_true = UnitQuaternion::from_scaled_axis(w * (0.5 * dt)) * d.normalize();
            let n_rot = Vector3::from_fn(|_, _| g.sample(&mut rng)) * ROT_SIGMA;
            let (b1, b2) = tangent_basis(&u_true);
            let u_meas = (u_true
                + b1 * (DIR_SIGMA * g.sample(&mut rng))
                + b2 * (DIR_SIGMA * g.sample(&mut rng)))
            .normalize();
            let truth = RelativePose {
                t0,
                t1: t0 + dt,
                q_c0_c1: q_true,
                t_c0: Some(u_true),
            };
            rows.push(Row {
                truth,
                meas: RelativePose {
                    q_c0_c1: UnitQuaternion::from_scaled_axis(n_rot) * q_true,
                    t_c0: Some(u_meas),
                    ..truth
                },
            });
            t0 += dt;
        }
        rows
    }

    /// The master's residual of `est` against the truth: rotation vector, then the
    /// direction in the tangent plane at `est`'s direction.
    fn error(est: &RelativePose, truth: &RelativePose) -> SVector<f64, 5> {
        let r = (truth.q_c0_c1 * est.q_c0_c1.inverse()).scaled_axis();
        let ue = est.t_c0.expect("direction");
        let ut = truth.t_c0.expect("direction");
        let (b1, b2) = tangent_basis(&ue);
        SVector::<f64, 5>::new(r.x, r.y, r.z, b1.dot(&ut), b2.dot(&ut))
    }

    /// RMS of the rotation and direction errors of `est` over rows `from..`.
    fn rms(est: &[RelativePose], rows: &[Row], from: usize) -> (f64, f64) {
        let (mut r, mut d, mut n) = (0.0, 0.0, 0.0);
        for (e, row) in est.iter().zip(rows).skip(from) {
            let v = error(e, &row.truth);
            r += v.fixed_rows::<3>(0).norm_squared();
            d += v.fixed_rows::<2>(3).norm_squared();
            n += 1.0;
        }
        ((r / n).sqrt(), (d / n).sqrt())
    }

    fn meas(rows: &[Row]) -> Vec<RelativePose> {
        rows.iter().map(|r| r.meas).collect()
    }

    #[test]
    fn constant_motion_comes_out_closer_to_the_truth() {
        let rows = simulate(600, 0.0, 0.0, 1);
        let raw = meas(&rows);
        let out = decentralise(&raw, ROT_SIGMA, DIR_SIGMA, &LocalFilterParams::default());
        assert_eq!((out.starts, out.passed_through), (1, 0));
        let (rr, rd) = rms(&raw, &rows, 50);
        let (fr, fd) = rms(&out.relative_poses(), &rows, 50);
        // The default model lets ω change fast (a van entering a curve), against
        // which the VO rotation is far more precise: the rotation is kept as measured
        // (neither smoothed nor harmed); the direction is smoothed.
        assert!(fd < 0.6 * rd, "direction: filtered {fd} raw {rd}");
        assert!(fr < 1.05 * rr, "rotation: filtered {fr} raw {rr}");
        // A model that knows the rate is constant smooths the rotation too.
        let tight = LocalFilterParams {
            angular_accel_psd: 1e-12,
            ..Default::default()
        };
        let out = decentralise(&raw, ROT_SIGMA, DIR_SIGMA, &tight);
        let (fr, _) = rms(&out.relative_poses(), &rows, 50);
        assert!(fr < 0.4 * rr, "rotation: filtered {fr} raw {rr}");
    }

    #[test]
    fn covariances_are_consistent_with_the_errors() {
        // ω wanders (a 1500 s random walk of the default density would reach 2 rad/s).
        let p = LocalFilterParams {
            angular_accel_psd: 1e-4,
            ..Default::default()
        };
        let rows = simulate(3000, p.angular_accel_psd, p.direction_rate_psd, 2);
        let out = decentralise(&meas(&rows), ROT_SIGMA, DIR_SIGMA, &p);
        let errs: Vec<SVector<f64, 5>> = out
            .poses
            .iter()
            .zip(&rows)
            .map(|(o, r)| error(&o.rel, &r.truth))
            .collect();
        // Each output against its own covariance: mean NEES of χ²₅ is 5.
        let skip = 20;
        assert!(out.rejected < 5, "{}", out.rejected);
        let nees: Vec<f64> = out.poses[skip..]
            .iter()
            .zip(&errs[skip..])
            .filter(|(o, _)| o.kind == RowKind::Filtered)
            .map(|(o, e)| (e.transpose() * o.cov.try_inverse().expect("pd") * e)[0])
            .collect();
        let mean = nees.iter().sum::<f64>() / nees.len() as f64;
        assert!((4.0..6.2).contains(&mean), "mean NEES {mean}");
        // Means over blocks of 40 consecutive outputs: their covariance is the
        // long-run one over 40; the one-output covariance over 40 (independent
        // outputs, what the seed assumes) is overconfident.
        let m = 40;
        let (mut lr, mut naive, mut blocks) = (0.0, 0.0, 0.0);
        for b in (skip..errs.len() - m).step_by(m) {
            let e: SVector<f64, 5> = errs[b..b + m].iter().sum::<SVector<f64, 5>>() / m as f64;
            let s_lr: Matrix5 = out.poses[b..b + m]
                .iter()
                .map(|o| o.cov_long_run)
                .sum::<Matrix5>()
                / (m * m) as f64;
            let s_p: Matrix5 =
                out.poses[b..b + m].iter().map(|o| o.cov).sum::<Matrix5>() / (m * m) as f64;
            lr += (e.transpose() * s_lr.try_inverse().expect("pd") * e)[0];
            naive += (e.transpose() * s_p.try_inverse().expect("pd") * e)[0];
            blocks += 1.0;
        }
        let (lr, naive) = (lr / blocks, naive / blocks);
        eprintln!(
            "mean NEES {mean:.2}; NEES of 40-output means: long-run {lr:.2}, one-output P {naive:.2}; master σ rot {:.4}° dir {:.3}°",
            out.rotation_sigma.to_degrees(),
            out.direction_sigma.to_degrees()
        );
        assert!(
            (3.0..8.0).contains(&lr),
            "block NEES with the long-run covariance {lr}"
        );
        assert!(
            naive > 2.0 * lr,
            "block NEES with P {naive} vs long-run {lr}"
        );
        // The master's σ are of the long-run covariance, not below the raw noise.
        assert!(out.direction_sigma > DIR_SIGMA, "{}", out.direction_sigma);
        assert!(
            out.rotation_sigma > 0.9 * ROT_SIGMA,
            "{}",
            out.rotation_sigma
        );
    }

    #[test]
    fn the_median_stage_or_the_gate_reject_an_outlier() {
        let mut rows = simulate(200, 0.0, 0.0, 3);
        // A wrong match set: the direction 5° and the rotation 1° off.
        let bad = 120;
        let u = rows[bad].truth.t_c0.expect("direction");
        let (b1, _) = tangent_basis(&u);
        rows[bad].meas.t_c0 = Some((u + b1 * 5f64.to_radians().tan()).normalize());
        rows[bad].meas.q_c0_c1 = UnitQuaternion::from_scaled_axis(Vector3::y() * 1f64.to_radians())
            * rows[bad].meas.q_c0_c1;
        let worst = |p: &LocalFilterParams| {
            let out = decentralise(&meas(&rows), ROT_SIGMA, DIR_SIGMA, p);
            let worst = out.poses[bad..bad + 10]
                .iter()
                .zip(&rows[bad..])
                .filter(|(o, _)| o.kind != RowKind::Rejected)
                .map(|(o, r)| error(&o.rel, &r.truth))
                .fold((0.0f64, 0.0f64), |(a, b), e| {
                    (
                        a.max(e.fixed_rows::<3>(0).norm()),
                        b.max(e.fixed_rows::<2>(3).norm()),
                    )
                });
            (worst, out.poses[bad].kind, out.rejected)
        };
        let no_gate = LocalFilterParams {
            gate_probability: 1.0,
            ..Default::default()
        };
        let ((rot_plain, dir_plain), kind, _) = worst(&no_gate);
        assert_eq!(kind, RowKind::Filtered);
        let ((rot_med, dir_med), _, _) = worst(&LocalFilterParams {
            median_window: 5,
            ..no_gate
        });
        // Without the median the spike leaks into the output …
        // (measured: 1.3° and 1.0°).
        assert!(dir_plain > 1f64.to_radians() && rot_plain > 0.5f64.to_radians());
        // … with it the output stays at the noise level.
        // (measured: 0.36°, the filtered noise; the raw is 0.7° RMS)
        assert!(dir_med < 0.6f64.to_radians(), "{}", dir_med.to_degrees());
        assert!(rot_med < 0.05f64.to_radians(), "{}", rot_med.to_degrees());
        // The local filter's innovation gate refuses that one row instead.
        let ((rot_g, dir_g), kind, rejected) = worst(&LocalFilterParams::default());
        assert_eq!((kind, rejected), (RowKind::Rejected, 1));
        assert!(dir_g < 0.6f64.to_radians() && rot_g < 0.05f64.to_radians());
    }

    #[test]
    fn breaks_restart_the_filter_and_rows_without_direction_pass_through() {
        let rows = simulate(60, 0.0, 0.0, 4);
        let mut raw = meas(&rows);
        raw[10].t_c0 = None;
        // 30 s without frames (the camera off between outages).
        for r in raw.iter_mut().skip(30) {
            r.t0 += 30.0;
            r.t1 += 30.0;
        }
        let out = decentralise(&raw, ROT_SIGMA, DIR_SIGMA, &LocalFilterParams::default());
        assert_eq!(out.starts, 2);
        assert_eq!((out.passed_through, out.rejected), (1, 0));
        assert_eq!(out.poses[10].rel, raw[10]);
        assert_eq!(out.poses[10].kind, RowKind::PassedThrough);
        assert_eq!(out.poses[11].kind, RowKind::Filtered);
        // A restart takes the first row as it is.
        let r0 = out.poses[30].rel;
        assert!(r0.q_c0_c1.angle_to(&raw[30].q_c0_c1) < 1e-9);
        assert!((r0.t_c0.unwrap() - raw[30].t_c0.unwrap().normalize()).norm() < 1e-9);
        assert!(
            out.poses
                .iter()
                .zip(&raw)
                .all(|(p, r)| p.rel.t0 == r.t0 && p.rel.t1 == r.t1)
        );
    }
}
