//! Reflective tape marks and the trigger's CAN events ([`crate::drivers::events`]).
//!
//! Geometry (all in the local NED frame at the mark):
//!
//! * The vehicle drives the lane centre: the truth IMU track is the lane's centre
//!   line, `imu_height_m` = `trigger_height_m` + lever_b.z above the road surface,
//!   with the body z axis normal to the road (no suspension motion).
//! * A mark at along-track distance s is a line across the lane through
//!   P = p_imu(t_s) + C_nb(t_s)·[0, 0, imu_height] (the road-surface point below the
//!   IMU when it is at s), perpendicular to the heading ψ(t_s). P and ψ are the
//!   mark's *surveyed pose* ([`TapeMark`], the `/truth/tapes` record).
//! * The photo-eye sits at `trigger_lever_b_m` from the IMU (body frame) and looks
//!   down the body z axis; its spot on the road is
//!   p_spot(t) = p_imu(t) + C_nb(t)·(lever_b + [0, 0, trigger_height]).
//! * It fires when the spot crosses the line: g(t) = (p_spot(t) − P)·[cos ψ, sin ψ, 0]
//!   changes sign, found by bracketing on the truth epochs and bisection to 1 ns.
//!   Between truth epochs the IMU position is the cubic Hermite interpolant of the
//!   truth positions and velocities, the attitude the analytic one.
//! * With a mount ([`TapeGeometry::mounted`]) the track is the vehicle reference
//!   point's, on the road (imu_height = 0), the eye sits at `trigger_lever_b_m` from
//!   the IMU in IMU axes and looks plumb down the vehicle's z axis; `C_nb` above is
//!   then the vehicle's `C_nv` (the road's frame), not the IMU's.
//!
//! Marks are numbered in along-track order from `first_id`; the frame's counter is
//! the id modulo 2¹⁶, so the decoder's unwrapped id equals [`TapeMark::id`].
//!
//! The camera sees each mark as a bright stripe across the lane ([`TapeTarget`])
//! carrying dark disks at fixed lateral offsets: the control points. Their true
//! positions lie on the mark's line in the road surface, P + C_nb(t_s)·[0, w, 0]
//! (exact, through ECEF); the record carries them as a total station would give
//! them, with independent N, E, D noise of σ = `survey_sigma_m`.

use super::camera::LocalFrame;
use super::trajectory::Trajectory;
use crate::drivers::can::CandumpLine;
use crate::drivers::dmi::AGE_UNIT_NS;
use crate::drivers::events::EventFrame;
use crate::earth::{Geodetic, wrap_pi};
use crate::gpstime::GpsTime;
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// A regular series of marks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TapeSeries {
    pub start_m: f64,
    pub spacing_m: f64,
    pub count: u32,
}

/// Where the marks are (a scenario TOML's `[tapes.layout]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TapeLayout {
    /// Single marks at these along-track distances [m].
    pub at_m: Vec<f64>,
    /// Regular series.
    pub series: Vec<TapeSeries>,
    /// Id of the first mark.
    pub first_id: u32,
}

impl Default for TapeLayout {
    fn default() -> Self {
        Self {
            at_m: Vec::new(),
            series: Vec::new(),
            first_id: 1,
        }
    }
}

impl TapeLayout {
    /// All mark distances, sorted, duplicates (within 1 mm) removed.
    pub fn distances_m(&self) -> Vec<f64> {
        let mut d: Vec<f64> = self
            .at_m
            .iter()
            .copied()
            .filter(|x| x.is_finite())
            .collect();
        for s in &self.series {
            d.extend((0..s.count).map(|k| s.start_m + f64::from(k) * s.spacing_m));
        }
        d.sort_by(f64::total_cmp);
        d.dedup_by(|a, b| (*a - *b).abs() < 1e-3);
        d
    }
}

