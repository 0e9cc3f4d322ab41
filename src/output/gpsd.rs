//! A gpsd-compatible JSON server (gpsd_json(5), protocol 3), so `gpspipe -w`, `cgps`
//! and the Python `gps` client read the navigation solution as if from gpsd.
//!
//! On connect a client gets `VERSION`. Requests: `?WATCH={"enable":true,"json":true}`
//! (reply `DEVICES` + `WATCH`, then a stream of `TPV`, `GST` and `ATT` at
//! [`GpsdConfig::rate_hz`]), `?WATCH={"enable":false}`, `?POLL;`, `?VERSION;`,
//! `?DEVICES;`, `?DEVICE;`; anything else gets an `ERROR`. Only JSON is streamed:
//! a watch asking for `nmea` or `raw` is answered with `"nmea":false,"raw":0` (the
//! NMEA sentences are served by [`nmea_out`](super::nmea_out) instead). Requests may be split across
//! reads, several may share a line, and a line may end in `;`, LF or CR-LF. A client
//! that sends more than [`MAX_REQUEST_BYTES`] without completing a request gets an
//! `ERROR` and is disconnected.
//!
//! Reports are formatted once per slot for all clients and fanned out on a broadcast
//! channel; a client that reads too slowly skips reports (counted) and one that stops
//! reading is dropped after [`WRITE_TIMEOUT`]. Nothing a client does can stall the
//! producer.
//!
//! Field choices (gpsd's libgps parses strictly, so only fields it knows are sent):
//! - `mode` 3 with `status` 6 (GNSS+DR) when GNSS-aided or stationary, `status` 5
//!   (DR) in a GNSS outage; `mode` 1 (no fix, no position) while aligning or degraded.
//! - `altHAE` only: there is no geoid model here, so no `altMSL`/`alt`.
//! - `epx`, `epy`, `epv`, `eps`, `epc` are 95 % bounds, 1.96 σ of the filter's 1σ:
//!   gpsd's own error model multiplies DOPs by a UERE stated at 95 % confidence, so
//!   clients expect that scale. `eph` is √(epx² + epy²), as gpsd's HDOP × UERE gives.
//! - `ept` is one 200 Hz IMU interval: the time tag is the IMU epoch's.
//! - `GST` carries the 1σ values (major/minor/orientation of the horizontal error
//!   ellipse, lat/lon/alt σ), as gpsd relays a receiver's NMEA GST; no `rms` (there
//!   are no pseudorange residuals).
//! - `ATT`: `heading` (deg true), `pitch`, `roll` [deg].

use super::{FixKind, RateGate, ground_track, yaw_0_360};
use crate::bus::NavMsg;
use crate::gpstime::{GpsTime, LEAP_SECONDS_2017};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::io;
use std::net::{Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{broadcast, watch};
use tokio::task::JoinSet;

/// gpsd's registered port.
pub const DEFAULT_PORT: u16 = 2947;
/// Protocol version announced in `VERSION` (that of gpsd 3.25).
pub const PROTO_MAJOR: u32 = 3;
pub const PROTO_MINOR: u32 = 15;
/// Longest partial request kept per client [bytes]; gpsd itself allows 80 per line.
pub const MAX_REQUEST_BYTES: usize = 8 * 1024;
/// A client whose socket accepts no data for this long is disconnected.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(5);
/// Reports buffered per client before a slow client starts skipping.
const REPORT_QUEUE: usize = 64;
/// 95 % two-sided bound of a Gaussian in σ.
const SIGMA_95: f64 = 1.96;
/// Time-stamp error reported as `ept`: one IMU interval at 200 Hz [s].
const EPT_S: f64 = 0.005;
/// `flags` of the `DEVICE` object: SEEN_GPS.
const SEEN_GPS: u32 = 1;

/// Settings of the gpsd server (`[output.gpsd]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GpsdConfig {
    /// Address to listen on; loopback by default (expose it on purpose).
    pub listen: SocketAddr,
    /// Report rate [Hz], decimated from the solution stream by GPS time slots.
    pub rate_hz: f64,
    /// Device path reported in `DEVICES` and every report.
    pub device: String,
    /// Clients served at once; more are refused with an `ERROR`.
    pub max_clients: usize,
    /// GPS − UTC [s] for the `time` fields.
    pub leap_seconds: i32,
}

impl Default for GpsdConfig {
    fn default() -> Self {
        Self {
            listen: SocketAddr::from((Ipv4Addr::LOCALHOST, DEFAULT_PORT)),
            rate_hz: 10.0,
            device: "georef".to_string(),
            max_clients: 32,
            leap_seconds: LEAP_SECONDS_2017,
        }
    }
}

impl GpsdConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !(self.rate_hz > 0.0 && self.rate_hz <= 1000.0) {
            return Err(format!(
                "gpsd rate_hz must be in (0, 1000], got {}",
                self.rate_hz
            ));
        }
        // libgps keeps the path in a 128-byte buffer; printable ASCII keeps it
        // readable everywhere it is shown.
        if self.device.is_empty()
            || self.device.len() > 127
            || !self.device.bytes().all(|b| (0x20..0x7f).contains(&b))
        {
            return Err(format!(
                "gpsd device must be 1..127 printable ASCII characters, got {:?}",
                self.device
            ));
        }
        if self.max_clients == 0 || self.max_clients > 1024 {
            return Err(format!(
                "gpsd max_clients must be in 1..=1024, got {}",
                self.max_clients
            ));
        }
        if !(0..=100).contains(&self.leap_seconds) {
            return Err(format!(
                "gpsd leap_seconds must be in 0..=100, got {}",
                self.leap_seconds
            ));
        }
        Ok(())
    }
}

/// A JSON object written field by field into a `String`. Non-finite numbers are
/// left out: gpsd never sends `null`, it omits what it does not know.
struct Obj<'a> {
    out: &'a mut String,
    empty: bool,
}

impl<'a> Obj<'a> {
    fn new(out: &'a mut String, class: &str) -> Self {
        out.push('{');
        let mut o = Self { out, empty: true };
        o.str("class", class);
        o
    }

    fn key(&mut self, k: &str) {
        if !self.empty {
            self.out.push(',');
        }
        self.empty = false;
        self.out.push('"');
        self.out.push_str(k);
        self.out.push_str("\":");
    }

    fn str(&mut self, k: &str, v: &str) {
        self.key(k);
        push_json_str(self.out, v);
    }

    fn int(&mut self, k: &str, v: i64) {
        self.key(k);
        let _ = write!(self.out, "{v}");
    }

    fn bool(&mut self, k: &str, v: bool) {
        self.key(k);
        self.out.push_str(if v { "true" } else { "false" });
    }

