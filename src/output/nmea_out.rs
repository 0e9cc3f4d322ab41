//! NMEA 0183 output of the navigation solution — GGA, RMC, HDT, GST — over TCP and a
//! serial port, for loggers, chart plotters and survey software that take a GNSS
//! receiver's sentences.
//!
//! Choices, since NavMsg is richer than NMEA in some ways and poorer in others:
//! - Talker `GN` by default. `IN` (integrated navigation) is the standard talker for
//!   an INS, but many consumers accept only `GP`/`GN`; it is configurable.
//! - GGA quality 1 (GPS fix) when GNSS-aided or stationary, 6 (estimated / dead
//!   reckoning) in an outage, 0 with empty position while aligning or degraded.
//!   Satellites and HDOP are left empty: the solution does not carry them.
//! - GGA altitude is the ellipsoidal height with a geoid separation of 0 (there is
//!   no geoid model here), so altitude + separation is still the height above the
//!   ellipsoid, which is what careful consumers compute.
//! - RMC status A only with mode indicator A (NMEA 2.3+ ties them: V for every mode
//!   but A and D), so a dead-reckoned position is `V` with mode `E`. Course over
//!   ground is empty below [`MIN_SPEED_FOR_TRACK_MPS`](super::MIN_SPEED_FOR_TRACK_MPS).
//! - GST: the 1σ horizontal error ellipse from the position covariance and the
//!   lat/lon/alt σ; the RMS field (pseudorange residuals) is empty, there are none.
//! - Latitude and longitude carry 7 decimals of minutes (0.2 mm); every sentence
//!   stays within NMEA's 82 characters.
//! - Time is UTC from GPS time with the configured leap seconds; the RMC date is
//!   empty while the GPS week is unknown (the time of day does not need it).

use super::{FixKind, RateGate, ground_track, yaw_0_360};
use crate::bus::NavMsg;
use crate::gpstime::{GpsTime, LEAP_SECONDS_2017};
use chrono::{Datelike, Timelike};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::io::{self, Write as _};
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{broadcast, watch};
use tokio::task::JoinSet;

/// The IANA port of NMEA 0183 over TCP, for `tcp_listen`.
pub const NMEA_TCP_PORT: u16 = 10110;
/// NMEA's limit on a sentence, `$` to LF [characters].
pub const MAX_SENTENCE_LEN: usize = 82;
/// A TCP client whose socket accepts nothing for this long is dropped; a serial
/// write that takes this long fails and the port is reopened.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(2);
/// Reopen period of a failed serial port.
pub const SERIAL_RETRY: Duration = Duration::from_secs(2);
const METERS_PER_SECOND_PER_KNOT: f64 = 1852.0 / 3600.0;
/// Batches queued per TCP client / for the serial thread before they are skipped.
const QUEUE: usize = 16;

/// The sentences this module writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum Sentence {
    Gga,
    Rmc,
    Hdt,
    Gst,
}

/// A serial port for NMEA output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NmeaSerialConfig {
    pub path: String,
    #[serde(default = "default_baud")]
    pub baud: u32,
}

fn default_baud() -> u32 {
    115_200
}

/// Settings of the NMEA output (`[output.nmea]`). Off unless `tcp_listen` or
/// `serial` is set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NmeaOutConfig {
    /// TCP address to serve on (e.g. `127.0.0.1:10110`).
    pub tcp_listen: Option<SocketAddr>,
    pub serial: Option<NmeaSerialConfig>,
    /// Epochs per second [Hz], decimated by GPS time slots. 1 Hz is what most NMEA
    /// consumers expect and fits any baud rate.
    pub rate_hz: f64,
    /// Two-letter talker id.
    pub talker: String,
    /// Sentences of each epoch, in this order.
    pub sentences: Vec<Sentence>,
    /// GPS − UTC [s].
    pub leap_seconds: i32,
    /// TCP clients served at once.
    pub max_clients: usize,
}

impl Default for NmeaOutConfig {
    fn default() -> Self {
        Self {
            tcp_listen: None,
            serial: None,
            rate_hz: 1.0,
            talker: "GN".to_string(),
            sentences: vec![Sentence::Gga, Sentence::Rmc, Sentence::Hdt, Sentence::Gst],
            leap_seconds: LEAP_SECONDS_2017,
            max_clients: 16,
        }
    }
}

impl NmeaOutConfig {
    pub fn enabled(&self) -> bool {
        self.tcp_listen.is_some() || self.serial.is_some()
    }

