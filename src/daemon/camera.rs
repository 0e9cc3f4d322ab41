//! The camera driver: Bayer RGGB 8-bit frames from a [`FrameSource`] into a buffer
//! the caller owns, with drop counting from the source's frame sequence.
//!
//! Sources:
//!
//! * `V4lFrameSource` (cargo feature `v4l`): a V4L2 capture device, mmap streaming.
//! * [`CaptureFrameSource`]: the `/camera/image` channel of an MCAP capture: tests,
//!   and a stand-in camera.
//!
//! The driver is synchronous and meant for a thread of its own
//! (`std::thread::spawn` or `tokio::task::spawn_blocking`): V4L2 dequeues block, and
//! a 1.3 MB copy per frame does not belong on the async workers. Shutdown is seen
//! between frames; sources return [`FrameRead::Idle`] at least every half second.
//!
//! Exposure times are in ns since the Unix epoch like every other stamp. V4L2 stamps
//! buffers on `CLOCK_MONOTONIC`; they are moved to `CLOCK_REALTIME` with the offset
//! between the two clocks read for each frame ([`realtime_minus_monotonic_ns`]), not
//! once at open, so a step of the system clock (chrony taking the GNSS time) moves the
//! frames with the receive stamps of the other drivers, which read the same clock.

use super::link::{LinkCounters, Pacing, RETRY_PERIOD};
use crate::bus::payload::{link_state, mono_ns};
use crate::capture::foxglove::RawImage;
use crate::capture::{self, CaptureItem, CaptureReader, CapturedMessage, ReadEnd};
use prost::Message as _;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU64;
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// The RawImage encoding of the frames.
pub const BAYER_RGGB8: &str = "bayer_rggb8";

/// What is known about a frame besides its pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameMeta {
    pub width: u32,
    pub height: u32,
    /// Middle of the exposure [ns since the Unix epoch].
    pub exposure_unix_ns: i64,
    /// The source's frame counter (V4L2 buffer sequence, capture message sequence):
    /// a jump of more than one is frames lost.
    pub sequence: u32,
    /// Host receive time [ns since the Unix epoch] (a capture's `log_time`).
    pub arrival_ns: i64,
}

/// What [`FrameSource::next_frame`] yields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameRead {
    /// A frame is in the buffer: `width × height` bytes, row-major, no padding.
    Frame(FrameMeta),
    /// Nothing yet (timeout, pacing): lets the driver look for shutdown.
    Idle,
    /// A frame that could not be used (wrong size or encoding, corrupt buffer); its
    /// sequence still counts, so it is not also counted as a drop.
    Rejected { sequence: u32 },
    /// A recorded source is exhausted.
    End,
}

/// A camera (or recording) that yields Bayer RGGB 8-bit frames.
pub trait FrameSource {
    /// For logs: the device or file.
    fn name(&self) -> &str;
    /// Recorded sources are not reopened: an error or the end finishes the run.
    fn is_replay(&self) -> bool;
    /// Opens, or reopens after [`FrameSource::close`] or an error.
    fn open(&mut self) -> io::Result<()>;
    fn close(&mut self);
    /// The next frame into `buf`, resized to fit; once `buf` has the capacity of a
    /// frame, no further allocation.
    fn next_frame(&mut self, buf: &mut Vec<u8>) -> io::Result<FrameRead>;
}

/// Counters of the camera driver: the common link counters (`reads` = frames,
/// `bytes` = image bytes) and the frame-level ones.
#[derive(Debug, Default)]
pub struct CameraCounters {
    /// Shared with the health report.
    pub link: std::sync::Arc<LinkCounters>,
    /// Frames lost, from sequence gaps.
    pub dropped: AtomicU64,
    /// Frames whose sequence did not advance (repeated, or restarted by the source).
    pub sequence_resets: AtomicU64,
    /// Frames the source could not use.
    pub rejected: AtomicU64,
}

