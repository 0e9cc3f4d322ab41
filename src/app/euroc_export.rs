//! `georef capture export --to euroc`: the ASL/EuRoC dataset layout, which OpenVINS,
//! Kalibr and evo read.
//!
//! ```text
//! DIR/mav0/imu0/data.csv        #timestamp [ns], w_RS_S_{x,y,z} [rad s^-1], a_RS_S_{x,y,z} [m s^-2]
//! DIR/mav0/imu0/sensor.yaml
//! DIR/mav0/cam0/data/<ns>.png   8-bit grey, demosaiced from bayer_rggb8
//! DIR/mav0/cam0/data.csv        #timestamp [ns], filename
//! DIR/mav0/cam0/sensor.yaml     pinhole + radial-tangential, T_BS = camera → IMU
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
//! EuRoC's camera model is OpenCV's radial-tangential, which maps ideal to distorted
//! coordinates; our Table 7 model maps the other way. The coefficients written are a
//! least-squares fit of the forward model to ours over the whole image, and the fit's
//! residual is reported so users know how far to trust it.

use crate::capture::decode::{DecodeOptions, decode_capture};
use crate::gpstime::GpsTime;
use crate::sim::camera::{CameraModel, LocalFrame};
use crate::vision::bayer_rggb_to_gray;
use nalgebra::{DMatrix, DVector, Matrix3, Vector2, Vector3};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

/// Radial-tangential (k1, k2, p1, p2) fitted to `m`, with the RMS and largest residual
/// over the image [px].
pub fn fit_radtan(m: &CameraModel) -> ([f64; 4], f64, f64) {
    let (nu, nv) = (40, 32);
    let mut a = DMatrix::<f64>::zeros(2 * nu * nv, 4);
    let mut b = DVector::<f64>::zeros(2 * nu * nv);
    let mut pairs = Vec::with_capacity(nu * nv);
    for i in 0..nu {
        for j in 0..nv {
            let px = Vector2::new(
                (i as f64 + 0.5) * m.width as f64 / nu as f64,
                (j as f64 + 0.5) * m.height as f64 / nv as f64,
            );
            let d = m.pixel_to_normalized(px);
            let u = m.undistort(d);
            pairs.push((u, d));
        }
    }
    for (k, (u, d)) in pairs.iter().enumerate() {
        let (x, y) = (u.x, u.y);
        let r2 = x * x + y * y;
        // d − u = [x r², x r⁴, 2xy, r² + 2x²] · (k1, k2, p1, p2), and likewise in y.
        let rows = [
            (
                [x * r2, x * r2 * r2, 2.0 * x * y, r2 + 2.0 * x * x],
                d.x - x,
                m.fx,
            ),
            (
                [y * r2, y * r2 * r2, r2 + 2.0 * y * y, 2.0 * x * y],
                d.y - y,
                m.fy,
            ),
        ];
        for (r, (coef, rhs, f)) in rows.iter().enumerate() {
            for c in 0..4 {
                a[(2 * k + r, c)] = coef[c] * f;
            }
            b[2 * k + r] = rhs * f;
        }
    }
    let sol = a
        .clone()
        .svd(true, true)
        .solve(&b, 1e-12)
        .unwrap_or_else(|_| DVector::zeros(4));
    let res = &a * &sol - &b;
    let n = (res.len() / 2) as f64;
    let rms = (res.norm_squared() / n).sqrt();
    let max = (0..res.len() / 2)
        .map(|k| (res[2 * k].powi(2) + res[2 * k + 1].powi(2)).sqrt())
        .fold(0.0, f64::max);
    ([sol[0], sol[1], sol[2], sol[3]], rms, max)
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
        bytes8.clear();
        bytes8.extend(gray.iter().map(|g| g.round().clamp(0.0, 255.0) as u8));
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
    let model = CameraModel {
        width: c.width as usize,
        height: c.height as usize,
        fx: c.fx,
        fy: c.fy,
        cx: c.cx,
        cy: c.cy,
        k1: c.k1,
        k2: c.k2,
        p1: c.p1,
        p2: c.p2,
    };
    let (radtan, rms, max) = fit_radtan(&model);
    let [r, p, y] = c.mount_rpy_rad;
    let mount = crate::sim::camera::CameraMount::from_table8(r, p, y, Vector3::from(c.lever_b_m));
    std::fs::write(
        mav.join("cam0/sensor.yaml"),
        format!(
            "sensor_type: camera\ncomment: DVC-1310C, demosaiced grey. Radial-tangential fitted to the Table 7 model: residual RMS {rms:.2} px, max {max:.2} px\n{}rate_hz: 3\nresolution: [{}, {}]\ncamera_model: pinhole\nintrinsics: [{}, {}, {}, {}]\ndistortion_model: radial-tangential\ndistortion_coefficients: [{}, {}, {}, {}]\n",
            yaml_matrix(&mount.c_bc, &mount.lever_b),
            c.width,
            c.height,
            c.fx,
            c.fy,
            c.cx,
            c.cy,
            radtan[0],
            radtan[1],
            radtan[2],
            radtan[3]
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
        "{} → {}/mav0 ({} IMU samples, {} frames, {} GNSS fixes, {} truth epochs; camera radtan fit RMS {rms:.2} px)",
        path.display(),
        dir.display(),
        d.imu.len(),
        d.frames.len(),
        d.gnss.len(),
        d.truth.len()
    ))
}
