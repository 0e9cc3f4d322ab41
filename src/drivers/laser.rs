//! The laser profile system's serial protocol: the bumper and rear height lasers
//! (the MPSV's, the seed's §1.3.4), one frame per sample of every channel.
//!
//! Frame (little-endian), `12 + 2n + 2` bytes for `n` channels:
//!
//! | bytes | field |
//! |---|---|
//! | 0–1 | sync `0xA5 0x5A` |
//! | 2 | frame type `0x4C` (`'L'`) |
//! | 3 | channel count n (1 ≤ n ≤ [`MAX_CHANNELS`]) |
//! | 4–7 | sample counter (u32, wraps) |
//! | 8–11 | device clock [µs] (u32, wraps; informational) |
//! | 12… | n ranges, u16 in [`RANGE_UNIT_M`] (20 µm: 0–1.31 m), `0xFFFF` = no return |
//! | last 2 | CRC-16/CCITT-FALSE over bytes 2 … 11 + 2n |
//!
//! The decoder hunts for the sync, checks the type, the count and the CRC, and on any
//! failure drops one byte and hunts again, so garbage, truncated frames and bytes
//! split across reads at any point cost only the frames they touch. Its buffer never
//! holds more than one frame. Sample counter gaps are counted as lost frames.

use serde::{Deserialize, Serialize};

pub const SYNC: [u8; 2] = [0xA5, 0x5A];
pub const FRAME_TYPE: u8 = 0x4C;
pub const MAX_CHANNELS: usize = 8;
/// One range count [m].
pub const RANGE_UNIT_M: f64 = 20e-6;
/// The count that means "no return".
pub const NO_RETURN: u16 = 0xFFFF;

const CCITT: crc::Crc<u16> = crc::Crc::<u16>::new(&crc::CRC_16_IBM_3740);

/// Length of a frame with `n` channels [bytes].
pub fn frame_len(n: usize) -> usize {
    12 + 2 * n + 2
}

/// One laser as installed: where it sits and where it points, in the IMU body
/// frame (x forward, y right, z down).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaserChannel {
    /// The seed's name: `RL`, `ML`, `LL'`, `LL` (bumper, right to left), `rear`.
    pub name: String,
    /// Origin of the range (the laser's window) in the body frame [m].
    pub mount_b_m: [f64; 3],
    /// Unit beam direction in the body frame (nominally straight down, +z).
    pub beam_b: [f64; 3],
    /// Whether the channel is on the front bumper (the cross-slope lasers).
    pub bumper: bool,
}

/// A sample of every channel as sent.
#[derive(Debug, Clone, PartialEq)]
pub struct LaserFrame {
    pub counter: u32,
    pub device_us: u32,
    /// Range along each beam [m]; `None`: no return.
    pub ranges_m: Vec<Option<f64>>,
}

/// Encodes `f` (ranges rounded to the count; out-of-range values are sent as no
/// return). At most [`MAX_CHANNELS`] channels are sent.
pub fn encode(f: &LaserFrame) -> Vec<u8> {
    let n = f.ranges_m.len().min(MAX_CHANNELS);
    let mut b = Vec::with_capacity(frame_len(n));
    b.extend_from_slice(&SYNC);
    b.push(FRAME_TYPE);
    b.push(n as u8);
    b.extend_from_slice(&f.counter.to_le_bytes());
    b.extend_from_slice(&f.device_us.to_le_bytes());
    for r in &f.ranges_m[..n] {
        let c = match r {
            Some(r) if r.is_finite() && *r >= 0.0 => {
                let c = (r / RANGE_UNIT_M).round();
                if c < f64::from(NO_RETURN) {
                    c as u16
                } else {
                    NO_RETURN
                }
            }
            _ => NO_RETURN,
        };
        b.extend_from_slice(&c.to_le_bytes());
    }
    let crc = CCITT.checksum(&b[2..]);
    b.extend_from_slice(&crc.to_le_bytes());
    b
}

/// Decoder counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LaserStats {
    pub frames: u64,
    /// Frames missing from the sample counter's sequence.
    pub lost: u64,
    pub crc_errors: u64,
    /// Bytes skipped while hunting for a frame.
    pub skipped_bytes: u64,
    /// Ranges sent as "no return".
    pub no_return: u64,
}

/// A decoded frame with its host receive time.
#[derive(Debug, Clone, PartialEq)]
pub struct LaserReading {
    pub log_time_ns: u64,
    pub frame: LaserFrame,
}

/// Stream decoder (see the module doc).
#[derive(Debug, Default)]
pub struct LaserDecoder {
    buf: Vec<u8>,
    last_counter: Option<u32>,
    pub stats: LaserStats,
}

