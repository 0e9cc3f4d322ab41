//! The one owner of the error-state covariance `P`. Every other module asks it:
//! propagation with a block-sparse transition, Joseph-form updates, the reset after
//! feedback, and the health check. Nothing here allocates.

use super::layout::{ATT, CLONE_POS, N, StateMatrix, StateVector};
use crate::attitude::skew;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// The continuous-time error dynamics δẋ = F δx + G w in block-sparse form: a few dense
/// 3×3 blocks and some scaled identity (first-order Gauss–Markov) blocks, plus the
/// diagonal white-noise spectral densities of G w.
#[derive(Debug, Clone)]
pub struct ErrorDynamics {
    /// Dense blocks (row offset, column offset, block).
    pub blocks: [(usize, usize, Matrix3<f64>); 12],
    /// Diagonal blocks `−I/τ` (offset, 1/τ): the IMU-error Gauss–Markov states and the
    /// receiver's correlated error.
    pub decays: [(usize, f64); 5],
    /// Power spectral density of the process noise on each state (diagonal of G Q Gᵀ).
    pub psd: StateVector,
}

impl ErrorDynamics {
    /// F as a dense matrix (for checks; the filter itself never builds it).
    pub fn to_dense(&self) -> StateMatrix {
        let mut m = StateMatrix::zeros();
        for (r, c, b) in &self.blocks {
            let mut v = m.fixed_view_mut::<3, 3>(*r, *c);
            v += b;
        }
        for (o, inv_tau) in &self.decays {
            for k in 0..3 {
                m[(o + k, o + k)] -= inv_tau;
            }
        }
        m
    }
}

/// A linearised measurement `δz = H δx + v`, `v ~ N(0, R)`, where δz is the predicted
/// minus the measured value.
#[derive(Debug, Clone)]
pub struct Measurement<const M: usize> {
    pub dz: SVector<f64, M>,
    pub h: SMatrix<f64, M, N>,
    pub r: SMatrix<f64, M, M>,
}

/// What an update did: the normalised innovation squared and, if applied, the
/// estimated error state to feed back.
#[derive(Debug, Clone, Copy)]
pub struct UpdateResult {
    /// Normalised innovation squared δzᵀ S⁻¹ δz.
    pub nis: f64,
    /// Error-state estimate; `None` when the gate rejected the measurement.
    pub dx: Option<StateVector>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CovarianceFault {
    #[error("covariance has a non-finite entry at ({0}, {1})")]
    NotFinite(usize, usize),
    #[error("variance of state {0} is not positive: {1:e}")]
    NonPositiveVariance(usize, f64),
    #[error("covariance is not symmetric at ({0}, {1}): {2:e}")]
    Asymmetric(usize, usize, f64),
    #[error("covariance is not positive definite (Cholesky failed)")]
    NotPositiveDefinite,
    #[error("innovation covariance is singular")]
    SingularInnovation,
}

#[derive(Debug, Clone)]
pub struct Covariance {
    p: StateMatrix,
}

impl Covariance {
    /// A diagonal covariance from the 1σ of each state.
    pub fn from_sigmas(sigma: &StateVector) -> Self {
        Self {
            p: StateMatrix::from_diagonal(&sigma.component_mul(sigma)),
        }
    }

    /// Read-only view for diagnostics and output.
    pub fn matrix(&self) -> &StateMatrix {
        &self.p
    }

    /// 1σ of the three states starting at `offset`.
    pub fn sigma3(&self, offset: usize) -> Vector3<f64> {
        Vector3::new(
            self.p[(offset, offset)].max(0.0).sqrt(),
            self.p[(offset + 1, offset + 1)].max(0.0).sqrt(),
            self.p[(offset + 2, offset + 2)].max(0.0).sqrt(),
        )
    }

    /// A 3×3 block of P.
    pub fn block3(&self, row: usize, col: usize) -> Matrix3<f64> {
        self.p.fixed_view::<3, 3>(row, col).into_owned()
    }

