//! `georef run` end to end: a simulated LN-200 bit stream and NMEA written into
//! pseudo-terminals at their recorded times, the daemon on those ports, TPV read from
//! its gpsd port by a plain JSON client; then compared with `georef replay` of the
//! same capture. The second test unplugs the IMU and injects 1 MB of garbage.

#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "common/cli.rs"]
mod cli;
use cli::free_port;

use georef::bus::{Bus, HealthMsg, Topic};
use georef::capture::{self, CaptureItem};
use georef::daemon::serial::pty::SymlinkedPty;
use georef::ins::NavState;
use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// 40 s stop (static alignment), then driving.
const DURATION_S: f64 = 75.0;

struct Streams {
    /// (log time ns, is IMU, bytes) in log order.
    msgs: Vec<(u64, bool, Vec<u8>)>,
    /// The DMI and tape-event CAN frames: (log time ns, candump line without time).
    can: Vec<(u64, String)>,
    truth: Vec<NavState>,
    week: u32,
}

fn simulate(dir: &Path) -> PathBuf {
    let out = dir.join("demo.mcap");
    cli::simulate_demo(&out, DURATION_S);
    out
}

fn streams(path: &Path) -> Streams {
    let mut r = capture::open(path).unwrap();
    let mut msgs = Vec::new();
    let mut can = Vec::new();
    while let Some(item) = r.next_item().unwrap() {
        if let CaptureItem::Message(m) = item {
            match m.channel.topic.as_str() {
                capture::TOPIC_LN200 => msgs.push((m.log_time, true, m.data)),
                capture::TOPIC_NMEA => msgs.push((m.log_time, false, m.data)),
                capture::TOPIC_DMI | capture::TOPIC_EVENTS => {
                    for line in String::from_utf8(m.data).unwrap().lines() {
                        can.push((m.log_time, line.to_owned()));
                    }
                }
                _ => {}
            }
        }
    }
    can.sort();
    let d = georef::app::capture_replay::decode(path).unwrap();
    Streams {
        msgs,
        can,
        truth: d.truth,
        week: d.week.unwrap(),
    }
}

struct Daemon {
    child: Child,
    log: PathBuf,
    prefix: String,
    port: u16,
}

fn start_daemon(
    dir: &Path,
    imu: &Path,
    gps: &Path,
    offset_ns: i64,
    extra: &[std::ffi::OsString],
) -> Daemon {
    let prefix = georef::bus::unique_prefix("georef-e2e");
    let port = free_port();
    let log = dir.join(format!("{prefix}.log"));
    let child = Command::new(env!("CARGO_BIN_EXE_georef"))
        .arg("run")
        .arg("--imu-port")
        .arg(imu)
        .args(["--imu-baud", "1000000", "--gps-baud", "115200"])
        .arg("--gps-port")
        .arg(gps)
        .arg("--gpsd-listen")
        .arg(format!("127.0.0.1:{port}"))
        .args(["--bus-prefix", &prefix, "--health-period", "1"])
        .arg(format!("--time-offset-ns={offset_ns}"))
        .args(extra)
        .env_remove("NOTIFY_SOCKET")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    Daemon {
        child,
        log,
        prefix,
        port,
    }
}

impl Daemon {
    fn stop(mut self) -> String {
        let pid = rustix::process::Pid::from_raw(self.child.id() as i32).unwrap();
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(15),
                "daemon did not stop on SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        let log = std::fs::read_to_string(&self.log).unwrap();
        assert!(status.success(), "daemon exit {status:?}\n{log}");
        assert!(!log.contains("panicked"), "{log}");
        log
    }
}

