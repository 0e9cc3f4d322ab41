//! `georef replay`: runs recorded IMU and GNSS through the navigator in time order and
//! hands every solution epoch to a sink. No wall clock, no threads: the same input gives
//! the same output, bit for bit.

use crate::config::FilterParams;
use crate::filter::measurements::RelativePose;
use crate::fusion::{DmiReading, NavStats, Navigator, Solution};
use crate::ins::{ImuSample, NavState};
use crate::measurement::GnssFix;
use crate::timeline::{Event, Timed, Timeline};

/// One aiding measurement in the replay's time order.
#[derive(Debug, Clone, Copy)]
enum Aiding {
    Gnss(GnssFix),
    Dmi(DmiReading),
    /// A relative pose ending now (applied before the clone of the same epoch).
    Vision(RelativePose),
    /// A frame epoch: clone the pose for the relative pose that starts here.
    CameraEpoch(f64),
}

impl Aiding {
    fn rank(&self) -> u8 {
        match self {
            Aiding::Gnss(_) => 0,
            Aiding::Dmi(_) => 1,
            Aiding::Vision(_) => 2,
            Aiding::CameraEpoch(_) => 3,
        }
    }
}

impl Timed for Aiding {
    fn time(&self) -> f64 {
        match self {
            Aiding::Gnss(f) => f.t,
            Aiding::Dmi(d) => d.t,
            Aiding::Vision(v) => v.t1,
            Aiding::CameraEpoch(t) => *t,
        }
    }
}

/// What to replay and how.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// GNSS is ignored inside these windows [s].
    pub outages: Vec<(f64, f64)>,
    /// Known initial state at the start (otherwise the filter aligns itself).
    pub init: Option<NavState>,
    /// Ignore data before this time [s].
    pub start: Option<f64>,
    /// Stop after this time [s].
    pub end: Option<f64>,
    /// Emit solutions at this rate [Hz] instead of at every IMU epoch.
    pub out_rate: Option<f64>,
    /// Show a progress bar (only on a terminal).
    pub progress: bool,
    /// DMI readings (sorted by time).
    pub dmi: Vec<DmiReading>,
    /// Relative poses between camera frames (rows of `rel.csv`).
    pub vo: Vec<RelativePose>,
    /// DMI distance per tick [m] (overrides the configuration).
    pub dmi_m_per_tick: Option<f64>,
    /// Camera mounting (overrides the configuration's rotation and lever arm; the time
    /// offset is `camera_time_offset` or `vision_aiding.time_offset_s`).
    pub camera: Option<crate::filter::measurements::CameraExtrinsics>,
    /// Camera time offset [s] (overrides `vision_aiding.time_offset_s`).
    pub camera_time_offset: Option<f64>,
    /// Refine the camera–IMU calibration online or hold it fixed (overrides
    /// `vision_aiding.estimate_extrinsics`).
    pub estimate_camera_imu: Option<bool>,
    /// Turn the non-holonomic constraint off.
    pub no_nhc: bool,
    /// Vision measurement model (overrides `vision_aiding.formulation`).
    pub vision_formulation: Option<crate::config::VisionFormulation>,
    /// Centralised (default) or through the vision-only local filter.
    pub vision_architecture: crate::config::VisionArchitecture,
    /// The local filter's settings (decentralised only).
    pub vision_local: crate::vision::local_filter::LocalFilterParams,
    /// Rauch–Tung–Striebel smoothing: the sink gets the smoothed solutions, after the
    /// forward pass (which is kept in memory: about 0.6 MB per second of run).
    pub smooth: bool,
}

/// Counters of one replay.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    pub stats: NavStats,
    pub solutions: u64,
    pub gnss_in_outages: u64,
    pub late_measurements: usize,
    pub first_solution_t: Option<f64>,
    /// The camera–IMU calibration at the end, when it was estimated online.
    pub camera_estimate: Option<CameraEstimate>,
    /// The installation (mounting, lever arms, latencies, DMI scale) at the end.
    pub installation: Option<crate::filter::InstallationEstimate>,
    /// The decentralised pre-stage's summary (its per-row output is not kept).
    pub vision_prestage: Option<PrestageSummary>,
}