    /// P ← Φ P Φᵀ + Q_d with Φ = I + F·dt and Q_d = G Q Gᵀ·dt, exploiting the sparsity
    /// of F (the dense product would cost four times as much).
    ///
    /// When every dense block of F sits in the navigation rows (position, velocity,
    /// attitude) and every decay in the IMU-error rows, as [`super::process`] builds it,
    /// the structured path [`propagate_structured`] is taken; otherwise the general
    /// block-sparse one. Both compute P + (FP + PFᵀ)·dt + FPFᵀ·dt² + Q_d and differ only
    /// in round-off.
    pub fn propagate(&mut self, f: &ErrorDynamics, dt: f64) {
        match structured_decays(f) {
            Some(d) => propagate_structured(&mut self.p, f, &d, dt),
            None => self.propagate_general(f, dt),
        }
    }

    /// The general block-sparse propagation (any placement of blocks and decays).
    fn propagate_general(&mut self, f: &ErrorDynamics, dt: f64) {
        let fp = sparse_left_multiply(f, &self.p);
        let fpt = fp.transpose();
        let fpft = sparse_left_multiply(f, &fpt);
        self.p += (fp + fpt) * dt + fpft * (dt * dt);
        for i in 0..N {
            self.p[(i, i)] += f.psd[i] * dt;
        }
        self.symmetrize();
    }

    /// Innovation covariance S = H P Hᵀ + R and the NIS of `m`, without updating.
    pub fn innovation<const M: usize>(
        &self,
        m: &Measurement<M>,
    ) -> Option<(SMatrix<f64, M, M>, f64)> {
        let s = m.h * self.p * m.h.transpose() + m.r;
        let chol = s.cholesky()?;
        let nis = m.dz.dot(&chol.solve(&m.dz));
        Some((s, nis))
    }

    /// Kalman update in Joseph form, P ← (I−KH) P (I−KH)ᵀ + K R Kᵀ, gated on the NIS
    /// when `gate` is given. Returns the error-state estimate to feed back.
    pub fn update<const M: usize>(
        &mut self,
        m: &Measurement<M>,
        gate: Option<f64>,
    ) -> Result<UpdateResult, CovarianceFault> {
        let ph_t = self.p * m.h.transpose();
        let s = m.h * ph_t + m.r;
        let chol = s.cholesky().ok_or(CovarianceFault::SingularInnovation)?;
        let nis = m.dz.dot(&chol.solve(&m.dz));
        // A non-finite innovation (a NaN from a model or a sensor) is refused like a
        // gated one: it would otherwise pass every gate and poison the state.
        if !nis.is_finite() || gate.is_some_and(|g| nis > g) {
            return Ok(UpdateResult { nis, dx: None });
        }
        // K = P Hᵀ S⁻¹, computed as (S⁻¹ H P)ᵀ since S is symmetric.
        let k = chol.solve(&ph_t.transpose()).transpose();
        let ikh = StateMatrix::identity() - k * m.h;
        self.p = ikh * self.p * ikh.transpose() + k * m.r * k.transpose();
        self.symmetrize();
        Ok(UpdateResult {
            nis,
            dx: Some(k * m.dz),
        })
    }

    /// Covariance reset after the attitude correction `dphi` was fed back: the new error
    /// is φ' ≈ (I + ½[φ̂×]) φ − φ̂, so P ← G P Gᵀ with G the identity but for that block
    /// (Sola 2017 §7.2, for a navigation-frame error).
    pub fn reset_attitude(&mut self, dphi: &Vector3<f64>) {
        self.reset_attitude_at(ATT, dphi);
    }

    /// [`Covariance::reset_attitude`] for the attitude block at `offset` (the current
    /// attitude or its clone).
    pub fn reset_attitude_at(&mut self, offset: usize, dphi: &Vector3<f64>) {
        let g = Matrix3::identity() + 0.5 * skew(dphi);
        let rows = g * self.p.fixed_rows::<3>(offset);
        self.p.fixed_rows_mut::<3>(offset).copy_from(&rows);
        let cols = self.p.fixed_columns::<3>(offset) * g.transpose();
        self.p.fixed_columns_mut::<3>(offset).copy_from(&cols);
        self.symmetrize();
    }

