//! Rauch–Tung–Striebel smoothing of a whole run (the office product, like a POSPac
//! SBET): the forward filter logs, at every epoch where a measurement is applied, the
//! nominal state and covariance before and after it and the error-state transition
//! since the previous such epoch; the backward pass then runs the RTS recursion on
//! the error state (Groves 2013 §3.4.2, in error-state form).
//!
//! With δ = estimated − smoothed (the filter's error convention), the recursion is
//! `δ_k = A_k δ⁻_{k+1}`, `A_k = P_{k|k} Φ_kᵀ P_{k+1|k}⁻¹`, with `δ⁻_{k+1}` the error of
//! the forward prediction at k+1 against the smoothed state there, and
//! `P_s,k = P_{k|k} + A_k (P_s,k+1 − P_{k+1|k}) A_kᵀ`. The clone (and its copy at each
//! frame epoch) is part of the state, so relative-pose updates are smoothed exactly;
//! the clone's copy is a row operation on Φ. The receiver's correlated-error states
//! (`GnssBias`) are in Φ with the forward pass's own decay (`I + F dt` per step), so
//! the backward pass carries them exactly as the filter propagated them.
//!
//! Memory: three n×n matrices (n the layout's states) and two nominal states per
//! logged epoch: about 14 kB with the default 24 states, 57 kB with all 52; at the
//! default 10 Hz NHC, 5 Hz DMI and 3 Hz camera ≈ 0.3–1 MB per second of run.

use super::layout::{Block, Layout, StateVector};
use super::{ImuErrors, Installation, PoseClone};
use crate::attitude::{quat_from_rotvec, rotvec_from_quat};
use crate::ins::NavState;
use nalgebra::{DMatrix, Matrix3, Vector3};

/// Everything the error state corrects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nominal {
    pub nav: NavState,
    pub imu: ImuErrors,
    pub dmi_scale: f64,
    pub installation: Installation,
    /// The receiver's normalised correlated error ĝ (zero when not modelled).
    pub gnss_bias: Vector3<f64>,
    pub clone: Option<PoseClone>,
    pub camera: Option<super::measurements::CameraExtrinsics>,
}

/// `Exp(ψ) C`: an attitude-type correction of a rotation matrix.
fn rotated(psi: &Vector3<f64>, c: &Matrix3<f64>) -> Matrix3<f64> {
    quat_from_rotvec(psi).to_rotation_matrix().into_inner() * c
}

/// The rotation vector of `a bᵀ`.
fn rotation_between(a: &Matrix3<f64>, b: &Matrix3<f64>) -> Vector3<f64> {
    let r = nalgebra::Rotation3::from_matrix_unchecked(a * b.transpose());
    rotvec_from_quat(&nalgebra::UnitQuaternion::from_rotation_matrix(&r))
}

impl Nominal {
    /// A pose with nothing else known (the smoothed output of a solution epoch).
    pub fn of_pose(nav: NavState, installation: Installation) -> Self {
        Self {
            nav,
            imu: ImuErrors::default(),
            dmi_scale: 0.0,
            installation,
            gnss_bias: Vector3::zeros(),
            clone: None,
            camera: None,
        }
    }