/// Sleeps `d` in short steps; true when shutdown came first (or its sender is gone).
fn wait_or_stop(d: Duration, rx: &watch::Receiver<bool>) -> bool {
    let until = Instant::now() + d;
    loop {
        if stop_asked(rx) {
            return true;
        }
        let now = Instant::now();
        if now >= until {
            return false;
        }
        std::thread::sleep((until - now).min(Duration::from_millis(50)));
    }
}

fn stop_asked(rx: &watch::Receiver<bool>) -> bool {
    *rx.borrow() || rx.has_changed().is_err()
}

/// Runs a frame source until shutdown (or, for a recording, its end), handing each
/// frame to `on_frame(meta, pixels)`; a live source that fails is closed and reopened
/// every [`RETRY_PERIOD`]. Blocking: run it on a thread of its own.
pub fn run_camera<S: FrameSource>(
    source: S,
    on_frame: impl FnMut(&FrameMeta, &[u8]),
    counters: &CameraCounters,
    shutdown: watch::Receiver<bool>,
) -> io::Result<()> {
    run_camera_with_retry(source, on_frame, counters, shutdown, RETRY_PERIOD)
}

/// [`run_camera`] with another retry period (tests).
pub fn run_camera_with_retry<S: FrameSource>(
    mut source: S,
    mut on_frame: impl FnMut(&FrameMeta, &[u8]),
    counters: &CameraCounters,
    shutdown: watch::Receiver<bool>,
    retry: Duration,
) -> io::Result<()> {
    let link = &counters.link;
    let mut buf = Vec::new();
    let mut was_open = false;
    while !stop_asked(&shutdown) {
        link.set_state(link_state::OPENING);
        if let Err(e) = source.open() {
            LinkCounters::add(&link.errors, 1);
            link.set_state(link_state::ERROR);
            if source.is_replay() {
                return Err(e);
            }
            tracing::warn!("camera {}: open failed: {e}; retrying", source.name());
            if wait_or_stop(retry, &shutdown) {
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
        tracing::info!("camera {}: open", source.name());
        // Sequences restart with the stream.
        let mut last_seq: Option<u32> = None;
        let mut track = |seq: u32| {
            if let Some(prev) = last_seq {
                match seq.wrapping_sub(prev) {
                    1 => {}
                    g @ 2..0x8000_0000 => LinkCounters::add(&counters.dropped, u64::from(g - 1)),
                    _ => LinkCounters::add(&counters.sequence_resets, 1),
                }
            }
            last_seq = Some(seq);
        };
        let failure = loop {
            if stop_asked(&shutdown) {
                source.close();
                return Ok(());
            }
            match source.next_frame(&mut buf) {
                Ok(FrameRead::Frame(meta)) => {
                    track(meta.sequence);
                    link.read(buf.len(), mono_ns());
                    on_frame(&meta, &buf);
                }
                Ok(FrameRead::Idle) => {}
                Ok(FrameRead::Rejected { sequence }) => {
                    track(sequence);
                    LinkCounters::add(&counters.rejected, 1);
                }
                Ok(FrameRead::End) if source.is_replay() => {
                    source.close();
                    return Ok(());
                }
                Ok(FrameRead::End) => {
                    break io::Error::new(io::ErrorKind::UnexpectedEof, "the device stopped");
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
        tracing::warn!("camera {}: {failure}; reopening", source.name());
        if wait_or_stop(retry, &shutdown) {
            break;
        }
    }
    source.close();
    Ok(())
}

// ---------------------------------------------------------------------------------
// Clocks

fn timespec_ns(t: rustix::time::Timespec) -> i64 {
    t.tv_sec * 1_000_000_000 + t.tv_nsec
}

/// `CLOCK_REALTIME − CLOCK_MONOTONIC` [ns]: the realtime clock read between two
/// monotonic reads, from the tightest of three tries (a preemption between the
/// reads widens one bracket, rarely all three); good to well under a microsecond.
pub fn realtime_minus_monotonic_ns() -> i64 {
    use rustix::time::{ClockId, clock_gettime};
    let mut best = (i64::MAX, 0);
    for _ in 0..3 {
        let m0 = timespec_ns(clock_gettime(ClockId::Monotonic));
        let r = timespec_ns(clock_gettime(ClockId::Realtime));
        let m1 = timespec_ns(clock_gettime(ClockId::Monotonic));
        if m1 - m0 < best.0 {
            best = (m1 - m0, r - (m0 + (m1 - m0) / 2));
        }
    }
    best.1
}

/// A `CLOCK_MONOTONIC` stamp [ns] as ns since the Unix epoch.
pub fn monotonic_to_unix_ns(mono_ns: i64, realtime_minus_monotonic_ns: i64) -> i64 {
    mono_ns + realtime_minus_monotonic_ns
}

// ---------------------------------------------------------------------------------
// Capture replay

/// The `/camera/image` frames of an MCAP capture. The frame's own timestamp is its
/// exposure time, the message's `log_time` its arrival; the sequence is the message
/// sequence, so a gap is messages missing from the file. (The capture reader
/// allocates each message it reads; the copy into the caller's buffer does not.)
pub struct CaptureFrameSource {
    path: PathBuf,
    name: String,
    pacing: Pacing,
    reader: Option<CaptureReader<io::BufReader<std::fs::File>>>,
    img: RawImage,
    /// A message read ahead of its time (real-time pacing).
    pending: Option<CapturedMessage>,
    /// First frame's `log_time` and the instant it was handed out.
    anchor: Option<(u64, Instant)>,
}

impl std::fmt::Debug for CaptureFrameSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CaptureFrameSource")
            .field("path", &self.path)
            .field("pacing", &self.pacing)
            .finish_non_exhaustive()
    }
}

impl CaptureFrameSource {
    pub fn new(path: &Path, pacing: Pacing) -> Self {
        Self {
            path: path.to_owned(),
            name: path.display().to_string(),
            pacing,
            reader: None,
            img: RawImage::default(),
            pending: None,
            anchor: None,
        }
    }

    /// The next camera message, `None` at the end.
    fn next_message(&mut self) -> io::Result<Option<CapturedMessage>> {
        if let Some(m) = self.pending.take() {
            return Ok(Some(m));
        }
        let Some(reader) = self.reader.as_mut() else {
            return Err(io::Error::new(io::ErrorKind::NotConnected, "not open"));
        };
        loop {
            match reader.next_item().map_err(io::Error::other)? {
                Some(CaptureItem::Message(m)) if m.channel.topic == capture::TOPIC_CAMERA => {
                    return Ok(Some(m));
                }
                Some(_) => {}
                None => {
                    return match &reader.end {
                        ReadEnd::Damaged { offset, reason } => Err(io::Error::new(
                            io::ErrorKind::InvalidData,
                            format!("capture damaged at byte {offset}: {reason}"),
                        )),
                        _ => Ok(None),
                    };
                }
            }
        }
    }

    /// With real-time pacing: true when `log_time` is not due yet (after a short
    /// sleep towards it).
    fn early(&mut self, log_time: u64) -> bool {
        if self.pacing != Pacing::RealTime {
            return false;
        }
        let (t0, i0) = *self.anchor.get_or_insert((log_time, Instant::now()));
        let due = i0 + Duration::from_nanos(log_time.saturating_sub(t0));
        let now = Instant::now();
        if due > now {
            std::thread::sleep((due - now).min(Duration::from_millis(100)));
        }
        Instant::now() < due
    }
}

impl FrameSource for CaptureFrameSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn is_replay(&self) -> bool {
        true
    }

    fn open(&mut self) -> io::Result<()> {
        self.reader = Some(capture::open(&self.path).map_err(io::Error::other)?);
        self.pending = None;
        self.anchor = None;
        Ok(())
    }

    fn close(&mut self) {
        self.reader = None;
    }

    fn next_frame(&mut self, buf: &mut Vec<u8>) -> io::Result<FrameRead> {
        let Some(m) = self.next_message()? else {
            return Ok(FrameRead::End);
        };
        if self.early(m.log_time) {
            self.pending = Some(m);
            return Ok(FrameRead::Idle);
        }
        self.img.clear();
        let rejected = Ok(FrameRead::Rejected {
            sequence: m.sequence,
        });
        if self.img.merge(m.data.as_slice()).is_err() {
            return rejected;
        }
        let img = &mut self.img;
        let (w, h) = (img.width as usize, img.height as usize);
        if img.encoding != BAYER_RGGB8
            || w == 0
            || (img.step as usize) < w
            || img.data.len() < img.step as usize * h
        {
            return rejected;
        }
        if img.step as usize == w && img.data.len() == w * h {
            // The decoded bytes become the caller's; its old buffer is decoded into next.
            std::mem::swap(buf, &mut img.data);
        } else {
            buf.clear();
            for row in img.data.chunks_exact(img.step as usize).take(h) {
                buf.extend_from_slice(&row[..w]);
            }
        }
        let exposure = img.timestamp.map_or(m.publish_time, |t| t.to_unix_ns());
        Ok(FrameRead::Frame(FrameMeta {
            width: img.width,
            height: img.height,
            exposure_unix_ns: exposure as i64,
            sequence: m.sequence,
            arrival_ns: m.log_time as i64,
        }))
    }
}

// ---------------------------------------------------------------------------------
// V4L2

/// V4L2 camera settings.
#[cfg(feature = "v4l")]
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct V4lConfig {
    /// `/dev/video0`, or a stable `/dev/v4l/by-id/…` link.
    pub device: PathBuf,
    pub width: u32,
    pub height: u32,
    /// mmap buffers queued in the driver: frames that can wait while one is copied.
    pub buffers: u32,
    /// Buffer stamp → middle of the exposure [ns], added: for a start-of-exposure
    /// stamp (`V4L2_BUF_FLAG_TSTAMP_SRC_SOE`) +exposure/2; for the usual end-of-frame
    /// stamp −(readout + exposure/2). A property of camera and driver, calibrated.
    pub stamp_to_exposure_ns: i64,
}

#[cfg(feature = "v4l")]
impl Default for V4lConfig {
    fn default() -> Self {
        Self {
            device: PathBuf::from("/dev/video0"),
            width: 1300,
            height: 1030,
            buffers: 4,
            stamp_to_exposure_ns: 0,
        }
    }
}

/// A V4L2 capture device streaming `RGGB` (`V4L2_PIX_FMT_SRGGB8`) at the configured
/// size. Other Bayer orders (`BA81` is BGGR) are refused at open: the image pipeline
/// assumes RGGB.
#[cfg(feature = "v4l")]
pub struct V4lFrameSource {
    cfg: V4lConfig,
    name: String,
    /// The stream holds its own handle on the device.
    stream: Option<v4l::io::mmap::Stream<'static>>,
    /// Bytes per row of the negotiated format.
    stride: usize,
}

#[cfg(feature = "v4l")]
impl std::fmt::Debug for V4lFrameSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4lFrameSource")
            .field("cfg", &self.cfg)
            .field("open", &self.stream.is_some())
            .finish_non_exhaustive()
    }
}

