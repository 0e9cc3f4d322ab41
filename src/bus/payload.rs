//! Payloads of the bus services. Plain `#[repr(C)]` data: another process (the
//! monitor, a recorder, a user's tool) reads them from shared memory as they are.
//!
//! Common fields: `seq` counts the publisher's messages from 0 (a gap is a loss);
//! `arrival_ns` is when the driver received the bytes [ns since the Unix epoch, host
//! clock] — the capture's log time, the order the fusion loop applies things in;
//! `read_mono_ns` is the same instant on the process's monotonic clock (latency).

use crate::earth::Geodetic;
use crate::fusion::{NavMode, Solution};
use crate::ins::ImuSample;
use crate::measurement::GnssFix;
use iceoryx2::prelude::ZeroCopySend;
use nalgebra::Vector3;

/// One IMU interval (`georef/imu`), in the IMU's own axes (the sensor frame).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ImuMsg {
    pub seq: u64,
    pub arrival_ns: i64,
    pub read_mono_ns: u64,
    /// End of the interval [GPS s of week] and its length [s].
    pub t: f64,
    pub dt: f64,
    /// Δθ [rad] and Δv [m/s] over the interval.
    pub dtheta: [f64; 3],
    pub dvel: [f64; 3],
    /// LN-200 status summary word (0 = good).
    pub status: u16,
    pub _pad: u16,
    /// Frames lost before this one (bridged into this interval).
    pub lost_before: u32,
}

impl ImuMsg {
    pub fn sample(&self) -> ImuSample {
        ImuSample {
            t: self.t,
            dt: self.dt,
            dtheta_b: Vector3::from(self.dtheta),
            dvel_b: Vector3::from(self.dvel),
        }
    }
}

/// One GNSS fix (`georef/gps`) as the NMEA driver accepted it.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct GnssMsg {
    pub seq: u64,
    pub arrival_ns: i64,
    pub read_mono_ns: u64,
    /// Time of validity [GPS s of week] and GPS week.
    pub t: f64,
    pub week: u32,
    /// GGA quality, satellites used (0 unknown).
    pub quality: u8,
    pub satellites: u8,
    /// 1 when `v_n` is valid.
    pub has_velocity: u8,
    pub _pad: u8,
    pub hdop: f64,
    /// Latitude, longitude [rad], ellipsoidal height [m] of the antenna.
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    /// 1σ north, east, down [m].
    pub sigma_ned: [f64; 3],
    /// Velocity NED [m/s] and its 1σ.
    pub v_n: [f64; 3],
    pub sigma_v_ned: [f64; 3],
}

impl GnssMsg {
    pub fn from_fix(fix: &GnssFix, week: u32) -> Self {
        Self {
            t: fix.t,
            week,
            has_velocity: u8::from(fix.v_n.is_some()),
            lat: fix.pos.lat,
            lon: fix.pos.lon,
            h: fix.pos.h,
            sigma_ned: fix.sigma_ned.into(),
            v_n: fix.v_n.unwrap_or_else(Vector3::zeros).into(),
            sigma_v_ned: fix.sigma_v_ned.into(),
            ..Default::default()
        }
    }

    pub fn fix(&self) -> GnssFix {
        GnssFix {
            t: self.t,
            pos: Geodetic::new(self.lat, self.lon, self.h),
            sigma_ned: Vector3::from(self.sigma_ned),
            v_n: (self.has_velocity != 0).then(|| Vector3::from(self.v_n)),
            sigma_v_ned: Vector3::from(self.sigma_v_ned),
        }
    }
}

/// One DMI counter sample (`georef/dmi`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct DmiMsg {
    pub seq: u64,
    pub arrival_ns: i64,
    pub read_mono_ns: u64,
    /// Latch time [ns since the Unix epoch].
    pub t_unix_ns: i64,
    /// Unwrapped cumulative ticks.
    pub ticks: i64,
    pub reverse: u8,
    pub fault: u8,
    pub _pad: [u8; 6],
}

/// Status words of [`RelPoseMsg::status`] (`vision::motion::MotionStatus`).
pub mod rel_status {
    pub const OK: u32 = 0;
    /// The rotation only: too little parallax for a direction.
    pub const NO_TRANSLATION: u32 = 1;
    /// A planar scene: the pose may be the wrong one of two (not used).
    pub const PLANAR: u32 = 2;
    pub const TOO_FEW_INLIERS: u32 = 3;
    /// The direction left the cone of the recent ones (not used).
    pub const INCONSISTENT_DIRECTION: u32 = 4;

