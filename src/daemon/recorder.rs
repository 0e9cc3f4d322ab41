//! The recorder: every raw device chunk (`georef/raw`) and every solution
//! (`georef/nav`) into an MCAP capture, so `georef replay` runs on what the van saw.
//!
//! * **Format.** Exactly the simulator's capture format ([`crate::capture`]):
//!   `georef.devices` and `georef.config` metadata first, one raw channel per device
//!   (`/ln200/raw`, `/gps/nmea`, `/dmi/raw`, `/events/raw`, `/camera/image`), log
//!   time = the driver's receive stamp (`arrival_ns`); `/gps/fix` decoded from the
//!   NMEA bytes for viewing; the solutions as `/nav/fix` + `/nav/state`, written by
//!   the solution MCAP writer's own code ([`NavChannels`]), log time = the
//!   `imu_arrival_ns` of the epoch (the host clock of the raw channels), publish time
//!   = the solution's GPS time. All solutions by default: they are the product.
//! * **Never in the way.** The recorder is its own subscriber on its own thread (or
//!   process); the daemon publishes with [`Delivery::Live`](crate::bus::Delivery), so
//!   a recorder that falls behind loses samples instead of slowing the fusion loop.
//!   Losses are seen as `seq` gaps per publisher (per device for raw, and for nav),
//!   counted, logged once per flush period, and written to `/recorder/gaps` so the
//!   file itself says what is missing. Samples lost after the last one received
//!   cannot be seen.
//! * **Power cuts.** The capture writer closes a chunk once it spans 1 s of log time,
//!   and the recorder closes it every `flush_period` (0.5 s) of wall time too; each
//!   close writes the chunk and `fdatasync`s the file, so a cut (SIGKILL, or power
//!   lost with the page cache) loses well under a second. The reader returns
//!   everything before a cut (`tests/power_cut.rs`: 20 SIGKILLs and 20 modelled power
//!   cuts).
//! * **Errors.** A failed write (disk full, device gone) stops the recording with a
//!   `tracing::error!`, `recording = false` and `errors` counted in
//!   [`RecorderCounters`]; the thread returns the error. Nothing panics, nothing
//!   else stops. What was written before stays readable.
//! * No rotation: one file per run (split afterwards with `mcap` tools if needed).

use crate::bus::{self, Bus, BusError, Ipc, NavMsg, SliceHeader, Topic, device};
use crate::capture::devices::DeviceConfig;
use crate::capture::{self, CaptureError, CaptureOptions, CaptureWriter, ChannelId, foxglove};
use crate::drivers::ln200::LinkMode;
use crate::drivers::nmea::{FixPolicy, NmeaDecoder};
use crate::output::mcap::NavChannels;
use crate::output::{SolutionRecord, SolutionSigma};
use iceoryx2::port::subscriber::Subscriber;
use nalgebra::Vector3;
use prost::Message as _;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Live figures of the recorder, for the health task.
#[derive(Debug, Default)]
pub struct RecorderCounters {
    /// Bus messages written (raw chunks and solutions).
    pub messages: AtomicU64,
    /// Their payload bytes.
    pub bytes: AtomicU64,
    /// Messages the bus dropped before the recorder saw them (`seq` gaps).
    pub dropped: AtomicU64,
    /// Write errors (the recording stops at the first).
    pub errors: AtomicU64,
    /// The file is open and being written.
    pub recording: AtomicBool,
}

/// How to record.
#[derive(Debug, Clone, Copy)]
pub struct RecorderOptions {
    /// Chunking and compression of the capture (uncompressed by default: a cut
    /// keeps every whole message).
    pub capture: CaptureOptions,
    /// Write every n-th solution (1: all, 0: none).
    pub nav_every: u32,
    /// Close the open chunk and sync the file at least this often [wall time].
    pub flush_period: Duration,
    /// Longest sleep when both queues are empty.
    pub idle_wait: Duration,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self {
            capture: CaptureOptions::default(),
            nav_every: 1,
            // Half a second, not one: a cut loses what came since the last sync plus
            // the sync's own time and the bus queue, so 1 s would lose slightly more
            // than 1 s (tests/power_cut.rs measures it).
            flush_period: Duration::from_millis(500),
            idle_wait: Duration::from_millis(20),
        }
    }
}

