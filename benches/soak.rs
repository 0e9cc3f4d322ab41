//! Soak: two hours of capture through the daemon's path (pipelines, iceoryx2 bus,
//! fusion loop, nav subscriber; `georef::daemon::replay::replay`) as fast as
//! possible, watching the process's resident memory against capture time.
//!
//! `cargo bench --bench soak` (`GEOREF_SOAK_S=SECONDS` for a shorter run; the
//! warm-up is the first 10 min, or a twelfth of a shorter run).
//!
//! * The capture: the shipped `seed-i4` route (16 min at 65 mph, stop to stop) driven
//!   8 times over, with its three outages (60, 45, 90 s) in every 15 min; 10 Hz GNSS,
//!   DMI, no camera. The simulator's truth channels are left out of the copy that is
//!   replayed (the replay would keep the truth in memory for the accuracy print, a
//!   growth that is not the daemon's). Generated once into
//!   `target/soak/soak-<seconds>s-v1.mcap` and reused (delete it to rebuild).
//! * Memory: `VmRSS` of this process every 50 ms of wall time, tagged with the
//!   capture time of the newest solution. Fails if, after the warm-up, RSS ever
//!   exceeds its value at the end of the warm-up by more than 5 %.
//! * Queues: the fusion core's buffers are fixed-capacity rings allocated once (the
//!   rollback history, pending fixes), and the bus's queues are iceoryx2's fixed
//!   pools, so "growth" shows as overflow counters or missing solutions: fails if any
//!   of pending-fix overflow, history overflow, dropped late DMI readings or missed
//!   IMU epochs is non-zero, or if the solutions received differ from those the loop
//!   published. (One late fix is dropped in every run, 2 h or 40 s alike: the first
//!   fix is valid before the first IMU sample, so no snapshot precedes it; printed.)

use georef::app::capture_sim::{CaptureSimOptions, simulate_capture};
use georef::bus::NavMsg;
use georef::capture::{self, CaptureItem, CaptureWriter};
use georef::daemon::replay::{BusReplayOptions, replay};
use georef::sim::scenario::Scenario;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

type Error = Box<dyn std::error::Error>;

const LOOPS: usize = 8;

fn rss_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse().ok())
        })
        .unwrap_or(0)
}

/// `seed-i4`'s route driven `LOOPS` times, its outages every 900 s.
fn soak_scenario() -> Result<Scenario, Error> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("config/scenarios/seed-i4.toml"))?;
    let mut t: toml::Table = toml::from_str(&text)?;
    t.insert("name".into(), "soak-2h".into());
    t.insert(
        "description".into(),
        "soak: the seed-i4 route driven 8 times, outages every 15 min".into(),
    );
    let route = t
        .get_mut("route")
        .and_then(|r| r.as_table_mut())
        .ok_or("seed-i4 has no [route]")?;
    let segs = route
        .get("segments")
        .and_then(|s| s.as_array())
        .ok_or("seed-i4 has no route segments")?
        .clone();
    let mut all = Vec::new();
    for _ in 0..LOOPS {
        all.extend(segs.iter().cloned());
    }
    route.insert("segments".into(), toml::Value::Array(all));
    let outages = t
        .get("outages")
        .and_then(|o| o.as_array())
        .ok_or("seed-i4 has no outages")?
        .clone();
    let mut every = Vec::new();
    for k in 0..LOOPS {
        for o in &outages {
            let mut o = o.as_table().ok_or("outage")?.clone();
            let s = o
                .get("start_s")
                .and_then(|v| v.as_float())
                .ok_or("start_s")?;
            o.insert("start_s".into(), (s + 900.0 * k as f64).into());
            every.push(toml::Value::Table(o));
        }
    }
    t.insert("outages".into(), toml::Value::Array(every));
    Ok(Scenario::from_toml_str(&toml::to_string(&t)?)?)
}

