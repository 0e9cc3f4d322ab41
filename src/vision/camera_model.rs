//! The project's camera model: a pinhole with the Heikkilä (2000) / Brown radial +
//! tangential distortion, as calibrated for the DVC-1310C forward camera in
//! Randeniya (2007), Table 7 (focal length, aspect ratio, principal point, k₁ k₂,
//! p₁ p₂), with readers for KITTI `calib.txt`, EuRoC `sensor.yaml` and our
//! `camera.toml`, and image undistortion (remap to an ideal pinhole).
//!
//! Frames: the camera frame `c` has x right, y down, z along the optical axis
//! (forward). *Normalized* coordinates are (x/z, y/z) of a point in `c`; *ideal*
//! (undistorted) normalized coordinates are the pinhole projection, *distorted* ones
//! are where the lens actually images the point. Pixel coordinates (u, v) have
//! their origin at the centre of the top-left pixel, u to the right, v down.
//!
//! Distortion direction ([`LensModel`]): Table 7 comes from Heikkilä's *inverse*
//! model (the thesis, Eqs. 4-6 to 4-8): the corrected (ideal) point is the distorted
//! one plus a correction evaluated at the **distorted** point, `x_u = x_d + D(x_d)`.
//! For it [`CameraModel::undistort`] is the closed form and [`CameraModel::distort`]
//! the iterative (Newton) inverse. The renderer casts one ray per distorted pixel and
//! therefore only ever needs the closed form. EuRoC/OpenCV "radial-tangential"
//! coefficients are the *forward* model `x_d = x_u + D(x_u)` with the same
//! polynomial D ([`LensModel::Forward`]); there `distort` is closed form and
//! `undistort` iterates. Both inverses converge to 1e-12 (normalized), far below
//! the 0.01 px the issue asks for (tested at the DVC corners, where the ideal
//! radius is 3.5× the distorted one).

use nalgebra::{Matrix2, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Pixel pitch of the DVC-1310C CCD (square pixels), mm (thesis Appendix B.2).
pub const DVC1310C_PIXEL_PITCH_MM: f64 = 6.7e-3;
/// Active picture elements of the DVC-1310C (width, height).
pub const DVC1310C_SIZE_PX: (usize, usize) = (1300, 1030);

/// Table 7 of Randeniya (2007), in the table's own units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Table7 {
    /// Focal length f [mm].
    pub focal_mm: f64,
    /// Scale (aspect) factor s: the horizontal focal length is s·f (Eq. 4-4).
    pub scale_factor: f64,
    /// Principal point (X₀, Y₀) [pixels].
    pub principal_px: (f64, f64),
    /// Radial coefficients k₁ [mm⁻²], k₂ [mm⁻⁴].
    pub k1_per_mm2: f64,
    pub k2_per_mm4: f64,
    /// Tangential coefficients T₁ = p₁, T₂ = p₂ [mm⁻¹].
    pub p1_per_mm: f64,
    pub p2_per_mm: f64,
}

/// The DVC-1310C calibration as printed in Table 7.
pub const TABLE7: Table7 = Table7 {
    focal_mm: 24.53,
    scale_factor: 0.79,
    principal_px: (693.23, 495.52),
    k1_per_mm2: -2.19e-2,
    k2_per_mm4: 2.04e-3,
    p1_per_mm: 1.16e-2,
    p2_per_mm: 2.38e-3,
};

/// Pinhole intrinsics in pixels plus Brown–Conrady (Heikkilä) distortion
/// coefficients in *normalized* coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    /// Image width and height [pixels].
    pub width: usize,
    pub height: usize,
    /// Focal lengths [pixels]: u = cx + fx·x_d, v = cy + fy·y_d.
    pub fx: f64,
    pub fy: f64,
    /// Principal point [pixels].
    pub cx: f64,
    pub cy: f64,
    /// Radial coefficients for normalized r² and r⁴.
    pub k1: f64,
    pub k2: f64,
    /// Tangential coefficients for normalized coordinates.
    pub p1: f64,
    pub p2: f64,
    /// Which way the distortion polynomial maps (Table 7: [`LensModel::Inverse`]).
    pub lens: LensModel,
}

/// Direction of the distortion polynomial `D(p) = p·(k₁r² + k₂r⁴) + tangential(p)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LensModel {
    /// Heikkilä's inverse model (Table 7): ideal = distorted + D(distorted).
    #[default]
    Inverse,
    /// Brown / OpenCV / EuRoC radial-tangential: distorted = ideal + D(ideal).
    Forward,
}

