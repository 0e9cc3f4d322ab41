//! The line path of `georef vo` (issue 9).
//!
//! Per frame, the tracker's grey image is undistorted to a pinhole with the camera's
//! own intrinsics (straight 3-D lines stay straight only there: the DVC-1310C lens
//! bends a lane edge by several pixels) and its segments are detected. Per pair, the
//! segments of three consecutive frames are matched under the predicted motion —
//! the point-based motions of the two pairs, their relative scale from the tracks
//! seen in all three frames — and the three-view motion is estimated from the lines
//! alone or jointly with the point correspondences, then matched and estimated once
//! more with a tighter gate (under that estimate, or for lines alone under the
//! points' prediction again).

use super::TrackerImage;
use crate::vision::CameraModel;
use crate::vision::lines::detect::{LineDetector, LineDetectorConfig};
use crate::vision::lines::matching::{LineFeature, MatchOptions, match_three, triples};
use crate::vision::lines::motion::{
    LineMotionOptions, ThreeViewInput, ThreeViewMotion, estimate_three_view,
};
use crate::vision::lines::undistort::UndistortMap;
use crate::vision::lines::{LineObs, ThreeViewPose};
use crate::vision::motion::{MotionStatus, RelativeMotion};
use nalgebra::{Rotation3, UnitQuaternion, Vector2, Vector3};

pub use crate::vision::config::Features;

/// Gate of the first matching pass, under the point-based prediction [px].
pub const FIRST_GATE_PX: f64 = 4.0;
/// Gate of the second pass, under the first three-view estimate [px].
pub const SECOND_GATE_PX: f64 = 2.5;

/// Segment detection on the tracker's images, undistorted first when the camera
/// has a lens model.
#[allow(missing_debug_implementations)] // holds detector buffers
pub struct LineFront {
    detector: LineDetector,
    map: Option<UndistortMap>,
    remapped: Vec<u8>,
}

impl LineFront {
    pub fn new(config: &LineDetectorConfig) -> anyhow::Result<Self> {
        Ok(Self {
            detector: LineDetector::new(*config)
                .map_err(|e| anyhow::anyhow!("vision.lines: {e}"))?,
            map: None,
            remapped: Vec::new(),
        })
    }

    /// The segments of one tracker image with their ideal normalised endpoints.
    pub fn features(&mut self, camera: &CameraModel, img: &TrackerImage) -> Vec<LineFeature> {
        let map = self.map.get_or_insert_with(|| {
            UndistortMap::new(camera, img.scale, img.offset, img.width, img.height)
        });
        let (gray, valid) = if map.is_identity() {
            (&img.data[..], None)
        } else {
            map.remap(&img.data, &mut self.remapped);
            (&self.remapped[..], map.mask())
        };
        let segs = self.detector.detect(gray, img.width, img.height, valid);
        segs.iter()
            .map(|s| LineFeature {
                seg: *s,
                obs: LineObs {
                    a: map.to_normalized(&s.a),
                    b: map.to_normalized(&s.b),
                },
            })
            .collect()
    }
}

/// The point correspondences (ideal normalised) of one pair and their motion.
#[derive(Debug, Clone)]
pub struct PointPair {
    pub x0: Vec<Vector2<f64>>,
    pub x1: Vec<Vector2<f64>>,
    pub motion: RelativeMotion,
    /// Gyro-predicted `q_c0_c1` and its 1σ [rad], when there is a gyro.
    pub prior: Option<(UnitQuaternion<f64>, f64)>,
    /// Frame times [s].
    pub t0: f64,
    pub t1: f64,
}