/// What a mark looks like to the camera (a scenario TOML's `[tapes.target]`): a
/// reflective stripe across the lane, centred on the mark's line, with dark disks
/// (the surveyed control points) on its centre line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TapeTarget {
    /// Stripe extent along the road (the tape's width) [m]. Wide enough that the
    /// disks keep a bright margin of a few pixels at 30 m: the forward camera
    /// (f ≈ 3660 px, 2.3 m up) sees the road only from ~12 m ahead.
    pub stripe_width_m: f64,
    /// Stripe extent across the road (the tape's length) [m].
    pub stripe_length_m: f64,
    /// Lateral offsets of the control points from the lane centre (+ right) [m]:
    /// the seed's four points per cross-section, across the lane.
    pub points_w_m: Vec<f64>,
    /// Radius of the dark disks [m].
    pub dot_radius_m: f64,
    /// Total-station noise of each surveyed coordinate (N, E, D) [m].
    pub survey_sigma_m: f64,
}

impl Default for TapeTarget {
    fn default() -> Self {
        Self {
            stripe_width_m: 1.2,
            stripe_length_m: 3.66,
            points_w_m: vec![-1.5, -0.5, 0.5, 1.5],
            dot_radius_m: 0.2,
            survey_sigma_m: 0.002,
        }
    }
}

/// Tape-event simulation settings (a scenario TOML's `[tapes]` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TapeSimConfig {
    pub layout: TapeLayout,
    /// Photo-eye position from the IMU, body frame [m] (default: front bumper,
    /// 2.5 m ahead, 0.4 m below the IMU).
    pub trigger_lever_b_m: [f64; 3],
    /// Photo-eye height above the road [m].
    pub trigger_height_m: f64,
    pub channel: u8,
    /// Trigger-to-transmit age, mean and uniform ± jitter [s].
    pub trigger_age_s: f64,
    pub trigger_age_jitter_s: f64,
    /// Transmit-to-receive-stamp latency [s].
    pub bus_latency_s: f64,
    pub gps_week: u32,
    pub leap_seconds: i32,
    pub iface: String,
    /// The marks' appearance and survey.
    pub target: TapeTarget,
}

impl Default for TapeSimConfig {
    fn default() -> Self {
        Self {
            layout: TapeLayout::default(),
            trigger_lever_b_m: [2.5, 0.0, 0.4],
            trigger_height_m: 0.35,
            channel: 1,
            trigger_age_s: 0.002,
            trigger_age_jitter_s: 0.001,
            bus_latency_s: 0.0002,
            gps_week: 2390,
            leap_seconds: crate::gpstime::LEAP_SECONDS_2017,
            iface: "can0".into(),
            target: TapeTarget::default(),
        }
    }
}

fn geodetic_si<S: serde::Serializer>(p: &Geodetic, s: S) -> Result<S::Ok, S::Error> {
    #[derive(Serialize)]
    struct G {
        lat_rad: f64,
        lon_rad: f64,
        h_m: f64,
    }
    G {
        lat_rad: p.lat,
        lon_rad: p.lon,
        h_m: p.h,
    }
    .serialize(s)
}

/// One surveyed control point of a mark.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SurveyPoint {
    /// Lateral offset from the lane centre (+ right) [m] (the point's label).
    pub w_m: f64,
    /// Surveyed position (ellipsoidal height), with the total station's noise.
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
}

/// One mark and its surveyed pose, as written to `/truth/tapes` (JSON).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TapeMark {
    /// Event id the trigger reports for this mark.
    pub id: u32,
    /// Along-track position [m].
    pub s_m: f64,
    /// Road-surface point on the lane centre (ellipsoidal height).
    #[serde(serialize_with = "geodetic_si")]
    pub pos: Geodetic,
    /// Direction of travel across the mark, clockwise from north, (−π, π] [rad].
    pub heading_rad: f64,
    /// Orientation of the road surface at the mark, as roll (superelevation, right
    /// side down positive), pitch (grade, nose up positive) and yaw (heading) of the
    /// surface frame (x along travel, y right, z down) → NED, Tate–Bryant [rad]: the
    /// pose a survey of the mark's cross-section gives.
    pub road_rpy_rad: [f64; 3],
    /// Truth time the photo-eye crossed it [GPS s of week].
    pub t_cross_sow: f64,
    /// The control points as surveyed, in lateral order.
    pub points: Vec<SurveyPoint>,
    /// σ of each surveyed coordinate [m].
    pub survey_sigma_m: f64,
    /// Radius of the control-point disks [m].
    pub dot_radius_m: f64,
    /// `C_ns`: the mark's surface frame s (x along travel, y across to the right,
    /// z the road normal, down) → NED at `pos`; the renderer draws the stripe and
    /// the disks in it (truth, not written).
    #[serde(skip)]
    pub c_ns: Matrix3<f64>,
}