    pub fn validate(&self) -> Result<(), String> {
        if !(self.rate_hz > 0.0 && self.rate_hz <= 100.0) {
            return Err(format!(
                "nmea rate_hz must be in (0, 100], got {}",
                self.rate_hz
            ));
        }
        if !(self.talker.len() == 2 && self.talker.bytes().all(|b| b.is_ascii_uppercase())) {
            return Err(format!(
                "nmea talker must be two upper-case letters, got {:?}",
                self.talker
            ));
        }
        if self.sentences.is_empty() {
            return Err("nmea sentences must not be empty".into());
        }
        for (i, s) in self.sentences.iter().enumerate() {
            if self.sentences[..i].contains(s) {
                return Err(format!("nmea sentence {s:?} listed twice"));
            }
        }
        if !(0..=100).contains(&self.leap_seconds) {
            return Err(format!(
                "nmea leap_seconds must be in 0..=100, got {}",
                self.leap_seconds
            ));
        }
        if self.max_clients == 0 || self.max_clients > 1024 {
            return Err(format!(
                "nmea max_clients must be in 1..=1024, got {}",
                self.max_clients
            ));
        }
        if let Some(s) = &self.serial {
            if s.path.is_empty() {
                return Err("nmea serial path must not be empty".into());
            }
            // 10 bits a character on the wire; a full-length sentence each.
            let need = self.sentences.len() as f64 * MAX_SENTENCE_LEN as f64 * 10.0 * self.rate_hz;
            if need > f64::from(s.baud) {
                return Err(format!(
                    "nmea: {} sentences at {} Hz need up to {need:.0} baud, the port has {}",
                    self.sentences.len(),
                    self.rate_hz,
                    s.baud
                ));
            }
        }
        Ok(())
    }
}

/// Formats one epoch as the configured sentences, at the configured rate.
#[derive(Debug, Clone)]
pub struct NmeaFormatter {
    gate: RateGate,
    talker: String,
    sentences: Vec<Sentence>,
    leap_s: i32,
}

impl NmeaFormatter {
    pub fn new(cfg: &NmeaOutConfig) -> Self {
        Self {
            gate: RateGate::new(cfg.rate_hz),
            talker: cfg.talker.clone(),
            sentences: cfg.sentences.clone(),
            leap_s: cfg.leap_seconds,
        }
    }

    /// Appends the sentences of `msg` when it opens a new rate slot; true if it did.
    pub fn push(&mut self, msg: &NavMsg, out: &mut String) -> bool {
        if !self.gate.pass(msg.week, msg.t) {
            return false;
        }
        for s in &self.sentences {
            write_sentence(*s, msg, &self.talker, self.leap_s, out);
        }
        true
    }
}

/// Appends one sentence of `msg`.
pub fn write_sentence(s: Sentence, msg: &NavMsg, talker: &str, leap_s: i32, out: &mut String) {
    match s {
        Sentence::Gga => write_gga(msg, talker, leap_s, out),
        Sentence::Rmc => write_rmc(msg, talker, leap_s, out),
        Sentence::Hdt => write_hdt(msg, talker, out),
        Sentence::Gst => write_gst(msg, talker, leap_s, out),
    }
}

/// Writes `$`, the talker and id, runs `body` for the fields, then the checksum
/// (XOR of everything between `$` and `*`) and CR-LF.
fn sentence(out: &mut String, talker: &str, id: &str, body: impl FnOnce(&mut String)) {
    out.push('$');
    let start = out.len();
    out.push_str(talker);
    out.push_str(id);
    body(out);
    let sum = out.as_bytes()[start..].iter().fold(0u8, |c, b| c ^ b);
    let _ = write!(out, "*{sum:02X}\r\n");
}

/// UTC of a GPS time: `hhmmss.ss` (rounded to 10 ms) and `ddmmyy` when the week is
/// known.
fn utc_fields(week: u32, sow: f64, leap_s: i32) -> Option<(String, Option<String>)> {
    if !sow.is_finite() {
        return None;
    }
    let ns = GpsTime { week, sow }.to_unix_ns(leap_s);
    let cs = (ns + 5_000_000).div_euclid(10_000_000);
    let dt = chrono::DateTime::from_timestamp(cs.div_euclid(100), 0)?;
    let tod = format!(
        "{:02}{:02}{:02}.{:02}",
        dt.hour(),
        dt.minute(),
        dt.second(),
        cs.rem_euclid(100)
    );
    let date = (week != 0).then(|| {
        format!(
            "{:02}{:02}{:02}",
            dt.day(),
            dt.month(),
            dt.year().rem_euclid(100)
        )
    });
    Some((tod, date))
}

/// `dddmm.mmmmmmm,H`: degrees with `deg_digits` digits, minutes with 7 decimals,
/// then the hemisphere letter. Integer arithmetic so minutes never print as 60.
fn push_angle(out: &mut String, rad: f64, deg_digits: usize, pos: char, neg: char) {
    const UNITS_PER_MIN: i64 = 10_000_000;
    let deg = rad.to_degrees();
    let units = (deg.abs() * 60.0 * UNITS_PER_MIN as f64).round() as i64;
    let d = units / (60 * UNITS_PER_MIN);
    let rem = units % (60 * UNITS_PER_MIN);
    let _ = write!(
        out,
        "{d:0deg_digits$}{:02}.{:07},{}",
        rem / UNITS_PER_MIN,
        rem % UNITS_PER_MIN,
        if deg < 0.0 { neg } else { pos }
    );
}

