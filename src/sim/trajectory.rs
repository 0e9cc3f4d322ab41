//! Truth trajectory and exact (error-free) IMU increments for a [`Route`].
//!
//! The motion comes from the analytic [`Profile`]; this module adds the position
//! (integrated with RK4 from the analytic NED velocity) and the increments a perfect
//! strapdown IMU would output:
//!
//! * ω_ib^b = ω_nb^b + C_bn (ω_ie^n + ω_en^n), the body rate relative to inertial
//!   space, resolved in the (instantaneous) body frame;
//! * f^b = C_bn (v̇_n − g^n + (2ω_ie^n + ω_en^n) × v_n), the specific force in the
//!   instantaneous body frame (g^n is WGS-84 normal gravity, [`earth::gravity_n`]);
//! * Δθ_k = ∫ω_ib^b dt and Δv_k = ∫f^b dt over (t_k, t_k+1], by 4-node
//!   Gauss–Legendre quadrature on every analytic piece of the interval (the interval
//!   is split at segment, spiral and arc joints so the quadrature never straddles a
//!   jump in a higher derivative). These are plain integrals of body-frame
//!   quantities — exactly what a real IMU's integrating outputs deliver, including
//!   coning and sculling content.
//!
//! With a [`Mount`] (the scenario's `[installation]`), the profile is the motion of
//! the vehicle reference point R (frame `v`, see [`super::installation`]) and the IMU
//! sits at the lever arm l_v from R with its axes turned by `C_vb`. R is a point of the
//! rigid vehicle, so in inertial space r_imu = r_R + C_iv l_v and, differentiating
//! twice (l_v constant in `v`; ω̇_iv^v is the same in `v` and `i` since ω × ω = 0),
//!
//! * ω_ib^b = C_bv ω_iv^v,
//! * f^b = C_bv (f_R^v + ω̇_iv^v × l_v + ω_iv^v × (ω_iv^v × l_v)) − C_bn ΔG^n,
//!
//! where f_R^v is the specific force at R (the expression above with `b` = `v`), ΔG
//! the change of gravitation over the lever arm (normal gravity's,
//! [`gravity_change_n`], ~3e-6 m/s² for a metre, to first order, plus the
//! centrifugal part's Ω×(Ω×d), ~1e-8 m/s²), and ω̇_iv^v a central difference (±0.1 ms) of ω_iv^v
//! on the quadrature node's own analytic piece, so it never straddles a knot. The
//! truth is then the IMU's pose ([`Mount::imu_state`]); R's is kept beside it.

use super::error::SimError;
use super::installation::{Mount, gravity_change_n};
use super::profile::{Kinematics, Profile, SegmentSpan};
use super::road::RoadSpec;
use super::route::Route;
use crate::earth::{self, Geodetic, Radii};
use crate::ins::{ImuSample, NavState};
use nalgebra::{UnitQuaternion, Vector3};

/// 4-node Gauss–Legendre abscissae on [−1, 1] and their weights.
const GL_X: [f64; 4] = [
    -0.861_136_311_594_052_6,
    -0.339_981_043_584_856_3,
    0.339_981_043_584_856_3,
    0.861_136_311_594_052_6,
];
const GL_W: [f64; 4] = [
    0.347_854_845_137_453_9,
    0.652_145_154_862_546_1,
    0.652_145_154_862_546_1,
    0.347_854_845_137_453_9,
];

/// A simulated drive: truth at every IMU epoch and the perfect IMU output.
#[derive(Debug, Clone)]
pub struct Trajectory {
    /// Truth at every IMU epoch t_k = t0 + k·dt, k = 0..=n, including the initial
    /// epoch. Position of the IMU, velocity w.r.t. the Earth in NED, `q_nb`
    /// body → NED.
    pub truth: Vec<NavState>,
    /// Perfect increments; `imu[k]` covers (truth[k].t, truth[k+1].t], so
    /// `imu[k].t == truth[k+1].t`, `imu[k].dt == 1/imu_rate_hz`, and
    /// `imu.len() == truth.len() − 1`.
    pub imu: Vec<ImuSample>,
    /// Along-track distance driven since the start at each truth epoch [m].
    pub distance_m: Vec<f64>,
    /// Where each route segment lies, in GPS seconds of week (see
    /// [`Trajectory::locate`] and [`outage_windows_for`](super::outage_windows_for)).
    pub segment_spans: Vec<SegmentSpan>,
    /// Time of the first truth epoch [s of week].
    pub t0_sow: f64,
    /// IMU output rate [Hz].
    pub imu_rate_hz: f64,
    /// The analytic motion, for queries between epochs.
    pub profile: Profile,
    /// The IMU's mounting when it sits off the vehicle reference point; `None`: the
    /// IMU is the reference point, square to the vehicle.
    pub mount: Option<Mount>,
    /// With a mount: the truth of the vehicle reference point R at every epoch
    /// (position, velocity, `q_nb` = `q_nv` vehicle → NED), which the road-bound
    /// sensors follow; see [`Trajectory::vehicle_truth`].
    pub vehicle: Option<Vec<NavState>>,
    /// With a mount: ∫ω_ev^v dt from the start to each epoch, the vehicle's rotation
    /// relative to the Earth integrated in vehicle axes [rad] (a point p_v of the
    /// vehicle has travelled s_R + (∫ω_ev^v dt × p_v)_x along v_x: the DMI wheel).
    /// Empty without a mount.
    pub turn_v: Vec<Vector3<f64>>,
}

