//! The laser profile system (the scenario's optional `[laser]` section): four
//! bumper lasers at 0, 33.25, 54.25 and 68 in from the bumper's right corner and a
//! rear laser in line with the middle one (the MPSV's, the seed's §1.3.4), each
//! measuring the range along its beam to the modelled road surface
//! ([`super::road`]).
//!
//! Each range is found by intersecting the beam — from its body-frame mount, through
//! the vehicle's true pose — with the road surface, not from the true slope: the
//! surface is the road's cross-section hung on the vehicle's track at the along-track
//! distance where the footprint lies (the track bends and the section changes along
//! the spirals), so the ranges carry what a real installation sees: the crown's
//! shape, suspension roll, the bumper's height.
//!
//! Hardware assumptions (stated, not measured): a profiler controller averages each
//! laser's kHz readings into one height per channel at `rate_hz` (default 50 Hz,
//! sampled at IMU epochs), with `noise_m` white noise per averaged height (default
//! 0.5 mm: pavement macrotexture dominates a triangulation laser's 0.05 mm
//! resolution), quantised to 20 µm on the wire, sent over a serial line received
//! `latency_s` (+ uniform jitter) after the sample. Its noise has its own random
//! stream, so enabling the lasers leaves every other device's bytes unchanged.

use super::road::{RoadSpec, RoadState};
use super::trajectory::Trajectory;
use crate::drivers::laser::LaserChannel;
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

const INCH: f64 = 0.0254;

/// The scenario's `[laser]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LaserSimConfig {
    /// Sample rate [Hz]; the IMU rate must be a whole multiple of it.
    pub rate_hz: f64,
    /// White noise of each averaged height [m, 1σ].
    pub noise_m: f64,
    /// From the sample to the host's receive time [s].
    pub latency_s: f64,
    /// Receive-time jitter on top, uniform in [0, this) [s].
    pub receive_jitter_s: f64,
    /// Bumper laser windows ahead of the IMU [m].
    pub front_x_m: f64,
    /// Bumper laser windows above the road, vehicle at rest on a level road [m].
    pub front_height_m: f64,
    /// Bumper's right corner, right of the IMU [m] (34 in: a 68 in bumper centred).
    pub right_corner_y_m: f64,
    /// Bumper lasers from the right corner [in] (the MPSV's: 0, 33.25, 54.25, 68).
    pub bumper_offsets_in: Vec<f64>,
    /// Rear laser behind the IMU (negative) [m] and its height above the road [m];
    /// it is in line with the second bumper laser (ML).
    pub rear_x_m: f64,
    pub rear_height_m: f64,
}

impl Default for LaserSimConfig {
    fn default() -> Self {
        Self {
            rate_hz: 50.0,
            noise_m: 0.0005,
            latency_s: 0.003,
            receive_jitter_s: 0.0005,
            front_x_m: 2.9,
            front_height_m: 0.40,
            right_corner_y_m: 34.0 * INCH,
            bumper_offsets_in: vec![0.0, 33.25, 54.25, 68.0],
            rear_x_m: -2.7,
            rear_height_m: 0.45,
        }
    }
}

/// Names of the bumper lasers, right to left (the seed's Fig. 16).
const BUMPER_NAMES: [&str; 4] = ["RL", "ML", "LL'", "LL"];

impl LaserSimConfig {
    pub fn validate(&self, imu_rate_hz: f64) -> Result<(), String> {
        let ratio = imu_rate_hz / self.rate_hz;
        let ok = self.rate_hz > 0.0
            && (ratio - ratio.round()).abs() < 1e-9
            && ratio >= 1.0
            && self.noise_m >= 0.0
            && self.latency_s >= 0.0
            && self.receive_jitter_s >= 0.0
            && self.front_height_m > 0.05
            && self.rear_height_m > 0.05
            && (2..crate::drivers::laser::MAX_CHANNELS).contains(&self.bumper_offsets_in.len());
        if ok {
            Ok(())
        } else {
            Err(format!(
                "laser: rate dividing the IMU rate ({imu_rate_hz} Hz), noise, latency and jitter ≥ 0, heights > 5 cm, 2 to 7 bumper lasers required; got {self:?}"
            ))
        }
    }

