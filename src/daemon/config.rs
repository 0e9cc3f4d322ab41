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
    "aiding",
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
    pub aiding: AidingSection,
}

/// The daemon's side of DMI and vision aiding (the measurement models are in
/// `[dmi]` and `[vision_aiding]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AidingSection {
    /// Camera–IMU calibration (`georef calibrate camera-imu` output): takes
    /// precedence over `vision_aiding.mount_rpy_deg` and `[devices.camera]`.
    pub camera_imu: Option<PathBuf>,
    /// How far back a late measurement is still applied at its own time [s]: must
    /// cover the VO's latency (~1.8 s from a pose's first frame at 3 frames/s).
    pub history_s: f64,
}

impl Default for AidingSection {
    fn default() -> Self {
        Self {
            camera_imu: None,
            history_s: super::fusion::FusionConfig::default().history_s,
        }
    }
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
    /// The CAN bus of the DMI (id 0x310) and the tape-event trigger (0x320).
    pub can: Option<CanPort>,
    /// The DVC camera.
    pub camera: Option<CameraPort>,
}

/// Where the DMI and tape-event CAN frames come from (`source = …`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "lowercase", deny_unknown_fields)]
pub enum CanPort {
    /// A kernel CAN interface (`can0`), kernel receive stamps. Needs a build with
    /// `--features socketcan`.
    Socketcan { iface: String },
    /// A USB-CAN adapter speaking slcan (LAWICEL) on a serial port, for kernels
    /// without CAN.
    Slcan {
        path: PathBuf,
        #[serde(default = "default_can_bitrate")]
        bitrate_bps: u32,
        /// Interface name written into the recorded candump lines.
        #[serde(default = "default_can_iface")]
        iface: String,
    },
    /// A `candump -L` log standing in for the bus (bench tests): played at its
    /// recorded pace, or as fast as read with `realtime = false`.
    Candump {
        path: PathBuf,
        #[serde(default = "default_true")]
        realtime: bool,
    },
}

/// Where the camera frames come from (`source = …`); the image size is
/// `devices.camera.width × height`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "lowercase", deny_unknown_fields)]
pub enum CameraPort {
    /// A V4L2 capture device streaming RGGB8 (`/dev/v4l/by-id/…`). Needs a build with
    /// `--features v4l`.
    V4l {
        device: PathBuf,
        /// mmap buffers queued in the driver.
        #[serde(default = "default_buffers")]
        buffers: u32,
        /// Buffer stamp → middle of the exposure [s], added (camera and driver
        /// property, calibrated).
        #[serde(default)]
        stamp_to_exposure_s: f64,
    },
    /// The frames of a recorded capture standing in for the camera (bench tests),
    /// at their recorded pace or, with `realtime = false`, as fast as read.
    Capture {
        path: PathBuf,
        #[serde(default = "default_true")]
        realtime: bool,
    },
}

fn default_can_bitrate() -> u32 {
    500_000
}

fn default_can_iface() -> String {
    "can0".into()
}

fn default_true() -> bool {
    true
}

fn default_buffers() -> u32 {
    4
}

impl CanPort {
    /// The source, for logs and warnings.
    pub fn describe(&self) -> String {
        match self {
            CanPort::Socketcan { iface } => format!("socketcan {iface}"),
            CanPort::Slcan { path, .. } => format!("slcan {}", path.display()),
            CanPort::Candump { path, .. } => format!("candump log {}", path.display()),
        }
    }

    fn validate(&self) -> Result<(), String> {
        match self {
            CanPort::Socketcan { iface } => {
                if iface.is_empty() || iface.len() > crate::drivers::can::MAX_IFACE {
                    return Err(format!("iface `{iface}` is not a CAN interface name"));
                }
                if !cfg!(feature = "socketcan") {
                    return Err(
                        "source = \"socketcan\" needs a build with `--features socketcan` \
                         (or use an slcan adapter)"
                            .into(),
                    );
                }
            }
            CanPort::Slcan {
                path,
                bitrate_bps,
                iface,
            } => {
                if path.as_os_str().is_empty() {
                    return Err("path is empty".into());
                }
                if super::can::slcan_bitrate_code(*bitrate_bps).is_none() {
                    return Err(format!(
                        "bitrate_bps = {bitrate_bps} is not an slcan rate (10k, 20k, 50k, 100k, 125k, 250k, 500k, 800k, 1M)"
                    ));
                }
                if iface.is_empty() || iface.len() > crate::drivers::can::MAX_IFACE {
                    return Err(format!("iface `{iface}` is not a CAN interface name"));
                }
            }
            CanPort::Candump { path, .. } => {
                if path.as_os_str().is_empty() {
                    return Err("path is empty".into());
                }
            }
        }
        Ok(())
    }
}

