//! Solutions as an MCAP file for Foxglove: `/nav/fix` (`foxglove.LocationFix`, the
//! track on the map with its 1σ covariance) and `/nav/state` (JSON: velocity and
//! attitude with their σ, for plots). Time stamps are the solution's GPS time as Unix
//! nanoseconds (UTC scale), the clock of the captures.

use super::{SolutionRecord, SolutionWriter, rpy_deg};
use crate::capture::foxglove::LocationFix;
use crate::capture::{CaptureOptions, CaptureWriter, ChannelId};
use crate::gpstime::{GpsTime, LEAP_SECONDS_2017};
use prost::Message as _;
use std::collections::BTreeMap;
use std::io::{self, Seek, Write};

pub const TOPIC_NAV_FIX: &str = "/nav/fix";
pub const TOPIC_NAV_STATE: &str = "/nav/state";

pub struct McapSolutionWriter<W: Write + Seek> {
    w: Option<CaptureWriter<W>>,
    fix: ChannelId,
    state: ChannelId,
    buf: Vec<u8>,
}

impl<W: Write + Seek> std::fmt::Debug for McapSolutionWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapSolutionWriter").finish_non_exhaustive()
    }
}

fn io_err(e: crate::capture::CaptureError) -> io::Error {
    io::Error::other(e.to_string())
}

impl<W: Write + Seek> McapSolutionWriter<W> {
    pub fn new(out: W) -> io::Result<Self> {
        let mut w = CaptureWriter::new(out, CaptureOptions::default()).map_err(io_err)?;
        let none = BTreeMap::new();
        let fix = w
            .add_location_fix_channel(TOPIC_NAV_FIX, &none)
            .map_err(io_err)?;
        let state = w.add_json_channel(TOPIC_NAV_STATE, &none).map_err(io_err)?;
        Ok(Self {
            w: Some(w),
            fix,
            state,
            buf: Vec::with_capacity(512),
        })
    }
}

impl<W: Write + Seek> SolutionWriter for McapSolutionWriter<W> {
    fn write(&mut self, rec: &SolutionRecord) -> io::Result<()> {
        let Some(w) = self.w.as_mut() else {
            return Err(io::Error::other("MCAP solution writer already finished"));
        };
        let n = &rec.nav;
        let ns = GpsTime {
            week: rec.week,
            sow: n.t,
        }
        .to_unix_ns(LEAP_SECONDS_2017)
        .max(0) as u64;
        let fix = LocationFix::new(&n.pos, rec.sigma.map(|s| s.pos_ned_m), ns, "imu");
        w.write(self.fix, ns, ns, &fix.encode_to_vec())
            .map_err(io_err)?;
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
        serde_json::to_writer(&mut self.buf, &value).map_err(io::Error::other)?;
        w.write(self.state, ns, ns, &self.buf).map_err(io_err)
    }

    fn finish(&mut self) -> io::Result<()> {
        if let Some(w) = self.w.take() {
            let mut inner = w.finish().map_err(io_err)?;
            inner.flush()?;
        }
        Ok(())
    }
}