#[cfg(feature = "v4l")]
impl V4lFrameSource {
    /// Dequeue timeout: how long shutdown can go unnoticed.
    const TIMEOUT: Duration = Duration::from_millis(500);

    pub fn new(cfg: V4lConfig) -> Self {
        Self {
            name: cfg.device.display().to_string(),
            cfg,
            stream: None,
            stride: 0,
        }
    }
}

#[cfg(feature = "v4l")]
impl FrameSource for V4lFrameSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn is_replay(&self) -> bool {
        false
    }

    fn open(&mut self) -> io::Result<()> {
        use v4l::video::Capture as _;
        self.close();
        let dev = v4l::Device::with_path(&self.cfg.device)?;
        let rggb = v4l::FourCC::new(b"RGGB");
        let want = v4l::Format::new(self.cfg.width, self.cfg.height, rggb);
        let got = dev.set_format(&want)?;
        if got.fourcc != rggb || got.width != self.cfg.width || got.height != self.cfg.height {
            return Err(io::Error::new(
                io::ErrorKind::Unsupported,
                format!(
                    "{}: wanted RGGB {}x{}, the driver offers {} {}x{}",
                    self.name, self.cfg.width, self.cfg.height, got.fourcc, got.width, got.height
                ),
            ));
        }
        self.stride = (got.stride as usize).max(got.width as usize);
        let mut stream = v4l::io::mmap::Stream::with_buffers(
            &dev,
            v4l::buffer::Type::VideoCapture,
            self.cfg.buffers.max(2),
        )?;
        stream.set_timeout(Self::TIMEOUT);
        self.stream = Some(stream);
        Ok(())
    }

    fn close(&mut self) {
        use v4l::io::traits::Stream as _;
        if let Some(mut s) = self.stream.take() {
            // The crate's drop panics when STREAMOFF fails for any reason but a
            // vanished device; stop here and, on failure, leak the stream rather than
            // abort the daemon (the device stays busy and the reopen says so).
            if let Err(e) = s.stop()
                && e.raw_os_error() != Some(19)
            {
                tracing::warn!("camera {}: stopping the stream: {e}", self.name);
                std::mem::forget(s);
            }
        }
    }

    fn next_frame(&mut self, buf: &mut Vec<u8>) -> io::Result<FrameRead> {
        use v4l::io::traits::CaptureStream as _;
        let Some(stream) = self.stream.as_mut() else {
            return Err(io::Error::new(io::ErrorKind::NotConnected, "not open"));
        };
        let (data, meta) = match stream.next() {
            Ok(x) => x,
            Err(e) if e.kind() == io::ErrorKind::TimedOut => return Ok(FrameRead::Idle),
            Err(e) => return Err(e),
        };
        let arrival = crate::bus::payload::unix_now_ns();
        let (w, h) = (self.cfg.width as usize, self.cfg.height as usize);
        let used = (meta.bytesused as usize).min(data.len());
        if meta.flags.contains(v4l::buffer::Flags::ERROR)
            || used < self.stride * h.saturating_sub(1) + w
        {
            return Ok(FrameRead::Rejected {
                sequence: meta.sequence,
            });
        }
        buf.clear();
        for row in data[..used].chunks(self.stride).take(h) {
            buf.extend_from_slice(&row[..w]);
        }
        /// `V4L2_BUF_FLAG_TIMESTAMP_MASK` and `_MONOTONIC`.
        const TS_MASK: u32 = 0xE000;
        const TS_MONOTONIC: u32 = 0x2000;
        let stamp = if meta.flags.bits() & TS_MASK == TS_MONOTONIC {
            // `time_t` is 32 bits on some targets, hence the conversions.
            #[allow(clippy::useless_conversion)]
            let mono = i64::from(meta.timestamp.sec) * 1_000_000_000
                + i64::from(meta.timestamp.usec) * 1000;
            monotonic_to_unix_ns(mono, realtime_minus_monotonic_ns())
        } else {
            // No clock behind the stamp: the dequeue time is the best there is.
            arrival
        };
        Ok(FrameRead::Frame(FrameMeta {
            width: self.cfg.width,
            height: self.cfg.height,
            exposure_unix_ns: stamp + self.cfg.stamp_to_exposure_ns,
            sequence: meta.sequence,
            arrival_ns: arrival,
        }))
    }
}

#[cfg(test)]
mod tests;
