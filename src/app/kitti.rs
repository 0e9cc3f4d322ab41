//! `georef eval-kitti00`: the navigation core on real data, KITTI odometry sequence 00
//! (the GTSAM export in `shared/data/kitti-00-imu-gps`, README §3).
//!
//! The function replays the IMU and GPS twice through [`replay`]: aided throughout, and
//! with one 30 s GNSS outage in the sharpest curve. It then scores both solutions against
//! the ground truth. The navigator aligns itself (in motion here: the car never stands
//! still at the start).
//!
//! **Frames.** The solution is the OXTS IMU in geodetic coordinates. The GPS is local ENU
//! metres, which the reader maps to geodetic about [`KITTI00_ORIGIN`]; [`local_enu`]
//! inverts that exactly. The GT is the camera-0 pose in the frame-0 camera frame
//! (x right, y down, z forward), and it carries no geo-reference. So the GT is tied to the
//! local ENU frame by a fit:
//!
//! ```text
//! p_enu_imu(t) = R · (p_gt_cam(t) + C_gt_cam(t) · l_cam) + t_enu
//! ```
//!
//! * `R`, `t_enu`: rotation and translation from the GT frame to local ENU.
//! * `l_cam`: the IMU's position relative to camera 0, in camera axes (a fixed lever arm).
//!
//! The attitude in the lever-arm term is the GT's own, so the model holds for any
//! IMU-to-camera mounting rotation. The fit alternates two steps: a Horn/Umeyama rigid
//! fit for `R, t_enu` with `l_cam` fixed, then linear least squares for `t_enu, l_cam`
//! with `R` fixed.
//!
//! **Fit target: the GPS fixes.** They are IMU positions (the OXTS reports its IMU), so
//! the reference does not depend on the filter being evaluated. The same model fitted to
//! the aided solution is reported as a diagnostic only. On this data that solution is not
//! trustworthy: see the interpolated IMU spans below.
//!
//! **Limits.**
//! * The component of `l_cam` along the camera's y axis (down) is almost parallel to the
//!   vertical of `t_enu`, because the car stays nearly level. A weak prior (σ 5 m) keeps
//!   it finite, and whatever it misses goes into `t_enu`.
//! * The forward component trades off against any GPS time offset: 0.1 s is about
//!   0.8 m at 8 m/s.
//! * The reference attitude is the GT camera attitude rotated by a boresight, which is
//!   fitted from the gyro against the GT body rates (Kabsch). That fit is also
//!   independent of the filter.
//!
//! **Data check.** The IMU contains spans of about 1.6 s in which all six channels are
//! exactly linear in time, which is how an exporter fills sensor dropouts
//! ([`interpolated_spans`]). They are reported, and the "clean" aided figures leave them
//! out, together with the [`CLEAN_AFTER_SPAN_S`] after each.

use super::replay::{ReplayError, ReplayOptions, ReplayReport, replay};
use crate::attitude::{Euler, slerp};
use crate::config::FilterParams;
use crate::datasets::{
    self, DatasetError, GnssFormat, ImuFormat, KITTI00_GT_TIME_OFFSET_S, KITTI00_ORIGIN,
};
use crate::earth::{Geodetic, c_ne, ecef_to_geodetic, geodetic_to_ecef};
use crate::eval::{self, EpochError, Reference, Summary};
use crate::fusion::Solution;
use crate::ins::{ImuSample, NavState};
use crate::measurement::GnssFix;
use nalgebra::{Isometry3, Matrix3, Matrix6, Rotation3, UnitQuaternion, Vector3, Vector6};
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Length of the GNSS outage [s].
pub const OUTAGE_LENGTH_S: f64 = 30.0;
/// The outage starts at least this long after the first GT epoch [s].
pub const OUTAGE_EARLIEST_AFTER_GT_S: f64 = 60.0;
/// Epochs right after alignment left out of the GT fit (attitude still settling) [s].
pub const FIT_SKIP_AFTER_ALIGNMENT_S: f64 = 10.0;
/// 1σ of the weak prior on the lever-arm components in the GT fit [m].
const LEVER_PRIOR_SIGMA_M: f64 = 5.0;
/// Epochs from the start of an interpolated IMU span to this long after its end are
/// left out of the "clean" aided figures [s].
pub const CLEAN_AFTER_SPAN_S: f64 = 60.0;
/// Shortest run of exactly linear IMU samples reported as interpolated (0.5 s).
pub const INTERPOLATED_MIN_SAMPLES: usize = 50;
/// Largest change of slope between neighbouring samples, on every channel, that still
/// counts as linear [rad/s² or m/s³]. Real data changes slope by ≫ 0.01 per sample
/// (noise); an exact linear fill changes it by rounding only (≈ 1e-9).
const INTERPOLATED_SLOPE_TOL: f64 = 1e-4;
/// Below this GT speed at the first IMU sample, the run counts as starting at rest [m/s].
const STATIC_SPEED_MPS: f64 = 0.2;

/// Body (forward, right, down) to camera (right, down, forward) axes, nominal mounting:
/// `v_cam = C_CAM_B · v_b`.
fn c_cam_b() -> Matrix3<f64> {
    Matrix3::new(
        0.0, 1.0, 0.0, //
        0.0, 0.0, 1.0, //
        1.0, 0.0, 0.0,
    )
}

/// ENU to NED axes: `v_ned = C_NED_ENU · v_enu` (its own inverse).
fn c_ned_enu() -> Matrix3<f64> {
    Matrix3::new(
        0.0, 1.0, 0.0, //
        1.0, 0.0, 0.0, //
        0.0, 0.0, -1.0,
    )
}

#[derive(Debug, thiserror::Error)]
pub enum KittiError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("replay ({run}): {source}")]
    Replay {
        run: &'static str,
        source: ReplayError,
    },
    #[error("KITTI-00 evaluation: {0}")]
    Data(String),
    #[error("report folder {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("plot {path}: {message}")]
    Plot { path: PathBuf, message: String },
}

/// The chosen GNSS outage (IMU clock, seconds of day).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutageWindow {
    pub start: f64,
    pub end: f64,
    /// Net GT heading change across the window [rad] (positive: to the right).
    pub heading_change_rad: f64,
}

impl OutageWindow {
    /// The window in GT time (seconds after GT frame 0).
    pub fn gt_times(&self) -> (f64, f64) {
        (
            self.start - KITTI00_GT_TIME_OFFSET_S,
            self.end - KITTI00_GT_TIME_OFFSET_S,
        )
    }
}

