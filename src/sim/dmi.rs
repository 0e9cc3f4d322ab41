//! DMI (wheel encoder) simulator: candump lines of the 0x310 frame
//! ([`crate::drivers::dmi`]) from the truth along-track distance.
//!
//! * Latch times at whole multiples of 1/`rate_hz` in GPS seconds of week within the
//!   trajectory; the distance there is the route's analytic along-track distance
//!   ([`Trajectory::kinematics_at`], the same function `Trajectory::distance_m`
//!   samples at the truth epochs).
//! * Ticks = ⌊s·(1 + ε)·`ticks_per_m`⌋ (quantization: whole ticks, floor, as a counter
//!   that has not yet seen the next edge), ε the scale-factor error: `scale_error_ppm`
//!   when given, else drawn from N(0, `scale_sigma_ppm`²) with the seed (tyre wear,
//!   pressure and load change the rolling radius by some 0.1 %). The count on the wire
//!   is `initial_count` + ticks, wrapping in 32 bits.
//! * Default 1000 ticks/m: a 1 mm resolution survey DMI (e.g. a 2000-line quadrature
//!   encoder on a ≈ 2 m circumference wheel, counting both edges of one channel).
//! * Each frame is sent after a latch age `latch_age_s` ± uniform
//!   `latch_age_jitter_s` (quantized to the frame's 10 µs units) and received
//!   `bus_latency_s` later; frames may be dropped with `drop_probability` (the
//!   sequence counter still advances, so the decoder counts the gap).
//!
//! The wheel and the installation's errors (all off by default, so a scenario that
//! does not name them gives the bytes it gave before):
//!
//! * On a wheel ([`simulate_dmi_on_wheel`], the installation's `dmi_wheel_v_m`): the
//!   distance is the wheel contact point's rolled distance along the vehicle's x,
//!   s_w = s_R + (∫ω_ev^v dt × p_w)_x ([`Trajectory::point_distance_m`]) — in a turn
//!   of radius R the wheel a track half-width b inside travels (R − b)/R of the
//!   centre's distance, the outside one (R + b)/R.
//! * Tyre scale with slow drift: ε(t) = ε₀ + ε_GM(t) + ε_warm·(1 − e^{−t/τ_warm}),
//!   ε_GM a first-order Gauss–Markov process of σ `scale_drift_ppm` and time constant
//!   `scale_drift_tau_s` (pressure and load), ε_warm the tyre's warm-up growth of its
//!   rolling radius (`warmup_ppm` over `warmup_tau_s`, a temperature-like ramp).
//! * Slip proportional to the longitudinal acceleration: the wheel turns
//!   (1 + k·a_x) times the ground distance, k = `slip_per_mps2` (a driven tyre's
//!   longitudinal stiffness of ~20 per unit slip per g of load gives k ≈ 5e-3 s²/m;
//!   a free-rolling survey wheel only under braking, an order less).
//! * The counted distance then integrates (1 + ε + k·a_x)·ds latch to latch, and the
//!   ticks are ⌊counted·`ticks_per_m`⌋ as before.
//! * Uncompensated latency `latency_s` τ: the count in the frame latched at t is the
//!   count at t − τ (the encoder's or gateway's sampling ahead of the latch the
//!   frame's age describes), so a reading the decoder stamps t counts the ticks up
//!   to t − τ — what the navigation config's `dmi.latency_s` estimates.

