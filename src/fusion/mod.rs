//! The fusion loop's core: aligns, then propagates every IMU sample and applies GNSS,
//! zero-velocity and non-holonomic updates at their own times. It never reads the wall
//! clock and does not allocate per sample, so replay is deterministic and the same code
//! runs in the daemon.

pub mod align;
pub mod detector;
pub mod monitor;
pub mod vision_noise;

use crate::config::{AlignmentMode, FilterParams};
use crate::filter::{NavFilter, NavSigma, measurements};
use crate::ins::{ImuSample, NavState};
use crate::measurement::GnssFix;
use align::StaticAccumulator;
use detector::StationarityDetector;
use nalgebra::Vector3;

/// Logs an event unless the navigator is re-running buffered data (the fusion loop's
/// rollbacks), which would log again what was logged the first time through.
macro_rules! log_event {
    ($nav:expr, $level:ident, $($arg:tt)+) => {
        if !$nav.quiet {
            tracing::$level!($($arg)+)
        }
    };
}

/// Records one update of `stream` in its monitor, keeps the stream's figures in
/// `stats`, and logs a flag (with its cause) or its end.
fn record_update(
    consistency: &mut monitor::Consistency,
    stats: &mut NavStats,
    quiet: bool,
    (stream, t): (monitor::Stream, f64),
    nis: f64,
    dof: usize,
    gate: f64,
) {
    match consistency.record(stream, t, nis, dof, gate) {
        Some(monitor::Transition::Flagged { ratio, scale }) if !quiet => tracing::warn!(
            t,
            stream = stream.name(),
            scale,
            "{}; its noise is scaled ×{scale:.1} while that lasts",
            stream.cause(ratio)
        ),
        Some(monitor::Transition::Cleared) if !quiet => tracing::info!(
            t,
            stream = stream.name(),
            "{} innovations consistent again: back to the configured noise",
            stream.name()
        ),
        _ => {}
    }
    stats.consistency[stream as usize] = *consistency.summary(stream);
}

/// What the navigator is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NavMode {
    Aligning,
    /// At rest after alignment (ZUPT).
    Stationary,
    GnssAided,
    /// No accepted GNSS fix for longer than the outage threshold: the INS held by
    /// vision, DMI and NHC.
    DeadReckoning,
    /// GNSS back after dead reckoning, not yet confirmed by [`RECOVERY_FIXES`]
    /// consecutive fixes passing the innovation gate (a receiver re-acquiring in an
    /// urban canyon jumps; those fixes are gated, not swallowed).
    Recovery,
    /// An IMU gap longer than `imu.gap_degraded_s` was bridged (covariance inflated)
    /// and GNSS has not yet re-converged: [`RECOVERY_FIXES`] consecutive fixes through
    /// the gate clear it. Takes precedence over every mode but aligning.
    Degraded,
}

impl NavMode {
    pub fn as_str(&self) -> &'static str {
        match self {
            NavMode::Aligning => "aligning",
            NavMode::Stationary => "stationary",
            NavMode::GnssAided => "gnss-aided",
            NavMode::DeadReckoning => "dead-reckoning",
            NavMode::Recovery => "recovery",
            NavMode::Degraded => "degraded-imu-gap",
        }
    }
}

/// One navigation solution.
#[derive(Debug, Clone, Copy)]
pub struct Solution {
    pub nav: NavState,
    pub sigma: NavSigma,
    /// Full NED position covariance [m²] (for NEES and error ellipses).
    pub pos_cov_ned: nalgebra::Matrix3<f64>,
    pub mode: NavMode,
}

/// Counters for the health log and the closing summary.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NavStats {
    pub imu_samples: u64,
    pub gnss_used: u64,
    pub gnss_rejected: u64,
    pub gnss_before_alignment: u64,
    pub nhc_updates: u64,
    pub nhc_rejected: u64,
    /// IMU samples judged synthetic (exactly linear: interpolated by a logger).
    pub imu_untrusted: u64,
    /// IMU intervals longer than 1.5 nominal periods: frames lost on the link, bridged
    /// by the driver (the next frame's increments held over the gap).
    pub imu_gaps: u64,
    /// Fixes skipped because they came sooner than `gnss.update_interval_s` after the
    /// last one used.
    pub gnss_decimated: u64,
    /// Times the GNSS gate was forced open and the covariance inflated.
    pub gnss_recoveries: u64,
    pub zupt_updates: u64,
    pub covariance_faults: u64,
    /// Sum of GNSS position NIS over accepted fixes (for the mean).
    pub gnss_nis_sum: f64,
    /// DMI distance increments applied / refused by the gate / skipped (fault flag,
    /// no scale, not aligned).
    pub dmi_used: u64,
    pub dmi_rejected: u64,
    pub dmi_skipped: u64,
    /// DMI readings before the filter was aligned (not used, not an error).
    pub dmi_before_alignment: u64,
    /// Sum of the DMI NIS over applied increments.
    pub dmi_nis_sum: f64,
    /// Relative poses applied with the direction / rotation only / refused by the gate
    /// / skipped (no clone at t0, no camera mount, degenerate status).
    pub vision_used: u64,
    pub vision_rotation_only: u64,
    pub vision_rejected: u64,
    pub vision_skipped: u64,
    /// Sum of the vision NIS over applied 5-dof updates.
    pub vision_nis_sum: f64,
    /// The relative-pose noise in force after the last pose, rotation and direction 1σ
    /// [rad] (with `vision_aiding.adapt_noise`).
    pub vision_sigma_in_force: Option<(f64, f64)>,
    /// Each stream's consistency figures, in [`monitor::Stream::ALL`] order.
    pub consistency: [monitor::StreamSummary; 5],
}