/// The fitted tie between the GT frame and the local ENU frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GtAlignment {
    /// Rotation from the GT frame (frame-0 camera) to local ENU.
    pub r_enu_gt: Rotation3<f64>,
    /// Translation [m], ENU.
    pub t_enu_m: Vector3<f64>,
    /// IMU position relative to camera 0, camera axes (right, down, forward) [m].
    pub lever_imu_cam_m: Vector3<f64>,
    /// The same lever arm in the body frame (forward, right, down), nominal camera
    /// mounting. The down component is weakly observable (see the module docs).
    pub lever_imu_body_m: Vector3<f64>,
    /// Mounting rotation `C_bnom_bimu` of the IMU relative to the nominal camera-derived
    /// body axes, from the gyro against the GT rates, as roll, pitch, yaw [rad].
    pub boresight_rpy_rad: Vector3<f64>,
    /// 3-D RMS of the fit residual against the GPS fixes [m].
    pub residual_rms_m: f64,
    /// 3-D RMS of a rigid fit that ignores the lever arm, for comparison [m].
    pub rigid_only_residual_rms_m: f64,
    /// GPS fixes used in the fit.
    pub epochs: usize,
    /// 3-D RMS residual of the same model fitted to the GNSS-aided solution instead
    /// (a diagnostic: how rigidly the solution matches the GT shape) [m].
    pub aided_fit_residual_rms_m: f64,
}

/// Figures of one replay.
#[derive(Debug, Clone, PartialEq)]
pub struct RunFigures {
    pub summary: Summary,
    pub first_solution_t: f64,
    pub solutions: u64,
    pub gnss_used: u64,
    pub gnss_rejected: u64,
    pub gnss_in_outages: u64,
    pub nhc_updates: u64,
    pub zupt_updates: u64,
    pub covariance_faults: u64,
    /// Wall-clock time of the replay [s].
    pub replay_wall_s: f64,
    /// The consistency monitors and the installation estimate at the end, as
    /// `georef replay` prints them.
    pub consistency: String,
    pub installation: String,
}

/// What [`evaluate`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiReport {
    pub imu_samples: usize,
    pub imu_span: (f64, f64),
    pub gnss_fixes: usize,
    pub gt_poses: usize,
    pub gt_span: (f64, f64),
    /// GT speed at the first IMU sample [m/s], and whether that counts as at rest.
    pub start_speed_mps: f64,
    pub starts_static: bool,
    pub outage: OutageWindow,
    /// IMU spans that are exact linear interpolations (the exporter's fill of sensor
    /// dropouts), IMU clock [s].
    pub interpolated_imu_spans: Vec<(f64, f64)>,
    pub alignment: GtAlignment,
    pub aided: RunFigures,
    /// The aided run over the epochs at least [`CLEAN_AFTER_SPAN_S`] after the end of (and
    /// not inside) any interpolated IMU span: how the core does on valid data.
    pub aided_clean: Summary,
    pub with_outage: RunFigures,
    /// Horizontal error at the last epoch at or before the outage end [m].
    pub outage_end_horizontal_m: f64,
    /// Maximum horizontal error inside the outage window [m].
    pub outage_max_horizontal_m: f64,
    /// Yaw error at the outage end [rad].
    pub outage_end_yaw_rad: f64,
    /// Horizontal error of the aided run at the same epoch, for comparison [m].
    pub aided_at_outage_end_horizontal_m: f64,
    /// Horizontal RMS of the GPS fixes against the aligned GT (the aiding's own error) [m].
    pub gps_vs_gt_horizontal_rms_m: f64,
    /// The fixes' error against the aligned GT as a receiver model: per-axis RMS
    /// (north, east) [m], the white part from the difference of consecutive fixes
    /// (RMS/√2, less what a Gauss–Markov process of the measured time constant
    /// explains), and the time constant [s] (autocorrelation 1/e).
    pub gps_error_model: GpsErrorModel,
    pub read_wall_s: f64,
    pub total_wall_s: f64,
    pub plots: Vec<PathBuf>,
}

/// The GPS fixes' error against the aligned GT, as a receiver characterisation
/// (`gnss.unreported_sigma_m`, `gnss.correlated_fraction`, `gnss.correlation_time_s`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GpsErrorModel {
    pub rms_ne_m: [f64; 2],
    /// RMS/√2 of the differences of consecutive fixes, north and east [m].
    pub step_ne_m: [f64; 2],
    /// Lag at which the autocorrelation of the error (both axes) first drops below 1/e.
    pub correlation_time_s: f64,
    /// The correlated share of the variance this implies for a first-order
    /// Gauss–Markov plus white model.
    pub correlated_fraction: f64,
}

impl GpsErrorModel {
    /// From the per-fix errors `(t, north, east)`, about 1 Hz.
    fn of(errors: &[(f64, f64, f64)]) -> Self {
        let n = errors.len();
        if n < 10 {
            return Self::default();
        }
        let axis = |k: usize| -> Vec<f64> {
            errors
                .iter()
                .map(|e| if k == 0 { e.1 } else { e.2 })
                .collect()
        };
        let (north, east) = (axis(0), axis(1));
        let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        let step = |v: &[f64]| {
            let d: Vec<f64> = v.windows(2).map(|w| w[1] - w[0]).collect();
            rms(&d) / 2f64.sqrt()
        };
        let dt = (errors[n - 1].0 - errors[0].0) / (n - 1) as f64;
        let autocorr = |v: &[f64], lag: usize| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let var: f64 = v.iter().map(|x| (x - m).powi(2)).sum();
            let c: f64 = v.windows(lag + 1).map(|w| (w[0] - m) * (w[lag] - m)).sum();
            c / var
        };
        let lag = (1..n / 2)
            .find(|l| 0.5 * (autocorr(&north, *l) + autocorr(&east, *l)) < (-1f64).exp())
            .unwrap_or(n / 2);
        let tau = lag as f64 * dt;
        let (r, s) = ([rms(&north), rms(&east)], [step(&north), step(&east)]);
        // A Gauss–Markov part of variance c σ² adds c σ² (1 − e^{−dt/τ}) to the step
        // variance; the white part adds (1 − c) σ²: solve for c.
        let var = 0.5 * (r[0] * r[0] + r[1] * r[1]);
        let step_var = 0.5 * (s[0] * s[0] + s[1] * s[1]);
        let rho = (-dt / tau).exp();
        let c = (1.0 - step_var / var) / rho;
        Self {
            rms_ne_m: r,
            step_ne_m: s,
            correlation_time_s: tau,
            correlated_fraction: c.clamp(0.0, 0.999),
        }
    }
}