    fn num(&mut self, k: &str, v: f64, decimals: usize) {
        if v.is_finite() {
            self.key(k);
            let _ = write!(self.out, "{v:.decimals$}");
        }
    }

    /// A value that is already JSON.
    fn raw(&mut self, k: &str, json: &str) {
        self.key(k);
        self.out.push_str(json);
    }

    /// Closes the object and ends the line (gpsd ends every object in CR-LF).
    fn end(self) {
        self.out.push_str("}\r\n");
    }
}

fn push_json_str(out: &mut String, s: &str) {
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
}

/// ISO 8601 UTC with milliseconds (`2025-10-26T00:59:42.250Z`) of a GPS time; `None`
/// while the week is unknown (0), when only the time of week is.
pub fn iso8601_utc(week: u32, sow: f64, leap_s: i32) -> Option<String> {
    if week == 0 || !sow.is_finite() {
        return None;
    }
    let ns = GpsTime { week, sow }.to_unix_ns(leap_s);
    let ms = (ns + 500_000).div_euclid(1_000_000);
    let dt = chrono::DateTime::from_timestamp_millis(ms)?;
    Some(dt.format("%Y-%m-%dT%H:%M:%S%.3fZ").to_string())
}

/// The current wall-clock time as gpsd stamps `POLL` (UTC, ms).
fn now_iso8601() -> String {
    let ms = crate::bus::unix_now_ns().div_euclid(1_000_000);
    chrono::DateTime::from_timestamp_millis(ms)
        .map(|dt| dt.format("%Y-%m-%dT%H:%M:%S%.3fZ").to_string())
        .unwrap_or_default()
}

/// Appends the `TPV` report of `msg` (one line, CR-LF).
pub fn write_tpv(msg: &NavMsg, device: &str, leap_s: i32, out: &mut String) {
    let kind = FixKind::of(msg.mode);
    let mut o = Obj::new(out, "TPV");
    o.str("device", device);
    match kind {
        FixKind::None => o.int("mode", 1),
        FixKind::Aided => {
            o.int("mode", 3);
            o.int("status", 6);
        }
        FixKind::DeadReckoning => {
            o.int("mode", 3);
            o.int("status", 5);
        }
    }
    if let Some(t) = iso8601_utc(msg.week, msg.t, leap_s) {
        o.str("time", &t);
        o.int("leapseconds", i64::from(leap_s));
        o.num("ept", EPT_S, 3);
    }
    if kind == FixKind::None {
        o.end();
        return;
    }
    let [sn, se, sd] = msg.sigma_pos_ned;
    let [svn, sve, svd] = msg.sigma_vel_ned;
    let (speed, track) = ground_track(&msg.v_n);
    o.num("lat", msg.lat.to_degrees(), 9);
    o.num("lon", msg.lon.to_degrees(), 9);
    o.num("altHAE", msg.h, 3);
    let (epx, epy) = (SIGMA_95 * se, SIGMA_95 * sn);
    o.num("epx", epx, 3);
    o.num("epy", epy, 3);
    o.num("epv", SIGMA_95 * sd, 3);
    if let Some(tr) = track {
        o.num("track", tr, 4);
    }
    o.num("speed", speed, 3);
    o.num("climb", -msg.v_n[2], 3);
    o.num("eps", SIGMA_95 * speed_sigma(&msg.v_n, svn, sve), 3);
    o.num("epc", SIGMA_95 * svd, 3);
    o.num("eph", epx.hypot(epy), 3);
    o.num("velN", msg.v_n[0], 3);
    o.num("velE", msg.v_n[1], 3);
    o.num("velD", msg.v_n[2], 3);
    o.end();
}

/// 1σ of the horizontal speed: the velocity σ projected on the direction of motion,
/// or the larger horizontal σ when there is no direction.
fn speed_sigma(v_n: &[f64; 3], svn: f64, sve: f64) -> f64 {
    let s = v_n[0].hypot(v_n[1]);
    if s < super::MIN_SPEED_FOR_TRACK_MPS {
        return svn.max(sve);
    }
    let (un, ue) = (v_n[0] / s, v_n[1] / s);
    ((un * svn).powi(2) + (ue * sve).powi(2)).sqrt()
}

/// Appends the `ATT` report of `msg`; nothing while there is no attitude solution.
pub fn write_att(msg: &NavMsg, device: &str, leap_s: i32, out: &mut String) {
    if FixKind::of(msg.mode) == FixKind::None {
        return;
    }
    let [roll, pitch, yaw] = msg.rpy;
    let mut o = Obj::new(out, "ATT");
    o.str("device", device);
    if let Some(t) = iso8601_utc(msg.week, msg.t, leap_s) {
        o.str("time", &t);
    }
    o.num("heading", yaw_0_360(yaw.to_degrees()), 4);
    o.num("pitch", pitch.to_degrees(), 4);
    o.num("roll", roll.to_degrees(), 4);
    o.end();
}

/// The horizontal 1σ error ellipse of a NED position covariance (row-major 3×3):
/// semi-major and semi-minor axes [m] and the major axis' orientation [deg from true
/// north, clockwise, [0, 180)].
pub fn error_ellipse(pos_cov_ned: &[f64; 9]) -> (f64, f64, f64) {
    let (nn, ne, ee) = (
        pos_cov_ned[0],
        0.5 * (pos_cov_ned[1] + pos_cov_ned[3]),
        pos_cov_ned[4],
    );
    let mean = 0.5 * (nn + ee);
    let r = (0.5 * (nn - ee)).hypot(ne);
    let major = (mean + r).max(0.0).sqrt();
    let minor = (mean - r).max(0.0).sqrt();
    // Angle of the major eigenvector from north (x) toward east (y).
    let theta = 0.5 * (2.0 * ne).atan2(nn - ee);
    let mut deg = theta.to_degrees().rem_euclid(180.0);
    if deg >= 180.0 {
        deg = 0.0;
    }
    (major, minor, deg)
}

/// Appends the `GST` report (1σ statistics) of `msg`; nothing without a fix.
pub fn write_gst(msg: &NavMsg, device: &str, leap_s: i32, out: &mut String) {
    if FixKind::of(msg.mode) == FixKind::None {
        return;
    }
    let (major, minor, orient) = error_ellipse(&msg.pos_cov_ned);
    let [sn, se, sd] = msg.sigma_pos_ned;
    let mut o = Obj::new(out, "GST");
    o.str("device", device);
    if let Some(t) = iso8601_utc(msg.week, msg.t, leap_s) {
        o.str("time", &t);
    }
    o.num("major", major, 3);
    o.num("minor", minor, 3);
    o.num("orient", orient, 1);
    o.num("lat", sn, 3);
    o.num("lon", se, 3);
    o.num("alt", sd, 3);
    o.end();
}

