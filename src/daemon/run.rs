//! `georef run`: wires the drivers, the bus, the fusion loop, the outputs, the recorder,
//! health and systemd together, and shuts them down in order on SIGTERM/SIGINT.

use super::camera::CameraCounters;
use super::can::CanCounters;
use super::config::{CameraPort, CanPort, DaemonConfig};
use super::fusion::FusionConfig;
use super::fusion_loop::{self, LoopShared};
use super::pipeline::{
    CanPipeline, DeviceCounters, FramePipeline, GpsPipeline, ImuPipeline, PipelineBus,
};
use super::replay::NavConsumer;
use super::serial::{LinkCounters, SerialConfig, run_serial};
use super::systemd;
use crate::bus::{
    self, Bus, Delivery, DeviceHealth, HealthMsg, MAX_DEVICES, NavMsg, Topic, link_state,
};
use crate::config::Config;
use crate::output::{SolutionRecord, SolutionSigma};
use anyhow::{Context, Result};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::time::Duration;
use tokio::sync::{broadcast, watch};

/// Command-line overrides of `georef run`.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    pub config: Option<PathBuf>,
    /// Installation sections in force over the configuration.
    pub installation: Option<PathBuf>,
    pub imu_port: Option<PathBuf>,
    pub gps_port: Option<PathBuf>,
    pub imu_baud: Option<u32>,
    pub gps_baud: Option<u32>,
    pub gpsd_listen: Option<SocketAddr>,
    pub bus_prefix: Option<String>,
    /// Record to this file (overrides `recorder`).
    pub record: Option<PathBuf>,
    pub solution_log: Option<PathBuf>,
    pub health_period_s: Option<f64>,
    /// Added to every receive stamp [ns]: for a host whose clock is not disciplined
    /// to GPS time, or a bench feeding recorded device streams at their recorded
    /// times (the IMU is time-tagged from these stamps, GNSS by its own clock).
    pub time_offset_ns: i64,
}

/// Loads the configuration and applies the overrides.
pub fn configure(o: &RunOptions) -> Result<(Config, DaemonConfig)> {
    let (nav, mut d) = match &o.config {
        Some(p) => DaemonConfig::load(p)?,
        None => (Config::default(), DaemonConfig::default()),
    };
    let nav = match &o.installation {
        Some(p) => nav.with_file(p)?,
        None => nav,
    };
    let port = |path: &PathBuf, baud: u32, old: &Option<SerialConfig>| SerialConfig {
        path: path.clone(),
        baud,
        ..old.clone().unwrap_or(SerialConfig {
            path: path.clone(),
            baud,
            retry_s: 2.0,
            silence_s: 3.0,
        })
    };
    if let Some(p) = &o.imu_port {
        let baud = o
            .imu_baud
            .or(d.ports.imu.as_ref().map(|c| c.baud))
            .unwrap_or(1_000_000);
        d.ports.imu = Some(port(p, baud, &d.ports.imu));
    }
    if let Some(p) = &o.gps_port {
        let baud = o
            .gps_baud
            .or(d.ports.gps.as_ref().map(|c| c.baud))
            .unwrap_or(115_200);
        d.ports.gps = Some(port(p, baud, &d.ports.gps));
    }
    if let Some(a) = o.gpsd_listen {
        d.gpsd.listen = a;
        d.outputs.gpsd = true;
    }
    if let Some(p) = &o.bus_prefix {
        d.bus.prefix = p.clone();
    }
    if let Some(p) = &o.solution_log {
        d.solution_log.path = Some(p.clone());
    }
    if let Some(s) = o.health_period_s {
        d.health.period_s = s;
    }
    if o.record.is_some() {
        d.recorder.enabled = true;
    }
    d.validate()?;
    Ok((nav, d))
}

