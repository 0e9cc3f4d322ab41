//! Measurement models: each turns the nominal state and an observation into a
//! linearised [`Measurement`] (δz = predicted − measured = H δx + v). They read the
//! state; only [`super::NavFilter::apply`] changes it.

use super::PoseClone;
use super::covariance::{Jacobian, Measurement};
use super::layout::Block;
use crate::attitude::skew;
use crate::earth;
use crate::ins::NavState;
use crate::measurement::GnssFix;
use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector2, Vector3};

/// The receiver's time-correlated error as the filter models it (`GnssBias`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssCorrelatedError {
    /// Share c of the reported variance that is correlated, in (0, 1).
    pub fraction: f64,
    /// Estimate ĝ of the normalised error (NED, units of `√c · σ_fix`).
    pub g_hat: Vector3<f64>,
}

/// The GNSS antenna as the filter holds it: the lever arm from the IMU in the body
/// frame [m] and the latency of the fixes' time tags [s] (a fix tagged `t` is the
/// antenna position at `t − latency`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Antenna {
    pub lever_b: Vector3<f64>,
    pub latency: f64,
}

impl Antenna {
    /// A lever arm with no latency.
    pub fn at(lever_b: Vector3<f64>) -> Self {
        Self {
            lever_b,
            latency: 0.0,
        }
    }
}

/// ω_in^n, the navigation frame's rate (Earth rate plus transport rate).
fn omega_in_n(nav: &NavState) -> Vector3<f64> {
    earth::omega_ie_n(nav.pos.lat) + earth::omega_en_n(&nav.pos, &nav.v_n)
}

/// Velocity of the antenna (NED), `v_ant = v + C_nb(ω_ib×l) − ω_in×(C_nb l)`, and its
/// rows against the attitude, gyro-bias and lever-arm errors:
/// `δv_ant = δv + ([(C_nb(ω×l))×] − [ω_in×][(C_nb l)×]) φ + C_nb[l×] δb_g
/// + (C_nb[ω×] − [ω_in×]C_nb) δl` (the velocity's own row is the identity).
fn antenna_velocity(
    nav: &NavState,
    w_ib_b: &Vector3<f64>,
    lever_b: &Vector3<f64>,
) -> (Vector3<f64>, [Matrix3<f64>; 3]) {
    let c_nb = nav.q_nb.to_rotation_matrix().into_inner();
    let w_in = omega_in_n(nav);
    let rot_term = c_nb * w_ib_b.cross(lever_b);
    let lever_n = c_nb * lever_b;
    (
        nav.v_n + rot_term - w_in.cross(&lever_n),
        [
            skew(&rot_term) - skew(&w_in) * skew(&lever_n),
            // ω̂ = ω − δb_g, so C(ω̂×l) = C(ω×l) + C[l×]δb_g.
            c_nb * skew(lever_b),
            c_nb * skew(w_ib_b) - skew(&w_in) * c_nb,
        ],
    )
}

/// GNSS antenna position. The antenna sits at `lever_b` (body frame) from the IMU:
/// r_ant = r + C_nb·l, so δr_ant = δr + [(C_nb l)×] φ + C_nb δl. A fix tagged `t` is
/// the antenna at `t − τ`, predicted as `r_ant − v_ant τ̂`: δz gains `−v_ant δτ` and
/// `−τ̂ δv_ant` (see [`antenna_velocity`]).
///
/// With `correlated` (c > 0) the fix is modelled as `z = r_ant + b + v` per NED axis,
/// `b = √c·σ∘g` the receiver's correlated error and `v ~ N(0, (1 − c)σ²)` white, σ the
/// 1σ the fix reports (floored). The predicted measurement adds `b̂ = √c·σ∘ĝ`, and
/// `δz` gains `√c·σ∘δg` (H on `GnssBias` is `diag(√c·σ)`). With g at its stationary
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
    w_ib_b: &Vector3<f64>,
    antenna: &Antenna,
    fix: &GnssFix,
    floor: &Vector3<f64>,
    correlated: Option<&GnssCorrelatedError>,
) -> Measurement<3> {
    let c_nb = nav.q_nb.to_rotation_matrix().into_inner();
    let lever_n = c_nb * antenna.lever_b;
    let tau = antenna.latency;
    let (v_ant, [dv_att, dv_bg, dv_lever]) = antenna_velocity(nav, w_ib_b, &antenna.lever_b);
    let predicted = nav.pos.offset_ned(&(lever_n - v_ant * tau));
    let mut h = Jacobian::zeros();
    h.set(Block::Pos, &Matrix3::identity());
    h.set(Block::Vel, &(-Matrix3::identity() * tau));
    h.set(Block::Att, &(skew(&lever_n) - dv_att * tau));
    h.set(Block::GyroBias, &(-dv_bg * tau));
    h.set(Block::GnssLever, &(c_nb - dv_lever * tau));
    h.set_column(Block::GnssLatency, &(-v_ant));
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
    h.set(Block::GnssBias, &Matrix3::from_diagonal(&k));
    Measurement {
        dz: predicted.ned_from(&fix.pos) + k.component_mul(&gm.g_hat),
        h,
        r: Matrix3::from_diagonal(&(var * (1.0 - gm.fraction))),
    }
}

