//! `georef vo` on the real frames in `../shared/data` (skipped with a note when the
//! folder is absent): the command line contract, the rel.csv format, and the figures
//! reached so far (the stride-1 targets on KITTI; every EuRoC pair of the
//! static camera reported as "no translation").

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

fn vo(dataset: &Path, format: &str, stride: u32, out: &Path) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["vo", "--format", format, "--stride", &stride.to_string()])
        .arg("--dataset")
        .arg(dataset)
        .arg("--out")
        .arg(out)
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

/// The number after `key` in `text`.
fn figure(text: &str, key: &str) -> f64 {
    let at = text
        .find(key)
        .unwrap_or_else(|| panic!("`{key}` in {text}"))
        + key.len();
    text[at..]
        .trim_start()
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .next()
        .unwrap()
        .parse()
        .unwrap()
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
}
