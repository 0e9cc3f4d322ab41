//! The KITTI odometry and EuRoC ASL folder layouts.

use super::gyro::{GyroPrior, GyroReference};
use super::{Dataset, KittiPoses, RawFrame, RawImage, Reference};
use crate::vision::CameraModel;
use anyhow::{Context, Result, bail};
use nalgebra::{Matrix3, Vector3};
use std::path::{Path, PathBuf};

/// KITTI odometry: `image_0/*.png`, `calib.txt` (`P0`), `times.txt`, `poses.txt`.
pub fn kitti(d: &Path) -> Result<Dataset> {
    let images = d.join("image_0");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&images)
        .with_context(|| format!("{}", images.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no PNG images", images.display());
    }
    let size = image_size(&files[0])?;
    let times: Vec<f64> = std::fs::read_to_string(d.join("times.txt"))
        .map(|s| {
            s.split_whitespace()
                .filter_map(|x| x.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    let frames: Vec<RawFrame> = files
        .into_iter()
        .enumerate()
        .map(|(i, path)| RawFrame {
            index: i,
            t: times.get(i).copied().unwrap_or(i as f64 * 0.1),
            image: RawImage::Png(path),
        })
        .collect();
    let camera = CameraModel::from_kitti_calib(&d.join("calib.txt"), size)
        .with_context(|| format!("{}/calib.txt", d.display()))?;
    let poses = d.join("poses.txt");
    let reference: Option<Box<dyn Reference>> = if poses.exists() {
        Some(Box::new(KittiPoses::read(&poses)?))
    } else {
        None
    };
    Ok(Dataset {
        frames: Box::new(frames.into_iter().map(Ok)),
        camera,
        reference,
        gyro: None,
    })
}

/// EuRoC: `mav0/cam0/{data.csv,sensor.yaml,data/*.png}`; `mav0/imu0/data.csv`, when
/// present, is the rotation reference (its bias is unknown, so it is not a prior:
/// the mean rate over the frames is removed, which suits a camera at rest).
pub fn euroc(d: &Path) -> Result<Dataset> {
    let mav = if d.join("mav0").is_dir() {
        d.join("mav0")
    } else {
        d.to_path_buf()
    };
    let cam = mav.join("cam0");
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
        frames.push(RawFrame {
            index: frames.len(),
            t: ns as f64 * 1e-9,
            image: RawImage::Png(cam.join("data").join(name.trim())),
        });
    }
    if frames.is_empty() {
        bail!("{}/data.csv lists no frames", cam.display());
    }
    let yaml = cam.join("sensor.yaml");
    let camera =
        CameraModel::from_euroc_yaml(&yaml).with_context(|| format!("{}", yaml.display()))?;
    let imu = mav.join("imu0/data.csv");
    let reference: Option<Box<dyn Reference>> = if imu.exists() {
        let (r_body_cam, _) = euroc_t_bs(&yaml)?;
        // The data-set reader's trapezoidal increments over (t_{k−1}, t_k].
        let increments = crate::datasets::read_imu(&imu, crate::datasets::ImuFormat::Euroc, None)?
            .iter()
            .map(|s| (s.t - s.dt, s.t, s.dtheta_b))
            .collect();
        let (t0, t1) = (frames[0].t, frames[frames.len() - 1].t);
        let gyro = GyroPrior::new(increments, r_body_cam).with_mean_rate_removed(t0, t1);
        Some(Box::new(GyroReference {
            name: format!("{} (mean rate over the frames removed)", imu.display()),
            gyro,
        }))
    } else {
        None
    };
    Ok(Dataset {
        frames: Box::new(frames.into_iter().map(Ok)),
        camera,
        reference,
        gyro: None,
    })
}

/// EuRoC's `T_BS` (sensor → body) from a `sensor.yaml`: the rotation `C_bs` (maps
/// sensor coordinates into body coordinates) and the sensor's origin in the body
/// frame [m].
pub fn euroc_t_bs(yaml: &Path) -> Result<(Matrix3<f64>, Vector3<f64>)> {
    let text = std::fs::read_to_string(yaml).with_context(|| format!("{}", yaml.display()))?;
    let start = text
        .find("T_BS")
        .and_then(|i| text[i..].find("data:").map(|j| i + j + 5))
        .with_context(|| format!("{}: no T_BS data", yaml.display()))?;
    let body = &text[start..];
    let open = body.find('[').context("T_BS: no '['")?;
    let close = body.find(']').context("T_BS: no ']'")?;
    let v: Vec<f64> = body[open + 1..close]
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{}: T_BS data", yaml.display()))?;
    if v.len() != 16 {
        bail!("{}: T_BS has {} numbers, not 16", yaml.display(), v.len());
    }
    Ok((
        Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]),
        Vector3::new(v[3], v[7], v[11]),
    ))
}

/// Width and height of a PNG from its header.
fn image_size(p: &Path) -> Result<(usize, usize)> {
    let dec = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(p).with_context(|| format!("{}", p.display()))?,
    ));
    let r = dec
        .read_info()
        .with_context(|| format!("{}", p.display()))?;
    let i = r.info();
    Ok((i.width as usize, i.height as usize))
}
