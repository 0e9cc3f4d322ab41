//! Distance measuring instrument (wheel encoder) over CAN, recorded and read as
//! candump lines ([`super::can`]).
//!
//! # Frame layout
//!
//! Standard id [`DMI_CAN_ID`] = `0x310`, DLC 8, little-endian:
//!
//! | bytes | type | meaning |
//! |---|---|---|
//! | 0–3 | `i32` | cumulative signed tick count since the counter's reset, forward positive; wraps at ±2³¹ |
//! | 4–5 | `u16` | latch age: time from latching the counter to sending this frame, in 10 µs units (max 655.35 ms) |
//! | 6 | `u8` | sequence counter, +1 per frame, wraps 255 → 0 |
//! | 7 | `u8` | status: bit 0 last motion was reverse, bit 1 encoder fault, bit 2 counter was reset (set in the first frame after a reset only); bits 3–7 zero |
//!
//! Example: `can0 310#E8030000F4010700` — 1000 ticks, latched 5.00 ms before sending,
//! sequence 7, status 0.
//!
//! # Decoding
//!
//! * Sample time = receive time − latch age − the configured bus latency (the time
//!   from the start of transmission to the host's receive stamp).
//! * The 32-bit count is unwrapped into an `i64` by adding the wrapping difference
//!   between consecutive frames (valid while less than 2³¹ ticks, 2147 km at
//!   1000 ticks/m, pass between two frames).
//! * A sequence gap of `g` > 1 counts `g − 1` lost frames; because the count is
//!   cumulative, a lost frame loses a sample but no distance. A repeated sequence
//!   number (gap 0) is a duplicate and is dropped.
//! * On the reset bit the device's count restarted from 0: the unwrapped count
//!   continues from the last value before the reset (the motion between that frame
//!   and the reset is lost and cannot be known; the reset is counted).
//! * Frames with another id are other bus traffic (counted, ignored); id 0x310 with a
//!   DLC other than 8 is an error (counted, dropped).

use super::can::{CanFrame, CanId, CandumpReader};

/// CAN identifier of the DMI frame (standard, 11-bit).
pub const DMI_CAN_ID: u16 = 0x310;
/// Unit of the latch age [ns] (10 µs).
pub const AGE_UNIT_NS: i64 = 10_000;

/// Status bit: the last motion was in reverse.
pub const STATUS_REVERSE: u8 = 1 << 0;
/// Status bit: encoder fault (open line, quadrature error).
pub const STATUS_FAULT: u8 = 1 << 1;
/// Status bit: the counter was reset to 0 (first frame after the reset only).
pub const STATUS_RESET: u8 = 1 << 2;

/// The content of one DMI frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DmiFrame {
    /// Cumulative tick count (wrapping).
    pub count: i32,
    /// Latch age [10 µs].
    pub latch_age_10us: u16,
    /// Sequence counter.
    pub seq: u8,
    /// Status bits (`STATUS_*`).
    pub status: u8,
}

impl DmiFrame {
    /// The 8 data bytes.
    pub fn encode(&self) -> [u8; 8] {
        let c = self.count.to_le_bytes();
        let a = self.latch_age_10us.to_le_bytes();
        [c[0], c[1], c[2], c[3], a[0], a[1], self.seq, self.status]
    }

    /// As a CAN frame with id 0x310.
    pub fn to_can(&self) -> CanFrame {
        CanFrame::new(CanId::Standard(DMI_CAN_ID), &self.encode())
    }

    /// From the 8 data bytes.
    pub fn decode(d: &[u8; 8]) -> Self {
        Self {
            count: i32::from_le_bytes([d[0], d[1], d[2], d[3]]),
            latch_age_10us: u16::from_le_bytes([d[4], d[5]]),
            seq: d[6],
            status: d[7],
        }
    }
}

/// One decoded DMI sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DmiSample {
    /// Time the counter was latched [ns since the Unix epoch, UTC].
    pub t_unix_ns: i64,
    /// Unwrapped cumulative ticks since the decoder's first frame's zero.
    pub ticks: i64,
    /// The last motion was in reverse.
    pub reverse: bool,
    /// The encoder reports a fault: the count may be wrong.
    pub fault: bool,
}

/// Decoder settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DmiDecoderConfig {
    /// Encoder ticks per metre of travel (nominal; the filter estimates the scale).
    pub ticks_per_m: f64,
    /// Bus latency: from the start of the frame's transmission to the host's receive
    /// stamp [ns].
    pub bus_latency_ns: i64,
}

impl Default for DmiDecoderConfig {
    fn default() -> Self {
        Self {
            ticks_per_m: 1000.0,
            bus_latency_ns: 200_000,
        }
    }
}

/// Counters of a [`DmiDecoder`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DmiStats {
    /// DMI frames decoded into samples.
    pub frames: u64,
    /// Frames lost, from sequence gaps.
    pub lost: u64,
    /// Frames with a repeated sequence number, dropped.
    pub duplicates: u64,
    /// Counter resets seen.
    pub resets: u64,
    /// Frames with the fault bit.
    pub faults: u64,
    /// Frames with the DMI id but a DLC other than 8, dropped.
    pub wrong_dlc: u64,
    /// Frames with other ids (other traffic on the bus), ignored.
    pub other_ids: u64,
    /// Frames whose reserved status bits were set (decoded anyway).
    pub reserved_bits: u64,
    /// candump lines rejected, and overlong lines.
    pub malformed_lines: u64,
}

