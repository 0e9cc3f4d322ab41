//! Serial device driver task: the LN-200 HDLC port, the GPS NMEA port and the DMI or
//! event links all come through here, as raw bytes with arrival stamps.
//!
//! Each device is a small state machine, as in gpsd: **opening** → **streaming** →
//! (**silent** when no byte came for `silence_s`) → **error** on any failure, which
//! closes the descriptor and reopens *by path* every `retry_s` while the daemon runs.
//! Reopening by path is what makes a udev symlink (`/dev/ttyLN200` → `ttyUSB3`) work
//! across an unplug/replug. A missing device is not a daemon fault: the task never
//! gives up and never panics; it logs each change of state with the remedy.
//!
//! The port is opened and configured with rustix, not with `serialport::TTYPort`:
//! `TTYPort` hands out only a `RawFd` (no `AsFd`), so reading it without blocking a
//! tokio worker would need `unsafe` to borrow the descriptor, and its own `Read`
//! blocks the calling thread in `poll` for up to its timeout. With rustix we get an
//! `OwnedFd` opened `O_NONBLOCK` (which also keeps `open` from waiting for carrier),
//! set raw 8N1 without flow control at any integer baud (Linux `termios2`), lock it
//! (`TIOCEXCL` + `flock`) and wait on it with [`AsyncFd`].
//!
//! Paths that are not terminals: a FIFO is read like a port (opened read-write so that
//! a replay writer closing it is not an end of file; the link just goes silent). A
//! regular file is refused, because epoll cannot wait on one and "end of file" has no
//! meaning for a live link; replay a file through a FIFO (`cat f > fifo`).

use crate::bus::{link_state, mono_ns, unix_now_ns};
use rustix::fs::{FileType, FlockOperation, Mode, OFlags};
use rustix::io::Errno;
use rustix::termios::{ControlModes, InputModes, OptionalActions, QueueSelector, SpecialCodeIndex};
use serde::{Deserialize, Serialize};
use std::io;
use std::os::fd::OwnedFd;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use tokio::io::unix::AsyncFd;
use tokio::sync::watch;
use tokio::time::Instant;
use tracing::{debug, info, warn};

/// Bytes per read: one raw-bus chunk, so a read never has to be split for the
/// recorder. At 4 Mbit/s a full buffer is 10 ms of data.
const READ_BUF: usize = crate::bus::RAW_INITIAL_SLICE;
/// Fastest baud accepted (FTDI high-speed parts reach 12 Mbaud).
const MAX_BAUD: u32 = 12_000_000;
/// A repeated failure is logged at warn again after this long, at debug in between.
const REMIND_EVERY: Duration = Duration::from_secs(60);

fn default_retry_s() -> f64 {
    2.0
}

fn default_silence_s() -> f64 {
    3.0
}

/// One serial link (`[drivers.<name>.serial]` or similar in the daemon's TOML).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SerialConfig {
    /// Device path; a udev symlink is fine, it is resolved again on every open.
    pub path: PathBuf,
    /// Line rate [bit/s]; no default, since a wrong rate gives plausible garbage.
    pub baud: u32,
    /// Seconds between reopen attempts after a failure.
    #[serde(default = "default_retry_s")]
    pub retry_s: f64,
    /// Seconds without a byte before the link is reported silent.
    #[serde(default = "default_silence_s")]
    pub silence_s: f64,
}

/// A [`SerialConfig`] value that cannot work, with the key at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("serial port {path:?}: {problem}")]
pub struct SerialConfigError {
    pub path: PathBuf,
    pub problem: String,
}

impl SerialConfig {
    /// Checks every key, so that a bad value stops start-up with its name rather than
    /// surfacing later as a retry storm or a panic in `Duration`.
    pub fn validate(&self) -> Result<(), SerialConfigError> {
        let fail = |problem: String| {
            Err(SerialConfigError {
                path: self.path.clone(),
                problem,
            })
        };
        if self.path.as_os_str().is_empty() {
            return fail("path is empty".into());
        }
        if self.baud == 0 || self.baud > MAX_BAUD {
            return fail(format!("baud = {} is outside 1..={MAX_BAUD}", self.baud));
        }
        if !(self.retry_s.is_finite() && (0.05..=3600.0).contains(&self.retry_s)) {
            return fail(format!(
                "retry_s = {} is outside 0.05..=3600 s",
                self.retry_s
            ));
        }
        if !(self.silence_s.is_finite() && (0.01..=3600.0).contains(&self.silence_s)) {
            return fail(format!(
                "silence_s = {} is outside 0.01..=3600 s",
                self.silence_s
            ));
        }
        Ok(())
    }
}

