//! The camera–IMU rotation from one pass over surveyed tape marks.
//!
//! Frames and directions (every rotation `C_xy` maps y-coordinates into x):
//! * `l` — the survey frame: local Cartesian NED at the first mark (exact ECEF
//!   offsets, [`LocalFrame`]); `n` — NED at the vehicle.
//! * `b` — IMU body (x forward, y right, z down); `c` — camera (x right, y down,
//!   z forward); `v` — the seed's vision frame (body-like camera axes, Table 8).
//! * `C_lb(t) = C_ln·C_nb(t)` from the smoothed GNSS-aided INS; `C_lc(t)` from the
//!   images of the marks (PnP on their surveyed control points).
//! * The seed's `R_ig` is `C_lb`, `R_vg` is `C_lc`, and its closed form (Eq. 6-5)
//!   `R_vi = R_igᵀ R_vg` is `R_body_cam = C_bc = C_lbᵀ C_lc`, at any instant the
//!   two attitudes are known together.
//!
//! Steps: PnP in every frame that sees ≥ 2 marks; the closed form per frame
//! (the INS runs at 200 Hz, so its attitude at a frame's exposure is at hand) and
//! per mark (vision SLERPed to the tape event between the frames around it, the
//! seed's Eq. 6-1); the joint refinement is the covariance-weighted mean on SO(3)
//! over all frames (Gauss–Newton on the rotation vector). Its covariance keeps the
//! errors common to all frames — the INS attitude and the survey — at their
//! per-frame size instead of averaging them down.

use super::disks::find_disk;
use super::pnp::{PnpPose, project, solve_pnp};
use super::so3;
use crate::earth::{Geodetic, wrap_pi};
use crate::fusion::Solution;
use crate::sim::camera::{LocalFrame, c_vc_axes};
use crate::vision::CameraModel;
use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use serde::Deserialize;

/// A mark as its `/truth/tapes` record gives it (the survey).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct SurveyedMark {
    pub id: u32,
    pub s_m: f64,
    pub pos: GeodeticSi,
    /// The mark's true surface orientation (roll, pitch, yaw) [rad], for comparison.
    pub road_rpy_rad: [f64; 3],
    #[serde(default)]
    pub points: Vec<crate::sim::SurveyPoint>,
    #[serde(default)]
    pub survey_sigma_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct GeodeticSi {
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
}

impl GeodeticSi {
    pub fn geodetic(&self) -> Geodetic {
        Geodetic::new(self.lat_rad, self.lon_rad, self.h_m)
    }
}

/// Reads the survey from a capture's `/truth/tapes` records.
pub fn parse_survey(records: &[serde_json::Value]) -> Result<Vec<SurveyedMark>, String> {
    let mut marks: Vec<SurveyedMark> = records
        .iter()
        .map(|v| serde_json::from_value(v.clone()).map_err(|e| format!("/truth/tapes: {e}")))
        .collect::<Result<_, _>>()?;
    marks.sort_by_key(|m| m.id);
    if marks.is_empty() {
        return Err("the capture has no surveyed tape marks (/truth/tapes)".into());
    }
    if marks.iter().any(|m| m.points.len() < 2) {
        return Err(
            "the tape records carry no control points (a capture simulated before the marks had them)"
                .into(),
        );
    }
    Ok(marks)
}

/// The navigation solution interpolated in time.
#[derive(Debug, Clone, Copy)]
pub struct NavAt {
    pub pos: Geodetic,
    /// `C_nb`: body → NED.
    pub c_nb: Matrix3<f64>,
    /// Attitude covariance about N, E, D [rad²] and position covariance, NED [m²].
    pub att_cov_n: Matrix3<f64>,
    pub pos_cov_n: Matrix3<f64>,
}

/// Linear in position, SLERP in attitude, between the two solutions around `t`.
pub fn nav_at(sol: &[Solution], t: f64) -> Option<NavAt> {
    let i = sol.partition_point(|s| s.nav.t < t);
    let b = sol.get(i)?;
    let a = if i == 0 {
        if (b.nav.t - t).abs() > 1e-6 {
            return None;
        }
        b
    } else {
        &sol[i - 1]
    };
    let dt = b.nav.t - a.nav.t;
    let u = if dt > 0.0 {
        ((t - a.nav.t) / dt).clamp(0.0, 1.0)
    } else {
        0.0
    };
    if dt > 0.5 {
        return None;
    }
    let q = crate::attitude::slerp(&a.nav.q_nb, &b.nav.q_nb, u);
    let near = if u < 0.5 { a } else { b };
    let s = near.sigma.att_ned;
    Some(NavAt {
        pos: a.nav.pos.offset_ned(&(b.nav.pos.ned_from(&a.nav.pos) * u)),
        c_nb: *q.to_rotation_matrix().matrix(),
        att_cov_n: Matrix3::from_diagonal(&s.component_mul(&s)),
        pos_cov_n: near.pos_cov_ned,
    })
}

/// Settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraImuOptions {
    /// Prior mounting, used only to predict where the control points appear (the
    /// search windows); the solution does not start from it.
    pub prior_c_bc: Matrix3<f64>,
    pub prior_lever_b: Vector3<f64>,
    /// Control points used between these depths [m].
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Centroid noise (1σ per axis) [px].
    pub sigma_px: f64,
    /// First and second search half-windows [px].
    pub coarse_window_px: usize,
    pub fine_window_px: usize,
    /// Vision attitudes are carried by the INS's rotation to a time at most this
    /// far from a frame when no two solved frames bracket it [s] (the LN-200's
    /// 1°/h drifts 0.002° in 6 s). The camera sees the road only from ~12 m
    /// ahead, so at a mark's event no two marks are in view.
    pub transfer_max_s: f64,
}

impl Default for CameraImuOptions {
    fn default() -> Self {
        let m = crate::sim::camera::CameraMount::default();
        Self {
            prior_c_bc: m.c_bc,
            prior_lever_b: m.lever_b,
            min_range_m: 3.0,
            max_range_m: 25.0,
            sigma_px: 0.1,
            coarse_window_px: 110,
            fine_window_px: 40,
            transfer_max_s: 6.0,
        }
    }
}

/// The survey in the survey frame.
#[derive(Debug, Clone)]
pub struct Survey {
    pub frame: LocalFrame,
    pub marks: Vec<SurveyedMark>,
    /// Per mark, its control points in `l` [m] (lateral order).
    pub points_l: Vec<Vec<Vector3<f64>>>,
    pub sigma_m: f64,
}

impl Survey {
    pub fn new(marks: Vec<SurveyedMark>) -> Self {
        let frame = LocalFrame::new(marks[0].pos.geodetic());
        let points_l = marks
            .iter()
            .map(|m| {
                m.points
                    .iter()
                    .map(|p| frame.to_local(&Geodetic::new(p.lat_rad, p.lon_rad, p.h_m)))
                    .collect()
            })
            .collect();
        let sigma_m = marks.iter().map(|m| m.survey_sigma_m).fold(0.0, f64::max);
        Self {
            frame,
            marks,
            points_l,
            sigma_m,
        }
    }
}

/// One frame's result.
#[derive(Debug, Clone)]
pub struct FrameSolve {
    pub t: f64,
    pub pnp: PnpPose,
    /// Marks (ids) and points used.
    pub marks: Vec<u32>,
    pub points: usize,
    /// INS at the exposure: `C_lb`, attitude covariance in `l`, IMU position in `l`
    /// and its covariance.
    pub c_lb: Matrix3<f64>,
    pub att_cov_l: Matrix3<f64>,
    pub p_imu_l: Vector3<f64>,
    pub pos_cov_l: Matrix3<f64>,
}

impl FrameSolve {
    /// The closed form `C_bc = C_lbᵀ C_lc` (Eq. 6-5).
    pub fn c_bc(&self) -> Matrix3<f64> {
        self.c_lb.transpose() * self.pnp.c_lc
    }
}