fn push_num(out: &mut String, v: f64, decimals: usize) {
    if v.is_finite() {
        let _ = write!(out, "{v:.decimals$}");
    }
}

/// Whether `msg` has a position to report (finite and a fix).
fn has_position(msg: &NavMsg) -> bool {
    FixKind::of(msg.mode) != FixKind::None && msg.lat.is_finite() && msg.lon.is_finite()
}

/// GGA: time, position, quality, ellipsoidal height (see the module docs).
pub fn write_gga(msg: &NavMsg, talker: &str, leap_s: i32, out: &mut String) {
    let time = utc_fields(msg.week, msg.t, leap_s);
    sentence(out, talker, "GGA", |o| {
        o.push(',');
        if let Some((tod, _)) = &time {
            o.push_str(tod);
        }
        o.push(',');
        let quality = match FixKind::of(msg.mode) {
            _ if !has_position(msg) => 0,
            FixKind::DeadReckoning => 6,
            _ => 1,
        };
        if quality == 0 {
            o.push_str(",,,,0,,,,M,,M,,");
            return;
        }
        push_angle(o, msg.lat, 2, 'N', 'S');
        o.push(',');
        push_angle(o, msg.lon, 3, 'E', 'W');
        let _ = write!(o, ",{quality},,,");
        push_num(o, msg.h, 3);
        o.push_str(",M,0.0,M,,");
    });
}

/// RMC: time, status, position, speed [kn], course, date, mode indicator.
pub fn write_rmc(msg: &NavMsg, talker: &str, leap_s: i32, out: &mut String) {
    let time = utc_fields(msg.week, msg.t, leap_s);
    sentence(out, talker, "RMC", |o| {
        o.push(',');
        if let Some((tod, _)) = &time {
            o.push_str(tod);
        }
        let mode = match FixKind::of(msg.mode) {
            _ if !has_position(msg) => 'N',
            FixKind::DeadReckoning => 'E',
            _ => 'A',
        };
        o.push_str(if mode == 'A' { ",A," } else { ",V," });
        if mode == 'N' {
            o.push_str(",,,,,,");
        } else {
            push_angle(o, msg.lat, 2, 'N', 'S');
            o.push(',');
            push_angle(o, msg.lon, 3, 'E', 'W');
            o.push(',');
            let (speed, track) = ground_track(&msg.v_n);
            push_num(o, speed / METERS_PER_SECOND_PER_KNOT, 3);
            o.push(',');
            if let Some(t) = track {
                push_num(o, t, 2);
            }
            o.push(',');
        }
        if let Some((_, Some(date))) = &time {
            o.push_str(date);
        }
        let _ = write!(o, ",,,{mode}");
    });
}

/// HDT: true heading [deg], empty without an attitude solution.
pub fn write_hdt(msg: &NavMsg, talker: &str, out: &mut String) {
    sentence(out, talker, "HDT", |o| {
        o.push(',');
        if FixKind::of(msg.mode) != FixKind::None {
            push_num(o, yaw_0_360(msg.rpy[2].to_degrees()), 3);
        }
        o.push_str(",T");
    });
}

/// GST: 1σ error ellipse (semi-major, semi-minor [m], orientation [deg]) and
/// lat/lon/alt σ [m]; no RMS.
pub fn write_gst(msg: &NavMsg, talker: &str, leap_s: i32, out: &mut String) {
    let time = utc_fields(msg.week, msg.t, leap_s);
    sentence(out, talker, "GST", |o| {
        o.push(',');
        if let Some((tod, _)) = &time {
            o.push_str(tod);
        }
        o.push_str(",,");
        if FixKind::of(msg.mode) == FixKind::None {
            o.push_str(",,,,,");
            return;
        }
        let (major, minor, orient) = super::gpsd::error_ellipse(&msg.pos_cov_ned);
        let [sn, se, sd] = msg.sigma_pos_ned;
        push_num(o, major, 3);
        o.push(',');
        push_num(o, minor, 3);
        o.push(',');
        push_num(o, orient, 1);
        for v in [sn, se, sd] {
            o.push(',');
            push_num(o, v, 3);
        }
    });
}

/// Counters of the NMEA transports.
#[derive(Debug, Default)]
pub struct NmeaStats {
    /// Solutions the output's subscription missed.
    pub nav_lagged: AtomicU64,
    /// Epochs skipped by slow TCP clients or not written to a closed or busy port.
    pub epochs_skipped: AtomicU64,
    /// Successful serial opens.
    pub serial_opens: AtomicU64,
}

