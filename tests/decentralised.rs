//! The seed's decentralised vision architecture against ours on the same simulated
//! capture (no rendering: relative poses from the truth camera motion with Gaussian
//! noise, as in `tests/aided_outage.rs`, whose scenario and helpers are copied here).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use georef::app::capture_replay::{capture_aiding, decode, replay_capture};
use georef::app::replay::ReplayOptions;
use georef::app::vo::capture::TruthReference;
use georef::config::Config;
use georef::datasets::read_rel_poses;
use georef::sim::camera::CameraMount;
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::fmt::Write;
use std::process::Command;

/// 32 s at rest (static alignment), then a straight and a long left curve at 15 m/s;
/// GPS is out for 30 s across the end of the straight and the curve.
const SCENARIO: &str = r#"
name = "aided-outage"
seed = 11
[[outages]]
start_s = 75.0
duration_s = 30.0
[camera]
enabled = false
[route]
name = "aided-outage"
start_lat_deg = 29.6531
start_lon_deg = -82.4712
start_h_m = 52.0
start_heading_deg = 88.0
[[route.segments]]
kind = "stop"
duration_s = 32.0
[[route.segments]]
kind = "speed"
to_mps = 15.0
accel_mps2 = 1.0
[[route.segments]]
kind = "straight"
length_m = 450.0
[[route.segments]]
kind = "curve"
radius_m = 200.0
direction = "left"
arc_length_m = 350.0
spiral_in_m = 40.0
spiral_out_m = 40.0
superelevation = 0.04
[[route.segments]]
kind = "straight"
length_m = 250.0
"#;

const ROT_SIGMA_DEG: f64 = 0.005;
const DIR_SIGMA_DEG: f64 = 0.1;

/// The navigation configuration the capture carries (the simulated installation's
/// GNSS lever arm and IMU model), to which the tests add the relative-pose noise.
fn capture_config(cap: &std::path::Path) -> Config {
    let d = decode(cap).unwrap();
    Config::from_toml(
        d.config_toml
            .as_deref()
            .expect("simulated captures carry georef.config"),
    )
    .unwrap()
}

fn georef(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "georef {args:?} failed:\n{text}");
    text
}

/// `rel.csv` at 3 frames/s from the truth camera motion, with rotation and direction
/// noise of the given 1σ per axis (seeded).
fn write_rel_csv(cap: &std::path::Path, out: &std::path::Path) {
    let d = decode(cap).unwrap();
    let c = &d.devices.camera;
    let [r, p, y] = c.mount_rpy_rad;
    let mount = CameraMount::from_table8(r, p, y, Vector3::from(c.lever_b_m));
    let truth = TruthReference::new(d.truth.clone(), mount).unwrap();
    let (t_first, t_last) = (d.truth[0].t, d.truth.last().unwrap().t);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let rot = Normal::new(0.0, ROT_SIGMA_DEG.to_radians()).unwrap();
    let dir = Normal::new(0.0, DIR_SIGMA_DEG.to_radians()).unwrap();
    let mut csv = String::from("frame0,frame1,t0,t1,qw,qx,qy,qz,tx,ty,tz,inliers,status\n");
    let dt = 1.0 / 3.0;
    let mut k = 0;
    let mut t0 = t_first + 1.0;
    while t0 + dt < t_last - 1.0 {
        let t1 = t0 + dt;
        let (r_true, c1) = truth.relative_at(t0, t1).unwrap();
        let noise = Vector3::from_fn(|_, _| rot.sample(&mut rng));
        let q = UnitQuaternion::from_scaled_axis(noise)
            * UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r_true));
        let (t, status) = if c1.norm() > 0.3 {
            let u = c1.normalize();
            let a = u.cross(&Vector3::x()).normalize();
            let b = u.cross(&a);
            let noisy = (u + a * dir.sample(&mut rng) + b * dir.sample(&mut rng)).normalize();
            (noisy, "ok")
        } else {
            (Vector3::z(), "no translation")
        };
        let qc = q.quaternion();
        writeln!(
            csv,
            "{k},{},{t0:.6},{t1:.6},{:.12},{:.12},{:.12},{:.12},{:.9},{:.9},{:.9},300,{status}",
            k + 1,
            qc.w,
            qc.i,
            qc.j,
            qc.k,
            t.x,
            t.y,
            t.z
        )
        .unwrap();
        k += 1;
        t0 = (t_first + 1.0) + k as f64 * dt;
    }
    std::fs::write(out, csv).unwrap();
}