fn write_version(out: &mut String) {
    let release = concat!("georef-", env!("CARGO_PKG_VERSION"));
    let mut o = Obj::new(out, "VERSION");
    o.str("release", release);
    o.str("rev", release);
    o.int("proto_major", i64::from(PROTO_MAJOR));
    o.int("proto_minor", i64::from(PROTO_MINOR));
    o.end();
}

/// The `DEVICE` object (no line end). `activated` is the time of the latest
/// solution: gpsd clients read an absent `activated` as an inactive device.
fn device_json(cfg: &GpsdConfig, latest: Option<&NavMsg>) -> String {
    let mut s = String::with_capacity(160);
    let mut o = Obj::new(&mut s, "DEVICE");
    o.str("path", &cfg.device);
    o.str("driver", "georef INS/GNSS");
    if let Some(t) = latest.and_then(|m| iso8601_utc(m.week, m.t, cfg.leap_seconds)) {
        o.str("activated", &t);
    }
    o.int("flags", i64::from(SEEN_GPS));
    o.int("native", 0);
    o.num("cycle", 1.0 / cfg.rate_hz, 3);
    o.out.push('}');
    s
}

fn write_devices(cfg: &GpsdConfig, latest: Option<&NavMsg>, out: &mut String) {
    let dev = device_json(cfg, latest);
    let mut o = Obj::new(out, "DEVICES");
    o.raw("devices", &format!("[{dev}]"));
    o.end();
}

fn write_watch(w: &WatchPolicy, out: &mut String) {
    let mut o = Obj::new(out, "WATCH");
    o.bool("enable", w.enable);
    o.bool("json", w.json);
    o.bool("nmea", false);
    o.int("raw", 0);
    o.bool("scaled", false);
    o.bool("timing", false);
    o.bool("split24", false);
    o.bool("pps", false);
    o.end();
}

/// `POLL`: the latest solution as `tpv`/`gst` arrays (gpsd's layout: `tpv`, `gst`,
/// `sky`; `sky` is empty, there are no satellites here).
fn write_poll(cfg: &GpsdConfig, latest: Option<&NavMsg>, out: &mut String) {
    let mut tpv = String::new();
    let mut gst = String::new();
    if let Some(m) = latest {
        write_tpv(m, &cfg.device, cfg.leap_seconds, &mut tpv);
        write_gst(m, &cfg.device, cfg.leap_seconds, &mut gst);
    }
    let strip = |s: &str| s.trim_end().to_string();
    let mut o = Obj::new(out, "POLL");
    o.str("time", &now_iso8601());
    o.int("active", i64::from(latest.is_some()));
    o.raw("tpv", &format!("[{}]", strip(&tpv)));
    o.raw("gst", &format!("[{}]", strip(&gst)));
    o.raw("sky", "[]");
    o.end();
}

fn write_error(message: &str, out: &mut String) {
    let mut o = Obj::new(out, "ERROR");
    o.str("message", message);
    o.end();
}

/// One complete request taken off a client's input.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Request {
    /// `?NAME;` or `?NAME=` followed by a JSON object.
    Command { name: String, arg: Option<String> },
    /// Input that is not a request, up to its line end.
    Garbage(String),
}

/// Result of looking for a request at the start of the input buffer.
#[derive(Debug, PartialEq, Eq)]
enum Scan {
    Found(Request),
    /// Nothing complete yet; read more.
    Incomplete,
    /// More than [`MAX_REQUEST_BYTES`] without a complete request.
    Overflow,
}

/// Takes the next request off the front of `buf`.
fn next_request(buf: &mut Vec<u8>) -> Scan {
    let skip = buf
        .iter()
        .position(|b| !matches!(b, b' ' | b'\t' | b'\r' | b'\n' | b';'))
        .unwrap_or(buf.len());
    buf.drain(..skip);
    if buf.is_empty() {
        return Scan::Incomplete;
    }
    let incomplete = |buf: &Vec<u8>| {
        if buf.len() > MAX_REQUEST_BYTES {
            Scan::Overflow
        } else {
            Scan::Incomplete
        }
    };
    // Garbage runs to the end of its line (or to `;` when `to_semicolon`).
    let garbage = |buf: &mut Vec<u8>, from: usize, to_semicolon: bool| {
        let end = buf[from..]
            .iter()
            .position(|&b| b == b'\n' || (to_semicolon && b == b';'))
            .map(|p| from + p);
        match end {
            Some(e) => {
                let text = String::from_utf8_lossy(&buf[..e]).trim_end().to_string();
                buf.drain(..=e);
                Scan::Found(Request::Garbage(text))
            }
            None => incomplete(buf),
        }
    };
    if buf[0] != b'?' {
        return garbage(buf, 0, false);
    }
    let name_end = 1 + buf[1..]
        .iter()
        .position(|b| !b.is_ascii_alphanumeric())
        .unwrap_or(buf.len() - 1);
    if name_end == buf.len() {
        return incomplete(buf);
    }
    let name = String::from_utf8_lossy(&buf[1..name_end]).into_owned();
    match buf[name_end] {
        b';' | b'\r' | b'\n' => {
            buf.drain(..=name_end);
            Scan::Found(Request::Command { name, arg: None })
        }
        b'=' => {
            let start = name_end + 1;
            if start == buf.len() {
                return incomplete(buf);
            }
            if buf[start] != b'{' {
                return garbage(buf, 0, true);
            }
            match json_object_end(&buf[start..]) {
                ObjectEnd::At(len) => {
                    let arg = String::from_utf8_lossy(&buf[start..start + len]).into_owned();
                    buf.drain(..start + len);
                    Scan::Found(Request::Command {
                        name,
                        arg: Some(arg),
                    })
                }
                ObjectEnd::LineEnd => garbage(buf, 0, false),
                ObjectEnd::Open => incomplete(buf),
            }
        }
        _ => garbage(buf, 0, true),
    }
}

enum ObjectEnd {
    /// The object is this many bytes long.
    At(usize),
    /// A line ended inside the object.
    LineEnd,
    /// The input ends inside the object.
    Open,
}

