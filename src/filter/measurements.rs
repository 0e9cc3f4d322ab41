//! Measurement models: each turns the nominal state and an observation into a
//! linearised [`Measurement`] (δz = predicted − measured = H δx + v). They read the
//! state; only [`super::NavFilter::apply`] changes it.

use super::PoseClone;
use super::covariance::Measurement;
use super::layout::{
    ATT, BG, CAM_ATT, CAM_DT, CAM_LEVER, CLONE_ATT, CLONE_POS, DMI_SCALE, GNSS_BIAS, N, POS, VEL,
};
use crate::attitude::skew;
use crate::earth;
use crate::ins::NavState;
use crate::measurement::GnssFix;
use nalgebra::{Matrix2, Matrix3, SMatrix, Vector2, Vector3};

/// The receiver's time-correlated error as the filter models it (`GNSS_BIAS`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssCorrelatedError {
    /// Share c of the reported variance that is correlated, in (0, 1).
    pub fraction: f64,
    /// Estimate ĝ of the normalised error (NED, units of `√c · σ_fix`).
    pub g_hat: Vector3<f64>,
}

/// GNSS antenna position. The antenna sits at `lever_b` (body frame) from the IMU:
/// r_ant = r + C_nb·l, so δr_ant = δr + [(C_nb l)×] φ.
///
/// With `correlated` (c > 0) the fix is modelled as `z = r_ant + b + v` per NED axis,
/// `b = √c·σ∘g` the receiver's correlated error and `v ~ N(0, (1 − c)σ²)` white, σ the
/// 1σ the fix reports (floored). The predicted measurement adds `b̂ = √c·σ∘ĝ`, and
/// `δz` gains `√c·σ∘δg` (H on `GNSS_BIAS` is `diag(√c·σ)`). With g at its stationary
/// variance 1 the fix's total variance is σ², what the receiver reports, so per-epoch
/// gates are unchanged.
///
/// Why g is normalised by the reported σ and not a bias in metres: a receiver's
/// correlated errors (multipath, atmosphere, its own tracking filter) live in the
/// range domain and reach the position through the geometry, so they scale with the
/// DOP the receiver reports, as the simulator's receiver model does too
/// (`sim::nmea`: a unit Gauss–Markov process times each epoch's σ). A metre-valued
/// state with a fixed stationary variance c·σ_open² would under-state the correlated
/// error fourfold where σ rises, i.e. at the edges of outages, where the recovery
/// matters most. The price: when the reported σ steps, the modelled b steps with it.
pub fn gnss_position(
    nav: &NavState,
    lever_b: &Vector3<f64>,
    fix: &GnssFix,
    floor: &Vector3<f64>,
    correlated: Option<&GnssCorrelatedError>,
) -> Measurement<3> {
    let lever_n = nav.q_nb * lever_b;
    let predicted = nav.pos.offset_ned(&lever_n);
    let mut h = SMatrix::<f64, 3, N>::zeros();
    h.fixed_view_mut::<3, 3>(0, POS)
        .copy_from(&Matrix3::identity());
    h.fixed_view_mut::<3, 3>(0, ATT).copy_from(&skew(&lever_n));
    let sigma = fix.sigma_ned.sup(floor);
    let var = sigma.component_mul(&sigma);
    let Some(gm) = correlated else {
        return Measurement {
            dz: predicted.ned_from(&fix.pos),
            h,
            r: Matrix3::from_diagonal(&var),
        };
    };
    let k = sigma * gm.fraction.sqrt();
    h.fixed_view_mut::<3, 3>(0, GNSS_BIAS)
        .copy_from(&Matrix3::from_diagonal(&k));
    Measurement {
        dz: predicted.ned_from(&fix.pos) + k.component_mul(&gm.g_hat),
        h,
        r: Matrix3::from_diagonal(&(var * (1.0 - gm.fraction))),
    }
}

