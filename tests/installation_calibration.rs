//! Issue 24's installation acceptance on the simulated mount-ln200 drive (IMU 3°
//! pitched, 1° yawed, 0.4° rolled against the car; GNSS 50 ms and DMI 15 ms late;
//! tape-measured lever arms): `calibrate installation` recovers every parameter it
//! reports as determined within its σ, and says which it could not determine; a
//! deliberately wrong mounting prior held fixed is flagged by the NHC monitor within
//! 30 s of driving and de-weighted, so the solution stays near the right one.

use georef::app::capture_sim::{CaptureSimOptions, simulate_capture};
use georef::app::installation::{InstallationArgs, calibrate};
use georef::sim::scenario::Scenario;
use std::path::Path;
use std::process::Command;

fn simulate(dir: &Path) -> std::path::PathBuf {
    let file = dir.join("mount-ln200.mcap");
    let sc = Scenario::shipped("mount-ln200")
        .and_then(Result::ok)
        .unwrap_or_else(|| panic!("the shipped mount-ln200 scenario"));
    let opts = CaptureSimOptions {
        no_camera: true,
        ..Default::default()
    };
    simulate_capture(&sc, &opts, &file).unwrap_or_else(|e| panic!("simulate: {e}"));
    file
}

fn replay(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_georef"))
        .arg("replay")
        .args(args)
        .env("GEOREF_LOG", "warn")
        .output()
        .unwrap_or_else(|e| panic!("georef replay: {e}"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "georef replay {args:?}:\n{text}");
    text
}

/// The numbers after `key` on the line that holds it.
fn number_after(text: &str, line_with: &str, key: &str) -> f64 {
    let line = text
        .lines()
        .find(|l| l.contains(line_with))
        .unwrap_or_else(|| panic!("no line with {line_with:?} in\n{text}"));
    let rest = &line[line
        .find(key)
        .unwrap_or_else(|| panic!("{key:?} in {line}"))
        + key.len()..];
    rest.split_whitespace()
        .next()
        .and_then(|w| w.trim_end_matches(['s', ',', ':']).parse().ok())
        .unwrap_or_else(|| panic!("no number after {key:?} in {line}"))
}

#[test]
fn calibrate_installation_recovers_what_it_reports_as_determined() {
    let dir = tempfile::tempdir().unwrap();
    let capture = simulate(dir.path());
    let out = dir.path().join("installation.toml");
    let o = calibrate(&InstallationArgs {
        capture: Some(capture.clone()),
        imu: None,
        imu_format: georef::datasets::ImuFormat::KfGins,
        gnss: None,
        gnss_format: georef::datasets::GnssFormat::KfGins,
        dmi: None,
        dmi_scale: None,
        config: None,
        set: Vec::new(),
        out: out.clone(),
        trajectory: None,
        truth: None,
    })
    .unwrap();
    let report = georef::app::installation::describe_truth(&o.truth);
    println!(
        "{}{report}",
        georef::app::installation::describe(&o.calibration)
    );
    let check = |name: &str| {
        o.truth
            .iter()
            .find(|c| c.name.starts_with(name))
            .unwrap_or_else(|| panic!("{name} not checked:\n{report}"))
    };
    // Every parameter the drive determined is within 3σ of the truth.
    for c in &o.truth {
        if c.determined {
            assert!(c.covered(), "{} outside its 3σ:\n{report}", c.name);
        }
    }
    // Pitch and yaw of the mount: determined, to ≤ 0.05° (LN-200).
    for axis in ["pitch", "yaw"] {
        let c = check(&format!("IMU-to-vehicle {axis}"));
        assert!(c.determined, "{axis} not determined:\n{report}");
        assert!(
            c.error.abs() <= 0.05,
            "{axis} off by {:.3}°:\n{report}",
            c.error
        );
    }
    // The latencies are determined (the drive accelerates and turns).
    for name in ["GNSS latency", "DMI latency"] {
        assert!(check(name).determined, "{name}:\n{report}");
    }
    // Roll is not determined on a road drive (it needs bank changes with the NHC point
    // off the IMU); it is reported so, not claimed.
    let roll = o
        .calibration
        .parameters
        .iter()
        .find(|p| p.name.starts_with("IMU-to-vehicle roll"))
        .unwrap();
    assert!(
        !roll.determined || check("IMU-to-vehicle roll").covered(),
        "{report}"
    );
    assert!(
        o.calibration.parameters.iter().any(|p| !p.determined),
        "a road drive cannot determine every installation parameter:\n{report}"
    );

    // The file is what replay reads; with it the outages end no worse than with the
    // default configuration's own online estimation.
    let written = std::fs::read_to_string(&out).unwrap();
    assert!(written.contains("[installation]"), "{written}");
    let cap = capture.to_str().unwrap();
    let with_file = replay(&[cap, "--installation", out.to_str().unwrap()]);
    let default = replay(&[cap]);
    let worst = |text: &str| {
        text.lines()
            .filter(|l| l.contains("horizontal error at its end"))
            .map(|l| number_after(l, "outage", "its end"))
            .fold(0.0f64, f64::max)
    };
    let (a, b) = (worst(&with_file), worst(&default));
    println!("worst outage end: with the calibration {a:.3} m, default {b:.3} m");
    assert!(a <= 1.1 * b + 0.05, "{a} vs {b}\n{with_file}");
}

#[test]
fn a_wrong_mount_prior_is_flagged_within_30_s_and_deweighted() {
    let dir = tempfile::tempdir().unwrap();
    let capture = simulate(dir.path());
    let cap = capture.to_str().unwrap();
    // 5° of yaw off the true [0.4, 3, 1]°, held fixed (the crew "measured" it).
    let wrong = replay(&[
        cap,
        "--set",
        "installation.imu_to_vehicle_rpy_deg=[0.4,3.0,6.0]",
        "--set",
        "installation.estimate_imu_to_vehicle=false",
    ]);
    let right = replay(&[
        cap,
        "--set",
        "installation.imu_to_vehicle_rpy_deg=[0.4,3.0,1.0]",
        "--set",
        "installation.estimate_imu_to_vehicle=false",
    ]);
    println!("{wrong}");
    // The drive moves off at +60 s (356460 s of week).
    let flagged_at = wrong
        .lines()
        .find(|l| l.contains("NHC innovations") && l.contains("t=3"))
        .and_then(|l| l.split("t=").nth(1))
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse::<f64>().ok())
        .unwrap_or_else(|| panic!("the NHC monitor never flagged:\n{wrong}"));
    assert!(
        flagged_at - 356_460.0 <= 30.0,
        "flagged {:.1} s into the drive",
        flagged_at - 356_460.0
    );
    assert!(
        wrong.contains("check the IMU-to-vehicle mounting angles"),
        "{wrong}"
    );
    // De-weighted, not dragging the state: the aided solution's NEES and error stay
    // near the right prior's.
    let nees = |t: &str| number_after(t, "GNSS-aided (from", "mean NEES");
    let rms = |t: &str| number_after(t, "GNSS-aided (from", "horizontal RMS");
    println!(
        "aided: wrong prior {:.3} m NEES {:.2}; right prior {:.3} m NEES {:.2}",
        rms(&wrong),
        nees(&wrong),
        rms(&right),
        nees(&right)
    );
    assert!(nees(&wrong) <= 1.5 * nees(&right).max(3.0), "{wrong}");
    assert!(rms(&wrong) <= 1.3 * rms(&right) + 0.05, "{wrong}");
}
