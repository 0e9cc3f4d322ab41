//! The VO worker thread: camera frames from `georef/frame` → the streaming visual
//! odometry ([`VoStream`], the code `georef vo` runs) → relative poses on
//! `georef/relpose` for the fusion loop. The VO takes ~30–60 ms a frame, so it runs
//! here, never on the fusion thread.
//!
//! Time of a relative pose: it is known once the VO has tracked `min_track_len − 1`
//! frames after its `t1`. Live, its `arrival_ns` is the completing frame's arrival
//! plus the VO's own processing time (host clock). In a replay
//! ([`VoWorkerConfig::replay_time`]) it is the completing frame's arrival alone, and
//! the producer waits for the worker to finish each frame before it releases later
//! input (lockstep, see [`VoShared::frames_done`]): the fusion loop then sees every
//! pose before any IMU sample that arrived after it, so the output does not depend
//! on how fast this thread runs.

use crate::app::vo::{RawFrame, RawImage, RelRow, VoSettings, VoStream};
use crate::bus::{self, Bus, BusError, Delivery, RelPoseMsg, Topic, rel_status};
use crate::vision::CameraModel;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What the worker runs with.
#[derive(Debug)]
pub struct VoWorkerConfig {
    pub camera: CameraModel,
    pub settings: VoSettings,
    /// GPS − UTC [s], for the frames' Unix exposure stamps.
    pub leap_seconds: i32,
    pub delivery: Delivery,
    /// Replay: a pose's arrival is its completing frame's (see the module doc).
    pub replay_time: bool,
}

/// Per-frame VO time histogram: bucket `i` holds [i, i+1) ms; the last, 1 s and more.
pub const VO_TIME_BUCKETS: usize = 1001;

/// Counters the worker shares (atomics only).
#[derive(Debug)]
pub struct VoShared {
    /// Frames taken from the bus (processed or refused): the lockstep counter.
    pub frames_done: AtomicU64,
    /// Frames refused (size, time not after the previous, undecodable).
    pub frames_refused: AtomicU64,
    pub relposes: AtomicU64,
    /// Poses by status: ok, no translation, other.
    pub status_ok: AtomicU64,
    pub status_rotation_only: AtomicU64,
    pub status_unusable: AtomicU64,
    /// Relative poses the bus refused (live, a full queue).
    pub publish_failed: AtomicU64,
    pub time_ms: Vec<AtomicU64>,
    /// Set when no more frames will come (replay end) / to stop now.
    pub input_done: AtomicBool,
    pub stop: AtomicBool,
    /// Set when the thread has ended (a producer waiting in lockstep stops waiting).
    pub ended: AtomicBool,
}

impl Default for VoShared {
    fn default() -> Self {
        Self {
            frames_done: AtomicU64::new(0),
            frames_refused: AtomicU64::new(0),
            relposes: AtomicU64::new(0),
            status_ok: AtomicU64::new(0),
            status_rotation_only: AtomicU64::new(0),
            status_unusable: AtomicU64::new(0),
            publish_failed: AtomicU64::new(0),
            time_ms: (0..VO_TIME_BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            input_done: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            ended: AtomicBool::new(false),
        }
    }
}

impl VoShared {
    /// Waits until the worker has taken `n` frames (lockstep in a replay), or ended.
    pub fn wait_frames(&self, n: u64) {
        while self.frames_done.load(Ordering::Acquire) < n && !self.ended.load(Ordering::Acquire) {
            std::thread::sleep(Duration::from_micros(100));
        }
    }

    /// Quantile `q` of the per-frame VO time [ms] (upper bucket edge), NaN if none.
    pub fn time_quantile_ms(&self, q: f64) -> f64 {
        let c: Vec<u64> = self
            .time_ms
            .iter()
            .map(|a| a.load(Ordering::Relaxed))
            .collect();
        let total: u64 = c.iter().sum();
        if total == 0 {
            return f64::NAN;
        }
        let want = ((total as f64) * q).ceil().max(1.0) as u64;
        let mut acc = 0;
        for (i, n) in c.iter().enumerate() {
            acc += n;
            if acc >= want {
                return (i + 1) as f64;
            }
        }
        f64::INFINITY
    }

