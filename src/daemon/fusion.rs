//! The fusion loop's core: the navigator plus buffered states, so that measurements
//! which arrive late are applied at their own time of validity, not at arrival.
//!
//! Every few IMU epochs the whole navigator is copied into a ring of snapshots, and the
//! recent IMU intervals are kept. A measurement whose time of validity lies behind the
//! navigator's time rolls the navigator back to the last snapshot before it and
//! re-integrates the buffered intervals with the measurement in its place. The state
//! after that is bit for bit the state an offline pass over time-sorted data gives
//! (the same operations in the same order), which the tests check.
//!
//! Measurements: GNSS fixes, DMI readings and relative poses from the VO worker, each
//! at its own time of validity, in the offline replay's order at equal times (GNSS,
//! DMI, relative pose, camera epoch). A relative pose brings its camera epoch: the
//! pose is cloned at `t0` and the relative pose applied at `t1`, both by rolling
//! back when it arrives, because the offline replay clones only at the `t0` of a
//! usable pose — and a clone at every frame is not neutral: a clone that no pose
//! uses changes the later covariance bits (measured), so the two would part. A
//! relative pose comes ~1.5 s after its `t1` (the VO's lookahead of 4 frames) and
//! 1.8 s after its `t0`, so the history must be longer than that
//! ([`FusionConfig::history_s`], default 4 s).
//!
//! Order of application: measurements are taken in the order they arrived
//! (`arrival_ns`), and one that arrived before an IMU sample is applied before that
//! sample is integrated. That order is in the data (the capture's log times), so a
//! replay gives the same output every time, at any speed.
//!
//! Nothing here allocates after [`Fusion::new`], locks or does I/O: the rings are
//! allocated once and snapshots are restored with `clone_from`.

use crate::bus::{DmiMsg, GnssMsg, ImuMsg, NavMsg, RelPoseMsg};
use crate::config::FilterParams;
use crate::filter::measurements::RelativePose;
use crate::fusion::{DmiReading, NavStats, Navigator};
use crate::ins::ImuSample;
use crate::measurement::GnssFix;

/// Sizing of the buffered states.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionConfig {
    /// How far back a late measurement can still be applied at its own time [s]. NMEA
    /// fixes arrive 50–300 ms after their epoch; a relative pose ~1.5 s after its
    /// `t1` (4 frames of track lookahead at 3 frames/s, plus the VO's time), up to
    /// 3 s when frames are dropped.
    pub history_s: f64,
    /// IMU epochs between snapshots: a rollback re-integrates at most this many plus
    /// the measurement's age.
    pub snapshot_every: usize,
    /// GPS − UTC [s], for the DMI's Unix stamps (`devices.gps.leap_seconds`).
    pub leap_seconds: i32,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            history_s: 4.0,
            snapshot_every: 4,
            leap_seconds: crate::gpstime::LEAP_SECONDS_2017,
        }
    }
}

/// Counters of the fusion core.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FusionStats {
    /// IMU messages taken.
    pub imu_messages: u64,
    /// Epochs missing between messages (bridged).
    pub imu_missed: u64,
    /// IMU messages refused: time not after the previous (duplicate or backwards) or
    /// a non-finite value.
    pub imu_refused: u64,
    pub gnss_received: u64,
    /// Fixes behind the navigator's time, applied by rolling back.
    pub late_applied: u64,
    /// Late fixes the navigator decimates (`gnss.update_interval_s`): kept, no rollback.
    pub late_decimated: u64,
    /// Fixes older than the history, or refused (non-finite), not applied.
    pub late_dropped: u64,
    /// Fixes dropped because the pending queue was full (no IMU to pace them).
    pub pending_overflow: u64,
    /// IMU intervals re-integrated by rollbacks.
    pub reintegrated: u64,
    pub solutions: u64,
    pub dmi_received: u64,
    pub relposes_received: u64,
    /// Relative poses whose status carries nothing usable (planar, too few inliers).
    pub relposes_unusable: u64,
    /// DMI readings and relative poses behind the navigator's time, applied by
    /// rolling back.
    pub aiding_late_applied: u64,
    /// … and those older than the history (or non-finite), not applied.
    pub aiding_late_dropped: u64,
    /// Measurements dropped from the history because it was full (then a rollback
    /// would miss them: the history is sized so that this stays 0).
    pub history_overflow: u64,
}

