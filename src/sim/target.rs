//! Planar calibration target: an R × C grid of filled dark circles on a white
//! plane, rendered through a [`CameraModel`] (lens distortion included) with
//! anti-aliasing, for `georef calibrate camera` tests and `georef calibrate
//! simulate-target`.
//!
//! Target frame `t`: origin at the centre of circle (row 0, col 0), X along the
//! columns, Y along the rows, Z = X × Y pointing away from the camera (the camera
//! looks at the side of the plane where Z < 0). A view is the pose
//! [`TargetPose`]: `p_c = R_ct·p_t + t_c`, `R_ct` mapping target-frame vectors into
//! the camera frame (x right, y down, z forward).

use crate::vision::CameraModel;
use nalgebra::{Rotation3, Unit, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::path::Path;

/// The circle grid: `rows × cols` circles of radius `radius_m`, centres
/// `spacing_m` apart.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircleGrid {
    pub rows: usize,
    pub cols: usize,
    pub spacing_m: f64,
    pub radius_m: f64,
}

impl CircleGrid {
    /// Centre of circle (row, col) in the target frame [m].
    pub fn centre_t(&self, row: usize, col: usize) -> Vector3<f64> {
        Vector3::new(
            col as f64 * self.spacing_m,
            row as f64 * self.spacing_m,
            0.0,
        )
    }

    /// All centres, row-major (index = row·cols + col).
    pub fn centres_t(&self) -> Vec<Vector3<f64>> {
        (0..self.rows)
            .flat_map(|r| (0..self.cols).map(move |c| (r, c)))
            .map(|(r, c)| self.centre_t(r, c))
            .collect()
    }

    /// Centre of the grid in the target frame.
    pub fn middle_t(&self) -> Vector3<f64> {
        Vector3::new(
            0.5 * (self.cols as f64 - 1.0) * self.spacing_m,
            0.5 * (self.rows as f64 - 1.0) * self.spacing_m,
            0.0,
        )
    }
}

/// Pose of the target in the camera frame: `p_c = r_ct·p_t + t_c`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetPose {
    /// Rotation target → camera.
    pub r_ct: Rotation3<f64>,
    /// Target origin in the camera frame [m].
    pub t_c: Vector3<f64>,
}

impl TargetPose {
    pub fn to_camera(&self, p_t: &Vector3<f64>) -> Vector3<f64> {
        self.r_ct * p_t + self.t_c
    }

    /// Target-plane point (X, Y) hit by the camera-frame ray `ray_c`, `None` if the
    /// ray does not meet the plane in front of the camera.
    pub fn intersect(&self, ray_c: &Vector3<f64>) -> Option<Vector2<f64>> {
        let n_c = self.r_ct * Vector3::z();
        let denom = n_c.dot(ray_c);
        if denom.abs() < 1e-12 {
            return None;
        }
        let lambda = n_c.dot(&self.t_c) / denom;
        if lambda.is_nan() || lambda <= 0.0 {
            return None;
        }
        let p_t = self.r_ct.inverse() * (ray_c * lambda - self.t_c);
        Some(Vector2::new(p_t.x, p_t.y))
    }
}

/// Rendering options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetRender {
    /// Sub-samples per pixel edge for pixels that straddle a circle boundary (the
    /// others are uniform and need one test).
    pub supersample: usize,
    /// Grey levels of the plane and of the circles.
    pub white: f64,
    pub black: f64,
    /// White Gaussian noise [grey levels], seeded by `seed`.
    pub noise_sigma: f64,
    pub seed: u64,
}

impl Default for TargetRender {
    fn default() -> Self {
        Self {
            supersample: 16,
            white: 220.0,
            black: 30.0,
            noise_sigma: 1.0,
            seed: 1,
        }
    }
}

