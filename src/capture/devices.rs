//! The device configuration a capture carries in its `georef.devices` metadata
//! record (as TOML), so a capture can be decoded without the vehicle's config file:
//! link settings, scale factors, latencies, camera calibration and lever arms.

use crate::drivers::ln200::Ln200Config;
use crate::sim::camera::CameraModel;
use serde::{Deserialize, Serialize};

/// GPS receiver (NMEA) settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GpsDevice {
    /// Sentences the receiver sends every epoch (GGA, RMC, GST, VTG).
    pub sentences: Vec<String>,
    /// GPS − UTC [s].
    pub leap_seconds: i32,
    /// Antenna phase centre in the IMU body frame (forward, right, down) [m].
    pub lever_b_m: [f64; 3],
    /// Receiver UERE for σ from HDOP when GST is absent [m].
    pub uere_m: f64,
}

impl Default for GpsDevice {
    fn default() -> Self {
        Self {
            sentences: ["RMC", "VTG", "GGA", "GST"].map(String::from).to_vec(),
            leap_seconds: crate::gpstime::LEAP_SECONDS_2017,
            lever_b_m: [0.0; 3],
            uere_m: 1.0,
        }
    }
}

/// DMI (wheel encoder on CAN).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DmiDevice {
    pub ticks_per_m: f64,
    pub bus_latency_s: f64,
}

impl Default for DmiDevice {
    fn default() -> Self {
        Self {
            ticks_per_m: 1000.0,
            bus_latency_s: 0.0002,
        }
    }
}

/// Tape-event trigger (photo-eye on CAN).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EventDevice {
    pub bus_latency_s: f64,
    /// Photo-eye spot in the IMU body frame [m] (on the road surface).
    pub trigger_lever_b_m: [f64; 3],
}

impl Default for EventDevice {
    fn default() -> Self {
        Self {
            bus_latency_s: 0.0002,
            trigger_lever_b_m: [2.5, 0.0, 1.0],
        }
    }
}

/// Camera calibration (pixels) and mounting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraDevice {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Brown–Conrady coefficients on normalized coordinates (corrected = distorted + D).
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    /// Camera → body rotation as roll, pitch, yaw of the vision frame [rad] (Table 8).
    pub mount_rpy_rad: [f64; 3],
    /// Optical centre in the IMU body frame [m].
    pub lever_b_m: [f64; 3],
    pub exposure_s: f64,
}

impl CameraDevice {
    /// The device record of a calibrated camera on `mount`.
    pub fn new(
        m: &CameraModel,
        mount_rpy_rad: [f64; 3],
        lever_b_m: [f64; 3],
        exposure_s: f64,
    ) -> Self {
        Self {
            width: m.width as u32,
            height: m.height as u32,
            fx: m.fx,
            fy: m.fy,
            cx: m.cx,
            cy: m.cy,
            k1: m.k1,
            k2: m.k2,
            p1: m.p1,
            p2: m.p2,
            mount_rpy_rad,
            lever_b_m,
            exposure_s,
        }
    }

    /// The installation this record describes (Table 8 angles and lever arm).
    pub fn mount(&self) -> crate::sim::camera::CameraMount {
        let [roll, pitch, yaw] = self.mount_rpy_rad;
        crate::sim::camera::CameraMount::from_table8(
            roll,
            pitch,
            yaw,
            nalgebra::Vector3::from(self.lever_b_m),
        )
    }

    /// The lens model this record describes.
    pub fn model(&self) -> CameraModel {
        CameraModel {
            width: self.width as usize,
            height: self.height as usize,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            k1: self.k1,
            k2: self.k2,
            p1: self.p1,
            p2: self.p2,
            lens: crate::vision::LensModel::Inverse,
        }
    }
}

