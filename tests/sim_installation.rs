//! The simulator's installation model end to end: the mounted drives' captures and
//! text runs carry what a survey crew would configure and, beside it, the truth; the
//! mounted IMU's truth, GNSS latency and DMI wheel show in what is decoded; the square
//! twin of a drive (`--imu-to-vehicle-deg 0,0,0`) differs only in the mount.

use georef::app::capture_replay::decode;
use georef::app::capture_sim::{CaptureSimOptions, simulate_capture};
use georef::config::Config;
use georef::sim::InstallationTruth;
use georef::sim::scenario::Scenario;
use nalgebra::Vector3;
use std::path::Path;
use std::process::Command;

fn georef(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("georef {args:?}: {e}"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "georef {args:?} failed:\n{text}");
    text
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap_or_else(|| panic!("{}", p.display()))
}

/// The full mount-ln200 capture: its config is the crew's (tape-measured lever arms,
/// no mounting angle, no latency), its simulator metadata the truth; the decoded
/// truth is the pitched IMU's (the car's forward velocity shows 3° down its z axis);
/// the fixes tagged t are the antenna where it was 50 ms earlier.
#[test]
fn mount_ln200_capture_carries_the_crew_config_and_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("m.mcap");
    let sc = Scenario::shipped("mount-ln200").unwrap().unwrap();
    let opts = CaptureSimOptions {
        no_camera: true,
        ..Default::default()
    };
    let report = simulate_capture(&sc, &opts, &file).unwrap();
    assert_eq!(report.outages.len(), 3);
    let d = decode(&file).unwrap();
    let truth = InstallationTruth::from_toml(&d.simulator["installation_truth"]).unwrap();
    assert_eq!(Some(&truth), report.installation.as_ref());
    assert_eq!(truth.imu_to_vehicle_rpy_deg, [0.4, 3.0, 1.0]);
    assert_eq!((truth.gnss_latency_s, truth.dmi_latency_s), (0.05, 0.015));
    let cfg = Config::from_toml(d.config_toml.as_deref().unwrap()).unwrap();
    assert_eq!(cfg.installation.imu_to_vehicle_rpy_deg, [0.0; 3]);
    assert_eq!((cfg.gnss.latency_s, cfg.dmi.latency_s), (0.0, 0.0));
    assert_eq!(cfg.gnss.lever_arm_m, truth.crew_gnss_lever_m);
    assert_eq!(cfg.nhc.lever_arm_m, truth.crew_nhc_lever_m);
    assert_eq!(cfg.dmi.lever_arm_m, truth.crew_dmi_lever_m);
    let tape_err =
        (Vector3::from(truth.crew_nhc_lever_m) - Vector3::from(truth.nhc_lever_b_m)).amax();
    assert!(tape_err > 0.0 && tape_err < 0.05, "{tape_err}");
    // The recorder's device record holds the crew's antenna, not the truth.
    assert_eq!(d.devices.gps.lever_b_m, truth.crew_gnss_lever_m);

    // The truth is the IMU's: on the straights the car's velocity lies in the
    // IMU's x–z plane, tilted by the 3° pitch (and 1° yaw) of the mount.
    let c_vb = truth.c_vb();
    let mut checked = 0;
    for s in d.truth.iter().step_by(50) {
        let v_b = s.q_nb.inverse() * s.v_n;
        if v_b.norm() < 15.0 {
            continue;
        }
        let v_v = c_vb * v_b;
        // Pure forward at the reference point; the IMU point adds ω × l (small on
        // the straights, up to ~0.6 m/s at the tight corners).
        if v_v.y.abs() < 0.01 {
            let expect = c_vb.transpose() * Vector3::new(v_v.x, 0.0, v_v.z);
            assert!((v_b - expect).norm() < 0.02, "{v_b} vs {expect}");
            assert!(
                (v_b.z / v_b.norm() - 3f64.to_radians().sin()).abs() < 0.01,
                "{v_b}"
            );
            checked += 1;
        }
    }
    assert!(checked > 50, "{checked} straight epochs");

    assert!(d.dmi.len() > 40_000);

    // GNSS latency, with the receiver's noise turned down to its print resolution:
    // the fix tagged t is the antenna where it was at t − 50 ms, v·τ behind.
    let mut quiet = sc.clone();
    quiet.gps.uere_m = 1e-6;
    quiet.gps.velocity_uere_mps = 1e-6;
    let qfile = dir.path().join("q.mcap");
    let qopts = CaptureSimOptions {
        duration_s: Some(150.0),
        ..opts
    };
    simulate_capture(&quiet, &qopts, &qfile).unwrap();
    let q = decode(&qfile).unwrap();
    let reference = georef::eval::Reference::new(q.truth.clone()).unwrap();
    let lever = Vector3::from(truth.gnss_lever_b_m);
    let ant = |s: &georef::ins::NavState| s.pos.offset_ned(&(s.q_nb * lever));
    let mut moving = 0;
    for f in &q.gnss {
        let (Some(now), Some(then)) = (reference.at(f.t), reference.at(f.t - 0.05)) else {
            continue;
        };
        // (Linear interpolation of the 200 Hz truth: < 1 mm.)
        let e = f.pos.ned_from(&ant(&then)).norm();
        assert!(
            e < 3e-3,
            "fix at {} is {e} m from the antenna at t − τ",
            f.t
        );
        if now.v_n.norm() > 10.0 {
            let behind = f.pos.ned_from(&ant(&now)).dot(&now.v_n.normalize());
            assert!((behind + 0.05 * now.v_n.norm()).abs() < 0.01, "{behind}");
            moving += 1;
        }
    }
    assert!(moving > 300, "{moving}");
}