    /// `self` corrected by the error estimate `dx` of `layout` (estimated − true):
    /// what the filter's feedback does.
    pub fn corrected(&self, layout: &Layout, dx: &StateVector) -> Nominal {
        let get3 = |b: Block| layout.offset(b).map(|o| dx.fixed_rows::<3>(o).into_owned());
        let get1 = |b: Block| layout.offset(b).map(|o| dx[o]);
        let mut n = *self;
        n.nav.pos = n
            .nav
            .pos
            .offset_ned(&(-dx.fixed_rows::<3>(super::layout::POS)));
        n.nav.v_n -= dx.fixed_rows::<3>(super::layout::VEL);
        let dphi: Vector3<f64> = dx.fixed_rows::<3>(super::layout::ATT).into_owned();
        n.nav.q_nb = quat_from_rotvec(&dphi) * n.nav.q_nb;
        n.imu.feed_back(layout, dx);
        if let Some(v) = get1(Block::DmiScale) {
            n.dmi_scale -= v;
        }
        if let Some(v) = get3(Block::GnssBias) {
            n.gnss_bias -= v;
        }
        n.installation.correct(layout, dx);
        if let (Some(c), Some(dr), Some(dphi_c)) = (
            n.clone.as_mut(),
            get3(Block::ClonePos),
            get3(Block::CloneAtt),
        ) {
            c.pos = c.pos.offset_ned(&(-dr));
            c.q_nb = quat_from_rotvec(&dphi_c) * c.q_nb;
        }
        if let Some(c) = n.camera.as_mut() {
            if let Some(psi) = get3(Block::CamAtt) {
                c.c_bc = rotated(&psi, &c.c_bc);
            }
            if let Some(v) = get3(Block::CamLever) {
                c.lever_b -= v;
            }
            if let Some(v) = get1(Block::CamDt) {
                c.time_offset -= v;
            }
        }
        n
    }

    /// The error of `self` against `reference` (self − reference, in the filter's
    /// conventions) in `layout`, so that `self.corrected(layout, &e) == reference` to
    /// first order.
    pub fn error_from(&self, layout: &Layout, reference: &Nominal) -> StateVector {
        let mut e = StateVector::zeros();
        let mut put = |b: Block, v: Vector3<f64>| {
            if let Some(o) = layout.offset(b) {
                for k in 0..b.dim() {
                    e[o + k] = v[k];
                }
            }
        };
        let one = |x: f64| Vector3::new(x, 0.0, 0.0);
        put(Block::Pos, self.nav.pos.ned_from(&reference.nav.pos));
        put(Block::Vel, self.nav.v_n - reference.nav.v_n);
        put(
            Block::Att,
            -rotvec_from_quat(&(self.nav.q_nb * reference.nav.q_nb.inverse())),
        );
        put(Block::GyroBias, self.imu.b_g - reference.imu.b_g);
        put(Block::AccelBias, self.imu.b_a - reference.imu.b_a);
        put(Block::GyroScale, self.imu.s_g - reference.imu.s_g);
        put(Block::AccelScale, self.imu.s_a - reference.imu.s_a);
        put(Block::DmiScale, one(self.dmi_scale - reference.dmi_scale));
        put(Block::GnssBias, self.gnss_bias - reference.gnss_bias);
        let (a, b) = (&self.installation, &reference.installation);
        // C_vb(self) = (I − [ψ×]) C_vb(reference).
        put(Block::Mount, -rotation_between(&a.c_vb, &b.c_vb));
        put(Block::NhcLever, a.nhc_lever_b - b.nhc_lever_b);
        put(Block::GnssLever, a.antenna.lever_b - b.antenna.lever_b);
        put(
            Block::GnssLatency,
            one(a.antenna.latency - b.antenna.latency),
        );
        put(Block::DmiLever, a.dmi_lever_b - b.dmi_lever_b);
        put(Block::DmiLatency, one(a.dmi_latency - b.dmi_latency));
        if let (Some(a), Some(b)) = (&self.clone, &reference.clone) {
            put(Block::ClonePos, a.pos.ned_from(&b.pos));
            put(
                Block::CloneAtt,
                -rotvec_from_quat(&(a.q_nb * b.q_nb.inverse())),
            );
        }
        if let (Some(a), Some(b)) = (&self.camera, &reference.camera) {
            // C_bc(self) = Exp(−ψ) C_bc(reference).
            put(Block::CamAtt, -rotation_between(&a.c_bc, &b.c_bc));
            put(Block::CamLever, a.lever_b - b.lever_b);
            put(Block::CamDt, one(a.time_offset - b.time_offset));
        }
        e
    }
}

/// One logged measurement epoch.
#[derive(Debug, Clone)]
struct Record {
    /// Nominal and covariance before the epoch's updates (the prediction).
    prior: Nominal,
    p_prior: DMatrix<f64>,
    /// Error-state transition from the previous record's posterior to `prior`.
    phi: DMatrix<f64>,
    /// After the updates (and feedback).
    post: Nominal,
    p_post: DMatrix<f64>,
}

