//! The capture commands as users run them: `simulate --scenario`, `capture info`,
//! `capture export`, `replay FILE.mcap`, and their errors.

use std::path::Path;
use std::process::{Command, Output};

fn georef(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(args)
        .env("GEOREF_LOG", "warn")
        .output()
        .unwrap_or_else(|e| panic!("running georef: {e}"))
}

fn ok(args: &[&str]) -> String {
    let out = georef(args);
    assert!(
        out.status.success(),
        "georef {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs georef with info logging; returns the log (stderr).
fn ok_log(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(args)
        .env("GEOREF_LOG", "info")
        .output()
        .unwrap_or_else(|e| panic!("running georef: {e}"));
    let log = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "georef {args:?} failed: {log}");
    log
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap_or_else(|| panic!("non-UTF-8 path {p:?}"))
}

#[test]
fn simulate_info_export_replay() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let cap = dir.path().join("demo.mcap");
    let text = ok(&[
        "simulate",
        "--scenario",
        "demo",
        "--duration",
        "70",
        "--no-camera",
        "--out",
        s(&cap),
    ]);
    assert!(
        text.contains("Simulated scenario demo (seed 7), 70.0 s"),
        "{text}"
    );
    let info = ok(&["capture", "info", s(&cap)]);
    for needle in [
        "file: complete",
        "/ln200/raw",
        "x-ln200-hdlc",
        "/gps/nmea",
        "foxglove.LocationFix",
        "FCS errors 0",
    ] {
        assert!(info.contains(needle), "{needle} missing from\n{info}");
    }
    let kf = dir.path().join("kf");
    ok(&["capture", "export", s(&cap), "--to", "kf-gins", s(&kf)]);
    let imu_lines = std::fs::read_to_string(kf.join("imu.txt"))
        .unwrap_or_default()
        .lines()
        .count();
    assert_eq!(imu_lines, 14_000, "70 s at 200 Hz");
    // The exported files replay like the capture itself.
    let nav = dir.path().join("kf.nav");
    ok(&[
        "replay",
        "--imu",
        s(&kf.join("imu.txt")),
        "--gnss",
        s(&kf.join("gnss.txt")),
        "--gnss-format",
        "kf-gins",
        "--config",
        s(&kf.join("georef.toml")),
        "--out",
        s(&nav),
    ]);
    // The export carries no DMI: compare with the capture replayed without it (the
    // daemon path aids with the capture's DMI, whose readings split IMU intervals
    // and so delay the static alignment by a few epochs).
    let rep = ok(&[
        "replay",
        s(&cap),
        "--direct",
        "--no-dmi",
        "--out",
        s(&dir.path().join("cap.nav")),
    ]);
    assert!(rep.contains("GNSS-aided"), "{rep}");
    let a = std::fs::read_to_string(&nav).unwrap_or_default();
    let b = std::fs::read_to_string(dir.path().join("cap.nav")).unwrap_or_default();
    assert_eq!(a.lines().count(), b.lines().count());
    // `--set` changes one value of the capture's own configuration: setting a value
    // to what it is changes nothing (so the antenna lever arm of the capture is
    // kept), and it is logged with the rest of the configuration in force.
    let replay_direct = |extra: &[&str], name: &str| -> (String, String) {
        let out = dir.path().join(name);
        let mut args = vec!["replay", s(&cap), "--direct", "--no-dmi"];
        args.extend_from_slice(extra);
        args.extend_from_slice(&["--out", s(&out)]);
        let log = ok_log(&args);
        (log, std::fs::read_to_string(&out).unwrap_or_default())
    };
    let (log, same) = replay_direct(&["--set", "zupt.rate_hz=10.0"], "set.nav");
    assert!(log.contains("gnss.lever_arm_m = [0.0, 0.0, -1.5]"), "{log}");
    assert_eq!(same, b);
    let (log, set_nhc) = replay_direct(&["--set", "nhc.enabled=false"], "set-nhc.nav");
    assert!(log.contains("nhc.enabled = false"), "{log}");
    let (_, no_nhc) = replay_direct(&["--no-nhc"], "no-nhc.nav");
    assert_eq!(set_nhc, no_nhc);
    assert_ne!(set_nhc, b);
    let eu = dir.path().join("eu");
    let text = ok(&["capture", "export", s(&cap), "--to", "euroc", s(&eu)]);
    assert!(text.contains("14000 IMU samples"), "{text}");
    let gt = std::fs::read_to_string(eu.join("mav0/state_groundtruth_estimate0/data.csv"))
        .unwrap_or_default();
    assert_eq!(gt.lines().count(), 14_002, "header + 14001 epochs");
}

#[test]
fn bad_inputs_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"this is not an mcap file").unwrap_or_else(|e| panic!("{e}"));
    let out = georef(&["capture", "info", s(&junk)]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("not an MCAP capture"), "{err}");
    let out = georef(&[
        "simulate",
        "--scenario",
        "no-such-scenario",
        "--out",
        s(&junk),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-scenario"), "{err}");
    // A --set naming no configuration key, or a malformed one, is refused by name
    // (before the capture is read).
    let cfg = dir.path().join("ok.toml");
    std::fs::write(&cfg, "[nhc]\nenabled = true\n").unwrap_or_else(|e| panic!("{e}"));
    for (set, says) in [
        ("gnss.corelated_fraction=0.5", "unknown field"),
        ("gnss.correlated_fraction", "section.key=value"),
    ] {
        let out = georef(&[
            "replay",
            s(&junk),
            "--direct",
            "--config",
            s(&cfg),
            "--set",
            set,
        ]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{set}: {err}");
    }
}
