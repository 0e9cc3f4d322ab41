//! `georef calibrate …`: intrinsic camera calibration from images of a circle
//! grid (`camera`), simulated target images with known intrinsics
//! (`simulate-target`), and the camera–IMU rotation from one pass over surveyed
//! tape marks (`camera-imu`, [`crate::calib::camera_imu`]).

use crate::sim::target::{
    CircleGrid, TargetRender, read_gray_png, render_target, standard_views, write_gray_png,
};
use crate::vision::blobs::{BlobParams, detect_dark_blobs, order_grid};
use crate::vision::calibration::{CalibrationOptions, CentreModel, ViewObservation, calibrate};
use crate::vision::camera_model::{CalibrationSummary, CameraFile};
use crate::vision::{CameraModel, LensModel};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, Subcommand)]
pub enum CalibrateCommand {
    /// Intrinsic calibration (fx, fy, cx, cy, k1, k2, p1, p2) from PNG images of a
    /// planar grid of dark circles; writes camera.toml.
    Camera(CameraArgs),
    /// Render views of a circle grid through a known camera (default: the
    /// DVC-1310C of Table 7) as PNGs, plus the true model as truth.toml.
    SimulateTarget(SimulateTargetArgs),
    /// Camera → IMU rotation (and lever arm) from a capture's pass over surveyed
    /// tape marks; writes camera_imu.toml.
    CameraImu(CameraImuArgs),
    /// IMU-to-vehicle mounting, lever arms, DMI scale and latencies from a normal
    /// drive, with σ and which of them the drive determined; writes installation.toml
    /// (`replay` and `run` read it with --installation).
    Installation(super::installation::InstallationArgs),
}

