//! Vision- and DMI-aided navigation through a GPS outage, end to end: a simulated
//! capture (no rendering: the relative poses are the truth camera motion with known
//! noise, written as `rel.csv`, exactly what an external visual odometry would hand
//! to `--vo`), replayed in the four configurations of the comparison table.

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
/// `rel.csv` from the truth camera motion of `cap` with `rot_deg` / `dir_deg` 1σ of
/// noise per axis on the rotation / translation direction.
fn write_rel_csv(cap: &std::path::Path, out: &std::path::Path, rot_deg: f64, dir_deg: f64) {
    let d = decode(cap).unwrap();
    let c = &d.devices.camera;
    let [r, p, y] = c.mount_rpy_rad;
    let mount = CameraMount::from_table8(r, p, y, Vector3::from(c.lever_b_m));
    let truth = TruthReference::new(d.truth.clone(), mount).unwrap();
    let (t_first, t_last) = (d.truth[0].t, d.truth.last().unwrap().t);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let rot = Normal::new(0.0, rot_deg.to_radians()).unwrap();
    let dir = Normal::new(0.0, dir_deg.to_radians()).unwrap();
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
    write_rel_csv(&p("s.mcap"), &p("rel.csv"), ROT_SIGMA_DEG, DIR_SIGMA_DEG);
    let (vo, skipped) = read_rel_poses(p("rel.csv")).unwrap();
    assert_eq!(skipped, 0);
    let mut cfg = capture_config(&p("s.mcap"));
    cfg.vision_aiding.rotation_sigma_deg = ROT_SIGMA_DEG;
    cfg.vision_aiding.direction_sigma_deg = DIR_SIGMA_DEG;
    (dir, vo, cfg)
}

#[test]
fn vision_and_dmi_hold_the_ins_through_an_outage() {
    let (dir, vo, cfg) = simulated_run();
    let p = |n: &str| dir.path().join(n);
    let run_with = |cfg: &Config, vision: bool, nhc: bool, dmi: bool| {
        let d = decode(&p("s.mcap")).unwrap();
        let mut opts = ReplayOptions {
            vo: if vision { vo.clone() } else { Vec::new() },
            no_nhc: !nhc,
            ..Default::default()
        };
        capture_aiding(&d, &mut opts, dmi);
        let r = replay_capture(d, Some(cfg.clone()), &opts, |_| Ok(())).unwrap();
        // (Checked here: every configuration's covariance stays healthy.)
        assert_eq!(r.report.stats.covariance_faults, 0);
        let acc = r.accuracy.expect("truth");
        assert_eq!(acc.outages.len(), 1);
        (acc.outages[0].2, acc.overall, r.report.stats)
    };
    let run = |vision: bool, nhc: bool, dmi: bool| run_with(&cfg, vision, nhc, dmi);
    let (imu_only, _, _) = run(false, false, false);
    let (vis, _, st_v) = run(true, false, false);
    let (vis_nhc, _, _) = run(true, true, false);
    let (full, overall, st_f) = run(true, true, true);
    eprintln!(
        "end-of-outage horizontal error: IMU only {imu_only:.3} m, + vision {vis:.3} m, + NHC {vis_nhc:.3} m, + DMI {full:.3} m"
    );
    eprintln!("{st_f:?}");
    // The seed's formulation (Eqs. 6-17 … 6-20 at arrival) on the same data.
    let mut seed_cfg = cfg.clone();
    seed_cfg.vision_aiding.formulation = georef::config::VisionFormulation::Seed;
    let (seed_vis, _, _) = run_with(&seed_cfg, true, false, false);
    let (seed_full, _, _) = run_with(&seed_cfg, true, true, true);
    eprintln!("seed formulation: + vision {seed_vis:.3} m, + NHC + DMI {seed_full:.3} m");
    assert!(
        vis < seed_vis && full < seed_full,
        "{vis} {seed_vis} {full} {seed_full}"
    );
    // The relative poses after the alignment (30 s of the 32 s stop) are all used
    // (but the first, whose frame-0 epoch came before the filter had a clone),
    // and they are consistent with their stated noise: the mean NIS of χ²₅ is 5.
    let t_start = vo[0].t0 - 1.0;
    let after_alignment = vo.iter().filter(|r| r.t0 > t_start + 33.0).count() as u64;
    assert!(
        st_v.vision_used + st_v.vision_rotation_only + 1 >= after_alignment,
        "{after_alignment} rows after the alignment: {st_v:?}"
    );
    let nis = st_v.vision_nis_sum / st_v.vision_used as f64;
    assert!((3.5..7.0).contains(&nis), "vision mean NIS {nis}");
    assert!(st_f.dmi_used > 100 && st_f.dmi_rejected == 0, "{st_f:?}");
    // Each aid helps, and vision alone at least halves the IMU-only error.
    assert!(vis < 0.5 * imu_only, "vision {vis} vs IMU only {imu_only}");
    assert!(vis_nhc <= vis * 1.05, "{vis_nhc} vs {vis}");
    assert!(
        full < 0.6 * vis_nhc && full < 0.5,
        "full {full} vs vision+NHC {vis_nhc}"
    );
    assert!(overall.horizontal_max < 0.8, "{overall:?}");
    assert!(overall.mean_pos_nees < 6.0, "{overall:?}");
}