/// Detects the control points in a grey frame (2×2 Bayer mean, whose pixel (u, v)
/// is centred at (u + ½, v + ½) of the mosaic) and solves the camera pose.
pub fn solve_frame(
    cam: &CameraModel,
    survey: &Survey,
    nav: &[Solution],
    opts: &CameraImuOptions,
    t: f64,
    gray: &[f32],
) -> Result<FrameSolve, String> {
    let n = nav_at(nav, t).ok_or("no navigation solution at the frame")?;
    let c_ln = survey.frame.c_ln(&n.pos);
    let c_lb = c_ln * n.c_nb;
    let p_imu_l = survey.frame.to_local(&n.pos);
    let c_lc0 = c_lb * opts.prior_c_bc;
    let p_cam0 = p_imu_l + c_lb * opts.prior_lever_b;
    // Predicted pixels of the points in range and well inside the image.
    let margin = 6.0;
    let mut cands: Vec<(usize, usize, Vector2<f64>)> = Vec::new();
    for (k, pts) in survey.points_l.iter().enumerate() {
        for (j, x) in pts.iter().enumerate() {
            let z = (c_lc0.transpose() * (x - p_cam0)).z;
            if z < opts.min_range_m || z > opts.max_range_m {
                continue;
            }
            if let Some(u) = project(cam, &c_lc0, &p_cam0, x)
                && u.x > margin
                && u.y > margin
                && u.x < cam.width as f64 - margin
                && u.y < cam.height as f64 - margin
            {
                cands.push((k, j, u));
            }
        }
    }
    let (w, h) = (cam.width, cam.height);
    let to_mosaic = Vector2::new(0.5, 0.5);
    // Coarse: the prior's error shifts all points alike; take the median shift.
    let coarse: Vec<Vector2<f64>> = cands
        .iter()
        .filter_map(|(_, _, u)| {
            find_disk(gray, w, h, *u - to_mosaic, opts.coarse_window_px)
                .map(|d| d.centre + to_mosaic - u)
        })
        .collect();
    tracing::debug!(t, predicted = ?cands.iter().map(|c| (c.0, c.1, c.2.x.round(), c.2.y.round())).collect::<Vec<_>>(), found = ?coarse.iter().map(|d| (d.x.round(), d.y.round())).collect::<Vec<_>>(), "control points");
    if coarse.len() < 3 {
        return Err(format!(
            "{} control points found near {} predicted",
            coarse.len(),
            cands.len()
        ));
    }
    let median = |f: &dyn Fn(&Vector2<f64>) -> f64| {
        let mut v: Vec<f64> = coarse.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let shift = Vector2::new(median(&|d| d.x), median(&|d| d.y));
    let mut pts = Vec::new();
    let mut px = Vec::new();
    let mut marks: Vec<u32> = Vec::new();
    for (k, j, u) in &cands {
        let guess = u + shift;
        if let Some(d) = find_disk(gray, w, h, guess - to_mosaic, opts.fine_window_px) {
            let c = d.centre + to_mosaic;
            if (c - guess).norm() < 0.6 * opts.fine_window_px as f64 {
                pts.push(survey.points_l[*k][*j]);
                px.push(c);
                let id = survey.marks[*k].id;
                if !marks.contains(&id) {
                    marks.push(id);
                }
            }
        }
    }
    if marks.len() < 2 || pts.len() < 6 {
        return Err(format!(
            "{} points on {} marks (≥ 6 on ≥ 2 needed)",
            pts.len(),
            marks.len()
        ));
    }
    let pnp = solve_pnp(cam, &pts, &px, opts.sigma_px, survey.sigma_m, None)
        .map_err(|e| e.to_string())?;
    Ok(FrameSolve {
        t,
        pnp,
        marks,
        points: pts.len(),
        c_lb,
        att_cov_l: c_ln * n.att_cov_n * c_ln.transpose(),
        p_imu_l,
        pos_cov_l: c_ln * n.pos_cov_n * c_ln.transpose(),
    })
}

/// Roll, pitch, yaw of a mounting in the convention of Table 8
/// ([`crate::sim::camera::CameraMount::from_table8`]): `C_bc = Rz(ψ)Ry(θ)Rx(φ)·C_vc`.
pub fn mount_rpy(c_bc: &Matrix3<f64>) -> Vector3<f64> {
    let (r, p, y) = Rotation3::from_matrix_unchecked(c_bc * c_vc_axes().transpose()).euler_angles();
    Vector3::new(r, p, y)
}

/// 3×3 Jacobian of [`mount_rpy`] with respect to a right perturbation of `c_bc`.
fn mount_rpy_jacobian(c_bc: &Matrix3<f64>) -> Matrix3<f64> {
    let mut j = Matrix3::zeros();
    for k in 0..3 {
        let mut d = Vector3::zeros();
        d[k] = 1e-6;
        let a = mount_rpy(&(c_bc * so3::exp(&d)));
        let b = mount_rpy(&(c_bc * so3::exp(&-d)));
        let mut g = (a - b) / 2e-6;
        g.z = wrap_pi(a.z - b.z) / 2e-6;
        j.set_column(k, &g);
    }
    j
}

/// How the vision attitude at an instant was obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VisionAt {
    /// SLERP between the frames just before and after (Eq. 6-1).
    Slerp { t0: f64, t1: f64 },
    /// The nearest solved frame, carried by the INS's rotation over `dt` [s].
    Transfer { dt: f64 },
}

