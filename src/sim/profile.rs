//! The analytic motion of a [`Route`]: speed and distance as functions of time,
//! heading, curvature, grade and bank as functions of distance, and everything
//! derived from them (attitude, Euler rates, NED velocity and acceleration, body
//! rates relative to the navigation frame).
//!
//! A route is compiled into *pieces*, each of which is analytic (C∞) inside; the
//! piece boundaries ([`Profile::knots`]) are the only places where higher
//! derivatives may jump, and the trajectory integrator splits its quadrature there.

use super::error::SimError;
use super::road::{RoadSpec, RoadState};
use super::route::{Route, Segment};
use crate::attitude::Euler;
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::{PI, TAU};

/// Cubic smoothstep S(x) = 3x² − 2x³ on [0, 1] and its derivative 6x(1 − x).
fn smoothstep(x: f64) -> (f64, f64) {
    (x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x))
}

/// Speed law of a piece in its local time τ ∈ [0, T].
#[derive(Debug, Clone, Copy, PartialEq)]
enum Motion {
    /// v = v0 (including v0 = 0: standing still).
    Constant,
    /// v(τ) = v0 + Δv·(τ/T − sin(2πτ/T)/(2π)); a(τ) = 2(Δv/T)·sin²(πτ/T).
    Pulse { dv: f64 },
}

