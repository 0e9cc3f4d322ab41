//! Line features: the seed's Taylor–Kriegman path made automatic (issue 9).
//!
//! * [`detect`] finds straight segments in a grey image (LSD-style: level-line
//!   regions, rectangle fit, sub-pixel edge refinement);
//! * [`matching`] associates segments across three consecutive frames, guided by a
//!   predicted motion (IMU rotation, point-based motion);
//! * [`motion`] estimates the three-view motion from line triples, alone or jointly
//!   with point correspondences.
//!
//! Geometry shared by all three lives here: the observation of a segment in ideal
//! (undistorted) normalised image coordinates, the three-view pose, and the line
//! transfer that predicts a line in one view from its images in the two others.
//!
//! Camera frames are x right, y down, z forward. View 0 is the reference: `r_c0_ci`
//! rotates camera-i coordinates into camera-0 coordinates and `c_i` is camera i's
//! centre in camera-0 coordinates.

pub mod detect;
pub mod matching;
pub mod motion;
pub mod synthetic;
pub mod undistort;

use nalgebra::{Rotation3, Vector2, Vector3};

/// A straight segment found in an image, in that image's pixel coordinates.
///
/// Orientation carries the edge's polarity: walking from `a` to `b`, the brighter
/// side is on the right (image x right, y down: the right of direction `d` is
/// `(−d.y, d.x)`). A dark-to-bright edge and a bright-to-dark edge along the same
/// line therefore point opposite ways, which matching uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// Endpoints [px].
    pub a: Vector2<f64>,
    pub b: Vector2<f64>,
    /// Mean gradient magnitude along the segment [grey levels per px].
    pub contrast: f32,
    /// Mean grey level just left and right of the segment (walking a → b).
    pub left: f32,
    pub right: f32,
    /// 1σ of the edge points' perpendicular scatter about the fitted line [px].
    pub sigma_px: f32,
}

impl Segment {
    pub fn length(&self) -> f64 {
        (self.b - self.a).norm()
    }

    /// Unit direction a → b.
    pub fn direction(&self) -> Vector2<f64> {
        (self.b - self.a).normalize()
    }

    pub fn midpoint(&self) -> Vector2<f64> {
        0.5 * (self.a + self.b)
    }
}

/// A segment's endpoints in ideal normalised image coordinates `(x/z, y/z)` of its
/// camera (undistorted through the camera model).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineObs {
    pub a: Vector2<f64>,
    pub b: Vector2<f64>,
}

impl LineObs {
    /// The image line through both endpoints, homogeneous, scaled so that
    /// `l · (x, y, 1)` is the signed distance of a normalised point from it.
    pub fn line(&self) -> Vector3<f64> {
        let l = Vector3::new(self.a.x, self.a.y, 1.0).cross(&Vector3::new(self.b.x, self.b.y, 1.0));
        let n = l.xy().norm();
        if n > 0.0 { l / n } else { l }
    }

    /// Signed distances of both endpoints from the homogeneous image line `l`
    /// (any scale), in normalised units; `None` if `l` is not a line (zero normal).
    pub fn endpoint_distances(&self, l: &Vector3<f64>) -> Option<[f64; 2]> {
        let n = l.xy().norm();
        if n.is_nan() || n <= 1e-300 {
            return None;
        }
        let d = |p: &Vector2<f64>| (l.x * p.x + l.y * p.y + l.z) / n;
        Some([d(&self.a), d(&self.b)])
    }
}

/// The images of one 3-D line in views 0, 1 and 2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineTriple {
    pub obs: [LineObs; 3],
}

/// The poses of three views relative to view 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThreeViewPose {
    /// Rotates camera-1 coordinates into camera-0 coordinates.
    pub r_c0_c1: Rotation3<f64>,
    /// Rotates camera-2 coordinates into camera-0 coordinates.
    pub r_c0_c2: Rotation3<f64>,
    /// Camera 1's centre in camera-0 coordinates (monocular: unit length sets the
    /// scale, or zero when the camera did not move).
    pub c1_c0: Vector3<f64>,
    /// Camera 2's centre in camera-0 coordinates, in the scale of `c1_c0`.
    pub c2_c0: Vector3<f64>,
}

impl ThreeViewPose {
    /// Rotation camera-i → camera-0 and centre of camera i in camera 0.
    pub fn view(&self, i: usize) -> (Rotation3<f64>, Vector3<f64>) {
        match i {
            0 => (Rotation3::identity(), Vector3::zeros()),
            1 => (self.r_c0_c1, self.c1_c0),
            _ => (self.r_c0_c2, self.c2_c0),
        }
    }
}