    pub fn of(s: &str) -> u32 {
        match s {
            "ok" => OK,
            "no translation" => NO_TRANSLATION,
            "planar" => PLANAR,
            "inconsistent direction" => INCONSISTENT_DIRECTION,
            _ => TOO_FEW_INLIERS,
        }
    }

    pub fn name(s: u32) -> &'static str {
        match s {
            OK => "ok",
            NO_TRANSLATION => "no translation",
            PLANAR => "planar",
            INCONSISTENT_DIRECTION => "inconsistent direction",
            _ => "too few inliers",
        }
    }
}

/// A relative camera pose between two frames (`georef/relpose`, from the VO worker).
/// It carries its own frame epochs: the fusion core clones the pose at `t0` when the
/// pose arrives (by rolling back), exactly where the offline replay clones.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct RelPoseMsg {
    pub seq: u64,
    /// When the pose became known on the host [ns since the Unix epoch]: in a replay,
    /// the arrival of the frame that completed it (see `daemon::vo_worker`).
    pub arrival_ns: i64,
    pub read_mono_ns: u64,
    /// Exposure times of the two frames [GPS s of week].
    pub t0: f64,
    pub t1: f64,
    /// `q_c0_c1` (w, x, y, z): rotates camera-1 coordinates into camera-0 coordinates.
    pub q_c0_c1: [f64; 4],
    /// Unit direction of camera 1's centre in camera-0 coordinates.
    pub t_c0: [f64; 3],
    /// Covariance of the rotation error [rad², camera-0 axes], row-major.
    pub rot_cov: [f64; 9],
    pub inliers: u32,
    /// One of [`rel_status`].
    pub status: u32,
    /// The frames' `seq` on `georef/frame`.
    pub frame0: u64,
    pub frame1: u64,
}

impl RelPoseMsg {
    /// The measurement the navigator takes: `None` for a status that carries nothing
    /// trustworthy (planar, too few inliers), as `rel.csv` readers skip those rows;
    /// the direction only with status ok.
    pub fn relative_pose(&self) -> Option<crate::filter::measurements::RelativePose> {
        let [w, x, y, z] = self.q_c0_c1;
        let q = nalgebra::Quaternion::new(w, x, y, z);
        let finite = q
            .coords
            .iter()
            .chain(self.t_c0.iter())
            .all(|v| v.is_finite())
            && self.t0.is_finite()
            && self.t1.is_finite()
            && self.t1 > self.t0;
        if !finite || q.norm() < 0.5 {
            return None;
        }
        let t_c0 = match self.status {
            rel_status::OK => Some(Vector3::from(self.t_c0).normalize()),
            rel_status::NO_TRANSLATION => None,
            _ => return None,
        };
        Some(crate::filter::measurements::RelativePose {
            t0: self.t0,
            t1: self.t1,
            q_c0_c1: nalgebra::UnitQuaternion::new_normalize(q),
            t_c0,
        })
    }
}

/// One tape-mark event (`georef/event`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct EventMsg {
    pub seq: u64,
    pub arrival_ns: i64,
    pub read_mono_ns: u64,
    /// Photo-eye time [ns since the Unix epoch].
    pub t_unix_ns: i64,
    pub id: u32,
    pub channel: u8,
    pub _pad: [u8; 3],
}

/// Device ids of [`SliceHeader::device`] (the raw-byte service and frames).
pub mod device {
    pub const LN200: u32 = 1;
    pub const GPS: u32 = 2;
    pub const DMI: u32 = 3;
    pub const EVENTS: u32 = 4;
    pub const CAMERA: u32 = 5;
}

/// Header of the byte-slice services: `georef/raw` (a chunk of device bytes as read)
/// and `georef/frame` (a camera image: Bayer RGGB 8-bit, row-major).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct SliceHeader {
    pub seq: u64,
    pub arrival_ns: i64,
    /// One of [`device`].
    pub device: u32,
    /// Frames: width and height [px]; raw: 0.
    pub width: u32,
    pub height: u32,
    pub _pad: u32,
    /// Frames: exposure mid-time [ns since the Unix epoch]; raw: 0.
    pub stamp_ns: i64,
}

/// Navigation modes on the bus.
pub mod mode {
    pub const ALIGNING: u32 = 0;
    pub const STATIONARY: u32 = 1;
    pub const GNSS_AIDED: u32 = 2;
    pub const DEAD_RECKONING: u32 = 3;
    /// No IMU data for longer than the degraded threshold.
    pub const DEGRADED: u32 = 4;
    /// GNSS back after an outage, not yet confirmed.
    pub const RECOVERY: u32 = 5;
    /// A solution bridged across an IMU gap longer than `imu.gap_degraded_s`, not yet
    /// re-converged with GNSS (`NavMode::Degraded`): a fix, but an estimated one.
    pub const DEGRADED_IMU_GAP: u32 = 6;