/// Where the JSON object at the start of `s` ends: brace depth outside strings.
fn json_object_end(s: &[u8]) -> ObjectEnd {
    let (mut depth, mut in_str, mut esc) = (0usize, false, false);
    for (i, &b) in s.iter().enumerate() {
        if b == b'\n' {
            return ObjectEnd::LineEnd;
        }
        if in_str {
            match (esc, b) {
                (true, _) => esc = false,
                (false, b'\\') => esc = true,
                (false, b'"') => in_str = false,
                _ => {}
            }
            continue;
        }
        match b {
            b'"' => in_str = true,
            b'{' => depth += 1,
            b'}' => {
                depth = depth.saturating_sub(1);
                if depth == 0 {
                    return ObjectEnd::At(i + 1);
                }
            }
            _ => {}
        }
    }
    ObjectEnd::Open
}

/// A client's watch policy.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct WatchPolicy {
    enable: bool,
    json: bool,
}

impl WatchPolicy {
    fn streaming(&self) -> bool {
        self.enable && self.json
    }

    /// Applies a `?WATCH=` argument. Absent fields keep their value, except that
    /// enabling without choosing a format selects JSON (the only one served).
    fn apply(&mut self, arg: &str) -> Result<(), String> {
        let v: serde_json::Value = serde_json::from_str(arg).map_err(|e| e.to_string())?;
        let obj = v.as_object().ok_or("not an object")?;
        let flag = |k: &str| -> Result<Option<bool>, String> {
            match obj.get(k) {
                None => Ok(None),
                Some(serde_json::Value::Bool(b)) => Ok(Some(*b)),
                Some(other) => Err(format!("{k} must be true or false, got {other}")),
            }
        };
        let (enable, json) = (flag("enable")?, flag("json")?);
        if let Some(e) = enable {
            self.enable = e;
        }
        match json {
            Some(j) => self.json = j,
            None if enable == Some(true) => self.json = true,
            None => {}
        }
        Ok(())
    }
}

/// Counters of a running server, shared with its client tasks.
#[derive(Debug, Default)]
pub struct GpsdStats {
    /// Solutions the server's own subscription missed (the producer outran it).
    pub nav_lagged: AtomicU64,
    /// Reports skipped by clients that read too slowly.
    pub reports_skipped: AtomicU64,
    /// Clients accepted, and refused for the client limit.
    pub clients_accepted: AtomicU64,
    pub clients_refused: AtomicU64,
}

#[derive(Debug)]
struct Shared {
    cfg: GpsdConfig,
    latest: watch::Receiver<Option<NavMsg>>,
    stats: Arc<GpsdStats>,
}

/// One client's request handling without a socket, for the fuzz harness
/// (`georef::fuzzing::gpsd_requests`): the same [`handle_input`] the server runs on
/// every read, with the default configuration and no solution yet.
#[doc(hidden)]
#[derive(Debug)]
pub struct RequestSession {
    shared: Shared,
    policy: WatchPolicy,
    _latest: watch::Sender<Option<NavMsg>>,
}

impl Default for RequestSession {
    fn default() -> Self {
        let (latest_tx, latest_rx) = watch::channel(None);
        Self {
            shared: Shared {
                cfg: GpsdConfig::default(),
                latest: latest_rx,
                stats: Arc::default(),
            },
            policy: WatchPolicy::default(),
            _latest: latest_tx,
        }
    }
}

impl RequestSession {
    /// Answers every complete request in `input` (the bytes read so far, consumed as
    /// answered) into `out`; true when the client is to be closed.
    pub fn feed(&mut self, input: &mut Vec<u8>, out: &mut String) -> bool {
        handle_input(input, &self.shared, &mut self.policy, out)
    }
}

/// Serves gpsd JSON on `listener` from the solutions on `nav` until `shutdown` turns
/// true or `nav` closes. The caller binds the listener (to `cfg.listen`), so a bind
/// error is reported where the configuration is.
pub async fn serve(
    listener: TcpListener,
    nav: broadcast::Receiver<NavMsg>,
    cfg: GpsdConfig,
    shutdown: watch::Receiver<bool>,
) -> io::Result<()> {
    serve_with_stats(listener, nav, cfg, shutdown, Arc::default()).await
}