/// Runs the daemon until SIGTERM or SIGINT.
pub fn run(o: RunOptions) -> Result<()> {
    let (mut nav_cfg, d) = configure(&o)?;
    nav_cfg.imu.rate_hz = d.devices.ln200.rate_hz;
    nav_cfg.log();
    d.log();
    let params = nav_cfg.params()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .thread_name("georef-io")
        .build()
        .context("tokio runtime")?;
    rt.block_on(run_async(nav_cfg, d, params, o.record, o.time_offset_ns))
}

struct Device {
    name: &'static str,
    /// The port or source, for warnings.
    port: String,
    link: Arc<LinkCounters>,
    decode: Arc<DeviceCounters>,
    last_frames: u64,
}

async fn run_async(
    nav_cfg: Config,
    d: DaemonConfig,
    params: crate::config::FilterParams,
    record: Option<PathBuf>,
    offset: i64,
) -> Result<()> {
    if offset != 0 {
        tracing::warn!(
            "receive stamps shifted by {:.3} s (--time-offset-ns)",
            offset as f64 * 1e-9
        );
    }
    let prefix = d.bus.prefix.clone();
    let (shutdown_tx, shutdown) = watch::channel(false);
    let shared = Arc::new(LoopShared::default());

    // Outputs first, so the first solutions reach them.
    let (nav_tx, _) = broadcast::channel::<NavMsg>(1024);
    let mut log = d.solution_log.open().context("solution log")?;
    if let Some(p) = &d.solution_log.path {
        tracing::info!(
            "solution log: {} ({:?})",
            p.display(),
            d.solution_log.format
        );
    }
    let tx = nav_tx.clone();
    let log_failed = Arc::new(AtomicBool::new(false));
    let lf = log_failed.clone();
    let consumer = NavConsumer::spawn(&prefix, move |m: &NavMsg| {
        let _ = tx.send(*m);
        if let Some(w) = log.as_mut()
            && !lf.load(Relaxed)
            && let Err(e) = w.write(&record_of(m))
        {
            lf.store(true, Relaxed);
            tracing::error!("solution log: {e}; logging stopped (navigation continues)");
        }
    })?;
    // Aiding: DMI when the CAN bus is fitted, vision when the camera is; the
    // camera mount from camera_imu.toml, else `vision_aiding.mount_rpy_deg`, else
    // a `[devices.camera]` record.
    let mut params = params;
    let mount = camera_mount(&d, &nav_cfg)?;
    let mut plan = super::vo_worker::plan(
        &mut params,
        &nav_cfg,
        &d.devices,
        false,
        mount,
        d.ports.camera.is_some(),
        Delivery::Live,
    );
    if d.ports.can.is_none() && plan.aiding.dmi {
        tracing::info!("DMI aiding off: no CAN port ([ports.can])");
        plan.aiding.dmi = false;
    }
    let fusion_cfg = FusionConfig {
        history_s: d.aiding.history_s,
        leap_seconds: d.devices.gps.leap_seconds,
        ..FusionConfig::default()
    };
    let core = super::fusion::Fusion::new(params.clone(), fusion_cfg);
    tracing::info!(
        "fusion core: {} snapshots over {:.1} s of history, {:.1} MB of buffered states",
        core.history().0,
        core.history().1,
        core.buffer_bytes() as f64 / 1e6
    );
    drop(core);
    let fusion = fusion_loop::spawn(
        &prefix,
        params,
        fusion_cfg,
        plan.aiding,
        Delivery::Live,
        shared.clone(),
    )?;
    let vo_shared = Arc::new(super::vo_worker::VoShared::default());
    let vo = match plan.vo {
        Some(cfg) => Some(super::vo_worker::spawn(&prefix, cfg, vo_shared.clone())?),
        None => None,
    };

    let mut tasks = Vec::new();
    if d.outputs.gpsd {
        let listener = tokio::net::TcpListener::bind(d.gpsd.listen)
            .await
            .with_context(|| format!("gpsd: cannot listen on {}", d.gpsd.listen))?;
        tracing::info!(
            "gpsd JSON on {}",
            listener.local_addr().unwrap_or(d.gpsd.listen)
        );
        warn_if_exposed("gpsd.listen", d.gpsd.listen);
        let (rx, cfg, sd) = (nav_tx.subscribe(), d.gpsd.clone(), shutdown.clone());
        tasks.push(tokio::spawn(async move {
            if let Err(e) = crate::output::gpsd::serve(listener, rx, cfg, sd).await {
                tracing::error!("gpsd server: {e}");
            }
        }));
    }
    if let Some(addr) = d.nmea_out.tcp_listen {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .with_context(|| format!("nmea_out: cannot listen on {addr}"))?;
        tracing::info!("NMEA out on tcp {addr}");
        warn_if_exposed("nmea_out.tcp_listen", addr);
        let (rx, cfg, sd) = (nav_tx.subscribe(), d.nmea_out.clone(), shutdown.clone());
        tasks.push(tokio::spawn(async move {
            if let Err(e) = crate::output::nmea_out::serve_tcp(listener, rx, cfg, sd).await {
                tracing::error!("NMEA TCP output: {e}");
            }
        }));
    }
    if let Some(serial) = d.nmea_out.serial.clone() {
        let (rx, cfg, sd) = (nav_tx.subscribe(), d.nmea_out.clone(), shutdown.clone());
        tasks.push(tokio::spawn(async move {
            if let Err(e) = crate::output::nmea_out::run_serial(serial, rx, cfg, sd).await {
                tracing::error!("NMEA serial output: {e}");
            }
        }));
    }

    // Recorder: its own subscriber thread.
    let recorder_stop = Arc::new(AtomicBool::new(false));
    let recorder_counters = Arc::new(super::recorder::RecorderCounters::default());
    let recorder = if d.recorder.enabled {
        let path = record.unwrap_or_else(|| {
            d.recorder.dir.join(format!(
                "georef-{}.mcap",
                chrono::DateTime::from_timestamp_nanos(bus::unix_now_ns()).format("%Y%m%dT%H%M%SZ")
            ))
        });
        tracing::info!("recording to {}", path.display());
        match super::recorder::spawn_recorder(
            &prefix,
            &path,
            d.devices.to_toml(),
            toml::to_string(&nav_cfg).ok(),
            &super::recorder::RecorderOptions::default(),
            recorder_counters.clone(),
            recorder_stop.clone(),
        ) {
            Ok(h) => Some(h),
            // A full or missing disk must not keep the van from navigating: the
            // health line warns for as long as the recording is off.
            Err(e) => {
                recorder_counters.errors.fetch_max(1, Relaxed);
                tracing::error!("recorder: {e}; not recording, navigation continues");
                None
            }
        }
    } else {
        None
    };

    // Drivers.
    let bus = Bus::new(&prefix)?;
    let pb = PipelineBus {
        bus: &bus,
        delivery: Delivery::Live,
        // Always, not only when this process records: `georef record` in another
        // process needs the device bytes too. Without a subscriber a publish is one
        // copy into shared memory (~150 KB/s of serial bytes; camera frames are
        // copied to georef/frame anyway).
        raw: true,
        wake_each: true,
    };
    let mut devices = Vec::new();
    if let Some(port) = d.ports.imu.clone() {
        let mut pipe = ImuPipeline::new(&pb, &d.devices)?;
        let decode = pipe.counters.clone();
        let push = move |b: &[u8], a: i64, m: u64| pipe.push(b, a + offset, m);
        let (device, task) = spawn_serial("ln200", port, decode, push, shutdown.clone());
        devices.push(device);
        tasks.push(task);
    } else {
        tracing::warn!(
            "no IMU port configured ([ports.imu] or --imu-port): nothing to navigate with"
        );
    }
    if let Some(port) = d.ports.gps.clone() {
        let mut pipe = GpsPipeline::new(&pb, &d.devices)?;
        let decode = pipe.counters.clone();
        let push = move |b: &[u8], a: i64, m: u64| pipe.push(b, a + offset, m);
        let (device, task) = spawn_serial("gps", port, decode, push, shutdown.clone());
        devices.push(device);
        tasks.push(task);
    }
    if let Some(port) = d.ports.can.clone() {
        let pipe = CanPipeline::new(&pb, &d.devices)?;
        let counters = Arc::new(CanCounters::default());
        for (name, decode) in [
            ("dmi", pipe.dmi.counters.clone()),
            ("events", pipe.events.counters.clone()),
        ] {
            devices.push(Device {
                name,
                port: port.describe(),
                link: counters.link.clone(),
                decode,
                last_frames: 0,
            });
        }
        tasks.push(spawn_can(port, pipe, counters, offset, shutdown.clone())?);
    }
    let camera = match d.ports.camera.clone() {
        Some(port) => {
            let pipe = FramePipeline::new(&pb)?;
            let counters = Arc::new(CameraCounters::default());
            devices.push(Device {
                name: "camera",
                port: port.describe(),
                link: counters.link.clone(),
                decode: pipe.counters.clone(),
                last_frames: 0,
            });
            Some(spawn_camera(
                port,
                &d.devices.camera,
                pipe,
                counters,
                offset,
                shutdown.clone(),
            )?)
        }
        None => None,
    };

    // Health and watchdog.
    let health_pub = bus.publisher::<HealthMsg>(Topic::Health, Delivery::Live)?;
    let _ = systemd::notify_ready();
    let _ = systemd::notify_status("drivers up, waiting for the IMU");
    tasks.push(tokio::spawn(systemd::run_watchdog(
        shared.heartbeat.clone(),
        Duration::from_secs(2),
        shutdown.clone(),
    )));

    let period = Duration::from_secs_f64(d.health.period_s);
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    ticker.tick().await;
    let started = std::time::Instant::now();
    let mut last_latency = shared.latency_counts();
    let mut seq = 0u64;
    let mut last_mode = u32::MAX;
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("SIGTERM handler")?;
    loop {
        tokio::select! {
            _ = ticker.tick() => {}
            _ = tokio::signal::ctrl_c() => { tracing::info!("SIGINT: stopping"); break; }
            _ = sigterm.recv() => { tracing::info!("SIGTERM: stopping"); break; }
        }
        let lat = shared.latency_counts();
        let delta: Vec<u64> = lat.iter().zip(&last_latency).map(|(a, b)| a - b).collect();
        last_latency = lat;
        let h = health(
            &d,
            &shared,
            vo.is_some().then_some(&*vo_shared),
            &mut devices,
            &delta,
            period.as_secs_f64(),
            started.elapsed().as_secs_f64(),
            seq,
            &recorder_counters,
            d.recorder.enabled,
        );
        seq += 1;
        let _ = health_pub.send_copy(h);
        if h.mode != last_mode {
            let _ = systemd::notify_status(&format!("navigation: {}", bus::mode::name(h.mode)));
            last_mode = h.mode;
        }
    }

    let _ = systemd::notify_stopping();
    let _ = shutdown_tx.send(true);
    for t in tasks {
        let _ = tokio::time::timeout(Duration::from_secs(3), t).await;
    }
    if let Some(c) = camera {
        let _ = tokio::task::spawn_blocking(move || c.join()).await;
    }
    vo_shared.stop.store(true, Relaxed);
    if let Some(h) = vo {
        let _ = tokio::task::spawn_blocking(move || h.join()).await;
        tracing::info!("{}", vo_shared.describe());
    }
    shared.stop.store(true, Relaxed);
    let summary = tokio::task::spawn_blocking(move || fusion.join())
        .await
        .ok()
        .and_then(|j| j.ok())
        .and_then(|r| r.ok());
    if let Ok((n, _)) = consumer.finish() {
        tracing::info!("{n} solutions published to the outputs");
    }
    recorder_stop.store(true, Relaxed);
    if let Some(r) = recorder {
        match r.join() {
            Ok(Ok(s)) => tracing::info!("recorder: {} messages, {} dropped", s.messages, s.dropped),
            Ok(Err(e)) => tracing::error!("recorder: {e}"),
            Err(_) => tracing::error!("recorder thread panicked"),
        }
    }
    if let Some(s) = summary {
        tracing::info!(
            "fusion loop: {} IMU epochs, {} missing, {} late fixes applied, {} dropped; GNSS used {} rejected {}",
            s.fusion.imu_messages,
            s.fusion.imu_missed,
            s.fusion.late_applied,
            s.fusion.late_dropped,
            s.nav.gnss_used,
            s.nav.gnss_rejected
        );
    }
    Ok(())
}

