//! The one owner of the error-state covariance `P`. Every other module asks it:
//! propagation with a block-sparse transition, Joseph-form updates, the reset after
//! feedback, cloning, and the health check. `P` is sized by the run's [`Layout`]
//! (allocated once); nothing here allocates after that.

use super::layout::{Block, Layout, MAX_STATES, NAV, StateVector};
use crate::attitude::skew;
use nalgebra::{DMatrix, Matrix3, SMatrix, SVector, Vector3};

/// The continuous-time error dynamics δẋ = F δx + G w in block-sparse form, over
/// blocks rather than offsets (a block the layout lacks is skipped): a few dense 3×3
/// blocks, some scaled identity (first-order Gauss–Markov) blocks, and the white-noise
/// spectral densities of G w per block.
#[derive(Debug, Clone)]
pub struct ErrorDynamics {
    /// Dense blocks (row block, column block, 3×3 block).
    pub blocks: [(Block, Block, Matrix3<f64>); 12],
    /// Diagonal blocks `−I/τ` (block, 1/τ): the IMU-error Gauss–Markov states and the
    /// receiver's correlated error.
    pub decays: [(Block, f64); 5],
    /// Power spectral density of the process noise on each state of a block (diagonal
    /// of G Q Gᵀ, the same for the block's components).
    pub noise: [(Block, f64); 7],
}

impl ErrorDynamics {
    /// F as a dense matrix in `layout` (for checks and the smoother's log; the filter
    /// itself never builds it).
    pub fn to_dense(&self, layout: &Layout) -> DMatrix<f64> {
        let n = layout.n();
        let mut m = DMatrix::zeros(n, n);
        for (r, c, b) in &self.blocks {
            if let (Some(r), Some(c)) = (layout.offset(*r), layout.offset(*c)) {
                let mut v = m.fixed_view_mut::<3, 3>(r, c);
                v += b;
            }
        }
        for (blk, inv_tau) in &self.decays {
            if let Some(o) = layout.offset(*blk) {
                for k in 0..blk.dim() {
                    m[(o + k, o + k)] -= inv_tau;
                }
            }
        }
        m
    }

    /// The diagonal of G Q Gᵀ in `layout`.
    pub fn psd(&self, layout: &Layout) -> StateVector {
        let mut q = StateVector::zeros();
        for (blk, psd) in &self.noise {
            if let Some(o) = layout.offset(*blk) {
                for k in 0..blk.dim() {
                    q[o + k] += psd;
                }
            }
        }
        q
    }
}

/// Blocks one measurement's Jacobian may name at most.
pub const MAX_H_BLOCKS: usize = 10;

/// `H` in block-sparse form: the columns of each block a measurement depends on (a
/// one-state block uses column 0). Measurement models fill it by block; the
/// covariance maps the blocks onto its layout and ignores those it does not estimate.
#[derive(Debug, Clone)]
pub struct Jacobian<const M: usize> {
    entries: [(Block, SMatrix<f64, M, 3>); MAX_H_BLOCKS],
    len: usize,
}

impl<const M: usize> Default for Jacobian<M> {
    fn default() -> Self {
        Self::zeros()
    }
}

impl<const M: usize> Jacobian<M> {
    pub fn zeros() -> Self {
        Self {
            entries: [(Block::Pos, SMatrix::zeros()); MAX_H_BLOCKS],
            len: 0,
        }
    }

    /// The columns of `b`, zero until written.
    ///
    /// # Panics
    /// With more than [`MAX_H_BLOCKS`] distinct blocks: a measurement model's bug.
    pub fn block_mut(&mut self, b: Block) -> &mut SMatrix<f64, M, 3> {
        let i = match self.entries[..self.len].iter().position(|(e, _)| *e == b) {
            Some(i) => i,
            None => {
                assert!(self.len < MAX_H_BLOCKS, "Jacobian: too many blocks");
                self.entries[self.len] = (b, SMatrix::zeros());
                self.len += 1;
                self.len - 1
            }
        };
        &mut self.entries[i].1
    }

    /// Sets the three columns of `b`.
    pub fn set(&mut self, b: Block, cols: &SMatrix<f64, M, 3>) {
        *self.block_mut(b) = *cols;
    }

    /// Sets the one column of a one-state block.
    pub fn set_column(&mut self, b: Block, col: &SVector<f64, M>) {
        self.block_mut(b).column_mut(0).copy_from(col);
    }

    /// The columns of `b`, if written.
    pub fn block(&self, b: Block) -> Option<&SMatrix<f64, M, 3>> {
        self.entries[..self.len]
            .iter()
            .find(|(e, _)| *e == b)
            .map(|(_, m)| m)
    }

    /// Column `k` of block `b` (zero when not written).
    pub fn column(&self, b: Block, k: usize) -> SVector<f64, M> {
        self.block(b)
            .map_or_else(SVector::zeros, |m| m.column(k).into_owned())
    }

    /// Drops block `b` (the measurement no longer depends on it).
    pub fn remove(&mut self, b: Block) {
        if let Some(i) = self.entries[..self.len].iter().position(|(e, _)| *e == b) {
            self.entries.copy_within(i + 1..self.len, i);
            self.len -= 1;
        }
    }

    /// The written blocks.
    pub fn entries(&self) -> &[(Block, SMatrix<f64, M, 3>)] {
        &self.entries[..self.len]
    }