    /// The channels with a mounted IMU, from the IMU's centre in IMU axes (as the
    /// device record holds them): the windows at `front_x_m` / `rear_x_m` ahead of and
    /// `right_corner_y_m` … right of the IMU along the car, at their heights above the
    /// road, beams plumb down the vehicle's z axis.
    pub fn channels_mounted(&self, m: &super::Mount) -> Vec<LaserChannel> {
        self.channels_in_vehicle(m)
            .into_iter()
            .map(|c| LaserChannel {
                mount_b_m: m.lever_b(&Vector3::from(c.mount_b_m)).into(),
                beam_b: (m.c_bv() * Vector3::from(c.beam_b)).into(),
                ..c
            })
            .collect()
    }

    /// [`LaserSimConfig::channels_mounted`] from the vehicle reference point in
    /// vehicle axes (what the simulation traces from the vehicle track).
    fn channels_in_vehicle(&self, m: &super::Mount) -> Vec<LaserChannel> {
        self.channels(0.0)
            .into_iter()
            .map(|c| {
                let [x, y, z] = c.mount_b_m;
                LaserChannel {
                    mount_b_m: [m.imu_v.x + x, m.imu_v.y + y, z],
                    ..c
                }
            })
            .collect()
    }

    /// The channels as installed on a van whose IMU is `imu_height_m` above the
    /// road: bumper lasers right to left, then the rear laser.
    pub fn channels(&self, imu_height_m: f64) -> Vec<LaserChannel> {
        let down = [0.0, 0.0, 1.0];
        let y = |off_in: f64| self.right_corner_y_m - off_in * INCH;
        let mut c: Vec<LaserChannel> = self
            .bumper_offsets_in
            .iter()
            .enumerate()
            .map(|(i, &off)| LaserChannel {
                name: BUMPER_NAMES
                    .get(i)
                    .map_or_else(|| format!("B{i}"), |s| (*s).to_owned()),
                mount_b_m: [self.front_x_m, y(off), imu_height_m - self.front_height_m],
                beam_b: down,
                bumper: true,
            })
            .collect();
        let ml = self.bumper_offsets_in.get(1).copied().unwrap_or(0.0);
        c.push(LaserChannel {
            name: "rear".into(),
            mount_b_m: [self.rear_x_m, y(ml), imu_height_m - self.rear_height_m],
            beam_b: down,
            bumper: false,
        });
        c
    }
}

/// One laser sample: the true ranges, the measured ones and the road under the bumper.
#[derive(Debug, Clone, PartialEq)]
pub struct LaserSample {
    /// Sample time [s of week] (an IMU epoch).
    pub t: f64,
    /// Index of that epoch in the trajectory.
    pub epoch: usize,
    pub counter: u32,
    /// Ranges along each beam, true and with noise [m]; `None`: no surface found.
    pub true_m: Vec<Option<f64>>,
    pub measured_m: Vec<Option<f64>>,
    /// Along-track distance of the bumper footprints [m] and the road there.
    pub bumper_distance_m: f64,
    pub road: RoadState,
    /// The lane's cross-slope there (Eq. 3-2, + falls to the right) [m/m].
    pub lane_slope: f64,
}

/// Everything the laser simulator produced.
#[derive(Debug, Clone, Default)]
pub struct LaserSimOutput {
    pub channels: Vec<LaserChannel>,
    pub samples: Vec<LaserSample>,
}

/// The vehicle's track near one epoch, in the local NED frame at the vehicle.
struct Track<'a> {
    traj: &'a Trajectory,
    road: &'a RoadSpec,
    imu_height_m: f64,
    /// Index of the epoch the frame is centred on.
    k: usize,
}

/// Horizontal unit vector along heading ψ and the 3-D tangent at grade γ.
fn tangent(psi: f64, gamma: f64) -> Vector3<f64> {
    Vector3::new(
        gamma.cos() * psi.cos(),
        gamma.cos() * psi.sin(),
        -gamma.sin(),
    )
}