/// The camera–IMU extrinsics of `georef run`: `[aiding] camera_imu`, else
/// `vision_aiding.mount_rpy_deg` (already in the parameters), else a
/// `[devices.camera]` record that differs from the defaults.
/// Outputs bind to loopback by default; one configured onto another interface is
/// reachable by anyone on that network (the outputs are read-only, but say so).
fn warn_if_exposed(setting: &str, addr: std::net::SocketAddr) {
    if !addr.ip().is_loopback() {
        tracing::warn!(
            "{setting} = {addr}: the output is reachable from the network, not only from this host"
        );
    }
}

fn camera_mount(d: &DaemonConfig, nav: &Config) -> Result<super::vo_worker::CameraMountSource> {
    use super::vo_worker::CameraMountSource;
    if let Some(p) = &d.aiding.camera_imu {
        let c = crate::datasets::read_camera_imu(p)
            .with_context(|| format!("aiding.camera_imu {}", p.display()))?;
        return Ok(CameraMountSource::Calibration(c.extrinsics()));
    }
    if nav.vision_aiding.mount_rpy_deg.is_some() {
        return Ok(CameraMountSource::None);
    }
    if d.devices.camera != crate::capture::devices::DeviceConfig::default().camera {
        let m = d.devices.camera.mount();
        return Ok(CameraMountSource::Devices(
            crate::filter::measurements::CameraExtrinsics {
                c_bc: m.c_bc,
                lever_b: m.lever_b,
                // Not used: the time offset is `vision_aiding.time_offset_s`.
                time_offset: 0.0,
            },
        ));
    }
    Ok(CameraMountSource::None)
}