impl Default for CameraDevice {
    fn default() -> Self {
        let (r, p, y) = crate::sim::camera::TABLE8_RPY_RAD;
        let mount = crate::sim::camera::CameraMount::default();
        Self::new(
            &CameraModel::dvc1310c(),
            [r, p, y],
            mount.lever_b.into(),
            0.002,
        )
    }
}

/// The laser profile system (bumper and rear height lasers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaserDevice {
    pub rate_hz: f64,
    /// From the sample to the host's receive time [s].
    pub latency_s: f64,
    /// The channels in frame order.
    pub channels: Vec<crate::drivers::laser::LaserChannel>,
}

/// Everything `georef.devices` holds.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeviceConfig {
    pub ln200: Ln200Config,
    pub gps: GpsDevice,
    pub dmi: DmiDevice,
    pub events: EventDevice,
    pub camera: CameraDevice,
    /// Present when the van carries the laser profile system.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub laser: Option<LaserDevice>,
}

impl DeviceConfig {
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Parses and checks the values a decoder depends on.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let d: Self = toml::from_str(text).map_err(|e| format!("georef.devices: {e}"))?;
        d.ln200
            .validate()
            .map_err(|e| format!("georef.devices: {e}"))?;
        // Values that reach σ, times and lever arms: finite, and positive or ≥ 0.
        let c = &d.camera;
        let finite = d
            .gps
            .lever_b_m
            .iter()
            .chain(&d.events.trigger_lever_b_m)
            .chain(&c.lever_b_m)
            .chain(&c.mount_rpy_rad)
            .chain(&[c.cx, c.cy, c.k1, c.k2, c.p1, c.p2])
            .all(|v| v.is_finite());
        let positive = [d.gps.uere_m, c.fx, c.fy]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0);
        let non_negative = [d.dmi.bus_latency_s, d.events.bus_latency_s, c.exposure_s]
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0);
        if !(finite && positive && non_negative) {
            return Err(
                "georef.devices: lever arms, mount angles and camera values must be finite, gps.uere_m and the focal lengths positive, latencies and exposure ≥ 0".into(),
            );
        }
        if !(d.dmi.ticks_per_m.is_finite() && d.dmi.ticks_per_m > 0.0) {
            return Err(format!(
                "georef.devices: dmi.ticks_per_m must be positive, not {}",
                d.dmi.ticks_per_m
            ));
        }
        if let Some(l) = &d.laser {
            let beams_ok = l.channels.iter().all(|c| {
                let n = nalgebra::Vector3::from(c.beam_b).norm();
                c.mount_b_m.iter().all(|x| x.is_finite()) && (n - 1.0).abs() < 1e-3
            });
            if !(l.rate_hz > 0.0 && l.latency_s >= 0.0 && beams_ok && !l.channels.is_empty()) {
                return Err(
                    "georef.devices: laser needs a positive rate, latency ≥ 0 and channels with finite mounts and unit beams".into(),
                );
            }
        }
        Ok(d)
    }

    /// The NMEA decoder settings these devices imply.
    pub fn nmea_decoder(&self) -> crate::drivers::nmea::NmeaDecoderConfig {
        use crate::drivers::nmea::SentenceSet;
        let mut expect = SentenceSet::NONE;
        for s in &self.gps.sentences {
            expect.insert(match s.as_str() {
                "GGA" => SentenceSet::GGA,
                "RMC" => SentenceSet::RMC,
                "GST" => SentenceSet::GST,
                "VTG" => SentenceSet::VTG,
                _ => SentenceSet::NONE,
            });
        }
        crate::drivers::nmea::NmeaDecoderConfig {
            expect,
            leap_seconds: self.gps.leap_seconds,
            date: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_round_trip() {
        let d = DeviceConfig::default();
        assert_eq!(DeviceConfig::from_toml(&d.to_toml()).unwrap(), d);
        assert!(
            DeviceConfig::from_toml("[ln200]\nbogus = 1\n")
                .unwrap_err()
                .contains("bogus")
        );
    }
}