impl CameraModel {
    /// The forward camera of the survey van, from Table 7.
    ///
    /// Unit conversion (Heikkilä's model, which Table 7 follows): the distortion acts
    /// on metric image-plane coordinates ũ = f·x, ṽ = f·y [mm], and millimetres
    /// become pixels through the pixel pitch p = 6.7 µm, the horizontal axis also
    /// through the scale factor s (Eq. 4-4, `P = [sf 0 u₀; 0 f v₀]`):
    ///
    /// * fx = s·f/p = 0.79 · 24.53 mm / 6.7 µm = 2892.34 px,
    /// * fy = f/p = 24.53 mm / 6.7 µm = 3661.2 px,
    /// * (cx, cy) = (X₀, Y₀) = (693.23, 495.52) px (already in pixels),
    /// * with r_mm = f·r: k₁' = k₁f² = −13.18, k₂' = k₂f⁴ = 738.6, p₁' = p₁f = 0.2845,
    ///   p₂' = p₂f = 0.0584 (dimensionless, for normalized coordinates).
    ///
    /// Near the axis k₁' < 0 dominates (the image is slightly magnified, pincushion);
    /// towards the edges k₂' takes over and the lens compresses strongly (barrel).
    /// The distortion is strong: a distorted edge pixel at mid-height on the left maps
    /// to an ideal ray 33° off-axis, the right edge 21°, a horizontal field of view of
    /// ≈ 54°, in line with the thesis's "55°–65°" (Section 7.3) although the pinhole
    /// focal length alone would give 25°. The radial map stays monotonic (its radial
    /// derivative is ≥ 0.89 everywhere), so it is invertible.
    pub fn dvc1310c() -> Self {
        Self::from_table7(&TABLE7, DVC1310C_PIXEL_PITCH_MM, DVC1310C_SIZE_PX)
    }

    /// Converts a Table-7-style calibration (see [`CameraModel::dvc1310c`]).
    pub fn from_table7(t: &Table7, pixel_pitch_mm: f64, size: (usize, usize)) -> Self {
        let f = t.focal_mm;
        Self {
            width: size.0,
            height: size.1,
            fx: t.scale_factor * f / pixel_pitch_mm,
            fy: f / pixel_pitch_mm,
            cx: t.principal_px.0,
            cy: t.principal_px.1,
            k1: t.k1_per_mm2 * f * f,
            k2: t.k2_per_mm4 * f.powi(4),
            p1: t.p1_per_mm * f,
            p2: t.p2_per_mm * f,
            lens: LensModel::Inverse,
        }
    }

