//! The fusion loop thread: IMU, GNSS, DMI and relative poses (the VO worker's) from
//! the bus → [`Fusion`] → `georef/nav` for every IMU epoch. Counters and the latency histogram go out through atomics (the
//! health task reads them); nothing on this thread allocates, locks or does I/O once
//! it runs (tracing events of rare conditions aside: mode changes, rejected fixes).

use super::fusion::{Fusion, FusionConfig, FusionStats};
use crate::bus::{
    self, Bus, BusError, Delivery, DmiMsg, GnssMsg, ImuMsg, NavMsg, RelPoseMsg, Topic,
};
use crate::config::FilterParams;
use crate::fusion::NavStats;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Barrier};
use std::thread::JoinHandle;
use std::time::Duration;

/// Latency histogram: bucket `i` holds latencies in [i·10 µs, (i+1)·10 µs); the last
/// bucket everything from 10 ms.
pub const LATENCY_BUCKETS: usize = 1001;
pub const LATENCY_BUCKET_NS: u64 = 10_000;

/// State the loop shares with the health task and the shutdown logic (atomics only).
#[derive(Debug)]
pub struct LoopShared {
    /// Bumped every iteration, idle ones included: the counter the systemd watchdog
    /// watches (shared with it directly).
    pub heartbeat: Arc<AtomicU64>,
    pub epochs: AtomicU64,
    pub imu_missed: AtomicU64,
    pub imu_refused: AtomicU64,
    pub gnss_used: AtomicU64,
    pub gnss_rejected: AtomicU64,
    pub late_applied: AtomicU64,
    pub late_dropped: AtomicU64,
    pub dmi_used: AtomicU64,
    pub dmi_rejected: AtomicU64,
    /// Relative poses applied (with the direction or the rotation only), refused by
    /// the gate, skipped (no clone), and unusable or too late for the history.
    pub vision_used: AtomicU64,
    pub vision_rejected: AtomicU64,
    pub vision_skipped: AtomicU64,
    pub vision_dropped: AtomicU64,
    /// Solutions a nav subscriber had no room for (live delivery).
    pub nav_dropped: AtomicU64,
    pub mode: AtomicU32,
    /// Last solution: epoch [GPS s of week] and horizontal σ [m], as f64 bits.
    pub nav_t: AtomicU64,
    pub sigma_h: AtomicU64,
    /// Each monitored stream's mean NIS per dof and noise scale (f64 bits) and the
    /// flagged streams (bit per stream, `fusion::monitor::Stream::ALL` order).
    pub nis_per_dof: [AtomicU64; 5],
    pub noise_scale: [AtomicU64; 5],
    pub flagged_streams: AtomicU32,
    /// Monotonic time of the last IMU message and of the last fix used [ns].
    pub last_imu_mono: AtomicU64,
    pub last_gnss_mono: AtomicU64,
    pub latency: Vec<AtomicU64>,
    /// Producers ask for the subscribers to connect (see [`bus::Handshake`]).
    pub connect: bus::Handshake,
    /// Set by the producer when no more input will come (replay end).
    pub input_done: AtomicBool,
    /// Set to stop the loop now.
    pub stop: AtomicBool,
}

impl Default for LoopShared {
    fn default() -> Self {
        Self {
            heartbeat: Arc::default(),
            epochs: AtomicU64::new(0),
            imu_missed: AtomicU64::new(0),
            imu_refused: AtomicU64::new(0),
            gnss_used: AtomicU64::new(0),
            gnss_rejected: AtomicU64::new(0),
            late_applied: AtomicU64::new(0),
            late_dropped: AtomicU64::new(0),
            dmi_used: AtomicU64::new(0),
            dmi_rejected: AtomicU64::new(0),
            vision_used: AtomicU64::new(0),
            vision_rejected: AtomicU64::new(0),
            vision_skipped: AtomicU64::new(0),
            vision_dropped: AtomicU64::new(0),
            nav_dropped: AtomicU64::new(0),
            mode: AtomicU32::new(bus::mode::ALIGNING),
            nav_t: AtomicU64::new(f64::NAN.to_bits()),
            sigma_h: AtomicU64::new(f64::NAN.to_bits()),
            nis_per_dof: std::array::from_fn(|_| AtomicU64::new(f64::NAN.to_bits())),
            noise_scale: std::array::from_fn(|_| AtomicU64::new(1f64.to_bits())),
            flagged_streams: AtomicU32::new(0),
            last_imu_mono: AtomicU64::new(0),
            last_gnss_mono: AtomicU64::new(0),
            latency: (0..LATENCY_BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            connect: bus::Handshake::default(),
            input_done: AtomicBool::new(false),
            stop: AtomicBool::new(false),
        }
    }
}

impl LoopShared {
    fn record_latency(&self, ns: u64) {
        let i = ((ns / LATENCY_BUCKET_NS) as usize).min(LATENCY_BUCKETS - 1);
        self.latency[i].fetch_add(1, Relaxed);
    }

