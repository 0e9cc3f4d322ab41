//! `georef geometry curves` (issue 7): segmentation finds exactly a route's curves
//! and the recommended radius meets the acceptance bars, from the simulator's
//! truth (in process) and from our GNSS-aided replay (through the binary).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use georef::app::simulate::{self, SIM_T0_SOW, SimOptions};
use georef::datasets::NavRecord;
use georef::geometry::curves::{self, SegmentParams, Track};
use georef::geometry::curves_truth;
use georef::sim::{self, Route};
use std::path::Path;
use std::process::Command;

fn route(name: &str) -> Route {
    Route::load(format!(
        "{}/config/routes/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
}

/// Acceptance bar of the recommended radius: 1 % up to 250 m, 3 % from 900 m
/// (2 % between, not part of the bars).
fn bar(r: f64) -> f64 {
    if r <= 250.0 {
        0.01
    } else if r >= 900.0 {
        0.03
    } else {
        0.02
    }
}

fn check_truth_run(name: &str, with_imu: bool) {
    let r = route(name);
    let traj = sim::generate(&r, 200.0, SIM_T0_SOW).unwrap();
    let nav: Vec<NavRecord> = traj
        .truth
        .iter()
        .map(|s| NavRecord { week: 0, nav: *s })
        .collect();
    let imu = with_imu.then_some(traj.imu.as_slice());
    let track = Track::from_nav(&nav, imu, None);
    let params = SegmentParams::default();
    let seg = curves::segment(&track, &params);
    let pr = curves::profiles(&track, &seg.band, &params);
    let (profile, truth) = curves_truth::true_curves(&r, SIM_T0_SOW).unwrap();
    let cmp = curves_truth::compare(&track, &seg.curves, &pr, &profile, SIM_T0_SOW, &truth);
    let table = curves_truth::markdown(&cmp, &seg.curves);
    assert_eq!(seg.curves.len(), truth.len(), "{name}:\n{table}");
    assert!(cmp.false_curves.is_empty(), "{name}:\n{table}");
    for c in &cmp.checks {
        let e = c.radius_error.unwrap_or(f64::INFINITY);
        assert!(e.abs() < bar(c.truth.radius_m), "{name}:\n{table}");
        // Spiral ends and arc ends within 0.2 s of the route's.
        for dt in c.timing_error_s {
            assert!(dt.abs() < 0.2, "{name}: boundary off by {dt} s\n{table}");
        }
        let k = c.detected.unwrap();
        let found = &seg.curves[k];
        // Measured bank on the arc is the route's superelevation.
        assert!(
            (found.superelevation - c.truth.superelevation).abs() < 1e-3,
            "{name}: e {} vs {}",
            found.superelevation,
            c.truth.superelevation
        );
    }
}

#[test]
fn truth_ramp_reverse_curve_and_stops() {
    check_truth_run("curves-ramp", false);
    check_truth_run("curves-ramp", true);
}

#[test]
fn truth_highway_curves() {
    check_truth_run("curves-highway", true);
}

#[test]
fn truth_highway_a() {
    let r = Route::shipped("highway-a").unwrap().unwrap();
    let traj = sim::generate(&r, 200.0, SIM_T0_SOW).unwrap();
    let nav: Vec<NavRecord> = traj
        .truth
        .iter()
        .map(|s| NavRecord { week: 0, nav: *s })
        .collect();
    let track = Track::from_nav(&nav, Some(&traj.imu), None);
    let seg = curves::segment(&track, &SegmentParams::default());
    let radii: Vec<f64> = seg.curves.iter().map(|c| c.radius_m).collect();
    let want = [800.0, 110.0, 150.0, 1200.0];
    assert_eq!(radii.len(), want.len(), "{radii:?}");
    for (got, want) in radii.iter().zip(want) {
        assert!((got - want).abs() < bar(want) * want, "{radii:?}");
    }
}

fn georef(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "georef {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn read_csv(path: &Path) -> (String, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().to_string();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (header, rows)
}

/// The GNSS-aided solution of a simulated ramp run, through the command line:
/// replay, then `geometry curves` with the IMU, a DMI and a chord survey.
#[test]
fn gnss_aided_solution_through_the_cli() {
    let r = route("curves-ramp");
    let run = simulate::simulate(
        &r,
        &SimOptions {
            seed: 7,
            ..SimOptions::default()
        },
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    simulate::write_kfgins(&run, d).unwrap();
    let p = |f: &str| d.join(f).to_string_lossy().into_owned();
    georef(&[
        "replay",
        "--imu",
        &p("imu.txt"),
        "--gnss",
        &p("gnss.txt"),
        "--gnss-format",
        "kf-gins",
        "--config",
        &p("georef.toml"),
        "--out",
        &p("sol.nav"),
    ]);
    // A DMI of 2 cm ticks at 100 Hz from the true distance driven.
    let mut dmi = String::from("sow,ticks\n");
    let mut dist = 0.0;
    for (k, w) in run.truth.windows(2).enumerate() {
        let v0 = w[0].v_n.xy().norm();
        let v1 = w[1].v_n.xy().norm();
        dist += 0.5 * (v0 + v1) * (w[1].t - w[0].t);
        if k % 2 == 1 {
            dmi.push_str(&format!("{:.3},{}\n", w[1].t, (dist / 0.02).round() as i64));
        }
    }
    std::fs::write(d.join("dmi.csv"), dmi).unwrap();
    let stdout = georef(&[
        "geometry",
        "curves",
        "--nav",
        &p("sol.nav"),
        "--imu",
        &p("imu.txt"),
        "--dmi",
        &p("dmi.csv"),
        "--dmi-scale",
        "0.02",
        "--chord",
        "1:100ft:3.48ft",
        "--design-speed-mph",
        "35",
        "--side-friction",
        "0.15",
        "--out",
        &p("curves.csv"),
        "--plot",
        &p("plots"),
    ]);
    // Without --dmi-scale the scale is calibrated against the solution: the
    // compass radii (the only ones using the DMI) stay the same within 0.1 %.
    let calibrated = georef(&[
        "geometry",
        "curves",
        "--nav",
        &p("sol.nav"),
        "--dmi",
        &p("dmi.csv"),
        "--out",
        &p("curves-calibrated.csv"),
    ]);
    let scale: f64 = calibrated
        .split("DMI scale ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no calibrated scale printed: {calibrated}"));
    assert!((scale - 0.02).abs() < 0.02 * 1e-3, "{scale}");
    let (header, rows) = read_csv(&d.join("curves.csv"));
    let (_, rows_calibrated) = read_csv(&d.join("curves-calibrated.csv"));
    for (a, b) in rows.iter().zip(&rows_calibrated) {
        let (ra, rb): (f64, f64) = (a[12].parse().unwrap(), b[12].parse().unwrap());
        assert!((ra - rb).abs() < 1e-3 * ra, "compass {ra} vs {rb}");
    }
    assert_eq!(header, curves_out_header());
    let (_, truth) = curves_truth::true_curves(&r, SIM_T0_SOW).unwrap();
    assert_eq!(rows.len(), truth.len(), "{stdout}");
    for (row, tc) in rows.iter().zip(&truth) {
        assert_eq!(row[5], tc.direction.as_str());
        let rec: f64 = row[6].parse().unwrap();
        let sigma: f64 = row[7].parse().unwrap();
        let compass: f64 = row[12].parse().unwrap();
        assert!(
            (rec - tc.radius_m).abs() < bar(tc.radius_m) * tc.radius_m,
            "{stdout}"
        );
        // The σ is neither zero nor absurd on a real solution.
        assert!(sigma > 0.0 && sigma < 0.02 * rec, "{stdout}");
        // Compass with the DMI's arc length.
        assert!(
            (compass - tc.radius_m).abs() < 0.01 * tc.radius_m,
            "{stdout}"
        );
        // The geometric method on a filtered solution: its trajectory comes from
        // the velocity (Eq. 3-11), so the position steps at GNSS updates and the
        // print precision do not enter its second differences.
        for col in [9, 10] {
            let geo: f64 = row[col].parse().unwrap();
            assert!(
                (geo - tc.radius_m).abs() < 0.02 * tc.radius_m,
                "column {col}: {stdout}"
            );
        }
        let start: f64 = row[1].parse().unwrap();
        assert!((start - tc.start_sow).abs() < 0.3, "{stdout}");
    }
    assert!(stdout.contains("from the DMI"), "{stdout}");
    // A 100 ft tape across the 110 m curve has a 3.48 ft middle offset: the
    // chord–offset radius (≈ 110 m) is printed in curve 1's chord column.
    let chord_r = curves::chord_offset_radius(30.48, 3.48 * 0.3048);
    assert!((chord_r - 110.0).abs() < 0.5, "{chord_r}");
    assert!(stdout.contains(&format!("{chord_r:.1}")), "{stdout}");
    // Superelevation check at 35 mph, f 0.15: the 110 m curve needs
    // v²/gR − f = 15.65²/(9.79·110) − 0.15 = 0.077 > its 0.06: flagged.
    let (se_header, se) = read_csv(&d.join("curves-superelevation.csv"));
    assert!(se_header.starts_with("curve,direction,radius_m"));
    assert_eq!(se[0][9], "false", "{stdout}");
    // 200 m at 35 mph needs v²/gR − f = 0.125 − 0.15 < 0: adequate.
    assert_eq!(se[2][9], "true", "{stdout}");
    let e1: f64 = se[0][6].parse().unwrap();
    assert!((e1 - 0.06).abs() < 0.003, "measured e {e1}");
    for f in [
        "radius.png",
        "lateral-accel.png",
        "track.png",
        "curve-01.png",
    ] {
        assert!(
            d.join("plots").join(f).metadata().unwrap().len() > 1000,
            "{f}"
        );
    }
    assert!(d.join("curves-profile.csv").exists());

    // From the nav file alone (heading rate and lateral acceleration from the
    // solution's course and velocity): the same curves, no false one from the
    // heading the filter corrects in the first seconds of motion.
    let stdout = georef(&[
        "geometry",
        "curves",
        "--nav",
        &p("sol.nav"),
        "--out",
        &p("nav-only.csv"),
    ]);
    let (_, rows) = read_csv(&d.join("nav-only.csv"));
    assert_eq!(rows.len(), truth.len(), "{stdout}");
    for (row, tc) in rows.iter().zip(&truth) {
        let rec: f64 = row[6].parse().unwrap();
        assert!(
            (rec - tc.radius_m).abs() < bar(tc.radius_m) * tc.radius_m,
            "{stdout}"
        );
    }
}

fn curves_out_header() -> &'static str {
    "curve,start_sow,end_sow,arc_start_sow,arc_end_sow,direction,radius_m,radius_sigma_m,radius_kinematic_m,radius_geometric_m,radius_geometric_avg_m,radius_modified_kinematic_m,radius_compass_m"
}
