//! Synthetic three-view road scenes for the line-motion tests and benchmarks:
//! 3-D segments of a road (lane edges, stop lines, poles, building and sign
//! edges), a three-view motion, and their noisy images with endpoints that break
//! differently in every view; points from `vision::motion::synthetic`.

use super::{LineObs, LineTriple, ThreeViewPose};
use nalgebra::{Vector2, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Camera height above the flat ground [m] (camera y points down: ground at y = +h).
pub const CAMERA_HEIGHT: f64 = 1.6;

/// A 3-D segment in camera-0 coordinates [m].
pub type Segment3 = (Vector3<f64>, Vector3<f64>);

/// `n` road-like segments in camera-0 coordinates (x right, y down, z forward).
pub fn road_lines<R: Rng>(rng: &mut R, n: usize) -> Vec<Segment3> {
    let h = CAMERA_HEIGHT;
    let side = |rng: &mut R| if rng.random::<bool>() { 1.0 } else { -1.0 };
    (0..n)
        .map(|_| {
            let u: f64 = rng.random();
            if u < 0.25 {
                // Lane-marking edges (dashes), parallel to the road.
                let x = [-1.875, -1.725, 1.725, 1.875, 5.4][rng.random_range(0..5)];
                let z = rng.random_range(4.0..40.0);
                (
                    Vector3::new(x, h, z),
                    Vector3::new(x, h, z + rng.random_range(3.0..9.0)),
                )
            } else if u < 0.35 {
                // Stop line / crossing bar edges.
                let z = rng.random_range(8.0..30.0);
                let x = rng.random_range(-4.0..0.0);
                (
                    Vector3::new(x, h, z),
                    Vector3::new(x + rng.random_range(2.0..5.0), h, z),
                )
            } else if u < 0.55 {
                // Poles.
                let (x, z) = (
                    side(rng) * rng.random_range(3.0..8.0),
                    rng.random_range(6.0..50.0),
                );
                (
                    Vector3::new(x, h, z),
                    Vector3::new(x, h - rng.random_range(3.0..7.0), z),
                )
            } else if u < 0.85 {
                // Building edges: vertical corners and horizontal edges along the road.
                let x = side(rng) * rng.random_range(8.0..14.0);
                let z = rng.random_range(10.0..60.0);
                if rng.random::<bool>() {
                    (
                        Vector3::new(x, h, z),
                        Vector3::new(x, h - rng.random_range(3.0..10.0), z),
                    )
                } else {
                    let y = -rng.random_range(0.0..8.0);
                    (
                        Vector3::new(x, y, z),
                        Vector3::new(x, y, z + rng.random_range(5.0..20.0)),
                    )
                }
            } else {
                // Sign edges, facing the road (plane z = const).
                let (x, y, z) = (
                    side(rng) * rng.random_range(2.0..5.0),
                    -rng.random_range(1.0..3.0),
                    rng.random_range(10.0..40.0),
                );
                if rng.random::<bool>() {
                    (Vector3::new(x - 0.6, y, z), Vector3::new(x + 0.6, y, z))
                } else {
                    (Vector3::new(x, y - 0.5, z), Vector3::new(x, y + 0.5, z))
                }
            }
        })
        .collect()
}

pub use crate::vision::motion::synthetic::rotation_between;

/// A forward-driving three-view motion in metres: steps of `[step_min, step_max]`
/// (mostly along each camera's z, a few per cent sideways and vertical) and
/// rotations of `[min_angle, max_angle]` [rad] between consecutive views.
pub fn driving_motion<R: Rng>(
    rng: &mut R,
    step_min: f64,
    step_max: f64,
    min_angle: f64,
    max_angle: f64,
) -> ThreeViewPose {
    let dir = |rng: &mut R| {
        Vector3::new(
            rng.random_range(-0.05..0.05),
            rng.random_range(-0.02..0.02),
            1.0,
        )
        .normalize()
            * rng.random_range(step_min..=step_max)
    };
    let r1 = rotation_between(rng, min_angle, max_angle);
    let r12 = rotation_between(rng, min_angle, max_angle);
    let c1 = dir(rng);
    let c2 = c1 + r1 * dir(rng);
    ThreeViewPose {
        r_c0_c1: r1,
        r_c0_c2: r1 * r12,
        c1_c0: c1,
        c2_c0: c2,
    }
}

/// The pose scaled so that `|c1_c0| = 1` (the monocular convention); unchanged
/// when camera 1 did not move.
pub fn unit_scale(pose: &ThreeViewPose) -> ThreeViewPose {
    let n = pose.c1_c0.norm();
    if n > 0.0 {
        ThreeViewPose {
            c1_c0: pose.c1_c0 / n,
            c2_c0: pose.c2_c0 / n,
            ..*pose
        }
    } else {
        *pose
    }
}

fn to_view(pose: &ThreeViewPose, i: usize, p: &Vector3<f64>) -> Vector3<f64> {
    let (r, c) = pose.view(i);
    r.inverse() * (p - c)
}

/// Generated line triples with their ground truth.
#[derive(Debug, Clone)]
pub struct LineScene {
    pub triples: Vec<LineTriple>,
    /// Which triples had one view replaced by an unrelated segment.
    pub is_outlier: Vec<bool>,
}

/// Images of `lines` in the three views of `pose` (metres): each view sees its own
/// random sub-segment (endpoints slid along the line: segments break differently),
/// perpendicular endpoint noise of 1σ `sigma` [normalised units]; segments outside
/// the field of view `tan_half_fov`, closer than 1 m or shorter than `min_len`
/// [normalised] in any view are dropped; a fraction `outliers` of the triples get
/// one view replaced by a random segment.
pub fn observe_lines<R: Rng>(
    rng: &mut R,
    pose: &ThreeViewPose,
    lines: &[Segment3],
    sigma: f64,
    outliers: f64,
    tan_half_fov: Vector2<f64>,
    min_len: f64,
) -> LineScene {
    let noise = Normal::new(0.0, sigma.max(0.0)).ok();
    let nz = |rng: &mut R| noise.as_ref().map_or(0.0, |d| d.sample(rng));
    let inside = |q: &Vector2<f64>| q.x.abs() <= tan_half_fov.x && q.y.abs() <= tan_half_fov.y;
    let mut s = LineScene {
        triples: vec![],
        is_outlier: vec![],
    };
    'lines: for (p, q) in lines {
        let mut obs = [LineObs {
            a: Vector2::zeros(),
            b: Vector2::zeros(),
        }; 3];
        for (i, o) in obs.iter_mut().enumerate() {
            let fa = rng.random_range(0.0..0.25);
            let fb = rng.random_range(0.75..1.0);
            let pa = to_view(pose, i, &(p + (q - p) * fa));
            let pb = to_view(pose, i, &(p + (q - p) * fb));
            if pa.z < 1.0 || pb.z < 1.0 {
                continue 'lines;
            }
            let (a, b) = (pa.xy() / pa.z, pb.xy() / pb.z);
            if !inside(&a) || !inside(&b) || (b - a).norm() < min_len {
                continue 'lines;
            }
            let d = (b - a).normalize();
            let n = Vector2::new(-d.y, d.x);
            *o = LineObs {
                a: a + n * nz(rng),
                b: b + n * nz(rng),
            };
        }
        let out = rng.random::<f64>() < outliers;
        if out {
            let v = rng.random_range(0..3);
            let m = Vector2::new(
                rng.random_range(-tan_half_fov.x..tan_half_fov.x),
                rng.random_range(-tan_half_fov.y..tan_half_fov.y),
            );
            let ang: f64 = rng.random_range(0.0..std::f64::consts::PI);
            let half = 0.5 * rng.random_range(0.05..0.3);
            let d = Vector2::new(ang.cos(), ang.sin()) * half;
            obs[v] = LineObs { a: m - d, b: m + d };
        }
        s.triples.push(LineTriple { obs });
        s.is_outlier.push(out);
    }
    s
}

