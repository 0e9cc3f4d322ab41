//! MSAC (RANSAC with the truncated-quadratic score of Torr & Zisserman) for the
//! essential matrix, with an adaptive iteration count and a seeded deterministic
//! RNG. Minimal solvers: five-point (default), eight-point, and — when a rotation
//! prior is given — a two-point translation solver under the prior rotation;
//! five-point hypotheses whose rotation disagrees with the prior are dropped, and
//! with a [`DirectionGate`] so are hypotheses whose translation leaves its cone.

use super::five_point::five_point;
use super::geometry::{
    best_decomposition, eight_point, essential_from_c0_c1, homog, sampson, to_c0_c1,
};
use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Minimal solver used to draw RANSAC hypotheses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MinimalSolver {
    /// Nistér / Stewénius five-point solver (up to 10 hypotheses per sample).
    #[default]
    FivePoint,
    /// The seed's normalised eight-point algorithm on 8-point samples.
    EightPoint,
}

/// Rotation prior used inside RANSAC: `R_c0_c1` and the gate on its angle [rad].
#[derive(Debug, Clone, Copy)]
pub struct RansacPrior {
    /// Predicted rotation of camera-1 coordinates into camera-0 coordinates.
    pub r_c0_c1: Matrix3<f64>,
    /// Hypotheses whose rotation differs from the prior by more than this are dropped.
    pub gate_rad: f64,
}

/// RANSAC parameters (see [`super::MotionOptions`] for their meaning).
#[derive(Debug, Clone, Copy)]
pub struct RansacParams {
    /// Inlier threshold on |Sampson distance| [normalised image units].
    pub threshold: f64,
    /// Maximum number of samples drawn.
    pub max_iterations: usize,
    /// Probability of having drawn at least one all-inlier sample at exit.
    pub confidence: f64,
    /// RNG seed.
    pub seed: u64,
    /// Minimal solver.
    pub solver: MinimalSolver,
    /// Drops hypotheses whose translation direction leaves this cone.
    pub direction_gate: Option<DirectionGate>,
}

/// A cone of admitted translation directions: camera 1's centre in camera-0
/// coordinates within `max_angle_rad` of `c1_c0` (unit).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DirectionGate {
    pub c1_c0: Vector3<f64>,
    pub max_angle_rad: f64,
}

impl DirectionGate {
    /// `c` (any length > 0) lies inside the cone.
    pub fn admits(&self, c: &Vector3<f64>) -> bool {
        let n = c.norm();
        n > 0.0 && self.c1_c0.dot(c) / n >= self.max_angle_rad.cos()
    }
}

/// Best hypothesis found.
#[derive(Debug, Clone)]
pub struct RansacResult {
    /// Essential matrix (`x1ᵀ E x0 = 0`).
    pub e: Matrix3<f64>,
    /// Inlier mask over all input points.
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub n_inliers: usize,
    /// MSAC cost `Σ min(r², th²)` over valid points.
    pub cost: f64,
    /// Samples drawn.
    pub iterations: usize,
    /// The lowest-cost mutually distinct hypotheses drawn, best first (includes
    /// `e`): forward motion has a long, flat rotation–translation valley in
    /// which the best minimal-sample hypothesis can sit in the wrong basin, and
    /// the caller refines each of these before choosing (see
    /// [`super::estimate_motion`]).
    pub candidates: Vec<(f64, Matrix3<f64>)>,
}

/// Hypotheses kept in [`RansacResult::candidates`].
pub const CANDIDATES: usize = 4;

/// Two unit-norm essential matrices closer than this (Frobenius, either sign)
/// count as the same candidate.
const CANDIDATE_SEPARATION: f64 = 0.02;

