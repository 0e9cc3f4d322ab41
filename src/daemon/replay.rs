//! `georef replay FILE.mcap`: the capture's device bytes through the daemon's own
//! pipelines, bus and fusion loop, in log-time order, at real time (`--speed 1`) or
//! as fast as possible. Delivery is lossless, and the loop applies measurements in
//! arrival order (the capture's log times), so two replays give the same bytes.
//!
//! Aiding as the daemon runs it: DMI from the capture's CAN frames, and, when vision
//! aiding is configured and the capture has frames, the VO worker on its camera
//! frames. The worker runs in lockstep with this producer (each frame is finished
//! before later input is released, see [`super::vo_worker`]), so the replay stays
//! deterministic however long the VO takes.

use super::fusion::FusionConfig;
use super::fusion_loop::{self, LoopShared, LoopSummary};
use super::pipeline::{
    DmiPipeline, EventPipeline, FramePipeline, GpsPipeline, ImuPipeline, PipelineBus,
};
use crate::bus::{self, Bus, BusError, Delivery, NavMsg, Topic};
use crate::capture::devices::DeviceConfig;
use crate::capture::truth::TruthNav;
use crate::capture::{self, CaptureItem, ReadEnd};
use crate::config::Config;
use crate::ins::NavState;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How to replay.
#[derive(Debug, Clone, Default)]
pub struct BusReplayOptions {
    /// Real-time factor (1 = as recorded); `None`: as fast as possible.
    pub speed: Option<f64>,
    /// Bus prefix (default: a unique one, so a replay never mixes with a daemon).
    pub prefix: Option<String>,
    pub fusion: FusionConfig,
    /// Publish camera pixels on `georef/frame` (costs a copy per frame); they are
    /// published anyway when the VO worker runs.
    pub frames: bool,
    /// Replay IMU and GNSS only (no DMI, no vision), as before aiding came to the
    /// daemon path.
    pub no_aiding: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum BusReplayError {
    #[error(transparent)]
    Capture(#[from] crate::capture::CaptureError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("the fusion loop thread failed")]
    Thread,
}

/// Where the navigation configuration came from.
pub use crate::app::capture_replay::ConfigSource;

/// A replayed capture.
#[derive(Debug)]
pub struct BusRun {
    pub devices: DeviceConfig,
    pub config: Config,
    pub config_source: ConfigSource,
    pub summary: LoopSummary,
    /// Messages read from the capture.
    pub messages: u64,
    /// Log-time span of the capture [s].
    pub span_s: f64,
    pub ln200: crate::drivers::ln200::stream::Ln200Stats,
    pub nmea: crate::drivers::nmea::NmeaStats,
    pub fixes_refused: u64,
    pub truth: Vec<NavState>,
    pub simulator: BTreeMap<String, String>,
    pub end: ReadEnd,
    /// Solutions the sink received.
    pub solutions: u64,
    pub latency_counts: Vec<u64>,
    /// Aiding the loop ran with, and the VO worker's counters when it ran.
    pub aiding: super::fusion_loop::LoopAiding,
    pub vo: Option<Arc<super::vo_worker::VoShared>>,
    /// Bytes of the fusion core's buffered states and the history they span [s].
    pub fusion_buffer_bytes: usize,
    pub history_s: f64,
}

/// Where a nav subscriber hands its solutions (any `FnMut(&NavMsg)` is one; a struct
/// is one when the caller wants its state back).
pub trait NavSink {
    fn nav(&mut self, m: &NavMsg);
}

impl<F: FnMut(&NavMsg)> NavSink for F {
    fn nav(&mut self, m: &NavMsg) {
        self(m)
    }
}

/// Replays `path`; `sink` gets every solution, in order, on the calling thread's
/// behalf (from the nav subscriber thread).
pub fn replay<S>(
    path: &Path,
    config: Option<Config>,
    opts: &BusReplayOptions,
    sink: S,
) -> Result<(BusRun, S), BusReplayError>
where
    S: NavSink + Send + 'static,
{
    let mut reader = capture::open(path)?;
    // Metadata comes first in our captures; read up to the first message.
    let mut devices = DeviceConfig::default();
    let mut config_toml = None;
    let mut simulator = BTreeMap::new();
    let mut first = None;
    let mut devices_from_capture = false;
    while let Some(item) = reader.next_item()? {
        match item {
            CaptureItem::Metadata { name, entries } => match name.as_str() {
                capture::META_DEVICES => {
                    if let Some(t) = entries.get("toml") {
                        match DeviceConfig::from_toml(t) {
                            Ok(d) => {
                                devices = d;
                                devices_from_capture = true;
                            }
                            Err(e) => tracing::warn!("{}: {e}; using defaults", path.display()),
                        }
                    }
                }
                capture::META_CONFIG => config_toml = entries.get("toml").cloned(),
                capture::META_SIMULATOR => simulator = entries,
                _ => {}
            },
            CaptureItem::Message(m) => {
                first = Some(m);
                break;
            }
        }
    }
    let (mut config, config_source) = match (config, &config_toml) {
        (Some(c), _) => (c, ConfigSource::CommandLine),
        (None, Some(t)) => (Config::from_toml(t)?, ConfigSource::Capture),
        (None, None) => (Config::default(), ConfigSource::Default),
    };
    config.imu.rate_hz = devices.ln200.rate_hz;
    tracing::info!(source = ?config_source, "navigation configuration in force");
    config.log();
    let mut params = config.params()?;
    let plan = if opts.no_aiding {
        params.dmi = None;
        params.vision = None;
        super::vo_worker::AidingPlan {
            aiding: Default::default(),
            vo: None,
        }
    } else {
        let mount = if devices_from_capture {
            let m = devices.camera.mount();
            super::vo_worker::CameraMountSource::Devices(
                crate::filter::measurements::CameraExtrinsics {
                    c_bc: m.c_bc,
                    lever_b: m.lever_b,
                    // Not used: the time offset is `vision_aiding.time_offset_s`.
                    time_offset: 0.0,
                },
            )
        } else {
            super::vo_worker::CameraMountSource::None
        };
        super::vo_worker::plan(
            &mut params,
            &config,
            &devices,
            devices_from_capture,
            mount,
            // A channel is announced only before its first message, which may come
            // late: the worker runs whenever vision aiding is configured (idle
            // without frames).
            true,
            Delivery::Lossless,
        )
    };
    let mut fusion_cfg = opts.fusion;
    fusion_cfg.leap_seconds = devices.gps.leap_seconds;
    let fusion_buffer_bytes = super::fusion::Fusion::new(params.clone(), fusion_cfg).buffer_bytes();

    let prefix = opts
        .prefix
        .clone()
        .unwrap_or_else(|| bus::unique_prefix("georef-replay"));
    let shared = Arc::new(LoopShared::default());
    let consumer = NavConsumer::spawn(&prefix, sink)?;
    let fusion = fusion_loop::spawn(
        &prefix,
        params,
        fusion_cfg,
        plan.aiding,
        Delivery::Lossless,
        shared.clone(),
    )?;
    let vo_shared = plan
        .vo
        .as_ref()
        .map(|_| Arc::new(super::vo_worker::VoShared::default()));
    let vo = match (plan.vo, &vo_shared) {
        (Some(cfg), Some(sh)) => Some(super::vo_worker::spawn(&prefix, cfg, sh.clone())?),
        _ => None,
    };

    let bus = Bus::new(&prefix)?;
    let pb = PipelineBus {
        bus: &bus,
        delivery: Delivery::Lossless,
        raw: false,
        wake_each: false,
    };
    let mut imu = ImuPipeline::new(&pb, &devices)?;
    let mut gps = GpsPipeline::new(&pb, &devices)?;
    let mut dmi = DmiPipeline::new(&pb, &devices)?;
    let mut events = EventPipeline::new(&pb, &devices)?;
    let mut frames = if opts.frames || vo.is_some() {
        Some(FramePipeline::new(&pb)?)
    } else {
        None
    };
    let wake = bus.notifier(Topic::Wake)?;
    // Every subscriber connected before the first byte (lossless from the start).
    let connected = shared.connect.request(
        || {
            let _ = wake.notify();
        },
        Duration::from_secs(10),
    ) && consumer.connect.request(|| {}, Duration::from_secs(10));
    if !connected {
        return Err(BusReplayError::Bus(BusError {
            what: "connect",
            service: prefix,
            detail: "subscribers did not connect within 10 s".into(),
        }));
    }

    let mut truth = Vec::new();
    let mut messages = 0u64;
    let start = Instant::now();
    let mut first_log = None;
    let mut last_log = 0u64;
    let mut next = first;
    loop {
        let m = match next.take() {
            Some(m) => m,
            None => match reader.next_item()? {
                Some(CaptureItem::Message(m)) => m,
                Some(CaptureItem::Metadata { .. }) => continue,
                None => break,
            },
        };
        messages += 1;
        let t0 = *first_log.get_or_insert(m.log_time);
        last_log = m.log_time;
        if let Some(speed) = opts.speed {
            let due =
                Duration::from_secs_f64((m.log_time.saturating_sub(t0)) as f64 * 1e-9 / speed);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                let _ = wake.notify();
                std::thread::sleep(wait);
            }
        }
        let log = m.log_time as i64;
        // The read instant on this host, for the loop's latency figures.
        let mono = bus::mono_ns();
        match m.channel.topic.as_str() {
            capture::TOPIC_LN200 => imu.push(&m.data, log, mono),
            capture::TOPIC_NMEA => gps.push(&m.data, log, mono),
            capture::TOPIC_DMI => dmi.push(&m.data, log, mono),
            capture::TOPIC_EVENTS => events.push(&m.data, log, mono),
            capture::TOPIC_CAMERA => {
                if let Some(f) = frames.as_mut() {
                    f.push_encoded(&m.data, log, mono);
                    // Lockstep: the frame's relative pose (if one is due) is on the
                    // bus before any later input.
                    if let Some(sh) = &vo_shared {
                        sh.wait_frames(f.counters.frames.load(Ordering::Relaxed));
                    }
                }
            }
            capture::TOPIC_TRUTH_NAV => {
                if let Ok(t) = serde_json::from_slice::<TruthNav>(&m.data) {
                    truth.push(t.to_state());
                }
            }
            _ => {}
        }
    }
    gps.flush(last_log as i64, bus::mono_ns());
    if let (Some(h), Some(sh)) = (vo, &vo_shared) {
        sh.input_done.store(true, Ordering::Release);
        match h.join() {
            Ok(r) => r?,
            Err(_) => return Err(BusReplayError::Thread),
        }
    }
    shared.input_done.store(true, Ordering::Release);
    let _ = wake.notify();
    let summary = fusion
        .join()
        .map_err(|_| BusReplayError::Thread)?
        .map_err(BusReplayError::Bus)?;
    let (solutions, sink) = consumer.finish()?;
    let run = BusRun {
        devices,
        config,
        config_source,
        summary,
        messages,
        span_s: last_log.saturating_sub(first_log.unwrap_or(last_log)) as f64 * 1e-9,
        ln200: imu.decoder().stats,
        nmea: gps.decoder().stats,
        fixes_refused: gps.refused,
        truth,
        simulator,
        end: reader.end.clone(),
        solutions,
        latency_counts: shared.latency_counts(),
        aiding: plan.aiding,
        vo: vo_shared,
        fusion_buffer_bytes,
        history_s: fusion_cfg.history_s,
    };
    Ok((run, sink))
}

/// A `georef/nav` subscriber on its own thread, handing every solution to a sink.
#[derive(Debug)]
pub struct NavConsumer<S> {
    done: Arc<AtomicBool>,
    pub connect: Arc<bus::Handshake>,
    handle: JoinHandle<Result<(u64, S), BusError>>,
}

impl<S: NavSink + Send + 'static> NavConsumer<S> {
    /// Returns once subscribed.
    pub fn spawn(prefix: &str, mut sink: S) -> Result<Self, BusError> {
        let b = Bus::new(prefix)?;
        let sub = b.subscriber::<NavMsg>(Topic::Nav)?;
        let listener = b.listener(Topic::NavWake)?;
        let done = Arc::new(AtomicBool::new(false));
        let d = done.clone();
        let connect = Arc::new(bus::Handshake::default());
        let c = connect.clone();
        let handle = std::thread::Builder::new()
            .name("nav-out".into())
            .spawn(move || {
                let _bus = b;
                let mut n = 0u64;
                loop {
                    let finished = d.load(Ordering::Acquire);
                    let serving = c.begin();
                    while let Some(s) = sub.receive().map_err(|e| BusError {
                        what: "receive",
                        service: "nav".into(),
                        detail: format!("{e:?}"),
                    })? {
                        sink.nav(s.payload());
                        n += 1;
                    }
                    c.end(serving);
                    if finished {
                        return Ok((n, sink));
                    }
                    bus::wait(&listener, Duration::from_millis(2));
                }
            })
            .map_err(|e| BusError {
                what: "thread",
                service: "nav-out".into(),
                detail: e.to_string(),
            })?;
        Ok(Self {
            done,
            connect,
            handle,
        })
    }