/// Point tracks over the three views: pair (0,1) is `(x0, x1)`, pair (1,2) is
/// `(x1, x2)` (the view-1 observation is shared, as in a tracker).
#[derive(Debug, Clone)]
pub struct PointTracks {
    pub x0: Vec<Vector2<f64>>,
    pub x1: Vec<Vector2<f64>>,
    pub x2: Vec<Vector2<f64>>,
    pub is_outlier: Vec<bool>,
}

/// Images of `points` (camera 0, metres) in the three views with N(0, σ²) noise
/// per coordinate; a fraction `outliers` get a random point in view 2 or view 1.
pub fn observe_points<R: Rng>(
    rng: &mut R,
    pose: &ThreeViewPose,
    points: &[Vector3<f64>],
    sigma: f64,
    outliers: f64,
    tan_half_fov: Vector2<f64>,
) -> PointTracks {
    let noise = Normal::new(0.0, sigma.max(0.0)).ok();
    let nz = |rng: &mut R| {
        noise.as_ref().map_or(Vector2::zeros(), |d| {
            Vector2::new(d.sample(rng), d.sample(rng))
        })
    };
    let inside = |q: &Vector2<f64>| q.x.abs() <= tan_half_fov.x && q.y.abs() <= tan_half_fov.y;
    let mut t = PointTracks {
        x0: vec![],
        x1: vec![],
        x2: vec![],
        is_outlier: vec![],
    };
    'pts: for p in points {
        let mut x = [Vector2::zeros(); 3];
        for (i, xi) in x.iter_mut().enumerate() {
            let pc = to_view(pose, i, p);
            if pc.z < 1.0 {
                continue 'pts;
            }
            *xi = pc.xy() / pc.z;
            if !inside(xi) {
                continue 'pts;
            }
            *xi += nz(rng);
        }
        let out = rng.random::<f64>() < outliers;
        if out {
            let v = rng.random_range(1..3);
            x[v] = Vector2::new(
                rng.random_range(-tan_half_fov.x..tan_half_fov.x),
                rng.random_range(-tan_half_fov.y..tan_half_fov.y),
            );
        }
        t.x0.push(x[0]);
        t.x1.push(x[1]);
        t.x2.push(x[2]);
        t.is_outlier.push(out);
    }
    t
}