/// What one source (a device's raw stream, or the solutions) gave the recorder.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SourceStats {
    pub messages: u64,
    pub bytes: u64,
    /// Messages lost on the bus, and in how many gaps.
    pub dropped: u64,
    pub gaps: u64,
    /// The publisher started over (`seq` went back: the daemon restarted).
    pub restarts: u64,
}

/// A finished recording.
#[derive(Debug, Clone, Default)]
pub struct RecorderSummary {
    /// By source: `ln200`, `gps`, `dmi`, `events`, `camera`, `nav`, `device-N`.
    pub sources: BTreeMap<String, SourceStats>,
    /// Bus messages written, their payload bytes, and the messages lost.
    pub messages: u64,
    pub bytes: u64,
    pub dropped: u64,
    /// Log time of the first and last message [ns since the Unix epoch].
    pub first_ns: Option<u64>,
    pub last_ns: Option<u64>,
    /// Wall time from start to finish [s].
    pub elapsed_s: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("recorder: {0}")]
    Capture(#[from] CaptureError),
    #[error("recorder: the device configuration: {0}")]
    Devices(String),
    #[error("recording to {target} stopped after {messages} messages: {source}")]
    Write {
        target: String,
        messages: u64,
        source: CaptureError,
    },
    #[error("recorder: receiving from {service}: {detail}")]
    Receive { service: String, detail: String },
}

/// A file whose `flush` also syncs its data to the disk: the capture writer flushes
/// once per chunk, so every closed chunk survives a power cut.
#[derive(Debug)]
struct SyncedFile(BufWriter<File>);

impl Write for SyncedFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.0.flush()?;
        self.0.get_ref().sync_data()
    }
}

impl Seek for SyncedFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.0.seek(pos)
    }
}

/// A writer that fails every call after its first error, so nothing (a summary
/// written on drop, a retried buffer) lands after a failed write: the file ends
/// where the failure was, as after a cut.
#[derive(Debug)]
struct Fuse<W> {
    inner: W,
    blown: bool,
}

impl<W> Fuse<W> {
    fn new(inner: W) -> Self {
        Self {
            inner,
            blown: false,
        }
    }

    fn check<T>(&mut self, r: io::Result<T>) -> io::Result<T> {
        if r.is_err() {
            self.blown = true;
        }
        r
    }

    fn blown() -> io::Error {
        io::Error::other("an earlier write to this file failed")
    }
}

impl<W: Write> Write for Fuse<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if self.blown {
            return Err(Self::blown());
        }
        let r = self.inner.write(buf);
        self.check(r)
    }
    fn flush(&mut self) -> io::Result<()> {
        if self.blown {
            return Err(Self::blown());
        }
        let r = self.inner.flush();
        self.check(r)
    }
}

impl<W: Seek> Seek for Fuse<W> {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        if self.blown {
            return Err(Self::blown());
        }
        let r = self.inner.seek(pos);
        self.check(r)
    }
}

/// Subscribes to `{prefix}/raw` and `{prefix}/nav` now (samples published after this
/// returns are recorded), creates `path`, writes the metadata, and records on a
/// thread of its own until `stop` is set; then drains the queues and finishes the
/// file. `devices_toml`: the [`DeviceConfig`] in force; `config_toml`: the navigation
/// configuration.
pub fn spawn_recorder(
    prefix: &str,
    path: &Path,
    devices_toml: String,
    config_toml: Option<String>,
    opts: &RecorderOptions,
    counters: Arc<RecorderCounters>,
    stop: Arc<AtomicBool>,
) -> Result<JoinHandle<Result<RecorderSummary, RecorderError>>, RecorderError> {
    let file = File::create(path).map_err(|e| CaptureError::io(path, e))?;
    let out = SyncedFile(BufWriter::with_capacity(1 << 20, file));
    let target = path.display().to_string();
    spawn_recorder_to(
        prefix,
        out,
        target,
        devices_toml,
        config_toml,
        opts,
        counters,
        stop,
    )
}