#[derive(Debug, Args)]
pub struct CameraImuArgs {
    /// The capture (MCAP) with camera frames, tape events and the survey
    /// (`/truth/tapes`).
    #[arg(long)]
    pub capture: PathBuf,
    /// Output: `R_body_cam` and `lever_body_m`.
    #[arg(long)]
    pub out: PathBuf,
    /// Prior mount roll,pitch,yaw [deg] (Table 8 convention), used only to place
    /// the search windows; default the capture's device record.
    #[arg(long, value_delimiter = ',', num_args = 3, allow_hyphen_values = true)]
    pub prior_rpy_deg: Option<Vec<f64>>,
    /// Use control points up to this depth [m].
    #[arg(long, default_value_t = 25.0)]
    pub max_range: f64,
    /// Disk-centroid noise (1σ) [px].
    #[arg(long, default_value_t = 0.1)]
    pub sigma_px: f64,
    /// Write the estimated lever arm even when its σ exceeds this [m]; above it the
    /// device record's nominal one is written.
    #[arg(long, default_value_t = 0.03)]
    pub lever_max_sigma: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TargetKind {
    /// Filled dark circles on a light plane.
    Circles,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LensArg {
    /// Heikkilä's inverse model (Table 7): ideal = distorted + D(distorted).
    Inverse,
    /// OpenCV / EuRoC radial-tangential: distorted = ideal + D(ideal).
    Forward,
}

#[derive(Debug, Args)]
pub struct CameraArgs {
    /// Folder of the target images (*.png, read in name order).
    #[arg(long)]
    pub images: PathBuf,
    #[arg(long, value_enum, default_value = "circles")]
    pub target: TargetKind,
    /// Circle rows and columns of the grid.
    #[arg(long)]
    pub rows: usize,
    #[arg(long)]
    pub cols: usize,
    /// Centre spacing [m].
    #[arg(long)]
    pub spacing: f64,
    /// Circle radius [m]; estimated from the blob areas if not given.
    #[arg(long)]
    pub radius: Option<f64>,
    /// How blob centroids are predicted (boundary: exact with distortion).
    #[arg(long, value_enum, default_value = "boundary")]
    pub centre_model: CentreModel,
    #[arg(long, value_enum, default_value = "inverse")]
    pub lens: LensArg,
    /// Output camera file.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct SimulateTargetArgs {
    /// Output folder (created).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 7)]
    pub rows: usize,
    #[arg(long, default_value_t = 9)]
    pub cols: usize,
    /// Centre spacing [m].
    #[arg(long, default_value_t = 0.03)]
    pub spacing: f64,
    /// Circle radius [m] (default 0.3 × spacing).
    #[arg(long)]
    pub radius: Option<f64>,
    #[arg(long, default_value_t = 15)]
    pub views: usize,
    /// True camera (camera.toml); default the DVC-1310C of Table 7.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// Scale the image size and focal lengths (e.g. 0.5 for fast tests; the
    /// normalized distortion is unchanged).
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    /// Image noise σ [grey levels].
    #[arg(long, default_value_t = 1.0)]
    pub noise: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

pub fn run(cmd: CalibrateCommand) -> Result<()> {
    let mut out = std::io::stdout().lock();
    match cmd {
        CalibrateCommand::Camera(a) => calibrate_camera(&a, &mut out),
        CalibrateCommand::SimulateTarget(a) => simulate_target(&a, &mut out),
        CalibrateCommand::CameraImu(a) => camera_imu(&a, &mut out),
        CalibrateCommand::Installation(a) => super::installation::run(&a),
    }
}

/// Scales a camera's image (pixel centres stay pixel centres).
pub fn scaled(cam: &CameraModel, s: f64) -> CameraModel {
    CameraModel {
        width: (cam.width as f64 * s).round() as usize,
        height: (cam.height as f64 * s).round() as usize,
        fx: cam.fx * s,
        fy: cam.fy * s,
        cx: (cam.cx + 0.5) * s - 0.5,
        cy: (cam.cy + 0.5) * s - 0.5,
        ..*cam
    }
}

pub fn simulate_target(a: &SimulateTargetArgs, out: &mut impl Write) -> Result<()> {
    let base = match &a.camera {
        Some(p) => CameraModel::from_toml(p)?,
        None => CameraModel::dvc1310c(),
    };
    if a.scale.is_nan() || a.scale <= 0.0 {
        bail!("--scale must be positive");
    }
    let cam = scaled(&base, a.scale);
    let grid = CircleGrid {
        rows: a.rows,
        cols: a.cols,
        spacing_m: a.spacing,
        radius_m: a.radius.unwrap_or(0.3 * a.spacing),
    };
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let views = standard_views(&cam, &grid, a.views);
    if views.len() < a.views {
        bail!("only {} of {} views fit in the image", views.len(), a.views);
    }
    for (k, pose) in views.iter().enumerate() {
        let cfg = TargetRender {
            noise_sigma: a.noise,
            seed: a.seed.wrapping_add(k as u64),
            ..TargetRender::default()
        };
        let img = render_target(&cam, &grid, pose, &cfg);
        write_gray_png(
            &a.out.join(format!("view_{k:02}.png")),
            cam.width,
            cam.height,
            &img,
        )?;
    }
    std::fs::write(a.out.join("truth.toml"), cam.to_toml())?;
    writeln!(
        out,
        "wrote {} views {}x{} of a {}x{} circle grid (spacing {} m, radius {} m) and truth.toml to {}",
        views.len(),
        cam.width,
        cam.height,
        grid.rows,
        grid.cols,
        grid.spacing_m,
        grid.radius_m,
        a.out.display()
    )?;
    Ok(())
}

fn png_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")))
        .collect();
    files.sort();
    Ok(files)
}

pub fn calibrate_camera(a: &CameraArgs, out: &mut impl Write) -> Result<()> {
    let TargetKind::Circles = a.target;
    let files = png_files(&a.images)?;
    let mut size = None;
    let mut obs = Vec::new();
    for f in &files {
        let (w, h, img) = read_gray_png(f).with_context(|| format!("reading {}", f.display()))?;
        if *size.get_or_insert((w, h)) != (w, h) {
            bail!("{}: {w}x{h}, other images differ", f.display());
        }
        let blobs = detect_dark_blobs(&img, w, h, &BlobParams::default());
        let centres: Vec<_> = blobs.iter().map(|b| b.centre).collect();
        match order_grid(&centres, a.rows, a.cols) {
            Ok(order) => obs.push(ViewObservation {
                centres_px: order.iter().map(|&k| blobs[k].centre).collect(),
                areas_px: order.iter().map(|&k| blobs[k].area_px).collect(),
            }),
            Err(e) => writeln!(out, "skipped {}: {e}", f.display())?,
        }
    }
    let Some((w, h)) = size else {
        bail!("no PNG images in {}", a.images.display());
    };
    let grid = CircleGrid {
        rows: a.rows,
        cols: a.cols,
        spacing_m: a.spacing,
        radius_m: a.radius.unwrap_or(0.0),
    };
    let opts = CalibrationOptions {
        centre_model: a.centre_model,
        lens: match a.lens {
            LensArg::Inverse => LensModel::Inverse,
            LensArg::Forward => LensModel::Forward,
        },
        radius_m: a.radius,
        ..CalibrationOptions::default()
    };
    let t0 = std::time::Instant::now();
    let res = calibrate(&obs, &grid, w, h, &opts)?;
    let c = &res.camera;
    let s = &res.sigma;
    writeln!(
        out,
        "{} of {} views, {} points, {} LM iterations, {:.1} s; circle radius {:.5} m ({}), centre model {}",
        obs.len(),
        files.len(),
        res.points,
        res.iterations,
        t0.elapsed().as_secs_f64(),
        res.radius_m,
        if a.radius.is_some() {
            "given"
        } else {
            "from blob areas"
        },
        a.centre_model.name()
    )?;
    writeln!(out, "reprojection RMS {:.4} px", res.rms_px)?;
    let per_view: Vec<String> = res
        .per_view_rms_px
        .iter()
        .map(|r| format!("{r:.3}"))
        .collect();
    writeln!(out, "per-view RMS [px]: {}", per_view.join(" "))?;
    writeln!(out, "parameter      value            1σ")?;
    for (name, v, sd) in [
        ("fx [px]", c.fx, s.fx_px),
        ("fy [px]", c.fy, s.fy_px),
        ("cx [px]", c.cx, s.cx_px),
        ("cy [px]", c.cy, s.cy_px),
        ("k1", c.k1, s.k1),
        ("k2", c.k2, s.k2),
        ("p1", c.p1, s.p1),
        ("p2", c.p2, s.p2),
    ] {
        writeln!(out, "{name:<10} {v:>16.6} {sd:>12.6}")?;
    }
    // fx/fy σ from the two σ only (their correlation is ignored).
    let aspect = c.fx / c.fy;
    let sd_aspect = aspect * ((s.fx_px / c.fx).powi(2) + (s.fy_px / c.fy).powi(2)).sqrt();
    writeln!(out, "aspect fx/fy {aspect:.6} ± {sd_aspect:.6}")?;
    let mut file = CameraFile::from_model(c);
    file.calibration = Some(CalibrationSummary {
        rms_px: res.rms_px,
        views: obs.len(),
        points: res.points,
        centre_model: a.centre_model.name().to_string(),
        sigma: res.sigma,
    });
    std::fs::write(&a.out, file.to_toml_string())
        .with_context(|| format!("writing {}", a.out.display()))?;
    writeln!(out, "wrote {}", a.out.display())?;
    Ok(())
}

/// The seed's Table 10 (rad): survey, IMU/Vision, IMU/GPS for roll, pitch, yaw.
const SEED_TABLE10: [(&str, f64, f64, f64); 3] = [
    ("roll", 0.0347, 0.0296, 0.051),
    ("pitch", -0.018, -0.023, -0.030),
    ("yaw", 0.392, 0.332, 0.273),
];

/// `georef calibrate camera-imu`.
pub fn camera_imu(a: &CameraImuArgs, out: &mut impl Write) -> Result<()> {
    use crate::calib::camera_imu::{
        CameraImuOptions, Survey, VisionAt, calibrate, mount_rpy, parse_survey, solve_frame, verify,
    };
    use crate::capture::decode::{DecodeOptions, decode_capture};
    use nalgebra::Vector3;
    let wall = std::time::Instant::now();
    let decoded = crate::app::capture_replay::decode(&a.capture)?;
    let survey = Survey::new(parse_survey(&decoded.truth_tapes).map_err(anyhow::Error::msg)?);
    let leap = decoded.devices.gps.leap_seconds;
    let events: Vec<(u32, f64)> = decoded
        .events
        .iter()
        .map(|e| {
            (
                e.id,
                crate::gpstime::GpsTime::from_unix_ns(e.t_unix_ns, leap).sow,
            )
        })
        .collect();
    let frame_times: Vec<f64> = decoded.frames.iter().map(|f| f.t).collect();
    if frame_times.is_empty() {
        bail!("{}: no camera frames", a.capture.display());
    }
    let cam = decoded.devices.camera.model();
    let nominal = decoded.devices.camera.mount();
    let devices_known = decoded.devices_from_capture;
    let trigger_forward = decoded.devices.events.trigger_lever_b_m[0];
    let truth_mount = decoded
        .simulator
        .get("scenario_toml")
        .and_then(|t| crate::sim::scenario::Scenario::from_toml_str(t).ok())
        .map(|s| {
            (
                Vector3::from(s.camera.mount_rpy_rad),
                Vector3::from(s.camera.lever_b_m),
            )
        });
    // The IMU attitude: GNSS-aided INS, smoothed (the `replay --direct --smooth` path).
    let mut ropts = crate::app::replay::ReplayOptions {
        smooth: true,
        ..Default::default()
    };
    crate::app::capture_replay::capture_aiding(&decoded, &mut ropts, true);
    let run = crate::app::capture_replay::replay_capture(decoded, None, &ropts, |_| Ok(()))?;
    let nav = run.solutions;
    let truth = crate::eval::Reference::new(run.decoded.truth).ok();
    let mut opts = CameraImuOptions {
        prior_c_bc: nominal.c_bc,
        prior_lever_b: nominal.lever_b,
        max_range_m: a.max_range,
        sigma_px: a.sigma_px,
        ..CameraImuOptions::default()
    };
    if let Some(p) = &a.prior_rpy_deg {
        let m = crate::sim::camera::CameraMount::from_table8(
            p[0].to_radians(),
            p[1].to_radians(),
            p[2].to_radians(),
            nominal.lever_b,
        );
        opts.prior_c_bc = m.c_bc;
    }
    // Second pass: the pixels.
    let mut frames = Vec::new();
    let mut failures: Vec<(f64, String)> = Vec::new();
    let mut gray = Vec::new();
    let t_lo = events.first().map_or(f64::NEG_INFINITY, |e| e.1) - 30.0;
    let t_hi = events.last().map_or(f64::INFINITY, |e| e.1) + 30.0;
    decode_capture(&a.capture, &DecodeOptions::default(), |info, img| {
        if info.t < t_lo || info.t > t_hi || img.encoding != "bayer_rggb8" {
            return;
        }
        let (w, h) = (img.width as usize, img.height as usize);
        if w != cam.width || h != cam.height {
            return;
        }
        crate::vision::bayer_rggb_to_gray(&img.data, w, h, &mut gray);
        match solve_frame(&cam, &survey, &nav, &opts, info.t, &gray) {
            Ok(f) => frames.push(f),
            Err(e) => failures.push((info.t, e)),
        }
    })?;
    // Why frames near the marks were not used, by reason.
    let mut reasons: std::collections::BTreeMap<String, usize> = Default::default();
    for (_, e) in &failures {
        let key: String = e
            .chars()
            .map(|c| if c.is_ascii_digit() { '#' } else { c })
            .collect();
        *reasons.entry(key).or_default() += 1;
    }
    writeln!(
        out,
        "{}: {} marks surveyed (σ {:.1} mm), {} tape events, {} frames; {} frames solved (≥ 2 marks), {} not",
        a.capture.display(),
        survey.marks.len(),
        survey.sigma_m * 1e3,
        events.len(),
        frame_times.len(),
        frames.len(),
        failures
            .iter()
            .filter(|(t, _)| *t >= t_lo && *t <= t_hi)
            .count(),
    )?;
    for (why, n) in &reasons {
        writeln!(out, "  not solved: {n} × {why}")?;
    }
    let res = calibrate(frames, &frame_times, &events, &nav, &survey, &opts)
        .map_err(anyhow::Error::msg)?;
    let deg = |v: &Vector3<f64>| v.map(f64::to_degrees);
    writeln!(
        out,
        "frame   t [s of week]  marks  points  RMS [px]  roll° pitch° yaw° (closed form C_lbᵀC_lc)"
    )?;
    for (f, r) in res.frames.iter().zip(&res.frame_rpy) {
        let r = deg(r);
        let ids: Vec<String> = f.marks.iter().map(u32::to_string).collect();
        writeln!(
            out,
            "        {:.3}  {:>5}  {:>6}  {:>8.3}  {:+.4} {:+.4} {:+.4}",
            f.t,
            ids.join(","),
            f.points,
            f.pnp.rms_px,
            r.x,
            r.y,
            r.z
        )?;
    }
    writeln!(
        out,
        "per mark, vision at the tape event (Eq. 6-1) and R_vi = R_igᵀ R_vg (Eq. 6-5); then the mean of the frames that saw the mark:"
    )?;
    for m in &res.marks {
        let r = deg(&mount_rpy(&m.c_bc));
        let seen = m
            .c_bc_seen
            .map_or("not seen with another mark".to_string(), |c| {
                let q = deg(&mount_rpy(&c));
                format!(
                    "{:+.4}° {:+.4}° {:+.4}° from {} frames",
                    q.x, q.y, q.z, m.frames_seen
                )
            });
        let how = match m.how {
            VisionAt::Slerp { t0, t1 } => format!("SLERP {:.3}…{:.3}", t0, t1),
            VisionAt::Transfer { dt } => format!("nearest frame {dt:+.2} s, INS-carried"),
        };
        writeln!(
            out,
            "  mark {:>3} event {:.3}: roll {:+.4}° pitch {:+.4}° yaw {:+.4}°  ({how}) | seen: {seen}",
            m.id, m.t_event, r.x, r.y, r.z
        )?;
    }
    let (r, s) = (deg(&res.rpy), deg(&res.rpy_sigma));
    writeln!(
        out,
        "R_body_cam, joint refinement over {} frames ({} Gauss–Newton iterations), Table 8 convention:",
        res.frames.len(),
        res.iterations
    )?;
    let comp = |c: &nalgebra::Matrix3<f64>| {
        let j = deg(&Vector3::from_fn(|i, _| c[(i, i)].sqrt()));
        format!("{:.4}/{:.4}/{:.4}", j.x, j.y, j.z)
    };
    for (k, name) in ["roll ", "pitch", "yaw  "].iter().enumerate() {
        write!(out, "  {name} {:+.4}° ± {:.4}° (1σ)", r[k], s[k])?;
        write!(
            out,
            "  spread: frames {:.4}° (max−min) {:.4}° (std), marks {:.4}° / {:.4}°",
            res.frame_spread.max_minus_min[k].to_degrees(),
            res.frame_spread.std[k].to_degrees(),
            res.mark_spread.max_minus_min[k].to_degrees(),
            res.mark_spread.std[k].to_degrees()
        )?;
        if let Some((t, _)) = &truth_mount {
            write!(out, "  error {:+.4}°", r[k] - t[k].to_degrees())?;
        }
        writeln!(out)?;
    }
    // The vision-and-survey part of the error alone: the same mean with the true
    // IMU attitude in place of the INS's (simulated captures).
    if let (Some(tr), Some((t_rpy, _))) = (&truth, &truth_mount) {
        let obs: Option<Vec<_>> = res
            .frames
            .iter()
            .map(|f| {
                let st = tr.at(f.t)?;
                let c_lb = survey.frame.c_ln(&st.pos) * *st.q_nb.to_rotation_matrix().matrix();
                let cov = (f.pnp.cov_pixel + f.pnp.cov_survey)
                    .fixed_view::<3, 3>(0, 0)
                    .into_owned();
                Some((c_lb.transpose() * f.pnp.c_lc, cov))
            })
            .collect();
        if let Some(m) = obs.as_deref().and_then(crate::calib::so3::weighted_mean) {
            let e = deg(&(mount_rpy(&m.r) - t_rpy));
            writeln!(
                out,
                "  with the true IMU attitude instead of the INS: error roll {:+.4}° pitch {:+.4}° yaw {:+.4}°",
                e.x, e.y, e.z
            )?;
        }
    }
    writeln!(
        out,
        "  σ parts about camera x/y/z [°]: pixels {} · survey {} · INS attitude {}",
        comp(&res.cov_pixel),
        comp(&res.cov_survey),
        comp(&res.cov_ins)
    )?;
    let lever_ok = res.lever_sigma.amax() <= a.lever_max_sigma || !devices_known;
    let lever = if lever_ok {
        res.lever_b
    } else {
        nominal.lever_b
    };
    writeln!(
        out,
        "lever arm (PnP − INS positions): [{:+.3}, {:+.3}, {:+.3}] m ± [{:.3}, {:.3}, {:.3}] m{}; written: {}",
        res.lever_b.x,
        res.lever_b.y,
        res.lever_b.z,
        res.lever_sigma.x,
        res.lever_sigma.y,
        res.lever_sigma.z,
        truth_mount.as_ref().map_or(String::new(), |(_, l)| format!(
            " (error [{:+.3}, {:+.3}, {:+.3}] m)",
            res.lever_b.x - l.x,
            res.lever_b.y - l.y,
            res.lever_b.z - l.z
        )),
        if lever_ok {
            "estimated".to_string()
        } else {
            format!(
                "the device record's nominal [{:+.3}, {:+.3}, {:+.3}] m (σ above {} m: unobservable against the GNSS-aided position)",
                lever.x, lever.y, lever.z, a.lever_max_sigma
            )
        }
    )?;
    match verify(
        &res,
        &frame_times,
        &events,
        &nav,
        &survey,
        trigger_forward,
        opts.transfer_max_s,
    ) {
        Some((v, rows)) => {
            writeln!(
                out,
                "vehicle attitude at each mark (IMU over it) [°]: survey | vision·R_body_camᵀ | IMU/GPS"
            )?;
            for (id, su, vi, ins) in &rows {
                let (su, vi, ins) = (deg(su), deg(vi), deg(ins));
                writeln!(
                    out,
                    "  mark {id:>3}: {:+.3} {:+.3} {:+.3} | {:+.3} {:+.3} {:+.3} | {:+.3} {:+.3} {:+.3}",
                    su.x, su.y, su.z, vi.x, vi.y, vi.z, ins.x, ins.y, ins.z
                )?;
            }
            writeln!(
                out,
                "Table 10: rotation of the vehicle from mark {} to mark {} [rad] (error % against the survey); the seed's in brackets",
                v.first_id, v.last_id
            )?;
            writeln!(
                out,
                "rotation  survey            truth      IMU/Vision                  IMU/GPS"
            )?;
            for (k, (name, s_sur, s_vis, s_gps)) in SEED_TABLE10.iter().enumerate() {
                let pct = |x: f64, s: f64| 100.0 * (x - s).abs() / s.abs().max(1e-12);
                writeln!(
                    out,
                    "{name:<8}  {:+.5} [{s_sur:+.4}]  {:+.5}  {:+.5} {:>7.2}% [{s_vis:+.4} {:.2}%]  {:+.5} {:>7.2}% [{s_gps:+.4} {:.2}%]",
                    v.survey[k],
                    v.truth[k],
                    v.vision[k],
                    pct(v.vision[k], v.survey[k]),
                    pct(*s_vis, *s_sur),
                    v.ins[k],
                    pct(v.ins[k], v.survey[k]),
                    pct(*s_gps, *s_sur),
                )?;
            }
        }
        None => writeln!(
            out,
            "Table 10: fewer than two marks with a vision attitude; no verification"
        )?,
    }
    // camera_imu.toml, as `datasets::aiding::read_camera_imu` reads it.
    let c = &res.c_bc;
    let file = crate::datasets::CameraImuCalibration {
        R_body_cam: [
            [c[(0, 0)], c[(0, 1)], c[(0, 2)]],
            [c[(1, 0)], c[(1, 1)], c[(1, 2)]],
            [c[(2, 0)], c[(2, 1)], c[(2, 2)]],
        ],
        lever_body_m: lever.into(),
    };
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64);
    let date = chrono::DateTime::from_timestamp(now, 0).map_or_else(
        || "unknown date".into(),
        |d| d.format("%Y-%m-%d %H:%M UTC").to_string(),
    );
    let text = format!(
        "# georef calibrate camera-imu, {date}, from {} ({} frames over {} tape marks)\n\
         # R_body_cam maps camera coordinates (x right, y down, z forward) into IMU body\n\
         # coordinates (x forward, y right, z down); lever_body_m: optical centre in the body frame.\n\
         # mount roll {:+.4}° ± {:.4}°, pitch {:+.4}° ± {:.4}°, yaw {:+.4}° ± {:.4}° (1σ, Table 8 convention)\n\
         # lever arm {} (σ [{:.3}, {:.3}, {:.3}] m of the estimate)\n{}",
        a.capture.display(),
        res.frames.len(),
        survey.marks.len(),
        r.x,
        s.x,
        r.y,
        s.y,
        r.z,
        s.z,
        if lever_ok {
            "estimated from PnP vs INS positions"
        } else {
            "nominal, from the device record"
        },
        res.lever_sigma.x,
        res.lever_sigma.y,
        res.lever_sigma.z,
        toml::to_string(&file)?
    );
    std::fs::write(&a.out, text).with_context(|| format!("writing {}", a.out.display()))?;
    crate::datasets::read_camera_imu(&a.out).map_err(|e| anyhow::anyhow!("{e}"))?;
    writeln!(
        out,
        "wrote {} ({:.1} s)",
        a.out.display(),
        wall.elapsed().as_secs_f64()
    )?;
    Ok(())
}
