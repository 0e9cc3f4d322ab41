//! Synchronous HDLC/SDLC framing at the bit level, as the LN-200 link carries it.
//!
//! * Frames are delimited by the flag `0x7E` (bits `0111 1110`); idle between frames is
//!   flags or all ones (seven or more ones abort a frame).
//! * Inside a frame a `0` is inserted after every five consecutive `1`s and removed by
//!   the receiver.
//! * Bits go on the line least-significant first in each octet; recorded captures hold
//!   the line bits packed LSB-first, so a frame may start at any bit offset.
//! * The frame check sequence is CRC-16/X.25 (reflected 0x8408, init and xor-out
//!   0xFFFF) over the payload, sent low byte first.
//!
//! The [`Deframer`] is a push parser: it takes bytes in any chunking, never allocates
//! after construction, never panics, caps the frame length, and resynchronises at the
//! next flag after garbage.

/// CRC-16/X.25 (a.k.a. CRC-16/IBM-SDLC), from the `crc` crate's catalogue.
const X25: crc::Crc<u16> = crc::Crc::<u16>::new(&crc::CRC_16_IBM_SDLC);

/// The frame check sequence of `payload`.
pub fn fcs(payload: &[u8]) -> u16 {
    X25.checksum(payload)
}

/// Counters of the receiver (every discarded bit of data is accounted for).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeframerStats {
    /// Frames with a valid FCS handed out.
    pub frames: u64,
    /// Frames discarded because the FCS did not match.
    pub fcs_errors: u64,
    /// Frames aborted by seven or more ones, or not a whole number of octets.
    pub aborted: u64,
    /// Frames longer than the cap, discarded.
    pub oversize: u64,
    /// Frames shorter than the FCS itself (closing flag right after opening).
    pub runts: u64,
}

/// Bit-level HDLC receiver with a fixed maximum frame size `MAX` (payload + FCS).
#[derive(Debug, Clone)]
pub struct Deframer<const MAX: usize> {
    buf: [u8; MAX],
    /// Bytes completed in `buf`.
    len: usize,
    /// Bits (LSB first) of the byte being assembled, and how many.
    acc: u8,
    nbits: u8,
    /// Consecutive ones seen on the line.
    ones: u8,
    /// Inside a frame (after an opening flag).
    in_frame: bool,
    overflow: bool,
    pub stats: DeframerStats,
}

impl<const MAX: usize> Default for Deframer<MAX> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const MAX: usize> Deframer<MAX> {
    pub fn new() -> Self {
        Self {
            buf: [0; MAX],
            len: 0,
            acc: 0,
            nbits: 0,
            ones: 0,
            in_frame: false,
            overflow: false,
            stats: DeframerStats::default(),
        }
    }

    /// Feeds line bytes (LSB-first bit order); calls `on_frame` with the payload of
    /// every frame whose FCS checks (the FCS itself stripped).
    pub fn push(&mut self, bytes: &[u8], mut on_frame: impl FnMut(&[u8])) {
        self.push_indexed(bytes, |p, _| on_frame(p));
    }

    /// As [`push`](Self::push), also passing the index in `bytes` of the byte in
    /// which the frame's closing flag ended (to time-tag the frame from the read).
    pub fn push_indexed(&mut self, bytes: &[u8], mut on_frame: impl FnMut(&[u8], usize)) {
        for (k, &byte) in bytes.iter().enumerate() {
            for i in 0..8 {
                self.bit((byte >> i) & 1 == 1, &mut |p: &[u8]| on_frame(p, k));
            }
        }
    }

