//! `georef capture export --to euroc`: the ASL/EuRoC dataset layout, which OpenVINS,
//! Kalibr and evo read.
//!
//! ```text
//! DIR/mav0/imu0/data.csv        #timestamp [ns], w_RS_S_{x,y,z} [rad s^-1], a_RS_S_{x,y,z} [m s^-2]
//! DIR/mav0/imu0/sensor.yaml
//! DIR/mav0/cam0/data/<ns>.png   8-bit grey, demosaiced from bayer_rggb8 and rectified
//! DIR/mav0/cam0/data.csv        #timestamp [ns], filename
//! DIR/mav0/cam0/sensor.yaml     pinhole, no distortion, T_BS = camera → IMU
//! DIR/mav0/gnss0/data.csv       #timestamp [ns], lat [deg], lon [deg], h [m], σ_{n,e,d} [m]
//! DIR/mav0/state_groundtruth_estimate0/data.csv   (simulated captures)
//! ```
//!
//! Time stamps are the GPS times of the data as Unix nanoseconds (UTC scale), the
//! same clock as the capture's `log_time`. An IMU increment over (t − dt, t] is given
//! as the mean rate and specific force at its midpoint t − dt/2. The ground-truth
//! frame R is the NED frame at the first truth epoch (exact ECEF offsets rotated
//! into it); `q_RS` maps the IMU body to R.
//!
//! The Table 7 lens model maps distorted to ideal coordinates with strong barrel
//! distortion (3.5× at the corners); neither radial-tangential nor equidistant
//! coefficients represent it (a least-squares radial-tangential fit leaves 100 px
//! RMS). The frames are therefore rectified exactly, through the model's own inverse,
//! to an ideal pinhole camera of the same size whose square pixels keep the full
//! width at mid-height ([`Rectifier`]), and exported with zero distortion.

use crate::capture::decode::{DecodeOptions, decode_capture};
use crate::gpstime::GpsTime;
use crate::sim::camera::{CameraModel, LocalFrame};
use crate::vision::bayer_rggb_to_gray;
use nalgebra::{Matrix3, Vector2, Vector3};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

/// Remaps distorted frames to an ideal pinhole camera (bilinear), with the map
/// computed once.
#[derive(Debug, Clone)]
pub struct Rectifier {
    /// Focal length [px] and principal point of the rectified camera.
    pub f: f64,
    pub cx: f64,
    pub cy: f64,
    width: usize,
    height: usize,
    /// Source pixel (x, y) of each output pixel; NaN where the lens model has none.
    map: Vec<(f32, f32)>,
}

impl Rectifier {
    pub fn new(m: &CameraModel) -> Self {
        let (w, h) = (m.width, m.height);
        // The ideal half-width seen at the middle of the left and right edges.
        let half = |u: f64| {
            m.undistort(m.pixel_to_normalized(Vector2::new(u, m.cy)))
                .x
                .abs()
        };
        let reach = half(0.0).min(half(w as f64 - 1.0));
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let f = cx / reach;
        let mut map = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let ideal = Vector2::new((u as f64 - cx) / f, (v as f64 - cy) / f);
                map.push(match m.distort(ideal) {
                    Some(d) => {
                        let p = m.normalized_to_pixel(d);
                        (p.x as f32, p.y as f32)
                    }
                    None => (f32::NAN, f32::NAN),
                });
            }
        }
        Self {
            f,
            cx,
            cy,
            width: w,
            height: h,
            map,
        }
    }

    /// Rectifies a grey frame (`width × height`) into `out`.
    pub fn apply(&self, gray: &[f32], out: &mut Vec<u8>) {
        let (w, h) = (self.width, self.height);
        out.clear();
        out.extend(self.map.iter().map(|&(x, y)| {
            if !(x >= 0.0 && y >= 0.0 && x < (w - 1) as f32 && y < (h - 1) as f32) {
                return 0;
            }
            let (x0, y0) = (x as usize, y as usize);
            let (fx, fy) = (x - x0 as f32, y - y0 as f32);
            let at = |xx: usize, yy: usize| gray.get(yy * w + xx).copied().unwrap_or(0.0);
            let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1, y0) * fx;
            let bottom = at(x0, y0 + 1) * (1.0 - fx) + at(x0 + 1, y0 + 1) * fx;
            (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8
        }));
    }
}