impl LaserDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds bytes received at `log_time_ns`; `out` gets every complete frame.
    pub fn push(&mut self, data: &[u8], log_time_ns: u64, mut out: impl FnMut(LaserReading)) {
        for &byte in data {
            self.buf.push(byte);
            self.scan(log_time_ns, &mut out);
        }
    }

    /// Bytes held back, waiting for the rest of a frame (less than one frame).
    pub fn pending(&self) -> usize {
        self.buf.len()
    }

    /// Drops the first byte of the buffer (hunting), counted.
    fn skip(&mut self) {
        self.buf.remove(0);
        self.stats.skipped_bytes += 1;
    }

    fn scan(&mut self, log_time_ns: u64, out: &mut impl FnMut(LaserReading)) {
        loop {
            // Hunt: the buffer must start with (a prefix of) a valid header.
            match self.buf.len() {
                0 => return,
                1 if self.buf[0] != SYNC[0] => self.skip(),
                1 => return,
                2 | 3 if self.buf[..2] != SYNC => self.skip(),
                2 => return,
                3 if self.buf[2] != FRAME_TYPE => self.skip(),
                3 => return,
                _ if self.buf[..2] != SYNC || self.buf[2] != FRAME_TYPE => self.skip(),
                _ => {
                    let n = usize::from(self.buf[3]);
                    if n == 0 || n > MAX_CHANNELS {
                        self.skip();
                        continue;
                    }
                    let len = frame_len(n);
                    if self.buf.len() < len {
                        return;
                    }
                    let crc = u16::from_le_bytes([self.buf[len - 2], self.buf[len - 1]]);
                    if CCITT.checksum(&self.buf[2..len - 2]) != crc {
                        self.stats.crc_errors += 1;
                        self.skip();
                        continue;
                    }
                    let frame = self.parse(n);
                    self.buf.drain(..len);
                    out(LaserReading { log_time_ns, frame });
                    return;
                }
            }
        }
    }

    fn parse(&mut self, n: usize) -> LaserFrame {
        let b = &self.buf;
        let counter = u32::from_le_bytes([b[4], b[5], b[6], b[7]]);
        let device_us = u32::from_le_bytes([b[8], b[9], b[10], b[11]]);
        let ranges_m: Vec<Option<f64>> = (0..n)
            .map(|i| {
                let c = u16::from_le_bytes([b[12 + 2 * i], b[13 + 2 * i]]);
                (c != NO_RETURN).then_some(f64::from(c) * RANGE_UNIT_M)
            })
            .collect();
        self.stats.no_return += ranges_m.iter().filter(|r| r.is_none()).count() as u64;
        if let Some(last) = self.last_counter {
            let gap = counter.wrapping_sub(last);
            // A jump back or a huge jump is a device restart, not a loss.
            if gap > 1 && gap < 1 << 20 {
                self.stats.lost += u64::from(gap - 1);
            }
        }
        self.last_counter = Some(counter);
        self.stats.frames += 1;
        LaserFrame {
            counter,
            device_us,
            ranges_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(k: u32) -> LaserFrame {
        LaserFrame {
            counter: k,
            device_us: k.wrapping_mul(20_000),
            ranges_m: vec![
                Some(0.4 + 1e-3 * f64::from(k)),
                Some(0.41),
                None,
                Some(0.39),
            ],
        }
    }

    #[test]
    fn round_trip_to_the_count() {
        let f = frame(3);
        let mut d = LaserDecoder::new();
        let mut got = Vec::new();
        d.push(&encode(&f), 7, |r| got.push(r));
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].log_time_ns, 7);
        for (a, b) in got[0].frame.ranges_m.iter().zip(&f.ranges_m) {
            match (a, b) {
                (Some(a), Some(b)) => assert!((a - b).abs() <= 0.5 * RANGE_UNIT_M + 1e-12),
                (None, None) => {}
                _ => panic!("{a:?} vs {b:?}"),
            }
        }
        assert_eq!(d.stats.no_return, 1);
    }

    #[test]
    fn resynchronises_after_garbage_and_counts_losses() {
        let mut bytes = vec![0xA5, 0x5A, 0x4C, 0x09, 0xA5, 0x00, 0xFF];
        bytes.extend(encode(&frame(1)));
        let mut bad = encode(&frame(2));
        bad[14] ^= 0x10; // corrupted range: CRC fails, the frame is lost
        bytes.extend(bad);
        bytes.extend(&encode(&frame(3))[..9]); // truncated frame
        bytes.extend(encode(&frame(4)));
        let mut d = LaserDecoder::new();
        let mut got = Vec::new();
        // Byte-by-byte reads: splits at every position.
        for b in &bytes {
            d.push(std::slice::from_ref(b), 0, |r| got.push(r.frame.counter));
        }
        assert_eq!(got, vec![1, 4]);
        assert_eq!(d.stats.lost, 2);
        assert!(d.stats.crc_errors >= 1);
        assert!(d.buf.len() < frame_len(MAX_CHANNELS));
    }
}
