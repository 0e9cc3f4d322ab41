//! The daemon's path end to end: a capture's device bytes through the pipelines, the
//! iceoryx2 bus and the fusion loop (`georef::daemon::replay::replay`), timed against
//! the offline path (`app::capture_replay::{decode, replay_capture}`) on the same file.
//!
//! Setup (not timed): a capture of the shipped scenario `seed-sr26` without camera
//! frames, cut to the requested length; when the scenario is shorter than that,
//! `seed-i4` (14 min) is used instead, and the table says so.
//!
//! Modes (`cargo bench --bench daemon_loop [-- max|realtime [SECONDS]]`):
//!
//! * `max` (default; `GEOREF_BENCH_MAX_S`, default 600 s of capture): two bus replays
//!   as fast as possible, then the offline pass. Prints wall times, real-time factors
//!   (capture span / wall), the bus path's time as a ratio of the offline one, and
//!   whether the two bus runs' solution streams are identical (a hash of the bits of
//!   `t, lat, lon, h, v_n, q_nb, pos_cov_ned` of every solution; the timing fields
//!   `publish_mono_ns`/`imu_read_mono_ns` are left out) and equal to the offline pass.
//! * `realtime` (or `GEOREF_BENCH_REALTIME_S=SECONDS`, default 600 s): one replay at
//!   `speed: Some(1.0)`, so it takes as long as the capture. Prints the read→publish
//!   latency p50/p99/max from the loop's histogram (10 µs buckets, upper edges), IMU
//!   epochs, missed epochs and late fixes applied by rollback.

use georef::app::capture_replay::{decode, replay_capture};
use georef::app::capture_sim::{CaptureSimOptions, simulate_capture};
use georef::app::replay::ReplayOptions;
use georef::bus::NavMsg;
use georef::daemon::fusion_loop::{LATENCY_BUCKET_NS, latency_quantile_us};
use georef::daemon::replay::{BusReplayOptions, BusRun, replay};
use georef::sim::scenario::Scenario;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

type Error = Box<dyn std::error::Error>;

/// FNV-1a over the bits of a solution's navigation fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct StreamHash {
    h: u64,
    n: u64,
}

/// Per solution: its epoch and the hash of its fields alone (to find a divergence).
type Stream = Vec<(f64, u64)>;

fn first_difference(a: &Stream, b: &Stream) -> Option<(usize, f64)> {
    a.iter()
        .zip(b)
        .position(|(x, y)| x != y)
        .or((a.len() != b.len()).then(|| a.len().min(b.len())))
        .map(|i| (i, a.get(i).or(b.get(i)).map_or(f64::NAN, |x| x.0)))
}

fn differing(a: &Stream, b: &Stream) -> usize {
    a.iter().zip(b).filter(|(x, y)| x != y).count() + a.len().abs_diff(b.len())
}

impl StreamHash {
    fn new() -> Self {
        Self {
            h: 0xcbf2_9ce4_8422_2325,
            n: 0,
        }
    }

    fn of(m: &NavMsg) -> u64 {
        let mut one = Self::new();
        one.add(m);
        one.h
    }

    fn add(&mut self, m: &NavMsg) {
        let fields = [m.t, m.lat, m.lon, m.h]
            .into_iter()
            .chain(m.v_n)
            .chain(m.q_nb)
            .chain(m.pos_cov_ned);
        for x in fields {
            for b in x.to_bits().to_le_bytes() {
                self.h ^= u64::from(b);
                self.h = self.h.wrapping_mul(0x0100_0000_01b3);
            }
        }
        self.n += 1;
    }
}

enum Mode {
    Max(f64),
    Realtime(f64),
}

fn env_s(name: &str) -> Result<Option<f64>, Error> {
    match std::env::var(name) {
        Ok(v) => Ok(Some(v.parse().map_err(|e| format!("{name}={v}: {e}"))?)),
        Err(_) => Ok(None),
    }
}