impl PointPair {
    /// The inlier correspondences.
    fn inliers(&self) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
        self.x0
            .iter()
            .zip(&self.x1)
            .zip(&self.motion.inliers)
            .filter(|(_, ok)| **ok)
            .map(|((a, b), _)| (*a, *b))
            .unzip()
    }

    /// The points found the camera translating (not at rest, and not failed).
    fn saw_translation(&self) -> bool {
        matches!(self.motion.status, MotionStatus::Ok | MotionStatus::Planar)
    }

    /// The pair's rotation (camera 1 → camera 0) and the direction of camera 1's
    /// centre in camera 0 (zero when the points saw no translation). A pair whose
    /// points failed falls back on the gyro rotation and straight-ahead motion.
    fn rotation_and_direction(&self) -> Option<(Rotation3<f64>, Vector3<f64>)> {
        let m = &self.motion;
        match m.status {
            MotionStatus::Ok | MotionStatus::Planar => {
                Some((m.q_c0_c1.to_rotation_matrix(), m.t_c0.into_inner()))
            }
            MotionStatus::NoTranslation => Some((m.q_c0_c1.to_rotation_matrix(), Vector3::zeros())),
            _ => self
                .prior
                .map(|(q, _)| (q.to_rotation_matrix(), Vector3::z())),
        }
    }
}

/// The three-view pose predicted from the point motions of pairs (0,1) and (1,2)
/// and the relative scale `|c2 − c1| / |c1|` (from [`relative_scale`], else the
/// ratio of the frame intervals: constant speed).
pub fn predicted_pose(
    p01: &PointPair,
    p12: &PointPair,
    scale: Option<f64>,
) -> Option<ThreeViewPose> {
    let (r01, c1) = p01.rotation_and_direction()?;
    let (r12, d12) = p12.rotation_and_direction()?;
    let s = scale.unwrap_or_else(|| {
        let (a, b) = (p01.t1 - p01.t0, p12.t1 - p12.t0);
        if a > 0.0 && b > 0.0 { b / a } else { 1.0 }
    });
    Some(ThreeViewPose {
        r_c0_c1: r01,
        r_c0_c2: r01 * r12,
        c1_c0: c1,
        c2_c0: c1 + r01 * d12 * s,
    })
}

/// The relative scale `s = |c2 − c1|` (with `|c1| = 1`) that best projects points
/// triangulated from views 0 and 1 into view 2, given the rotations and the
/// direction `d12_c0` of camera 2 from camera 1 (camera-0 coordinates): the median
/// of the per-point least-squares solutions, over points with enough parallax.
/// `tracks`: ideal normalised positions in views 0, 1, 2.
pub fn relative_scale(
    r_c0_c1: &Rotation3<f64>,
    c1_c0: &Vector3<f64>,
    r_c0_c2: &Rotation3<f64>,
    d12_c0: &Vector3<f64>,
    tracks: &[[Vector2<f64>; 3]],
) -> Option<f64> {
    if c1_c0.norm() < 0.5 || d12_c0.norm() < 0.5 {
        return None;
    }
    let h = |x: &Vector2<f64>| Vector3::new(x.x, x.y, 1.0);
    let mut s: Vec<f64> = Vec::with_capacity(tracks.len());
    for t in tracks {
        let (d0, d1) = (h(&t[0]), r_c0_c1 * h(&t[1]));
        // Parallax below 0.3° leaves the depth, and so the scale, undetermined.
        if d0.normalize().cross(&d1.normalize()).norm() < 5e-3 {
            continue;
        }
        // Midpoint triangulation in camera 0: λ0 d0 ≈ c1 + λ1 d1.
        let (a, b, d) = (d0.dot(&d0), d0.dot(&d1), d1.dot(&d1));
        let det = a * d - b * b;
        let (p, q) = (d0.dot(c1_c0), d1.dot(c1_c0));
        let (l0, l1) = ((p * d - b * q) / det, (b * p - a * q) / det);
        if !(l0 > 0.0 && l1 > 0.0) {
            continue;
        }
        let x = d0 * l0;
        // x2 ∥ R02ᵀ (X − c1 − s d12): [x2]× R02ᵀ d12 · s = [x2]× R02ᵀ (X − c1).
        let x2 = h(&t[2]);
        let u = x2.cross(&(r_c0_c2.inverse() * d12_c0));
        let v = x2.cross(&(r_c0_c2.inverse() * (x - c1_c0)));
        let uu = u.dot(&u);
        if uu > 1e-12 {
            let si = u.dot(&v) / uu;
            if si.is_finite() && si > 0.0 {
                s.push(si);
            }
        }
    }
    if s.len() < 8 {
        return None;
    }
    s.sort_by(f64::total_cmp);
    Some(s[s.len() / 2])
}

