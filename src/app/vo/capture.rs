//! `--format capture`: camera frames, LN-200 gyro and truth from a georef capture
//! (`.mcap`, simulated by `georef simulate` or written by the recorder).
//!
//! The file is read twice: once through [`decode_capture`] for the small channels
//! (device configuration, LN-200 increments decoded by the daemon's own decoder,
//! truth, frame times), then again, streaming, for the `/camera/image` pixels, so
//! memory stays at one frame whatever the length of the capture.
//!
//! Frames (as in [`crate::sim::camera::mount`]):
//! * `b` — IMU body (x forward, y right, z down), the LN-200's axes;
//! * `c` — camera (x right, y down, z along the optical axis);
//! * `l` — the local scene frame the renderer drew in (NED axes of the first truth
//!   epoch, Earth-fixed).

use super::gyro::GyroPrior;
use super::{Dataset, RawFrame, RawImage, Reference, RelRow};
use crate::capture::decode::{DecodeOptions, Decoded, decode_capture};
use crate::capture::reader::ReadEnd;
use crate::capture::{self, CaptureItem, CaptureReader};
use crate::eval;
use crate::gpstime::GpsTime;
use crate::sim::camera::{CameraMount, LocalFrame, camera_pose};
use anyhow::{Context, Result, bail};
use nalgebra::{Matrix3, Vector3};
use prost::Message as _;
use std::path::{Path, PathBuf};

/// Prior 1σ per axis that does not grow with the rotation [rad]: 0.003°.
///
/// Measured on simulated `seed-sr26` captures (the `gyro_prior_…` test and the
/// figures `open` logs): the LN-200 prior is within ≈ 0.001° of the truth over a
/// 0.3 s pair — angle random walk 0.07 °/√h gives 0.0006° (1σ) in 0.3 s, the Earth's
/// rate (15 °/h, not removed: the attitude is not known here) 0.0013°, the bias
/// (1 °/h) 0.0001°. The floor is about twice that, so the prior carries the rotation
/// where the image geometry is weak but an image measurement a few times better
/// still moves it.
pub const PRIOR_SIGMA_FLOOR_RAD: f64 = 0.003 * std::f64::consts::PI / 180.0;

/// Prior 1σ per radian of rotation: 0.005.
///
/// Errors that scale with the rotation: the camera mount (Table 8 angles) known to
/// about 0.2° on a real installation (3.5e-3 per rad: the rotation axis is tilted by
/// the mount error), the exposure time against the IMU clock known to about 1 ms at
/// 3 frames/s (3e-3 per rad), the gyro scale factor (1e-4). On simulated captures
/// the mount and the timing are exact (the measured error is the floor's), so this
/// term only matters for recorded ones.
pub const PRIOR_SIGMA_PER_RAD: f64 = 0.005;

/// Opens a capture. `have_calib`: a `--calib` model will replace the capture's, so a
/// capture without `georef.devices` is accepted (without a gyro prior and a
/// reference: both need the camera mount).
pub fn open(path: &Path, have_calib: bool) -> Result<Dataset> {
    let decoded = decode_capture(path, &DecodeOptions::default(), |_, _| {})
        .with_context(|| format!("{}", path.display()))?;
    check_end(path, &decoded.end)?;
    if decoded.frames_undecodable > 0 {
        bail!(
            "{}: {} `{}` messages are not foxglove.RawImage",
            path.display(),
            decoded.frames_undecodable,
            capture::TOPIC_CAMERA
        );
    }
    if decoded.frames.is_empty() {
        bail!(
            "{}: no `{}` frames (simulated with --no-camera?)",
            path.display(),
            capture::TOPIC_CAMERA
        );
    }
    if !decoded.devices_from_capture && !have_calib {
        bail!(
            "{}: no `{}` metadata (camera calibration and mount): give --calib",
            path.display(),
            capture::META_DEVICES
        );
    }
    let camera = decoded.devices.camera.model();
    let mount = decoded.devices_from_capture.then(|| device_mount(&decoded));
    let gyro = match mount {
        Some(m) => gyro_prior(&decoded, &m),
        None => {
            tracing::warn!("{}: no camera mount, no gyro prior", path.display());
            None
        }
    };
    let reference: Option<Box<dyn Reference>> = match mount {
        Some(m) if decoded.truth.len() >= 2 => {
            let truth = TruthReference::new(decoded.truth.clone(), m)
                .map_err(|e| anyhow::anyhow!("{}: /truth/nav: {e}", path.display()))?;
            if let Some(g) = &gyro {
                log_prior_against_truth(&decoded, g, &truth);
            }
            Some(Box::new(truth))
        }
        _ => None,
    };
    tracing::info!(
        "{}: {} frames, {} LN-200 samples, {} truth epochs",
        path.display(),
        decoded.frames.len(),
        decoded.imu.len(),
        decoded.truth.len()
    );
    let frames = CaptureFrames::new(path, decoded.devices.gps.leap_seconds)?;
    Ok(Dataset {
        frames: Box::new(frames),
        camera,
        reference,
        gyro,
    })
}