    /// `H · dx` for an error state `dx` of `layout` (blocks it lacks contribute
    /// nothing).
    pub fn apply(&self, layout: &Layout, dx: &StateVector) -> SVector<f64, M> {
        let mut out = SVector::zeros();
        for (b, m) in self.entries() {
            if let Some(o) = layout.offset(*b) {
                for k in 0..b.dim() {
                    out += m.column(k) * dx[o + k];
                }
            }
        }
        out
    }

    /// `H` as a dense M × n matrix in `layout` (tests and diagnostics).
    pub fn dense(&self, layout: &Layout) -> DMatrix<f64> {
        let mut h = DMatrix::zeros(M, layout.n());
        for (b, m) in self.entries() {
            if let Some(o) = layout.offset(*b) {
                for k in 0..b.dim() {
                    h.column_mut(o + k).copy_from(&m.column(k));
                }
            }
        }
        h
    }
}

/// A linearised measurement `δz = H δx + v`, `v ~ N(0, R)`, where δz is the predicted
/// minus the measured value.
#[derive(Debug, Clone)]
pub struct Measurement<const M: usize> {
    pub dz: SVector<f64, M>,
    pub h: Jacobian<M>,
    pub r: SMatrix<f64, M, M>,
}

/// What an update did: the normalised innovation squared and, if applied, the
/// estimated error state to feed back.
#[derive(Debug, Clone, Copy)]
pub struct UpdateResult {
    /// Normalised innovation squared δzᵀ S⁻¹ δz.
    pub nis: f64,
    /// Error-state estimate (the layout's first `n` entries); `None` when the gate
    /// rejected the measurement.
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

/// `P` of one layout: an n × n column-major matrix at the start of a buffer of the
/// widest layout's size. Inline, not on the heap, so that a filter (and every snapshot
/// of the fusion loop) is plain memory: copying one never allocates, even the first
/// time a snapshot slot receives an aligned filter. (nalgebra's matrices are either
/// statically sized or heap-allocated; neither fits a size chosen at run time without
/// allocating, hence this buffer.)
struct Packed {
    data: [f64; MAX_STATES * MAX_STATES],
    n: usize,
}

impl Clone for Packed {
    fn clone(&self) -> Self {
        Self {
            data: self.data,
            n: self.n,
        }
    }

    /// Copies the used n × n only (the fusion loop's snapshots).
    fn clone_from(&mut self, src: &Self) {
        self.n = src.n;
        self.as_mut_slice().copy_from_slice(src.as_slice());
    }
}

impl PartialEq for Packed {
    fn eq(&self, other: &Self) -> bool {
        self.n == other.n && self.as_slice() == other.as_slice()
    }
}

impl std::fmt::Debug for Packed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.view())
    }
}

impl std::ops::Index<(usize, usize)> for Packed {
    type Output = f64;
    fn index(&self, (i, j): (usize, usize)) -> &f64 {
        &self.data[j * self.n + i]
    }
}

impl std::ops::IndexMut<(usize, usize)> for Packed {
    fn index_mut(&mut self, (i, j): (usize, usize)) -> &mut f64 {
        &mut self.data[j * self.n + i]
    }
}

impl Packed {
    fn zeros(n: usize) -> Self {
        Self {
            data: [0.0; MAX_STATES * MAX_STATES],
            n,
        }
    }

    fn as_slice(&self) -> &[f64] {
        &self.data[..self.n * self.n]
    }

    fn as_mut_slice(&mut self) -> &mut [f64] {
        let n = self.n;
        &mut self.data[..n * n]
    }

    fn view(&self) -> nalgebra::DMatrixView<'_, f64> {
        nalgebra::DMatrixView::from_slice(self.as_slice(), self.n, self.n)
    }

    fn block3(&self, r: usize, c: usize) -> Matrix3<f64> {
        Matrix3::from_fn(|i, j| self[(r + i, c + j)])
    }

    fn set_block3(&mut self, r: usize, c: usize, m: &Matrix3<f64>) {
        for i in 0..3 {
            for j in 0..3 {
                self[(r + i, c + j)] = m[(i, j)];
            }
        }
    }

    fn from_dmatrix(m: &DMatrix<f64>) -> Self {
        let mut p = Self::zeros(m.nrows());
        p.as_mut_slice().copy_from_slice(m.as_slice());
        p
    }
}

/// The error-state covariance of one [`Layout`].
#[derive(Debug)]
pub struct Covariance {
    layout: Layout,
    p: Packed,
}

impl Clone for Covariance {
    fn clone(&self) -> Self {
        Self {
            layout: self.layout,
            p: self.p.clone(),
        }
    }

    fn clone_from(&mut self, src: &Self) {
        self.layout = src.layout;
        self.p.clone_from(&src.p);
    }
}

/// A 3-column block of H resolved onto the layout: (offset, width, columns).
type Resolved<'a, const M: usize> = (usize, usize, &'a SMatrix<f64, M, 3>);

impl Covariance {
    /// A diagonal covariance from the 1σ of each state (the first `layout.n()`
    /// entries of `sigma`).
    pub fn from_sigmas(layout: Layout, sigma: &StateVector) -> Self {
        let n = layout.n();
        let mut p = Packed::zeros(n);
        for i in 0..n {
            p[(i, i)] = sigma[i] * sigma[i];
        }
        Self { layout, p }
    }