/// The camera attitude `C_lc` at `t`. `frame_times`: every frame of the capture
/// in order; `solved`: the frames with a pose.
pub fn vision_at(
    frame_times: &[f64],
    solved: &[FrameSolve],
    nav: &[Solution],
    frame: &LocalFrame,
    t: f64,
    transfer_max_s: f64,
) -> Option<(Matrix3<f64>, VisionAt)> {
    let i = frame_times.partition_point(|&x| x <= t);
    let find = |tf: f64| solved.iter().find(|f| (f.t - tf).abs() < 1e-9);
    if i > 0
        && i < frame_times.len()
        && let (Some(a), Some(b)) = (find(frame_times[i - 1]), find(frame_times[i]))
    {
        let u = (t - a.t) / (b.t - a.t);
        return Some((
            so3::slerp(&a.pnp.c_lc, &b.pnp.c_lc, u),
            VisionAt::Slerp { t0: a.t, t1: b.t },
        ));
    }
    let f = solved
        .iter()
        .min_by(|a, b| (a.t - t).abs().total_cmp(&(b.t - t).abs()))?;
    if (f.t - t).abs() > transfer_max_s {
        return None;
    }
    let n = nav_at(nav, t)?;
    let c_lb_t = frame.c_ln(&n.pos) * n.c_nb;
    Some((
        c_lb_t * f.c_lb.transpose() * f.pnp.c_lc,
        VisionAt::Transfer { dt: t - f.t },
    ))
}

/// One mark's closed form at its tape event.
#[derive(Debug, Clone, Copy)]
pub struct MarkSolve {
    pub id: u32,
    pub t_event: f64,
    pub how: VisionAt,
    /// At the event (Eq. 6-5 with the vision attitude of Eq. 6-1).
    pub c_bc: Matrix3<f64>,
    /// The weighted mean of the closed forms of the frames that saw this mark
    /// (`None` if none did): what the mark itself contributes.
    pub c_bc_seen: Option<Matrix3<f64>>,
    pub frames_seen: usize,
}

/// Spread of a set of mount angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    pub n: usize,
    pub max_minus_min: Vector3<f64>,
    pub std: Vector3<f64>,
}

pub fn spread(rpy: &[Vector3<f64>]) -> Spread {
    let n = rpy.len();
    if n == 0 {
        return Spread {
            n,
            max_minus_min: Vector3::zeros(),
            std: Vector3::zeros(),
        };
    }
    let mean = rpy.iter().sum::<Vector3<f64>>() / n as f64;
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    let mut var = Vector3::zeros();
    for r in rpy {
        lo = lo.inf(r);
        hi = hi.sup(r);
        var += (r - mean).component_mul(&(r - mean));
    }
    Spread {
        n,
        max_minus_min: hi - lo,
        std: (var / (n.max(2) - 1) as f64).map(f64::sqrt),
    }
}

/// The calibration.
#[derive(Debug, Clone)]
pub struct CameraImuResult {
    pub c_bc: Matrix3<f64>,
    /// Covariance of `C_bc` (right tangent, camera axes) [rad²]: total, and the
    /// parts from the pixels (averaged over frames), the survey and the INS
    /// attitude (common to all frames).
    pub cov: Matrix3<f64>,
    pub cov_pixel: Matrix3<f64>,
    pub cov_survey: Matrix3<f64>,
    pub cov_ins: Matrix3<f64>,
    pub iterations: usize,
    pub rpy: Vector3<f64>,
    pub rpy_sigma: Vector3<f64>,
    pub frames: Vec<FrameSolve>,
    /// Closed form per frame, as mount angles.
    pub frame_rpy: Vec<Vector3<f64>>,
    pub frame_spread: Spread,
    pub marks: Vec<MarkSolve>,
    pub mark_spread: Spread,
    /// Lever arm from the PnP positions vs the INS positions, with 1σ.
    pub lever_b: Vector3<f64>,
    pub lever_sigma: Vector3<f64>,
}

