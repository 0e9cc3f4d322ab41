//! The CAN driver: frames of the DMI (0x310) and the tape-event trigger (0x320) from
//! a [`CanSource`], bridged to candump text, the bytes the capture's `/dmi/raw` and
//! `/events/raw` channels hold, so [`DmiDecoder`](crate::drivers::dmi::DmiDecoder),
//! [`EventDecoder`](crate::drivers::events::EventDecoder) and the recorder take
//! exactly what a replay gives them.
//!
//! Sources:
//!
//! * `SocketCanSource` (cargo feature `socketcan`): a kernel CAN interface (`can0`:
//!   a PCIe/M.2 CAN card, or a USB adapter attached with `slcand` or `gs_usb`), with
//!   the kernel's receive stamp (`SO_TIMESTAMPNS`). The vehicle's choice when its
//!   kernel has CAN.
//! * [`SlcanSource`]: a USB-CAN adapter speaking the LAWICEL/slcan ASCII protocol on
//!   a serial port (CANable, CANUSB, USBtin), read directly, for kernels without CAN;
//!   stamped on the host at read (USB adds ≈ 1 ms of jitter; the adapter's own
//!   millisecond counter wraps every 60 s and is not used).
//! * [`CandumpLogSource`]: a `candump -L` log, as fast as possible or at its recorded
//!   pace: tests, and a stand-in bus.
//!
//! The bridge writes one compact candump line per frame (`can0 310#…\n`, as the
//! simulator records them) and passes the receive time separately, so the recorder's
//! `log_time` keeps nanoseconds where the log form would keep microseconds, and a
//! frame's time is never that of another frame in the same chunk.

use super::link::{LinkCounters, Pacing, RETRY_PERIOD};
use crate::bus::payload::{link_state, mono_ns, unix_now_ns};
use crate::drivers::can::{CanFrame, CanId, CandumpLine, LineSplitter, MAX_LINE};
use std::collections::VecDeque;
use std::future::Future;
use std::io::{self, Write as _};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU64;
use std::time::Duration;
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio::sync::watch;

/// What a [`CanSource`] yields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CanRead {
    /// A classic data frame; the line's time is the receive time when the source
    /// knows it (kernel stamp, log line), else the bridge stamps it on arrival.
    Frame(CandumpLine),
    /// Input that is not a classic data frame (garbage line, remote or FD frame):
    /// counted and skipped, never fatal.
    Rejected,
    /// A recorded source is exhausted.
    End,
}

/// A device (or recording) that yields CAN frames.
pub trait CanSource: Send {
    /// For logs: the interface, serial port or file.
    fn name(&self) -> &str;
    /// Recorded sources are not reopened: an error or the end finishes the run.
    fn is_replay(&self) -> bool;
    /// Opens, or reopens after [`CanSource::close`] or an error.
    fn open(&mut self) -> impl Future<Output = io::Result<()>> + Send;
    /// Drops the device; the next [`CanSource::open`] starts afresh.
    fn close(&mut self);
    /// The next frame. Must be cancel-safe: the driver drops it on shutdown.
    fn recv(&mut self) -> impl Future<Output = io::Result<CanRead>> + Send;
}

/// Counters of the CAN driver: the common link counters (`reads` = frames bridged)
/// and rejected input.
#[derive(Debug, Default)]
pub struct CanCounters {
    /// Shared with the health report.
    pub link: std::sync::Arc<LinkCounters>,
    /// Lines or frames that were not classic data frames.
    pub rejected: AtomicU64,
}

/// Resolves once shutdown is asked for (or its sender is gone).
async fn stopped(rx: &mut watch::Receiver<bool>) {
    let _ = rx.wait_for(|&stop| stop).await;
}

/// Sleeps `d`; true when shutdown came first.
async fn wait_or_stop(d: Duration, rx: &mut watch::Receiver<bool>) -> bool {
    tokio::select! {
        _ = tokio::time::sleep(d) => false,
        _ = stopped(rx) => true,
    }
}

/// Runs a CAN source until shutdown (or, for a recording, its end): every frame goes
/// to `on_bytes(candump_line, arrival_unix_ns, mono_ns)`; a live source that fails is
/// closed and reopened every [`RETRY_PERIOD`].
pub async fn run_can<S: CanSource>(
    source: S,
    on_bytes: impl FnMut(&[u8], i64, u64),
    counters: &CanCounters,
    shutdown: watch::Receiver<bool>,
) -> io::Result<()> {
    run_can_with_retry(source, on_bytes, counters, shutdown, RETRY_PERIOD).await
}

