//! Five-point minimal solver for the essential matrix (Nistér 2004; the
//! action-matrix formulation of Stewénius, Engels & Nistér 2006).
//!
//! Written here rather than taken from kornia-rs: `kornia-3d` 0.2 has a Nistér
//! solver (`pose::essential_5pt`, Apache-2.0), but the crate pulls faer, kiddo,
//! rayon, rand 0.10 and the glam-based `kornia-algebra` types into this nalgebra
//! project for one function, and its RANSAC driver has no hook for a rotation
//! prior or for our Sampson/MSAC scoring. The solver is ~200 lines on nalgebra.
//!
//! Steps (convention `x1ᵀ E x0 = 0`):
//! 1. the 5×9 linear system has a 4-D null space: `E = x X + y Y + z Z + W`;
//! 2. `det E = 0` and `2 E Eᵀ E − tr(E Eᵀ) E = 0` give 10 cubics in `(x, y, z)`;
//! 3. Gauss–Jordan on the 10 cubic monomials expresses each cubic monomial by the
//!    10 monomials of degree ≤ 2, which form a basis of the quotient ring (the 10
//!    solutions generically lie on no common quadric);
//! 4. the 10×10 matrix of multiplication by `x` in that basis has the monomial
//!    vectors of the solutions as right eigenvectors with eigenvalue `x`; for each
//!    real eigenvalue the eigenvector (normalised so that its "1" entry is 1) gives
//!    `y` and `z`.

use nalgebra::{Matrix3, SMatrix, Vector2, linalg::Schur};

/// Monomials in (x, y, z), cubic ones first, then the quotient basis.
const EXP: [(u8, u8, u8); 20] = [
    (3, 0, 0),
    (2, 1, 0),
    (2, 0, 1),
    (1, 2, 0),
    (1, 1, 1),
    (1, 0, 2),
    (0, 3, 0),
    (0, 2, 1),
    (0, 1, 2),
    (0, 0, 3),
    // basis: x², xy, xz, y², yz, z², x, y, z, 1
    (2, 0, 0),
    (1, 1, 0),
    (1, 0, 1),
    (0, 2, 0),
    (0, 1, 1),
    (0, 0, 2),
    (1, 0, 0),
    (0, 1, 0),
    (0, 0, 1),
    (0, 0, 0),
];

/// Index of the monomial `x^a y^b z^c` in [`EXP`] (a + b + c ≤ 3).
const fn mono(a: u8, b: u8, c: u8) -> usize {
    let mut i = 0;
    while i < 20 {
        if EXP[i].0 == a && EXP[i].1 == b && EXP[i].2 == c {
            return i;
        }
        i += 1;
    }
    usize::MAX
}

/// Product table: `PROD[i][j]` is the index of monomial i × monomial j, or 255
/// when the degree exceeds 3.
const PROD: [[u8; 20]; 20] = {
    let mut t = [[255u8; 20]; 20];
    let mut i = 0;
    while i < 20 {
        let mut j = 0;
        while j < 20 {
            let (a, b, c) = (
                EXP[i].0 + EXP[j].0,
                EXP[i].1 + EXP[j].1,
                EXP[i].2 + EXP[j].2,
            );
            if a + b + c <= 3 {
                t[i][j] = mono(a, b, c) as u8;
            }
            j += 1;
        }
        i += 1;
    }
    t
};

type Poly = [f64; 20];

fn mul(p: &Poly, q: &Poly) -> Poly {
    let mut out = [0.0; 20];
    for i in 0..20 {
        if p[i] == 0.0 {
            continue;
        }
        for j in 0..20 {
            if q[j] == 0.0 {
                continue;
            }
            let k = PROD[i][j];
            debug_assert!(k != 255, "degree overflow");
            if k != 255 {
                out[k as usize] += p[i] * q[j];
            }
        }
    }
    out
}

fn add(p: &Poly, q: &Poly) -> Poly {
    let mut out = *p;
    for i in 0..20 {
        out[i] += q[i];
    }
    out
}

fn scale(p: &Poly, s: f64) -> Poly {
    let mut out = *p;
    for v in &mut out {
        *v *= s;
    }
    out
}

