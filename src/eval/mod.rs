//! Accuracy evaluation against a reference trajectory: per-epoch errors in the
//! truth's local NED frame, RMS and maxima, end-of-outage errors and NEES.

pub mod input;
pub mod map;
pub mod plot;
pub mod table;

use crate::attitude::{Euler, rotvec_from_quat, slerp};
use crate::earth::{Geodetic, wrap_pi};
use crate::fusion::Solution;
use crate::ins::NavState;
use nalgebra::{Matrix3, Vector3};

/// A reference trajectory sampled at increasing times, interpolated linearly in
/// position and velocity and by SLERP in attitude.
#[derive(Debug, Clone)]
pub struct Reference {
    states: Vec<NavState>,
}

impl Reference {
    /// `states` must be sorted by time (checked).
    pub fn new(states: Vec<NavState>) -> Result<Self, String> {
        if let Some(w) = states.windows(2).find(|w| w[1].t <= w[0].t) {
            return Err(format!("reference time not increasing at {} s", w[1].t));
        }
        Ok(Self { states })
    }

    pub fn span(&self) -> Option<(f64, f64)> {
        Some((self.states.first()?.t, self.states.last()?.t))
    }

    /// The reference at time `t`, or `None` outside its span.
    pub fn at(&self, t: f64) -> Option<NavState> {
        let i = self.states.partition_point(|s| s.t < t);
        let b = self.states.get(i)?;
        if (b.t - t).abs() < 1e-9 {
            return Some(*b);
        }
        let a = self.states.get(i.checked_sub(1)?)?;
        let u = (t - a.t) / (b.t - a.t);
        let d = b.pos.ned_from(&a.pos);
        Some(NavState {
            t,
            pos: a.pos.offset_ned(&(d * u)),
            v_n: a.v_n.lerp(&b.v_n, u),
            q_nb: slerp(&a.q_nb, &b.q_nb, u),
        })
    }
}

/// Errors of one solution epoch (estimated − reference).
#[derive(Debug, Clone, Copy)]
pub struct EpochError {
    pub t: f64,
    /// Position error, NED [m].
    pub pos_ned: Vector3<f64>,
    pub vel_ned: Vector3<f64>,
    /// Roll, pitch, yaw differences [rad] (yaw wrapped).
    pub rpy: Vector3<f64>,
    /// Attitude error rotation vector in NED [rad] (the filter's φ).
    pub att_ned: Vector3<f64>,
    /// 1σ of the position from the filter, NED [m].
    pub sigma_pos_ned: Vector3<f64>,
    /// 1σ of the heading from the filter [rad], when the solution has it.
    pub sigma_yaw: Option<f64>,
    /// Position NEES eᵀP⁻¹e (3 degrees of freedom), when a covariance is known.
    pub pos_nees: Option<f64>,
}

impl EpochError {
    pub fn horizontal(&self) -> f64 {
        self.pos_ned.xy().norm()
    }
}

/// Error of an estimated state against the reference state at the same time.
pub fn state_error(
    est: &NavState,
    truth: &NavState,
    pos_cov: Option<&Matrix3<f64>>,
    sigma: Vector3<f64>,
    sigma_yaw: Option<f64>,
) -> EpochError {
    let pos_ned = est.pos.ned_from(&truth.pos);
    let ee = Euler::from_quaternion(&est.q_nb);
    let et = Euler::from_quaternion(&truth.q_nb);
    let pos_nees = pos_cov
        .and_then(|p| p.cholesky())
        .map(|c| pos_ned.dot(&c.solve(&pos_ned)));
    EpochError {
        t: est.t,
        pos_ned,
        vel_ned: est.v_n - truth.v_n,
        rpy: Vector3::new(
            wrap_pi(ee.roll - et.roll),
            ee.pitch - et.pitch,
            wrap_pi(ee.yaw - et.yaw),
        ),
        att_ned: -rotvec_from_quat(&(est.q_nb * truth.q_nb.inverse())),
        sigma_pos_ned: sigma,
        sigma_yaw,
        pos_nees,
    }
}

/// Errors of a solution series against the reference (epochs outside it are skipped).
pub fn solution_errors(solutions: &[Solution], reference: &Reference) -> Vec<EpochError> {
    solutions
        .iter()
        .filter_map(|s| {
            reference.at(s.nav.t).map(|r| {
                // The attitude error about down is the heading error when level.
                let sigma_yaw = Some(s.sigma.att_ned.z);
                state_error(&s.nav, &r, Some(&s.pos_cov_ned), s.sigma.pos_ned, sigma_yaw)
            })
        })
        .collect()
}

/// Errors of a trajectory read from a file against the reference; the position
/// covariance is diag(σ²) from the file's NED σ where it has them (epochs outside the
/// reference are skipped).
pub fn track_errors(epochs: &[input::TrackEpoch], reference: &Reference) -> Vec<EpochError> {
    epochs
        .iter()
        .filter_map(|s| {
            let r = reference.at(s.nav.t)?;
            let cov = s
                .sigma_pos_ned
                .map(|sg| Matrix3::from_diagonal(&sg.component_mul(&sg)));
            Some(state_error(
                &s.nav,
                &r,
                cov.as_ref(),
                s.sigma_pos_ned.unwrap_or_else(Vector3::zeros),
                s.sigma_rpy.map(|r| r.z),
            ))
        })
        .collect()
}

