//! The `georef replay` command-line contract, through the binary:
//!
//! ```text
//! georef replay --imu FILE [--imu-format kf-gins|euroc|kitti00] [--imu-rate HZ]
//!     [--gnss FILE --gnss-format kf-gins|kitti00] [--outage START:END]...
//!     [--init-from NAVFILE] [--start SOW] [--end SOW] [--config TOML]
//!     --out FILE [--out-format kf-gins|tum|csv|geojson] [--out-rate HZ]
//! ```
//!
//! * every output format gives a file its reader (or a JSON parser) accepts;
//! * `--out-rate 1` gives one epoch per second; `--start`/`--end` bound the output;
//! * bad input exits non-zero with a message naming the file, the line and the problem
//!   (wrong column count, NaN, time going backwards, a missing file), or the option and
//!   the value (unknown format, bad outage window, invalid configuration value);
//! * nothing panics, and no progress bar is drawn when stderr is not a terminal.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// About 80 s: static alignment in the stop, then a speed-up, a curve and a straight.
const ROUTE_TOML: &str = r#"
name = "replay-cli"
start_lat_deg = 29.6516
start_lon_deg = -82.3248
start_h_m = 30.0
start_heading_deg = 35.0

[[segments]]
kind = "stop"
duration_s = 35.0

[[segments]]
kind = "speed"
to_mps = 12.0
accel_mps2 = 1.0

[[segments]]
kind = "curve"
radius_m = 150.0
direction = "left"
arc_length_m = 100.0
spiral_in_m = 40.0
spiral_out_m = 40.0
superelevation = 0.04

[[segments]]
kind = "straight"
length_m = 200.0
"#;

const T0: f64 = georef::app::simulate::SIM_T0_SOW;
/// Seconds of solution at least (alignment takes 30 s of the 35 s stop; ~79 s in all).
const MIN_SOLUTION_S: usize = 40;

struct Sim {
    _dir: tempfile::TempDir,
    root: PathBuf,
    imu: PathBuf,
    gnss: PathBuf,
    truth: PathBuf,
}

fn sim() -> &'static Sim {
    static SIM: OnceLock<Sim> = OnceLock::new();
    SIM.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"));
        let root = dir.path().to_path_buf();
        let route = root.join("route.toml");
        std::fs::write(&route, ROUTE_TOML).unwrap_or_else(|e| panic!("write route: {e}"));
        let data = root.join("sim");
        let out = georef(&[
            "simulate",
            "--route",
            s(&route),
            "--seed",
            "5",
            "--out",
            s(&data),
        ]);
        assert!(
            out.status.success(),
            "simulate failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Sim {
            imu: data.join("imu.txt"),
            gnss: data.join("gnss.txt"),
            truth: data.join("truth.nav"),
            root,
            _dir: dir,
        }
    })
}

fn s(p: &Path) -> &str {
    p.to_str()
        .unwrap_or_else(|| panic!("non-UTF-8 path {}", p.display()))
}

fn georef(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(args)
        .env_remove("GEOREF_LOG")
        .output()
        .unwrap_or_else(|e| panic!("cannot run georef: {e}"))
}

fn stderr_of(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// No panic and no progress bar (stderr is a pipe here).
fn assert_clean_stderr(args: &[&str], stderr: &str) {
    assert!(
        !stderr.contains("panicked"),
        "georef {args:?} panicked:\n{stderr}"
    );
    for bar in ['\r', '█', '░', '▏', '▕'] {
        assert!(
            !stderr.contains(bar),
            "progress bar character {bar:?} on a pipe for {args:?}:\n{stderr}"
        );
    }
    assert!(
        !stderr.contains("\x1b[2K"),
        "terminal line erase on a pipe for {args:?}"
    );
    assert!(
        !stderr.lines().any(|l| l.trim_end().ends_with(" left")),
        "progress line on a pipe for {args:?}"
    );
}

fn run_ok(args: &[&str]) -> String {
    let out = georef(args);
    let stderr = stderr_of(&out);
    assert!(
        out.status.success(),
        "georef {args:?} failed ({}):\n{stderr}",
        out.status
    );
    assert_clean_stderr(args, &stderr);
    stderr
}

/// Runs a command that must fail; returns its stderr, checked to contain every `needle`.
fn run_err(args: &[&str], needles: &[&str]) -> String {
    let out = georef(args);
    let stderr = stderr_of(&out);
    assert!(
        !out.status.success(),
        "georef {args:?} succeeded but should fail:\n{stderr}"
    );
    assert!(
        out.status.code().is_some(),
        "georef {args:?} was killed by a signal: {}",
        out.status
    );
    assert_clean_stderr(args, &stderr);
    for n in needles {
        assert!(
            stderr.contains(n),
            "georef {args:?}: message lacks {n:?}:\n{stderr}"
        );
    }
    stderr
}

/// `georef replay` on the simulated files with `extra` options, output into `name`.
fn replay_to(name: &str, extra: &[&str]) -> PathBuf {
    let sim = sim();
    let out = sim.root.join(name);
    let mut args = vec![
        "replay",
        "--imu",
        s(&sim.imu),
        "--gnss",
        s(&sim.gnss),
        "--gnss-format",
        "kf-gins",
    ];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--out", s(&out)]);
    run_ok(&args);
    out
}

fn read_text(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("read {}: {e}", p.display()))
}

