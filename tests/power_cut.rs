//! No data lost: the recorder against SIGKILL, SIGTERM, a modelled power cut and a
//! full disk, with real processes. `georef run` reads a simulated LN-200 bit stream
//! and NMEA written into pseudo-terminals at their recorded pace (receive stamps
//! shifted onto the capture's log times, as in `daemon_e2e`), so "log time" below is
//! the capture's own clock:
//!
//! * **SIGKILL** (20 seeded kill points): `georef record`, a second process on the
//!   daemon's bus, is killed at a random moment; the file must open with the reader
//!   and with `georef capture info`, and the last message in it must be at most 1 s
//!   (log time) older than the last byte fed before the kill.
//! * **SIGTERM**: the file is complete (summary and the recorder's totals) and holds
//!   everything fed up to the stop, with no loss on the bus.
//! * **Power cut** (20 seeded cut points): SIGKILL keeps the page cache, a power cut
//!   does not. A recorder on the same bus writes through a model disk that holds only
//!   what was synced (`flush`, which is `fdatasync` in the real recorder's
//!   `SyncedFile`), plus a random part of what was written since: a torn tail whose
//!   4 KiB pages are each kept or lost (zeros). Every cut file must read back
//!   everything synced, and lose at most 1 s.
//! * **Full disk**: `georef run --record /dev/full`, and a recording whose file-size
//!   limit (`RLIMIT_FSIZE`, SIGXFSZ ignored) is reached mid-run: the recording stops
//!   with an error naming the file, the health line warns and counts the error, and
//!   solutions keep coming on `georef/nav`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "common/cli.rs"]
mod cli;
use cli::free_port;