/// The soak capture, made once: simulated, then copied without the truth channels.
fn soak_capture(duration_s: f64) -> Result<PathBuf, Error> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/soak");
    std::fs::create_dir_all(&dir)?;
    let path = dir.join(format!("soak-{duration_s:.0}s-v1.mcap"));
    if path.exists() {
        eprintln!("reusing {}", path.display());
        return Ok(path);
    }
    let sim = dir.join("soak-sim.mcap");
    let t = Instant::now();
    let report = simulate_capture(
        &soak_scenario()?,
        &CaptureSimOptions {
            no_camera: true,
            duration_s: Some(duration_s),
            ..Default::default()
        },
        &sim,
    )?;
    let sim_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let tmp = dir.join("soak-trim.mcap");
    let mut w = CaptureWriter::create(&tmp, Default::default())?;
    let mut channels: BTreeMap<String, capture::ChannelId> = BTreeMap::new();
    for item in capture::open(&sim)? {
        match item? {
            CaptureItem::Metadata { name, entries } => w.write_metadata(&name, entries)?,
            CaptureItem::Message(m) => {
                let topic = m.channel.topic.as_str();
                if topic.starts_with("/truth/") {
                    continue;
                }
                let ch = match channels.get(topic) {
                    Some(c) => *c,
                    None => {
                        let c = w.add_channel_like(&m.channel)?;
                        channels.insert(topic.to_owned(), c);
                        c
                    }
                };
                w.write(ch, m.log_time, m.publish_time, &m.data)?;
            }
        }
    }
    w.finish()?;
    std::fs::rename(&tmp, &path)?;
    std::fs::remove_file(&sim)?;
    eprintln!(
        "made {} ({:.0} s of capture, {:.0} MB): simulated in {sim_s:.0} s, truth removed in {:.0} s",
        path.display(),
        report.duration_s,
        std::fs::metadata(&path)?.len() as f64 / 1e6,
        t.elapsed().as_secs_f64()
    );
    Ok(path)
}

