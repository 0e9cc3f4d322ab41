//! Association of line segments across three consecutive frames, guided by a
//! predicted three-view motion (the point-based motion, or the gyro rotation with a
//! constant-speed translation).
//!
//! For each segment of the middle view (1), the candidates in views 0 and 2 must
//! pass three pairwise tests against it:
//! 1. orientation with polarity: the candidate's line, rotated into view 1 by the
//!    predicted rotation alone, has its normal (which points to the bright side)
//!    within `max_angle_rad` of the segment's;
//! 2. appearance: the mean grey levels left and right of both segments agree to
//!    `max_side_diff`;
//! 3. overlap along the epipolar lines: the epipolar lines of the candidate's
//!    endpoints cut the segment's line in an interval that overlaps the segment (a
//!    line has no point correspondences, but the part of it both segments saw must
//!    be common).
//!
//! Every surviving (view 0, view 2) candidate pair is scored by the trifocal
//! transfer ([`super::transfer`]): the RMS distance of each view's endpoints from the
//! line transferred from the other two. Triples under `gate` are accepted greedily,
//! best first, each segment used once. Transfers whose back-projected planes are
//! nearly coincident (the 3-D line lies near the epipolar plane, the seed's "lines
//! through the epipole") are not scored; a triple needs the transfer into the middle view.

use super::{LineObs, LineTriple, Segment, ThreeViewPose, transfer, transfer_rotation_only};
use nalgebra::{Vector2, Vector3};

/// A detected segment with its endpoints in ideal normalised coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineFeature {
    pub seg: Segment,
    pub obs: LineObs,
}

/// Options of [`match_three`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchOptions {
    /// Largest angle between a segment's normal and the rotation-predicted normal of
    /// a candidate [rad]. Translation turns lines too (a lane edge near the van more
    /// than a distant one), so this is loose; the transfer gate decides.
    pub max_angle_rad: f64,
    /// Largest difference of the grey level on either side [grey levels].
    pub max_side_diff: f32,
    /// Smallest overlap along the epipolar lines, as a fraction of the shorter extent.
    pub min_overlap: f64,
    /// RMS transfer distance gate [normalised units: px / f].
    pub gate: f64,
    /// Transfers with back-projected planes meeting at a smaller sine are not scored.
    pub min_plane_sine: f64,
}

impl Default for MatchOptions {
    fn default() -> Self {
        Self {
            max_angle_rad: 12f64.to_radians(),
            max_side_diff: 40.0,
            min_overlap: 0.2,
            gate: 3.0 / 700.0,
            // 0.1°: for forward motion the planes of a distant line meet at about
            // its parallax angle, so a larger floor would drop most of a road scene.
            min_plane_sine: 2e-3,
        }
    }
}

/// Indices of one matched segment in each view and its RMS transfer distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TripleMatch {
    pub idx: [usize; 3],
    pub residual: f64,
}

/// The line triples of `matches`.
pub fn triples(features: [&[LineFeature]; 3], matches: &[TripleMatch]) -> Vec<LineTriple> {
    matches
        .iter()
        .map(|m| LineTriple {
            obs: [0, 1, 2].map(|v| features[v][m.idx[v]].obs),
        })
        .collect()
}