/// GNSS antenna velocity (NED), `v_ant` of [`antenna_velocity`]. A velocity tagged
/// `t` is the one at `t − τ`, predicted as `v_ant − a τ̂` with the acceleration
/// `a = C_nb f_b + g − (2ω_ie + ω_en)×v` (the Coriolis part's velocity error and the
/// lever arm's acceleration are below 1e-4 of the rest and neglected). Returns `None`
/// when the fix carries no velocity.
pub fn gnss_velocity(
    nav: &NavState,
    w_ib_b: &Vector3<f64>,
    f_b: &Vector3<f64>,
    antenna: &Antenna,
    fix: &GnssFix,
) -> Option<Measurement<3>> {
    let v_meas = fix.v_n?;
    let c_nb = nav.q_nb.to_rotation_matrix().into_inner();
    let tau = antenna.latency;
    let (v_ant, [dv_att, dv_bg, dv_lever]) = antenna_velocity(nav, w_ib_b, &antenna.lever_b);
    let w_ie = earth::omega_ie_n(nav.pos.lat);
    let w_in = omega_in_n(nav);
    let f_n = c_nb * f_b;
    let a_n = f_n + earth::gravity_n(&nav.pos) - (w_ie + w_in).cross(&nav.v_n);
    let predicted = v_ant - a_n * tau;
    let mut h = Jacobian::zeros();
    h.set(Block::Vel, &Matrix3::identity());
    // The latency term's own errors: Ĉ f̂ = C f + [f_n×] φ − C δb_a.
    h.set(Block::Att, &(dv_att - skew(&f_n) * tau));
    h.set(Block::GyroBias, &dv_bg);
    h.set(Block::AccelBias, &(c_nb * tau));
    // Gravity's height gradient in `a` (δr_D = −δh).
    let mut dg = Matrix3::zeros();
    dg[(2, 2)] = tau * earth::normal_gravity_dh(nav.pos.lat, nav.pos.h);
    h.set(Block::Pos, &dg);
    h.set(Block::GnssLever, &dv_lever);
    h.set_column(Block::GnssLatency, &(-a_n));
    let s = fix.sigma_v_ned;
    Some(Measurement {
        dz: predicted - v_meas,
        h,
        r: Matrix3::from_diagonal(&s.component_mul(&s)),
    })
}