/// `--imu-to-vehicle-deg 0,0,0`: the same drive with a square mount. Same seed,
/// same DMI ticks (the wheel is on the car), the same antenna positions; only the
/// IMU's attitude, and its increments, differ.
#[test]
fn the_square_twin_differs_only_in_the_mount() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
    let common = [
        "simulate",
        "--scenario",
        "mount-ln200",
        "--no-camera",
        "--duration",
        "120",
    ];
    georef(&[&common[..], &["--out", path(&a)]].concat());
    georef(
        &[
            &common[..],
            &["--imu-to-vehicle-deg", "0,0,0", "--out", path(&b)],
        ]
        .concat(),
    );
    let (da, db) = (decode(&a).unwrap(), decode(&b).unwrap());
    let ta = InstallationTruth::from_toml(&da.simulator["installation_truth"]).unwrap();
    let tb = InstallationTruth::from_toml(&db.simulator["installation_truth"]).unwrap();
    assert_eq!(tb.imu_to_vehicle_rpy_deg, [0.0; 3]);
    assert_eq!(ta.imu_from_reference_v_m, tb.imu_from_reference_v_m);
    assert_eq!(ta.dmi_scale_error_ppm, tb.dmi_scale_error_ppm);
    assert_eq!(da.dmi.len(), db.dmi.len());
    assert!(
        da.dmi
            .iter()
            .zip(&db.dmi)
            .all(|(x, y)| x.ticks == y.ticks && x.t_unix_ns == y.t_unix_ns)
    );
    assert_eq!(da.gnss.len(), db.gnss.len());
    for (x, y) in da.gnss.iter().zip(&db.gnss) {
        assert_eq!(x.t, y.t);
        // Printed to 0.2 mm horizontally, 1 mm in height.
        assert!(x.pos.ned_from(&y.pos).norm() < 2e-3);
    }
    // The IMU truth: the same point, turned by the mount.
    for (x, y) in da.truth.iter().zip(&db.truth).step_by(997) {
        assert!(x.pos.ned_from(&y.pos).norm() < 1e-6);
        let turn = x.q_nb.angle_to(&y.q_nb).to_degrees();
        assert!((turn - 3.19).abs() < 0.05, "{turn}°");
    }
    // With the latencies overridden too the twin loses them.
    let c = dir.path().join("c.mcap");
    georef(
        &[
            &common[..],
            &[
                "--gnss-latency",
                "0",
                "--dmi-latency",
                "0",
                "--out",
                path(&c),
            ],
        ]
        .concat(),
    );
    let tc =
        InstallationTruth::from_toml(&decode(&c).unwrap().simulator["installation_truth"]).unwrap();
    assert_eq!((tc.gnss_latency_s, tc.dmi_latency_s), (0.0, 0.0));
}