use super::trajectory::Trajectory;
use crate::drivers::can::CandumpLine;
use crate::drivers::dmi::{AGE_UNIT_NS, DmiFrame, STATUS_REVERSE};
use crate::gpstime::GpsTime;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// DMI simulation settings (a scenario TOML's `[dmi]` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DmiSimConfig {
    pub ticks_per_m: f64,
    /// Scale-factor error [ppm]; `None` draws it from N(0, `scale_sigma_ppm`²).
    pub scale_error_ppm: Option<f64>,
    pub scale_sigma_ppm: f64,
    /// Frame rate [Hz].
    pub rate_hz: f64,
    pub gps_week: u32,
    pub leap_seconds: i32,
    /// Latch-to-transmit age, mean and uniform ± jitter [s].
    pub latch_age_s: f64,
    pub latch_age_jitter_s: f64,
    /// Transmit-to-receive-stamp latency [s] (the decoder's `bus_latency_ns`).
    pub bus_latency_s: f64,
    /// Probability that a frame is lost.
    pub drop_probability: f64,
    /// Counter value at the trajectory's zero distance.
    pub initial_count: i32,
    pub iface: String,
    /// Uncompensated latency: the frame latched at t carries the count at t − this [s].
    #[serde(skip_serializing_if = "super::is_zero")]
    pub latency_s: f64,
    /// σ of the tyre scale's slow Gauss–Markov drift [ppm] and its time constant [s].
    #[serde(skip_serializing_if = "super::is_zero")]
    pub scale_drift_ppm: f64,
    #[serde(skip_serializing_if = "is_default_drift_tau")]
    pub scale_drift_tau_s: f64,
    /// Warm-up growth of the rolling radius [ppm] and its time constant [s].
    #[serde(skip_serializing_if = "super::is_zero")]
    pub warmup_ppm: f64,
    #[serde(skip_serializing_if = "is_default_warmup_tau")]
    pub warmup_tau_s: f64,
    /// Longitudinal slip per unit longitudinal acceleration [1/(m/s²)].
    #[serde(skip_serializing_if = "super::is_zero")]
    pub slip_per_mps2: f64,
}

const DEFAULT_DRIFT_TAU_S: f64 = 600.0;
const DEFAULT_WARMUP_TAU_S: f64 = 900.0;

fn is_default_drift_tau(x: &f64) -> bool {
    *x == DEFAULT_DRIFT_TAU_S
}

fn is_default_warmup_tau(x: &f64) -> bool {
    *x == DEFAULT_WARMUP_TAU_S
}

impl Default for DmiSimConfig {
    fn default() -> Self {
        Self {
            ticks_per_m: 1000.0,
            scale_error_ppm: None,
            scale_sigma_ppm: 2000.0,
            rate_hz: 100.0,
            gps_week: 2390,
            leap_seconds: crate::gpstime::LEAP_SECONDS_2017,
            latch_age_s: 0.0005,
            latch_age_jitter_s: 0.0003,
            bus_latency_s: 0.0002,
            drop_probability: 0.0,
            initial_count: 0,
            iface: "can0".into(),
            latency_s: 0.0,
            scale_drift_ppm: 0.0,
            scale_drift_tau_s: DEFAULT_DRIFT_TAU_S,
            warmup_ppm: 0.0,
            warmup_tau_s: DEFAULT_WARMUP_TAU_S,
            slip_per_mps2: 0.0,
        }
    }
}

impl DmiSimConfig {
    /// Checks the values.
    pub fn validate(&self) -> Result<(), String> {
        let ok = self.ticks_per_m > 0.0
            && self.latency_s.is_finite()
            && self.latency_s.abs() <= 1.0
            && self.scale_drift_ppm >= 0.0
            && self.scale_drift_tau_s > 0.0
            && self.warmup_ppm.is_finite()
            && self.warmup_tau_s > 0.0
            && self.slip_per_mps2.is_finite()
            && self.slip_per_mps2.abs() < 0.1
            && (0.0..1.0).contains(&self.drop_probability);
        if ok {
            Ok(())
        } else {
            Err(format!(
                "dmi: ticks_per_m > 0, |latency_s| ≤ 1 s, drift σ ≥ 0, time constants > 0, |slip_per_mps2| < 0.1, drop probability in [0, 1) required; got {self:?}"
            ))
        }
    }

    /// Whether the tyre model (drift, warm-up, slip) is in use.
    fn tyre_model(&self) -> bool {
        self.scale_drift_ppm != 0.0 || self.warmup_ppm != 0.0 || self.slip_per_mps2 != 0.0
    }
}

/// The simulator's result.
#[derive(Debug, Clone, Default)]
pub struct DmiSimOutput {
    /// `(log_time_unix_ns, candump line)`, one per frame sent.
    pub frames: Vec<(i64, Vec<u8>)>,
    /// Scale-factor error in force [ppm].
    pub scale_error_ppm: f64,
    /// Truth per latch (also of dropped frames): time [GPS s of week], truth
    /// distance of the wheel at the time the count was taken (t − latency) [m],
    /// ticks counted since zero distance.
    pub latches: Vec<(f64, f64, i64)>,
    /// Whether each latch's frame was sent (false: dropped), parallel to `latches`.
    pub sent: Vec<bool>,
    /// Tyre scale error in force at each latch [ppm] (ε₀ + drift + warm-up).
    pub scale_ppm: Vec<f64>,
    /// Frames dropped.
    pub dropped: u64,
}

