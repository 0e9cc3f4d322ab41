//! Reflective-tape event trigger over CAN, recorded and read as candump lines
//! ([`super::can`]). The MPSV fires one event per tape mark crossed; every system on
//! the van stamps it, so the event id ties their records together.
//!
//! # Frame layout
//!
//! Standard id [`EVENT_CAN_ID`] = `0x320`, DLC 8, little-endian:
//!
//! | bytes | type | meaning |
//! |---|---|---|
//! | 0–1 | `u16` | running event counter: +1 per mark crossed, wraps 65535 → 0 (the event "id") |
//! | 2–3 | `u16` | trigger age: time from the photo-eye's edge to sending this frame, in 10 µs units |
//! | 4 | `u8` | photo-eye channel |
//! | 5–7 | — | zero |
//!
//! Example: `can0 320#2A00C80001000000` — event 42, triggered 2.00 ms before sending,
//! channel 1.
//!
//! # Decoding
//!
//! Event time = receive time − trigger age − the configured bus latency. The 16-bit
//! counter is unwrapped into a `u32` id (the first frame's counter is taken as is);
//! a jump of `g` > 1 counts `g − 1` skipped ids (marks whose frames were lost, or
//! missed by the trigger), a repeated counter is a duplicate frame and is dropped.

use super::can::{CanFrame, CanId, CandumpReader};
use super::dmi::AGE_UNIT_NS;

/// CAN identifier of the tape-event frame (standard, 11-bit).
pub const EVENT_CAN_ID: u16 = 0x320;

/// The content of one event frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventFrame {
    pub counter: u16,
    /// Trigger age [10 µs].
    pub age_10us: u16,
    pub channel: u8,
}

impl EventFrame {
    /// The 8 data bytes.
    pub fn encode(&self) -> [u8; 8] {
        let c = self.counter.to_le_bytes();
        let a = self.age_10us.to_le_bytes();
        [c[0], c[1], a[0], a[1], self.channel, 0, 0, 0]
    }

    /// As a CAN frame with id 0x320.
    pub fn to_can(&self) -> CanFrame {
        CanFrame::new(CanId::Standard(EVENT_CAN_ID), &self.encode())
    }

    /// From the 8 data bytes (bytes 5–7 are not looked at).
    pub fn decode(d: &[u8; 8]) -> Self {
        Self {
            counter: u16::from_le_bytes([d[0], d[1]]),
            age_10us: u16::from_le_bytes([d[2], d[3]]),
            channel: d[4],
        }
    }
}

/// One tape-mark event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TapeEvent {
    /// Time the photo-eye saw the mark [ns since the Unix epoch, UTC].
    pub t_unix_ns: i64,
    /// Unwrapped event counter.
    pub id: u32,
    /// Photo-eye channel.
    pub channel: u8,
}

/// Counters of an [`EventDecoder`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EventStats {
    /// Events decoded.
    pub events: u64,
    /// Ids skipped by counter jumps.
    pub skipped_ids: u64,
    /// Repeated counters, dropped.
    pub duplicates: u64,
    /// Frames with the event id but a DLC other than 8, dropped.
    pub wrong_dlc: u64,
    /// Frames with nonzero reserved bytes 5–7 (decoded anyway).
    pub reserved_nonzero: u64,
    /// Frames with other ids, ignored.
    pub other_ids: u64,
    /// candump lines rejected, and overlong lines.
    pub malformed_lines: u64,
}

/// The tape-event decoder: CAN frames (or candump bytes) → [`TapeEvent`]s.
#[derive(Debug, Clone, Default)]
pub struct EventDecoder {
    /// Bus latency from the start of transmission to the receive stamp [ns].
    pub bus_latency_ns: i64,
    last: Option<(u16, u32)>,
    reader: CandumpReader,
    pub stats: EventStats,
}

impl EventDecoder {
    pub fn new(bus_latency_ns: i64) -> Self {
        Self {
            bus_latency_ns,
            ..Self::default()
        }
    }

    /// Decodes one CAN frame received at `rx_unix_ns`.
    pub fn frame(&mut self, rx_unix_ns: i64, f: &CanFrame) -> Option<TapeEvent> {
        if f.id != CanId::Standard(EVENT_CAN_ID) {
            self.stats.other_ids += 1;
            return None;
        }
        if f.dlc != 8 {
            self.stats.wrong_dlc += 1;
            return None;
        }
        if f.data[5..8] != [0, 0, 0] {
            self.stats.reserved_nonzero += 1;
        }
        let e = EventFrame::decode(&f.data);
        let id = match self.last {
            None => u32::from(e.counter),
            Some((counter, id)) => {
                let gap = e.counter.wrapping_sub(counter);
                if gap == 0 {
                    self.stats.duplicates += 1;
                    return None;
                }
                self.stats.skipped_ids += u64::from(gap - 1);
                id.wrapping_add(u32::from(gap))
            }
        };
        self.last = Some((e.counter, id));
        self.stats.events += 1;
        Some(TapeEvent {
            t_unix_ns: rx_unix_ns
                .saturating_sub(i64::from(e.age_10us) * AGE_UNIT_NS)
                .saturating_sub(self.bus_latency_ns),
            id,
            channel: e.channel,
        })
    }

    /// Feeds candump bytes received at `log_time_ns`; calls `on_event` per event.
    pub fn push(&mut self, log_time_ns: i64, bytes: &[u8], mut on_event: impl FnMut(TapeEvent)) {
        let mut reader = std::mem::take(&mut self.reader);
        reader.push(log_time_ns, bytes, |t, f| {
            if let Some(e) = self.frame(t, f) {
                on_event(e);
            }
        });
        self.stats.malformed_lines = reader.stats.malformed + reader.stats.overlong;
        self.reader = reader;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::can::CandumpLine;

    #[test]
    fn layout_is_as_documented() {
        let f = EventFrame {
            counter: 42,
            age_10us: 200,
            channel: 1,
        };
        let l = CandumpLine::new(None, "can0", f.to_can()).to_string();
        assert_eq!(l, "can0 320#2A00C80001000000");
        assert_eq!(EventFrame::decode(&f.encode()), f);
    }

    #[test]
    fn unwraps_and_counts_skips() {
        let mut d = EventDecoder::new(50_000);
        let mut got = Vec::new();
        for (k, counter) in [65534u16, 65535, 0, 0, 3, 4].into_iter().enumerate() {
            let f = EventFrame {
                counter,
                age_10us: 10,
                channel: 2,
            };
            let line = format!("{}\n", CandumpLine::new(None, "can0", f.to_can()));
            d.push(1_000_000 * k as i64, line.as_bytes(), |e| got.push(e));
        }
        let ids: Vec<u32> = got.iter().map(|e| e.id).collect();
        assert_eq!(ids, vec![65534, 65535, 65536, 65539, 65540]);
        assert_eq!(got[0].t_unix_ns, -100_000 - 50_000);
        assert!(got.iter().all(|e| e.channel == 2));
        assert_eq!(
            (d.stats.events, d.stats.skipped_ids, d.stats.duplicates),
            (5, 2, 1)
        );
        d.push(0, b"can0 320#01\ncan0 320#0100000000000001\n", |_| {});
        assert_eq!((d.stats.wrong_dlc, d.stats.reserved_nonzero), (1, 1));
    }
}
