//! `georef calibrate camera-imu` end to end on a short simulated capture: a 60 s
//! static alignment, then one slow pass (4.5 m/s) over five surveyed tape marks
//! 3.505 m apart (the seed's short segment), camera triggered every 3 m to keep
//! the render short (~16 frames). Checks: frames solved with a sub-pixel PnP
//! fit, each recovered mount angle within 3σ of the truth, roll and pitch within
//! 0.05°, the vision-and-survey part (true IMU attitude) within 0.05° on every
//! axis, and a camera_imu.toml that `read_camera_imu` accepts.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers: a panic is the failure report

use std::process::Command;

const SCENARIO: &str = r#"
name = "tape-pass"
description = "static alignment, then one slow pass over five surveyed tape marks"
seed = 7

[route]
name = "tape-pass"
start_lat_deg = 29.6531
start_lon_deg = -82.4712
start_h_m = 52.0
start_heading_deg = 88.0

[[route.segments]]
kind = "stop"
duration_s = 60.0

[[route.segments]]
kind = "speed"
to_mps = 4.5
accel_mps2 = 0.8

[[route.segments]]
kind = "straight"
length_m = 25.0

[[route.segments]]
kind = "grade"
length_m = 12.0
to_grade = 0.02

[[route.segments]]
kind = "curve"
radius_m = 80.0
direction = "left"
arc_length_m = 10.0
spiral_in_m = 8.0
spiral_out_m = 8.0
superelevation = 0.05

[[route.segments]]
kind = "straight"
length_m = 60.0

[gps]
rate_hz = 1.0
quality = 2
uere_m = 0.67
hdop = 0.9
lever_b_m = [0.0, 0.0, -1.5]

[camera]
trigger_distance_m = 3.0

[tapes]
trigger_lever_b_m = [2.5, 0.0, 0.4]
[[tapes.layout.series]]
start_m = 30.0
spacing_m = 3.505
count = 5
"#;

fn georef(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(args)
        .output()
        .expect("run georef");
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "georef {args:?} failed:\n{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

/// The numbers following `key` on the report line starting with `line` (after
/// trimming), e.g. `value("yaw", "error")`.
fn value(text: &str, line: &str, key: &str) -> f64 {
    let l = text
        .lines()
        .find(|l| l.trim_start().starts_with(line))
        .unwrap_or_else(|| panic!("no line {line:?} in\n{text}"));
    let rest = &l[l.find(key).unwrap_or_else(|| panic!("no {key:?} in {l:?}")) + key.len()..];
    rest.trim_start()
        .split(|c: char| c == '°' || c.is_whitespace())
        .next()
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("no number after {key:?} in {l:?}"))
}

#[test]
fn one_pass_over_the_tape_marks_recovers_the_camera_imu_rotation() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scenario = dir.path().join("tape-pass.toml");
    std::fs::write(&scenario, SCENARIO).unwrap();
    let cap = dir.path().join("pass.mcap");
    let out = dir.path().join("camera_imu.toml");
    let (sc, cap_s, out_s) = (
        scenario.to_str().unwrap(),
        cap.to_str().unwrap(),
        out.to_str().unwrap(),
    );
    let t0 = std::time::Instant::now();
    georef(&[
        "simulate",
        "--scenario",
        sc,
        "--duration",
        "76",
        "--out",
        cap_s,
    ]);
    let sim_s = t0.elapsed().as_secs_f64();
    let text = georef(&[
        "calibrate",
        "camera-imu",
        "--capture",
        cap_s,
        "--out",
        out_s,
    ]);
    eprintln!(
        "{text}\nsimulated in {sim_s:.1} s, calibrated in {:.1} s",
        t0.elapsed().as_secs_f64() - sim_s
    );
    // At least four frames with two or more marks, each fitted to the survey's
    // noise (2 mm at 12–25 m is ~0.3 px).
    let solved: Vec<f64> = text
        .lines()
        .filter(|l| l.starts_with("        3"))
        .map(|l| l.split_whitespace().nth(3).unwrap().parse().unwrap())
        .collect();
    assert!(solved.len() >= 4, "{} frames solved", solved.len());
    assert!(solved.iter().all(|&rms| rms < 1.0), "{solved:?}");
    for axis in ["roll ", "pitch", "yaw  "] {
        let err = value(&text, axis, "error");
        let sigma = value(&text, axis, "±");
        assert!(
            err.abs() < 3.0 * sigma,
            "{axis}: error {err}° vs σ {sigma}°"
        );
        if axis != "yaw  " {
            // Yaw is bounded by the INS heading at the pass (its σ is printed).
            assert!(err.abs() < 0.05, "{axis}: error {err}°");
        }
    }
    for axis in ["roll", "pitch", "yaw"] {
        let e = value(&text, "with the true IMU attitude", &format!("{axis} "));
        assert!(e.abs() < 0.05, "vision + survey {axis} error {e}°");
    }
    let cal = georef::datasets::read_camera_imu(&out).expect("camera_imu.toml");
    let m = cal.extrinsics();
    // Camera forward is the body's forward to within the mount's few degrees.
    assert!((m.c_bc * nalgebra::Vector3::z()).x > 0.99);
    assert!(text.contains("Table 10"), "{text}");
}