/// Inserts `(cost, e)` into the sorted, distinct candidate list.
fn keep_candidate(list: &mut Vec<(f64, Matrix3<f64>)>, cost: f64, e: &Matrix3<f64>) {
    if list.len() == CANDIDATES && cost >= list[CANDIDATES - 1].0 {
        return;
    }
    let en = e / e.norm().max(1e-300);
    let same = |m: &Matrix3<f64>| {
        let mn = m / m.norm().max(1e-300);
        (en - mn).norm().min((en + mn).norm()) < CANDIDATE_SEPARATION
    };
    if let Some(k) = list.iter().position(|(_, m)| same(m)) {
        if cost >= list[k].0 {
            return;
        }
        list.remove(k);
    }
    let at = list.partition_point(|(c, _)| *c <= cost);
    list.insert(at, (cost, *e));
    list.truncate(CANDIDATES);
}

/// MSAC cost and inlier mask of `e` over the points in `valid`.
pub fn score(
    e: &Matrix3<f64>,
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    valid: &[usize],
    th: f64,
) -> (f64, Vec<bool>, usize) {
    let th2 = th * th;
    let mut mask = vec![false; x0.len()];
    let mut cost = 0.0;
    let mut n = 0;
    for &i in valid {
        let r = sampson(e, &x0[i], &x1[i]);
        let r2 = r * r;
        if r2 < th2 {
            mask[i] = true;
            n += 1;
            cost += r2;
        } else {
            cost += th2;
        }
    }
    (cost, mask, n)
}

/// Iterations needed for `confidence` with inlier ratio `w` and sample size `s`.
pub fn needed_iterations(confidence: f64, w: f64, s: usize, max: usize) -> usize {
    let ws = w.clamp(0.0, 1.0).powi(s as i32);
    if ws >= 1.0 - 1e-12 {
        return 1;
    }
    if ws <= 1e-12 {
        return max;
    }
    let n = (1.0 - confidence).ln() / (1.0 - ws).ln();
    if n.is_finite() {
        (n.ceil() as usize).clamp(1, max)
    } else {
        max
    }
}

/// Rotation angle between two rotation matrices [rad].
pub fn rotation_angle_between(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    Rotation3::from_matrix_unchecked(a * b.transpose()).angle()
}

/// Two-point solver under a known rotation: with `R = R_c0_c1`, each
/// correspondence says `c · (x0 × R x1) = 0`, so `c ∝ n₁ × n₂`.
fn two_point(
    r_c0_c1: &Matrix3<f64>,
    x0: [&Vector2<f64>; 2],
    x1: [&Vector2<f64>; 2],
) -> Option<Matrix3<f64>> {
    let n1 = homog(x0[0]).cross(&(r_c0_c1 * homog(x1[0])));
    let n2 = homog(x0[1]).cross(&(r_c0_c1 * homog(x1[1])));
    let c = n1.cross(&n2);
    let norm = c.norm();
    if !(norm > 1e-15 && norm.is_finite()) {
        return None;
    }
    let e = essential_from_c0_c1(r_c0_c1, &(c / norm));
    let en = e.norm();
    (en > 0.0).then(|| e / en)
}

/// Draws `k` distinct indices out of `valid` into `out`.
fn sample(rng: &mut ChaCha8Rng, valid: &[usize], k: usize, out: &mut Vec<usize>) {
    out.clear();
    for i in rand::seq::index::sample(rng, valid.len(), k) {
        out.push(valid[i]);
    }
}

