//! `georef vo`: relative camera motion between frames of a data set, from the KLT
//! tracker (`vision::track`), the camera model (`vision::camera_model`) and the
//! essential-matrix estimator (`vision::motion`), written as `rel.csv`.
//!
//! Frames are processed in order with a lookahead of [`LOOKAHEAD`] frames, so that a
//! pair (a, b) is estimated from tracks seen in at least [`MIN_TRACK_LEN`] frames
//! (the seed's rule), counting frames after b. With `--poses` (KITTI `poses.txt`, the
//! default for `--format kitti` when present) the rotation and translation-direction
//! errors against the reference are printed.

use crate::sim::target::read_gray_png;
use crate::vision::motion::{MotionOptions, estimate_motion};
use crate::vision::{CameraModel, Tracker, TrackerConfig};
use anyhow::{Context, Result, bail};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Tracks used for motion are seen in at least this many frames (the seed's rule).
pub const MIN_TRACK_LEN: usize = 5;
/// Frames processed after b before the pair (a, b) is estimated.
pub const LOOKAHEAD: usize = MIN_TRACK_LEN - 1;

#[derive(clap::Args, Debug)]
pub struct VoArgs {
    /// Data set folder (KITTI odometry sequence, EuRoC `mav0`'s parent or `mav0`).
    #[arg(long)]
    pub dataset: PathBuf,
    #[arg(long, value_enum)]
    pub format: VoFormat,
    /// Camera model: our TOML; default the data set's own calibration.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Use every K-th frame (3 on 10 Hz KITTI is the seed's ~3 frames/s).
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// First frame index.
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// Number of frames to use (after striding); default all.
    #[arg(long)]
    pub count: Option<usize>,
    #[arg(long)]
    pub out: PathBuf,
    /// Reference poses (KITTI `poses.txt` layout) to evaluate against.
    #[arg(long)]
    pub poses: Option<PathBuf>,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum VoFormat {
    Kitti,
    Euroc,
}

/// A frame of a data set: its time [s] and image file.
#[derive(Debug, Clone)]
struct FrameFile {
    index: usize,
    t: f64,
    path: PathBuf,
}

/// One `rel.csv` row.
#[derive(Debug, Clone)]
pub struct RelRow {
    pub frame0: usize,
    pub frame1: usize,
    pub t0: f64,
    pub t1: f64,
    /// Rotates camera-1 coordinates into camera-0 coordinates.
    pub q_c0_c1: UnitQuaternion<f64>,
    /// Unit direction of camera 1's centre in camera-0 coordinates.
    pub t_c0: Vector3<f64>,
    pub inliers: usize,
    pub status: String,
}

pub const REL_HEADER: &str = "frame0,frame1,t0,t1,qw,qx,qy,qz,tx,ty,tz,inliers,status";

pub fn run(a: VoArgs) -> Result<()> {
    if a.stride == 0 {
        bail!("--stride must be at least 1");
    }
    let (frames, camera, default_poses) = open_dataset(&a)?;
    let frames: Vec<FrameFile> = frames
        .into_iter()
        .skip(a.start)
        .step_by(a.stride)
        .take(a.count.unwrap_or(usize::MAX))
        .collect();
    if frames.len() < 2 {
        bail!("{} frames selected: need at least 2", frames.len());
    }
    let camera = match &a.calib {
        Some(p) => CameraModel::from_toml(p).with_context(|| format!("{}", p.display()))?,
        None => camera,
    };
    tracing::info!(
        "vo: {} frames of {} (stride {}), camera fx {:.2} fy {:.2} cx {:.2} cy {:.2}",
        frames.len(),
        a.dataset.display(),
        a.stride,
        camera.fx,
        camera.fy,
        camera.cx,
        camera.cy
    );
    let rows = estimate(&frames, &camera)?;
    write_rel(&a.out, &rows)?;
    println!("{} pairs written to {}", rows.len(), a.out.display());
    let ok = rows.iter().filter(|r| r.status == "ok").count();
    println!("status: {ok} ok, {} other", rows.len() - ok);
    if let Some(p) = a.poses.or(default_poses) {
        let poses = read_kitti_poses(&p)?;
        let e = evaluate(&rows, &poses);
        println!(
            "against {}: {} pairs, rotation error median {:.4}° p90 {:.4}° max {:.4}°; translation direction median {:.2}° p90 {:.2}°",
            p.display(),
            e.rot_deg.len(),
            quantile(&e.rot_deg, 0.5),
            quantile(&e.rot_deg, 0.9),
            quantile(&e.rot_deg, 1.0),
            quantile(&e.dir_deg, 0.5),
            quantile(&e.dir_deg, 0.9)
        );
    } else {
        // No reference: report the rotation magnitudes (a static camera: ≈ 0).
        let mags: Vec<f64> = rows
            .iter()
            .map(|r| r.q_c0_c1.angle().to_degrees())
            .collect();
        println!(
            "rotation per pair: median {:.4}° max {:.4}°",
            quantile(&mags, 0.5),
            quantile(&mags, 1.0)
        );
    }
    Ok(())
}

fn open_dataset(a: &VoArgs) -> Result<(Vec<FrameFile>, CameraModel, Option<PathBuf>)> {
    let d = &a.dataset;
    match a.format {
        VoFormat::Kitti => {
            let images = d.join("image_0");
            let mut files: Vec<PathBuf> = std::fs::read_dir(&images)
                .with_context(|| format!("{}", images.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "png"))
                .collect();
            files.sort();
            let times: Vec<f64> = std::fs::read_to_string(d.join("times.txt"))
                .map(|s| {
                    s.split_whitespace()
                        .filter_map(|x| x.parse().ok())
                        .collect()
                })
                .unwrap_or_default();
            let frames = files
                .into_iter()
                .enumerate()
                .map(|(i, path)| FrameFile {
                    index: i,
                    t: times.get(i).copied().unwrap_or(i as f64 * 0.1),
                    path,
                })
                .collect();
            let camera = CameraModel::from_kitti_calib(&d.join("calib.txt"), (1241, 376))
                .with_context(|| format!("{}/calib.txt", d.display()))?;
            let poses = d.join("poses.txt");
            Ok((frames, camera, poses.exists().then_some(poses)))
        }
        VoFormat::Euroc => {
            let cam = if d.join("mav0").is_dir() {
                d.join("mav0/cam0")
            } else {
                d.join("cam0")
            };
            let list = std::fs::read_to_string(cam.join("data.csv"))
                .with_context(|| format!("{}/data.csv", cam.display()))?;
            let mut frames = Vec::new();
            for line in list.lines().filter(|l| !l.starts_with('#')) {
                let mut it = line.split(',');
                let (Some(ns), Some(name)) = (it.next(), it.next()) else {
                    continue;
                };
                let Ok(ns) = ns.trim().parse::<u64>() else {
                    continue;
                };
                frames.push(FrameFile {
                    index: frames.len(),
                    t: ns as f64 * 1e-9,
                    path: cam.join("data").join(name.trim()),
                });
            }
            let camera = CameraModel::from_euroc_yaml(&cam.join("sensor.yaml"))
                .with_context(|| format!("{}/sensor.yaml", cam.display()))?;
            Ok((frames, camera, None))
        }
    }
}

/// Tracks every frame and estimates each consecutive pair.
fn estimate(frames: &[FrameFile], camera: &CameraModel) -> Result<Vec<RelRow>> {
    let mut tracker = Tracker::new(TrackerConfig::default());
    let opts = MotionOptions::default();
    let mut rows = Vec::new();
    let pair = |tracker: &Tracker, k: usize| -> RelRow {
        let (fa, fb) = (&frames[k], &frames[k + 1]);
        let (pa, pb, _) = tracker.correspondences(k as u64, k as u64 + 1, MIN_TRACK_LEN);
        let norm = |p: &Vector2<f64>| camera.pixel_to_normalized(*p);
        let x0: Vec<Vector2<f64>> = pa.iter().map(norm).collect();
        let x1: Vec<Vector2<f64>> = pb.iter().map(norm).collect();
        let m = estimate_motion(&x0, &x1, &opts);
        RelRow {
            frame0: fa.index,
            frame1: fb.index,
            t0: fa.t,
            t1: fb.t,
            q_c0_c1: m.q_c0_c1,
            t_c0: m.t_c0.into_inner(),
            inliers: m.n_inliers,
            status: m.status.to_string(),
        }
    };
    for (k, f) in frames.iter().enumerate() {
        let (w, h, gray) =
            read_gray_png(&f.path).with_context(|| format!("{}", f.path.display()))?;
        tracker.process(&gray, w, h);
        // Pair (j, j+1) once LOOKAHEAD frames after j+1 are in.
        if k > LOOKAHEAD {
            rows.push(pair(&tracker, k - LOOKAHEAD - 1));
        }
    }
    // The last pairs, with the lookahead there is.
    let first_left = frames.len().saturating_sub(LOOKAHEAD + 1);
    for j in first_left..frames.len() - 1 {
        rows.push(pair(&tracker, j));
    }
    Ok(rows)
}

pub fn write_rel(path: &Path, rows: &[RelRow]) -> Result<()> {
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("{}", path.display()))?,
    );
    writeln!(f, "{REL_HEADER}")?;
    for r in rows {
        let q = r.q_c0_c1.quaternion();
        writeln!(
            f,
            "{},{},{:.6},{:.6},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{},{}",
            r.frame0,
            r.frame1,
            r.t0,
            r.t1,
            q.w,
            q.i,
            q.j,
            q.k,
            r.t_c0.x,
            r.t_c0.y,
            r.t_c0.z,
            r.inliers,
            r.status
        )?;
    }
    f.flush()?;
    Ok(())
}

