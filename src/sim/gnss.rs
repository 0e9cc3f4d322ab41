//! GNSS antenna fixes from a truth trajectory: lever arm, white or partly
//! time-correlated noise, a solution latency, outages.

use crate::attitude::rotvec_from_quat;
use crate::ins::NavState;
use crate::measurement::GnssFix;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// GNSS simulation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GnssSimConfig {
    /// Fix rate [Hz]; fixes fall on whole multiples of 1/rate in GPS seconds of week
    /// that coincide (within 1 µs) with a truth epoch.
    pub rate_hz: f64,
    /// 1σ white position noise along north, east, down [m]; also reported as
    /// `GnssFix::sigma_ned`.
    pub sigma_ned_m: [f64; 3],
    /// Antenna phase centre relative to the IMU, in the body frame [m]
    /// (x forward, y right, z down: the default [0, 0, −1.5] is 1.5 m above).
    pub lever_b_m: [f64; 3],
    /// Outage windows [start, end) in GPS seconds of week: no fix with
    /// start ≤ t < end is produced.
    pub outages: Vec<(f64, f64)>,
    /// Also report the antenna velocity (NED).
    pub with_velocity: bool,
    /// 1σ white velocity noise along north, east, down [m/s] (with `with_velocity`).
    pub sigma_vel_mps: [f64; 3],
    /// Share c of the position error variance in a first-order Gauss–Markov part of
    /// correlation time `correlation_time_s` (the rest, 1 − c, white), so the marginal
    /// σ stays `sigma_ned_m` (the NMEA simulator's model); 0: white.
    #[serde(skip_serializing_if = "super::is_zero")]
    pub correlated_fraction: f64,
    pub correlation_time_s: f64,
    /// The receiver's time tag lags its solution: a fix tagged t is the antenna's
    /// position (and velocity) at t − `solution_latency_s` [s] (0: none).
    #[serde(skip_serializing_if = "super::is_zero")]
    pub solution_latency_s: f64,
}

impl Default for GnssSimConfig {
    fn default() -> Self {
        Self {
            rate_hz: 1.0,
            sigma_ned_m: [0.6, 0.6, 1.0],
            lever_b_m: [0.0, 0.0, -1.5],
            outages: Vec::new(),
            with_velocity: false,
            sigma_vel_mps: [0.05, 0.05, 0.1],
            correlated_fraction: 0.0,
            correlation_time_s: 60.0,
            solution_latency_s: 0.0,
        }
    }
}

impl GnssSimConfig {
    /// A consumer receiver (single-frequency, code-only, no corrections; u-blox M8/M9
    /// standalone class): 10 Hz, 1σ 1.5 m per horizontal axis (2.1 m horizontal
    /// RMS, CEP ≈ 2.5 m) and 3.4 m vertical, 70 % of the variance correlated over
    /// 60 s (multipath, ionosphere, the receiver's own smoothing) — the
    /// [`NmeaSimConfig::consumer`](super::NmeaSimConfig::consumer) figures.
    pub fn consumer() -> Self {
        Self {
            rate_hz: 10.0,
            sigma_ned_m: [1.5, 1.5, 3.4],
            sigma_vel_mps: [0.1, 0.1, 0.2],
            correlated_fraction: 0.7,
            correlation_time_s: 60.0,
            ..Self::default()
        }
    }

    /// A named profile: `default` (the DGPS-class default) or `consumer`.
    pub fn profile(name: &str) -> Option<Self> {
        match name {
            "default" => Some(Self::default()),
            "consumer" => Some(Self::consumer()),
            _ => None,
        }
    }

    /// Whether `t` [s of week] falls inside one of the outage windows.
    pub fn in_outage(&self, t: f64) -> bool {
        self.outages.iter().any(|&(a, b)| a <= t && t < b)
    }
}

/// ω_nb^b at truth epoch `k` [rad/s] from the attitude history: central difference
/// of `q_nb` (one-sided at the ends), log(q_nb(k−1)⁻¹ q_nb(k+1)) / (t_{k+1} − t_{k−1}).
fn omega_nb_b(truth: &[NavState], k: usize) -> Vector3<f64> {
    if truth.len() < 2 {
        return Vector3::zeros();
    }
    let (a, b) = (k.saturating_sub(1), (k + 1).min(truth.len() - 1));
    let dq = truth[a].q_nb.inverse() * truth[b].q_nb;
    rotvec_from_quat(&dq) / (truth[b].t - truth[a].t)
}

