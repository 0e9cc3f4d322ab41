//! Classic CAN frames in the text format of SocketCAN's `candump`, as the DMI and the
//! tape-event trigger are recorded (`/dmi/raw`, `/events/raw`) and read.
//!
//! Two line forms are accepted, both as `candump -L` (log) writes them:
//!
//! ```text
//! (1700000000.123456) can0 310#0011223344556677    log form: receive time, interface, frame
//! can0 310#0011223344556677                        compact form: no timestamp
//! ```
//!
//! * timestamp: `(` decimal seconds since the Unix epoch `.` 1–9 fraction digits `)`
//!   (candump writes 6), then one space;
//! * interface: 1–15 characters of `[A-Za-z0-9_.-]` (Linux `IFNAMSIZ` − 1), one space;
//! * identifier: exactly 3 hex digits for an 11-bit standard id (≤ 0x7FF) or exactly 8
//!   for a 29-bit extended id (≤ 0x1FFFFFFF), as candump prints them;
//! * `#`, then 0–8 data bytes as pairs of hex digits (either case), no separators.
//!
//! Remote-request (`#R`) and CAN FD (`##`) frames are rejected as unsupported; so is
//! anything after the data except trailing spaces. Parsing never panics and never
//! allocates; formatting writes the log form with 6 fraction digits, or the compact
//! form, with upper-case hex as candump does.
//!
//! [`LineSplitter`] cuts a byte stream (chunks split anywhere) into lines with a fixed
//! buffer; [`CandumpReader`] combines it with the parser for the device decoders.

use std::fmt;

/// Longest interface name (Linux `IFNAMSIZ` − 1).
pub const MAX_IFACE: usize = 15;
/// Longest candump line of a classic frame: `(` 20-digit seconds `.` 9 digits `) `,
/// interface, space, 8-digit id, `#`, 16 data digits — with margin.
pub const MAX_LINE: usize = 80;

/// A CAN identifier: 11-bit standard or 29-bit extended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CanId {
    Standard(u16),
    Extended(u32),
}

impl CanId {
    /// The raw identifier value.
    pub fn raw(self) -> u32 {
        match self {
            CanId::Standard(id) => u32::from(id),
            CanId::Extended(id) => id,
        }
    }
}

/// A classic CAN data frame: identifier and 0–8 data bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanFrame {
    pub id: CanId,
    /// Data length code = number of valid bytes in `data` (0–8).
    pub dlc: u8,
    /// Data bytes; those past `dlc` are zero.
    pub data: [u8; 8],
}

impl CanFrame {
    /// A frame with the given id and data (at most 8 bytes; extra bytes are ignored).
    pub fn new(id: CanId, data: &[u8]) -> Self {
        let n = data.len().min(8);
        let mut d = [0u8; 8];
        d[..n].copy_from_slice(&data[..n]);
        Self {
            id,
            dlc: n as u8,
            data: d,
        }
    }

    /// The valid data bytes.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.dlc.min(8))]
    }
}

/// One candump line: optional receive time, interface and frame.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct CandumpLine {
    /// Receive time [ns since the Unix epoch, UTC], when the line carries one.
    pub t_unix_ns: Option<i64>,
    iface: [u8; MAX_IFACE],
    iface_len: u8,
    pub frame: CanFrame,
}

impl fmt::Debug for CandumpLine {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CandumpLine")
            .field("t_unix_ns", &self.t_unix_ns)
            .field("iface", &self.iface())
            .field("frame", &self.frame)
            .finish()
    }
}

/// Why a candump line was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CandumpError {
    #[error("empty line")]
    Empty,
    #[error("line longer than {MAX_LINE} characters")]
    TooLong,
    #[error("malformed timestamp (expected `(seconds.fraction) `)")]
    Timestamp,
    #[error("missing or invalid interface name")]
    Interface,
    #[error("missing `#` between identifier and data")]
    NoSeparator,
    #[error("identifier must be 3 hex digits (standard) or 8 (extended)")]
    IdLength,
    #[error("identifier is not hexadecimal")]
    IdHex,
    #[error("identifier out of range (standard ≤ 0x7FF, extended ≤ 0x1FFFFFFF)")]
    IdRange,
    #[error("remote-request frames are not supported")]
    Remote,
    #[error("CAN FD frames are not supported")]
    Fd,
    #[error("data must be an even number of hex digits")]
    DataOdd,
    #[error("more than 8 data bytes")]
    DataTooLong,
    #[error("data is not hexadecimal")]
    DataHex,
    #[error("unexpected characters after the data")]
    Trailing,
}