/// KITTI `poses.txt`: per line the 3×4 `[R|t]` of camera i in camera 0's frame.
pub fn read_kitti_poses(path: &Path) -> Result<Vec<(Matrix3<f64>, Vector3<f64>)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let mut out = Vec::new();
    for (n, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .with_context(|| format!("{} line {}", path.display(), n + 1))?;
        if v.len() != 12 {
            bail!(
                "{} line {}: {} numbers, not 12",
                path.display(),
                n + 1,
                v.len()
            );
        }
        let r = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
        out.push((r, Vector3::new(v[3], v[7], v[11])));
    }
    Ok(out)
}

/// Per-pair errors against reference poses [deg].
#[derive(Debug, Default)]
pub struct VoErrors {
    pub rot_deg: Vec<f64>,
    pub dir_deg: Vec<f64>,
}

/// Rotation error (angle of R̂ᵀR) and translation-direction error of every row whose
/// frames have reference poses.
pub fn evaluate(rows: &[RelRow], poses: &[(Matrix3<f64>, Vector3<f64>)]) -> VoErrors {
    let mut e = VoErrors::default();
    for r in rows {
        let (Some((ra, ta)), Some((rb, tb))) = (poses.get(r.frame0), poses.get(r.frame1)) else {
            continue;
        };
        // Camera b in camera a: R_ab = R_aᵀ R_b, t_ab = R_aᵀ (t_b − t_a).
        let r_ab = ra.transpose() * rb;
        let t_ab = ra.transpose() * (tb - ta);
        let r_est = r.q_c0_c1.to_rotation_matrix();
        let err = Rotation3::from_matrix(&(r_est.matrix().transpose() * r_ab));
        e.rot_deg.push(err.angle().to_degrees());
        if t_ab.norm() > 1e-6 && r.t_c0.norm() > 0.5 {
            let c = (t_ab.normalize().dot(&r.t_c0.normalize())).clamp(-1.0, 1.0);
            e.dir_deg.push(c.acos().to_degrees());
        }
    }
    e
}