    pub fn name(m: u32) -> &'static str {
        match m {
            ALIGNING => "aligning",
            STATIONARY => "stationary",
            GNSS_AIDED => "gnss-aided",
            DEAD_RECKONING => "outage-dead-reckoning",
            DEGRADED => "degraded",
            RECOVERY => "recovery",
            DEGRADED_IMU_GAP => "degraded-imu-gap",
            _ => "unknown",
        }
    }
}

/// One navigation solution (`georef/nav`), published for every IMU epoch once aligned.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct NavMsg {
    pub seq: u64,
    /// `arrival_ns` / `read_mono_ns` of the IMU sample this epoch ends with.
    pub imu_arrival_ns: i64,
    pub imu_read_mono_ns: u64,
    /// When the fusion loop published this [monotonic ns].
    pub publish_mono_ns: u64,
    /// Epoch [GPS s of week], GPS week (0 until a fix told it).
    pub t: f64,
    pub week: u32,
    /// One of [`mode`].
    pub mode: u32,
    /// Latitude, longitude [rad], ellipsoidal height [m] of the IMU centre.
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    /// Velocity NED [m/s].
    pub v_n: [f64; 3],
    /// `q_nb` (body to NED) as w, x, y, z.
    pub q_nb: [f64; 4],
    /// Roll, pitch, yaw of `q_nb` [rad] (yaw in (−π, π]).
    pub rpy: [f64; 3],
    /// 1σ: position NED [m], velocity NED [m/s], attitude about N, E, D [rad].
    pub sigma_pos_ned: [f64; 3],
    pub sigma_vel_ned: [f64; 3],
    pub sigma_att: [f64; 3],
    /// Position covariance NED [m²], row-major.
    pub pos_cov_ned: [f64; 9],
}

impl NavMsg {
    pub fn from_solution(sol: &Solution, week: u32) -> Self {
        let (roll, pitch, yaw) = sol.nav.q_nb.euler_angles();
        let q = sol.nav.q_nb.quaternion();
        let mut cov = [0.0; 9];
        for r in 0..3 {
            for c in 0..3 {
                cov[r * 3 + c] = sol.pos_cov_ned[(r, c)];
            }
        }
        Self {
            t: sol.nav.t,
            week,
            mode: match sol.mode {
                NavMode::Aligning => mode::ALIGNING,
                NavMode::Stationary => mode::STATIONARY,
                NavMode::GnssAided => mode::GNSS_AIDED,
                NavMode::DeadReckoning => mode::DEAD_RECKONING,
                NavMode::Recovery => mode::RECOVERY,
                NavMode::Degraded => mode::DEGRADED_IMU_GAP,
            },
            lat: sol.nav.pos.lat,
            lon: sol.nav.pos.lon,
            h: sol.nav.pos.h,
            v_n: sol.nav.v_n.into(),
            q_nb: [q.w, q.i, q.j, q.k],
            rpy: [roll, pitch, yaw],
            sigma_pos_ned: sol.sigma.pos_ned.into(),
            sigma_vel_ned: sol.sigma.vel_ned.into(),
            sigma_att: sol.sigma.att_ned.into(),
            pos_cov_ned: cov,
            ..Default::default()
        }
    }

    /// The navigation state (for the solution writers).
    pub fn nav_state(&self) -> crate::ins::NavState {
        let [w, x, y, z] = self.q_nb;
        crate::ins::NavState {
            t: self.t,
            pos: Geodetic::new(self.lat, self.lon, self.h),
            v_n: Vector3::from(self.v_n),
            q_nb: nalgebra::UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(w, x, y, z)),
        }
    }

    /// The solution this message carries (for the writers and the evaluation).
    pub fn solution(&self) -> Solution {
        let mut cov = nalgebra::Matrix3::zeros();
        for r in 0..3 {
            for c in 0..3 {
                cov[(r, c)] = self.pos_cov_ned[r * 3 + c];
            }
        }
        Solution {
            nav: self.nav_state(),
            sigma: crate::filter::NavSigma {
                pos_ned: Vector3::from(self.sigma_pos_ned),
                vel_ned: Vector3::from(self.sigma_vel_ned),
                att_ned: Vector3::from(self.sigma_att),
            },
            pos_cov_ned: cov,
            mode: match self.mode {
                mode::STATIONARY => NavMode::Stationary,
                mode::GNSS_AIDED => NavMode::GnssAided,
                mode::DEAD_RECKONING | mode::DEGRADED => NavMode::DeadReckoning,
                mode::RECOVERY => NavMode::Recovery,
                mode::DEGRADED_IMU_GAP => NavMode::Degraded,
                _ => NavMode::Aligning,
            },
        }
    }

    /// Horizontal 1σ [m] (root of the trace of the horizontal covariance).
    pub fn sigma_horizontal(&self) -> f64 {
        (self.pos_cov_ned[0] + self.pos_cov_ned[4]).max(0.0).sqrt()
    }
}