/// [`spawn_recorder`] into any writer; `target` names it in messages.
#[allow(clippy::too_many_arguments)]
pub fn spawn_recorder_to<W: Write + Seek + Send + 'static>(
    prefix: &str,
    out: W,
    target: String,
    devices_toml: String,
    config_toml: Option<String>,
    opts: &RecorderOptions,
    counters: Arc<RecorderCounters>,
    stop: Arc<AtomicBool>,
) -> Result<JoinHandle<Result<RecorderSummary, RecorderError>>, RecorderError> {
    let bus = Bus::new(prefix)?;
    let raw = bus.slice_subscriber(Topic::Raw)?;
    let nav = bus.subscriber::<NavMsg>(Topic::Nav)?;
    let wake = bus.listener(Topic::NavWake)?;
    let rec = Recorder::new(
        Fuse::new(out),
        target,
        &devices_toml,
        config_toml,
        opts,
        counters,
    )?;
    let opts = *opts;
    std::thread::Builder::new()
        .name("georef-recorder".into())
        .spawn(move || {
            let r = run(rec, &bus, &raw, &nav, &wake, &opts, &stop);
            drop(bus);
            r
        })
        .map_err(|e| RecorderError::Capture(CaptureError::Read(e)))
}

fn receive_err(bus: &Bus, topic: Topic, e: impl std::fmt::Debug) -> RecorderError {
    RecorderError::Receive {
        service: bus.service_name(topic),
        detail: format!("{e:?}"),
    }
}

/// The recording loop: drain both queues, sleep when idle, flush on the period.
fn run<W: Write + Seek>(
    mut rec: Recorder<W>,
    bus: &Bus,
    raw: &Subscriber<Ipc, [u8], SliceHeader>,
    nav: &Subscriber<Ipc, NavMsg, ()>,
    wake: &iceoryx2::port::listener::Listener<Ipc>,
    opts: &RecorderOptions,
    stop: &AtomicBool,
) -> Result<RecorderSummary, RecorderError> {
    let mut last_flush = Instant::now();
    loop {
        // Read the flag first: everything published before it was set is drained.
        let stopping = stop.load(Ordering::Acquire);
        let got = drain(&mut rec, bus, raw, nav)?;
        if last_flush.elapsed() >= opts.flush_period {
            rec.flush()?;
            last_flush = Instant::now();
        }
        if got == 0 {
            if stopping {
                return rec.finish();
            }
            bus::wait(wake, opts.idle_wait);
        }
    }
}

/// Writes what both queues hold, in bounded batches so neither starves the other;
/// returns how many messages were taken.
fn drain<W: Write + Seek>(
    rec: &mut Recorder<W>,
    bus: &Bus,
    raw: &Subscriber<Ipc, [u8], SliceHeader>,
    nav: &Subscriber<Ipc, NavMsg, ()>,
) -> Result<usize, RecorderError> {
    let mut got = 0usize;
    for _ in 0..bus::RAW_QUEUE_DEPTH {
        let s = match raw.receive() {
            Ok(Some(s)) => s,
            Ok(None) => break,
            Err(e) => return Err(rec.fail_bus(receive_err(bus, Topic::Raw, e))),
        };
        rec.raw(s.user_header(), s.payload())?;
        got += 1;
    }
    for _ in 0..bus::QUEUE_DEPTH {
        let s = match nav.receive() {
            Ok(Some(s)) => s,
            Ok(None) => break,
            Err(e) => return Err(rec.fail_bus(receive_err(bus, Topic::Nav, e))),
        };
        rec.nav(s.payload())?;
        got += 1;
    }
    Ok(got)
}