fn check_end(path: &Path, end: &ReadEnd) -> Result<()> {
    match end {
        ReadEnd::Complete | ReadEnd::NotYet => Ok(()),
        ReadEnd::Truncated { offset } => bail!(
            "{}: the capture is cut short at byte {offset} (truncated file)",
            path.display()
        ),
        ReadEnd::Damaged { offset, reason } => {
            bail!(
                "{}: damaged record at byte {offset}: {reason}",
                path.display()
            )
        }
    }
}

/// The camera installation the capture's `georef.devices` describes, built the way
/// the simulator builds the renderer's ([`CameraMount::from_table8`]).
fn device_mount(d: &Decoded) -> CameraMount {
    d.devices.camera.mount()
}

/// The LN-200 increments as a prior; `mount.c_bc` maps camera coordinates into body
/// coordinates.
fn gyro_prior(d: &Decoded, mount: &CameraMount) -> Option<GyroPrior> {
    if d.imu.len() < 2 {
        return None;
    }
    let increments = d
        .imu
        .iter()
        .map(|s| (s.t - s.dt, s.t, s.dtheta_b))
        .collect();
    let mut g = GyroPrior::new(increments, mount.c_bc);
    g.sigma_floor_rad = PRIOR_SIGMA_FLOOR_RAD;
    g.sigma_per_rad = PRIOR_SIGMA_PER_RAD;
    Some(g)
}

/// Logs how far the gyro prior is from the truth over consecutive frames: the
/// measured figure behind [`PRIOR_SIGMA_FLOOR_RAD`].
fn log_prior_against_truth(d: &Decoded, g: &GyroPrior, truth: &TruthReference) {
    let e = prior_errors_deg(g, truth, &d.frames.iter().map(|f| f.t).collect::<Vec<_>>());
    if e.is_empty() {
        return;
    }
    tracing::info!(
        "gyro prior against the truth over {} consecutive frame pairs: median {:.5}° max {:.5}°",
        e.len(),
        super::quantile(&e, 0.5),
        super::quantile(&e, 1.0)
    );
}

/// Angle between the gyro's and the truth's `R_c0_c1` for consecutive times [deg].
fn prior_errors_deg(g: &GyroPrior, truth: &TruthReference, times: &[f64]) -> Vec<f64> {
    times
        .windows(2)
        .filter_map(|w| {
            let r_gyro = g.rotation(w[0], w[1])?;
            let (r_truth, _) = truth.relative_at(w[0], w[1])?;
            Some(rotation_angle(&(r_gyro.transpose() * r_truth)).to_degrees())
        })
        .collect()
}

fn rotation_angle(r: &Matrix3<f64>) -> f64 {
    nalgebra::Rotation3::from_matrix(r).angle()
}