pub use super::link::{LinkCounters, LinkSnapshot};

/// Why a link is down, worded for the log with what to do about it.
#[derive(Debug, Clone, PartialEq)]
struct Failure {
    what: String,
    remedy: &'static str,
}

impl Failure {
    fn errno(context: &str, e: Errno) -> Failure {
        let remedy = match e {
            Errno::NOENT | Errno::NXIO | Errno::NODEV => {
                "check the cable/USB adapter and the udev symlink"
            }
            Errno::ACCESS | Errno::PERM => {
                "the daemon's user needs the device's group (dialout: SupplementaryGroups=dialout)"
            }
            Errno::BUSY | Errno::WOULDBLOCK => {
                "another program holds it (gpsd, ModemManager, a terminal, a second georef)"
            }
            Errno::IO => "the device was unplugged or reset (a PTY: its master closed)",
            Errno::INVAL => "the driver refused the settings; check the baud rate",
            _ => "check the device",
        };
        let what = match e {
            Errno::NOENT => format!("{context}: no such device"),
            Errno::BUSY | Errno::WOULDBLOCK => format!("{context}: device busy"),
            _ => format!("{context}: {}", io::Error::from(e)),
        };
        Failure { what, remedy }
    }

    fn new(what: &str, remedy: &'static str) -> Failure {
        Failure {
            what: what.to_string(),
            remedy,
        }
    }
}

/// An open link: the descriptor registered with the reactor, and the identity of the
/// node it was opened from (to notice a symlink re-pointed under a silent link).
struct Port {
    fd: AsyncFd<OwnedFd>,
    node: (u64, u64),
}

fn node_of(st: &rustix::fs::Stat) -> (u64, u64) {
    (st.st_dev, st.st_ino)
}

/// Opens `path` non-blocking and, for a terminal, sets raw 8N1 at `baud` with no
/// flow control, takes it exclusively and drops input queued before this open (its
/// arrival stamps would be wrong).
fn open_port(path: &Path, baud: u32, name: &str) -> Result<Port, Failure> {
    let flags = OFlags::RDWR | OFlags::NOCTTY | OFlags::NONBLOCK | OFlags::CLOEXEC;
    let fd = rustix::fs::open(path, flags, Mode::empty()).map_err(|e| Failure::errno("open", e))?;
    let st = rustix::fs::fstat(&fd).map_err(|e| Failure::errno("fstat", e))?;
    match FileType::from_raw_mode(st.st_mode) {
        FileType::CharacterDevice if rustix::termios::isatty(&fd) => {
            rustix::termios::ioctl_tiocexcl(&fd).map_err(|e| Failure::errno("TIOCEXCL", e))?;
            configure_tty(&fd, baud, path, name)?;
        }
        FileType::CharacterDevice | FileType::Fifo => {}
        FileType::RegularFile => {
            return Err(Failure::new(
                "is a regular file",
                "serial links read devices or FIFOs; replay a file through a FIFO",
            ));
        }
        _ => {
            return Err(Failure::new(
                "is neither a character device nor a FIFO",
                "check the path in the configuration",
            ));
        }
    }
    rustix::fs::flock(&fd, FlockOperation::NonBlockingLockExclusive)
        .map_err(|e| Failure::errno("flock", e))?;
    let fd = register(fd).map_err(|e| Failure {
        what: format!("epoll: {e}"),
        remedy: "check the device",
    })?;
    Ok(Port {
        fd,
        node: node_of(&st),
    })
}

/// Registers `fd` with the tokio reactor. `AsyncFd::new` is deprecated because a
/// generic `AsRawFd` value may close or swap its descriptor behind the reactor's back;
/// an `OwnedFd` cannot, so this use is sound, and the replacement (`register`) is
/// `unsafe`, which the crate denies.
#[allow(deprecated)]
fn register(fd: OwnedFd) -> io::Result<AsyncFd<OwnedFd>> {
    AsyncFd::new(fd)
}