/// `seq` bookkeeping of one publisher.
#[derive(Debug, Clone, Copy, Default)]
struct SeqTrack {
    next: Option<u64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Seen {
    InOrder,
    /// This many messages were lost just before this one.
    Gap(u64),
    /// The sequence went back: a new publisher.
    Restart,
}

impl SeqTrack {
    fn see(&mut self, seq: u64) -> Seen {
        let r = match self.next {
            None => Seen::InOrder,
            Some(n) if seq == n => Seen::InOrder,
            Some(n) if seq > n => Seen::Gap(seq - n),
            Some(_) => Seen::Restart,
        };
        self.next = Some(seq.wrapping_add(1));
        r
    }
}

/// Losses not yet logged: (count, first and last log time).
#[derive(Debug, Clone, Copy, Default)]
struct PendingWarn {
    lost: u64,
    from_ns: u64,
    to_ns: u64,
}

fn source_name(dev: u32) -> String {
    match dev {
        device::LN200 => "ln200".into(),
        device::GPS => "gps".into(),
        device::DMI => "dmi".into(),
        device::EVENTS => "events".into(),
        device::CAMERA => "camera".into(),
        n => format!("device-{n}"),
    }
}

fn utc(ns: u64) -> String {
    let ns = i64::try_from(ns).unwrap_or(i64::MAX);
    chrono::DateTime::from_timestamp_nanos(ns)
        .format("%Y-%m-%d %H:%M:%S%.3f UTC")
        .to_string()
}

/// The capture being written and the bookkeeping of what went into it.
struct Recorder<W: Write + Seek> {
    /// `None` once a write failed.
    w: Option<CaptureWriter<Fuse<W>>>,
    target: String,
    devices: DeviceConfig,
    /// Raw channels by device id, opened at their first chunk.
    raw_channels: BTreeMap<u32, ChannelId>,
    fix_channel: Option<ChannelId>,
    nav_channels: Option<NavChannels>,
    gap_channel: ChannelId,
    nmea: NmeaDecoder,
    seq_raw: BTreeMap<u32, SeqTrack>,
    seq_nav: SeqTrack,
    nav_every: u32,
    nav_seen: u64,
    counters: Arc<RecorderCounters>,
    summary: RecorderSummary,
    pending: BTreeMap<String, PendingWarn>,
    written_since_flush: bool,
    started: Instant,
    buf: Vec<u8>,
}

impl<W: Write + Seek> std::fmt::Debug for Recorder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("target", &self.target)
            .finish_non_exhaustive()
    }
}

impl<W: Write + Seek> Recorder<W> {
    /// Opens the capture and writes the metadata; the file is synced before the
    /// first message, so a disk that cannot be written fails here.
    fn new(
        out: Fuse<W>,
        target: String,
        devices_toml: &str,
        config_toml: Option<String>,
        opts: &RecorderOptions,
        counters: Arc<RecorderCounters>,
    ) -> Result<Self, RecorderError> {
        let devices = DeviceConfig::from_toml(devices_toml).map_err(RecorderError::Devices)?;
        let start = || -> Result<_, CaptureError> {
            let mut w = CaptureWriter::new(out, opts.capture)?;
            w.write_metadata(
                capture::META_DEVICES,
                BTreeMap::from([("toml".to_owned(), devices_toml.to_owned())]),
            )?;
            if let Some(c) = config_toml {
                w.write_metadata(
                    capture::META_CONFIG,
                    BTreeMap::from([("toml".to_owned(), c)]),
                )?;
            }
            let gap_channel = w.add_json_channel(capture::TOPIC_RECORDER_GAPS, &BTreeMap::new())?;
            let nav_channels = if opts.nav_every > 0 {
                Some(NavChannels::add(&mut w)?)
            } else {
                None
            };
            w.flush()?;
            Ok((w, gap_channel, nav_channels))
        };
        let (w, gap_channel, nav_channels) = start().map_err(|source| {
            counters.errors.fetch_add(1, Ordering::Relaxed);
            let e = RecorderError::Write {
                target: target.clone(),
                messages: 0,
                source,
            };
            tracing::error!("{e}; not recording");
            e
        })?;
        counters.recording.store(true, Ordering::Release);
        tracing::info!(
            "recording raw device bytes{} to {target}",
            if opts.nav_every > 0 {
                " and solutions"
            } else {
                ""
            }
        );
        let nmea = NmeaDecoder::new(devices.nmea_decoder());
        Ok(Self {
            w: Some(w),
            target,
            devices,
            raw_channels: BTreeMap::new(),
            fix_channel: None,
            nav_channels,
            gap_channel,
            nmea,
            seq_raw: BTreeMap::new(),
            seq_nav: SeqTrack::default(),
            nav_every: opts.nav_every,
            nav_seen: 0,
            counters,
            summary: RecorderSummary::default(),
            pending: BTreeMap::new(),
            written_since_flush: false,
            started: Instant::now(),
            buf: Vec::with_capacity(256),
        })
    }