impl NavStats {
    /// The consistency figures of `s`.
    pub fn stream(&self, s: monitor::Stream) -> &monitor::StreamSummary {
        &self.consistency[s as usize]
    }
}

/// One DMI reading: cumulative signed ticks latched at `t` [s of week].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DmiReading {
    pub t: f64,
    pub ticks: i64,
    /// The encoder flagged a fault: the count is not trusted (the increment across it
    /// is skipped).
    pub fault: bool,
}

/// Aiding bookkeeping of the navigator (all `Copy`, so snapshots are free).
#[derive(Debug, Clone, Copy)]
struct AidingState {
    /// The reading that starts the current DMI span.
    dmi_start: Option<DmiReading>,
    dmi_gate: f64,
    vision_gate5: f64,
    vision_gate3: f64,
    vision_gate6: f64,
}

/// IMU samples between covariance health checks.
const COVARIANCE_CHECK_EVERY: u64 = 200;
/// Consecutive exactly linear samples after which the IMU data are not trusted.
const SYNTHETIC_RUN: u32 = 10;
/// Rate and specific-force uncertainty [rad/s, m/s²] assumed for untrusted samples:
/// what a linear fill misses of a road vehicle's motion. Measured on KITTI-00's own
/// clean stretches (a car in town, 275 fills of 1.6 s, the exporter's span): the
/// integrated rate error of a fill is 0.018–0.040 rad/s RMS per axis (yaw largest),
/// the integrated specific-force error 0.27–0.36 m/s²; these σ are ≈ 1.3 × the larger.
const UNTRUSTED_RATE_SIGMA: f64 = 0.05;
const UNTRUSTED_ACCEL_SIGMA: f64 = 0.5;

/// Seconds without an accepted fix after which the mode is dead reckoning.
const OUTAGE_AFTER_S: f64 = 2.5;
/// Consecutive accepted fixes that end the recovery after an outage.
pub const RECOVERY_FIXES: u32 = 5;

#[derive(Debug)]
pub struct Navigator {
    params: FilterParams,
    filter: Option<NavFilter>,
    detector: StationarityDetector,
    static_acc: StaticAccumulator,
    /// The gyro's mean over the last stop that could not align (a MEMS gyro).
    rest_gyro: Option<align::RestGyro>,
    /// Last GNSS fixes seen before alignment (newest last).
    fixes: [Option<GnssFix>; 2],
    /// Fixes averaged for the static-alignment position.
    static_pos_sum: (Vector3<f64>, usize, crate::earth::Geodetic),
    stationary: bool,
    next_nhc: f64,
    next_zupt: f64,
    last_gnss_accept: f64,
    rejections_in_row: u32,
    gnss_gate: f64,
    nhc_gate: f64,
    /// The last two raw samples and the length of the current run of exactly linear
    /// ones (a logger's interpolation across dropped packets).
    recent_raw: [Option<ImuSample>; 2],
    linear_run: u32,
    last_untrusted_t: f64,
    /// Time of the last fix offered to the filter (used or gated).
    last_gnss_used: f64,
    mode: NavMode,
    aiding: AidingState,
    /// The relative-pose noise in force (`vision_aiding.adapt_noise`).
    vision_noise: Option<vision_noise::VisionNoiseTracker>,
    /// Accepted fixes in a row since GNSS came back after dead reckoning (`None`:
    /// not recovering).
    recovery_accepts: Option<u32>,
    /// Accepted fixes in a row since a long IMU gap (`None`: not degraded).
    degraded_accepts: Option<u32>,
    /// Every aiding stream's NIS against its band, and the noise scale in force.
    consistency: monitor::Consistency,
    zupt_gate: f64,
    /// Events are not logged (re-integration after a rollback).
    quiet: bool,
    pub stats: NavStats,
}

/// Cloning is how the fusion loop keeps its buffered states. `clone_from` reuses the
/// detector's window, so restoring a snapshot into a navigator allocates nothing (every
/// other field is heap-free).
// Every field is listed with `.clone()`, Copy or not, so a field added or changed
// later cannot be missed or copied wrongly.
#[allow(clippy::clone_on_copy)]
impl Clone for Navigator {
    fn clone(&self) -> Self {
        Self {
            params: self.params.clone(),
            filter: self.filter.clone(),
            detector: self.detector.clone(),
            static_acc: self.static_acc.clone(),
            rest_gyro: self.rest_gyro.clone(),
            fixes: self.fixes.clone(),
            static_pos_sum: self.static_pos_sum.clone(),
            stationary: self.stationary.clone(),
            next_nhc: self.next_nhc.clone(),
            next_zupt: self.next_zupt.clone(),
            last_gnss_accept: self.last_gnss_accept.clone(),
            rejections_in_row: self.rejections_in_row.clone(),
            gnss_gate: self.gnss_gate.clone(),
            nhc_gate: self.nhc_gate.clone(),
            recent_raw: self.recent_raw.clone(),
            linear_run: self.linear_run.clone(),
            last_untrusted_t: self.last_untrusted_t.clone(),
            last_gnss_used: self.last_gnss_used.clone(),
            mode: self.mode.clone(),
            aiding: self.aiding.clone(),
            vision_noise: self.vision_noise.clone(),
            recovery_accepts: self.recovery_accepts.clone(),
            degraded_accepts: self.degraded_accepts.clone(),
            consistency: self.consistency.clone(),
            zupt_gate: self.zupt_gate.clone(),
            quiet: self.quiet.clone(),
            stats: self.stats.clone(),
        }
    }