/// Options of the line path.
#[derive(Debug, Clone)]
pub struct LinePathOptions {
    pub matching: MatchOptions,
    pub motion: LineMotionOptions,
    /// Focal length of the normalised coordinates [px] (gates are in pixels).
    pub focal_px: f64,
}

/// The three-view estimate of a window and what went into it.
#[derive(Debug, Clone)]
pub struct WindowEstimate {
    pub motion: ThreeViewMotion,
    /// Line triples matched in the final pass.
    pub n_matched: usize,
}

/// Matches the lines of a window and estimates its motion from them (`with_points`:
/// jointly with the inlier point correspondences of both pairs). Matching is guided
/// by the points' prediction, then repeated with a tighter gate under the first
/// estimate (`with_points`) or under the points' prediction again (lines alone).
pub fn estimate_window(
    features: [&[LineFeature]; 3],
    p01: &PointPair,
    p12: &PointPair,
    tracks: &[[Vector2<f64>; 3]],
    with_points: bool,
    o: &LinePathOptions,
) -> Option<WindowEstimate> {
    let (r01, c1) = p01.rotation_and_direction()?;
    let (r12, d12) = p12.rotation_and_direction()?;
    let scale = relative_scale(&r01, &c1, &(r01 * r12), &(r01 * d12), tracks);
    let guess = predicted_pose(p01, p12, scale)?;
    let (a0, a1) = p01.inliers();
    let (b0, b1) = p12.inliers();
    let none: &[Vector2<f64>] = &[];
    let translation_seen = p01.saw_translation() && p12.saw_translation();
    let mut pose = guess;
    let mut last = None;
    for (pass, gate_px) in [FIRST_GATE_PX, SECOND_GATE_PX].into_iter().enumerate() {
        let mo = MatchOptions {
            gate: gate_px / o.focal_px,
            ..o.matching
        };
        // Lines alone: the second pass is matched under the points' prediction
        // again, not under the first lines-only estimate. That estimate carries the
        // model errors of the triples it was fitted to (in seed-sr26's curves a roll
        // bias of up to 0.1° whose sign follows the curve), and matching under it
        // keeps the triples that agree with them. With the points in, the joint
        // estimate is the better guide.
        let match_pose = if pass == 1 && !with_points {
            guess
        } else {
            pose
        };
        let m = match_three(features, &match_pose, &mo);
        let lines = triples(features, &m);
        let input = ThreeViewInput {
            lines: &lines,
            points_01: if with_points {
                (&a0, &a1)
            } else {
                (none, none)
            },
            points_12: if with_points {
                (&b0, &b1)
            } else {
                (none, none)
            },
            prior_01: p01.prior,
            prior_12: p12.prior,
            translation_seen,
        };
        let est = estimate_three_view(&input, &pose, &o.motion);
        if determined(est.status) {
            pose = est.pose;
        }
        last = Some(later_pass_unless_it_failed(
            last,
            WindowEstimate {
                motion: est,
                n_matched: lines.len(),
            },
        ));
    }
    last
}

/// The three-view estimate determined the motion (fully, or its rotation with no
/// translation to see): its pose can guide, be fused and be reported.
pub fn determined(status: MotionStatus) -> bool {
    matches!(status, MotionStatus::Ok | MotionStatus::NoTranslation)
}