/// A copy of the simulated IMU file with data line `line_no` (1-based) replaced.
fn imu_with_line(name: &str, line_no: usize, replacement: &str) -> PathBuf {
    let text = read_text(&sim().imu);
    let mut lines: Vec<&str> = text.lines().collect();
    assert!(lines.len() > line_no, "the IMU file is too short");
    lines[line_no - 1] = replacement;
    let p = sim().root.join(name);
    std::fs::write(&p, lines.join("\n") + "\n")
        .unwrap_or_else(|e| panic!("write {}: {e}", p.display()));
    p
}

fn imu_line(line_no: usize) -> String {
    read_text(&sim().imu)
        .lines()
        .nth(line_no - 1)
        .unwrap_or_else(|| panic!("no line {line_no}"))
        .to_string()
}

fn fields(line: &str) -> Vec<f64> {
    line.split(|c: char| c == ',' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse()
                .unwrap_or_else(|e| panic!("field {t:?} of {line:?}: {e}"))
        })
        .collect()
}

// ---------------------------------------------------------------- output formats

#[test]
fn kfgins_output_is_readable_as_a_navigation_file() {
    let out = replay_to("all.nav", &[]);
    let recs = georef::datasets::read_kfgins_nav(&out).unwrap_or_else(|e| panic!("{e}"));
    // Self-alignment ends within the stop; 200 Hz to the end of the run.
    assert!(recs.len() > MIN_SOLUTION_S * 200, "{} epochs", recs.len());
    let (first, last) = (recs[0].nav.t, recs[recs.len() - 1].nav.t);
    assert!(first > T0 && first < T0 + 35.0, "first epoch {first}");
    let expected = ((last - first) * 200.0).round() as usize + 1;
    assert_eq!(recs.len(), expected, "one epoch per IMU sample");
    let truth = georef::datasets::read_kfgins_nav(&sim().truth).unwrap_or_else(|e| panic!("{e}"));
    let end_truth = truth
        .iter()
        .find(|r| (r.nav.t - last).abs() < 1e-6)
        .unwrap_or_else(|| panic!("no truth at {last}"));
    let err = recs[recs.len() - 1]
        .nav
        .pos
        .ned_from(&end_truth.nav.pos)
        .norm();
    assert!(
        err < 2.0,
        "final position error {err} m: the solution is not a navigation solution"
    );
}

#[test]
fn csv_output_has_the_header_and_numeric_rows() {
    let out = replay_to("all.csv", &["--out-format", "csv"]);
    let text = read_text(&out);
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(georef::output::CSV_HEADER));
    let columns = georef::output::CSV_HEADER.split(',').count();
    let mut n = 0;
    for line in lines {
        assert_eq!(fields(line).len(), columns, "row {line:?}");
        n += 1;
    }
    assert!(n > MIN_SOLUTION_S * 200, "{n} rows");
}

#[test]
fn geojson_output_parses_as_a_feature_collection() {
    let out = replay_to(
        "all.geojson",
        &["--out-format", "geojson", "--out-rate", "10"],
    );
    let v: serde_json::Value = serde_json::from_str(&read_text(&out))
        .unwrap_or_else(|e| panic!("{}: not JSON: {e}", out.display()));
    assert_eq!(v["type"], "FeatureCollection");
    let coords = v["features"][0]["geometry"]["coordinates"]
        .as_array()
        .unwrap_or_else(|| panic!("no LineString coordinates"));
    assert!(
        coords.len() > MIN_SOLUTION_S * 10,
        "{} points",
        coords.len()
    );
    for c in coords {
        let lon = c[0].as_f64().unwrap_or(f64::NAN);
        let lat = c[1].as_f64().unwrap_or(f64::NAN);
        assert!(
            (lon + 82.33).abs() < 0.05 && (lat - 29.65).abs() < 0.05,
            "point {c}"
        );
    }
}

