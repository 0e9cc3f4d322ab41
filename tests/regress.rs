//! Regression captures in the gpsd style (`test/daemon/*.log` + `.chk`): every
//! capture in `tests/captures/` is replayed by the real binary, offline
//! (`georef replay F --direct`) and through the daemon's pipelines, bus and fusion
//! loop (`georef replay F --speed max`), and its solution, filtered of volatile
//! fields (wall times, speeds, latencies, paths) and decimated to 1 Hz, is diffed
//! against the golden file `tests/captures/NAME.{direct,bus}.golden`; the decoders'
//! view (`georef capture info`: counts, gaps, error counters) against
//! `NAME.info.golden`.
//!
//! * Check: `cargo test --release --test regress`.
//! * Regenerate after an intended change: `REGENERATE=1 cargo test --release --test regress`;
//!   prints, per file, how many lines changed and by how much each solution column
//!   moved (commit the new golden files with the change that explains them).
//!
//! `tests/captures/make.sh` rebuilds the captures themselves (see its README).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

fn captures_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/captures")
}

/// The two replay paths and their options.
const PATHS: [(&str, &[&str]); 3] = [
    ("info", &[]),
    ("direct", &["--direct"]),
    ("bus", &["--speed", "max"]),
];

/// Solution columns kept, with their printed decimals: position to 0.1 mm, velocity to
/// 0.1 mm/s, attitude to 1e-6° and σ to 0.1 mm (0.1 mm/s, 1e-6°) — far below any
/// meaningful change, far above floating-point noise in a deterministic replay.
const COLUMNS: [(&str, usize); 19] = [
    ("sow", 3),
    ("lat_deg", 9),
    ("lon_deg", 9),
    ("h_m", 4),
    ("vn_mps", 4),
    ("ve_mps", 4),
    ("vd_mps", 4),
    ("roll_deg", 6),
    ("pitch_deg", 6),
    ("yaw_deg", 6),
    ("sn_m", 4),
    ("se_m", 4),
    ("sd_m", 4),
    ("svn_mps", 4),
    ("sve_mps", 4),
    ("svd_mps", 4),
    ("sroll_deg", 6),
    ("spitch_deg", 6),
    ("syaw_deg", 6),
];

/// Drops the volatile parts of the replay's summary: wall time and speed, paths,
/// latencies, VO timing. Everything else (counts of samples, fixes, updates,
/// decoder errors, gates) is kept: it is what a regression shows first.
fn filter_summary(stdout: &str, capture: &Path) -> String {
    let full = capture.display().to_string();
    let mut out = String::new();
    for line in stdout.lines() {
        if line.contains("fusion loop latency") || line.contains("VO worker") {
            continue;
        }
        let mut l = line.replace(&full, capture.file_name().unwrap().to_str().unwrap());
        // "… 6684 solutions in 0.57 s (80× real time) → out.csv"
        if let Some(i) = l.find(" solutions in ") {
            let n_end = i + " solutions".len();
            l.truncate(n_end);
        }
        if let Some(i) = l.find(" → ") {
            l.truncate(i);
        }
        out.push_str(l.trim_end());
        out.push('\n');
    }
    out
}

/// The solution CSV at 1 Hz (the first epoch at or after each whole second of GPS
/// time) plus the last epoch, in the golden precision.
fn filter_solution(csv: &str) -> (usize, String) {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let idx: Vec<usize> = COLUMNS
        .iter()
        .map(|(name, _)| {
            header
                .iter()
                .position(|h| h == name)
                .unwrap_or_else(|| panic!("solution column {name} missing from {header:?}"))
        })
        .collect();
    let rows: Vec<Vec<f64>> = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            idx.iter().map(|&i| f[i].parse::<f64>().unwrap()).collect()
        })
        .collect();
    let mut out = String::new();
    let names: Vec<&str> = COLUMNS.iter().map(|c| c.0).collect();
    writeln!(out, "{}", names.join(" ")).unwrap();
    let mut last_second = None;
    for (k, r) in rows.iter().enumerate() {
        let s = r[0].floor() as i64;
        if last_second == Some(s) && k + 1 != rows.len() {
            continue;
        }
        last_second = Some(s);
        let cells: Vec<String> = r
            .iter()
            .zip(COLUMNS)
            .map(|(v, (_, d))| {
                // No "-0.0000": a sign flip of a zero is not a regression.
                let s = format!("{v:.d$}");
                if s.trim_start_matches('-')
                    .chars()
                    .all(|c| c == '0' || c == '.')
                {
                    s.trim_start_matches('-').to_owned()
                } else {
                    s
                }
            })
            .collect();
        writeln!(out, "{}", cells.join(" ")).unwrap();
    }
    (rows.len(), out)
}

