//! Image undistortion for the line detector: straight 3-D lines are straight only in
//! an ideal (pinhole) image, and the DVC-1310C lens bends them visibly, so the grey
//! image is remapped before detection.
//!
//! The output image has the detector's pixel grid (possibly 2×2-binned: detector
//! pixel p ↔ sensor pixel `scale·p + offset`) and the camera's own intrinsics
//! (fx, fy, cx, cy) with no distortion: output pixel p shows the ideal normalised
//! point x_n = (scale·p + offset − c)/f. Its source is the distorted point
//! `distort(x_n)` → sensor pixel → detector pixel, read bilinearly with 8-bit
//! fixed-point weights (1/256 px, far below the detector's noise).

use crate::vision::CameraModel;
use nalgebra::Vector2;

/// Marks an output pixel whose source is not fully inside the input image.
const INVALID: u32 = u32::MAX;

/// Precomputed remap of a detector image to the ideal pinhole image of the same
/// intrinsics; see the module comment.
#[derive(Debug, Clone)]
pub struct UndistortMap {
    width: usize,
    height: usize,
    scale: f64,
    offset: f64,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    /// Per output pixel: index of the source's top-left pixel, or [`INVALID`];
    /// empty when the camera has no distortion (no remap at all).
    src: Vec<u32>,
    /// Bilinear fractions (x, y) of the source position, in 1/256 px.
    frac: Vec<[u8; 2]>,
    /// 1 where the output pixel holds image data, 0 elsewhere.
    mask: Vec<u8>,
}

impl UndistortMap {
    /// The map for a `w`×`h` detector image of `camera` whose pixel p is sensor pixel
    /// `scale·p + offset` (2, ½ for the vo path's 2×2-binned Bayer grey).
    pub fn new(camera: &CameraModel, scale: f64, offset: f64, w: usize, h: usize) -> Self {
        let mut m = Self {
            width: w,
            height: h,
            scale,
            offset,
            fx: camera.fx,
            fy: camera.fy,
            cx: camera.cx,
            cy: camera.cy,
            src: Vec::new(),
            frac: Vec::new(),
            mask: Vec::new(),
        };
        let c = camera;
        if c.k1 == 0.0 && c.k2 == 0.0 && c.p1 == 0.0 && c.p2 == 0.0 {
            return m;
        }
        m.src = vec![INVALID; w * h];
        m.frac = vec![[0, 0]; w * h];
        m.mask = vec![0; w * h];
        for v in 0..h {
            // Newton from the previous pixel's answer, not from the ideal point: it
            // converges in fewer steps (the map is built per run, over every pixel).
            let mut guess: Option<Vector2<f64>> = None;
            for u in 0..w {
                let i = v * w + u;
                let xn = m.to_normalized(&Vector2::new(u as f64, v as f64));
                let xd = match guess {
                    Some(g) => camera.distort_near(xn, g),
                    None => camera.distort(xn),
                };
                guess = xd;
                let Some(xd) = xd else {
                    continue;
                };
                let s = (camera.normalized_to_pixel(xd) - Vector2::repeat(offset)) / scale;
                if !(s.x >= 0.0 && s.y >= 0.0) {
                    continue;
                }
                let (x0, y0) = (s.x.floor(), s.y.floor());
                let (xi, yi) = (x0 as usize, y0 as usize);
                if xi + 1 >= w || yi + 1 >= h {
                    continue;
                }
                // Fractions rounded to 1/256; a fraction rounding to 256 moves on.
                let (mut fx, mut fy) = (((s.x - x0) * 256.0).round(), ((s.y - y0) * 256.0).round());
                let (mut xi, mut yi) = (xi, yi);
                if fx >= 256.0 {
                    fx = 0.0;
                    xi += 1;
                }
                if fy >= 256.0 {
                    fy = 0.0;
                    yi += 1;
                }
                if xi + 1 >= w || yi + 1 >= h {
                    continue;
                }
                m.src[i] = (yi * w + xi) as u32;
                m.frac[i] = [fx as u8, fy as u8];
                m.mask[i] = 1;
            }
        }
        m
    }