/// Geometry law of a piece in its local distance u ∈ [0, L].
#[derive(Debug, Clone, Copy, PartialEq)]
enum Geometry {
    /// Constant heading and grade, zero bank.
    Hold,
    /// Curvature 0 → k (signed, + right) linearly; bank 0 → b (signed) by smoothstep.
    SpiralIn { k: f64, bank: f64 },
    /// Constant curvature k and bank b.
    Arc { k: f64, bank: f64 },
    /// Curvature k → 0 linearly; bank b → 0 by smoothstep.
    SpiralOut { k: f64, bank: f64 },
    /// Grade angle from the piece's start value to `gamma1` by smoothstep.
    Grade { gamma1: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Piece {
    /// Route segment this piece belongs to.
    segment: usize,
    /// Start time relative to the route start [s] and duration [s].
    t0: f64,
    dur: f64,
    /// Along-track distance at the start [m] and length [m].
    s0: f64,
    len: f64,
    /// Speed at the start [m/s].
    v0: f64,
    motion: Motion,
    /// Heading [rad] and grade angle [rad] at the start.
    psi0: f64,
    gamma0: f64,
    geometry: Geometry,
}

/// Heading, grade angle and bank with their derivatives with respect to distance.
#[derive(Debug, Clone, Copy)]
struct Shape {
    psi: f64,
    dpsi: f64,
    gamma: f64,
    dgamma: f64,
    phi: f64,
    dphi: f64,
}

impl Piece {
    /// (distance from piece start [m], speed [m/s], along-track acceleration [m/s²]).
    fn motion_at(&self, tau: f64) -> (f64, f64, f64) {
        match self.motion {
            Motion::Constant => (self.v0 * tau, self.v0, 0.0),
            Motion::Pulse { dv } => {
                let t = self.dur;
                let w = TAU / t;
                let (sn, cs) = (w * tau).sin_cos();
                let u =
                    self.v0 * tau + dv * (tau * tau / (2.0 * t) + t * (cs - 1.0) / (4.0 * PI * PI));
                let v = self.v0 + dv * (tau / t - sn / TAU);
                let a = dv / t * (1.0 - cs);
                (u, v, a)
            }
        }
    }

    fn shape_at(&self, u: f64) -> Shape {
        let hold = Shape {
            psi: self.psi0,
            dpsi: 0.0,
            gamma: self.gamma0,
            dgamma: 0.0,
            phi: 0.0,
            dphi: 0.0,
        };
        match self.geometry {
            Geometry::Hold => hold,
            Geometry::SpiralIn { k, bank } => {
                let l = self.len;
                let (sm, dsm) = smoothstep(u / l);
                Shape {
                    psi: self.psi0 + k * u * u / (2.0 * l),
                    dpsi: k * u / l,
                    phi: bank * sm,
                    dphi: bank * dsm / l,
                    ..hold
                }
            }
            Geometry::Arc { k, bank } => Shape {
                psi: self.psi0 + k * u,
                dpsi: k,
                phi: bank,
                ..hold
            },
            Geometry::SpiralOut { k, bank } => {
                let l = self.len;
                let (sm, dsm) = smoothstep(u / l);
                Shape {
                    psi: self.psi0 + k * (u - u * u / (2.0 * l)),
                    dpsi: k * (1.0 - u / l),
                    phi: bank * (1.0 - sm),
                    dphi: -bank * dsm / l,
                    ..hold
                }
            }
            Geometry::Grade { gamma1 } => {
                let l = self.len;
                let (sm, dsm) = smoothstep(u / l);
                Shape {
                    gamma: self.gamma0 + (gamma1 - self.gamma0) * sm,
                    dgamma: (gamma1 - self.gamma0) * dsm / l,
                    ..hold
                }
            }
        }
    }

    /// State at the end of the piece: (heading, grade angle).
    fn end_angles(&self) -> (f64, f64) {
        let sh = self.shape_at(self.len);
        (sh.psi, sh.gamma)
    }

    /// The road section at `u` (see [`super::road`]): the blend from crown to
    /// superelevation follows the same smoothstep as the route's bank, and its
    /// derivative with respect to distance.
    fn road_at(&self, u: f64) -> (RoadState, f64) {
        let (blend, dblend, bank) = match self.geometry {
            Geometry::Hold | Geometry::Grade { .. } => (0.0, 0.0, 0.0),
            Geometry::SpiralIn { bank, .. } => {
                let (sm, dsm) = smoothstep(u / self.len);
                (sm, dsm / self.len, bank)
            }
            Geometry::Arc { bank, .. } => (1.0, 0.0, bank),
            Geometry::SpiralOut { bank, .. } => {
                let (sm, dsm) = smoothstep(u / self.len);
                (1.0 - sm, -dsm / self.len, bank)
            }
        };
        (
            RoadState {
                blend,
                superelevation: bank.tan(),
            },
            dblend,
        )
    }

    /// Full curvature of the curve this piece belongs to (0 off curves) [1/m].
    fn curve_curvature(&self) -> f64 {
        match self.geometry {
            Geometry::SpiralIn { k, .. }
            | Geometry::Arc { k, .. }
            | Geometry::SpiralOut { k, .. } => k,
            Geometry::Hold | Geometry::Grade { .. } => 0.0,
        }
    }

    /// Roll on the road surface and its derivative with respect to distance: the
    /// wheel-contact secant (atan) plus the suspension roll, outwards by the gain
    /// times the arc's centripetal acceleration v²κ, ramped by the same blend so the
    /// roll rate stays continuous.
    fn roll_on_road(&self, road: &RoadSpec, u: f64) -> (f64, f64) {
        let (r, dblend) = self.road_at(u);
        let (sv, dsv_db) = road.wheel_slope(&r);
        let susp = -road.suspension_gain() * self.v0 * self.v0 * self.curve_curvature();
        (
            sv.atan() + susp * r.blend,
            dsv_db * dblend / (1.0 + sv * sv) + susp * dblend,
        )
    }
}

/// The vehicle's analytic state at one instant.
///
/// Frames: `_n` vectors are resolved in the local NED frame at the vehicle, `_b`
/// vectors in the body frame (x forward along the velocity, y right, z down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    /// Time since the route start [s].
    pub t: f64,
    /// Index of the route segment being driven.
    pub segment: usize,
    /// Along-track distance since the start [m].
    pub distance_m: f64,
    /// Speed |v| [m/s].
    pub speed_mps: f64,
    /// Along-track acceleration dv/dt [m/s²].
    pub accel_mps2: f64,
    /// Curvature dψ/ds [1/m] (positive turning right).
    pub curvature_per_m: f64,
    /// Attitude: roll = bank φ, pitch = grade angle γ, yaw = heading ψ (not wrapped;
    /// keeps counting past ±π). `C_nb = Rz(yaw)·Ry(pitch)·Rx(roll)` maps body → NED.
    pub euler: Euler,
    /// Euler-angle rates (φ̇, θ̇, ψ̇) [rad/s].
    pub euler_rates: Vector3<f64>,
    /// `C_nb`, body → NED.
    pub c_nb: Matrix3<f64>,
    /// Velocity relative to the Earth in NED, v·[cosγ cosψ, cosγ sinψ, −sinγ] [m/s].
    pub v_n: Vector3<f64>,
    /// Time derivative of the NED components of the velocity, dv_n/dt [m/s²].
    pub a_n: Vector3<f64>,
    /// Angular rate of the body relative to the NED frame, resolved in body, ω_nb^b
    /// [rad/s] (from the Euler rates).
    pub omega_nb_b: Vector3<f64>,
}

/// Where one route segment lies on the trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentSpan {
    /// Index into `Route::segments`.
    pub index: usize,
    /// A copy of the segment.
    pub segment: Segment,
    /// Time the segment is entered and left [s] (GPS seconds of week in a
    /// [`Trajectory`](super::Trajectory)).
    pub t_start: f64,
    pub t_end: f64,
    /// Along-track distance from the route start at entry and exit [m].
    pub s_start_m: f64,
    pub s_end_m: f64,
    /// Speed at entry and exit [m/s].
    pub v_start_mps: f64,
    pub v_end_mps: f64,
}