    /// `P` given in full (tests and tools; it must be symmetric positive definite).
    pub fn from_matrix(layout: Layout, p: &DMatrix<f64>) -> Self {
        assert_eq!(p.nrows(), layout.n(), "covariance size");
        Self {
            layout,
            p: Packed::from_dmatrix(p),
        }
    }

    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Read-only view for diagnostics and output (indices from [`Self::layout`]).
    pub fn matrix(&self) -> nalgebra::DMatrixView<'_, f64> {
        self.p.view()
    }

    /// 1σ of the (up to three) states of `b`; zero when `b` is not estimated.
    pub fn sigma3(&self, b: Block) -> Vector3<f64> {
        let mut s = Vector3::zeros();
        if let Some(o) = self.layout.offset(b) {
            for k in 0..b.dim() {
                s[k] = self.p[(o + k, o + k)].max(0.0).sqrt();
            }
        }
        s
    }

    /// 1σ of a one-state block; zero when it is not estimated.
    pub fn sigma1(&self, b: Block) -> f64 {
        self.sigma3(b).x
    }

    /// The 3×3 block of P between `row` and `col` (zero when either is absent).
    pub fn block3(&self, row: Block, col: Block) -> Matrix3<f64> {
        match (self.layout.offset(row), self.layout.offset(col)) {
            (Some(r), Some(c)) => self.p.block3(r, c),
            _ => Matrix3::zeros(),
        }
    }

    /// Sets the 3×3 block between `row` and `col` and its transpose (alignment
    /// correlations); nothing when either is absent.
    pub fn set_block3(&mut self, row: Block, col: Block, m: &Matrix3<f64>) {
        if let (Some(r), Some(c)) = (self.layout.offset(row), self.layout.offset(col)) {
            self.p.set_block3(r, c, m);
            self.p.set_block3(c, r, &m.transpose());
        }
    }

    /// P ← Φ P Φᵀ + Q_d with Φ = I + F·dt and Q_d = G Q Gᵀ·dt, exploiting the sparsity
    /// of F (see [`propagate_structured`]). Dense blocks of F must sit in the
    /// navigation rows (position, velocity, attitude) and decays below them, as
    /// [`super::process`] builds it; any other F takes the general (allocating,
    /// offline) path.
    pub fn propagate(&mut self, f: &ErrorDynamics, dt: f64) {
        match structured_decays(f, &self.layout) {
            Some(d) => propagate_structured(&mut self.p, &self.layout, f, &d, dt),
            None => self.propagate_general(f, dt),
        }
    }

    /// The general path: Φ P Φᵀ + Q_d from the dense F.
    fn propagate_general(&mut self, f: &ErrorDynamics, dt: f64) {
        let n = self.layout.n();
        let phi = DMatrix::identity(n, n) + f.to_dense(&self.layout) * dt;
        let q = f.psd(&self.layout);
        let mut p = &phi * self.p.view() * phi.transpose();
        for i in 0..n {
            p[(i, i)] += q[i] * dt;
        }
        self.p = Packed::from_dmatrix(&p);
        self.symmetrize();
    }

    /// The blocks of `h` this layout estimates, with their offsets.
    fn resolve<'a, const M: usize>(
        &self,
        h: &'a Jacobian<M>,
    ) -> ([Resolved<'a, M>; MAX_H_BLOCKS], usize) {
        const { assert!(M > 0) };
        let mut out: [Resolved<'a, M>; MAX_H_BLOCKS] = [(0, 0, &h.entries[0].1); MAX_H_BLOCKS];
        let mut len = 0;
        for (b, m) in h.entries() {
            if let Some(o) = self.layout.offset(*b) {
                out[len] = (o, b.dim(), m);
                len += 1;
            }
        }
        (out, len)
    }

    /// P Hᵀ (n × M, in the first n rows) and S = H P Hᵀ + R.
    fn innovation_parts<const M: usize>(
        &self,
        m: &Measurement<M>,
    ) -> (SMatrix<f64, MAX_STATES, M>, SMatrix<f64, M, M>) {
        let n = self.layout.n();
        let (cols, len) = self.resolve(&m.h);
        let p = self.p.as_slice();
        let mut ph = SMatrix::<f64, MAX_STATES, M>::zeros();
        for (off, w, hb) in &cols[..len] {
            for k in 0..*w {
                let pc = &p[(off + k) * n..(off + k + 1) * n];
                for r in 0..M {
                    let hv = hb[(r, k)];
                    if hv != 0.0 {
                        let out = &mut ph.column_mut(r);
                        for (i, pv) in pc.iter().enumerate() {
                            out[i] += pv * hv;
                        }
                    }
                }
            }
        }
        let mut s = m.r;
        for (off, w, hb) in &cols[..len] {
            for k in 0..*w {
                for r in 0..M {
                    let hv = hb[(r, k)];
                    if hv != 0.0 {
                        for c in 0..M {
                            s[(r, c)] += hv * ph[(off + k, c)];
                        }
                    }
                }
            }
        }
        // Exactly symmetric for the Cholesky (the products differ in round-off only).
        let s = (s + s.transpose()) * 0.5;
        (ph, s)
    }

    /// Innovation covariance S = H P Hᵀ + R and the NIS of `m`, without updating.
    pub fn innovation<const M: usize>(
        &self,
        m: &Measurement<M>,
    ) -> Option<(SMatrix<f64, M, M>, f64)> {
        let (_, s) = self.innovation_parts(m);
        let chol = s.cholesky()?;
        let nis = m.dz.dot(&chol.solve(&m.dz));
        Some((s, nis))
    }

    /// Kalman update in Joseph form, P ← (I−KH) P (I−KH)ᵀ + K R Kᵀ, gated on the NIS
    /// when `gate` is given. Returns the error-state estimate to feed back.
    ///
    /// The Joseph form is evaluated as its exact expansion
    /// `P − K (PHᵀ)ᵀ − (PHᵀ) Kᵀ + K S Kᵀ` (S = HPHᵀ + R), which holds for any gain K,
    /// so it keeps the Joseph form's insensitivity to round-off in K, at O(n² M) and
    /// without an n × n product.
    pub fn update<const M: usize>(
        &mut self,
        m: &Measurement<M>,
        gate: Option<f64>,
    ) -> Result<UpdateResult, CovarianceFault> {
        let n = self.layout.n();
        let (ph, s) = self.innovation_parts(m);
        let chol = s.cholesky().ok_or(CovarianceFault::SingularInnovation)?;
        let nis = m.dz.dot(&chol.solve(&m.dz));
        // A non-finite innovation (a NaN from a model or a sensor) is refused like a
        // gated one: it would otherwise pass every gate and poison the state.
        if !nis.is_finite() || gate.is_some_and(|g| nis > g) {
            return Ok(UpdateResult { nis, dx: None });
        }
        let s_inv = chol.inverse();
        let k = ph * s_inv;
        let ks = k * s;
        let mut dx = StateVector::zeros();
        for i in 0..n {
            dx[i] = k.row(i).dot(&m.dz.transpose());
        }
        let p = self.p.as_mut_slice();
        for j in 0..n {
            let (kj, phj) = (k.row(j), ph.row(j));
            for i in j..n {
                let mut d = 0.0;
                for r in 0..M {
                    d += -k[(i, r)] * phj[r] - ph[(i, r)] * kj[r] + ks[(i, r)] * kj[r];
                }
                p[j * n + i] += d;
                p[i * n + j] = p[j * n + i];
            }
        }
        Ok(UpdateResult { nis, dx: Some(dx) })
    }

    /// Covariance reset after an attitude-type correction `dphi` of block `b` was fed
    /// back (the attitude, the clone's, a mounting): the new error is
    /// φ' ≈ (I + ½[φ̂×]) φ − φ̂, so P ← G P Gᵀ with G the identity but for that block
    /// (Sola 2017 §7.2). Nothing when `b` is absent.
    pub fn reset_attitude_at(&mut self, b: Block, dphi: &Vector3<f64>) {
        let Some(o) = self.layout.offset(b) else {
            return;
        };
        let n = self.layout.n();
        let g = Matrix3::identity() + 0.5 * skew(dphi);
        // Rows of the block (every column), then the block's own columns by symmetry.
        for j in 0..n {
            let v = g * Vector3::new(self.p[(o, j)], self.p[(o + 1, j)], self.p[(o + 2, j)]);
            for k in 0..3 {
                self.p[(o + k, j)] = v[k];
            }
        }
        let own = self.p.block3(o, o) * g.transpose();
        for j in 0..n {
            if !(o..o + 3).contains(&j) {
                for k in 0..3 {
                    self.p[(j, o + k)] = self.p[(o + k, j)];
                }
            }
        }
        let own = (own + own.transpose()) * 0.5;
        self.p.set_block3(o, o, &own);
    }

    /// Stochastic cloning: block `to` becomes a copy of block `from` (its variance, and
    /// its correlations with every state including `from`). Done when the nominal
    /// value of `from` is stored as the clone's.
    pub fn clone_block(&mut self, from: Block, to: Block) {
        let (Some(f), Some(t)) = (self.layout.offset(from), self.layout.offset(to)) else {
            return;
        };
        let n = self.layout.n();
        for j in 0..n {
            for k in 0..from.dim() {
                self.p[(t + k, j)] = self.p[(f + k, j)];
            }
        }
        for i in 0..n {
            for k in 0..from.dim() {
                self.p[(i, t + k)] = self.p[(i, f + k)];
            }
        }
    }

    /// The aligned position came from the receiver, so its error carries the receiver's
    /// correlated error: with the block `GnssBias` (unit-variance g, estimate 0) and
    /// `b = k∘g` per axis, the position error `δr ⊇ k∘ḡ` where ḡ is g averaged over
    /// the fixes used. `var_mean` = var(ḡ)/var(g) and `cov_end` = cov(ḡ, g_now)/var(g)
    /// (both 1 for a single fix). Adds `k² var(ḡ)` to the position variances and sets
    /// the cross-covariance `cov(δr, δg) = −k·cov_end` (δg = ĝ − g = −g). P stays
    /// positive definite when `var_mean ≥ cov_end²` (true of any average).
    pub fn couple_to_receiver_error(&mut self, k: &Vector3<f64>, var_mean: f64, cov_end: f64) {
        let (Some(pos), Some(bias)) = (
            self.layout.offset(Block::Pos),
            self.layout.offset(Block::GnssBias),
        ) else {
            return;
        };
        for i in 0..3 {
            let var_g = self.p[(bias + i, bias + i)];
            self.p[(pos + i, pos + i)] += k[i] * k[i] * var_mean * var_g;
            let c = -k[i] * cov_end * var_g;
            self.p[(pos + i, bias + i)] = c;
            self.p[(bias + i, pos + i)] = c;
        }
    }

    /// Scales the covariance of the navigation states (position, velocity, attitude)
    /// by `factor` (rows and columns by its square root, so correlations are kept):
    /// the recovery step when measurements prove the state more uncertain than `P`
    /// says.
    pub fn inflate_navigation(&mut self, factor: f64) {
        let n = self.layout.n();
        let s = factor.max(1.0).sqrt();
        for i in 0..NAV {
            for j in 0..n {
                self.p[(i, j)] *= s;
                self.p[(j, i)] *= s;
            }
        }
    }

    /// Adds `q` to the variances of the states of `b` (extra process noise, e.g. for an
    /// interval whose IMU data cannot be trusted).
    pub fn add_variance(&mut self, b: Block, q: f64) {
        if let Some(o) = self.layout.offset(b) {
            for k in 0..b.dim() {
                self.p[(o + k, o + k)] += q;
            }
        }
    }

    /// Scales the variance of the states of `b` (and its correlations, by the square
    /// root) by `factor` ≥ 1.
    pub fn inflate_block(&mut self, b: Block, factor: f64) {
        let Some(o) = self.layout.offset(b) else {
            return;
        };
        let n = self.layout.n();
        let s = factor.max(1.0).sqrt();
        for i in o..o + b.dim() {
            for j in 0..n {
                self.p[(i, j)] *= s;
                self.p[(j, i)] *= s;
            }
        }
    }

    /// After a failed [`Covariance::check`]: symmetrise, and if P is still not positive
    /// definite (or not finite) fall back to its diagonal with every variance at least
    /// `1e-18`, dropping the correlations: the state is then honestly more uncertain.
    pub fn repair(&mut self) {
        self.symmetrize();
        if self.p.as_slice().iter().all(|v| v.is_finite()) && self.check().is_ok() {
            return;
        }
        let n = self.layout.n();
        let mut d = Packed::zeros(n);
        for i in 0..n {
            let v = self.p[(i, i)];
            d[(i, i)] = if v.is_finite() {
                v.abs().max(1e-18)
            } else {
                1.0
            };
        }
        self.p = d;
    }

    /// Finite, symmetric, positive variances and positive definite.
    pub fn check(&self) -> Result<(), CovarianceFault> {
        let n = self.layout.n();
        for i in 0..n {
            for j in 0..n {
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
        let c = self.layout.clone_start();
        (positive_definite(&self.p, 0..c) && positive_definite(&self.p, c..n))
            .then_some(())
            .ok_or(CovarianceFault::NotPositiveDefinite)
    }

    fn symmetrize(&mut self) {
        let n = self.layout.n();
        for i in 0..n {
            for j in (i + 1)..n {
                let m = 0.5 * (self.p[(i, j)] + self.p[(j, i)]);
                self.p[(i, j)] = m;
                self.p[(j, i)] = m;
            }
        }
    }
}

/// Whether the principal block `range` of `p` is positive definite: a Cholesky
/// factorisation on a stack buffer, because nalgebra's on a dynamic matrix allocates
/// its factor and this runs once a second in the 200 Hz loop.
fn positive_definite(p: &Packed, range: std::ops::Range<usize>) -> bool {
    let m = range.len();
    let o = range.start;
    let mut l = [0.0f64; MAX_STATES * MAX_STATES];
    for j in 0..m {
        let mut d = p[(o + j, o + j)];
        for k in 0..j {
            d -= l[j * m + k] * l[j * m + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let djj = d.sqrt();
        l[j * m + j] = djj;
        for i in j + 1..m {
            let mut s = p[(o + i, o + j)];
            for k in 0..j {
                s -= l[i * m + k] * l[j * m + k];
            }
            l[i * m + j] = s / djj;
        }
    }
    true
}

/// The diagonal of F below the navigation rows (`−1/τ`, summed when a block is listed
/// more than once, 0 when not listed) if F has the structure the fast path needs: dense
/// blocks only in navigation rows, decays only below them.
fn structured_decays(f: &ErrorDynamics, layout: &Layout) -> Option<[f64; MAX_STATES]> {
    for (r, c, _) in &f.blocks {
        if let (Some(ro), Some(_)) = (layout.offset(*r), layout.offset(*c))
            && (ro + 3 > NAV || r.dim() != 3 || c.dim() != 3)
        {
            return None;
        }
    }
    let mut d = [0.0; MAX_STATES];
    for (blk, inv_tau) in &f.decays {
        if let Some(o) = layout.offset(*blk) {
            if o < NAV {
                return None;
            }
            for v in &mut d[o..o + blk.dim()] {
                *v -= inv_tau;
            }
        }
    }
    Some(d)
}

/// Φ P Φᵀ + Q_d for an F whose dense blocks are in the navigation rows (`NAV` of them)
/// and which is diagonal (`d`) below them:
///
/// ```text
/// F = [ A ]  (NAV × n, block-sparse)       G = P Fᵀ:  G[:, r] = P A[r, :]ᵀ   (r < NAV)
///     [ D ]  (diagonal d_i, i ≥ NAV)                  G[:, i] = d_i P[:, i]    (i ≥ NAV)
/// ```
///
/// FP = Gᵀ, and H = F P Fᵀ needs only its NAV × NAV top-left block as a product
/// (`A G[:, 0..NAV]`); every other entry follows from G and d:
/// H[i, r] = H[r, i] = d_i G[i, r] (i ≥ NAV > r), H[i, j] = d_i d_j P[i, j].
/// Only the lower triangle is formed and mirrored (the NAV × NAV block of H is averaged
/// with its transpose first), which is what symmetrising the full result would give up
/// to round-off. P must be symmetric (the covariance always is).
///
/// Once G and the H block are formed, each new entry P'[i, j] (i ≥ j) needs only the
/// old P[i, j], so P is updated in place. Cost: the n × 9 product P Aᵀ plus the 9 × 9
/// block of A G, as column operations on contiguous columns of the column-major P.
fn propagate_structured(
    p: &mut Packed,
    layout: &Layout,
    f: &ErrorDynamics,
    d: &[f64; MAX_STATES],
    dt: f64,
) {
    let n = layout.n();
    // Dense blocks resolved to offsets (those the layout estimates).
    let mut blocks = [(0usize, 0usize, Matrix3::zeros()); 12];
    let mut nb = 0;
    for (r, c, b) in &f.blocks {
        if let (Some(ro), Some(co)) = (layout.offset(*r), layout.offset(*c)) {
            blocks[nb] = (ro, co, *b);
            nb += 1;
        }
    }
    let blocks = &blocks[..nb];
    let ps = p.as_slice();
    // G[:, r] for the navigation rows r of F.
    let mut g = [[0.0; MAX_STATES]; NAV];
    for (r0, c0, b) in blocks {
        let col = |c: usize| &ps[c * n..(c + 1) * n];
        let (p0, p1, p2) = (col(*c0), col(c0 + 1), col(c0 + 2));
        for rr in 0..3 {
            let (a0, a1, a2) = (b[(rr, 0)], b[(rr, 1)], b[(rr, 2)]);
            let gr = &mut g[r0 + rr][..n];
            // One pass per block row; rows with a single non-zero (identity blocks, most
            // of ∂θ̇/∂v) take the one-column form.
            let two = |gr: &mut [f64], (a, pa): (f64, &[f64]), (b, pb): (f64, &[f64])| {
                for ((x, u), v) in gr.iter_mut().zip(pa).zip(pb) {
                    *x += a * u + b * v;
                }
            };
            match (a0 != 0.0, a1 != 0.0, a2 != 0.0) {
                (false, false, false) => {}
                (true, false, false) => gr.iter_mut().zip(p0).for_each(|(x, p)| *x += a0 * p),
                (false, true, false) => gr.iter_mut().zip(p1).for_each(|(x, p)| *x += a1 * p),
                (false, false, true) => gr.iter_mut().zip(p2).for_each(|(x, p)| *x += a2 * p),
                // Skew-symmetric blocks (∂v̇/∂φ, ∂φ̇/∂φ) have two per row.
                (true, true, false) => two(gr, (a0, p0), (a1, p1)),
                (true, false, true) => two(gr, (a0, p0), (a2, p2)),
                (false, true, true) => two(gr, (a1, p1), (a2, p2)),
                _ => {
                    for (((x, u), v), w) in gr.iter_mut().zip(p0).zip(p1).zip(p2) {
                        *x += a0 * u + a1 * v + a2 * w;
                    }
                }
            }
        }
    }
    // Top-left block of H = A G: h[r][a] = H[a, r] for a, r < NAV.
    let mut h = [[0.0; NAV]; NAV];
    for (r0, c0, b) in blocks {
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
    let psd = f.psd(layout);
    let ps = p.as_mut_slice();
    // Every column in full, contiguous (no strided mirror pass). The entry (i, j) and
    // its mirror (j, i) are the same sums with their terms commuted, so P' stays
    // exactly symmetric.
    for (j, pj) in ps.chunks_exact_mut(n).enumerate() {
        if j < NAV {
            let gj = &g[j];
            for i in 0..NAV {
                let s = gj[i] + g[i][j];
                let hij = 0.5 * (h[j][i] + h[i][j]);
                pj[i] += s * dt + hij * dt2;
            }
            // Rows below: G[i, j] = gj[i]; (FP)[i, j] = d_i P[i, j]; FPFᵀ = d_i G[i, j].
            for ((x, gji), di) in pj[NAV..].iter_mut().zip(&gj[NAV..n]).zip(&d[NAV..n]) {
                let s = gji + di * *x;
                *x += s * dt + di * gji * dt2;
            }
        } else {
            let dj = d[j];
            // Rows above: the mirror of the case above.
            for (i, x) in pj[..NAV].iter_mut().enumerate() {
                let gij = g[i][j];
                let s = dj * *x + gij;
                *x += s * dt + dj * gij * dt2;
            }
            // Φ is diagonal here.
            for (x, di) in pj[NAV..].iter_mut().zip(&d[NAV..n]) {
                let s = (di + dj) * *x;
                *x += s * dt + di * dj * *x * dt2;
            }
        }
        pj[j] += psd[j] * dt;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn random_dynamics(seed: &[f64]) -> ErrorDynamics {
        use Block::*;
        let mut it = seed.iter().cycle();
        let mut next = || *it.next().unwrap_or(&0.3);
        let mut blk = || Matrix3::from_fn(|_, _| next());
        let offs = [
            (Pos, Pos),
            (Pos, Vel),
            (Vel, Pos),
            (Vel, Vel),
            (Vel, Att),
            (Vel, AccelBias),
            (Vel, AccelScale),
            (Att, Pos),
            (Att, Vel),
            (Att, Att),
            (Att, GyroBias),
            (Att, GyroScale),
        ];
        let blocks = offs.map(|(r, c)| (r, c, blk()));
        ErrorDynamics {
            blocks,
            decays: [
                (GyroBias, 0.01),
                (AccelBias, 0.02),
                (GyroScale, 0.001),
                (AccelScale, 0.003),
                (GnssBias, 0.0167),
            ],
            noise: [
                (Vel, 1e-6),
                (Att, 2e-6),
                (GyroBias, 3e-6),
                (AccelBias, 4e-6),
                (GyroScale, 5e-6),
                (AccelScale, 6e-6),
                (GnssBias, 7e-6),
            ],
        }
    }

    /// A layout with some optional blocks on and some off.
    fn layouts() -> [Layout; 3] {
        [
            Layout::full(),
            Layout::with(|b| matches!(b, Block::GyroScale | Block::AccelScale)),
            Layout::with(|b| {
                matches!(
                    b,
                    Block::Mount | Block::GnssBias | Block::DmiScale | Block::ClonePos
                )
            }),
        ]
    }

    fn spd(n: usize, seed: &[f64], k: usize, diag: f64) -> DMatrix<f64> {
        let a = DMatrix::from_fn(n, n, |i, j| seed[(i * k + j * 3) % seed.len()] * 0.1);
        &a * a.transpose() + DMatrix::identity(n, n) * diag
    }

    proptest! {
        #[test]
        fn sparse_propagation_equals_dense(seed in prop::collection::vec(-1.0f64..1.0, 40)) {
            let f = random_dynamics(&seed);
            for layout in layouts() {
                let n = layout.n();
                let p0 = spd(n, &seed, 7, 1.0);
                let mut cov = Covariance::from_matrix(layout, &p0);
                let dt = 0.005;
                cov.propagate(&f, dt);
                let phi = DMatrix::identity(n, n) + f.to_dense(&layout) * dt;
                let q = f.psd(&layout);
                let mut expect = &phi * &p0 * phi.transpose();
                for i in 0..n {
                    expect[(i, i)] += q[i] * dt;
                }
                prop_assert!((cov.matrix() - &expect).norm() < 1e-12 * expect.norm());
                prop_assert_eq!(cov.matrix(), cov.matrix().transpose());
            }
        }

        /// The structured fast path and the general path agree, and an F outside the
        /// fast path's structure (a decay in a navigation row) still propagates exactly
        /// as the dense formula says.
        #[test]
        fn structured_and_general_paths_agree(seed in prop::collection::vec(-1.0f64..1.0, 40)) {
            let f = random_dynamics(&seed);
            let layout = Layout::full();
            prop_assert!(structured_decays(&f, &layout).is_some());
            let p0 = spd(layout.n(), &seed, 5, 0.5);
            let dt = 0.005;
            let mut fast = Covariance::from_matrix(layout, &p0);
            fast.propagate(&f, dt);
            let mut general = Covariance::from_matrix(layout, &p0);
            general.propagate_general(&f, dt);
            prop_assert!((fast.matrix() - general.matrix()).norm() < 1e-14 * general.matrix().norm());

            let mut odd = f.clone();
            odd.decays[0].0 = Block::Vel;
            prop_assert!(structured_decays(&odd, &layout).is_none());
            let mut cov = Covariance::from_matrix(layout, &p0);
            cov.propagate(&odd, dt);
            let n = layout.n();
            let phi = DMatrix::identity(n, n) + odd.to_dense(&layout) * dt;
            let q = odd.psd(&layout);
            let mut expect = &phi * &p0 * phi.transpose();
            for i in 0..n {
                expect[(i, i)] += q[i] * dt;
            }
            prop_assert!((cov.matrix() - &expect).norm() < 1e-12 * expect.norm());
        }

        /// The block-sparse Joseph update equals the textbook dense one, in every
        /// layout, and a block the layout lacks is held (not updated).
        #[test]
        fn joseph_update_matches_the_dense_formula(seed in prop::collection::vec(-1.0f64..1.0, 64)) {
            for layout in layouts() {
                let n = layout.n();
                let p0 = spd(n, &seed, 5, 1e-3);
                let mut cov = Covariance::from_matrix(layout, &p0);
                let mut h = Jacobian::<3>::zeros();
                let mut x = seed.iter().cycle();
                for b in [Block::Pos, Block::Att, Block::Mount, Block::DmiScale, Block::CloneAtt] {
                    let m = SMatrix::<f64, 3, 3>::from_fn(|_, _| *x.next().unwrap_or(&0.1));
                    h.set(b, &m);
                }
                let m = Measurement {
                    dz: Vector3::new(seed[0], seed[1], seed[2]),
                    h,
                    r: Matrix3::identity() * 1e-4,
                };
                let before = cov.matrix().trace();
                let res = cov.update(&m, None).expect("update");
                let dx = res.dx.expect("applied");
                prop_assert!(cov.check().is_ok(), "{:?}", cov.check());
                prop_assert!(cov.matrix().trace() <= before + 1e-12);
                let hd = m.h.dense(&layout);
                let s = &hd * &p0 * hd.transpose() + DMatrix::from_iterator(3, 3, m.r.iter().copied());
                let k = &p0 * hd.transpose() * s.clone().try_inverse().expect("S");
                let ikh = DMatrix::identity(n, n) - &k * &hd;
                let r = DMatrix::from_iterator(3, 3, m.r.iter().copied());
                let expect = &ikh * &p0 * ikh.transpose() + &k * r * k.transpose();
                prop_assert!((cov.matrix() - &expect).norm() < 1e-9 * expect.norm());
                let dz = nalgebra::DVector::from_iterator(3, m.dz.iter().copied());
                let dx_expect = &k * dz;
                for i in 0..n {
                    prop_assert!((dx[i] - dx_expect[i]).abs() < 1e-9 * dx_expect.norm().max(1e-12));
                }
            }
        }
    }

    /// A scalar state observed directly: the Joseph update must give the textbook
    /// posterior variance p r/(p + r) and gain p/(p + r).
    #[test]
    fn scalar_update_matches_closed_form() {
        let layout = Layout::full();
        let mut cov = Covariance::from_sigmas(layout, &StateVector::from_element(2.0));
        let mut h = Jacobian::<1>::zeros();
        h.block_mut(Block::Vel)[(0, 1)] = 1.0;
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
        let mut cov = Covariance::from_sigmas(Layout::full(), &StateVector::from_element(1.0));
        let before = cov.p.clone();
        let mut h = Jacobian::<1>::zeros();
        h.block_mut(Block::Pos)[(0, 0)] = 1.0;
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

    /// A block the layout does not estimate is ignored by an update: the same result
    /// as a Jacobian without it.
    #[test]
    fn blocks_outside_the_layout_are_held() {
        let layout = Layout::with(|_| false);
        let mut a = Covariance::from_sigmas(layout, &StateVector::from_element(0.5));
        let mut b = a.clone();
        let mut h = Jacobian::<2>::zeros();
        h.set(
            Block::Vel,
            &SMatrix::<f64, 2, 3>::new(1.0, 0.2, 0.0, 0.0, 1.0, 0.3),
        );
        let mut with = h.clone();
        with.set(Block::Mount, &SMatrix::<f64, 2, 3>::repeat(7.0));
        let m = |h| Measurement {
            dz: nalgebra::Vector2::new(0.3, -0.1),
            h,
            r: nalgebra::Matrix2::identity() * 0.01,
        };
        let ra = a.update(&m(h), None).expect("update");
        let rb = b.update(&m(with), None).expect("update");
        assert_eq!(a.matrix(), b.matrix());
        assert_eq!(ra.dx, rb.dx);
    }

    /// The attitude reset maps the covariance of φ to that of φ' = (I + ½[φ̂×])φ.
    #[test]
    fn attitude_reset_is_the_first_order_jacobian() {
        let layout = Layout::full();
        let n = layout.n();
        let mut cov =
            Covariance::from_sigmas(layout, &StateVector::from_fn(|i, _| 0.01 * (i + 1) as f64));
        cov.p[(6, 0)] = 1e-5;
        cov.p[(0, 6)] = 1e-5;
        cov.p[(7, 30)] = -2e-6;
        cov.p[(30, 7)] = -2e-6;
        let dphi = Vector3::new(0.01, -0.02, 0.03);
        let mut g = DMatrix::identity(n, n);
        g.fixed_view_mut::<3, 3>(6, 6)
            .copy_from(&(Matrix3::identity() + 0.5 * skew(&dphi)));
        let expect = &g * cov.matrix() * g.transpose();
        cov.reset_attitude_at(Block::Att, &dphi);
        assert!((cov.matrix() - &expect).norm() < 1e-15);
        assert_eq!(cov.matrix(), cov.matrix().transpose());
        // No correction, no change.
        let before = cov.p.clone();
        cov.reset_attitude_at(Block::Att, &Vector3::zeros());
        assert_eq!(cov.p, before);
    }

    #[test]
    fn cloning_copies_variances_and_correlations() {
        let layout = Layout::full();
        let n = layout.n();
        let seed: Vec<f64> = (0..50)
            .map(|k| ((k * 37) % 19) as f64 / 19.0 - 0.5)
            .collect();
        let mut cov = Covariance::from_matrix(layout, &spd(n, &seed, 3, 1.0));
        cov.clone_block(Block::Pos, Block::ClonePos);
        let (c, o) = (layout.offset(Block::ClonePos).unwrap_or(0), 0);
        for k in 0..3 {
            for j in 0..n {
                if !(c..c + 3).contains(&j) {
                    assert_eq!(cov.p[(c + k, j)], cov.p[(o + k, j)], "row {k} col {j}");
                }
            }
            for a in 0..3 {
                assert_eq!(cov.p[(c + k, c + a)], cov.p[(o + k, o + a)]);
                assert_eq!(cov.p[(c + k, o + a)], cov.p[(o + k, o + a)]);
            }
        }
        assert_eq!(cov.matrix(), cov.matrix().transpose());
    }

    #[test]
    fn inflation_scales_the_block_and_keeps_correlations() {
        let layout = Layout::full();
        let n = layout.n();
        let a = DMatrix::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 11) as f64 * 0.1);
        let mut cov =
            Covariance::from_matrix(layout, &(&a * a.transpose() + DMatrix::identity(n, n)));
        let before = cov.matrix().into_owned();
        cov.inflate_navigation(4.0);
        for i in 0..n {
            for j in 0..n {
                let k = [i < 9, j < 9].iter().filter(|x| **x).count();
                let expect = before[(i, j)] * 2f64.powi(k as i32);
                assert!((cov.p[(i, j)] - expect).abs() < 1e-12);
            }
        }
        assert!(cov.check().is_ok());
    }

    #[test]
    fn repair_restores_a_positive_definite_matrix() {
        let mut cov = Covariance::from_sigmas(Layout::full(), &StateVector::from_element(1.0));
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
        let mut cov = Covariance::from_sigmas(Layout::full(), &StateVector::from_element(1.0));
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
        // Not positive definite but symmetric with positive variances.
        let mut cov = Covariance::from_sigmas(Layout::full(), &StateVector::from_element(1.0));
        cov.p[(2, 5)] = 1.5;
        cov.p[(5, 2)] = 1.5;
        assert_eq!(cov.check(), Err(CovarianceFault::NotPositiveDefinite));
    }

    #[test]
    fn clone_from_copies_the_layout_and_the_matrix() {
        let a = Covariance::from_sigmas(Layout::full(), &StateVector::from_element(2.0));
        let mut b =
            Covariance::from_sigmas(Layout::with(|_| false), &StateVector::from_element(1.0));
        b.clone_from(&a);
        assert_eq!(b.layout(), a.layout());
        assert_eq!(b.matrix(), a.matrix());
    }
}
