//! `georef eval-euroc`: a EuRoC ASL sequence (IMU, cam0, ground truth) through the
//! same aided path as `georef replay --vo` — our visual odometry writes `rel.csv`, the
//! `--vo` reader reads it back, the navigator propagates the IMU and applies the
//! relative poses against its clones — from the ground-truth state at the first camera
//! frame to the last one, with and without vision. No GNSS, no NHC (a MAV), no DMI.
//!
//! Frames: the ground truth's world frame W is gravity-aligned with z up; its x and y
//! are taken as east and north of an arbitrary origin (the heading is irrelevant to
//! the errors). The IMU sensor frame S is the navigation body frame (`T_BS` of the
//! IMU is the identity in EuRoC). `T_BS` of cam0 gives `C_bc` (camera → body) and the
//! camera's lever arm.

use super::replay::{ReplayOptions, ReplayReport, replay};
use super::vo::{VoSettings, dataset, estimate, write_rel};
use crate::config::Config;
use crate::datasets::{self, ImuFormat};
use crate::earth::{Geodetic, c_ne, ecef_to_geodetic, geodetic_to_ecef};
use crate::eval::{self, EpochError, Reference};
use crate::filter::measurements::CameraExtrinsics;
use crate::fusion::Solution;
use crate::ins::NavState;
use anyhow::{Context, Result, bail};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use std::fmt;
use std::path::Path;

/// The bundled configuration: the ADIS16448 noise of EuRoC's `imu0/sensor.yaml`.
pub const EUROC_CONFIG: &str = include_str!("../../config/euroc.toml");

/// An arbitrary geodetic origin for the ground truth's local frame (ETH Zurich).
fn origin() -> Geodetic {
    Geodetic {
        lat: 47.3763_f64.to_radians(),
        lon: 8.5476_f64.to_radians(),
        h: 450.0,
    }
}

/// `C_n_w`: ground-truth world axes (x east, y north, z up) into NED.
fn c_n_w() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)
}

/// Figures of one replay over the camera span.
#[derive(Debug, Clone)]
pub struct EurocRun {
    pub label: &'static str,
    pub summary: eval::Summary,
    /// Position error at the last frame [m].
    pub end_position_m: f64,
    /// Attitude error at the last frame (rotation angle) [rad].
    pub end_attitude_rad: f64,
    /// Relative poses applied in full / rotation only (camera travel below
    /// `min_baseline_m`) / refused by the gate / skipped.
    pub relative_poses_used: u64,
    pub relative_poses_rotation_only: u64,
    pub relative_poses_rejected: u64,
    pub relative_poses_skipped: u64,
}

/// What `eval-euroc` measured.
#[derive(Debug, Clone)]
pub struct EurocReport {
    pub frames: usize,
    pub pairs: usize,
    pub pairs_usable: usize,
    /// Rows whose status gives no usable motion (the `--vo` reader skips them).
    pub pairs_skipped: usize,
    pub span_s: f64,
    pub runs: Vec<EurocRun>,
}

impl fmt::Display for EurocReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "EuRoC: {} frames over {:.2} s, {} relative poses ({} usable), from the ground truth at the first frame:",
            self.frames, self.span_s, self.pairs, self.pairs_usable
        )?;
        for r in &self.runs {
            writeln!(
                f,
                "  {:<14} position RMS {:.4} m, at the end {:.4} m | attitude at the end {:.4}° | relative poses: {} full, {} rotation only, {} rejected, {} skipped",
                r.label,
                (r.summary.horizontal_rms.powi(2) + r.summary.vertical_rms.powi(2)).sqrt(),
                r.end_position_m,
                r.end_attitude_rad.to_degrees(),
                r.relative_poses_used,
                r.relative_poses_rotation_only,
                r.relative_poses_rejected,
                r.relative_poses_skipped,
            )?;
        }
        Ok(())
    }
}

/// The ground truth (`state_groundtruth_estimate0/groundtruth_tum.txt`) as navigation
/// states, velocity by central differences of the positions.
fn truth_states(path: &Path) -> Result<Vec<NavState>> {
    let poses = datasets::read_tum(path)?;
    if poses.len() < 3 {
        bail!("{}: fewer than 3 poses", path.display());
    }
    let o = origin();
    let e0 = geodetic_to_ecef(&o);
    let c_en = c_ne(o.lat, o.lon);
    let c_nw = c_n_w();
    let n = poses.len();
    Ok((0..n)
        .map(|k| {
            let (i, j) = (k.saturating_sub(1), (k + 1).min(n - 1));
            let (t, iso) = &poses[k];
            let v_w = (poses[j].1.translation.vector - poses[i].1.translation.vector)
                / (poses[j].0 - poses[i].0);
            let p_n = c_nw * iso.translation.vector;
            let c_wb = iso.rotation.to_rotation_matrix().into_inner();
            NavState {
                t: *t,
                pos: ecef_to_geodetic(&(e0 + c_en * p_n)),
                v_n: c_nw * v_w,
                q_nb: UnitQuaternion::from_matrix(&(c_nw * c_wb)),
            }
        })
        .collect())
}