use georef::bus::{Bus, NavMsg, Topic};
use georef::capture::{self, CaptureItem, ReadEnd};
use georef::daemon::recorder::{RecorderCounters, RecorderOptions, spawn_recorder_to};
use georef::daemon::serial::pty::SymlinkedPty;
use rand::{Rng, SeedableRng};
use std::io::{self, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Longest loss allowed at a cut [ns of log time].
const MAX_LOSS_NS: i64 = 1_000_000_000;

/// The device bytes of a short simulated run: (log time ns, is IMU, bytes).
fn simulated_streams(dir: &Path, duration_s: f64) -> Vec<(i64, bool, Vec<u8>)> {
    let out = dir.join("sim.mcap");
    cli::simulate_demo(&out, duration_s);
    let mut msgs = Vec::new();
    for item in capture::open(&out).unwrap() {
        if let CaptureItem::Message(m) = item.unwrap() {
            match m.channel.topic.as_str() {
                capture::TOPIC_LN200 => msgs.push((m.log_time as i64, true, m.data)),
                capture::TOPIC_NMEA => msgs.push((m.log_time as i64, false, m.data)),
                _ => {}
            }
        }
    }
    msgs
}

fn signal(child: &Child, sig: rustix::process::Signal) {
    let pid = rustix::process::Pid::from_raw(child.id() as i32).unwrap();
    rustix::process::kill_process(pid, sig).unwrap();
}

fn wait_exit(child: &mut Child, what: &str) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(15),
            "{what} did not exit"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// `georef run` on two PTYs, fed from a thread at the recorded pace.
struct Feed {
    daemon: Child,
    prefix: String,
    log: PathBuf,
    /// Log time of the last message written into a PTY, and of the first.
    fed_ns: Arc<AtomicI64>,
    first_ns: i64,
    stop: Arc<AtomicBool>,
    feeder: Option<std::thread::JoinHandle<()>>,
    _ptys: Arc<Mutex<(SymlinkedPty, SymlinkedPty)>>,
}

impl Feed {
    /// `wrap`: run the daemon through `bash -c` with this prefix (limits, traps).
    fn start(
        dir: &Path,
        tag: &str,
        msgs: Vec<(i64, bool, Vec<u8>)>,
        extra: &[&str],
        wrap: Option<&str>,
    ) -> Feed {
        let imu = SymlinkedPty::new(dir.join(format!("{tag}-ln200"))).unwrap();
        let gps = SymlinkedPty::new(dir.join(format!("{tag}-gps"))).unwrap();
        let prefix = georef::bus::unique_prefix(&format!("georef-pc-{tag}"));
        let log = dir.join(format!("{tag}.log"));
        // A short static alignment, so solutions flow a few seconds in.
        let config = dir.join(format!("{tag}.toml"));
        std::fs::write(&config, "[alignment]\nstatic_time_s = 5.0\n").unwrap();
        let first = msgs[0].0;
        let lead = Duration::from_millis(1500);
        let offset = first - (georef::bus::unix_now_ns() + lead.as_nanos() as i64);
        let t0 = Instant::now() + lead;
        let bin = env!("CARGO_BIN_EXE_georef");
        let mut args: Vec<String> = vec![
            "run".into(),
            "--config".into(),
            config.display().to_string(),
            "--imu-port".into(),
            imu.link().display().to_string(),
            "--gps-port".into(),
            gps.link().display().to_string(),
            "--imu-baud".into(),
            "1000000".into(),
            "--gps-baud".into(),
            "115200".into(),
            "--gpsd-listen".into(),
            format!("127.0.0.1:{}", free_port()),
            "--bus-prefix".into(),
            prefix.clone(),
            "--health-period".into(),
            "0.5".into(),
            format!("--time-offset-ns={offset}"),
        ];
        args.extend(extra.iter().map(|s| (*s).to_owned()));
        let mut cmd = match wrap {
            Some(w) => {
                let mut c = Command::new("bash");
                c.arg("-c")
                    .arg(format!("{w} exec \"$0\" \"$@\""))
                    .arg(bin)
                    .args(&args);
                c
            }
            None => {
                let mut c = Command::new(bin);
                c.args(&args);
                c
            }
        };
        let daemon = cmd
            .env_remove("NOTIFY_SOCKET")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let fed_ns = Arc::new(AtomicI64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let ptys = Arc::new(Mutex::new((imu, gps)));
        let feeder = {
            let (fed_ns, stop, ptys) = (fed_ns.clone(), stop.clone(), ptys.clone());
            std::thread::spawn(move || {
                for (log, is_imu, bytes) in &msgs {
                    if stop.load(Ordering::Relaxed) {
                        return;
                    }
                    let due = t0 + Duration::from_nanos((*log - first) as u64);
                    if let Some(w) = due.checked_duration_since(Instant::now()) {
                        std::thread::sleep(w);
                    }
                    let mut p = ptys.lock().unwrap();
                    let port = if *is_imu { &mut p.0 } else { &mut p.1 };
                    port.write_all(bytes).unwrap();
                    fed_ns.store(*log, Ordering::Release);
                }
            })
        };
        Feed {
            daemon,
            prefix,
            log,
            fed_ns,
            first_ns: first,
            stop,
            feeder: Some(feeder),
            _ptys: ptys,
        }
    }

    fn fed(&self) -> i64 {
        self.fed_ns.load(Ordering::Acquire)
    }

    /// Waits until the daemon has had `s` seconds of input.
    fn wait_fed(&self, s: f64) {
        let t0 = Instant::now();
        while self.fed() < self.first_ns + (s * 1e9) as i64 {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "the feeder is stuck"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until `pred` holds of the daemon's log.
    fn wait_log(&self, what: &str, timeout: Duration, pred: impl Fn(&str) -> bool) -> String {
        let t0 = Instant::now();
        loop {
            let log = std::fs::read_to_string(&self.log).unwrap_or_default();
            if pred(&log) {
                return log;
            }
            assert!(
                t0.elapsed() < timeout,
                "no {what} in the daemon log:\n{log}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Stops feeding and the daemon (SIGTERM); returns its log.
    fn stop(mut self) -> String {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(f) = self.feeder.take() {
            f.join().unwrap();
        }
        signal(&self.daemon, rustix::process::Signal::TERM);
        let status = wait_exit(&mut self.daemon, "the daemon");
        let log = std::fs::read_to_string(&self.log).unwrap();
        assert!(status.success(), "daemon exit {status:?}\n{log}");
        assert!(!log.contains("panicked"), "{log}");
        log
    }
}

/// What a capture file holds: its messages' log times, how the read ended, the
/// recorder's totals, and the bytes of `/ln200/raw`.
struct Read {
    messages: usize,
    last_ns: Option<i64>,
    end: ReadEnd,
    totals: Option<std::collections::BTreeMap<String, String>>,
    gap_records: usize,
}

fn read(path: &Path) -> Read {
    let mut r = capture::open(path).unwrap();
    let mut out = Read {
        messages: 0,
        last_ns: None,
        end: ReadEnd::NotYet,
        totals: None,
        gap_records: 0,
    };
    while let Some(item) = r.next_item().unwrap() {
        match item {
            CaptureItem::Message(m) => {
                out.messages += 1;
                if m.channel.topic == capture::TOPIC_RECORDER_GAPS {
                    out.gap_records += 1;
                }
                out.last_ns = Some(out.last_ns.unwrap_or(0).max(m.log_time as i64));
            }
            CaptureItem::Metadata { name, entries } if name == capture::META_RECORDER => {
                out.totals = Some(entries);
            }
            CaptureItem::Metadata { .. } => {}
        }
    }
    out.end = r.end.clone();
    out
}

fn capture_info_ok(path: &Path) {
    let o = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["capture", "info"])
        .arg(path)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "capture info {}: {}",
        path.display(),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Waits for a file to have a size (the recorder is up: metadata written).
fn wait_file(path: &Path) {
    let t0 = Instant::now();
    while std::fs::metadata(path).map_or(0, |m| m.len()) == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "{} never written",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn sigkill_loses_at_most_a_second_and_sigterm_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let msgs = simulated_streams(dir.path(), 60.0);
    let feed = Feed::start(dir.path(), "kill", msgs, &[], None);
    feed.wait_fed(1.0);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20261218);
    let mut losses = Vec::new();
    for k in 0..20 {
        let path = dir.path().join(format!("kill-{k}.mcap"));
        let mut rec = Command::new(env!("CARGO_BIN_EXE_georef"))
            .args(["record", "--prefix", &feed.prefix, "--out"])
            .arg(&path)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        wait_file(&path);
        let started_fed = feed.fed();
        std::thread::sleep(Duration::from_secs_f64(rng.random_range(0.2..1.6)));
        let fed = feed.fed();
        signal(&rec, rustix::process::Signal::KILL);
        wait_exit(&mut rec, "georef record");
        let r = read(&path);
        assert!(
            matches!(r.end, ReadEnd::Complete | ReadEnd::Truncated { .. }),
            "kill {k}: {:?}",
            r.end
        );
        capture_info_ok(&path);
        // Nothing recorded yet: the loss is what was fed since the recorder started.
        let last = r.last_ns.unwrap_or(started_fed);
        let loss = fed - last;
        losses.push(loss as f64 * 1e-9);
        assert!(
            loss <= MAX_LOSS_NS,
            "kill {k}: {:.3} s lost ({} messages in the file)",
            loss as f64 * 1e-9,
            r.messages
        );
    }
    let max = losses.iter().cloned().fold(f64::MIN, f64::max);
    let mean = losses.iter().sum::<f64>() / losses.len() as f64;
    eprintln!(
        "SIGKILL × 20: every file readable; loss mean {mean:.3} s, max {max:.3} s; {losses:.3?}"
    );

    // SIGTERM: the recorder drains its queues and writes the summary.
    let path = dir.path().join("term.mcap");
    let mut rec = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["record", "--prefix", &feed.prefix, "--out"])
        .arg(&path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_file(&path);
    std::thread::sleep(Duration::from_millis(1500));
    let fed = feed.fed();
    signal(&rec, rustix::process::Signal::TERM);
    let status = wait_exit(&mut rec, "georef record");
    assert!(status.success(), "georef record on SIGTERM: {status:?}");
    let r = read(&path);
    assert_eq!(r.end, ReadEnd::Complete);
    let totals = r.totals.expect("the recorder's totals in the file");
    assert_eq!(totals["dropped"], "0", "{totals:?}");
    assert_eq!(r.gap_records, 0);
    capture_info_ok(&path);
    // Everything fed before the signal is in (the receive stamps are at or after the
    // feed times; the daemon reads a PTY within milliseconds).
    let last = r.last_ns.unwrap();
    eprintln!(
        "SIGTERM: complete file, {} messages, last message {:.3} s after the last byte fed before the signal",
        r.messages,
        (last - fed) as f64 * 1e-9
    );
    assert!(last >= fed - 20_000_000, "last {last} fed {fed}");
    feed.stop();
}

/// The disk under a power cut: `synced` is what `fdatasync` made durable, `cache`
/// what was written (the page cache).
#[derive(Debug, Default)]
struct Disk {
    cache: Vec<u8>,
    synced: Vec<u8>,
    pos: usize,
    syncs: u64,
    /// After each write: (bytes written, bytes synced, log time fed by then).
    writes: Vec<(usize, usize, i64)>,
    /// Every write went to the end of the file (then `cache[..n]` is the file as it
    /// was after any earlier write).
    append_only: bool,
}

#[derive(Debug, Clone)]
struct DiskFile(Arc<Mutex<Disk>>, Arc<AtomicI64>);

impl Write for DiskFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let mut d = self.0.lock().unwrap();
        if d.pos != d.cache.len() {
            d.append_only = false;
        }
        let end = d.pos + buf.len();
        if d.cache.len() < end {
            d.cache.resize(end, 0);
        }
        let pos = d.pos;
        d.cache[pos..end].copy_from_slice(buf);
        d.pos = end;
        let event = (
            d.cache.len(),
            d.synced.len(),
            self.1.load(Ordering::Acquire),
        );
        d.writes.push(event);
        Ok(buf.len())
    }
    /// The real recorder's `flush` is `BufWriter::flush` + `fdatasync`.
    fn flush(&mut self) -> io::Result<()> {
        let mut d = self.0.lock().unwrap();
        d.synced = d.cache.clone();
        d.syncs += 1;
        Ok(())
    }
}

impl Seek for DiskFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        let mut d = self.0.lock().unwrap();
        let p = match pos {
            SeekFrom::Start(p) => p as i64,
            SeekFrom::Current(o) => d.pos as i64 + o,
            SeekFrom::End(o) => d.cache.len() as i64 + o,
        };
        d.pos = usize::try_from(p).map_err(|_| io::Error::other("seek before start"))?;
        Ok(d.pos as u64)
    }
}

/// What survives a power cut: the synced bytes, then a random length of the
/// unsynced tail with each 4 KiB page kept or lost (read back as zeros).
fn power_cut(synced: &[u8], cache: &[u8], rng: &mut impl Rng) -> Vec<u8> {
    let mut out = cache.to_vec();
    out[..synced.len().min(cache.len())].copy_from_slice(&synced[..synced.len().min(cache.len())]);
    let tail = cache.len().saturating_sub(synced.len());
    let keep = if tail == 0 {
        0
    } else {
        rng.random_range(0..=tail)
    };
    out.truncate(synced.len() + keep);
    let mut page = synced.len();
    while page < out.len() {
        let end = ((page / 4096 + 1) * 4096).min(out.len());
        if rng.random_bool(0.5) {
            out[page..end].fill(0);
        }
        page = end;
    }
    out
}

#[test]
fn power_cuts_keep_what_was_synced() {
    let dir = tempfile::tempdir().unwrap();
    let msgs = simulated_streams(dir.path(), 30.0);
    let devices_toml = georef::capture::devices::DeviceConfig::default().to_toml();
    let feed = Feed::start(dir.path(), "cut", msgs, &[], None);
    feed.wait_fed(1.0);
    let disk = Arc::new(Mutex::new(Disk {
        append_only: true,
        ..Disk::default()
    }));
    let counters = Arc::new(RecorderCounters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let handle = spawn_recorder_to(
        &feed.prefix,
        DiskFile(disk.clone(), feed.fed_ns.clone()),
        "model disk".into(),
        devices_toml,
        None,
        &RecorderOptions::default(),
        counters.clone(),
        stop.clone(),
    )
    .unwrap();
    let started_fed = feed.fed();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    // 20 cut instants over 12 s of recording.
    let mut at: Vec<f64> = (0..20).map(|_| rng.random_range(0.1..12.0)).collect();
    at.sort_by(f64::total_cmp);
    let t0 = Instant::now();
    let mut cuts = Vec::new();
    for a in at {
        if let Some(w) = Duration::from_secs_f64(a).checked_sub(t0.elapsed()) {
            std::thread::sleep(w);
        }
        let fed = feed.fed();
        let d = disk.lock().unwrap();
        cuts.push((fed, d.synced.clone(), d.cache.clone()));
    }
    stop.store(true, Ordering::Release);
    let summary = handle.join().unwrap().unwrap();
    let syncs = disk.lock().unwrap().syncs;
    let cut_path = dir.path().join("cut.mcap");
    // Cuts that fell between a chunk's write and its sync (the torn-tail case).
    let torn = cuts.iter().filter(|c| c.2.len() > c.1.len()).count();
    // The recorder syncs right after writing a chunk, so a cut at a random moment
    // almost never finds an unsynced tail: 20 more cuts right after random writes
    // that were not yet synced.
    let mid: Vec<(i64, Vec<u8>, Vec<u8>)> = {
        let d = disk.lock().unwrap();
        assert!(
            d.append_only,
            "the recorder seeks back: the model needs snapshots"
        );
        let pending: Vec<_> = d.writes.iter().filter(|w| w.0 > w.1).collect();
        assert!(!pending.is_empty(), "no write before a sync");
        (0..20)
            .map(|_| {
                let &&(len, synced, fed) = &pending[rng.random_range(0..pending.len())];
                (fed, d.cache[..synced].to_vec(), d.cache[..len].to_vec())
            })
            .collect()
    };
    let mut check = |k: usize, fed: i64, synced: &[u8], cache: &[u8]| -> f64 {
        let bytes = power_cut(synced, cache, &mut rng);
        std::fs::write(&cut_path, &bytes).unwrap();
        let r = read(&cut_path);
        // Damage is allowed only in the unsynced tail.
        match &r.end {
            ReadEnd::Complete | ReadEnd::Truncated { .. } => {}
            ReadEnd::Damaged { offset, reason } => assert!(
                *offset as usize >= synced.len(),
                "cut {k}: damaged at {offset} inside the synced {} bytes: {reason}",
                synced.len()
            ),
            ReadEnd::NotYet => panic!("cut {k}: read did not end"),
        }
        // Every message synced reads back.
        std::fs::write(&cut_path, synced).unwrap();
        let s = read(&cut_path);
        assert!(
            r.messages >= s.messages,
            "cut {k}: {} < {} synced",
            r.messages,
            s.messages
        );
        std::fs::write(&cut_path, &bytes).unwrap();
        capture_info_ok(&cut_path);
        let last = r.last_ns.unwrap_or(started_fed);
        let loss = fed - last;
        assert!(
            loss <= MAX_LOSS_NS,
            "cut {k}: {:.3} s lost ({} bytes synced of {})",
            loss as f64 * 1e-9,
            synced.len(),
            cache.len()
        );
        loss as f64 * 1e-9
    };
    let stats = |l: &[f64]| {
        (
            l.iter().sum::<f64>() / l.len() as f64,
            l.iter().cloned().fold(f64::MIN, f64::max),
        )
    };
    let timed: Vec<f64> = cuts
        .iter()
        .enumerate()
        .map(|(k, (fed, synced, cache))| check(k, *fed, synced, cache))
        .collect();
    let torn_losses: Vec<f64> = mid
        .iter()
        .enumerate()
        .map(|(k, (fed, synced, cache))| check(20 + k, *fed, synced, cache))
        .collect();
    let ((mt, xt), (mm, xm)) = (stats(&timed), stats(&torn_losses));
    eprintln!(
        "power cut: {syncs} syncs, {} messages recorded; 20 cuts at random moments ({torn} with an unsynced tail): loss mean {mt:.3} s, max {xt:.3} s; 20 cuts between a write and its sync (torn tails): loss mean {mm:.3} s, max {xm:.3} s; every file readable",
        summary.messages
    );
    feed.stop();
}

/// Counts `georef/nav` solutions from another thread of this process.
struct NavCounter {
    n: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

impl NavCounter {
    fn start(prefix: &str) -> NavCounter {
        let prefix = prefix.to_owned();
        let n = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (n, stop) = (n.clone(), stop.clone());
            std::thread::spawn(move || {
                let bus = Bus::new(&prefix).unwrap();
                let sub = bus.subscriber::<NavMsg>(Topic::Nav).unwrap();
                while !stop.load(Ordering::Relaxed) {
                    while let Ok(Some(_)) = sub.receive() {
                        n.fetch_add(1, Ordering::Relaxed);
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
            })
        };
        NavCounter { n, stop, thread }
    }

    fn count(&self) -> u64 {
        self.n.load(Ordering::Relaxed)
    }

    /// Waits for `more` solutions beyond `from` (the alignment may still be running
    /// on a loaded machine); returns how many came.
    fn wait_more(&self, from: u64, more: u64, timeout: Duration) -> u64 {
        let t0 = Instant::now();
        while self.count() < from + more && t0.elapsed() < timeout {
            std::thread::sleep(Duration::from_millis(50));
        }
        self.count() - from
    }

    fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().unwrap();
    }
}

#[test]
fn a_full_disk_stops_recording_and_navigation_continues() {
    let dir = tempfile::tempdir().unwrap();
    let msgs = simulated_streams(dir.path(), 30.0);

    // 1. The disk is full from the start: `/dev/full` refuses every write.
    let feed = Feed::start(
        dir.path(),
        "full",
        msgs.clone(),
        &["--record", "/dev/full"],
        None,
    );
    let navs = NavCounter::start(&feed.prefix);
    let log = feed.wait_log("the health warning", Duration::from_secs(20), |l| {
        l.lines().filter(|l| l.contains("recorder stopped")).count() >= 2
    });
    let after = navs.wait_more(navs.count(), 1000, Duration::from_secs(25));
    navs.stop();
    let log = format!("{log}{}", feed.stop());
    assert!(log.contains("/dev/full"), "the error names the file\n{log}");
    assert!(log.contains("not recording, navigation continues"), "{log}");
    assert!(
        log.contains("errors OFF"),
        "the health line shows the recorder off\n{log}"
    );
    eprintln!("/dev/full: recording refused at start, then {after} solutions");
    assert!(
        after >= 1000,
        "solutions after the recorder failed: {after}\n{log}"
    );

    // 2. The disk fills mid-recording: once the recording runs, a file-size limit
    // 1 MB beyond its size (`prlimit` on the running daemon; SIGXFSZ ignored by the
    // shell before exec, as the signal would otherwise kill it), so the recorder's
    // writes past it fail with EFBIG. Set late so the bus's shared-memory files,
    // sized at start, are not affected.
    let path = dir.path().join("limited.mcap");
    let feed = Feed::start(
        dir.path(),
        "fsize",
        msgs,
        &["--record", path.to_str().unwrap()],
        Some("trap '' XFSZ;"),
    );
    let navs = NavCounter::start(&feed.prefix);
    wait_file(&path);
    std::thread::sleep(Duration::from_secs(2));
    let limit = std::fs::metadata(&path).unwrap().len() + (1 << 20);
    let st = Command::new("prlimit")
        .arg(format!("--pid={}", feed.daemon.id()))
        .arg(format!("--fsize={limit}:{limit}"))
        .status()
        .unwrap();
    assert!(st.success(), "prlimit");
    let log = feed.wait_log("the recorder's error", Duration::from_secs(30), |l| {
        l.contains("recording stopped, navigation continues")
    });
    let after = navs.wait_more(navs.count(), 800, Duration::from_secs(20));
    navs.stop();
    feed.wait_log("the health warning", Duration::from_secs(5), |l| {
        l.contains("recorder stopped after a write error")
    });
    let log = format!("{log}{}", feed.stop());
    let err = log
        .lines()
        .find(|l| l.contains("recording stopped, navigation continues"))
        .unwrap();
    eprintln!("file-size limit: {}", err.trim());
    assert!(err.contains("limited.mcap"), "{err}");
    // The health line counts what was written and the error.
    let health = log
        .lines()
        .rev()
        .find(|l| l.contains("| recorder "))
        .unwrap();
    let rec = &health[health.find("| recorder ").unwrap()..];
    eprintln!("last health line: …{rec}");
    assert!(rec.contains("1 errors OFF"), "{rec}");
    assert!(
        after >= 800,
        "solutions after the disk filled: {after}\n{log}"
    );
    // What was written before reads back.
    let r = read(&path);
    assert!(r.messages > 1000, "{} messages kept", r.messages);
    assert!(
        matches!(r.end, ReadEnd::Complete | ReadEnd::Truncated { .. }),
        "{:?}",
        r.end
    );
    let size = std::fs::metadata(&path).unwrap().len();
    eprintln!(
        "file-size limit: {size} bytes kept, {} messages readable, {after} solutions after the error",
        r.messages
    );
    assert!(size <= limit, "{size} > {limit}");
}