/// Relative poses eight times noisier than the configuration states (another visual
/// odometry than the one the σ were set for): the filter measures their noise from
/// the innovations and uses them, instead of refusing most and over-weighting the rest.
#[test]
fn a_noisier_visual_odometry_is_measured_not_refused() {
    const FACTOR: f64 = 8.0;
    let (dir, _, cfg) = simulated_run();
    let p = |n: &str| dir.path().join(n);
    write_rel_csv(
        &p("s.mcap"),
        &p("noisy.csv"),
        FACTOR * ROT_SIGMA_DEG,
        FACTOR * DIR_SIGMA_DEG,
    );
    let (noisy, _) = read_rel_poses(p("noisy.csv")).unwrap();
    let run = |cfg: &Config, vo: &[georef::filter::measurements::RelativePose]| {
        let d = decode(&p("s.mcap")).unwrap();
        let mut opts = ReplayOptions {
            vo: vo.to_vec(),
            no_nhc: true,
            ..Default::default()
        };
        capture_aiding(&d, &mut opts, false);
        let r = replay_capture(d, Some(cfg.clone()), &opts, |_| Ok(())).unwrap();
        let end = r.accuracy.expect("truth").outages[0].2;
        (end, r.report.stats)
    };
    let (imu_only, _) = run(&cfg, &[]);
    let (adapted, st) = run(&cfg, &noisy);
    // The configured σ with no adaptation at all (neither the relative-pose noise
    // estimate nor the consistency monitor's de-weighting) …
    let mut fixed_cfg = cfg.clone();
    fixed_cfg.vision_aiding.adapt_noise = false;
    fixed_cfg.consistency.deweight = false;
    let (fixed, st_fixed) = run(&fixed_cfg, &noisy);
    // … and with the monitor alone: it flags the stream and scales its noise.
    let mut monitored_cfg = fixed_cfg.clone();
    monitored_cfg.consistency.deweight = true;
    let (monitored, st_mon) = run(&monitored_cfg, &noisy);
    let vision = st_mon.stream(georef::fusion::monitor::Stream::Vision);
    eprintln!(
        "  monitor alone: {monitored:.3} m (used {} refused {}, noise scaled ×{:.1} at most)",
        st_mon.vision_used, st_mon.vision_rejected, vision.max_scale
    );
    assert!(vision.times_flagged > 0, "{vision:?}");
    assert!(monitored < fixed, "{monitored} vs {fixed}");
    let (rot, dir_sigma) = st.vision_sigma_in_force.expect("adapted");
    eprintln!(
        "8× noisier poses: end error IMU only {imu_only:.3} m, adapted {adapted:.3} m \
         (σ in force {:.4}° / {:.3}°, used {} refused {}), fixed σ {fixed:.3} m (used {} refused {})",
        rot.to_degrees(),
        dir_sigma.to_degrees(),
        st.vision_used,
        st.vision_rejected,
        st_fixed.vision_used,
        st_fixed.vision_rejected
    );
    // The noise in force is the noise in the file, within the spread of 64 pairs.
    let r = rot.to_degrees() / (FACTOR * ROT_SIGMA_DEG);
    let d = dir_sigma.to_degrees() / (FACTOR * DIR_SIGMA_DEG);
    assert!((0.75..1.3).contains(&r), "rotation σ ratio {r}");
    assert!((0.75..1.3).contains(&d), "direction σ ratio {d}");
    // Nearly every pose is used (the refused ones are mostly the first 20, before the
    // estimate replaces the configured σ) and consistent with the noise in force …
    let offered = st.vision_used + st.vision_rejected;
    assert!(st.vision_rejected * 8 < offered, "{st:?}");
    let nis = st.vision_nis_sum / st.vision_used as f64;
    assert!((3.5..7.0).contains(&nis), "mean NIS {nis}");
    // … while the configured σ alone refuses many more of them.
    assert!(
        st_fixed.vision_rejected > 5 * st.vision_rejected.max(1),
        "{st_fixed:?}"
    );
    // Vision still at least halves the IMU-only error.
    assert!(
        adapted < 0.5 * imu_only,
        "adapted {adapted} vs IMU only {imu_only}"
    );
}