    /// Drains what is queued and returns the count and the sink.
    pub fn finish(self) -> Result<(u64, S), BusError> {
        self.done.store(true, Ordering::Release);
        self.handle.join().map_err(|_| BusError {
            what: "thread",
            service: "nav-out".into(),
            detail: "panicked".into(),
        })?
    }
}

impl BusRun {
    /// The replay summary printed by `georef replay`.
    pub fn describe(
        &self,
        file: &Path,
        out: &Path,
        wall_s: f64,
        accuracy: Option<&crate::app::capture_replay::Accuracy>,
    ) -> String {
        use std::fmt::Write;
        let mut t = String::new();
        let f = &self.summary.fusion;
        let s = &self.summary.nav;
        let _ = writeln!(
            t,
            "Replayed {} through the bus and the fusion loop: {} messages, {} IMU samples, {} GNSS fixes ({} NMEA epochs refused), {} solutions in {:.2} s ({:.0}× real time) → {}",
            file.display(),
            self.messages,
            f.imu_messages,
            f.gnss_received,
            self.fixes_refused,
            self.solutions,
            wall_s,
            self.span_s / wall_s.max(1e-9),
            out.display()
        );
        let _ = writeln!(
            t,
            "  late fixes applied at their epoch {} (decimated, no rollback {}; dropped {}), IMU epochs missing {} refused {} · GNSS used {} rejected {} skipped (rate) {} · NHC {} · ZUPT {} · covariance faults {}",
            f.late_applied,
            f.late_decimated,
            f.late_dropped,
            f.imu_missed,
            f.imu_refused,
            s.gnss_used,
            s.gnss_rejected,
            s.gnss_decimated,
            s.nhc_updates,
            s.zupt_updates,
            s.covariance_faults
        );
        let _ = writeln!(
            t,
            "  LN-200: {} frames, {} FCS errors, {} lost · NMEA: {} sentences, {} checksum errors",
            self.ln200.samples,
            self.ln200.link.fcs_errors,
            self.ln200.lost_frames,
            self.nmea.sentences_ok,
            self.nmea.checksum_errors
        );
        if self.aiding.dmi {
            let _ = writeln!(
                t,
                "  DMI readings {} · increments used {} rejected {} skipped {} ({} before alignment) · late applied by rollback (DMI and vision) {} dropped {}",
                f.dmi_received,
                s.dmi_used,
                s.dmi_rejected,
                s.dmi_skipped,
                s.dmi_before_alignment,
                f.aiding_late_applied,
                f.aiding_late_dropped
            );
        }
        if self.aiding.vision {
            let _ = writeln!(
                t,
                "  relative poses received {} (unusable status {}) · used {} (rotation only {}) rejected {} skipped {}",
                f.relposes_received,
                f.relposes_unusable,
                s.vision_used,
                s.vision_rotation_only,
                s.vision_rejected,
                s.vision_skipped
            );
        }
        if let Some(vo) = &self.vo {
            let _ = writeln!(t, "  {}", vo.describe());
        }
        t.push_str(&crate::app::capture_tools::describe_consistency(s));
        if let Some(e) = &self.summary.installation {
            t.push_str(&crate::app::capture_tools::describe_installation(e));
        }
        let c = &self.latency_counts;
        let q = |x| super::fusion_loop::latency_quantile_us(c, x);
        let _ = writeln!(
            t,
            "  fusion loop latency (IMU read → solution published) p50 {:.0} µs p99 {:.0} µs p99.9 {:.0} µs max {:.0} µs · buffered states {:.1} MB ({:.0} s of history), IMU intervals re-integrated {}",
            q(0.5),
            q(0.99),
            q(0.999),
            q(1.0),
            self.fusion_buffer_bytes as f64 / 1e6,
            self.history_s,
            f.reintegrated
        );
        if !matches!(self.end, ReadEnd::Complete) {
            let _ = writeln!(t, "  capture end: {:?}", self.end);
        }
        if let Some(a) = accuracy {
            t.push_str(&crate::app::capture_tools::describe_accuracy(a));
        }
        t
    }
}