    /// One line for the logs.
    pub fn describe(&self) -> String {
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        format!(
            "VO worker: {} frames ({} refused), {} relative poses ({} ok, {} rotation only, {} unusable), VO time per frame p50 {:.0} ms p99 {:.0} ms max {:.0} ms",
            l(&self.frames_done),
            l(&self.frames_refused),
            l(&self.relposes),
            l(&self.status_ok),
            l(&self.status_rotation_only),
            l(&self.status_unusable),
            self.time_quantile_ms(0.5),
            self.time_quantile_ms(0.99),
            self.time_quantile_ms(1.0)
        )
    }
}

/// Starts the worker. Returns once its frame subscriber exists (so a producer
/// started after this loses no frame).
pub fn spawn(
    prefix: &str,
    cfg: VoWorkerConfig,
    shared: Arc<VoShared>,
) -> Result<JoinHandle<Result<(), BusError>>, BusError> {
    let b = Bus::new(prefix)?;
    let frames = b.slice_subscriber(Topic::Frame)?;
    let out = b.publisher::<RelPoseMsg>(Topic::RelPose, cfg.delivery)?;
    let wake = b.notifier(Topic::Wake)?;
    std::thread::Builder::new()
        .name("vo".into())
        .spawn(move || {
            let _bus = b;
            let mut vo = VoStream::new(&cfg.camera, &cfg.settings);
            let mut seq = 0u64;
            let mut last_t = f64::NEG_INFINITY;
            let result = loop {
                let done = shared.input_done.load(Ordering::Acquire);
                let mut took = false;
                loop {
                    let s = match frames.receive() {
                        Ok(Some(s)) => s,
                        Ok(None) => break,
                        Err(e) => {
                            shared.ended.store(true, Ordering::Release);
                            return Err(BusError {
                                what: "receive",
                                service: "frame".into(),
                                detail: format!("{e:?}"),
                            });
                        }
                    };
                    took = true;
                    let h = *s.user_header();
                    let started = Instant::now();
                    let t = crate::gpstime::GpsTime::from_unix_ns(h.stamp_ns, cfg.leap_seconds).sow;
                    let (w, hgt) = (h.width as usize, h.height as usize);
                    let px = s.payload();
                    // The camera streams Bayer RGGB8 rows packed (`daemon::camera`).
                    let row = if px.len() == w * hgt && t > last_t {
                        let f = RawFrame {
                            index: h.seq as usize,
                            t,
                            image: RawImage::BayerRggb {
                                width: w,
                                height: hgt,
                                data: px.to_vec(),
                            },
                        };
                        drop(s);
                        last_t = t;
                        match vo.push(&f) {
                            Ok(r) => r,
                            Err(e) => {
                                tracing::warn!("VO: frame {}: {e}", h.seq);
                                shared.frames_refused.fetch_add(1, Ordering::Relaxed);
                                None
                            }
                        }
                    } else {
                        drop(s);
                        shared.frames_refused.fetch_add(1, Ordering::Relaxed);
                        None
                    };
                    let took_ns = started.elapsed().as_nanos() as u64;
                    let ms = ((took_ns / 1_000_000) as usize).min(VO_TIME_BUCKETS - 1);
                    shared.time_ms[ms].fetch_add(1, Ordering::Relaxed);
                    if let Some(r) = row {
                        let arrival = if cfg.replay_time {
                            h.arrival_ns
                        } else {
                            h.arrival_ns + took_ns as i64
                        };
                        let m = message(&r, seq, arrival);
                        seq += 1;
                        count_status(&shared, m.status);
                        if out.send_copy(m).is_err() {
                            shared.publish_failed.fetch_add(1, Ordering::Relaxed);
                        }
                        let _ = wake.notify();
                    }
                    shared.frames_done.fetch_add(1, Ordering::Release);
                }
                if shared.stop.load(Ordering::Relaxed) || (done && !took) {
                    break Ok(());
                }
                // Frames come at ~3 Hz: polling every 2 ms costs nothing and adds no
                // measurable latency against the VO's own time.
                std::thread::sleep(Duration::from_millis(2));
            };
            // The last pairs (with less lookahead) would come after the end of the
            // input: nothing could apply them, so they are not published.
            shared.ended.store(true, Ordering::Release);
            result
        })
        .map_err(|e| BusError {
            what: "thread",
            service: "vo".into(),
            detail: e.to_string(),
        })
}

fn count_status(s: &VoShared, status: u32) {
    s.relposes.fetch_add(1, Ordering::Relaxed);
    let c = match status {
        rel_status::OK => &s.status_ok,
        rel_status::NO_TRANSLATION => &s.status_rotation_only,
        _ => &s.status_unusable,
    };
    c.fetch_add(1, Ordering::Relaxed);
}

/// A VO row as a bus message.
pub fn message(r: &RelRow, seq: u64, arrival_ns: i64) -> RelPoseMsg {
    let q = r.q_c0_c1.quaternion();
    let mut cov = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            cov[i * 3 + j] = r.rot_cov[(i, j)];
        }
    }
    RelPoseMsg {
        seq,
        arrival_ns,
        read_mono_ns: bus::mono_ns(),
        t0: r.t0,
        t1: r.t1,
        q_c0_c1: [q.w, q.i, q.j, q.k],
        t_c0: r.t_c0.into(),
        rot_cov: cov,
        inliers: r.inliers.min(u32::MAX as usize) as u32,
        status: rel_status::of(&r.status),
        frame0: r.frame0 as u64,
        frame1: r.frame1 as u64,
    }
}

