//! NMEA 0183 receiver simulator: timed serial bursts of RMC, VTG, GGA and GST from a
//! truth trajectory, with outages and the degraded fixes around them.
//!
//! Per epoch t = m/`rate_hz` (GPS seconds of week of the truth):
//!
//! * truth antenna position and velocity from [`simulate_gnss`] without noise:
//!   p_ant = p_imu + C_nb·lever_b, v_ant = v_n + C_nb(ω_nb^b × lever_b), taken at
//!   t − `solution_latency_s` (a receiver whose time tag lags its solution; 0 by
//!   default);
//! * a degradation factor f ≥ 1: 1 in the open, rising linearly to
//!   `degrade_max_factor` over `degrade_before_s` before each outage and falling back
//!   over `degrade_after_s` after it (re-acquisition is slower than loss). HDOP is
//!   `hdop`·f (rounded to the printed 0.01), satellites fall linearly from
//!   `satellites` to `degraded_min_satellites`;
//! * position error per NED axis with σ_N = σ_E = HDOP·UERE/√2 and
//!   σ_D = `vdop_per_hdop`·HDOP·UERE (the same model as the decoder's
//!   [`FixPolicy`](crate::drivers::nmea::FixPolicy)). Its variance is split into a white part and,
//!   with `correlated_fraction` > 0, a first-order Gauss–Markov part of correlation
//!   time `correlation_time_s` (unit-variance process scaled by the epoch's σ), so
//!   the marginal σ is exactly the one GST reports and per-epoch χ² tests hold; with
//!   the correlated part the errors are not white in time, which a filter treating
//!   them as white will feel (default 0: white);
//! * velocity error per horizontal axis σ = HDOP·`velocity_uere_mps`/√2, reported
//!   through SOG/COG (so at standstill the course is noise, as real receivers do);
//! * inside an outage [start, end): quality 0 / status V with empty fields, except
//!   for the central `silent_fraction` of the window, where the receiver sends
//!   nothing (both happen in tunnels).
//!
//! Noise is drawn for every epoch slot, in or out of outages, from one ChaCha stream,
//! so the result is a deterministic function of the seed and adding an outage changes
//! no other epoch's noise.
//!
//! Output: one burst per sentence, `(log_time_unix_ns, bytes)`, received at the
//! epoch's time + `latency_s` ± uniform `latency_jitter_s` + the serial time of the
//! characters sent so far in that epoch (10 bits per character at `baud`).
//! Formatting precision: time hhmmss.ss, lat/lon ddmm.mmmmmmm (0.2 mm), altitude and
//! geoid separation mm, HDOP 0.01, GST 1 mm, SOG 0.001 kn, COG 0.01°. The `nmea`
//! crate only parses; the formatter here is ours.

use super::gnss::{GnssSimConfig, simulate_gnss};
use crate::drivers::nmea::{KNOT_MPS, finish_sentence};
use crate::earth::Geodetic;
use crate::gpstime::GpsTime;
use crate::ins::NavState;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Receiver simulation settings (a scenario TOML's `[nmea]` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NmeaSimConfig {
    /// Epoch rate [Hz] (1 or 10 typically); epochs at whole multiples of 1/rate.
    pub rate_hz: f64,
    /// Talker id (`GN` multi-constellation, `GP` GPS only).
    pub talker: String,
    /// GPS week of the trajectory's seconds of week.
    pub gps_week: u32,
    /// GPS − UTC [s].
    pub leap_seconds: i32,
    /// Antenna phase centre from the IMU in the body frame [m] (x fwd, y right, z down).
    pub lever_b_m: [f64; 3],
    /// GGA fix quality in the open (1 GPS, 2 DGPS, 4 RTK …).
    pub quality: u8,
    /// User equivalent range error [m].
    pub uere_m: f64,
    /// HDOP in the open.
    pub hdop: f64,
    /// VDOP / HDOP.
    pub vdop_per_hdop: f64,
    /// Satellites used in the open.
    pub satellites: u32,
    /// Velocity range-rate error equivalent [m/s]: σ_v per horizontal axis = HDOP·this/√2.
    pub velocity_uere_mps: f64,
    /// Share of the position error variance in a Gauss–Markov component (0–1).
    pub correlated_fraction: f64,
    /// Its correlation time [s].
    pub correlation_time_s: f64,
    /// Geoid height above the ellipsoid, constant over the drive [m]
    /// (MSL altitude = h − N). −28 m is EGM96 around Gainesville, FL.
    pub geoid_sep_m: f64,
    /// Outage windows [start, end) [GPS s of week].
    pub outages: Vec<(f64, f64)>,
    /// Central fraction of each outage with no sentences at all (0–1).
    pub silent_fraction: f64,
    /// Degraded span before and after each outage [s].
    pub degrade_before_s: f64,
    pub degrade_after_s: f64,
    /// HDOP and σ factor at an outage's edge.
    pub degrade_max_factor: f64,
    /// Satellites at an outage's edge.
    pub degraded_min_satellites: u32,
    /// Receive time after the time of validity, mean [s] and uniform ± jitter [s].
    pub latency_s: f64,
    pub latency_jitter_s: f64,
    /// Serial line speed [bit/s] (10 bits per character).
    pub baud: u32,
    /// Send GST and VTG (RMC and GGA are always sent).
    pub gst: bool,
    pub vtg: bool,
    /// The receiver's time tag lags its solution: the epoch tagged t reports the
    /// antenna's position and velocity at t − this [s] (a different thing from
    /// `latency_s`, the bytes' arrival after the epoch).
    #[serde(skip_serializing_if = "super::is_zero")]
    pub solution_latency_s: f64,
}