/// A ring of fixed capacity (allocated once).
#[derive(Debug, Clone)]
struct Ring<T> {
    buf: Vec<T>,
    head: usize,
    len: usize,
}

impl<T: Clone> Ring<T> {
    fn new(cap: usize, fill: T) -> Self {
        Self {
            buf: vec![fill; cap.max(1)],
            head: 0,
            len: 0,
        }
    }
    fn cap(&self) -> usize {
        self.buf.len()
    }
    fn idx(&self, i: usize) -> usize {
        (self.head + i) % self.cap()
    }
    fn get(&self, i: usize) -> &T {
        &self.buf[self.idx(i)]
    }
    fn get_mut(&mut self, i: usize) -> &mut T {
        let k = self.idx(i);
        &mut self.buf[k]
    }
    /// The slot after the last, overwriting the oldest when full.
    fn push_slot(&mut self) -> &mut T {
        if self.len == self.cap() {
            self.head = (self.head + 1) % self.cap();
            self.len -= 1;
        }
        let k = self.idx(self.len);
        self.len += 1;
        &mut self.buf[k]
    }
    fn pop_front(&mut self) {
        if self.len > 0 {
            self.head = (self.head + 1) % self.cap();
            self.len -= 1;
        }
    }
    fn truncate(&mut self, len: usize) {
        self.len = self.len.min(len);
    }
}

/// A copy of the navigator after IMU interval number `imu_count` (counted from the
/// start), at navigator time `t`.
#[derive(Debug, Clone)]
struct Snapshot {
    nav: Navigator,
    imu_count: u64,
    t: f64,
}

/// A measurement in the history, applied at its time of validity.
#[derive(Debug, Clone, Copy)]
enum Meas {
    Gnss(GnssFix),
    Dmi(DmiReading),
    /// A relative pose ending at its `t1` (applied before the clone of that epoch).
    Vision(RelativePose),
    /// A frame epoch: clone the pose for the relative pose that starts here.
    CameraEpoch(f64),
}

impl Meas {
    fn t(&self) -> f64 {
        match self {
            Meas::Gnss(f) => f.t,
            Meas::Dmi(d) => d.t,
            Meas::Vision(v) => v.t1,
            Meas::CameraEpoch(t) => *t,
        }
    }

    /// Order at equal times: the offline replay's (`app::replay`).
    fn rank(&self) -> u8 {
        match self {
            Meas::Gnss(_) => 0,
            Meas::Dmi(_) => 1,
            Meas::Vision(_) => 2,
            Meas::CameraEpoch(_) => 3,
        }
    }

    /// Sorts strictly after `other` in the history.
    fn sorts_after(&self, other: &Meas) -> bool {
        self.t() > other.t() || (self.t() == other.t() && self.rank() > other.rank())
    }
}

/// A message received, not yet due by arrival order.
#[derive(Debug, Clone, Copy)]
enum Incoming {
    Gnss(GnssMsg),
    Aiding(Meas),
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    arrival_ns: i64,
    /// Ties of arrival: the topic order of the loop (GNSS, DMI, relpose).
    kind: u8,
    msg: Incoming,
}

impl Pending {
    fn key(&self) -> (i64, u8) {
        (self.arrival_ns, self.kind)
    }
}

/// The fusion core: feed it bus messages in arrival order.
#[derive(Debug)]
pub struct Fusion {
    nav: Navigator,
    cfg: FusionConfig,
    period: f64,
    /// Intervals integrated so far; `imu` holds the most recent ones.
    imu_count: u64,
    imu: Ring<ImuSample>,
    snapshots: Ring<Snapshot>,
    /// Accepted measurements within the history, sorted by time of validity (and
    /// [`Meas::rank`] at equal times).
    meas: Ring<Meas>,
    /// Received, not yet due by arrival order; sorted by arrival.
    pending: Ring<Pending>,
    /// Time of the earliest late aiding measurement accepted since the last IMU
    /// sample: one rollback for all of them, before that sample.
    rollback_to: f64,
    /// Samples in the stationarity detector's window.
    detector_samples: usize,
    /// Navigator time (end of the last interval), and the last IMU message's time.
    t_nav: f64,
    last_imu_t: f64,
    week: u32,
    seq: u64,
    pub stats: FusionStats,
}