/// Span at rest at the first frame used for the initial biases [s].
const STATIC_S: f64 = 1.0;

/// Gyro and accelerometer biases [rad/s, m/s²] over `[t0, t1]`, which must be at
/// rest (checked against the ground truth: < 0.5 °/s, < 0.05 m/s): the mean measured
/// rate minus the earth rate, the mean specific force minus the one gravity gives, both
/// in the body frame at the ground-truth attitude.
fn static_biases(
    imu: &[crate::ins::ImuSample],
    truth: &Reference,
    t0: f64,
    t1: f64,
) -> Result<(Vector3<f64>, Vector3<f64>)> {
    let (a, b) = (
        truth.at(t0).context("no ground truth at the first frame")?,
        truth
            .at(t1)
            .context("no ground truth one second after the first frame")?,
    );
    let turned = (a.q_nb.inverse() * b.q_nb).angle() / (t1 - t0);
    if turned > 0.5_f64.to_radians() || a.v_n.norm() > 0.05 || b.v_n.norm() > 0.05 {
        bail!(
            "the first {:.1} s after the first frame are not at rest ({:.2} °/s, {:.3} m/s)",
            t1 - t0,
            turned.to_degrees(),
            a.v_n.norm().max(b.v_n.norm())
        );
    }
    let (mut w, mut f, mut dt) = (Vector3::zeros(), Vector3::zeros(), 0.0);
    for s in imu.iter().filter(|s| s.t > t0 && s.t <= t1) {
        w += s.dtheta_b;
        f += s.dvel_b;
        dt += s.dt;
    }
    if dt < 0.5 * (t1 - t0) {
        bail!("too few IMU samples in the first second");
    }
    let c_bn = a.q_nb.inverse().to_rotation_matrix().into_inner();
    let w_ie_b = c_bn * crate::earth::omega_ie_n(a.pos.lat);
    let f_b = c_bn * -crate::earth::gravity_n(&a.pos);
    Ok((w / dt - w_ie_b, f / dt - f_b))
}