/// Starts the serial driver task of one device, feeding `push`.
fn spawn_serial(
    name: &'static str,
    port: SerialConfig,
    decode: Arc<DeviceCounters>,
    push: impl FnMut(&[u8], i64, u64) + Send + 'static,
    shutdown: watch::Receiver<bool>,
) -> (Device, tokio::task::JoinHandle<()>) {
    let link = Arc::new(LinkCounters::default());
    let device = Device {
        name,
        port: port.path.display().to_string(),
        link: link.clone(),
        decode,
        last_frames: 0,
    };
    let task = tokio::spawn(async move {
        if let Err(e) = run_serial(port, name.into(), link, push, shutdown).await {
            tracing::error!("{name}: {e}");
        }
    });
    (device, task)
}

/// Starts the CAN driver task on the configured source, feeding `pipe`.
fn spawn_can(
    port: CanPort,
    mut pipe: CanPipeline,
    counters: Arc<CanCounters>,
    offset: i64,
    shutdown: watch::Receiver<bool>,
) -> Result<tokio::task::JoinHandle<()>> {
    use super::can::{CanSource, CandumpLogSource, SlcanSource, run_can};
    // Recorded stand-ins carry their recorded times; a live bus is stamped by the
    // host, so the host's offset applies.
    let live = !matches!(port, CanPort::Candump { .. });
    let shift = if live { offset } else { 0 };
    let push = move |b: &[u8], a: i64, m: u64| pipe.push(b, a + shift, m);
    fn spawn<S: CanSource + 'static>(
        source: S,
        push: impl FnMut(&[u8], i64, u64) + Send + 'static,
        counters: Arc<CanCounters>,
        shutdown: watch::Receiver<bool>,
    ) -> tokio::task::JoinHandle<()> {
        tokio::spawn(async move {
            if let Err(e) = run_can(source, push, &counters, shutdown).await {
                tracing::error!("can: {e}");
            }
        })
    }
    Ok(match port {
        CanPort::Candump { path, realtime } => spawn(
            CandumpLogSource::new(&path, pacing(realtime)),
            push,
            counters,
            shutdown,
        ),
        CanPort::Slcan {
            path,
            bitrate_bps,
            iface,
        } => {
            let source = SlcanSource::new(&path, bitrate_bps, &iface)
                .with_context(|| format!("ports.can: {}", path.display()))?;
            spawn(source, push, counters, shutdown)
        }
        #[cfg(feature = "socketcan")]
        CanPort::Socketcan { iface } => {
            let ids = [
                crate::drivers::dmi::DMI_CAN_ID,
                crate::drivers::events::EVENT_CAN_ID,
            ];
            let source = super::can::SocketCanSource::new(&iface, &ids);
            spawn(source, push, counters, shutdown)
        }
        #[cfg(not(feature = "socketcan"))]
        CanPort::Socketcan { .. } => {
            anyhow::bail!("ports.can: this build has no SocketCAN (`--features socketcan`)")
        }
    })
}