#[test]
fn tum_output_has_the_origin_comment_and_eight_columns() {
    let out = replay_to("all.tum", &["--out-format", "tum"]);
    let text = read_text(&out);
    let first = text.lines().next().unwrap_or_default();
    assert!(
        first.starts_with("# origin lat_deg="),
        "first line {first:?}"
    );
    let rows: Vec<Vec<f64>> = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(fields)
        .collect();
    assert!(rows.len() > MIN_SOLUTION_S * 200, "{} rows", rows.len());
    for r in &rows {
        assert_eq!(r.len(), 8, "row {r:?}");
        let qn = (r[4] * r[4] + r[5] * r[5] + r[6] * r[6] + r[7] * r[7]).sqrt();
        assert!((qn - 1.0).abs() < 1e-6, "quaternion norm {qn}");
    }
}

// ---------------------------------------------------------------- rates and spans

#[test]
fn out_rate_one_gives_one_epoch_per_second() {
    let all = georef::datasets::read_kfgins_nav(replay_to("rate-all.nav", &[]))
        .unwrap_or_else(|e| panic!("{e}"));
    let out = replay_to("rate1.nav", &["--out-rate", "1"]);
    let recs = georef::datasets::read_kfgins_nav(&out).unwrap_or_else(|e| panic!("{e}"));
    let span = all[all.len() - 1].nav.t - all[0].nav.t;
    assert!(
        (recs.len() as f64 - span).abs() <= 1.5,
        "{} epochs over {span:.1} s",
        recs.len()
    );
    for w in recs.windows(2) {
        assert!(
            (w[1].nav.t - w[0].nav.t - 1.0).abs() < 1e-6,
            "step {} → {}",
            w[0].nav.t,
            w[1].nav.t
        );
    }
    for r in &recs {
        assert!(
            (r.nav.t - r.nav.t.round()).abs() < 1e-6,
            "epoch {} is not on the 1 s grid",
            r.nav.t
        );
    }
}

#[test]
fn start_end_and_init_from_bound_the_output() {
    let (start, end) = (T0 + 45.0, T0 + 60.0);
    let (a, b) = (format!("{start}"), format!("{end}"));
    let out = replay_to(
        "span.nav",
        &["--init-from", s(&sim().truth), "--start", &a, "--end", &b],
    );
    let recs = georef::datasets::read_kfgins_nav(&out).unwrap_or_else(|e| panic!("{e}"));
    assert!(!recs.is_empty());
    assert!(
        recs.iter()
            .all(|r| r.nav.t > start - 1e-6 && r.nav.t < end + 1e-6),
        "epochs outside [{a}, {b}]"
    );
    assert!(
        (recs[0].nav.t - start).abs() < 0.01 && (recs[recs.len() - 1].nav.t - end).abs() < 0.01
    );
    assert_eq!(
        recs[0].week, 2390,
        "the week comes from the --init-from file"
    );
}

#[test]
fn outage_windows_are_accepted_repeatedly() {
    let w1 = format!("{}:{}", T0 + 40.0, T0 + 50.0);
    let w2 = format!("{}:{}", T0 + 60.0, T0 + 70.0);
    let out = replay_to("outages.nav", &["--outage", &w1, "--outage", &w2]);
    assert!(georef::datasets::read_kfgins_nav(&out).is_ok_and(|r| !r.is_empty()));
}

#[test]
fn a_config_file_is_used() {
    let cfg = sim().root.join("ok.toml");
    std::fs::write(&cfg, "[nhc]\nenabled = false\n").unwrap_or_else(|e| panic!("write: {e}"));
    let out = sim().root.join("config.nav");
    let args = replay_args(
        s(&sim().imu),
        &[
            "--gnss",
            s(&sim().gnss),
            "--gnss-format",
            "kf-gins",
            "--config",
            s(&cfg),
        ],
        s(&out),
    );
    let stderr = run_ok(&args);
    // The configuration in force is logged at start-up.
    assert!(
        stderr.contains("nhc.enabled = false"),
        "config not logged/used:\n{stderr}"
    );
    assert!(georef::datasets::read_kfgins_nav(&out).is_ok_and(|r| !r.is_empty()));
    // The same value given by `--set` instead of a file: the same solution.
    let set = replay_to("set.nav", &["--set", "nhc.enabled=false"]);
    assert_eq!(read_text(&set), read_text(&out));
}