impl SegmentSpan {
    /// Duration of the segment [s].
    pub fn duration_s(&self) -> f64 {
        self.t_end - self.t_start
    }
}

/// A validated route compiled into analytic pieces.
#[derive(Debug, Clone)]
pub struct Profile {
    pieces: Vec<Piece>,
    /// Total duration [s] and length [m] of the route proper.
    duration_s: f64,
    length_m: f64,
    route: Route,
    /// The road surface the vehicle rolls on, if the scenario models one.
    road: Option<RoadSpec>,
}

impl Profile {
    /// Validates `route` and compiles it.
    pub fn new(route: &Route) -> Result<Profile, SimError> {
        Self::on_road(route, None)
    }

    /// [`Profile::new`] on a modelled road surface: the roll is the road's (crown,
    /// superelevation runoff, suspension) instead of the route's bank. `None` is
    /// exactly [`Profile::new`].
    pub fn on_road(route: &Route, road: Option<&RoadSpec>) -> Result<Profile, SimError> {
        route.validate()?;
        if let Some(r) = road {
            r.validate().map_err(SimError::Invalid)?;
        }
        let mut pieces = Vec::new();
        let (mut t, mut s, mut v) = (0.0_f64, 0.0_f64, route.start_speed_mps);
        let (mut psi, mut gamma) = (route.start_heading_deg.to_radians(), 0.0_f64);
        let mut push = |segment: usize,
                        dur: f64,
                        len: f64,
                        v0: f64,
                        motion: Motion,
                        geometry: Geometry,
                        t: &mut f64,
                        s: &mut f64,
                        psi: &mut f64,
                        gamma: &mut f64| {
            if dur <= 0.0 {
                return;
            }
            let p = Piece {
                segment,
                t0: *t,
                dur,
                s0: *s,
                len,
                v0,
                motion,
                psi0: *psi,
                gamma0: *gamma,
                geometry,
            };
            let (psi1, gamma1) = p.end_angles();
            *t += dur;
            *s += len;
            *psi = psi1;
            *gamma = gamma1;
            pieces.push(p);
        };
        for (i, seg) in route.segments.iter().enumerate() {
            match *seg {
                Segment::Stop { duration_s } => push(
                    i,
                    duration_s,
                    0.0,
                    0.0,
                    Motion::Constant,
                    Geometry::Hold,
                    &mut t,
                    &mut s,
                    &mut psi,
                    &mut gamma,
                ),
                Segment::Speed { to_mps, accel_mps2 } => {
                    let dv = to_mps - v;
                    let dur = dv.abs() / accel_mps2;
                    let len = dur * (v + to_mps) / 2.0;
                    push(
                        i,
                        dur,
                        len,
                        v,
                        Motion::Pulse { dv },
                        Geometry::Hold,
                        &mut t,
                        &mut s,
                        &mut psi,
                        &mut gamma,
                    );
                    v = to_mps;
                }
                Segment::Straight { length_m } => push(
                    i,
                    length_m / v,
                    length_m,
                    v,
                    Motion::Constant,
                    Geometry::Hold,
                    &mut t,
                    &mut s,
                    &mut psi,
                    &mut gamma,
                ),
                Segment::Curve {
                    radius_m,
                    direction,
                    arc_length_m,
                    spiral_in_m,
                    spiral_out_m,
                    superelevation,
                } => {
                    let k = direction.sign() / radius_m;
                    let bank = direction.sign() * superelevation.atan();
                    for (len, geometry) in [
                        (spiral_in_m, Geometry::SpiralIn { k, bank }),
                        (arc_length_m, Geometry::Arc { k, bank }),
                        (spiral_out_m, Geometry::SpiralOut { k, bank }),
                    ] {
                        push(
                            i,
                            len / v,
                            len,
                            v,
                            Motion::Constant,
                            geometry,
                            &mut t,
                            &mut s,
                            &mut psi,
                            &mut gamma,
                        );
                    }
                }
                Segment::Grade { length_m, to_grade } => push(
                    i,
                    length_m / v,
                    length_m,
                    v,
                    Motion::Constant,
                    Geometry::Grade {
                        gamma1: to_grade.atan(),
                    },
                    &mut t,
                    &mut s,
                    &mut psi,
                    &mut gamma,
                ),
            }
        }
        // After the route ends the vehicle carries on straight at its final speed and
        // grade (only reached by rounding at the very last epoch).
        pieces.push(Piece {
            segment: route.segments.len() - 1,
            t0: t,
            dur: f64::INFINITY,
            s0: s,
            len: f64::INFINITY,
            v0: v,
            motion: Motion::Constant,
            psi0: psi,
            gamma0: gamma,
            geometry: Geometry::Hold,
        });
        Ok(Profile {
            pieces,
            duration_s: t,
            length_m: s,
            route: route.clone(),
            road: road.cloned(),
        })
    }