    /// A copy of the latency histogram counts.
    pub fn latency_counts(&self) -> Vec<u64> {
        self.latency.iter().map(|a| a.load(Relaxed)).collect()
    }
}

/// Quantile `q` [µs] of a latency histogram (upper edge of its bucket), or NaN if empty.
pub fn latency_quantile_us(counts: &[u64], q: f64) -> f64 {
    let total: u64 = counts.iter().sum();
    if total == 0 {
        return f64::NAN;
    }
    let want = ((total as f64) * q).ceil().max(1.0) as u64;
    let mut acc = 0;
    for (i, &c) in counts.iter().enumerate() {
        acc += c;
        if acc >= want {
            return ((i as u64 + 1) * LATENCY_BUCKET_NS) as f64 / 1e3;
        }
    }
    f64::INFINITY
}

/// What the loop did, when it ends.
#[derive(Debug, Clone, Default)]
pub struct LoopSummary {
    pub fusion: FusionStats,
    pub nav: NavStats,
    pub week: u32,
    /// The installation states (mounting, lever arms, latencies) at the end, when the
    /// navigator had aligned.
    pub installation: Option<crate::filter::InstallationEstimate>,
}

/// Which aiding topics the loop takes (a topic whose aiding the navigator would
/// skip is not subscribed: each late measurement costs a rollback).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopAiding {
    pub dmi: bool,
    pub vision: bool,
}

/// Runs the loop on its own thread. Returns once its subscribers exist (so a producer
/// started after this loses nothing).
pub fn spawn(
    prefix: &str,
    params: FilterParams,
    cfg: FusionConfig,
    aiding: LoopAiding,
    delivery: Delivery,
    shared: Arc<LoopShared>,
) -> Result<JoinHandle<Result<LoopSummary, BusError>>, BusError> {
    let prefix = prefix.to_owned();
    let ready = Arc::new(Barrier::new(2));
    let ready_loop = ready.clone();
    let failed = Arc::new(AtomicBool::new(false));
    let failed_loop = failed.clone();
    let handle = std::thread::Builder::new()
        .name("fusion".into())
        .spawn(move || {
            let ports = Ports::open(&prefix, delivery, aiding);
            if ports.is_err() {
                failed_loop.store(true, Relaxed);
            }
            ready_loop.wait();
            let ports = ports?;
            Ok(run(&ports, Fusion::new(params, cfg), &shared))
        })
        .map_err(|e| BusError {
            what: "thread",
            service: "fusion".into(),
            detail: e.to_string(),
        })?;
    ready.wait();
    if failed.load(Relaxed) {
        return match handle.join() {
            Ok(Err(e)) => Err(e),
            _ => Err(BusError {
                what: "thread",
                service: "fusion".into(),
                detail: "failed to start".into(),
            }),
        };
    }
    Ok(handle)
}

struct Ports {
    _bus: Bus,
    imu: iceoryx2::port::subscriber::Subscriber<bus::Ipc, ImuMsg, ()>,
    gps: iceoryx2::port::subscriber::Subscriber<bus::Ipc, GnssMsg, ()>,
    dmi: Option<iceoryx2::port::subscriber::Subscriber<bus::Ipc, DmiMsg, ()>>,
    rel: Option<iceoryx2::port::subscriber::Subscriber<bus::Ipc, RelPoseMsg, ()>>,
    nav: iceoryx2::port::publisher::Publisher<bus::Ipc, NavMsg, ()>,
    wake: iceoryx2::port::listener::Listener<bus::Ipc>,
    nav_wake: iceoryx2::port::notifier::Notifier<bus::Ipc>,
}

impl Ports {
    fn open(prefix: &str, delivery: Delivery, aiding: LoopAiding) -> Result<Self, BusError> {
        let b = Bus::new(prefix)?;
        Ok(Self {
            imu: b.subscriber(Topic::Imu)?,
            gps: b.subscriber(Topic::Gps)?,
            dmi: aiding.dmi.then(|| b.subscriber(Topic::Dmi)).transpose()?,
            rel: aiding
                .vision
                .then(|| b.subscriber(Topic::RelPose))
                .transpose()?,
            nav: b.publisher(Topic::Nav, delivery)?,
            wake: b.listener(Topic::Wake)?,
            nav_wake: b.notifier(Topic::NavWake)?,
            _bus: b,
        })
    }
}

/// Wake the nav subscribers at least this often while publishing a burst.
const NAV_WAKE_EVERY: u64 = 64;