/// [`serve`] counting into `stats`.
pub async fn serve_with_stats(
    listener: TcpListener,
    mut nav: broadcast::Receiver<NavMsg>,
    cfg: GpsdConfig,
    mut shutdown: watch::Receiver<bool>,
    stats: Arc<GpsdStats>,
) -> io::Result<()> {
    cfg.validate().map_err(io::Error::other)?;
    let (latest_tx, latest_rx) = watch::channel(None);
    let (reports_tx, _) = broadcast::channel::<Arc<str>>(REPORT_QUEUE);
    let shared = Arc::new(Shared {
        cfg: cfg.clone(),
        latest: latest_rx,
        stats: stats.clone(),
    });
    let mut gate = RateGate::new(cfg.rate_hz);
    let mut clients = JoinSet::new();
    let mut report = String::with_capacity(1024);
    tracing::info!(
        "gpsd JSON server on {} ({} Hz, device {:?})",
        listener.local_addr()?,
        cfg.rate_hz,
        cfg.device
    );
    loop {
        if *shutdown.borrow() {
            break;
        }
        tokio::select! {
            _ = shutdown.changed() => {
                if *shutdown.borrow() {
                    break;
                }
            }
            r = nav.recv() => match r {
                Ok(msg) => {
                    latest_tx.send_replace(Some(msg));
                    if gate.pass(msg.week, msg.t) && reports_tx.receiver_count() > 0 {
                        report.clear();
                        write_tpv(&msg, &cfg.device, cfg.leap_seconds, &mut report);
                        write_gst(&msg, &cfg.device, cfg.leap_seconds, &mut report);
                        write_att(&msg, &cfg.device, cfg.leap_seconds, &mut report);
                        let _ = reports_tx.send(Arc::from(report.as_str()));
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    stats.nav_lagged.fetch_add(n, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
            a = listener.accept() => match a {
                Ok((stream, peer)) => {
                    while clients.try_join_next().is_some() {}
                    if clients.len() >= cfg.max_clients {
                        stats.clients_refused.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!("gpsd: refusing {peer}: {} clients", clients.len());
                        clients.spawn(refuse(stream));
                        continue;
                    }
                    stats.clients_accepted.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!("gpsd: client {peer}");
                    let _ = stream.set_nodelay(true);
                    clients.spawn(client(
                        stream,
                        shared.clone(),
                        reports_tx.subscribe(),
                        shutdown.clone(),
                    ));
                }
                Err(e) => {
                    // Out of descriptors and the like: wait instead of spinning.
                    tracing::warn!("gpsd: accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
        }
    }
    drop(reports_tx);
    clients.shutdown().await;
    Ok(())
}

/// Tells a client over the limit why it is closed. The refusal counts against the
/// limit only for the moment it takes.
async fn refuse(mut stream: TcpStream) {
    let mut out = String::new();
    write_error("Too many clients", &mut out);
    let _ = tokio::time::timeout(WRITE_TIMEOUT, stream.write_all(out.as_bytes())).await;
}

async fn client(
    stream: TcpStream,
    shared: Arc<Shared>,
    reports: broadcast::Receiver<Arc<str>>,
    mut shutdown: watch::Receiver<bool>,
) {
    let peer = stream.peer_addr().ok();
    if let Err(e) = client_loop(stream, &shared, reports, &mut shutdown).await {
        tracing::debug!("gpsd: client {peer:?} closed: {e}");
    }
}

async fn send(wr: &mut tokio::net::tcp::OwnedWriteHalf, text: &str) -> io::Result<()> {
    match tokio::time::timeout(WRITE_TIMEOUT, wr.write_all(text.as_bytes())).await {
        Ok(r) => r,
        Err(_) => Err(io::Error::new(
            io::ErrorKind::TimedOut,
            "client not reading",
        )),
    }
}

async fn client_loop(
    stream: TcpStream,
    shared: &Shared,
    mut reports: broadcast::Receiver<Arc<str>>,
    shutdown: &mut watch::Receiver<bool>,
) -> io::Result<()> {
    let (mut rd, mut wr) = stream.into_split();
    let mut out = String::with_capacity(1024);
    write_version(&mut out);
    send(&mut wr, &out).await?;
    let mut policy = WatchPolicy::default();
    let mut input: Vec<u8> = Vec::with_capacity(256);
    let mut chunk = [0u8; 1024];
    loop {
        tokio::select! {
            _ = shutdown.changed() => {
                if *shutdown.borrow() {
                    return Ok(());
                }
            }
            n = rd.read(&mut chunk) => {
                let n = n?;
                if n == 0 {
                    return Ok(());
                }
                input.extend_from_slice(&chunk[..n]);
                out.clear();
                let was_streaming = policy.streaming();
                let overflow = handle_input(&mut input, shared, &mut policy, &mut out);
                if policy.streaming() && !was_streaming {
                    // Start from the next report, not from what queued meanwhile.
                    reports = reports.resubscribe();
                }
                send(&mut wr, &out).await?;
                if overflow {
                    return Err(io::Error::new(io::ErrorKind::InvalidData, "request too long"));
                }
            }
            r = reports.recv(), if policy.streaming() => match r {
                Ok(text) => send(&mut wr, &text).await?,
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    shared.stats.reports_skipped.fetch_add(n, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => return Ok(()),
            },
        }
    }
}

/// Answers every complete request in `input` into `out`; true when the client sent
/// too much without completing a request (answered with an `ERROR`; close it).
fn handle_input(
    input: &mut Vec<u8>,
    shared: &Shared,
    policy: &mut WatchPolicy,
    out: &mut String,
) -> bool {
    loop {
        match next_request(input) {
            Scan::Incomplete => return false,
            Scan::Overflow => {
                input.clear();
                write_error(
                    &format!("Request longer than {MAX_REQUEST_BYTES} bytes"),
                    out,
                );
                return true;
            }
            Scan::Found(req) => answer(&req, shared, policy, out),
        }
    }
}

fn answer(req: &Request, shared: &Shared, policy: &mut WatchPolicy, out: &mut String) {
    let cfg = &shared.cfg;
    let latest = *shared.latest.borrow();
    match req {
        Request::Garbage(text) => {
            write_error(&format!("Unrecognized request '{}'", clip(text)), out);
        }
        Request::Command { name, arg } => match (name.as_str(), arg) {
            ("VERSION", None) => write_version(out),
            ("DEVICES", None) => write_devices(cfg, latest.as_ref(), out),
            ("DEVICE", None) => {
                out.push_str(&device_json(cfg, latest.as_ref()));
                out.push_str("\r\n");
            }
            ("DEVICE", Some(_)) => write_error("Device configuration is not supported", out),
            ("POLL", None) => write_poll(cfg, latest.as_ref(), out),
            ("WATCH", a) => {
                if let Some(a) = a
                    && let Err(e) = policy.apply(a)
                {
                    write_error(&format!("Invalid WATCH: {}", clip(&e)), out);
                    return;
                }
                write_devices(cfg, latest.as_ref(), out);
                write_watch(policy, out);
            }
            _ => {
                let text = match arg {
                    Some(a) => format!("?{name}={a}"),
                    None => format!("?{name}"),
                };
                write_error(&format!("Unrecognized request '{}'", clip(&text)), out);
            }
        },
    }
}

/// Echoed input is clipped so an error stays a short line.
fn clip(s: &str) -> String {
    const MAX: usize = 80;
    if s.len() <= MAX {
        return s.to_string();
    }
    let mut end = MAX;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}...", &s[..end])
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::bus::mode;
    use serde_json::Value;
    use tokio::io::{AsyncBufReadExt, BufReader};
    use tokio::net::tcp::OwnedReadHalf;

    /// A GNSS-aided solution 3600.25 s into GPS week 2390 (which starts at
    /// 2025-10-25 23:59:42 UTC), so its UTC time is 2025-10-26 00:59:42.250.
    fn nav(t: f64) -> NavMsg {
        let mut cov = [0.0; 9];
        cov[0] = 0.04; // σN 0.2 m
        cov[4] = 0.09; // σE 0.3 m
        cov[8] = 0.25; // σD 0.5 m
        NavMsg {
            t,
            week: 2390,
            mode: mode::GNSS_AIDED,
            lat: 30.5f64.to_radians(),
            lon: (-114.25f64).to_radians(),
            h: 21.125,
            v_n: [3.0, 4.0, -0.5],
            rpy: [
                1.5f64.to_radians(),
                (-2.0f64).to_radians(),
                (-90.0f64).to_radians(),
            ],
            sigma_pos_ned: [0.2, 0.3, 0.5],
            sigma_vel_ned: [0.02, 0.02, 0.04],
            pos_cov_ned: cov,
            ..Default::default()
        }
    }

    fn parse_lines(s: &str) -> Vec<Value> {
        assert!(s.ends_with("\r\n"), "{s:?}");
        s.lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    fn f(v: &Value, k: &str) -> f64 {
        v[k].as_f64()
            .unwrap_or_else(|| panic!("{k} missing in {v}"))
    }

    #[test]
    fn tpv_fields() {
        let mut s = String::new();
        write_tpv(&nav(3600.25), "georef", 18, &mut s);
        let v = &parse_lines(&s)[0];
        assert_eq!(v["class"], "TPV");
        assert_eq!(v["device"], "georef");
        assert_eq!(v["mode"], 3);
        assert_eq!(v["status"], 6);
        assert_eq!(v["time"], "2025-10-26T00:59:42.250Z");
        assert_eq!(v["leapseconds"], 18);
        assert!((f(v, "lat") - 30.5).abs() < 1e-9);
        assert!((f(v, "lon") + 114.25).abs() < 1e-9);
        assert!((f(v, "altHAE") - 21.125).abs() < 1e-9);
        assert!(v.get("altMSL").is_none() && v.get("alt").is_none());
        assert!((f(v, "speed") - 5.0).abs() < 1e-9);
        assert!((f(v, "track") - 4f64.atan2(3.0).to_degrees()).abs() < 1e-4);
        assert!((f(v, "climb") - 0.5).abs() < 1e-9);
        assert!((f(v, "epx") - 1.96 * 0.3).abs() < 1e-3);
        assert!((f(v, "epy") - 1.96 * 0.2).abs() < 1e-3);
        assert!((f(v, "epv") - 1.96 * 0.5).abs() < 1e-3);
        assert!((f(v, "eph") - 1.96 * 0.2f64.hypot(0.3)).abs() < 1e-3);
        assert!((f(v, "eps") - 1.96 * 0.02).abs() < 1e-3);
        assert!((f(v, "epc") - 1.96 * 0.04).abs() < 1e-3);
        assert_eq!(f(v, "velD"), -0.5);
        // The time string agrees with gpstime's conversion.
        let (d, tod) = GpsTime {
            week: 2390,
            sow: 3600.25,
        }
        .to_utc(18);
        let expect = format!("{}T{}Z", d.format("%Y-%m-%d"), tod.format("%H:%M:%S%.3f"));
        assert_eq!(v["time"], expect.as_str());
    }

    #[test]
    fn tpv_modes() {
        let tpv = |m: u32, week: u32| {
            let mut n = nav(100.0);
            n.mode = m;
            n.week = week;
            let mut s = String::new();
            write_tpv(&n, "d", 18, &mut s);
            parse_lines(&s).remove(0)
        };
        let dr = tpv(mode::DEAD_RECKONING, 2390);
        assert_eq!(
            (dr["mode"].as_i64(), dr["status"].as_i64()),
            (Some(3), Some(5))
        );
        // Bridged across a long IMU gap: still a fix, reported as estimated.
        let gap = tpv(mode::DEGRADED_IMU_GAP, 2390);
        assert_eq!(
            (gap["mode"].as_i64(), gap["status"].as_i64()),
            (Some(3), Some(5))
        );
        assert!(gap.get("lat").is_some());
        let st = tpv(mode::STATIONARY, 2390);
        assert_eq!(
            (st["mode"].as_i64(), st["status"].as_i64()),
            (Some(3), Some(6))
        );
        for m in [mode::ALIGNING, mode::DEGRADED, 99] {
            let v = tpv(m, 2390);
            assert_eq!(v["mode"], 1);
            assert!(v.get("lat").is_none() && v.get("status").is_none(), "{v}");
            assert!(v.get("time").is_some());
        }
        // Unknown week: no time at all rather than a 1980 date.
        assert!(tpv(mode::GNSS_AIDED, 0).get("time").is_none());
        // Slow: no track.
        let mut n = nav(1.0);
        n.v_n = [0.01, 0.0, 0.0];
        let mut s = String::new();
        write_tpv(&n, "d", 18, &mut s);
        assert!(parse_lines(&s)[0].get("track").is_none());
        // Non-finite values are left out, never written as NaN.
        n.h = f64::NAN;
        s.clear();
        write_tpv(&n, "d", 18, &mut s);
        assert!(parse_lines(&s)[0].get("altHAE").is_none());
    }

    #[test]
    fn att_and_gst_fields() {
        let mut s = String::new();
        write_att(&nav(3600.25), "georef", 18, &mut s);
        write_gst(&nav(3600.25), "georef", 18, &mut s);
        let v = parse_lines(&s);
        assert_eq!(v[0]["class"], "ATT");
        assert_eq!(v[0]["time"], "2025-10-26T00:59:42.250Z");
        assert!((f(&v[0], "heading") - 270.0).abs() < 1e-4);
        assert!((f(&v[0], "pitch") + 2.0).abs() < 1e-4);
        assert!((f(&v[0], "roll") - 1.5).abs() < 1e-4);
        assert_eq!(v[1]["class"], "GST");
        assert!((f(&v[1], "major") - 0.3).abs() < 1e-9);
        assert!((f(&v[1], "minor") - 0.2).abs() < 1e-9);
        assert!((f(&v[1], "orient") - 90.0).abs() < 1e-9);
        assert_eq!(f(&v[1], "alt"), 0.5);
        let mut n = nav(1.0);
        n.mode = mode::ALIGNING;
        s.clear();
        write_att(&n, "d", 18, &mut s);
        write_gst(&n, "d", 18, &mut s);
        assert!(s.is_empty());
    }

    #[test]
    fn ellipse_hand_cases() {
        // Axis-aligned.
        let (a, b, o) = error_ellipse(&[4.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 9.0]);
        assert_eq!((a, b, o), (2.0, 1.0, 0.0));
        // Equal variances, positive N-E correlation: the major axis points NE (45°),
        // eigenvalues 1 ± 0.5.
        let (a, b, o) = error_ellipse(&[1.0, 0.5, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0, 1.0]);
        assert!((a - 1.5f64.sqrt()).abs() < 1e-12 && (b - 0.5f64.sqrt()).abs() < 1e-12);
        assert!((o - 45.0).abs() < 1e-9);
        // Negative correlation: NW–SE, reported as 135°.
        let (_, _, o) = error_ellipse(&[1.0, -0.5, 0.0, -0.5, 1.0, 0.0, 0.0, 0.0, 1.0]);
        assert!((o - 135.0).abs() < 1e-9);
        // Rotated: C = R diag(9, 1) Rᵀ with the major axis 30° east of north.
        let th = 30f64.to_radians();
        let (c, s) = (th.cos(), th.sin());
        let nn = 9.0 * c * c + s * s;
        let ee = 9.0 * s * s + c * c;
        let ne = 8.0 * c * s;
        let (a, b, o) = error_ellipse(&[nn, ne, 0.0, ne, ee, 0.0, 0.0, 0.0, 1.0]);
        assert!((a - 3.0).abs() < 1e-12 && (b - 1.0).abs() < 1e-12);
        assert!((o - 30.0).abs() < 1e-9, "{o}");
    }

    fn cmd(name: &str, arg: Option<&str>) -> Scan {
        Scan::Found(Request::Command {
            name: name.into(),
            arg: arg.map(Into::into),
        })
    }

    #[test]
    fn request_scanner() {
        let mut b = b"?VERSION;?DEVICES;\r\n?WATCH={\"enable\":true,\"x\":\"}{\"};?POLL\n".to_vec();
        assert_eq!(next_request(&mut b), cmd("VERSION", None));
        assert_eq!(next_request(&mut b), cmd("DEVICES", None));
        assert_eq!(
            next_request(&mut b),
            cmd("WATCH", Some("{\"enable\":true,\"x\":\"}{\"}"))
        );
        assert_eq!(next_request(&mut b), cmd("POLL", None));
        assert_eq!(next_request(&mut b), Scan::Incomplete);
        assert!(b.is_empty());

        // Split anywhere: nothing until complete.
        let full = b"?WATCH={\"enable\":true,\"json\":true}";
        let mut b = Vec::new();
        for (i, &c) in full.iter().enumerate() {
            b.push(c);
            let r = next_request(&mut b);
            if i + 1 < full.len() {
                assert_eq!(r, Scan::Incomplete, "at {i}");
            } else {
                assert_eq!(r, cmd("WATCH", Some("{\"enable\":true,\"json\":true}")));
            }
        }

        let mut b = b"hello world\n?VERSION;".to_vec();
        assert_eq!(
            next_request(&mut b),
            Scan::Found(Request::Garbage("hello world".into()))
        );
        assert_eq!(next_request(&mut b), cmd("VERSION", None));
        let mut b = b"?WATCH={\"enable\":\ntrue}\n".to_vec();
        assert!(matches!(
            next_request(&mut b),
            Scan::Found(Request::Garbage(_))
        ));
        let mut b = b"?WATCH=true;?POLL;".to_vec();
        assert!(matches!(
            next_request(&mut b),
            Scan::Found(Request::Garbage(_))
        ));
        assert_eq!(next_request(&mut b), cmd("POLL", None));

        let mut b = vec![b'x'; MAX_REQUEST_BYTES + 1];
        assert_eq!(next_request(&mut b), Scan::Overflow);
        let mut b = b"?WATCH={".to_vec();
        b.extend(std::iter::repeat_n(b' ', MAX_REQUEST_BYTES));
        assert_eq!(next_request(&mut b), Scan::Overflow);
    }

    #[test]
    fn watch_policy() {
        let mut p = WatchPolicy::default();
        p.apply(r#"{"enable":true}"#).unwrap();
        assert!(p.streaming());
        p.apply(r#"{"enable":false}"#).unwrap();
        assert!(!p.streaming() && p.json);
        p.apply(r#"{"enable":true,"json":false}"#).unwrap();
        assert!(!p.streaming());
        assert!(p.apply(r#"{"enable":1}"#).is_err());
        assert!(p.apply("[1]").is_err());
        assert!(p.apply("{").is_err());
    }

    #[test]
    fn config_defaults_and_validation() {
        let c: GpsdConfig = toml::from_str("").unwrap();
        assert_eq!(c, GpsdConfig::default());
        assert_eq!(c.listen.to_string(), "127.0.0.1:2947");
        assert_eq!(c.rate_hz, 10.0);
        assert_eq!(c.device, "georef");
        c.validate().unwrap();
        let c: GpsdConfig = toml::from_str("listen = \"0.0.0.0:3000\"\nrate_hz = 5.0").unwrap();
        assert_eq!(c.listen.port(), 3000);
        assert!(toml::from_str::<GpsdConfig>("rate = 5.0").is_err());
        for bad in [
            GpsdConfig {
                rate_hz: 0.0,
                ..Default::default()
            },
            GpsdConfig {
                rate_hz: f64::NAN,
                ..Default::default()
            },
            GpsdConfig {
                device: String::new(),
                ..Default::default()
            },
            GpsdConfig {
                device: "a\nb".into(),
                ..Default::default()
            },
            GpsdConfig {
                max_clients: 0,
                ..Default::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    struct Server {
        addr: SocketAddr,
        nav: broadcast::Sender<NavMsg>,
        stop: watch::Sender<bool>,
        task: tokio::task::JoinHandle<io::Result<()>>,
        stats: Arc<GpsdStats>,
    }

    async fn start(cfg: GpsdConfig) -> Server {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (nav, rx) = broadcast::channel(4096);
        let (stop, stop_rx) = watch::channel(false);
        let stats = Arc::new(GpsdStats::default());
        let task = tokio::spawn(serve_with_stats(listener, rx, cfg, stop_rx, stats.clone()));
        Server {
            addr,
            nav,
            stop,
            task,
            stats,
        }
    }

    struct Client {
        rd: BufReader<OwnedReadHalf>,
        wr: tokio::net::tcp::OwnedWriteHalf,
    }

    impl Client {
        async fn connect(addr: SocketAddr) -> Self {
            let (rd, wr) = TcpStream::connect(addr).await.unwrap().into_split();
            Self {
                rd: BufReader::new(rd),
                wr,
            }
        }

        async fn send(&mut self, s: &[u8]) {
            self.wr.write_all(s).await.unwrap();
        }

        /// The next line, or `None` at end of stream.
        async fn line(&mut self) -> Option<String> {
            let mut s = String::new();
            let n = tokio::time::timeout(Duration::from_secs(10), self.rd.read_line(&mut s))
                .await
                .expect("no line within 10 s")
                .unwrap();
            (n > 0).then_some(s)
        }

        async fn json(&mut self) -> Value {
            let l = self.line().await.expect("connection closed");
            assert!(l.ends_with("\r\n"), "{l:?}");
            serde_json::from_str(&l).unwrap()
        }

        /// The next object of `class`, skipping others (stream reports).
        async fn next_of(&mut self, class: &str) -> Value {
            loop {
                let v = self.json().await;
                if v["class"] == class {
                    return v;
                }
            }
        }
    }

    #[tokio::test]
    async fn watch_stream_poll_over_tcp() {
        let srv = start(GpsdConfig::default()).await;
        let mut c = Client::connect(srv.addr).await;
        let v = c.json().await;
        assert_eq!(v["class"], "VERSION");
        assert_eq!(v["proto_major"], 3);
        assert!(v["release"].as_str().unwrap().starts_with("georef"));

        // A WATCH split across writes.
        c.send(b"?WATCH={\"enable\":tr").await;
        tokio::time::sleep(Duration::from_millis(50)).await;
        c.send(b"ue,\"json\":true}\n").await;
        let d = c.json().await;
        assert_eq!(d["class"], "DEVICES");
        assert_eq!(d["devices"][0]["path"], "georef");
        let w = c.json().await;
        assert_eq!(w["class"], "WATCH");
        assert_eq!(w["enable"], true);

        // 0.2 s of 200 Hz solutions at 10 Hz: reports for 3600.00, .10, .20.
        for k in 0..=40 {
            srv.nav.send(nav(3600.0 + k as f64 * 0.005)).unwrap();
        }
        let mut times = Vec::new();
        for _ in 0..3 {
            let tpv = c.json().await;
            assert_eq!(tpv["class"], "TPV");
            assert!((f(&tpv, "lat") - 30.5).abs() < 1e-9);
            assert_eq!(tpv["mode"], 3);
            times.push(tpv["time"].as_str().unwrap().to_string());
            assert_eq!(c.json().await["class"], "GST");
            let att = c.json().await;
            assert_eq!(att["class"], "ATT");
            assert_eq!(att["time"], tpv["time"]);
            assert!((f(&att, "heading") - 270.0).abs() < 1e-4);
        }
        assert_eq!(
            times,
            [
                "2025-10-26T00:59:42.000Z",
                "2025-10-26T00:59:42.100Z",
                "2025-10-26T00:59:42.200Z"
            ]
        );

        // POLL answers with the latest solution (3600.2), not the last report.
        c.send(b"?POLL;").await;
        let p = c.next_of("POLL").await;
        assert_eq!(p["active"], 1);
        assert_eq!(p["tpv"][0]["time"], "2025-10-26T00:59:42.200Z");
        assert_eq!(p["gst"][0]["class"], "GST");
        assert_eq!(p["sky"].as_array().unwrap().len(), 0);

        // Disable: no more reports, commands still answered.
        c.send(b"?WATCH={\"enable\":false};").await;
        assert_eq!(c.next_of("WATCH").await["enable"], false);
        for k in 41..100 {
            srv.nav.send(nav(3600.0 + k as f64 * 0.005)).unwrap();
        }
        c.send(b"?VERSION;\n").await;
        assert_eq!(c.json().await["class"], "VERSION");

        srv.stop.send(true).unwrap();
        srv.task.await.unwrap().unwrap();
        assert!(c.line().await.is_none(), "closed on shutdown");
    }

    #[tokio::test]
    async fn several_commands_garbage_and_overflow() {
        let srv = start(GpsdConfig::default()).await;
        let mut c = Client::connect(srv.addr).await;
        assert_eq!(c.json().await["class"], "VERSION");
        c.send(b"?VERSION;?DEVICES;\n").await;
        assert_eq!(c.json().await["class"], "VERSION");
        let d = c.json().await;
        assert_eq!(d["class"], "DEVICES");
        assert!(
            d["devices"][0].get("activated").is_none(),
            "no solution yet"
        );
        c.send(b"hello\n?FOO;\n").await;
        let e = c.json().await;
        assert_eq!(e["class"], "ERROR");
        assert!(e["message"].as_str().unwrap().contains("hello"));
        let e = c.json().await;
        assert_eq!(e["class"], "ERROR");
        assert!(e["message"].as_str().unwrap().contains("FOO"));
        c.send(b"?WATCH={\"enable\":\"yes\"}\n").await;
        assert_eq!(c.json().await["class"], "ERROR");
        // POLL before any solution.
        c.send(b"?POLL;").await;
        let p = c.json().await;
        assert_eq!(
            (p["class"].as_str(), p["active"].as_i64()),
            (Some("POLL"), Some(0))
        );
        assert!(p["tpv"].as_array().unwrap().is_empty());

        // A huge line without a newline: ERROR, then the server closes.
        let junk = vec![b'x'; 3 * MAX_REQUEST_BYTES];
        let _ = c.wr.write_all(&junk).await;
        let e = c.json().await;
        assert_eq!(e["class"], "ERROR");
        assert!(e["message"].as_str().unwrap().contains("longer"));
        assert!(c.line().await.is_none());

        // The server still serves others.
        let mut c2 = Client::connect(srv.addr).await;
        assert_eq!(c2.json().await["class"], "VERSION");
        srv.stop.send(true).unwrap();
        srv.task.await.unwrap().unwrap();
    }

    #[tokio::test]
    async fn client_limit() {
        let srv = start(GpsdConfig {
            max_clients: 1,
            ..Default::default()
        })
        .await;
        let mut a = Client::connect(srv.addr).await;
        assert_eq!(a.json().await["class"], "VERSION");
        let mut b = Client::connect(srv.addr).await;
        assert_eq!(b.json().await["class"], "ERROR");
        assert!(b.line().await.is_none());
        assert_eq!(srv.stats.clients_refused.load(Ordering::Relaxed), 1);
        // When the first leaves, a new one is served.
        drop(a);
        tokio::time::sleep(Duration::from_millis(100)).await;
        let mut c = Client::connect(srv.addr).await;
        assert_eq!(c.json().await["class"], "VERSION");
        srv.stop.send(true).unwrap();
        srv.task.await.unwrap().unwrap();
    }

    /// A client that never reads does not hold up the producer or other clients.
    #[tokio::test]
    async fn stalled_client_does_not_block_others() {
        let srv = start(GpsdConfig {
            rate_hz: 1000.0,
            ..Default::default()
        })
        .await;
        let mut stalled = Client::connect(srv.addr).await;
        stalled.send(b"?WATCH={\"enable\":true}\n").await;
        let mut good = Client::connect(srv.addr).await;
        assert_eq!(good.json().await["class"], "VERSION");
        good.send(b"?WATCH={\"enable\":true}\n").await;
        assert_eq!(good.next_of("WATCH").await["class"], "WATCH");
        // Enough reports (≈ 600 bytes each) to fill the stalled socket's buffers
        // many times over; the producer never waits for it.
        let n = 40_000;
        let last_t = 1000.0 + (n - 1) as f64 * 0.005;
        let started = std::time::Instant::now();
        for k in 0..n {
            srv.nav.send(nav(1000.0 + k as f64 * 0.005)).unwrap();
            if k % 256 == 0 {
                tokio::task::yield_now().await;
            }
        }
        let want = iso8601_utc(2390, last_t, 18).unwrap();
        loop {
            let v = good.next_of("TPV").await;
            if v["time"] == want.as_str() {
                break;
            }
        }
        assert!(started.elapsed() < Duration::from_secs(8));
        let skipped = srv.stats.reports_skipped.load(Ordering::Relaxed);
        println!(
            "skipped {skipped}, nav lagged {}",
            srv.stats.nav_lagged.load(Ordering::Relaxed)
        );
        srv.stop.send(true).unwrap();
        srv.task.await.unwrap().unwrap();
    }
}