/// Runs the evaluation on the EuRoC folder `data` (with or without the `mav0` level);
/// `rel.csv` is written into `work`.
pub fn evaluate(data: &Path, config: &Config, work: &Path) -> Result<EurocReport> {
    let mav = if data.join("mav0").is_dir() {
        data.join("mav0")
    } else {
        data.to_path_buf()
    };
    let cam_yaml = mav.join("cam0/sensor.yaml");
    let (c_bc, lever_b) = dataset::euroc_t_bs(&cam_yaml)?;
    let imu = datasets::read_imu(mav.join("imu0/data.csv"), ImuFormat::Euroc, None)?;
    let truth = Reference::new(truth_states(
        &mav.join("state_groundtruth_estimate0/groundtruth_tum.txt"),
    )?)
    .map_err(anyhow::Error::msg)?;

    // Visual odometry exactly as `georef vo --format euroc` runs it.
    let ds = dataset::euroc(&mav)?;
    let settings = VoSettings::from_config(&config.vision, None);
    let rows = estimate(ds.frames, &ds.camera, &settings)?;
    let (Some(first), Some(last)) = (rows.first(), rows.last()) else {
        bail!("{}: fewer than 2 frames", mav.display());
    };
    let (t_first, t_last) = (first.t0, last.t1);
    std::fs::create_dir_all(work).with_context(|| format!("{}", work.display()))?;
    let rel = work.join("rel.csv");
    write_rel(&rel, &rows)?;
    let (poses, skipped) = datasets::read_rel_poses(&rel)?;

    let init = truth
        .at(t_first)
        .context("the ground truth does not cover the first frame")?;
    // The VI-Sensor's gyros start several °/s off (EuRoC's own estimate for V1_01 is
    // ≈ 0.08 rad/s about z), beyond any turn-on σ a filter would be given. As
    // visual-inertial systems do on EuRoC, the biases are taken from the first second
    // at rest — against the ground-truth attitude there — and removed from the samples.
    let (bias_gyro, bias_accel) = static_biases(&imu, &truth, t_first, t_first + STATIC_S)?;
    let imu: Vec<_> = imu
        .iter()
        .map(|s| crate::ins::ImuSample {
            dtheta_b: s.dtheta_b - bias_gyro * s.dt,
            dvel_b: s.dvel_b - bias_accel * s.dt,
            ..*s
        })
        .collect();
    // Vision is the only aiding: the MAV rests on the ground in the short excerpt, and
    // zero-velocity updates would hide what vision does.
    let mut params = config.params()?;
    params.zupt = None;
    let mut runs = Vec::new();
    for (label, vo) in [("IMU only", Vec::new()), ("IMU + vision", poses.clone())] {
        let opts = ReplayOptions {
            init: Some(init),
            start: Some(t_first),
            end: Some(t_last),
            vo,
            camera: Some(CameraExtrinsics {
                c_bc,
                lever_b,
                time_offset: 0.0,
            }),
            no_nhc: true,
            ..Default::default()
        };
        let mut sols: Vec<Solution> = Vec::new();
        let report: ReplayReport = replay(&imu, &[], &params, &opts, |s| {
            sols.push(*s);
            Ok(())
        })?;
        let errors: Vec<EpochError> = eval::solution_errors(&sols, &truth);
        let end = errors
            .last()
            .context("no solution inside the ground truth's span")?;
        let st = &report.stats;
        runs.push(EurocRun {
            label,
            summary: eval::summarize(&errors),
            end_position_m: end.pos_ned.norm(),
            end_attitude_rad: end.att_ned.norm(),
            relative_poses_used: st.vision_used,
            relative_poses_rotation_only: st.vision_rotation_only,
            relative_poses_rejected: st.vision_rejected,
            relative_poses_skipped: st.vision_skipped,
        });
    }
    Ok(EurocReport {
        frames: rows.len() + 1,
        pairs: rows.len(),
        pairs_usable: poses.len(),
        pairs_skipped: skipped,
        span_s: t_last - t_first,
        runs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_axes_map_east_north_up_to_ned() {
        let c = c_n_w();
        assert_eq!(c * Vector3::x(), Vector3::y()); // east
        assert_eq!(c * Vector3::y(), Vector3::x()); // north
        assert_eq!(c * Vector3::z(), -Vector3::z()); // up
        assert!((c.determinant() - 1.0).abs() < 1e-12, "a proper rotation");
    }

    /// A body moving north-east at constant velocity, its x axis pointing north and
    /// z up in W: NED velocity, position and attitude as derived by hand.
    #[test]
    fn ground_truth_becomes_ned_states() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gt.txt");
        // q (x y z w) of Rz(90°): body x → W y (north), body y → −W x (west), z → up.
        let (s, c) = (
            std::f64::consts::FRAC_PI_4.sin(),
            std::f64::consts::FRAC_PI_4.cos(),
        );
        let rows: String = (0..5)
            .map(|k| {
                let t = 100.0 + 0.05 * k as f64;
                format!(
                    "{t} {} {} 1.5 0 0 {s} {c}\n",
                    2.0 * (t - 100.0),
                    1.0 * (t - 100.0)
                )
            })
            .collect();
        std::fs::write(&path, format!("# t x y z qx qy qz qw\n{rows}")).unwrap();
        let st = truth_states(&path).unwrap();
        assert_eq!(st.len(), 5);
        for x in &st {
            // W velocity (2 east, 1 north, 0 up) → NED (1, 2, 0).
            assert!(
                (x.v_n - Vector3::new(1.0, 2.0, 0.0)).norm() < 1e-9,
                "{:?}",
                x.v_n
            );
            let c_nb = x.q_nb.to_rotation_matrix().into_inner();
            assert!(
                (c_nb * Vector3::x() - Vector3::x()).norm() < 1e-12,
                "body x is north"
            );
            assert!(
                (c_nb * Vector3::y() - (-Vector3::y())).norm() < 1e-12,
                "body y is west"
            );
            assert!(
                (c_nb * Vector3::z() - (-Vector3::z())).norm() < 1e-12,
                "body z is up"
            );
        }
        let d = st[4].pos.ned_from(&st[0].pos);
        assert!((d - Vector3::new(0.2, 0.4, 0.0)).norm() < 1e-6, "{d:?}");
        assert!((st[0].pos.h - (origin().h + 1.5)).abs() < 1e-6);
    }
}
