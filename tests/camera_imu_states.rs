//! Online camera–IMU calibration: the mounting rotation, lever arm and time offset as
//! filter states, refined from relative poses while GNSS holds the INS. The relative
//! poses are the truth camera motion (as an external visual odometry would give it),
//! exposed `TRUE_OFFSET_S` after their timestamps; the filter starts from a mounting
//! that is off by a few tenths of a degree and centimetres, and no time offset.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use georef::app::capture_replay::{capture_aiding, decode, replay_capture};
use georef::app::replay::ReplayOptions;
use georef::app::vo::capture::TruthReference;
use georef::config::Config;
use georef::filter::measurements::{CameraExtrinsics, RelativePose};
use georef::sim::camera::CameraMount;
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::process::Command;

/// 32 s at rest, then a reverse curve, a speed change and a long curve: the turns make
/// the mounting roll and the time offset observable, the straights its pitch and yaw.
const SCENARIO: &str = r#"
name = "camera-imu-states"
seed = 21
outages = []
[camera]
enabled = false
[route]
name = "camera-imu-states"
start_lat_deg = 29.6531
start_lon_deg = -82.4712
start_h_m = 52.0
start_heading_deg = 30.0
[[route.segments]]
kind = "stop"
duration_s = 32.0
[[route.segments]]
kind = "speed"
to_mps = 15.0
accel_mps2 = 1.0
[[route.segments]]
kind = "straight"
length_m = 200.0
[[route.segments]]
kind = "curve"
radius_m = 110.0
direction = "right"
arc_length_m = 150.0
spiral_in_m = 45.0
spiral_out_m = 45.0
superelevation = 0.06
[[route.segments]]
kind = "curve"
radius_m = 150.0
direction = "left"
arc_length_m = 200.0
spiral_in_m = 45.0
spiral_out_m = 45.0
superelevation = 0.06
[[route.segments]]
kind = "speed"
to_mps = 22.0
accel_mps2 = 0.8
[[route.segments]]
kind = "straight"
length_m = 400.0
[[route.segments]]
kind = "curve"
radius_m = 300.0
direction = "right"
arc_length_m = 450.0
spiral_in_m = 60.0
spiral_out_m = 60.0
superelevation = 0.05
[[route.segments]]
kind = "straight"
length_m = 200.0
"#;

const TRUE_OFFSET_S: f64 = 0.025;
const ROT_SIGMA_DEG: f64 = 0.005;
const DIR_SIGMA_DEG: f64 = 0.1;

fn simulate(dir: &std::path::Path) -> std::path::PathBuf {
    std::fs::write(dir.join("s.toml"), SCENARIO).unwrap();
    let cap = dir.join("s.mcap");
    let o = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["simulate", "--scenario"])
        .arg(dir.join("s.toml"))
        .arg("--out")
        .arg(&cap)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    cap
}

/// Relative poses at 3 frames/s between the true poses at `t + TRUE_OFFSET_S`,
/// stamped `t`, with rotation and direction noise (seeded).
fn relative_poses(truth: &TruthReference, t_first: f64, t_last: f64) -> Vec<RelativePose> {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let rot = Normal::new(0.0, ROT_SIGMA_DEG.to_radians()).unwrap();
    let dir = Normal::new(0.0, DIR_SIGMA_DEG.to_radians()).unwrap();
    let dt = 1.0 / 3.0;
    let mut out = Vec::new();
    let mut k = 0;
    loop {
        let t0 = t_first + 1.0 + k as f64 * dt;
        let t1 = t0 + dt;
        if t1 > t_last - 1.0 {
            break;
        }
        let (r_true, c1) = truth
            .relative_at(t0 + TRUE_OFFSET_S, t1 + TRUE_OFFSET_S)
            .unwrap();
        let noise = Vector3::from_fn(|_, _| rot.sample(&mut rng));
        let q_c0_c1 = UnitQuaternion::from_scaled_axis(noise)
            * UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r_true));
        let t_c0 = (c1.norm() > 0.3).then(|| {
            let u = c1.normalize();
            let a = u.cross(&Vector3::x()).normalize();
            let b = u.cross(&a);
            (u + a * dir.sample(&mut rng) + b * dir.sample(&mut rng)).normalize()
        });
        out.push(RelativePose {
            t0,
            t1,
            q_c0_c1,
            t_c0,
        });
        k += 1;
    }
    out
}