fn mode() -> Result<Mode, Error> {
    // cargo bench passes `--bench`; everything else is ours.
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let secs = |i: usize| -> Result<Option<f64>, Error> {
        args.get(i)
            .map(|s| s.parse().map_err(|e| format!("seconds {s:?}: {e}").into()))
            .transpose()
    };
    match args.first().map(String::as_str) {
        Some("realtime") => Ok(Mode::Realtime(
            secs(1)?
                .or(env_s("GEOREF_BENCH_REALTIME_S")?)
                .unwrap_or(600.0),
        )),
        Some("max") => Ok(Mode::Max(
            secs(1)?.or(env_s("GEOREF_BENCH_MAX_S")?).unwrap_or(600.0),
        )),
        None => match env_s("GEOREF_BENCH_REALTIME_S")? {
            Some(s) => Ok(Mode::Realtime(s)),
            None => Ok(Mode::Max(env_s("GEOREF_BENCH_MAX_S")?.unwrap_or(600.0))),
        },
        Some(other) => Err(format!("unknown mode {other:?} (max | realtime [SECONDS])").into()),
    }
}

/// Writes a capture of `duration_s` into `dir`; returns its path and the scenario used.
fn make_capture(dir: &Path, duration_s: f64) -> Result<(PathBuf, &'static str), Error> {
    let path = dir.join("bench.mcap");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for name in ["seed-sr26", "seed-i4"] {
        let scenario = Scenario::load(&root.join(format!("config/scenarios/{name}.toml")))?;
        let opts = CaptureSimOptions {
            no_camera: true,
            duration_s: Some(duration_s),
            ..Default::default()
        };
        let report = simulate_capture(&scenario, &opts, &path)?;
        if report.duration_s >= duration_s - 1.0 {
            return Ok((path, name));
        }
        eprintln!(
            "{name} is only {:.0} s long; trying the next scenario",
            report.duration_s
        );
    }
    Err(format!("no shipped scenario is {duration_s} s long").into())
}

fn bus_replay(path: &Path, speed: Option<f64>) -> Result<(BusRun, StreamHash, Stream, f64), Error> {
    let acc = Arc::new(Mutex::new((StreamHash::new(), Stream::new())));
    let sink_acc = acc.clone();
    let opts = BusReplayOptions {
        speed,
        ..Default::default()
    };
    let t = Instant::now();
    let (run, _) = replay(path, None, &opts, move |m: &NavMsg| {
        if let Ok(mut h) = sink_acc.lock() {
            h.0.add(m);
            h.1.push((m.t, StreamHash::of(m)));
        }
    })?;
    let wall = t.elapsed().as_secs_f64();
    let mut acc = acc.lock().map_err(|_| "hash lock poisoned")?;
    let stream = std::mem::take(&mut acc.1);
    Ok((run, acc.0, stream, wall))
}

fn max_us(counts: &[u64]) -> f64 {
    counts.iter().rposition(|&c| c > 0).map_or(f64::NAN, |i| {
        ((i as u64 + 1) * LATENCY_BUCKET_NS) as f64 / 1e3
    })
}