/// `georef capture info`: channels, counts, gaps and every decoder's error counters.
fn info_text(capture: &Path) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["capture", "info"])
        .arg(capture)
        .env("GEOREF_LOG", "error")
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "georef capture info {}",
        capture.display()
    );
    let name = capture.file_name().unwrap().to_str().unwrap();
    let mut g = format!(
        "# georef regression: georef capture info {name}\n# regenerate: REGENERATE=1 cargo test --release --test regress\n"
    );
    g.push_str(&filter_summary(
        &String::from_utf8_lossy(&o.stdout),
        capture,
    ));
    g
}

fn golden_text(capture: &Path, path: &str, opts: &[&str], work: &Path) -> String {
    if path == "info" {
        return info_text(capture);
    }
    let name = capture.file_stem().unwrap().to_str().unwrap();
    let csv = work.join(format!("{name}.{path}.csv"));
    let o = Command::new(env!("CARGO_BIN_EXE_georef"))
        .arg("replay")
        .arg(capture)
        .args(opts)
        .args(["--out-format", "csv", "--out"])
        .arg(&csv)
        .env("GEOREF_LOG", "error")
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "georef replay {} {opts:?}: {}",
        capture.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    let (n, solution) = filter_solution(&std::fs::read_to_string(&csv).unwrap());
    let mut g = String::new();
    writeln!(
        g,
        "# georef regression: {name}.mcap, georef replay {}",
        opts.join(" ")
    )
    .unwrap();
    writeln!(
        g,
        "# regenerate: REGENERATE=1 cargo test --release --test regress"
    )
    .unwrap();
    g.push_str(&filter_summary(
        &String::from_utf8_lossy(&o.stdout),
        capture,
    ));
    writeln!(g, "solutions {n}; at 1 Hz:").unwrap();
    g.push_str(&solution);
    g
}

/// How two golden texts differ: changed lines, the first few, and the largest change
/// of each solution column over the epochs both have.
fn diff_summary(old: &str, new: &str) -> Option<String> {
    if old == new {
        return None;
    }
    let (a, b): (Vec<&str>, Vec<&str>) = (old.lines().collect(), new.lines().collect());
    let changed = a.iter().zip(&b).filter(|(x, y)| x != y).count() + a.len().abs_diff(b.len());
    let mut s = format!("{changed} lines differ ({} → {} lines)\n", a.len(), b.len());
    for (k, (x, y)) in a
        .iter()
        .zip(&b)
        .enumerate()
        .filter(|(_, (x, y))| x != y)
        .take(4)
    {
        writeln!(s, "    line {}:\n      - {x}\n      + {y}", k + 1).unwrap();
    }
    // Solution rows by time.
    let rows = |t: &[&str]| -> std::collections::BTreeMap<String, Vec<f64>> {
        t.iter()
            .filter_map(|l| {
                let v: Vec<f64> = l
                    .split(' ')
                    .map(|c| c.parse::<f64>())
                    .collect::<Result<_, _>>()
                    .ok()?;
                (v.len() == COLUMNS.len())
                    .then(|| (l.split(' ').next().unwrap_or("").to_owned(), v))
            })
            .collect()
    };
    let (ra, rb) = (rows(&a), rows(&b));
    let mut max = [0.0f64; COLUMNS.len()];
    let mut common = 0;
    for (t, va) in &ra {
        if let Some(vb) = rb.get(t) {
            common += 1;
            for (m, (x, y)) in max.iter_mut().zip(va.iter().zip(vb)) {
                *m = m.max((x - y).abs());
            }
        }
    }
    if common > 0 {
        let lat_m = max[1].to_radians() * 6.37e6;
        let lon_m = max[2].to_radians() * 6.37e6 * 29.65f64.to_radians().cos();
        writeln!(
            s,
            "    over {common} common epochs, largest change: north {lat_m:.4} m, east {lon_m:.4} m, h {:.4} m, v {:.4}/{:.4}/{:.4} m/s, roll/pitch/yaw {:.6}/{:.6}/{:.6}°, σ n/e/d {:.4}/{:.4}/{:.4} m",
            max[3], max[4], max[5], max[6], max[7], max[8], max[9], max[10], max[11], max[12]
        )
        .unwrap();
    }
    Some(s)
}

