//! `georef eval` end to end: small KF-GINS and CSV files with known errors written
//! to a temporary folder, the binary run on them, the printed table and every
//! report file checked.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use georef::attitude::Euler;
use georef::earth::Geodetic;
use georef::ins::NavState;
use georef::output::{CsvWriter, KfGinsNavWriter, SolutionRecord, SolutionSigma, SolutionWriter};
use nalgebra::Vector3;
use std::path::Path;
use std::process::Command;

const T0: f64 = 356_400.0;

/// 60 s at 10 Hz: 20 s north at 10 m/s, a 90° right turn over 20 s, 20 s east.
fn truth() -> Vec<NavState> {
    let o = Geodetic::from_degrees(29.6516, -82.3248, 30.0);
    let mut pos = o;
    let mut out = Vec::new();
    for k in 0..=600u32 {
        let t = f64::from(k) / 10.0;
        let yaw = (((t - 20.0) / 20.0).clamp(0.0, 1.0)) * std::f64::consts::FRAC_PI_2;
        let v_n = Vector3::new(10.0 * yaw.cos(), 10.0 * yaw.sin(), 0.0);
        if k > 0 {
            pos = pos.offset_ned(&(v_n * 0.1));
        }
        out.push(NavState {
            t: T0 + t,
            pos,
            v_n,
            q_nb: Euler::new(0.0, 0.0, yaw).to_quaternion(),
        });
    }
    out
}

fn write(path: &Path, recs: impl Iterator<Item = SolutionRecord>, csv: bool) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w: Box<dyn SolutionWriter> = if csv {
        Box::new(CsvWriter::new(f))
    } else {
        Box::new(KfGinsNavWriter::new(f))
    };
    for r in recs {
        w.write(&r).unwrap();
    }
    w.finish().unwrap();
}

fn rec(nav: NavState, sigma: Option<Vector3<f64>>) -> SolutionRecord {
    SolutionRecord {
        week: 2400,
        nav,
        sigma: sigma.map(|s| SolutionSigma {
            pos_ned_m: s,
            vel_ned_mps: Vector3::repeat(0.05),
            att_rpy_rad: Vector3::repeat(0.001),
        }),
    }
}

