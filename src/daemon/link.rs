//! What the serial, CAN and camera drivers share: their link counters, how a
//! replayed source is paced, and how long a failed device waits before it is opened
//! again. `daemon::serial` re-exports [`LinkCounters`] and [`LinkSnapshot`].

use crate::bus::payload::link_state;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::time::Duration;

/// Wait between attempts to open a failed device (gpsd's `DEVICE_RECONNECT` idea):
/// an unplugged USB adapter or a downed interface comes back without a restart.
pub const RETRY_PERIOD: Duration = Duration::from_secs(2);

/// Counters of one device link, shared with the health reporter (relaxed atomics:
/// each is a statistic on its own, none orders anything; a reader may see them a few
/// bytes apart).
#[derive(Debug)]
pub struct LinkCounters {
    /// Bytes handed on (serial bytes, candump text, image bytes).
    pub bytes: AtomicU64,
    /// Reads that returned data (serial chunks, frames received).
    pub reads: AtomicU64,
    /// Successful opens.
    pub opens: AtomicU64,
    /// Successful opens after the link had been up once (opens − 1 once connected).
    pub reconnects: AtomicU64,
    /// Failed opens plus read errors and lost links.
    pub errors: AtomicU64,
    /// [`crate::bus::payload::mono_ns`] of the last read that returned data (0: never).
    pub last_rx_mono_ns: AtomicU64,
    /// One of [`link_state`]; `NOT_CONFIGURED` before the task starts and after it ends.
    pub state: AtomicU32,
}

/// A copy of [`LinkCounters`] at one moment.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkSnapshot {
    pub bytes: u64,
    pub reads: u64,
    pub opens: u64,
    pub reconnects: u64,
    pub errors: u64,
    pub last_rx_mono_ns: u64,
    pub state: u32,
}

impl Default for LinkCounters {
    fn default() -> Self {
        Self {
            bytes: AtomicU64::new(0),
            reads: AtomicU64::new(0),
            opens: AtomicU64::new(0),
            reconnects: AtomicU64::new(0),
            errors: AtomicU64::new(0),
            last_rx_mono_ns: AtomicU64::new(0),
            state: AtomicU32::new(link_state::NOT_CONFIGURED),
        }
    }
}

impl LinkCounters {
    pub fn set_state(&self, s: u32) {
        self.state.store(s, Ordering::Relaxed);
    }

    pub fn state(&self) -> u32 {
        self.state.load(Ordering::Relaxed)
    }

    pub fn snapshot(&self) -> LinkSnapshot {
        let r = Ordering::Relaxed;
        LinkSnapshot {
            bytes: self.bytes.load(r),
            reads: self.reads.load(r),
            opens: self.opens.load(r),
            reconnects: self.reconnects.load(r),
            errors: self.errors.load(r),
            last_rx_mono_ns: self.last_rx_mono_ns.load(r),
            state: self.state.load(r),
        }
    }

    /// Counts one read of `n` bytes at `mono_ns`.
    pub fn read(&self, n: usize, mono_ns: u64) {
        self.reads.fetch_add(1, Ordering::Relaxed);
        self.bytes.fetch_add(n as u64, Ordering::Relaxed);
        self.last_rx_mono_ns.store(mono_ns, Ordering::Relaxed);
    }

    pub(crate) fn add(c: &AtomicU64, n: u64) {
        c.fetch_add(n, Ordering::Relaxed);
    }

    /// Reads a counter (of this or a driver's own counters).
    pub fn get(c: &AtomicU64) -> u64 {
        c.load(Ordering::Relaxed)
    }
}

/// How a recorded source (candump log, capture) hands out its data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Pacing {
    /// As fast as the consumer takes it: tests and `georef replay`.
    #[default]
    AsFastAsPossible,
    /// At the recorded rate, from the recorded timestamps: to stand in for a device.
    RealTime,
}