/// The `q` quantile (nearest rank) of `v`; NaN when empty.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((q * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evaluation_of_the_reference_itself_is_zero_and_of_a_known_error_is_that_error() {
        let yaw = |a: f64| *Rotation3::from_axis_angle(&Vector3::y_axis(), a).matrix();
        let poses = vec![
            (Matrix3::identity(), Vector3::zeros()),
            (yaw(0.01), Vector3::new(0.0, 0.0, 1.0)),
        ];
        let row = |q: UnitQuaternion<f64>, t: Vector3<f64>| RelRow {
            frame0: 0,
            frame1: 1,
            t0: 0.0,
            t1: 0.1,
            q_c0_c1: q,
            t_c0: t,
            inliers: 100,
            status: "ok".into(),
        };
        let exact = row(
            UnitQuaternion::from_matrix(&yaw(0.01)),
            Vector3::new(0.0, 0.0, 1.0),
        );
        let e = evaluate(&[exact], &poses);
        assert!(e.rot_deg[0] < 1e-9 && e.dir_deg[0] < 1e-6);
        let off = row(
            UnitQuaternion::from_matrix(&yaw(0.01 + 0.001)),
            Vector3::new(0.0, 0.1f64.sin(), 0.1f64.cos()),
        );
        let e = evaluate(&[off], &poses);
        assert!((e.rot_deg[0] - 0.001f64.to_degrees()).abs() < 1e-9);
        assert!((e.dir_deg[0] - 0.1f64.to_degrees()).abs() < 1e-9);
    }
}