/// A recorded stand-in's pacing: `realtime = true` plays it at its recorded rate.
fn pacing(realtime: bool) -> super::link::Pacing {
    if realtime {
        super::link::Pacing::RealTime
    } else {
        super::link::Pacing::AsFastAsPossible
    }
}

/// Starts the camera driver on a thread of its own (its reads block), feeding `pipe`.
fn spawn_camera(
    port: CameraPort,
    device: &crate::capture::devices::CameraDevice,
    mut pipe: FramePipeline,
    counters: Arc<CameraCounters>,
    offset: i64,
    shutdown: watch::Receiver<bool>,
) -> Result<std::thread::JoinHandle<()>> {
    use super::camera::{CaptureFrameSource, FrameMeta, run_camera};
    let (width, height) = (device.width, device.height);
    let body = move || {
        let result = match port {
            CameraPort::Capture { path, realtime } => {
                let source = CaptureFrameSource::new(&path, pacing(realtime));
                // Recorded frames carry their recorded times.
                let on_frame = |m: &FrameMeta, px: &[u8]| pipe.push_frame(m, px, bus::mono_ns());
                run_camera(source, on_frame, &counters, shutdown)
            }
            #[cfg(feature = "v4l")]
            CameraPort::V4l {
                device,
                buffers,
                stamp_to_exposure_s,
            } => {
                let source = super::camera::V4lFrameSource::new(super::camera::V4lConfig {
                    device,
                    width,
                    height,
                    buffers,
                    stamp_to_exposure_ns: (stamp_to_exposure_s * 1e9).round() as i64,
                });
                let on_frame = |m: &FrameMeta, px: &[u8]| {
                    let shifted = FrameMeta {
                        arrival_ns: m.arrival_ns + offset,
                        exposure_unix_ns: m.exposure_unix_ns + offset,
                        ..*m
                    };
                    pipe.push_frame(&shifted, px, bus::mono_ns())
                };
                run_camera(source, on_frame, &counters, shutdown)
            }
            #[cfg(not(feature = "v4l"))]
            CameraPort::V4l { .. } => {
                let _ = (width, height, offset);
                Err(std::io::Error::other(
                    "this build has no V4L2 (`--features v4l`)",
                ))
            }
        };
        if let Err(e) = result {
            tracing::error!("camera: {e}");
        }
    };
    std::thread::Builder::new()
        .name("georef-camera".into())
        .spawn(body)
        .context("camera thread")
}