/// Figures over a time window.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Summary {
    pub epochs: usize,
    pub horizontal_rms: f64,
    pub horizontal_max: f64,
    pub vertical_rms: f64,
    pub vertical_max: f64,
    pub roll_rms: f64,
    pub pitch_rms: f64,
    pub yaw_rms: f64,
    pub yaw_max: f64,
    /// RMS of roll and pitch together.
    pub tilt_rms: f64,
    /// Mean position NEES eᵀP⁻¹e over the epochs with a covariance. Not normalised: it
    /// has 3 degrees of freedom, so a consistent filter gives ≈ 3.
    pub mean_pos_nees: f64,
    /// Epochs with a position covariance (NEES and the 3σ fraction count only these).
    pub nees_epochs: usize,
    /// Fraction of those epochs whose north, east and down errors are all within ±3σ
    /// of their own axis (0.9973³ ≈ 0.992 for a consistent Gaussian filter).
    pub within_3sigma: f64,
}

pub fn summarize<'a>(errors: impl IntoIterator<Item = &'a EpochError>) -> Summary {
    let mut s = Summary::default();
    let (mut h2, mut v2, mut r2, mut p2, mut y2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut nees, mut inside) = (0.0, 0usize);
    for e in errors {
        s.epochs += 1;
        let h = e.horizontal();
        h2 += h * h;
        v2 += e.pos_ned.z * e.pos_ned.z;
        r2 += e.rpy.x * e.rpy.x;
        p2 += e.rpy.y * e.rpy.y;
        y2 += e.rpy.z * e.rpy.z;
        s.horizontal_max = s.horizontal_max.max(h);
        s.vertical_max = s.vertical_max.max(e.pos_ned.z.abs());
        s.yaw_max = s.yaw_max.max(e.rpy.z.abs());
        if let Some(x) = e.pos_nees {
            nees += x;
            s.nees_epochs += 1;
            let within = (0..3).all(|i| e.pos_ned[i].abs() <= 3.0 * e.sigma_pos_ned[i]);
            inside += usize::from(within);
        }
    }
    if s.epochs > 0 {
        let n = s.epochs as f64;
        s.horizontal_rms = (h2 / n).sqrt();
        s.vertical_rms = (v2 / n).sqrt();
        s.roll_rms = (r2 / n).sqrt();
        s.pitch_rms = (p2 / n).sqrt();
        s.yaw_rms = (y2 / n).sqrt();
        s.tilt_rms = ((r2 + p2) / (2.0 * n)).sqrt();
    }
    if s.nees_epochs > 0 {
        s.mean_pos_nees = nees / s.nees_epochs as f64;
        s.within_3sigma = inside as f64 / s.nees_epochs as f64;
    }
    s
}

/// Error at the end of an outage window: the last epoch at or before `end`.
pub fn error_at(errors: &[EpochError], t: f64) -> Option<&EpochError> {
    let i = errors.partition_point(|e| e.t <= t + 1e-9);
    errors
        .get(i.checked_sub(1)?)
        .filter(|e| (e.t - t).abs() < 1.0)
}

/// A local tangent-plane frame for plots and TUM output: NED offsets from an origin.
pub fn local_ned(origin: &Geodetic, p: &Geodetic) -> Vector3<f64> {
    let e0 = crate::earth::geodetic_to_ecef(origin);
    let e1 = crate::earth::geodetic_to_ecef(p);
    crate::earth::c_ne(origin.lat, origin.lon).transpose() * (e1 - e0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn st(t: f64, north: f64, yaw: f64) -> NavState {
        let o = Geodetic::from_degrees(30.0, -82.0, 10.0);
        NavState {
            t,
            pos: o.offset_ned(&Vector3::new(north, 0.0, 0.0)),
            v_n: Vector3::new(10.0, 0.0, 0.0),
            q_nb: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        }
    }

    #[test]
    fn interpolation_and_errors() {
        let r = Reference::new(vec![st(0.0, 0.0, 0.0), st(1.0, 10.0, 0.2)]).expect("sorted");
        let mid = r.at(0.5).expect("inside");
        assert!((mid.pos.ned_from(&st(0.0, 0.0, 0.0).pos).x - 5.0).abs() < 1e-6);
        assert!((Euler::from_quaternion(&mid.q_nb).yaw - 0.1).abs() < 1e-12);
        assert!(r.at(1.5).is_none() && r.at(-0.1).is_none());
        let e = state_error(
            &st(0.5, 6.0, 0.15),
            &mid,
            Some(&Matrix3::identity()),
            Vector3::repeat(1.0),
            Some(0.01),
        );
        assert!((e.pos_ned.x - 1.0).abs() < 1e-6);
        assert!((e.rpy.z - 0.05).abs() < 1e-12);
        assert!((e.pos_nees.expect("cov") - 1.0).abs() < 1e-6);
        let s = summarize(&[e]);
        assert!((s.horizontal_rms - 1.0).abs() < 1e-6);
        assert!(Reference::new(vec![st(1.0, 0.0, 0.0), st(1.0, 0.0, 0.0)]).is_err());
    }

    #[test]
    fn yaw_error_wraps() {
        let a = st(0.0, 0.0, 3.1);
        let b = st(0.0, 0.0, -3.1);
        let e = state_error(&a, &b, None, Vector3::zeros(), None);
        assert!((e.rpy.z - (6.2 - std::f64::consts::TAU)).abs() < 1e-12);
    }
}