/// Matches segments across three views under the predicted `pose` (see the module
/// documentation). Deterministic: ties are broken by index.
pub fn match_three(
    features: [&[LineFeature]; 3],
    pose: &ThreeViewPose,
    o: &MatchOptions,
) -> Vec<TripleMatch> {
    let lines: [Vec<Vector3<f64>>; 3] =
        [0, 1, 2].map(|v| features[v].iter().map(|f| f.obs.line()).collect());
    let cos_max = o.max_angle_rad.cos();
    // Unit normals of views 0 and 2 rotated into view 1.
    let normals_in_1 = |v: usize| -> Vec<Vector2<f64>> {
        lines[v]
            .iter()
            .map(|l| unit_normal(&transfer_rotation_only(pose, 1, v, l)))
            .collect()
    };
    let rotated = [normals_in_1(0), Vec::new(), normals_in_1(2)];
    let epipolar = [Epipolar::new(pose, 1, 0), None, Epipolar::new(pose, 1, 2)];
    let mut candidates: Vec<TripleMatch> = Vec::new();
    let mut c0 = Vec::new();
    let mut c2 = Vec::new();
    for (i1, f1) in features[1].iter().enumerate() {
        let n1 = unit_normal(&lines[1][i1]);
        let pass = |v: usize, out: &mut Vec<usize>| {
            out.clear();
            for (iv, fv) in features[v].iter().enumerate() {
                if rotated[v][iv].dot(&n1) < cos_max
                    || (fv.seg.left - f1.seg.left).abs() > o.max_side_diff
                    || (fv.seg.right - f1.seg.right).abs() > o.max_side_diff
                {
                    continue;
                }
                let overlap = match &epipolar[v] {
                    Some(e) => e.overlap(&f1.obs, &fv.obs),
                    None => rotation_overlap(pose, v, &f1.obs, &fv.obs),
                };
                if overlap.is_none_or(|x| x >= o.min_overlap) {
                    out.push(iv);
                }
            }
        };
        pass(0, &mut c0);
        if c0.is_empty() {
            continue;
        }
        pass(2, &mut c2);
        for &i0 in &c0 {
            for &i2 in &c2 {
                let idx = [i0, i1, i2];
                if let Some(r) = transfer_residual(pose, &lines, features, idx, o.min_plane_sine)
                    && r <= o.gate
                {
                    candidates.push(TripleMatch { idx, residual: r });
                }
            }
        }
    }
    candidates.sort_by(|a, b| a.residual.total_cmp(&b.residual).then(a.idx.cmp(&b.idx)));
    let mut used = [
        vec![false; features[0].len()],
        vec![false; features[1].len()],
        vec![false; features[2].len()],
    ];
    let mut out = Vec::new();
    for c in candidates {
        if (0..3).any(|v| used[v][c.idx[v]]) {
            continue;
        }
        for v in 0..3 {
            used[v][c.idx[v]] = true;
        }
        out.push(c);
    }
    out
}

/// RMS distance of each view's endpoints from the line transferred into it from the
/// two other views, over the well-conditioned transfers; `None` unless the transfer
/// into the middle view (from the widest baseline, the best conditioned) is usable.
pub fn transfer_residual(
    pose: &ThreeViewPose,
    lines: &[Vec<Vector3<f64>>; 3],
    features: [&[LineFeature]; 3],
    idx: [usize; 3],
    min_plane_sine: f64,
) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0usize);
    for (i, j, k) in [(1, 0, 2), (0, 1, 2), (2, 0, 1)] {
        let (l, sin) = transfer(pose, i, j, &lines[j][idx[j]], k, &lines[k][idx[k]]);
        if sin < min_plane_sine {
            if i == 1 {
                return None;
            }
            continue;
        }
        let Some(d) = features[i][idx[i]].obs.endpoint_distances(&l) else {
            continue;
        };
        sum += d[0] * d[0] + d[1] * d[1];
        n += 2;
    }
    (n >= 2).then(|| (sum / n as f64).sqrt())
}

/// The unit normal `(l.x, l.y)` of a homogeneous image line (it points to the
/// bright side of a [`LineObs::line`]).
fn unit_normal(l: &Vector3<f64>) -> Vector2<f64> {
    let n = l.xy();
    let m = n.norm();
    if m > 0.0 { n / m } else { n }
}

/// Epipolar geometry of view `b` seen from view `a`: `R_ab` (b → a coordinates) and
/// b's centre in a's coordinates.
struct Epipolar {
    r_ab: nalgebra::Rotation3<f64>,
    c_b_a: Vector3<f64>,
}

impl Epipolar {
    /// `None` when the two centres coincide (no epipolar geometry).
    fn new(pose: &ThreeViewPose, a: usize, b: usize) -> Option<Self> {
        let (r_a, c_a) = pose.view(a);
        let (r_b, c_b) = pose.view(b);
        let c_b_a = r_a.inverse() * (c_b - c_a);
        (c_b_a.norm() > 1e-9).then(|| Self {
            r_ab: r_a.inverse() * r_b,
            c_b_a,
        })
    }