/// The simulator's result.
#[derive(Debug, Clone, Default)]
pub struct TapeSimOutput {
    /// `(log_time_unix_ns, candump line)`, one per mark crossed.
    pub frames: Vec<(i64, Vec<u8>)>,
    /// Marks crossed, in order.
    pub marks: Vec<TapeMark>,
    /// Marks of the layout that the drive never crosses.
    pub not_crossed: usize,
}

/// Truth position of the vehicle track (the IMU without a mount, else the reference
/// point) at `t` (cubic Hermite between truth epochs).
fn imu_pos_at(tr: &Trajectory, t: f64) -> Geodetic {
    let track = tr.vehicle_truth();
    let n = track.len();
    if n < 2 {
        return track
            .first()
            .map_or(Geodetic::new(0.0, 0.0, 0.0), |s| s.pos);
    }
    let dt = 1.0 / tr.imu_rate_hz;
    let k = (((t - tr.t0_sow) / dt).floor().max(0.0) as usize).min(n - 2);
    let (a, b) = (&track[k], &track[k + 1]);
    let h = b.t - a.t;
    let s = ((t - a.t) / h).clamp(0.0, 1.0);
    let (s2, s3) = (s * s, s * s * s);
    let d1 = b.pos.ned_from(&a.pos);
    let p =
        a.v_n * (h * (s3 - 2.0 * s2 + s)) + d1 * (-2.0 * s3 + 3.0 * s2) + b.v_n * (h * (s3 - s2));
    a.pos.offset_ned(&p)
}

/// Time at which the along-track distance reaches `s` (bisection; distance is
/// non-decreasing). `None` beyond the trajectory.
fn time_at_distance(tr: &Trajectory, s: f64) -> Option<f64> {
    let (mut lo, mut hi) = (tr.t0_sow, tr.t_end_sow());
    if s < tr.kinematics_at(lo).distance_m || s > tr.kinematics_at(hi).distance_m {
        return None;
    }
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if tr.kinematics_at(mid).distance_m < s {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(hi)
}

/// Where the photo-eye's spot and the road lie against the vehicle track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TapeGeometry {
    /// The photo-eye's spot on the road from the track point, vehicle axes [m].
    pub spot_v: Vector3<f64>,
    /// Depth of the road below the track point along vehicle z [m].
    pub road_depth_m: f64,
}

impl TapeGeometry {
    /// Without a mount: the track is the IMU's, the eye at `trigger_lever_b_m`
    /// looking down body z from `trigger_height_m` above the road.
    pub fn unmounted(cfg: &TapeSimConfig) -> Self {
        let lever = Vector3::from(cfg.trigger_lever_b_m);
        Self {
            spot_v: lever + Vector3::new(0.0, 0.0, cfg.trigger_height_m),
            road_depth_m: cfg.trigger_height_m + lever.z,
        }
    }

    /// With a mount: the eye at `trigger_lever_b_m` from the IMU in IMU axes, aimed
    /// plumb down the *vehicle's* z axis (it is set up against the car, not the IMU
    /// plate); the track point is the reference point on the road.
    pub fn mounted(cfg: &TapeSimConfig, m: &super::Mount) -> Self {
        let eye_v = m.imu_v + m.c_vb * Vector3::from(cfg.trigger_lever_b_m);
        Self {
            spot_v: Vector3::new(eye_v.x, eye_v.y, 0.0),
            road_depth_m: 0.0,
        }
    }

    /// The eye's height above the road [m] with a mount (its spot's depth below it).
    pub fn eye_height_m(cfg: &TapeSimConfig, m: &super::Mount) -> f64 {
        -(m.imu_v + m.c_vb * Vector3::from(cfg.trigger_lever_b_m)).z
    }
}