/// The forward pass's log (owned by [`super::NavFilter`] while recording).
#[derive(Debug, Clone)]
pub struct SmootherLog {
    layout: Layout,
    records: Vec<Record>,
    /// Transition accumulated since the last record.
    phi: DMatrix<f64>,
    /// Propagated since the last record.
    dirty: bool,
}

impl SmootherLog {
    /// Starts the log at the filter's current state.
    pub fn new(layout: Layout, n: &Nominal, p: nalgebra::DMatrixView<'_, f64>) -> Self {
        let dim = layout.n();
        let p = p.into_owned();
        Self {
            layout,
            records: vec![Record {
                prior: *n,
                p_prior: p.clone(),
                phi: DMatrix::identity(dim, dim),
                post: *n,
                p_post: p.clone(),
            }],
            phi: DMatrix::identity(dim, dim),
            dirty: false,
        }
    }

    /// The layout of every record.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Number of records (the index the next solution refers to is `len() − 1`).
    pub fn len(&self) -> usize {
        self.records.len()
    }

    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// One propagation step with transition `Φ = I + F dt`.
    pub(super) fn propagated(&mut self, step: &DMatrix<f64>) {
        self.phi = step * &self.phi;
        self.dirty = true;
    }

    /// The clone copy (rows of the clone become those of position and attitude).
    pub(super) fn cloned(&mut self) {
        for (from, to) in [(Block::Pos, Block::ClonePos), (Block::Att, Block::CloneAtt)] {
            let (Some(f), Some(t)) = (self.layout.offset(from), self.layout.offset(to)) else {
                continue;
            };
            for r in 0..3 {
                let row = self.phi.row(f + r).into_owned();
                self.phi.row_mut(t + r).copy_from(&row);
            }
        }
        self.dirty = true;
    }

    /// Before an update: opens a new record if time moved since the last one.
    pub(super) fn before_update(&mut self, n: &Nominal, p: nalgebra::DMatrixView<'_, f64>) {
        if !self.dirty {
            return;
        }
        let dim = self.layout.n();
        let phi = std::mem::replace(&mut self.phi, DMatrix::identity(dim, dim));
        self.records.push(Record {
            prior: *n,
            p_prior: p.into_owned(),
            phi,
            post: *n,
            p_post: p.into_owned(),
        });
        self.dirty = false;
    }

    /// After an update: the record's posterior.
    pub(super) fn after_update(&mut self, n: &Nominal, p: nalgebra::DMatrixView<'_, f64>) {
        if let Some(r) = self.records.last_mut() {
            r.post = *n;
            r.p_post.copy_from(&p);
        }
    }