impl Default for NmeaSimConfig {
    fn default() -> Self {
        Self {
            rate_hz: 10.0,
            talker: "GN".into(),
            gps_week: 2390,
            leap_seconds: crate::gpstime::LEAP_SECONDS_2017,
            lever_b_m: [0.0, 0.0, -1.5],
            quality: 1,
            uere_m: 1.0,
            hdop: 0.9,
            vdop_per_hdop: 1.6,
            satellites: 14,
            velocity_uere_mps: 0.1,
            correlated_fraction: 0.0,
            correlation_time_s: 60.0,
            geoid_sep_m: -28.0,
            outages: Vec::new(),
            silent_fraction: 0.5,
            degrade_before_s: 10.0,
            degrade_after_s: 20.0,
            degrade_max_factor: 4.0,
            degraded_min_satellites: 4,
            latency_s: 0.05,
            latency_jitter_s: 0.01,
            baud: 115_200,
            gst: true,
            vtg: true,
            solution_latency_s: 0.0,
        }
    }
}

impl NmeaSimConfig {
    /// A consumer receiver (single-frequency code solution, no corrections; u-blox
    /// M8/M9 standalone class): 10 Hz, GPS fix quality 1, UERE 2.5 m at HDOP 0.85 —
    /// σ 1.5 m per horizontal axis (2.1 m horizontal RMS) and 3.4 m vertical — with
    /// 70 % of the variance correlated over 60 s, slower velocity (0.15 m/s UERE);
    /// it still reports an honest GST.
    pub fn consumer() -> Self {
        Self {
            rate_hz: 10.0,
            quality: 1,
            uere_m: 2.5,
            hdop: 0.85,
            satellites: 12,
            velocity_uere_mps: 0.15,
            correlated_fraction: 0.7,
            correlation_time_s: 60.0,
            ..Self::default()
        }
    }

    /// A named profile: `default` (a DGPS-class receiver) or `consumer`.
    pub fn profile(name: &str) -> Option<Self> {
        match name {
            "default" => Some(Self::default()),
            "consumer" => Some(Self::consumer()),
            _ => None,
        }
    }
}

/// What the receiver did at one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpochKind {
    /// A fix (degraded when `factor` > 1).
    Fix,
    /// In an outage: sentences with quality 0 and empty fields.
    NoFix,
    /// In an outage's silent part: nothing sent.
    Silent,
}

/// Truth of one simulated epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NmeaSimEpoch {
    /// Time of validity [GPS s of week].
    pub t: f64,
    pub kind: EpochKind,
    /// Truth antenna position and velocity (NED).
    pub antenna: Geodetic,
    pub v_n: Vector3<f64>,
    /// Position error added, NED [m], and its σ (as reported in GST) [m].
    pub error_ned: Vector3<f64>,
    pub sigma_ned: Vector3<f64>,
    /// Horizontal velocity error added (N, E) [m/s] and its σ per axis.
    pub error_v_ne: [f64; 2],
    pub sigma_v: f64,
    /// Degradation factor, HDOP and satellites reported.
    pub factor: f64,
    pub hdop: f64,
    pub satellites: u32,
}

