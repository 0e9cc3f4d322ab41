//! Initial alignment: where the filter's first state and covariance come from.
//!
//! * **Static** (vehicle at rest): levelling from the mean specific force and
//!   gyrocompassing from the mean angular rate (the analytic coarse alignment of
//!   Groves §5.6 / Britting). With a navigation-grade gyro the heading error is
//!   ≈ b_g,east / (ω_ie cos φ), ≈ 4° for 1 °/h at 30° latitude: the heading variance is
//!   set from that, and the filter refines it as soon as the vehicle moves.
//! * **In motion**: heading and pitch from the GNSS track, roll zero, with matching σ.
//! * **Given**: from a navigation file (`--init-from`).

use crate::attitude::Euler;
use crate::config::FilterParams;
use crate::earth::{self, Geodetic, OMEGA_IE};
use crate::filter::{Covariance, ImuErrors, NavFilter};
use crate::ins::{ImuSample, NavState};
use crate::measurement::GnssFix;
use nalgebra::{Matrix3, Vector3};

/// Running sums of a stationary period.
#[derive(Debug, Clone, Default)]
pub struct StaticAccumulator {
    pub dtheta_b: Vector3<f64>,
    pub dvel_b: Vector3<f64>,
    pub time: f64,
}

impl StaticAccumulator {
    pub fn push(&mut self, s: &ImuSample) {
        self.dtheta_b += s.dtheta_b;
        self.dvel_b += s.dvel_b;
        self.time += s.dt;
    }

    pub fn clear(&mut self) {
        *self = Self::default();
    }
}

/// `C_nb` from the mean specific force and angular rate of an IMU at rest at latitude
/// `lat`: down is along −f, east along (−f)×ω, north completes the triad.
/// Returns `None` for degenerate input (free fall, no Earth rate sensed).
pub fn coarse_static_attitude(f_b: &Vector3<f64>, w_b: &Vector3<f64>) -> Option<Matrix3<f64>> {
    let down = (-f_b).try_normalize(1e-9)?;
    let east = down.cross(w_b).try_normalize(1e-15)?;
    let north = east.cross(&down);
    // Rows of C_nb are the navigation axes expressed in the body frame.
    Some(Matrix3::from_rows(&[
        north.transpose(),
        east.transpose(),
        down.transpose(),
    ]))
}

/// The longest span between the two fixes of an in-motion alignment [s] (the older is
/// the oldest fix within it).
pub const MOTION_CHORD_S: f64 = 2.5;

/// Without a reported velocity, the chord between those fixes must be at least this
/// many times its noise (√2 σ_h): the heading's σ from the noise is then ≤ 0.33 rad.
pub const MIN_CHORD_SIGMAS: f64 = 3.0;

/// 1σ of a road's grade when the track cannot tell it (5 %).
pub const ROAD_GRADE_SIGMA: f64 = 0.05;

/// The largest heading σ a static alignment may start the filter with (`auto` mode):
/// beyond it the heading comes from the GNSS track. 10° keeps the attitude error well
/// inside the small-angle model (sin 10° = 0.174 against 0.175 rad).
pub const MAX_GYROCOMPASS_YAW_SIGMA: f64 = 10.0 * std::f64::consts::PI / 180.0;

/// 1σ of the static alignment (roll, pitch, yaw) [rad] for averaging time `t` at `lat`.
pub fn static_alignment_sigma(params: &FilterParams, lat: f64, t: f64) -> Vector3<f64> {
    let g = earth::normal_gravity(lat, 0.0);
    // Levelling: accelerometer bias, plus VRW averaged over t.
    let tilt =
        ((params.accel_bias_sigma / g).powi(2) + (params.vrw / (g * t.sqrt())).powi(2)).sqrt();
    // Gyrocompassing: east gyro bias and ARW averaged over t, over the horizontal Earth rate.
    let horizontal = OMEGA_IE * lat.cos();
    let yaw = ((params.gyro_bias_sigma.powi(2) + (params.arw / t.sqrt()).powi(2)).sqrt()
        / horizontal)
        .min(std::f64::consts::FRAC_PI_2);
    Vector3::new(tilt, tilt, yaw)
}

/// Builds the filter from a static alignment over `acc` ending at time `t`, at position
/// `antenna` (a GNSS fix, or a known position) or `imu_pos`.
pub fn from_static(
    params: &FilterParams,
    acc: &StaticAccumulator,
    t: f64,
    position: Geodetic,
    position_sigma: Vector3<f64>,
) -> Option<NavFilter> {
    let f_b = acc.dvel_b / acc.time;
    let w_b = acc.dtheta_b / acc.time;
    let c_nb = coarse_static_attitude(&f_b, &w_b)?;
    let q_nb = nalgebra::UnitQuaternion::from_matrix(&c_nb);
    let att_sigma = static_alignment_sigma(params, position.lat, acc.time);
    let nav = NavState {
        t,
        pos: position,
        v_n: Vector3::zeros(),
        q_nb,
    };
    let cov =
        NavFilter::initial_covariance(params, &position_sigma, &Vector3::repeat(0.05), &att_sigma);
    Some(NavFilter::new(
        nav,
        ImuErrors::default(),
        cov,
        params.clone(),
    ))
}