fn run(p: &Ports, mut fusion: Fusion, shared: &LoopShared) -> LoopSummary {
    let mut since_wake = 0u64;
    loop {
        shared.heartbeat.fetch_add(1, Relaxed);
        let done = shared.input_done.load(std::sync::atomic::Ordering::Acquire);
        let serving = shared.connect.begin();
        let mut took = false;
        loop {
            let Ok(Some(s)) = p.imu.receive() else {
                // No IMU: still empty the measurement queues (a lossless producer
                // would wait on a full one for ever); they wait in `pending`.
                drain(p, &mut fusion);
                break;
            };
            took = true;
            let m = *s.payload();
            drop(s);
            // Every measurement published before this IMU sample is visible now
            // (its producer published it first): take them before the sample
            // (arrival order, see `fusion`). Draining before the IMU receive would
            // miss one published in between, and the output would depend on timing.
            drain(p, &mut fusion);
            shared.last_imu_mono.store(m.read_mono_ns.max(1), Relaxed);
            if let Some(mut nav) = fusion.on_imu(&m) {
                nav.publish_mono_ns = bus::mono_ns();
                if m.read_mono_ns > 0 {
                    shared.record_latency(nav.publish_mono_ns.saturating_sub(m.read_mono_ns));
                }
                if p.nav.send_copy(nav).is_err() {
                    shared.nav_dropped.fetch_add(1, Relaxed);
                }
                shared.nav_t.store(nav.t.to_bits(), Relaxed);
                shared
                    .sigma_h
                    .store(nav.sigma_horizontal().to_bits(), Relaxed);
                shared.mode.store(nav.mode, Relaxed);
                since_wake += 1;
                if since_wake >= NAV_WAKE_EVERY {
                    let _ = p.nav_wake.notify();
                    since_wake = 0;
                }
            }
            publish_counters(&fusion, shared);
        }
        shared.connect.end(serving);
        if took || since_wake > 0 {
            let _ = p.nav_wake.notify();
            since_wake = 0;
        }
        if shared.stop.load(Relaxed) || (done && !took) {
            break;
        }
        bus::wait(&p.wake, Duration::from_millis(if done { 0 } else { 20 }));
    }
    let _ = p.nav_wake.notify();
    LoopSummary {
        fusion: fusion.stats,
        nav: fusion.nav_stats().clone(),
        week: fusion.week(),
        installation: fusion
            .navigator()
            .filter()
            .map(|f| f.installation_estimate()),
    }
}

/// Takes every queued GNSS fix, DMI reading and relative pose into the core.
fn drain(p: &Ports, fusion: &mut Fusion) {
    while let Ok(Some(g)) = p.gps.receive() {
        fusion.on_gnss(g.payload());
    }
    if let Some(sub) = &p.dmi {
        while let Ok(Some(d)) = sub.receive() {
            fusion.on_dmi(d.payload());
        }
    }
    if let Some(sub) = &p.rel {
        while let Ok(Some(r)) = sub.receive() {
            fusion.on_relpose(r.payload());
        }
    }
}

fn publish_counters(f: &Fusion, s: &LoopShared) {
    let n = f.nav_stats();
    s.epochs.store(f.stats.imu_messages, Relaxed);
    s.imu_missed.store(f.stats.imu_missed, Relaxed);
    s.imu_refused.store(f.stats.imu_refused, Relaxed);
    if n.gnss_used != s.gnss_used.load(Relaxed) {
        s.last_gnss_mono.store(bus::mono_ns().max(1), Relaxed);
    }
    s.gnss_used.store(n.gnss_used, Relaxed);
    s.gnss_rejected.store(n.gnss_rejected, Relaxed);
    s.late_applied.store(f.stats.late_applied, Relaxed);
    s.late_dropped.store(f.stats.late_dropped, Relaxed);
    s.dmi_used.store(n.dmi_used, Relaxed);
    s.dmi_rejected.store(n.dmi_rejected, Relaxed);
    s.vision_used
        .store(n.vision_used + n.vision_rotation_only, Relaxed);
    s.vision_rejected.store(n.vision_rejected, Relaxed);
    s.vision_skipped.store(n.vision_skipped, Relaxed);
    s.vision_dropped.store(
        f.stats.relposes_unusable + f.stats.aiding_late_dropped,
        Relaxed,
    );
    let mut flagged = 0u32;
    for (k, m) in n.consistency.iter().enumerate() {
        s.nis_per_dof[k].store(m.mean_nis_per_dof().to_bits(), Relaxed);
        s.noise_scale[k].store(m.scale.max(1.0).to_bits(), Relaxed);
        if m.flagged_since.is_some() {
            flagged |= 1 << k;
        }
    }
    s.flagged_streams.store(flagged, Relaxed);
}