fn hex_val(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

/// `(s.fff) ` → ns; returns the rest after the space.
fn parse_timestamp(line: &[u8]) -> Result<(i64, &[u8]), CandumpError> {
    let close = line
        .iter()
        .position(|&c| c == b')')
        .ok_or(CandumpError::Timestamp)?;
    let inner = &line[1..close];
    let rest = line[close + 1..]
        .strip_prefix(b" ")
        .ok_or(CandumpError::Timestamp)?;
    let dot = inner
        .iter()
        .position(|&c| c == b'.')
        .ok_or(CandumpError::Timestamp)?;
    let (whole, frac) = (&inner[..dot], &inner[dot + 1..]);
    if whole.is_empty() || whole.len() > 12 || frac.is_empty() || frac.len() > 9 {
        return Err(CandumpError::Timestamp);
    }
    let mut s: i64 = 0;
    for &c in whole {
        if !c.is_ascii_digit() {
            return Err(CandumpError::Timestamp);
        }
        s = s * 10 + i64::from(c - b'0');
    }
    let mut ns: i64 = 0;
    for i in 0..9 {
        let d = match frac.get(i) {
            Some(c) if c.is_ascii_digit() => i64::from(c - b'0'),
            Some(_) => return Err(CandumpError::Timestamp),
            None => 0,
        };
        ns = ns * 10 + d;
    }
    // Twelve digits of seconds overflow i64 nanoseconds past the year 2262: refuse.
    let t = s
        .checked_mul(1_000_000_000)
        .and_then(|t| t.checked_add(ns))
        .ok_or(CandumpError::Timestamp)?;
    Ok((t, rest))
}

impl CandumpLine {
    /// A line for `frame` on interface `iface` (truncated to [`MAX_IFACE`] bytes).
    pub fn new(t_unix_ns: Option<i64>, iface: &str, frame: CanFrame) -> Self {
        let b = iface.as_bytes();
        let n = b.len().min(MAX_IFACE);
        let mut buf = [0u8; MAX_IFACE];
        buf[..n].copy_from_slice(&b[..n]);
        Self {
            t_unix_ns,
            iface: buf,
            iface_len: n as u8,
            frame,
        }
    }

    /// Interface name (`can0`).
    pub fn iface(&self) -> &str {
        std::str::from_utf8(&self.iface[..usize::from(self.iface_len)]).unwrap_or("")
    }

    /// Parses one line (without or with a trailing `\n`/`\r\n`).
    pub fn parse(line: &[u8]) -> Result<Self, CandumpError> {
        let line = line.strip_suffix(b"\n").unwrap_or(line);
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        if line.len() > MAX_LINE {
            return Err(CandumpError::TooLong);
        }
        let mut end = line.len();
        while end > 0 && line[end - 1] == b' ' {
            end -= 1;
        }
        let line = &line[..end];
        if line.is_empty() {
            return Err(CandumpError::Empty);
        }
        let (t_unix_ns, rest) = if line[0] == b'(' {
            let (t, r) = parse_timestamp(line)?;
            (Some(t), r)
        } else {
            (None, line)
        };
        let sp = rest
            .iter()
            .position(|&c| c == b' ')
            .ok_or(CandumpError::Interface)?;
        let iface = &rest[..sp];
        if iface.is_empty()
            || iface.len() > MAX_IFACE
            || !iface
                .iter()
                .all(|&c| c.is_ascii_alphanumeric() || matches!(c, b'_' | b'.' | b'-'))
        {
            return Err(CandumpError::Interface);
        }
        let frame_txt = &rest[sp + 1..];
        let hash = frame_txt
            .iter()
            .position(|&c| c == b'#')
            .ok_or(CandumpError::NoSeparator)?;
        let (id_txt, data_txt) = (&frame_txt[..hash], &frame_txt[hash + 1..]);
        let mut id: u32 = 0;
        for &c in id_txt {
            id = (id << 4) | u32::from(hex_val(c).ok_or(CandumpError::IdHex)?);
        }
        let id = match id_txt.len() {
            3 if id <= 0x7FF => CanId::Standard(id as u16),
            8 if id <= 0x1FFF_FFFF => CanId::Extended(id),
            3 | 8 => return Err(CandumpError::IdRange),
            _ => return Err(CandumpError::IdLength),
        };
        match data_txt.first() {
            Some(b'#') => return Err(CandumpError::Fd),
            Some(b'R') | Some(b'r') => return Err(CandumpError::Remote),
            _ => {}
        }
        let n_hex = data_txt
            .iter()
            .take_while(|&&c| hex_val(c).is_some())
            .count();
        if n_hex < data_txt.len() {
            // A non-hex character: trailing text after well-formed data, or bad data.
            let after = &data_txt[n_hex..];
            return Err(if n_hex % 2 == 0 && after[0] == b' ' {
                CandumpError::Trailing
            } else {
                CandumpError::DataHex
            });
        }
        if n_hex % 2 != 0 {
            return Err(CandumpError::DataOdd);
        }
        if n_hex > 16 {
            return Err(CandumpError::DataTooLong);
        }
        let mut data = [0u8; 8];
        for (i, pair) in data_txt.chunks_exact(2).enumerate() {
            // Both digits were checked above.
            data[i] = (hex_val(pair[0]).unwrap_or(0) << 4) | hex_val(pair[1]).unwrap_or(0);
        }
        let frame = CanFrame {
            id,
            dlc: (n_hex / 2) as u8,
            data,
        };
        let mut out = Self::new(t_unix_ns, "", frame);
        out.iface[..iface.len()].copy_from_slice(iface);
        out.iface_len = iface.len() as u8;
        Ok(out)
    }
}

impl fmt::Display for CandumpLine {
    /// The candump line without the newline: log form when the line has a time
    /// (microseconds, truncated towards −∞ as candump does), else compact.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(t) = self.t_unix_ns {
            let us = t.div_euclid(1000);
            write!(
                f,
                "({}.{:06}) ",
                us.div_euclid(1_000_000),
                us.rem_euclid(1_000_000)
            )?;
        }
        write!(f, "{} ", self.iface())?;
        match self.frame.id {
            CanId::Standard(id) => write!(f, "{id:03X}#")?,
            CanId::Extended(id) => write!(f, "{id:08X}#")?,
        }
        for b in self.frame.payload() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// Counters of a [`LineSplitter`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LineStats {
    /// Lines handed out.
    pub lines: u64,
    /// Lines longer than the buffer, discarded up to their newline.
    pub overlong: u64,
}