    /// Stops the recording after a write error: logs it, raises the flags, and
    /// drops the writer (what it had flushed stays readable).
    fn fail(&mut self, source: CaptureError) -> RecorderError {
        self.counters.errors.fetch_add(1, Ordering::Relaxed);
        self.counters.recording.store(false, Ordering::Release);
        self.w = None;
        let e = RecorderError::Write {
            target: self.target.clone(),
            messages: self.summary.messages,
            source,
        };
        tracing::error!("{e}; recording stopped, navigation continues");
        e
    }

    fn fail_bus(&mut self, e: RecorderError) -> RecorderError {
        self.counters.errors.fetch_add(1, Ordering::Relaxed);
        self.counters.recording.store(false, Ordering::Release);
        if let Some(w) = self.w.take() {
            let _ = w.finish();
        }
        tracing::error!("{e}; recording stopped, the file is closed");
        e
    }

    fn stopped(&self) -> RecorderError {
        RecorderError::Write {
            target: self.target.clone(),
            messages: self.summary.messages,
            source: CaptureError::Read(io::Error::other("the recording already stopped")),
        }
    }

    /// Runs `f` on the writer; a failure stops the recording.
    fn with_writer(
        &mut self,
        f: impl FnOnce(&mut CaptureWriter<Fuse<W>>, &mut Self) -> Result<(), CaptureError>,
    ) -> Result<(), RecorderError> {
        let Some(mut w) = self.w.take() else {
            return Err(self.stopped());
        };
        match f(&mut w, self) {
            Ok(()) => {
                self.w = Some(w);
                self.written_since_flush = true;
                Ok(())
            }
            Err(e) => {
                self.w = Some(w);
                Err(self.fail(e))
            }
        }
    }

    fn count(&mut self, source: &str, bytes: usize, log_ns: u64) {
        let s = self.summary.sources.entry(source.to_owned()).or_default();
        s.messages += 1;
        s.bytes += bytes as u64;
        self.summary.messages += 1;
        self.summary.bytes += bytes as u64;
        self.summary.first_ns.get_or_insert(log_ns);
        self.summary.last_ns = Some(self.summary.last_ns.map_or(log_ns, |l| l.max(log_ns)));
        self.counters.messages.fetch_add(1, Ordering::Relaxed);
        self.counters
            .bytes
            .fetch_add(bytes as u64, Ordering::Relaxed);
    }

    /// Accounts for `seen` of `source` and writes a gap record when messages were lost.
    fn sequence(
        &mut self,
        source: &str,
        seen: Seen,
        seq: u64,
        log_ns: u64,
    ) -> Result<(), RecorderError> {
        let lost = match seen {
            Seen::InOrder => return Ok(()),
            Seen::Restart => {
                self.summary
                    .sources
                    .entry(source.to_owned())
                    .or_default()
                    .restarts += 1;
                tracing::info!("recorder: the {source} publisher started over at seq {seq}");
                0
            }
            Seen::Gap(n) => n,
        };
        if lost > 0 {
            let s = self.summary.sources.entry(source.to_owned()).or_default();
            s.dropped += lost;
            s.gaps += 1;
            self.summary.dropped += lost;
            self.counters.dropped.fetch_add(lost, Ordering::Relaxed);
            let p = self.pending.entry(source.to_owned()).or_default();
            if p.lost == 0 {
                p.from_ns = log_ns;
            }
            p.lost += lost;
            p.to_ns = log_ns;
        }
        let ch = self.gap_channel;
        let value = serde_json::json!({
            "source": source,
            "lost": lost,
            "restart": seen == Seen::Restart,
            "seq": seq,
            "log_time_ns": log_ns,
        });
        self.with_writer(|w, me| {
            me.buf.clear();
            serde_json::to_writer(&mut me.buf, &value)
                .map_err(|e| CaptureError::Read(io::Error::other(e)))?;
            w.write(ch, log_ns, log_ns, &me.buf)
        })
    }

