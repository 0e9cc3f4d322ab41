//! What the CAN and camera drivers share: their link counters, how a replayed
//! source is paced, and how long a failed device waits before it is opened again.
//!
//! [`LinkCounters`] has the field names of the serial drivers' counters
//! (`daemon::serial`), written separately; the two are meant to become one type.

use crate::bus::payload::link_state;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::time::Duration;

/// Wait between attempts to open a failed device (gpsd's `DEVICE_RECONNECT` idea):
/// an unplugged USB adapter or a downed interface comes back without a restart.
pub const RETRY_PERIOD: Duration = Duration::from_secs(2);

/// Counters of one device link, shared with the health reporter (relaxed atomics:
/// each is a statistic on its own, none orders anything).
#[derive(Debug)]
pub struct LinkCounters {
    /// Bytes handed on (candump text, image bytes).
    pub bytes: AtomicU64,
    /// Successful reads (frames received).
    pub reads: AtomicU64,
    /// Successful opens.
    pub opens: AtomicU64,
    /// Opens after a failure of an open link.
    pub reconnects: AtomicU64,
    /// Failed opens and read errors.
    pub errors: AtomicU64,
    /// [`crate::bus::payload::mono_ns`] of the last read (0: never).
    pub last_rx_mono_ns: AtomicU64,
    /// One of [`link_state`].
    pub state: AtomicU32,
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