fn yaml_matrix(c: &Matrix3<f64>, t: &Vector3<f64>) -> String {
    let mut s = String::from("T_BS:\n  cols: 4\n  rows: 4\n  data: [");
    for r in 0..3 {
        for col in 0..3 {
            let _ = write!(s, "{:.12}, ", c[(r, col)]);
        }
        let _ = write!(s, "{:.6},\n         ", t[r]);
    }
    s.push_str("0.0, 0.0, 0.0, 1.0]\n");
    s
}

pub fn export(path: &Path, dir: &Path) -> anyhow::Result<String> {
    let mav = dir.join("mav0");
    let cam_dir = mav.join("cam0").join("data");
    for sub in ["imu0", "gnss0", "state_groundtruth_estimate0"] {
        std::fs::create_dir_all(mav.join(sub))?;
    }
    std::fs::create_dir_all(&cam_dir)?;
    let mut cam_csv = String::from("#timestamp [ns],filename\n");
    // The calibration is in the capture's metadata, which comes before the frames; the
    // rectifier is built from it at the first frame.
    let mut rectifier: Option<Rectifier> = None;
    let mut rect_devices = crate::capture::devices::DeviceConfig::default();
    if let Ok(mut r) = crate::capture::open(path) {
        while let Ok(Some(item)) = r.next_item() {
            match item {
                crate::capture::CaptureItem::Metadata { name, entries }
                    if name == crate::capture::META_DEVICES =>
                {
                    if let Some(d) = entries
                        .get("toml")
                        .and_then(|t| crate::capture::devices::DeviceConfig::from_toml(t).ok())
                    {
                        rect_devices = d;
                    }
                    break;
                }
                crate::capture::CaptureItem::Message(_) => break,
                _ => {}
            }
        }
    }
    let mut gray = Vec::new();
    let mut bytes8 = Vec::new();
    let mut png_error: Option<anyhow::Error> = None;
    let leap = crate::gpstime::LEAP_SECONDS_2017;
    let mut week_guess = 0u32;
    let d = decode_capture(path, &DecodeOptions::default(), |info, img| {
        if png_error.is_some() || img.encoding != "bayer_rggb8" {
            return;
        }
        let (w, h) = (img.width as usize, img.height as usize);
        if img.data.len() < w * h {
            return;
        }
        bayer_rggb_to_gray(&img.data, w, h, &mut gray);
        let rect = rectifier.get_or_insert_with(|| Rectifier::new(&rect_devices.camera.model()));
        rect.apply(&gray, &mut bytes8);
        let stamp = img.timestamp.map_or(info.log_time_ns, |t| t.to_unix_ns());
        let name = format!("{stamp}.png");
        let result = (|| -> anyhow::Result<()> {
            let f = std::io::BufWriter::new(std::fs::File::create(cam_dir.join(&name))?);
            let mut enc = png::Encoder::new(f, w as u32, h as u32);
            enc.set_color(png::ColorType::Grayscale);
            enc.set_depth(png::BitDepth::Eight);
            enc.write_header()?.write_image_data(&bytes8)?;
            Ok(())
        })();
        match result {
            Ok(()) => {
                let _ = writeln!(cam_csv, "{stamp},{name}");
            }
            Err(e) => png_error = Some(e),
        }
        week_guess = week_guess.max(GpsTime::from_unix_ns(stamp as i64, leap).week);
    })?;
    if let Some(e) = png_error {
        return Err(e);
    }
    let week = d.week.unwrap_or(week_guess);
    let ns = |sow: f64| GpsTime { week, sow }.to_unix_ns(d.devices.gps.leap_seconds);

    let mut imu = std::io::BufWriter::new(std::fs::File::create(mav.join("imu0/data.csv"))?);
    writeln!(
        imu,
        "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"
    )?;
    for s in &d.imu {
        let w = s.dtheta_b / s.dt;
        let a = s.dvel_b / s.dt;
        writeln!(
            imu,
            "{},{:.12},{:.12},{:.12},{:.9},{:.9},{:.9}",
            ns(s.t - 0.5 * s.dt),
            w.x,
            w.y,
            w.z,
            a.x,
            a.y,
            a.z
        )?;
    }
    imu.flush()?;
    let l = &d.devices.ln200;
    std::fs::write(
        mav.join("imu0/sensor.yaml"),
        format!(
            "sensor_type: imu\ncomment: Northrop Grumman LN-200 (from a georef capture)\n{}rate_hz: {}\n",
            yaml_matrix(&Matrix3::identity(), &Vector3::zeros()),
            l.rate_hz
        ),
    )?;
    std::fs::write(mav.join("cam0/data.csv"), cam_csv)?;
    let c = &d.devices.camera;
    let rect = rectifier.unwrap_or_else(|| Rectifier::new(&c.model()));
    let [r, p, y] = c.mount_rpy_rad;
    let mount = crate::sim::camera::CameraMount::from_table8(r, p, y, Vector3::from(c.lever_b_m));
    std::fs::write(
        mav.join("cam0/sensor.yaml"),
        format!(
            "sensor_type: camera\ncomment: DVC-1310C, demosaiced grey, rectified through the Table 7 lens model to an ideal pinhole\n{}rate_hz: 3\nresolution: [{}, {}]\ncamera_model: pinhole\nintrinsics: [{}, {}, {}, {}]\ndistortion_model: radial-tangential\ndistortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n",
            yaml_matrix(&mount.c_bc, &mount.lever_b),
            c.width,
            c.height,
            rect.f,
            rect.f,
            rect.cx,
            rect.cy
        ),
    )?;
    let mut g = String::from(
        "#timestamp [ns],lat [deg],lon [deg],h [m],sigma_n [m],sigma_e [m],sigma_d [m]\n",
    );
    for f in &d.gnss {
        let _ = writeln!(
            g,
            "{},{:.10},{:.10},{:.4},{:.4},{:.4},{:.4}",
            ns(f.t),
            f.pos.lat.to_degrees(),
            f.pos.lon.to_degrees(),
            f.pos.h,
            f.sigma_ned.x,
            f.sigma_ned.y,
            f.sigma_ned.z
        );
    }
    std::fs::write(mav.join("gnss0/data.csv"), g)?;
    if let Some(first) = d.truth.first() {
        let frame = LocalFrame::new(first.pos);
        let mut gt = std::io::BufWriter::new(std::fs::File::create(
            mav.join("state_groundtruth_estimate0/data.csv"),
        )?);
        writeln!(
            gt,
            "#timestamp,p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z [],v_RS_R_x [m s^-1],v_RS_R_y [m s^-1],v_RS_R_z [m s^-1],b_w_RS_S_x [rad s^-1],b_w_RS_S_y [rad s^-1],b_w_RS_S_z [rad s^-1],b_a_RS_S_x [m s^-2],b_a_RS_S_y [m s^-2],b_a_RS_S_z [m s^-2]"
        )?;
        for s in &d.truth {
            let p = frame.to_local(&s.pos);
            let c_lb = frame.c_lb(s);
            let q = nalgebra::UnitQuaternion::from_matrix(&c_lb);
            let v = frame.c_ln(&s.pos) * s.v_n;
            writeln!(
                gt,
                "{},{:.6},{:.6},{:.6},{:.12},{:.12},{:.12},{:.12},{:.6},{:.6},{:.6},0,0,0,0,0,0",
                ns(s.t),
                p.x,
                p.y,
                p.z,
                q.w,
                q.i,
                q.j,
                q.k,
                v.x,
                v.y,
                v.z
            )?;
        }
        gt.flush()?;
    }
    Ok(format!(
        "{} → {}/mav0 ({} IMU samples, {} frames rectified to f = {:.1} px, {} GNSS fixes, {} truth epochs)",
        path.display(),
        dir.display(),
        d.imu.len(),
        d.frames.len(),
        rect.f,
        d.gnss.len(),
        d.truth.len()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A point seen by the real (distorted) camera lands where the ideal pinhole of
    /// the rectifier projects it.
    #[test]
    fn rectification_maps_rays_to_the_pinhole() {
        let m = CameraModel::dvc1310c();
        let r = Rectifier::new(&m);
        let mut checked = 0;
        for (u, v) in [
            (650.0, 515.0),
            (300.0, 515.0),
            (1000.0, 515.0),
            (650.0, 100.0),
            (650.0, 950.0),
            (500.0, 300.0),
        ] {
            let ray = m.pixel_ray(Vector2::new(u, v));
            let (pu, pv) = (r.cx + r.f * ray.x / ray.z, r.cy + r.f * ray.y / ray.z);
            if !(pu >= 0.0 && pv >= 0.0 && pu < m.width as f64 - 1.0 && pv < m.height as f64 - 1.0)
            {
                continue;
            }
            let k = (pv.round() as usize) * m.width + pu.round() as usize;
            let (sx, sy) = r.map[k];
            // The map at the nearest output pixel points back near (u, v) (within the
            // lens magnification of half an output pixel).
            assert!(
                (f64::from(sx) - u).abs() < 3.0 && (f64::from(sy) - v).abs() < 3.0,
                "{u},{v} → {sx},{sy}"
            );
            checked += 1;
        }
        assert!(checked >= 4, "{checked}");
    }
}