/// Renders the target seen by `cam` from `pose` as an 8-bit grey image
/// (`cam.width × cam.height`, row-major). Each pixel is the area average over its
/// square (box filter): for pixels whose four corners' target-plane points are
/// all well inside or all well outside the nearest circle the pixel is uniform;
/// the others are sampled `supersample²` times. Deterministic for a given seed.
pub fn render_target(
    cam: &CameraModel,
    grid: &CircleGrid,
    pose: &TargetPose,
    cfg: &TargetRender,
) -> Vec<u8> {
    let (w, h) = (cam.width, cam.height);
    let plane_at = |u: f64, v: f64| pose.intersect(&cam.pixel_ray(Vector2::new(u, v)));
    // Nearest circle centre (clamped to the grid) and the distance to it.
    let nearest = |p: Vector2<f64>| -> f64 {
        let c = (p.x / grid.spacing_m)
            .round()
            .clamp(0.0, grid.cols as f64 - 1.0);
        let r = (p.y / grid.spacing_m)
            .round()
            .clamp(0.0, grid.rows as f64 - 1.0);
        (p - Vector2::new(c, r) * grid.spacing_m).norm()
    };
    let inside = |p: Option<Vector2<f64>>| p.is_some_and(|p| nearest(p) <= grid.radius_m);
    // Target-plane points of the pixel corners, (w + 1) × (h + 1).
    let mut corners = Vec::with_capacity((w + 1) * (h + 1));
    for v in 0..=h {
        for u in 0..=w {
            corners.push(plane_at(u as f64 - 0.5, v as f64 - 0.5));
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let noise = Normal::new(0.0, cfg.noise_sigma.max(0.0)).ok();
    let n = cfg.supersample.max(1);
    let mut out = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let q = [
                corners[v * (w + 1) + u],
                corners[v * (w + 1) + u + 1],
                corners[(v + 1) * (w + 1) + u],
                corners[(v + 1) * (w + 1) + u + 1],
            ];
            let coverage = match q {
                [Some(a), Some(b), Some(c), Some(d)] => {
                    let extent = (a - d).norm().max((b - c).norm());
                    let dist = [a, b, c, d].map(nearest);
                    let (lo, hi) = dist
                        .iter()
                        .fold((f64::MAX, 0.0f64), |(lo, hi), &x| (lo.min(x), hi.max(x)));
                    if hi < grid.radius_m - 0.1 * extent {
                        Some(1.0)
                    } else if lo > grid.radius_m + extent {
                        Some(0.0)
                    } else {
                        None
                    }
                }
                _ => None,
            };
            let coverage = coverage.unwrap_or_else(|| {
                let mut hits = 0usize;
                for a in 0..n {
                    for b in 0..n {
                        let su = u as f64 - 0.5 + (b as f64 + 0.5) / n as f64;
                        let sv = v as f64 - 0.5 + (a as f64 + 0.5) / n as f64;
                        hits += usize::from(inside(plane_at(su, sv)));
                    }
                }
                hits as f64 / (n * n) as f64
            });
            let mut g = cfg.white - (cfg.white - cfg.black) * coverage;
            if let Some(nd) = &noise {
                g += nd.sample(&mut rng);
            }
            out.push(g.round().clamp(0.0, 255.0) as u8);
        }
    }
    out
}

/// Pixel positions of every circle's boundary (`samples` points each), `None` if
/// any of them leaves the image or the lens model: the visibility test of a view.
fn all_boundaries_inside(
    cam: &CameraModel,
    grid: &CircleGrid,
    pose: &TargetPose,
    margin_px: f64,
) -> bool {
    let samples = 16;
    grid.centres_t().iter().all(|c_t| {
        (0..samples).all(|k| {
            let a = k as f64 * std::f64::consts::TAU / samples as f64;
            let p_t = c_t + Vector3::new(a.cos(), a.sin(), 0.0) * grid.radius_m;
            cam.project(&pose.to_camera(&p_t)).is_some_and(|px| {
                px.x > margin_px
                    && px.y > margin_px
                    && px.x < cam.width as f64 - 1.0 - margin_px
                    && px.y < cam.height as f64 - 1.0 - margin_px
            })
        })
    })
}

/// A view: the grid tilted by `tilt_rad` about the in-plane axis at `axis_rad`
/// from the target X axis, turned by `roll_rad` about its normal, its middle on
/// the camera ray through the ideal normalized point `offset`, as close to the
/// camera as keeps every circle inside the image with `margin_px` (`None` if no
/// distance does).
pub fn fitted_view(
    cam: &CameraModel,
    grid: &CircleGrid,
    tilt_rad: f64,
    axis_rad: f64,
    roll_rad: f64,
    offset: Vector2<f64>,
    margin_px: f64,
) -> Option<TargetPose> {
    let axis = Unit::new_normalize(Vector3::new(axis_rad.cos(), axis_rad.sin(), 0.0));
    let r_ct = Rotation3::from_axis_angle(&axis, tilt_rad)
        * Rotation3::from_axis_angle(&Vector3::z_axis(), roll_rad);
    let pose_at = |d: f64| TargetPose {
        r_ct,
        t_c: Vector3::new(offset.x, offset.y, 1.0) * d - r_ct * grid.middle_t(),
    };
    let (mut near, mut far) = (0.0, 1e3 * grid.spacing_m * (grid.rows + grid.cols) as f64);
    if !all_boundaries_inside(cam, grid, &pose_at(far), margin_px) {
        return None;
    }
    for _ in 0..60 {
        let mid = 0.5 * (near + far);
        if all_boundaries_inside(cam, grid, &pose_at(mid), margin_px) {
            far = mid;
        } else {
            near = mid;
        }
    }
    Some(pose_at(far))
}