/// [`run_can`] with another retry period (tests).
pub async fn run_can_with_retry<S: CanSource>(
    mut source: S,
    mut on_bytes: impl FnMut(&[u8], i64, u64),
    counters: &CanCounters,
    mut shutdown: watch::Receiver<bool>,
    retry: Duration,
) -> io::Result<()> {
    let link = &counters.link;
    let mut line = Vec::with_capacity(MAX_LINE + 1);
    let mut was_open = false;
    while !*shutdown.borrow() {
        link.set_state(link_state::OPENING);
        let opened = tokio::select! {
            r = source.open() => r,
            _ = stopped(&mut shutdown) => break,
        };
        if let Err(e) = opened {
            LinkCounters::add(&link.errors, 1);
            link.set_state(link_state::ERROR);
            if source.is_replay() {
                return Err(e);
            }
            tracing::warn!("can {}: open failed: {e}; retrying", source.name());
            if wait_or_stop(retry, &mut shutdown).await {
                break;
            }
            continue;
        }
        LinkCounters::add(&link.opens, 1);
        if was_open {
            LinkCounters::add(&link.reconnects, 1);
        }
        was_open = true;
        link.set_state(if source.is_replay() {
            link_state::REPLAY
        } else {
            link_state::STREAMING
        });
        tracing::info!("can {}: open", source.name());
        let failure = loop {
            let read = tokio::select! {
                biased;
                _ = stopped(&mut shutdown) => {
                    source.close();
                    return Ok(());
                }
                r = source.recv() => r,
            };
            match read {
                Ok(CanRead::Frame(l)) => {
                    let t = l.t_unix_ns.unwrap_or_else(unix_now_ns);
                    let m = mono_ns();
                    line.clear();
                    // Writing to a Vec cannot fail.
                    let _ = writeln!(line, "{}", CandumpLine::new(None, l.iface(), l.frame));
                    link.read(line.len(), m);
                    on_bytes(&line, t, m);
                }
                Ok(CanRead::Rejected) => LinkCounters::add(&counters.rejected, 1),
                Ok(CanRead::End) if source.is_replay() => {
                    source.close();
                    return Ok(());
                }
                Ok(CanRead::End) => {
                    break io::Error::new(io::ErrorKind::UnexpectedEof, "the device closed");
                }
                Err(e) => break e,
            }
        };
        source.close();
        LinkCounters::add(&link.errors, 1);
        link.set_state(link_state::ERROR);
        if source.is_replay() {
            return Err(failure);
        }
        tracing::warn!("can {}: {failure}; reopening", source.name());
        if wait_or_stop(retry, &mut shutdown).await {
            break;
        }
    }
    source.close();
    Ok(())
}

// ---------------------------------------------------------------------------------
// candump log

/// A `candump -L` log file (lines without a time are stamped on arrival).
#[derive(Debug)]
pub struct CandumpLogSource {
    path: PathBuf,
    name: String,
    pacing: Pacing,
    file: Option<tokio::fs::File>,
    lines: LineSplitter<MAX_LINE>,
    queue: VecDeque<CanRead>,
    chunk: Vec<u8>,
    eof: bool,
    /// First timed line's time and the instant it was handed out (real-time pacing).
    anchor: Option<(i64, tokio::time::Instant)>,
}

impl CandumpLogSource {
    pub fn new(path: &Path, pacing: Pacing) -> Self {
        Self {
            path: path.to_owned(),
            name: path.display().to_string(),
            pacing,
            file: None,
            lines: LineSplitter::new(),
            queue: VecDeque::with_capacity(64),
            chunk: vec![0; 4096],
            eof: false,
            anchor: None,
        }
    }

    /// Cuts `bytes` into lines and queues what they hold.
    fn take(&mut self, bytes: &[u8]) {
        let overlong = self.lines.stats.overlong;
        let queue = &mut self.queue;
        self.lines.push(bytes, |l| {
            queue.push_back(match CandumpLine::parse(l) {
                Ok(line) => CanRead::Frame(line),
                Err(_) => CanRead::Rejected,
            })
        });
        for _ in overlong..self.lines.stats.overlong {
            self.queue.push_back(CanRead::Rejected);
        }
    }

    /// With real-time pacing, waits until a line is due.
    async fn pace(&mut self, t: Option<i64>) {
        let (Pacing::RealTime, Some(t)) = (self.pacing, t) else {
            return;
        };
        let (t0, i0) = *self.anchor.get_or_insert((t, tokio::time::Instant::now()));
        let ahead = u64::try_from(t - t0).unwrap_or(0);
        tokio::time::sleep_until(i0 + Duration::from_nanos(ahead)).await;
    }
}

