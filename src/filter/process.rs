//! The linearised error dynamics of the NED mechanization (the φ-angle model of
//! Shin 2005 §4.1 / Titterton & Weston §12.3), written for *estimated − true* errors
//! and the sensor model ω̃ = (1 + s_g)∘ω + b_g, f̃ = (1 + s_a)∘f + b_a.
//!
//! Derivation sketch (checked numerically against the mechanization in the tests):
//! with `C_nb(est) = (I − [φ×]) C_nb`, φ̇ = −ω_in×φ + δω_in − C_nb δω_ib and
//! δv̇ = f^n×φ + C_nb δf + δg − (2ω_ie+ω_en)×δv − (2δω_ie+δω_en)×v, where the corrected
//! sensor errors are δω_ib = −δb_g − ω∘δs_g and δf = −δb_a − f∘δs_a. Unlike the
//! textbook model, δg uses the exact latitude and height gradients of normal gravity
//! (2g/R understates the free-air gradient by 0.4 %).

use super::covariance::ErrorDynamics;
use super::layout::Block;
use crate::attitude::skew;
use crate::config::FilterParams;
use crate::earth::{self, OMEGA_IE, Radii};
use crate::ins::NavState;
use nalgebra::{Matrix3, Vector3};

/// Error dynamics at `nav` with the corrected mean angular rate `w_ib_b` [rad/s] and
/// specific force `f_b` [m/s²] of the last interval.
pub fn error_dynamics(
    nav: &NavState,
    w_ib_b: &Vector3<f64>,
    f_b: &Vector3<f64>,
    params: &FilterParams,
) -> ErrorDynamics {
    let (lat, h) = (nav.pos.lat, nav.pos.h);
    let (vn, ve, vd) = (nav.v_n.x, nav.v_n.y, nav.v_n.z);
    let r = Radii::at(lat);
    let rm = r.meridian + h;
    let rn = r.prime_vertical + h;
    let (sl, cl) = lat.sin_cos();
    let tl = sl / cl;
    let w = OMEGA_IE;
    let c_nb = *nav.q_nb.to_rotation_matrix().matrix();
    let f_n = c_nb * f_b;
    let w_in = earth::omega_ie_n(lat) + earth::omega_en_n(&nav.pos, &nav.v_n);

    let f_rr = Matrix3::new(
        -vd / rm,
        0.0,
        vn / rm, //
        ve * tl / rn,
        -(vd + vn * tl) / rn,
        ve / rn, //
        0.0,
        0.0,
        0.0,
    );
    let f_vr = Matrix3::new(
        -2.0 * ve * w * cl / rm - ve * ve / (rm * rn * cl * cl),
        0.0,
        vn * vd / (rm * rm) - ve * ve * tl / (rn * rn),
        2.0 * w * (vn * cl - vd * sl) / rm + vn * ve / (rm * rn * cl * cl),
        0.0,
        (ve * vd + vn * ve * tl) / (rn * rn),
        2.0 * w * ve * sl / rm + earth::normal_gravity_dlat(lat, h) / rm,
        0.0,
        -ve * ve / (rn * rn) - vn * vn / (rm * rm) - earth::normal_gravity_dh(lat, h),
    );
    let f_vv = Matrix3::new(
        vd / rm,
        -2.0 * (w * sl + ve * tl / rn),
        vn / rm,
        2.0 * w * sl + ve * tl / rn,
        (vd + vn * tl) / rn,
        2.0 * w * cl + ve / rn,
        -2.0 * vn / rm,
        -2.0 * (w * cl + ve / rn),
        0.0,
    );
    let f_ar = Matrix3::new(
        -w * sl / rm,
        0.0,
        ve / (rn * rn), //
        0.0,
        0.0,
        -vn / (rm * rm), //
        -w * cl / rm - ve / (rm * rn * cl * cl),
        0.0,
        -ve * tl / (rn * rn),
    );
    let f_av = Matrix3::new(
        0.0,
        1.0 / rn,
        0.0, //
        -1.0 / rm,
        0.0,
        0.0, //
        0.0,
        -tl / rn,
        0.0,
    );

    let gm = |sigma: f64, tau: f64| 2.0 * sigma * sigma / tau;
    // The receiver's correlated error: ġ = −g/τ + w with PSD 2/τ, so that g's
    // stationary variance is 1 (its scale √c·σ_fix is in the measurement).
    let gnss_decay = params.gnss_error.map_or(0.0, |g| 1.0 / g.correlation_time);
    use Block::*;
    ErrorDynamics {
        blocks: [
            (Pos, Pos, f_rr),
            (Pos, Vel, Matrix3::identity()),
            (Vel, Pos, f_vr),
            (Vel, Vel, f_vv),
            (Vel, Att, skew(&f_n)),
            (Vel, AccelBias, -c_nb),
            (Vel, AccelScale, -c_nb * Matrix3::from_diagonal(f_b)),
            (Att, Pos, f_ar),
            (Att, Vel, f_av),
            (Att, Att, -skew(&w_in)),
            (Att, GyroBias, c_nb),
            (Att, GyroScale, c_nb * Matrix3::from_diagonal(w_ib_b)),
        ],
        decays: [
            (GyroBias, 1.0 / params.gyro_bias_tau),
            (AccelBias, 1.0 / params.accel_bias_tau),
            (GyroScale, 1.0 / params.scale_tau),
            (AccelScale, 1.0 / params.scale_tau),
            (GnssBias, gnss_decay),
        ],
        // The scale factors and the installation, camera and clone blocks are
        // constants (a scale factor's slow drift is its Gauss–Markov decay above).
        noise: [
            (Vel, params.vrw * params.vrw),
            (Att, params.arw * params.arw),
            (
                GyroBias,
                gm(params.gyro_bias_instability, params.gyro_bias_tau),
            ),
            (
                AccelBias,
                gm(params.accel_bias_instability, params.accel_bias_tau),
            ),
            (GyroScale, gm(params.gyro_scale_sigma, params.scale_tau)),
            (AccelScale, gm(params.accel_scale_sigma, params.scale_tau)),
            (GnssBias, 2.0 * gnss_decay),
        ],
    }
}