/// GNSS antenna velocity (NED): v_ant = v + C_nb(ω_ib×l) − ω_in×(C_nb l), so
/// δv_ant = δv + ([(C_nb(ω×l))×] − [ω_in×][(C_nb l)×]) φ + C_nb[l×] δb_g.
/// Returns `None` when the fix carries no velocity.
pub fn gnss_velocity(
    nav: &NavState,
    w_ib_b: &Vector3<f64>,
    lever_b: &Vector3<f64>,
    fix: &GnssFix,
) -> Option<Measurement<3>> {
    let v_meas = fix.v_n?;
    let c_nb = *nav.q_nb.to_rotation_matrix().matrix();
    let w_in = earth::omega_ie_n(nav.pos.lat) + earth::omega_en_n(&nav.pos, &nav.v_n);
    let rot_term = c_nb * w_ib_b.cross(lever_b);
    let lever_n = c_nb * lever_b;
    let predicted = nav.v_n + rot_term - w_in.cross(&lever_n);
    let mut h = SMatrix::<f64, 3, N>::zeros();
    h.fixed_view_mut::<3, 3>(0, VEL)
        .copy_from(&Matrix3::identity());
    h.fixed_view_mut::<3, 3>(0, ATT)
        .copy_from(&(skew(&rot_term) - skew(&w_in) * skew(&lever_n)));
    // ω̂ = ω − δb_g, so C(ω̂×l) = C(ω×l) + C[l×]δb_g.
    h.fixed_view_mut::<3, 3>(0, BG)
        .copy_from(&(c_nb * skew(lever_b)));
    let s = fix.sigma_v_ned;
    Some(Measurement {
        dz: predicted - v_meas,
        h,
        r: Matrix3::from_diagonal(&s.component_mul(&s)),
    })
}

/// Non-holonomic constraint: the body-frame velocity of the point `lever_b` (where the
/// vehicle touches the road) has no lateral (y) or vertical (z) component:
/// v_b = C_bn v_n + ω_nb^b × l, with C_bn(est) v̂ ≈ v_b + C_bn δv − C_bn [v_n×] φ.
pub fn non_holonomic(
    nav: &NavState,
    w_ib_b: &Vector3<f64>,
    lever_b: &Vector3<f64>,
    sigma: &Vector2<f64>,
) -> Measurement<2> {
    let c_bn = nav.q_nb.inverse().to_rotation_matrix().into_inner();
    let w_in = earth::omega_ie_n(nav.pos.lat) + earth::omega_en_n(&nav.pos, &nav.v_n);
    let w_nb_b = w_ib_b - c_bn * w_in;
    let v_b = c_bn * nav.v_n + w_nb_b.cross(lever_b);
    let h_v = c_bn;
    let h_att = -c_bn * skew(&nav.v_n);
    let h_bg = skew(lever_b);
    let mut h = SMatrix::<f64, 2, N>::zeros();
    for (row, axis) in [(0, 1), (1, 2)] {
        for k in 0..3 {
            h[(row, VEL + k)] = h_v[(axis, k)];
            h[(row, ATT + k)] = h_att[(axis, k)];
            h[(row, BG + k)] = h_bg[(axis, k)];
        }
    }
    Measurement {
        dz: Vector2::new(v_b.y, v_b.z),
        h,
        r: Matrix2::from_diagonal(&sigma.component_mul(sigma)),
    }
}

/// Rows of the body-frame velocity of the point `lever_b` against the error state:
/// `δv_b = C_bn δv − C_bn [v_n×] φ + [l×] δb_g` (see [`non_holonomic`]), and `v_b`.
pub(crate) fn body_velocity_rows(
    nav: &NavState,
    w_ib_b: &Vector3<f64>,
    lever_b: &Vector3<f64>,
) -> (Vector3<f64>, [Matrix3<f64>; 3]) {
    let c_bn = nav.q_nb.inverse().to_rotation_matrix().into_inner();
    let w_in = earth::omega_ie_n(nav.pos.lat) + earth::omega_en_n(&nav.pos, &nav.v_n);
    let w_nb_b = w_ib_b - c_bn * w_in;
    let v_b = c_bn * nav.v_n + w_nb_b.cross(lever_b);
    (v_b, [c_bn, -c_bn * skew(&nav.v_n), skew(lever_b)])
}

/// Forward (body x) velocity of the wheel point `lever_b` [m/s]: what the DMI sees.
pub fn dmi_forward_speed(nav: &NavState, w_ib_b: &Vector3<f64>, lever_b: &Vector3<f64>) -> f64 {
    body_velocity_rows(nav, w_ib_b, lever_b).0.x
}