    /// A distortion-free pinhole (tests, comparisons).
    pub fn pinhole(width: usize, height: usize, f: f64) -> Self {
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: 0.5 * (width as f64 - 1.0),
            cy: 0.5 * (height as f64 - 1.0),
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            lens: LensModel::Inverse,
        }
    }

    /// The distortion polynomial D(p) (Table 7 / Eqs. 4-6, 4-7; OpenCV's radtan).
    fn correction(&self, d: Vector2<f64>) -> Vector2<f64> {
        let (x, y) = (d.x, d.y);
        let r2 = x * x + y * y;
        let radial = self.k1 * r2 + self.k2 * r2 * r2;
        Vector2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Jacobian of p ↦ p + D(p) at `d`.
    fn step_jacobian(&self, d: Vector2<f64>) -> Matrix2<f64> {
        let (x, y) = (d.x, d.y);
        let r2 = x * x + y * y;
        let radial = self.k1 * r2 + self.k2 * r2 * r2;
        // ∂radial/∂x = (2k₁ + 4k₂r²)·x, likewise for y.
        let dr = 2.0 * self.k1 + 4.0 * self.k2 * r2;
        let (p1, p2) = (self.p1, self.p2);
        Matrix2::new(
            1.0 + radial + x * dr * x + 2.0 * p1 * y + 6.0 * p2 * x,
            x * dr * y + 2.0 * p1 * x + 2.0 * p2 * y,
            y * dr * x + 2.0 * p1 * x + 2.0 * p2 * y,
            1.0 + radial + y * dr * y + 6.0 * p1 * y + 2.0 * p2 * x,
        )
    }

    /// p + D(p): the closed-form direction of the lens model.
    fn closed_form(&self, p: Vector2<f64>) -> Vector2<f64> {
        p + self.correction(p)
    }

    /// Solves `p + D(p) = target` for p: Newton's method started at `start` and
    /// damped so a step never increases the residual. `None` if it does not converge
    /// to 1e-12 (the point lies outside the region where the model is invertible).
    fn invert(&self, target: Vector2<f64>, start: Vector2<f64>) -> Option<Vector2<f64>> {
        let mut p = start;
        let mut res = self.closed_form(p) - target;
        for _ in 0..50 {
            if res.norm() < 1e-12 {
                return Some(p);
            }
            let step = self.step_jacobian(p).try_inverse()? * res;
            let mut lambda = 1.0;
            loop {
                let cand = p - step * lambda;
                let r = self.closed_form(cand) - target;
                if r.norm() < res.norm() {
                    p = cand;
                    res = r;
                    break;
                }
                lambda *= 0.5;
                if lambda < 1e-6 {
                    return None;
                }
            }
        }
        (res.norm() < 1e-9).then_some(p)
    }

    /// Distorted → ideal normalized coordinates. Closed form for
    /// [`LensModel::Inverse`] (Table 7); Newton for [`LensModel::Forward`], where a
    /// point outside the invertible region gives NaN.
    pub fn undistort(&self, d: Vector2<f64>) -> Vector2<f64> {
        match self.lens {
            LensModel::Inverse => self.closed_form(d),
            LensModel::Forward => self
                .invert(d, d)
                .unwrap_or_else(|| Vector2::new(f64::NAN, f64::NAN)),
        }
    }

    /// Ideal → distorted normalized coordinates. Newton for [`LensModel::Inverse`]
    /// (`None` where it does not converge: outside the invertible region); closed
    /// form for [`LensModel::Forward`].
    pub fn distort(&self, ideal: Vector2<f64>) -> Option<Vector2<f64>> {
        self.distort_near(ideal, ideal)
    }

    /// [`CameraModel::distort`] with Newton started at `guess` (a neighbouring
    /// point's answer converges in one or two steps instead of four or five: maps
    /// over every pixel use it). The result does not depend on `guess` beyond the
    /// 1e-12 tolerance, as long as it lies in the invertible region.
    pub fn distort_near(&self, ideal: Vector2<f64>, guess: Vector2<f64>) -> Option<Vector2<f64>> {
        match self.lens {
            LensModel::Inverse => self.invert(ideal, guess),
            LensModel::Forward => Some(self.closed_form(ideal)),
        }
    }

    /// Distorted normalized coordinates → pixel.
    pub fn normalized_to_pixel(&self, d: Vector2<f64>) -> Vector2<f64> {
        Vector2::new(self.cx + self.fx * d.x, self.cy + self.fy * d.y)
    }

    /// Pixel → distorted normalized coordinates.
    pub fn pixel_to_normalized(&self, px: Vector2<f64>) -> Vector2<f64> {
        Vector2::new((px.x - self.cx) / self.fx, (px.y - self.cy) / self.fy)
    }

    /// Unit ray in the camera frame through pixel `px` (closed form: no iteration).
    pub fn pixel_ray(&self, px: Vector2<f64>) -> Vector3<f64> {
        let u = self.undistort(self.pixel_to_normalized(px));
        Vector3::new(u.x, u.y, 1.0).normalize()
    }

    /// Whether a pixel position lies on the sensor (pixel centres 0..w−1, ±½ px).
    pub fn in_image(&self, px: Vector2<f64>) -> bool {
        px.x >= -0.5
            && px.y >= -0.5
            && px.x < self.width as f64 - 0.5
            && px.y < self.height as f64 - 0.5
    }

    /// Projects a point given in the camera frame `p_c` [m] to a (distorted) pixel.
    /// `None` behind or on the camera plane, where the lens model cannot be
    /// inverted, or outside the image.
    pub fn project(&self, p_c: &Vector3<f64>) -> Option<Vector2<f64>> {
        if !p_c.iter().all(|c| c.is_finite()) || p_c.z <= 1e-9 {
            return None;
        }
        let ideal = Vector2::new(p_c.x / p_c.z, p_c.y / p_c.z);
        // Beyond the image corners' ideal radius (≈ 1.05) the model is not needed.
        if ideal.norm() > 4.0 {
            return None;
        }
        let px = self.normalized_to_pixel(self.distort(ideal)?);
        self.in_image(px).then_some(px)
    }
}

/// Errors of the calibration-file readers.
#[derive(Debug, thiserror::Error)]
pub enum CameraFileError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {msg}")]
    Format { path: String, msg: String },
    #[error("{path}: {source}")]
    Toml {
        path: String,
        source: toml::de::Error,
    },
}

fn read_text(path: &Path) -> Result<String, CameraFileError> {
    std::fs::read_to_string(path).map_err(|source| CameraFileError::Io {
        path: path.display().to_string(),
        source,
    })
}

fn format_err(path: &Path, msg: impl Into<String>) -> CameraFileError {
    CameraFileError::Format {
        path: path.display().to_string(),
        msg: msg.into(),
    }
}

/// `camera.toml`: our camera file, SI units and pixels.
///
/// ```toml
/// width_px = 1300          # image size [px]
/// height_px = 1030
/// fx_px = 2892.34          # focal lengths [px]: u = cx + fx·x_d, v = cy + fy·y_d
/// fy_px = 3661.19
/// cx_px = 693.23           # principal point [px], origin at the top-left pixel's centre
/// cy_px = 495.52
/// lens = "inverse"         # "inverse" (Heikkilä/Table 7, default) or "forward" (OpenCV radtan)
/// k1 = -13.18              # radial, for normalized r² and r⁴ (dimensionless; default 0)
/// k2 = 738.6
/// p1 = 0.2845              # tangential, normalized (default 0)
/// p2 = 0.0584
///
/// [calibration]            # optional: written by `georef calibrate camera`
/// rms_px = 0.03            # reprojection RMS [px]
/// views = 15
/// points = 945
/// centre_model = "boundary"
/// [calibration.sigma]      # 1σ of each parameter, same keys and units as above
/// fx_px = 0.5
/// ...
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraFile {
    pub width_px: usize,
    pub height_px: usize,
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
    #[serde(default)]
    pub lens: LensModel,
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default)]
    pub p1: f64,
    #[serde(default)]
    pub p2: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<CalibrationSummary>,
}

