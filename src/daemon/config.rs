//! The daemon's configuration: `/etc/georef/georef.toml` holds the navigation
//! settings (the same keys `georef replay --config` reads) plus the sections below.
//! Every section is optional; every value has a default; unknown keys are errors.

use super::serial::SerialConfig;
use crate::capture::devices::DeviceConfig;
use crate::config::{Config, ConfigError};
use crate::output::gpsd::GpsdConfig;
use crate::output::nmea_out::NmeaOutConfig;
use crate::output::rotating::SolutionLogConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Top-level tables that belong to the daemon, not to the navigation settings.
pub const DAEMON_SECTIONS: &[&str] = &[
    "bus",
    "devices",
    "ports",
    "outputs",
    "gpsd",
    "nmea_out",
    "solution_log",
    "recorder",
    "health",
];

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    pub bus: BusSection,
    /// Device protocol settings (LN-200 link, GPS decoder, DMI, events, camera): the
    /// `georef.devices` record of captures.
    pub devices: DeviceConfig,
    pub ports: Ports,
    pub outputs: Outputs,
    pub gpsd: GpsdConfig,
    pub nmea_out: NmeaOutConfig,
    pub solution_log: SolutionLogConfig,
    pub recorder: RecorderSection,
    pub health: HealthSection,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BusSection {
    /// Service names are `{prefix}/imu` …; `georef monitor --prefix` must match.
    pub prefix: String,
}

impl Default for BusSection {
    fn default() -> Self {
        Self {
            prefix: crate::bus::DEFAULT_PREFIX.into(),
        }
    }
}

/// Serial ports of the devices (absent: not fitted).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ports {
    /// LN-200 HDLC bit stream (or deframed frames; see `devices.ln200.link`).
    pub imu: Option<SerialConfig>,
    /// GPS receiver NMEA.
    pub gps: Option<SerialConfig>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Outputs {
    /// Serve gpsd JSON on `gpsd.listen`.
    pub gpsd: bool,
}

impl Default for Outputs {
    fn default() -> Self {
        Self { gpsd: true }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecorderSection {
    pub enabled: bool,
    /// Folder for the recordings (`georef-YYYYmmddTHHMMSSZ.mcap`).
    pub dir: PathBuf,
}

impl Default for RecorderSection {
    fn default() -> Self {
        Self {
            enabled: false,
            dir: PathBuf::from("/var/lib/georef"),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HealthSection {
    /// Seconds between health lines (and `georef/health` messages).
    pub period_s: f64,
    /// No IMU sample for this long [s]: the solution is declared degraded.
    pub imu_silence_s: f64,
    /// No fix used for this long [s] while a GPS port is configured: warn.
    pub gnss_silence_s: f64,
}

impl Default for HealthSection {
    fn default() -> Self {
        Self {
            period_s: 10.0,
            imu_silence_s: 0.5,
            gnss_silence_s: 10.0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DaemonConfigError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {detail}")]
    Parse { path: String, detail: String },
    #[error(transparent)]
    Navigation(#[from] ConfigError),
    #[error("{0}")]
    Invalid(String),
}

impl DaemonConfig {
    /// Reads both parts of a daemon configuration file.
    pub fn load(path: &Path) -> Result<(Config, DaemonConfig), DaemonConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| DaemonConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text).map_err(|e| match e {
            DaemonConfigError::Parse { detail, .. } => DaemonConfigError::Parse {
                path: path.display().to_string(),
                detail,
            },
            other => other,
        })
    }

    pub fn from_toml(text: &str) -> Result<(Config, DaemonConfig), DaemonConfigError> {
        let parse = |detail: String| DaemonConfigError::Parse {
            path: "<text>".into(),
            detail,
        };
        let mut table: toml::Table = toml::from_str(text).map_err(|e| parse(e.to_string()))?;
        let mut daemon = toml::Table::new();
        for s in DAEMON_SECTIONS {
            if let Some(v) = table.remove(*s) {
                daemon.insert((*s).to_owned(), v);
            }
        }
        let nav_text = toml::to_string(&table).map_err(|e| parse(e.to_string()))?;
        let nav = Config::from_toml(&nav_text)?;
        let d: DaemonConfig = daemon
            .try_into()
            .map_err(|e: toml::de::Error| parse(e.to_string()))?;
        d.validate()?;
        Ok((nav, d))
    }

    pub fn validate(&self) -> Result<(), DaemonConfigError> {
        let inv = DaemonConfigError::Invalid;
        DeviceConfig::from_toml(&self.devices.to_toml()).map_err(inv)?;
        for (name, p) in [
            ("ports.imu", &self.ports.imu),
            ("ports.gps", &self.ports.gps),
        ] {
            if let Some(p) = p {
                p.validate().map_err(|e| inv(format!("{name}: {e}")))?;
            }
        }
        self.gpsd
            .validate()
            .map_err(|e| inv(format!("gpsd: {e}")))?;
        self.nmea_out
            .validate()
            .map_err(|e| inv(format!("nmea_out: {e}")))?;
        self.solution_log
            .validate()
            .map_err(|e| inv(format!("solution_log: {e}")))?;
        let h = &self.health;
        for (k, v) in [
            ("health.period_s", h.period_s),
            ("health.imu_silence_s", h.imu_silence_s),
            ("health.gnss_silence_s", h.gnss_silence_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(inv(format!("{k} must be positive, got {v}")));
            }
        }
        if self.bus.prefix.is_empty() || self.bus.prefix.contains(char::is_whitespace) {
            return Err(inv(format!(
                "bus.prefix `{}` is not a service name",
                self.bus.prefix
            )));
        }
        Ok(())
    }

    /// Logs every value in force, one `section.key = value` line each.
    pub fn log(&self) {
        crate::config::log_values(self);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_example_parses_with_every_section() {
        let text = include_str!("../../config/georef.toml");
        let (nav, d) = DaemonConfig::from_toml(text).unwrap();
        assert_eq!(nav.imu.rate_hz, 200.0);
        assert_eq!(d.bus.prefix, "georef");
        // The navigation part alone is what `replay --config` reads.
        Config::from_toml(text).unwrap();
    }

    #[test]
    fn unknown_keys_and_bad_values_are_refused_with_their_name() {
        let e = DaemonConfig::from_toml("[health]\nperiod_s = -1\n").unwrap_err();
        assert!(e.to_string().contains("health.period_s"), "{e}");
        let e = DaemonConfig::from_toml("[ports.imu]\npath = \"/dev/x\"\nbaud = 0\n").unwrap_err();
        assert!(e.to_string().contains("ports.imu"), "{e}");
        assert!(DaemonConfig::from_toml("[gpsd]\nlisten_typo = 1\n").is_err());
        assert!(DaemonConfig::from_toml("[imu]\nrate_hz = -5\n").is_err());
    }
}