    fn clone_from(&mut self, src: &Self) {
        self.params = src.params.clone();
        self.filter.clone_from(&src.filter);
        self.detector.clone_from(&src.detector);
        self.static_acc = src.static_acc.clone();
        self.rest_gyro = src.rest_gyro;
        self.fixes = src.fixes.clone();
        self.static_pos_sum = src.static_pos_sum.clone();
        self.stationary = src.stationary.clone();
        self.next_nhc = src.next_nhc.clone();
        self.next_zupt = src.next_zupt.clone();
        self.last_gnss_accept = src.last_gnss_accept.clone();
        self.rejections_in_row = src.rejections_in_row.clone();
        self.gnss_gate = src.gnss_gate.clone();
        self.nhc_gate = src.nhc_gate.clone();
        self.recent_raw = src.recent_raw.clone();
        self.linear_run = src.linear_run.clone();
        self.last_untrusted_t = src.last_untrusted_t.clone();
        self.last_gnss_used = src.last_gnss_used.clone();
        self.mode = src.mode.clone();
        self.aiding = src.aiding.clone();
        self.vision_noise = src.vision_noise.clone();
        self.recovery_accepts = src.recovery_accepts.clone();
        self.degraded_accepts = src.degraded_accepts.clone();
        self.consistency = src.consistency.clone();
        self.zupt_gate = src.zupt_gate.clone();
        self.quiet = src.quiet.clone();
        self.stats = src.stats.clone();
    }
}

impl Navigator {
    /// A navigator that aligns itself.
    pub fn new(params: FilterParams) -> Self {
        let detector = StationarityDetector::new(params.zupt_detector.clone(), params.imu_dt);
        let gnss_gate = measurements::chi2_gate(3, params.gnss_gate_probability);
        let nhc_gate = measurements::chi2_gate(2, params.gnss_gate_probability);
        let vp = params
            .vision
            .as_ref()
            .map_or(0.9999, |v| v.gate_probability);
        let vision_noise =
            params.vision.as_ref().filter(|v| v.adapt_noise).map(|v| {
                vision_noise::VisionNoiseTracker::new(v.rotation_sigma, v.direction_sigma)
            });
        let aiding = AidingState {
            dmi_start: None,
            dmi_gate: measurements::chi2_gate(
                1,
                params.dmi.as_ref().map_or(0.9999, |d| d.gate_probability),
            ),
            vision_gate5: measurements::chi2_gate(5, vp),
            vision_gate3: measurements::chi2_gate(3, vp),
            vision_gate6: measurements::chi2_gate(6, vp),
        };
        let consistency = monitor::Consistency::new(params.consistency);
        let zupt_gate = measurements::chi2_gate(3, params.gnss_gate_probability);
        Self {
            consistency,
            zupt_gate,
            params,
            filter: None,
            detector,
            static_acc: StaticAccumulator::default(),
            rest_gyro: None,
            fixes: [None, None],
            static_pos_sum: (
                Vector3::zeros(),
                0,
                crate::earth::Geodetic::new(0.0, 0.0, 0.0),
            ),
            stationary: false,
            next_nhc: f64::NEG_INFINITY,
            next_zupt: f64::NEG_INFINITY,
            last_gnss_accept: f64::NEG_INFINITY,
            rejections_in_row: 0,
            gnss_gate,
            nhc_gate,
            recent_raw: [None, None],
            linear_run: 0,
            last_untrusted_t: f64::NEG_INFINITY,
            last_gnss_used: f64::NEG_INFINITY,
            mode: NavMode::Aligning,
            aiding,
            vision_noise,
            recovery_accepts: None,
            degraded_accepts: None,
            quiet: false,
            stats: NavStats::default(),
        }
    }

    /// A navigator that starts from a known state.
    pub fn with_initial_state(params: FilterParams, nav: NavState) -> Self {
        let mut n = Self::new(params);
        n.filter = Some(align::from_known(&n.params, nav));
        n.last_gnss_accept = nav.t;
        n.set_mode(NavMode::GnssAided, nav.t);
        n
    }

    pub fn mode(&self) -> NavMode {
        self.mode
    }

    pub fn filter(&self) -> Option<&NavFilter> {
        self.filter.as_ref()
    }

    /// Starts logging the forward pass for RTS smoothing (offline replay); false
    /// until aligned.
    pub fn start_smoother_log(&mut self) -> bool {
        match self.filter.as_mut() {
            Some(f) => {
                f.start_smoother_log();
                true
            }
            None => false,
        }
    }