fn run_max(duration_s: f64) -> Result<(), Error> {
    let dir = tempfile::tempdir()?;
    let t = Instant::now();
    let (path, scenario) = make_capture(dir.path(), duration_s)?;
    let sim_s = t.elapsed().as_secs_f64();
    let size_mb = std::fs::metadata(&path)?.len() as f64 / 1e6;

    let (run1, hash1, stream1, wall1) = bus_replay(&path, None)?;
    let (run2, hash2, stream2, wall2) = bus_replay(&path, None)?;

    let t = Instant::now();
    let decoded = decode(&path)?;
    let decode_s = t.elapsed().as_secs_f64();
    let mut offline_hash = StreamHash::new();
    let mut offline_stream = Stream::new();
    let offline = replay_capture(decoded, None, &ReplayOptions::default(), |s| {
        let m = NavMsg::from_solution(s, 0);
        offline_hash.add(&m);
        offline_stream.push((m.t, StreamHash::of(&m)));
        Ok(())
    })?;
    let offline_s = t.elapsed().as_secs_f64();

    let span = run1.span_s;
    let best = wall1.min(wall2);
    println!();
    println!("daemon_loop, mode max: `{scenario}` capture, {span:.1} s of log time,");
    println!(
        "  {size_mb:.1} MB, {} messages, simulated in {sim_s:.2} s (not timed)",
        run1.messages
    );
    println!();
    println!("| path | wall [s] | real-time factor | solutions |");
    println!("|---|---|---|---|");
    for (name, wall, n) in [
        ("bus replay, run 1", wall1, run1.solutions),
        ("bus replay, run 2", wall2, run2.solutions),
        (
            "offline decode + replay_capture",
            offline_s,
            offline.solutions.len() as u64,
        ),
    ] {
        println!("| {name} | {wall:.3} | {:.0}× | {n} |", span / wall);
    }
    println!();
    println!(
        "offline: decode {decode_s:.3} s + replay and evaluation {:.3} s",
        offline_s - decode_s
    );
    println!(
        "bus / offline wall time (best bus run): {:.2}",
        best / offline_s
    );
    println!(
        "two bus runs identical: {} ({} solutions, hash {:016x} / {:016x})",
        if hash1 == hash2 { "yes" } else { "NO" },
        hash1.n,
        hash1.h,
        hash2.h
    );
    println!(
        "bus stream equal to the offline pass: {} ({} / {} solutions)",
        if hash1 == offline_hash { "yes" } else { "no" },
        hash1.n,
        offline_hash.n
    );
    for (name, other) in [("run 2", &stream2), ("offline", &offline_stream)] {
        if let Some((i, t)) = first_difference(&stream1, other) {
            println!(
                "  run 1 vs {name}: {} solutions differ, the first at #{i} (t = {t:.3} s of week)",
                differing(&stream1, other)
            );
        }
    }
    for (name, run) in [("run 1", &run1), ("run 2", &run2)] {
        let f = &run.summary.fusion;
        println!(
            "fusion ({name}): {} IMU epochs, {} missed, {} late fixes applied, {} dropped, {} pending overflow",
            f.imu_messages, f.imu_missed, f.late_applied, f.late_dropped, f.pending_overflow
        );
    }
    Ok(())
}

fn run_realtime(duration_s: f64) -> Result<(), Error> {
    let dir = tempfile::tempdir()?;
    let (path, scenario) = make_capture(dir.path(), duration_s)?;
    eprintln!("replaying {duration_s} s of `{scenario}` at real time…");
    let (run, hash, _, wall) = bus_replay(&path, Some(1.0))?;
    let c = &run.latency_counts;
    let f = &run.summary.fusion;
    let over_10ms = c.last().copied().unwrap_or(0);
    println!();
    println!(
        "daemon_loop, mode realtime: `{scenario}` capture, {:.1} s of log time, wall {wall:.1} s",
        run.span_s
    );
    println!();
    println!("| figure | value |");
    println!("|---|---|");
    println!(
        "| latency read → publish p50 | {:.0} µs |",
        latency_quantile_us(c, 0.5)
    );
    println!("| latency p99 | {:.0} µs |", latency_quantile_us(c, 0.99));
    println!("| latency max | {:.0} µs |", max_us(c));
    println!("| epochs ≥ 10 ms (last bucket) | {over_10ms} |");
    println!("| IMU epochs | {} |", f.imu_messages);
    println!("| missed IMU epochs | {} |", f.imu_missed);
    println!("| late fixes applied (rollback) | {} |", f.late_applied);
    println!(
        "| late fixes decimated (no rollback) | {} |",
        f.late_decimated
    );
    println!("| IMU intervals re-integrated | {} |", f.reintegrated);
    println!("| late fixes dropped | {} |", f.late_dropped);
    println!("| solutions | {} |", hash.n);
    if hash.n == 0 {
        println!("no solutions: the filter was still aligning; replay at least 60 s");
    }
    Ok(())
}

fn main() -> Result<(), Error> {
    match mode()? {
        Mode::Max(s) => run_max(s),
        Mode::Realtime(s) => run_realtime(s),
    }
}