/// The GT poses on the IMU clock, interpolated linearly in position and by SLERP in
/// attitude.
struct GtTrack {
    t: Vec<f64>,
    pose: Vec<Isometry3<f64>>,
}

impl GtTrack {
    fn at(&self, t: f64) -> Option<Isometry3<f64>> {
        let i = self.t.partition_point(|x| *x < t);
        let tb = *self.t.get(i)?;
        if (tb - t).abs() < 1e-9 {
            return Some(self.pose[i]);
        }
        let ta = *self.t.get(i.checked_sub(1)?)?;
        let (a, b) = (&self.pose[i - 1], &self.pose[i]);
        let u = (t - ta) / (tb - ta);
        let p = a.translation.vector.lerp(&b.translation.vector, u);
        Some(Isometry3::from_parts(
            p.into(),
            slerp(&a.rotation, &b.rotation, u),
        ))
    }

    /// Heading of the camera's forward axis in the GT horizontal plane (x right,
    /// z forward), unwrapped; positive turns right (like NED yaw).
    fn headings(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.pose.len());
        let mut prev: Option<f64> = None;
        for p in &self.pose {
            let f = p.rotation * Vector3::z();
            let mut psi = f.x.atan2(f.z);
            if let Some(q) = prev {
                psi = q + crate::earth::wrap_pi(psi - q);
            }
            out.push(psi);
            prev = Some(psi);
        }
        out
    }
}

/// Local ENU metres about [`KITTI00_ORIGIN`]: the exact inverse of the GPS reader's
/// ENU → ECEF → geodetic conversion.
pub fn local_enu(p: &Geodetic) -> Vector3<f64> {
    c_ned_enu() * eval::local_ned(&KITTI00_ORIGIN, p)
}

/// Geodetic position of local ENU metres, exactly as `read_kitti00_gps` converts.
pub fn geodetic_from_enu(enu: &Vector3<f64>) -> Geodetic {
    let o = KITTI00_ORIGIN;
    ecef_to_geodetic(&(geodetic_to_ecef(&o) + c_ne(o.lat, o.lon) * (c_ned_enu() * enu)))
}

/// The 30 s window with the largest absolute net GT heading change, starting at a GT
/// epoch at least [`OUTAGE_EARLIEST_AFTER_GT_S`] after the first one and ending inside
/// the GT span and before `last_t`.
fn choose_outage(gt: &GtTrack, last_t: f64) -> Option<OutageWindow> {
    let psi = gt.headings();
    let t0 = *gt.t.first()?;
    let t_end = gt.t.last()?.min(last_t);
    let psi_at = |t: f64| -> f64 {
        let i = gt.t.partition_point(|x| *x < t).clamp(1, gt.t.len() - 1);
        let u = (t - gt.t[i - 1]) / (gt.t[i] - gt.t[i - 1]);
        psi[i - 1] + (psi[i] - psi[i - 1]) * u
    };
    let mut best: Option<OutageWindow> = None;
    for (i, &a) in gt.t.iter().enumerate() {
        let b = a + OUTAGE_LENGTH_S;
        if a < t0 + OUTAGE_EARLIEST_AFTER_GT_S || b > t_end {
            continue;
        }
        let d = psi_at(b) - psi[i];
        if best.is_none_or(|w| d.abs() > w.heading_change_rad.abs()) {
            best = Some(OutageWindow {
                start: a,
                end: b,
                heading_change_rad: d,
            });
        }
    }
    best
}

/// Rigid (no scale) least-squares fit `p ≈ R·q + t` (Horn / Umeyama by SVD).
fn rigid_fit(q: &[Vector3<f64>], p: &[Vector3<f64>]) -> Option<(Rotation3<f64>, Vector3<f64>)> {
    let n = q.len().min(p.len());
    if n < 3 {
        return None;
    }
    let qm = q.iter().sum::<Vector3<f64>>() / n as f64;
    let pm = p.iter().sum::<Vector3<f64>>() / n as f64;
    let mut h = Matrix3::zeros();
    for (a, b) in q.iter().zip(p) {
        h += (a - qm) * (b - pm).transpose();
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let r = Rotation3::from_matrix_unchecked(r);
    Some((r, pm - r * qm))
}

/// The fit of `p = R (p_gt + C_gt l) + t` to target points `(t, p_enu)` (IMU positions,
/// local ENU): a Horn/Umeyama rigid fit, then alternating linear least squares.
struct Fit {
    r: Rotation3<f64>,
    t: Vector3<f64>,
    l: Vector3<f64>,
    residual_rms: f64,
    rigid_only_rms: f64,
    epochs: usize,
}

fn fit_gt(gt: &GtTrack, targets: &[(f64, Vector3<f64>)]) -> Result<Fit, KittiError> {
    let mut p_enu = Vec::new();
    let mut p_gt = Vec::new();
    let mut c_gt = Vec::new();
    for (t, p) in targets {
        if let Some(g) = gt.at(*t) {
            p_enu.push(*p);
            p_gt.push(g.translation.vector);
            c_gt.push(g.rotation.to_rotation_matrix().into_inner());
        }
    }
    let n = p_enu.len();
    if n < 20 {
        return Err(KittiError::Data(format!(
            "only {n} epochs overlap the GT: cannot fit the GT frame"
        )));
    }
    let no_fit = || KittiError::Data("the GT fit is degenerate".into());
    let rms = |r: &Rotation3<f64>, t: &Vector3<f64>, l: &Vector3<f64>| -> f64 {
        let s: f64 = (0..n)
            .map(|k| (r * (p_gt[k] + c_gt[k] * l) + t - p_enu[k]).norm_squared())
            .sum();
        (s / n as f64).sqrt()
    };
    let (r0, t0) = rigid_fit(&p_gt, &p_enu).ok_or_else(no_fit)?;
    let rigid_only_rms = rms(&r0, &t0, &Vector3::zeros());
    let (mut r, mut t, mut l) = (r0, t0, Vector3::zeros());
    let prior = 1.0 / (LEVER_PRIOR_SIGMA_M * LEVER_PRIOR_SIGMA_M);
    for _ in 0..200 {
        // (t, l) with R fixed: p − R p_gt = t + R C_gt l.
        let mut nm = Matrix6::zeros();
        let mut rhs = Vector6::zeros();
        for k in 0..n {
            let mut a = nalgebra::SMatrix::<f64, 3, 6>::zeros();
            a.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&Matrix3::identity());
            a.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&(r.matrix() * c_gt[k]));
            nm += a.transpose() * a;
            rhs += a.transpose() * (p_enu[k] - r * p_gt[k]);
        }
        for i in 3..6 {
            nm[(i, i)] += prior;
        }
        let x = nm.cholesky().ok_or_else(no_fit)?.solve(&rhs);
        let l_new = Vector3::new(x[3], x[4], x[5]);
        // (R, t) with l fixed: rigid fit of the GT points moved to the IMU.
        let q: Vec<Vector3<f64>> = (0..n).map(|k| p_gt[k] + c_gt[k] * l_new).collect();
        let (r_new, t_new) = rigid_fit(&q, &p_enu).ok_or_else(no_fit)?;
        let step = (l_new - l).norm() + (r_new.matrix() - r.matrix()).norm();
        (r, t, l) = (r_new, t_new, l_new);
        if step < 1e-10 {
            break;
        }
    }
    Ok(Fit {
        residual_rms: rms(&r, &t, &l),
        rigid_only_rms,
        r,
        t,
        l,
        epochs: n,
    })
}

