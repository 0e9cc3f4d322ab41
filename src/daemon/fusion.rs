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
//! Order of application: measurements are taken in the order they arrived
//! (`arrival_ns`), and one that arrived before an IMU sample is applied before that
//! sample is integrated. That order is in the data (the capture's log times), so a
//! replay gives the same output every time, at any speed.
//!
//! Nothing here allocates after [`Fusion::new`], locks or does I/O: the rings are
//! allocated once and snapshots are restored with `clone_from`.

use crate::bus::{GnssMsg, ImuMsg, NavMsg};
use crate::config::FilterParams;
use crate::fusion::{NavStats, Navigator};
use crate::ins::ImuSample;
use crate::measurement::GnssFix;

/// Sizing of the buffered states.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionConfig {
    /// How far back a late measurement can still be applied at its own time [s]. NMEA
    /// fixes arrive 50–300 ms after their epoch; more is a receiver fault.
    pub history_s: f64,
    /// IMU epochs between snapshots: a rollback re-integrates at most this many plus
    /// the measurement's age.
    pub snapshot_every: usize,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            history_s: 1.0,
            snapshot_every: 4,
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
    /// Accepted measurements within the history, sorted by time of validity.
    meas: Ring<GnssFix>,
    /// Received, not yet due by arrival order.
    pending: Ring<GnssMsg>,
    /// Navigator time (end of the last interval), and the last IMU message's time.
    t_nav: f64,
    last_imu_t: f64,
    week: u32,
    seq: u64,
    pub stats: FusionStats,
}

/// Time tolerance for "at an epoch" [s] (as the offline timeline).
const TOL: f64 = 1e-6;
/// Fixes that can wait for IMU before the oldest is dropped: a full IMU queue (2048
/// samples, 10 s at 200 Hz) of fixes at up to 100 Hz, so a replay at full speed never
/// overflows it (an overflow would make the output depend on thread timing).
const PENDING: usize = 1024;

impl Fusion {
    pub fn new(params: FilterParams, cfg: FusionConfig) -> Self {
        let period = params.imu_dt;
        let epochs = (cfg.history_s / period).ceil() as usize + cfg.snapshot_every + 2;
        let nav = Navigator::new(params);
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
            meas: Ring::new(
                256,
                GnssFix::position(
                    0.0,
                    crate::earth::Geodetic::new(0.0, 0.0, 0.0),
                    nalgebra::Vector3::zeros(),
                ),
            ),
            pending: Ring::new(PENDING, GnssMsg::default()),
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

    /// Takes a GNSS fix; it is applied when an IMU sample that arrived after it comes.
    pub fn on_gnss(&mut self, m: &GnssMsg) {
        self.stats.gnss_received += 1;
        if self.pending.len == self.pending.cap() {
            self.stats.pending_overflow += 1;
        }
        *self.pending.push_slot() = *m;
    }

    /// Takes an IMU message: applies the fixes that arrived before it, integrates it,
    /// and returns the solution of its epoch (once aligned).
    pub fn on_imu(&mut self, m: &ImuMsg) -> Option<NavMsg> {
        self.stats.imu_messages += 1;
        while self.pending.len > 0 && self.pending.get(0).arrival_ns < m.arrival_ns {
            let g = *self.pending.get(0);
            self.pending.pop_front();
            self.accept(&g);
        }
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
            if f.t <= rest.t - rest.dt + TOL {
                self.nav.push_gnss(&f);
            } else if f.t < rest.t - TOL {
                let (a, b) = rest.split_at(f.t);
                self.nav.push_imu(&a);
                self.nav.push_gnss(&f);
                rest = b;
            } else {
                break;
            }
            i += 1;
        }
        self.nav.push_imu(&rest);
        self.t_nav = s.t;
    }

    fn first_meas_from(&self, t: f64) -> usize {
        (0..self.meas.len)
            .find(|&i| self.meas.get(i).t >= t)
            .unwrap_or(self.meas.len)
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
            match (0..self.snapshots.len)
                .rev()
                .find(|&i| self.snapshots.get(i).t <= f.t + TOL)
            {
                Some(i) => Some(i),
                None => {
                    self.stats.late_dropped += 1;
                    return;
                }
            }
        } else {
            None
        };
        self.insert_meas(f);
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

    fn insert_meas(&mut self, f: GnssFix) {
        // Sorted insert from the back (fixes come nearly in order).
        if self.meas.len == self.meas.cap() {
            self.meas.pop_front();
        }
        let mut i = self.meas.len;
        *self.meas.push_slot() = f;
        while i > 0 && self.meas.get(i - 1).t > f.t {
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
                "navigation mode change (a late fix re-applied)"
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
        while self.meas.len > 0 && self.meas.get(0).t < oldest_t - 1.0 {
            self.meas.pop_front();
        }
    }
}

#[cfg(test)]
mod tests;