/// Which aiding the fusion loop runs, and the VO worker's configuration when vision
/// aiding is on.
#[derive(Debug)]
pub struct AidingPlan {
    pub aiding: super::fusion_loop::LoopAiding,
    pub vo: Option<VoWorkerConfig>,
}

/// Where the camera–IMU extrinsics come from, in order of precedence.
#[derive(Debug, Clone, Copy)]
pub enum CameraMountSource {
    /// `camera_imu.toml` (`georef calibrate camera-imu`).
    Calibration(crate::filter::measurements::CameraExtrinsics),
    /// The device record (a capture's `georef.devices`, the daemon's
    /// `[devices.camera]`).
    Devices(crate::filter::measurements::CameraExtrinsics),
    None,
}

/// Decides the aiding and completes `params` (DMI scale, camera mount) the way the
/// offline replay of a capture does (`app::capture_replay::capture_aiding`): the DMI
/// scale is the device record's when `dmi_scale_from_devices`, else
/// `dmi.m_per_tick`; the camera mount is `mount` when given, else
/// `vision_aiding.mount_rpy_deg`. `delivery`: the bus policy of the run (lossless:
/// a replay, see [`VoWorkerConfig::replay_time`]). Logs what is active and why not
/// otherwise.
pub fn plan(
    params: &mut crate::config::FilterParams,
    config: &crate::config::Config,
    devices: &crate::capture::devices::DeviceConfig,
    dmi_scale_from_devices: bool,
    mount: CameraMountSource,
    camera_frames: bool,
    delivery: Delivery,
) -> AidingPlan {
    // Lossless delivery is the replay's, and so is the replay's time of a pose.
    let replay_time = delivery == Delivery::Lossless;
    let mut aiding = super::fusion_loop::LoopAiding::default();
    match params.dmi.as_mut() {
        None => tracing::info!("DMI aiding off: [dmi] enabled = false"),
        Some(d) => {
            if (dmi_scale_from_devices || d.m_per_tick <= 0.0) && devices.dmi.ticks_per_m > 0.0 {
                d.m_per_tick = 1.0 / devices.dmi.ticks_per_m;
            }
            if d.m_per_tick > 0.0 {
                aiding.dmi = true;
                tracing::info!(
                    "DMI aiding on: {:.6} m per tick, increments over {:.2} s",
                    d.m_per_tick,
                    d.interval_s
                );
            } else {
                tracing::warn!(
                    "DMI aiding off: no distance per tick (dmi.m_per_tick, devices.dmi.ticks_per_m)"
                );
            }
        }
    }
    let vo = match params.vision.as_mut() {
        None => {
            tracing::info!("vision aiding off: [vision_aiding] enabled = false");
            None
        }
        Some(_) if !camera_frames => {
            tracing::info!(
                "vision aiding off: no camera (ports.camera, or a capture without frames)"
            );
            None
        }
        Some(v) => {
            let (src, ext) = match mount {
                CameraMountSource::Calibration(e) => ("camera_imu.toml", Some(e)),
                CameraMountSource::Devices(e) => ("the device record", Some(e)),
                CameraMountSource::None => ("vision_aiding.mount_rpy_deg", None),
            };
            if let Some(e) = ext {
                v.c_bc = Some(e.c_bc);
                v.lever_b = e.lever_b;
            }
            match v.c_bc {
                None => {
                    tracing::warn!(
                        "vision aiding off: no camera mount (vision_aiding.mount_rpy_deg, camera_imu.toml or the device record)"
                    );
                    None
                }
                Some(c_bc) => {
                    let e = crate::attitude::Euler::from_dcm(&c_bc);
                    tracing::info!(
                        "vision aiding on: relative poses from the VO worker, camera mount from {src} (C_bc as roll {:.4}° pitch {:.4}° yaw {:.4}°, lever {:?} m), {:?} formulation",
                        e.roll.to_degrees(),
                        e.pitch.to_degrees(),
                        e.yaw.to_degrees(),
                        <[f64; 3]>::from(v.lever_b),
                        v.formulation
                    );
                    Some(VoWorkerConfig {
                        camera: devices.camera.model(),
                        // No gyro prior: the VO stays independent of the IMU it
                        // aids (as `.ci/aided-acceptance` runs `georef vo`).
                        settings: VoSettings::from_config(&config.vision, None),
                        leap_seconds: devices.gps.leap_seconds,
                        delivery,
                        replay_time,
                    })
                }
            }
        }
    };
    aiding.vision = vo.is_some();
    AidingPlan { aiding, vo }
}