/// Spans where all six IMU channels are exactly linear in time for at least
/// [`INTERPOLATED_MIN_SAMPLES`] samples: gaps the exporter filled by linear
/// interpolation (real sensor data is never noise-free). The mean rates of trapezoid
/// increments are linear in the interval midpoints exactly when the rates were.
pub fn interpolated_spans(imu: &[ImuSample]) -> Vec<(f64, f64)> {
    let mean = |s: &ImuSample| -> [f64; 6] {
        let w = s.dtheta_b / s.dt;
        let f = s.dvel_b / s.dt;
        [w.x, w.y, w.z, f.x, f.y, f.z]
    };
    let mid = |s: &ImuSample| s.t - 0.5 * s.dt;
    let slope = |a: &ImuSample, b: &ImuSample| -> [f64; 6] {
        let (ra, rb, h) = (mean(a), mean(b), mid(b) - mid(a));
        std::array::from_fn(|i| (rb[i] - ra[i]) / h)
    };
    let linear: Vec<bool> = imu
        .windows(3)
        .map(|w| {
            if w.iter().any(|s| s.dt <= 0.0) {
                return false;
            }
            let (s0, s1) = (slope(&w[0], &w[1]), slope(&w[1], &w[2]));
            (0..6).all(|i| (s1[i] - s0[i]).abs() < INTERPOLATED_SLOPE_TOL)
        })
        .collect();
    let mut spans = Vec::new();
    let mut i = 0;
    while i < linear.len() {
        if !linear[i] {
            i += 1;
            continue;
        }
        let j = i + linear[i..].iter().take_while(|x| **x).count();
        if j - i + 2 >= INTERPOLATED_MIN_SAMPLES {
            // Windows i..j cover samples i..=j+1.
            spans.push((imu[i].t - imu[i].dt, imu[j + 1].t));
        }
        i = j;
    }
    spans
}

/// Mounting rotation `C_bnom_bimu` of the IMU relative to the nominal camera-derived
/// body axes, from the gyro: a Kabsch fit of the IMU's mean rate over each GT interval
/// to the GT's body rate (independent of the filter). Intervals touching `skip` spans
/// are left out.
fn gyro_boresight(gt: &GtTrack, imu: &[ImuSample], skip: &[(f64, f64)]) -> Option<Matrix3<f64>> {
    let c_b: Vec<Matrix3<f64>> = gt
        .pose
        .iter()
        .map(|g| g.rotation.to_rotation_matrix().into_inner() * c_cam_b())
        .collect();
    let mut w_gt = Vec::new();
    let mut w_imu = Vec::new();
    for k in 0..gt.t.len().saturating_sub(1) {
        let (a, b) = (gt.t[k], gt.t[k + 1]);
        if skip.iter().any(|(s, e)| a < e + 0.5 && b > s - 0.5) {
            continue;
        }
        let i0 = imu.partition_point(|s| s.t - s.dt < a - 1e-9);
        let i1 = imu.partition_point(|s| s.t <= b + 1e-9);
        let Some(samples) = imu.get(i0..i1).filter(|v| !v.is_empty()) else {
            continue;
        };
        let dt: f64 = samples.iter().map(|s| s.dt).sum();
        let th: Vector3<f64> = samples.iter().map(|s| s.dtheta_b).sum();
        let rel = Rotation3::from_matrix_unchecked(c_b[k].transpose() * c_b[k + 1]);
        w_gt.push(rel.scaled_axis() / (b - a));
        w_imu.push(th / dt);
    }
    // p_imu ≈ C_bimu_bnom · ω_gt (+ a constant: the gyro bias).
    let (r, _) = rigid_fit(&w_gt, &w_imu)?;
    Some(r.matrix().transpose())
}

/// `C_n_enu` at `pos`: local ENU axes at the origin into the NED axes at `pos`.
fn c_n_enu_at(pos: &Geodetic) -> Matrix3<f64> {
    let o = KITTI00_ORIGIN;
    c_ne(pos.lat, pos.lon).transpose() * c_ne(o.lat, o.lon) * c_ned_enu()
}

/// The GT as a reference trajectory of the IMU: position from the fit, attitude from
/// the GT and the gyro boresight, velocity by central differences.
fn gt_reference(
    gt: &GtTrack,
    fit: &Fit,
    c_bnom_bimu: &Matrix3<f64>,
) -> Result<(Reference, Vec<Vector3<f64>>), KittiError> {
    let enu: Vec<Vector3<f64>> = gt
        .pose
        .iter()
        .map(|g| {
            let c = g.rotation.to_rotation_matrix().into_inner();
            fit.r * (g.translation.vector + c * fit.l) + fit.t
        })
        .collect();
    let n = enu.len();
    let mut states = Vec::with_capacity(n);
    for k in 0..n {
        let (i, j) = (k.saturating_sub(1), (k + 1).min(n - 1));
        let v_enu = if j > i {
            (enu[j] - enu[i]) / (gt.t[j] - gt.t[i])
        } else {
            Vector3::zeros()
        };
        let pos = geodetic_from_enu(&enu[k]);
        let c = gt.pose[k].rotation.to_rotation_matrix().into_inner();
        let c_n_b = c_n_enu_at(&pos) * fit.r.matrix() * c * c_cam_b() * c_bnom_bimu;
        states.push(NavState {
            t: gt.t[k],
            pos,
            v_n: c_n_enu_at(&pos) * v_enu,
            q_nb: UnitQuaternion::from_matrix(&c_n_b),
        });
    }
    let r = Reference::new(states).map_err(KittiError::Data)?;
    Ok((r, enu))
}