/// One DMI span for [`dmi_distance`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DmiIncrement {
    /// INS along-track distance of the wheel point over the span [m].
    pub ins_distance: f64,
    /// `ticks · m_per_tick` over the span [m].
    pub raw_distance: f64,
    /// Scale-factor estimate k̂.
    pub k_hat: f64,
    /// Span [s].
    pub dt: f64,
    /// 1σ of the distance [m].
    pub sigma: f64,
}

/// DMI distance increment over a span `dt` that ends now.
///
/// `ins_distance` is the INS's along-track distance of the wheel point over the span
/// (the forward body velocity integrated by the caller); `raw_distance` is
/// `ticks · m_per_tick`, and the DMI's estimate is `raw · (1 + k̂)`. Errors
/// (estimated − true): the INS side's error is the forward velocity error, which the
/// span (≤ 1 s) is short enough to treat as constant, times `dt`; the DMI side's is
/// `raw · δk`. So δz = ŝ_ins − raw(1 + k̂) = dt · δv_x − raw · δk + v.
pub fn dmi_distance(
    nav: &NavState,
    w_ib_b: &Vector3<f64>,
    lever_b: &Vector3<f64>,
    inc: &DmiIncrement,
) -> Measurement<1> {
    let DmiIncrement {
        ins_distance,
        raw_distance,
        k_hat,
        dt,
        sigma,
    } = *inc;
    let (_, [h_v, h_att, h_bg]) = body_velocity_rows(nav, w_ib_b, lever_b);
    let mut h = SMatrix::<f64, 1, N>::zeros();
    for k in 0..3 {
        h[(0, VEL + k)] = dt * h_v[(0, k)];
        h[(0, ATT + k)] = dt * h_att[(0, k)];
        h[(0, BG + k)] = dt * h_bg[(0, k)];
    }
    h[(0, DMI_SCALE)] = -raw_distance;
    Measurement {
        dz: nalgebra::Vector1::new(ins_distance - raw_distance * (1.0 + k_hat)),
        h,
        r: nalgebra::Matrix1::new(sigma * sigma),
    }
}

/// A relative pose between two camera frames, as `georef vo` writes it: `q_c0_c1`
/// rotates camera-1 coordinates into camera-0 coordinates, `t_c0` is the unit
/// direction of camera 1's centre in camera-0 coordinates (`None`: not measured).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativePose {
    pub t0: f64,
    pub t1: f64,
    pub q_c0_c1: nalgebra::UnitQuaternion<f64>,
    pub t_c0: Option<Vector3<f64>>,
}

/// The camera's mounting and timing: `c_bc` maps camera coordinates (x right, y down,
/// z forward) into body coordinates; `lever_b` is the optical centre in the body frame
/// [m]; a frame stamped `t` was exposed at IMU time `t + time_offset` [s].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraExtrinsics {
    pub c_bc: Matrix3<f64>,
    pub lever_b: Vector3<f64>,
    pub time_offset: f64,
}

/// Noise and use limits of a relative-pose measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisionNoise {
    /// 1σ per axis of the rotation [rad].
    pub rotation_sigma: f64,
    /// 1σ per axis of the translation direction [rad].
    pub direction_sigma: f64,
    /// Shortest camera travel for a direction update [m].
    pub min_baseline: f64,
}

/// The nominal geometry of two frame exposures. Each epoch's pose (the clone, or the
/// current state) is carried across the time offset τ to first order:
/// `C_k' = C_k Exp(ω_k τ)`, `r_k' = r_k + v_k τ` (τ is milliseconds). `c0`, `c1` are
/// `C_nb` at the two exposures, `c_c0n` maps navigation into camera-0 coordinates,
/// `d_n` is the camera-centre displacement from frame 0 to frame 1 (NED at frame 0)
/// [m], `v_c0`, `v_c1` the camera-centre velocities (NED) [m/s].
struct FrameGeometry {
    c0: Matrix3<f64>,
    c1: Matrix3<f64>,
    c_c0n: Matrix3<f64>,
    d_n: Vector3<f64>,
    v_c0: Vector3<f64>,
    v_c1: Vector3<f64>,
    w0: Vector3<f64>,
    w1: Vector3<f64>,
}

