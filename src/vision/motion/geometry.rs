//! Two-view epipolar geometry on normalised image coordinates: the essential
//! matrix from eight or more points (Hartley-normalised linear solve), its
//! projection onto the essential manifold, Sampson error, decomposition into the
//! four (R, t) and the cheirality vote.
//!
//! Convention inside this module (the textbook one): a scene point with camera-0
//! coordinates `p_c0` has camera-1 coordinates `p_c1 = R_c1_c0 p_c0 + t_c1`, and
//! `E = [t_c1]× R_c1_c0`, so that `x1ᵀ E x0 = 0` for homogeneous normalised image
//! points `x0 = (x, y, 1)` in camera 0 and `x1` in camera 1. The public API of
//! [`super`] reports the inverse pose (`R_c0_c1`, camera 1's centre in camera 0);
//! [`to_c0_c1`] converts.

use nalgebra::{Matrix3, SMatrix, SymmetricEigen, Vector2, Vector3};

/// Homogeneous point `(x, y, 1)` from normalised image coordinates.
#[inline]
pub fn homog(x: &Vector2<f64>) -> Vector3<f64> {
    Vector3::new(x.x, x.y, 1.0)
}

/// Sampson distance of one correspondence to `x1ᵀ E x0 = 0`, signed, in normalised
/// image units (first-order geometric distance in the joint 4-D space of both
/// image points; with isotropic image noise σ per coordinate it has variance σ²).
#[inline]
pub fn sampson(e: &Matrix3<f64>, x0: &Vector2<f64>, x1: &Vector2<f64>) -> f64 {
    let h0 = homog(x0);
    let h1 = homog(x1);
    let l1 = e * h0; // epipolar line of x0 in image 1
    let l0 = e.transpose() * h1; // epipolar line of x1 in image 0
    let alg = h1.dot(&l1);
    let g2 = l1.x * l1.x + l1.y * l1.y + l0.x * l0.x + l0.y * l0.y;
    if g2 > 0.0 { alg / g2.sqrt() } else { 0.0 }
}

/// Hartley normalisation: the similarity that moves the centroid to the origin and
/// makes the mean distance √2. Returns `T` with `x̂ = T x` (homogeneous).
pub fn hartley_transform(pts: &[Vector2<f64>]) -> Matrix3<f64> {
    let n = pts.len().max(1) as f64;
    let c = pts.iter().fold(Vector2::zeros(), |a, p| a + p) / n;
    let mean_d = pts.iter().map(|p| (p - c).norm()).sum::<f64>() / n;
    let s = if mean_d > 1e-12 {
        std::f64::consts::SQRT_2 / mean_d
    } else {
        1.0
    };
    Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
}

/// Projection onto the essential manifold: singular values equalised to (1, 1, 0).
pub fn project_to_essential(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Matrix3::zeros();
    };
    u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0)) * v_t
}

/// Normalised eight-point algorithm (the seed's solver) for `E` from `n ≥ 8`
/// correspondences, weighted by `w` (1 when `None`): Hartley normalisation of each
/// image, the linear least-squares solution (smallest eigenvector of `AᵀA`), rank-2
/// enforcement, de-normalisation and the essential projection (singular values
/// (1, 1, 0)). `None` when fewer than 8 points or the solve fails.
pub fn eight_point(x0: &[Vector2<f64>], x1: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    let n = x0.len().min(x1.len());
    if n < 8 {
        return None;
    }
    let t0 = hartley_transform(&x0[..n]);
    let t1 = hartley_transform(&x1[..n]);
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for i in 0..n {
        let a = t0 * homog(&x0[i]);
        let b = t1 * homog(&x1[i]);
        // Row of the constraint b ᵀ F a = 0 in the row-major entries of F.
        let row = [
            b.x * a.x,
            b.x * a.y,
            b.x * a.z,
            b.y * a.x,
            b.y * a.y,
            b.y * a.z,
            b.z * a.x,
            b.z * a.y,
            b.z * a.z,
        ];
        for r in 0..9 {
            for c in r..9 {
                ata[(r, c)] += row[r] * row[c];
            }
        }
    }
    for r in 0..9 {
        for c in 0..r {
            ata[(r, c)] = ata[(c, r)];
        }
    }
    if !ata.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eig = SymmetricEigen::new(ata);
    let k = eig.eigenvalues.imin();
    let f = eig.eigenvectors.column(k);
    let fn_ = Matrix3::new(f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8]);
    // Rank 2.
    let svd = fn_.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let s = svd.singular_values;
    let f2 = u * Matrix3::from_diagonal(&Vector3::new(s[0], s[1], 0.0)) * v_t;
    let e = t1.transpose() * f2 * t0;
    let e = project_to_essential(&e);
    let norm = e.norm();
    (norm > 0.0 && norm.is_finite()).then(|| e / norm)
}