/// `simulate --route mount-mems`: the MEMS text run. 100 Hz rows with jittered
/// stamps and a few lost, a consumer receiver at 10 Hz, dmi.csv, the crew's config
/// with the MEMS datasheet [imu] of config/mems.toml, the truth file; `replay`
/// reads them all. The square twin has the same ticks.
#[test]
fn mount_mems_text_run() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let out = georef(&["simulate", "--route", "mount-mems", "--out", path(&a)]);
    assert!(out.contains("DMI:") && out.contains("lost"), "{out}");
    georef(&[
        "simulate",
        "--route",
        "mount-mems",
        "--imu-to-vehicle-deg",
        "0,0,0",
        "--out",
        path(&b),
    ]);
    // The stamps as written (the reader re-times a jittered stream from its cadence).
    let stamps: Vec<f64> = std::fs::read_to_string(a.join("imu.txt"))
        .unwrap()
        .lines()
        .filter_map(|l| l.split_whitespace().next()?.parse().ok())
        .collect();
    let dts: Vec<f64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
    let n = dts.len() as f64;
    let mean = dts.iter().sum::<f64>() / n;
    let sd = (dts.iter().map(|d| (d - mean) * (d - mean)).sum::<f64>() / n).sqrt();
    let lost = dts.iter().filter(|d| **d > 0.015).count();
    println!(
        "mount-mems: {} rows, mean step {mean:.5} s, step σ {sd:.5} s, {lost} gaps",
        stamps.len()
    );
    // Two stamps with 1 ms σ each: steps scatter by √2 ms (plus the gaps).
    assert!(lost > 30 && lost < 200, "{lost}");
    let steady: Vec<f64> = dts.iter().copied().filter(|d| *d < 0.015).collect();
    let m = steady.iter().sum::<f64>() / steady.len() as f64;
    let s = (steady.iter().map(|d| (d - m) * (d - m)).sum::<f64>() / steady.len() as f64).sqrt();
    assert!(
        (m - 0.01).abs() < 1e-4 && (s / (0.001 * 2f64.sqrt()) - 1.0).abs() < 0.1,
        "{m} {s}"
    );
    let gnss =
        georef::datasets::read_gnss(a.join("gnss.txt"), georef::datasets::GnssFormat::KfGins)
            .unwrap();
    assert!((gnss[1].t - gnss[0].t - 0.1).abs() < 1e-9, "10 Hz");
    let cfg = Config::load(&a.join("georef.toml")).unwrap();
    let mems = Config::from_toml(include_str!("../config/mems.toml")).unwrap();
    assert_eq!(cfg.imu, mems.imu);
    assert_eq!(cfg.dmi.m_per_tick, 0.02);
    assert_eq!(cfg.installation.imu_to_vehicle_rpy_deg, [0.0; 3]);
    let truth = InstallationTruth::from_toml(
        &std::fs::read_to_string(a.join("truth_installation.toml")).unwrap(),
    )
    .unwrap();
    assert_eq!(truth.imu_to_vehicle_rpy_deg, [0.6, 3.0, 1.0]);
    assert_eq!((truth.gnss_latency_s, truth.dmi_latency_s), (0.1, 0.04));
    let dmi_a = std::fs::read(a.join("dmi.csv")).unwrap();
    assert_eq!(
        dmi_a,
        std::fs::read(b.join("dmi.csv")).unwrap(),
        "the twin's wheel ticks"
    );
    assert_ne!(
        std::fs::read(a.join("imu.txt")).unwrap(),
        std::fs::read(b.join("imu.txt")).unwrap()
    );
    let replay = georef(&[
        "replay",
        "--imu",
        path(&a.join("imu.txt")),
        "--gnss",
        path(&a.join("gnss.txt")),
        "--gnss-format",
        "kf-gins",
        "--config",
        path(&a.join("georef.toml")),
        "--dmi",
        path(&a.join("dmi.csv")),
        "--out",
        path(&a.join("sol.nav")),
    ]);
    assert!(replay.contains("DMI increments used"), "{replay}");
}