impl Trajectory {
    /// The first segment span satisfying `pred` (e.g. the first right curve).
    pub fn locate(&self, pred: impl Fn(&SegmentSpan) -> bool) -> Option<&SegmentSpan> {
        self.segment_spans.iter().find(|s| pred(s))
    }

    /// Analytic kinematics (attitude, rates, velocity, acceleration) at time `t_sow`
    /// [s of week]. Position is not part of it; use `truth`.
    pub fn kinematics_at(&self, t_sow: f64) -> Kinematics {
        self.profile.at(t_sow - self.t0_sow)
    }

    /// Index of the truth epoch closest to `t_sow`, if within the trajectory.
    pub fn epoch_index(&self, t_sow: f64) -> Option<usize> {
        let k = ((t_sow - self.t0_sow) * self.imu_rate_hz).round();
        (k >= 0.0 && (k as usize) < self.truth.len()).then_some(k as usize)
    }

    /// Time of the last truth epoch [s of week].
    pub fn t_end_sow(&self) -> f64 {
        self.truth.last().map_or(self.t0_sow, |s| s.t)
    }

    /// Truth of the vehicle reference point at every epoch (`q_nb` = `q_nv`): the
    /// route's path, with the road below it. Without a mount, the IMU's truth.
    pub fn vehicle_truth(&self) -> &[NavState] {
        self.vehicle.as_deref().unwrap_or(&self.truth)
    }

    /// Depth of the road surface below the vehicle track along vehicle z [m]: 0 with
    /// a mount (the reference point is on the road), else `unmounted_imu_height_m`,
    /// the IMU's height above the road the scenario states.
    pub fn road_depth_m(&self, unmounted_imu_height_m: f64) -> f64 {
        if self.mount.is_some() {
            0.0
        } else {
            unmounted_imu_height_m
        }
    }

    /// Distance a point `p_v` of the vehicle (from R, vehicle axes) has rolled along
    /// v_x by `t_sow` [m]: s_R + (∫ω_ev^v dt × p_v)_x, the integral linear between
    /// epochs. Without a mount, the along-track distance.
    pub fn point_distance_m(&self, p_v: &Vector3<f64>, t_sow: f64) -> f64 {
        let s = self.kinematics_at(t_sow).distance_m;
        if self.turn_v.len() < 2 {
            return s;
        }
        let x =
            ((t_sow - self.t0_sow) * self.imu_rate_hz).clamp(0.0, (self.turn_v.len() - 1) as f64);
        let k = (x.floor() as usize).min(self.turn_v.len() - 2);
        let f = x - k as f64;
        let turn = self.turn_v[k] * (1.0 - f) + self.turn_v[k + 1] * f;
        s + turn.cross(p_v).x
    }

    /// Cuts the trajectory after `n` truth epochs (and `n − 1` increments).
    pub fn truncate(&mut self, n: usize) {
        let n = n.min(self.truth.len());
        self.truth.truncate(n);
        self.distance_m.truncate(n);
        self.imu.truncate(n.saturating_sub(1));
        if let Some(v) = self.vehicle.as_mut() {
            v.truncate(n);
        }
        self.turn_v.truncate(n);
    }
}

/// Rate of the geodetic coordinates: (lat', lon', h') = (v_N/(M+h), v_E/((N+h)cos lat), −v_D).
fn geodetic_rate(p: &[f64; 3], v_n: &Vector3<f64>) -> [f64; 3] {
    let r = Radii::at(p[0]);
    [
        v_n.x / (r.meridian + p[2]),
        v_n.y / ((r.prime_vertical + p[2]) * p[0].cos()),
        -v_n.z,
    ]
}

fn axpy(p: &[f64; 3], a: f64, d: &[f64; 3]) -> [f64; 3] {
    [p[0] + a * d[0], p[1] + a * d[1], p[2] + a * d[2]]
}

/// Generates the truth trajectory and perfect IMU increments for `route`.
///
/// * `imu_rate_hz`: IMU output rate; epochs are t_k = `t0_sow` + k·(1/rate), each
///   computed as `t0_sow + k as f64 * dt` (no accumulation), for k = 0..=n with
///   n = ⌊duration·rate⌋ (the last epoch is at or just before the route's end).
/// * `t0_sow`: time of the first truth epoch, GPS seconds of week.
///
/// Internally all kinematics use the time since the start, k·dt, so the large
/// seconds-of-week offset costs no precision.
pub fn generate(route: &Route, imu_rate_hz: f64, t0_sow: f64) -> Result<Trajectory, SimError> {
    generate_on_road(route, None, imu_rate_hz, t0_sow)
}