/// The online camera–IMU calibration at the end of a replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraEstimate {
    pub configured: crate::filter::measurements::CameraExtrinsics,
    pub estimated: crate::filter::measurements::CameraExtrinsics,
    /// The mounting correction `Log(C_bc(est) C_bc(configured)ᵀ)` in body axes
    /// (x forward: roll, y right: pitch, z down: yaw) [rad].
    pub mount_correction_b: nalgebra::Vector3<f64>,
    /// 1σ of the mounting rotation [rad, body axes], lever arm [m] and time offset [s].
    pub sigma_mount: nalgebra::Vector3<f64>,
    pub sigma_lever: nalgebra::Vector3<f64>,
    pub sigma_time_offset: f64,
}

impl CameraEstimate {
    fn of(
        f: &crate::filter::NavFilter,
        configured: crate::filter::measurements::CameraExtrinsics,
    ) -> Option<Self> {
        use crate::filter::Block;
        let estimated = *f.camera()?;
        if !f.estimates_camera() {
            return None;
        }
        let r = nalgebra::Rotation3::from_matrix_unchecked(
            estimated.c_bc * configured.c_bc.transpose(),
        );
        let cov = f.covariance();
        Some(Self {
            configured,
            estimated,
            mount_correction_b: r.scaled_axis(),
            sigma_mount: cov.sigma3(Block::CamAtt),
            sigma_lever: cov.sigma3(Block::CamLever),
            sigma_time_offset: cov.sigma1(Block::CamDt),
        })
    }
}

/// What the vision-only local filter handed to the master.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrestageSummary {
    pub rows: usize,
    pub starts: usize,
    pub passed_through: usize,
    pub rejected: usize,
    /// The master's rotation and direction 1σ [rad] (median over the rows) and the
    /// 10th–90th percentiles of the rows'.
    pub rotation_sigma: f64,
    pub direction_sigma: f64,
    pub rotation_sigma_p10_p90: (f64, f64),
    pub direction_sigma_p10_p90: (f64, f64),
}

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Timeline(#[from] crate::timeline::TimelineError),
    #[error("writing the solution: {0}")]
    Output(#[from] std::io::Error),
    #[error("no IMU samples in the selected time span")]
    NoImu,
    #[error("DMI readings given but no distance per tick: give --dmi-scale (or dmi.m_per_tick)")]
    NoDmiScale,
    #[error(
        "relative poses given but no camera mounting: give --camera-imu (or vision_aiding.mount_rpy_deg)"
    )]
    NoCameraMount,
    #[error("DMI readings or relative poses given but [dmi] / [vision_aiding] is disabled")]
    AidingDisabled,
}