#[test]
fn mounting_lever_arm_and_time_offset_are_refined_online() {
    let dir = tempfile::tempdir().unwrap();
    let cap = simulate(dir.path());
    let d = decode(&cap).unwrap();
    let c = &d.devices.camera;
    let [r, p, y] = c.mount_rpy_rad;
    let mount = CameraMount::from_table8(r, p, y, Vector3::from(c.lever_b_m));
    let truth = TruthReference::new(d.truth.clone(), mount).unwrap();
    let vo = relative_poses(&truth, d.truth[0].t, d.truth.last().unwrap().t);
    let mut cfg = Config::from_toml(d.config_toml.as_deref().unwrap()).unwrap();
    cfg.vision_aiding.rotation_sigma_deg = ROT_SIGMA_DEG;
    cfg.vision_aiding.direction_sigma_deg = DIR_SIGMA_DEG;

    // The installation as configured: 0.3°, −0.4°, 0.5° off about the body axes,
    // lever arm 5 cm off, no time offset.
    let psi_true = Vector3::new(0.3f64, -0.4, 0.5).map(f64::to_radians);
    let wrong = CameraExtrinsics {
        c_bc: Rotation3::new(-psi_true).into_inner() * mount.c_bc,
        lever_b: mount.lever_b + Vector3::new(0.05, -0.04, 0.03),
        time_offset: 0.0,
    };
    let run = |estimate: bool, adapt_noise: bool| {
        let mut cfg = cfg.clone();
        cfg.vision_aiding.adapt_noise = adapt_noise;
        let d = decode(&cap).unwrap();
        let mut opts = ReplayOptions {
            vo: vo.clone(),
            camera: Some(wrong),
            estimate_camera_imu: Some(estimate),
            ..Default::default()
        };
        capture_aiding(&d, &mut opts, true);
        replay_capture(d, Some(cfg.clone()), &opts, |_| Ok(())).unwrap()
    };
    // The fixed mounting without the noise adaptation, which would otherwise take
    // the contradiction for a noisier camera (checked at the end), and without the
    // consistency monitor's de-weighting, which would hide it (checked next).
    let fixed = {
        let mut cfg = cfg.clone();
        cfg.consistency.deweight = false;
        let d = decode(&cap).unwrap();
        let mut opts = ReplayOptions {
            vo: vo.clone(),
            camera: Some(wrong),
            estimate_camera_imu: Some(false),
            ..Default::default()
        };
        cfg.vision_aiding.adapt_noise = false;
        capture_aiding(&d, &mut opts, true);
        replay_capture(d, Some(cfg), &opts, |_| Ok(())).unwrap()
    };
    // With de-weighting on (the default), the monitor flags the relative poses and
    // scales their noise instead of letting the wrong mounting drag the state.
    let monitored = run(false, false);
    let v = monitored
        .report
        .stats
        .stream(georef::fusion::monitor::Stream::Vision);
    assert!(v.times_flagged > 0 && v.max_scale > 1.5, "{v:?}");
    let est = run(true, true);
    assert!(fixed.report.camera_estimate.is_none());
    let e = est.report.camera_estimate.expect("estimated");
    // Errors of the estimate against the true installation.
    let mount_err =
        Rotation3::from_matrix_unchecked(e.estimated.c_bc * mount.c_bc.transpose()).scaled_axis();
    let lever_err = e.estimated.lever_b - mount.lever_b;
    let dt_err = e.estimated.time_offset - TRUE_OFFSET_S;
    eprintln!(
        "mount error [{:.4}, {:.4}, {:.4}]° (σ [{:.4}, {:.4}, {:.4}]°), lever error {:.3?} m (σ {:.3?}), time offset {:.2} ms (σ {:.2} ms)",
        mount_err.x.to_degrees(),
        mount_err.y.to_degrees(),
        mount_err.z.to_degrees(),
        e.sigma_mount.x.to_degrees(),
        e.sigma_mount.y.to_degrees(),
        e.sigma_mount.z.to_degrees(),
        lever_err.as_slice(),
        e.sigma_lever.as_slice(),
        e.estimated.time_offset * 1e3,
        e.sigma_time_offset * 1e3
    );
    let (sf, se) = (&fixed.report.stats, &est.report.stats);
    let nis = |s: &georef::fusion::NavStats| s.vision_nis_sum / s.vision_used.max(1) as f64;
    eprintln!(
        "vision NIS fixed mount {:.2} ({} used, {} rejected), estimated {:.2} ({} used, {} rejected)",
        nis(sf),
        sf.vision_used,
        sf.vision_rejected,
        nis(se),
        se.vision_used,
        se.vision_rejected
    );
    // Honest: every error within 3σ of its own covariance …
    for k in 0..3 {
        assert!(
            mount_err[k].abs() < 3.0 * e.sigma_mount[k],
            "mount axis {k}: {mount_err} σ {}",
            e.sigma_mount
        );
        assert!(
            lever_err[k].abs() < 3.0 * e.sigma_lever[k],
            "lever axis {k}: {lever_err} σ {}",
            e.sigma_lever
        );
    }
    assert!(dt_err.abs() < 3.0 * e.sigma_time_offset, "{dt_err}");
    // … and useful: the mounting to a few hundredths of a degree (from 0.3–0.5°),
    // the time offset to a few milliseconds (from 25).
    assert!(
        mount_err.abs().max() < 0.05f64.to_radians(),
        "mount error {mount_err}"
    );
    assert!(dt_err.abs() < 0.005, "time offset error {dt_err}");
    // With the wrong mounting fixed, the relative poses contradict the INS (NIS well
    // above its 5 dof, or refused); refined, they agree with it.
    assert!(
        nis(se) < 7.0 && nis(sf) > 2.0 * nis(se),
        "{} vs {}",
        nis(sf),
        nis(se)
    );
    // With the adaptation on, the wrong fixed mounting shows as a noisier camera: the
    // σ in force rise above the configured ones, while the refined mounting keeps them.
    // That needs the IMU-to-vehicle mounting known: estimated, its yaw takes up the
    // camera's yaw error in the translation directions (the NHC and the directions
    // both see only the camera's heading relative to the vehicle's motion), and the
    // contradiction left is the rotations' in the turns.
    let adapted = {
        let mut cfg = cfg.clone();
        cfg.installation.estimate_imu_to_vehicle = false;
        cfg.vision_aiding.adapt_noise = true;
        let d = decode(&cap).unwrap();
        let mut opts = ReplayOptions {
            vo: vo.clone(),
            camera: Some(wrong),
            estimate_camera_imu: Some(false),
            ..Default::default()
        };
        capture_aiding(&d, &mut opts, true);
        replay_capture(d, Some(cfg), &opts, |_| Ok(())).unwrap()
    };
    let (rot_f, dir_f) = adapted
        .report
        .stats
        .vision_sigma_in_force
        .expect("adapting");
    let (rot_e, dir_e) = se.vision_sigma_in_force.expect("adapting");
    eprintln!(
        "σ in force: wrong mounting fixed {:.4}° / {:.3}°, refined {:.4}° / {:.3}°",
        rot_f.to_degrees(),
        dir_f.to_degrees(),
        rot_e.to_degrees(),
        dir_e.to_degrees()
    );
    assert!(dir_f.to_degrees() > 2.0 * DIR_SIGMA_DEG, "{dir_f}");
    assert!(dir_e.to_degrees() < 1.3 * DIR_SIGMA_DEG, "{dir_e}");
}