/// Serves the sentences to every TCP client on `listener` until `shutdown` turns
/// true or `nav` closes. Clients' input is read and discarded.
pub async fn serve_tcp(
    listener: TcpListener,
    nav: broadcast::Receiver<NavMsg>,
    cfg: NmeaOutConfig,
    shutdown: watch::Receiver<bool>,
) -> io::Result<()> {
    serve_tcp_with_stats(listener, nav, cfg, shutdown, Arc::default()).await
}

/// [`serve_tcp`] counting into `stats`.
pub async fn serve_tcp_with_stats(
    listener: TcpListener,
    mut nav: broadcast::Receiver<NavMsg>,
    cfg: NmeaOutConfig,
    mut shutdown: watch::Receiver<bool>,
    stats: Arc<NmeaStats>,
) -> io::Result<()> {
    cfg.validate().map_err(io::Error::other)?;
    let mut fmt = NmeaFormatter::new(&cfg);
    let (tx, _) = broadcast::channel::<Arc<str>>(QUEUE);
    let mut clients = JoinSet::new();
    let mut text = String::with_capacity(512);
    tracing::info!(
        "NMEA server on {} ({} Hz, {:?})",
        listener.local_addr()?,
        cfg.rate_hz,
        cfg.sentences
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
                    text.clear();
                    if fmt.push(&msg, &mut text) && tx.receiver_count() > 0 {
                        let _ = tx.send(Arc::from(text.as_str()));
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
                        tracing::warn!("NMEA: refusing {peer}: {} clients", clients.len());
                        continue;
                    }
                    tracing::debug!("NMEA: client {peer}");
                    let _ = stream.set_nodelay(true);
                    clients.spawn(tcp_client(stream, tx.subscribe(), stats.clone()));
                }
                Err(e) => {
                    tracing::warn!("NMEA: accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
        }
    }
    drop(tx);
    clients.shutdown().await;
    Ok(())
}