impl CameraPort {
    /// The source, for logs and warnings.
    pub fn describe(&self) -> String {
        match self {
            CameraPort::V4l { device, .. } => format!("v4l {}", device.display()),
            CameraPort::Capture { path, .. } => format!("capture {}", path.display()),
        }
    }

    fn validate(&self) -> Result<(), String> {
        match self {
            CameraPort::V4l {
                device,
                buffers,
                stamp_to_exposure_s,
            } => {
                if device.as_os_str().is_empty() {
                    return Err("device is empty".into());
                }
                if !(1..=32).contains(buffers) {
                    return Err(format!("buffers = {buffers} is outside 1..=32"));
                }
                if !(stamp_to_exposure_s.is_finite() && stamp_to_exposure_s.abs() <= 1.0) {
                    return Err(format!(
                        "stamp_to_exposure_s = {stamp_to_exposure_s} is outside ±1 s"
                    ));
                }
                if !cfg!(feature = "v4l") {
                    return Err(
                        "source = \"v4l\" needs a build with `--features v4l` (libclang-dev)"
                            .into(),
                    );
                }
            }
            CameraPort::Capture { path, .. } => {
                if path.as_os_str().is_empty() {
                    return Err("path is empty".into());
                }
            }
        }
        Ok(())
    }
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
        if let Some(c) = &self.ports.can {
            c.validate().map_err(|e| inv(format!("ports.can: {e}")))?;
        }
        if let Some(c) = &self.ports.camera {
            c.validate()
                .map_err(|e| inv(format!("ports.camera: {e}")))?;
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
        let hs = self.aiding.history_s;
        if !(hs.is_finite() && (0.5..=30.0).contains(&hs)) {
            return Err(inv(format!(
                "aiding.history_s must be within 0.5–30 s, got {hs}"
            )));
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

    #[test]
    fn can_and_camera_ports_parse_by_source_and_are_checked() {
        let (_, d) = DaemonConfig::from_toml(
            "[ports.can]\nsource = \"slcan\"\npath = \"/dev/ttyACM0\"\n\
             [ports.camera]\nsource = \"capture\"\npath = \"run.mcap\"\n",
        )
        .unwrap();
        assert_eq!(
            d.ports.can,
            Some(CanPort::Slcan {
                path: "/dev/ttyACM0".into(),
                bitrate_bps: 500_000,
                iface: "can0".into()
            })
        );
        assert_eq!(
            d.ports.camera,
            Some(CameraPort::Capture {
                path: "run.mcap".into(),
                realtime: true
            })
        );
        let bad = |t: &str| DaemonConfig::from_toml(t).unwrap_err().to_string();
        let e = bad("[ports.can]\nsource = \"slcan\"\npath = \"/dev/x\"\nbitrate_bps = 12345\n");
        assert!(e.contains("ports.can") && e.contains("12345"), "{e}");
        let e = bad("[ports.can]\nsource = \"candump\"\npath = \"x.log\"\nspeed = 2\n");
        assert!(e.contains("speed"), "unknown key named: {e}");
        let e = bad("[ports.can]\nsource = \"carrier-pigeon\"\n");
        assert!(e.contains("carrier-pigeon"), "{e}");
        if !cfg!(feature = "v4l") {
            let e = bad("[ports.camera]\nsource = \"v4l\"\ndevice = \"/dev/video0\"\n");
            assert!(e.contains("--features v4l"), "{e}");
        }
        if !cfg!(feature = "socketcan") {
            let e = bad("[ports.can]\nsource = \"socketcan\"\niface = \"can0\"\n");
            assert!(e.contains("--features socketcan"), "{e}");
        }
    }
}