/// Replays `imu` (sensor frame) and `gnss`, calling `sink` for each solution epoch.
pub fn replay(
    imu: &[ImuSample],
    gnss: &[GnssFix],
    params: &FilterParams,
    opts: &ReplayOptions,
    mut sink: impl FnMut(&Solution) -> std::io::Result<()>,
) -> Result<ReplayReport, ReplayError> {
    let start = opts.start.unwrap_or(f64::NEG_INFINITY);
    let end = opts.end.unwrap_or(f64::INFINITY);
    // Samples whose interval starts at or after `start`.
    let first = imu.partition_point(|s| s.t - s.dt < start - 1e-9);
    let last = imu.partition_point(|s| s.t <= end + 1e-9);
    let imu = imu.get(first..last.max(first)).unwrap_or_default();
    if imu.is_empty() {
        return Err(ReplayError::NoImu);
    }
    let mut params = params.clone();
    if opts.no_nhc {
        params.nhc = None;
    }
    if let (Some(d), Some(m)) = (params.dmi.as_mut(), opts.dmi_m_per_tick) {
        d.m_per_tick = m;
    }
    if let (Some(v), Some(c)) = (params.vision.as_mut(), opts.camera) {
        v.c_bc = Some(c.c_bc);
        v.lever_b = c.lever_b;
    }
    if let (Some(v), Some(dt)) = (params.vision.as_mut(), opts.camera_time_offset) {
        v.time_offset = dt;
    }
    if let (Some(v), Some(e)) = (params.vision.as_mut(), opts.estimate_camera_imu) {
        v.estimate_extrinsics = e;
    }
    if let (Some(v), Some(f)) = (params.vision.as_mut(), opts.vision_formulation) {
        v.formulation = f;
    }
    if !opts.dmi.is_empty() {
        match &params.dmi {
            None => return Err(ReplayError::AidingDisabled),
            Some(d) if d.m_per_tick <= 0.0 => return Err(ReplayError::NoDmiScale),
            _ => {}
        }
    } else {
        // No readings: no DMI states to carry.
        params.dmi = None;
    }
    if !opts.vo.is_empty() {
        match &params.vision {
            None => return Err(ReplayError::AidingDisabled),
            Some(v) if v.c_bc.is_none() => return Err(ReplayError::NoCameraMount),
            _ => {}
        }
    } else {
        // No relative poses: no clone or camera states to carry.
        params.vision = None;
    }
    let mut report = ReplayReport::default();
    let prestaged;
    let vo: &[RelativePose] = match (params.vision.as_mut(), opts.vision_architecture) {
        (Some(v), crate::config::VisionArchitecture::Decentralised) if !opts.vo.is_empty() => {
            let d = crate::vision::local_filter::decentralise(
                &opts.vo,
                v.rotation_sigma,
                v.direction_sigma,
                &opts.vision_local,
            );
            // The master takes the local filter's long-run σ in place of the raw ones.
            v.rotation_sigma = d.rotation_sigma;
            v.direction_sigma = d.direction_sigma;
            report.vision_prestage = Some(PrestageSummary {
                rows: d.poses.len(),
                starts: d.starts,
                passed_through: d.passed_through,
                rejected: d.rejected,
                rotation_sigma: d.rotation_sigma,
                direction_sigma: d.direction_sigma,
                rotation_sigma_p10_p90: d.rotation_sigma_p10_p90,
                direction_sigma_p10_p90: d.direction_sigma_p10_p90,
            });
            tracing::info!(
                rows = d.poses.len(),
                starts = d.starts,
                passed_through = d.passed_through,
                rejected = d.rejected,
                "vision-only local filter: master σ rotation {:.4}° (rows 10–90 %: {:.4}–{:.4}°), direction {:.3}° ({:.3}–{:.3}°)",
                d.rotation_sigma.to_degrees(),
                d.rotation_sigma_p10_p90.0.to_degrees(),
                d.rotation_sigma_p10_p90.1.to_degrees(),
                d.direction_sigma.to_degrees(),
                d.direction_sigma_p10_p90.0.to_degrees(),
                d.direction_sigma_p10_p90.1.to_degrees(),
            );
            prestaged = d.relative_poses();
            &prestaged
        }
        _ => &opts.vo,
    };
    let params = &params;
    let in_outage = |t: f64| opts.outages.iter().any(|(a, b)| t >= *a && t <= *b);
    // Fixes before the first IMU interval are not "late", just outside the span.
    let t_first = imu[0].t - imu[0].dt;
    let mut aiding: Vec<Aiding> = gnss
        .iter()
        .copied()
        .filter(|f| f.t >= t_first - 1e-6 && !in_outage(f.t))
        .map(Aiding::Gnss)
        .chain(opts.dmi.iter().copied().map(Aiding::Dmi))
        .collect();
    for rel in vo {
        aiding.push(Aiding::CameraEpoch(rel.t0));
        aiding.push(Aiding::Vision(*rel));
    }
    aiding.retain(|a| a.time() >= t_first - 1e-6);
    // Stable: equal times keep GNSS, DMI, the relative pose that ends there, then the
    // clone for the one that starts there.
    aiding.sort_by(|a, b| a.time().total_cmp(&b.time()).then(a.rank().cmp(&b.rank())));
    aiding.dedup_by(
        |a, b| matches!((a, b), (Aiding::CameraEpoch(x), Aiding::CameraEpoch(y)) if x == y),
    );
    report.gnss_in_outages = gnss
        .iter()
        .filter(|f| in_outage(f.t) && f.t >= start && f.t <= end)
        .count() as u64;

    let mut nav = match opts.init {
        Some(s) => Navigator::with_initial_state(params.clone(), s),
        None => Navigator::new(params.clone()),
    };
    let bar = progress_bar(opts.progress, imu.len() as u64);
    let mut timeline = Timeline::new(imu.iter().copied(), aiding.into_iter(), 1e-6);
    let mut last_slot = i64::MIN;
    let mut count = 0u64;
    // Smoothing: forward solutions with the index of the log record they follow.
    let mut forward: Vec<(Solution, usize)> = Vec::new();
    let mut logging = false;
    while let Some(event) = timeline.next_event() {
        match event? {
            Event::Measurement(Aiding::Gnss(fix)) => nav.push_gnss(&fix),
            Event::Measurement(Aiding::Dmi(d)) => nav.push_dmi(&d),
            Event::Measurement(Aiding::Vision(v)) => nav.push_relative_pose(&v),
            Event::Measurement(Aiding::CameraEpoch(_)) => nav.push_camera_epoch(),
            Event::Imu { sample, epoch } => {
                nav.push_imu(&sample);
                if !epoch {
                    continue;
                }
                count += 1;
                if count.is_multiple_of(4096)
                    && let Some(b) = &bar
                {
                    b.set_position(count);
                }
                let Some(sol) = nav.solution() else { continue };
                if let Some(rate) = opts.out_rate {
                    let slot = (sol.nav.t * rate + 1e-6).floor() as i64;
                    let on_grid = (sol.nav.t * rate - slot as f64) < sample.dt * rate * 0.5;
                    if slot == last_slot || !on_grid {
                        continue;
                    }
                    last_slot = slot;
                }
                report.first_solution_t.get_or_insert(sol.nav.t);
                report.solutions += 1;
                if opts.smooth {
                    if !logging {
                        logging = nav.start_smoother_log();
                    }
                    let k = nav
                        .filter()
                        .and_then(|f| f.smoother_log())
                        .map_or(0, |l| l.len().saturating_sub(1));
                    forward.push((sol, k));
                } else {
                    sink(&sol)?;
                }
            }
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    report.late_measurements = timeline.late;
    report.stats = nav.stats.clone();
    report.installation = nav.filter().map(|f| f.installation_estimate());
    if let (Some(f), Some(configured)) = (
        nav.filter(),
        params.vision.as_ref().and_then(|v| v.camera()),
    ) {
        report.camera_estimate = CameraEstimate::of(f, configured);
    }
    if opts.smooth {
        let log = nav.filter().and_then(|f| f.smoother_log());
        match log {
            Some(log) => {
                let inst = nav.filter().map_or_else(
                    || crate::filter::Installation::configured(params),
                    |f| *f.installation(),
                );
                for s in smooth_solutions(log, inst, &forward) {
                    sink(&s)?;
                }
            }
            None => {
                for (s, _) in &forward {
                    sink(s)?;
                }
            }
        }
    }
    Ok(report)
}

/// The forward solutions corrected by the RTS backward pass: between two logged
/// epochs the smoothed correction is interpolated linearly in time from the first's
/// posterior to the second's prior (both are states the forward pass held), and so is
/// the smoothed covariance.
fn smooth_solutions(
    log: &crate::filter::smoother::SmootherLog,
    installation: crate::filter::Installation,
    forward: &[(Solution, usize)],
) -> Vec<Solution> {
    use crate::filter::layout::{ATT, POS, VEL};
    let sm = log.smooth();
    let layout = log.layout();
    let n = log.len();
    forward
        .iter()
        .map(|(sol, k)| {
            let k = (*k).min(n - 1);
            let (d, p) = if k + 1 < n {
                let (t0, t1) = (log.time(k), log.time(k + 1));
                let w = if t1 > t0 {
                    ((sol.nav.t - t0) / (t1 - t0)).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                (
                    sm.d_post[k] * (1.0 - w) + sm.d_prior[k + 1] * w,
                    &sm.p_s[k] * (1.0 - w) + &sm.p_s[k + 1] * w,
                )
            } else {
                (sm.d_post[k], sm.p_s[k].clone())
            };
            let nominal = crate::filter::smoother::Nominal::of_pose(sol.nav, installation);
            let mut s = *sol;
            s.nav = nominal.corrected(layout, &d).nav;
            s.nav.t = sol.nav.t;
            let sd = |o: usize| {
                nalgebra::Vector3::new(
                    p[(o, o)].max(0.0).sqrt(),
                    p[(o + 1, o + 1)].max(0.0).sqrt(),
                    p[(o + 2, o + 2)].max(0.0).sqrt(),
                )
            };
            s.sigma.pos_ned = sd(POS);
            s.sigma.vel_ned = sd(VEL);
            s.sigma.att_ned = sd(ATT);
            s.pos_cov_ned = p.fixed_view::<3, 3>(POS, POS).into_owned();
            s
        })
        .collect()
}

pub(crate) fn progress_bar(wanted: bool, len: u64) -> Option<indicatif::ProgressBar> {
    use std::io::IsTerminal;
    if !wanted || !std::io::stderr().is_terminal() {
        return None;
    }
    let bar = indicatif::ProgressBar::new(len);
    if let Ok(style) = indicatif::ProgressStyle::with_template("{bar:40} {percent:>3}% {eta} left")
    {
        bar.set_style(style);
    }
    Some(bar)
}