/// A plain gpsd JSON client: VERSION, ?WATCH, then every TPV with a fix as
/// (GPS s of week, lat, lon [deg]).
fn gpsd_client(
    port: u16,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<Vec<(f64, f64, f64)>> {
    std::thread::spawn(move || {
        let t0 = Instant::now();
        let stream = loop {
            match TcpStream::connect(("127.0.0.1", port)) {
                Ok(s) => break s,
                Err(_) if t0.elapsed() < Duration::from_secs(20) => {
                    std::thread::sleep(Duration::from_millis(100))
                }
                Err(e) => panic!("gpsd port: {e}"),
            }
        };
        stream
            .set_read_timeout(Some(Duration::from_millis(500)))
            .unwrap();
        let mut w = stream.try_clone().unwrap();
        let mut r = BufReader::new(stream);
        let mut line = String::new();
        r.read_line(&mut line).unwrap();
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["class"], "VERSION");
        w.write_all(b"?WATCH={\"enable\":true,\"json\":true}\n")
            .unwrap();
        let mut out = Vec::new();
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            line.clear();
            match r.read_line(&mut line) {
                Ok(0) => break,
                Ok(_) => {}
                Err(_) => continue,
            }
            let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) else {
                panic!("not JSON: {line}");
            };
            if v["class"] == "TPV" && v["mode"] == 3 {
                let time = v["time"].as_str().unwrap();
                let utc = chrono::DateTime::parse_from_rfc3339(time).unwrap();
                let ns = utc.timestamp_nanos_opt().unwrap();
                let g =
                    georef::gpstime::GpsTime::from_unix_ns(ns, georef::gpstime::LEAP_SECONDS_2017);
                out.push((
                    g.sow,
                    v["lat"].as_f64().unwrap(),
                    v["lon"].as_f64().unwrap(),
                ));
            }
        }
        out
    })
}