/// The truth camera motion: `/truth/nav` (the IMU's state) interpolated at the frame
/// times (the middle of the exposure, as the renderer posed the camera) and the
/// camera mount, through [`camera_pose`], the renderer's own definition.
#[derive(Debug)]
pub struct TruthReference {
    truth: eval::Reference,
    mount: CameraMount,
    frame: LocalFrame,
}

impl TruthReference {
    /// `states`: the truth in time order; `mount`: the camera installation.
    pub fn new(states: Vec<crate::ins::NavState>, mount: CameraMount) -> Result<Self, String> {
        let origin = states.first().ok_or("no truth")?.pos;
        Ok(Self {
            truth: eval::Reference::new(states)?,
            mount,
            frame: LocalFrame::new(origin),
        })
    }

    /// `R_c0_c1` (camera at t1 into camera at t0) and camera 1's optical centre in
    /// camera-0 coordinates [m]; None outside the truth.
    pub fn relative_at(&self, t0: f64, t1: f64) -> Option<(Matrix3<f64>, Vector3<f64>)> {
        let p0 = camera_pose(&self.truth.at(t0)?, &self.mount, &self.frame);
        let p1 = camera_pose(&self.truth.at(t1)?, &self.mount, &self.frame);
        // c_lc: camera → local, so c_lc0ᵀ c_lc1 maps camera-1 into camera-0 coordinates.
        let r_c0_c1 = p0.c_lc.transpose() * p1.c_lc;
        let c1_c0 = p0.to_camera(&p1.p_l);
        // A capture's truth is outside input: a non-finite one is no reference (and
        // would stall nalgebra's rotation projection in the evaluation).
        (r_c0_c1.iter().chain(c1_c0.iter()).all(|v| v.is_finite())).then_some((r_c0_c1, c1_c0))
    }
}

impl Reference for TruthReference {
    fn name(&self) -> String {
        "truth (/truth/nav and the camera mount)".into()
    }

    fn relative(&self, row: &RelRow) -> Option<(Matrix3<f64>, Option<Vector3<f64>>)> {
        let (r, p) = self.relative_at(row.t0, row.t1)?;
        Some((r, Some(p)))
    }
}

/// The `/camera/image` messages of a capture, read as the iterator goes.
struct CaptureFrames {
    path: PathBuf,
    reader: Option<CaptureReader<std::io::BufReader<std::fs::File>>>,
    leap_seconds: i32,
    next_index: usize,
    last_t: f64,
}

impl CaptureFrames {
    fn new(path: &Path, leap_seconds: i32) -> Result<Self> {
        let reader = capture::open(path).with_context(|| format!("{}", path.display()))?;
        Ok(Self {
            path: path.to_owned(),
            reader: Some(reader),
            leap_seconds,
            next_index: 0,
            last_t: f64::NEG_INFINITY,
        })
    }

    fn next_frame(&mut self) -> Result<Option<RawFrame>> {
        let Some(reader) = self.reader.as_mut() else {
            return Ok(None);
        };
        loop {
            let item = reader
                .next_item()
                .with_context(|| format!("{}", self.path.display()))?;
            let Some(item) = item else {
                let end = reader.end.clone();
                self.reader = None;
                check_end(&self.path, &end)?;
                return Ok(None);
            };
            let CaptureItem::Message(m) = item else {
                continue;
            };
            if m.channel.topic != capture::TOPIC_CAMERA {
                continue;
            }
            let index = self.next_index;
            let what = || format!("{} frame {index}", self.path.display());
            let img = capture::foxglove::RawImage::decode(m.data.as_slice())
                .with_context(|| format!("{}: not a foxglove.RawImage", what()))?;
            // The same time as `decode_capture` gives the frame (its exposure).
            let stamp = img.timestamp.map_or(m.publish_time, |t| t.to_unix_ns());
            let t = GpsTime::from_unix_ns(stamp as i64, self.leap_seconds).sow;
            if t <= self.last_t {
                bail!(
                    "{}: exposure time {t:.6} s is not after the previous frame's {:.6} s",
                    what(),
                    self.last_t
                );
            }
            let image = raw_image(&img).with_context(what)?;
            self.last_t = t;
            self.next_index += 1;
            return Ok(Some(RawFrame { index, t, image }));
        }
    }
}