    /// The current solution, once aligned.
    pub fn solution(&self) -> Option<Solution> {
        self.filter.as_ref().map(|f| Solution {
            nav: *f.nav(),
            sigma: f.sigma(),
            pos_cov_ned: f
                .covariance()
                .block3(crate::filter::Block::Pos, crate::filter::Block::Pos),
            mode: self.mode,
        })
    }

    fn set_mode(&mut self, mode: NavMode, t: f64) {
        if mode != self.mode {
            log_event!(
                self,
                info,
                t,
                from = self.mode.as_str(),
                to = mode.as_str(),
                "navigation mode change"
            );
            self.mode = mode;
        }
    }

    /// Integrates one IMU interval (sensor frame) and applies the updates that are due.
    pub fn push_imu(&mut self, raw_sensor: &ImuSample) {
        self.stats.imu_samples += 1;
        let raw = ImuSample {
            dtheta_b: self.params.c_b_sensor * raw_sensor.dtheta_b,
            dvel_b: self.params.c_b_sensor * raw_sensor.dvel_b,
            ..*raw_sensor
        };
        // Partial intervals (split at a measurement) are too short for the detector.
        let full = (raw.dt - self.params.imu_dt).abs() < 0.5 * self.params.imu_dt;
        let untrusted = full && self.synthetic_check(&raw);
        if full {
            self.stationary = self.detector.push(&raw);
        }
        let Some(filter) = self.filter.as_mut() else {
            self.align_step(&raw, full);
            return;
        };
        filter.propagate(&raw);
        let t = raw.t;
        // Health check of P once per second of samples (a 21×21 Cholesky, ~2 µs).
        if self
            .stats
            .imu_samples
            .is_multiple_of(COVARIANCE_CHECK_EVERY)
            && let Err(e) = filter.check()
        {
            self.stats.covariance_faults += 1;
            log_event!(self, error, t, "covariance unhealthy: {e}; repaired");
            filter.repair_covariance();
        }
        if raw.dt > 1.5 * self.params.imu_dt {
            // The motion during the lost frames is unknown: the hold is as uncertain
            // as an interpolated stretch of the same length.
            self.stats.imu_gaps += 1;
            log_event!(
                self,
                warn,
                t = raw.t,
                gap_s = raw.dt,
                "IMU gap bridged: covariance inflated"
            );
            let lost = raw.dt - self.params.imu_dt;
            filter.add_untrusted_imu_noise(lost, UNTRUSTED_RATE_SIGMA, UNTRUSTED_ACCEL_SIGMA);
            if lost > self.params.imu_gap_degraded {
                // σ covers the hold, but a hold this long is a model of the motion, not
                // a measurement of it: say so until GNSS has pulled the state back.
                if self.degraded_accepts.is_none() {
                    log_event!(
                        self,
                        warn,
                        t = raw.t,
                        gap_s = lost,
                        limit_s = self.params.imu_gap_degraded,
                        "IMU gap longer than imu.gap_degraded_s: solution degraded until GNSS re-converges"
                    );
                }
                self.degraded_accepts = Some(0);
            }
        }
        if untrusted {
            self.stats.imu_untrusted += 1;
            // The interpolation error is systematic over the stretch, so the variance
            // grows with the square of its length: after n samples (σ·n·dt)².
            let n = f64::from(self.linear_run);
            let dt_eff = raw.dt * (2.0 * n - 1.0).sqrt();
            filter.add_untrusted_imu_noise(dt_eff, UNTRUSTED_RATE_SIGMA, UNTRUSTED_ACCEL_SIGMA);
        }
        let speed = filter.nav().v_n.norm();
        // The detector alone cannot tell rest from constant velocity on a quiet IMU;
        // the filter's own speed decides.
        let at_rest = self.stationary && speed < 0.3;
        if let Some(z) = &self.params.zupt
            && at_rest
            && t >= self.next_zupt
        {
            let mut m = measurements::zero_velocity(filter.nav(), z.sigma);
            m.r *= self.consistency.scale(monitor::Stream::Zupt);
            match filter.apply(&m, None) {
                Ok(r) => {
                    self.stats.zupt_updates += 1;
                    record_update(
                        &mut self.consistency,
                        &mut self.stats,
                        self.quiet,
                        (monitor::Stream::Zupt, t),
                        r.nis,
                        3,
                        self.zupt_gate,
                    );
                }
                Err(_) => self.stats.covariance_faults += 1,
            }
            self.next_zupt = t + z.interval_s - 1e-9;
        }
        if let Some(n) = &self.params.nhc
            && !at_rest
            && speed >= n.min_speed
            && t >= self.next_nhc
        {
            let inst = filter.installation();
            let mut m = measurements::non_holonomic(
                filter.nav(),
                filter.last_rate_b(),
                &inst.c_vb,
                &inst.nhc_lever_b,
                &n.sigma,
            );
            m.r *= self.consistency.scale(monitor::Stream::Nhc);
            // Gated: a skid, or a state gone wrong, must not be forced onto the road.
            let res = filter.apply(&m, Some(self.nhc_gate));
            match res {
                Ok(r) if r.dx.is_some() => self.stats.nhc_updates += 1,
                Ok(_) => self.stats.nhc_rejected += 1,
                Err(_) => self.stats.covariance_faults += 1,
            }
            if let Ok(r) = res {
                record_update(
                    &mut self.consistency,
                    &mut self.stats,
                    self.quiet,
                    (monitor::Stream::Nhc, t),
                    r.nis,
                    2,
                    self.nhc_gate,
                );
            }
            self.next_nhc = t + n.interval_s - 1e-9;
        }
        let mode = if self.degraded_accepts.is_some() {
            NavMode::Degraded
        } else if at_rest {
            NavMode::Stationary
        } else if t - self.last_gnss_accept > OUTAGE_AFTER_S {
            NavMode::DeadReckoning
        } else if self.recovery_accepts.is_some() {
            NavMode::Recovery
        } else {
            NavMode::GnssAided
        };
        self.set_mode(mode, t);
    }