    /// True when the camera has no distortion: [`UndistortMap::image`] hands the
    /// input back untouched and [`UndistortMap::mask`] is `None`.
    pub fn is_identity(&self) -> bool {
        self.src.is_empty()
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// The validity mask of the remapped image (1 = image data, 0 = outside the
    /// input), `None` for the identity.
    pub fn mask(&self) -> Option<&[u8]> {
        (!self.is_identity()).then_some(&self.mask[..])
    }

    /// Remaps `src` (the detector image, `width`×`height`) into `out` (resized;
    /// invalid pixels 0). Allocation-free once `out` has the size. For the identity
    /// `out` becomes a copy: prefer [`UndistortMap::image`].
    pub fn remap(&self, src: &[u8], out: &mut Vec<u8>) {
        let (w, h) = (self.width, self.height);
        out.clear();
        if src.len() < w * h {
            out.resize(w * h, 0);
            return;
        }
        if self.is_identity() {
            out.extend_from_slice(&src[..w * h]);
            return;
        }
        out.resize(w * h, 0);
        for ((o, &s), &[fx, fy]) in out.iter_mut().zip(&self.src).zip(&self.frac) {
            if s == INVALID {
                *o = 0;
                continue;
            }
            let s = s as usize;
            let (fx, fy) = (fx as u32, fy as u32);
            let (a, b) = (src[s] as u32, src[s + 1] as u32);
            let (c, d) = (src[s + w] as u32, src[s + w + 1] as u32);
            let top = a * (256 - fx) + b * fx;
            let bot = c * (256 - fx) + d * fx;
            *o = ((top * (256 - fy) + bot * fy + 32768) >> 16) as u8;
        }
    }

    /// The ideal image: `src` itself for the identity, else remapped into `buf`.
    pub fn image<'a>(&self, src: &'a [u8], buf: &'a mut Vec<u8>) -> &'a [u8] {
        if self.is_identity() {
            src
        } else {
            self.remap(src, buf);
            buf
        }
    }

    /// Detector pixel of the ideal (remapped) image → ideal normalised coordinates.
    pub fn to_normalized(&self, p: &Vector2<f64>) -> Vector2<f64> {
        let s = p * self.scale + Vector2::repeat(self.offset);
        Vector2::new((s.x - self.cx) / self.fx, (s.y - self.cy) / self.fy)
    }

    /// Ideal normalised coordinates → detector pixel of the ideal image.
    pub fn from_normalized(&self, x: &Vector2<f64>) -> Vector2<f64> {
        let s = Vector2::new(self.cx + self.fx * x.x, self.cy + self.fy * x.y);
        (s - Vector2::repeat(self.offset)) / self.scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::LensModel;
    use crate::vision::lines::detect::tests::render;
    use crate::vision::lines::detect::{LineDetector, LineDetectorConfig};

    #[test]
    fn an_undistorted_camera_needs_no_remap() {
        let cam = CameraModel::pinhole(320, 240, 300.0);
        let m = UndistortMap::new(&cam, 1.0, 0.0, 320, 240);
        assert!(m.is_identity() && m.mask().is_none());
        let img = vec![7u8; 320 * 240];
        let mut buf = Vec::new();
        assert!(std::ptr::eq(m.image(&img, &mut buf).as_ptr(), img.as_ptr()));
        let p = Vector2::new(200.0, 50.0);
        let x = m.to_normalized(&p);
        assert!((x - cam.pixel_to_normalized(p)).norm() < 1e-15);
        assert!((m.from_normalized(&x) - p).norm() < 1e-12);
    }

    /// A straight ideal line imaged through the DVC-1310C lens (2×2-binned, as the vo
    /// path) is curved in the raw image; after the remap it is one straight segment
    /// on the ideal line.
    #[test]
    fn a_curved_dvc_line_becomes_one_straight_segment() {
        let cam = CameraModel::dvc1310c();
        let (w, h) = (cam.width / 2, cam.height / 2);
        let (scale, offset) = (2.0, 0.5);
        // The ideal line: through ideal normalised points p0, p1 (a lane edge rising
        // across the image), bright to its right.
        let (p0, p1) = (Vector2::new(-0.17, 0.10), Vector2::new(0.16, -0.06));
        let d = (p1 - p0).normalize();
        let nrm = Vector2::new(-d.y, d.x);
        // Signed distance in (approximately) detector pixels of the ideal image.
        let px_per_norm = cam.fy / scale;
        let raw = render(w, h, 1.0, 3, 190.0, 50.0, |p| {
            let s = p * scale + Vector2::repeat(offset);
            let x = cam.undistort(cam.pixel_to_normalized(s));
            nrm.dot(&(x - p0)) * px_per_norm
        });
        let mut det = LineDetector::new(LineDetectorConfig::default()).unwrap();
        // In the raw image the edge is curved: it breaks into much shorter pieces.
        let raw_longest = det
            .detect(&raw, w, h, None)
            .first()
            .map_or(0.0, |s| s.length());
        let map = UndistortMap::new(&cam, scale, offset, w, h);
        let mut buf = Vec::new();
        let ideal = map.image(&raw, &mut buf).to_vec();
        let segs = det.detect(&ideal, w, h, map.mask()).to_vec();
        let s = segs.first().copied().unwrap();
        // Straight: both endpoints on the ideal line, in ideal-image pixels.
        for e in [s.a, s.b] {
            let dn = nrm.dot(&(map.to_normalized(&e) - p0)) * px_per_norm;
            assert!(dn.abs() < 0.1, "endpoint {e} off the ideal line by {dn} px");
        }
        let d_img = s.direction();
        assert!(Vector2::new(-d_img.y, d_img.x).dot(&nrm) > 0.99, "polarity");
        // One segment covers the visible line (only the ends may break off).
        let covered: f64 = segs
            .iter()
            .filter(|t| {
                [t.a, t.b]
                    .iter()
                    .all(|e| (nrm.dot(&(map.to_normalized(e) - p0)) * px_per_norm).abs() < 1.0)
            })
            .map(|t| t.length())
            .sum();
        eprintln!(
            "raw longest {raw_longest:.1} px; ideal {} segments, longest {:.1} px of {covered:.1} on the line, σ {:.3} px",
            segs.len(),
            s.length(),
            s.sigma_px
        );
        assert!(s.length() > 0.9 * covered, "{} of {covered}", s.length());
        assert!(s.length() > 300.0, "length {}", s.length());
        assert!(
            raw_longest < 0.5 * s.length(),
            "raw {raw_longest} vs ideal {}",
            s.length()
        );
    }

    /// A pincushion lens leaves the ideal image's corners and edges without data: the
    /// remapped border is a strong curved edge, which the mask keeps out.
    #[test]
    fn the_border_of_a_remapped_image_makes_no_segment() {
        let mut cam = CameraModel::pinhole(320, 240, 200.0);
        cam.k1 = 0.4;
        cam.lens = LensModel::Forward;
        let (w, h) = (320, 240);
        let map = UndistortMap::new(&cam, 1.0, 0.0, w, h);
        let invalid = map.mask().unwrap().iter().filter(|&&v| v == 0).count();
        assert!(invalid > w * h / 10, "{invalid} invalid pixels");
        let raw = render(w, h, 1.5, 5, 160.0, 160.0, |_| 1.0);
        let mut buf = Vec::new();
        let ideal = map.image(&raw, &mut buf).to_vec();
        let mut det = LineDetector::new(LineDetectorConfig::default()).unwrap();
        assert!(!det.detect(&ideal, w, h, None).is_empty());
        assert!(det.detect(&ideal, w, h, map.mask()).is_empty());
    }

    #[test]
    fn remap_matches_bilinear_sampling_at_the_distorted_point() {
        let cam = CameraModel::dvc1310c();
        let (w, h) = (cam.width / 2, cam.height / 2);
        let map = UndistortMap::new(&cam, 2.0, 0.5, w, h);
        // A smooth ramp: bilinear reproduces it exactly up to fixed point.
        let raw: Vec<u8> = (0..w * h)
            .map(|i| ((i % w) as f64 * 0.3 + (i / w) as f64 * 0.1) as u8)
            .collect();
        let mut out = Vec::new();
        map.remap(&raw, &mut out);
        for &(u, v) in &[(10usize, 10usize), (325, 257), (600, 480), (100, 400)] {
            let xn = map.to_normalized(&Vector2::new(u as f64, v as f64));
            let s =
                (cam.normalized_to_pixel(cam.distort(xn).unwrap()) - Vector2::repeat(0.5)) / 2.0;
            let want = s.x * 0.3 + s.y * 0.1;
            assert!(
                (out[v * w + u] as f64 - want).abs() <= 1.6,
                "({u}, {v}): {} vs {want}",
                out[v * w + u]
            );
        }
    }
}