/// The simulator's result.
#[derive(Debug, Clone, Default)]
pub struct NmeaSimOutput {
    /// `(log_time_unix_ns, bytes)`, one burst per sentence, in time order.
    pub bursts: Vec<(i64, Vec<u8>)>,
    /// Truth per epoch slot (also the silent ones).
    pub epochs: Vec<NmeaSimEpoch>,
}

impl NmeaSimConfig {
    fn outage_at(&self, t: f64) -> Option<EpochKind> {
        self.outages.iter().find_map(|&(a, b)| {
            (a <= t && t < b).then(|| {
                let margin = 0.5 * (1.0 - self.silent_fraction.clamp(0.0, 1.0)) * (b - a);
                if t >= a + margin && t < b - margin {
                    EpochKind::Silent
                } else {
                    EpochKind::NoFix
                }
            })
        })
    }

    /// Degradation factor at `t` (1 in the open).
    pub fn factor_at(&self, t: f64) -> f64 {
        let mut closeness: f64 = 0.0;
        for &(a, b) in &self.outages {
            let c = if t < a && self.degrade_before_s > 0.0 {
                1.0 - (a - t) / self.degrade_before_s
            } else if t >= b && self.degrade_after_s > 0.0 {
                1.0 - (t - b) / self.degrade_after_s
            } else {
                0.0
            };
            closeness = closeness.max(c);
        }
        1.0 + (self.degrade_max_factor - 1.0).max(0.0) * closeness.clamp(0.0, 1.0)
    }
}

/// `ddmm.mmmmmmm` (`dddmm.mmmmmmm` with `deg_digits` 3) and the hemisphere letter.
fn angle_field(out: &mut String, deg: f64, deg_digits: usize, pos: char, neg: char) {
    // Integer units of 1e-7 arc-minute: no 60.0000000 from rounding.
    let total = (deg.abs() * 60.0 * 1e7).round() as u64;
    let (d, m) = (total / 600_000_000, total % 600_000_000);
    let _ = write!(
        out,
        "{d:0deg_digits$}{:02}.{:07},{}",
        m / 10_000_000,
        m % 10_000_000,
        if deg < 0.0 { neg } else { pos }
    );
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample(StandardNormal)
}

fn normal3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(normal(rng), normal(rng), normal(rng))
}