#[test]
fn eval_prints_the_table_and_writes_every_report_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let truth = truth();
    write(
        &d.join("truth.nav"),
        truth.iter().map(|s| rec(*s, None)),
        false,
    );
    // IMU only: 3 m north, 4 m east off everywhere (5 m horizontal), heading +0.5°.
    write(
        &d.join("imu.nav"),
        truth.iter().map(|s| {
            let mut n = *s;
            n.pos = s.pos.offset_ned(&Vector3::new(3.0, 4.0, 0.0));
            let e = Euler::from_quaternion(&s.q_nb);
            n.q_nb = Euler::new(e.roll, e.pitch, e.yaw + 0.5f64.to_radians()).to_quaternion();
            rec(n, None)
        }),
        false,
    );
    // With vision: 1 m off on each axis, σ 1 m per axis: NEES 3, all inside 3σ.
    // Every other epoch only, from 5 s on (rates and spans differ from the truth's).
    write(
        &d.join("vis.csv"),
        truth.iter().skip(50).step_by(2).map(|s| {
            let mut n = *s;
            n.pos = s.pos.offset_ned(&Vector3::repeat(1.0));
            rec(n, Some(Vector3::repeat(1.0)))
        }),
        true,
    );
    let report = d.join("report");
    let out = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["eval", "--truth"])
        .arg(d.join("truth.nav"))
        .arg("--solution")
        .arg(format!("IMU only={}", d.join("imu.nav").display()))
        .arg("--solution")
        .arg(d.join("vis.csv"))
        .args(["--outage", "356420:356430", "--outage", "356440:356450"])
        .arg("--report")
        .arg(&report)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let head = stdout
        .lines()
        .find(|l| l.starts_with("solution ") && l.contains("H RMS [m]"))
        .unwrap_or_else(|| panic!("no table header in\n{stdout}"));
    for h in [
        "end H #2 [m]",
        "end H median [m]",
        "pos NEES (3 dof)",
        "in 3σ [%]",
    ] {
        assert!(head.contains(h), "{h} missing: {head}");
    }
    let imu = stdout.lines().find(|l| l.starts_with("IMU only ")).unwrap();
    let cells: Vec<&str> = imu["IMU only".len()..].split_whitespace().collect();
    // epochs, H RMS, H max, V RMS, V max, roll, pitch, yaw, in-outage H, end #1, #2,
    // median, max, end |yaw|, NEES, 3σ.
    assert_eq!(cells.len(), 16, "{imu}");
    assert_eq!(cells[0], "601");
    assert_eq!(&cells[1..5], ["5.000", "5.000", "0.000", "0.000"], "{imu}");
    assert_eq!(cells[7], "0.5000", "{imu}");
    assert_eq!(&cells[8..13], ["5.000"; 5], "{imu}");
    assert_eq!(cells[13], "0.5000");
    assert_eq!(&cells[14..], ["–", "–"], "no σ in KF-GINS nav: {imu}");
    let vis = stdout.lines().find(|l| l.starts_with("vis ")).unwrap();
    let cells: Vec<&str> = vis.split_whitespace().collect();
    assert_eq!(cells[1], "276", "{vis}");
    assert_eq!(&cells[2..4], ["1.414", "1.414"], "{vis}");
    assert_eq!(&cells[cells.len() - 2..], ["3.00", "100.0"], "{vis}");

    // summary.csv: the same numbers with more digits, by column name.
    let csv = std::fs::read_to_string(report.join("summary.csv")).unwrap();
    let mut lines = csv.lines();
    let names: Vec<&str> = lines.next().unwrap().split(',').collect();
    let row: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(names.len(), row.len());
    let col = |n: &str| -> f64 {
        row[names.iter().position(|x| *x == n).unwrap()]
            .parse()
            .unwrap()
    };
    assert!((col("h_rms_m") - 5.0).abs() < 1e-3);
    assert!((col("end2_yaw_deg") - 0.5).abs() < 1e-6);
    assert!((col("outage_epochs") - 202.0).abs() < 0.5);
    // Heading when each outage began; the IMU-only file has no σ, so those cells are empty.
    assert!((col("start1_yaw_deg") - 0.5).abs() < 1e-6);
    let cell = |r: &[&str], n: &str| r[names.iter().position(|x| *x == n).unwrap()].to_string();
    assert_eq!(cell(&row, "end1_yaw_sigma_deg"), "");
    assert_eq!(cell(&row, "start2_yaw_sigma_deg"), "");
    // The file with σ: 0.001 rad of heading σ at both ends of both outages.
    let vis_row: Vec<&str> = lines.next().unwrap().split(',').collect();
    for n in ["end1_yaw_sigma_deg", "start2_yaw_sigma_deg"] {
        let v: f64 = cell(&vis_row, n).parse().unwrap();
        assert!((v - 0.001f64.to_degrees()).abs() < 1e-6, "{n} {v}");
    }
    assert!(
        cell(&vis_row, "start1_yaw_deg")
            .parse::<f64>()
            .unwrap()
            .abs()
            < 1e-9
    );

    let md = std::fs::read_to_string(report.join("summary.md")).unwrap();
    assert!(
        md.contains("| IMU only |") && md.contains("| vis |"),
        "{md}"
    );

    let mut expected: Vec<String> = [
        "summary.md",
        "summary.csv",
        "tracks.geojson",
        "truth.tum",
        "imu_only.tum",
        "vis.tum",
    ]
    .map(String::from)
    .to_vec();
    for stem in [
        "errors_imu_only",
        "errors_vis",
        "horizontal_error",
        "tracks",
        "position_vs_time",
        "attitude_vs_time",
    ] {
        expected.push(format!("{stem}.svg"));
        expected.push(format!("{stem}.png"));
    }
    for name in &expected {
        let p = report.join(name);
        let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(bytes.len() > 100, "{name} is {} bytes", bytes.len());
        if name.ends_with(".png") {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name}");
        }
        if name.ends_with(".svg") {
            assert!(bytes.starts_with(b"<svg"), "{name}");
        }
    }

    // GeoJSON: truth and both solutions, each cut into 5 parts by the 2 outages.
    let g: serde_json::Value =
        serde_json::from_slice(&std::fs::read(report.join("tracks.geojson")).unwrap()).unwrap();
    let f = g["features"].as_array().unwrap();
    assert_eq!(f.len(), 15);
    let outage_parts = f
        .iter()
        .filter(|x| x["properties"]["outage"] == true)
        .count();
    assert_eq!(outage_parts, 6);
    assert!(f.iter().any(|x| x["properties"]["name"] == "IMU only"));

    // TUM: one frame for all, tangent at the truth's first epoch; the IMU-only
    // track sits 4 m east, 3 m north of the truth there.
    let poses = |name: &str| -> Vec<Vec<f64>> {
        std::fs::read_to_string(report.join(name))
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| l.split(' ').map(|x| x.parse().unwrap()).collect())
            .collect()
    };
    let t = poses("truth.tum");
    let i = poses("imu_only.tum");
    assert_eq!((t.len(), i.len()), (601, 601));
    assert!(t[0][1..4].iter().all(|x| x.abs() < 1e-4), "{:?}", t[0]);
    assert!(
        (i[0][1] - 4.0).abs() < 1e-3 && (i[0][2] - 3.0).abs() < 1e-3,
        "{:?}",
        i[0]
    );
}