    /// The backward pass. Returns, per record, the smoothed correction of its
    /// posterior and of its prior (δ = forward − smoothed) and the smoothed covariance.
    pub fn smooth(&self) -> Smoothed {
        let n = self.records.len();
        let dim = self.layout.n();
        let layout = &self.layout;
        let mut d_post = vec![StateVector::zeros(); n];
        let mut d_prior = vec![StateVector::zeros(); n];
        let mut p_s = vec![DMatrix::zeros(dim, dim); n];
        let Some(last) = self.records.last() else {
            return Smoothed {
                layout: *layout,
                d_post,
                d_prior,
                p_s,
            };
        };
        p_s[n - 1] = last.p_post.clone();
        let mut x_s_next = last.post;
        d_prior[n - 1] = last.prior.error_from(layout, &x_s_next);
        let head = |v: &StateVector| nalgebra::DVector::from_column_slice(&v.as_slice()[..dim]);
        for k in (0..n - 1).rev() {
            let (rk, rn) = (&self.records[k], &self.records[k + 1]);
            // A = P_k|k Φᵀ P_k+1|k⁻¹, as (P_k+1|k⁻¹ Φ P_k|k)ᵀ (P symmetric).
            let rhs = &rn.phi * &rk.p_post;
            let sol = match rn.p_prior.clone().cholesky() {
                Some(c) => c.solve(&rhs),
                None => {
                    // Singular right after a clone (an exact copy): regularise.
                    let eps = 1e-12 * rn.p_prior.diagonal().max().max(1e-300);
                    let reg = &rn.p_prior + DMatrix::identity(dim, dim) * eps;
                    reg.lu()
                        .solve(&rhs)
                        .unwrap_or_else(|| DMatrix::zeros(dim, dim))
                }
            };
            let a = sol.transpose();
            let e_next = rn.prior.error_from(layout, &x_s_next);
            d_prior[k + 1] = e_next;
            let dk = &a * head(&e_next);
            let mut dk_full = StateVector::zeros();
            dk_full.as_mut_slice()[..dim].copy_from_slice(dk.as_slice());
            d_post[k] = dk_full;
            let x_s = rk.post.corrected(layout, &dk_full);
            let p = &rk.p_post + &a * (&p_s[k + 1] - &rn.p_prior) * a.transpose();
            p_s[k] = (&p + p.transpose()) * 0.5;
            x_s_next = x_s;
        }
        d_prior[0] = self.records[0].prior.error_from(layout, &x_s_next);
        Smoothed {
            layout: *layout,
            d_post,
            d_prior,
            p_s,
        }
    }

    /// Time of record `k`'s epoch.
    pub fn time(&self, k: usize) -> f64 {
        self.records.get(k).map_or(f64::NAN, |r| r.post.nav.t)
    }
}

/// Output of [`SmootherLog::smooth`].
#[derive(Debug, Clone)]
pub struct Smoothed {
    pub layout: Layout,
    pub d_post: Vec<StateVector>,
    pub d_prior: Vec<StateVector>,
    pub p_s: Vec<DMatrix<f64>>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::filter::{NavFilter, measurements};
    use crate::ins::ImuSample;

    /// A filter at rest with a zero-velocity update every 0.1 s and a position fix
    /// at the end, logged for smoothing.
    fn logged_run() -> NavFilter {
        let p = Config::default().params().expect("defaults");
        let nav = NavState {
            t: 0.0,
            pos: crate::earth::Geodetic::from_degrees(29.65, -82.32, 40.0),
            v_n: Vector3::zeros(),
            q_nb: nalgebra::UnitQuaternion::identity(),
        };
        let cov = NavFilter::initial_covariance(
            &p,
            &Vector3::repeat(1.0),
            &Vector3::repeat(0.1),
            &Vector3::repeat(0.01),
        );
        let mut f = NavFilter::new(nav, ImuErrors::default(), cov, p);
        f.start_smoother_log();
        let w = crate::earth::omega_ie_n(nav.pos.lat);
        let g = -crate::earth::gravity_n(&nav.pos);
        let dt = 0.005;
        for k in 1..=2000 {
            f.propagate(&ImuSample {
                t: k as f64 * dt,
                dt,
                dtheta_b: w * dt,
                dvel_b: g * dt,
            });
            if k % 20 == 0 {
                let m = measurements::zero_velocity(f.nav(), 0.01);
                f.apply(&m, None).expect("update");
            }
            if k == 1000 {
                f.clone_pose();
            }
        }
        f
    }

    #[test]
    fn smoothed_variances_never_exceed_the_forward_ones() {
        let f = logged_run();
        let log = f.smoother_log().expect("logging");
        assert_eq!(log.len(), 101, "the start and one record per update");
        let sm = log.smooth();
        for (k, r) in log.records.iter().enumerate() {
            for i in 0..r.p_post.nrows() {
                let (fwd, smo) = (r.p_post[(i, i)], sm.p_s[k][(i, i)]);
                assert!(
                    smo <= fwd * (1.0 + 1e-9) + 1e-18,
                    "record {k} state {i}: {smo} > {fwd}"
                );
            }
        }
        // At the end the smoothed state is the forward one.
        let last = log.len() - 1;
        assert_eq!(sm.d_post[last], StateVector::zeros());
        assert!((&sm.p_s[last] - &log.records[last].p_post).norm() == 0.0);
        // Early on, the later updates make the velocity better known than the forward
        // pass knew it there.
        use crate::filter::layout::VEL;
        let v0 = (log.records[1].p_post[(VEL, VEL)], sm.p_s[1][(VEL, VEL)]);
        assert!(v0.1 < v0.0, "{v0:?}");
    }