/// Predicts the image line in view `i` of the 3-D line whose images in views `j`
/// and `k` are the homogeneous lines `l_j`, `l_k` (each in its own camera's
/// normalised coordinates).
///
/// Derivation: the back-projection of `l_j` is the plane through `c_j` with
/// camera-0 normal `m_j = R_j l_j` (R_j = `r_c0_cj`). Relative to `c_i` it reads
/// `m_j · X' = e_j` with `e_j = m_j · (c_j − c_i)`. Two planes `n₁·X = d₁`,
/// `n₂·X = d₂` meet in the line of direction `D = n₁ × n₂` and moment (about the
/// origin, here `c_i`) `M = d₂ n₁ − d₁ n₂`; the plane through `c_i` and the line has
/// normal `M`, so the line's image in camera i is `l_i ∝ R_iᵀ M`.
///
/// Returns `(l_i, sin θ)` with `θ` the angle between the two back-projected planes
/// (the transfer is ill-conditioned as it goes to zero: the line lies in the
/// epipolar plane of j and k). `l_i` is not normalised; it vanishes when the line
/// passes through `c_i`'s projection direction in both planes (e.g. no translation
/// at all: use [`transfer_rotation_only`] then).
pub fn transfer(
    pose: &ThreeViewPose,
    i: usize,
    j: usize,
    l_j: &Vector3<f64>,
    k: usize,
    l_k: &Vector3<f64>,
) -> (Vector3<f64>, f64) {
    let (r_i, c_i) = pose.view(i);
    let (r_j, c_j) = pose.view(j);
    let (r_k, c_k) = pose.view(k);
    let m_j = r_j * l_j;
    let m_k = r_k * l_k;
    let e_j = m_j.dot(&(c_j - c_i));
    let e_k = m_k.dot(&(c_k - c_i));
    let moment = m_j * e_k - m_k * e_j;
    let sin = m_j.cross(&m_k).norm() / (m_j.norm() * m_k.norm()).max(1e-300);
    (r_i.inverse() * moment, sin)
}

/// Line transfer when the cameras share one centre: `l_i ∝ R_iᵀ R_j l_j`.
pub fn transfer_rotation_only(
    pose: &ThreeViewPose,
    i: usize,
    j: usize,
    l_j: &Vector3<f64>,
) -> Vector3<f64> {
    let (r_i, _) = pose.view(i);
    let (r_j, _) = pose.view(j);
    r_i.inverse() * (r_j * l_j)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// Projects a camera-0 point into view i's normalised coordinates.
    fn project(pose: &ThreeViewPose, i: usize, p_c0: &Vector3<f64>) -> Vector2<f64> {
        let (r, c) = pose.view(i);
        let p = r.inverse() * (p_c0 - c);
        Vector2::new(p.x / p.z, p.y / p.z)
    }

    fn pose() -> ThreeViewPose {
        ThreeViewPose {
            r_c0_c1: Rotation3::from_euler_angles(0.01, -0.02, 0.015),
            r_c0_c2: Rotation3::from_euler_angles(0.02, -0.035, 0.03),
            c1_c0: Vector3::new(0.1, -0.02, 1.0).normalize(),
            c2_c0: Vector3::new(0.25, -0.05, 2.1),
        }
    }

    #[test]
    fn transfer_predicts_the_projection_of_a_3d_line_in_every_view() {
        let pose = pose();
        // A few 3-D lines: lane edge on the ground, a pole, a building edge.
        let lines = [
            (Vector3::new(-1.8, 1.6, 8.0), Vector3::new(-1.8, 1.6, 30.0)),
            (Vector3::new(4.0, -3.0, 15.0), Vector3::new(4.0, 1.6, 15.0)),
            (
                Vector3::new(-6.0, -4.0, 20.0),
                Vector3::new(2.0, -5.0, 26.0),
            ),
        ];
        for (p, q) in lines {
            let obs: Vec<LineObs> = (0..3)
                .map(|i| LineObs {
                    a: project(&pose, i, &p),
                    b: project(&pose, i, &q),
                })
                .collect();
            for (i, j, k) in [(0, 1, 2), (1, 0, 2), (2, 0, 1)] {
                let (l, sin) = transfer(&pose, i, j, &obs[j].line(), k, &obs[k].line());
                assert!(sin > 1e-3);
                let d = obs[i].endpoint_distances(&l).unwrap();
                assert!(d[0].abs() < 1e-12 && d[1].abs() < 1e-12, "view {i}: {d:?}");
                // A point of the 3-D line other than the endpoints also lies on it.
                let mid = project(&pose, i, &(0.3 * p + 0.7 * q));
                let dm = LineObs { a: mid, b: mid }.endpoint_distances(&l).unwrap()[0];
                assert!(dm.abs() < 1e-12);
            }
        }
    }

    #[test]
    fn rotation_only_transfer_holds_for_a_shared_centre() {
        let mut pose = pose();
        pose.c1_c0 = Vector3::zeros();
        pose.c2_c0 = Vector3::zeros();
        let (p, q) = (Vector3::new(-3.0, 1.0, 10.0), Vector3::new(2.0, -1.0, 14.0));
        let obs: Vec<LineObs> = (0..3)
            .map(|i| LineObs {
                a: project(&pose, i, &p),
                b: project(&pose, i, &q),
            })
            .collect();
        for (i, j) in [(0, 1), (2, 1), (1, 2)] {
            let l = transfer_rotation_only(&pose, i, j, &obs[j].line());
            let d = obs[i].endpoint_distances(&l).unwrap();
            assert!(d[0].abs() < 1e-12 && d[1].abs() < 1e-12);
        }
    }

    #[test]
    fn line_scale_makes_the_dot_product_a_distance() {
        let o = LineObs {
            a: Vector2::new(0.0, 0.1),
            b: Vector2::new(0.5, 0.1),
        };
        let l = o.line();
        // The point (0.2, 0.3) is 0.2 below the line y = 0.1.
        assert!((l.dot(&Vector3::new(0.2, 0.3, 1.0)).abs() - 0.2).abs() < 1e-15);
    }
}
