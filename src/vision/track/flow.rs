//! Flow-direction consistency with forward vehicle motion (the seed's
//! "correspondence motion field", Randeniya 2007 §4): once the rotation between
//! the two frames is taken out, a camera that translates sees every static point
//! move along the line from the focus of expansion (FOE, the image of the
//! translation direction) through the point, and — driving forward — away from
//! it. The FOE is estimated robustly (RANSAC over pairs of flow lines, then least
//! squares on the inliers); a track whose flow is off its radial line by more than
//! the tolerance, or points back towards the FOE, is rejected.
//!
//! Coordinates are pixels of an ideal pinhole image (undistort first: radial lens
//! distortion bends the radial lines).

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Pinhole intrinsics [pixels].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Pinhole {
    /// Ray (z = 1) in the camera frame (x right, y down, z forward) of a pixel.
    pub fn ray(&self, px: &Vector2<f64>) -> Vector3<f64> {
        Vector3::new((px.x - self.cx) / self.fx, (px.y - self.cy) / self.fy, 1.0)
    }

    /// Pixel of a camera-frame direction (z > 0).
    pub fn project(&self, v: &Vector3<f64>) -> Vector2<f64> {
        Vector2::new(self.fx * v.x / v.z + self.cx, self.fy * v.y / v.z + self.cy)
    }
}

/// Tolerances of the check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlowCheck {
    /// Flow shorter than this [px] is not judged (its direction is noise).
    pub min_flow_px: f64,
    /// Allowed distance of the flow's end from the radial line [px] …
    pub tolerance_px: f64,
    /// … plus this angle [rad] times the flow length.
    pub tolerance_rad: f64,
    /// RANSAC hypotheses (pairs of flow lines).
    pub iterations: usize,
}

impl Default for FlowCheck {
    fn default() -> Self {
        Self {
            min_flow_px: 1.0,
            tolerance_px: 1.0,
            tolerance_rad: 8f64.to_radians(),
            iterations: 200,
        }
    }
}

/// Result of [`FlowCheck::check`].
#[derive(Debug, Clone, PartialEq)]
pub struct FlowField {
    /// The focus of expansion in frame a [px], when enough flow was long enough.
    pub foe: Option<Vector2<f64>>,
    /// Per correspondence: consistent with forward motion (or too short to judge).
    pub consistent: Vec<bool>,
}

impl FlowCheck {
    /// Judges the correspondences `px_a[i]` → `px_b[i]`. With `r_cb_ca` (the
    /// rotation from camera frame a to camera frame b, v_cb = R_cb_ca·v_ca, e.g.
    /// predicted from the gyros) the b points are derotated into frame a's
    /// orientation first: x_b' = π(R_cb_caᵀ·K⁻¹·x_b).
    pub fn check(
        &self,
        px_a: &[Vector2<f64>],
        px_b: &[Vector2<f64>],
        camera: &Pinhole,
        r_cb_ca: Option<&Matrix3<f64>>,
    ) -> FlowField {
        let n = px_a.len().min(px_b.len());
        let flow: Vec<Vector2<f64>> = (0..n)
            .map(|i| {
                let b = match r_cb_ca {
                    Some(r) => {
                        let v = r.transpose() * camera.ray(&px_b[i]);
                        if v.z > 1e-9 {
                            camera.project(&v)
                        } else {
                            px_b[i]
                        }
                    }
                    None => px_b[i],
                };
                b - px_a[i]
            })
            .collect();
        let long: Vec<usize> = (0..n)
            .filter(|&i| flow[i].norm() >= self.min_flow_px)
            .collect();
        let mut consistent = vec![true; n];
        if long.len() < 3 {
            return FlowField {
                foe: None,
                consistent,
            };
        }
        let ok = |e: &Vector2<f64>, i: usize| -> bool {
            let f = flow[i];
            let rad = px_a[i] - e;
            let rn = rad.norm();
            if rn < 1e-9 {
                return false;
            }
            let u = rad / rn;
            let perp = (u.x * f.y - u.y * f.x).abs();
            perp <= self.tolerance_px + self.tolerance_rad.sin() * f.norm()
                && u.dot(&f) > -self.tolerance_px
        };
        let count = |e: &Vector2<f64>| long.iter().filter(|&&i| ok(e, i)).count();
        // Line i: n_i·x = n_i·x_a,i with n_i ⊥ flow_i.
        let normal = |i: usize| {
            let f = flow[i] / flow[i].norm();
            Vector2::new(-f.y, f.x)
        };
        let mut rng = ChaCha8Rng::seed_from_u64(0x5eed);
        let mut best: Option<(usize, Vector2<f64>)> = None;
        for _ in 0..self.iterations {
            let i = long[rng.random_range(0..long.len())];
            let j = long[rng.random_range(0..long.len())];
            if i == j {
                continue;
            }
            let (ni, nj) = (normal(i), normal(j));
            let m = Matrix2::new(ni.x, ni.y, nj.x, nj.y);
            let Some(minv) = m.try_inverse() else {
                continue;
            };
            let e = minv * Vector2::new(ni.dot(&px_a[i]), nj.dot(&px_a[j]));
            if !e.iter().all(|v| v.is_finite()) {
                continue;
            }
            let c = count(&e);
            if best.is_none_or(|(bc, _)| c > bc) {
                best = Some((c, e));
            }
        }
        let Some((_, mut e)) = best else {
            return FlowField {
                foe: None,
                consistent,
            };
        };
        // Least squares on the inliers, twice (the inlier set can grow).
        for _ in 0..2 {
            let (mut a, mut b) = (Matrix2::zeros(), Vector2::zeros());
            for &i in long.iter().filter(|&&i| ok(&e, i)) {
                let ni = normal(i);
                a += ni * ni.transpose();
                b += ni * ni.dot(&px_a[i]);
            }
            match a.try_inverse() {
                Some(ai) if a.determinant().abs() > 1e-9 => e = ai * b,
                _ => break,
            }
        }
        for &i in &long {
            consistent[i] = ok(&e, i);
        }
        FlowField {
            foe: Some(e),
            consistent,
        }
    }
}