    fn raw_channel(
        &mut self,
        w: &mut CaptureWriter<Fuse<W>>,
        dev: u32,
    ) -> Result<ChannelId, CaptureError> {
        if let Some(c) = self.raw_channels.get(&dev) {
            return Ok(*c);
        }
        let meta = |pairs: &[(&str, String)]| -> BTreeMap<String, String> {
            pairs
                .iter()
                .map(|(k, v)| ((*k).to_owned(), v.clone()))
                .collect()
        };
        let c = match dev {
            device::LN200 => w.add_raw_channel(
                capture::TOPIC_LN200,
                match self.devices.ln200.link {
                    LinkMode::Hdlc => capture::ENC_LN200_HDLC,
                    LinkMode::Frames => capture::ENC_LN200_FRAME,
                },
                &meta(&[
                    ("device", "Northrop Grumman LN-200".into()),
                    ("rate_hz", self.devices.ln200.rate_hz.to_string()),
                ]),
            )?,
            device::GPS => w.add_raw_channel(capture::TOPIC_NMEA, capture::ENC_NMEA, &meta(&[]))?,
            device::DMI => w.add_raw_channel(
                capture::TOPIC_DMI,
                capture::ENC_CANDUMP,
                &meta(&[("can_id", format!("{:#x}", crate::drivers::dmi::DMI_CAN_ID))]),
            )?,
            device::EVENTS => w.add_raw_channel(
                capture::TOPIC_EVENTS,
                capture::ENC_CANDUMP,
                &meta(&[(
                    "can_id",
                    format!("{:#x}", crate::drivers::events::EVENT_CAN_ID),
                )]),
            )?,
            device::CAMERA => w.add_raw_image_channel(capture::TOPIC_CAMERA, &meta(&[]))?,
            n => {
                tracing::warn!(
                    "recorder: raw bytes from unknown device id {n}, kept on /device{n}/raw"
                );
                w.add_raw_channel(
                    &format!("/device{n}/raw"),
                    "application/octet-stream",
                    &meta(&[]),
                )?
            }
        };
        self.raw_channels.insert(dev, c);
        Ok(c)
    }

    /// One raw chunk as a driver read it.
    fn raw(&mut self, h: &SliceHeader, data: &[u8]) -> Result<(), RecorderError> {
        let source = source_name(h.device);
        let log_ns = h.arrival_ns.max(0) as u64;
        let seen = self.seq_raw.entry(h.device).or_default().see(h.seq);
        self.sequence(&source, seen, h.seq, log_ns)?;
        let dev = h.device;
        self.with_writer(|w, me| {
            let ch = me.raw_channel(w, dev)?;
            let publish = if dev == device::CAMERA && h.stamp_ns > 0 {
                h.stamp_ns as u64
            } else {
                log_ns
            };
            w.write(ch, log_ns, publish, data)?;
            if dev == device::GPS {
                me.gps_fixes(w, log_ns, data)?;
            }
            Ok(())
        })?;
        self.count(&source, data.len(), log_ns);
        Ok(())
    }