#[test]
fn a_solution_outside_the_truth_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let truth = truth();
    write(
        &d.join("truth.nav"),
        truth.iter().map(|s| rec(*s, None)),
        false,
    );
    write(
        &d.join("late.nav"),
        truth.iter().map(|s| {
            let mut n = *s;
            n.t += 1000.0;
            rec(n, None)
        }),
        false,
    );
    let out = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["eval", "--truth"])
        .arg(d.join("truth.nav"))
        .arg("--solution")
        .arg(d.join("late.nav"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no epoch inside the truth"), "{err}");
}

#[test]
fn start_and_end_limit_the_counted_epochs() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let truth = truth();
    write(
        &d.join("truth.nav"),
        truth.iter().map(|s| rec(*s, None)),
        false,
    );
    // 2 m east off before 356430, exact after: the window 356435..356440 sees no error.
    write(
        &d.join("sol.nav"),
        truth.iter().map(|s| {
            let mut n = *s;
            if s.t < T0 + 30.0 {
                n.pos = s.pos.offset_ned(&Vector3::new(0.0, 2.0, 0.0));
            }
            rec(n, None)
        }),
        false,
    );
    let run = |extra: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_georef"))
            .args(["eval", "--truth"])
            .arg(d.join("truth.nav"))
            .arg("--solution")
            .arg(d.join("sol.nav"))
            .args(extra)
            .output()
            .unwrap();
        assert!(out.status.success());
        let s = String::from_utf8_lossy(&out.stdout).into_owned();
        let row = s
            .lines()
            .find(|l| l.starts_with("sol "))
            .unwrap()
            .to_string();
        row.split_whitespace().map(String::from).collect::<Vec<_>>()
    };
    let all = run(&[]);
    assert_eq!((all[1].as_str(), all[3].as_str()), ("601", "2.000"));
    let late = run(&["--start", "356435", "--end", "356440"]);
    assert_eq!(
        (late[1].as_str(), late[3].as_str()),
        ("51", "0.000"),
        "{late:?}"
    );
}