/// How a camera file was calibrated (the `[calibration]` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationSummary {
    /// Reprojection RMS over all coordinates of all points [px].
    pub rms_px: f64,
    pub views: usize,
    pub points: usize,
    /// How the measured blob centres were predicted (see `vision::calibration`).
    pub centre_model: String,
    /// 1σ standard deviations (Jacobian at the solution, residual variance).
    pub sigma: IntrinsicsSigma,
}

/// 1σ of each intrinsic parameter, in the units of [`CameraFile`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntrinsicsSigma {
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
}

impl CameraFile {
    pub fn from_model(m: &CameraModel) -> Self {
        Self {
            width_px: m.width,
            height_px: m.height,
            fx_px: m.fx,
            fy_px: m.fy,
            cx_px: m.cx,
            cy_px: m.cy,
            lens: m.lens,
            k1: m.k1,
            k2: m.k2,
            p1: m.p1,
            p2: m.p2,
            calibration: None,
        }
    }

    pub fn model(&self) -> CameraModel {
        CameraModel {
            width: self.width_px,
            height: self.height_px,
            fx: self.fx_px,
            fy: self.fy_px,
            cx: self.cx_px,
            cy: self.cy_px,
            k1: self.k1,
            k2: self.k2,
            p1: self.p1,
            p2: self.p2,
            lens: self.lens,
        }
    }

    pub fn load(path: &Path) -> Result<Self, CameraFileError> {
        let text = read_text(path)?;
        let f: Self = toml::from_str(&text).map_err(|source| CameraFileError::Toml {
            path: path.display().to_string(),
            source,
        })?;
        let ok = [f.fx_px, f.fy_px].iter().all(|v| v.is_finite() && *v > 0.0)
            && [f.cx_px, f.cy_px, f.k1, f.k2, f.p1, f.p2]
                .iter()
                .all(|v| v.is_finite())
            && f.width_px > 0
            && f.height_px > 0;
        if !ok {
            return Err(format_err(
                path,
                "focal lengths and image size must be positive, all values finite",
            ));
        }
        Ok(f)
    }

    pub fn to_toml_string(&self) -> String {
        // Plain data of numbers and strings: serialisation cannot fail.
        toml::to_string(self).unwrap_or_default()
    }
}

/// Parses the numbers of a YAML flow sequence `[a, b, ...]` that starts after
/// `key:` (it may span lines; `#` comments are dropped).
fn yaml_flow_numbers(text: &str, key: &str) -> Option<Vec<f64>> {
    let mut body = String::new();
    let mut found = false;
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("");
        if !found {
            let t = line.trim_start();
            // Top-level keys only (no indentation), exact name.
            if line.len() == t.len()
                && let Some(rest) = t.strip_prefix(key)
                && let Some(rest) = rest.trim_start().strip_prefix(':')
            {
                found = true;
                body.push_str(rest);
            }
        } else {
            body.push(' ');
            body.push_str(line);
        }
        if found && body.contains(']') {
            break;
        }
    }
    let start = body.find('[')?;
    let end = body.find(']')?;
    body.get(start + 1..end)?
        .split(',')
        .map(|v| v.trim().parse::<f64>().ok())
        .collect()
}

fn yaml_scalar<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    text.lines().find_map(|line| {
        let line = line.split('#').next().unwrap_or("");
        line.strip_prefix(key)?
            .trim_start()
            .strip_prefix(':')
            .map(|v| v.trim().trim_matches('"'))
    })
}