/// Combines the solved frames (at least one) and the tape events `(id, t)`.
pub fn calibrate(
    frames: Vec<FrameSolve>,
    frame_times: &[f64],
    events: &[(u32, f64)],
    nav: &[Solution],
    survey: &Survey,
    opts: &CameraImuOptions,
) -> Result<CameraImuResult, String> {
    if frames.is_empty() {
        return Err("no frame saw two marks: nothing to calibrate from".into());
    }
    let mut obs = Vec::new();
    let (mut info_pix, mut cov_s, mut cov_i) =
        (Matrix3::zeros(), Matrix3::zeros(), Matrix3::zeros());
    for f in &frames {
        let c = f.pnp.c_lc;
        let pix = f.pnp.cov_pixel.fixed_view::<3, 3>(0, 0).into_owned();
        let sur = f.pnp.cov_survey.fixed_view::<3, 3>(0, 0).into_owned();
        let ins = c.transpose() * f.att_cov_l * c;
        obs.push((f.c_bc(), pix + sur + ins));
        info_pix += pix.try_inverse().ok_or("singular PnP covariance")?;
        cov_s += sur;
        cov_i += ins;
    }
    let nf = frames.len() as f64;
    let (cov_s, cov_i) = (cov_s / nf, cov_i / nf);
    let cov_pixel = info_pix.try_inverse().ok_or("singular pixel information")?;
    let mean = so3::weighted_mean(&obs).ok_or("rotation mean failed")?;
    let c_bc = mean.r;
    let cov = cov_pixel + cov_s + cov_i;
    let j = mount_rpy_jacobian(&c_bc);
    let rpy = mount_rpy(&c_bc);
    let rpy_sigma = (j * cov * j.transpose()).diagonal().map(f64::sqrt);
    let frame_rpy: Vec<Vector3<f64>> = frames.iter().map(|f| mount_rpy(&f.c_bc())).collect();
    let mut marks = Vec::new();
    for &(id, t) in events {
        let Some((c_lc, how)) = vision_at(
            frame_times,
            &frames,
            nav,
            &survey.frame,
            t,
            opts.transfer_max_s,
        ) else {
            continue;
        };
        let Some(n) = nav_at(nav, t) else { continue };
        let c_lb = survey.frame.c_ln(&n.pos) * n.c_nb;
        let seen: Vec<_> = frames
            .iter()
            .zip(&obs)
            .filter(|(f, _)| f.marks.contains(&id))
            .map(|(_, o)| *o)
            .collect();
        marks.push(MarkSolve {
            id,
            t_event: t,
            how,
            c_bc: c_lb.transpose() * c_lc,
            c_bc_seen: so3::weighted_mean(&seen).map(|m| m.r),
            frames_seen: seen.len(),
        });
    }
    let mark_rpy: Vec<Vector3<f64>> = marks
        .iter()
        .filter_map(|m| m.c_bc_seen.as_ref().map(mount_rpy))
        .collect();
    // Lever: p_cam = p_imu + C_lb·lever in every frame; the INS position error is
    // common to the frames of one pass, so it is not averaged down.
    let mut lever = Vector3::zeros();
    let (mut cov_pos, mut cov_pnp) = (Matrix3::zeros(), Matrix3::zeros());
    for f in &frames {
        lever += f.c_lb.transpose() * (f.pnp.p_l - f.p_imu_l);
        cov_pos += f.c_lb.transpose() * f.pos_cov_l * f.c_lb;
        let cp = f.pnp.cov().fixed_view::<3, 3>(3, 3).into_owned();
        cov_pnp += f.c_lb.transpose() * cp * f.c_lb;
    }
    let lever_b = lever / nf;
    let lever_sigma = (cov_pos / nf + cov_pnp / (nf * nf))
        .diagonal()
        .map(f64::sqrt);
    Ok(CameraImuResult {
        c_bc,
        cov,
        cov_pixel,
        cov_survey: cov_s,
        cov_ins: cov_i,
        iterations: mean.iterations,
        rpy,
        rpy_sigma,
        frame_spread: spread(&frame_rpy),
        frame_rpy,
        mark_spread: spread(&mark_rpy),
        marks,
        frames,
        lever_b,
        lever_sigma,
    })
}

/// A vehicle attitude (roll, pitch, yaw of body → NED) [rad].
pub type Rpy = Vector3<f64>;

