//! Errors of the simulator: invalid routes, files that cannot be read or parsed,
//! bad generator parameters and acceptance windows that do not fit.

use std::path::PathBuf;
use thiserror::Error;

/// What is wrong with one route segment (see [`SimError::Segment`]).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SegmentProblem {
    /// A length, duration, radius or acceleration that must be > 0 is not.
    #[error("`{field}` must be a finite number > 0, got {value}")]
    NotPositive { field: &'static str, value: f64 },
    /// A value that must be ≥ 0 (spiral lengths, target speed) is not.
    #[error("`{field}` must be a finite number ≥ 0, got {value}")]
    Negative { field: &'static str, value: f64 },
    /// A value outside its plausible range (grades, superelevation).
    #[error("`{field}` = {value} is outside the allowed range [{min}, {max}]")]
    OutOfRange {
        field: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    /// `stop` while the vehicle is still moving.
    #[error(
        "a stop needs zero speed, but the vehicle is moving at {speed_mps} m/s (add a `speed` segment to 0 first)"
    )]
    StopWhileMoving { speed_mps: f64 },
    /// A geometric segment (straight, curve, grade) entered at standstill.
    #[error(
        "a geometric segment needs speed > 0, but the vehicle is stationary (add a `speed` segment first)"
    )]
    NotMoving,
    /// Superelevation without spirals would make the bank angle jump.
    #[error(
        "superelevation {superelevation} needs spiral_in_m > 0 and spiral_out_m > 0 so the bank can ramp continuously"
    )]
    BankWithoutSpiral { superelevation: f64 },
}

/// Every failure of `georef::sim`.
#[derive(Debug, Error)]
pub enum SimError {
    /// A segment of a route failed validation.
    #[error("route `{route}`, segment {index} ({kind}): {problem}")]
    Segment {
        route: String,
        /// Index into `Route::segments` (0-based).
        index: usize,
        /// The segment's `kind` tag.
        kind: &'static str,
        problem: SegmentProblem,
    },
    /// A route-level field is invalid.
    #[error("route `{route}`: {reason}")]
    Route { route: String, reason: String },
    /// The route file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The route TOML did not parse.
    #[error("parsing TOML: {0}")]
    Parse(#[from] toml::de::Error),
    /// A generator parameter is invalid (IMU rate, start time, …).
    #[error("invalid parameter `{name}` = {value}: {reason}")]
    Parameter {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },
    /// A scenario value is invalid.
    #[error("{0}")]
    Invalid(String),
    /// An acceptance outage window could not be placed on the trajectory.
    #[error("cannot place the `{which}` outage window: {reason}")]
    Outage { which: &'static str, reason: String },
}