    /// Stochastic cloning: the 3-state block at `to` becomes a copy of the block at
    /// `from` (its variance, and its correlations with every state including `from`).
    /// Done when the nominal value of `from` is stored as the clone's.
    pub fn clone_block(&mut self, from: usize, to: usize) {
        for j in 0..N {
            for k in 0..3 {
                self.p[(to + k, j)] = self.p[(from + k, j)];
            }
        }
        for i in 0..N {
            for k in 0..3 {
                self.p[(i, to + k)] = self.p[(i, from + k)];
            }
        }
        for a in 0..3 {
            for b in 0..3 {
                self.p[(to + a, to + b)] = self.p[(from + a, from + b)];
            }
        }
    }

    /// The aligned position came from the receiver, so its error carries the receiver's
    /// correlated error: with the block `bias` (unit-variance g, estimate 0) and
    /// `b = k∘g` per axis, the position error `δr ⊇ k∘ḡ` where ḡ is g averaged over
    /// the fixes used. `var_mean` = var(ḡ)/var(g) and `cov_end` = cov(ḡ, g_now)/var(g)
    /// (both 1 for a single fix). Adds `k² var(ḡ)` to the position variances and sets
    /// the cross-covariance `cov(δr, δg) = −k·cov_end` (δg = ĝ − g = −g). P stays
    /// positive definite when `var_mean ≥ cov_end²` (true of any average).
    pub fn couple_to_receiver_error(
        &mut self,
        pos: usize,
        bias: usize,
        k: &Vector3<f64>,
        var_mean: f64,
        cov_end: f64,
    ) {
        for i in 0..3 {
            let var_g = self.p[(bias + i, bias + i)];
            self.p[(pos + i, pos + i)] += k[i] * k[i] * var_mean * var_g;
            let c = -k[i] * cov_end * var_g;
            self.p[(pos + i, bias + i)] = c;
            self.p[(bias + i, pos + i)] = c;
        }
    }

    /// Scales the covariance of states `range` by `factor` (rows and columns by its
    /// square root, so correlations are kept): the recovery step when measurements
    /// prove the state more uncertain than `P` says.
    pub fn inflate(&mut self, range: std::ops::Range<usize>, factor: f64) {
        let s = factor.max(1.0).sqrt();
        for i in range.clone() {
            for j in 0..N {
                self.p[(i, j)] *= s;
                self.p[(j, i)] *= s;
            }
        }
    }

    /// Adds `q` to the variances of the three states at `offset` (extra process noise,
    /// e.g. for an interval whose IMU data cannot be trusted).
    pub fn add_variance(&mut self, offset: usize, q: f64) {
        for k in 0..3 {
            self.p[(offset + k, offset + k)] += q;
        }
    }

    /// After a failed [`Covariance::check`]: symmetrise, and if P is still not positive
    /// definite (or not finite) fall back to its diagonal with every variance at least
    /// `1e-18`, dropping the correlations: the state is then honestly more uncertain.
    pub fn repair(&mut self) {
        self.symmetrize();
        if self.p.iter().all(|v| v.is_finite()) && self.check().is_ok() {
            return;
        }
        let d = StateVector::from_fn(|i, _| {
            let v = self.p[(i, i)];
            if v.is_finite() {
                v.abs().max(1e-18)
            } else {
                1.0
            }
        });
        self.p = StateMatrix::from_diagonal(&d);
    }