impl CanSource for CandumpLogSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn is_replay(&self) -> bool {
        true
    }

    async fn open(&mut self) -> io::Result<()> {
        self.file = Some(tokio::fs::File::open(&self.path).await?);
        self.lines = LineSplitter::new();
        self.queue.clear();
        self.eof = false;
        self.anchor = None;
        Ok(())
    }

    fn close(&mut self) {
        self.file = None;
    }

    async fn recv(&mut self) -> io::Result<CanRead> {
        loop {
            if let Some(&item) = self.queue.front() {
                if let CanRead::Frame(l) = item {
                    // Cancel-safe: the line stays queued until its time has come.
                    self.pace(l.t_unix_ns).await;
                }
                self.queue.pop_front();
                return Ok(item);
            }
            if self.eof {
                return Ok(CanRead::End);
            }
            let Some(file) = self.file.as_mut() else {
                return Err(io::Error::new(io::ErrorKind::NotConnected, "not open"));
            };
            let n = file.read(&mut self.chunk).await?;
            if n == 0 {
                self.eof = true;
                // A last line without its newline still counts.
                self.take(b"\n");
            } else {
                let chunk = std::mem::take(&mut self.chunk);
                self.take(&chunk[..n]);
                self.chunk = chunk;
            }
        }
    }
}

// ---------------------------------------------------------------------------------
// slcan (LAWICEL ASCII)

/// Longest slcan line: `T` + 8 id digits + DLC + 16 data digits + 4 time digits.
pub const SLCAN_MAX_LINE: usize = 30;

/// Why an slcan line was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SlcanError {
    #[error("not a frame (first character is not t, T, r or R)")]
    Kind,
    #[error("remote-request frames are not supported")]
    Remote,
    #[error("line too short for its identifier and length")]
    Short,
    #[error("identifier is not hexadecimal")]
    IdHex,
    #[error("identifier out of range")]
    IdRange,
    #[error("length must be a digit 0–8")]
    Dlc,
    #[error("data is not hexadecimal")]
    DataHex,
    #[error("characters after the data other than a 4-digit time")]
    Trailing,
}

fn hex(c: u8) -> Option<u8> {
    (c as char).to_digit(16).map(|d| d as u8)
}

fn hex_u32(s: &[u8]) -> Option<u32> {
    s.iter()
        .try_fold(0u32, |acc, &c| Some((acc << 4) | u32::from(hex(c)?)))
}

/// Parses one slcan line (without its `\r`): `tIIILDD…[TTTT]` (standard) or
/// `TIIIIIIIILDD…[TTTT]` (extended), `L` the data length 0–8 and `TTTT` the
/// adapter's optional millisecond stamp, which is checked and ignored.
pub fn parse_slcan(line: &[u8]) -> Result<CanFrame, SlcanError> {
    let (id_len, extended) = match line.first() {
        Some(b't') => (3, false),
        Some(b'T') => (8, true),
        Some(b'r' | b'R') => return Err(SlcanError::Remote),
        _ => return Err(SlcanError::Kind),
    };
    let id_txt = line.get(1..1 + id_len).ok_or(SlcanError::Short)?;
    let raw = hex_u32(id_txt).ok_or(SlcanError::IdHex)?;
    let id = match (extended, raw) {
        (false, 0..=0x7FF) => CanId::Standard(raw as u16),
        (true, 0..=0x1FFF_FFFF) => CanId::Extended(raw),
        _ => return Err(SlcanError::IdRange),
    };
    let dlc = match line.get(1 + id_len) {
        Some(c @ b'0'..=b'8') => usize::from(c - b'0'),
        Some(_) => return Err(SlcanError::Dlc),
        None => return Err(SlcanError::Short),
    };
    let data_at = 2 + id_len;
    let data_txt = line
        .get(data_at..data_at + 2 * dlc)
        .ok_or(SlcanError::Short)?;
    let mut data = [0u8; 8];
    for (d, pair) in data.iter_mut().zip(data_txt.chunks_exact(2)) {
        *d = (hex(pair[0]).ok_or(SlcanError::DataHex)? << 4)
            | hex(pair[1]).ok_or(SlcanError::DataHex)?;
    }
    let rest = &line[data_at + 2 * dlc..];
    if !(rest.is_empty() || rest.len() == 4 && hex_u32(rest).is_some()) {
        return Err(SlcanError::Trailing);
    }
    Ok(CanFrame::new(id, &data[..dlc]))
}