/// MSAC over the points in `valid` (indices into `x0`, `x1`). `None` when fewer
/// valid points than the sample size or no hypothesis survived.
pub fn ransac_essential(
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    valid: &[usize],
    p: &RansacParams,
    prior: Option<&RansacPrior>,
) -> Option<RansacResult> {
    let s_main = match p.solver {
        MinimalSolver::FivePoint => 5,
        MinimalSolver::EightPoint => 8,
    };
    if valid.len() < s_main.min(if prior.is_some() { 2 } else { s_main }) || valid.len() < 5 {
        return None;
    }
    // With a prior, the two-point sampler drives the termination rule.
    let s_term = if prior.is_some() { 2 } else { s_main };
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
    let mut best: Option<RansacResult> = None;
    let mut needed = p.max_iterations;
    let mut it = 0;
    let mut idx = Vec::with_capacity(8);
    let mut hyps: Vec<Matrix3<f64>> = Vec::with_capacity(12);
    let mut candidates: Vec<(f64, Matrix3<f64>)> = Vec::with_capacity(CANDIDATES + 1);
    while it < needed.min(p.max_iterations) {
        it += 1;
        hyps.clear();
        if valid.len() >= s_main {
            sample(&mut rng, valid, s_main, &mut idx);
            match p.solver {
                MinimalSolver::FivePoint => {
                    let a: [Vector2<f64>; 5] = std::array::from_fn(|k| x0[idx[k]]);
                    let b: [Vector2<f64>; 5] = std::array::from_fn(|k| x1[idx[k]]);
                    hyps.extend(five_point(&a, &b));
                }
                MinimalSolver::EightPoint => {
                    let a: Vec<Vector2<f64>> = idx.iter().map(|&k| x0[k]).collect();
                    let b: Vec<Vector2<f64>> = idx.iter().map(|&k| x1[k]).collect();
                    hyps.extend(eight_point(&a, &b));
                }
            }
            if prior.is_some() || p.direction_gate.is_some() {
                let sample_idx = idx.clone();
                hyps.retain(|e| {
                    best_decomposition(e, x0, x1, &sample_idx).is_some_and(|(r10, t1, _)| {
                        let (r01, c) = to_c0_c1(&r10, &t1);
                        prior.is_none_or(|pr| {
                            rotation_angle_between(&r01, &pr.r_c0_c1) <= pr.gate_rad
                        }) && p.direction_gate.is_none_or(|g| g.admits(&c))
                    })
                });
            }
        }
        if let Some(pr) = prior {
            sample(&mut rng, valid, 2, &mut idx);
            hyps.extend(
                two_point(
                    &pr.r_c0_c1,
                    [&x0[idx[0]], &x0[idx[1]]],
                    [&x1[idx[0]], &x1[idx[1]]],
                )
                .filter(|e| {
                    p.direction_gate.is_none_or(|g| {
                        best_decomposition(e, x0, x1, &idx)
                            .is_some_and(|(r10, t1, _)| g.admits(&to_c0_c1(&r10, &t1).1))
                    })
                }),
            );
        }
        for e in &hyps {
            let (cost, mask, n) = score(e, x0, x1, valid, p.threshold);
            keep_candidate(&mut candidates, cost, e);
            if best.as_ref().is_none_or(|b| cost < b.cost) {
                needed = needed_iterations(
                    p.confidence,
                    n as f64 / valid.len() as f64,
                    s_term,
                    p.max_iterations,
                );
                best = Some(RansacResult {
                    e: *e,
                    inliers: mask,
                    n_inliers: n,
                    cost,
                    iterations: 0,
                    candidates: Vec::new(),
                });
            }
        }
    }
    best.map(|mut b| {
        b.iterations = it;
        b.candidates = candidates;
        b
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iteration_count_matches_the_formula() {
        // 70 % inliers, 5-point, 99.9 %: ln(0.001)/ln(1 − 0.7⁵) = 37.5 → 38.
        assert_eq!(needed_iterations(0.999, 0.7, 5, 10_000), 38);
        assert_eq!(needed_iterations(0.999, 1.0, 5, 10_000), 1);
        assert_eq!(needed_iterations(0.999, 0.0, 5, 500), 500);
    }

    #[test]
    fn candidates_stay_sorted_distinct_and_bounded() {
        let mut list = Vec::new();
        let e = |a: f64| Matrix3::new(0.0, -1.0, a, 1.0, 0.0, 0.0, -a, 0.0, 0.0);
        for (k, a) in [0.0, 0.5, 1.0, 1.5, 2.0, 2.5].iter().enumerate() {
            keep_candidate(&mut list, 10.0 - k as f64, &e(*a));
        }
        // A near-duplicate of the best with a lower cost replaces it, and the same
        // matrix with the opposite sign counts as the same candidate.
        keep_candidate(&mut list, 1.0, &(-e(2.5 + 1e-4)));
        assert_eq!(list.len(), CANDIDATES);
        assert!(list.windows(2).all(|w| w[0].0 <= w[1].0));
        assert_eq!(list[0].0, 1.0);
        assert_eq!(list[1].0, 6.0);
    }
}