/// Time tolerance for "at an epoch" [s] (as the offline timeline).
const TOL: f64 = 1e-6;
/// Messages that can wait for IMU before the oldest is dropped: a full IMU queue (2048
/// samples, 10 s at 200 Hz) of fixes and DMI readings at up to 100 Hz each and frames,
/// so a replay at full speed never overflows it (an overflow would make the output
/// depend on thread timing).
const PENDING: usize = 4096;
/// History slots per second of history: DMI at 100 Hz, GNSS up to 20 Hz, two camera
/// messages per frame at up to 10 frames/s, with room to spare.
const MEAS_PER_S: f64 = 200.0;

impl Fusion {
    pub fn new(params: FilterParams, cfg: FusionConfig) -> Self {
        let period = params.imu_dt;
        let epochs = (cfg.history_s / period).ceil() as usize + cfg.snapshot_every + 2;
        let nav = Navigator::new(params.clone());
        let snap = Snapshot {
            nav: nav.clone(),
            imu_count: 0,
            t: f64::NEG_INFINITY,
        };
        Self {
            cfg,
            period,
            imu_count: 0,
            imu: Ring::new(epochs, ImuSample::zero(0.0, period)),
            snapshots: Ring::new(epochs / cfg.snapshot_every.max(1) + 2, snap),
            // The history reaches 1 s behind the oldest snapshot (see `evict`).
            meas: Ring::new(
                ((cfg.history_s + 2.0) * MEAS_PER_S).ceil() as usize + 64,
                Meas::CameraEpoch(0.0),
            ),
            pending: Ring::new(
                PENDING,
                Pending {
                    arrival_ns: 0,
                    kind: 0,
                    msg: Incoming::Aiding(Meas::CameraEpoch(0.0)),
                },
            ),
            rollback_to: f64::INFINITY,
            detector_samples: (params.zupt_detector.window_s / period).ceil() as usize + 1,
            nav,
            t_nav: f64::NEG_INFINITY,
            last_imu_t: f64::NEG_INFINITY,
            week: 0,
            seq: 0,
            stats: FusionStats::default(),
        }
    }

    pub fn navigator(&self) -> &Navigator {
        &self.nav
    }

    pub fn nav_stats(&self) -> &NavStats {
        &self.nav.stats
    }

    /// GPS week of the last fix (0 before any).
    pub fn week(&self) -> u32 {
        self.week
    }

    /// Bytes of the buffered states (snapshots, intervals, history), for the log.
    pub fn buffer_bytes(&self) -> usize {
        // A snapshot's heap part: the stationarity detector's window of (f_b, ω_b).
        let det = self.detector_samples * 2 * std::mem::size_of::<nalgebra::Vector3<f64>>();
        self.snapshots.cap() * (std::mem::size_of::<Snapshot>() + det)
            + self.imu.cap() * std::mem::size_of::<ImuSample>()
            + self.meas.cap() * std::mem::size_of::<Meas>()
            + self.pending.cap() * std::mem::size_of::<Pending>()
    }

    /// Snapshots kept and the history they span [s].
    pub fn history(&self) -> (usize, f64) {
        (self.snapshots.cap(), self.cfg.history_s)
    }

    /// Takes a GNSS fix; it is applied when an IMU sample that arrived after it comes.
    pub fn on_gnss(&mut self, m: &GnssMsg) {
        self.stats.gnss_received += 1;
        self.queue(m.arrival_ns, 0, Incoming::Gnss(*m));
    }