fn rpy_of(c_nb: &Matrix3<f64>) -> Rpy {
    let (r, p, y) = Rotation3::from_matrix_unchecked(*c_nb).euler_angles();
    Vector3::new(r, p, y)
}

/// The vehicle's attitude at each mark from its survey alone: the cross-section's
/// line through the control points gives the across axis y (its dip and azimuth),
/// a quadratic through the marks' centre heights along the path the grade; then
/// roll from y_D = cos θ·sin φ and yaw from the horizontal part of y, which is
/// (sθsφ, cφ) turned by ψ.
pub fn survey_attitudes(survey: &Survey) -> Vec<Rpy> {
    let n = survey.marks.len();
    let centres: Vec<Vector3<f64>> = survey
        .points_l
        .iter()
        .map(|p| p.iter().sum::<Vector3<f64>>() / p.len() as f64)
        .collect();
    // Path distance along the centres (horizontal) and heights (−down).
    let mut s = vec![0.0; n];
    for k in 1..n {
        let d = centres[k] - centres[k - 1];
        s[k] = s[k - 1] + d.x.hypot(d.y);
    }
    let slope_at = |k: usize| -> f64 {
        if n < 2 {
            return 0.0;
        }
        // Least squares z(s) = a + b s (+ c s² with ≥ 3 marks).
        let deg = if n >= 3 { 2 } else { 1 };
        let m = nalgebra::DMatrix::from_fn(n, deg + 1, |i, j| s[i].powi(j as i32));
        let z = nalgebra::DVector::from_fn(n, |i, _| centres[i].z);
        let Ok(c) = nalgebra::SVD::new(m, true, true).solve(&z, 1e-12) else {
            return 0.0;
        };
        let dzds = c[1] + if deg == 2 { 2.0 * c[2] * s[k] } else { 0.0 };
        // Nose up when the road rises (down decreases).
        (-dzds).atan()
    };
    (0..n)
        .map(|k| {
            let p = &survey.points_l[k];
            let m = centres[k];
            let mut sc = Matrix3::zeros();
            for x in p {
                sc += (x - m) * (x - m).transpose();
            }
            let eig = sc.symmetric_eigen();
            let mut y: Vector3<f64> = eig.eigenvectors.column(eig.eigenvalues.imax()).into_owned();
            if y.dot(&(p[p.len() - 1] - p[0])) < 0.0 {
                y = -y;
            }
            let c_nl = survey
                .frame
                .c_ln(&survey.marks[k].pos.geodetic())
                .transpose();
            let y = (c_nl * y).normalize();
            let theta = slope_at(k);
            let phi = (y.z / theta.cos()).clamp(-1.0, 1.0).asin();
            let (a, b) = (theta.sin() * phi.sin(), phi.cos());
            let psi = wrap_pi(y.y.atan2(y.x) - b.atan2(a));
            Vector3::new(phi, theta, psi)
        })
        .collect()
}

/// Time the IMU reaches the mark after its event: the photo-eye sits
/// `trigger_forward_m` ahead of the IMU, so the IMU has that far to go.
pub fn time_over_mark(nav: &[Solution], t_event: f64, trigger_forward_m: f64) -> Option<f64> {
    let i = nav.partition_point(|s| s.nav.t < t_event);
    let start = nav_at(nav, t_event)?.pos;
    let mut prev = start;
    let mut dist = 0.0;
    let mut t_prev = t_event;
    for s in nav.get(i..)? {
        let step = s.nav.pos.ned_from(&prev);
        let d = step.x.hypot(step.y);
        if dist + d >= trigger_forward_m {
            let u = if d > 0.0 {
                (trigger_forward_m - dist) / d
            } else {
                0.0
            };
            return Some(t_prev + u * (s.nav.t - t_prev));
        }
        dist += d;
        prev = s.nav.pos;
        t_prev = s.nav.t;
        if s.nav.t - t_event > 30.0 {
            return None;
        }
    }
    None
}

/// Vehicle attitude at one mark: id, from the survey, from vision, from the INS.
pub type MarkAttitudes = (u32, Rpy, Rpy, Rpy);

/// One row set of the verification (Table 10): the vehicle's rotation from the
/// first to the last mark, as Euler-angle differences [rad].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verification {
    pub first_id: u32,
    pub last_id: u32,
    pub survey: Rpy,
    /// From the noise-free record (simulated captures).
    pub truth: Rpy,
    pub vision: Rpy,
    pub ins: Rpy,
}