    /// Overlap (fraction of the shorter extent) on segment `sa`'s line in view a of
    /// the interval cut by the epipolar lines of `sb`'s endpoints; `None` when an
    /// epipolar line runs along `sa` (the test says nothing then).
    fn overlap(&self, sa: &LineObs, sb: &LineObs) -> Option<f64> {
        let la = sa.line();
        let cut = |x_b: &Vector2<f64>| -> Option<Vector2<f64>> {
            let ray = self.r_ab * Vector3::new(x_b.x, x_b.y, 1.0);
            let epi = self.c_b_a.cross(&ray);
            let p = epi.cross(&la);
            let scale = epi.xy().norm() * la.xy().norm();
            // Nearly parallel lines meet far away or not at all.
            (p.z.abs() > 1e-3 * scale).then(|| p.xy() / p.z)
        };
        interval_overlap(sa, cut(&sb.a)?, cut(&sb.b)?)
    }
}

/// Overlap when the views share a centre: `sb`'s endpoints rotated into view a.
fn rotation_overlap(pose: &ThreeViewPose, b: usize, sa: &LineObs, sb: &LineObs) -> Option<f64> {
    let (r_a, _) = pose.view(1);
    let (r_b, _) = pose.view(b);
    let r_ab = r_a.inverse() * r_b;
    let map = |x: &Vector2<f64>| {
        let p = r_ab * Vector3::new(x.x, x.y, 1.0);
        (p.z > 1e-9).then(|| p.xy() / p.z)
    };
    interval_overlap(sa, map(&sb.a)?, map(&sb.b)?)
}