/// The truth at `t` between epochs: position by cubic Hermite from the epochs'
/// positions and velocities, velocity linear, attitude by SLERP (at 200 Hz all well
/// below a micrometre and a microradian). Clamped to the record.
pub(crate) fn state_at(truth: &[NavState], t: f64) -> NavState {
    let n = truth.len();
    let (t_first, t_last) = (truth[0].t, truth[n - 1].t);
    let dt = (t_last - t_first) / (n - 1).max(1) as f64;
    let t = t.clamp(t_first, t_last);
    let k = (((t - t_first) / dt).floor().max(0.0) as usize).min(n.saturating_sub(2));
    let (a, b) = (&truth[k], &truth[(k + 1).min(n - 1)]);
    let h = b.t - a.t;
    if h <= 0.0 {
        return NavState { t, ..*a };
    }
    let s = ((t - a.t) / h).clamp(0.0, 1.0);
    let (s2, s3) = (s * s, s * s * s);
    let d = b.pos.ned_from(&a.pos);
    let p =
        a.v_n * (h * (s3 - 2.0 * s2 + s)) + d * (-2.0 * s3 + 3.0 * s2) + b.v_n * (h * (s3 - s2));
    NavState {
        t,
        pos: a.pos.offset_ned(&p),
        v_n: a.v_n.lerp(&b.v_n, s),
        q_nb: crate::attitude::slerp(&a.q_nb, &b.q_nb, s),
    }
}