    /// Total duration of the route [s].
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Total along-track length of the route [m].
    pub fn length_m(&self) -> f64 {
        self.length_m
    }

    /// Times [s since start] where one analytic piece ends and the next begins
    /// (segment boundaries and spiral/arc joints), strictly inside (0, duration).
    pub fn knots(&self) -> Vec<f64> {
        self.pieces
            .iter()
            .skip(1)
            .map(|p| p.t0)
            .filter(|&t| t < self.duration_s)
            .collect()
    }

    /// The route this profile was compiled from.
    pub fn route(&self) -> &Route {
        &self.route
    }

    /// The road surface model, if any.
    pub fn road(&self) -> Option<&RoadSpec> {
        self.road.as_ref()
    }

    /// The road section at along-track distance `s` [m] (on a stop, the piece
    /// driven next; past the end, the last straight).
    pub fn road_at_distance(&self, s: f64) -> RoadState {
        let p = self
            .pieces
            .iter()
            .find(|p| p.len > 0.0 && s < p.s0 + p.len)
            .unwrap_or(&self.pieces[self.pieces.len() - 1]);
        p.road_at((s - p.s0).clamp(0.0, p.len.min(f64::MAX))).0
    }

    /// Where each route segment lies in time and distance, indexed like
    /// `Route::segments`; times are `t0` plus seconds since the route start (pass
    /// `0.0` for relative times). A zero-length no-op segment (a `speed` segment to
    /// the current speed) gets an empty span where it occurs.
    pub fn segment_spans(&self, t0: f64) -> Vec<SegmentSpan> {
        let mut spans: Vec<SegmentSpan> = Vec::with_capacity(self.route.segments.len());
        let real = &self.pieces[..self.pieces.len() - 1];
        let mut next_piece = 0;
        // Running end state, for empty segments.
        let (mut t, mut s, mut v) = (0.0, 0.0, self.route.start_speed_mps);
        for (index, segment) in self.route.segments.iter().enumerate() {
            let mut span = SegmentSpan {
                index,
                segment: segment.clone(),
                t_start: t0 + t,
                t_end: t0 + t,
                s_start_m: s,
                s_end_m: s,
                v_start_mps: v,
                v_end_mps: v,
            };
            while next_piece < real.len() && real[next_piece].segment == index {
                let p = &real[next_piece];
                t = p.t0 + p.dur;
                s = p.s0 + p.len;
                v = p.motion_at(p.dur).1;
                span.t_end = t0 + t;
                span.s_end_m = s;
                span.v_end_mps = v;
                next_piece += 1;
            }
            spans.push(span);
        }
        spans
    }