    /// `/gps/fix`: the fixes decoded from these NMEA bytes, for viewing (as the
    /// simulator writes them).
    fn gps_fixes(
        &mut self,
        w: &mut CaptureWriter<Fuse<W>>,
        log_ns: u64,
        data: &[u8],
    ) -> Result<(), CaptureError> {
        let mut epochs = Vec::new();
        self.nmea.push(log_ns as i64, data, |e| epochs.push(e));
        let leap = self.devices.gps.leap_seconds;
        for e in epochs {
            let Some(f) = e.to_gnss_fix(&FixPolicy::default()) else {
                continue;
            };
            let ch = match self.fix_channel {
                Some(c) => c,
                None => {
                    let c = w.add_location_fix_channel(capture::TOPIC_GPS_FIX, &BTreeMap::new())?;
                    self.fix_channel = Some(c);
                    c
                }
            };
            let week = e.gps.map_or(0, |g| g.week);
            let t_ns = crate::gpstime::GpsTime { week, sow: f.t }
                .to_unix_ns(leap)
                .max(0) as u64;
            let msg = foxglove::LocationFix::new(&f.pos, Some(f.sigma_ned), t_ns, "gps_antenna");
            w.write(ch, log_ns, t_ns, &msg.encode_to_vec())?;
        }
        Ok(())
    }

    /// One solution epoch.
    fn nav(&mut self, m: &NavMsg) -> Result<(), RecorderError> {
        let log_ns = m.imu_arrival_ns.max(0) as u64;
        let seen = self.seq_nav.see(m.seq);
        self.sequence("nav", seen, m.seq, log_ns)?;
        let k = self.nav_seen;
        self.nav_seen += 1;
        if self.nav_every == 0 || !k.is_multiple_of(u64::from(self.nav_every)) {
            return Ok(());
        }
        let rec = SolutionRecord {
            week: m.week,
            nav: m.nav_state(),
            sigma: Some(SolutionSigma {
                pos_ned_m: Vector3::from(m.sigma_pos_ned),
                vel_ned_mps: Vector3::from(m.sigma_vel_ned),
                att_rpy_rad: Vector3::from(m.sigma_att),
            }),
        };
        let mut ch = self.nav_channels.take();
        let r = self.with_writer(|w, _| match ch.as_mut() {
            Some(c) => c.write(w, &rec, Some(log_ns)),
            None => Ok(()),
        });
        self.nav_channels = ch;
        r?;
        self.count("nav", std::mem::size_of::<NavMsg>(), log_ns);
        Ok(())
    }

    /// Closes the open chunk, syncs the file, and logs the losses since the last time.
    fn flush(&mut self) -> Result<(), RecorderError> {
        for (source, p) in std::mem::take(&mut self.pending) {
            let total = self.summary.sources.get(&source).map_or(0, |s| s.dropped);
            tracing::warn!(
                "recorder fell behind: {} {source} messages lost on the bus between {} and {} ({total} since start)",
                p.lost,
                utc(p.from_ns),
                utc(p.to_ns)
            );
        }
        if !self.written_since_flush {
            return Ok(());
        }
        self.with_writer(|w, _| w.flush())?;
        self.written_since_flush = false;
        Ok(())
    }

    /// Writes the totals (`georef.recorder`) and the summary section.
    fn finish(mut self) -> Result<RecorderSummary, RecorderError> {
        self.flush()?;
        self.summary.elapsed_s = self.started.elapsed().as_secs_f64();
        let s = &self.summary;
        let mut meta = BTreeMap::from([
            ("messages".to_owned(), s.messages.to_string()),
            ("bytes".to_owned(), s.bytes.to_string()),
            ("dropped".to_owned(), s.dropped.to_string()),
        ]);
        for (name, st) in &s.sources {
            meta.insert(
                format!("{name}.messages_dropped_gaps_restarts"),
                format!("{} {} {} {}", st.messages, st.dropped, st.gaps, st.restarts),
            );
        }
        self.with_writer(|w, _| w.write_metadata(capture::META_RECORDER, meta))?;
        let Some(w) = self.w.take() else {
            return Err(self.stopped());
        };
        let result = w
            .finish()
            .and_then(|mut inner| inner.flush().map_err(CaptureError::Read));
        if let Err(e) = result {
            return Err(self.fail(e));
        }
        self.counters.recording.store(false, Ordering::Release);
        tracing::info!(
            "recording {} finished: {} messages, {} bytes, {} lost on the bus",
            self.target,
            self.summary.messages,
            self.summary.bytes,
            self.summary.dropped
        );
        Ok(self.summary)
    }
}

#[cfg(test)]
mod tests;