    /// Takes a DMI reading (its latch time is its time of validity).
    pub fn on_dmi(&mut self, m: &DmiMsg) {
        self.stats.dmi_received += 1;
        let r = DmiReading {
            t: crate::gpstime::GpsTime::from_unix_ns(m.t_unix_ns, self.cfg.leap_seconds).sow,
            ticks: m.ticks,
            fault: m.fault != 0,
        };
        self.queue(m.arrival_ns, 1, Incoming::Aiding(Meas::Dmi(r)));
    }

    /// Takes a relative pose: the pose is cloned at its `t0`, and it is applied at
    /// its `t1` against that clone. A pose whose status carries nothing usable is
    /// counted and dropped, clone included (as the offline replay skips the row).
    pub fn on_relpose(&mut self, m: &RelPoseMsg) {
        self.stats.relposes_received += 1;
        match m.relative_pose() {
            Some(r) => self.queue(m.arrival_ns, 2, Incoming::Aiding(Meas::Vision(r))),
            None => self.stats.relposes_unusable += 1,
        }
    }

    /// Into the pending queue, sorted by arrival (stable: one topic's messages keep
    /// their order), so that the order does not depend on which topic the loop
    /// happened to drain first.
    fn queue(&mut self, arrival_ns: i64, kind: u8, msg: Incoming) {
        if self.pending.len == self.pending.cap() {
            self.stats.pending_overflow += 1;
        }
        let p = Pending {
            arrival_ns,
            kind,
            msg,
        };
        let mut i = self.pending.len;
        *self.pending.push_slot() = p;
        i = i.min(self.pending.len - 1);
        while i > 0 && self.pending.get(i - 1).key() > p.key() {
            let prev = *self.pending.get(i - 1);
            *self.pending.get_mut(i) = prev;
            i -= 1;
        }
        *self.pending.get_mut(i) = p;
    }

    /// Takes an IMU message: applies the measurements that arrived before it,
    /// integrates it, and returns the solution of its epoch (once aligned).
    pub fn on_imu(&mut self, m: &ImuMsg) -> Option<NavMsg> {
        self.stats.imu_messages += 1;
        while self.pending.len > 0 && self.pending.get(0).arrival_ns < m.arrival_ns {
            let p = *self.pending.get(0);
            self.pending.pop_front();
            match p.msg {
                Incoming::Gnss(g) => self.accept(&g),
                Incoming::Aiding(a) => self.accept_aiding(a),
            }
        }
        self.roll_back_for_aiding();
        let mut s = m.sample();
        let finite = s.t.is_finite()
            && s.dt > 0.0
            && s.dt.is_finite()
            && s.dtheta_b
                .iter()
                .chain(s.dvel_b.iter())
                .all(|x| x.is_finite());
        if !finite || s.t <= self.last_imu_t {
            self.stats.imu_refused += 1;
            return None;
        }
        // Intervals that do not join up (the link's clock restarted): bridge the gap as
        // the driver bridges lost frames, by holding this interval's increments over it.
        if self.last_imu_t.is_finite() {
            let start = s.t - s.dt;
            let gap = start - self.last_imu_t;
            if gap.abs() > 0.5 * self.period {
                let dt = s.t - self.last_imu_t;
                let k = dt / s.dt;
                self.stats.imu_missed += ((dt / self.period).round() as u64).saturating_sub(1);
                s = ImuSample {
                    t: s.t,
                    dt,
                    dtheta_b: s.dtheta_b * k,
                    dvel_b: s.dvel_b * k,
                };
            } else if m.lost_before > 0 {
                self.stats.imu_missed += u64::from(m.lost_before);
            }
        }
        if self.imu_count == 0 {
            // The state before the first interval, for fixes at the very start.
            self.t_nav = s.t - s.dt;
            self.snapshot();
        }
        self.last_imu_t = s.t;
        // Keep the interval, then integrate it.
        *self.imu.push_slot() = s;
        self.advance(&s);
        self.imu_count += 1;
        if self
            .imu_count
            .is_multiple_of(self.cfg.snapshot_every as u64)
        {
            self.snapshot();
        }
        self.evict();
        let sol = self.nav.solution()?;
        let mut out = NavMsg::from_solution(&sol, self.week);
        out.seq = self.seq;
        out.imu_arrival_ns = m.arrival_ns;
        out.imu_read_mono_ns = m.read_mono_ns;
        self.seq += 1;
        self.stats.solutions += 1;
        Some(out)
    }