/// A solution as a record of the solution writers.
pub fn record_of(m: &NavMsg) -> SolutionRecord {
    let s = m.solution();
    SolutionRecord {
        week: m.week,
        nav: s.nav,
        sigma: Some(SolutionSigma {
            pos_ned_m: s.sigma.pos_ned,
            vel_ned_mps: s.sigma.vel_ned,
            att_rpy_rad: s.sigma.att_ned,
        }),
    }
}

fn age_s(mono: u64, now: u64) -> f64 {
    if mono == 0 {
        -1.0
    } else {
        now.saturating_sub(mono) as f64 * 1e-9
    }
}

/// Composes the health message, logs the health line and the warnings.
#[allow(clippy::too_many_arguments)]
fn health(
    d: &DaemonConfig,
    s: &LoopShared,
    vo: Option<&super::vo_worker::VoShared>,
    devices: &mut [Device],
    latency: &[u64],
    period_s: f64,
    uptime_s: f64,
    seq: u64,
    rec: &super::recorder::RecorderCounters,
    // Recording was asked for (it may have stopped since).
    recording: bool,
) -> HealthMsg {
    let now = bus::mono_ns();
    let mut h = HealthMsg {
        seq,
        uptime_s,
        ..Default::default()
    };
    let mut line = String::new();
    for (i, dev) in devices.iter_mut().enumerate().take(MAX_DEVICES) {
        let frames = dev.decode.frames.load(Relaxed);
        let rate = (frames.saturating_sub(dev.last_frames)) as f64 / period_s;
        dev.last_frames = frames;
        let mut row = DeviceHealth {
            state: dev.link.state.load(Relaxed),
            bytes: dev.link.bytes.load(Relaxed),
            frames,
            checksum_errors: dev.decode.checksum_errors.load(Relaxed),
            gaps: dev.decode.gaps.load(Relaxed),
            reconnects: dev.link.reconnects.load(Relaxed),
            rate_hz: rate,
            last_age_s: age_s(dev.decode.last_mono_ns.load(Relaxed), now),
            ..Default::default()
        };
        row.set_name(dev.name);
        h.devices[i] = row;
        h.n_devices = i as u32 + 1;
        line.push_str(&format!(
            "{} {} {:.1}/s crc {} gaps {} garbage {} reconn {} | ",
            dev.name,
            link_state::name(row.state),
            rate,
            row.checksum_errors,
            row.gaps,
            dev.decode.garbage.load(Relaxed),
            row.reconnects
        ));
        if row.state == link_state::ERROR || row.state == link_state::SILENT {
            tracing::warn!(
                device = dev.name,
                "{}: link {} — check the cable and the port ({}); the driver retries every 2 s",
                dev.name,
                link_state::name(row.state),
                dev.port
            );
        }
    }
    h.imu_age_s = age_s(s.last_imu_mono.load(Relaxed), now);
    h.gnss_age_s = age_s(s.last_gnss_mono.load(Relaxed), now);
    h.mode = s.mode.load(Relaxed);
    if h.imu_age_s < 0.0 || h.imu_age_s > d.health.imu_silence_s {
        h.mode = bus::mode::DEGRADED;
    }
    h.nav_t = f64::from_bits(s.nav_t.load(Relaxed));
    h.sigma_h_m = f64::from_bits(s.sigma_h.load(Relaxed));
    h.latency_p50_us = fusion_loop::latency_quantile_us(latency, 0.5);
    h.latency_p99_us = fusion_loop::latency_quantile_us(latency, 0.99);
    h.latency_max_us = fusion_loop::latency_quantile_us(latency, 1.0);
    h.imu_epochs = s.epochs.load(Relaxed);
    h.imu_missed = s.imu_missed.load(Relaxed);
    h.gnss_used = s.gnss_used.load(Relaxed);
    h.gnss_rejected = s.gnss_rejected.load(Relaxed);
    h.late_applied = s.late_applied.load(Relaxed);
    h.late_dropped = s.late_dropped.load(Relaxed);
    h.nav_dropped = s.nav_dropped.load(Relaxed);
    // The consistency monitors: every stream that has been updated, with its mean
    // NIS per dof, and the flagged ones with their noise scale and the cause.
    h.flagged_streams = s.flagged_streams.load(Relaxed);
    let mut consistency = String::new();
    for (k, stream) in crate::fusion::monitor::Stream::ALL.iter().enumerate() {
        let nis = f64::from_bits(s.nis_per_dof[k].load(Relaxed));
        let scale = f64::from_bits(s.noise_scale[k].load(Relaxed));
        h.nis_per_dof[k] = nis as f32;
        h.noise_scale[k] = scale as f32;
        if !nis.is_finite() {
            continue;
        }
        let flagged = h.flagged_streams & (1 << k) != 0;
        consistency.push_str(&format!(
            " {} {nis:.2}{}",
            stream.name(),
            if flagged {
                format!(" FLAGGED ×{scale:.1}")
            } else {
                String::new()
            }
        ));
        if flagged {
            tracing::warn!(
                stream = stream.name(),
                "{}; its noise is scaled ×{scale:.1}",
                stream.cause(scale.sqrt())
            );
        }
    }
    if !consistency.is_empty() {
        consistency.insert_str(0, " | NIS/dof");
    }
    let aiding = format!(
        " | dmi used {} rejected {} | vision used {} rejected {} skipped {} dropped {}{}",
        s.dmi_used.load(Relaxed),
        s.dmi_rejected.load(Relaxed),
        s.vision_used.load(Relaxed),
        s.vision_rejected.load(Relaxed),
        s.vision_skipped.load(Relaxed),
        s.vision_dropped.load(Relaxed),
        vo.map_or(String::new(), |v| format!(
            " | vo frames {} poses {} p99 {:.0} ms",
            v.frames_done.load(Relaxed),
            v.relposes.load(Relaxed),
            v.time_quantile_ms(0.99)
        ))
    );
    tracing::info!(
        target: "georef::health",
        "{line}mode {} σh {:.2} m | imu age {:.2} s gnss age {:.1} s | epochs {} missed {} | gnss used {} rejected {} late {}{aiding}{consistency} | latency p50 {:.0} µs p99 {:.0} µs{}",
        bus::mode::name(h.mode),
        h.sigma_h_m,
        h.imu_age_s,
        h.gnss_age_s,
        h.imu_epochs,
        h.imu_missed,
        h.gnss_used,
        h.gnss_rejected,
        h.late_applied,
        h.latency_p50_us,
        h.latency_p99_us,
        if recording {
            format!(
                " | recorder {} msgs {} bytes {} dropped {} errors{}",
                rec.messages.load(Relaxed),
                rec.bytes.load(Relaxed),
                rec.dropped.load(Relaxed),
                rec.errors.load(Relaxed),
                if rec.recording.load(Relaxed) { "" } else { " OFF" }
            )
        } else {
            String::new()
        }
    );
    if recording && !rec.recording.load(Relaxed) && rec.errors.load(Relaxed) > 0 {
        tracing::warn!(
            "recorder stopped after a write error (disk full or gone?): not recording since, {} messages written before; navigation continues",
            rec.messages.load(Relaxed)
        );
    }
    if h.mode == bus::mode::DEGRADED && h.imu_age_s >= 0.0 {
        tracing::warn!(
            "navigation degraded: no IMU data for {:.1} s — check the LN-200 link",
            h.imu_age_s
        );
    }
    if d.ports.gps.is_some()
        && (h.gnss_age_s < 0.0 || h.gnss_age_s > d.health.gnss_silence_s)
        && h.imu_age_s >= 0.0
    {
        tracing::warn!(
            "no GNSS fix used for {:.0} s — dead reckoning; check the antenna and the GPS port",
            h.gnss_age_s.max(0.0)
        );
    }
    h
}
