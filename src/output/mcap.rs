//! Solutions as an MCAP file for Foxglove: `/nav/fix` (`foxglove.LocationFix`, the
//! track on the map with its 1σ covariance) and `/nav/state` (JSON: velocity and
//! attitude with their σ, for plots). Time stamps are the solution's GPS time as Unix
//! nanoseconds (UTC scale), the clock of the captures.
//!
//! [`NavChannels`] writes the same two channels into any capture, so the daemon's
//! recorder puts solutions next to the raw device bytes in exactly this form.

use super::{SolutionRecord, SolutionWriter, rpy_deg};
use crate::capture::foxglove::LocationFix;
use crate::capture::{CaptureError, CaptureOptions, CaptureWriter, ChannelId};
use crate::gpstime::{GpsTime, LEAP_SECONDS_2017};
use prost::Message as _;
use std::collections::BTreeMap;
use std::io::{self, Seek, Write};

pub const TOPIC_NAV_FIX: &str = "/nav/fix";
pub const TOPIC_NAV_STATE: &str = "/nav/state";

/// The `/nav/fix` and `/nav/state` channels of one capture.
#[derive(Debug)]
pub struct NavChannels {
    fix: ChannelId,
    state: ChannelId,
    buf: Vec<u8>,
}

impl NavChannels {
    /// Declares both channels in `w`.
    pub fn add<W: Write + Seek>(w: &mut CaptureWriter<W>) -> Result<Self, CaptureError> {
        let none = BTreeMap::new();
        let fix = w.add_location_fix_channel(TOPIC_NAV_FIX, &none)?;
        let state = w.add_json_channel(TOPIC_NAV_STATE, &none)?;
        Ok(Self {
            fix,
            state,
            buf: Vec::with_capacity(512),
        })
    }

    /// Writes one solution epoch. Its GPS time (as Unix ns) is the publish time and
    /// the fix's timestamp; `log_time_ns` is the capture's log time (the host clock
    /// of the raw channels in a recording), or the GPS time when `None`.
    pub fn write<W: Write + Seek>(
        &mut self,
        w: &mut CaptureWriter<W>,
        rec: &SolutionRecord,
        log_time_ns: Option<u64>,
    ) -> Result<(), CaptureError> {
        let n = &rec.nav;
        let ns = GpsTime {
            week: rec.week,
            sow: n.t,
        }
        .to_unix_ns(LEAP_SECONDS_2017)
        .max(0) as u64;
        let log = log_time_ns.unwrap_or(ns);
        let fix = LocationFix::new(&n.pos, rec.sigma.map(|s| s.pos_ned_m), ns, "imu");
        w.write(self.fix, log, ns, &fix.encode_to_vec())?;
        self.buf.clear();
        let [r, p, y] = rpy_deg(n);
        let sigma = rec.sigma.map(|s| {
            (
                <[f64; 3]>::from(s.pos_ned_m),
                <[f64; 3]>::from(s.vel_ned_mps),
                s.att_rpy_rad.map(f64::to_degrees).into(),
            )
        });
        let value = serde_json::json!({
            "week": rec.week,
            "sow": n.t,
            "v_ned": [n.v_n.x, n.v_n.y, n.v_n.z],
            "rpy_deg": [r, p, y],
            "sigma_pos_ned_m": sigma.map(|s| s.0),
            "sigma_vel_ned_mps": sigma.map(|s| s.1),
            "sigma_rpy_deg": sigma.map(|s: ([f64; 3], [f64; 3], [f64; 3])| s.2),
        });
        serde_json::to_writer(&mut self.buf, &value)
            .map_err(|e| CaptureError::Read(io::Error::other(e)))?;
        w.write(self.state, log, ns, &self.buf)
    }
}

pub struct McapSolutionWriter<W: Write + Seek> {
    w: Option<CaptureWriter<W>>,
    channels: NavChannels,
}

impl<W: Write + Seek> std::fmt::Debug for McapSolutionWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapSolutionWriter").finish_non_exhaustive()
    }
}

fn io_err(e: CaptureError) -> io::Error {
    io::Error::other(e.to_string())
}

impl<W: Write + Seek> McapSolutionWriter<W> {
    pub fn new(out: W) -> io::Result<Self> {
        let mut w = CaptureWriter::new(out, CaptureOptions::default()).map_err(io_err)?;
        let channels = NavChannels::add(&mut w).map_err(io_err)?;
        Ok(Self {
            w: Some(w),
            channels,
        })
    }
}

impl<W: Write + Seek> SolutionWriter for McapSolutionWriter<W> {
    fn write(&mut self, rec: &SolutionRecord) -> io::Result<()> {
        let Some(w) = self.w.as_mut() else {
            return Err(io::Error::other("MCAP solution writer already finished"));
        };
        self.channels.write(w, rec, None).map_err(io_err)
    }

    fn finish(&mut self) -> io::Result<()> {
        if let Some(w) = self.w.take() {
            let mut inner = w.finish().map_err(io_err)?;
            inner.flush()?;
        }
        Ok(())
    }
}