/// Simulates GNSS fixes of the antenna.
///
/// For every fix time t = m/`rate_hz` (m integer) that coincides with a truth epoch
/// and lies outside every outage window:
/// * position: IMU position moved by the lever arm C_nb·l_b (NED) and by white noise
///   N(0, σ_ned²) per NED axis, via [`Geodetic::offset_ned`](crate::earth::Geodetic::offset_ned);
/// * `sigma_ned` = the configured σ;
/// * with `with_velocity`: v_n + C_nb(ω_nb^b × l_b) + white noise, where ω_nb^b is
///   taken from the truth attitude by central differences;
/// * with `correlated_fraction` c > 0 the unit noise is √(1−c)·white + √c·g, g a
///   unit-variance first-order Gauss–Markov process (time constant
///   `correlation_time_s`) on its own stream, scaled by σ;
/// * with `solution_latency_s` τ the antenna state is the truth's at t − τ
///   (interpolated between epochs), the fix still tagged t.
///
/// `fix.t` is exactly m/rate. Deterministic in `seed`; the position and velocity noise
/// come from separate ChaCha streams, and noise is drawn for every fix slot (also
/// those in outages), so adding an outage or switching velocity on changes no other
/// fix. `truth` must be sorted by time at a constant epoch interval (as from
/// [`generate`](super::generate)).
pub fn simulate_gnss(truth: &[NavState], cfg: &GnssSimConfig, seed: u64) -> Vec<GnssFix> {
    let mut fixes = Vec::new();
    if truth.len() < 2 || !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0) {
        return fixes;
    }
    let (t_first, t_last) = (truth[0].t, truth[truth.len() - 1].t);
    let dt = (t_last - t_first) / (truth.len() - 1) as f64;
    let period = 1.0 / cfg.rate_hz;
    let mut pos_rng = ChaCha8Rng::seed_from_u64(seed);
    pos_rng.set_stream(1);
    let mut vel_rng = ChaCha8Rng::seed_from_u64(seed);
    vel_rng.set_stream(2);
    // The correlated part's driving noise: its own stream, so the white draws stay.
    let mut gm_rng = ChaCha8Rng::seed_from_u64(seed);
    gm_rng.set_stream(3);
    let c = cfg.correlated_fraction.clamp(0.0, 1.0);
    let mut gm = Vector3::zeros();
    let mut t_prev: Option<f64> = None;
    let sigma = Vector3::from(cfg.sigma_ned_m);
    let sigma_v = Vector3::from(cfg.sigma_vel_mps);
    let lever_b = Vector3::from(cfg.lever_b_m);
    let normal3 = |rng: &mut ChaCha8Rng| {
        Vector3::new(
            rng.sample::<f64, _>(StandardNormal),
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
        )
    };

    let m_first = (t_first * cfg.rate_hz - 1e-6).ceil() as i64;
    let m_last = (t_last * cfg.rate_hz + 1e-6).floor() as i64;
    for m in m_first..=m_last {
        let t = m as f64 * period;
        let k = ((t - t_first) / dt).round();
        if k < 0.0 || k as usize >= truth.len() {
            continue;
        }
        let k = k as usize;
        if (truth[k].t - t).abs() > 1e-6 {
            continue; // no truth epoch at this fix time
        }
        let white = normal3(&mut pos_rng);
        let noise = if c > 0.0 {
            let phi = match t_prev {
                Some(tp) if cfg.correlation_time_s > 0.0 => {
                    (-(t - tp) / cfg.correlation_time_s).exp()
                }
                _ => 0.0,
            };
            gm = gm * phi + normal3(&mut gm_rng) * (1.0 - phi * phi).sqrt();
            t_prev = Some(t);
            (white * (1.0 - c).sqrt() + gm * c.sqrt()).component_mul(&sigma)
        } else {
            white.component_mul(&sigma)
        };
        let noise_v = normal3(&mut vel_rng).component_mul(&sigma_v);
        if cfg.in_outage(t) {
            continue;
        }
        let s = if cfg.solution_latency_s != 0.0 {
            state_at(truth, t - cfg.solution_latency_s)
        } else {
            truth[k]
        };
        let kw = if cfg.solution_latency_s != 0.0 {
            (((s.t - t_first) / dt).round().max(0.0) as usize).min(truth.len() - 1)
        } else {
            k
        };
        let lever_n = s.q_nb * lever_b;
        let pos = s.pos.offset_ned(&(lever_n + noise));
        let v_n = cfg
            .with_velocity
            .then(|| s.v_n + s.q_nb * omega_nb_b(truth, kw).cross(&lever_b) + noise_v);
        fixes.push(GnssFix {
            t,
            pos,
            sigma_ned: sigma,
            v_n,
            sigma_v_ned: sigma_v,
        });
    }
    fixes
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::attitude::Euler;
    use crate::earth::Geodetic;
    use crate::sim::{Route, Segment, Turn, generate};
    use nalgebra::Matrix3;

    /// Stationary truth at `rate` Hz starting at `t0` with attitude `e`.
    fn still(t0: f64, rate: f64, n: usize, e: Euler) -> Vec<NavState> {
        let pos = Geodetic::from_degrees(29.65, -82.32, 30.0);
        (0..n)
            .map(|k| NavState {
                t: t0 + k as f64 / rate,
                pos,
                v_n: Vector3::zeros(),
                q_nb: e.to_quaternion(),
            })
            .collect()
    }

    fn quiet() -> GnssSimConfig {
        GnssSimConfig {
            sigma_ned_m: [0.0; 3],
            sigma_vel_mps: [0.0; 3],
            ..GnssSimConfig::default()
        }
    }

    #[test]
    fn defaults() {
        let c = GnssSimConfig::default();
        assert_eq!(c.rate_hz, 1.0);
        assert_eq!(c.sigma_ned_m, [0.6, 0.6, 1.0]);
        assert_eq!(c.lever_b_m, [0.0, 0.0, -1.5]);
        assert!(c.outages.is_empty() && !c.with_velocity);
        let parsed: GnssSimConfig =
            toml::from_str("rate_hz = 5.0\noutages = [[10.0, 70.0]]\n").unwrap();
        assert_eq!(parsed.rate_hz, 5.0);
        assert_eq!(parsed.outages, vec![(10.0, 70.0)]);
        assert_eq!(parsed.sigma_ned_m, c.sigma_ned_m);
    }

    #[test]
    fn fixes_fall_on_whole_multiples_of_the_period() {
        // 200 Hz truth starting at a fractional second.
        let truth = still(100_000.3, 200.0, 2000, Euler::default());
        let fixes = simulate_gnss(&truth, &GnssSimConfig::default(), 1);
        let times: Vec<f64> = fixes.iter().map(|f| f.t).collect();
        assert_eq!(
            times,
            (100_001..=100_010).map(f64::from).collect::<Vec<_>>()
        );
        let five = simulate_gnss(
            &truth,
            &GnssSimConfig {
                rate_hz: 5.0,
                ..GnssSimConfig::default()
            },
            1,
        );
        assert_eq!(five.len(), 50);
        assert!(
            five.iter()
                .all(|f| (f.t * 5.0 - (f.t * 5.0).round()).abs() < 1e-9)
        );
        // Truth epochs that never coincide with a whole second give no fixes.
        let off = still(50.001, 2.0, 100, Euler::default());
        assert!(simulate_gnss(&off, &GnssSimConfig::default(), 1).is_empty());
        assert!(simulate_gnss(&truth[..1], &GnssSimConfig::default(), 1).is_empty());
    }

    #[test]
    fn noise_statistics_and_determinism() {
        let truth = still(0.0, 1.0, 20_000, Euler::from_degrees(0.0, 0.0, 40.0));
        let cfg = GnssSimConfig {
            lever_b_m: [0.0; 3],
            ..GnssSimConfig::default()
        };
        let fixes = simulate_gnss(&truth, &cfg, 77);
        assert_eq!(fixes.len(), 20_000);
        let errs: Vec<Vector3<f64>> = fixes
            .iter()
            .map(|f| f.pos.ned_from(&truth[0].pos))
            .collect();
        let n = errs.len() as f64;
        let mean = errs.iter().sum::<Vector3<f64>>() / n;
        let var = errs
            .iter()
            .map(|e| (e - mean).component_mul(&(e - mean)))
            .sum::<Vector3<f64>>()
            / (n - 1.0);
        for i in 0..3 {
            let sd = var[i].sqrt();
            assert!(
                (sd / cfg.sigma_ned_m[i] - 1.0).abs() < 0.05,
                "axis {i}: σ {sd}"
            );
            assert!(
                mean[i].abs() < 4.0 * cfg.sigma_ned_m[i] / n.sqrt(),
                "axis {i}: mean {}",
                mean[i]
            );
        }
        // North and east noise are uncorrelated.
        let cov_ne = errs
            .iter()
            .map(|e| (e.x - mean.x) * (e.y - mean.y))
            .sum::<f64>()
            / (n - 1.0);
        assert!((cov_ne / (var.x * var.y).sqrt()).abs() < 0.05);
        assert!(
            fixes
                .iter()
                .all(|f| f.sigma_ned == Vector3::new(0.6, 0.6, 1.0) && f.v_n.is_none())
        );
        assert_eq!(simulate_gnss(&truth, &cfg, 77), fixes);
        let other = simulate_gnss(&truth, &cfg, 78);
        assert!(other.iter().zip(&fixes).all(|(a, b)| a.pos != b.pos));
        // Switching velocity on leaves the position noise unchanged.
        let with_v = simulate_gnss(
            &truth,
            &GnssSimConfig {
                with_velocity: true,
                ..cfg.clone()
            },
            77,
        );
        assert!(
            with_v
                .iter()
                .zip(&fixes)
                .all(|(a, b)| a.pos == b.pos && a.v_n.is_some())
        );
    }

    /// C_nb = Rz(yaw) Ry(pitch) Rx(roll), written out independently.
    fn c_nb_closed_form(e: Euler) -> Matrix3<f64> {
        let (sr, cr) = e.roll.sin_cos();
        let (sp, cp) = e.pitch.sin_cos();
        let (sy, cy) = e.yaw.sin_cos();
        let rz = Matrix3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
        let ry = Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
        let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
        rz * ry * rx
    }

    #[test]
    fn lever_arm_geometry() {
        // Level: the default antenna is 1.5 m straight above the IMU.
        let level = still(0.0, 1.0, 3, Euler::from_degrees(0.0, 0.0, 70.0));
        let f = simulate_gnss(&level, &quiet(), 1);
        assert!((f[0].pos.h - level[0].pos.h - 1.5).abs() < 1e-9);
        assert!(f[0].pos.ned_from(&level[0].pos).xy().norm() < 1e-9);
        // Tilted, with a general lever arm.
        let e = Euler::from_degrees(5.0, -3.0, 120.0);
        let tilted = still(0.0, 1.0, 3, e);
        let lever = [0.3, -0.2, -1.5];
        let f = simulate_gnss(
            &tilted,
            &GnssSimConfig {
                lever_b_m: lever,
                ..quiet()
            },
            1,
        );
        let expect = c_nb_closed_form(e) * Vector3::from(lever);
        let got = f[1].pos.ned_from(&tilted[1].pos);
        assert!((got - expect).norm() < 1e-8, "{got} vs {expect}");
        // Roll right (right side down) leans the roof, and an antenna above the IMU,
        // to the right: east for a north heading, by 1.5·sin 10°.
        let rolled = still(0.0, 1.0, 3, Euler::from_degrees(10.0, 0.0, 0.0));
        let f = simulate_gnss(&rolled, &quiet(), 1);
        let d = f[0].pos.ned_from(&rolled[0].pos);
        assert!((d.y - 1.5 * 10f64.to_radians().sin()).abs() < 1e-8, "{d}");
    }

    #[test]
    fn lever_arm_velocity_on_a_circle() {
        let (v, radius) = (15.0, 60.0);
        let route = Route {
            name: "c".into(),
            start_lat_deg: 29.65,
            start_lon_deg: -82.32,
            start_h_m: 30.0,
            start_heading_deg: 0.0,
            start_speed_mps: v,
            segments: vec![Segment::Curve {
                radius_m: radius,
                direction: Turn::Right,
                arc_length_m: 300.0,
                spiral_in_m: 0.0,
                spiral_out_m: 0.0,
                superelevation: 0.0,
            }],
        };
        let tr = generate(&route, 100.0, 0.0).unwrap();
        let lever = [2.0, 0.0, -1.0];
        let cfg = GnssSimConfig {
            lever_b_m: lever,
            with_velocity: true,
            ..quiet()
        };
        let fixes = simulate_gnss(&tr.truth, &cfg, 3);
        assert_eq!(fixes.len(), 21);
        let r = v / radius;
        for f in &fixes[1..] {
            let k = tr.epoch_index(f.t).unwrap();
            let s = &tr.truth[k];
            // ω_nb^b = [0, 0, r], ω × l = [0, 2r, 0]: on a right turn the antenna 2 m
            // ahead of the IMU also moves to the right (body +y) at 2r.
            let expect = s.v_n + s.q_nb * Vector3::new(0.0, 2.0 * r, 0.0);
            assert!(
                (f.v_n.unwrap() - expect).norm() < 1e-6,
                "{} vs {expect}",
                f.v_n.unwrap()
            );
            assert_eq!(f.sigma_v_ned, Vector3::zeros());
        }
        // Antenna speed on a circle of radius √(R² + 2²) about the same centre.
        let speed = fixes[5].v_n.unwrap().norm();
        assert!((speed - r * (radius * radius + 4.0).sqrt()).abs() < 1e-6);
    }

    /// A receiver whose time tag lags its solution by τ: on a straight at v the fix
    /// tagged t lies v·τ behind the antenna's position at t, exactly where the
    /// antenna was at t − τ; the tags stay on the whole seconds.
    #[test]
    fn solution_latency_shifts_the_fix_back_along_the_track() {
        let v = 20.0;
        let route = Route {
            name: "s".into(),
            start_lat_deg: 29.65,
            start_lon_deg: -82.32,
            start_h_m: 30.0,
            start_heading_deg: 30.0,
            start_speed_mps: v,
            segments: vec![Segment::Straight { length_m: 400.0 }],
        };
        let tr = generate(&route, 200.0, 1000.0).unwrap();
        for tau in [0.05, 0.0333, 0.12] {
            let cfg = GnssSimConfig {
                solution_latency_s: tau,
                with_velocity: true,
                ..quiet()
            };
            let late = simulate_gnss(&tr.truth, &cfg, 1);
            let now = simulate_gnss(&tr.truth, &quiet(), 1);
            assert_eq!(late.len(), now.len());
            let dir = Vector3::new(30f64.to_radians().cos(), 30f64.to_radians().sin(), 0.0);
            for (a, b) in late.iter().zip(&now).skip(1) {
                assert_eq!(a.t, b.t, "tags unchanged");
                let d = a.pos.ned_from(&b.pos);
                assert!((d + dir * (v * tau)).norm() < 1e-6, "τ {tau}: {d}");
                assert!((a.v_n.unwrap() - dir * v).norm() < 1e-9);
            }
        }
    }

    /// The correlated share: the marginal σ is the configured one, the lag-1
    /// correlation at 1 Hz is c·e^{−1/τ}, the white draws are those of the white
    /// model (so switching it on changes only the error, deterministically).
    #[test]
    fn correlated_error_has_the_configured_share_and_time() {
        let truth = still(0.0, 1.0, 40_000, Euler::default());
        let (c, tau) = (0.7, 30.0);
        let cfg = GnssSimConfig {
            lever_b_m: [0.0; 3],
            correlated_fraction: c,
            correlation_time_s: tau,
            ..GnssSimConfig::consumer()
        };
        let cfg = GnssSimConfig {
            rate_hz: 1.0,
            ..cfg
        };
        let fixes = simulate_gnss(&truth, &cfg, 5);
        assert_eq!(fixes, simulate_gnss(&truth, &cfg, 5));
        let e: Vec<f64> = fixes
            .iter()
            .map(|f| f.pos.ned_from(&truth[0].pos).y / cfg.sigma_ned_m[1])
            .collect();
        let n = e.len() as f64;
        let var = e.iter().map(|x| x * x).sum::<f64>() / n;
        let lag1 = e.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / (n - 1.0) / var;
        eprintln!(
            "correlated GNSS error: σ ratio {:.3}, lag-1 ρ {lag1:.3}",
            var.sqrt()
        );
        // 40 000 samples of a process correlated over 30 s: ~1300 independent ones.
        assert!((var.sqrt() - 1.0).abs() < 0.08, "σ ratio {}", var.sqrt());
        assert!((lag1 - c * (-1.0 / tau).exp()).abs() < 0.05, "ρ₁ {lag1}");
        // The white part keeps the white model's draws: what is left over is the
        // correlated part alone, smooth from fix to fix.
        let white = simulate_gnss(
            &truth,
            &GnssSimConfig {
                correlated_fraction: 0.0,
                ..cfg.clone()
            },
            5,
        );
        let g: Vec<f64> = fixes
            .iter()
            .zip(&white)
            .map(|(a, b)| {
                let (ea, eb) = (a.pos.ned_from(&truth[0].pos), b.pos.ned_from(&truth[0].pos));
                (ea.y - (1.0 - c).sqrt() * eb.y) / (c.sqrt() * cfg.sigma_ned_m[1])
            })
            .collect();
        let var_g = g.iter().map(|x| x * x).sum::<f64>() / n;
        let rho_g = g.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / (n - 1.0) / var_g;
        assert!(
            (rho_g - (-1.0 / tau).exp()).abs() < 0.01,
            "ρ₁ of the GM part {rho_g}"
        );
    }

    #[test]
    fn profiles() {
        let c = GnssSimConfig::consumer();
        assert_eq!(c.rate_hz, 10.0);
        let h = c.sigma_ned_m[0].hypot(c.sigma_ned_m[1]);
        assert!((1.5..=3.0).contains(&h), "horizontal σ {h}");
        assert!(c.correlated_fraction > 0.5);
        assert_eq!(GnssSimConfig::profile("consumer"), Some(c));
        assert!(GnssSimConfig::profile("rtk").is_none());
        // A profile-free config serialises as before (no new keys).
        let text = toml::to_string(&GnssSimConfig::default()).unwrap();
        assert!(!text.contains("solution_latency") && !text.contains("correlated"));
    }

    #[test]
    fn outages_are_respected() {
        let truth = still(1000.0, 10.0, 2001, Euler::default());
        let base = simulate_gnss(&truth, &GnssSimConfig::default(), 9);
        assert_eq!(base.len(), 201);
        let cfg = GnssSimConfig {
            outages: vec![(1010.0, 1070.0), (1100.5, 1130.2)],
            ..GnssSimConfig::default()
        };
        let cut = simulate_gnss(&truth, &cfg, 9);
        assert!(
            cut.iter()
                .all(|f| !(1010.0..1070.0).contains(&f.t) && !(1100.5..1130.2).contains(&f.t))
        );
        // [start, end): 1010…1069 and 1101…1130 are dropped, 1070 is kept.
        assert_eq!(cut.len(), 201 - 60 - 30);
        assert!(cut.iter().any(|f| f.t == 1070.0) && cut.iter().any(|f| f.t == 1009.0));
        // Fixes outside the windows are bit-identical to those of the run without.
        for f in &cut {
            assert_eq!(Some(f), base.iter().find(|b| b.t == f.t));
        }
        assert!(cfg.in_outage(1010.0) && !cfg.in_outage(1070.0));
    }
}