async fn tcp_client(
    stream: TcpStream,
    mut rx: broadcast::Receiver<Arc<str>>,
    stats: Arc<NmeaStats>,
) {
    let (mut rd, mut wr) = stream.into_split();
    let mut sink = [0u8; 512];
    loop {
        tokio::select! {
            n = rd.read(&mut sink) => match n {
                Ok(0) | Err(_) => return,
                Ok(_) => {}
            },
            r = rx.recv() => match r {
                Ok(text) => {
                    match tokio::time::timeout(WRITE_TIMEOUT, wr.write_all(text.as_bytes())).await {
                        Ok(Ok(())) => {}
                        _ => return,
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    stats.epochs_skipped.fetch_add(n, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => return,
            },
        }
    }
}

/// Writes the sentences to the serial port `serial` until `shutdown` turns true or
/// `nav` closes. The port is owned by a thread of its own (opened with `serialport`,
/// reopened every [`SERIAL_RETRY`] after an error) fed through a short queue, so a
/// missing, slow or failed port never holds up this task: epochs that find the
/// queue full are skipped and counted.
pub async fn run_serial(
    serial: NmeaSerialConfig,
    nav: broadcast::Receiver<NavMsg>,
    cfg: NmeaOutConfig,
    shutdown: watch::Receiver<bool>,
) -> io::Result<()> {
    run_serial_with(serial, nav, cfg, shutdown, Arc::default(), SERIAL_RETRY).await
}

async fn run_serial_with(
    serial: NmeaSerialConfig,
    mut nav: broadcast::Receiver<NavMsg>,
    cfg: NmeaOutConfig,
    mut shutdown: watch::Receiver<bool>,
    stats: Arc<NmeaStats>,
    retry: Duration,
) -> io::Result<()> {
    cfg.validate().map_err(io::Error::other)?;
    let mut fmt = NmeaFormatter::new(&cfg);
    let (tx, rx) = mpsc::sync_channel::<Vec<u8>>(QUEUE);
    let thread_stats = stats.clone();
    let writer = std::thread::Builder::new()
        .name("nmea-serial".into())
        .spawn(move || serial_thread(serial, rx, retry, &thread_stats))?;
    let mut text = String::with_capacity(512);
    loop {
        if *shutdown.borrow() {
            break;
        }
        tokio::select! {
            _ = shutdown.changed() => {}
            r = nav.recv() => match r {
                Ok(msg) => {
                    text.clear();
                    if fmt.push(&msg, &mut text)
                        && tx.try_send(text.as_bytes().to_vec()).is_err()
                    {
                        stats.epochs_skipped.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    stats.nav_lagged.fetch_add(n, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
        }
    }
    drop(tx);
    // The thread notices the closed queue within one retry period or write timeout.
    tokio::task::spawn_blocking(move || writer.join())
        .await
        .map_err(io::Error::other)?
        .map_err(|_| io::Error::other("NMEA serial thread panicked"))
}

fn serial_thread(
    cfg: NmeaSerialConfig,
    rx: mpsc::Receiver<Vec<u8>>,
    retry: Duration,
    stats: &NmeaStats,
) {
    let mut port: Option<Box<dyn serialport::SerialPort>> = None;
    let mut next_open = Instant::now();
    let mut failing = false;
    loop {
        if port.is_none() && Instant::now() >= next_open {
            match serialport::new(&cfg.path, cfg.baud)
                .timeout(WRITE_TIMEOUT)
                .open()
            {
                Ok(p) => {
                    tracing::info!("NMEA: writing to {} at {} baud", cfg.path, cfg.baud);
                    stats.serial_opens.fetch_add(1, Ordering::Relaxed);
                    failing = false;
                    port = Some(p);
                }
                Err(e) => {
                    // Log a failure streak once, not every retry.
                    if !failing {
                        tracing::warn!("NMEA: cannot open {}: {e}; retrying", cfg.path);
                    }
                    failing = true;
                    next_open = Instant::now() + retry;
                }
            }
        }
        let wait = if port.is_some() {
            retry
        } else {
            next_open.saturating_duration_since(Instant::now())
        };
        match rx.recv_timeout(wait) {
            Ok(bytes) => match &mut port {
                Some(p) => {
                    if let Err(e) = p.write_all(&bytes).and_then(|()| p.flush()) {
                        tracing::warn!("NMEA: write to {} failed: {e}; reopening", cfg.path);
                        stats.epochs_skipped.fetch_add(1, Ordering::Relaxed);
                        port = None;
                        failing = true;
                        next_open = Instant::now() + retry;
                    }
                }
                None => {
                    stats.epochs_skipped.fetch_add(1, Ordering::Relaxed);
                }
            },
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => return,
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::bus::mode;
    use chrono::{NaiveDate, NaiveTime};
    use nmea::ParseResult;
    use std::io::{BufRead, BufReader};

    /// 3600.25 s into GPS week 2390: 2025-10-26 00:59:42.25 UTC.
    fn nav() -> NavMsg {
        let mut cov = [0.0; 9];
        cov[0] = 0.04;
        cov[4] = 0.09;
        cov[8] = 0.25;
        NavMsg {
            t: 3600.25,
            week: 2390,
            mode: mode::GNSS_AIDED,
            lat: (-33.856_784_3f64).to_radians(),
            lon: 151.215_297_8f64.to_radians(),
            h: 42.125,
            v_n: [3.0, 4.0, -0.5],
            rpy: [0.01, -0.02, (-45.5f64).to_radians()],
            sigma_pos_ned: [0.2, 0.3, 0.5],
            pos_cov_ned: cov,
            ..Default::default()
        }
    }

    fn one(s: Sentence, msg: &NavMsg, talker: &str) -> String {
        let mut out = String::new();
        write_sentence(s, msg, talker, 18, &mut out);
        out
    }

    /// Checks framing, length and checksum independently of the parser.
    fn check_frame(s: &str) -> &str {
        assert!(s.starts_with('$') && s.ends_with("\r\n"), "{s:?}");
        assert!(s.len() <= MAX_SENTENCE_LEN, "{} chars: {s}", s.len());
        let body = &s[1..s.len() - 2];
        let (data, sum) = body.split_once('*').unwrap();
        let x = data.bytes().fold(0u8, |c, b| c ^ b);
        assert_eq!(u8::from_str_radix(sum, 16).unwrap(), x, "{s}");
        assert_eq!(sum.len(), 2);
        s.trim_end()
    }

    #[test]
    fn gga_round_trip() {
        let s = one(Sentence::Gga, &nav(), "GN");
        let line = check_frame(&s);
        let ParseResult::GGA(g) = nmea::parse_str(line).unwrap() else {
            panic!("{line}")
        };
        assert_eq!(g.fix_time, NaiveTime::from_hms_milli_opt(0, 59, 42, 250));
        assert_eq!(g.fix_type, Some(nmea::sentences::FixType::Gps));
        assert!((g.latitude.unwrap() + 33.856_784_3).abs() < 1e-7);
        assert!((g.longitude.unwrap() - 151.215_297_8).abs() < 1e-7);
        assert!((g.altitude.unwrap() - 42.125).abs() < 1e-3);
        assert_eq!(g.geoid_separation, Some(0.0));
        assert_eq!((g.fix_satellites, g.hdop), (None, None));

        let mut dr = nav();
        dr.mode = mode::DEAD_RECKONING;
        let s = one(Sentence::Gga, &dr, "IN");
        let ParseResult::GGA(g) = nmea::parse_str(check_frame(&s)).unwrap() else {
            panic!()
        };
        assert_eq!(g.fix_type, Some(nmea::sentences::FixType::Estimated));
        assert!(s.starts_with("$INGGA,"));

        let mut al = nav();
        al.mode = mode::ALIGNING;
        let s = one(Sentence::Gga, &al, "GN");
        let ParseResult::GGA(g) = nmea::parse_str(check_frame(&s)).unwrap() else {
            panic!()
        };
        assert_eq!(g.fix_type, Some(nmea::sentences::FixType::Invalid));
        assert_eq!(g.latitude, None);
    }

    #[test]
    fn lat_lon_formatting_edges() {
        let mut n = nav();
        // 59.99999999' rounds up into the next degree, not to "60.0000000".
        n.lat = (10.0 + 59.999_999_999 / 60.0f64).to_radians();
        n.lon = (-0.5f64).to_radians();
        let s = one(Sentence::Gga, &n, "GP");
        assert!(s.contains(",1100.0000000,N,00030.0000000,W,"), "{s}");
        n.lat = 0.0;
        n.lon = 180f64.to_radians();
        let s = one(Sentence::Gga, &n, "GP");
        assert!(s.contains(",0000.0000000,N,18000.0000000,E,"), "{s}");
        check_frame(&s);
        // Extreme lengths stay within 82 characters.
        n.lat = (-89.999f64).to_radians();
        n.lon = (-179.999f64).to_radians();
        n.h = -12_345.678;
        n.v_n = [-150.0, -150.0, 0.0];
        for s in [Sentence::Gga, Sentence::Rmc, Sentence::Hdt, Sentence::Gst] {
            check_frame(&one(s, &n, "GN"));
        }
    }

    #[test]
    fn rmc_round_trip() {
        let s = one(Sentence::Rmc, &nav(), "GN");
        let line = check_frame(&s);
        let ParseResult::RMC(r) = nmea::parse_str(line).unwrap() else {
            panic!("{line}")
        };
        assert_eq!(r.fix_time, NaiveTime::from_hms_milli_opt(0, 59, 42, 250));
        assert_eq!(r.fix_date, NaiveDate::from_ymd_opt(2025, 10, 26));
        assert_eq!(
            r.status_of_fix,
            nmea::sentences::rmc::RmcStatusOfFix::Autonomous
        );
        assert!((r.lat.unwrap() + 33.856_784_3).abs() < 1e-7);
        assert!((r.lon.unwrap() - 151.215_297_8).abs() < 1e-7);
        let kn = 5.0 / METERS_PER_SECOND_PER_KNOT;
        assert!((f64::from(r.speed_over_ground.unwrap()) - kn).abs() < 1e-3);
        let cog = 4f64.atan2(3.0).to_degrees();
        assert!((f64::from(r.true_course.unwrap()) - cog).abs() < 0.01);
        assert_eq!(r.faa_mode, Some(nmea::sentences::FaaMode::Autonomous));

        let mut dr = nav();
        dr.mode = mode::DEAD_RECKONING;
        dr.v_n = [0.0, 0.0, 0.0];
        let s = one(Sentence::Rmc, &dr, "GN");
        let ParseResult::RMC(r) = nmea::parse_str(check_frame(&s)).unwrap() else {
            panic!()
        };
        assert_eq!(
            r.status_of_fix,
            nmea::sentences::rmc::RmcStatusOfFix::Invalid
        );
        assert_eq!(r.faa_mode, Some(nmea::sentences::FaaMode::Estimated));
        assert_eq!(r.true_course, None, "no course when not moving");
        assert!(r.lat.is_some());

        // Unknown week: time of day still right, no date.
        let mut w0 = nav();
        w0.week = 0;
        let s = one(Sentence::Rmc, &w0, "GN");
        let ParseResult::RMC(r) = nmea::parse_str(check_frame(&s)).unwrap() else {
            panic!()
        };
        assert_eq!(r.fix_time, NaiveTime::from_hms_milli_opt(0, 59, 42, 250));
        assert_eq!(r.fix_date, None);
    }

    #[test]
    fn hdt_and_gst() {
        let s = one(Sentence::Hdt, &nav(), "GN");
        let line = check_frame(&s);
        let ParseResult::HDT(h) = nmea::parse_str(line).unwrap() else {
            panic!("{line}")
        };
        assert!((f64::from(h.heading.unwrap()) - 314.5).abs() < 1e-3);
        assert_eq!(line.split_once('*').unwrap().0, "$GNHDT,314.500,T");
        let mut al = nav();
        al.mode = mode::DEGRADED;
        assert!(one(Sentence::Hdt, &al, "GN").starts_with("$GNHDT,,T*"));

        // Covariance with the major axis 30° east of north: σ 3 m and 1 m.
        let mut n = nav();
        let th = 30f64.to_radians();
        let (c, s) = (th.cos(), th.sin());
        let (nn, ee, ne) = (9.0 * c * c + s * s, 9.0 * s * s + c * c, 8.0 * c * s);
        n.pos_cov_ned = [nn, ne, 0.0, ne, ee, 0.0, 0.0, 0.0, 0.25];
        n.sigma_pos_ned = [nn.sqrt(), ee.sqrt(), 0.5];
        let st = one(Sentence::Gst, &n, "GN");
        let line = check_frame(&st);
        let ParseResult::GST(g) = nmea::parse_str(line).unwrap() else {
            panic!("{line}")
        };
        assert_eq!(g.time, NaiveTime::from_hms_milli_opt(0, 59, 42, 250));
        assert_eq!(g.rms_sd, None);
        assert!((g.ellipse_semi_major_sd.unwrap() - 3.0).abs() < 1e-3);
        assert!((g.ellipse_semi_minor_sd.unwrap() - 1.0).abs() < 1e-3);
        assert!((g.err_ellipse_orientation.unwrap() - 30.0).abs() < 0.05);
        assert!((f64::from(g.lat_sd.unwrap()) - nn.sqrt()).abs() < 1e-3);
        assert!((f64::from(g.long_sd.unwrap()) - ee.sqrt()).abs() < 1e-3);
        assert!((g.alt_sd.unwrap() - 0.5).abs() < 1e-3);
    }

    #[test]
    fn formatter_rate_and_order() {
        let cfg = NmeaOutConfig {
            rate_hz: 5.0,
            sentences: vec![Sentence::Rmc, Sentence::Gga],
            ..Default::default()
        };
        let mut f = NmeaFormatter::new(&cfg);
        let mut out = String::new();
        let mut passed = 0;
        for k in 0..200 {
            let mut m = nav();
            m.t = 3600.0 + k as f64 * 0.005;
            passed += usize::from(f.push(&m, &mut out));
        }
        assert_eq!(passed, 5);
        let ids: Vec<&str> = out.lines().map(|l| &l[3..6]).collect();
        assert_eq!(ids, ["RMC", "GGA"].repeat(5));
    }

    #[test]
    fn config_defaults_and_validation() {
        let c: NmeaOutConfig = toml::from_str("").unwrap();
        assert_eq!(c, NmeaOutConfig::default());
        assert!(!c.enabled());
        c.validate().unwrap();
        let c: NmeaOutConfig = toml::from_str(
            "tcp_listen = \"127.0.0.1:10110\"\ntalker = \"IN\"\nsentences = [\"GGA\", \"HDT\"]\n\
             [serial]\npath = \"/dev/ttyS1\"\n",
        )
        .unwrap();
        assert!(c.enabled());
        assert_eq!(c.serial.as_ref().unwrap().baud, 115_200);
        assert_eq!(c.sentences, [Sentence::Gga, Sentence::Hdt]);
        c.validate().unwrap();
        assert!(toml::from_str::<NmeaOutConfig>("sentences = [\"GSV\"]").is_err());
        assert!(toml::from_str::<NmeaOutConfig>("rate = 1.0").is_err());
        let slow = NmeaOutConfig {
            serial: Some(NmeaSerialConfig {
                path: "/dev/ttyS1".into(),
                baud: 4800,
            }),
            rate_hz: 5.0,
            ..Default::default()
        };
        assert!(slow.validate().unwrap_err().contains("baud"));
        for bad in [
            NmeaOutConfig {
                talker: "gn".into(),
                ..Default::default()
            },
            NmeaOutConfig {
                talker: "GNS".into(),
                ..Default::default()
            },
            NmeaOutConfig {
                sentences: vec![],
                ..Default::default()
            },
            NmeaOutConfig {
                sentences: vec![Sentence::Gga, Sentence::Gga],
                ..Default::default()
            },
            NmeaOutConfig {
                rate_hz: -1.0,
                ..Default::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    fn msg_at(t: f64) -> NavMsg {
        let mut m = nav();
        m.t = t;
        m
    }

    #[tokio::test]
    async fn tcp_clients_get_the_sentences() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (nav_tx, nav_rx) = broadcast::channel(1024);
        let (stop, stop_rx) = watch::channel(false);
        let cfg = NmeaOutConfig {
            rate_hz: 10.0,
            ..Default::default()
        };
        let task = tokio::spawn(serve_tcp(listener, nav_rx, cfg, stop_rx));
        let mut clients = Vec::new();
        for _ in 0..2 {
            let s = TcpStream::connect(addr).await.unwrap();
            clients.push(tokio::io::BufReader::new(s));
        }
        // Wait until both are registered: the server accepts in its own loop.
        tokio::time::sleep(Duration::from_millis(100)).await;
        for k in 0..=20 {
            nav_tx.send(msg_at(3600.0 + k as f64 * 0.005)).unwrap();
        }
        for c in &mut clients {
            use tokio::io::AsyncBufReadExt;
            let mut lines = Vec::new();
            for _ in 0..8 {
                let mut l = String::new();
                tokio::time::timeout(Duration::from_secs(10), c.read_line(&mut l))
                    .await
                    .unwrap()
                    .unwrap();
                lines.push(l);
            }
            let ids: Vec<&str> = lines.iter().map(|l| &l[3..6]).collect();
            assert_eq!(ids, ["GGA", "RMC", "HDT", "GST"].repeat(2));
            for l in &lines {
                nmea::parse_str(check_frame(l)).unwrap();
            }
            assert!(lines[0].starts_with("$GNGGA,005942.00,"), "{}", lines[0]);
            assert!(lines[4].starts_with("$GNGGA,005942.10,"), "{}", lines[4]);
        }
        stop.send(true).unwrap();
        task.await.unwrap().unwrap();
    }

    /// A pseudo-terminal stands in for the serial port: the writer opens the slave
    /// by path (first through a symlink that does not exist yet, so it must retry),
    /// and the test reads the master.
    #[tokio::test]
    async fn serial_through_a_pty_with_reopen() {
        use rustix::pty::{OpenptFlags, grantpt, openpt, ptsname, unlockpt};
        let master = openpt(OpenptFlags::RDWR | OpenptFlags::NOCTTY).unwrap();
        grantpt(&master).unwrap();
        unlockpt(&master).unwrap();
        let slave = ptsname(&master, Vec::new()).unwrap();
        let slave = std::path::PathBuf::from(slave.to_str().unwrap());
        // Keep a slave descriptor open so the master never reads EIO between
        // the writer's reopen attempts.
        let _hold = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&slave)
            .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let link = dir.path().join("ttyNMEA");

        let (lines_tx, lines_rx) = std::sync::mpsc::channel::<String>();
        let master_file = std::fs::File::from(master);
        std::thread::spawn(move || {
            let mut r = BufReader::new(master_file);
            let mut l = String::new();
            while r.read_line(&mut l).is_ok_and(|n| n > 0) {
                if lines_tx.send(std::mem::take(&mut l)).is_err() {
                    return;
                }
            }
        });

        let (nav_tx, nav_rx) = broadcast::channel(1024);
        let (stop, stop_rx) = watch::channel(false);
        let stats = Arc::new(NmeaStats::default());
        let cfg = NmeaOutConfig {
            rate_hz: 10.0,
            sentences: vec![Sentence::Gga, Sentence::Hdt],
            ..Default::default()
        };
        let serial = NmeaSerialConfig {
            path: link.to_str().unwrap().to_string(),
            baud: 115_200,
        };
        let task = tokio::spawn(run_serial_with(
            serial,
            nav_rx,
            cfg,
            stop_rx,
            stats.clone(),
            Duration::from_millis(100),
        ));
        // Epochs while the port is missing are skipped, without blocking us.
        for k in 0..40 {
            nav_tx.send(msg_at(3000.0 + k as f64 * 0.005)).unwrap();
        }
        tokio::time::sleep(Duration::from_millis(150)).await;
        assert_eq!(stats.serial_opens.load(Ordering::Relaxed), 0);
        std::os::unix::fs::symlink(&slave, &link).unwrap();
        // Keep feeding until the writer has reopened and delivered.
        let mut got = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut t = 3600.0;
        while got.len() < 4 && Instant::now() < deadline {
            nav_tx.send(msg_at(t)).unwrap();
            t += 0.1;
            tokio::time::sleep(Duration::from_millis(20)).await;
            while let Ok(l) = lines_rx.try_recv() {
                got.push(l);
            }
        }
        assert!(got.len() >= 4, "{got:?}");
        assert!(stats.serial_opens.load(Ordering::Relaxed) >= 1);
        assert!(stats.epochs_skipped.load(Ordering::Relaxed) >= 1);
        // Whole sentences in order (the first read may start mid-stream only if
        // the pty dropped bytes, which it must not).
        let first = got.iter().position(|l| l.contains("GGA")).unwrap();
        for pair in got[first..].chunks(2).take(2) {
            let g = pair[0].trim_end_matches(['\r', '\n']);
            let h = pair[1].trim_end_matches(['\r', '\n']);
            let ParseResult::GGA(gga) = nmea::parse_str(g).unwrap() else {
                panic!("{g}")
            };
            assert!((gga.latitude.unwrap() + 33.856_784_3).abs() < 1e-7);
            assert!(
                matches!(nmea::parse_str(h).unwrap(), ParseResult::HDT(_)),
                "{h}"
            );
        }
        stop.send(true).unwrap();
        task.await.unwrap().unwrap();
    }
}