    /// Finite, symmetric, positive variances and positive definite.
    pub fn check(&self) -> Result<(), CovarianceFault> {
        for i in 0..N {
            for j in 0..N {
                let v = self.p[(i, j)];
                if !v.is_finite() {
                    return Err(CovarianceFault::NotFinite(i, j));
                }
                let asym = (v - self.p[(j, i)]).abs();
                if asym > 1e-9 * (self.p[(i, i)] * self.p[(j, j)]).sqrt().max(1e-300) {
                    return Err(CovarianceFault::Asymmetric(i, j, asym));
                }
            }
            if self.p[(i, i)] <= 0.0 {
                return Err(CovarianceFault::NonPositiveVariance(i, self.p[(i, i)]));
            }
        }
        // The clone is an exact copy of the current position and attitude errors right
        // after cloning, so P is singular there by construction; definiteness is
        // checked on the states before it, the clone's block on its own.
        let core = self.p.fixed_view::<CLONE_POS, CLONE_POS>(0, 0).into_owned();
        let clone = self
            .p
            .fixed_view::<{ N - CLONE_POS }, { N - CLONE_POS }>(CLONE_POS, CLONE_POS)
            .into_owned();
        (core.cholesky().is_some() && clone.cholesky().is_some())
            .then_some(())
            .ok_or(CovarianceFault::NotPositiveDefinite)
    }