impl CameraModel {
    /// Reads a KITTI odometry `calib.txt`: the `P0` line (3×4 row-major rectified
    /// projection: fx = P[0], cx = P[2], fy = P[5], cy = P[6]), with or without the
    /// `P0:` prefix (then the first line), trailing newline optional. KITTI images
    /// are rectified, so the distortion is zero. The file does not hold the image
    /// size: it is read from `image_0/000000.png` next to the file when present,
    /// otherwise `size` is used.
    pub fn from_kitti_calib(path: &Path, size: (usize, usize)) -> Result<Self, CameraFileError> {
        let text = read_text(path)?;
        let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
        let line = lines
            .iter()
            .find_map(|l| l.trim_start().strip_prefix("P0:"))
            .or_else(|| {
                lines
                    .first()
                    .filter(|l| l.trim_start().starts_with(|c: char| !c.is_alphabetic()))
                    .copied()
            })
            .ok_or_else(|| format_err(path, "no P0 line"))?;
        let p: Vec<f64> = line
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|e| format_err(path, format!("P0: {e}")))?;
        if p.len() != 12 {
            return Err(format_err(
                path,
                format!("P0 has {} numbers, not 12", p.len()),
            ));
        }
        if !(p[0] > 0.0 && p[5] > 0.0 && p[1] == 0.0 && p[4] == 0.0 && p[10] == 1.0) {
            return Err(format_err(
                path,
                "P0 is not a rectified [f 0 cx; 0 f cy; 0 0 1] matrix",
            ));
        }
        let (width, height) = path
            .parent()
            .map(|d| d.join("image_0").join("000000.png"))
            .and_then(|png_path| png_size(&png_path))
            .unwrap_or(size);
        Ok(Self {
            width,
            height,
            fx: p[0],
            fy: p[5],
            cx: p[2],
            cy: p[6],
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            lens: LensModel::Inverse,
        })
    }

    /// Reads an EuRoC/Kalibr `sensor.yaml`: `camera_model: pinhole`,
    /// `intrinsics: [fu, fv, cu, cv]`, `distortion_model: radial-tangential` with
    /// `distortion_coefficients: [k1, k2, p1, p2]` (OpenCV's forward model) and
    /// `resolution: [w, h]`.
    ///
    /// Read by hand rather than with a YAML crate: the file begins with OpenCV's
    /// `%YAML:1.0` directive, which YAML 1.2 parsers reject, and only four flat keys
    /// are needed.
    pub fn from_euroc_yaml(path: &Path) -> Result<Self, CameraFileError> {
        let text = read_text(path)?;
        if let Some(m) = yaml_scalar(&text, "camera_model")
            && m != "pinhole"
        {
            return Err(format_err(path, format!("camera_model {m} is not pinhole")));
        }
        let dist = match yaml_scalar(&text, "distortion_model") {
            None | Some("radial-tangential") | Some("radtan") => {
                yaml_flow_numbers(&text, "distortion_coefficients").unwrap_or_else(|| vec![0.0; 4])
            }
            Some(m) => {
                return Err(format_err(
                    path,
                    format!("distortion_model {m} is not radial-tangential"),
                ));
            }
        };
        let k = yaml_flow_numbers(&text, "intrinsics")
            .filter(|k| k.len() == 4)
            .ok_or_else(|| format_err(path, "intrinsics: [fu, fv, cu, cv] missing"))?;
        let res = yaml_flow_numbers(&text, "resolution")
            .filter(|r| r.len() == 2 && r.iter().all(|v| *v >= 1.0))
            .ok_or_else(|| format_err(path, "resolution: [w, h] missing"))?;
        if dist.len() != 4 {
            return Err(format_err(
                path,
                "distortion_coefficients must have 4 values",
            ));
        }
        Ok(Self {
            width: res[0] as usize,
            height: res[1] as usize,
            fx: k[0],
            fy: k[1],
            cx: k[2],
            cy: k[3],
            k1: dist[0],
            k2: dist[1],
            p1: dist[2],
            p2: dist[3],
            lens: LensModel::Forward,
        })
    }

    /// Reads our `camera.toml` ([`CameraFile`]).
    pub fn from_toml(path: &Path) -> Result<Self, CameraFileError> {
        Ok(CameraFile::load(path)?.model())
    }

    /// This model as `camera.toml` text (no `[calibration]` table).
    pub fn to_toml(&self) -> String {
        CameraFile::from_model(self).to_toml_string()
    }

    /// Remaps a distorted grey image (`width × height`, row-major) to the ideal
    /// pinhole `target` (whose distortion is ignored) by bilinear interpolation:
    /// each output pixel's ray is distorted into this camera's image. Pixels whose
    /// ray falls outside the source image (or outside the lens model) get `fill`.
    pub fn undistort_image(&self, src: &[u8], target: &CameraModel, fill: u8) -> Vec<u8> {
        let (w, h) = (self.width, self.height);
        let mut out = vec![fill; target.width * target.height];
        if src.len() < w * h || w < 2 || h < 2 {
            return out;
        }
        for v in 0..target.height {
            for u in 0..target.width {
                let ideal = target.pixel_to_normalized(Vector2::new(u as f64, v as f64));
                let Some(d) = self.distort(ideal) else {
                    continue;
                };
                let p = self.normalized_to_pixel(d);
                if !(p.x >= 0.0 && p.y >= 0.0 && p.x <= (w - 1) as f64 && p.y <= (h - 1) as f64) {
                    continue;
                }
                let (x0, y0) = ((p.x as usize).min(w - 2), (p.y as usize).min(h - 2));
                let (ax, ay) = (p.x - x0 as f64, p.y - y0 as f64);
                let at = |x: usize, y: usize| f64::from(src[y * w + x]);
                let top = at(x0, y0) * (1.0 - ax) + at(x0 + 1, y0) * ax;
                let bot = at(x0, y0 + 1) * (1.0 - ax) + at(x0 + 1, y0 + 1) * ax;
                out[v * target.width + u] =
                    (top * (1.0 - ay) + bot * ay).round().clamp(0.0, 255.0) as u8;
            }
        }
        out
    }
}