    #[test]
    fn corrected_undoes_error_from() {
        let f = logged_run();
        let mut a = f.nominal();
        a.camera = Some(crate::filter::measurements::CameraExtrinsics {
            c_bc: crate::sim::camera::CameraMount::from_table8(0.03, -0.01, 0.08, Vector3::zeros())
                .c_bc,
            lever_b: Vector3::new(1.6, 0.3, -1.2),
            time_offset: 0.004,
        });
        let mut b = a;
        if let Some(c) = b.camera.as_mut() {
            c.c_bc = quat_from_rotvec(&Vector3::new(2e-3, -1e-3, 4e-3))
                .to_rotation_matrix()
                .into_inner()
                * c.c_bc;
            c.lever_b += Vector3::new(0.02, -0.01, 0.03);
            c.time_offset += 0.006;
        }
        b.nav.pos = b.nav.pos.offset_ned(&Vector3::new(0.3, -0.2, 0.1));
        b.nav.v_n += Vector3::new(0.01, 0.02, -0.01);
        b.nav.q_nb = quat_from_rotvec(&Vector3::new(1e-4, -2e-4, 3e-4)) * b.nav.q_nb;
        b.imu.b_g += Vector3::repeat(1e-6);
        b.dmi_scale += 1e-3;
        b.gnss_bias += Vector3::new(0.3, -0.4, 1.2);
        b.installation.c_vb = rotated(&Vector3::new(-2e-3, 5e-3, 1e-2), &a.installation.c_vb);
        b.installation.nhc_lever_b += Vector3::new(0.1, -0.2, 0.05);
        b.installation.antenna.lever_b += Vector3::new(0.01, 0.02, -0.03);
        b.installation.antenna.latency += 0.04;
        b.installation.dmi_lever_b += Vector3::new(0.0, 0.3, 0.0);
        b.installation.dmi_latency -= 0.01;
        let layout = Layout::full();
        let e = b.error_from(&layout, &a);
        let back = b.corrected(&layout, &e);
        let (ib, ia) = (back.installation, a.installation);
        assert!((ib.c_vb - ia.c_vb).norm() < 1e-9, "{}", ib.c_vb - ia.c_vb);
        assert!((ib.nhc_lever_b - ia.nhc_lever_b).norm() < 1e-15);
        assert!((ib.antenna.lever_b - ia.antenna.lever_b).norm() < 1e-15);
        assert!((ib.antenna.latency - ia.antenna.latency).abs() < 1e-15);
        assert!((ib.dmi_lever_b - ia.dmi_lever_b).norm() < 1e-15);
        assert!((ib.dmi_latency - ia.dmi_latency).abs() < 1e-15);
        assert!(back.nav.pos.ned_from(&a.nav.pos).norm() < 1e-6);
        assert!((back.nav.v_n - a.nav.v_n).norm() < 1e-12);
        assert!(back.nav.q_nb.angle_to(&a.nav.q_nb) < 1e-9);
        assert!((back.dmi_scale - a.dmi_scale).abs() < 1e-15);
        assert!((back.gnss_bias - a.gnss_bias).norm() < 1e-15);
        let (cb, ca) = (back.camera.expect("camera"), a.camera.expect("camera"));
        assert!((cb.c_bc - ca.c_bc).norm() < 1e-12, "{}", cb.c_bc - ca.c_bc);
        assert!((cb.lever_b - ca.lever_b).norm() < 1e-15);
        assert!((cb.time_offset - ca.time_offset).abs() < 1e-15);
    }
}