    /// Turns event logging off while buffered data is re-run (and on again after).
    pub fn set_quiet(&mut self, quiet: bool) {
        self.quiet = quiet;
    }

    /// For a fix that arrived late: true (and counted as decimated) when the filter is
    /// running and the fix lies less than `gnss.update_interval_s` after the last fix
    /// offered, and not before it. Such a fix is skipped by `push_gnss` whenever it is
    /// applied in time order — the fixes before it are the ones already seen, and
    /// skipping it changes nothing after it — so the fusion loop need not roll back for
    /// it (9 of 10 fixes of a 10 Hz receiver).
    pub fn decimates_late_fix(&mut self, t: f64) -> bool {
        let skip = self.filter.is_some()
            && t >= self.last_gnss_used
            && t - self.last_gnss_used < self.params.gnss_update_interval;
        if skip {
            self.stats.gnss_decimated += 1;
        }
        skip
    }

    /// Applies a GNSS fix at the current state time.
    pub fn push_gnss(&mut self, fix: &GnssFix) {
        if !(fix.pos.lat.is_finite() && fix.pos.lon.is_finite() && fix.pos.h.is_finite()) {
            self.stats.gnss_rejected += 1;
            return;
        }
        let Some(filter) = self.filter.as_mut() else {
            self.stats.gnss_before_alignment += 1;
            // The older slot keeps the oldest fix of the last MOTION_CHORD_S, so a
            // 10 Hz receiver's track is measured over seconds, not over its own noise.
            let older = match self.fixes {
                [Some(o), _] if fix.t - o.t <= align::MOTION_CHORD_S => Some(o),
                [_, n] => n.filter(|n| fix.t - n.t <= align::MOTION_CHORD_S),
            };
            self.fixes = [older, Some(*fix)];
            self.accumulate_static_position(fix);
            self.try_motion_alignment();
            return;
        };
        if fix.t - self.last_gnss_used < self.params.gnss_update_interval {
            self.stats.gnss_decimated += 1;
            return;
        }
        self.last_gnss_used = fix.t;
        let mut m = measurements::gnss_position(
            filter.nav(),
            filter.last_rate_b(),
            &filter.installation().antenna,
            fix,
            &self.params.gnss_sigma_floor,
            filter.gnss_error_model().as_ref(),
        );
        m.r *= self.consistency.scale(monitor::Stream::Gnss);
        // After a run of rejections the state, not the receiver, is suspect: inflate the
        // navigation covariance until the fix is consistent with it, then let it in.
        let forced = self.rejections_in_row >= self.params.gnss_max_rejections;
        if forced
            && let Some(nis) = filter.nis(&m)
            && nis > self.gnss_gate
        {
            let factor = (nis / 3.0).min(1e6);
            filter.inflate_navigation(factor);
            self.stats.gnss_recoveries += 1;
            log_event!(
                self,
                warn,
                t = fix.t,
                nis,
                factor,
                "GNSS recovery: navigation covariance inflated"
            );
        }
        let gate = (!forced).then_some(self.gnss_gate);
        let res = filter.apply(&m, gate);
        // The receiver's model is judged only while the INS is trusted: after an
        // outage or a long IMU gap large innovations say the INS drifted.
        if let Ok(r) = &res
            && !forced
            && matches!(self.mode, NavMode::GnssAided | NavMode::Stationary)
        {
            record_update(
                &mut self.consistency,
                &mut self.stats,
                self.quiet,
                (monitor::Stream::Gnss, fix.t),
                r.nis,
                3,
                self.gnss_gate,
            );
        }
        match res {
            Ok(r) if r.dx.is_some() => {
                self.stats.gnss_used += 1;
                self.stats.gnss_nis_sum += r.nis;
                if self.rejections_in_row >= self.params.gnss_max_rejections {
                    log_event!(
                        self,
                        warn,
                        t = fix.t,
                        nis = r.nis,
                        "GNSS accepted after {} rejections in a row",
                        self.rejections_in_row
                    );
                }
                self.rejections_in_row = 0;
                // A fix let in through the opened gate moves the state by more than
                // its σ allowed: declare it (mode recovery) until fixes confirm it.
                if self.mode == NavMode::DeadReckoning || forced {
                    self.recovery_accepts = Some(0);
                }
                // A fix confirms the state only when it moved it by no more than its
                // own σ allows; a large correction (still converging after an opened
                // gate or a long gap) restarts the count, so the mode clears only
                // once the solution has stopped stepping.
                let dpos = r.dx.as_ref().map_or(0.0, |dx| {
                    dx.fixed_rows::<2>(crate::filter::layout::POS).norm()
                });
                let settled = dpos <= 3.0 * fix.sigma_ned.xy().norm().max(0.1);
                if let Some(n) = self.recovery_accepts.as_mut() {
                    *n = if settled { *n + 1 } else { 0 };
                    if *n >= RECOVERY_FIXES {
                        self.recovery_accepts = None;
                    }
                }
                if let Some(n) = self.degraded_accepts.as_mut() {
                    *n = if settled { *n + 1 } else { 0 };
                    if *n >= RECOVERY_FIXES {
                        self.degraded_accepts = None;
                        log_event!(
                            self,
                            info,
                            t = fix.t,
                            "GNSS re-converged after the IMU gap: solution no longer degraded"
                        );
                    }
                }
                self.last_gnss_accept = fix.t;
            }
            Ok(r) => {
                self.stats.gnss_rejected += 1;
                self.rejections_in_row += 1;
                if let Some(n) = self.recovery_accepts.as_mut() {
                    *n = 0;
                }
                if let Some(n) = self.degraded_accepts.as_mut() {
                    *n = 0;
                }
                log_event!(
                    self,
                    warn,
                    t = fix.t,
                    nis = r.nis,
                    gate = self.gnss_gate,
                    "GNSS fix rejected by the innovation gate"
                );
            }
            Err(e) => {
                self.stats.covariance_faults += 1;
                log_event!(self, error, t = fix.t, "GNSS update failed: {e}");
            }
        }
        if let Some(v) = measurements::gnss_velocity(
            filter.nav(),
            filter.last_rate_b(),
            filter.last_specific_force_b(),
            &filter.installation().antenna,
            fix,
        ) && filter
            .apply(
                &v,
                // Same dof and probability as the position gate: reuse it rather than
                // inverting the χ² CDF on every fix.
                Some(self.gnss_gate),
            )
            .is_err()
        {
            self.stats.covariance_faults += 1;
        }
    }