/// Overlap of segment `s` with the interval between the projections of `p` and
/// `q` on its line, as a fraction of the shorter of the two.
fn interval_overlap(s: &LineObs, p: Vector2<f64>, q: Vector2<f64>) -> Option<f64> {
    let d = s.b - s.a;
    let len = d.norm();
    if len.is_nan() || len <= 0.0 {
        return None;
    }
    let u = d / len;
    let (sp, sq) = ((p - s.a).dot(&u), (q - s.a).dot(&u));
    let (lo, hi) = (sp.min(sq), sp.max(sq));
    let shorter = len.min(hi - lo);
    if shorter.is_nan() || shorter <= 0.0 {
        return Some(0.0);
    }
    Some(((hi.min(len) - lo.max(0.0)).max(0.0)) / shorter)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn project(pose: &ThreeViewPose, v: usize, p: &Vector3<f64>) -> Vector2<f64> {
        let (r, c) = pose.view(v);
        let q = r.inverse() * (p - c);
        q.xy() / q.z
    }

    /// A road-like set of 3-D lines (lane edges, poles, building edges) with a grey
    /// level either side, and the pose of three frames 1.2 m apart.
    /// A 3-D segment and the grey levels either side of it.
    type SceneLine = (Vector3<f64>, Vector3<f64>, f32, f32);

    fn scene(rng: &mut ChaCha8Rng) -> (ThreeViewPose, Vec<SceneLine>) {
        let pose = ThreeViewPose {
            r_c0_c1: Rotation3::from_euler_angles(0.002, 0.01, -0.001),
            r_c0_c2: Rotation3::from_euler_angles(0.003, 0.021, -0.002),
            c1_c0: Vector3::new(0.02, 0.0, 1.2),
            c2_c0: Vector3::new(0.06, 0.0, 2.4),
        };
        let mut lines = Vec::new();
        for x in [-5.4f64, -1.8, 1.8, 5.4] {
            lines.push((
                Vector3::new(x, 1.6, 6.0),
                Vector3::new(x, 1.6, 40.0),
                60.0,
                200.0,
            ));
        }
        for _ in 0..40 {
            let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
            let (x, z) = (
                side * rng.random_range(6.0..15.0),
                rng.random_range(12.0..60.0),
            );
            let (l, r) = (rng.random_range(20.0..230.0), rng.random_range(20.0..230.0));
            if rng.random::<bool>() {
                // Vertical edge.
                let top = rng.random_range(-8.0..-1.0);
                lines.push((Vector3::new(x, top, z), Vector3::new(x, 1.6, z), l, r));
            } else {
                // Horizontal edge along or across the road.
                let y = rng.random_range(-6.0..1.0);
                let d = if rng.random::<bool>() {
                    Vector3::new(0.0, 0.0, 4.0)
                } else {
                    Vector3::new(3.0, 0.0, 0.0)
                };
                let p = Vector3::new(x, y, z);
                lines.push((p, p + d, l, r));
            }
        }
        (pose, lines)
    }

    /// Features of every view: endpoints slid along the line differently per view
    /// and 0.3 px of perpendicular noise at f = 700 px, in shuffled order.
    fn features(
        rng: &mut ChaCha8Rng,
        pose: &ThreeViewPose,
        lines: &[SceneLine],
    ) -> ([Vec<LineFeature>; 3], [Vec<usize>; 3]) {
        let noise = 0.3 / 700.0;
        let mut out: [Vec<(usize, LineFeature)>; 3] = [Vec::new(), Vec::new(), Vec::new()];
        for (n, (p, q, l, r)) in lines.iter().enumerate() {
            for (v, view) in out.iter_mut().enumerate() {
                let t0 = rng.random_range(0.0..0.2);
                let t1 = rng.random_range(0.8..1.0);
                let a = project(pose, v, &(p + (q - p) * t0));
                let b = project(pose, v, &(p + (q - p) * t1));
                let u = (b - a).normalize();
                let perp = Vector2::new(-u.y, u.x);
                let a = a + perp * noise * rng.random_range(-1.7..1.7);
                let b = b + perp * noise * rng.random_range(-1.7..1.7);
                let mut obs = LineObs { a, b };
                // Orient by polarity: brighter (r) on the right of a → b.
                let (mut left, mut right) = (*l, *r);
                if left > right {
                    obs = LineObs { a: b, b: a };
                    std::mem::swap(&mut left, &mut right);
                }
                let seg = Segment {
                    a: obs.a * 700.0,
                    b: obs.b * 700.0,
                    contrast: (right - left) / 2.0,
                    left: left + rng.random_range(-5.0..5.0),
                    right: right + rng.random_range(-5.0..5.0),
                    sigma_px: 0.3,
                };
                view.push((n, LineFeature { seg, obs }));
            }
        }
        let mut ids: [Vec<usize>; 3] = [Vec::new(), Vec::new(), Vec::new()];
        let mut feats: [Vec<LineFeature>; 3] = [Vec::new(), Vec::new(), Vec::new()];
        for v in 0..3 {
            // Shuffle so that indices carry no information.
            for i in (1..out[v].len()).rev() {
                let j = rng.random_range(0..=i);
                out[v].swap(i, j);
            }
            ids[v] = out[v].iter().map(|x| x.0).collect();
            feats[v] = out[v].iter().map(|x| x.1).collect();
        }
        (feats, ids)
    }

    /// Matches 20 random scenes under the pose and options `guide` makes of the true
    /// pose: (right, wrong, lines in the scenes).
    fn score(
        seed: u64,
        guide: impl Fn(&ThreeViewPose) -> (ThreeViewPose, MatchOptions),
    ) -> (usize, usize, usize) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut right, mut wrong, mut total) = (0, 0, 0);
        for _ in 0..20 {
            let (pose, lines) = scene(&mut rng);
            let (f, ids) = features(&mut rng, &pose, &lines);
            let (guess, o) = guide(&pose);
            total += lines.len();
            for t in &match_three([&f[0], &f[1], &f[2]], &guess, &o) {
                if ids[0][t.idx[0]] == ids[1][t.idx[1]] && ids[2][t.idx[2]] == ids[1][t.idx[1]] {
                    right += 1;
                } else {
                    wrong += 1;
                }
            }
        }
        (right, wrong, total)
    }

    #[test]
    fn matches_a_road_scene_under_the_true_pose_without_mistakes() {
        let (right, wrong, total) = score(9, |pose| (*pose, MatchOptions::default()));
        // Lines near the epipolar plane (along the road, through the focus of
        // expansion) may go unmatched. A wrong match must be a geometric coincidence
        // (two 3-D lines on one image line in a view: 3 of 757 here, residuals
        // 0.1–1 px): the motion estimator's robust loss takes those.
        assert!(
            wrong as f64 <= 0.005 * right as f64,
            "{wrong} wrong, {right} right of {total}"
        );
        assert!(right as f64 > 0.8 * total as f64, "{right} of {total}");
    }

    #[test]
    fn a_predicted_pose_off_by_the_point_estimators_error_still_matches() {
        // 0.05° of rotation and 1° of translation direction off, scale 10 % off:
        // matching is guided, not exact.
        let (right, wrong, total) = score(10, |pose| {
            let e = Rotation3::from_euler_angles(0.0005, -0.0008, 0.0004);
            let tilt = Rotation3::from_euler_angles(0.0, 0.017, 0.0);
            let guess = ThreeViewPose {
                r_c0_c1: e * pose.r_c0_c1,
                r_c0_c2: e * e * pose.r_c0_c2,
                c1_c0: tilt * pose.c1_c0,
                c2_c0: tilt * pose.c2_c0 * 1.1,
            };
            let o = MatchOptions {
                gate: 4.0 / 700.0,
                ..MatchOptions::default()
            };
            (guess, o)
        });
        assert!(
            wrong as f64 <= 0.02 * right as f64,
            "{wrong} wrong, {right} right of {total}"
        );
        assert!(right as f64 > 0.6 * total as f64, "{right} of {total}");
    }

    #[test]
    fn opposite_polarity_and_other_grey_levels_do_not_match() {
        let pose = ThreeViewPose {
            r_c0_c1: Rotation3::identity(),
            r_c0_c2: Rotation3::identity(),
            c1_c0: Vector3::new(0.0, 0.0, 1.0),
            c2_c0: Vector3::new(0.0, 0.0, 2.0),
        };
        let (p, q) = (Vector3::new(4.0, -3.0, 20.0), Vector3::new(4.0, 1.0, 20.0));
        let feat = |v: usize, flip: bool, left: f32| {
            let (mut a, mut b) = (project(&pose, v, &p), project(&pose, v, &q));
            if flip {
                std::mem::swap(&mut a, &mut b);
            }
            LineFeature {
                seg: Segment {
                    a: a * 700.0,
                    b: b * 700.0,
                    contrast: 50.0,
                    left,
                    right: 200.0,
                    sigma_px: 0.2,
                },
                obs: LineObs { a, b },
            }
        };
        let o = MatchOptions::default();
        let same = [
            vec![feat(0, false, 50.0)],
            vec![feat(1, false, 50.0)],
            vec![feat(2, false, 50.0)],
        ];
        assert_eq!(
            match_three([&same[0], &same[1], &same[2]], &pose, &o).len(),
            1
        );
        let flipped = [
            vec![feat(0, true, 50.0)],
            vec![feat(1, false, 50.0)],
            vec![feat(2, false, 50.0)],
        ];
        assert!(match_three([&flipped[0], &flipped[1], &flipped[2]], &pose, &o).is_empty());
        let grey = [
            vec![feat(0, false, 150.0)],
            vec![feat(1, false, 50.0)],
            vec![feat(2, false, 50.0)],
        ];
        assert!(match_three([&grey[0], &grey[1], &grey[2]], &pose, &o).is_empty());
    }

    #[test]
    fn epipolar_overlap_is_the_shared_fraction() {
        let s = LineObs {
            a: Vector2::new(0.0, 0.0),
            b: Vector2::new(1.0, 0.0),
        };
        let o = interval_overlap(&s, Vector2::new(0.5, 0.1), Vector2::new(2.0, -0.1)).unwrap();
        assert!((o - 0.5).abs() < 1e-12);
        let none = interval_overlap(&s, Vector2::new(1.5, 0.0), Vector2::new(2.0, 0.0)).unwrap();
        assert_eq!(none, 0.0);
    }
}