    /// Integrates `s`, applying the measurements due inside it at their own time
    /// (the offline timeline's rules).
    fn advance(&mut self, s: &ImuSample) {
        let start = s.t - s.dt;
        let mut rest = *s;
        // Measurements not applied yet are those at or after `start - TOL`.
        let mut i = self.first_meas_from(start - TOL);
        while i < self.meas.len {
            let f = *self.meas.get(i);
            let t = f.t();
            if t <= rest.t - rest.dt + TOL {
                self.apply(&f);
            } else if t < rest.t - TOL {
                let (a, b) = rest.split_at(t);
                self.nav.push_imu(&a);
                self.apply(&f);
                rest = b;
            } else {
                break;
            }
            i += 1;
        }
        self.nav.push_imu(&rest);
        self.t_nav = s.t;
    }

    fn apply(&mut self, m: &Meas) {
        match m {
            Meas::Gnss(f) => self.nav.push_gnss(f),
            Meas::Dmi(d) => self.nav.push_dmi(d),
            Meas::Vision(v) => self.nav.push_relative_pose(v),
            Meas::CameraEpoch(_) => self.nav.push_camera_epoch(),
        }
    }

    fn first_meas_from(&self, t: f64) -> usize {
        // From the back: the measurements still due are the most recent ones.
        let mut i = self.meas.len;
        while i > 0 && self.meas.get(i - 1).t() >= t {
            i -= 1;
        }
        i
    }

    /// The last snapshot at or before `t`.
    fn snapshot_before(&self, t: f64) -> Option<usize> {
        (0..self.snapshots.len)
            .rev()
            .find(|&i| self.snapshots.get(i).t <= t + TOL)
    }

    /// A DMI reading or relative pose due by arrival: into the sorted history (a
    /// relative pose with the clone at its `t0`); if its time has passed, a rollback
    /// before the next interval (one for all that came with it: none of them changes
    /// what the GNSS decimation checks).
    fn accept_aiding(&mut self, a: Meas) {
        // The earliest time it changes: a relative pose's clone epoch.
        let t = match &a {
            Meas::Vision(v) => v.t0,
            other => other.t(),
        };
        if !(t.is_finite() && a.t().is_finite()) {
            self.stats.aiding_late_dropped += 1;
            return;
        }
        let late = t < self.t_nav - TOL;
        if late && self.snapshot_before(t).is_none() {
            self.stats.aiding_late_dropped += 1;
            return;
        }
        if let Meas::Vision(v) = &a {
            let epoch = Meas::CameraEpoch(v.t0);
            // The clone of the pose before (whose t1 this t0 is) comes once.
            let known = (0..self.meas.len)
                .rev()
                .any(|i| matches!(self.meas.get(i), Meas::CameraEpoch(t) if *t == v.t0));
            if !known {
                self.insert_meas(epoch);
            }
        }
        self.insert_meas(a);
        if late {
            self.stats.aiding_late_applied += 1;
            self.rollback_to = self.rollback_to.min(t);
        }
    }

    fn roll_back_for_aiding(&mut self) {
        let t = std::mem::replace(&mut self.rollback_to, f64::INFINITY);
        if t < self.t_nav - TOL
            && let Some(i) = self.snapshot_before(t)
        {
            self.rollback(i);
        }
    }