/// The DMI decoder: CAN frames (or candump bytes) → [`DmiSample`]s.
#[derive(Debug, Clone, Default)]
pub struct DmiDecoder {
    pub cfg: DmiDecoderConfig,
    last: Option<(i32, u8)>,
    ticks: i64,
    reader: CandumpReader,
    pub stats: DmiStats,
}

impl DmiDecoder {
    pub fn new(cfg: DmiDecoderConfig) -> Self {
        Self {
            cfg,
            ..Self::default()
        }
    }

    /// Distance [m] of a tick count with the nominal ticks per metre.
    pub fn distance_m(&self, ticks: i64) -> f64 {
        ticks as f64 / self.cfg.ticks_per_m
    }

    /// Decodes one CAN frame received at `rx_unix_ns`.
    pub fn frame(&mut self, rx_unix_ns: i64, f: &CanFrame) -> Option<DmiSample> {
        if f.id != CanId::Standard(DMI_CAN_ID) {
            self.stats.other_ids += 1;
            return None;
        }
        if f.dlc != 8 {
            self.stats.wrong_dlc += 1;
            return None;
        }
        let d = DmiFrame::decode(&f.data);
        if d.status & !(STATUS_REVERSE | STATUS_FAULT | STATUS_RESET) != 0 {
            self.stats.reserved_bits += 1;
        }
        let reset = d.status & STATUS_RESET != 0;
        match self.last {
            None => self.ticks = i64::from(d.count),
            Some((count, seq)) => {
                let gap = d.seq.wrapping_sub(seq);
                if gap == 0 {
                    self.stats.duplicates += 1;
                    return None;
                }
                self.stats.lost += u64::from(gap - 1);
                if reset {
                    self.ticks += i64::from(d.count);
                } else {
                    self.ticks += i64::from(d.count.wrapping_sub(count));
                }
            }
        }
        if reset {
            self.stats.resets += 1;
        }
        self.last = Some((d.count, d.seq));
        let fault = d.status & STATUS_FAULT != 0;
        if fault {
            self.stats.faults += 1;
        }
        self.stats.frames += 1;
        Some(DmiSample {
            // Saturating: a receive time near the i64 limits is garbage, not a panic.
            t_unix_ns: rx_unix_ns
                .saturating_sub(i64::from(d.latch_age_10us) * AGE_UNIT_NS)
                .saturating_sub(self.cfg.bus_latency_ns),
            ticks: self.ticks,
            reverse: d.status & STATUS_REVERSE != 0,
            fault,
        })
    }

    /// Feeds candump bytes received at `log_time_ns`; calls `on_sample` per sample.
    pub fn push(&mut self, log_time_ns: i64, bytes: &[u8], mut on_sample: impl FnMut(DmiSample)) {
        let mut reader = std::mem::take(&mut self.reader);
        reader.push(log_time_ns, bytes, |t, f| {
            if let Some(s) = self.frame(t, f) {
                on_sample(s);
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

    fn line(f: DmiFrame) -> String {
        format!("{}\n", CandumpLine::new(None, "can0", f.to_can()))
    }

    #[test]
    fn layout_is_as_documented() {
        let f = DmiFrame {
            count: 1000,
            latch_age_10us: 500,
            seq: 7,
            status: 0,
        };
        assert_eq!(line(f), "can0 310#E8030000F4010700\n");
        let neg = DmiFrame {
            count: -2,
            latch_age_10us: 0xABCD,
            seq: 255,
            status: STATUS_REVERSE | STATUS_RESET,
        };
        assert_eq!(
            neg.encode(),
            [0xFE, 0xFF, 0xFF, 0xFF, 0xCD, 0xAB, 0xFF, 0x05]
        );
        assert_eq!(DmiFrame::decode(&neg.encode()), neg);
    }

    #[test]
    fn unwraps_counts_gaps_resets_and_times() {
        let mut d = DmiDecoder::new(DmiDecoderConfig {
            ticks_per_m: 1000.0,
            bus_latency_ns: 100_000,
        });
        let mut out = Vec::new();
        let frames = [
            (i32::MAX - 10, 250u8, 0u8),
            (i32::MIN + 5, 251, 0),             // wrapped: +16
            (i32::MIN + 5, 251, 0),             // duplicate
            (i32::MIN + 105, 0, 0),             // 4 lost (252..=255), +100
            (i32::MIN + 55, 1, STATUS_REVERSE), // reversing: −50
            (20, 2, STATUS_RESET),              // reset: +20 from the last value
            (30, 3, STATUS_FAULT),              // +10
        ];
        let mut bytes = Vec::new();
        for (count, seq, status) in frames {
            bytes.extend_from_slice(
                line(DmiFrame {
                    count,
                    latch_age_10us: 30,
                    seq,
                    status,
                })
                .as_bytes(),
            );
        }
        bytes.extend_from_slice(b"can0 123#00\ncan0 310#0011\nnot a frame\n");
        d.push(10_000_000, &bytes, |s| out.push(s));
        let ticks: Vec<i64> = out.iter().map(|s| s.ticks - out[0].ticks).collect();
        assert_eq!(ticks, vec![0, 16, 116, 66, 86, 96]);
        assert!(out[3].reverse && !out[2].reverse && out[5].fault);
        assert!(
            out.iter()
                .all(|s| s.t_unix_ns == 10_000_000 - 300_000 - 100_000)
        );
        let s = d.stats;
        assert_eq!(
            (s.frames, s.lost, s.duplicates, s.resets, s.faults),
            (6, 4, 1, 1, 1)
        );
        assert_eq!((s.other_ids, s.wrong_dlc, s.malformed_lines), (1, 1, 1));
        assert_eq!(d.distance_m(1500), 1.5);
    }
}