fn configure_tty(fd: &OwnedFd, baud: u32, path: &Path, name: &str) -> Result<(), Failure> {
    use rustix::termios::{tcflush, tcgetattr, tcsetattr};
    let cfg = |e| Failure::errno("configure", e);
    let mut t = tcgetattr(fd).map_err(cfg)?;
    t.make_raw();
    t.control_modes
        .remove(ControlModes::CSTOPB | ControlModes::PARENB | ControlModes::CRTSCTS);
    t.control_modes
        .insert(ControlModes::CS8 | ControlModes::CREAD | ControlModes::CLOCAL);
    t.input_modes
        .remove(InputModes::IXON | InputModes::IXOFF | InputModes::IXANY);
    t.special_codes[SpecialCodeIndex::VMIN] = 1;
    t.special_codes[SpecialCodeIndex::VTIME] = 0;
    t.set_speed(baud).map_err(cfg)?;
    tcsetattr(fd, OptionalActions::Now, &t).map_err(cfg)?;
    let got = tcgetattr(fd).map_err(cfg)?;
    if got.input_speed() != baud {
        warn!(
            "{name}: {}: asked for {baud} baud, the driver set {} — the card's clock \
             cannot make this rate; pick one it supports",
            path.display(),
            got.input_speed()
        );
    }
    tcflush(fd, QueueSelector::IFlush).map_err(cfg)
}

/// Logging of outages: the first failure at warn with the remedy, repeats at debug
/// with a warn reminder every [`REMIND_EVERY`], recovery at info with the length.
struct OutageLog<'a> {
    name: &'a str,
    path: &'a Path,
    retry_s: f64,
    /// Start, attempts and last cause of the ongoing outage.
    outage: Option<(Instant, u64, Failure)>,
    last_warn: Instant,
}

impl OutageLog<'_> {
    fn failed(&mut self, f: Failure) {
        let now = Instant::now();
        let (name, path, retry) = (self.name, self.path.display(), self.retry_s);
        match &mut self.outage {
            None => {
                warn!(
                    "{name}: {path}: {} — {}; retrying every {retry} s",
                    f.what, f.remedy
                );
                self.last_warn = now;
                self.outage = Some((now, 1, f));
            }
            Some((since, attempts, last)) => {
                *attempts += 1;
                let down = now.duration_since(*since).as_secs_f64();
                if *last != f {
                    warn!(
                        "{name}: {path}: now {} — {}; down {down:.0} s, retrying every {retry} s",
                        f.what, f.remedy
                    );
                    self.last_warn = now;
                    *last = f;
                } else if now.duration_since(self.last_warn) >= REMIND_EVERY {
                    warn!(
                        "{name}: {path}: still {} after {down:.0} s ({attempts} attempts) — {}",
                        f.what, f.remedy
                    );
                    self.last_warn = now;
                } else {
                    debug!("{name}: {path}: {} (attempt {attempts})", f.what);
                }
            }
        }
    }

    fn connected(&mut self, baud: u32) {
        let (name, path) = (self.name, self.path.display());
        match self.outage.take() {
            None => info!("{name}: {path}: open at {baud} baud"),
            Some((since, attempts, _)) => info!(
                "{name}: {path}: open at {baud} baud again after {:.1} s outage ({attempts} failed attempts)",
                since.elapsed().as_secs_f64()
            ),
        }
    }
}

/// Resolves when shutdown is requested or its sender is gone (the daemon is exiting).
async fn wait_shutdown(rx: &mut watch::Receiver<bool>) {
    let _ = rx.wait_for(|&stop| stop).await;
}

fn shutdown_requested(rx: &watch::Receiver<bool>) -> bool {
    *rx.borrow() || rx.has_changed().is_err()
}

enum StreamEnd {
    Shutdown,
    Lost(Failure),
}