/// Simulates the DMI's CAN output over the trajectory (on the vehicle's centre line,
/// the along-track distance).
pub fn simulate_dmi(tr: &Trajectory, cfg: &DmiSimConfig, seed: u64) -> DmiSimOutput {
    simulate_dmi_on_wheel(tr, cfg, None, seed)
}

/// [`simulate_dmi`] on the wheel whose contact point is `wheel_v` (from the vehicle
/// reference point, vehicle axes [m]; needs a mounted trajectory to follow turns).
pub fn simulate_dmi_on_wheel(
    tr: &Trajectory,
    cfg: &DmiSimConfig,
    wheel_v: Option<&Vector3<f64>>,
    seed: u64,
) -> DmiSimOutput {
    let mut out = DmiSimOutput::default();
    if !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0) {
        return out;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(4);
    // The tyre's drift draws from its own stream: the frames' jitter stays.
    let mut drift_rng = ChaCha8Rng::seed_from_u64(seed);
    drift_rng.set_stream(7);
    let drawn: f64 = rng.sample::<f64, _>(StandardNormal) * cfg.scale_sigma_ppm;
    let eps_ppm = cfg.scale_error_ppm.unwrap_or(drawn);
    out.scale_error_ppm = eps_ppm;
    let scale = (1.0 + eps_ppm * 1e-6) * cfg.ticks_per_m;
    let tyre = cfg.tyre_model();
    let mut drift = drift_rng.sample::<f64, _>(StandardNormal) * cfg.scale_drift_ppm;
    let period = 1.0 / cfg.rate_hz;
    let phi = (-period / cfg.scale_drift_tau_s).exp();
    let distance = |t: f64| match wheel_v {
        Some(w) => tr.point_distance_m(w, t),
        None => tr.kinematics_at(t).distance_m,
    };
    let m_first = (tr.t0_sow * cfg.rate_hz - 1e-6).ceil() as i64;
    let m_last = (tr.t_end_sow() * cfg.rate_hz + 1e-6).floor() as i64;
    let (mut last_ticks, mut reverse) = (0i64, false);
    // Tyre model: the rolled distance counted so far [m] and where it was taken.
    let (mut counted, mut s_prev, mut t_prev) = (0.0f64, 0.0f64, None::<f64>);
    for (seq, m) in (m_first..=m_last).enumerate() {
        let t = m as f64 / cfg.rate_hz;
        let t_count = t - cfg.latency_s;
        let s = distance(t_count);
        let eps = eps_ppm
            + drift
            + cfg.warmup_ppm * (1.0 - (-(t_count - tr.t0_sow).max(0.0) / cfg.warmup_tau_s).exp());
        let ticks = if tyre {
            // Slip at the interval's middle (the acceleration changes slowly).
            let a_x = match t_prev {
                Some(tp) => tr.kinematics_at(0.5 * (tp + t_count)).accel_mps2,
                None => 0.0,
            };
            let ds = if t_prev.is_some() { s - s_prev } else { s };
            counted += ds * (1.0 + eps * 1e-6 + cfg.slip_per_mps2 * a_x);
            (s_prev, t_prev) = (s, Some(t_count));
            (counted * cfg.ticks_per_m).floor() as i64
        } else {
            (s * scale).floor() as i64
        };
        drift = drift * phi
            + drift_rng.sample::<f64, _>(StandardNormal)
                * cfg.scale_drift_ppm
                * (1.0 - phi * phi).sqrt();
        if ticks != last_ticks {
            reverse = ticks < last_ticks;
        }
        last_ticks = ticks;
        out.latches.push((t, s, ticks));
        out.scale_ppm.push(if tyre { eps } else { eps_ppm });
        let jitter: f64 = rng.random_range(-1.0..1.0);
        let drop = rng.random::<f64>() < cfg.drop_probability;
        let age_units = ((cfg.latch_age_s + cfg.latch_age_jitter_s * jitter) * 1e5)
            .round()
            .clamp(0.0, 65535.0) as u16;
        out.sent.push(!drop);
        if drop {
            out.dropped += 1;
            continue;
        }
        let frame = DmiFrame {
            count: cfg.initial_count.wrapping_add(ticks as i32),
            latch_age_10us: age_units,
            seq: seq as u8,
            status: if reverse { STATUS_REVERSE } else { 0 },
        };
        let latch_ns = GpsTime {
            week: cfg.gps_week,
            sow: t,
        }
        .to_unix_ns(cfg.leap_seconds);
        let rx = latch_ns
            + i64::from(age_units) * AGE_UNIT_NS
            + (cfg.bus_latency_s * 1e9).round() as i64;
        let line = format!("{}\n", CandumpLine::new(None, &cfg.iface, frame.to_can()));
        out.frames.push((rx, line.into_bytes()));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::dmi::{DmiDecoder, DmiDecoderConfig};
    use crate::sim::{Route, Segment, generate};

    fn drive() -> Trajectory {
        let route = Route {
            name: "d".into(),
            start_lat_deg: 29.65,
            start_lon_deg: -82.32,
            start_h_m: 30.0,
            start_heading_deg: 10.0,
            start_speed_mps: 0.0,
            segments: vec![
                Segment::Stop { duration_s: 3.0 },
                Segment::Speed {
                    to_mps: 20.0,
                    accel_mps2: 1.5,
                },
                Segment::Straight { length_m: 2000.0 },
                Segment::Speed {
                    to_mps: 0.0,
                    accel_mps2: 2.0,
                },
                Segment::Stop { duration_s: 2.0 },
            ],
        };
        generate(&route, 100.0, 100_000.0).unwrap()
    }

    #[test]
    fn distance_equals_truth_times_scale_within_a_tick() {
        let tr = drive();
        let cfg = DmiSimConfig {
            initial_count: i32::MAX - 1_000_000, // wraps during the drive
            drop_probability: 0.05,
            ..DmiSimConfig::default()
        };
        let out = simulate_dmi(&tr, &cfg, 5);
        let eps = out.scale_error_ppm * 1e-6;
        assert!(eps != 0.0 && eps.abs() < 0.01, "{eps}");
        let mut d = DmiDecoder::new(DmiDecoderConfig {
            ticks_per_m: cfg.ticks_per_m,
            bus_latency_ns: 200_000,
        });
        let mut samples = Vec::new();
        for (t, b) in &out.frames {
            d.push(*t, b, |s| samples.push(s));
        }
        assert_eq!(d.stats.frames as usize, out.frames.len());
        assert_eq!(d.stats.lost, out.dropped, "gaps counted exactly");
        assert!(out.dropped > 100);
        let last = samples.last().unwrap();
        let truth_s = *tr.distance_m.last().unwrap();
        let ticks = (last.ticks - samples[0].ticks) as f64;
        let expect = truth_s * (1.0 + eps) * cfg.ticks_per_m;
        assert!((ticks - expect).abs() <= 1.0, "{ticks} vs {expect}");
        eprintln!(
            "DMI: {:.3} m driven, ε = {:.1} ppm, decoded {ticks} ticks, truth·(1+ε)·k = {expect:.3}",
            truth_s, out.scale_error_ppm
        );
        // Sample times are the latch times (to the ns rounding of the GPS time).
        let sent: Vec<&(f64, f64, i64)> = out.latches.iter().collect();
        for s in &samples {
            let sow = GpsTime::from_unix_ns(s.t_unix_ns, 18).sow;
            let l = sent.iter().find(|l| (l.0 - sow).abs() < 1e-6).unwrap();
            assert_eq!(s.ticks - samples[0].ticks, l.2 - sent[0].2);
        }
        assert!(samples.iter().all(|s| !s.reverse && !s.fault));
        assert_eq!(simulate_dmi(&tr, &cfg, 5).frames, out.frames);
    }

    #[test]
    fn configured_scale_and_toml() {
        let c: DmiSimConfig = toml::from_str("scale_error_ppm = 1500.0\nrate_hz = 50.0").unwrap();
        assert_eq!(c.scale_error_ppm, Some(1500.0));
        assert!(toml::from_str::<DmiSimConfig>("tpm = 1").is_err());
        let tr = drive();
        let out = simulate_dmi(&tr, &c, 1);
        assert_eq!(out.scale_error_ppm, 1500.0);
        let (_, s, ticks) = *out.latches.last().unwrap();
        assert_eq!(ticks, (s * 1.0015 * 1000.0).floor() as i64);
    }

    fn circle_mounted(radius: f64, v: f64, turn: crate::sim::Turn) -> Trajectory {
        let route = Route {
            name: "c".into(),
            start_lat_deg: 29.65,
            start_lon_deg: -82.32,
            start_h_m: 30.0,
            start_heading_deg: 0.0,
            start_speed_mps: v,
            segments: vec![Segment::Curve {
                radius_m: radius,
                direction: turn,
                arc_length_m: 600.0,
                spiral_in_m: 0.0,
                spiral_out_m: 0.0,
                superelevation: 0.0,
            }],
        };
        let m = crate::sim::InstallationSpec::default().mount();
        crate::sim::generate_mounted(&route, None, Some(&m), 100.0, 0.0).unwrap()
    }

    fn exact() -> DmiSimConfig {
        DmiSimConfig {
            scale_error_ppm: Some(0.0),
            ..DmiSimConfig::default()
        }
    }

    /// On a circle the wheel b off the centre line rolls (R ± b)/R of the centre's
    /// distance: the inside one less, the outside one more, each to a tick.
    #[test]
    fn a_wheel_off_the_centre_line_rolls_its_own_circle() {
        let (r, b) = (60.0, 0.85);
        for turn in [crate::sim::Turn::Right, crate::sim::Turn::Left] {
            let tr = circle_mounted(r, 10.0, turn);
            let centre = simulate_dmi(&tr, &exact(), 1);
            let s = centre.latches.last().unwrap().1;
            for y in [-b, b] {
                let w = Vector3::new(0.0, y, 0.0);
                let out = simulate_dmi_on_wheel(&tr, &exact(), Some(&w), 1);
                let (_, sw, ticks) = *out.latches.last().unwrap();
                // Right turn: the centre of the circle is to the right (+y).
                let inside = (y > 0.0) == (turn == crate::sim::Turn::Right);
                let expect = s * if inside { (r - b) / r } else { (r + b) / r };
                // (To the transport rate: the heading turns against the Earth by
                // ~v·tan(lat)/R_E besides, ~1e-5 m here.)
                assert!(
                    (sw - expect).abs() < 1e-4,
                    "{turn:?} y {y}: {sw} vs {expect}"
                );
                assert!(((ticks as f64) - expect * 1000.0).abs() <= 1.0);
            }
        }
    }

    /// A straight with a speed change: slip adds k·∫a ds, the uncompensated latency
    /// makes the count at t the latency-free count at t − τ, the warm-up ramps the
    /// scale, the Gauss–Markov drift has its σ; with none of them the ticks are the
    /// old ones exactly.
    #[test]
    fn tyre_drift_slip_and_latency() {
        let tr = drive();
        let base = simulate_dmi(&tr, &exact(), 3);
        // Latency: the same counts, τ later.
        let tau = 0.03;
        let late = simulate_dmi(
            &tr,
            &DmiSimConfig {
                latency_s: tau,
                ..exact()
            },
            3,
        );
        for ((t, s, _), (tl, sl, _)) in base.latches.iter().zip(&late.latches) {
            assert_eq!(t, tl, "stamps on the same grid");
            let expect = tr.kinematics_at(t - tau).distance_m;
            assert!((sl - expect).abs() < 1e-9 && *sl <= *s);
        }
        assert_eq!(base.frames.len(), late.frames.len());
        // Slip: k·∫a ds over the run. Speed 0 → 20 (1.5 m/s² mean) and 20 → 0
        // (2 m/s²): ∫a ds = ½v² up and −½v² down, so the net is ~0 but the count
        // runs ahead at the top of the acceleration.
        let k = 0.002;
        let slip = simulate_dmi(
            &tr,
            &DmiSimConfig {
                slip_per_mps2: k,
                ..exact()
            },
            3,
        );
        // Ticks of the last latch at or before t.
        let at = |o: &DmiSimOutput, t: f64| {
            o.latches
                .iter()
                .rev()
                .find(|l| l.0 <= t)
                .map(|l| l.2)
                .unwrap()
        };
        let t_top = tr.segment_spans[1].t_end;
        let extra = (at(&slip, t_top) - at(&base, t_top)) as f64 / 1000.0;
        let expect = k * 0.5 * 20.0 * 20.0;
        assert!((extra - expect).abs() < 0.01, "slip {extra} m vs {expect}");
        let end = tr.t_end_sow();
        let net = (at(&slip, end) - at(&base, end)) as f64 / 1000.0;
        assert!(net.abs() < 0.01, "net slip {net}");
        // Warm-up: the scale rises to warmup_ppm·(1 − e^{−t/τ}).
        let warm = simulate_dmi(
            &tr,
            &DmiSimConfig {
                warmup_ppm: 1000.0,
                warmup_tau_s: 60.0,
                ..exact()
            },
            3,
        );
        let last = *warm.scale_ppm.last().unwrap();
        let t_run = end - tr.t0_sow;
        assert!(
            (last - 1000.0 * (1.0 - (-t_run / 60.0).exp())).abs() < 1.0,
            "{last}"
        );
        // Drift: a Gauss–Markov of σ 500 ppm, τ 2 s, over ~110 s at 100 Hz.
        let drift = simulate_dmi(
            &tr,
            &DmiSimConfig {
                scale_drift_ppm: 500.0,
                scale_drift_tau_s: 2.0,
                ..exact()
            },
            3,
        );
        let n = drift.scale_ppm.len() as f64;
        let sd = (drift.scale_ppm.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
        assert!((sd / 500.0 - 1.0).abs() < 0.25, "drift σ {sd}");
        // With none of them, the old formula holds bit for bit, and the frames too.
        assert!(
            base.latches
                .iter()
                .all(|(_, s, t)| *t == (s * 1000.0).floor() as i64)
        );
        let with_defaults = simulate_dmi(&tr, &exact(), 3);
        assert_eq!(with_defaults.frames, base.frames);
        assert!(
            !toml::to_string(&DmiSimConfig::default())
                .unwrap()
                .contains("slip")
        );
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(16))]
        /// DMI lines with garbage lines between them, cut anywhere: the same samples
        /// as from the clean stream; every garbage line is counted.
        #[test]
        fn round_trip_through_garbage_and_chunking(
            garbage in proptest::collection::vec(proptest::collection::vec(proptest::prelude::any::<u8>(), 1..100), 1..6),
            cuts in proptest::collection::vec(1usize..90, 1..16),
        ) {
            let tr = {
                let route = Route {
                    name: "p".into(),
                    start_lat_deg: 29.65,
                    start_lon_deg: -82.32,
                    start_h_m: 30.0,
                    start_heading_deg: 0.0,
                    start_speed_mps: 10.0,
                    segments: vec![Segment::Straight { length_m: 30.0 }],
                };
                generate(&route, 100.0, 0.0).unwrap()
            };
            let out = simulate_dmi(&tr, &DmiSimConfig::default(), 2);
            let decode = |chunks: &[(i64, Vec<u8>)]| {
                let mut d = DmiDecoder::new(DmiDecoderConfig::default());
                let mut v = Vec::new();
                for (t, b) in chunks {
                    d.push(*t, b, |s| v.push(s));
                }
                (v, d.stats)
            };
            let (clean, _) = decode(&out.frames);
            // Stream of (time, byte); garbage lines start with `!` and hold no newline.
            let mut stream = Vec::new();
            let mut n_garbage = 0;
            for (k, (t, line)) in out.frames.iter().enumerate() {
                if k % 7 == 0 {
                    let g = &garbage[k % garbage.len()];
                    stream.push((*t, b'!'));
                    stream.extend(g.iter().map(|&c| (*t, if c == b'\n' { b'x' } else { c })));
                    stream.push((*t, b'\n'));
                    n_garbage += 1;
                }
                stream.extend(line.iter().map(|&c| (*t, c)));
            }
            let mut chunks = Vec::new();
            let (mut i, mut k) = (0, 0);
            while i < stream.len() {
                let n = cuts[k % cuts.len()].min(stream.len() - i);
                // A chunk is stamped with the time of its last byte, as a read is.
                chunks.push((stream[i + n - 1].0, stream[i..i + n].iter().map(|x| x.1).collect::<Vec<u8>>()));
                i += n;
                k += 1;
            }
            let (got, st) = decode(&chunks);
            // Counts come back exactly; a compact line takes the stamp of the read
            // that completed it, which is never earlier than its own.
            proptest::prop_assert_eq!(got.len(), clean.len());
            for (g, c) in got.iter().zip(&clean) {
                proptest::prop_assert_eq!((g.ticks, g.reverse, g.fault), (c.ticks, c.reverse, c.fault));
                proptest::prop_assert!(g.t_unix_ns >= c.t_unix_ns);
            }
            proptest::prop_assert_eq!(st.malformed_lines, n_garbage);
        }
    }
}