fn diff(a: &Rpy, b: &Rpy) -> Rpy {
    Vector3::new(b.x - a.x, b.y - a.y, wrap_pi(b.z - a.z))
}

/// The survey check (Eqs. 6-12 … 6-16 with the rotations taken directly in the
/// survey frame): the vehicle attitudes at the first and last marks that have a
/// vision attitude when the IMU is over them, from the survey, from vision
/// (`C_nb = C_nl·C_lc·C_bcᵀ`) and from the INS.
pub fn verify(
    res: &CameraImuResult,
    frame_times: &[f64],
    events: &[(u32, f64)],
    nav: &[Solution],
    survey: &Survey,
    trigger_forward_m: f64,
    transfer_max_s: f64,
) -> Option<(Verification, Vec<MarkAttitudes>)> {
    let surveyed = survey_attitudes(survey);
    let mut rows = Vec::new();
    for &(id, t_e) in events {
        let Some(k) = survey.marks.iter().position(|m| m.id == id) else {
            continue;
        };
        let Some(t) = time_over_mark(nav, t_e, trigger_forward_m) else {
            continue;
        };
        let Some((c_lc, _)) = vision_at(
            frame_times,
            &res.frames,
            nav,
            &survey.frame,
            t,
            transfer_max_s,
        ) else {
            continue;
        };
        let Some(n) = nav_at(nav, t) else { continue };
        let c_nl = survey.frame.c_ln(&n.pos).transpose();
        let vis = rpy_of(&(c_nl * c_lc * res.c_bc.transpose()));
        rows.push((id, k, surveyed[k], vis, rpy_of(&n.c_nb)));
    }
    let (first, last) = (rows.first()?, rows.last()?);
    if first.0 == last.0 {
        return None;
    }
    let truth = |k: usize| Vector3::from(survey.marks[k].road_rpy_rad);
    let v = Verification {
        first_id: first.0,
        last_id: last.0,
        survey: diff(&first.2, &last.2),
        truth: diff(&truth(first.1), &truth(last.1)),
        vision: diff(&first.3, &last.3),
        ins: diff(&first.4, &last.4),
    };
    Some((
        v,
        rows.into_iter()
            .map(|(id, _, s, vi, i)| (id, s, vi, i))
            .collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mount_angles_round_trip_table8() {
        let m = crate::sim::camera::CameraMount::from_table8(
            -0.03304,
            0.01108,
            -0.08258,
            Vector3::zeros(),
        );
        let rpy = mount_rpy(&m.c_bc);
        assert!(
            (rpy - Vector3::new(-0.03304, 0.01108, -0.08258)).norm() < 1e-12,
            "{rpy}"
        );
        let j = mount_rpy_jacobian(&m.c_bc);
        // Near the identity mount the angles are the rotation vector in v axes.
        assert!((j.determinant().abs() - 1.0).abs() < 0.02, "{j}");
    }

    #[test]
    fn closed_form_and_refinement_recover_a_known_mount() {
        // Attitudes of the vehicle along a bend; the camera attitude is exactly
        // C_lb·C_bc plus small vision noise; the mean must come back to C_bc.
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let truth =
            crate::sim::camera::CameraMount::from_table8(-0.033, 0.011, -0.083, Vector3::zeros())
                .c_bc;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let sig = 2e-4;
        let obs: Vec<_> = (0..40)
            .map(|k| {
                let c_lb = so3::exp(&Vector3::new(
                    0.02 * (k as f64 * 0.3).sin(),
                    0.01,
                    1.5 + 0.01 * k as f64,
                ));
                let e = Vector3::from_fn(|_, _| {
                    sig * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng)
                });
                let c_lc = c_lb * truth * so3::exp(&e);
                (c_lb.transpose() * c_lc, Matrix3::identity() * sig * sig)
            })
            .collect();
        let m = so3::weighted_mean(&obs).unwrap();
        let err = mount_rpy(&m.r) - mount_rpy(&truth);
        // 3σ of the mean of 40: 3·2e-4/√40 ≈ 1e-4 rad.
        assert!(err.amax() < 1e-4, "{err}");
        assert!(
            m.cov
                .diagonal()
                .iter()
                .all(|v| (v.sqrt() - sig / 40f64.sqrt()).abs() < 1e-9)
        );
    }
}