/// Writes `frame` as an slcan line with its `\r` (what an adapter sends; tests).
pub fn format_slcan(out: &mut Vec<u8>, frame: &CanFrame, stamp_ms: Option<u16>) {
    // Writing to a Vec cannot fail.
    let _ = match frame.id {
        CanId::Standard(id) => write!(out, "t{id:03X}{}", frame.dlc),
        CanId::Extended(id) => write!(out, "T{id:08X}{}", frame.dlc),
    };
    for b in frame.payload() {
        let _ = write!(out, "{b:02X}");
    }
    if let Some(ms) = stamp_ms {
        let _ = write!(out, "{ms:04X}");
    }
    out.push(b'\r');
}

/// What a chunk of slcan bytes holds, line by line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SlcanItem {
    Frame(CanFrame),
    Rejected,
    /// Replies to commands (`\r` = OK, BEL = error, `z`/`Z` = sent), skipped.
    Reply,
}

/// Cuts slcan bytes at `\r` (also `\n`, and the BEL an adapter answers a failed
/// command with) into lines of at most [`SLCAN_MAX_LINE`]; longer ones are rejected.
#[derive(Debug, Clone, Default)]
struct SlcanSplitter {
    buf: [u8; SLCAN_MAX_LINE],
    len: usize,
    overflow: bool,
}

impl SlcanSplitter {
    fn push(&mut self, bytes: &[u8], mut on_item: impl FnMut(SlcanItem)) {
        for &b in bytes {
            match b {
                b'\r' | b'\n' | 0x07 => {
                    let line = &self.buf[..self.len];
                    on_item(if self.overflow {
                        SlcanItem::Rejected
                    } else if line.is_empty() || matches!(line, b"z" | b"Z") {
                        SlcanItem::Reply
                    } else {
                        parse_slcan(line).map_or(SlcanItem::Rejected, SlcanItem::Frame)
                    });
                    self.len = 0;
                    self.overflow = false;
                }
                _ if self.len < SLCAN_MAX_LINE => {
                    self.buf[self.len] = b;
                    self.len += 1;
                }
                _ => self.overflow = true,
            }
        }
    }
}

/// slcan bit-rate command (`S0`…`S8`) for a bit rate [bit/s].
pub fn slcan_bitrate_code(bps: u32) -> Option<u8> {
    const RATES: [u32; 9] = [
        10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000,
    ];
    RATES.iter().position(|&r| r == bps).map(|i| b'0' + i as u8)
}

/// A USB-CAN adapter speaking slcan on a serial port (`/dev/ttyACM0`, or a stable
/// `/dev/serial/by-id/…` link). Opening closes the channel, sets the bit rate and
/// opens it again (`C`, `Sn`, `O`), as the adapter may still be open from before.
#[derive(Debug)]
pub struct SlcanSource {
    path: PathBuf,
    name: String,
    /// Interface name written into the candump lines.
    iface: String,
    bitrate_code: u8,
    /// The port's two directions on duplicates of one non-blocking descriptor
    /// (tokio's pipe ends take any such descriptor, a tty too, without `unsafe`).
    tty: Option<(
        tokio::net::unix::pipe::Receiver,
        tokio::net::unix::pipe::Sender,
    )>,
    lines: SlcanSplitter,
    queue: VecDeque<CanRead>,
    chunk: [u8; 512],
}

impl SlcanSource {
    /// `bitrate_bps` must be one of the slcan rates (10 k … 1 M).
    pub fn new(path: &Path, bitrate_bps: u32, iface: &str) -> io::Result<Self> {
        let bitrate_code = slcan_bitrate_code(bitrate_bps).ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("slcan has no bit rate {bitrate_bps}"),
            )
        })?;
        Ok(Self {
            path: path.to_owned(),
            name: path.display().to_string(),
            iface: iface.to_owned(),
            bitrate_code,
            tty: None,
            lines: SlcanSplitter::default(),
            queue: VecDeque::with_capacity(64),
            chunk: [0; 512],
        })
    }
}