impl FrameGeometry {
    fn new(clone: &PoseClone, now: &PoseClone, cam: &CameraExtrinsics) -> Self {
        let tau = cam.time_offset;
        let shifted = |p: &PoseClone| {
            p.q_nb.to_rotation_matrix().into_inner()
                * nalgebra::Rotation3::new(p.w_ib_b * tau).into_inner()
        };
        let (c0, c1) = (shifted(clone), shifted(now));
        let l = cam.lever_b;
        Self {
            c0,
            c1,
            c_c0n: cam.c_bc.transpose() * c0.transpose(),
            d_n: now.pos.ned_from(&clone.pos) + (now.v_n - clone.v_n) * tau + c1 * l - c0 * l,
            v_c0: clone.v_n + c0 * clone.w_ib_b.cross(&l),
            v_c1: now.v_n + c1 * now.w_ib_b.cross(&l),
            w0: clone.w_ib_b,
            w1: now.w_ib_b,
        }
    }

    /// `R_c0_c1`: camera-1 coordinates into camera-0 coordinates.
    fn r_c0_c1(&self, cam: &CameraExtrinsics) -> Matrix3<f64> {
        self.c_c0n * self.c1 * cam.c_bc
    }

    /// `C_b0b1`: body-1 coordinates into body-0 coordinates.
    fn c_b0b1(&self) -> Matrix3<f64> {
        self.c0.transpose() * self.c1
    }
}

/// The predicted relative pose between the clone (frame 0) and the current epoch
/// (frame 1): `(R_c0_c1, d_c0)` with `d_c0` the camera-centre displacement in camera-0
/// coordinates [m].
pub fn predicted_relative_pose(
    clone: &PoseClone,
    now: &PoseClone,
    cam: &CameraExtrinsics,
) -> (Matrix3<f64>, Vector3<f64>) {
    let g = FrameGeometry::new(clone, now, cam);
    (g.r_c0_c1(cam), g.c_c0n * g.d_n)
}