/// Cuts a byte stream into `\n`-terminated lines (a `\r` before it is stripped) with a
/// fixed buffer of `MAX` bytes: a longer line is dropped whole and counted, and
/// splitting resumes after its newline. Empty lines are skipped silently.
#[derive(Debug, Clone)]
pub struct LineSplitter<const MAX: usize> {
    buf: [u8; MAX],
    len: usize,
    overflow: bool,
    pub stats: LineStats,
}

impl<const MAX: usize> Default for LineSplitter<MAX> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const MAX: usize> LineSplitter<MAX> {
    pub fn new() -> Self {
        Self {
            buf: [0; MAX],
            len: 0,
            overflow: false,
            stats: LineStats::default(),
        }
    }

    /// Feeds bytes; calls `on_line` with every complete line (without `\r\n`).
    pub fn push(&mut self, bytes: &[u8], mut on_line: impl FnMut(&[u8])) {
        for &b in bytes {
            if b == b'\n' {
                if self.overflow {
                    self.stats.overlong += 1;
                } else {
                    let mut line = &self.buf[..self.len];
                    if let Some(l) = line.strip_suffix(b"\r") {
                        line = l;
                    }
                    if !line.is_empty() {
                        self.stats.lines += 1;
                        on_line(line);
                    }
                }
                self.len = 0;
                self.overflow = false;
            } else if self.len < MAX {
                self.buf[self.len] = b;
                self.len += 1;
            } else {
                self.overflow = true;
            }
        }
    }