fn horizontal_error(
    truth: &georef::eval::Reference,
    t: f64,
    lat_deg: f64,
    lon_deg: f64,
) -> Option<f64> {
    let s = truth.at(t)?;
    let r = georef::earth::Radii::at(s.pos.lat);
    let dn = (lat_deg.to_radians() - s.pos.lat) * (r.meridian + s.pos.h);
    let de = (lon_deg.to_radians() - s.pos.lon) * (r.prime_vertical + s.pos.h) * s.pos.lat.cos();
    Some(dn.hypot(de))
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

/// What to do to the IMU link while feeding, and extra daemon arguments.
#[derive(Clone, Default)]
struct Faults {
    /// Extra arguments of `georef run`.
    args: Vec<std::ffi::OsString>,
    /// Unplug at this feed time [s] for this long [s].
    unplug: Option<(f64, f64)>,
    /// 1 MB of random bytes into the IMU stream at this feed time [s].
    garbage_at: Option<f64>,
}

struct LiveRun {
    tpv: Vec<(f64, f64, f64)>,
    log: String,
    health: Vec<(f64, HealthMsg)>,
    replug_at: Option<f64>,
}

fn live(dir: &Path, s: &Streams, faults: Faults) -> LiveRun {
    let mut imu = SymlinkedPty::new(dir.join("ln200")).unwrap();
    let mut gps = SymlinkedPty::new(dir.join("gps")).unwrap();
    let first = s.msgs[0].0 as i64;
    // Start feeding 2 s after the daemon: the receive stamps, shifted, are the
    // capture's log times.
    let t0 = Instant::now() + Duration::from_secs(2);
    let now_unix = georef::bus::unix_now_ns();
    let offset = first - (now_unix + 2_000_000_000);
    let daemon = start_daemon(dir, imu.link(), gps.link(), offset, &faults.args);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let client = gpsd_client(daemon.port, stop.clone());
    // Watch georef/health from this process (as `georef monitor` does).
    let prefix = daemon.prefix.clone();
    let stop_h = stop.clone();
    let health = std::thread::spawn(move || {
        let bus = Bus::new(&prefix).unwrap();
        let sub = bus.subscriber::<HealthMsg>(Topic::Health).unwrap();
        let t0 = Instant::now();
        let mut out = Vec::new();
        while !stop_h.load(std::sync::atomic::Ordering::Relaxed) {
            while let Ok(Some(h)) = sub.receive() {
                out.push((t0.elapsed().as_secs_f64(), *h.payload()));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        out
    });
    let mut unplugged = false;
    let mut replug_at = None;
    let mut garbage_done = false;
    let health_t0 = Instant::now();
    for (log, is_imu, bytes) in &s.msgs {
        let due = t0 + Duration::from_nanos(*log - first as u64);
        if let Some(w) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(w);
        }
        let feed_t = (*log as i64 - first) as f64 * 1e-9;
        if let Some((at, len)) = faults.unplug {
            if !unplugged && feed_t >= at && replug_at.is_none() {
                imu.unplug().unwrap();
                unplugged = true;
            }
            if unplugged && feed_t >= at + len {
                imu.replug().unwrap();
                unplugged = false;
                replug_at = Some(health_t0.elapsed().as_secs_f64());
            }
        }
        if let Some(at) = faults.garbage_at
            && !garbage_done
            && feed_t >= at
        {
            let mut junk = vec![0u8; 1 << 20];
            let mut x = 0x2545_f491_4f6c_dd1du64;
            for b in junk.iter_mut() {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                *b = x as u8;
            }
            for c in junk.chunks(4096) {
                imu.write_all(c).unwrap();
            }
            garbage_done = true;
        }
        if *is_imu {
            if !unplugged {
                // A full PTY buffer would block: the daemon reads continuously.
                imu.write_all(bytes).unwrap();
            }
        } else {
            gps.write_all(bytes).unwrap();
        }
    }
    std::thread::sleep(Duration::from_millis(500));
    let log = daemon.stop();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let tpv = client.join().unwrap();
    let health = health.join().unwrap();
    LiveRun {
        tpv,
        log,
        health,
        replug_at,
    }
}

/// The replay's solution at each epoch.
fn replay_solutions(path: &Path) -> Vec<(f64, f64, f64)> {
    let (tx, rx) = std::sync::mpsc::channel();
    let _ = georef::daemon::replay::replay(
        path,
        None,
        &georef::daemon::replay::BusReplayOptions::default(),
        move |m: &georef::bus::NavMsg| {
            let _ = tx.send((m.t, m.lat.to_degrees(), m.lon.to_degrees()));
        },
    )
    .unwrap();
    rx.try_iter().collect()
}

#[test]
fn live_daemon_on_ptys_matches_the_replay() {
    let dir = tempfile::tempdir().unwrap();
    let cap = simulate(dir.path());
    let s = streams(&cap);
    let truth = georef::eval::Reference::new(s.truth.clone()).unwrap();
    // The DMI and the tape events on a stand-in CAN bus (a candump log at its
    // recorded pace), camera frames from a stand-in capture, and the recorder on.
    let can_log = dir.path().join("can.log");
    write_candump_log(&can_log, &s.can);
    let frames = dir.path().join("frames.mcap");
    let sent_frames = write_frames(&frames, s.msgs[0].0);
    let config = dir.path().join("georef.toml");
    std::fs::write(
        &config,
        format!(
            "[ports.can]\nsource = \"candump\"\npath = {:?}\n\n[ports.camera]\nsource = \"capture\"\npath = {:?}\n",
            can_log, frames
        ),
    )
    .unwrap();
    let recording = dir.path().join("recorded.mcap");
    let run = live(
        dir.path(),
        &s,
        Faults {
            args: vec![
                "--config".into(),
                config.into(),
                "--record".into(),
                recording.clone().into(),
            ],
            ..Faults::default()
        },
    );
    assert!(
        run.tpv.len() > 200,
        "{} TPV reports\n{}",
        run.tpv.len(),
        run.log
    );
    let replay = replay_solutions(&cap);
    // Compare after the alignment, over the same epochs.
    let t_start = s.truth[0].t + 45.0;
    let mut live_err = Vec::new();
    let mut replay_err = Vec::new();
    for &(t, lat, lon) in run.tpv.iter().filter(|x| x.0 > t_start) {
        let Some(e) = horizontal_error(&truth, t, lat, lon) else {
            continue;
        };
        // TPV times are rounded to the ms: the replay epoch nearest to it.
        let k = replay.partition_point(|x| x.0 < t - 0.0025);
        let Some(&(tr, la, lo)) = replay.get(k) else {
            continue;
        };
        if (tr - t).abs() > 0.0025 {
            continue;
        }
        live_err.push(e);
        replay_err.push(horizontal_error(&truth, tr, la, lo).unwrap());
    }
    let (l, r) = (rms(&live_err), rms(&replay_err));
    eprintln!(
        "daemon on PTYs: {} TPV compared, horizontal RMS {l:.3} m; replay at the same epochs {r:.3} m; week {}",
        live_err.len(),
        s.week
    );
    assert!(live_err.len() > 200);
    assert!(
        (l - r).abs() < 0.05 + 0.1 * r,
        "live {l:.3} m vs replay {r:.3} m\n{}",
        run.log
    );
    assert!(l < 1.0, "live RMS {l}");
    assert!(run.log.contains("health"), "health lines in the log");
    assert!(
        run.health
            .iter()
            .any(|(_, h)| h.mode == georef::bus::mode::GNSS_AIDED)
    );
    check_recording(&recording, &s, &sent_frames, &run.log);
}

/// A `candump -L` log of the capture's CAN frames at their log times.
fn write_candump_log(path: &Path, can: &[(u64, String)]) {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    for (t, line) in can {
        writeln!(
            f,
            "({}.{:06}) {line}",
            t / 1_000_000_000,
            (t % 1_000_000_000) / 1000
        )
        .unwrap();
    }
}

/// A capture holding only small camera frames (3 per second for 20 s from `t0`),
/// each a distinct pattern; returns their pixels.
fn write_frames(path: &Path, t0: u64) -> Vec<Vec<u8>> {
    use georef::capture::foxglove::{RawImage, Timestamp};
    use prost::Message;
    let mut w = georef::capture::CaptureWriter::create(path, Default::default()).unwrap();
    let ch = w
        .add_raw_image_channel(capture::TOPIC_CAMERA, &Default::default())
        .unwrap();
    let (width, height) = (64u32, 48u32);
    let mut sent = Vec::new();
    for k in 0..60u64 {
        let t = t0 + 5_000_000_000 + k * 333_333_333;
        let data: Vec<u8> = (0..width * height)
            .map(|i| ((i as u64 * (k + 3)) % 251) as u8)
            .collect();
        let img = RawImage {
            timestamp: Some(Timestamp::from_unix_ns(t - 10_000_000)),
            width,
            height,
            encoding: "bayer_rggb8".into(),
            step: width,
            data: data.clone(),
            frame_id: "camera".into(),
        };
        w.write(ch, t, t - 10_000_000, &img.encode_to_vec())
            .unwrap();
        sent.push(data);
    }
    w.finish().unwrap();
    sent
}

/// `georef run --record`: every device byte and frame fed is in the recording, no gap
/// is reported, and the recording replays.
fn check_recording(path: &Path, s: &Streams, frames: &[Vec<u8>], log: &str) {
    use georef::capture::foxglove::RawImage;
    use prost::Message;
    let mut r = capture::open(path).unwrap();
    let (mut imu_bytes, mut nmea_bytes, mut can_lines, mut got_frames) =
        (0, 0, Vec::new(), Vec::new());
    let (mut gaps, mut nav) = (0, 0);
    while let Some(item) = r.next_item().unwrap() {
        let CaptureItem::Message(m) = item else {
            continue;
        };
        match m.channel.topic.as_str() {
            capture::TOPIC_LN200 => imu_bytes += m.data.len(),
            capture::TOPIC_NMEA => nmea_bytes += m.data.len(),
            capture::TOPIC_DMI | capture::TOPIC_EVENTS => {
                for line in String::from_utf8(m.data).unwrap().lines() {
                    can_lines.push((m.log_time, line.to_owned()));
                }
            }
            capture::TOPIC_CAMERA => got_frames.push(RawImage::decode(&m.data[..]).unwrap().data),
            capture::TOPIC_RECORDER_GAPS => gaps += 1,
            georef::output::mcap::TOPIC_NAV_FIX => nav += 1,
            _ => {}
        }
    }
    assert!(
        matches!(r.end, capture::ReadEnd::Complete),
        "recording damaged: {:?}",
        r.end
    );
    let fed = |imu: bool| -> usize {
        s.msgs
            .iter()
            .filter(|m| m.1 == imu)
            .map(|m| m.2.len())
            .sum()
    };
    eprintln!(
        "recording: {imu_bytes} LN-200 bytes, {nmea_bytes} NMEA bytes, {} CAN frames, {} camera frames, {nav} solutions, {gaps} gap records",
        can_lines.len(),
        got_frames.len()
    );
    assert_eq!(gaps, 0, "the recorder reported gaps\n{log}");
    assert_eq!(imu_bytes, fed(true), "every LN-200 byte recorded");
    assert_eq!(nmea_bytes, fed(false), "every NMEA byte recorded");
    // The CAN log is played from the daemon's start, so all of it is in; each frame
    // keeps its recorded time.
    // (The log keeps microseconds.)
    can_lines.sort();
    let sent: Vec<_> = s
        .can
        .iter()
        .map(|(t, l)| (t / 1000 * 1000, l.clone()))
        .collect();
    assert!(!sent.is_empty());
    let first_diff = can_lines.iter().zip(&sent).position(|(a, b)| a != b);
    assert!(
        can_lines.len() == sent.len() && first_diff.is_none(),
        "CAN frames: {} recorded, {} sent, first difference at {first_diff:?}: {:?} vs {:?}",
        can_lines.len(),
        sent.len(),
        first_diff.map(|i| &can_lines[i]),
        first_diff.map(|i| &sent[i]),
    );
    assert_eq!(got_frames.len(), frames.len(), "camera frames recorded");
    assert!(got_frames == frames, "every camera frame, pixel for pixel");
    assert!(nav > 1000, "solutions recorded: {nav}");
    // The recording is a capture: it decodes like the simulator's.
    let d = georef::app::capture_replay::decode(path).unwrap();
    assert!(d.imu.len() > 10_000, "{} IMU samples decoded", d.imu.len());
    assert_eq!(
        d.dmi.len(),
        s.can.iter().filter(|c| c.1.contains(" 310#")).count()
    );
    assert_eq!(d.frames.len(), frames.len());
}

#[test]
fn unplugged_imu_reconnects_and_garbage_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let cap = simulate(dir.path());
    let s = streams(&cap);
    let truth = georef::eval::Reference::new(s.truth.clone()).unwrap();
    let faults = Faults {
        unplug: Some((50.0, 1.0)),
        garbage_at: Some(60.0),
        ..Faults::default()
    };
    let run = live(dir.path(), &s, faults);
    // Reconnected within 3 s of the replug, seen on georef/health.
    let replug = run.replug_at.unwrap();
    let reconnected = run
        .health
        .iter()
        .find(|(t, h)| {
            *t > replug - 1.0
                && h.devices[0].reconnects >= 1
                && h.devices[0].state == georef::bus::link_state::STREAMING
        })
        .map(|(t, _)| *t);
    let Some(at) = reconnected else {
        panic!("no reconnect on georef/health\n{}", run.log)
    };
    eprintln!(
        "IMU streaming again {:.2} s after the replug (health period 1 s)",
        at - replug
    );
    assert!(
        at - replug <= 3.0 + 1.0,
        "reconnect {:.2} s after replug",
        at - replug
    );
    let last = run.health.last().unwrap().1;
    let ln200 = last.devices[0];
    eprintln!(
        "ln200 after 1 MB garbage: {} frames, {} checksum errors, {} lost, reconnects {}",
        ln200.frames, ln200.checksum_errors, ln200.gaps, ln200.reconnects
    );
    assert!(
        ln200.checksum_errors > 0 || run.log.contains("garbage"),
        "garbage counted"
    );
    // The solution kept going after both faults, and recovered.
    let end = s.truth.last().unwrap().t;
    let tail: Vec<f64> = run
        .tpv
        .iter()
        .filter(|x| x.0 > end - 5.0)
        .filter_map(|&(t, la, lo)| horizontal_error(&truth, t, la, lo))
        .collect();
    assert!(
        tail.len() > 20,
        "TPV after the faults: {}\n{}",
        tail.len(),
        run.log
    );
    assert!(
        tail.iter().all(|e| e.is_finite() && *e < 3.0),
        "tail errors {tail:?}"
    );
    assert!(run.log.contains("ln200"), "the log names the device");
}