    fn bit(&mut self, one: bool, on_frame: &mut impl FnMut(&[u8])) {
        if one {
            self.ones += 1;
            if self.ones >= 7 {
                // Abort / idle: whatever was being received is not a frame. Ones right
                // after a closing flag are idle, not an aborted frame: count an abort
                // only once a whole octet of a frame had arrived.
                if self.in_frame && self.len > 0 {
                    self.stats.aborted += 1;
                }
                self.in_frame = false;
                self.reset_frame();
                self.ones = 7; // saturate
                return;
            }
            self.data_bit(true);
            return;
        }
        // A zero.
        match self.ones {
            5 => {
                // Stuffed zero: drop it.
                self.ones = 0;
            }
            6 => {
                // Flag 0111 1110: its six ones (and the leading zero) went into the
                // data path as bits; remove those seven bits, then close/open.
                self.ones = 0;
                self.unwind_flag_bits();
                self.close_frame(on_frame);
                self.in_frame = true;
                self.reset_frame();
            }
            _ => {
                self.ones = 0;
                self.data_bit(false);
            }
        }
    }

    /// The flag's leading zero and six ones were appended as data; take them back out.
    fn unwind_flag_bits(&mut self) {
        for _ in 0..7 {
            if self.nbits > 0 {
                self.nbits -= 1;
                self.acc &= !(1 << self.nbits);
            } else if self.len > 0 {
                self.len -= 1;
                self.acc = self.buf[self.len];
                self.nbits = 7;
                self.acc &= !(1 << 7);
            } else {
                // The flag began before this frame did (back-to-back flags).
                break;
            }
        }
    }

    fn data_bit(&mut self, one: bool) {
        if !self.in_frame || self.overflow {
            return;
        }
        if one {
            self.acc |= 1 << self.nbits;
        }
        self.nbits += 1;
        if self.nbits == 8 {
            if self.len < MAX {
                self.buf[self.len] = self.acc;
                self.len += 1;
            } else {
                self.overflow = true;
            }
            self.acc = 0;
            self.nbits = 0;
        }
    }

    fn close_frame(&mut self, on_frame: &mut impl FnMut(&[u8])) {
        if !self.in_frame {
            return;
        }
        if self.overflow {
            self.stats.oversize += 1;
            return;
        }
        if self.len == 0 {
            return; // flag after flag, or a few idle ones between flags: fill, not data
        }
        if self.nbits != 0 {
            self.stats.aborted += 1;
            return;
        }
        if self.len < 3 {
            self.stats.runts += 1;
            return;
        }
        let (payload, tail) = self.buf[..self.len].split_at(self.len - 2);
        let sent = u16::from_le_bytes([tail[0], tail[1]]);
        if fcs(payload) == sent {
            self.stats.frames += 1;
            on_frame(payload);
        } else {
            self.stats.fcs_errors += 1;
        }
    }

    fn reset_frame(&mut self) {
        self.len = 0;
        self.acc = 0;
        self.nbits = 0;
        self.overflow = false;
    }
}

/// Bit-level HDLC transmitter: packs flags, stuffed payload and FCS into bytes,
/// LSB-first, starting at any bit offset.
#[derive(Debug, Clone, Default)]
pub struct Framer {
    out: Vec<u8>,
    acc: u8,
    nbits: u8,
}

impl Framer {
    pub fn new() -> Self {
        Self::default()
    }

    fn raw_bit(&mut self, one: bool) {
        if one {
            self.acc |= 1 << self.nbits;
        }
        self.nbits += 1;
        if self.nbits == 8 {
            self.out.push(self.acc);
            self.acc = 0;
            self.nbits = 0;
        }
    }

    /// Line bits written so far.
    pub fn bit_len(&self) -> usize {
        self.out.len() * 8 + usize::from(self.nbits)
    }

    /// `n` idle ones (line idle, or a leading bit offset).
    pub fn idle_bits(&mut self, n: usize) {
        for _ in 0..n {
            self.raw_bit(true);
        }
    }

    pub fn flag(&mut self) {
        for i in 0..8 {
            self.raw_bit((0x7E >> i) & 1 == 1);
        }
    }

    /// One frame: opening flag, stuffed payload and FCS, closing flag.
    pub fn frame(&mut self, payload: &[u8]) {
        self.flag();
        let mut ones = 0;
        let f = fcs(payload).to_le_bytes();
        for &byte in payload.iter().chain(f.iter()) {
            for i in 0..8 {
                let one = (byte >> i) & 1 == 1;
                self.raw_bit(one);
                if one {
                    ones += 1;
                    if ones == 5 {
                        self.raw_bit(false);
                        ones = 0;
                    }
                } else {
                    ones = 0;
                }
            }
        }
        self.flag();
    }

