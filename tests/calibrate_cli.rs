//! `georef calibrate camera` end to end: 15 simulated views of a 7 × 9 circle grid
//! through the DVC-1310C model (Table 7), rendered at half resolution (650 × 515,
//! focal lengths halved, the same normalized distortion) to keep the test short;
//! the full 1300 × 1030 figures are in docs/aided-navigation.md.
//! Acceptance: fx, fy, cx, cy within 0.1 %, distortion recovered, RMS ≤ 0.1 px.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers: a panic is the failure report

use georef::vision::CameraModel;
use georef::vision::camera_model::CameraFile;
use std::process::Command;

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

#[test]
fn calibration_of_15_simulated_views_meets_the_acceptance_figures() {
    let dir = tempfile::tempdir().expect("tempdir");
    let images = dir.path().join("views");
    let images_s = images.to_str().expect("utf-8 path");
    georef(&[
        "calibrate",
        "simulate-target",
        "--out",
        images_s,
        "--scale",
        "0.5",
    ]);
    let truth = CameraModel::from_toml(&images.join("truth.toml")).expect("truth");
    assert_eq!((truth.width, truth.height), (650, 515));
    let out_toml = dir.path().join("camera.toml");
    let report = georef(&[
        "calibrate",
        "camera",
        "--images",
        images_s,
        "--target",
        "circles",
        "--rows",
        "7",
        "--cols",
        "9",
        "--spacing",
        "0.03",
        "--out",
        out_toml.to_str().expect("utf-8 path"),
    ]);
    eprintln!("{report}");
    let file = CameraFile::load(&out_toml).expect("camera.toml");
    let est = file.model();
    let cal = file.calibration.expect("calibration table");
    assert!(cal.views >= 13, "only {} views used", cal.views);
    for (name, e, t) in [
        ("fx", est.fx, truth.fx),
        ("fy", est.fy, truth.fy),
        ("cx", est.cx, truth.cx),
        ("cy", est.cy, truth.cy),
    ] {
        let rel = (e - t).abs() / t.abs();
        assert!(rel < 1e-3, "{name}: {e} vs {t} ({rel:e})");
    }
    // Distortion: each coefficient within 0.1 % of its value (k1 = −13.18,
    // k2 = 738.6, p1 = 0.2845, p2 = 0.0584).
    for (name, e, t) in [
        ("k1", est.k1, truth.k1),
        ("k2", est.k2, truth.k2),
        ("p1", est.p1, truth.p1),
        ("p2", est.p2, truth.p2),
    ] {
        assert!((e - t).abs() < 1e-3 * t.abs(), "{name}: {e} vs {t}");
    }
    // And the lens maps agree to 0.05 px over the whole image.
    let mut worst: f64 = 0.0;
    for v in (0..truth.height).step_by(16) {
        for u in (0..truth.width).step_by(16) {
            let px = nalgebra::Vector2::new(u as f64, v as f64);
            let ray = truth.pixel_ray(px);
            if let Some(p) = est.project(&ray) {
                worst = worst.max((p - px).norm());
            }
        }
    }
    assert!(worst < 0.05, "lens maps differ by {worst} px");
    assert!(cal.rms_px <= 0.1, "RMS {}", cal.rms_px);
    // The 1σ figures are consistent with the actual errors (within 5σ).
    assert!((est.fx - truth.fx).abs() < 5.0 * cal.sigma.fx_px + 1e-6);
    assert!((est.cy - truth.cy).abs() < 5.0 * cal.sigma.cy_px + 1e-6);
}

#[test]
fn the_point_centre_model_is_measurably_worse() {
    // Predicting the projected circle centre (no perspective/distortion bias
    // handling) leaves a far larger RMS on the same images.
    let dir = tempfile::tempdir().expect("tempdir");
    let images = dir.path().join("views");
    let images_s = images.to_str().expect("utf-8 path");
    georef(&[
        "calibrate",
        "simulate-target",
        "--out",
        images_s,
        "--scale",
        "0.5",
        "--views",
        "8",
    ]);
    let rms = |model: &str| {
        let out_toml = dir.path().join(format!("{model}.toml"));
        georef(&[
            "calibrate",
            "camera",
            "--images",
            images_s,
            "--target",
            "circles",
            "--rows",
            "7",
            "--cols",
            "9",
            "--spacing",
            "0.03",
            "--centre-model",
            model,
            "--out",
            out_toml.to_str().expect("utf-8 path"),
        ]);
        CameraFile::load(&out_toml)
            .expect("camera.toml")
            .calibration
            .expect("calibration")
            .rms_px
    };
    let (point, boundary) = (rms("point"), rms("boundary"));
    eprintln!("RMS point {point} px, boundary {boundary} px");
    assert!(
        point > 5.0 * boundary && point > 0.05,
        "{point} vs {boundary}"
    );
}