impl Track<'_> {
    /// IMU position (local NED) and heading, grade at along-track distance `s`:
    /// cubic Hermite between the truth epochs around it (tangents from the
    /// velocities), straight on along the end attitude beyond the run.
    fn imu_at(&self, s: f64) -> (Vector3<f64>, f64, f64) {
        let tr = &self.traj;
        let track = tr.vehicle_truth();
        let origin = &track[self.k].pos;
        let d = &tr.distance_m;
        let last = d.len() - 1;
        let angles = |t: f64| {
            let e = tr.kinematics_at(t).euler;
            (e.yaw, e.pitch)
        };
        let end = |i: usize| {
            let (psi, gamma) = angles(track[i].t);
            let p = track[i].pos.ned_from(origin) + tangent(psi, gamma) * (s - d[i]);
            (p, psi, gamma)
        };
        if s <= d[0] {
            return end(0);
        }
        if s >= d[last] {
            return end(last);
        }
        // First epoch past s; stops make equal distances, which this skips.
        let j = d.partition_point(|&x| x <= s).clamp(1, last);
        let i = j - 1;
        let (a, b) = (&track[i], &track[j]);
        let f = (s - d[i]) / (d[j] - d[i]);
        let h = b.t - a.t;
        let (pa, pb) = (a.pos.ned_from(origin), b.pos.ned_from(origin));
        let (f2, f3) = (f * f, f * f * f);
        let p = pa * (2.0 * f3 - 3.0 * f2 + 1.0)
            + a.v_n * (h * (f3 - 2.0 * f2 + f))
            + pb * (3.0 * f2 - 2.0 * f3)
            + b.v_n * (h * (f3 - f2));
        let (psi, gamma) = angles(a.t + f * h);
        (p, psi, gamma)
    }

    /// Down coordinate of the road surface below the horizontal point `p` (local
    /// NED; its down component is ignored), and the along-track distance there.
    fn surface_down(&self, p: &Vector3<f64>, s_guess: f64) -> (f64, f64, RoadState) {
        let mut s = s_guess;
        let mut lateral = 0.0;
        let mut track_down = 0.0;
        for _ in 0..8 {
            let (imu, psi, gamma) = self.imu_at(s);
            // The road point under the van's centreline: the body's down axis with
            // the road's roll (no suspension roll), the IMU's height below the IMU.
            let r = self.traj.profile.road_at_distance(s);
            let phi = self.road.wheel_slope(&r).0.atan();
            let c = crate::attitude::Euler::new(phi, gamma, psi).to_dcm();
            let t = imu + c * Vector3::new(0.0, 0.0, self.imu_height_m);
            let dp = p - t;
            let along = dp.x * psi.cos() + dp.y * psi.sin();
            lateral = -dp.x * psi.sin() + dp.y * psi.cos();
            track_down = t.z;
            if along.abs() < 1e-9 {
                break;
            }
            s += along / gamma.cos();
        }
        let r = self.traj.profile.road_at_distance(s);
        let d = self.road.van_offset_m();
        let down = track_down + self.road.drop_m(&r, d + lateral) - self.road.drop_m(&r, d);
        (down, s, r)
    }

    /// Range along the beam from `mount` (local NED) in direction `u` to the road,
    /// and the along-track distance of the footprint.
    fn range(&self, mount: &Vector3<f64>, u: &Vector3<f64>, s_guess: f64) -> Option<(f64, f64)> {
        if u.z < 0.2 {
            return None;
        }
        let mut r = 0.0;
        let mut s = s_guess;
        for _ in 0..20 {
            let p = mount + u * r;
            let (down, s_new, _) = self.surface_down(&p, s);
            s = s_new;
            let res = down - p.z;
            r += res / u.z;
            if res.abs() < 1e-9 {
                return Some((r, s));
            }
        }
        None
    }
}