/// Builds the filter from two GNSS fixes of a moving vehicle (`older` before `newer`),
/// starting at `newer.t` with the IMU below the antenna by the lever arm.
/// What a stop told about the gyro when it could not find north: the mean rate over
/// `averaged_s` ending at `t_end` (the bias plus an unknown share of the Earth's rate).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestGyro {
    pub t_end: f64,
    pub mean_rate_b: Vector3<f64>,
    pub averaged_s: f64,
}

impl RestGyro {
    /// The gyro bias it gives and its 1σ per axis [rad/s]: the Earth's rate is in the
    /// mean with a heading not yet known, so it bounds what the stop can tell.
    pub fn bias(&self, params: &FilterParams) -> (Vector3<f64>, f64) {
        let sigma = OMEGA_IE
            .hypot(params.arw / self.averaged_s.max(1.0).sqrt())
            .hypot(params.gyro_bias_instability);
        (self.mean_rate_b, sigma)
    }
}

/// How long after a stop its gyro mean still seeds an in-motion alignment [s].
pub const REST_GYRO_MAX_AGE_S: f64 = 120.0;

pub fn from_motion(
    params: &FilterParams,
    older: &GnssFix,
    newer: &GnssFix,
    rest: Option<&RestGyro>,
) -> Option<NavFilter> {
    let dt = newer.t - older.t;
    if dt <= 0.0 {
        return None;
    }
    let chord = newer.pos.ned_from(&older.pos);
    let mut v_n = newer.v_n.unwrap_or(chord / dt);
    let v_h = v_n.xy().norm();
    if v_h < 1e-3 {
        return None;
    }
    // Without a reported velocity the track is the chord between two noisy fixes: it
    // must be long against their noise (a consumer receiver at 10 Hz moves 1.4 m per
    // epoch at 50 km/h against 2 m of noise), or the "heading" is the noise's.
    if newer.v_n.is_none()
        && chord.xy().norm() < MIN_CHORD_SIGMAS * 2f64.sqrt() * newer.sigma_ned.xy().norm()
    {
        return None;
    }
    // The track gives the vehicle's heading and pitch (it rolls along its x axis);
    // the IMU is turned from it by the configured mounting, C_nb = C_nv C_vb.
    let yaw = v_n.y.atan2(v_n.x);
    // The chord's climb is as noisy as the fixes' heights (a consumer receiver's 3 m
    // over 2.5 s is 2 m/s, 8° of "pitch" at 50 km/h): where that noise exceeds what
    // a road's grade spans, the road is taken as level with a grade's σ instead.
    let climb_sigma = if newer.v_n.is_some() {
        0.2
    } else {
        2f64.sqrt() * newer.sigma_ned.z / dt
    };
    let mut pitch_sigma = (climb_sigma / v_h).atan().hypot(1f64.to_radians());
    if pitch_sigma > ROAD_GRADE_SIGMA {
        v_n.z = 0.0;
        pitch_sigma = ROAD_GRADE_SIGMA;
    }
    let pitch = (-v_n.z).atan2(v_h);
    let q_nv = Euler::new(0.0, pitch, yaw).to_quaternion();
    let q_nb = q_nv * nalgebra::UnitQuaternion::from_matrix(&params.c_vb);
    // Heading σ from the position noise over the chord, plus a floor for curvature.
    let sigma_h = newer.sigma_ned.xy().norm().max(0.1);
    let dist = (v_h * dt).max(1.0);
    let yaw_sigma = (2f64.sqrt() * sigma_h / dist)
        .hypot(2f64.to_radians())
        .min(std::f64::consts::FRAC_PI_2);
    let att_sigma = Vector3::new(
        2f64.to_radians(),
        pitch_sigma.max(2f64.to_radians()),
        yaw_sigma,
    );
    let pos = newer.pos.offset_ned(&(-(q_nb * params.gnss_lever_b)));
    let nav = NavState {
        t: newer.t,
        pos,
        v_n,
        q_nb,
    };
    // A chord's velocity is the mean over the chord (an accelerating car's differs
    // from the end's by a·dt/2) and carries the fixes' noise.
    let vel_sigma = if newer.v_n.is_some() {
        Vector3::repeat(0.2)
    } else {
        let n = (2f64.sqrt() / dt) * newer.sigma_ned;
        Vector3::new(
            n.x.hypot(1.0),
            n.y.hypot(1.0),
            n.z.hypot(1.0).max(v_h * ROAD_GRADE_SIGMA),
        )
    };
    let mut cov = NavFilter::initial_covariance(
        params,
        &newer.sigma_ned.add_scalar(0.5),
        &vel_sigma,
        &att_sigma,
    );
    couple_attitude_to_mounting(&mut cov, params, &q_nv, &att_sigma);
    let mut errors = ImuErrors::default();
    if let Some(r) = rest.filter(|r| newer.t - r.t_end <= REST_GYRO_MAX_AGE_S) {
        let (b_g, sigma) = r.bias(params);
        let current = cov.sigma3(crate::filter::Block::GyroBias);
        if sigma < current.max() {
            errors.b_g = b_g;
            let m = nalgebra::Matrix3::from_diagonal_element(sigma * sigma);
            cov.set_block3(
                crate::filter::Block::GyroBias,
                crate::filter::Block::GyroBias,
                &m,
            );
        }
    }
    let mut f = NavFilter::new(nav, errors, cov, params.clone());
    // The position is the newer fix's: its error includes the receiver's correlated
    // error at that epoch.
    f.couple_alignment_to_receiver_error(&newer.sigma_ned, 0.0);
    Some(f)
}