/// An IMU file at a rate other than the configured one: without `--imu-rate` the file's
/// rate is used (and said), so static alignment and ZUPT still work.
#[test]
fn imu_rate_comes_from_the_file_when_not_given() {
    let root = &sim().root;
    let data = root.join("sim100");
    run_ok(&[
        "simulate",
        "--route",
        s(&root.join("route.toml")),
        "--seed",
        "6",
        "--imu-rate",
        "100",
        "--out",
        s(&data),
    ]);
    let out = root.join("rate100.nav");
    let stderr = run_ok(&[
        "replay",
        "--imu",
        s(&data.join("imu.txt")),
        "--gnss",
        s(&data.join("gnss.txt")),
        "--gnss-format",
        "kf-gins",
        "--out",
        s(&out),
    ]);
    assert!(
        stderr.contains("runs at 100.00 Hz"),
        "no rate warning:\n{stderr}"
    );
    assert!(
        stderr.contains("imu.rate_hz = 100"),
        "rate in force not logged:\n{stderr}"
    );
    assert!(
        stderr.contains("static alignment done"),
        "no static alignment:\n{stderr}"
    );
    let recs = georef::datasets::read_kfgins_nav(&out).unwrap_or_default();
    assert!(recs.len() > MIN_SOLUTION_S * 100, "{} epochs", recs.len());
}

// ---------------------------------------------------------------- bad input

fn replay_args<'a>(imu: &'a str, extra: &[&'a str], out: &'a str) -> Vec<&'a str> {
    let mut v = vec!["replay", "--imu", imu];
    v.extend_from_slice(extra);
    v.extend_from_slice(&["--out", out]);
    v
}

#[test]
fn wrong_column_count_names_file_line_and_problem() {
    let imu = imu_with_line("cols.txt", 7, "356400.035000 0.1 0.2 0.3");
    let out = sim().root.join("cols.nav");
    run_err(
        &replay_args(s(&imu), &[], s(&out)),
        &[
            s(&imu),
            ":7:",
            "wrong column count",
            "expected 7",
            "found 4",
        ],
    );
}

#[test]
fn nan_names_file_line_and_column() {
    let line = imu_line(12);
    let mut f: Vec<&str> = line.split_whitespace().collect();
    f[3] = "NaN";
    let imu = imu_with_line("nan.txt", 12, &f.join(" "));
    let out = sim().root.join("nan.nav");
    run_err(
        &replay_args(s(&imu), &[], s(&out)),
        &[s(&imu), ":12:", "column 4", "NaN", "not a finite number"],
    );
}

#[test]
fn time_going_backwards_names_file_and_line() {
    let imu = imu_with_line("back.txt", 20, &imu_line(5));
    let out = sim().root.join("back.nav");
    run_err(
        &replay_args(s(&imu), &[], s(&out)),
        &[s(&imu), ":20:", "non-monotonic time"],
    );
}

#[test]
fn bad_gnss_line_names_the_gnss_file() {
    let text = read_text(&sim().gnss);
    let mut lines: Vec<&str> = text.lines().collect();
    lines[2] = "356402.000000 29.6 -82.3 30.0 0.6";
    let gnss = sim().root.join("bad-gnss.txt");
    std::fs::write(&gnss, lines.join("\n")).unwrap_or_else(|e| panic!("write: {e}"));
    let out = sim().root.join("bad-gnss.nav");
    let args = replay_args(
        s(&sim().imu),
        &["--gnss", s(&gnss), "--gnss-format", "kf-gins"],
        s(&out),
    );
    run_err(&args, &[s(&gnss), ":3:", "wrong column count", "found 5"]);
}