impl CanSource for SlcanSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn is_replay(&self) -> bool {
        false
    }

    async fn open(&mut self) -> io::Result<()> {
        use rustix::fs::{Mode, OFlags};
        use rustix::termios::{OptionalActions, QueueSelector};
        self.close();
        let fd = rustix::fs::open(
            &self.path,
            OFlags::RDWR | OFlags::NOCTTY | OFlags::NONBLOCK | OFlags::CLOEXEC,
            Mode::empty(),
        )?;
        // Raw: no echo, no CR→NL translation, no line editing. The baud rate is
        // that of a USB CDC-ACM port: any.
        let mut tio = rustix::termios::tcgetattr(&fd)?;
        tio.make_raw();
        rustix::termios::tcsetattr(&fd, OptionalActions::Now, &tio)?;
        rustix::termios::tcflush(&fd, QueueSelector::IFlush)?;
        let tx = tokio::net::unix::pipe::Sender::from_owned_fd_unchecked(fd.try_clone()?)?;
        let rx = tokio::net::unix::pipe::Receiver::from_owned_fd_unchecked(fd)?;
        let tty = self.tty.insert((rx, tx));
        let init = [b'C', b'\r', b'S', self.bitrate_code, b'\r', b'O', b'\r'];
        tty.1.write_all(&init).await
    }

    fn close(&mut self) {
        self.tty = None;
        self.lines = SlcanSplitter::default();
        self.queue.clear();
    }

    async fn recv(&mut self) -> io::Result<CanRead> {
        loop {
            if let Some(item) = self.queue.pop_front() {
                return Ok(item);
            }
            let Self {
                tty,
                chunk,
                lines,
                queue,
                iface,
                ..
            } = self;
            let Some((rx, _)) = tty.as_mut() else {
                return Err(io::Error::new(io::ErrorKind::NotConnected, "not open"));
            };
            let n = rx.read(&mut chunk[..]).await?;
            if n == 0 {
                return Err(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    "serial line hung up",
                ));
            }
            let t = unix_now_ns();
            lines.push(&chunk[..n], |item| match item {
                SlcanItem::Frame(f) => {
                    queue.push_back(CanRead::Frame(CandumpLine::new(Some(t), iface, f)))
                }
                SlcanItem::Rejected => queue.push_back(CanRead::Rejected),
                SlcanItem::Reply => {}
            });
        }
    }
}

// ---------------------------------------------------------------------------------
// SocketCAN

/// A kernel CAN interface (`can0`), frames stamped by the kernel on receipt.
/// `ids`: standard identifiers to receive (a kernel filter), empty for all.
#[cfg(feature = "socketcan")]
#[derive(Debug)]
pub struct SocketCanSource {
    iface: String,
    ids: Vec<u16>,
    socket: Option<socketcan::tokio::CanSocket>,
}

#[cfg(feature = "socketcan")]
impl SocketCanSource {
    pub fn new(iface: &str, ids: &[u16]) -> Self {
        Self {
            iface: iface.to_owned(),
            ids: ids.to_vec(),
            socket: None,
        }
    }
}

#[cfg(feature = "socketcan")]
impl CanSource for SocketCanSource {
    fn name(&self) -> &str {
        &self.iface
    }

    fn is_replay(&self) -> bool {
        false
    }

    async fn open(&mut self) -> io::Result<()> {
        use socketcan::SocketOptions as _;
        /// `CAN_EFF_FLAG` in the mask: a filter for a standard id takes no extended
        /// frame whose low bits happen to match.
        const EFF_FLAG: u32 = 0x8000_0000;
        self.socket = None;
        let s = socketcan::tokio::CanSocket::open(&self.iface)?;
        s.set_recv_timestamp(true)?;
        if !self.ids.is_empty() {
            let filters: Vec<socketcan::CanFilter> = self
                .ids
                .iter()
                .map(|&id| socketcan::CanFilter::new(u32::from(id), 0x7FF | EFF_FLAG))
                .collect();
            s.set_filters(&filters)?;
        }
        self.socket = Some(s);
        Ok(())
    }

    fn close(&mut self) {
        self.socket = None;
    }

    async fn recv(&mut self) -> io::Result<CanRead> {
        use socketcan::EmbeddedFrame as _;
        let Some(s) = &self.socket else {
            return Err(io::Error::new(io::ErrorKind::NotConnected, "not open"));
        };
        let (frame, stamp) = s.read_frame_with_timestamp().await?;
        let socketcan::CanFrame::Data(d) = frame else {
            return Ok(CanRead::Rejected);
        };
        let id = match d.id() {
            socketcan::Id::Standard(id) => CanId::Standard(id.as_raw()),
            socketcan::Id::Extended(id) => CanId::Extended(id.as_raw()),
        };
        let t = stamp
            .duration_since(std::time::UNIX_EPOCH)
            .map_or_else(|_| unix_now_ns(), |d| d.as_nanos() as i64);
        Ok(CanRead::Frame(CandumpLine::new(
            Some(t),
            &self.iface,
            CanFrame::new(id, d.data()),
        )))
    }
}

#[cfg(test)]
mod tests;