/// The four `(R_c1_c0, t_c1)` factorisations of `E = [t]× R` (|t| = 1).
pub fn decompose(e: &Matrix3<f64>) -> Option<[(Matrix3<f64>, Vector3<f64>); 4]> {
    let svd = e.svd(true, true);
    let (mut u, mut v_t) = (svd.u?, svd.v_t?);
    if u.determinant() < 0.0 {
        u.column_mut(2).neg_mut();
    }
    if v_t.determinant() < 0.0 {
        v_t.row_mut(2).neg_mut();
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let r1 = u * w * v_t;
    let r2 = u * w.transpose() * v_t;
    let t = u.column(2).into_owned();
    Some([(r1, t), (r1, -t), (r2, t), (r2, -t)])
}

/// Depths `(λ0, λ1)` of the midpoint triangulation of one correspondence under
/// `(R_c1_c0, t_c1)`: the point is `λ0 x0` in camera 0 and `λ1 x1` in camera 1.
#[inline]
pub fn triangulate_depths(
    r_c1_c0: &Matrix3<f64>,
    t_c1: &Vector3<f64>,
    x0: &Vector2<f64>,
    x1: &Vector2<f64>,
) -> Option<(f64, f64)> {
    // In camera 0: λ0 d0 ≈ c + λ1 d1 with c = −Rᵀ t (camera 1's centre), d1 = Rᵀ x1.
    let d0 = homog(x0);
    let d1 = r_c1_c0.transpose() * homog(x1);
    let c = -(r_c1_c0.transpose() * t_c1);
    let a = d0.dot(&d0);
    let b = d0.dot(&d1);
    let d = d1.dot(&d1);
    let det = a * d - b * b;
    if det.abs() <= 1e-12 * a * d {
        return None; // parallel rays: no parallax
    }
    let p = d0.dot(&c);
    let q = d1.dot(&c);
    let l0 = (p * d - b * q) / det;
    let l1 = (b * p - a * q) / det;
    Some((l0, l1))
}

/// Number of correspondences (among `idx`) triangulated in front of both cameras.
pub fn cheirality_count(
    r_c1_c0: &Matrix3<f64>,
    t_c1: &Vector3<f64>,
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    idx: impl Iterator<Item = usize>,
) -> usize {
    idx.filter(|&i| {
        matches!(triangulate_depths(r_c1_c0, t_c1, &x0[i], &x1[i]), Some((a, b)) if a > 0.0 && b > 0.0)
    })
    .count()
}

/// The factorisation of `E` with the most correspondences (among `idx`) in front
/// of both cameras (majority vote): `(R_c1_c0, t_c1, votes)`.
pub fn best_decomposition(
    e: &Matrix3<f64>,
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    idx: &[usize],
) -> Option<(Matrix3<f64>, Vector3<f64>, usize)> {
    let cands = decompose(e)?;
    cands
        .iter()
        .map(|(r, t)| (*r, *t, cheirality_count(r, t, x0, x1, idx.iter().copied())))
        .max_by_key(|c| c.2)
}

/// Converts `(R_c1_c0, t_c1)` into `(R_c0_c1, c1_c0)`: the rotation that maps
/// camera-1 coordinates into camera-0 coordinates and camera 1's centre in camera-0
/// coordinates (unit length when `|t_c1| = 1`).
pub fn to_c0_c1(r_c1_c0: &Matrix3<f64>, t_c1: &Vector3<f64>) -> (Matrix3<f64>, Vector3<f64>) {
    let r_c0_c1 = r_c1_c0.transpose();
    (r_c0_c1, -(r_c0_c1 * t_c1))
}

/// `E` (module convention) from the public-API pose: `E = R_c0_c1ᵀ [c1_c0]×` (the
/// sign of `E` is immaterial).
pub fn essential_from_c0_c1(r_c0_c1: &Matrix3<f64>, c1_c0: &Vector3<f64>) -> Matrix3<f64> {
    r_c0_c1.transpose() * c1_c0.cross_matrix()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    type Pose2View = (
        Matrix3<f64>,
        Vector3<f64>,
        Vec<Vector2<f64>>,
        Vec<Vector2<f64>>,
    );

    fn scene() -> Pose2View {
        let r_c0_c1 = *Rotation3::from_euler_angles(0.02, -0.05, 0.03).matrix();
        let c1 = Vector3::new(0.3, -0.1, 1.0).normalize();
        let mut x0 = Vec::new();
        let mut x1 = Vec::new();
        for i in 0..40 {
            let f = i as f64;
            let p0 = Vector3::new(
                (f * 0.37).sin() * 3.0,
                (f * 0.71).cos() * 2.0,
                4.0 + (f * 0.13).sin() * 2.0,
            );
            let p1 = r_c0_c1.transpose() * (p0 - c1);
            x0.push(Vector2::new(p0.x / p0.z, p0.y / p0.z));
            x1.push(Vector2::new(p1.x / p1.z, p1.y / p1.z));
        }
        (r_c0_c1, c1, x0, x1)
    }

    #[test]
    fn eight_point_recovers_exact_essential_and_pose() {
        let (r, c, x0, x1) = scene();
        let e = eight_point(&x0, &x1).expect("solvable");
        for i in 0..x0.len() {
            assert!(sampson(&e, &x0[i], &x1[i]).abs() < 1e-10);
        }
        let e_true = essential_from_c0_c1(&r, &c);
        let e_true = e_true / e_true.norm();
        assert!((e - e_true).norm().min((e + e_true).norm()) < 1e-8);
        let idx: Vec<usize> = (0..x0.len()).collect();
        let (r10, t1, votes) = best_decomposition(&e, &x0, &x1, &idx).expect("decomposes");
        assert_eq!(votes, x0.len());
        let (r01, c1) = to_c0_c1(&r10, &t1);
        assert!((r01 - r).norm() < 1e-8);
        assert!((c1 - c).norm() < 1e-8);
    }

    #[test]
    fn eight_point_needs_eight() {
        let (_, _, x0, x1) = scene();
        assert!(eight_point(&x0[..7], &x1[..7]).is_none());
    }

    #[test]
    fn sampson_equals_distance_for_a_shifted_point() {
        // Pure x-translation: epipolar lines are horizontal rows; moving x1 down by d
        // gives an algebraic residual d and gradient norm √2, so Sampson d/√2.
        let e = essential_from_c0_c1(&Matrix3::identity(), &Vector3::x());
        let d = 0.01;
        let s = sampson(&e, &Vector2::new(0.1, 0.2), &Vector2::new(0.05, 0.2 + d));
        assert!((s.abs() - d / 2f64.sqrt()).abs() < 1e-12);
    }
}