    /// Takes the whole bytes written so far, keeping a partial last byte for the next
    /// frame (a continuous line handed out read by read).
    pub fn take_bytes(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }

    /// The bytes so far, padding a partial last byte with idle ones.
    pub fn finish(mut self) -> Vec<u8> {
        while self.nbits != 0 {
            self.raw_bit(true);
        }
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const MAX: usize = 64;

    fn decode(bytes: &[u8], chunks: &[usize]) -> (Vec<Vec<u8>>, DeframerStats) {
        let mut d = Deframer::<MAX>::new();
        let mut frames = Vec::new();
        let mut rest = bytes;
        let mut i = 0;
        while !rest.is_empty() {
            let n = chunks.get(i).copied().unwrap_or(7).clamp(1, rest.len());
            let (a, b) = rest.split_at(n);
            d.push(a, |f| frames.push(f.to_vec()));
            rest = b;
            i += 1;
        }
        (frames, d.stats)
    }

    #[test]
    fn crc_x25_check_value() {
        // The catalogue check value of CRC-16/X.25 for "123456789".
        assert_eq!(fcs(b"123456789"), 0x906E);
    }

    #[test]
    fn stuffing_of_all_ones_payload() {
        let payload = [0xFF; 8];
        let mut f = Framer::new();
        f.frame(&payload);
        let bytes = f.finish();
        let (frames, stats) = decode(&bytes, &[]);
        assert_eq!(frames, vec![payload.to_vec()]);
        assert_eq!(stats.frames, 1);
    }

    proptest! {
        /// Random frames at a random bit offset, with idle between them, in random
        /// chunks, come back exactly.
        #[test]
        fn round_trip_any_offset_any_chunking(
            frames in prop::collection::vec(prop::collection::vec(any::<u8>(), 1..40), 1..8),
            offset in 0usize..16,
            gaps in prop::collection::vec(0usize..20, 8),
            chunks in prop::collection::vec(1usize..50, 0..64),
        ) {
            let mut f = Framer::new();
            f.idle_bits(offset);
            for (k, p) in frames.iter().enumerate() {
                f.frame(p);
                f.idle_bits(gaps[k % gaps.len()]);
            }
            let bytes = f.finish();
            let (out, stats) = decode(&bytes, &chunks);
            prop_assert_eq!(&out, &frames);
            prop_assert_eq!(stats.fcs_errors + stats.aborted + stats.oversize + stats.runts, 0);
        }

        /// Garbage never panics and never yields a frame with a bad FCS.
        #[test]
        fn garbage_is_rejected(bytes in prop::collection::vec(any::<u8>(), 0..2000)) {
            let (frames, _) = decode(&bytes, &[]);
            for fr in frames {
                prop_assert!(!fr.is_empty() && fr.len() <= MAX - 2);
            }
        }
    }

    /// One flipped bit in a frame: that frame is dropped (FCS or abort), the next one
    /// still arrives.
    #[test]
    fn single_bit_error_loses_only_its_frame() {
        let payloads: Vec<Vec<u8>> = (0..20u8)
            .map(|k| (0..26).map(|i| i ^ k.wrapping_mul(37)).collect())
            .collect();
        let mut f = Framer::new();
        for p in &payloads {
            f.frame(p);
        }
        let clean = f.finish();
        let mut bad = clean.clone();
        let hit = clean.len() / 2;
        bad[hit] ^= 0x10;
        let (frames, stats) = decode(&bad, &[]);
        assert!(frames.len() >= 18, "{} frames", frames.len());
        assert!(frames.iter().all(|fr| payloads.contains(fr)));
        assert!(stats.fcs_errors + stats.aborted + stats.runts + stats.oversize >= 1);
    }
}