/// The IMU attitude of an in-motion alignment is the vehicle's (error φ_v, 1σ
/// `vehicle_sigma` about the navigation axes) turned by the configured mounting, whose
/// error ψ (vehicle axes) it inherits: with `C_nb = C_nv C_vb` and both errors
/// multiplicative, `φ_b = φ_v + C_nv ψ`. So `P_φφ = P_v + C_nv P_ψ C_vn` and, when
/// the mounting is estimated, `P_φψ = C_nv P_ψ` (the two errors are one). Nothing
/// when the mounting is held exact (`installation.estimate_imu_to_vehicle = false`).
fn couple_attitude_to_mounting(
    cov: &mut Covariance,
    params: &FilterParams,
    q_nv: &nalgebra::UnitQuaternion<f64>,
    vehicle_sigma: &Vector3<f64>,
) {
    use crate::filter::Block;
    let Some(m) = params.mount_sigma else {
        return;
    };
    let c_nv = q_nv.to_rotation_matrix().into_inner();
    let p_psi = Matrix3::from_diagonal(&m.component_mul(&m));
    let p_v = Matrix3::from_diagonal(&vehicle_sigma.component_mul(vehicle_sigma));
    cov.set_block3(
        Block::Att,
        Block::Att,
        &(p_v + c_nv * p_psi * c_nv.transpose()),
    );
    cov.set_block3(Block::Att, Block::Mount, &(c_nv * p_psi));
}

/// Builds the filter from a known state (a navigation file or the truth).
pub fn from_known(params: &FilterParams, nav: NavState) -> NavFilter {
    let cov: Covariance = NavFilter::initial_covariance(
        params,
        &params.init_sigma_pos,
        &params.init_sigma_vel,
        &params.init_sigma_att,
    );
    NavFilter::new(nav, ImuErrors::default(), cov, params.clone())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::attitude::angle_between;
    use proptest::prelude::*;

    proptest! {
        /// Perfect data: the coarse alignment recovers any attitude exactly.
        #[test]
        fn coarse_alignment_is_exact_on_perfect_data(
            roll in -0.3f64..0.3, pitch in -0.3f64..0.3, yaw in -3.1f64..3.1, lat in -1.2f64..1.2
        ) {
            let q = Euler::new(roll, pitch, yaw).to_quaternion();
            let p = Geodetic::new(lat, 0.1, 10.0);
            let f_b = q.inverse() * (-earth::gravity_n(&p));
            let w_b = q.inverse() * earth::omega_ie_n(lat);
            let c = coarse_static_attitude(&f_b, &w_b).expect("non-degenerate");
            let q_est = nalgebra::UnitQuaternion::from_matrix(&c);
            prop_assert!(angle_between(&q_est, &q) < 1e-9);
        }
    }

    /// A 1 °/h east gyro bias at 30° latitude tilts the gyrocompass heading by
    /// atan(b/(ω_ie cos φ)) — the bound the σ model uses.
    #[test]
    fn gyrocompass_heading_error_from_east_bias() {
        let lat = 30f64.to_radians();
        let q = Euler::new(0.0, 0.0, 0.0).to_quaternion();
        let p = Geodetic::new(lat, 0.0, 0.0);
        let bias = 1f64.to_radians() / 3600.0;
        let f_b = -earth::gravity_n(&p);
        let w_b = earth::omega_ie_n(lat) + Vector3::new(0.0, bias, 0.0);
        let c = coarse_static_attitude(&f_b, &w_b).expect("ok");
        let yaw = Euler::from_dcm(&c).yaw;
        let expect = (bias / (OMEGA_IE * lat.cos())).atan();
        assert!(
            (yaw.abs() - expect).abs() < 1e-3 * expect,
            "yaw {yaw} expected ±{expect}"
        );
        let params = crate::config::Config::default().params().expect("defaults");
        let s = static_alignment_sigma(&params, lat, 30.0);
        // ARW averaged over 30 s adds about as much again (3.7e-6 vs 4.8e-6 rad/s).
        assert!(s.z > expect && s.z < 1.5 * expect, "σ {} vs {expect}", s.z);
        let _ = q;
    }
}
