//! Horizontal curves: tangent/spiral/arc segmentation and radius estimates (the
//! seed's §3.3–3.4 and §7.2.2).
//!
//! The run is put into a local level frame (east, north from the first epoch) and
//! reduced to per-epoch signals ([`Track`]): horizontal speed v, heading ψ (yaw,
//! unwrapped), heading rate ψ̇ and lateral acceleration a (level frame, positive to
//! the right, so a right turn has ψ̇ > 0 and a > 0). Curvature κ = dψ/ds is
//! positive turning right.
//!
//! Segmentation ([`segment`]): robust tangent statistics (median/MAD with 3σ
//! clipping) of a and ψ̇, the seed's μ ± 3σ band with hysteresis, heading-rate
//! support (a and ψ̇ must both leave their bands with the same sign), gap closing
//! and minimum length / deflection. Inside each candidate the curvature against
//! distance is fitted by a trapezoid: lines through the 15–85 % part of each ramp
//! (the clothoids) give the spiral ends where they reach 0 and the arc level κ₀.
//!
//! Radii ([`Curve`]): each method's instantaneous curvature is averaged over
//! the arc's central 80 % (curvature, not radius: 1/x of a noisy sample is
//! biased): kinematic v²/a, geometric (Eq. 3-12 with second-order
//! forward differences, raw and on 10-point block means), modified kinematic v/ψ̇;
//! compass is s/Δψ over the same stretch. The recommended radius is the
//! least-squares constant-curvature fit of the modified kinematic samples with its
//! σ ([`recommend`]).

use crate::datasets::NavRecord;
use crate::earth::{self, Geodetic};
use crate::fusion::DmiReading;
use crate::ins::ImuSample;
use nalgebra::Vector3;

/// Per-epoch signals of a run, in a local level frame.
#[derive(Debug, Clone, Default)]
pub struct Track {
    /// Time [s of week].
    pub t: Vec<f64>,
    /// Local level frame east and north of the first epoch [m].
    pub east_m: Vec<f64>,
    pub north_m: Vec<f64>,
    /// The trajectory from the velocity vector, east and north of the first epoch
    /// by the trapezoid (the seed's Eq. 3-11 in two axes) [m]: what the geometric
    /// method differentiates, as the seed's does. The nav file's positions would
    /// not do: a filtered solution's position steps by centimetres at every GNSS
    /// update and is printed to 1e-9° (0.1 mm), and twice differentiated at 200 Hz
    /// either is a curvature error many times 1/R.
    pub east_dr_m: Vec<f64>,
    pub north_dr_m: Vec<f64>,
    /// Horizontal speed |v_NE| [m/s].
    pub speed_mps: Vec<f64>,
    /// Heading of the path ψ, clockwise from north, unwrapped [rad]: the course
    /// atan2(v_E, v_N) while moving (faster than [`COURSE_MIN_SPEED_MPS`]), the
    /// yaw when not. The course, not the yaw: the path's curvature is dψ/ds of
    /// the course, and a yaw the filter is still correcting (early in a run) is
    /// not a turn.
    pub heading_rad: Vec<f64>,
    /// Heading rate dψ/dt [rad/s]: from the gyros with an IMU file, else from
    /// `heading_rad` by central differences.
    pub heading_rate_rps: Vec<f64>,
    /// Lateral acceleration in the level frame, positive to the right [m/s²]: from
    /// the accelerometers (rotated to NED, Coriolis removed; gravity has no
    /// horizontal component) with an IMU file, else from differentiated nav
    /// velocity.
    pub lat_accel_mps2: Vec<f64>,
    /// Roll φ of the body (bank), positive right side down [rad].
    pub roll_rad: Vec<f64>,
    /// Along-track horizontal distance [m]: trapezoid of the speed (the seed's Eq.
    /// 3-11), or the DMI when given.
    pub distance_m: Vec<f64>,
    /// Whether the distance came from a DMI.
    pub distance_from_dmi: bool,
    /// Position of the first epoch (local frame origin).
    pub origin: Option<Geodetic>,
    /// Whether `heading_rate_rps` and `lat_accel_mps2` came from an IMU file.
    pub from_imu: bool,
}

/// Below this horizontal speed the course is noise and the yaw stands in [m/s].
pub const COURSE_MIN_SPEED_MPS: f64 = 1.0;

/// Headings of the right-hand lateral unit vector in NED: r = [−sin ψ, cos ψ, 0].
fn right_of(psi: f64) -> Vector3<f64> {
    Vector3::new(-psi.sin(), psi.cos(), 0.0)
}

impl Track {
    /// Builds the signals from nav records (any rate), optionally an IMU file in
    /// the nav file's body frame (forward-right-down) and DMI ticks with their scale
    /// [m/tick].
    pub fn from_nav(
        nav: &[NavRecord],
        imu: Option<&[ImuSample]>,
        dmi: Option<(&[DmiReading], f64)>,
    ) -> Track {
        let n = nav.len();
        let mut tr = Track::default();
        let Some(first) = nav.first() else {
            return tr;
        };
        let origin = first.nav.pos;
        tr.origin = Some(origin);
        let mut psi_prev: Option<f64> = None;
        for r in nav {
            let s = &r.nav;
            let d = s.pos.ned_from(&origin);
            tr.t.push(s.t);
            tr.north_m.push(d.x);
            tr.east_m.push(d.y);
            match (tr.t.len(), tr.north_dr_m.last(), tr.east_dr_m.last()) {
                (k, Some(&n0), Some(&e0)) if k >= 2 => {
                    let dt = s.t - tr.t[k - 2];
                    let v0 = nav[k - 2].nav.v_n;
                    tr.north_dr_m.push(n0 + 0.5 * (v0.x + s.v_n.x) * dt);
                    tr.east_dr_m.push(e0 + 0.5 * (v0.y + s.v_n.y) * dt);
                }
                _ => {
                    tr.north_dr_m.push(0.0);
                    tr.east_dr_m.push(0.0);
                }
            }
            tr.speed_mps.push(s.v_n.x.hypot(s.v_n.y));
            let (roll, _pitch, yaw) = s.q_nb.euler_angles();
            let dir = if s.v_n.x.hypot(s.v_n.y) > COURSE_MIN_SPEED_MPS {
                s.v_n.y.atan2(s.v_n.x)
            } else {
                yaw
            };
            let psi = match psi_prev {
                None => dir,
                Some(p) => p + earth::wrap_pi(dir - p),
            };
            psi_prev = Some(psi);
            tr.heading_rad.push(psi);
            tr.roll_rad.push(roll);
        }
        // Central differences (one-sided at the ends) of yaw and velocity.
        let diff = |i: usize| -> (usize, usize) {
            if n < 2 {
                (0, 0)
            } else if i == 0 {
                (0, 1)
            } else if i + 1 == n {
                (n - 2, n - 1)
            } else {
                (i - 1, i + 1)
            }
        };
        tr.heading_rate_rps = vec![0.0; n];
        tr.lat_accel_mps2 = vec![0.0; n];
        for i in 0..n {
            let (a, b) = diff(i);
            let dt = tr.t[b] - tr.t[a];
            if dt <= 0.0 {
                continue;
            }
            tr.heading_rate_rps[i] = (tr.heading_rad[b] - tr.heading_rad[a]) / dt;
            let dv = (nav[b].nav.v_n - nav[a].nav.v_n) / dt;
            tr.lat_accel_mps2[i] = dv.dot(&right_of(tr.heading_rad[i]));
        }
        if let Some(imu) = imu
            && let Some((rate, acc)) = imu_signals(nav, imu)
        {
            tr.heading_rate_rps = rate;
            tr.lat_accel_mps2 = acc;
            tr.from_imu = true;
        }
        tr.distance_m = vec![0.0; n];
        for i in 1..n {
            tr.distance_m[i] = tr.distance_m[i - 1]
                + 0.5 * (tr.speed_mps[i] + tr.speed_mps[i - 1]) * (tr.t[i] - tr.t[i - 1]);
        }
        if let Some((ticks, scale)) = dmi
            && let Some(d) = dmi_distance(&tr.t, ticks, scale)
        {
            tr.distance_m = d;
            tr.distance_from_dmi = true;
        }
        tr
    }