/// Simulates the receiver's output for `truth` (sorted, constant epoch interval).
pub fn simulate_nmea(truth: &[NavState], cfg: &NmeaSimConfig, seed: u64) -> NmeaSimOutput {
    let mut out = NmeaSimOutput::default();
    let clean = simulate_gnss(
        truth,
        &GnssSimConfig {
            rate_hz: cfg.rate_hz,
            sigma_ned_m: [0.0; 3],
            lever_b_m: cfg.lever_b_m,
            outages: Vec::new(),
            with_velocity: true,
            sigma_vel_mps: [0.0; 3],
            solution_latency_s: cfg.solution_latency_s,
            ..GnssSimConfig::default()
        },
        0,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(3);
    let c = cfg.correlated_fraction.clamp(0.0, 1.0);
    let mut gm = Vector3::zeros();
    let mut t_prev: Option<f64> = None;
    let char_ns = 10.0e9 / f64::from(cfg.baud.max(1));
    let talker: String = cfg.talker.chars().take(2).collect();

    for fix in &clean {
        let t = fix.t;
        // Draws for every slot, in a fixed order.
        let white = normal3(&mut rng);
        let drive = normal3(&mut rng);
        let vel = [normal(&mut rng), normal(&mut rng)];
        let jitter_u: f64 = rng.random_range(-1.0..1.0);
        let phi = match t_prev {
            Some(tp) if cfg.correlation_time_s > 0.0 => (-(t - tp) / cfg.correlation_time_s).exp(),
            _ => 0.0,
        };
        gm = gm * phi + drive * (1.0 - phi * phi).sqrt();
        t_prev = Some(t);

        let factor = cfg.factor_at(t);
        let hdop = ((cfg.hdop * factor) * 100.0).round() / 100.0;
        let span = (cfg.degrade_max_factor - 1.0).max(f64::EPSILON);
        let lost = (f64::from(cfg.satellites.saturating_sub(cfg.degraded_min_satellites))
            * (factor - 1.0)
            / span)
            .round() as u32;
        let satellites = cfg.satellites.saturating_sub(lost);
        let s_h = hdop * cfg.uere_m / std::f64::consts::SQRT_2;
        let sigma_ned = Vector3::new(s_h, s_h, cfg.vdop_per_hdop * hdop * cfg.uere_m);
        let unit = white * (1.0 - c).sqrt() + gm * c.sqrt();
        let error_ned = unit.component_mul(&sigma_ned);
        let sigma_v = hdop * cfg.velocity_uere_mps / std::f64::consts::SQRT_2;
        let error_v_ne = [vel[0] * sigma_v, vel[1] * sigma_v];
        let kind = cfg.outage_at(t).unwrap_or(EpochKind::Fix);
        let v_n = fix.v_n.unwrap_or_default();
        out.epochs.push(NmeaSimEpoch {
            t,
            kind,
            antenna: fix.pos,
            v_n,
            error_ned,
            sigma_ned,
            error_v_ne,
            sigma_v,
            factor,
            hdop,
            satellites,
        });
        if kind == EpochKind::Silent {
            continue;
        }

        // UTC of the epoch, rounded to the printed 10 ms.
        let unix_ns = GpsTime {
            week: cfg.gps_week,
            sow: t,
        }
        .to_unix_ns(cfg.leap_seconds);
        let cs = (unix_ns + 5_000_000).div_euclid(10_000_000);
        let (secs, centis) = (cs.div_euclid(100), cs.rem_euclid(100));
        let dt = chrono::DateTime::from_timestamp(secs, 0).unwrap_or_default();
        let time = format!("{}.{centis:02}", dt.format("%H%M%S"));
        let date = dt.format("%d%m%y").to_string();

        let mut sentences: Vec<String> = Vec::with_capacity(4);
        if kind == EpochKind::Fix {
            let p = fix.pos.offset_ned(&error_ned);
            let mut ll = String::new();
            angle_field(&mut ll, p.lat.to_degrees(), 2, 'N', 'S');
            ll.push(',');
            angle_field(&mut ll, p.lon.to_degrees(), 3, 'E', 'W');
            let (vn, ve) = (v_n.x + error_v_ne[0], v_n.y + error_v_ne[1]);
            let sog = vn.hypot(ve);
            let cog = ve.atan2(vn).to_degrees().rem_euclid(360.0);
            let (sog_kn, sog_kmh) = (sog / KNOT_MPS, sog * 3.6);
            let mode = if cfg.quality == 2 { 'D' } else { 'A' };
            sentences.push(format!(
                "${talker}RMC,{time},A,{ll},{sog_kn:.3},{cog:.2},{date},,,{mode}"
            ));
            if cfg.vtg {
                sentences.push(format!(
                    "${talker}VTG,{cog:.2},T,,M,{sog_kn:.3},N,{sog_kmh:.3},K,{mode}"
                ));
            }
            sentences.push(format!(
                "${talker}GGA,{time},{ll},{},{satellites:02},{hdop:.2},{:.3},M,{:.3},M,,",
                cfg.quality,
                p.h - cfg.geoid_sep_m,
                cfg.geoid_sep_m
            ));
            if cfg.gst {
                sentences.push(format!(
                    "${talker}GST,{time},{:.3},{:.3},{:.3},0.0,{:.3},{:.3},{:.3}",
                    cfg.uere_m * factor,
                    sigma_ned.x,
                    sigma_ned.y,
                    sigma_ned.x,
                    sigma_ned.y,
                    sigma_ned.z
                ));
            }
        } else {
            sentences.push(format!("${talker}RMC,{time},V,,,,,,,{date},,,N"));
            if cfg.vtg {
                sentences.push(format!("${talker}VTG,,T,,M,,N,,K,N"));
            }
            sentences.push(format!("${talker}GGA,{time},,,,,0,00,99.99,,,,,,"));
            if cfg.gst {
                sentences.push(format!("${talker}GST,{time},,,,,,,"));
            }
        }
        let first_ns = unix_ns as f64 + (cfg.latency_s + cfg.latency_jitter_s * jitter_u) * 1e9;
        let mut chars = 0usize;
        for mut s in sentences {
            finish_sentence(&mut s);
            chars += s.len();
            let rx = (first_ns + chars as f64 * char_ns).round() as i64;
            out.bursts.push((rx, s.into_bytes()));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::nmea::{FixPolicy, NmeaDecoder, NmeaDecoderConfig};
    use crate::sim::{Route, Segment, generate};

    fn straight(duration_s: f64, speed: f64) -> crate::sim::Trajectory {
        let route = Route {
            name: "s".into(),
            start_lat_deg: 29.65,
            start_lon_deg: -82.32,
            start_h_m: 30.0,
            start_heading_deg: 60.0,
            start_speed_mps: speed,
            segments: vec![Segment::Straight {
                length_m: duration_s * speed,
            }],
        };
        generate(&route, 100.0, 345_600.0).unwrap()
    }

    fn decode(out: &NmeaSimOutput) -> (Vec<crate::drivers::nmea::NmeaEpoch>, NmeaDecoder) {
        let mut d = NmeaDecoder::new(NmeaDecoderConfig::default());
        let mut eps = Vec::new();
        for (t, b) in &out.bursts {
            d.push(*t, b, |e| eps.push(e));
        }
        d.flush(|e| eps.push(e));
        (eps, d)
    }

    #[test]
    fn config_defaults_and_toml() {
        let c: NmeaSimConfig = toml::from_str("rate_hz = 1.0\noutages = [[10.0, 40.0]]\n").unwrap();
        assert_eq!(c.rate_hz, 1.0);
        assert_eq!(c.outages, vec![(10.0, 40.0)]);
        assert_eq!(c.uere_m, NmeaSimConfig::default().uere_m);
        assert!(toml::from_str::<NmeaSimConfig>("rate = 1.0").is_err());
    }

    #[test]
    fn angle_fields_round_without_carry_errors() {
        let mut s = String::new();
        angle_field(&mut s, 48.0 + 7.038 / 60.0, 2, 'N', 'S');
        assert_eq!(s, "4807.0380000,N");
        s.clear();
        angle_field(&mut s, -(11.0 + 59.999_999_99 / 60.0), 3, 'E', 'W');
        assert_eq!(s, "01200.0000000,W");
    }

    /// Encode → decode: every fix epoch comes back with the right time, position to
    /// the print resolution, and σ; GST σ matches the empirical error over ≥ 1000
    /// epochs, in the open and in degraded spans; outages give no fix.
    #[test]
    fn gst_sigma_is_honest_and_round_trip_is_exact() {
        let tr = straight(400.0, 15.0);
        let t0 = tr.t0_sow;
        let cfg = NmeaSimConfig {
            outages: vec![(t0 + 100.0, t0 + 130.0), (t0 + 250.0, t0 + 260.0)],
            ..NmeaSimConfig::default()
        };
        let out = simulate_nmea(&tr.truth, &cfg, 11);
        assert_eq!(out.epochs.len(), 4001);
        let (eps, dec) = decode(&out);
        let st = dec.stats;
        assert_eq!(
            (
                st.checksum_errors,
                st.malformed,
                st.unknown_types,
                st.overlong,
                st.truncated
            ),
            (0, 0, 0, 0, 0)
        );
        let sent = out
            .epochs
            .iter()
            .filter(|e| e.kind != EpochKind::Silent)
            .count();
        assert_eq!(eps.len(), sent);
        let no_fix = out
            .epochs
            .iter()
            .filter(|e| e.kind == EpochKind::NoFix)
            .count();
        assert_eq!(st.epochs_without_fix as usize, no_fix);
        assert!(no_fix > 50 && sent < 4001 - 100);

        let policy = FixPolicy {
            min_satellites: 0,
            max_hdop: 99.0,
            ..FixPolicy::default()
        };
        let mut z2 = [Vec::new(), Vec::new()]; // open, degraded: (e/σ)² per axis
        let mut zv = Vec::new();
        for e in &eps {
            let gps = e.gps.unwrap();
            let truth = out
                .epochs
                .iter()
                .find(|s| (s.t - gps.sow).abs() < 1e-6)
                .unwrap();
            assert_eq!(gps.week, cfg.gps_week);
            assert!(
                (gps.sow - truth.t).abs() < 1e-9,
                "time {} vs {}",
                gps.sow,
                truth.t
            );
            let lat = (e.rx_unix_ns - gps.to_unix_ns(18)) as f64 * 1e-9;
            // 50 ± 10 ms plus ~25 ms for four sentences at 115200 Bd.
            assert!(lat > 0.04 && lat < 0.09, "latency {lat}");
            match (truth.kind, e.to_gnss_fix(&policy)) {
                (EpochKind::Fix, Some(f)) => {
                    let err = f.pos.ned_from(&truth.antenna);
                    assert!(
                        (err - truth.error_ned).norm() < 2e-3,
                        "{err} vs {}",
                        truth.error_ned
                    );
                    assert!((f.sigma_ned - truth.sigma_ned).norm() < 1e-3);
                    let slot = usize::from(truth.factor > 1.0);
                    for i in 0..3 {
                        z2[slot].push((err[i] / f.sigma_ned[i]).powi(2));
                    }
                    let v = f.v_n.unwrap();
                    for i in 0..2 {
                        zv.push(((v[i] - truth.v_n[i]) / f.sigma_v_ned[i]).powi(2));
                    }
                }
                (EpochKind::NoFix, None) => {}
                (k, f) => panic!("{k:?} at {} gave {f:?}", truth.t),
            }
        }
        for (name, z) in [("open", &z2[0]), ("degraded", &z2[1]), ("velocity", &zv)] {
            let n = z.len() as f64;
            let mean = z.iter().sum::<f64>() / n;
            // E[z²] = 1, sd of the mean √(2/n).
            eprintln!("{name}: mean (e/σ)² = {mean:.4} over {n} axis-samples");
            assert!(n >= 1000.0, "{name}: {n} samples");
            assert!(
                (mean - 1.0).abs() < 4.0 * (2.0 / n).sqrt(),
                "{name}: mean z² {mean} over {n}"
            );
        }
        // Deterministic.
        assert_eq!(simulate_nmea(&tr.truth, &cfg, 11).bursts, out.bursts);
    }

    /// The time tag lags the solution by τ: the decoded fix tagged t is the antenna's
    /// position at t − τ (v·τ back along the track), its receive time unchanged in
    /// kind (the serial latency comes on top of the tag, not of the solution).
    #[test]
    fn solution_latency_reports_the_antenna_where_it_was() {
        let (v, tau) = (25.0, 0.08);
        let tr = straight(30.0, v);
        let cfg = NmeaSimConfig {
            uere_m: 1e-6,
            velocity_uere_mps: 1e-6,
            ..NmeaSimConfig::default()
        };
        let late_cfg = NmeaSimConfig {
            solution_latency_s: tau,
            ..cfg.clone()
        };
        let now = simulate_nmea(&tr.truth, &cfg, 4);
        let late = simulate_nmea(&tr.truth, &late_cfg, 4);
        let (eps_now, _) = decode(&now);
        let (eps_late, _) = decode(&late);
        assert_eq!(eps_now.len(), eps_late.len());
        let dir = Vector3::new(60f64.to_radians().cos(), 60f64.to_radians().sin(), 0.0);
        let policy = FixPolicy::default();
        for (a, b) in eps_late.iter().zip(&eps_now).skip(1) {
            assert_eq!(a.gps.unwrap().sow, b.gps.unwrap().sow);
            let (fa, fb) = (
                a.to_gnss_fix(&policy).unwrap(),
                b.to_gnss_fix(&policy).unwrap(),
            );
            let d = fa.pos.ned_from(&fb.pos);
            // Printed to 1e-7 arc-minute (0.2 mm) and mm in height.
            assert!((d + dir * (v * tau)).norm() < 2e-3, "{d}");
        }
        assert!(
            toml::to_string(&cfg)
                .unwrap()
                .find("solution_latency")
                .is_none()
        );
        assert!(
            toml::to_string(&late_cfg)
                .unwrap()
                .contains("solution_latency_s = 0.08")
        );
    }

    #[test]
    fn consumer_profile() {
        let c = NmeaSimConfig::consumer();
        let s_h = c.hdop * c.uere_m / std::f64::consts::SQRT_2;
        assert!((s_h - 1.5).abs() < 0.01, "{s_h}");
        assert!((1.5..=3.0).contains(&(s_h * std::f64::consts::SQRT_2)));
        assert_eq!((c.rate_hz, c.quality), (10.0, 1));
        assert_eq!(NmeaSimConfig::profile("consumer").as_ref(), Some(&c));
        // The text path's consumer receiver has the same σ and correlation.
        let g = crate::sim::GnssSimConfig::consumer();
        assert!((g.sigma_ned_m[0] - s_h).abs() < 0.01);
        assert!((g.sigma_ned_m[2] - c.vdop_per_hdop * c.hdop * c.uere_m).abs() < 0.01);
        assert_eq!(
            (g.correlated_fraction, g.correlation_time_s),
            (c.correlated_fraction, c.correlation_time_s)
        );
    }

    #[test]
    fn degradation_ramps_and_silence() {
        let cfg = NmeaSimConfig {
            outages: vec![(100.0, 140.0)],
            ..NmeaSimConfig::default()
        };
        assert_eq!(cfg.factor_at(50.0), 1.0);
        assert!((cfg.factor_at(95.0) - 2.5).abs() < 1e-12);
        assert!((cfg.factor_at(150.0) - 2.5).abs() < 1e-12);
        assert_eq!(cfg.outage_at(100.0), Some(EpochKind::NoFix));
        assert_eq!(cfg.outage_at(115.0), Some(EpochKind::Silent));
        assert_eq!(cfg.outage_at(130.0), Some(EpochKind::NoFix));
        assert_eq!(cfg.outage_at(140.0), None);
    }

    /// Interleaves `garbage` (with `$` removed, so it cannot start a sentence) between
    /// the bursts and splits the stream at `cuts`.
    fn garbled(
        bursts: &[(i64, Vec<u8>)],
        garbage: &[Vec<u8>],
        cuts: &[usize],
    ) -> Vec<(i64, Vec<u8>)> {
        let mut stream = Vec::new();
        for (k, (t, b)) in bursts.iter().enumerate() {
            if let Some(g) = garbage.get(k % garbage.len().max(1)) {
                // Garbage ends in a newline so it cannot glue onto the next sentence
                // as a tail (real noise between sentences sits after their CRLF).
                stream.extend(g.iter().filter(|&&c| c != b'$').map(|&c| (*t, c)));
                stream.push((*t, b'\n'));
            }
            stream.extend(b.iter().map(|&c| (*t, c)));
        }
        let mut out = Vec::new();
        let mut i = 0;
        let mut k = 0;
        while i < stream.len() {
            let n = cuts[k % cuts.len()].clamp(1, stream.len() - i);
            let chunk: Vec<u8> = stream[i..i + n].iter().map(|x| x.1).collect();
            out.push((stream[i + n - 1].0, chunk));
            i += n;
            k += 1;
        }
        out
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]
        /// Simulated bytes with garbage between sentences, cut anywhere: the same
        /// epochs come out as from the clean stream, and the garbage is counted.
        #[test]
        fn round_trip_through_garbage_and_chunking(
            seed in 0u64..1000,
            garbage in proptest::collection::vec(proptest::collection::vec(proptest::prelude::any::<u8>(), 0..40), 0..8),
            cuts in proptest::collection::vec(1usize..200, 1..20),
        ) {
            let tr = straight(12.0, 10.0);
            let cfg = NmeaSimConfig {
                outages: vec![(tr.t0_sow + 4.0, tr.t0_sow + 6.0)],
                degrade_before_s: 2.0,
                degrade_after_s: 2.0,
                ..NmeaSimConfig::default()
            };
            let out = simulate_nmea(&tr.truth, &cfg, seed);
            let (clean, _) = decode(&out);
            let noisy = NmeaSimOutput {
                bursts: garbled(&out.bursts, &garbage, &cuts),
                epochs: Vec::new(),
            };
            let (got, d) = decode(&noisy);
            let strip = |e: &crate::drivers::nmea::NmeaEpoch| crate::drivers::nmea::NmeaEpoch { rx_unix_ns: 0, ..*e };
            let a: Vec<_> = clean.iter().map(strip).collect();
            let b: Vec<_> = got.iter().map(strip).collect();
            proptest::prop_assert_eq!(a, b);
            let st = d.stats;
            proptest::prop_assert_eq!(st.checksum_errors + st.malformed + st.overlong, 0);
            let n_garbage: usize = (0..out.bursts.len())
                .filter_map(|k| garbage.get(k % garbage.len().max(1)))
                .map(|g| g.iter().filter(|&&c| c != b'$' && c != b'\r' && c != b'\n').count())
                .sum();
            proptest::prop_assert_eq!(st.garbage_bytes as usize, n_garbage);
        }
    }
}