/// Up to 10 essential matrices (convention `x1ᵀ E x0 = 0`, unit Frobenius norm)
/// consistent with five correspondences of normalised image points.
pub fn five_point(x0: &[Vector2<f64>; 5], x1: &[Vector2<f64>; 5]) -> Vec<Matrix3<f64>> {
    let mut out = Vec::new();
    // 1. Null space of the 5×9 system (padded to 9×9 for a full V).
    let mut a = SMatrix::<f64, 9, 9>::zeros();
    for i in 0..5 {
        let (p, q) = (x0[i], x1[i]);
        let row = [
            q.x * p.x,
            q.x * p.y,
            q.x,
            q.y * p.x,
            q.y * p.y,
            q.y,
            p.x,
            p.y,
            1.0,
        ];
        for (c, v) in row.iter().enumerate() {
            a[(i, c)] = *v;
        }
    }
    if !a.iter().all(|v| v.is_finite()) {
        return out;
    }
    let svd = a.svd(false, true);
    let Some(v_t) = svd.v_t else { return out };
    // Singular values are sorted decreasingly: rows 5..9 of Vᵀ span the null space.
    let basis: [[f64; 9]; 4] = std::array::from_fn(|k| std::array::from_fn(|j| v_t[(5 + k, j)]));
    // E entries as linear polynomials x X + y Y + z Z + W.
    let lin_x = mono(1, 0, 0);
    let lin_y = mono(0, 1, 0);
    let lin_z = mono(0, 0, 1);
    let one = mono(0, 0, 0);
    let e: [[Poly; 3]; 3] = std::array::from_fn(|r| {
        std::array::from_fn(|c| {
            let k = 3 * r + c;
            let mut p = [0.0; 20];
            p[lin_x] = basis[0][k];
            p[lin_y] = basis[1][k];
            p[lin_z] = basis[2][k];
            p[one] = basis[3][k];
            p
        })
    });
    // 2. Constraints.
    let mut rows: Vec<Poly> = Vec::with_capacity(10);
    let det = {
        let m = |a: usize, b: usize, c: usize, d: usize| {
            add(
                &mul(&e[a][b], &e[c][d]),
                &scale(&mul(&e[a][d], &e[c][b]), -1.0),
            )
        };
        let c0 = mul(&e[0][0], &m(1, 1, 2, 2));
        let c1 = mul(&e[0][1], &m(1, 0, 2, 2));
        let c2 = mul(&e[0][2], &m(1, 0, 2, 1));
        add(&add(&c0, &scale(&c1, -1.0)), &c2)
    };
    rows.push(det);
    let eet: [[Poly; 3]; 3] = std::array::from_fn(|r| {
        std::array::from_fn(|c| {
            let mut p = [0.0; 20];
            for (a, b) in e[r].iter().zip(&e[c]) {
                p = add(&p, &mul(a, b));
            }
            p
        })
    });
    let tr = add(&add(&eet[0][0], &eet[1][1]), &eet[2][2]);
    for eet_r in &eet {
        for c in 0..3 {
            let mut p = [0.0; 20];
            for (a, e_k) in eet_r.iter().zip(&e) {
                p = add(&p, &mul(a, &e_k[c]));
            }
            rows.push(p);
        }
    }
    // 2 E Eᵀ E − tr(E Eᵀ) E = 0, halved: (E Eᵀ E)_rc − ½ tr(E Eᵀ) E_rc.
    for (k, e_rc) in e.iter().flatten().enumerate() {
        rows[1 + k] = add(&rows[1 + k], &scale(&mul(&tr, e_rc), -0.5));
    }
    // 3. Gauss–Jordan: G = C_cubic⁻¹ C_basis.
    let mut c_cub = SMatrix::<f64, 10, 10>::zeros();
    let mut c_bas = SMatrix::<f64, 10, 10>::zeros();
    for (i, p) in rows.iter().enumerate() {
        for j in 0..10 {
            c_cub[(i, j)] = p[j];
            c_bas[(i, j)] = p[10 + j];
        }
    }
    let Some(g) = c_cub.lu().solve(&c_bas) else {
        return out;
    };
    if !g.iter().all(|v| v.is_finite()) {
        return out;
    }
    // 4. Action matrix of multiplication by x on the basis (x², xy, xz, y², yz, z², x, y, z, 1).
    let mut m = SMatrix::<f64, 10, 10>::zeros();
    for (bi, &(a, b, c)) in EXP[10..].iter().enumerate() {
        let k = mono(a + 1, b, c);
        if k < 10 {
            // cubic monomial k = −Σ_j G[k][j] basis_j
            for j in 0..10 {
                m[(bi, j)] = -g[(k, j)];
            }
        } else {
            m[(bi, k - 10)] = 1.0;
        }
    }
    let Some(schur) = Schur::try_new(m, 1e-14, 1000) else {
        return out;
    };
    let eig = schur.complex_eigenvalues();
    for lam in eig.iter() {
        if lam.im.abs() > 1e-8 * (1.0 + lam.re.abs()) {
            continue;
        }
        let x = lam.re;
        // Eigenvector with v[9] = 1 (the constant monomial) by least squares on the
        // 10×9 system (M − x I)[:, 0..9] v = −(M − x I)[:, 9].
        let mut ml = m;
        for i in 0..10 {
            ml[(i, i)] -= x;
        }
        let a9 = ml.fixed_view::<10, 9>(0, 0).into_owned();
        let b = -ml.column(9).into_owned();
        let Ok(v) = a9.svd(true, true).solve(&b, 1e-14) else {
            continue;
        };
        let (y, z) = (v[7], v[8]);
        if !(x.is_finite() && y.is_finite() && z.is_finite()) {
            continue;
        }
        let mut em = Matrix3::zeros();
        for k in 0..9 {
            em[(k / 3, k % 3)] = x * basis[0][k] + y * basis[1][k] + z * basis[2][k] + basis[3][k];
        }
        let n = em.norm();
        if n > 0.0 && n.is_finite() {
            out.push(em / n);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::motion::geometry::{essential_from_c0_c1, sampson};
    use nalgebra::{Rotation3, Vector3};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn recovers_the_true_essential_among_its_solutions() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let r = *Rotation3::from_scaled_axis(Vector3::new(
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
            ))
            .matrix();
            let c = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
            .normalize();
            let mut x0 = [Vector2::zeros(); 5];
            let mut x1 = [Vector2::zeros(); 5];
            for i in 0..5 {
                let p0 = Vector3::new(
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-2.0..2.0),
                    rng.random_range(4.0..10.0),
                );
                let p1 = r.transpose() * (p0 - c);
                x0[i] = Vector2::new(p0.x / p0.z, p0.y / p0.z);
                x1[i] = Vector2::new(p1.x / p1.z, p1.y / p1.z);
            }
            let sols = five_point(&x0, &x1);
            assert!(!sols.is_empty() && sols.len() <= 10);
            let e_true = essential_from_c0_c1(&r, &c);
            let e_true = e_true / e_true.norm();
            let best = sols
                .iter()
                .map(|e| (e - e_true).norm().min((e + e_true).norm()))
                .fold(f64::INFINITY, f64::min);
            assert!(best < 1e-6, "best distance {best}");
            for e in &sols {
                for i in 0..5 {
                    assert!(sampson(e, &x0[i], &x1[i]).abs() < 1e-8);
                }
                let mut s: Vec<f64> = e
                    .svd(false, false)
                    .singular_values
                    .iter()
                    .copied()
                    .collect();
                s.sort_by(|a, b| b.total_cmp(a));
                assert!(
                    s[2] < 1e-6 && (s[0] - s[1]).abs() < 1e-4,
                    "singular values {s:?}"
                );
            }
        }
    }

    #[test]
    fn garbage_input_gives_no_solutions_not_nan() {
        let x = [Vector2::new(f64::NAN, 0.0); 5];
        assert!(five_point(&x, &x).is_empty());
        let z = [Vector2::zeros(); 5];
        assert!(
            five_point(&z, &z)
                .iter()
                .all(|e| e.iter().all(|v| v.is_finite()))
        );
    }
}