    /// A DMI reading at the current state time: closes the current span when it is at
    /// least `dmi.interval_s` long and applies its distance increment.
    pub fn push_dmi(&mut self, r: &DmiReading) {
        let Some(filter) = self.filter.as_mut() else {
            self.stats.dmi_before_alignment += 1;
            return;
        };
        let Some(d) = &self.params.dmi else {
            self.stats.dmi_skipped += 1;
            return;
        };
        if r.fault || d.m_per_tick <= 0.0 {
            // The span across a faulty count is lost; the next good reading restarts.
            self.stats.dmi_skipped += 1;
            self.aiding.dmi_start = None;
            filter.end_dmi_span();
            return;
        }
        let (Some(start), Some(span)) = (self.aiding.dmi_start, filter.dmi_span().copied()) else {
            self.aiding.dmi_start = Some(*r);
            filter.start_dmi_span();
            return;
        };
        let dt = r.t - start.t;
        if dt < d.interval_s - 1e-9 {
            return;
        }
        let raw = (r.ticks - start.ticks) as f64 * d.m_per_tick;
        // Tick quantization at both ends (uniform, ±½ tick each) and a per-metre noise.
        let sigma = (d.m_per_tick.powi(2) / 6.0 + (d.noise_per_m * raw).powi(2)).sqrt();
        let inst = filter.installation();
        let m = measurements::dmi_distance(
            filter.nav(),
            filter.last_rate_b(),
            &inst.c_vb,
            &inst.dmi_lever_b,
            &measurements::DmiIncrement {
                ins_distance: span.distance,
                raw_distance: raw,
                k_hat: filter.dmi_scale(),
                dt,
                speed_change: filter.dmi_forward_speed() - span.speed0,
                latency: inst.dmi_latency,
                sigma,
            },
        );
        let mut m = m;
        m.r *= self.consistency.scale(monitor::Stream::Dmi);
        let res = filter.apply(&m, Some(self.aiding.dmi_gate));
        if let Ok(u) = &res {
            record_update(
                &mut self.consistency,
                &mut self.stats,
                self.quiet,
                (monitor::Stream::Dmi, r.t),
                u.nis,
                1,
                self.aiding.dmi_gate,
            );
        }
        match res {
            Ok(u) if u.dx.is_some() => {
                self.stats.dmi_used += 1;
                self.stats.dmi_nis_sum += u.nis;
            }
            Ok(u) => {
                self.stats.dmi_rejected += 1;
                log_event!(
                    self,
                    debug,
                    t = r.t,
                    nis = u.nis,
                    "DMI increment refused by the gate"
                );
            }
            Err(_) => self.stats.covariance_faults += 1,
        }
        self.aiding.dmi_start = Some(*r);
        filter.start_dmi_span();
    }

    /// A camera frame epoch at the current state time: clones the pose for the
    /// relative-pose measurement that will start here.
    pub fn push_camera_epoch(&mut self) {
        if let Some(f) = self.filter.as_mut()
            && self.params.vision.is_some()
        {
            f.clone_pose();
        }
    }