fn run(
    imu: &[ImuSample],
    gnss: &[GnssFix],
    params: &FilterParams,
    outages: Vec<(f64, f64)>,
    name: &'static str,
) -> Result<(Vec<Solution>, ReplayReport, f64), KittiError> {
    let opts = ReplayOptions {
        outages,
        ..Default::default()
    };
    let mut sols = Vec::with_capacity(imu.len());
    let wall = Instant::now();
    let report = replay(imu, gnss, params, &opts, |s| {
        sols.push(*s);
        Ok(())
    })
    .map_err(|source| KittiError::Replay { run: name, source })?;
    let wall = wall.elapsed().as_secs_f64();
    if sols.is_empty() {
        return Err(KittiError::Data(format!(
            "{name}: no solution (the navigator never aligned)"
        )));
    }
    Ok((sols, report, wall))
}

fn figures(errors: &[EpochError], sols: &[Solution], r: &ReplayReport, wall: f64) -> RunFigures {
    RunFigures {
        summary: eval::summarize(errors),
        first_solution_t: r
            .first_solution_t
            .or(sols.first().map(|s| s.nav.t))
            .unwrap_or(f64::NAN),
        solutions: r.solutions,
        gnss_used: r.stats.gnss_used,
        gnss_rejected: r.stats.gnss_rejected,
        gnss_in_outages: r.gnss_in_outages,
        nhc_updates: r.stats.nhc_updates,
        zupt_updates: r.stats.zupt_updates,
        covariance_faults: r.stats.covariance_faults,
        replay_wall_s: wall,
        consistency: super::capture_tools::describe_consistency(&r.stats),
        installation: r
            .installation
            .as_ref()
            .map(super::capture_tools::describe_installation)
            .unwrap_or_default(),
    }
}

/// Replays KITTI-00 from `data_dir` with `config` (aided, and with one 30 s outage in
/// the sharpest curve), scores both runs against the GT, and writes SVG plots into
/// `report_dir` if given.
pub fn evaluate(
    data_dir: &Path,
    config: &FilterParams,
    report_dir: Option<&Path>,
) -> Result<KittiReport, KittiError> {
    let t_total = Instant::now();
    let imu = datasets::read_imu(
        data_dir.join("imu.txt"),
        ImuFormat::Kitti00,
        Some(1.0 / config.imu_dt),
    )?;
    let gnss = datasets::read_gnss_with_sigma(
        data_dir.join("gps.txt"),
        GnssFormat::Kitti00,
        config.gnss_unreported_sigma.into(),
    )?;
    let truth = datasets::read_kitti00_truth(data_dir)?;
    let read_wall_s = t_total.elapsed().as_secs_f64();
    let (Some(first), Some(last)) = (imu.first(), imu.last()) else {
        return Err(KittiError::Data("imu.txt has no samples".into()));
    };
    let imu_span = (first.t - first.dt, last.t);
    if truth.len() < 2 {
        return Err(KittiError::Data("fewer than two GT poses".into()));
    }
    let gt = GtTrack {
        t: truth.iter().map(|(t, _)| *t).collect(),
        pose: truth.iter().map(|(_, p)| *p).collect(),
    };
    let gt_span = (gt.t[0], gt.t[gt.t.len() - 1]);

    // Does the run start at rest? (GT speed over ±0.5 s around the first IMU epoch.)
    let t_start = imu_span.0;
    let start_speed_mps = match (
        gt.at(t_start - 0.5).or(gt.at(t_start)),
        gt.at(t_start + 0.5),
    ) {
        (Some(a), Some(b)) => (b.translation.vector - a.translation.vector).norm() / 1.0,
        _ => f64::NAN,
    };
    let starts_static = start_speed_mps < STATIC_SPEED_MPS;

    let outage = choose_outage(&gt, imu_span.1)
        .ok_or_else(|| KittiError::Data("no room for a 30 s outage inside the GT span".into()))?;

    let (aided_sols, aided_rep, aided_wall) = run(&imu, &gnss, config, vec![], "GNSS-aided")?;
    let (out_sols, out_rep, out_wall) = run(
        &imu,
        &gnss,
        config,
        vec![(outage.start, outage.end)],
        "30 s outage",
    )?;

    // The GT frame is tied to the GPS fixes, which are IMU positions (the OXTS
    // reports its IMU): the reference does not depend on the filter being evaluated.
    let fixes: Vec<(f64, Vector3<f64>)> = gnss.iter().map(|f| (f.t, local_enu(&f.pos))).collect();
    let fit = fit_gt(&gt, &fixes)?;
    // Diagnostic: the same model fitted to the aided solution (after it settled).
    let skip = aided_sols[0].nav.t + FIT_SKIP_AFTER_ALIGNMENT_S;
    let mut last = f64::NEG_INFINITY;
    let mut sol_pts = Vec::new();
    for s in aided_sols.iter().filter(|s| s.nav.t >= skip) {
        if s.nav.t - last >= 0.1 - 1e-6 {
            sol_pts.push((s.nav.t, local_enu(&s.nav.pos)));
            last = s.nav.t;
        }
    }
    let aided_fit = fit_gt(&gt, &sol_pts)?;
    let interpolated_imu_spans = interpolated_spans(&imu);
    let boresight = gyro_boresight(&gt, &imu, &interpolated_imu_spans)
        .ok_or_else(|| KittiError::Data("gyro boresight fit is degenerate".into()))?;
    let e = Euler::from_dcm(&boresight);
    let alignment = GtAlignment {
        r_enu_gt: fit.r,
        t_enu_m: fit.t,
        lever_imu_cam_m: fit.l,
        lever_imu_body_m: c_cam_b().transpose() * fit.l,
        boresight_rpy_rad: Vector3::new(e.roll, e.pitch, e.yaw),
        residual_rms_m: fit.residual_rms,
        rigid_only_residual_rms_m: fit.rigid_only_rms,
        epochs: fit.epochs,
        aided_fit_residual_rms_m: aided_fit.residual_rms,
    };
    let (reference, gt_enu) = gt_reference(&gt, &fit, &boresight)?;

    let aided_err = eval::solution_errors(&aided_sols, &reference);
    let out_err = eval::solution_errors(&out_sols, &reference);
    if aided_err.is_empty() || out_err.is_empty() {
        return Err(KittiError::Data(
            "the solutions do not overlap the GT".into(),
        ));
    }
    let end = eval::error_at(&out_err, outage.end)
        .ok_or_else(|| KittiError::Data("no solution epoch at the outage end".into()))?;
    let aided_end = eval::error_at(&aided_err, outage.end)
        .map(|e| e.horizontal())
        .unwrap_or(f64::NAN);
    let outage_max_horizontal_m = out_err
        .iter()
        .filter(|e| e.t >= outage.start && e.t <= outage.end)
        .map(|e| e.horizontal())
        .fold(0.0, f64::max);
    let gps_h: Vec<f64> = gnss
        .iter()
        .filter_map(|f| {
            reference
                .at(f.t)
                .map(|r| f.pos.ned_from(&r.pos).xy().norm_squared())
        })
        .collect();
    let gps_vs_gt_horizontal_rms_m = if gps_h.is_empty() {
        f64::NAN
    } else {
        (gps_h.iter().sum::<f64>() / gps_h.len() as f64).sqrt()
    };
    let gps_error_model = GpsErrorModel::of(
        &gnss
            .iter()
            .filter_map(|f| {
                reference.at(f.t).map(|r| {
                    let d = f.pos.ned_from(&r.pos);
                    (f.t, d.x, d.y)
                })
            })
            .collect::<Vec<_>>(),
    );

    let spans = &interpolated_imu_spans;
    let aided_clean = eval::summarize(aided_err.iter().filter(|e| {
        !spans
            .iter()
            .any(|(a, b)| e.t >= *a && e.t <= b + CLEAN_AFTER_SPAN_S)
    }));
    let mut report = KittiReport {
        imu_samples: imu.len(),
        imu_span,
        gnss_fixes: gnss.len(),
        gt_poses: truth.len(),
        gt_span,
        start_speed_mps,
        starts_static,
        outage,
        interpolated_imu_spans,
        alignment,
        aided: figures(&aided_err, &aided_sols, &aided_rep, aided_wall),
        aided_clean,
        with_outage: figures(&out_err, &out_sols, &out_rep, out_wall),
        outage_end_horizontal_m: end.horizontal(),
        outage_max_horizontal_m,
        outage_end_yaw_rad: end.rpy.z,
        aided_at_outage_end_horizontal_m: aided_end,
        gps_vs_gt_horizontal_rms_m,
        gps_error_model,
        read_wall_s,
        total_wall_s: 0.0,
        plots: Vec::new(),
    };
    if let Some(dir) = report_dir {
        let data = PlotData {
            gt_t: &gt.t,
            gt_enu: &gt_enu,
            aided: &aided_sols,
            with_outage: &out_sols,
            aided_err: &aided_err,
            out_err: &out_err,
            window: &outage,
        };
        report.plots = write_plots(dir, &data)?;
    }
    report.total_wall_s = t_total.elapsed().as_secs_f64();
    Ok(report)
}

