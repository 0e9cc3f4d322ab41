//! `georef replay FILE.mcap`: the navigation core on a capture — IMU from the LN-200
//! channel, GNSS from the NMEA channel — and, when the capture carries the
//! simulator's truth, the accuracy summary against it.

use super::replay::{ReplayError, ReplayOptions, ReplayReport, replay};
use crate::capture::decode::{DecodeOptions, Decoded, decode_capture};
use crate::config::Config;
use crate::eval::{EpochError, Reference, Summary, error_at, solution_errors, summarize};
use crate::fusion::Solution;

/// Where the navigation configuration came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigSource {
    CommandLine,
    Capture,
    Default,
}

/// A replayed capture.
#[derive(Debug)]
pub struct CaptureRun {
    pub decoded: Decoded,
    pub config: Config,
    pub config_source: ConfigSource,
    pub report: ReplayReport,
    pub solutions: Vec<Solution>,
    /// Against the truth (empty without it).
    pub errors: Vec<EpochError>,
    pub accuracy: Option<Accuracy>,
}

/// The figures of the core acceptance, measured on a capture with truth.
#[derive(Debug, Clone)]
pub struct Accuracy {
    /// End of the initial stop (first truth epoch moving faster than 0.1 m/s).
    pub motion_start: f64,
    /// Horizontal/vertical/attitude summary with GNSS from 60 s after the end of the
    /// stop (the self-aligned heading has converged), leaving out each outage and
    /// the 20 s after it.
    pub aided: Summary,
    /// Over the whole run after the stop, outages included.
    pub overall: Summary,
    /// (start, end, horizontal error at the end) of each GPS outage.
    pub outages: Vec<(f64, f64, f64)>,
}

#[derive(Debug, thiserror::Error)]
pub enum CaptureReplayError {
    #[error(transparent)]
    Capture(#[from] crate::capture::CaptureError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error("{0}")]
    Other(String),
}

/// Decodes `path` (camera pixels are skipped).
pub fn decode(path: &std::path::Path) -> Result<Decoded, CaptureReplayError> {
    Ok(decode_capture(path, &DecodeOptions::default(), |_, _| {})?)
}

/// Replays a decoded capture. `config`: the command line's, else the one the capture
/// carries, else the defaults. `sink` gets every solution epoch.
pub fn replay_capture(
    decoded: Decoded,
    config: Option<Config>,
    opts: &ReplayOptions,
    mut sink: impl FnMut(&Solution) -> std::io::Result<()>,
) -> Result<CaptureRun, CaptureReplayError> {
    let (mut config, config_source) = match (config, &decoded.config_toml) {
        (Some(c), _) => (c, ConfigSource::CommandLine),
        (None, Some(t)) => (Config::from_toml(t)?, ConfigSource::Capture),
        (None, None) => (Config::default(), ConfigSource::Default),
    };
    // The IMU rate is the link's, whatever the navigation config says.
    config.imu.rate_hz = decoded.devices.ln200.rate_hz;
    tracing::info!(source = ?config_source, "navigation configuration in force");
    config.log();
    let params = config.params()?;
    let mut solutions = Vec::new();
    let report = replay(&decoded.imu, &decoded.gnss, &params, opts, |s| {
        solutions.push(*s);
        sink(s)
    })?;
    let (errors, accuracy) = evaluate(&decoded.truth, &decoded.simulator, &solutions)
        .map_err(CaptureReplayError::Other)?;
    Ok(CaptureRun {
        decoded,
        config,
        config_source,
        report,
        solutions,
        errors,
        accuracy,
    })
}

/// Fills what the caller left unset from the capture: its DMI readings (when
/// `use_dmi`), the distance per tick (`devices.dmi`) and the camera mounting
/// (`devices.camera`), when the capture carries its device record.
pub fn capture_aiding(d: &Decoded, opts: &mut ReplayOptions, use_dmi: bool) {
    if use_dmi && opts.dmi.is_empty() {
        let leap = d.devices.gps.leap_seconds;
        opts.dmi = d
            .dmi
            .iter()
            .map(|s| crate::fusion::DmiReading {
                t: crate::gpstime::GpsTime::from_unix_ns(s.t_unix_ns, leap).sow,
                ticks: s.ticks,
                fault: s.fault,
            })
            .collect();
    }
    if !use_dmi {
        opts.dmi.clear();
    }
    if d.devices_from_capture {
        opts.dmi_m_per_tick
            .get_or_insert(1.0 / d.devices.dmi.ticks_per_m);
        let mount = d.devices.camera.mount();
        opts.camera
            .get_or_insert(crate::filter::measurements::CameraExtrinsics {
                c_bc: mount.c_bc,
                lever_b: mount.lever_b,
                time_offset: 0.0,
            });
    }
}

/// Errors of `solutions` against a capture's truth, and the acceptance figures (both
/// empty without truth). `simulator`: the capture's `georef.simulator` metadata (its
/// outage windows).
pub fn evaluate(
    truth: &[crate::ins::NavState],
    simulator: &std::collections::BTreeMap<String, String>,
    solutions: &[Solution],
) -> Result<(Vec<EpochError>, Option<Accuracy>), String> {
    if truth.len() < 2 {
        return Ok((Vec::new(), None));
    }
    let reference = Reference::new(truth.to_vec())?;
    let errors = solution_errors(solutions, &reference);
    let outages = parse_outages(simulator.get("outages_sow"));
    let accuracy = accuracy(truth, &errors, &outages);
    Ok((errors, Some(accuracy)))
}

fn parse_outages(s: Option<&String>) -> Vec<(f64, f64)> {
    s.map(|s| {
        s.split(',')
            .filter_map(|w| {
                let (a, b) = w.split_once('-')?;
                Some((a.parse().ok()?, b.parse().ok()?))
            })
            .collect()
    })
    .unwrap_or_default()
}

/// Time after the initial stop before the aided figures count: a static alignment
/// leaves the heading off by (gyro bias)/(Ω cos φ), about 4° for 1 °/h, until motion
/// with GNSS makes it observable.
pub const SETTLE_S: f64 = 60.0;

fn accuracy(
    truth: &[crate::ins::NavState],
    errors: &[EpochError],
    outages: &[(f64, f64)],
) -> Accuracy {
    let motion_start = truth
        .iter()
        .find(|s| s.v_n.norm() > 0.1)
        .map_or(f64::INFINITY, |s| s.t);
    let after = |e: &&EpochError| e.t >= motion_start;
    let aided = summarize(
        errors
            .iter()
            .filter(|e| e.t >= motion_start + SETTLE_S)
            .filter(|e| !outages.iter().any(|(a, b)| e.t >= *a && e.t <= b + 20.0)),
    );
    let overall = summarize(errors.iter().filter(after));
    let outages = outages
        .iter()
        .filter_map(|&(a, b)| error_at(errors, b).map(|e| (a, b, e.horizontal())))
        .collect();
    Accuracy {
        motion_start,
        aided,
        overall,
        outages,
    }
}
