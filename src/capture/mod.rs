//! Recorded captures: MCAP files holding exactly the bytes each device sent.
//!
//! One channel per device, raw bytes in read order, `log_time` = host receive time
//! [ns since the Unix epoch, UTC]. Channels and encodings (docs/captures.md lists them too):
//!
//! | topic | message encoding | schema | content |
//! |---|---|---|---|
//! | `/ln200/raw` | `x-ln200-hdlc` | – | LN-200 serial line bits, packed LSB first, as read |
//! | `/ln200/raw` | `x-ln200-frame` | – | pre-deframed link: one frame (payload + FCS) per read |
//! | `/gps/nmea` | `x-nmea0183` | – | NMEA 0183 bytes as received |
//! | `/dmi/raw` | `x-candump` | – | DMI CAN frames as candump lines |
//! | `/events/raw` | `x-candump` | – | tape-trigger CAN frames as candump lines |
//! | `/laser/raw` | `x-laser-profiler` | – | bumper and rear laser frames (`drivers::laser`) as received |
//! | `/camera/image` | `protobuf` | `foxglove.RawImage` | 1300×1030 `bayer_rggb8`, timestamp = exposure |
//! | `/gps/fix` | `protobuf` | `foxglove.LocationFix` | decoded GNSS fixes, for viewing |
//! | `/truth/nav` | `json` | – | simulator: truth per IMU epoch |
//! | `/truth/imu` | `json` | – | simulator: error-free increments per epoch |
//! | `/truth/tapes` | `json` | – | simulator: surveyed pose of each tape mark |
//! | `/truth/road` | `json` | – | simulator: the road under the bumper at each laser sample |
//! | `/nav/fix`, `/nav/state` | `protobuf`, `json` | `foxglove.LocationFix`, – | recorder: the daemon's solutions |
//! | `/recorder/gaps` | `json` | – | recorder: messages the bus dropped before the recorder saw them |
//!
//! Metadata records: `georef.devices` (device configuration and calibration as TOML),
//! `georef.config` (navigation configuration), `georef.simulator` (scenario, seed and
//! error draws) in simulated captures, `georef.recorder` (totals, at the end) in
//! recordings.

pub mod decode;
pub mod devices;
pub mod foxglove;
pub mod reader;
pub mod truth;
pub mod writer;

pub use reader::{CaptureItem, CaptureReader, CapturedMessage, ChannelInfo, ReadEnd};
pub use writer::{CaptureOptions, CaptureWriter, ChannelId, ChunkCompression};

use std::path::{Path, PathBuf};

pub const TOPIC_LN200: &str = "/ln200/raw";
pub const TOPIC_NMEA: &str = "/gps/nmea";
pub const TOPIC_DMI: &str = "/dmi/raw";
pub const TOPIC_EVENTS: &str = "/events/raw";
pub const TOPIC_LASER: &str = "/laser/raw";
pub const TOPIC_TRUTH_ROAD: &str = "/truth/road";
pub const TOPIC_CAMERA: &str = "/camera/image";
pub const TOPIC_GPS_FIX: &str = "/gps/fix";
pub const TOPIC_TRUTH_NAV: &str = "/truth/nav";
pub const TOPIC_TRUTH_IMU: &str = "/truth/imu";
pub const TOPIC_TRUTH_TAPES: &str = "/truth/tapes";
pub const TOPIC_RECORDER_GAPS: &str = "/recorder/gaps";

pub const ENC_LN200_HDLC: &str = "x-ln200-hdlc";
pub const ENC_LN200_FRAME: &str = "x-ln200-frame";
pub const ENC_NMEA: &str = "x-nmea0183";
pub const ENC_CANDUMP: &str = "x-candump";
pub const ENC_LASER: &str = "x-laser-profiler";

pub const META_DEVICES: &str = "georef.devices";
pub const META_SIMULATOR: &str = "georef.simulator";
/// The navigation configuration (georef.toml) matching the installation.
pub const META_CONFIG: &str = "georef.config";
/// The recorder's totals (messages, bytes, losses per source), written at the end.
pub const META_RECORDER: &str = "georef.recorder";

#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("reading the capture: {0}")]
    Read(#[from] std::io::Error),
    #[error("not an MCAP capture: {0}")]
    NotMcap(String),
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
}

impl CaptureError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_owned(),
            source,
        }
    }
}

/// Opens a capture file for a linear read.
pub fn open(path: &Path) -> Result<CaptureReader<std::io::BufReader<std::fs::File>>, CaptureError> {
    let f = std::fs::File::open(path).map_err(|e| CaptureError::io(path, e))?;
    CaptureReader::new(std::io::BufReader::with_capacity(1 << 20, f))
}

/// The navigation configuration a capture carries (`georef.config` metadata), read
/// from the records before its first message, where our writers put metadata.
pub fn read_config_toml(path: &Path) -> Result<Option<String>, CaptureError> {
    let mut reader = open(path)?;
    while let Some(item) = reader.next_item()? {
        match item {
            CaptureItem::Metadata { name, mut entries } if name == META_CONFIG => {
                return Ok(entries.remove("toml"));
            }
            CaptureItem::Metadata { .. } => {}
            CaptureItem::Message(_) => break,
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests;