fn main() -> Result<(), Error> {
    let duration_s: f64 = match std::env::var("GEOREF_SOAK_S") {
        Ok(v) => v.parse().map_err(|e| format!("GEOREF_SOAK_S={v}: {e}"))?,
        Err(_) => 7200.0,
    };
    let warmup_s = (duration_s / 12.0).min(600.0);
    let path = soak_capture(duration_s)?;

    // Capture time of the newest solution [s since the first], for the sampler.
    let first_t = Arc::new(AtomicU64::new(f64::NAN.to_bits()));
    let now_t = Arc::new(AtomicU64::new(0f64.to_bits()));
    let received = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let sampler = {
        let (now_t, done) = (now_t.clone(), done.clone());
        std::thread::spawn(move || {
            let mut samples = Vec::new();
            while !done.load(Ordering::Relaxed) {
                samples.push((f64::from_bits(now_t.load(Ordering::Relaxed)), rss_kb()));
                std::thread::sleep(Duration::from_millis(50));
            }
            samples
        })
    };
    let rss_start = rss_kb();
    let wall = Instant::now();
    let (run, _) = {
        let (first_t, now_t, received) = (first_t.clone(), now_t.clone(), received.clone());
        replay(
            &path,
            None,
            &BusReplayOptions::default(),
            move |m: &NavMsg| {
                let mut f = f64::from_bits(first_t.load(Ordering::Relaxed));
                if f.is_nan() {
                    f = m.t;
                    first_t.store(f.to_bits(), Ordering::Relaxed);
                }
                now_t.store((m.t - f).to_bits(), Ordering::Relaxed);
                received.fetch_add(1, Ordering::Relaxed);
            },
        )?
    };
    let wall_s = wall.elapsed().as_secs_f64();
    done.store(true, Ordering::Relaxed);
    let samples = sampler.join().map_err(|_| "sampler panicked")?;

    // RSS at a capture time: the last sample at or before it.
    let at = |t: f64| samples.iter().rev().find(|s| s.0 <= t).map_or(0, |s| s.1);
    let end_t = samples.last().map_or(0.0, |s| s.0);
    let rss_warm = at(warmup_s);
    let (peak_t, peak) = samples
        .iter()
        .filter(|s| s.0 >= warmup_s)
        .map(|s| (s.0, s.1))
        .fold((0.0, 0), |a, b| if b.1 > a.1 { b } else { a });
    let growth = |v: u64| (v as f64 / rss_warm.max(1) as f64 - 1.0) * 100.0;
    let f = &run.summary.fusion;
    let n = received.load(Ordering::Relaxed);
    let (hist_len, hist_s) = (run.fusion_buffer_bytes, run.history_s);

    println!();
    println!(
        "soak: {:.0} s of capture ({} messages) through the bus path in {wall_s:.0} s ({:.0}× real time), {}",
        run.span_s,
        run.messages,
        run.span_s / wall_s,
        path.display()
    );
    println!();
    println!("| capture time | RSS |");
    println!("|---|---|");
    println!(
        "| start (before the replay) | {:.1} MB |",
        rss_start as f64 / 1024.0
    );
    let mut marks = vec![warmup_s];
    for m in [1800.0, 3600.0, 5400.0] {
        if m < end_t {
            marks.push(m);
        }
    }
    for m in marks {
        println!(
            "| {:.0} min | {:.1} MB ({:+.2} %) |",
            m / 60.0,
            at(m) as f64 / 1024.0,
            growth(at(m))
        );
    }
    // Not the very last samples: they see the bus being torn down.
    let late = at(end_t - 30.0);
    println!(
        "| {:.1} min (30 s before the end) | {:.1} MB ({:+.2} %) |",
        (end_t - 30.0) / 60.0,
        late as f64 / 1024.0,
        growth(late)
    );
    println!(
        "| peak after warm-up ({:.0} min) | {:.1} MB ({:+.2} %) |",
        peak_t / 60.0,
        peak as f64 / 1024.0,
        growth(peak)
    );
    println!();
    println!("| queue / counter | value |");
    println!("|---|---|");
    println!("| IMU epochs taken by the loop | {} |", f.imu_messages);
    println!("| solutions received on georef/nav | {n} |");
    println!("| missed IMU epochs | {} |", f.imu_missed);
    println!("| IMU messages refused | {} |", f.imu_refused);
    println!(
        "| fusion buffers (rollback history, fixed) | {:.1} MB, {hist_s:.1} s |",
        hist_len as f64 / 1e6
    );
    println!("| history overflow | {} |", f.history_overflow);
    println!("| pending-fix overflow | {} |", f.pending_overflow);
    println!(
        "| late fixes applied / dropped | {} / {} |",
        f.late_applied, f.late_dropped
    );
    println!(
        "| late DMI applied / dropped | {} / {} |",
        f.aiding_late_applied, f.aiding_late_dropped
    );
    println!(
        "| LN-200 frames / FCS errors / lost | {} / {} / {} |",
        run.ln200.link.frames, run.ln200.link.fcs_errors, run.ln200.lost_frames
    );

    let mut failures = Vec::new();
    if growth(peak) > 5.0 {
        failures.push(format!(
            "RSS grew {:.2} % after the warm-up ({:.1} → {:.1} MB at {:.0} min)",
            growth(peak),
            rss_warm as f64 / 1024.0,
            peak as f64 / 1024.0,
            peak_t / 60.0
        ));
    }
    if end_t < duration_s * 0.95 {
        failures.push(format!("the replay covered only {end_t:.0} s"));
    }
    for (name, v) in [
        ("missed IMU epochs", f.imu_missed),
        ("history overflow", f.history_overflow),
        ("pending-fix overflow", f.pending_overflow),
        ("late aiding dropped", f.aiding_late_dropped),
    ] {
        if v != 0 {
            failures.push(format!("{name}: {v}"));
        }
    }
    if n != f.solutions {
        failures.push(format!(
            "{n} solutions received, {} published: a queue lost some",
            f.solutions
        ));
    }
    if failures.is_empty() {
        println!(
            "\nsoak: PASS (RSS flat within 5 % after the warm-up, no queue grew or overflowed)"
        );
        Ok(())
    } else {
        for f in &failures {
            eprintln!("soak FAILED: {f}");
        }
        Err(failures.join("; ").into())
    }
}