    /// A relative pose between the cloned frame epoch `rel.t0` and now (`rel.t1`).
    pub fn push_relative_pose(&mut self, rel: &measurements::RelativePose) {
        let (Some(v), Some(filter)) = (&self.params.vision, self.filter.as_mut()) else {
            self.stats.vision_skipped += 1;
            return;
        };
        let Some(cam) = filter.camera().copied() else {
            self.stats.vision_skipped += 1;
            return;
        };
        let Some(clone) = filter
            .pose_clone()
            .copied()
            .filter(|c| (c.t - rel.t0).abs() < 1e-3)
        else {
            self.stats.vision_skipped += 1;
            return;
        };
        let now = filter.current_pose();
        let est = filter.estimates_camera();
        let seed = v.formulation == crate::config::VisionFormulation::Seed;
        // The seed's formulation keeps the configured noise, as the seed had it.
        let tracker = self.vision_noise.as_mut().filter(|_| !seed);
        let noise = measurements::VisionNoise {
            rotation_sigma: tracker
                .as_ref()
                .map_or(v.rotation_sigma, |t| t.rotation_sigma()),
            direction_sigma: tracker
                .as_ref()
                .map_or(v.direction_sigma, |t| t.direction_sigma()),
            min_baseline: v.min_baseline,
        };
        // With the relative-pose noise adapted from the innovations (`adapt_noise`)
        // that adaptation is the stream's de-weighting; the monitor then only reports.
        let scale = if tracker.is_some() {
            1.0
        } else {
            self.consistency.scale(monitor::Stream::Vision)
        };
        let (full, dof, gate, res) = if seed {
            let Some(mut m) = measurements::vision_seed(&clone, &now, &cam, rel, &noise) else {
                self.stats.vision_skipped += 1;
                return;
            };
            m.r *= scale;
            let g = self.aiding.vision_gate6;
            (true, 6, g, filter.apply(&m, Some(g)))
        } else if let Some(mut m) =
            measurements::vision_relative_pose(&clone, &now, &cam, rel, &noise, est)
        {
            if let Some(t) = tracker {
                t.record(&m, filter.innovation_cov(&m).as_ref());
            }
            m.r *= scale;
            let g = self.aiding.vision_gate5;
            (true, 5, g, filter.apply(&m, Some(g)))
        } else {
            let mut m =
                measurements::vision_rotation(&clone, &now, &cam, rel, noise.rotation_sigma, est);
            if let Some(t) = tracker {
                t.record(&m, filter.innovation_cov(&m).as_ref());
            }
            m.r *= scale;
            let g = self.aiding.vision_gate3;
            (false, 3, g, filter.apply(&m, Some(g)))
        };
        if let Ok(u) = &res {
            record_update(
                &mut self.consistency,
                &mut self.stats,
                self.quiet,
                (monitor::Stream::Vision, rel.t1),
                u.nis,
                dof,
                gate,
            );
        }
        let in_force = self.vision_noise.as_mut().map(|t| t.in_force());
        self.stats.vision_sigma_in_force = in_force.map(|(now, _)| now);
        if let Some(((rot, dir), true)) = in_force {
            log_event!(
                self,
                info,
                t = rel.t1,
                rotation_sigma_deg = rot.to_degrees(),
                direction_sigma_deg = dir.to_degrees(),
                "relative-pose noise in force, from the innovations"
            );
        }
        match res {
            Ok(u) if u.dx.is_some() => {
                if full {
                    self.stats.vision_used += 1;
                    self.stats.vision_nis_sum += u.nis;
                } else {
                    self.stats.vision_rotation_only += 1;
                }
            }
            Ok(u) => {
                self.stats.vision_rejected += 1;
                log_event!(
                    self,
                    debug,
                    t = rel.t1,
                    nis = u.nis,
                    "relative pose refused by the gate"
                );
            }
            Err(_) => self.stats.covariance_faults += 1,
        }
    }

    /// True when this sample continues a run of samples that are exactly linear in all
    /// six channels: no real sensor does that; a logger interpolating across dropped
    /// packets does (KITTI's OXTS has 1.6 s stretches). Such data get extra process noise.
    fn synthetic_check(&mut self, raw: &ImuSample) -> bool {
        // Mean rates are linear in the interval midpoints when the logger interpolated
        // the raw rates linearly in time (the spacing need not be uniform).
        let linear = match self.recent_raw {
            [Some(a), Some(b)] => {
                let mid = |s: &ImuSample| s.t - 0.5 * s.dt;
                let slope = |p: &ImuSample, q: &ImuSample, k: usize| {
                    let h = mid(q) - mid(p);
                    let w = (q.dtheta_b[k] / q.dt - p.dtheta_b[k] / p.dt) / h;
                    let f = (q.dvel_b[k] / q.dt - p.dvel_b[k] / p.dt) / h;
                    (w, f)
                };
                (0..3).all(|k| {
                    let ((w0, f0), (w1, f1)) = (slope(&a, &b, k), slope(&b, raw, k));
                    (w1 - w0).abs() <= 1e-4 * w1.abs().max(1e-3)
                        && (f1 - f0).abs() <= 1e-4 * f1.abs().max(1e-2)
                })
            }
            _ => false,
        };
        self.recent_raw = [self.recent_raw[1], Some(*raw)];
        self.linear_run = if linear { self.linear_run + 1 } else { 0 };
        let untrusted = self.linear_run >= SYNTHETIC_RUN;
        if untrusted && raw.t - self.last_untrusted_t > 1.0 {
            log_event!(
                self,
                warn,
                t = raw.t,
                "IMU data exactly linear for {SYNTHETIC_RUN}+ samples (a logger's interpolation): not trusted, covariance inflated"
            );
        }
        if untrusted {
            self.last_untrusted_t = raw.t;
        }
        untrusted
    }