/// The velocity of the point `lever_b` (body frame, from the IMU) in vehicle axes,
/// `v_v = C_vb (C_bn v_n + ω_nb^b × l)`, and its rows against the error state:
/// `δv_v = C_vb (C_bn δv − C_bn [v_n×] φ + [l×] δb_g + [ω_nb^b×] δl) + [v_v×] ψ`,
/// ψ the mounting error (`C_vb(est) = (I − [ψ×]) C_vb`, so `v̂_v = v_v + [v_v×]ψ`).
/// The Earth-rate part of ω_nb^b's attitude sensitivity (|ω_in| l ≈ 1e-4 m/s) is
/// neglected.
pub(crate) fn vehicle_velocity_rows(
    nav: &NavState,
    w_ib_b: &Vector3<f64>,
    c_vb: &Matrix3<f64>,
    lever_b: &Vector3<f64>,
) -> (Vector3<f64>, VehicleVelocityRows) {
    let c_bn = nav.q_nb.inverse().to_rotation_matrix().into_inner();
    let w_nb_b = w_ib_b - c_bn * omega_in_n(nav);
    let v_v = c_vb * (c_bn * nav.v_n + w_nb_b.cross(lever_b));
    let c_vn = c_vb * c_bn;
    (
        v_v,
        VehicleVelocityRows {
            vel: c_vn,
            att: -c_vn * skew(&nav.v_n),
            gyro_bias: c_vb * skew(lever_b),
            lever: c_vb * skew(&w_nb_b),
            mount: skew(&v_v),
        },
    )
}

/// ∂v_v/∂(error state) by block (see [`vehicle_velocity_rows`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct VehicleVelocityRows {
    pub vel: Matrix3<f64>,
    pub att: Matrix3<f64>,
    pub gyro_bias: Matrix3<f64>,
    pub lever: Matrix3<f64>,
    pub mount: Matrix3<f64>,
}

impl VehicleVelocityRows {
    /// Writes `scale ·` row `axis` of every block into row `row` of `h`, the lever arm
    /// under `lever_block`.
    fn put<const M: usize>(
        &self,
        h: &mut Jacobian<M>,
        row: usize,
        axis: usize,
        scale: f64,
        lever_block: Block,
    ) {
        for (b, m) in [
            (Block::Vel, &self.vel),
            (Block::Att, &self.att),
            (Block::GyroBias, &self.gyro_bias),
            (lever_block, &self.lever),
            (Block::Mount, &self.mount),
        ] {
            let dst = h.block_mut(b);
            for k in 0..3 {
                dst[(row, k)] = scale * m[(axis, k)];
            }
        }
    }

    /// The forward rows alone (the DMI's), as a 1-row Jacobian scaled by `scale`.
    pub fn forward(&self, scale: f64, lever_block: Block) -> Jacobian<1> {
        let mut h = Jacobian::zeros();
        self.put(&mut h, 0, 0, scale, lever_block);
        h
    }
}

/// Non-holonomic constraint: in the vehicle frame, the velocity of the point
/// `lever_b` (the rear-axle centre on the road, from the IMU, body frame) has no
/// lateral (y) or vertical (z) component (see [`vehicle_velocity_rows`]; `c_vb` maps
/// IMU body axes into the vehicle's).
pub fn non_holonomic(
    nav: &NavState,
    w_ib_b: &Vector3<f64>,
    c_vb: &Matrix3<f64>,
    lever_b: &Vector3<f64>,
    sigma: &Vector2<f64>,
) -> Measurement<2> {
    let (v_v, rows) = vehicle_velocity_rows(nav, w_ib_b, c_vb, lever_b);
    let mut h = Jacobian::zeros();
    rows.put(&mut h, 0, 1, 1.0, Block::NhcLever);
    rows.put(&mut h, 1, 2, 1.0, Block::NhcLever);
    Measurement {
        dz: Vector2::new(v_v.y, v_v.z),
        h,
        r: Matrix2::from_diagonal(&sigma.component_mul(sigma)),
    }
}

/// Forward (vehicle x) velocity of the wheel point `lever_b` [m/s]: what the DMI sees.
pub fn dmi_forward_speed(
    nav: &NavState,
    w_ib_b: &Vector3<f64>,
    c_vb: &Matrix3<f64>,
    lever_b: &Vector3<f64>,
) -> f64 {
    vehicle_velocity_rows(nav, w_ib_b, c_vb, lever_b).0.x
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
    /// Forward speed of the wheel point at the span's end minus at its start [m/s].
    pub speed_change: f64,
    /// Latency estimate τ̂ [s].
    pub latency: f64,
    /// 1σ of the distance [m].
    pub sigma: f64,
}