#[test]
fn captures_match_their_golden_solutions() {
    let dir = captures_dir();
    let regenerate = std::env::var_os("REGENERATE").is_some_and(|v| v != "0");
    let mut captures: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    captures.sort();
    assert!(
        captures.len() >= 5,
        "captures in {}: {captures:?}",
        dir.display()
    );
    let work = tempfile::tempdir().unwrap();
    let mut failures = Vec::new();
    for cap in &captures {
        for (path, opts) in PATHS {
            let name = cap.file_stem().unwrap().to_str().unwrap();
            let golden = dir.join(format!("{name}.{path}.golden"));
            let got = golden_text(cap, path, opts, work.path());
            let old = std::fs::read_to_string(&golden).unwrap_or_default();
            let diff = diff_summary(&old, &got);
            let label = golden.file_name().unwrap().to_string_lossy().into_owned();
            match (&diff, regenerate) {
                (None, _) => eprintln!("{label}: unchanged"),
                (Some(d), true) => {
                    std::fs::write(&golden, &got).unwrap();
                    eprintln!("{label}: REGENERATED, {d}");
                }
                (Some(d), false) => {
                    std::fs::write(work.path().join(&label), &got).unwrap();
                    eprintln!("{label}: DIFFERS, {d}");
                    failures.push(label);
                }
            }
        }
    }
    if !failures.is_empty() {
        // Keep the new outputs where they can be diffed by hand.
        let keep = Path::new(env!("CARGO_TARGET_TMPDIR")).join("regress");
        std::fs::create_dir_all(&keep).unwrap();
        for f in &failures {
            std::fs::copy(work.path().join(f), keep.join(f)).unwrap();
        }
        panic!(
            "{} of {} golden files differ: {failures:?}. New outputs in {} (diff -u tests/captures/F {0}/F). If the change is intended: REGENERATE=1 cargo test --release --test regress",
            failures.len(),
            captures.len() * PATHS.len(),
            keep.display()
        );
    }
}