/// Simulates the marks of `cfg.layout` on the trajectory and the trigger's frames
/// (the geometry without a mount, [`TapeGeometry::unmounted`]).
pub fn simulate_tapes(tr: &Trajectory, cfg: &TapeSimConfig, seed: u64) -> TapeSimOutput {
    simulate_tapes_at(tr, cfg, &TapeGeometry::unmounted(cfg), seed)
}

/// [`simulate_tapes`] with the eye and road at `geometry` against the vehicle track.
pub fn simulate_tapes_at(
    tr: &Trajectory,
    cfg: &TapeSimConfig,
    geometry: &TapeGeometry,
    seed: u64,
) -> TapeSimOutput {
    let mut out = TapeSimOutput::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(5);
    // The survey draws from its own stream: the trigger's jitter stays as it was.
    let mut survey_rng = ChaCha8Rng::seed_from_u64(seed);
    survey_rng.set_stream(6);
    let imu_height = geometry.road_depth_m;
    let spot_b = geometry.spot_v;
    let dt = 1.0 / tr.imu_rate_hz;
    let (t_first, t_last) = (tr.t0_sow, tr.t_end_sow());
    let mut id = cfg.layout.first_id;
    for s in cfg.layout.distances_m() {
        let Some(t_s) = time_at_distance(tr, s) else {
            out.not_crossed += 1;
            continue;
        };
        let kin = tr.kinematics_at(t_s);
        let mark = imu_pos_at(tr, t_s).offset_ned(&(kin.c_nb * Vector3::new(0.0, 0.0, imu_height)));
        // Control points on the mark's line in the road surface (the body y axis,
        // banked with the road), exact through the mark's local Cartesian frame.
        let local = LocalFrame::new(mark);
        let sigma = cfg.target.survey_sigma_m.max(0.0);
        let points: Vec<SurveyPoint> = cfg
            .target
            .points_w_m
            .iter()
            .map(|&w| {
                let truth = local.to_geodetic(&(kin.c_nb * Vector3::new(0.0, w, 0.0)));
                let noise = Vector3::from_fn(|_, _| {
                    sigma
                        * <StandardNormal as Distribution<f64>>::sample(
                            &StandardNormal,
                            &mut survey_rng,
                        )
                });
                let p = truth.offset_ned(&noise);
                SurveyPoint {
                    w_m: w,
                    lat_rad: p.lat,
                    lon_rad: p.lon,
                    h_m: p.h,
                }
            })
            .collect();
        let psi = kin.euler.yaw;
        let u = Vector3::new(psi.cos(), psi.sin(), 0.0);
        let g = |t: f64| {
            let spot = imu_pos_at(tr, t).offset_ned(&(tr.kinematics_at(t).c_nb * spot_b));
            spot.ned_from(&mark).dot(&u)
        };
        // Bracket [a, b] with g(a) < 0 ≤ g(b), stepping over truth epochs.
        let (mut a, mut b) = (t_s, t_s);
        let mut steps = 0usize;
        while g(a) >= 0.0 && a > t_first && steps < tr.truth.len() {
            a = (a - dt).max(t_first);
            steps += 1;
        }
        while g(b) < 0.0 && b < t_last && steps < 2 * tr.truth.len() {
            b = (b + dt).min(t_last);
            steps += 1;
        }
        if !(g(a) < 0.0 && g(b) >= 0.0) {
            out.not_crossed += 1;
            continue;
        }
        // Narrow to the last a with g < 0 before b.
        while b - a > dt * 1.000_001 {
            let mid = a + dt;
            if g(mid) < 0.0 {
                a = mid;
            } else {
                b = mid;
            }
        }
        while b - a > 1e-9 {
            let mid = 0.5 * (a + b);
            if g(mid) < 0.0 {
                a = mid;
            } else {
                b = mid;
            }
        }
        let t_cross = 0.5 * (a + b);
        let jitter: f64 = rng.random_range(-1.0..1.0);
        let age = ((cfg.trigger_age_s + cfg.trigger_age_jitter_s * jitter) * 1e5)
            .round()
            .clamp(0.0, 65535.0) as u16;
        let frame = EventFrame {
            counter: id as u16,
            age_10us: age,
            channel: cfg.channel,
        };
        let t_ns = GpsTime {
            week: cfg.gps_week,
            sow: t_cross,
        }
        .to_unix_ns(cfg.leap_seconds);
        let rx = t_ns + i64::from(age) * AGE_UNIT_NS + (cfg.bus_latency_s * 1e9).round() as i64;
        let line = format!("{}\n", CandumpLine::new(None, &cfg.iface, frame.to_can()));
        out.frames.push((rx, line.into_bytes()));
        out.marks.push(TapeMark {
            id,
            s_m: s,
            pos: mark,
            heading_rad: wrap_pi(psi),
            road_rpy_rad: [kin.euler.roll, kin.euler.pitch, wrap_pi(psi)],
            t_cross_sow: t_cross,
            points,
            survey_sigma_m: sigma,
            dot_radius_m: cfg.target.dot_radius_m,
            c_ns: kin.c_nb,
        });
        id = id.wrapping_add(1);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::events::EventDecoder;
    use crate::sim::{Route, Segment, Turn, generate};

    fn route(segments: Vec<Segment>, speed: f64) -> Route {
        Route {
            name: "t".into(),
            start_lat_deg: 29.65,
            start_lon_deg: -82.32,
            start_h_m: 30.0,
            start_heading_deg: 60.0,
            start_speed_mps: speed,
            segments,
        }
    }

    #[test]
    fn crossing_times_match_the_truth_within_a_millisecond() {
        let v = 15.0;
        let tr = generate(
            &route(vec![Segment::Straight { length_m: 1500.0 }], v),
            100.0,
            200_000.0,
        )
        .unwrap();
        let cfg = TapeSimConfig {
            layout: TapeLayout {
                at_m: vec![1.0, 333.3],
                series: vec![TapeSeries {
                    start_m: 500.0,
                    spacing_m: 100.0,
                    count: 12, // 500…1600 m: the last lies beyond the 1500 m drive
                }],
                first_id: 65_530, // wraps on the wire
            },
            trigger_lever_b_m: [2.5, 0.3, 0.4],
            ..TapeSimConfig::default()
        };
        let out = simulate_tapes(&tr, &cfg, 3);
        // The mark at 1 m is crossed before the start by the bumper 2.5 m ahead.
        assert_eq!(out.marks.len(), 12, "{:?}", out.marks);
        assert_eq!(out.not_crossed, 2);
        let mut d = EventDecoder::new(200_000);
        let mut events = Vec::new();
        for (t, b) in &out.frames {
            d.push(*t, b, |e| events.push(e));
        }
        assert_eq!(events.len(), out.marks.len());
        let mut worst: f64 = 0.0;
        for (e, m) in events.iter().zip(&out.marks) {
            assert_eq!(e.id, m.id);
            // Independent truth: on a level straight at constant speed the spot
            // crosses the line when the IMU is 2.5 m short of it.
            let t_expect = tr.t0_sow + (m.s_m - 2.5) / v;
            let t_event = GpsTime::from_unix_ns(e.t_unix_ns, 18).sow;
            worst = worst.max((t_event - t_expect).abs());
            assert!((m.t_cross_sow - t_expect).abs() < 1e-6);
            // The mark lies 0.75 m below the IMU track on the road.
            let d_n = m.pos.ned_from(&imu_pos_at(&tr, tr.t0_sow + m.s_m / v));
            assert!((d_n - Vector3::new(0.0, 0.0, 0.75)).norm() < 1e-3, "{d_n}");
            assert!((m.heading_rad - 60f64.to_radians()).abs() < 1e-9);
        }
        assert!(worst < 1e-3, "worst event time error {worst}");
        eprintln!("tape events: worst time error {:.3} µs", worst * 1e6);
        assert_eq!(events.last().unwrap().id, 65_541);
        assert_eq!(d.stats.skipped_ids, 0);
        let json = serde_json::to_string(&out.marks[0]).unwrap();
        assert!(
            json.contains("\"lat_rad\"") && json.contains("\"t_cross_sow\""),
            "{json}"
        );
    }

    /// With a mounted IMU the marks lie on the road at the route's path (the
    /// reference point is on the road) and the eye, fixed to the IMU but aimed down
    /// the vehicle's z, crosses a mark when the reference point is the spot's forward
    /// offset short of it.
    #[test]
    fn a_mounted_imu_moves_the_eye_with_it() {
        let v = 12.0;
        let spec = crate::sim::InstallationSpec {
            imu_to_vehicle_rpy_deg: [0.4, 3.0, 1.0],
            ..Default::default()
        };
        let m = spec.mount();
        let tr = crate::sim::generate_mounted(
            &route(vec![Segment::Straight { length_m: 300.0 }], v),
            None,
            Some(&m),
            100.0,
            0.0,
        )
        .unwrap();
        let cfg = TapeSimConfig {
            layout: TapeLayout {
                at_m: vec![100.0, 200.0],
                ..TapeLayout::default()
            },
            ..TapeSimConfig::default()
        };
        let g = TapeGeometry::mounted(&cfg, &m);
        // 1.3 + 2.5·cos 1°·cos 3° … ahead, 2.5·sin 1° to the right.
        assert!((g.spot_v.x - (1.3 + (m.c_vb * Vector3::new(2.5, 0.0, 0.4)).x)).abs() < 1e-12);
        assert!(g.spot_v.y > 0.04 && g.spot_v.z == 0.0);
        let out = simulate_tapes_at(&tr, &cfg, &g, 1);
        assert_eq!(out.marks.len(), 2);
        for mk in &out.marks {
            let t_expect = (mk.s_m - g.spot_v.x) / v;
            assert!(
                (mk.t_cross_sow - t_expect).abs() < 1e-6,
                "{} vs {t_expect}",
                mk.t_cross_sow
            );
            // On the road at the path: no depth below the reference track.
            let on_path = crate::sim::gnss::state_at(tr.vehicle_truth(), mk.s_m / v);
            assert!(mk.pos.ned_from(&on_path.pos).norm() < 1e-6);
        }
        let h = TapeGeometry::eye_height_m(&cfg, &m);
        assert!((h - (1.0 - (m.c_vb * Vector3::new(2.5, 0.0, 0.4)).z)).abs() < 1e-12);
        // The unmounted geometry is the old one.
        let u = TapeGeometry::unmounted(&cfg);
        assert_eq!(u.road_depth_m, cfg.trigger_height_m + 0.4);
    }

    #[test]
    fn crossing_on_a_curve_is_a_root_of_the_geometry() {
        let tr = generate(
            &route(
                vec![
                    Segment::Straight { length_m: 50.0 },
                    Segment::Curve {
                        radius_m: 80.0,
                        direction: Turn::Left,
                        arc_length_m: 150.0,
                        spiral_in_m: 20.0,
                        spiral_out_m: 20.0,
                        superelevation: 0.04,
                    },
                ],
                12.0,
            ),
            100.0,
            0.0,
        )
        .unwrap();
        let cfg = TapeSimConfig {
            layout: TapeLayout {
                series: vec![TapeSeries {
                    start_m: 60.0,
                    spacing_m: 25.0,
                    count: 6,
                }],
                ..TapeLayout::default()
            },
            ..TapeSimConfig::default()
        };
        let out = simulate_tapes(&tr, &cfg, 1);
        assert_eq!(out.marks.len(), 6);
        for m in &out.marks {
            // Spot of the photo-eye at the crossing lies on the mark's line.
            let kin = tr.kinematics_at(m.t_cross_sow);
            let spot_b = Vector3::from(cfg.trigger_lever_b_m) + Vector3::new(0.0, 0.0, 0.35);
            let spot = imu_pos_at(&tr, m.t_cross_sow).offset_ned(&(kin.c_nb * spot_b));
            let u = Vector3::new(m.heading_rad.cos(), m.heading_rad.sin(), 0.0);
            assert!(spot.ned_from(&m.pos).dot(&u).abs() < 1e-6);
            // Before the IMU reaches the mark: the eye is ahead.
            assert!(kin.distance_m < m.s_m && kin.distance_m > m.s_m - 3.0);
        }
    }
}
