//! `georef vo` on the real frames in `../shared/data` (skipped with a note when the
//! folder is absent): the command line contract, the rel.csv format, and the figures
//! reached so far (the stride-1 targets on KITTI; every EuRoC pair of the
//! static camera reported as "no translation").

#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "common/cli.rs"]
mod cli;
use cli::figure;

use std::path::Path;
use std::process::Command;

fn vo(dataset: &Path, format: &str, stride: u32, out: &Path) -> String {
    vo_with(dataset, format, stride, out, &[])
}

/// [`vo`] with more arguments.
fn vo_with(dataset: &Path, format: &str, stride: u32, out: &Path, extra: &[&Path]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["vo", "--format", format, "--stride", &stride.to_string()])
        .arg("--dataset")
        .arg(dataset)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    stdout
}

#[test]
fn kitti_stride_1_meets_the_rotation_and_direction_targets() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-odom-a");
    if !data.is_dir() {
        eprintln!("skipped: {} is absent", data.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rel.csv");
    let report = vo(&data, "kitti", 1, &out);
    eprintln!("{report}");
    let csv = std::fs::read_to_string(&out).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "frame0,frame1,t0,t1,qw,qx,qy,qz,tx,ty,tz,inliers,status"
    );
    assert_eq!(lines.count(), 50, "one row per consecutive pair");
    assert!(figure(&report, "rotation error median") <= 0.05, "{report}");
    assert!(figure(&report, "p90") <= 0.15, "{report}");
    assert!(
        figure(&report, "translation direction median") <= 2.0,
        "{report}"
    );
    // The interpolated stretch of the reference is found, and on the measured
    // reference the covariance is honest.
    assert!(
        report.contains("for frames 0 1 2 3 4 5 6 7 8 9 10\n"),
        "{report}"
    );
    let measured = &report[report.find("(measured reference only)").unwrap()..];
    assert!(
        figure(measured, "rotation error median") <= 0.03,
        "{report}"
    );
    assert!(figure(measured, "p90") <= 0.05, "{report}");
    assert!((1.0..=5.0).contains(&figure(measured, "mean")), "{report}");
}

#[test]
fn kitti_stride_3_meets_the_targets_on_the_measured_reference() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-odom-a");
    if !data.is_dir() {
        eprintln!("skipped: {} is absent", data.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let report = vo(&data, "kitti", 3, &dir.path().join("rel.csv"));
    eprintln!("{report}");
    let measured = &report[report.find("(measured reference only)").unwrap()..];
    assert!(
        figure(measured, "12 pairs, rotation error median") <= 0.05,
        "{report}"
    );
    assert!(figure(measured, "p90") <= 0.15, "{report}");
    assert!(
        figure(measured, "translation direction median") <= 2.0,
        "{report}"
    );
}

#[test]
fn euroc_static_camera_reports_no_translation_for_every_pair() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/euroc-v101-micro");
    if !data.is_dir() {
        eprintln!("skipped: {} is absent", data.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rel.csv");
    let report = vo(&data, "euroc", 1, &out);
    eprintln!("{report}");
    let csv = std::fs::read_to_string(&out).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 94);
    assert!(rows.iter().all(|r| r.ends_with(",no translation")), "{csv}");
    assert!(
        figure(&report, "rotation per pair: median") <= 0.05,
        "{report}"
    );
    // Against the gyro (the camera jitters by up to 0.11°): every pair within 0.05°.
    let gyro = &report[report.find("imu0").unwrap()..];
    assert!(
        figure(gyro, "94 pairs, rotation error median") <= 0.01,
        "{report}"
    );
    assert!(figure(gyro, "max") <= 0.05, "{report}");
}

/// A short drive (2 s stop, pull away to 5 m/s, a grade and a banked 40 m bend): the
/// camera triggers every 5 ft, about 3.3 frames/s, so 8 s give about 15 frames.
const SHORT_DRIVE: &str = include_str!("fixtures/vo-short-drive.toml");

fn georef(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(args)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "georef {args:?}: {stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    stdout
}

/// A temporary folder with the short drive simulated into `short.mcap`.
fn short_drive_capture() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    std::fs::write(p("short.toml"), SHORT_DRIVE).unwrap();
    georef(&[
        "simulate",
        "--scenario",
        &p("short.toml"),
        "--duration",
        "8",
        "--out",
        &p("short.mcap"),
    ]);
    dir
}