/// Width and height of a PNG file, `None` if it cannot be read.
fn png_size(path: &Path) -> Option<(usize, usize)> {
    let file = std::fs::File::open(path).ok()?;
    let reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .ok()?;
    let info = reader.info();
    Some((info.width as usize, info.height as usize))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn table7_converts_to_pixels() {
        let c = CameraModel::dvc1310c();
        assert!((c.fx - 0.79 * 24.53 / 0.0067).abs() < 1e-9);
        assert!((c.fx - 2892.34).abs() < 0.01, "{}", c.fx);
        assert!((c.fy - 3661.19).abs() < 0.01, "{}", c.fy);
        assert_eq!((c.cx, c.cy), (693.23, 495.52));
        assert_eq!((c.width, c.height), (1300, 1030));
        // The normalized coefficients reproduce the millimetre formula exactly.
        let px = Vector2::new(100.0, 900.0);
        let d = c.pixel_to_normalized(px);
        let f = TABLE7.focal_mm;
        let (um, vm) = (
            (px.x - c.cx) * DVC1310C_PIXEL_PITCH_MM / TABLE7.scale_factor,
            (px.y - c.cy) * DVC1310C_PIXEL_PITCH_MM,
        );
        assert!((um - f * d.x).abs() < 1e-12 && (vm - f * d.y).abs() < 1e-12);
        let r2 = um * um + vm * vm;
        let rad = TABLE7.k1_per_mm2 * r2 + TABLE7.k2_per_mm4 * r2 * r2;
        let (p1, p2) = (TABLE7.p1_per_mm, TABLE7.p2_per_mm);
        let uc = um + um * rad + 2.0 * p1 * um * vm + p2 * (r2 + 2.0 * um * um);
        let vc = vm + vm * rad + p1 * (r2 + 2.0 * vm * vm) + 2.0 * p2 * um * vm;
        let u = c.undistort(d);
        assert!((u.x * f - uc).abs() < 1e-12 && (u.y * f - vc).abs() < 1e-12);
    }

    #[test]
    fn field_of_view_matches_the_thesis() {
        let c = CameraModel::dvc1310c();
        let mid = c.cy;
        let l = c.pixel_ray(Vector2::new(0.0, mid));
        let r = c.pixel_ray(Vector2::new(1299.0, mid));
        let hfov = (l.x.atan2(l.z) - r.x.atan2(r.z)).abs().to_degrees();
        assert!((50.0..58.0).contains(&hfov), "{hfov}");
        // Radial monotonicity: 1 + 3k₁r² + 5k₂r⁴ > 0.
        let rmin2 = -3.0 * c.k1 / (10.0 * c.k2);
        let dmin = 1.0 + 3.0 * c.k1 * rmin2 + 5.0 * c.k2 * rmin2 * rmin2;
        assert!(dmin > 0.85, "{dmin}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let c = CameraModel::dvc1310c();
        let d = Vector2::new(-0.2, 0.12);
        let j = c.step_jacobian(d);
        let h = 1e-7;
        for k in 0..2 {
            let mut e = Vector2::zeros();
            e[k] = h;
            let num = (c.undistort(d + e) - c.undistort(d - e)) / (2.0 * h);
            assert!(
                (num - j.column(k)).norm() < 1e-6,
                "{k}: {num} vs {}",
                j.column(k)
            );
        }
    }

    #[test]
    fn project_behind_and_outside_is_none() {
        let c = CameraModel::dvc1310c();
        assert!(c.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
        assert!(c.project(&Vector3::new(0.0, 0.0, 0.0)).is_none());
        assert!(c.project(&Vector3::new(5.0, 0.0, 1.0)).is_none());
        assert!(c.project(&Vector3::new(f64::NAN, 0.0, 1.0)).is_none());
        let px = c.project(&Vector3::new(0.0, 0.0, 10.0)).unwrap();
        // On the axis the correction is only the tangential term's zero: exact.
        assert!((px - Vector2::new(c.cx, c.cy)).norm() < 1e-9);
    }

    /// EuRoC V1_01 cam0 (forward radial-tangential).
    fn euroc_cam0() -> CameraModel {
        CameraModel {
            width: 752,
            height: 480,
            fx: 458.654,
            fy: 457.296,
            cx: 367.215,
            cy: 248.375,
            k1: -0.28340811,
            k2: 0.07395907,
            p1: 0.00019359,
            p2: 1.76187114e-05,
            lens: LensModel::Forward,
        }
    }

    #[test]
    fn distort_inverts_undistort_to_far_below_a_hundredth_pixel_at_the_dvc_corners() {
        let c = CameraModel::dvc1310c();
        for (u, v) in [(0.0, 0.0), (1299.0, 0.0), (0.0, 1029.0), (1299.0, 1029.0)] {
            let px = Vector2::new(u, v);
            let d = c.pixel_to_normalized(px);
            let ideal = c.undistort(d);
            let ratio = ideal.norm() / d.norm();
            assert!(
                (2.5..5.0).contains(&ratio),
                "corner ({u},{v}) ratio {ratio}"
            );
            let back = c.normalized_to_pixel(c.distort(ideal).unwrap());
            assert!((back - px).norm() < 1e-6, "({u},{v}) -> {back}");
            assert!((c.project(&Vector3::new(ideal.x, ideal.y, 1.0)).unwrap() - px).norm() < 0.01);
        }
    }

    #[test]
    fn projection_matches_the_closed_form() {
        // Pinhole: u = cx + f·X/Z.
        let c = CameraModel::pinhole(640, 480, 500.0);
        let p = Vector3::new(0.3, -0.2, 2.0);
        let px = c.project(&p).unwrap();
        assert!((px - Vector2::new(319.5 + 75.0, 239.5 - 50.0)).norm() < 1e-12);
        // Forward model: OpenCV's formula written out.
        let e = euroc_cam0();
        let p = Vector3::new(-0.4, 0.25, 1.3);
        let (x, y) = (p.x / p.z, p.y / p.z);
        let r2 = x * x + y * y;
        let rad = 1.0 + e.k1 * r2 + e.k2 * r2 * r2;
        let xd = x * rad + 2.0 * e.p1 * x * y + e.p2 * (r2 + 2.0 * x * x);
        let yd = y * rad + e.p1 * (r2 + 2.0 * y * y) + 2.0 * e.p2 * x * y;
        let px = e.project(&p).unwrap();
        assert!((px - Vector2::new(e.cx + e.fx * xd, e.cy + e.fy * yd)).norm() < 1e-9);
        // Inverse model: the pixel's closed-form ideal point is the ray direction.
        let c = CameraModel::dvc1310c();
        let px = Vector2::new(123.0, 876.0);
        let ray = c.pixel_ray(px);
        let d = c.pixel_to_normalized(px);
        let u = d + c.correction(d);
        assert!((ray - Vector3::new(u.x, u.y, 1.0).normalize()).norm() < 1e-15);
    }

    const KITTI_P0: &str = "7.070912000000e+02 0.000000000000e+00 6.018873000000e+02 0.000000000000e+00 0.000000000000e+00 7.070912000000e+02 1.831104000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00";

    #[test]
    fn kitti_calib_with_and_without_prefix() {
        let dir = tempfile::tempdir().unwrap();
        let bare = dir.path().join("bare.txt");
        let p1 = KITTI_P0.replace(
            "6.018873000000e+02 0.0",
            "6.018873000000e+02 -3.798145000000e+02",
        );
        std::fs::write(&bare, format!("{KITTI_P0}\n{p1}")).unwrap();
        let prefixed = dir.path().join("prefixed.txt");
        std::fs::write(
            &prefixed,
            format!("P0: {KITTI_P0}\nP1: {p1}\nP2: {KITTI_P0}\n"),
        )
        .unwrap();
        for path in [&bare, &prefixed] {
            let c = CameraModel::from_kitti_calib(path, (1226, 370)).unwrap();
            assert_eq!(
                (c.fx, c.fy, c.cx, c.cy),
                (707.0912, 707.0912, 601.8873, 183.1104)
            );
            assert_eq!((c.width, c.height), (1226, 370));
            assert_eq!((c.k1, c.k2, c.p1, c.p2), (0.0, 0.0, 0.0, 0.0));
        }
        let bad = dir.path().join("bad.txt");
        std::fs::write(&bad, "P0: 1 2 3").unwrap();
        assert!(CameraModel::from_kitti_calib(&bad, (1, 1)).is_err());
        std::fs::write(&bad, "P1: 1 2 3").unwrap();
        assert!(CameraModel::from_kitti_calib(&bad, (1, 1)).is_err());
    }

    #[test]
    fn kitti_calib_of_the_shared_data_set() {
        let path = Path::new("/work/shared/data/kitti-odom-a/calib.txt");
        if !path.exists() {
            eprintln!("note: {} absent, skipped", path.display());
            return;
        }
        let c = CameraModel::from_kitti_calib(path, (0, 0)).unwrap();
        assert_eq!((c.fx, c.cx, c.cy), (707.0912, 601.8873, 183.1104));
        // Image size from image_0/000000.png.
        assert_eq!((c.width, c.height), (1226, 370));
    }

    const EUROC_YAML: &str = "%YAML:1.0\n# General sensor definitions.\nsensor_type: camera\ncomment: VI-Sensor cam0 (MT9M034)\n\nT_BS:\n  cols: 4\n  rows: 4\n  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,\n         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,\n        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,\n         0.0, 0.0, 0.0, 1.0]\n\nrate_hz: 20\nresolution: [752, 480]\ncamera_model: pinhole\nintrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv\ndistortion_model: radial-tangential\ndistortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n";

    #[test]
    fn euroc_sensor_yaml_inline_and_shared() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sensor.yaml");
        std::fs::write(&path, EUROC_YAML).unwrap();
        assert_eq!(CameraModel::from_euroc_yaml(&path).unwrap(), euroc_cam0());
        std::fs::write(
            &path,
            EUROC_YAML.replace("radial-tangential", "equidistant"),
        )
        .unwrap();
        assert!(CameraModel::from_euroc_yaml(&path).is_err());
        std::fs::write(&path, EUROC_YAML.replace("intrinsics", "intrinsix")).unwrap();
        assert!(CameraModel::from_euroc_yaml(&path).is_err());
        let shared = Path::new("/work/shared/data/euroc-v101-micro/mav0/cam0/sensor.yaml");
        if shared.exists() {
            assert_eq!(CameraModel::from_euroc_yaml(shared).unwrap(), euroc_cam0());
        } else {
            eprintln!("note: {} absent, skipped", shared.display());
        }
    }

    #[test]
    fn camera_toml_round_trips_and_rejects_unknown_keys() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("camera.toml");
        for m in [CameraModel::dvc1310c(), euroc_cam0()] {
            std::fs::write(&path, m.to_toml()).unwrap();
            assert_eq!(CameraModel::from_toml(&path).unwrap(), m);
        }
        let minimal = "width_px = 640\nheight_px = 480\nfx_px = 500.0\nfy_px = 500.0\ncx_px = 319.5\ncy_px = 239.5\n";
        std::fs::write(&path, minimal).unwrap();
        assert_eq!(
            CameraModel::from_toml(&path).unwrap(),
            CameraModel::pinhole(640, 480, 500.0)
        );
        std::fs::write(&path, format!("{minimal}focal = 3.0\n")).unwrap();
        assert!(CameraModel::from_toml(&path).is_err());
        std::fs::write(&path, minimal.replace("500.0\nfy", "-1.0\nfy")).unwrap();
        assert!(CameraModel::from_toml(&path).is_err());
    }

    #[test]
    fn undistort_image_reproduces_a_scene_defined_on_ideal_coordinates() {
        // Source pixel values are a smooth function of the ideal coordinates, so the
        // rectified image must be that function of the target's pixel rays.
        let c = CameraModel::dvc1310c();
        let f = |p: Vector2<f64>| 128.0 + 100.0 * (9.0 * p.x).sin() * (7.0 * p.y).cos();
        let mut src = vec![0u8; c.width * c.height];
        for v in 0..c.height {
            for u in 0..c.width {
                let ideal = c.undistort(c.pixel_to_normalized(Vector2::new(u as f64, v as f64)));
                src[v * c.width + u] = f(ideal).round() as u8;
            }
        }
        // Central field (the DVC's ideal image is not a rectangle near its edges).
        let target = CameraModel::pinhole(400, 300, 1500.0);
        let out = c.undistort_image(&src, &target, 0);
        let mut worst = 0.0f64;
        let mut inside = 0;
        for v in 0..target.height {
            for u in 0..target.width {
                let ideal = target.pixel_to_normalized(Vector2::new(u as f64, v as f64));
                let px = c.normalized_to_pixel(c.distort(ideal).unwrap());
                if c.in_image(px) && px.x < 1298.0 && px.y < 1028.0 {
                    inside += 1;
                    worst = worst.max((f64::from(out[v * target.width + u]) - f(ideal)).abs());
                }
            }
        }
        assert!(inside > 80_000, "{inside}");
        assert!(worst < 4.0, "worst {worst} DN");
    }

    proptest! {
        #[test]
        fn undistort_then_distort_is_identity_over_the_image(
            u in 0.0f64..1299.0, v in 0.0f64..1029.0
        ) {
            let c = CameraModel::dvc1310c();
            let d = c.pixel_to_normalized(Vector2::new(u, v));
            let back = c.distort(c.undistort(d)).unwrap();
            prop_assert!(((back - d).x * c.fx).abs() < 1e-6 && ((back - d).y * c.fy).abs() < 1e-6);
            // Projecting the pixel's own ray lands on the pixel.
            let ray = c.pixel_ray(Vector2::new(u, v));
            let px = c.project(&(ray * 7.0)).unwrap();
            prop_assert!((px - Vector2::new(u, v)).norm() < 1e-6);
        }

        #[test]
        fn forward_model_round_trip_over_the_euroc_image(
            u in 0.0f64..751.0, v in 0.0f64..479.0
        ) {
            let c = euroc_cam0();
            let px = Vector2::new(u, v);
            let ideal = c.undistort(c.pixel_to_normalized(px));
            let back = c.normalized_to_pixel(c.distort(ideal).unwrap());
            prop_assert!((back - px).norm() < 1e-6, "{} vs {}", back, px);
        }
    }
}