/// The scenario simulated into `s.mcap`, its `rel.csv` read back (every row usable),
/// and the capture's configuration with the relative-pose noise stated.
fn simulated_run() -> (
    tempfile::TempDir,
    Vec<georef::filter::measurements::RelativePose>,
    Config,
) {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);
    std::fs::write(p("s.toml"), SCENARIO).unwrap();
    georef(&[
        "simulate",
        "--scenario",
        p("s.toml").to_str().unwrap(),
        "--out",
        p("s.mcap").to_str().unwrap(),
    ]);
    write_rel_csv(&p("s.mcap"), &p("rel.csv"));
    let (vo, skipped) = read_rel_poses(p("rel.csv")).unwrap();
    assert_eq!(skipped, 0);
    let mut cfg = capture_config(&p("s.mcap"));
    cfg.vision_aiding.rotation_sigma_deg = ROT_SIGMA_DEG;
    cfg.vision_aiding.direction_sigma_deg = DIR_SIGMA_DEG;
    (dir, vo, cfg)
}

#[test]
fn both_architectures_bridge_the_outage_through_the_same_master() {
    use georef::config::VisionArchitecture;
    let (dir, vo, cfg) = simulated_run();
    let p = |n: &str| dir.path().join(n);
    let run = |vision: bool, arch: VisionArchitecture| {
        let d = decode(&p("s.mcap")).unwrap();
        let mut opts = ReplayOptions {
            vo: if vision { vo.clone() } else { Vec::new() },
            no_nhc: true,
            vision_architecture: arch,
            ..Default::default()
        };
        capture_aiding(&d, &mut opts, false);
        let r = replay_capture(d, Some(cfg.clone()), &opts, |_| Ok(())).unwrap();
        assert_eq!(r.report.stats.covariance_faults, 0);
        let acc = r.accuracy.clone().expect("truth");
        assert_eq!(acc.outages.len(), 1);
        (acc.outages[0].2, r.report)
    };
    let (imu_only, _) = run(false, VisionArchitecture::Centralised);
    let (cen, rc) = run(true, VisionArchitecture::Centralised);
    let (dec, rd) = run(true, VisionArchitecture::Decentralised);
    let pre = rd.vision_prestage.expect("the pre-stage ran");
    let nis = |r: &georef::app::replay::ReplayReport| {
        r.stats.vision_nis_sum / r.stats.vision_used.max(1) as f64
    };
    eprintln!(
        "end-of-outage horizontal error: IMU only {imu_only:.3} m, centralised {cen:.3} m, decentralised {dec:.3} m; \
         master σ rotation {:.4}° direction {:.3}°; mean NIS {:.2} / {:.2}; used {} / {}",
        pre.rotation_sigma.to_degrees(),
        pre.direction_sigma.to_degrees(),
        nis(&rc),
        nis(&rd),
        rc.stats.vision_used,
        rd.stats.vision_used,
    );
    assert!(rc.vision_prestage.is_none());
    // The rows at standstill carry no direction: passed through to the master.
    let no_dir = vo.iter().filter(|r| r.t_c0.is_none()).count();
    assert!(no_dir > 50);
    assert_eq!(
        (pre.rows, pre.starts, pre.passed_through),
        (vo.len(), 1, no_dir)
    );
    assert!(pre.rejected <= 2, "{pre:?}");
    // Both hold the INS far better than no vision; with Gaussian row noise (no
    // outliers) the two are alike (measured 0.72 m and 0.64 m; IMU only 2.1 m).
    assert!(
        cen < 0.5 * imu_only && dec < 0.5 * imu_only,
        "{imu_only} {cen} {dec}"
    );
    assert!(dec < 1.5 * cen && cen < 1.5 * dec, "{cen} {dec}");
    // The long-run covariance keeps the master honest: the smoothed rows are not
    // over-weighted (mean NIS of χ²₅ not above 5), and nearly all are used.
    assert!(nis(&rd) < 6.0, "decentralised mean NIS {}", nis(&rd));
    assert!(
        rd.stats.vision_used + 5 >= rc.stats.vision_used,
        "{:?}",
        rd.stats
    );
    // The master's direction σ is the local filter's long-run one, above the raw.
    assert!(pre.direction_sigma > DIR_SIGMA_DEG.to_radians());
}