/// Per-device health (a row of [`HealthMsg`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct DeviceHealth {
    /// Device name, NUL-padded ASCII (`ln200`, `gps`, …).
    pub name: [u8; 16],
    /// One of [`link_state`].
    pub state: u32,
    pub _pad: u32,
    pub bytes: u64,
    /// Decoded frames / sentences / samples.
    pub frames: u64,
    pub checksum_errors: u64,
    /// Lost frames or sequence gaps.
    pub gaps: u64,
    pub reconnects: u64,
    /// Decoded messages per second over the last health period.
    pub rate_hz: f64,
    /// Seconds since the last decoded message (−1: never).
    pub last_age_s: f64,
}

impl DeviceHealth {
    pub fn name_str(&self) -> &str {
        let n = self
            .name
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(self.name.len());
        std::str::from_utf8(&self.name[..n]).unwrap_or("?")
    }

    pub fn set_name(&mut self, s: &str) {
        self.name = [0; 16];
        for (d, b) in self.name.iter_mut().zip(s.bytes().take(15)) {
            *d = b;
        }
    }
}

/// Link states of a driver.
pub mod link_state {
    pub const NOT_CONFIGURED: u32 = 0;
    pub const OPENING: u32 = 1;
    pub const STREAMING: u32 = 2;
    /// Open but nothing decoded for longer than the silence limit.
    pub const SILENT: u32 = 3;
    /// Failed; reopened every retry period.
    pub const ERROR: u32 = 4;
    /// Replaying a capture.
    pub const REPLAY: u32 = 5;

    pub fn name(s: u32) -> &'static str {
        match s {
            NOT_CONFIGURED => "off",
            OPENING => "opening",
            STREAMING => "streaming",
            SILENT => "silent",
            ERROR => "error",
            REPLAY => "replay",
            _ => "unknown",
        }
    }
}

pub const MAX_DEVICES: usize = 6;

/// The daemon's health (`georef/health`), once per health period.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct HealthMsg {
    pub seq: u64,
    pub uptime_s: f64,
    /// One of [`mode`].
    pub mode: u32,
    pub n_devices: u32,
    pub devices: [DeviceHealth; MAX_DEVICES],
    /// Navigation epoch [GPS s of week] and horizontal 1σ [m] of the last solution.
    pub nav_t: f64,
    pub sigma_h_m: f64,
    /// Seconds since the last IMU sample and the last GNSS fix used (−1: never).
    pub imu_age_s: f64,
    pub gnss_age_s: f64,
    /// Read-to-publish latency of the fusion loop over the period [µs].
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub latency_max_us: f64,
    /// Fusion-loop counters since start.
    pub imu_epochs: u64,
    pub imu_missed: u64,
    pub gnss_used: u64,
    pub gnss_rejected: u64,
    pub late_applied: u64,
    pub late_dropped: u64,
    pub nav_dropped: u64,
    /// The consistency monitors, per stream in `fusion::monitor::Stream::ALL` order
    /// (GNSS, NHC, DMI, ZUPT, vision): mean NIS per degree of freedom since start (1
    /// when consistent; NaN before the first update) and the noise scale in force.
    pub nis_per_dof: [f32; 5],
    pub noise_scale: [f32; 5],
    /// Bit `k` set: stream `k` is flagged (outside its χ² band, de-weighted).
    pub flagged_streams: u32,
}

/// Nanoseconds on the process's monotonic clock (since its first call).
pub fn mono_ns() -> u64 {
    use std::sync::OnceLock;
    use std::time::Instant;
    static T0: OnceLock<Instant> = OnceLock::new();
    T0.get_or_init(Instant::now).elapsed().as_nanos() as u64
}

/// Now on the host clock [ns since the Unix epoch]: the drivers' receive stamps.
pub fn unix_now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}