impl Iterator for CaptureFrames {
    type Item = Result<RawFrame>;

    fn next(&mut self) -> Option<Self::Item> {
        match self.next_frame() {
            Ok(f) => f.map(Ok),
            Err(e) => {
                self.reader = None;
                Some(Err(e))
            }
        }
    }
}

/// The pixels of a `foxglove.RawImage`, rows packed (`step` may pad them).
fn raw_image(img: &capture::foxglove::RawImage) -> Result<RawImage> {
    let (width, height) = (img.width as usize, img.height as usize);
    let step = if img.step == 0 {
        width
    } else {
        img.step as usize
    };
    if width == 0 || height == 0 || step < width {
        bail!("image {width}×{height} with a row step of {step} bytes");
    }
    let need = step * (height - 1) + width;
    if img.data.len() < need {
        bail!(
            "image {width}×{height} (step {step}) needs {need} bytes, the message has {}",
            img.data.len()
        );
    }
    let data = if step == width {
        img.data[..width * height].to_vec()
    } else {
        let mut d = Vec::with_capacity(width * height);
        for row in img.data.chunks(step).take(height) {
            d.extend_from_slice(&row[..width]);
        }
        d
    };
    Ok(match img.encoding.as_str() {
        "bayer_rggb8" => RawImage::BayerRggb {
            width,
            height,
            data,
        },
        "mono8" => RawImage::Gray {
            width,
            height,
            data,
        },
        other => bail!("image encoding `{other}` is not supported (bayer_rggb8 or mono8)"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::capture_sim::{CaptureSimOptions, simulate_capture};
    use crate::earth::Geodetic;
    use crate::ins::NavState;
    use crate::sim::scenario::Scenario;
    use nalgebra::UnitQuaternion;

    /// The vision tests' short drive (shared with `tests/vo_cli.rs`).
    const SHORT_DRIVE: &str = include_str!("../../../tests/fixtures/vo-short-drive.toml");

    fn state(t: f64, pos: Geodetic, v_n: Vector3<f64>, yaw: f64) -> NavState {
        NavState {
            t,
            pos,
            v_n,
            q_nb: UnitQuaternion::from_euler_angles(0.01, -0.02, yaw),
        }
    }

    #[test]
    fn truth_on_a_straight_constant_velocity_stretch_is_no_rotation_and_forward_motion() {
        // Level, heading north at 10 m/s for 1 s.
        let o = Geodetic::from_degrees(29.65, -82.47, 50.0);
        let frame = LocalFrame::new(o);
        let states: Vec<NavState> = (0..=200)
            .map(|k| {
                let t = 1000.0 + k as f64 * 0.005;
                let pos = frame.to_geodetic(&Vector3::new(10.0 * (t - 1000.0), 0.0, 0.0));
                NavState {
                    t,
                    pos,
                    v_n: Vector3::new(10.0, 0.0, 0.0),
                    q_nb: UnitQuaternion::identity(),
                }
            })
            .collect();
        let mount = CameraMount::default();
        let r = TruthReference::new(states.clone(), mount).unwrap();
        let (r_c0_c1, p_c0) = r.relative_at(1000.2, 1000.5).unwrap();
        // Constant NED attitude over 3 m northwards: the NED axes themselves turn
        // by 3 m / 6.4e6 m = 4.7e-7 rad against the Earth-fixed scene frame.
        assert!((r_c0_c1 - Matrix3::identity()).amax() < 1e-6, "{r_c0_c1}");
        // 3 m along body x (the motion), seen in camera axes through the mount.
        let expect = mount.c_bc.transpose() * Vector3::new(3.0, 0.0, 0.0);
        assert!((p_c0 - expect).norm() < 1e-6, "{p_c0} vs {expect}");
        // Forward: mostly along the optical axis; the camera is yawed 4.7° left, so
        // the motion is to the right of it (+x).
        assert!(p_c0.z > 2.98 && p_c0.x > 0.2, "{p_c0}");
        // Without the Table 8 rotation it is exactly the optical axis.
        let straight = CameraMount::from_table8(0.0, 0.0, 0.0, Vector3::new(1.8, 0.0, -1.3));
        let r = TruthReference::new(states, straight).unwrap();
        let (_, p_c0) = r.relative_at(1000.2, 1000.5).unwrap();
        assert!((p_c0 - Vector3::new(0.0, 0.0, 3.0)).norm() < 1e-6, "{p_c0}");
        assert!(r.relative_at(999.0, 1000.5).is_none());
    }

    #[test]
    fn truth_of_a_yaw_turn_includes_the_lever_arm() {
        // Turning about the IMU (at rest) by 0.1 rad: the camera 1.8 m ahead moves
        // sideways on the circle, and rotates about camera y (down) by the yaw.
        let o = Geodetic::from_degrees(29.65, -82.47, 50.0);
        let states: Vec<NavState> = (0..=100)
            .map(|k| {
                let t = k as f64 * 0.01;
                state(t, o, Vector3::zeros(), 0.1 * t)
            })
            .collect();
        let lever = Vector3::new(1.8, 0.0, 0.0);
        let mount = CameraMount::from_table8(0.0, 0.0, 0.0, lever);
        let r = TruthReference::new(states, mount).unwrap();
        let (r_c0_c1, p_c0) = r.relative_at(0.0, 1.0).unwrap();
        // Exactly: C_c0_c1 = C_bcᵀ C_nb0ᵀ C_nb1 C_bc, and the centre moves by
        // C_nb1·lever − C_nb0·lever (the IMU stays put), seen from camera 0.
        let c_nb = |t: f64| {
            *state(t, o, Vector3::zeros(), 0.1 * t)
                .q_nb
                .to_rotation_matrix()
                .matrix()
        };
        let c_bc = mount.c_bc;
        let expect = c_bc.transpose() * c_nb(0.0).transpose() * c_nb(1.0) * c_bc;
        assert!((r_c0_c1 - expect).amax() < 1e-9, "{r_c0_c1} vs {expect}");
        let expect_p =
            c_bc.transpose() * c_nb(0.0).transpose() * (c_nb(1.0) * lever - c_nb(0.0) * lever);
        assert!((p_c0 - expect_p).norm() < 1e-6, "{p_c0} vs {expect_p}");
        // Near level: about camera y (down) by the yaw, and the camera swings right
        // (camera x) on the 1.8 m circle.
        let about_y = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.1);
        assert!((r_c0_c1 - about_y.matrix()).amax() < 3e-3, "{r_c0_c1}");
        let d_b = Vector3::new(1.8 * 0.1f64.cos() - 1.8, 1.8 * 0.1f64.sin(), 0.0);
        let about = Vector3::new(d_b.y, d_b.z, d_b.x);
        assert!((p_c0 - about).norm() < 5e-3, "{p_c0} vs {about}");
        assert!(p_c0.x > 0.17, "{p_c0}");
    }

    use nalgebra::Rotation3;

    #[test]
    fn gyro_prior_of_a_simulated_capture_is_the_truth_within_the_ln200_noise() {
        let scenario = Scenario::from_toml_str(SHORT_DRIVE).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("short.mcap");
        let opts = CaptureSimOptions {
            duration_s: Some(8.0),
            ..Default::default()
        };
        let rep = simulate_capture(&scenario, &opts, &file).unwrap();
        assert!(rep.camera_frames >= 10, "{rep:?}");
        let ds = open(&file, false).unwrap();
        let g = ds.gyro.expect("a gyro prior");
        let decoded = decode_capture(&file, &DecodeOptions::default(), |_, _| {}).unwrap();
        let truth = TruthReference::new(decoded.truth.clone(), device_mount(&decoded)).unwrap();
        // Frame times from the frames themselves (the lazy iterator).
        let frames: Vec<RawFrame> = ds.frames.map(Result::unwrap).collect();
        assert_eq!(frames.len() as u64, rep.camera_frames);
        assert!(frames.iter().enumerate().all(|(k, f)| f.index == k));
        assert!(matches!(
            frames[0].image,
            RawImage::BayerRggb {
                width: 1300,
                height: 1030,
                ..
            }
        ));
        let times: Vec<f64> = frames.iter().map(|f| f.t).collect();
        let dt_max = times.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
        let errors = prior_errors_deg(&g, &truth, &times);
        assert_eq!(errors.len(), times.len() - 1);
        // The pairs rotate (the bend) far more than the bound below.
        let turn = (0..times.len() - 1)
            .map(|k| rotation_angle(&truth.relative_at(times[k], times[k + 1]).unwrap().0))
            .fold(0.0, f64::max)
            .to_degrees();
        assert!(turn > 0.5, "largest rotation per pair {turn}°");
        // LN-200 figures over the longest pair: ARW 0.07 °/√h (4σ), bias 1 °/h (3σ)
        // and the Earth's rate 15 °/h (the prior does not remove it), quantisation
        // 2⁻¹⁹ rad carried (2 counts).
        let bound = 4.0 * 0.07 / 60.0 * dt_max.sqrt()
            + (3.0 + 15.0) / 3600.0 * dt_max
            + 2.0 * 2f64.powi(-19).to_degrees();
        let worst = errors.iter().copied().fold(0.0, f64::max);
        assert!(
            worst < bound,
            "gyro prior off the truth by {worst}° (bound {bound}°)"
        );
        // A wrong mount (camera rolled 1°) is visibly wrong on the bend.
        let m = device_mount(&decoded);
        let wrong = CameraMount {
            c_bc: m.c_bc * Rotation3::from_axis_angle(&Vector3::z_axis(), 1f64.to_radians()),
            ..m
        };
        let g_wrong = gyro_prior(&decoded, &wrong).unwrap();
        let e_wrong = prior_errors_deg(&g_wrong, &truth, &times);
        assert!(e_wrong.iter().copied().fold(0.0, f64::max) > 2.0 * bound);
    }

    #[test]
    fn truncated_and_foreign_files_are_clear_errors() {
        let scenario = Scenario::from_toml_str(SHORT_DRIVE).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("short.mcap");
        let opts = CaptureSimOptions {
            duration_s: Some(4.0),
            ..Default::default()
        };
        simulate_capture(&scenario, &opts, &file).unwrap();
        let bytes = std::fs::read(&file).unwrap();
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let e = open(&cut, false).err().expect("an error").to_string();
        assert!(e.contains("cut short") || e.contains("damaged"), "{e}");
        let text = dir.path().join("text.mcap");
        std::fs::write(&text, "frame0,frame1\n").unwrap();
        let e = format!("{:#}", open(&text, false).err().expect("an error"));
        assert!(e.contains("MCAP"), "{e}");
        // Encodings: mono8 kept, rgb8 refused.
        let mut img = capture::foxglove::RawImage {
            timestamp: None,
            width: 4,
            height: 2,
            encoding: "mono8".into(),
            step: 5,
            data: (0..10).collect(),
            frame_id: String::new(),
        };
        let RawImage::Gray { data, .. } = raw_image(&img).unwrap() else {
            panic!("not grey")
        };
        assert_eq!(data, vec![0, 1, 2, 3, 5, 6, 7, 8]);
        img.encoding = "rgb8".into();
        assert!(raw_image(&img).unwrap_err().to_string().contains("rgb8"));
        img.encoding = "mono8".into();
        img.data.truncate(8);
        assert!(
            raw_image(&img)
                .unwrap_err()
                .to_string()
                .contains("needs 9 bytes")
        );
    }
}