#[test]
fn capture_of_a_simulated_drive_matches_the_renderers_truth() {
    let dir = short_drive_capture();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    let run = |extra: &[&str], out: &str| {
        let mut args = vec!["vo", "--format", "capture", "--dataset"];
        let (cap, out) = (p("short.mcap"), p(out));
        args.extend([cap.as_str(), "--out", out.as_str()]);
        args.extend(extra);
        let report = georef(&args);
        eprintln!("{report}");
        (report, std::fs::read_to_string(&out).unwrap())
    };
    // Measured here: rotation median/p90 0.0032°/0.0058° with the prior,
    // 0.0046°/0.0083° without, direction median 0.05°/0.03°. Reading the distorted
    // pixels as ideal ones (the bug found with this data) gave, on seed-sr26,
    // 0.14° without the prior and 0.7° median in direction with or without it.
    for (extra, out, median_max, p90_max) in [
        (&[][..], "rel-gyro.csv", 0.01, 0.02),
        (&["--no-gyro-prior"][..], "rel.csv", 0.015, 0.03),
    ] {
        let (report, csv) = run(extra, out);
        let rows: Vec<&str> = csv.lines().skip(1).collect();
        assert!(rows.len() >= 10, "{csv}");
        // Frames 0, 1, 2 … in capture order, consecutive pairs.
        for (k, r) in rows.iter().enumerate() {
            assert!(r.starts_with(&format!("{k},{},", k + 1)), "{r}");
        }
        let ok = rows.iter().filter(|r| r.ends_with(",ok")).count();
        assert!(ok + 1 >= rows.len(), "{extra:?}: {csv}");
        assert!(report.contains("against truth"), "{report}");
        let median = figure(&report, "rotation error median");
        assert!(median <= median_max, "{extra:?}: {report}");
        assert!(figure(&report, "p90") <= p90_max, "{extra:?}: {report}");
        assert!(
            figure(&report, "translation direction median") <= 0.5,
            "{extra:?}: {report}"
        );
    }
}

/// The report section of one feature set (`features: NAME …` up to the next).
fn section<'a>(report: &'a str, name: &str) -> &'a str {
    let key = format!("features: {name}");
    let at = report
        .find(&key)
        .unwrap_or_else(|| panic!("`{key}` in {report}"));
    let rest = &report[at + key.len()..];
    &rest[..rest.find("features: ").unwrap_or(rest.len())]
}

#[test]
fn lines_and_points_jointly_are_no_worse_than_points_and_plots_are_drawn() {
    let dir = short_drive_capture();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    let report = georef(&[
        "vo",
        "--format",
        "capture",
        "--dataset",
        &p("short.mcap"),
        "--no-gyro-prior",
        "--features",
        "both",
        "--plot",
        &p("plots"),
        "--out",
        &p("rel.csv"),
    ]);
    eprintln!("{report}");
    let (both, points, lines) = (
        section(&report, "both"),
        section(&report, "points"),
        section(&report, "lines"),
    );
    let median = |s: &str| figure(s, "rotation error median");
    // Measured: see the line-feature table in docs/vision.md for this drive.
    assert!(median(both) <= 1.1 * median(points), "{report}");
    assert!(
        median(lines) <= LINES_SHORT_DRIVE_MEDIAN_MAX_DEG,
        "{report}"
    );
    for f in [
        "rotations.png",
        "rotations_filtered.png",
        "rotation_errors.png",
    ] {
        let bytes = std::fs::read(dir.path().join("plots").join(f)).unwrap();
        assert_eq!(&bytes[..4], b"\x89PNG", "{f}");
    }
    // rel.csv is the chosen set's (both): one row per pair, as with points.
    let csv = std::fs::read_to_string(p("rel.csv")).unwrap();
    assert!(csv.lines().count() >= 11, "{csv}");
}

/// The lines-alone median rotation error on the short drive must stay below this
/// [deg] (measured value in docs/vision.md).
const LINES_SHORT_DRIVE_MEDIAN_MAX_DEG: f64 = 0.06;

#[test]
fn kitti_lines_alone_reach_a_tenth_of_a_degree_and_both_beat_points_at_stride_3() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-odom-a");
    if !data.is_dir() {
        eprintln!("skipped: {} is absent", data.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    for stride in [1u32, 3] {
        let plots = dir.path().join(format!("plots-{stride}"));
        let report = vo_with(
            &data,
            "kitti",
            stride,
            &dir.path().join("rel.csv"),
            &[Path::new("--plot"), &plots],
        );
        eprintln!("{report}");
        // On the measured reference (frames 12–50).
        let measured = |name: &str| {
            let s = section(&report, name);
            let at = s.find("(measured reference only)").unwrap();
            (
                figure(&s[at..], "rotation error median"),
                figure(&s[at..], "p90"),
            )
        };
        let (points, lines, both) = (measured("points"), measured("lines"), measured("both"));
        // Lines alone reach 0.1° at both strides (each pair fusing its two windows).
        assert!(lines.0 <= 0.1, "{report}");
        if stride == 3 {
            // Points struggle most at stride 3: both cuts their p90 by ≥ 20 %
            // without worsening the median.
            assert!(both.1 <= 0.8 * points.1, "{report}");
            assert!(both.0 <= points.0, "{report}");
        }
    }
}