/// DMI distance increment over a span `dt` that ends now.
///
/// `ins_distance` is the INS's along-track (vehicle x) distance of the wheel point over
/// the span (the forward velocity integrated by the caller); `raw_distance` is
/// `ticks · m_per_tick`, and the DMI's estimate is `raw · (1 + k̂)`. The readings
/// count the ticks up to `τ` before their stamps, so the wheel travelled
/// `ins − τ·Δs` over the counted span (Δs the speed change). Errors (estimated −
/// true): the INS side's error is the forward velocity error, which the span (≤ 1 s)
/// is short enough to treat as constant, times `dt`; the latency's is `−Δs·δτ`; the
/// DMI side's is `raw · δk`. So δz = ŝ_ins − τ̂Δs − raw(1 + k̂) = dt·δv_x − Δs·δτ −
/// raw·δk + v.
pub fn dmi_distance(
    nav: &NavState,
    w_ib_b: &Vector3<f64>,
    c_vb: &Matrix3<f64>,
    lever_b: &Vector3<f64>,
    inc: &DmiIncrement,
) -> Measurement<1> {
    let DmiIncrement {
        ins_distance,
        raw_distance,
        k_hat,
        dt,
        speed_change,
        latency,
        sigma,
    } = *inc;
    let (_, rows) = vehicle_velocity_rows(nav, w_ib_b, c_vb, lever_b);
    let mut h = rows.forward(dt, Block::DmiLever);
    h.set_column(Block::DmiScale, &SVector::<f64, 1>::new(-raw_distance));
    h.set_column(Block::DmiLatency, &SVector::<f64, 1>::new(-speed_change));
    Measurement {
        dz: nalgebra::Vector1::new(
            ins_distance - latency * speed_change - raw_distance * (1.0 + k_hat),
        ),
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
    let mut h = Jacobian::<5>::zeros();
    for (b, m) in rot.h.entries() {
        h.block_mut(*b).fixed_rows_mut::<3>(0).copy_from(m);
    }
    // Direction rows: the tangent-plane components of `∂u/∂x` = unit · (∂d_c0/∂x).
    let tangent = |du: &Matrix3<f64>| {
        let mut out = SMatrix::<f64, 2, 3>::zeros();
        for c in 0..3 {
            let col = du.column(c);
            out[(0, c)] = b1.dot(&col);
            out[(1, c)] = b2.dot(&col);
        }
        out
    };
    let mut put = |b: Block, du: Matrix3<f64>| {
        h.block_mut(b)
            .fixed_rows_mut::<2>(3)
            .copy_from(&tangent(&du));
    };
    put(Block::Pos, j);
    put(Block::Vel, j * cam.time_offset);
    put(Block::Att, j * skew(&l1));
    put(Block::ClonePos, -j);
    put(Block::CloneAtt, -j * (skew(&l0) + skew(&g.d_n)));
    if estimate_camera {
        let c_cb = cam.c_bc.transpose();
        let d_b0 = g.c0.transpose() * g.d_n;
        put(Block::CamAtt, -unit * c_cb * skew(&d_b0));
        put(Block::CamLever, j * (g.c1 - g.c0));
        let dt_col = unit * (c_cb * d_b0.cross(&g.w0) + g.c_c0n * (g.v_c1 - g.v_c0));
        let mut m = Matrix3::zeros();
        m.column_mut(0).copy_from(&dt_col);
        put(Block::CamDt, m);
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
    let mut h = Jacobian::zeros();
    h.set(Block::Att, &(-g.c_c0n));
    h.set(Block::CloneAtt, &g.c_c0n);
    if estimate_camera {
        let c_cb = cam.c_bc.transpose();
        let c_b0b1 = g.c_b0b1();
        h.set(Block::CamAtt, &(c_cb * (Matrix3::identity() - c_b0b1)));
        h.set_column(Block::CamDt, &(c_cb * (c_b0b1 * g.w1 - g.w0)));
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
    let mut h = Jacobian::<6>::zeros();
    h.block_mut(Block::Pos)
        .fixed_rows_mut::<3>(0)
        .copy_from(&Matrix3::identity());
    h.block_mut(Block::Att)
        .fixed_rows_mut::<3>(3)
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
    let mut h = Jacobian::zeros();
    h.set(Block::Vel, &Matrix3::identity());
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