/// [`generate`] on a modelled road surface (the vehicle's roll follows the road's
/// crown and superelevation, [`Profile::on_road`]); `None` is exactly [`generate`].
pub fn generate_on_road(
    route: &Route,
    road: Option<&RoadSpec>,
    imu_rate_hz: f64,
    t0_sow: f64,
) -> Result<Trajectory, SimError> {
    generate_mounted(route, road, None, imu_rate_hz, t0_sow)
}

/// Step of the central difference for ω̇_iv^v [s]: rounding ~1e-16·ω/h ≈ 3e-13
/// rad/s², truncation h²ω⃛/6 far below that on the smooth pieces.
const OMEGA_DOT_STEP_S: f64 = 1e-4;

/// [`generate_on_road`] with the IMU mounted off the vehicle reference point by
/// `mount` (see the module docs); `None` is exactly [`generate_on_road`].
pub fn generate_mounted(
    route: &Route,
    road: Option<&RoadSpec>,
    mount: Option<&Mount>,
    imu_rate_hz: f64,
    t0_sow: f64,
) -> Result<Trajectory, SimError> {
    if !(imu_rate_hz.is_finite() && imu_rate_hz > 0.0) {
        return Err(SimError::Parameter {
            name: "imu_rate_hz",
            value: imu_rate_hz,
            reason: "must be finite and > 0",
        });
    }
    if !t0_sow.is_finite() {
        return Err(SimError::Parameter {
            name: "t0_sow",
            value: t0_sow,
            reason: "must be finite",
        });
    }
    let profile = Profile::on_road(route, road)?;
    let dt = 1.0 / imu_rate_hz;
    let n = (profile.duration_s() * imu_rate_hz + 1e-9).floor() as usize;
    let knots = profile.knots();
    // Joints closer than this to an interval end are treated as lying on it.
    let eps = 1e-9 * dt;

    let mut truth = Vec::with_capacity(n + 1);
    let mut imu = Vec::with_capacity(n);
    let mut distance_m = Vec::with_capacity(n + 1);
    let mut vehicle = mount.map(|_| Vec::with_capacity(n + 1));
    let mut turn_v = Vec::with_capacity(if mount.is_some() { n + 1 } else { 0 });
    let mut turn = Vector3::zeros();
    // The IMU's epoch truth from R's (ω_ev^v = ω_nv^v + C_vn ω_en^n at R).
    let imu_truth = |m: &Mount, r: &NavState, k: &Kinematics| {
        let w_en = earth::omega_en_n(&r.pos, &k.v_n);
        m.imu_state(r, &(k.omega_nb_b + k.c_nb.transpose() * w_en))
    };

    let mut hint = 0usize;
    let start = Geodetic::from_degrees(route.start_lat_deg, route.start_lon_deg, route.start_h_m);
    let mut pos = [start.lat, start.lon, start.h];
    let kin0 = profile.at_with_hint(0.0, &mut hint);
    let mut rate_a = geodetic_rate(&pos, &kin0.v_n);
    let nav_state = |t: f64, p: &[f64; 3], k: &Kinematics| NavState {
        t,
        pos: Geodetic::new(p[0], p[1], p[2]),
        v_n: k.v_n,
        q_nb: UnitQuaternion::from_euler_angles(k.euler.roll, k.euler.pitch, k.euler.yaw),
    };
    let state0 = nav_state(t0_sow, &pos, &kin0);
    match (mount, vehicle.as_mut()) {
        (Some(m), Some(v)) => {
            truth.push(imu_truth(m, &state0, &kin0));
            v.push(state0);
            turn_v.push(turn);
        }
        _ => truth.push(state0),
    }
    distance_m.push(kin0.distance_m);

    let mut bounds: Vec<f64> = Vec::with_capacity(8);
    let mut knot_i = 0usize;
    for k in 0..n {
        let ta = k as f64 * dt;
        let tb = (k + 1) as f64 * dt;
        while knot_i < knots.len() && knots[knot_i] <= ta + eps {
            knot_i += 1;
        }
        bounds.clear();
        bounds.push(ta);
        let mut j = knot_i;
        while j < knots.len() && knots[j] < tb - eps {
            bounds.push(knots[j]);
            j += 1;
        }
        bounds.push(tb);

        // Position: RK4 on each analytic piece, velocity evaluated analytically.
        let mut p = pos;
        let mut rate0 = rate_a;
        for w in bounds.windows(2) {
            let (a, b) = (w[0], w[1]);
            let h = b - a;
            let v_mid = profile.at_with_hint(a + 0.5 * h, &mut hint).v_n;
            let v_end = profile.at_with_hint(b, &mut hint).v_n;
            let k1 = rate0;
            let k2 = geodetic_rate(&axpy(&p, 0.5 * h, &k1), &v_mid);
            let k3 = geodetic_rate(&axpy(&p, 0.5 * h, &k2), &v_mid);
            let k4 = geodetic_rate(&axpy(&p, h, &k3), &v_end);
            for i in 0..3 {
                p[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            rate0 = geodetic_rate(&p, &v_end);
        }
        let kin_b = profile.at_with_hint(tb, &mut hint);
        let rate_b = geodetic_rate(&p, &kin_b.v_n);

        // Increments: Gauss–Legendre on each piece; latitude and height at the nodes
        // by cubic Hermite interpolation between the epochs (they enter only through
        // gravity, Earth rate and transport rate).
        let mut dtheta = Vector3::zeros();
        let mut dvel = Vector3::zeros();
        for w in bounds.windows(2) {
            let (a, b) = (w[0], w[1]);
            let half = 0.5 * (b - a);
            for (x, wt) in GL_X.iter().zip(GL_W) {
                let t = a + half * (1.0 + x);
                let kin = profile.at_with_hint(t, &mut hint);
                let s = (t - ta) / dt;
                let (s2, s3) = (s * s, s * s * s);
                let (h00, h10, h01, h11) = (
                    2.0 * s3 - 3.0 * s2 + 1.0,
                    s3 - 2.0 * s2 + s,
                    -2.0 * s3 + 3.0 * s2,
                    s3 - s2,
                );
                let lat = h00 * pos[0] + h10 * dt * rate_a[0] + h01 * p[0] + h11 * dt * rate_b[0];
                let hgt = h00 * pos[2] + h10 * dt * rate_a[2] + h01 * p[2] + h11 * dt * rate_b[2];
                let geo = Geodetic::new(lat, 0.0, hgt);
                let w_ie = earth::omega_ie_n(lat);
                let w_en = earth::omega_en_n(&geo, &kin.v_n);
                let c_bn = kin.c_nb.transpose();
                let omega_ib_b = kin.omega_nb_b + c_bn * (w_ie + w_en);
                let f_n = kin.a_n - earth::gravity_n(&geo) + (2.0 * w_ie + w_en).cross(&kin.v_n);
                let f_b = c_bn * f_n;
                let Some(m) = mount else {
                    dtheta += omega_ib_b * (wt * half);
                    dvel += f_b * (wt * half);
                    continue;
                };
                // Mounted: the above are ω_iv^v and f_R^v at the reference point.
                let piece = hint;
                let omega_iv = |tt: f64| {
                    let k = profile.at_on_piece(tt, piece);
                    let w_en = earth::omega_en_n(&geo, &k.v_n);
                    k.omega_nb_b + k.c_nb.transpose() * (w_ie + w_en)
                };
                let h = OMEGA_DOT_STEP_S;
                let omega_dot = (omega_iv(t + h) - omega_iv(t - h)) / (2.0 * h);
                let l = &m.imu_v;
                let f_lever = omega_dot.cross(l) + omega_ib_b.cross(&omega_ib_b.cross(l));
                // Gravitation G = g + Ω×(Ω×r): the normal-gravity change plus the
                // centrifugal one (~1e-8 m/s², 2e-7 m/s over a 25 s drive).
                let d_n = kin.c_nb * l;
                let dg_n = gravity_change_n(&geo, &d_n) + w_ie.cross(&w_ie.cross(&d_n));
                let c_bv = m.c_bv();
                dtheta += c_bv * omega_ib_b * (wt * half);
                dvel += c_bv * (f_b + f_lever - c_bn * dg_n) * (wt * half);
                turn += (kin.omega_nb_b + c_bn * w_en) * (wt * half);
            }
        }
        imu.push(ImuSample {
            t: t0_sow + (k + 1) as f64 * dt,
            dt,
            dtheta_b: dtheta,
            dvel_b: dvel,
        });
        let state = nav_state(t0_sow + (k + 1) as f64 * dt, &p, &kin_b);
        match (mount, vehicle.as_mut()) {
            (Some(m), Some(v)) => {
                truth.push(imu_truth(m, &state, &kin_b));
                v.push(state);
                turn_v.push(turn);
            }
            _ => truth.push(state),
        }
        distance_m.push(kin_b.distance_m);
        pos = p;
        rate_a = rate_b;
    }
    Ok(Trajectory {
        truth,
        imu,
        distance_m,
        segment_spans: profile.segment_spans(t0_sow),
        t0_sow,
        imu_rate_hz,
        profile,
        mount: mount.copied(),
        vehicle,
        turn_v,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::attitude::{Euler, quat_from_rotvec};
    use crate::sim::route::{Segment, Turn};

    fn route(lat_deg: f64, heading_deg: f64, start_speed: f64, segments: Vec<Segment>) -> Route {
        Route {
            name: "t".into(),
            start_lat_deg: lat_deg,
            start_lon_deg: -82.32,
            start_h_m: 30.0,
            start_heading_deg: heading_deg,
            start_speed_mps: start_speed,
            segments,
        }
    }

    fn rel(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        (a - b).norm() / b.norm()
    }

    #[test]
    fn epochs_and_bookkeeping() {
        let r = route(
            29.65,
            0.0,
            0.0,
            vec![
                Segment::Stop { duration_s: 2.0 },
                Segment::Speed {
                    to_mps: 10.0,
                    accel_mps2: 2.0,
                },
            ],
        );
        let t0 = 345_600.123;
        let tr = generate(&r, 200.0, t0).unwrap();
        assert_eq!(tr.truth.len(), 1401);
        assert_eq!(tr.imu.len(), 1400);
        for (k, s) in tr.truth.iter().enumerate() {
            assert_eq!(s.t, t0 + k as f64 * (1.0 / 200.0));
        }
        for (k, s) in tr.imu.iter().enumerate() {
            assert_eq!(s.t, tr.truth[k + 1].t);
            assert_eq!(s.dt, 1.0 / 200.0);
        }
        assert!((tr.distance_m[1400] - 25.0).abs() < 1e-9);
        assert_eq!(tr.segment_spans.len(), 2);
        assert_eq!(tr.segment_spans[1].t_start, t0 + 2.0);
        assert_eq!(tr.epoch_index(t0 + 2.0), Some(400));
        assert_eq!(tr.epoch_index(t0 - 1.0), None);
        // Halfway through the speed pulse the speed is halfway too.
        assert!((tr.kinematics_at(t0 + 4.5).speed_mps - 5.0).abs() < 1e-12);
        assert!(generate(&r, 0.0, t0).is_err());
        assert!(generate(&r, f64::NAN, t0).is_err());
        assert!(generate(&r, 100.0, f64::INFINITY).is_err());
    }

    #[test]
    fn stationary_increments_are_earth_rate_and_gravity() {
        // A plain stop, and a stop on a 3 % hill after braking (nonzero pitch).
        let level = route(29.65, 35.0, 0.0, vec![Segment::Stop { duration_s: 5.0 }]);
        let hill = route(
            29.65,
            -120.0,
            8.0,
            vec![
                Segment::Grade {
                    length_m: 40.0,
                    to_grade: 0.03,
                },
                Segment::Speed {
                    to_mps: 0.0,
                    accel_mps2: 1.0,
                },
                Segment::Stop { duration_s: 5.0 },
            ],
        );
        for (r, euler) in [
            (level, Euler::from_degrees(0.0, 0.0, 35.0)),
            (
                hill,
                Euler::new(0.0, 0.03f64.atan(), (-120f64).to_radians()),
            ),
        ] {
            let tr = generate(&r, 200.0, 1000.0).unwrap();
            let stop = &tr.segment_spans[r.segments.len() - 1];
            let c_bn = euler.to_dcm().transpose();
            let mut checked = 0;
            for (k, s) in tr.imu.iter().enumerate() {
                if tr.truth[k].t < stop.t_start + 1e-9 {
                    continue;
                }
                let p = tr.truth[k].pos;
                assert_eq!(tr.truth[k + 1].pos, p, "the vehicle stands still");
                assert_eq!(tr.truth[k].v_n, Vector3::zeros());
                let w = c_bn * earth::omega_ie_n(p.lat) * s.dt;
                let f = -(c_bn * earth::gravity_n(&p)) * s.dt;
                assert!(rel(&s.dtheta_b, &w) < 1e-12, "Δθ {} vs {}", s.dtheta_b, w);
                assert!(rel(&s.dvel_b, &f) < 1e-12, "Δv {} vs {}", s.dvel_b, f);
                checked += 1;
            }
            assert!(checked >= 999);
        }
    }

    fn circle(lat_deg: f64, v: f64, radius: f64, turn: Turn) -> Route {
        route(
            lat_deg,
            30.0,
            v,
            vec![Segment::Curve {
                radius_m: radius,
                direction: turn,
                arc_length_m: std::f64::consts::TAU * radius,
                spiral_in_m: 0.0,
                spiral_out_m: 0.0,
                superelevation: 0.0,
            }],
        )
    }

    #[test]
    fn circle_at_constant_speed() {
        let (v, radius) = (20.0, 100.0);
        for (lat, turn) in [
            (0.0, Turn::Right),
            (29.65, Turn::Right),
            (29.65, Turn::Left),
        ] {
            let sign = turn.sign();
            let r = circle(lat, v, radius, turn);
            let tr = generate(&r, 100.0, 0.0).unwrap();
            let dur = tr.profile.duration_s();
            assert!((dur - std::f64::consts::TAU * radius / v).abs() < 1e-12);
            // Yaw rate v/R exactly (level: ω_nb^b = [0, 0, ψ̇]).
            for k in [0.3, 7.7, 25.0] {
                let kin = tr.kinematics_at(k);
                assert!((kin.euler_rates.z - sign * v / radius).abs() < 1e-12 * v / radius);
                assert!(
                    (kin.omega_nb_b - Vector3::new(0.0, 0.0, sign * v / radius)).norm() < 1e-15
                );
            }
            // Heading advances 2π over the arc length 2πR.
            let end = tr.profile.at(dur);
            assert!(
                (end.euler.yaw - (30f64.to_radians() + sign * std::f64::consts::TAU)).abs() < 1e-12
            );
            // The last epoch is within one step (< 10 ms) of the end of the circle.
            let last = tr.truth.last().unwrap();
            let short_s = dur - (last.t - tr.t0_sow);
            assert!((0.0..0.01).contains(&short_s));
            let turned = last.q_nb.angle_to(&tr.truth[0].q_nb);
            assert!((turned - short_s * v / radius).abs() < 1e-9, "{turned}");
            // The path closes (to the rhumb-line meridian convergence, ~mm).
            let gap = last.pos.ned_from(&tr.truth[0].pos).norm();
            assert!((gap - short_s * v).abs() < 5e-3, "{gap}");
            // Specific force: lateral v²/R (+ Earth terms), vertical −g, no forward.
            let lateral = sign * v * v / radius;
            let tol = if lat == 0.0 { 1e-7 } else { 2e-3 };
            for s in tr.imu.iter().step_by(97) {
                let f = s.specific_force_b();
                assert!(
                    (f.y - lateral).abs() < tol,
                    "lat {lat}: f_y {} vs {lateral}",
                    f.y
                );
                assert!(f.x.abs() < 2e-3, "f_x {}", f.x);
                assert!((f.z + earth::normal_gravity(lat.to_radians(), 30.0)).abs() < 5e-3);
                // Sensed yaw rate: v/R plus at most the Earth rate.
                assert!((s.rate_b().z - sign * v / radius).abs() < 8e-5);
            }
        }
    }

    /// Route with everything that moves the attitude: spirals, bank, grades, speed.
    fn twisty(start_speed: f64) -> Route {
        route(
            29.65,
            80.0,
            start_speed,
            vec![
                Segment::Straight { length_m: 20.0 },
                Segment::Curve {
                    radius_m: 110.0,
                    direction: Turn::Right,
                    arc_length_m: 60.0,
                    spiral_in_m: 50.0,
                    spiral_out_m: 50.0,
                    superelevation: 0.06,
                },
                Segment::Grade {
                    length_m: 60.0,
                    to_grade: 0.04,
                },
                Segment::Curve {
                    radius_m: 150.0,
                    direction: Turn::Left,
                    arc_length_m: 40.0,
                    spiral_in_m: 45.0,
                    spiral_out_m: 45.0,
                    superelevation: 0.05,
                },
                Segment::Speed {
                    to_mps: 8.0,
                    accel_mps2: 1.5,
                },
                Segment::Grade {
                    length_m: 40.0,
                    to_grade: -0.02,
                },
            ],
        )
    }

    /// Independent check: integrate attitude and velocity from the increments with
    /// small steps (exact rotation-vector body update, nav-frame rotation at the
    /// midpoint, rotation compensation for Δv) and compare with the truth.
    /// Largest attitude [rad] and velocity [m/s] errors of the independent
    /// re-integration below against `tr.truth`.
    fn reintegrate(tr: &Trajectory) -> (f64, f64) {
        let mut q = tr.truth[0].q_nb;
        let mut v = tr.truth[0].v_n;
        let mut max_att: f64 = 0.0;
        let mut max_vel: f64 = 0.0;
        for (k, s) in tr.imu.iter().enumerate() {
            let (a, b) = (&tr.truth[k], &tr.truth[k + 1]);
            let mid = Geodetic::new(
                0.5 * (a.pos.lat + b.pos.lat),
                0.5 * (a.pos.lon + b.pos.lon),
                0.5 * (a.pos.h + b.pos.h),
            );
            let v_mid = 0.5 * (a.v_n + b.v_n);
            let w_ie = earth::omega_ie_n(mid.lat);
            let w_en = earth::omega_en_n(&mid, &v_mid);
            let zeta = (w_ie + w_en) * s.dt;
            // Velocity: ∫C_nb f^b dt ≈ C_nb(k)(Δv + ½Δθ×Δv) − ½ζ×(C_nb(k)Δv).
            let dv_n = q * (s.dvel_b + 0.5 * s.dtheta_b.cross(&s.dvel_b))
                - 0.5 * zeta.cross(&(q * s.dvel_b));
            v += dv_n + (earth::gravity_n(&mid) - (2.0 * w_ie + w_en).cross(&v_mid)) * s.dt;
            // Attitude: C_nb(k+1) = exp(−ζ×) C_nb(k) exp(Δθ×).
            q = quat_from_rotvec(&-zeta) * q * quat_from_rotvec(&s.dtheta_b);
            max_att = max_att.max(q.angle_to(&b.q_nb));
            max_vel = max_vel.max((v - b.v_n).norm());
        }
        (max_att, max_vel)
    }

    #[test]
    fn increments_reintegrate_to_truth() {
        let r = twisty(17.9);
        let tr = generate(&r, 1000.0, 250_000.0).unwrap();
        let (max_att, max_vel) = reintegrate(&tr);
        eprintln!("re-integration: attitude {max_att:e} rad, velocity {max_vel:e} m/s");
        assert!(max_att < 1e-6, "attitude error {max_att:e} rad");
        assert!(max_vel < 1e-4, "velocity error {max_vel:e} m/s");
        // The route really turned, banked and pitched.
        let rolls: Vec<f64> = tr
            .truth
            .iter()
            .map(|s| Euler::from_quaternion(&s.q_nb).roll)
            .collect();
        assert!(rolls.iter().cloned().fold(0.0, f64::max) > 0.05);
    }

    #[test]
    fn body_velocity_is_forward_only_and_grade_climbs() {
        let r = twisty(17.9);
        let tr = generate(&r, 200.0, 0.0).unwrap();
        for (s, d) in tr.truth.iter().zip(&tr.distance_m) {
            let v_b = s.q_nb.inverse() * s.v_n;
            assert!(v_b.y.abs() < 1e-12 && v_b.z.abs() < 1e-12, "{v_b}");
            assert!(v_b.x > 0.0);
            let _ = d;
        }
        // The last epoch is at or just before the end of the route.
        let short = tr.profile.length_m() - tr.distance_m.last().unwrap();
        assert!((0.0..8.0 * 0.005 + 1e-9).contains(&short), "{short}");
        // Height over a constant 4 % grade: rise = L·sin(atan 0.04).
        let grade_span = &tr.segment_spans[2];
        let c = &tr.segment_spans[3];
        let (ka, kb) = (
            tr.epoch_index(c.t_start).unwrap(),
            tr.epoch_index(c.t_end).unwrap(),
        );
        let dh = tr.truth[kb].pos.h - tr.truth[ka].pos.h;
        let ds = tr.distance_m[kb] - tr.distance_m[ka];
        assert!((dh - ds * 0.04f64.atan().sin()).abs() < 1e-6, "dh {dh}");
        assert!(grade_span.t_end <= c.t_start);
    }

    #[test]
    fn straight_lines_have_the_right_length() {
        for heading in [0.0, 90.0, 225.0] {
            let r = route(
                29.65,
                heading,
                25.0,
                vec![Segment::Straight { length_m: 1000.0 }],
            );
            let tr = generate(&r, 100.0, 0.0).unwrap();
            let (a, b) = (&tr.truth[0].pos, &tr.truth.last().unwrap().pos);
            let chord = (earth::geodetic_to_ecef(b) - earth::geodetic_to_ecef(a)).norm();
            assert!((chord - 1000.0).abs() < 1e-4, "heading {heading}: {chord}");
            assert_eq!(b.h, a.h);
            let d = b.ned_from(a);
            let dir = Vector3::new(heading.to_radians().cos(), heading.to_radians().sin(), 0.0);
            // (ned_from is first order: ~1e-4 relative over 1 km.)
            assert!((d - dir * 1000.0).norm() < 0.1, "{d}");
            if heading == 90.0 {
                assert!(
                    (b.lat - a.lat).abs() < 1e-15,
                    "a rhumb line east keeps latitude"
                );
            }
        }
    }

    /// An IMU pitched 3°, yawed 1°, rolled 1° against the vehicle, 1.3 m ahead of,
    /// 0.2 m right of and 1 m above the rear-axle centre.
    fn mount() -> Mount {
        crate::sim::InstallationSpec {
            imu_to_vehicle_rpy_deg: [1.0, 3.0, 1.0],
            imu_v_m: [1.3, 0.2, -1.0],
            ..Default::default()
        }
        .mount()
    }

    /// Largest position [m], velocity [m/s] and attitude [rad] errors of the project's
    /// strapdown run on `tr.imu` from `tr.truth[0]`.
    fn strapdown_errors(tr: &Trajectory) -> (f64, f64, f64) {
        let mut ins = crate::ins::Strapdown::new(tr.truth[0]);
        let (mut p, mut v, mut a) = (0.0f64, 0.0f64, 0.0f64);
        for (k, s) in tr.imu.iter().enumerate() {
            ins.step(s);
            let (est, truth) = (ins.nav(), &tr.truth[k + 1]);
            p = p.max(est.pos.ned_from(&truth.pos).norm());
            v = v.max((est.v_n - truth.v_n).norm());
            a = a.max(est.q_nb.angle_to(&truth.q_nb));
        }
        (p, v, a)
    }

    /// The mounted IMU's increments are exact for its offset, rotated axes: the same
    /// independent re-integration as for the square IMU meets the same bounds, and
    /// the project's strapdown follows the mounted IMU's truth as closely as the
    /// square one's.
    #[test]
    fn mounted_increments_reintegrate_to_the_imu_truth() {
        let r = twisty(17.9);
        let m = mount();
        let tr = generate_mounted(&r, None, Some(&m), 1000.0, 250_000.0).unwrap();
        let (max_att, max_vel) = reintegrate(&tr);
        eprintln!("mounted re-integration: attitude {max_att:e} rad, velocity {max_vel:e} m/s");
        assert!(max_att < 1e-6, "attitude error {max_att:e} rad");
        assert!(max_vel < 1e-4, "velocity error {max_vel:e} m/s");
        let square = generate(&r, 1000.0, 250_000.0).unwrap();
        let (ps, vs, as_) = strapdown_errors(&square);
        let (pm, vm, am) = strapdown_errors(&tr);
        eprintln!(
            "strapdown: square {ps:.2e} m {vs:.2e} m/s {as_:.2e} rad; mounted {pm:.2e} m {vm:.2e} m/s {am:.2e} rad"
        );
        // (Both shrink as dt² with the rate: what is left is the algorithm's. Without
        // the centrifugal change over the lever arm the mounted velocity error would
        // stay at 2.6e-7 m/s at any rate.)
        assert!(pm < 1.5 * ps + 1e-7, "position {pm:e} vs square {ps:e}");
        assert!(vm < 1.5 * vs + 1e-8, "velocity {vm:e} vs square {vs:e}");
        assert!(am < 2.0 * as_ + 1e-11, "attitude {am:e} vs square {as_:e}");
        // The lever arm matters: the IMU's track is not the reference point's.
        let r_track = tr.vehicle_truth();
        assert_eq!(r_track.len(), tr.truth.len());
        let off = tr.truth[0].pos.ned_from(&r_track[0].pos).norm();
        assert!((off - m.imu_v.norm()).abs() < 1e-6, "{off}");
        // And the increments differ from the square ones by more than the mount's turn
        // alone: centripetal and tangential terms of the lever arm.
        let mut worst: f64 = 0.0;
        for (a, b) in tr.imu.iter().zip(&square.imu) {
            let turned = m.c_bv() * b.dvel_b;
            worst = worst.max((a.dvel_b - turned).norm() / a.dt);
        }
        assert!(worst > 0.01, "lever-arm specific force {worst} m/s²");
    }

    /// The reference point's velocity is purely along vehicle x (the non-holonomic
    /// constraint holds there exactly); the IMU point's, 1.3 m ahead, has a lateral
    /// part ω_z·l_x in turns, and a vertical one from the pitch and roll rates.
    #[test]
    fn only_the_reference_point_keeps_the_non_holonomic_constraint() {
        let r = twisty(17.9);
        let m = mount();
        let tr = generate_mounted(&r, None, Some(&m), 200.0, 0.0).unwrap();
        let (mut lat_imu, mut vert_imu): (f64, f64) = (0.0, 0.0);
        for (imu, veh) in tr.truth.iter().zip(tr.vehicle_truth()) {
            let c_vn = veh.q_nb.inverse();
            let v_v = c_vn * veh.v_n;
            assert!(v_v.y.abs() < 1e-12 && v_v.z.abs() < 1e-12, "{v_v}");
            // The IMU point's velocity in vehicle axes (the NED frames at the two
            // points differ by ~2e-7 rad, far below the lever-arm effect).
            let w_v = c_vn * imu.v_n;
            lat_imu = lat_imu.max(w_v.y.abs());
            vert_imu = vert_imu.max(w_v.z.abs());
        }
        // R 110 m at 17.9 m/s: ω_z = 0.163 rad/s, 1.3 m ahead: 0.21 m/s sideways.
        assert!(lat_imu > 0.2 && lat_imu < 0.23, "{lat_imu}");
        assert!(vert_imu > 1e-3, "{vert_imu}");
        // The body velocity of the mounted IMU is not along its own x either.
        let worst = tr
            .truth
            .iter()
            .map(|s| {
                let v_b = s.q_nb.inverse() * s.v_n;
                v_b.z.abs() / v_b.norm().max(1.0)
            })
            .fold(0.0, f64::max);
        assert!(worst > 0.04, "{worst}");
    }

    /// A square mount with no lever arm gives the unmounted trajectory, to rounding.
    #[test]
    fn identity_mount_is_the_unmounted_trajectory() {
        let r = twisty(12.0);
        let m = crate::sim::InstallationSpec {
            imu_v_m: [0.0; 3],
            ..Default::default()
        }
        .mount();
        let a = generate(&r, 200.0, 1000.0).unwrap();
        let b = generate_mounted(&r, None, Some(&m), 200.0, 1000.0).unwrap();
        for (x, y) in a.truth.iter().zip(&b.truth) {
            assert!(x.pos.ned_from(&y.pos).norm() < 1e-8);
            assert!((x.v_n - y.v_n).norm() < 1e-12);
            assert!(x.q_nb.angle_to(&y.q_nb) < 1e-12);
        }
        for (x, y) in a.imu.iter().zip(&b.imu) {
            assert!((x.dtheta_b - y.dtheta_b).norm() < 1e-15);
            assert!((x.dvel_b - y.dvel_b).norm() < 1e-12);
        }
        assert!(a.mount.is_none() && a.vehicle.is_none() && a.turn_v.is_empty());
    }

    #[test]
    fn shipped_routes_at_200_hz() {
        for name in crate::sim::SHIPPED_ROUTES {
            let r = Route::shipped(name).unwrap().unwrap();
            let start = std::time::Instant::now();
            let tr = generate(&r, 200.0, 432_000.0).unwrap();
            let elapsed = start.elapsed();
            eprintln!("{name}: {} epochs in {elapsed:?}", tr.truth.len());
            let dur = tr.t_end_sow() - tr.t0_sow;
            assert!((598.0..=602.0).contains(&dur), "{name}: {dur} s");
            assert_eq!(tr.imu.len(), 120_000);
            // 60 s stationary at the start, top speed 26.8 m/s.
            assert!(tr.truth[..12_000].iter().all(|s| s.v_n == Vector3::zeros()));
            let vmax = tr.truth.iter().map(|s| s.v_n.norm()).fold(0.0, f64::max);
            assert!((vmax - 26.8).abs() < 1e-9);
            // Attitude continuity: no jumps between epochs beyond the motion.
            let max_step = tr
                .truth
                .windows(2)
                .map(|w| w[0].q_nb.angle_to(&w[1].q_nb))
                .fold(0.0, f64::max);
            assert!(max_step < 0.3 * 0.005, "{name}: {max_step}");
        }
    }
}
