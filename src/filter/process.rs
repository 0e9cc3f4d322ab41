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
use super::layout::{ATT, BA, BG, GNSS_BIAS, N, POS, SA, SG, StateVector, VEL};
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

    let mut psd = StateVector::zeros();
    let gm = |sigma: f64, tau: f64| 2.0 * sigma * sigma / tau;
    for k in 0..3 {
        psd[VEL + k] = params.vrw * params.vrw;
        psd[ATT + k] = params.arw * params.arw;
        psd[BG + k] = gm(params.gyro_bias_instability, params.gyro_bias_tau);
        psd[BA + k] = gm(params.accel_bias_instability, params.accel_bias_tau);
        // Frozen scale factors (σ at the 1e-9 floor) get no process noise.
        psd[SG + k] = if params.gyro_scale_sigma > 1e-9 {
            gm(params.gyro_scale_sigma, params.scale_tau)
        } else {
            0.0
        };
        psd[SA + k] = if params.accel_scale_sigma > 1e-9 {
            gm(params.accel_scale_sigma, params.scale_tau)
        } else {
            0.0
        };
    }
    // The receiver's correlated error: ġ = −g/τ + w with PSD 2/τ, so that g's
    // stationary variance is 1 (its scale √c·σ_fix is in the measurement). Off: no
    // dynamics and no noise, the block stays decoupled.
    let gnss_decay = params.gnss_error.map_or(0.0, |g| 1.0 / g.correlation_time);
    for k in 0..3 {
        psd[GNSS_BIAS + k] = 2.0 * gnss_decay;
    }
    debug_assert_eq!(psd.len(), N);

    ErrorDynamics {
        blocks: [
            (POS, POS, f_rr),
            (POS, VEL, Matrix3::identity()),
            (VEL, POS, f_vr),
            (VEL, VEL, f_vv),
            (VEL, ATT, skew(&f_n)),
            (VEL, BA, -c_nb),
            (VEL, SA, -c_nb * Matrix3::from_diagonal(f_b)),
            (ATT, POS, f_ar),
            (ATT, VEL, f_av),
            (ATT, ATT, -skew(&w_in)),
            (ATT, BG, c_nb),
            (ATT, SG, c_nb * Matrix3::from_diagonal(w_ib_b)),
        ],
        decays: [
            (BG, 1.0 / params.gyro_bias_tau),
            (BA, 1.0 / params.accel_bias_tau),
            (SG, 1.0 / params.scale_tau),
            (SA, 1.0 / params.scale_tau),
            (GNSS_BIAS, gnss_decay),
        ],
        psd,
    }
}