/// Runs one serial link until `shutdown` turns true, passing each chunk read to
/// `on_bytes(bytes, arrival_unix_ns, arrival_mono_ns)`, stamped right after the read
/// returned. Fails only on an invalid configuration; device trouble is retried.
pub async fn run_serial<F>(
    cfg: SerialConfig,
    name: String,
    counters: Arc<LinkCounters>,
    mut on_bytes: F,
    mut shutdown: watch::Receiver<bool>,
) -> Result<(), SerialConfigError>
where
    F: FnMut(&[u8], i64, u64) + Send,
{
    cfg.validate()?;
    let retry = Duration::from_secs_f64(cfg.retry_s);
    let mut buf = vec![0u8; READ_BUF].into_boxed_slice();
    let mut log = OutageLog {
        name: &name,
        path: &cfg.path,
        retry_s: cfg.retry_s,
        outage: None,
        last_warn: Instant::now(),
    };
    let mut was_up = false;
    while !shutdown_requested(&shutdown) {
        counters.set_state(link_state::OPENING);
        match open_port(&cfg.path, cfg.baud, &name) {
            Ok(port) => {
                LinkCounters::add(&counters.opens, 1);
                if was_up {
                    LinkCounters::add(&counters.reconnects, 1);
                }
                was_up = true;
                counters.set_state(link_state::STREAMING);
                log.connected(cfg.baud);
                let end = stream(
                    &port,
                    &cfg,
                    &name,
                    &counters,
                    &mut on_bytes,
                    &mut buf,
                    &mut shutdown,
                )
                .await;
                drop(port);
                match end {
                    StreamEnd::Shutdown => break,
                    StreamEnd::Lost(f) => {
                        LinkCounters::add(&counters.errors, 1);
                        counters.set_state(link_state::ERROR);
                        log.failed(f);
                    }
                }
            }
            Err(f) => {
                LinkCounters::add(&counters.errors, 1);
                counters.set_state(link_state::ERROR);
                log.failed(f);
            }
        }
        tokio::select! {
            _ = tokio::time::sleep(retry) => {}
            _ = wait_shutdown(&mut shutdown) => break,
        }
    }
    counters.set_state(link_state::NOT_CONFIGURED);
    debug!("{name}: {}: closed (shutdown)", cfg.path.display());
    Ok(())
}

/// Reads an open port until it fails or shutdown. While silent, checks every retry
/// period whether the path now names another node (a re-pointed symlink whose old
/// device did not hang up) and if so gives the port up so that it is reopened.
async fn stream<F>(
    port: &Port,
    cfg: &SerialConfig,
    name: &str,
    counters: &LinkCounters,
    on_bytes: &mut F,
    buf: &mut [u8],
    shutdown: &mut watch::Receiver<bool>,
) -> StreamEnd
where
    F: FnMut(&[u8], i64, u64) + Send,
{
    let silence = Duration::from_secs_f64(cfg.silence_s);
    let retry = Duration::from_secs_f64(cfg.retry_s);
    let path = cfg.path.display();
    let mut last_rx = Instant::now();
    let mut silent = false;
    let mut next_check = last_rx;
    loop {
        let deadline = if silent {
            next_check
        } else {
            last_rx + silence
        };
        tokio::select! {
            biased;
            _ = wait_shutdown(shutdown) => return StreamEnd::Shutdown,
            ready = port.fd.readable() => {
                let mut guard = match ready {
                    Ok(g) => g,
                    Err(e) => return StreamEnd::Lost(Failure {
                        what: format!("poll: {e}"),
                        remedy: "check the device",
                    }),
                };
                let n = match guard.try_io(|fd| {
                    rustix::io::read(fd.get_ref(), &mut *buf).map_err(io::Error::from)
                }) {
                    Err(_would_block) => continue,
                    Ok(Ok(0)) => return StreamEnd::Lost(Failure::new(
                        "hangup (end of file)",
                        "the device went away; check the cable/USB adapter",
                    )),
                    Ok(Ok(n)) => n,
                    Ok(Err(e)) if e.kind() == io::ErrorKind::Interrupted => continue,
                    Ok(Err(e)) => {
                        let errno = e.raw_os_error().map_or(Errno::IO, Errno::from_raw_os_error);
                        return StreamEnd::Lost(Failure::errno("read", errno));
                    }
                };
                let unix_ns = unix_now_ns();
                let mono = mono_ns();
                counters.read(n, mono);
                let now = Instant::now();
                if silent {
                    silent = false;
                    counters.set_state(link_state::STREAMING);
                    info!("{name}: {path}: data again after {:.1} s of silence",
                        (now - last_rx).as_secs_f64());
                }
                last_rx = now;
                on_bytes(&buf[..n], unix_ns, mono);
            }
            _ = tokio::time::sleep_until(deadline) => {
                if !silent {
                    silent = true;
                    counters.set_state(link_state::SILENT);
                    warn!(
                        "{name}: {path}: open but no data for {} s — check that the device \
                         is powered and transmitting, and the cable",
                        cfg.silence_s
                    );
                } else {
                    match rustix::fs::stat(&cfg.path) {
                        Ok(st) if node_of(&st) == port.node => {}
                        Ok(_) => return StreamEnd::Lost(Failure::new(
                            "the path now names another device",
                            "reopening the new device",
                        )),
                        Err(e) => return StreamEnd::Lost(Failure::errno("path", e)),
                    }
                }
                next_check = Instant::now() + retry;
            }
        }
    }
}