    fn accumulate_static_position(&mut self, fix: &GnssFix) {
        let (sum, n, origin) = &mut self.static_pos_sum;
        if *n == 0 {
            *origin = fix.pos;
        }
        *sum += fix.pos.ned_from(origin);
        *n += 1;
    }

    fn align_step(&mut self, raw: &ImuSample, full: bool) {
        let mode = self.params.alignment.mode;
        if mode == AlignmentMode::Motion {
            return;
        }
        if self.stationary && full {
            self.static_acc.push(raw);
        } else if !self.stationary && full && self.detector_window_full() {
            // Motion before the averaging time was reached.
            if self.static_acc.time >= 10.0 {
                self.finish_static(raw.t);
            } else {
                self.static_acc.clear();
                self.static_pos_sum.1 = 0;
            }
            return;
        }
        if self.static_acc.time >= self.params.alignment.static_time_s {
            self.finish_static(raw.t);
        }
    }

    fn detector_window_full(&self) -> bool {
        self.stats.imu_samples as f64 * self.params.imu_dt >= self.params.zupt_detector.window_s
    }

    fn finish_static(&mut self, t: f64) {
        let (sum, n, origin) = self.static_pos_sum;
        if n == 0 {
            return; // no position yet: keep averaging until a fix arrives
        }
        let antenna = origin.offset_ned(&(sum / n as f64));
        if self.params.alignment.mode == AlignmentMode::Auto {
            // A gyro whose bias dwarfs the Earth's rate (MEMS: ~0.2 °/s against
            // 15 °/h) cannot find north at rest; a heading with σ of tens of degrees
            // would break the filter's small-angle error model. Wait for the GNSS
            // track instead (the in-motion alignment).
            let yaw_sigma =
                align::static_alignment_sigma(&self.params, antenna.lat, self.static_acc.time).z;
            if yaw_sigma > align::MAX_GYROCOMPASS_YAW_SIGMA {
                log_event!(
                    self,
                    info,
                    t,
                    heading_sigma_deg = yaw_sigma.to_degrees(),
                    gyro_bias_deg_h = self.params.gyro_bias_sigma.to_degrees() * 3600.0,
                    "gyrocompassing cannot find the heading with this gyro: aligning in motion from the GNSS track once the vehicle drives"
                );
                self.rest_gyro = Some(align::RestGyro {
                    t_end: t,
                    mean_rate_b: self.static_acc.dtheta_b / self.static_acc.time,
                    averaged_s: self.static_acc.time,
                });
                self.static_acc.clear();
                self.static_pos_sum.1 = 0;
                return;
            }
        }
        let sigma = self.fixes[1]
            .map(|f| f.sigma_ned / (n as f64).sqrt())
            .unwrap_or(Vector3::repeat(1.0));
        let Some(mut filter) = align::from_static(
            &self.params,
            &self.static_acc,
            t,
            antenna,
            sigma.add_scalar(0.05),
        ) else {
            return;
        };
        // The averaged fix is the antenna: move to the IMU with the aligned attitude.
        let mut nav = *filter.nav();
        nav.pos = antenna.offset_ned(&(-(nav.q_nb * self.params.gnss_lever_b)));
        filter = NavFilter::new(
            nav,
            *filter.imu_errors(),
            filter.covariance().clone(),
            self.params.clone(),
        );
        // The averaged fixes share the receiver's correlated error (about the last
        // `static_acc.time` seconds of fixes were averaged).
        if let Some(last) = self.fixes[1] {
            filter.couple_alignment_to_receiver_error(&last.sigma_ned, self.static_acc.time);
        }
        let e = crate::attitude::Euler::from_quaternion(&nav.q_nb);
        log_event!(
            self,
            info,
            t,
            averaged_s = self.static_acc.time,
            roll_deg = e.roll.to_degrees(),
            pitch_deg = e.pitch.to_degrees(),
            yaw_deg = e.yaw.to_degrees(),
            "static alignment done"
        );
        self.filter = Some(filter);
        self.last_gnss_accept = t;
        self.set_mode(NavMode::Stationary, t);
    }

    fn try_motion_alignment(&mut self) {
        if self.params.alignment.mode == AlignmentMode::Static {
            return;
        }
        let [Some(older), Some(newer)] = self.fixes else {
            return;
        };
        if self.stationary || newer.t - older.t > align::MOTION_CHORD_S {
            return;
        }
        let speed = newer
            .v_n
            .map(|v| v.xy().norm())
            .unwrap_or(newer.pos.ned_from(&older.pos).xy().norm() / (newer.t - older.t));
        if speed < self.params.alignment.motion_min_speed_mps {
            return;
        }
        if let Some(f) = align::from_motion(&self.params, &older, &newer, self.rest_gyro.as_ref()) {
            let e = crate::attitude::Euler::from_quaternion(&f.nav().q_nb);
            log_event!(
                self,
                info,
                t = newer.t,
                speed,
                yaw_deg = e.yaw.to_degrees(),
                "in-motion alignment done"
            );
            self.filter = Some(f);
            self.last_gnss_accept = newer.t;
            self.set_mode(NavMode::GnssAided, newer.t);
        }
    }
}

#[cfg(test)]
mod tests;
