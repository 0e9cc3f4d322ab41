//! `georef calibrate …`: intrinsic camera calibration from images of a circle
//! grid (`camera`), and simulated target images with known intrinsics
//! (`simulate-target`). Room is left for `camera-imu` (a later issue).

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