    /// A fix due by arrival: into the sorted history, and applied now if its time has
    /// passed.
    fn accept(&mut self, g: &GnssMsg) {
        let f = g.fix();
        if !(f.t.is_finite() && f.pos.lat.is_finite() && f.pos.lon.is_finite()) {
            self.stats.late_dropped += 1;
            return;
        }
        if g.week > 0 {
            self.week = g.week;
        }
        // Already integrated past it: roll back to the last snapshot before it.
        let late = f.t < self.t_nav - TOL;
        let snap = if late {
            match self.snapshot_before(f.t) {
                Some(i) => Some(i),
                None => {
                    self.stats.late_dropped += 1;
                    return;
                }
            }
        } else {
            None
        };
        self.insert_meas(Meas::Gnss(f));
        if let Some(i) = snap {
            // Kept in the history (an earlier rollback re-applies it), but a fix the
            // navigator would decimate needs no rollback now.
            if self.nav.decimates_late_fix(f.t) {
                self.stats.late_decimated += 1;
                return;
            }
            self.stats.late_applied += 1;
            self.rollback(i);
        }
    }

    fn insert_meas(&mut self, f: Meas) {
        // Sorted insert from the back (measurements come nearly in order).
        if self.meas.len == self.meas.cap() {
            self.meas.pop_front();
            self.stats.history_overflow += 1;
        }
        let mut i = self.meas.len;
        *self.meas.push_slot() = f;
        while i > 0 && self.meas.get(i - 1).sorts_after(&f) {
            let prev = *self.meas.get(i - 1);
            *self.meas.get_mut(i) = prev;
            i -= 1;
        }
        *self.meas.get_mut(i) = f;
    }

    /// Restores snapshot `i` and re-integrates the intervals after it.
    fn rollback(&mut self, i: usize) {
        let (count, t) = {
            let s = self.snapshots.get(i);
            (s.imu_count, s.t)
        };
        let mode_before = self.nav.mode();
        self.nav.clone_from(&self.snapshots.get(i).nav);
        // The events of the re-run were logged the first time through.
        self.nav.set_quiet(true);
        self.t_nav = t;
        // Snapshots after `i` are retaken as the intervals are re-integrated.
        self.snapshots.truncate(i + 1);
        let behind = (self.imu_count - count) as usize;
        let first = self.imu.len - behind;
        for k in first..self.imu.len {
            let s = *self.imu.get(k);
            self.advance(&s);
            self.stats.reintegrated += 1;
            let n = count + (k - first) as u64 + 1;
            if n.is_multiple_of(self.cfg.snapshot_every as u64) {
                self.snapshot_at(n);
            }
        }
        self.nav.set_quiet(false);
        let mode = self.nav.mode();
        if mode != mode_before {
            tracing::info!(
                t = self.t_nav,
                from = mode_before.as_str(),
                to = mode.as_str(),
                "navigation mode change (a late measurement re-applied)"
            );
        }
    }

    fn snapshot(&mut self) {
        self.snapshot_at(self.imu_count);
    }

    fn snapshot_at(&mut self, imu_count: u64) {
        let t = self.t_nav;
        let slot = self.snapshots.push_slot();
        slot.nav.clone_from(&self.nav);
        slot.imu_count = imu_count;
        slot.t = t;
    }

    /// Drops buffered intervals, snapshots and measurements older than the history.
    fn evict(&mut self) {
        // Keep only intervals after the oldest snapshot (they are re-integrated from it).
        if let Some(oldest) = (self.snapshots.len > 0).then(|| self.snapshots.get(0).imu_count) {
            let keep = (self.imu_count - oldest) as usize;
            while self.imu.len > keep {
                self.imu.pop_front();
            }
        }
        // Intervals must reach back to the oldest snapshot: drop snapshots the interval
        // ring no longer covers.
        while self.snapshots.len > 0
            && (self.imu_count - self.snapshots.get(0).imu_count) as usize > self.imu.cap()
        {
            self.snapshots.pop_front();
        }
        let horizon = self.t_nav - self.cfg.history_s;
        while self.snapshots.len > 1 && self.snapshots.get(1).t < horizon {
            self.snapshots.pop_front();
        }
        let oldest_t = if self.snapshots.len > 0 {
            self.snapshots.get(0).t
        } else {
            self.t_nav
        };
        while self.meas.len > 0 && self.meas.get(0).t() < oldest_t - 1.0 {
            self.meas.pop_front();
        }
    }
}

#[cfg(test)]
mod tests;