/// The estimate a window reports after a second matching pass: the second's,
/// unless it failed where the first succeeded. With fewer triples inside its
/// tighter gate, the second pass can end with too few inliers; its fallback pose
/// is then no better than the first pass's estimate, which is kept. On seed-sr26's
/// first 199 pairs (lines alone) that was 25 windows, at 0.48° median error.
fn later_pass_unless_it_failed(
    first: Option<WindowEstimate>,
    second: WindowEstimate,
) -> WindowEstimate {
    match first {
        Some(f) if determined(f.motion.status) && !determined(second.motion.status) => f,
        _ => second,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate(status: MotionStatus, yaw: f64) -> WindowEstimate {
        let r = Rotation3::from_euler_angles(0.0, yaw, 0.0);
        WindowEstimate {
            motion: ThreeViewMotion {
                pose: ThreeViewPose {
                    r_c0_c1: r,
                    r_c0_c2: r * r,
                    c1_c0: Vector3::z(),
                    c2_c0: Vector3::z() * 2.0,
                },
                covariance: nalgebra::SMatrix::<f64, 11, 11>::identity() * 1e-8,
                line_inliers: Vec::new(),
                point_inliers_01: Vec::new(),
                point_inliers_12: Vec::new(),
                status,
                rms_line: 0.0,
                iterations: 1,
            },
            n_matched: 0,
        }
    }

    #[test]
    fn a_failed_second_pass_keeps_the_first_passs_estimate() {
        let yaw = |e: &WindowEstimate| e.motion.pose.r_c0_c1.euler_angles().1;
        let ok = || estimate(MotionStatus::Ok, 0.01);
        let failed = || estimate(MotionStatus::TooFewInliers, 0.02);
        let kept = later_pass_unless_it_failed(Some(ok()), failed());
        assert_eq!((kept.motion.status, yaw(&kept)), (MotionStatus::Ok, 0.01));
        // Otherwise the later pass stands: it matched under a better prediction.
        let later =
            later_pass_unless_it_failed(Some(ok()), estimate(MotionStatus::NoTranslation, 0.03));
        assert_eq!(later.motion.status, MotionStatus::NoTranslation);
        let later = later_pass_unless_it_failed(
            Some(failed()),
            estimate(MotionStatus::DegenerateLines, 0.03),
        );
        assert_eq!(later.motion.status, MotionStatus::DegenerateLines);
        assert_eq!(
            later_pass_unless_it_failed(None, failed()).motion.status,
            MotionStatus::TooFewInliers
        );
    }

    #[test]
    fn relative_scale_is_recovered_from_projected_points() {
        let r01 = Rotation3::from_euler_angles(0.001, 0.01, 0.0);
        let r02 = Rotation3::from_euler_angles(0.002, 0.021, 0.0);
        let c1 = Vector3::new(0.05, 0.0, 1.0).normalize();
        let c2 = c1 + Vector3::new(0.08, 0.0, 1.0).normalize() * 1.37;
        let d12 = (c2 - c1).normalize();
        let proj = |r: &Rotation3<f64>, c: &Vector3<f64>, p: &Vector3<f64>| {
            let q = r.inverse() * (p - c);
            q.xy() / q.z
        };
        let mut tracks = Vec::new();
        for i in 0..60 {
            let f = f64::from(i);
            let p = Vector3::new(-8.0 + 0.27 * f, 1.6 - 0.1 * (f % 7.0), 6.0 + 0.5 * f);
            tracks.push([p.xy() / p.z, proj(&r01, &c1, &p), proj(&r02, &c2, &p)]);
        }
        let s = relative_scale(&r01, &c1, &r02, &d12, &tracks).unwrap();
        assert!((s - 1.37).abs() < 1e-9, "{s}");
        // Without translation there is no scale to find.
        assert!(relative_scale(&r01, &Vector3::zeros(), &r02, &d12, &tracks).is_none());
    }
}
