//! The acceptance scenarios of the navigation core, as one function each run uses:
//! simulate a route, replay it through the same pipeline as `georef replay`, and
//! measure the errors against the simulator's truth.

use super::replay::{ReplayOptions, replay};
use super::simulate::{SimOptions, SimRun, simulate};
use crate::config::FilterParams;
use crate::eval::{self, EpochError, Reference, Summary};
use crate::fusion::Solution;
use crate::sim::Route;

/// How the run is started and aided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// From the true state at the end of the initial stop.
    TrueStateAfterStop,
    /// Self-alignment from the first sample.
    SelfAlign,
}

#[derive(Debug, Clone)]
pub struct ScenarioResult {
    pub errors: Vec<EpochError>,
    pub summary: Summary,
    /// Horizontal error at the end of each outage [m].
    pub end_of_outage_horizontal: Vec<f64>,
    /// Yaw error at the end of each outage [rad].
    pub end_of_outage_yaw: Vec<f64>,
    pub outages: Vec<(f64, f64)>,
    pub run_start: f64,
    pub gnss_used: u64,
    pub gnss_rejected: u64,
}

/// Simulates `route` with `sim` and replays it.
pub fn run(
    route: &Route,
    sim: &SimOptions,
    params: &FilterParams,
    start: Start,
    with_outages: bool,
) -> ScenarioResult {
    match simulate(route, sim) {
        Ok(run) => replay_run(&run, params, start, with_outages),
        Err(e) => panic!("scenario {}: {e}", route.name),
    }
}

/// Replays an already simulated run.
pub fn replay_run(
    run: &SimRun,
    params: &FilterParams,
    start: Start,
    with_outages: bool,
) -> ScenarioResult {
    // The simulated installation's lever arm, as a real installation's config would.
    let params = &FilterParams {
        gnss_lever_b: run.gnss_lever_b,
        ..params.clone()
    };
    let reference = Reference::new(run.truth.clone()).unwrap_or_else(|e| panic!("truth: {e}"));
    let mut opts = ReplayOptions {
        outages: if with_outages {
            run.outages.clone()
        } else {
            vec![]
        },
        ..Default::default()
    };
    let run_start = match start {
        Start::TrueStateAfterStop => {
            let t = run.motion_start;
            opts.start = Some(t);
            opts.init = reference.at(t);
            t
        }
        Start::SelfAlign => run.truth.first().map(|s| s.t).unwrap_or(0.0),
    };
    let mut sols: Vec<Solution> = Vec::with_capacity(run.imu.len());
    let report = replay(&run.imu, &run.gnss, params, &opts, |s| {
        sols.push(*s);
        Ok(())
    })
    .unwrap_or_else(|e| panic!("replay: {e}"));
    let errors = eval::solution_errors(&sols, &reference);
    let summary = eval::summarize(&errors);
    let ends: Vec<_> = opts
        .outages
        .iter()
        .filter_map(|(_, b)| eval::error_at(&errors, *b).copied())
        .collect();
    ScenarioResult {
        summary,
        end_of_outage_horizontal: ends.iter().map(|e| e.horizontal()).collect(),
        end_of_outage_yaw: ends.iter().map(|e| e.rpy.z).collect(),
        outages: opts.outages,
        errors,
        run_start,
        gnss_used: report.stats.gnss_used,
        gnss_rejected: report.stats.gnss_rejected,
    }
}

/// Median of a slice (NaN for an empty one).
pub fn median(v: &[f64]) -> f64 {
    crate::eval::table::median(v.to_vec()).unwrap_or(f64::NAN)
}