    /// Index of the piece containing time `t`, searching from `hint`.
    fn find(&self, t: f64, hint: &mut usize) -> usize {
        let last = self.pieces.len() - 1;
        let mut i = (*hint).min(last);
        while i > 0 && t < self.pieces[i].t0 {
            i -= 1;
        }
        while i < last && t >= self.pieces[i + 1].t0 {
            i += 1;
        }
        *hint = i;
        i
    }

    /// Full kinematics at `t` seconds after the route start (clamped to t ≥ 0).
    pub fn at(&self, t: f64) -> Kinematics {
        let mut hint = 0;
        self.at_with_hint(t, &mut hint)
    }

    /// [`Profile::at`] with a search hint for monotone sweeps (the index of the last
    /// piece used; updated).
    pub fn at_with_hint(&self, t: f64, hint: &mut usize) -> Kinematics {
        let t = t.max(0.0);
        let i = self.find(t, hint);
        self.at_on_piece(t, i)
    }

    /// The analytic continuation of piece `piece` (as [`Profile::at_with_hint`]
    /// leaves it in `hint`) at `t`, also a little outside the piece: derivatives by
    /// differences around a point near a knot stay on one smooth piece.
    pub(crate) fn at_on_piece(&self, t: f64, piece: usize) -> Kinematics {
        let p = &self.pieces[piece.min(self.pieces.len() - 1)];
        let tau = t - p.t0;
        let (u, v, a) = p.motion_at(tau);
        let mut sh = p.shape_at(u);
        if let Some(road) = &self.road {
            (sh.phi, sh.dphi) = p.roll_on_road(road, u);
        }
        let (sphi, cphi) = sh.phi.sin_cos();
        let (sth, cth) = sh.gamma.sin_cos();
        let (sps, cps) = sh.psi.sin_cos();
        // Euler rates: d/dt = v·d/ds.
        let (phid, thd, psid) = (v * sh.dphi, v * sh.dgamma, v * sh.dpsi);
        // C_nb = Rz(ψ) Ry(θ) Rx(φ).
        let c_nb = Matrix3::new(
            cth * cps,
            sphi * sth * cps - cphi * sps,
            cphi * sth * cps + sphi * sps,
            cth * sps,
            sphi * sth * sps + cphi * cps,
            cphi * sth * sps - sphi * cps,
            -sth,
            sphi * cth,
            cphi * cth,
        );
        // Unit tangent u(ψ, γ) and its partial derivatives.
        let unit = Vector3::new(cth * cps, cth * sps, -sth);
        let du_dpsi = Vector3::new(-cth * sps, cth * cps, 0.0);
        let du_dgamma = Vector3::new(-sth * cps, -sth * sps, -cth);
        let v_n = unit * v;
        let a_n = unit * a + (du_dpsi * psid + du_dgamma * thd) * v;
        let omega_nb_b = Vector3::new(
            phid - psid * sth,
            thd * cphi + psid * sphi * cth,
            -thd * sphi + psid * cphi * cth,
        );
        Kinematics {
            t,
            segment: p.segment,
            distance_m: p.s0 + u,
            speed_mps: v,
            accel_mps2: a,
            curvature_per_m: sh.dpsi,
            euler: Euler::new(sh.phi, sh.gamma, sh.psi),
            euler_rates: Vector3::new(phid, thd, psid),
            c_nb,
            v_n,
            a_n,
            omega_nb_b,
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::sim::route::Turn;

    fn route(start_speed: f64, segments: Vec<Segment>) -> Route {
        Route {
            name: "p".into(),
            start_lat_deg: 29.65,
            start_lon_deg: -82.32,
            start_h_m: 30.0,
            start_heading_deg: 20.0,
            start_speed_mps: start_speed,
            segments,
        }
    }

    fn mixed() -> Profile {
        Profile::new(&route(
            0.0,
            vec![
                Segment::Stop { duration_s: 3.0 },
                Segment::Speed {
                    to_mps: 20.0,
                    accel_mps2: 2.0,
                },
                Segment::Curve {
                    radius_m: 110.0,
                    direction: Turn::Right,
                    arc_length_m: 60.0,
                    spiral_in_m: 40.0,
                    spiral_out_m: 50.0,
                    superelevation: 0.06,
                },
                Segment::Grade {
                    length_m: 200.0,
                    to_grade: 0.03,
                },
                Segment::Curve {
                    radius_m: 150.0,
                    direction: Turn::Left,
                    arc_length_m: 30.0,
                    spiral_in_m: 30.0,
                    spiral_out_m: 30.0,
                    superelevation: 0.04,
                },
                Segment::Speed {
                    to_mps: 5.0,
                    accel_mps2: 1.0,
                },
                Segment::Speed {
                    to_mps: 0.0,
                    accel_mps2: 1.0,
                },
                Segment::Stop { duration_s: 2.0 },
            ],
        ))
        .unwrap()
    }

    #[test]
    fn speed_pulse_mean_acceleration_and_distance() {
        let p = Profile::new(&route(
            0.0,
            vec![Segment::Speed {
                to_mps: 20.0,
                accel_mps2: 2.0,
            }],
        ))
        .unwrap();
        assert!((p.duration_s() - 10.0).abs() < 1e-12);
        assert!((p.length_m() - 100.0).abs() < 1e-12);
        let end = p.at(10.0 - 1e-12);
        assert!((end.speed_mps - 20.0).abs() < 1e-9 && end.accel_mps2.abs() < 1e-9);
        let mid = p.at(5.0);
        assert!(
            (mid.accel_mps2 - 4.0).abs() < 1e-12,
            "peak accel is twice the mean"
        );
        assert!((mid.speed_mps - 10.0).abs() < 1e-12);
    }

    #[test]
    fn derivatives_match_finite_differences_and_are_continuous() {
        let p = mixed();
        let h = 1e-5;
        let mut t = 0.0;
        while t < p.duration_s() {
            let (k0, km, kp) = (p.at(t), p.at(t - h), p.at(t + h));
            let fd = |f: &dyn Fn(&Kinematics) -> f64| (f(&kp) - f(&km)) / (2.0 * h);
            if t > h {
                assert!((fd(&|k| k.distance_m) - k0.speed_mps).abs() < 1e-6, "t={t}");
                assert!((fd(&|k| k.speed_mps) - k0.accel_mps2).abs() < 1e-5, "t={t}");
                assert!(
                    (fd(&|k| k.euler.roll) - k0.euler_rates.x).abs() < 1e-7,
                    "t={t}"
                );
                assert!(
                    (fd(&|k| k.euler.pitch) - k0.euler_rates.y).abs() < 1e-7,
                    "t={t}"
                );
                assert!(
                    (fd(&|k| k.euler.yaw) - k0.euler_rates.z).abs() < 1e-7,
                    "t={t}"
                );
                for i in 0..3 {
                    assert!(
                        (fd(&|k| k.v_n[i]) - k0.a_n[i]).abs() < 1e-5,
                        "t={t} axis {i}"
                    );
                }
                // ω_nb^b from the Euler rates agrees with Ċ_nb = C_nb [ω×].
                let cdot = (kp.c_nb - km.c_nb) / (2.0 * h);
                let w = k0.c_nb.transpose() * cdot;
                let w = Vector3::new(w[(2, 1)], w[(0, 2)], w[(1, 0)]);
                assert!((w - k0.omega_nb_b).norm() < 1e-7, "t={t}");
            }
            // Continuity of everything the IMU senses (values and first derivatives).
            let (a, b) = (p.at(t - 1e-9), p.at(t + 1e-9));
            assert!((a.omega_nb_b - b.omega_nb_b).norm() < 1e-7, "t={t}");
            assert!((a.a_n - b.a_n).norm() < 1e-6, "t={t}");
            // Body x is along the velocity: body velocity is [v, 0, 0].
            let v_b = k0.c_nb.transpose() * k0.v_n;
            assert!((v_b - Vector3::new(k0.speed_mps, 0.0, 0.0)).norm() < 1e-12);
            t += 0.0137;
        }
        // Also continuity exactly at the knots.
        for t in p.knots() {
            let (a, b) = (p.at(t - 1e-9), p.at(t + 1e-9));
            assert!((a.omega_nb_b - b.omega_nb_b).norm() < 1e-7, "knot {t}");
            assert!((a.a_n - b.a_n).norm() < 1e-6, "knot {t}");
            assert!((a.euler.roll - b.euler.roll).abs() < 1e-8, "knot {t}");
        }
    }

    #[test]
    fn geometry_bookkeeping() {
        let p = mixed();
        let end = p.at(p.duration_s());
        assert_eq!(end.speed_mps, 0.0);
        // Heading change: (40/2 + 60 + 50/2)/110 right, (30/2+30+30/2)/150 left.
        let dpsi = (20.0 + 60.0 + 25.0) / 110.0 - (15.0 + 30.0 + 15.0) / 150.0;
        assert!((end.euler.yaw - (20f64.to_radians() + dpsi)).abs() < 1e-12);
        assert!((end.euler.pitch - 0.03f64.atan()).abs() < 1e-15);
        assert_eq!(end.euler.roll, 0.0);
        let b = p.segment_spans(0.0);
        assert_eq!(b.len(), 8);
        assert!((b[2].s_end_m - b[2].s_start_m - 150.0).abs() < 1e-9);
        assert!((b[2].duration_s() - 7.5).abs() < 1e-12);
        assert_eq!(b[7].t_end, p.duration_s());
        assert_eq!((b[5].v_start_mps, b[5].v_end_mps), (20.0, 5.0));
        let b100 = p.segment_spans(100.0);
        assert!((b100[3].t_start - 100.0 - b[3].t_start).abs() < 1e-12);
        // Bank on the arc of the right curve is +atan(0.06), on the left −atan(0.04).
        let arc = p.at(b[2].t_start + 50.0 / 20.0 + 1.0);
        assert!((arc.euler.roll - 0.06f64.atan()).abs() < 1e-15);
        assert!((arc.curvature_per_m - 1.0 / 110.0).abs() < 1e-15);
        let arc2 = p.at(b[4].t_start + 30.0 / 20.0 + 0.5);
        assert!((arc2.euler.roll + 0.04f64.atan()).abs() < 1e-15);
    }

    #[test]
    fn no_op_speed_segment_has_an_empty_span() {
        let p = Profile::new(&route(
            10.0,
            vec![
                Segment::Straight { length_m: 100.0 },
                Segment::Speed {
                    to_mps: 10.0,
                    accel_mps2: 1.0,
                },
                Segment::Straight { length_m: 50.0 },
            ],
        ))
        .unwrap();
        let b = p.segment_spans(0.0);
        assert_eq!((b[1].t_start, b[1].t_end), (10.0, 10.0));
        assert_eq!((b[2].t_start, b[2].t_end), (10.0, 15.0));
        assert_eq!(p.knots(), vec![10.0]);
    }
}