#[test]
fn missing_files_are_named() {
    let root = &sim().root;
    let missing = root.join("does-not-exist.txt");
    let out = root.join("missing.nav");
    run_err(
        &replay_args(s(&missing), &[], s(&out)),
        &[s(&missing), "cannot read the file"],
    );
    let args = replay_args(
        s(&sim().imu),
        &["--gnss", s(&missing), "--gnss-format", "kf-gins"],
        s(&out),
    );
    run_err(&args, &[s(&missing), "cannot read the file"]);
    let args = replay_args(s(&sim().imu), &["--init-from", s(&missing)], s(&out));
    run_err(&args, &[s(&missing), "cannot read the file"]);
    let args = replay_args(s(&sim().imu), &["--config", s(&missing)], s(&out));
    run_err(&args, &[s(&missing)]);
    let unwritable = root.join("no-such-dir/out.nav");
    let args = replay_args(
        s(&sim().imu),
        &["--gnss", s(&sim().gnss), "--gnss-format", "kf-gins"],
        s(&unwritable),
    );
    run_err(&args, &[s(&unwritable)]);
}

#[test]
fn unknown_format_values_are_rejected_with_the_choices() {
    let out = sim().root.join("fmt.nav");
    let (imu, o) = (s(&sim().imu), s(&out));
    run_err(
        &replay_args(imu, &["--imu-format", "kf-gnss"], o),
        &["kf-gnss", "--imu-format", "kf-gins", "euroc", "kitti00"],
    );
    run_err(
        &replay_args(
            imu,
            &["--gnss", s(&sim().gnss), "--gnss-format", "rinex"],
            o,
        ),
        &["rinex", "--gnss-format", "kf-gins", "kitti00"],
    );
    run_err(
        &replay_args(imu, &["--out-format", "kml"], o),
        &["kml", "--out-format", "geojson", "tum", "csv"],
    );
    // --gnss needs --gnss-format.
    run_err(
        &replay_args(imu, &["--gnss", s(&sim().gnss)], o),
        &["--gnss-format"],
    );
}

#[test]
fn bad_outage_windows_are_rejected() {
    let out = sim().root.join("outage-bad.nav");
    let (imu, o) = (s(&sim().imu), s(&out));
    for (bad, why) in [
        ("356450", "START:END"),
        ("356460:356450", "START < END"),
        ("abc:356450", "bad start"),
        ("356450:", "bad end"),
        ("356450:inf", "finite"),
    ] {
        run_err(
            &replay_args(imu, &["--outage", bad], o),
            &["--outage", bad, why],
        );
    }
}

#[test]
fn invalid_config_values_are_named_with_the_file() {
    let root = &sim().root;
    let out = root.join("cfg-bad.nav");
    let (imu, o) = (s(&sim().imu), s(&out));
    // A value out of range: the file and the key.
    let bad = root.join("bad-value.toml");
    std::fs::write(&bad, "[imu]\nrate_hz = -200.0\n").unwrap_or_else(|e| panic!("write: {e}"));
    run_err(
        &replay_args(imu, &["--config", s(&bad)], o),
        &[s(&bad), "imu.rate_hz", "-200"],
    );
    // A value of the wrong type: the file, the line and the problem, said once.
    let bad = root.join("bad-type.toml");
    std::fs::write(&bad, "[gnss]\n\ngate_probability = \"high\"\n")
        .unwrap_or_else(|e| panic!("write: {e}"));
    let e = run_err(
        &replay_args(imu, &["--config", s(&bad)], o),
        &[s(&bad), "line 3", "invalid type"],
    );
    assert_eq!(
        e.matches("invalid type").count(),
        1,
        "the problem is repeated:\n{e}"
    );
    // An unknown key.
    let bad = root.join("bad-key.toml");
    std::fs::write(&bad, "[imu]\nrate = 200\n").unwrap_or_else(|e| panic!("write: {e}"));
    run_err(
        &replay_args(imu, &["--config", s(&bad)], o),
        &[s(&bad), "line 2", "unknown field `rate`"],
    );
    // An invalid --imu-rate names the option.
    run_err(
        &replay_args(imu, &["--imu-rate", "0"], o),
        &["--imu-rate", "0"],
    );
}

#[test]
fn no_solution_is_an_error_not_a_panic() {
    // IMU only, 0.5 s: the filter never aligns.
    let text = read_text(&sim().imu);
    let short: String = text.lines().take(100).map(|l| format!("{l}\n")).collect();
    let imu = sim().root.join("short.txt");
    std::fs::write(&imu, short).unwrap_or_else(|e| panic!("write: {e}"));
    let out = sim().root.join("short.nav");
    run_err(&replay_args(s(&imu), &[], s(&out)), &["no solution"]);
    // Other IMU formats are read (and fail for the same reason, not for the format).
    let euroc = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/euroc_imu.csv");
    run_err(
        &replay_args(s(&euroc), &["--imu-format", "euroc"], s(&out)),
        &["no solution"],
    );
}