    fn symmetrize(&mut self) {
        for i in 0..N {
            for j in (i + 1)..N {
                let m = 0.5 * (self.p[(i, j)] + self.p[(j, i)]);
                self.p[(i, j)] = m;
                self.p[(j, i)] = m;
            }
        }
    }
}

/// Rows of F that may hold dense blocks in the structured propagation: position,
/// velocity and attitude. The rows below (IMU errors) may only decay.
const NAV_ROWS: usize = ATT + 3;

/// The diagonal of F in the IMU-error rows (`−1/τ`, summed when a row is listed more
/// than once, 0 when not listed) if F has the structure the fast path needs: dense
/// blocks only in rows `0..NAV_ROWS`, decays only in rows `NAV_ROWS..N`.
fn structured_decays(f: &ErrorDynamics) -> Option<[f64; N]> {
    if f.blocks
        .iter()
        .any(|(r, c, _)| r + 3 > NAV_ROWS || c + 3 > N)
    {
        return None;
    }
    let mut d = [0.0; N];
    for (offset, inv_tau) in &f.decays {
        if *offset < NAV_ROWS || offset + 3 > N {
            return None;
        }
        for v in &mut d[*offset..offset + 3] {
            *v -= inv_tau;
        }
    }
    Some(d)
}

/// Φ P Φᵀ + Q_d for an F whose dense blocks are in the navigation rows (n = `NAV_ROWS`)
/// and which is diagonal (`d`) below them:
///
/// ```text
/// F = [ A ]  (n × N, block-sparse)        G = P Fᵀ:  G[:, r] = P A[r, :]ᵀ   (r < n)
///     [ D ]  (diagonal d_i, i ≥ n)                  G[:, i] = d_i P[:, i]    (i ≥ n)
/// ```
///
/// FP = Gᵀ, and H = F P Fᵀ needs only its n × n top-left block as a product
/// (`A G[:, 0..n]`); every other entry follows from G and d:
/// H[i, r] = H[r, i] = d_i G[i, r] (i ≥ n > r), H[i, j] = d_i d_j P[i, j] (i, j ≥ n).
/// Only the lower triangle is formed and mirrored (the n × n block of H is averaged
/// with its transpose first), which is what symmetrising the full result would give up
/// to round-off. P must be symmetric (the covariance always is).
///
/// Once G and the H block are formed, each new entry P'[i, j] (i ≥ j) needs only the
/// old P[i, j], so P is updated in place.
///
/// Cost: the 21 × n product P Aᵀ plus the n × n block of A G, as column operations on
/// contiguous columns of the column-major P: about a third of the flops of the general
/// path, no 21 × 21 temporaries, no transposes.
fn propagate_structured(p: &mut StateMatrix, f: &ErrorDynamics, d: &[f64; N], dt: f64) {
    const NR: usize = NAV_ROWS;
    let (cols, _) = p.as_slice().as_chunks::<N>();
    // G[:, r] for the navigation rows r of F.
    let mut g = [[0.0; N]; NR];
    for (r0, c0, b) in &f.blocks {
        let (p0, p1, p2) = (&cols[*c0], &cols[c0 + 1], &cols[c0 + 2]);
        for rr in 0..3 {
            let (a0, a1, a2) = (b[(rr, 0)], b[(rr, 1)], b[(rr, 2)]);
            let gr = &mut g[r0 + rr];
            // One pass per block row; rows with a single non-zero (identity blocks, most
            // of ∂θ̇/∂v) take the one-column form.
            match (a0 != 0.0, a1 != 0.0, a2 != 0.0) {
                (false, false, false) => {}
                (true, false, false) => gr.iter_mut().zip(p0).for_each(|(x, p)| *x += a0 * p),
                (false, true, false) => gr.iter_mut().zip(p1).for_each(|(x, p)| *x += a1 * p),
                (false, false, true) => gr.iter_mut().zip(p2).for_each(|(x, p)| *x += a2 * p),
                _ => {
                    for i in 0..N {
                        gr[i] += a0 * p0[i] + a1 * p1[i] + a2 * p2[i];
                    }
                }
            }
        }
    }
    // Top-left block of H = A G: h[r][a] = H[a, r] for a, r < n.
    let mut h = [[0.0; NR]; NR];
    for (r0, c0, b) in &f.blocks {
        for (r, gr) in g.iter().enumerate() {
            for rr in 0..3 {
                let mut acc = 0.0;
                for k in 0..3 {
                    acc += b[(rr, k)] * gr[c0 + k];
                }
                h[r][r0 + rr] += acc;
            }
        }
    }
    let dt2 = dt * dt;
    let (cols, _) = p.as_mut_slice().as_chunks_mut::<N>();
    // Columns j < n, rows i ≥ j.
    for (j, (pj, gj)) in cols.iter_mut().zip(&g).enumerate() {
        for i in j..NR {
            let s = gj[i] + g[i][j];
            let hij = 0.5 * (h[j][i] + h[i][j]);
            pj[i] += s * dt + hij * dt2;
        }
        for i in NR..N {
            // G[j, i] = d_i P[j, i] = d_i P[i, j]; H[i, j] = d_i G[i, j].
            let s = gj[i] + d[i] * pj[i];
            pj[i] += s * dt + d[i] * gj[i] * dt2;
        }
    }
    // Columns j ≥ n, rows i ≥ j: Φ is diagonal there.
    for (j, pj) in cols.iter_mut().enumerate().skip(NR) {
        for i in j..N {
            let s = (d[j] + d[i]) * pj[i];
            pj[i] += s * dt + d[i] * d[j] * pj[i] * dt2;
        }
    }
    for i in 0..N {
        p[(i, i)] += f.psd[i] * dt;
        for j in 0..i {
            p[(j, i)] = p[(i, j)];
        }
    }
}

/// F · X for the block-sparse F.
fn sparse_left_multiply(f: &ErrorDynamics, x: &StateMatrix) -> StateMatrix {
    let mut out = StateMatrix::zeros();
    for (r, c, b) in &f.blocks {
        let prod = b * x.fixed_rows::<3>(*c);
        let mut dst = out.fixed_rows_mut::<3>(*r);
        dst += prod;
    }
    for (offset, inv_tau) in &f.decays {
        let src = x.fixed_rows::<3>(*offset) * (-inv_tau);
        let mut dst = out.fixed_rows_mut::<3>(*offset);
        dst += src;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn random_dynamics(seed: &[f64]) -> ErrorDynamics {
        let mut it = seed.iter().cycle();
        let mut next = || *it.next().unwrap_or(&0.3);
        let mut blk = || Matrix3::from_fn(|_, _| next());
        let offs = [
            (0, 0),
            (0, 3),
            (3, 0),
            (3, 3),
            (3, 6),
            (3, 12),
            (3, 18),
            (6, 0),
            (6, 3),
            (6, 6),
            (6, 9),
            (6, 15),
        ];
        let blocks = offs.map(|(r, c)| (r, c, blk()));
        ErrorDynamics {
            blocks,
            decays: [
                (9, 0.01),
                (12, 0.02),
                (15, 0.001),
                (18, 0.003),
                (29, 0.0167),
            ],
            psd: StateVector::from_element(1e-6),
        }
    }

    proptest! {
        #[test]
        fn sparse_propagation_equals_dense(seed in prop::collection::vec(-1.0f64..1.0, 40)) {
            let f = random_dynamics(&seed);
            let a = StateMatrix::from_fn(|i, j| seed[(i * 7 + j * 3) % seed.len()] * 0.1);
            let p0 = a * a.transpose() + StateMatrix::identity();
            let mut cov = Covariance { p: p0 };
            let dt = 0.005;
            cov.propagate(&f, dt);
            let phi = StateMatrix::identity() + f.to_dense() * dt;
            let expect = phi * p0 * phi.transpose() + StateMatrix::from_diagonal(&(f.psd * dt));
            prop_assert!((cov.p - expect).norm() < 1e-12 * expect.norm());
        }

        /// The structured fast path and the general block-sparse path agree, and an F
        /// outside the fast path's structure (a block in an IMU-error row, a decay in a
        /// navigation row) still propagates exactly as the dense formula says.
        #[test]
        fn structured_and_general_paths_agree(seed in prop::collection::vec(-1.0f64..1.0, 40)) {
            let f = random_dynamics(&seed);
            prop_assert!(structured_decays(&f).is_some());
            let a = StateMatrix::from_fn(|i, j| seed[(i * 5 + j * 11) % seed.len()] * 0.2);
            let p0 = a * a.transpose() + StateMatrix::identity() * 0.5;
            let dt = 0.005;
            let mut fast = Covariance { p: p0 };
            fast.propagate(&f, dt);
            let mut general = Covariance { p: p0 };
            general.propagate_general(&f, dt);
            prop_assert!((fast.p - general.p).norm() < 1e-14 * general.p.norm());
            prop_assert_eq!(fast.p, fast.p.transpose());

            let mut odd = f.clone();
            odd.blocks[11].0 = 9;
            odd.decays[0].0 = 3;
            prop_assert!(structured_decays(&odd).is_none());
            let mut cov = Covariance { p: p0 };
            cov.propagate(&odd, dt);
            let phi = StateMatrix::identity() + odd.to_dense() * dt;
            let expect = phi * p0 * phi.transpose() + StateMatrix::from_diagonal(&(odd.psd * dt));
            prop_assert!((cov.p - expect).norm() < 1e-12 * expect.norm());
        }

        #[test]
        fn joseph_update_keeps_p_symmetric_positive_definite(seed in prop::collection::vec(-1.0f64..1.0, 64)) {
            let a = StateMatrix::from_fn(|i, j| seed[(i * 5 + j) % seed.len()]);
            let mut cov = Covariance { p: a * a.transpose() + StateMatrix::identity() * 1e-3 };
            let h = SMatrix::<f64, 3, N>::from_fn(|i, j| seed[(i * 11 + j * 2) % seed.len()]);
            let m = Measurement { dz: Vector3::new(seed[0], seed[1], seed[2]), h, r: Matrix3::identity() * 1e-4 };
            let before = cov.p.trace();
            let res = cov.update(&m, None).expect("update");
            prop_assert!(res.dx.is_some());
            prop_assert!(cov.check().is_ok(), "{:?}", cov.check());
            prop_assert!(cov.p.trace() <= before + 1e-12);
        }
    }

    /// A scalar state observed directly: the Joseph update must give the textbook
    /// posterior variance p r/(p + r) and gain p/(p + r).
    #[test]
    fn scalar_update_matches_closed_form() {
        let mut cov = Covariance::from_sigmas(&StateVector::from_element(2.0));
        let mut h = SMatrix::<f64, 1, N>::zeros();
        h[(0, 4)] = 1.0;
        let m = Measurement {
            dz: SVector::<f64, 1>::new(1.5),
            h,
            r: SMatrix::<f64, 1, 1>::new(1.0),
        };
        let res = cov.update(&m, None).expect("update");
        let dx = res.dx.expect("applied");
        assert!((dx[4] - 1.5 * 4.0 / 5.0).abs() < 1e-12);
        assert!((cov.p[(4, 4)] - 4.0 / 5.0).abs() < 1e-12);
        assert!((res.nis - 1.5 * 1.5 / 5.0).abs() < 1e-12);
        assert!((cov.p[(0, 0)] - 4.0).abs() < 1e-12);
    }

    #[test]
    fn gate_rejects_outlier_and_leaves_p_untouched() {
        let mut cov = Covariance::from_sigmas(&StateVector::from_element(1.0));
        let before = cov.p;
        let mut h = SMatrix::<f64, 1, N>::zeros();
        h[(0, 0)] = 1.0;
        let m = Measurement {
            dz: SVector::<f64, 1>::new(10.0),
            h,
            r: SMatrix::<f64, 1, 1>::new(1.0),
        };
        let res = cov.update(&m, Some(10.83)).expect("update");
        assert!(res.dx.is_none());
        assert!((res.nis - 50.0).abs() < 1e-12);
        assert_eq!(cov.p, before);
    }

    /// The attitude reset maps the covariance of φ to that of φ' = (I + ½[φ̂×])φ.
    #[test]
    fn attitude_reset_is_the_first_order_jacobian() {
        let mut cov = Covariance::from_sigmas(&StateVector::from_fn(|i, _| 0.01 * (i + 1) as f64));
        cov.p[(ATT, 0)] = 1e-5;
        cov.p[(0, ATT)] = 1e-5;
        let dphi = Vector3::new(0.01, -0.02, 0.03);
        let mut g = StateMatrix::identity();
        g.fixed_view_mut::<3, 3>(ATT, ATT)
            .copy_from(&(Matrix3::identity() + 0.5 * skew(&dphi)));
        let expect = g * cov.p * g.transpose();
        cov.reset_attitude(&dphi);
        assert!((cov.p - expect).norm() < 1e-15);
        // No correction, no change.
        let before = cov.p;
        cov.reset_attitude(&Vector3::zeros());
        assert_eq!(cov.p, before);
    }

    #[test]
    fn inflation_scales_the_block_and_keeps_correlations() {
        let a = StateMatrix::from_fn(|i, j| ((i * 7 + j * 3) % 11) as f64 * 0.1);
        let mut cov = Covariance {
            p: a * a.transpose() + StateMatrix::identity(),
        };
        let before = cov.p;
        cov.inflate(0..9, 4.0);
        for i in 0..N {
            for j in 0..N {
                let k = [i < 9, j < 9].iter().filter(|x| **x).count();
                let expect = before[(i, j)] * 2f64.powi(k as i32);
                assert!((cov.p[(i, j)] - expect).abs() < 1e-12);
            }
        }
        assert!(cov.check().is_ok());
    }

    #[test]
    fn repair_restores_a_positive_definite_matrix() {
        let mut cov = Covariance::from_sigmas(&StateVector::from_element(1.0));
        cov.p[(2, 5)] = 3.0;
        cov.p[(5, 2)] = 3.0; // |ρ| > 1: not positive definite
        cov.p[(7, 7)] = f64::NAN;
        assert!(cov.check().is_err());
        cov.repair();
        assert!(cov.check().is_ok(), "{:?}", cov.check());
        assert_eq!(cov.p[(7, 7)], 1.0);
    }

    #[test]
    fn check_catches_bad_matrices() {
        let mut cov = Covariance::from_sigmas(&StateVector::from_element(1.0));
        assert!(cov.check().is_ok());
        cov.p[(3, 3)] = -1.0;
        assert!(matches!(
            cov.check(),
            Err(CovarianceFault::NonPositiveVariance(3, _))
        ));
        cov.p[(3, 3)] = 1.0;
        cov.p[(2, 5)] = 0.5;
        assert!(matches!(cov.check(), Err(CovarianceFault::Asymmetric(..))));
        cov.p[(5, 2)] = 0.5;
        cov.p[(2, 5)] = f64::NAN;
        assert!(matches!(cov.check(), Err(CovarianceFault::NotFinite(..))));
    }
}