/// Not a test: `tests/captures/make.sh` calls it to turn a simulated capture into a
/// regression capture. Environment: `REGRESS_IN`, `REGRESS_OUT`, and optional
/// `REGRESS_KEEP_DMI=1` (keep `/dmi/raw`, `/events/raw`, `/truth/tapes`),
/// `REGRESS_BIT_ERRORS=1` (flip bits in the LN-200 line bytes and insert garbage),
/// `REGRESS_STATIC_S` (the navigation config's static alignment time).
///
/// Trimmed: the truth channels go (they are 90 % of a capture, and the golden
/// solution is the reference), chunks are zstd-compressed; the navigation config
/// record gets a shorter static alignment so a 40 s capture has a drive after it.
#[test]
#[ignore = "run by tests/captures/make.sh"]
fn make_regression_capture() {
    use georef::capture::{self, CaptureItem, CaptureOptions, CaptureWriter, ChunkCompression};
    use rand::{Rng, SeedableRng};
    use std::collections::BTreeMap;
    let input = PathBuf::from(std::env::var_os("REGRESS_IN").expect("REGRESS_IN"));
    let output = PathBuf::from(std::env::var_os("REGRESS_OUT").expect("REGRESS_OUT"));
    let flag = |k: &str| std::env::var(k).is_ok_and(|v| v == "1");
    let keep_dmi = flag("REGRESS_KEEP_DMI");
    let bit_errors = flag("REGRESS_BIT_ERRORS");
    let static_s: Option<f64> = std::env::var("REGRESS_STATIC_S")
        .ok()
        .map(|s| s.parse().unwrap());
    let mut w = CaptureWriter::create(
        &output,
        CaptureOptions {
            compression: ChunkCompression::Zstd,
            ..Default::default()
        },
    )
    .unwrap();
    let mut channels: BTreeMap<String, capture::ChannelId> = BTreeMap::new();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed);
    let (mut flipped, mut garbage, mut messages) = (0u64, 0u64, 0u64);
    for item in capture::open(&input).unwrap() {
        match item.unwrap() {
            CaptureItem::Metadata { name, mut entries } => {
                if name == capture::META_CONFIG
                    && let (Some(s), Some(t)) = (static_s, entries.get("toml"))
                {
                    let mut table: toml::Table = toml::from_str(t).unwrap();
                    let align = table
                        .entry("alignment")
                        .or_insert_with(|| toml::Value::Table(Default::default()));
                    align
                        .as_table_mut()
                        .unwrap()
                        .insert("static_time_s".into(), toml::Value::Float(s));
                    entries.insert("toml".into(), toml::to_string(&table).unwrap());
                }
                if name == capture::META_SIMULATOR {
                    // Bulky entries (the drawn error series, the 3-D scene) go; the
                    // scenario, seed and drawn constants stay.
                    let bulky: Vec<String> = entries
                        .iter()
                        .filter(|(_, v)| v.len() > 8192)
                        .map(|(k, _)| k.clone())
                        .collect();
                    for k in &bulky {
                        entries.remove(k);
                    }
                    entries.insert("regression_dropped".into(), bulky.join(" "));
                    entries.insert(
                        "regression".into(),
                        format!(
                            "trimmed by tests/captures/make.sh: truth dropped, dmi kept {keep_dmi}, bit errors {bit_errors}, static alignment {static_s:?} s"
                        ),
                    );
                }
                w.write_metadata(&name, entries).unwrap();
            }
            CaptureItem::Message(m) => {
                let topic = m.channel.topic.as_str();
                let keep = match topic {
                    capture::TOPIC_LN200 | capture::TOPIC_NMEA | capture::TOPIC_GPS_FIX => true,
                    capture::TOPIC_DMI | capture::TOPIC_EVENTS | capture::TOPIC_TRUTH_TAPES => {
                        keep_dmi
                    }
                    _ => false,
                };
                if !keep {
                    continue;
                }
                let ch = match channels.get(topic) {
                    Some(c) => *c,
                    None => {
                        let c = w.add_channel_like(&m.channel).unwrap();
                        channels.insert(topic.to_owned(), c);
                        c
                    }
                };
                let mut data = m.data;
                if bit_errors && topic == capture::TOPIC_LN200 {
                    // One byte in 4000 gets a bit flipped (1 bit in 32 000): a few dozen frames
                    // fail their FCS.
                    for b in data.iter_mut() {
                        if rng.random_bool(2.5e-4) {
                            *b ^= 1 << rng.random_range(0..8);
                            flipped += 1;
                        }
                    }
                    // A burst of noise every ~5 s (a loose connector).
                    if rng.random_bool(1.0 / 1000.0) {
                        let junk: Vec<u8> = (0..rng.random_range(64..2048))
                            .map(|_| rng.random())
                            .collect();
                        garbage += junk.len() as u64;
                        w.write(ch, m.log_time, m.publish_time, &junk).unwrap();
                    }
                }
                w.write(ch, m.log_time, m.publish_time, &data).unwrap();
                messages += 1;
            }
        }
    }
    w.finish().unwrap();
    eprintln!(
        "{} → {}: {messages} messages kept, {flipped} bits flipped, {garbage} garbage bytes inserted",
        input.display(),
        output.display()
    );
}
