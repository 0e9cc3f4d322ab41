//! `georef replay`: runs recorded IMU and GNSS through the navigator in time order and
//! hands every solution epoch to a sink. No wall clock, no threads: the same input gives
//! the same output, bit for bit.

use crate::config::FilterParams;
use crate::fusion::{NavStats, Navigator, Solution};
use crate::ins::{ImuSample, NavState};
use crate::measurement::GnssFix;
use crate::timeline::{Event, Timeline};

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
}

/// Counters of one replay.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    pub stats: NavStats,
    pub solutions: u64,
    pub gnss_in_outages: u64,
    pub late_measurements: usize,
    pub first_solution_t: Option<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Timeline(#[from] crate::timeline::TimelineError),
    #[error("writing the solution: {0}")]
    Output(#[from] std::io::Error),
    #[error("no IMU samples in the selected time span")]
    NoImu,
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
    let mut report = ReplayReport::default();
    let in_outage = |t: f64| opts.outages.iter().any(|(a, b)| t >= *a && t <= *b);
    // Fixes before the first IMU interval are not "late", just outside the span.
    let t_first = imu[0].t - imu[0].dt;
    let gnss_iter = gnss
        .iter()
        .copied()
        .filter(|f| f.t >= t_first - 1e-6 && !in_outage(f.t));
    report.gnss_in_outages = gnss
        .iter()
        .filter(|f| in_outage(f.t) && f.t >= start && f.t <= end)
        .count() as u64;

    let mut nav = match opts.init {
        Some(s) => Navigator::with_initial_state(params.clone(), s),
        None => Navigator::new(params.clone()),
    };
    let bar = progress_bar(opts.progress, imu.len() as u64);
    let mut timeline = Timeline::new(imu.iter().copied(), gnss_iter, 1e-6);
    let mut last_slot = i64::MIN;
    let mut count = 0u64;
    while let Some(event) = timeline.next_event() {
        match event? {
            Event::Measurement(fix) => nav.push_gnss(&fix),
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
                sink(&sol)?;
            }
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    report.late_measurements = timeline.late;
    report.stats = nav.stats.clone();
    Ok(report)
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
