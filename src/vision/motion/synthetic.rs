//! Synthetic two-view scenes for tests and benchmarks: scene points, a relative
//! pose, projection with Gaussian image noise and a fraction of outliers.

use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Focal length [px] used to express image noise "in pixels" (KITTI-like).
pub const FOCAL_PX: f64 = 700.0;

/// A generated correspondence set with its ground truth.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Normalised image points in camera 0.
    pub x0: Vec<Vector2<f64>>,
    /// Normalised image points in camera 1.
    pub x1: Vec<Vector2<f64>>,
    /// True rotation of camera-1 coordinates into camera-0 coordinates.
    pub r_c0_c1: Matrix3<f64>,
    /// True position of camera 1's centre in camera 0 [m] (not normalised).
    pub c1_c0: Vector3<f64>,
    /// Which correspondences were replaced by outliers.
    pub is_outlier: Vec<bool>,
}

/// Projects camera-0 scene points into both cameras (`p_c1 = R_c0_c1ᵀ (p_c0 −
/// c1_c0)`), keeps those in front of both and inside the half field of view
/// `tan_half_fov` (normalised units), adds N(0, σ²) noise per coordinate
/// (`sigma` in normalised units) and replaces a fraction `outliers` of `x1` by
/// uniform points in the field of view.
pub fn project_scene<R: Rng>(
    rng: &mut R,
    points_c0: &[Vector3<f64>],
    r_c0_c1: &Matrix3<f64>,
    c1_c0: &Vector3<f64>,
    sigma: f64,
    outliers: f64,
    tan_half_fov: Vector2<f64>,
) -> Scene {
    let noise = Normal::new(0.0, sigma.max(0.0)).ok();
    let nz = |rng: &mut R| noise.as_ref().map_or(0.0, |d| d.sample(rng));
    let mut s = Scene {
        x0: vec![],
        x1: vec![],
        r_c0_c1: *r_c0_c1,
        c1_c0: *c1_c0,
        is_outlier: vec![],
    };
    for p0 in points_c0 {
        let p1 = r_c0_c1.transpose() * (p0 - c1_c0);
        if p0.z < 0.1 || p1.z < 0.1 {
            continue;
        }
        let a = Vector2::new(p0.x / p0.z, p0.y / p0.z);
        let b = Vector2::new(p1.x / p1.z, p1.y / p1.z);
        let inside = |q: &Vector2<f64>| q.x.abs() <= tan_half_fov.x && q.y.abs() <= tan_half_fov.y;
        if !inside(&a) || !inside(&b) {
            continue;
        }
        let a = a + Vector2::new(nz(rng), nz(rng));
        let mut b = b + Vector2::new(nz(rng), nz(rng));
        let out = rng.random::<f64>() < outliers;
        if out {
            b = Vector2::new(
                rng.random_range(-tan_half_fov.x..tan_half_fov.x),
                rng.random_range(-tan_half_fov.y..tan_half_fov.y),
            );
        }
        s.x0.push(a);
        s.x1.push(b);
        s.is_outlier.push(out);
    }
    s
}

/// `n` points spread in a frustum: depth uniform in `[z_min, z_max]`, lateral
/// position uniform within the half field of view at that depth.
pub fn frustum_points<R: Rng>(
    rng: &mut R,
    n: usize,
    z_min: f64,
    z_max: f64,
    tan_half_fov: Vector2<f64>,
) -> Vec<Vector3<f64>> {
    (0..n)
        .map(|_| {
            let z = rng.random_range(z_min..z_max);
            Vector3::new(
                rng.random_range(-1.0..1.0) * tan_half_fov.x * z,
                rng.random_range(-1.0..1.0) * tan_half_fov.y * z,
                z,
            )
        })
        .collect()
}

/// A road-like scene in camera-0 coordinates (x right, y down, z forward) for a
/// camera `height` metres above a flat ground: a fraction `vertical` of the points
/// on two vertical façades / rows of posts at `x = ±lateral`, the rest on the
/// ground (`y = height`), all 4–60 m ahead.
pub fn road_points<R: Rng>(
    rng: &mut R,
    n: usize,
    height: f64,
    lateral: f64,
    vertical: f64,
) -> Vec<Vector3<f64>> {
    (0..n)
        .map(|_| {
            let z = rng.random_range(4.0..60.0);
            if rng.random::<f64>() < vertical {
                let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
                Vector3::new(side * lateral, height - rng.random_range(0.0..6.0), z)
            } else {
                Vector3::new(rng.random_range(-12.0..12.0), height, z)
            }
        })
        .collect()
}

/// A random rotation with angle uniform in `[0, max_angle]` about a random axis.
pub fn random_rotation<R: Rng>(rng: &mut R, max_angle: f64) -> Matrix3<f64> {
    *rotation_between(rng, 0.0, max_angle).matrix()
}

/// A rotation with angle uniform in `[min_angle, max_angle]` about a random axis.
pub fn rotation_between<R: Rng>(rng: &mut R, min_angle: f64, max_angle: f64) -> Rotation3<f64> {
    let axis = Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    );
    let axis = if axis.norm() > 1e-6 {
        axis.normalize()
    } else {
        Vector3::z()
    };
    Rotation3::from_scaled_axis(axis * rng.random_range(min_angle..=max_angle))
}