/// Horizontal RMS of the solution inside the capture's outage windows [m].
fn in_outage_rms(r: &georef::app::capture_replay::CaptureRun) -> f64 {
    let acc = r.accuracy.as_ref().expect("truth");
    let inside: Vec<f64> = r
        .errors
        .iter()
        .filter(|e| acc.outages.iter().any(|(a, b, _)| e.t >= *a && e.t <= *b))
        .map(|e| e.pos_ned.xy().norm_squared())
        .collect();
    (inside.iter().sum::<f64>() / inside.len().max(1) as f64).sqrt()
}

#[test]
fn smoothing_halves_the_error_inside_the_outage() {
    let (dir, vo, cfg) = simulated_run();
    let p = |n: &str| dir.path().join(n);
    for (vision, dmi) in [(false, false), (true, false), (true, true)] {
        let run = |smooth: bool| {
            let d = decode(&p("s.mcap")).unwrap();
            let mut opts = ReplayOptions {
                vo: if vision { vo.clone() } else { Vec::new() },
                smooth,
                ..Default::default()
            };
            capture_aiding(&d, &mut opts, dmi);
            replay_capture(d, Some(cfg.clone()), &opts, |_| Ok(())).unwrap()
        };
        let (fwd, smo) = (run(false), run(true));
        let (rf, rs) = (in_outage_rms(&fwd), in_outage_rms(&smo));
        let nees = smo.accuracy.as_ref().unwrap().overall.mean_pos_nees;
        eprintln!(
            "vision {vision} dmi {dmi}: in-outage horizontal RMS forward {rf:.3} m, smoothed {rs:.3} m; smoothed mean NEES {nees:.2}"
        );
        assert_eq!(fwd.solutions.len(), smo.solutions.len());
        // Measured: IMU + NHC 0.65 of the forward RMS (0.52 with the mounting known:
        // the mounting states, estimated by default, leave the smoother less of the
        // NHC's information; a prior of 0.01° gives the 0.52 back); with vision and DMI
        // below half.
        let bound = if vision { 0.5 } else { 0.7 };
        assert!(rs <= bound * rf, "smoothed {rs} vs forward {rf}");
    }
}

#[test]
fn replay_command_line_takes_vo_and_dmi_files() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    std::fs::write(p("s.toml"), SCENARIO).unwrap();
    georef(&[
        "simulate",
        "--scenario",
        &p("s.toml"),
        "--duration",
        "60",
        "--out",
        &p("s.mcap"),
    ]);
    write_rel_csv(
        std::path::Path::new(&p("s.mcap")),
        std::path::Path::new(&p("rel.csv")),
        ROT_SIGMA_DEG,
        DIR_SIGMA_DEG,
    );
    // DMI ticks as an external CSV at 1 mm per tick (from the capture's own).
    let d = decode(std::path::Path::new(&p("s.mcap"))).unwrap();
    let mut opts = ReplayOptions::default();
    capture_aiding(&d, &mut opts, true);
    let mut csv = String::from("sow,ticks\n");
    for r in &opts.dmi {
        writeln!(csv, "{:.6},{}", r.t, r.ticks).unwrap();
    }
    std::fs::write(p("dmi.csv"), csv).unwrap();
    let out = georef(&[
        "replay",
        &p("s.mcap"),
        "--direct",
        "--vo",
        &p("rel.csv"),
        "--dmi",
        &p("dmi.csv"),
        "--dmi-scale",
        "0.001",
        "--out",
        &p("s.nav"),
    ]);
    assert!(out.contains("relative poses used"), "{out}");
    assert!(out.contains("DMI increments used"), "{out}");
    // Without a scale for external ticks on a non-capture replay the error is clear;
    // on the daemon path the aiding options are refused with the reason.
    let err = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args([
            "replay",
            &p("s.mcap"),
            "--vo",
            &p("rel.csv"),
            "--out",
            &p("x.nav"),
        ])
        .output()
        .unwrap();
    assert!(!err.status.success());
    assert!(String::from_utf8_lossy(&err.stderr).contains("need --direct"));
}

/// The seed's decentralised vision architecture (a vision-only local filter before
/// the INS filter) against ours on the same rows and the same master.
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