/// Pseudo-terminals standing in for serial devices in tests (unit and integration):
/// a [`Pty`] is one device, a [`SymlinkedPty`] one device behind a udev-like symlink
/// that can be unplugged (master closed, link removed) and replugged (a new PTY, the
/// link re-pointed atomically).
#[doc(hidden)]
pub mod pty {
    use rustix::pty::{OpenptFlags, grantpt, openpt, ptsname, unlockpt};
    use std::ffi::OsString;
    use std::fs::File;
    use std::io::{self, Write};
    use std::os::unix::ffi::OsStringExt;
    use std::path::{Path, PathBuf};

    /// A PTY pair: the test writes on the master, the driver opens the slave path.
    #[derive(Debug)]
    pub struct Pty {
        master: File,
        slave: PathBuf,
    }

    impl Pty {
        pub fn open() -> io::Result<Pty> {
            let master = openpt(OpenptFlags::RDWR | OpenptFlags::NOCTTY | OpenptFlags::CLOEXEC)?;
            grantpt(&master)?;
            unlockpt(&master)?;
            let name = ptsname(&master, Vec::new())?;
            Ok(Pty {
                master: File::from(master),
                slave: PathBuf::from(OsString::from_vec(name.into_bytes())),
            })
        }

        pub fn slave_path(&self) -> &Path {
            &self.slave
        }

        /// The master side: bytes written here are read from the slave.
        pub fn master(&mut self) -> &mut File {
            &mut self.master
        }
    }

    /// A PTY reached through a symlink, like `/dev/ttyLN200` made by udev.
    #[derive(Debug)]
    pub struct SymlinkedPty {
        link: PathBuf,
        pty: Option<Pty>,
    }

    impl SymlinkedPty {
        /// Creates a PTY and the symlink `link` to its slave.
        pub fn new(link: impl Into<PathBuf>) -> io::Result<SymlinkedPty> {
            let mut s = SymlinkedPty {
                link: link.into(),
                pty: None,
            };
            s.replug()?;
            Ok(s)
        }

        pub fn link(&self) -> &Path {
            &self.link
        }

        /// The current PTY, `None` while unplugged.
        pub fn pty(&mut self) -> Option<&mut Pty> {
            self.pty.as_mut()
        }

        /// Writes all of `bytes` to the current master.
        pub fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
            match &mut self.pty {
                Some(p) => p.master().write_all(bytes),
                None => Err(io::Error::new(io::ErrorKind::NotConnected, "unplugged")),
            }
        }

        /// Closes the master (the slave's reader gets a hangup) and removes the link.
        pub fn unplug(&mut self) -> io::Result<()> {
            self.pty = None;
            match std::fs::remove_file(&self.link) {
                Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
                _ => Ok(()),
            }
        }