/// Simulates the lasers over `traj` on `road`; `seed` drives the noise only.
/// `imu_height_m` is the IMU's height above the road without a mount; with one
/// (`traj.mount`) the channels come from the mounted IMU
/// ([`LaserSimConfig::channels_mounted`], also the returned channels), traced from
/// the vehicle reference point on the road.
pub fn simulate_laser(
    traj: &Trajectory,
    road: &RoadSpec,
    cfg: &LaserSimConfig,
    imu_height_m: f64,
    seed: u64,
) -> Result<LaserSimOutput, String> {
    cfg.validate(traj.imu_rate_hz)?;
    let (traced, channels) = match &traj.mount {
        Some(m) => (cfg.channels_in_vehicle(m), cfg.channels_mounted(m)),
        None => (cfg.channels(imu_height_m), cfg.channels(imu_height_m)),
    };
    let imu_height_m = traj.road_depth_m(imu_height_m);
    let step = (traj.imu_rate_hz / cfg.rate_hz).round() as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, cfg.noise_m).map_err(|e| e.to_string())?;
    let track = traj.vehicle_truth();
    let mut samples = Vec::with_capacity(track.len() / step + 1);
    let mut counter = 0u32;
    for k in (0..track.len()).step_by(step) {
        let st = &track[k];
        let c_nb: Matrix3<f64> = st.q_nb.to_rotation_matrix().into_inner();
        let track = Track {
            traj,
            road,
            imu_height_m,
            k,
        };
        let mut true_m = Vec::with_capacity(channels.len());
        let mut bumper_s = Vec::new();
        for ch in &traced {
            let mount = c_nb * Vector3::from(ch.mount_b_m);
            let u = c_nb * Vector3::from(ch.beam_b).normalize();
            let got = track.range(&mount, &u, traj.distance_m[k] + ch.mount_b_m[0]);
            if let (true, Some((_, s))) = (ch.bumper, got) {
                bumper_s.push(s);
            }
            true_m.push(got.map(|g| g.0));
        }
        let measured_m = true_m
            .iter()
            .map(|r| r.map(|r| r + noise.sample(&mut rng)))
            .collect();
        let bumper_distance_m = if bumper_s.is_empty() {
            traj.distance_m[k] + cfg.front_x_m
        } else {
            bumper_s.iter().sum::<f64>() / bumper_s.len() as f64
        };
        let r = traj.profile.road_at_distance(bumper_distance_m);
        samples.push(LaserSample {
            t: st.t,
            epoch: k,
            counter,
            true_m,
            measured_m,
            bumper_distance_m,
            road: r,
            lane_slope: road.lane_slope(&r),
        });
        counter = counter.wrapping_add(1);
    }
    Ok(LaserSimOutput { channels, samples })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::sim::road::CrownShape;
    use crate::sim::route::{Route, Segment, Turn};
    use crate::sim::trajectory::generate_on_road;

    fn route(segments: Vec<Segment>) -> Route {
        Route {
            name: "laser".into(),
            start_lat_deg: 29.65,
            start_lon_deg: -82.32,
            start_h_m: 30.0,
            start_heading_deg: 20.0,
            start_speed_mps: 20.0,
            segments,
        }
    }

    #[test]
    fn on_a_planar_lane_the_beams_stand_square_to_it() {
        // Van centred in lane 1 of a planar 2 % crown: its wheels, body and beams
        // are square to the lane, so every range is the window's height.
        let road = RoadSpec::default();
        let tr = generate_on_road(
            &route(vec![Segment::Straight { length_m: 200.0 }]),
            Some(&road),
            200.0,
            1000.0,
        )
        .unwrap();
        assert!((tr.kinematics_at(1005.0).euler.roll - 0.02f64.atan()).abs() < 1e-15);
        let cfg = LaserSimConfig {
            noise_m: 0.0,
            ..Default::default()
        };
        let out = simulate_laser(&tr, &road, &cfg, 1.0, 1).unwrap();
        assert_eq!(out.samples.len(), tr.truth.len().div_ceil(4));
        for s in &out.samples {
            for (r, ch) in s.true_m.iter().zip(&out.channels) {
                let want = if ch.bumper { 0.40 } else { 0.45 };
                assert!((r.unwrap() - want).abs() < 1e-7, "{} {r:?}", ch.name);
            }
            assert!((s.lane_slope - 0.02).abs() < 1e-15);
        }
    }

    /// With a mounted IMU (turned 3° in pitch, 1° in yaw) the windows stay at their
    /// heights above the road and the beams plumb in the vehicle: the same ranges as
    /// the square van's; the device record gives the windows and beams from the
    /// mounted IMU in its own axes, which put them back at the same places.
    #[test]
    fn a_mounted_imu_keeps_the_lasers_on_the_vehicle() {
        let road = RoadSpec::default();
        let r = route(vec![Segment::Straight { length_m: 200.0 }]);
        let spec = crate::sim::InstallationSpec {
            imu_to_vehicle_rpy_deg: [0.5, 3.0, 1.0],
            ..Default::default()
        };
        let m = spec.mount();
        let tr = crate::sim::generate_mounted(&r, Some(&road), Some(&m), 200.0, 1000.0).unwrap();
        let cfg = LaserSimConfig {
            noise_m: 0.0,
            ..Default::default()
        };
        let out = simulate_laser(&tr, &road, &cfg, 1.0, 1).unwrap();
        for s in &out.samples[5..] {
            for (r, ch) in s.true_m.iter().zip(&out.channels) {
                let want = if ch.bumper { 0.40 } else { 0.45 };
                assert!((r.unwrap() - want).abs() < 1e-7, "{} {r:?}", ch.name);
            }
        }
        for (ch, v) in out.channels.iter().zip(cfg.channels_in_vehicle(&m)) {
            let back = m.imu_v + m.c_vb * Vector3::from(ch.mount_b_m);
            assert!((back - Vector3::from(v.mount_b_m)).norm() < 1e-12);
            assert!((m.c_vb * Vector3::from(ch.beam_b) - Vector3::z()).norm() < 1e-12);
        }
        // The bumper is ahead of the IMU by front_x, the IMU ahead of the axle.
        assert!((cfg.channels_in_vehicle(&m)[0].mount_b_m[0] - 1.3 - cfg.front_x_m).abs() < 1e-12);
    }

    #[test]
    fn a_parabolic_crown_and_a_superelevated_arc_shape_the_ranges() {
        let road = RoadSpec {
            crown: CrownShape::Parabolic,
            ..Default::default()
        };
        let tr = generate_on_road(
            &route(vec![
                Segment::Straight { length_m: 50.0 },
                Segment::Curve {
                    radius_m: 200.0,
                    direction: Turn::Left,
                    arc_length_m: 100.0,
                    spiral_in_m: 40.0,
                    spiral_out_m: 40.0,
                    superelevation: 0.06,
                },
            ]),
            Some(&road),
            200.0,
            1000.0,
        )
        .unwrap();
        let cfg = LaserSimConfig {
            noise_m: 0.0,
            ..Default::default()
        };
        let out = simulate_laser(&tr, &road, &cfg, 1.0, 1).unwrap();
        // On the tangent the crown curves up towards the crown line (left): relative
        // to a body square to the wheel secant, the outer lasers see the surface
        // closer than the middle ones by the parabola's sagitta, k·(y² − ȳ²).
        let s = &out.samples[10];
        let k = road.cross_slope / road.lane_width_m;
        let r: Vec<f64> = s.true_m.iter().map(|r| r.unwrap()).collect();
        let y: Vec<f64> = out.channels.iter().map(|c| c.mount_b_m[1]).collect();
        let c = 1.0 / (1.0 + 0.02f64.powi(2)).sqrt();
        for i in 0..4 {
            let want = 0.40 + k * y[i] * y[i] * c;
            assert!((r[i] - want).abs() < 2e-5, "{i}: {} vs {want}", r[i]);
        }
        // On the arc the section is planar at −6 %: the bumper lasers see a line.
        let arc = out
            .samples
            .iter()
            .find(|s| s.road.blend == 1.0 && s.bumper_distance_m > 120.0)
            .unwrap();
        assert!((arc.lane_slope + 0.06).abs() < 1e-12);
        let r: Vec<f64> = arc.true_m[..4].iter().map(|r| r.unwrap()).collect();
        let slope01 = (r[0] - r[1]) / (y[0] - y[1]);
        let slope23 = (r[2] - r[3]) / (y[2] - y[3]);
        assert!((slope01 - slope23).abs() < 1e-4, "{slope01} {slope23}");
    }
}