/// Relative-pose update on SO(3) × S² against the clone and the current state.
///
/// Rotation (δz₁..₃): with `C(est) = Exp(−φ) C(true)` for both epochs,
/// `R̂_c0c1 = Exp(C_c0n (φ₀ − φ₁)) R_c0c1`, so `Log(R̂ R̃ᵀ) = C_c0n (φ₀ − φ₁) + v`
/// (camera-0 axes; `C_c0n = C_cbᵀ… = C_bcᵀ C_nb0ᵀ`).
///
/// Direction (δz₄..₅, only with `t_c0` and a baseline ≥ `min_baseline`): the camera
/// displacement `d_n = r₁ + C₁l − r₀ − C₀l` has the error
/// `δd = δr₁ + [(C₁l)×]φ₁ − δr₀ − [(C₀l)×]φ₀`, and `d_c0 = C_c0n d_n` picks up
/// `−C_c0n [d_n×] φ₀`; the unit vector `u = d_c0/|d_c0|` changes by
/// `(I − uuᵀ) δd_c0 / |d_c0|`. The residual is `Bᵀ u` with `B` an orthonormal basis of
/// the plane perpendicular to the measured direction: two angles [rad], zero when the
/// directions agree, and no scale is needed.
///
/// Camera–IMU states (with `estimate_camera`; see [`super::layout`] for their
/// conventions), with `C_b0b1 = C₀ᵀC₁`, `d_b0 = C₀ᵀ d_n`, `C_cb = C_bcᵀ`:
/// * mount ψ: `R̂ = C_cb Exp(ψ) C_b0b1 Exp(−ψ) C_bc = Exp(C_cb (I − C_b0b1) ψ) R` and
///   `d̂_c0 = C_cb Exp(ψ) d_b0 = d_c0 − C_cb [d_b0×] ψ`;
/// * lever δl: `δd_n = (C₁ − C₀) δl`;
/// * time offset: `∂R/∂τ = [C_cb (C_b0b1 ω₁ − ω₀)]× R` (each attitude carried by its own
///   rate) and `∂d_c0/∂τ = C_cb (d_b0 × ω₀) + C_c0n (v_c1 − v_c0)`. The residual
///   compares the prediction at τ̂ with the measurement at the true τ, so these are the
///   columns of `δτ = τ̂ − τ`.
///
/// Returns the 5-row measurement (or `None` when only the rotation applies; then use
/// [`vision_rotation`]).
pub fn vision_relative_pose(
    clone: &PoseClone,
    now: &PoseClone,
    cam: &CameraExtrinsics,
    rel: &RelativePose,
    noise: &VisionNoise,
    estimate_camera: bool,
) -> Option<Measurement<5>> {
    let t_meas = rel.t_c0.filter(|t| t.norm() > 0.5)?.normalize();
    let g = FrameGeometry::new(clone, now, cam);
    let d_c0 = g.c_c0n * g.d_n;
    let dist = d_c0.norm();
    if !dist.is_finite() || dist < noise.min_baseline.max(1e-6) {
        return None;
    }
    let rot = rotation_rows(&g, cam, rel, noise.rotation_sigma, estimate_camera);
    let u = d_c0 / dist;
    // Basis of the tangent plane at the measured direction.
    let seed = if t_meas.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let b1 = t_meas.cross(&seed).normalize();
    let b2 = t_meas.cross(&b1);
    let unit = (Matrix3::identity() - u * u.transpose()) / dist;
    let j = unit * g.c_c0n;
    let l0 = g.c0 * cam.lever_b;
    let l1 = g.c1 * cam.lever_b;
    let mut h = SMatrix::<f64, 5, N>::zeros();
    h.fixed_rows_mut::<3>(0).copy_from(&rot.h);
    // Direction rows: the tangent-plane components of `∂u/∂x` = unit · (∂d_c0/∂x).
    let mut put = |col: usize, du: Vector3<f64>| {
        h[(3, col)] = b1.dot(&du);
        h[(4, col)] = b2.dot(&du);
    };
    let mut put3 = |off: usize, blk: Matrix3<f64>| {
        for c in 0..3 {
            put(off + c, blk.column(c).into_owned());
        }
    };
    put3(POS, j);
    put3(VEL, j * cam.time_offset);
    put3(ATT, j * skew(&l1));
    put3(CLONE_POS, -j);
    put3(CLONE_ATT, -j * (skew(&l0) + skew(&g.d_n)));
    if estimate_camera {
        let c_cb = cam.c_bc.transpose();
        let d_b0 = g.c0.transpose() * g.d_n;
        put3(CAM_ATT, -unit * c_cb * skew(&d_b0));
        put3(CAM_LEVER, j * (g.c1 - g.c0));
        put(
            CAM_DT,
            unit * (c_cb * d_b0.cross(&g.w0) + g.c_c0n * (g.v_c1 - g.v_c0)),
        );
    }
    let mut dz = nalgebra::SVector::<f64, 5>::zeros();
    dz.fixed_rows_mut::<3>(0).copy_from(&rot.dz);
    dz[3] = b1.dot(&u);
    dz[4] = b2.dot(&u);
    let mut r = nalgebra::SMatrix::<f64, 5, 5>::zeros();
    r.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot.r);
    r[(3, 3)] = noise.direction_sigma.powi(2);
    r[(4, 4)] = noise.direction_sigma.powi(2);
    Some(Measurement { dz, h, r })
}

/// `Log(R)` as a rotation vector, through the quaternion (Shepperd's method): the
/// axis–angle of `Rotation3` takes `acos` of the trace and gives NaN when round-off
/// puts a near-identity trace above 3 (found by proptest: an exact measurement).
fn rotation_log(r: &Matrix3<f64>) -> Vector3<f64> {
    nalgebra::UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(*r))
        .scaled_axis()
}

/// The rotation part of [`vision_relative_pose`] alone (no translation measured, or
/// too short a baseline).
pub fn vision_rotation(
    clone: &PoseClone,
    now: &PoseClone,
    cam: &CameraExtrinsics,
    rel: &RelativePose,
    rot_sigma: f64,
    estimate_camera: bool,
) -> Measurement<3> {
    rotation_rows(
        &FrameGeometry::new(clone, now, cam),
        cam,
        rel,
        rot_sigma,
        estimate_camera,
    )
}

