//! Models competing with the essential matrix, for degeneracy detection:
//! a pure rotation (bearings related by `R_c0_c1`, fitted by the Kabsch/Wahba SVD
//! solution) and a homography (planar scene), each with a small RANSAC, and
//! Torr's GRIC score for model selection.

use super::geometry::{hartley_transform, homog};
use nalgebra::{Matrix3, SMatrix, SymmetricEigen, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Unit bearing of a normalised image point.
#[inline]
pub fn bearing(x: &Vector2<f64>) -> Vector3<f64> {
    homog(x).normalize()
}

/// Projection of a camera-frame direction to normalised image coordinates (`None`
/// behind or at the image plane's horizon).
#[inline]
pub fn project(p: &Vector3<f64>) -> Option<Vector2<f64>> {
    (p.z > 1e-9).then(|| Vector2::new(p.x / p.z, p.y / p.z))
}

/// Kabsch/Wahba: the rotation `R_c0_c1` minimising `Σ |b0ᵢ − R b1ᵢ|²` over unit
/// bearings of the correspondences `idx`.
pub fn kabsch(x0: &[Vector2<f64>], x1: &[Vector2<f64>], idx: &[usize]) -> Option<Matrix3<f64>> {
    if idx.len() < 2 {
        return None;
    }
    let mut h = Matrix3::zeros();
    for &i in idx {
        h += bearing(&x0[i]) * bearing(&x1[i]).transpose();
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let d = (u * v_t).determinant().signum();
    let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t;
    r.iter().all(|v| v.is_finite()).then_some(r)
}

/// Transfer error `x0 − π(M x1)` of a rotation or homography `M` (maps image 1 to
/// image 0); a large constant when the point maps behind the camera.
#[inline]
pub fn transfer_error(m: &Matrix3<f64>, x0: &Vector2<f64>, x1: &Vector2<f64>) -> f64 {
    let p = m * homog(x1);
    // A homography may have either sign.
    let p = if p.z < 0.0 { -p } else { p };
    match project(&p) {
        Some(q) => (x0 - q).norm(),
        None => 1e3,
    }
}

/// Result of a robust fit of a point-to-point model (rotation or homography).
#[derive(Debug, Clone)]
pub struct PointModel {
    /// The model (maps camera-1 points to camera-0 points).
    pub m: Matrix3<f64>,
    /// Inlier mask over all points.
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub n_inliers: usize,
}

#[allow(clippy::too_many_arguments)] // private helper shared by two public fits
fn fit_robust(
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    valid: &[usize],
    th: f64,
    seed: u64,
    sample_size: usize,
    max_iterations: usize,
    extra: Option<Matrix3<f64>>,
    solve: impl Fn(&[usize]) -> Option<Matrix3<f64>>,
) -> Option<PointModel> {
    if valid.len() < sample_size {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let th2 = th * th;
    let cost_of = |m: &Matrix3<f64>| -> f64 {
        valid
            .iter()
            .map(|&i| transfer_error(m, &x0[i], &x1[i]).powi(2).min(th2))
            .sum()
    };
    let mut best: Option<(f64, Matrix3<f64>)> = extra.map(|m| (cost_of(&m), m));
    let mut needed = max_iterations;
    let mut it = 0;
    let mut idx = Vec::with_capacity(sample_size);
    while it < needed {
        it += 1;
        idx.clear();
        idx.extend(
            rand::seq::index::sample(&mut rng, valid.len(), sample_size)
                .iter()
                .map(|k| valid[k]),
        );
        let Some(m) = solve(&idx) else { continue };
        let c = cost_of(&m);
        if best.as_ref().is_none_or(|b| c < b.0) {
            let n = valid
                .iter()
                .filter(|&&i| transfer_error(&m, &x0[i], &x1[i]) < th)
                .count();
            needed = super::ransac::needed_iterations(
                0.999,
                n as f64 / valid.len() as f64,
                sample_size,
                max_iterations,
            );
            best = Some((c, m));
        }
    }
    let (_, mut m) = best?;
    // Least-squares refit on the inliers (twice: inliers may grow).
    for _ in 0..2 {
        let inl: Vec<usize> = valid
            .iter()
            .copied()
            .filter(|&i| transfer_error(&m, &x0[i], &x1[i]) < th)
            .collect();
        if inl.len() < sample_size {
            break;
        }
        match solve(&inl) {
            Some(m2) if cost_of(&m2) <= cost_of(&m) => m = m2,
            _ => break,
        }
    }
    let mut inliers = vec![false; x0.len()];
    let mut n_inliers = 0;
    for &i in valid {
        if transfer_error(&m, &x0[i], &x1[i]) < th {
            inliers[i] = true;
            n_inliers += 1;
        }
    }
    Some(PointModel {
        m,
        inliers,
        n_inliers,
    })
}

/// Pure-rotation model `x0 ∝ R_c0_c1 x1` by RANSAC on 2-point Kabsch samples and a
/// Kabsch refit on the inliers; `th` bounds the transfer error. `prior` (when an
/// IMU predicts the rotation) is scored as an extra hypothesis.
pub fn fit_rotation(
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    valid: &[usize],
    th: f64,
    seed: u64,
    prior: Option<Matrix3<f64>>,
) -> Option<PointModel> {
    fit_robust(x0, x1, valid, th, seed, 2, 200, prior, |idx| {
        kabsch(x0, x1, idx)
    })
}

/// Homography `x0 ∝ H x1` by normalised DLT (Hartley normalisation, smallest
/// eigenvector of `AᵀA`); `n ≥ 4`.
pub fn homography_dlt(
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    idx: &[usize],
) -> Option<Matrix3<f64>> {
    if idx.len() < 4 {
        return None;
    }
    let p0: Vec<Vector2<f64>> = idx.iter().map(|&i| x0[i]).collect();
    let p1: Vec<Vector2<f64>> = idx.iter().map(|&i| x1[i]).collect();
    let t0 = hartley_transform(&p0);
    let t1 = hartley_transform(&p1);
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (a, b) in p0.iter().zip(&p1) {
        let u = t0 * homog(a);
        let v = t1 * homog(b);
        // u × (H v) = 0: two independent rows.
        let r1 = [
            0.0,
            0.0,
            0.0,
            -u.z * v.x,
            -u.z * v.y,
            -u.z * v.z,
            u.y * v.x,
            u.y * v.y,
            u.y * v.z,
        ];
        let r2 = [
            u.z * v.x,
            u.z * v.y,
            u.z * v.z,
            0.0,
            0.0,
            0.0,
            -u.x * v.x,
            -u.x * v.y,
            -u.x * v.z,
        ];
        for row in [r1, r2] {
            for r in 0..9 {
                for c in 0..9 {
                    ata[(r, c)] += row[r] * row[c];
                }
            }
        }
    }
    if !ata.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eig = SymmetricEigen::new(ata);
    let h = eig.eigenvectors.column(eig.eigenvalues.imin());
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let t0_inv = t0.try_inverse()?;
    let hm = t0_inv * hn * t1;
    let n = hm.norm();
    (n > 0.0 && n.is_finite()).then(|| hm / n)
}

/// Homography by RANSAC on 4-point DLT samples and a DLT refit on the inliers.
pub fn fit_homography(
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    valid: &[usize],
    th: f64,
    seed: u64,
) -> Option<PointModel> {
    fit_robust(x0, x1, valid, th, seed, 4, 300, None, |idx| {
        homography_dlt(x0, x1, idx)
    })
}

/// Torr's Geometric Robust Information Criterion (lower is better) for a model of
/// manifold dimension `d` with `k` parameters on `n` correspondences in the 4-D
/// joint image space: `Σ min(eᵢ²/σ², λ3 (4 − d)) + λ1 d n + λ2 k` with `λ1 = ln 4`,
/// `λ2 = ln 4n`, `λ3 = 2`. `e2_over_sigma2` holds `eᵢ²/σ²` (squared distances
/// to the model manifold in the joint space, over the noise variance).
pub fn gric(e2_over_sigma2: impl Iterator<Item = f64>, n: usize, d: usize, k: usize) -> f64 {
    let cap = 2.0 * (4 - d) as f64;
    let data: f64 = e2_over_sigma2.map(|v| v.min(cap)).sum();
    let nf = n as f64;
    data + 4f64.ln() * d as f64 * nf + (4.0 * nf).ln() * k as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn kabsch_recovers_a_rotation_exactly() {
        let r = *Rotation3::from_euler_angles(0.1, -0.2, 0.05).matrix();
        let mut x0 = Vec::new();
        let mut x1 = Vec::new();
        for i in 0..20 {
            let f = i as f64;
            let b1 = Vector3::new((f * 0.3).sin() * 0.4, (f * 0.7).cos() * 0.3, 1.0);
            let b0 = r * b1;
            x1.push(Vector2::new(b1.x / b1.z, b1.y / b1.z));
            x0.push(Vector2::new(b0.x / b0.z, b0.y / b0.z));
        }
        let idx: Vec<usize> = (0..20).collect();
        let est = kabsch(&x0, &x1, &idx).expect("fits");
        assert!((est - r).norm() < 1e-12);
        let h = homography_dlt(&x0, &x1, &idx).expect("fits");
        let h = h / h[(2, 2)] * r[(2, 2)];
        assert!((h - r).norm() < 1e-9, "{h} vs {r}");
    }

    #[test]
    fn gric_prefers_the_simpler_model_when_fits_are_equal() {
        let n = 100;
        let g_e = gric(std::iter::repeat_n(1.0, n), n, 3, 5);
        let g_r = gric(std::iter::repeat_n(2.0, n), n, 2, 3);
        assert!(g_r < g_e);
        // A rotation that fits nothing loses.
        let g_r_bad = gric(std::iter::repeat_n(100.0, n), n, 2, 3);
        assert!(g_r_bad > g_e);
    }
}