/// `n` varied views for calibration: tilts 20°–45° about axes turning by the
/// golden angle, in-plane rolls of ±12°, the grid's middle moved around the image
/// centre, each as large as fits in the image with a 4 % margin.
pub fn standard_views(cam: &CameraModel, grid: &CircleGrid, n: usize) -> Vec<TargetPose> {
    let margin = 0.04 * cam.width.min(cam.height) as f64;
    // Ideal half-extent of the image at mid-height / mid-width.
    let ideal_x = cam
        .undistort(cam.pixel_to_normalized(Vector2::new(0.0, cam.cy)))
        .x
        .abs();
    let ideal_y = cam
        .undistort(cam.pixel_to_normalized(Vector2::new(cam.cx, 0.0)))
        .y
        .abs();
    (0..n)
        .filter_map(|k| {
            let kf = k as f64;
            let tilt = (20.0 + 25.0 * (k % 6) as f64 / 5.0).to_radians();
            let axis = (137.5 * kf).to_radians();
            let roll = if k % 2 == 0 { 12.0f64 } else { -12.0 }.to_radians();
            let phase = 2.4 * kf + 0.5;
            let offset = Vector2::new(0.12 * ideal_x * phase.cos(), 0.12 * ideal_y * phase.sin());
            fitted_view(cam, grid, tilt, axis, roll, offset, margin)
        })
        .collect()
}

/// Writes an 8-bit grey PNG.
pub fn write_gray_png(path: &Path, width: usize, height: usize, data: &[u8]) -> anyhow::Result<()> {
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut enc = png::Encoder::new(file, width as u32, height as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(data)?;
    Ok(())
}

/// Reads a PNG as 8-bit grey (RGB(A) averaged, 16-bit reduced): (width, height, data).
pub fn read_gray_png(path: &Path) -> anyhow::Result<(usize, usize, Vec<u8>)> {
    let mut dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path)?));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info()?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf)?;
    let (w, h) = (info.width as usize, info.height as usize);
    let ch = info.color_type.samples();
    let gray = buf[..w * h * ch]
        .chunks_exact(ch)
        .map(|px| match ch {
            1 | 2 => px[0],
            _ => ((u16::from(px[0]) + u16::from(px[1]) + u16::from(px[2])) / 3) as u8,
        })
        .collect();
    Ok((w, h, gray))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> CircleGrid {
        CircleGrid {
            rows: 7,
            cols: 9,
            spacing_m: 0.03,
            radius_m: 0.009,
        }
    }

    #[test]
    fn a_fronto_parallel_pinhole_view_has_the_exact_circle_area_and_centre() {
        let cam = CameraModel::pinhole(320, 240, 400.0);
        let g = CircleGrid {
            rows: 1,
            cols: 1,
            spacing_m: 0.1,
            radius_m: 0.02,
        };
        // Circle centred on pixel (150.3, 110.7), 1 m away: radius 8 px.
        let t_c = Vector3::new((150.3 - cam.cx) / 400.0, (110.7 - cam.cy) / 400.0, 1.0);
        let pose = TargetPose {
            r_ct: Rotation3::identity(),
            t_c,
        };
        let cfg = TargetRender {
            noise_sigma: 0.0,
            ..TargetRender::default()
        };
        let img = render_target(&cam, &g, &pose, &cfg);
        let (mut m0, mut mu, mut mv) = (0.0, 0.0, 0.0);
        for (i, &p) in img.iter().enumerate() {
            let wgt = (cfg.white - f64::from(p)) / (cfg.white - cfg.black);
            let (u, v) = ((i % 320) as f64, (i / 320) as f64);
            m0 += wgt;
            mu += wgt * u;
            mv += wgt * v;
        }
        let area = std::f64::consts::PI * 64.0;
        assert!((m0 - area).abs() < 0.01 * area, "{m0} vs {area}");
        assert!((mu / m0 - 150.3).abs() < 0.01 && (mv / m0 - 110.7).abs() < 0.01);
        // Deterministic, and the noise seed matters.
        let noisy = TargetRender::default();
        assert_eq!(
            render_target(&cam, &g, &pose, &noisy),
            render_target(&cam, &g, &pose, &noisy)
        );
        let other = TargetRender { seed: 2, ..noisy };
        assert_ne!(
            render_target(&cam, &g, &pose, &noisy),
            render_target(&cam, &g, &pose, &other)
        );
    }

    #[test]
    fn standard_views_fit_in_the_dvc_image_and_are_tilted_as_asked() {
        let cam = CameraModel::dvc1310c();
        let views = standard_views(&cam, &grid(), 15);
        assert_eq!(views.len(), 15);
        for v in &views {
            let tilt = (v.r_ct * Vector3::z()).z.acos().to_degrees();
            assert!((19.99..45.01).contains(&tilt), "{tilt}");
            assert!(all_boundaries_inside(&cam, &grid(), v, 10.0));
        }
    }

    #[test]
    fn png_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.png");
        let data: Vec<u8> = (0..60).map(|i| (i * 4) as u8).collect();
        write_gray_png(&p, 10, 6, &data).unwrap();
        assert_eq!(read_gray_png(&p).unwrap(), (10, 6, data));
    }
}