    pub fn len(&self) -> usize {
        self.t.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Curvature of the modified kinematic method ψ̇/v per epoch [1/m] (0 below
    /// `min_speed`).
    pub fn curvature_modified_kinematic(&self, rate: &[f64], min_speed: f64) -> Vec<f64> {
        rate.iter()
            .zip(&self.speed_mps)
            .map(|(r, v)| if *v > min_speed { r / v } else { 0.0 })
            .collect()
    }

    /// Index of the last epoch with t ≤ `t` (0 before the start).
    pub fn index_at(&self, t: f64) -> usize {
        self.t.partition_point(|x| *x <= t).saturating_sub(1)
    }

    /// Time at along-track distance `s` (linear between epochs).
    pub fn time_at_distance(&self, s: f64) -> f64 {
        interp_monotone(&self.distance_m, &self.t, s)
    }

    /// Distance at time `t` (linear between epochs).
    pub fn distance_at_time(&self, t: f64) -> f64 {
        interp_monotone(&self.t, &self.distance_m, t)
    }
}

/// y(x) on a non-decreasing abscissa, linear between points, clamped at the ends.
fn interp_monotone(x: &[f64], y: &[f64], at: f64) -> f64 {
    let n = x.len();
    if n == 0 {
        return f64::NAN;
    }
    let k = x.partition_point(|v| *v < at);
    if k == 0 {
        return y[0];
    }
    if k >= n {
        return y[n - 1];
    }
    let (x0, x1) = (x[k - 1], x[k]);
    if x1 <= x0 {
        return y[k];
    }
    y[k - 1] + (y[k] - y[k - 1]) * (at - x0) / (x1 - x0)
}

/// Heading rate and lateral acceleration from IMU increments, at the nav epochs.
///
/// Per IMU sample (at the middle of its interval, attitude from the nearest nav
/// epoch): ω_nb^b = ω_ib^b − C_bn (ω_ie^n + ω_en^n), ψ̇ = (ω_y sin φ + ω_z cos φ)/cos θ
/// (the Euler yaw rate, exact under bank and grade); a^n = C_nb f^b + g^n −
/// (2ω_ie^n + ω_en^n) × v_n, lateral a = a^n · [−sin ψ, cos ψ, 0]. The series is then
/// averaged over each nav epoch's half-intervals (so a 1 Hz nav file gets 1 s
/// means, a 200 Hz one the sample itself).
fn imu_signals(nav: &[NavRecord], imu: &[ImuSample]) -> Option<(Vec<f64>, Vec<f64>)> {
    let n = nav.len();
    if n < 2 || imu.is_empty() {
        return None;
    }
    let times: Vec<f64> = nav.iter().map(|r| r.nav.t).collect();
    let mut t_mid = Vec::with_capacity(imu.len());
    let mut rate = Vec::with_capacity(imu.len());
    let mut acc = Vec::with_capacity(imu.len());
    for s in imu {
        if s.dt <= 0.0 {
            continue;
        }
        let tm = s.t - 0.5 * s.dt;
        if tm < times[0] || tm > times[n - 1] {
            continue;
        }
        let k = times.partition_point(|x| *x <= tm).min(n - 1);
        let j = if k > 0 && (tm - times[k - 1]) < (times[k] - tm) {
            k - 1
        } else {
            k
        };
        let st = &nav[j].nav;
        let c_nb = *st.q_nb.to_rotation_matrix().matrix();
        let (roll, pitch, yaw) = st.q_nb.euler_angles();
        let w_ie = earth::omega_ie_n(st.pos.lat);
        let w_en = earth::omega_en_n(&st.pos, &st.v_n);
        let w_ib_b = s.dtheta_b / s.dt;
        let w_nb_b = w_ib_b - c_nb.transpose() * (w_ie + w_en);
        let psi_dot = (w_nb_b.y * roll.sin() + w_nb_b.z * roll.cos()) / pitch.cos();
        let f_n = c_nb * (s.dvel_b / s.dt);
        let a_n = f_n + earth::gravity_n(&st.pos) - (2.0 * w_ie + w_en).cross(&st.v_n);
        t_mid.push(tm);
        rate.push(psi_dot);
        acc.push(a_n.dot(&right_of(yaw)));
    }
    if t_mid.is_empty() {
        return None;
    }
    let mut out_rate = vec![0.0; n];
    let mut out_acc = vec![0.0; n];
    for i in 0..n {
        let lo = if i == 0 {
            times[0]
        } else {
            0.5 * (times[i - 1] + times[i])
        };
        let hi = if i + 1 == n {
            times[n - 1]
        } else {
            0.5 * (times[i] + times[i + 1])
        };
        let a = t_mid.partition_point(|x| *x < lo);
        let b = t_mid.partition_point(|x| *x <= hi);
        if b > a {
            let m = (b - a) as f64;
            out_rate[i] = rate[a..b].iter().sum::<f64>() / m;
            out_acc[i] = acc[a..b].iter().sum::<f64>() / m;
        } else {
            out_rate[i] = interp_monotone(&t_mid, &rate, times[i]);
            out_acc[i] = interp_monotone(&t_mid, &acc, times[i]);
        }
    }
    Some((out_rate, out_acc))
}

/// Along-track distance at the nav epochs from DMI ticks × `scale` [m/tick],
/// relative to the first epoch (linear between DMI readings; |ticks| so a
/// direction sign does not matter; faulted increments are skipped).
fn dmi_distance(t: &[f64], dmi: &[DmiReading], scale: f64) -> Option<Vec<f64>> {
    if dmi.len() < 2 || t.is_empty() {
        return None;
    }
    let mut dt = Vec::with_capacity(dmi.len());
    let mut dd = Vec::with_capacity(dmi.len());
    let mut acc = 0.0;
    for (k, r) in dmi.iter().enumerate() {
        if k > 0 && !r.fault && !dmi[k - 1].fault {
            acc += ((r.ticks - dmi[k - 1].ticks) as f64).abs() * scale;
        }
        dt.push(r.t);
        dd.push(acc);
    }
    let d0 = interp_monotone(&dt, &dd, t[0]);
    Some(
        t.iter()
            .map(|x| interp_monotone(&dt, &dd, *x) - d0)
            .collect(),
    )
}

/// The DMI's distance per tick [m/tick] from the navigation solution: the
/// solution's along-track distance over the time both cover divided by the ticks
/// counted in it (the DMI calibration against GNSS a survey crew would do). `None`
/// when they overlap by less than 100 m of travel. `track` must carry the nav
/// distance (built without a DMI).
pub fn dmi_scale_from_nav(track: &Track, dmi: &[DmiReading]) -> Option<f64> {
    let (first, last) = (dmi.first()?, dmi.last()?);
    let t0 = track.t.first()?.max(first.t);
    let t1 = track.t.last()?.min(last.t);
    if t1 <= t0 {
        return None;
    }
    let ticks = dmi_distance(&[t0, t1], dmi, 1.0)?;
    let counted = ticks[1] - ticks[0];
    let driven = track.distance_at_time(t1) - track.distance_at_time(t0);
    (driven >= 100.0 && counted > 0.0).then(|| driven / counted)
}

/// Centred moving mean over a time window of `width_s` (any sampling; O(n)).
pub fn moving_mean(t: &[f64], x: &[f64], width_s: f64) -> Vec<f64> {
    let n = t.len();
    let mut prefix = vec![0.0; n + 1];
    for i in 0..n {
        prefix[i + 1] = prefix[i] + x[i];
    }
    let half = 0.5 * width_s;
    let (mut lo, mut hi) = (0usize, 0usize);
    let mut out = vec![0.0; n];
    for i in 0..n {
        while t[lo] < t[i] - half {
            lo += 1;
        }
        while hi < n && t[hi] <= t[i] + half {
            hi += 1;
        }
        out[i] = (prefix[hi] - prefix[lo]) / (hi - lo) as f64;
    }
    out
}

/// Median of a slice (NaN for an empty one): [`crate::eval::table::median`].
pub fn median(x: &[f64]) -> f64 {
    crate::eval::table::median(x.to_vec()).unwrap_or(f64::NAN)
}

/// Robust location and scale: median and 1.4826·MAD, then 3σ clipping repeated
/// until the kept set stops changing (at most 20 rounds). The scale is floored at
/// `sigma_floor`. Returns (μ, σ).
pub fn robust_stats(x: &[f64], sigma_floor: f64) -> (f64, f64) {
    let mut kept: Vec<f64> = x.iter().copied().filter(|v| v.is_finite()).collect();
    if kept.is_empty() {
        return (0.0, sigma_floor);
    }
    let (mut mu, mut sigma) = (0.0, sigma_floor);
    for _ in 0..20 {
        mu = median(&kept);
        let dev: Vec<f64> = kept.iter().map(|v| (v - mu).abs()).collect();
        sigma = (1.4826 * median(&dev)).max(sigma_floor);
        let next: Vec<f64> = x
            .iter()
            .copied()
            .filter(|v| v.is_finite() && (v - mu).abs() <= 3.0 * sigma)
            .collect();
        if next.len() == kept.len() || next.is_empty() {
            break;
        }
        kept = next;
    }
    (mu, sigma)
}

/// Turn direction of a curve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Heading increases (clockwise seen from above), κ > 0.
    Right,
    /// Heading decreases, κ < 0.
    Left,
}

impl Direction {
    pub fn sign(self) -> f64 {
        match self {
            Direction::Right => 1.0,
            Direction::Left => -1.0,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Direction::Right => "right",
            Direction::Left => "left",
        }
    }
}

/// Segmentation settings.
#[derive(Debug, Clone)]
pub struct SegmentParams {
    /// Smoothing window of a and ψ̇ for the band test and the curvature fit [s].
    pub smooth_s: f64,
    /// Band half-width to enter a curve, in tangent σ (the seed's 3).
    pub k_enter: f64,
    /// Band half-width to leave it again (hysteresis).
    pub k_exit: f64,
    /// Floors of the tangent σ: lateral acceleration [m/s²] and heading rate
    /// [rad/s] (a simulated or very smooth run has almost no tangent scatter).
    pub sigma_floor_accel: f64,
    pub sigma_floor_rate: f64,
    /// Below this speed the vehicle is treated as stopped: samples neither start
    /// nor end a curve and are left out of the tangent statistics [m/s].
    pub min_speed_mps: f64,
    /// Same-direction candidates closer than this are merged [s].
    pub merge_gap_s: f64,
    /// A curve must be at least this long [m] …
    pub min_length_m: f64,
    /// … and turn by at least this much [rad].
    pub min_deflection_rad: f64,
    /// Share of the arc kept at each end out of the radius averages (the arc ends
    /// are where a misplaced spiral boundary would bias the mean).
    pub arc_trim: f64,
    /// Smoothing of the heading rate for the spiral (ramp) fit [s].
    pub fit_smooth_s: f64,
    /// A candidate whose recommended radius is this uncertain (σ_R/R) is not a
    /// circular curve (e.g. a nav file's heading being corrected early in a run)
    /// and is rejected.
    pub max_sigma_ratio: f64,
    /// 1σ of the nav file's speed [m/s], a common error that enters the
    /// recommended radius's σ as R σ_v / v.
    pub speed_sigma_mps: f64,
}

impl Default for SegmentParams {
    fn default() -> Self {
        Self {
            smooth_s: 1.0,
            k_enter: 3.0,
            k_exit: 1.5,
            sigma_floor_accel: 0.02,
            sigma_floor_rate: 2.0e-4,
            min_speed_mps: 2.0,
            merge_gap_s: 1.5,
            min_length_m: 20.0,
            min_deflection_rad: 2.0_f64.to_radians(),
            arc_trim: 0.1,
            fit_smooth_s: 0.2,
            max_sigma_ratio: 0.1,
            speed_sigma_mps: 0.03,
        }
    }
}

/// Tangent statistics and the smoothed signals the band test used.
#[derive(Debug, Clone)]
pub struct Band {
    pub accel_mu: f64,
    pub accel_sigma: f64,
    pub rate_mu: f64,
    pub rate_sigma: f64,
    /// Smoothed lateral acceleration [m/s²] and heading rate [rad/s] per epoch.
    pub accel_smooth: Vec<f64>,
    pub rate_smooth: Vec<f64>,
}

/// A detected curve: spiral in `start..arc_start`, arc `arc_start..arc_end`, spiral
/// out `arc_end..end`; times [s of week], distances along the track [m].
#[derive(Debug, Clone)]
pub struct Curve {
    pub id: usize,
    pub direction: Direction,
    pub start_sow: f64,
    pub arc_start_sow: f64,
    pub arc_end_sow: f64,
    pub end_sow: f64,
    pub start_m: f64,
    pub arc_start_m: f64,
    pub arc_end_m: f64,
    pub end_m: f64,
    /// Heading change over the whole curve [rad] (signed, positive right).
    pub deflection_rad: f64,
    /// Radius by each method over the arc core [m].
    pub radius_kinematic_m: f64,
    pub radius_geometric_m: f64,
    pub radius_geometric_avg_m: f64,
    pub radius_modified_kinematic_m: f64,
    pub radius_compass_m: f64,
    /// Recommended radius and its 1σ [m]: [`recommend`], with the kinematic –
    /// modified kinematic difference and the speed's σ (R σ_v/v) added in
    /// quadrature.
    pub radius_m: f64,
    pub radius_sigma_m: f64,
    /// Mean speed on the arc core [m/s].
    pub arc_speed_mps: f64,
    /// Measured superelevation tan φ on the arc core, positive banked into the turn.
    pub superelevation: f64,
    /// Arc core actually averaged [s of week].
    pub core_start_sow: f64,
    pub core_end_sow: f64,
}

impl Curve {
    pub fn spiral_in_m(&self) -> f64 {
        self.arc_start_m - self.start_m
    }
    pub fn arc_m(&self) -> f64 {
        self.arc_end_m - self.arc_start_m
    }
    pub fn spiral_out_m(&self) -> f64 {
        self.end_m - self.arc_end_m
    }
}

/// Result of [`segment`].
#[derive(Debug, Clone)]
pub struct Segmentation {
    pub band: Band,
    pub curves: Vec<Curve>,
    /// Candidates rejected for an uncertain radius (`max_sigma_ratio`).
    pub rejected: Vec<Curve>,
}

/// Tangent band statistics of the track (moving samples only).
pub fn band(track: &Track, p: &SegmentParams) -> Band {
    let accel_smooth = moving_mean(&track.t, &track.lat_accel_mps2, p.smooth_s);
    let rate_smooth = moving_mean(&track.t, &track.heading_rate_rps, p.smooth_s);
    let moving = |i: &usize| track.speed_mps[*i] > p.min_speed_mps;
    let a: Vec<f64> = (0..track.len())
        .filter(moving)
        .map(|i| accel_smooth[i])
        .collect();
    let r: Vec<f64> = (0..track.len())
        .filter(moving)
        .map(|i| rate_smooth[i])
        .collect();
    let (accel_mu, accel_sigma) = robust_stats(&a, p.sigma_floor_accel);
    let (rate_mu, rate_sigma) = robust_stats(&r, p.sigma_floor_rate);
    Band {
        accel_mu,
        accel_sigma,
        rate_mu,
        rate_sigma,
        accel_smooth,
        rate_smooth,
    }
}

/// Band test with hysteresis: candidate runs (first, last index, direction).
fn candidates(track: &Track, b: &Band, p: &SegmentParams) -> Vec<(usize, usize, Direction)> {
    let mut out = Vec::new();
    let mut cur: Option<(usize, Direction)> = None;
    let mut last_in = 0usize;
    for i in 0..track.len() {
        if track.speed_mps[i] <= p.min_speed_mps {
            continue;
        }
        let da = (b.accel_smooth[i] - b.accel_mu) / b.accel_sigma;
        let dr = (b.rate_smooth[i] - b.rate_mu) / b.rate_sigma;
        match cur {
            None => {
                if da.abs() > p.k_enter && dr.abs() > p.k_enter && da.signum() == dr.signum() {
                    let dir = if dr > 0.0 {
                        Direction::Right
                    } else {
                        Direction::Left
                    };
                    cur = Some((i, dir));
                    last_in = i;
                }
            }
            Some((start, dir)) => {
                let s = dir.sign();
                // Still inside while either signal stays beyond the exit band on the
                // curve's side (one may dip, e.g. a on a slow part).
                if s * da > p.k_exit || s * dr > p.k_exit {
                    last_in = i;
                } else {
                    out.push((start, last_in, dir));
                    cur = None;
                }
            }
        }
    }
    if let Some((start, dir)) = cur {
        out.push((start, last_in, dir));
    }
    // Merge same-direction runs separated by a short gap.
    let mut merged: Vec<(usize, usize, Direction)> = Vec::new();
    for c in out {
        if let Some(last) = merged.last_mut()
            && last.2 == c.2
            && track.t[c.0] - track.t[last.1] < p.merge_gap_s
        {
            last.1 = c.1;
            continue;
        }
        merged.push(c);
    }
    merged
}

/// Line fit y = a + b x (least squares). None for fewer than 2 distinct x.
fn line_fit(x: &[f64], y: &[f64]) -> Option<(f64, f64)> {
    let n = x.len() as f64;
    if x.len() < 2 {
        return None;
    }
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let sxx: f64 = x.iter().map(|v| (v - mx).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let b = sxy / sxx;
    Some((my - b * mx, b))
}

/// Distances where a ramp of `kappa` (|κ| normalised by `k0`, increasing in the
/// walk direction) reaches 0 and 1, from a line through its 15–85 % samples.
/// `idx` walks from the tangent towards the arc.
fn ramp_ends(s: &[f64], kn: &[f64], idx: &[usize]) -> Option<(f64, f64)> {
    // Where the walk first reaches 50 %, then the contiguous stretch around it
    // within 15–85 %.
    let p = idx.iter().position(|&i| kn[i] >= 0.5)?;
    let mut a = p;
    while a > 0 && kn[idx[a - 1]] > 0.15 {
        a -= 1;
    }
    let mut b = p;
    while b + 1 < idx.len() && kn[idx[b + 1]] < 0.85 {
        b += 1;
    }
    let xs: Vec<f64> = idx[a..=b].iter().map(|&i| s[i]).collect();
    let ys: Vec<f64> = idx[a..=b].iter().map(|&i| kn[i]).collect();
    match line_fit(&xs, &ys) {
        Some((c0, c1)) if c1.abs() > 1e-9 => {
            let s0 = -c0 / c1;
            let s1 = (1.0 - c0) / c1;
            Some((s0, s1))
        }
        // A step (no spiral): both ends at the 50 % crossing.
        _ => Some((s[idx[p]], s[idx[p]])),
    }
}

/// Segments the track into curves and estimates every radius (see the module doc).
pub fn segment(track: &Track, p: &SegmentParams) -> Segmentation {
    let b = band(track, p);
    let cands = candidates(track, &b, p);
    // The ramps are fitted on a lightly smoothed curvature: a boxcar as wide as
    // the band's would stretch a spiral shorter than it (or a step) to its width.
    let rate_fit = moving_mean(&track.t, &track.heading_rate_rps, p.fit_smooth_s);
    let kappa: Vec<f64> = rate_fit
        .iter()
        .zip(&track.speed_mps)
        .map(|(r, v)| if *v > p.min_speed_mps { r / v } else { 0.0 })
        .collect();
    let mut curves = Vec::new();
    let mut rejected = Vec::new();
    for (ci, &(i0, i1, dir)) in cands.iter().enumerate() {
        // Search region: half way to the neighbouring candidates.
        let lo = if ci == 0 {
            0
        } else {
            (cands[ci - 1].1 + i0) / 2
        };
        let hi = if ci + 1 == cands.len() {
            track.len() - 1
        } else {
            (i1 + cands[ci + 1].0) / 2
        };
        if let Some(c) = fit_curve(track, &kappa, lo, i0, i1, hi, dir, p) {
            if c.radius_sigma_m <= p.max_sigma_ratio * c.radius_m {
                curves.push(c);
            } else {
                rejected.push(c);
            }
        }
    }
    for (k, c) in curves.iter_mut().enumerate() {
        c.id = k + 1;
    }
    Segmentation {
        band: b,
        curves,
        rejected,
    }
}

#[allow(clippy::too_many_arguments)]
fn fit_curve(
    track: &Track,
    kappa: &[f64],
    lo: usize,
    i0: usize,
    i1: usize,
    hi: usize,
    dir: Direction,
    p: &SegmentParams,
) -> Option<Curve> {
    let s = &track.distance_m;
    let sg = dir.sign();
    // Initial arc level: median of the candidate's upper 30 % of |κ|.
    let inside: Vec<f64> = (i0..=i1).map(|i| sg * kappa[i]).collect();
    let peak = inside.iter().copied().fold(0.0, f64::max);
    if peak <= 0.0 {
        return None;
    }
    let top: Vec<f64> = inside
        .iter()
        .copied()
        .filter(|k| *k >= 0.7 * peak)
        .collect();
    let mut k0 = median(&top);
    let moving: Vec<usize> = (lo..=hi)
        .filter(|&i| track.speed_mps[i] > p.min_speed_mps)
        .collect();
    if moving.len() < 4 {
        return None;
    }
    // The walk towards the arc from each side starts at the candidate's peak.
    let ipk = (i0..=i1).max_by(|&a, &b| (sg * kappa[a]).total_cmp(&(sg * kappa[b])))?;
    let entry: Vec<usize> = moving.iter().copied().filter(|&i| i <= ipk).collect();
    let exit: Vec<usize> = moving.iter().rev().copied().filter(|&i| i >= ipk).collect();
    let (mut s1, mut s2, mut s3, mut s4) = (s[i0], s[i0], s[i1], s[i1]);
    for _ in 0..3 {
        let kn: Vec<f64> = kappa.iter().map(|k| sg * k / k0).collect();
        let (a, b) = ramp_ends(s, &kn, &entry)?;
        // The exit walk runs backwards in distance.
        let (d, c) = ramp_ends(s, &kn, &exit)?;
        (s1, s2, s3, s4) = (a, b, c, d);
        if s3 < s2 {
            // No arc (two spirals back to back): the arc collapses at the join.
            let m = 0.5 * (s2 + s3);
            s2 = m;
            s3 = m;
        }
        let (ca, cb) = core(track, s2, s3, p.arc_trim);
        let vals: Vec<f64> = (ca..=cb).map(|i| sg * kappa[i]).collect();
        let k_new = vals.iter().sum::<f64>() / vals.len() as f64;
        if k_new.is_nan() || k_new <= 0.0 {
            break;
        }
        k0 = k_new;
    }
    // Keep the fitted ends inside the search region and in order (a ramp fitted
    // on something that is not a clothoid can extrapolate anywhere).
    let (slo, shi) = (s[lo], s[hi]);
    s1 = s1.clamp(slo, shi);
    s4 = s4.clamp(s1, shi);
    s2 = s2.clamp(s1, s4);
    s3 = s3.clamp(s2, s4);
    let length = s4 - s1;
    let t = |x: f64| track.time_at_distance(x);
    let (ts, te) = (t(s1), t(s4));
    let deflection = track.heading_rad[track.index_at(te)] - track.heading_rad[track.index_at(ts)];
    if length < p.min_length_m || deflection.abs() < p.min_deflection_rad {
        return None;
    }
    let (ca, cb) = core(track, s2, s3, p.arc_trim);
    let m = radii(track, ca, cb, dir, ts, te, p.speed_sigma_mps);
    if !m.recommended.0.is_finite() || m.recommended.0 <= 0.0 || m.speed <= p.min_speed_mps {
        return None;
    }
    Some(Curve {
        id: 0,
        direction: dir,
        start_sow: ts,
        arc_start_sow: t(s2),
        arc_end_sow: t(s3),
        end_sow: te,
        start_m: s1,
        arc_start_m: s2,
        arc_end_m: s3,
        end_m: s4,
        deflection_rad: deflection,
        radius_kinematic_m: m.kinematic,
        radius_geometric_m: m.geometric,
        radius_geometric_avg_m: m.geometric_avg,
        radius_modified_kinematic_m: m.modified_kinematic,
        radius_compass_m: m.compass,
        radius_m: m.recommended.0,
        radius_sigma_m: m.recommended.1,
        arc_speed_mps: m.speed,
        superelevation: m.superelevation,
        core_start_sow: track.t[ca],
        core_end_sow: track.t[cb],
    })
}

/// Index range of the arc's central part: `trim` of the arc length cut at each
/// end (at least 3 epochs kept).
fn core(track: &Track, s2: f64, s3: f64, trim: f64) -> (usize, usize) {
    let len = (s3 - s2).max(0.0);
    let a = track.index_at(track.time_at_distance(s2 + trim * len));
    let mut b = track.index_at(track.time_at_distance(s3 - trim * len));
    if b < a + 2 {
        b = (a + 2).min(track.len() - 1);
    }
    (a, b)
}

#[derive(Debug)]
struct Radii {
    kinematic: f64,
    geometric: f64,
    geometric_avg: f64,
    modified_kinematic: f64,
    compass: f64,
    recommended: (f64, f64),
    speed: f64,
    superelevation: f64,
}

/// 1/|mean κ| (NaN for no samples): the least-squares constant curvature. The
/// mean, not the median: the geometric method's samples are second differences,
/// whose errors (velocity steps at GNSS updates, print quantisation) come as
/// spikes that sum to nearly nothing over an arc but skew a median.
fn radius_of_mean(k: &[f64]) -> f64 {
    let finite: Vec<f64> = k.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return f64::NAN;
    }
    1.0 / (finite.iter().sum::<f64>() / finite.len() as f64).abs()
}

fn radii(
    track: &Track,
    a: usize,
    b: usize,
    dir: Direction,
    ts: f64,
    te: f64,
    speed_sigma: f64,
) -> Radii {
    let range = a..=b;
    let v = &track.speed_mps;
    let kin: Vec<f64> = range
        .clone()
        .map(|i| track.lat_accel_mps2[i] / (v[i] * v[i]))
        .collect();
    let mk: Vec<f64> = range
        .clone()
        .map(|i| track.heading_rate_rps[i] / v[i])
        .collect();
    // Curve-aligned frame: x along the chord from the curve's start to its end.
    let (ia, ib) = (track.index_at(ts), track.index_at(te));
    let chord = (
        track.east_dr_m[ib] - track.east_dr_m[ia],
        track.north_dr_m[ib] - track.north_dr_m[ia],
    );
    let (x, y) = aligned(
        track,
        chord,
        ia,
        a.saturating_sub(0),
        (b + 40).min(track.len() - 1),
    );
    let tt: Vec<f64> = (a..=(b + 40).min(track.len() - 1))
        .map(|i| track.t[i])
        .collect();
    let n_core = b - a + 1;
    let h = mean_step(&tt);
    let geo = geometric_curvature(&x, &y, h);
    let geo: Vec<f64> = geo.into_iter().take(n_core).collect();
    let (xa, ya) = (block_mean(&x, 10), block_mean(&y, 10));
    let geo_avg: Vec<f64> = geometric_curvature(&xa, &ya, 10.0 * h)
        .into_iter()
        .take(n_core.div_ceil(10))
        .collect();
    let dpsi = track.heading_rad[b] - track.heading_rad[a];
    let ds = track.distance_m[b] - track.distance_m[a];
    let compass = compass_radius(ds, dpsi);
    let modified_kinematic = radius_of_mean(&mk);
    let kinematic = radius_of_mean(&kin);
    let (r_rec, sigma_fit) = recommend(&track.t[a..=b], &mk);
    // A speed error δv/v moves v/ψ̇ by δv/v and v²/a by 2δv/v, so their
    // difference measures it (with the accelerometer errors); the fit's scatter
    // cannot see such a common error.
    let systematic = if kinematic.is_finite() {
        (kinematic - modified_kinematic).abs()
    } else {
        0.0
    };
    let speed = v[a..=b].iter().sum::<f64>() / n_core as f64;
    // A speed error common to every sample (the nav solution's), which neither
    // the scatter nor, without an IMU, the method difference can reveal.
    let from_speed = r_rec * speed_sigma / speed;
    let recommended = (r_rec, sigma_fit.hypot(systematic).hypot(from_speed));
    let superelevation =
        dir.sign() * (track.roll_rad[a..=b].iter().map(|r| r.tan()).sum::<f64>() / n_core as f64);
    Radii {
        kinematic,
        geometric: radius_of_mean(&geo),
        geometric_avg: radius_of_mean(&geo_avg),
        modified_kinematic,
        compass,
        recommended,
        speed,
        superelevation,
    }
}

fn mean_step(t: &[f64]) -> f64 {
    if t.len() < 2 {
        return f64::NAN;
    }
    (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64
}

/// Velocity-integrated positions a..=b in a frame with x along `chord` (origin at epoch `o`), y to the
/// left of it so y = f(x) is the usual right-handed plane curve.
fn aligned(track: &Track, chord: (f64, f64), o: usize, a: usize, b: usize) -> (Vec<f64>, Vec<f64>) {
    let (ce, cn) = chord;
    let len = ce.hypot(cn).max(1e-9);
    let (ue, un) = (ce / len, cn / len);
    let mut x = Vec::with_capacity(b + 1 - a);
    let mut y = Vec::with_capacity(b + 1 - a);
    for i in a..=b {
        let de = track.east_dr_m[i] - track.east_dr_m[o];
        let dn = track.north_dr_m[i] - track.north_dr_m[o];
        x.push(de * ue + dn * un);
        // Left of the chord in the east-north plane: (−un, ue).
        y.push(-de * un + dn * ue);
    }
    (x, y)
}

/// Means of consecutive blocks of `n` points (the seed's Eq. 3-19); a short last
/// block is dropped.
pub fn block_mean(x: &[f64], n: usize) -> Vec<f64> {
    x.chunks_exact(n)
        .map(|c| c.iter().sum::<f64>() / n as f64)
        .collect()
}

/// Signed curvature of the geometric method at every point with three successors,
/// positive turning right (clockwise, with y to the left of x).
///
/// The seed's Eq. 3-12 with the second-order forward differences of Eqs. 3-13/3-14
/// (step `h`, uniform sampling assumed): x' = (−x₂ + 4x₁ − 3x₀)/2h, x'' = (−x₃ +
/// 4x₂ − 5x₁ + 2x₀)/h², dy/dx = y'/x', d²y/dx² = (y''x' − x''y')/x'³ (the seed prints
/// x'² in the denominator, a typo: differentiate y'/x' once more by t and divide by
/// x'), R = (1 + (dy/dx)²)^{3/2} / (d²y/dx²). For y to the left of x a right turn
/// has d²y/dx² < 0, hence the sign flip.
pub fn geometric_curvature(x: &[f64], y: &[f64], h: f64) -> Vec<f64> {
    let n = x.len().min(y.len());
    let mut out = Vec::with_capacity(n.saturating_sub(3));
    for i in 0..n.saturating_sub(3) {
        let d1 = |v: &[f64]| (-v[i + 2] + 4.0 * v[i + 1] - 3.0 * v[i]) / (2.0 * h);
        let d2 = |v: &[f64]| (-v[i + 3] + 4.0 * v[i + 2] - 5.0 * v[i + 1] + 2.0 * v[i]) / (h * h);
        let (xp, yp, xpp, ypp) = (d1(x), d1(y), d2(x), d2(y));
        let dydx = yp / xp;
        let d2ydx2 = (ypp * xp - xpp * yp) / (xp * xp * xp);
        let k = d2ydx2 / (1.0 + dydx * dydx).powf(1.5);
        out.push(-k);
    }
    out
}

/// Compass method R = s/φ (Eq. 3-18): arc length over included angle.
pub fn compass_radius(arc_length_m: f64, included_rad: f64) -> f64 {
    arc_length_m / included_rad.abs()
}

/// Kinematic method R = v²/a (Eq. 3-8).
pub fn kinematic_radius(speed_mps: f64, lat_accel_mps2: f64) -> f64 {
    speed_mps * speed_mps / lat_accel_mps2.abs()
}

/// Modified kinematic method R = v/ψ̇ (Eq. 3-9b with ṙ = 0).
pub fn modified_kinematic_radius(speed_mps: f64, heading_rate_rps: f64) -> f64 {
    speed_mps / heading_rate_rps.abs()
}

/// Chord–offset method (Eq. 3-17): R = b²/(8m) + m/2 for chord `b` and middle
/// offset `m` [m]. Exact for a circle: (R − m)² + (b/2)² = R².
pub fn chord_offset_radius(chord_m: f64, offset_m: f64) -> f64 {
    chord_m * chord_m / (8.0 * offset_m) + 0.5 * offset_m
}

/// Recommended radius and its 1σ from the modified kinematic curvature samples
/// κᵢ = ψ̇ᵢ/vᵢ over the arc core (times `t`): the least-squares constant fit, i.e.
/// the mean κ̄, R = 1/κ̄. Consecutive samples are correlated (filter, smoothing),
/// so σ(κ̄) is the batch-means estimate: the scatter of 1 s block means over
/// √(blocks). The boundary sensitivity (κ̄ of the inner half against the whole
/// core, half the difference) is added in quadrature. σ_R = R² σ_κ.
pub fn recommend(t: &[f64], kappa: &[f64]) -> (f64, f64) {
    let n = kappa.len().min(t.len());
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mean = kappa[..n].iter().sum::<f64>() / n as f64;
    let r = 1.0 / mean.abs();
    // 1 s batches.
    let mut blocks = Vec::new();
    let mut start = 0;
    for i in 1..=n {
        if i == n || t[i] - t[start] >= 1.0 {
            let m = kappa[start..i].iter().sum::<f64>() / (i - start) as f64;
            blocks.push(m);
            start = i;
        }
    }
    let nb = blocks.len() as f64;
    let stat = if blocks.len() >= 2 {
        let bm = blocks.iter().sum::<f64>() / nb;
        let var = blocks.iter().map(|b| (b - bm).powi(2)).sum::<f64>() / (nb - 1.0);
        (var / nb).sqrt()
    } else {
        0.0
    };
    let q = n / 4;
    let inner = &kappa[q..n - q];
    let inner_mean = inner.iter().sum::<f64>() / inner.len().max(1) as f64;
    let boundary = 0.5 * (inner_mean - mean).abs();
    let sigma_k = stat.hypot(boundary);
    (r, r * r * sigma_k)
}

/// Superelevation needed at `speed_mps` on radius `r_m` with side friction `f`:
/// e = v²/(g R) − f (the seed's Eq. 3-1, e + f = v²/127R with v in km/h, in SI:
/// 127 ≈ 3.6² × 9.81).
pub fn superelevation_required(speed_mps: f64, r_m: f64, f: f64, g: f64) -> f64 {
    speed_mps * speed_mps / (g * r_m) - f
}

/// Per-epoch curvature profiles through the run by each method [1/m], for plots
/// and the profile CSV. Kinematic and modified kinematic use the smoothed a and
/// ψ̇ of the band; compass is Δψ/Δs over the same window; geometric is the raw
/// forward-difference curvature and its 10-point block-mean version (held over
/// each block). NaN where the vehicle is below `min_speed`.
#[derive(Debug, Clone)]
pub struct Profiles {
    pub kinematic: Vec<f64>,
    pub modified_kinematic: Vec<f64>,
    pub compass: Vec<f64>,
    pub geometric: Vec<f64>,
    pub geometric_avg: Vec<f64>,
}

pub fn profiles(track: &Track, b: &Band, p: &SegmentParams) -> Profiles {
    let n = track.len();
    let v = &track.speed_mps;
    let slow = |i: usize| v[i] <= p.min_speed_mps;
    let kinematic = (0..n)
        .map(|i| {
            if slow(i) {
                f64::NAN
            } else {
                b.accel_smooth[i] / (v[i] * v[i])
            }
        })
        .collect();
    let modified_kinematic = (0..n)
        .map(|i| {
            if slow(i) {
                f64::NAN
            } else {
                b.rate_smooth[i] / v[i]
            }
        })
        .collect();
    let half = 0.5 * p.smooth_s;
    let compass = (0..n)
        .map(|i| {
            if slow(i) {
                return f64::NAN;
            }
            let a = track.index_at(track.t[i] - half);
            let c = track.index_at(track.t[i] + half);
            let ds = track.distance_m[c] - track.distance_m[a];
            if ds <= 0.0 {
                f64::NAN
            } else {
                (track.heading_rad[c] - track.heading_rad[a]) / ds
            }
        })
        .collect();
    let h = mean_step(&track.t);
    let mut geometric = vec![f64::NAN; n];
    let mut geometric_avg = vec![f64::NAN; n];
    if n > 40 {
        // Aligned with the overall direction of each 2000-epoch window, so x' stays
        // away from zero for y = f(x); the curvature itself does not depend on it.
        let win = 2000usize;
        let mut w0 = 0;
        while w0 < n {
            let w1 = (w0 + win + 40).min(n - 1);
            let psi = track.heading_rad[(w0 + w1) / 2];
            let chord = (psi.sin(), psi.cos());
            let (x, y) = aligned(track, chord, w0, w0, w1);
            for (k, g) in geometric_curvature(&x, &y, h).into_iter().enumerate() {
                if w0 + k < (w0 + win).min(n) && !slow(w0 + k) {
                    geometric[w0 + k] = g;
                }
            }
            let (xa, ya) = (block_mean(&x, 10), block_mean(&y, 10));
            for (k, g) in geometric_curvature(&xa, &ya, 10.0 * h)
                .into_iter()
                .enumerate()
            {
                for j in 0..10 {
                    let i = w0 + 10 * k + j;
                    if i < (w0 + win).min(n) && !slow(i) {
                        geometric_avg[i] = g;
                    }
                }
            }
            w0 += win;
        }
    }
    Profiles {
        kinematic,
        modified_kinematic,
        compass,
        geometric,
        geometric_avg,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Points of a circle of radius `r` driven at `v` for `n` steps of `h`,
    /// turning right (clockwise) when `right`.
    fn circle(r: f64, v: f64, h: f64, n: usize, right: bool) -> (Vec<f64>, Vec<f64>) {
        let w = v / r * if right { -1.0 } else { 1.0 };
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..n {
            let a = w * i as f64 * h;
            // Start heading along +x, centre on the turn's side.
            let c = if right { -r } else { r };
            x.push(r * a.abs().sin() * 1.0);
            y.push(c - c * a.cos());
        }
        (x, y)
    }

    proptest! {
        #[test]
        fn geometric_recovers_circles(r in 50.0..5000.0f64, v in 5.0..35.0f64,
                                      h in 0.005..0.1f64, right in any::<bool>()) {
            let (x, y) = circle(r, v, h, 8, right);
            let k = geometric_curvature(&x, &y, h);
            prop_assert_eq!(k.len(), 5);
            let sign = if right { 1.0 } else { -1.0 };
            for ki in k {
                // O(h²) truncation of the forward differences: (vh/R)² ≤ 0.5 %.
                prop_assert!((ki * r * sign - 1.0).abs() < 5e-3, "κR = {}", ki * r);
            }
        }

        #[test]
        fn chord_offset_exact_on_circles(r in 20.0..5000.0f64, b in 5.0..40.0f64) {
            prop_assume!(b < 2.0 * r);
            let m = r - (r * r - 0.25 * b * b).sqrt();
            let got = chord_offset_radius(b, m);
            prop_assert!((got - r).abs() < 1e-6 * r, "{} vs {}", got, r);
        }

        #[test]
        fn closed_form_methods_on_circles(r in 20.0..5000.0f64, v in 1.0..40.0f64,
                                          theta in 0.01..3.0f64) {
            prop_assert!((kinematic_radius(v, v * v / r) - r).abs() < 1e-9 * r);
            prop_assert!((modified_kinematic_radius(v, -v / r) - r).abs() < 1e-9 * r);
            prop_assert!((compass_radius(r * theta, theta) - r).abs() < 1e-9 * r);
        }
    }

    #[test]
    fn geometric_follows_a_clothoid() {
        // κ(s) = s/A², heading ψ = s²/(2A²), integrated finely; sampled every h.
        let a2 = 110.0 * 50.0; // R 110 m reached after 50 m
        let v = 15.0;
        let h = 0.02;
        let fine = 100;
        let (mut x, mut y, mut s) = (vec![0.0], vec![0.0], 0.0);
        let (mut px, mut py) = (0.0, 0.0);
        for _ in 0..(50.0 / (v * h)) as usize {
            for _ in 0..fine {
                let ds = v * h / fine as f64;
                let psi = (s + 0.5 * ds).powi(2) / (2.0 * a2);
                px += ds * psi.cos();
                py += ds * psi.sin();
                s += ds;
            }
            x.push(px);
            y.push(py);
        }
        // Left-handed heading (y left, turning towards +y): a left turn.
        let k = geometric_curvature(&x, &y, h);
        for (i, ki) in k.iter().enumerate().skip(5) {
            // The forward difference estimates κ near sample i (+ O(h)): compare
            // with κ at the stencil's first point, within a step of curvature.
            let si = i as f64 * v * h;
            let expect = -si / a2;
            let step = v * h / a2;
            assert!((ki - expect).abs() < 2.0 * step, "i {i}: {ki} vs {expect}");
        }
    }

    #[test]
    fn block_means_and_median() {
        assert_eq!(block_mean(&[1.0, 2.0, 3.0, 4.0, 5.0], 2), vec![1.5, 3.5]);
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn robust_stats_ignore_curves() {
        // 70 % tangent noise around 0.01, 30 % curve at 2 m/s².
        let mut x: Vec<f64> = (0..700)
            .map(|i| 0.01 + 0.05 * ((i as f64) * 0.7).sin())
            .collect();
        x.extend(std::iter::repeat_n(2.0, 300));
        let (mu, sigma) = robust_stats(&x, 1e-3);
        assert!((mu - 0.01).abs() < 0.01, "μ {mu}");
        assert!(sigma > 0.02 && sigma < 0.06, "σ {sigma}");
        // Floor on a perfectly quiet signal.
        assert_eq!(robust_stats(&[0.0; 10], 0.02), (0.0, 0.02));
    }

    #[test]
    fn moving_mean_of_a_ramp_is_the_ramp_inside() {
        let t: Vec<f64> = (0..100).map(|i| i as f64 * 0.1).collect();
        // A width between sample spacings, so both edges hold the same count.
        let m = moving_mean(&t, &t, 1.05);
        for i in 10..90 {
            assert!((m[i] - t[i]).abs() < 1e-9);
        }
    }

    #[test]
    fn recommended_radius_covers_the_truth() {
        // κ = 1/200 with white scatter of 5 % per 20 Hz sample over 20 s.
        let t: Vec<f64> = (0..400).map(|i| i as f64 * 0.05).collect();
        let k: Vec<f64> = (0..400)
            .map(|i| (1.0 + 0.05 * ((i as f64 * 12.9898).sin() * 43758.5453).fract()) / 200.0)
            .collect();
        let mean = k.iter().sum::<f64>() / k.len() as f64;
        let (r, s) = recommend(&t, &k);
        assert!((r - 1.0 / mean).abs() < 1e-9);
        assert!(s > 0.0 && s < 2.0, "σ {s}");
        // A constant curvature has no scatter.
        let (r, s) = recommend(&t, &[1.0 / 150.0; 400]);
        assert!((r - 150.0).abs() < 1e-9 && s < 1e-9);
    }

    #[test]
    fn superelevation_formula_matches_the_seeds_units() {
        // e + f = v²/(127 R) with v in km/h: 100 km/h, R 500 m, f 0.12.
        let v_kmh: f64 = 100.0;
        let seed = v_kmh * v_kmh / (127.0 * 500.0) - 0.12;
        let ours = superelevation_required(v_kmh / 3.6, 500.0, 0.12, 9.81);
        // 127 is 3.6² × 9.80 rounded: agreement to 0.1 % of v²/gR.
        assert!((ours - seed).abs() < 2e-4, "{ours} vs {seed}");
    }
}