/// What the plots show.
struct PlotData<'a> {
    gt_t: &'a [f64],
    gt_enu: &'a [Vector3<f64>],
    aided: &'a [Solution],
    with_outage: &'a [Solution],
    aided_err: &'a [EpochError],
    out_err: &'a [EpochError],
    window: &'a OutageWindow,
}

fn write_plots(dir: &Path, d: &PlotData<'_>) -> Result<Vec<PathBuf>, KittiError> {
    let PlotData {
        gt_t,
        gt_enu,
        aided,
        with_outage,
        aided_err,
        out_err,
        window: w,
    } = *d;
    std::fs::create_dir_all(dir).map_err(|source| KittiError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let plot_err = |path: &Path, e: Box<dyn std::error::Error>| KittiError::Plot {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    // East/north, thinned to 10 Hz, optionally restricted to a time span.
    let track = |sols: &[Solution], span: (f64, f64)| -> Vec<(f64, f64)> {
        sols.iter()
            .filter(|s| s.nav.t >= span.0 && s.nav.t <= span.1)
            .step_by(10)
            .map(|s| {
                let p = local_enu(&s.nav.pos);
                (p.x, p.y)
            })
            .collect()
    };
    let all = (f64::NEG_INFINITY, f64::INFINITY);
    let zoom = (w.start - 10.0, w.end + 10.0);
    let mut paths = Vec::new();

    let gt_plan: Vec<(f64, f64)> = gt_enu.iter().map(|p| (p.x, p.y)).collect();
    let path = dir.join("kitti00_tracks.svg");
    eval::plot::tracks(
        &path,
        "KITTI-00: GT (IMU point) vs GNSS-aided vs 30 s outage run, local ENU",
        &gt_plan,
        &[
            ("GNSS-aided", track(aided, all)),
            ("30 s outage run", track(with_outage, all)),
            (
                "outage run, inside the outage",
                track(with_outage, (w.start, w.end)),
            ),
        ],
    )
    .map_err(|e| plot_err(&path, e))?;
    paths.push(path);

    let path = dir.join("kitti00_tracks_outage_zoom.svg");
    let zoom_gt: Vec<(f64, f64)> = gt_t
        .iter()
        .zip(gt_enu)
        .filter(|(t, _)| **t >= zoom.0 && **t <= zoom.1)
        .map(|(_, p)| (p.x, p.y))
        .collect();
    eval::plot::tracks(
        &path,
        &format!(
            "KITTI-00 around the outage {:.1}–{:.1} s (±10 s)",
            w.start, w.end
        ),
        &zoom_gt,
        &[
            ("GNSS-aided", track(aided, zoom)),
            ("30 s outage run", track(with_outage, zoom)),
            (
                "outage run, inside the outage",
                track(with_outage, (w.start, w.end)),
            ),
        ],
    )
    .map_err(|e| plot_err(&path, e))?;
    paths.push(path);

    let path = dir.join("kitti00_errors_aided.svg");
    eval::plot::position_errors(
        &path,
        "KITTI-00 GNSS-aided: position error vs GT (±3σ)",
        aided_err,
        &[],
    )
    .map_err(|e| plot_err(&path, e))?;
    paths.push(path);

    let path = dir.join("kitti00_errors_outage.svg");
    eval::plot::position_errors(
        &path,
        "KITTI-00 with a 30 s GNSS outage (shaded): position error vs GT (±3σ)",
        out_err,
        &[(w.start, w.end)],
    )
    .map_err(|e| plot_err(&path, e))?;
    paths.push(path);

    let path = dir.join("kitti00_errors_outage_zoom.svg");
    let near: Vec<EpochError> = out_err
        .iter()
        .filter(|e| e.t >= w.start - 20.0 && e.t <= w.end + 20.0)
        .copied()
        .collect();
    eval::plot::position_errors(
        &path,
        "KITTI-00 around the 30 s outage (shaded): position error vs GT (±3σ)",
        &near,
        &[(w.start, w.end)],
    )
    .map_err(|e| plot_err(&path, e))?;
    paths.push(path);
    Ok(paths)
}

impl fmt::Display for KittiReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let a = &self.alignment;
        let deg = |x: f64| x.to_degrees();
        writeln!(
            f,
            "KITTI-00: {} IMU samples {:.3}–{:.3} s, {} GPS fixes, {} GT poses {:.3}–{:.3} s (IMU clock)",
            self.imu_samples,
            self.imu_span.0,
            self.imu_span.1,
            self.gnss_fixes,
            self.gt_poses,
            self.gt_span.0,
            self.gt_span.1
        )?;
        writeln!(
            f,
            "start: GT speed {:.2} m/s at the first IMU epoch → {}; first solution at {:.3} s",
            self.start_speed_mps,
            if self.starts_static {
                "at rest (static alignment)"
            } else {
                "moving (in-motion alignment)"
            },
            self.aided.first_solution_t
        )?;
        let (gs, ge) = self.outage.gt_times();
        writeln!(
            f,
            "outage: {:.3}–{:.3} s (GT time {:.2}–{:.2} s), net heading change {:+.1}°",
            self.outage.start,
            self.outage.end,
            gs,
            ge,
            deg(self.outage.heading_change_rad)
        )?;
        let r = Euler::from_dcm(a.r_enu_gt.matrix());
        writeln!(
            f,
            "GT→ENU fit to {} GPS fixes: R rpy ({:.2}, {:.2}, {:.2})°, t ({:.2}, {:.2}, {:.2}) m; residual RMS {:.3} m (rigid only, no lever arm: {:.3} m; same model fitted to the aided solution: {:.3} m)",
            a.epochs,
            deg(r.roll),
            deg(r.pitch),
            deg(r.yaw),
            a.t_enu_m.x,
            a.t_enu_m.y,
            a.t_enu_m.z,
            a.residual_rms_m,
            a.rigid_only_residual_rms_m,
            a.aided_fit_residual_rms_m
        )?;
        writeln!(
            f,
            "  IMU relative to camera 0: body (fwd, right, down) ({:.2}, {:.2}, {:.2}) m [down weakly observable]; IMU boresight to camera axes (gyro fit) rpy ({:.2}, {:.2}, {:.2})°",
            a.lever_imu_body_m.x,
            a.lever_imu_body_m.y,
            a.lever_imu_body_m.z,
            deg(a.boresight_rpy_rad.x),
            deg(a.boresight_rpy_rad.y),
            deg(a.boresight_rpy_rad.z)
        )?;
        if !self.interpolated_imu_spans.is_empty() {
            let total: f64 = self.interpolated_imu_spans.iter().map(|(a, b)| b - a).sum();
            let list: Vec<String> = self
                .interpolated_imu_spans
                .iter()
                .map(|(a, b)| format!("{a:.2}–{b:.2}"))
                .collect();
            writeln!(
                f,
                "WARNING: {} IMU spans ({:.1} s in all) are exact linear interpolations (sensor dropouts filled by the exporter): {} s",
                list.len(),
                total,
                list.join(", ")
            )?;
        }
        writeln!(
            f,
            "{:<22} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8} {:>7}",
            "run",
            "hor RMS",
            "hor max",
            "vert RMS",
            "yaw RMS",
            "tilt RMS",
            "NEES",
            "GNSS",
            "epochs"
        )?;
        let row = |f: &mut fmt::Formatter<'_>, name: &str, s: &Summary, gnss: String| {
            writeln!(
                f,
                "{:<22} {:>7.3} m {:>7.3} m {:>7.3} m {:>8.3}° {:>8.3}° {:>8.2} {:>8} {:>7}",
                name,
                s.horizontal_rms,
                s.horizontal_max,
                s.vertical_rms,
                deg(s.yaw_rms),
                deg(s.tilt_rms),
                s.mean_pos_nees,
                gnss,
                s.epochs
            )
        };
        for (name, x) in [
            ("GNSS-aided", &self.aided),
            ("30 s outage", &self.with_outage),
        ] {
            row(
                f,
                name,
                &x.summary,
                format!("{}/{}", x.gnss_used, x.gnss_used + x.gnss_rejected),
            )?;
        }
        row(f, "aided, clean epochs", &self.aided_clean, "–".into())?;
        writeln!(
            f,
            "  (clean: not within an interpolated IMU span or the {CLEAN_AFTER_SPAN_S:.0} s after it; GNSS = fixes accepted/offered)"
        )?;
        for (name, x) in [
            ("GNSS-aided", &self.aided),
            ("30 s outage", &self.with_outage),
        ] {
            writeln!(
                f,
                "  {name}: aligned at {:.3} s, {} NHC and {} ZUPT updates, {} covariance faults, {} fixes skipped in the outage",
                x.first_solution_t,
                x.nhc_updates,
                x.zupt_updates,
                x.covariance_faults,
                x.gnss_in_outages
            )?;
        }
        // The aided run's monitors and the mounting it estimated (the OXTS sits
        // pitched against the car).
        write!(f, "{}{}", self.aided.consistency, self.aided.installation)?;
        writeln!(
            f,
            "outage: horizontal error at its end {:.3} m (aided run there: {:.3} m), max inside {:.3} m, yaw error at its end {:+.3}°",
            self.outage_end_horizontal_m,
            self.aided_at_outage_end_horizontal_m,
            self.outage_max_horizontal_m,
            deg(self.outage_end_yaw_rad)
        )?;
        let g = &self.gps_error_model;
        writeln!(
            f,
            "GPS fixes vs the aligned GT: horizontal RMS {:.3} m (N {:.3}, E {:.3} m; consecutive-fix step {:.3}/{:.3} m; correlation time {:.0} s: {:.1} % of the variance correlated)",
            self.gps_vs_gt_horizontal_rms_m,
            g.rms_ne_m[0],
            g.rms_ne_m[1],
            g.step_ne_m[0],
            g.step_ne_m[1],
            g.correlation_time_s,
            100.0 * g.correlated_fraction
        )?;
        writeln!(
            f,
            "runtime: read {:.2} s, aided replay {:.2} s, outage replay {:.2} s, total {:.2} s",
            self.read_wall_s,
            self.aided.replay_wall_s,
            self.with_outage.replay_wall_s,
            self.total_wall_s
        )?;
        for p in &self.plots {
            writeln!(f, "plot: {}", p.display())?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enu_round_trip_matches_the_reader() {
        let enu = Vector3::new(123.4, -567.8, 9.1);
        let back = local_enu(&geodetic_from_enu(&enu));
        assert!((back - enu).norm() < 1e-6, "{back}");
    }

    #[test]
    fn rigid_fit_recovers_a_transform() {
        let r = Rotation3::from_euler_angles(0.1, -0.2, 1.3);
        let t = Vector3::new(5.0, -3.0, 0.5);
        let q: Vec<Vector3<f64>> = (0..20)
            .map(|i| {
                let x = i as f64;
                Vector3::new(x, (x * 0.7).sin() * 10.0, (x * 0.3).cos())
            })
            .collect();
        let p: Vec<Vector3<f64>> = q.iter().map(|v| r * v + t).collect();
        let (r_est, t_est) = rigid_fit(&q, &p).unwrap_or_else(|| panic!("fit"));
        assert!((r_est.matrix() - r.matrix()).norm() < 1e-9);
        assert!((t_est - t).norm() < 1e-9);
    }

    /// A camera driving a winding road (curvature varies: a circle would make a rotation
    /// about its centre indistinguishable from a lever arm), and an IMU at a lever arm.
    fn winding(
        l: &Vector3<f64>,
        r: &Rotation3<f64>,
        t: &Vector3<f64>,
    ) -> (GtTrack, Vec<(f64, Vector3<f64>)>) {
        let mut times = Vec::new();
        let mut poses = Vec::new();
        let mut pts = Vec::new();
        let mut pos = Vector3::zeros();
        for k in 0..1200 {
            let tk = k as f64 * 0.1;
            let psi = 1.5 * (0.05 * tk).sin() + 0.02 * tk;
            // Camera: yaw about its y (down) axis, forward along z, 8 m/s.
            let rot = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), psi);
            times.push(tk);
            poses.push(Isometry3::from_parts(pos.into(), rot));
            pts.push((tk, r * (pos + rot * l) + t));
            pos += rot * Vector3::z() * 0.8;
        }
        (
            GtTrack {
                t: times,
                pose: poses,
            },
            pts,
        )
    }

    #[test]
    fn fit_recovers_lever_arm_on_a_curved_track() {
        let r = Rotation3::from_euler_angles(0.0, 0.0, 0.7)
            * Rotation3::from_matrix_unchecked(c_ned_enu());
        let t = Vector3::new(10.0, 20.0, 1.0);
        let l = Vector3::new(0.32, 0.0, -1.08);
        let (gt, pts) = winding(&l, &r, &t);
        let fit = fit_gt(&gt, &pts).unwrap_or_else(|e| panic!("{e}"));
        assert!(fit.residual_rms < 1e-3, "{}", fit.residual_rms);
        assert!((fit.r.matrix() - r.matrix()).norm() < 1e-6);
        // x and z (horizontal in camera axes) are observable on a flat road.
        assert!(
            (fit.l.x - l.x).abs() < 1e-3 && (fit.l.z - l.z).abs() < 1e-3,
            "{}",
            fit.l
        );
        assert!(fit.rigid_only_rms > 0.5);
    }

    #[test]
    fn gyro_boresight_recovers_a_mounting_rotation() {
        let (gt, _) = winding(&Vector3::zeros(), &Rotation3::identity(), &Vector3::zeros());
        // Body rates of the nominal axes, with a small roll/pitch wobble so that every
        // axis turns.
        let c_bimu_bnom = Euler::from_degrees(0.4, -0.6, 0.3).to_dcm();
        let mut imu = Vec::new();
        // Rates held constant over each 0.1 s GT interval, so GT and IMU agree exactly.
        let w_nom_at = |t: f64| {
            let tk = (t / 0.1).floor() * 0.1;
            Vector3::new(0.05 * (tk * 3.0).sin(), 0.04 * (tk * 2.3).cos(), 0.1)
        };
        for k in 1..12000 {
            let t = k as f64 * 0.01;
            let w_nom = w_nom_at(t - 0.005);
            let w = c_bimu_bnom * w_nom;
            imu.push(ImuSample {
                t,
                dt: 0.01,
                dtheta_b: w * 0.01,
                dvel_b: Vector3::zeros(),
            });
        }
        // The GT above turns about z only; give it the same wobble so the fit has data.
        let mut q = UnitQuaternion::identity();
        let mut pose = Vec::new();
        for &tk in &gt.t {
            pose.push(Isometry3::from_parts(Vector3::zeros().into(), q));
            let w_nom = w_nom_at(tk + 0.05);
            // Body (FRD) rate → camera-axes rotation increment.
            q *= UnitQuaternion::from_scaled_axis(c_cam_b() * w_nom * 0.1);
        }
        let gt = GtTrack { t: gt.t, pose };
        let c = gyro_boresight(&gt, &imu, &[]).unwrap_or_else(|| panic!("fit"));
        let err = (c * c_bimu_bnom - Matrix3::identity()).norm();
        assert!(err < 1e-6, "{err}");
    }

    #[test]
    fn linear_fill_is_found_and_noise_is_not() {
        let mut imu = Vec::new();
        let mut t = 0.0;
        for k in 0..400 {
            t += 0.01;
            // Pseudo-noise everywhere except samples 100..=259, a linear ramp.
            let noise = |c: f64| ((k as f64 * 12.9898 + c).sin() * 43758.5453).fract() * 0.1;
            let w = if (100..260).contains(&k) {
                Vector3::repeat(0.001 * k as f64)
            } else {
                Vector3::new(noise(1.0), noise(2.0), noise(3.0))
            };
            imu.push(ImuSample {
                t,
                dt: 0.01,
                dtheta_b: w * 0.01,
                dvel_b: (w + Vector3::repeat(9.8)) * 0.01,
            });
        }
        let spans = interpolated_spans(&imu);
        assert_eq!(spans.len(), 1, "{spans:?}");
        let (a, b) = spans[0];
        assert!(
            (a - 1.0).abs() < 0.015 && (b - 2.6).abs() < 0.015,
            "{a} {b}"
        );
    }

    #[test]
    fn outage_window_takes_the_sharpest_turn() {
        // Straight, then a 90° right turn over 10 s at t = 100..110, then straight.
        let mut t = Vec::new();
        let mut pose = Vec::new();
        for k in 0..2000 {
            let tk = k as f64 * 0.1;
            let psi = ((tk - 100.0) / 10.0).clamp(0.0, 1.0) * std::f64::consts::FRAC_PI_2;
            t.push(tk);
            pose.push(Isometry3::from_parts(
                Vector3::zeros().into(),
                UnitQuaternion::from_axis_angle(&Vector3::y_axis(), psi),
            ));
        }
        let gt = GtTrack { t, pose };
        let w = choose_outage(&gt, f64::INFINITY).unwrap_or_else(|| panic!("window"));
        assert!((w.heading_change_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        // The first window holding the whole turn starts at 80 s.
        assert!((w.start - 80.0).abs() < 0.11, "{}", w.start);
        assert!(w.start >= 60.0);
    }
}