fn rotation_rows(
    g: &FrameGeometry,
    cam: &CameraExtrinsics,
    rel: &RelativePose,
    rot_sigma: f64,
    estimate_camera: bool,
) -> Measurement<3> {
    let r_meas = rel.q_c0_c1.to_rotation_matrix().into_inner();
    let dz = rotation_log(&(g.r_c0_c1(cam) * r_meas.transpose()));
    let mut h = SMatrix::<f64, 3, N>::zeros();
    h.fixed_view_mut::<3, 3>(0, ATT).copy_from(&(-g.c_c0n));
    h.fixed_view_mut::<3, 3>(0, CLONE_ATT).copy_from(&g.c_c0n);
    if estimate_camera {
        let c_cb = cam.c_bc.transpose();
        let c_b0b1 = g.c_b0b1();
        h.fixed_view_mut::<3, 3>(0, CAM_ATT)
            .copy_from(&(c_cb * (Matrix3::identity() - c_b0b1)));
        h.fixed_view_mut::<3, 1>(0, CAM_DT)
            .copy_from(&(c_cb * (c_b0b1 * g.w1 - g.w0)));
    }
    Measurement {
        dz,
        h,
        r: Matrix3::identity() * (rot_sigma * rot_sigma),
    }
}

/// The seed's vision measurement (Randeniya 2007, Eqs. 6-17 … 6-20), for comparison
/// with [`vision_relative_pose`]. Both directions are expressed in the navigation
/// frame (the seed uses the e-frame; the residual is the same vector rotated): the
/// vision one `U_vis = C_nb(t1) C_bc t_c0` with the *current* attitude, as Eq. 6-17
/// writes it, and the INS one `U_IMU` from the nominal displacement since the last
/// frame; the residual `dT = |P_IMU| (U_IMU − U_vis)` [m] is applied as a position
/// error of the current state (H = I on `POS`, as the seed's filter treats it).
/// The orientation residual compares the current attitude with the previous one
/// rotated by the vision rotation, `Log(Ĉ_nb1 (C_nb0 C_bc R̃ C_bcᵀ)ᵀ) = −φ₁`, taking
/// the previous attitude as exact. Neither the clone's covariance nor its
/// correlations are used.
pub fn vision_seed(
    clone: &PoseClone,
    now: &PoseClone,
    cam: &CameraExtrinsics,
    rel: &RelativePose,
    noise: &VisionNoise,
) -> Option<Measurement<6>> {
    let t_c0 = rel.t_c0.filter(|t| t.norm() > 0.5)?.normalize();
    let FrameGeometry {
        c0, c1, d_n: p_imu, ..
    } = FrameGeometry::new(clone, now, cam);
    let dist = p_imu.norm();
    if !dist.is_finite() || dist < noise.min_baseline.max(1e-6) {
        return None;
    }
    let u_vis = c1 * cam.c_bc * t_c0;
    let d_t = dist * (p_imu / dist - u_vis);
    let r_meas = rel.q_c0_c1.to_rotation_matrix().into_inner();
    let c_nb1_vis = c0 * cam.c_bc * r_meas * cam.c_bc.transpose();
    let rot = rotation_log(&(c1 * c_nb1_vis.transpose()));
    let mut h = SMatrix::<f64, 6, N>::zeros();
    h.fixed_view_mut::<3, 3>(0, POS)
        .copy_from(&Matrix3::identity());
    h.fixed_view_mut::<3, 3>(3, ATT)
        .copy_from(&(-Matrix3::identity()));
    let mut dz = nalgebra::SVector::<f64, 6>::zeros();
    dz.fixed_rows_mut::<3>(0).copy_from(&d_t);
    dz.fixed_rows_mut::<3>(3).copy_from(&rot);
    let mut r = SMatrix::<f64, 6, 6>::zeros();
    let s_pos = dist * noise.direction_sigma;
    for k in 0..3 {
        r[(k, k)] = s_pos * s_pos;
        r[(3 + k, 3 + k)] = noise.rotation_sigma.powi(2);
    }
    Some(Measurement { dz, h, r })
}

/// Zero-velocity update: the IMU is at rest, v_n = 0.
pub fn zero_velocity(nav: &NavState, sigma: f64) -> Measurement<3> {
    let mut h = SMatrix::<f64, 3, N>::zeros();
    h.fixed_view_mut::<3, 3>(0, VEL)
        .copy_from(&Matrix3::identity());
    Measurement {
        dz: nav.v_n,
        h,
        r: Matrix3::identity() * (sigma * sigma),
    }
}

/// χ² gate for an M-dimensional innovation at probability `p`.
pub fn chi2_gate(dof: usize, p: f64) -> f64 {
    use statrs::distribution::{ChiSquared, ContinuousCDF};
    ChiSquared::new(dof as f64)
        .map(|d| d.inverse_cdf(p))
        .unwrap_or(f64::INFINITY)
}