        /// Opens a new PTY and points the link at it (rename over the old link, so a
        /// reader never sees the path missing). Returns the previous PTY, still open:
        /// dropping it hangs up its slave, keeping it models a device that stays put.
        pub fn replug(&mut self) -> io::Result<Option<Pty>> {
            let pty = Pty::open()?;
            let mut tmp = self.link.clone().into_os_string();
            tmp.push(".new");
            let tmp = PathBuf::from(tmp);
            match std::fs::remove_file(&tmp) {
                Err(e) if e.kind() != io::ErrorKind::NotFound => return Err(e),
                _ => {}
            }
            std::os::unix::fs::symlink(pty.slave_path(), &tmp)?;
            std::fs::rename(&tmp, &self.link)?;
            Ok(self.pty.replace(pty))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::pty::{Pty, SymlinkedPty};
    use super::*;
    use std::io::Write;
    use std::sync::Mutex;
    use std::time::Instant as StdInstant;
    use tokio::task::JoinHandle;

    fn cfg(path: &Path, retry_s: f64, silence_s: f64) -> SerialConfig {
        SerialConfig {
            path: path.to_path_buf(),
            baud: 921_600,
            retry_s,
            silence_s,
        }
    }

    struct Driver {
        counters: Arc<LinkCounters>,
        received: Arc<Mutex<Vec<u8>>>,
        mono_stamps: Arc<Mutex<Vec<u64>>>,
        stop: watch::Sender<bool>,
        task: JoinHandle<Result<(), SerialConfigError>>,
    }

    impl Driver {
        fn start(cfg: SerialConfig) -> Driver {
            let counters = Arc::new(LinkCounters::default());
            let received = Arc::new(Mutex::new(Vec::new()));
            let mono_stamps = Arc::new(Mutex::new(Vec::new()));
            let (stop, stop_rx) = watch::channel(false);
            let (rx, st) = (received.clone(), mono_stamps.clone());
            let task = tokio::spawn(run_serial(
                cfg,
                "test".into(),
                counters.clone(),
                move |bytes: &[u8], unix_ns: i64, mono: u64| {
                    assert!(unix_ns > 1_600_000_000_000_000_000);
                    rx.lock().unwrap().extend_from_slice(bytes);
                    st.lock().unwrap().push(mono);
                },
                stop_rx,
            ));
            Driver {
                counters,
                received,
                mono_stamps,
                stop,
                task,
            }
        }

        fn state(&self) -> u32 {
            self.counters.state()
        }

        fn received(&self) -> Vec<u8> {
            self.received.lock().unwrap().clone()
        }

        /// Stops the task and returns how long it took to end.
        async fn stop(self) -> Duration {
            let t0 = StdInstant::now();
            self.stop.send(true).unwrap();
            self.task.await.unwrap().unwrap();
            t0.elapsed()
        }
    }

    /// Polls `cond` every 5 ms; the time it took to hold, or `None` after `timeout`.
    async fn wait_for(timeout: Duration, mut cond: impl FnMut() -> bool) -> Option<Duration> {
        let t0 = StdInstant::now();
        loop {
            if cond() {
                return Some(t0.elapsed());
            }
            if t0.elapsed() > timeout {
                return None;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    const S: Duration = Duration::from_secs(1);

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn pty_bytes_arrive_in_order_and_are_counted() {
        let mut pty = Pty::open().unwrap();
        let d = Driver::start(cfg(pty.slave_path(), 2.0, 5.0));
        assert!(
            wait_for(S, || d.state() == link_state::STREAMING)
                .await
                .is_some()
        );
        // Every byte value, XON/XOFF, CR, ^C and 0xFF included: raw mode must pass
        // them untouched. Written in uneven chunks from a blocking thread.
        let sent: Vec<u8> = (0..65_536u32).map(|i| (i * 7 + i / 256) as u8).collect();
        let mut master = pty.master().try_clone().unwrap();
        let data = sent.clone();
        let writer = tokio::task::spawn_blocking(move || {
            let (mut i, mut lcg) = (0usize, 12345u32);
            while i < data.len() {
                lcg = lcg.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                let n = (1 + (lcg >> 16) as usize % 3000).min(data.len() - i);
                master.write_all(&data[i..i + n]).unwrap();
                i += n;
            }
        });
        writer.await.unwrap();
        let n = sent.len();
        assert!(
            wait_for(5 * S, || d.received.lock().unwrap().len() >= n)
                .await
                .is_some()
        );
        assert!(d.received() == sent, "bytes differ or out of order");
        let c = d.counters.snapshot();
        assert_eq!(c.bytes, n as u64);
        assert!(c.reads >= (n / READ_BUF) as u64 && c.reads <= n as u64);
        assert_eq!((c.opens, c.reconnects, c.errors), (1, 0, 0));
        let stamps = d.mono_stamps.lock().unwrap().clone();
        assert_eq!(stamps.len() as u64, c.reads);
        assert!(stamps.windows(2).all(|w| w[0] <= w[1]));
        assert_eq!(c.last_rx_mono_ns, *stamps.last().unwrap());
        assert!(c.last_rx_mono_ns <= mono_ns());
        d.stop().await;
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn unplug_goes_to_error_and_replug_behind_symlink_reconnects_within_3s() {
        let dir = tempfile::tempdir().unwrap();
        let mut dev = SymlinkedPty::new(dir.path().join("ttyLN200")).unwrap();
        let d = Driver::start(cfg(dev.link(), 2.0, 5.0));
        assert!(
            wait_for(S, || d.state() == link_state::STREAMING)
                .await
                .is_some()
        );
        dev.write_all(b"before").unwrap();
        assert!(wait_for(S, || d.received() == b"before").await.is_some());

        let t0 = StdInstant::now();
        dev.unplug().unwrap();
        let to_error = wait_for(S, || d.state() == link_state::ERROR).await;
        assert!(to_error.is_some(), "hangup not detected");
        assert!(dev.replug().unwrap().is_none());
        let up = wait_for(4 * S, || {
            d.state() == link_state::STREAMING && d.counters.snapshot().opens == 2
        })
        .await;
        let reconnect = t0.elapsed();
        assert!(up.is_some(), "no reconnect after {reconnect:?}");
        eprintln!("hangup seen after {to_error:?}, reconnected {reconnect:?} after unplug");
        // Reopened on the retry period (2 s), not in a busy loop, and within 3 s.
        assert!(reconnect >= Duration::from_millis(1900), "{reconnect:?}");
        assert!(reconnect < 3 * S, "{reconnect:?}");

        dev.write_all(b"after").unwrap();
        assert!(
            wait_for(S, || d.received() == b"beforeafter")
                .await
                .is_some()
        );
        let c = d.counters.snapshot();
        assert_eq!((c.opens, c.reconnects, c.errors), (2, 1, 1));
        assert_eq!(c.bytes, 11);
        d.stop().await;
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn missing_path_keeps_retrying_then_connects_when_it_appears() {
        let dir = tempfile::tempdir().unwrap();
        let link = dir.path().join("ttyGPS");
        let d = Driver::start(cfg(&link, 0.2, 5.0));
        tokio::time::sleep(Duration::from_millis(1100)).await;
        let c = d.counters.snapshot();
        assert_eq!(c.state, link_state::ERROR);
        assert_eq!(c.opens, 0);
        // Five or six attempts in 1.1 s at 0.2 s: paced, not spinning.
        assert!((4..=7).contains(&c.errors), "{} attempts", c.errors);

        let mut dev = SymlinkedPty::new(&link).unwrap();
        let up = wait_for(S, || d.state() == link_state::STREAMING).await;
        assert!(up.is_some_and(|t| t < Duration::from_millis(400)), "{up:?}");
        dev.write_all(b"$GPGGA").unwrap();
        assert!(wait_for(S, || d.received() == b"$GPGGA").await.is_some());
        let c = d.counters.snapshot();
        assert_eq!((c.opens, c.reconnects), (1, 0));
        d.stop().await;
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn shutdown_stops_the_task_promptly_in_every_state() {
        // Streaming.
        let pty = Pty::open().unwrap();
        let d = Driver::start(cfg(pty.slave_path(), 2.0, 5.0));
        assert!(
            wait_for(S, || d.state() == link_state::STREAMING)
                .await
                .is_some()
        );
        let counters = d.counters.clone();
        let took = d.stop().await;
        assert!(took < Duration::from_millis(100), "streaming: {took:?}");
        assert_eq!(counters.state(), link_state::NOT_CONFIGURED);

        // Waiting out a long retry period.
        let dir = tempfile::tempdir().unwrap();
        let d = Driver::start(cfg(&dir.path().join("absent"), 30.0, 5.0));
        assert!(
            wait_for(S, || d.state() == link_state::ERROR)
                .await
                .is_some()
        );
        let took = d.stop().await;
        assert!(took < Duration::from_millis(100), "retrying: {took:?}");

        // The shutdown sender dropped (daemon exiting) counts as shutdown.
        let d = Driver::start(cfg(pty.slave_path(), 2.0, 5.0));
        assert!(
            wait_for(S, || d.state() == link_state::STREAMING)
                .await
                .is_some()
        );
        let t0 = StdInstant::now();
        drop(d.stop);
        tokio::time::timeout(S, d.task)
            .await
            .unwrap()
            .unwrap()
            .unwrap();
        assert!(t0.elapsed() < Duration::from_millis(100));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn silence_is_reported_and_a_repointed_symlink_is_followed() {
        let dir = tempfile::tempdir().unwrap();
        let mut dev = SymlinkedPty::new(dir.path().join("ttyDMI")).unwrap();
        let d = Driver::start(cfg(dev.link(), 0.2, 0.3));
        assert!(
            wait_for(S, || d.state() == link_state::STREAMING)
                .await
                .is_some()
        );
        let quiet = wait_for(S, || d.state() == link_state::SILENT).await;
        assert!(
            quiet.is_some_and(|t| t >= Duration::from_millis(250)),
            "{quiet:?}"
        );
        dev.write_all(b"x").unwrap();
        assert!(
            wait_for(S, || d.state() == link_state::STREAMING)
                .await
                .is_some()
        );
        assert_eq!(d.received(), b"x");

        // The link moves to a new device while the old one stays open (no hangup):
        // noticed at a path check while silent, and the new device is opened.
        assert!(
            wait_for(S, || d.state() == link_state::SILENT)
                .await
                .is_some()
        );
        let old = dev.replug().unwrap();
        assert!(old.is_some());
        let moved = wait_for(2 * S, || d.counters.snapshot().opens == 2).await;
        assert!(moved.is_some(), "re-pointed symlink not followed");
        dev.write_all(b"y").unwrap();
        assert!(wait_for(S, || d.received() == b"xy").await.is_some());
        let c = d.counters.snapshot();
        assert_eq!((c.reconnects, c.errors), (1, 1));
        d.stop().await;
        drop(old);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn fifo_is_read_and_a_regular_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("replay.fifo");
        rustix::fs::mkfifoat(rustix::fs::CWD, &fifo, Mode::from_raw_mode(0o600)).unwrap();
        let d = Driver::start(cfg(&fifo, 0.2, 5.0));
        assert!(
            wait_for(S, || d.state() == link_state::STREAMING)
                .await
                .is_some()
        );
        let mut w = std::fs::OpenOptions::new().write(true).open(&fifo).unwrap();
        w.write_all(b"\x7e\x00\x7e").unwrap();
        drop(w);
        assert!(
            wait_for(S, || d.received() == b"\x7e\x00\x7e")
                .await
                .is_some()
        );
        // The writer closing is not a hangup (the driver holds the FIFO read-write).
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(d.counters.snapshot().errors, 0);
        assert_eq!(d.state(), link_state::STREAMING);
        d.stop().await;

        let file = dir.path().join("capture.bin");
        std::fs::write(&file, b"abc").unwrap();
        let d = Driver::start(cfg(&file, 0.2, 5.0));
        assert!(
            wait_for(S, || d.counters.snapshot().errors >= 2)
                .await
                .is_some()
        );
        let c = d.counters.snapshot();
        assert_eq!((c.state, c.opens, c.bytes), (link_state::ERROR, 0, 0));
        d.stop().await;
    }

    #[test]
    fn config_defaults_unknown_keys_and_validation() {
        let c: SerialConfig = toml::from_str("path = \"/dev/ttyLN200\"\nbaud = 1000000\n").unwrap();
        assert_eq!(c.retry_s, 2.0);
        assert_eq!(c.silence_s, 3.0);
        assert!(c.validate().is_ok());
        assert!(toml::from_str::<SerialConfig>("path = \"/dev/x\"\nbaud = 1\nbuad = 2\n").is_err());
        assert!(toml::from_str::<SerialConfig>("path = \"/dev/x\"\n").is_err());
        let bad = |f: fn(&mut SerialConfig), key: &str| {
            let mut b = c.clone();
            f(&mut b);
            let e = b.validate().unwrap_err().to_string();
            assert!(e.contains(key), "{e}");
        };
        bad(|b| b.baud = 0, "baud");
        bad(|b| b.baud = 20_000_000, "baud");
        bad(|b| b.retry_s = -1.0, "retry_s");
        bad(|b| b.retry_s = f64::NAN, "retry_s");
        bad(|b| b.silence_s = 0.0, "silence_s");
        bad(|b| b.path = PathBuf::new(), "path");
    }

    #[tokio::test]
    async fn invalid_config_is_returned_not_retried() {
        let (_stop, rx) = watch::channel(false);
        let counters = Arc::new(LinkCounters::default());
        let mut c = cfg(Path::new("/dev/null"), 2.0, 1.0);
        c.baud = 0;
        let r = run_serial(c, "x".into(), counters.clone(), |_, _, _| {}, rx).await;
        assert!(r.is_err());
        assert_eq!(counters.snapshot(), LinkSnapshot::default());
    }
}
