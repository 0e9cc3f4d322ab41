//! Pinhole camera with the Heikkilä (2000) radial + tangential distortion model, as
//! calibrated for the DVC-1310C forward camera in Randeniya (2007), Table 7.
//!
//! Frames: the camera frame `c` has x right, y down, z along the optical axis
//! (forward). *Normalized* coordinates are (x/z, y/z) of a point in `c`; *ideal*
//! (undistorted) normalized coordinates are the pinhole projection, *distorted* ones
//! are where the lens actually images the point. Pixel coordinates (u, v) have
//! their origin at the centre of the top-left pixel, u to the right, v down.
//!
//! Distortion direction: Table 7 comes from Heikkilä's *inverse* model (the thesis,
//! Eqs. 4-6 to 4-8): the corrected (ideal) point is the distorted one plus a
//! correction evaluated at the **distorted** point, `x_u = x_d + D(x_d)`. So
//! [`CameraModel::undistort`] is the closed form and [`CameraModel::distort`] the
//! iterative (Newton) inverse. The renderer casts one ray per distorted pixel and
//! therefore only ever needs the closed form.

use nalgebra::{Matrix2, Vector2, Vector3};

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
        }
    }

    /// The Table 7 correction D(x_d): ideal = distorted + D(distorted) (Eqs. 4-6, 4-7).
    fn correction(&self, d: Vector2<f64>) -> Vector2<f64> {
        let (x, y) = (d.x, d.y);
        let r2 = x * x + y * y;
        let radial = self.k1 * r2 + self.k2 * r2 * r2;
        Vector2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Jacobian of `undistort` at the distorted point `d`.
    fn undistort_jacobian(&self, d: Vector2<f64>) -> Matrix2<f64> {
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

    /// Distorted → ideal normalized coordinates (closed form, Table 7 model).
    pub fn undistort(&self, d: Vector2<f64>) -> Vector2<f64> {
        d + self.correction(d)
    }

    /// Ideal → distorted normalized coordinates: Newton's method on
    /// `undistort(d) = ideal`, started at the ideal point and damped so a step never
    /// increases the residual. `None` if it does not converge to 1e-12 (the point
    /// lies outside the region where the lens model is invertible).
    pub fn distort(&self, ideal: Vector2<f64>) -> Option<Vector2<f64>> {
        let mut d = ideal;
        let mut res = self.undistort(d) - ideal;
        for _ in 0..50 {
            if res.norm() < 1e-12 {
                return Some(d);
            }
            let step = self.undistort_jacobian(d).try_inverse()? * res;
            let mut lambda = 1.0;
            loop {
                let cand = d - step * lambda;
                let r = self.undistort(cand) - ideal;
                if r.norm() < res.norm() {
                    d = cand;
                    res = r;
                    break;
                }
                lambda *= 0.5;
                if lambda < 1e-6 {
                    return None;
                }
            }
        }
        (res.norm() < 1e-9).then_some(d)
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
        let j = c.undistort_jacobian(d);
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
    }
}