    /// Bytes of an unterminated line held back.
    pub fn pending(&self) -> usize {
        self.len
    }
}

/// Counters of a [`CandumpReader`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CandumpStats {
    /// Lines parsed into frames.
    pub frames: u64,
    /// Lines rejected by the parser.
    pub malformed: u64,
    /// Lines longer than [`MAX_LINE`] (never a valid frame).
    pub overlong: u64,
}

/// Byte chunks → candump frames with their receive time: the line's own timestamp
/// when it has one (the kernel's receive time), else the `log_time` of the chunk in
/// which the line ended.
#[derive(Debug, Clone, Default)]
pub struct CandumpReader {
    lines: LineSplitter<MAX_LINE>,
    pub stats: CandumpStats,
    /// The last rejection, for logs.
    pub last_error: Option<CandumpError>,
}

impl CandumpReader {
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds a chunk received at `log_time_ns`; calls `on_frame(t_unix_ns, frame)`.
    pub fn push(
        &mut self,
        log_time_ns: i64,
        bytes: &[u8],
        mut on_frame: impl FnMut(i64, &CanFrame),
    ) {
        let (stats, last_error) = (&mut self.stats, &mut self.last_error);
        self.lines
            .push(bytes, |line| match CandumpLine::parse(line) {
                Ok(l) => {
                    stats.frames += 1;
                    on_frame(l.t_unix_ns.unwrap_or(log_time_ns), &l.frame);
                }
                Err(e) => {
                    stats.malformed += 1;
                    *last_error = Some(e);
                }
            });
        self.stats.overlong = self.lines.stats.overlong;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parses_log_and_compact_forms() {
        let l = CandumpLine::parse(b"(1700000000.123456) can0 310#0011223344556677").unwrap();
        assert_eq!(l.t_unix_ns, Some(1_700_000_000_123_456_000));
        assert_eq!(l.iface(), "can0");
        assert_eq!(l.frame.id, CanId::Standard(0x310));
        assert_eq!(
            l.frame.payload(),
            &[0, 0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77]
        );
        let c = CandumpLine::parse(b"vcan1 1ABCDEF0#dead\r\n").unwrap();
        assert_eq!(c.t_unix_ns, None);
        assert_eq!(c.iface(), "vcan1");
        assert_eq!(c.frame.id, CanId::Extended(0x1ABC_DEF0));
        assert_eq!(c.frame.payload(), &[0xDE, 0xAD]);
        let e = CandumpLine::parse(b"can0 7FF#").unwrap();
        assert_eq!((e.frame.id.raw(), e.frame.dlc), (0x7FF, 0));
        // Standard id printed with 8 digits is an extended frame (candump's rule).
        let x = CandumpLine::parse(b"can0 00000310#01").unwrap();
        assert_eq!(x.frame.id, CanId::Extended(0x310));
    }

    #[test]
    fn rejects_malformed_lines_clearly() {
        use CandumpError::*;
        let cases: &[(&[u8], CandumpError)] = &[
            (b"", Empty),
            (b"   ", Empty),
            (b"(17000.1 can0 310#00", Timestamp),
            (b"(17000) can0 310#00", Timestamp),
            (b"(1x.5) can0 310#00", Timestamp),
            (b"(1.5)can0 310#00", Timestamp),
            (b"can0310#00", Interface),
            (b" 310#00", Interface),
            (b"can0 31000", NoSeparator),
            (b"can0 31#00", IdLength),
            (b"can0 3G0#00", IdHex),
            (b"can0 800#00", IdRange),
            (b"can0 20000000#00", IdRange),
            (b"can0 310#R", Remote),
            (b"can0 310##1001122", Fd),
            (b"can0 310#001", DataOdd),
            (b"can0 310#001122334455667788", DataTooLong),
            (b"can0 310#00zz", DataHex),
            (b"can0 310#0011 T", Trailing),
        ];
        for (line, err) in cases {
            assert_eq!(
                CandumpLine::parse(line),
                Err(*err),
                "{}",
                String::from_utf8_lossy(line)
            );
        }
        assert_eq!(CandumpLine::parse(&[b'a'; 200]), Err(TooLong));
    }

    #[test]
    fn formats_like_candump() {
        let f = CanFrame::new(CanId::Standard(0x320), &[1, 0, 0xAB]);
        let l = CandumpLine::new(Some(1_700_000_000_123_456_789), "can0", f);
        assert_eq!(l.to_string(), "(1700000000.123456) can0 320#0100AB");
        let c = CandumpLine::new(None, "can0", CanFrame::new(CanId::Extended(5), &[]));
        assert_eq!(c.to_string(), "can0 00000005#");
    }

    #[test]
    fn reader_uses_line_time_else_chunk_time() {
        let mut r = CandumpReader::new();
        let mut got = Vec::new();
        r.push(5, b"(1.000002) can0 310#01\ncan0 3", |t, f| {
            got.push((t, *f))
        });
        r.push(9, b"20#02\ngarbage\n", |t, f| got.push((t, *f)));
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].0, 1_000_002_000);
        assert_eq!((got[1].0, got[1].1.id), (9, CanId::Standard(0x320)));
        assert_eq!(r.stats.malformed, 1);
        assert_eq!(r.last_error, Some(CandumpError::Interface));
    }

    fn frame_strategy() -> impl Strategy<Value = CandumpLine> {
        (
            prop::option::of(0i64..4_000_000_000_000_000),
            any::<bool>(),
            any::<u32>(),
            prop::collection::vec(any::<u8>(), 0..=8),
        )
            .prop_map(|(t, ext, id, data)| {
                let id = if ext {
                    CanId::Extended(id & 0x1FFF_FFFF)
                } else {
                    CanId::Standard((id & 0x7FF) as u16)
                };
                // candump times have microsecond resolution.
                CandumpLine::new(t.map(|t| t / 1000 * 1000), "can0", CanFrame::new(id, &data))
            })
    }

    proptest! {
        #[test]
        fn format_parse_round_trip(l in frame_strategy()) {
            let s = l.to_string();
            prop_assert_eq!(CandumpLine::parse(s.as_bytes()), Ok(l));
        }

        /// Lines with garbage lines between them, in random chunks: every frame comes
        /// back, every garbage line is counted, nothing panics.
        #[test]
        fn stream_round_trip(
            lines in prop::collection::vec(frame_strategy(), 1..20),
            junk in prop::collection::vec(prop::collection::vec(any::<u8>(), 1..120), 0..5),
            chunks in prop::collection::vec(1usize..40, 1..30),
        ) {
            let mut bytes = Vec::new();
            let mut n_junk = 0;
            for (k, l) in lines.iter().enumerate() {
                if let Some(j) = junk.get(k) {
                    // A junk line: `!` can start neither a time nor an interface, and
                    // no newline inside, so it stays one rejected line.
                    bytes.push(b'!');
                    bytes.extend(j.iter().map(|&b| if b == b'\n' { b'x' } else { b }));
                    bytes.push(b'\n');
                    n_junk += 1;
                }
                bytes.extend_from_slice(l.to_string().as_bytes());
                bytes.push(b'\n');
            }
            let mut r = CandumpReader::new();
            let mut got = Vec::new();
            let mut rest = &bytes[..];
            let mut i = 0;
            while !rest.is_empty() {
                let n = chunks[i % chunks.len()].min(rest.len());
                r.push(-1, &rest[..n], |t, f| got.push((t, *f)));
                rest = &rest[n..];
                i += 1;
            }
            let want: Vec<(i64, CanFrame)> =
                lines.iter().map(|l| (l.t_unix_ns.unwrap_or(-1), l.frame)).collect();
            prop_assert_eq!(got, want);
            prop_assert_eq!(r.stats.frames, lines.len() as u64);
            prop_assert_eq!(r.stats.malformed + r.stats.overlong, n_junk);
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
            let _ = CandumpLine::parse(&bytes);
            let mut r = CandumpReader::new();
            r.push(0, &bytes, |_, f| assert!(f.dlc <= 8));
        }
    }
}
