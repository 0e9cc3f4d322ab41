//! `georef geometry cross-slope --capture FILE.mcap --out slopes.csv [--plot DIR]`:
//! the road's cross-slope from the bumper lasers (`/laser/raw`) and the roll and
//! pitch of *our own* navigation solution (the capture replayed through the filter,
//! GNSS- and DMI-aided, RTS-smoothed unless `--no-smooth`). A simulated capture's
//! road truth (`/truth/road`) is used only to evaluate.
//!
//! Every laser sample gets both fits ([`crate::geometry::cross_slope`]); samples
//! are averaged into stations every `--interval-m` of travel (0: one row per
//! sample). `slopes.csv` columns:
//!
//! | column | meaning |
//! |---|---|
//! | `sow` | mean sample time of the station [GPS s of week] |
//! | `distance_m` | along-track distance of the bumper from the start of the solution [m] |
//! | `samples` | laser samples averaged |
//! | `slope_pct` | the `--fit` choice (parabolic unless `--fit linear`) [%] |
//! | `linear_slope_pct` | Eq. 3-6 fit in the level frame [%] |
//! | `parabolic_slope_pct` | Eq. 3-7 fit extended over the assumed lane, Eq. 3-2 [%] |
//! | `bumper_slope_pct` | the lasers' line in the bumper frame, the seed's α [%] |
//! | `roll_deg`, `pitch_deg` | our solution's attitude at the samples [deg] |
//! | `grade_pct` | road grade from the rear laser and the bumper laser in line with it [%, + climbing] |
//! | `r_linear`, `r_parabolic` | mean correlation coefficients of the fits |
//! | `true_slope_pct` | simulator: the lane's cross-slope (Eq. 3-2) under the bumper [%] |
//! | `true_blend` | simulator: 0 normal crown … 1 full superelevation |
//! | `true_grade_pct` | simulator: tan of the true pitch (the vehicle pitches with the grade) [%] |
//!
//! Slopes are positive when the road falls to the right in the direction of travel
//! (the sign of the van's roll on it). Empty fields: not computed or no truth.

use crate::app::capture_replay::{capture_aiding, decode, replay_capture};
use crate::app::replay::ReplayOptions;
use crate::capture::decode::{LaserSample, TruthRoad};
use crate::capture::devices::LaserDevice;
use crate::eval::plot::{Figure, PlotResult, axis_label, save};
use crate::geometry::cross_slope::{BumperLaser, LaneAssumption, RoadFrame, grade, slopes};
use crate::ins::NavState;
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use nalgebra::Vector3;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Which fit `slope_pct` reports (and which columns are filled).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Default)]
pub enum FitChoice {
    Linear,
    Parabolic,
    /// Both columns; `slope_pct` is the parabolic one.
    #[default]
    Both,
}

#[derive(Debug, Args)]
pub struct CrossSlopeArgs {
    /// The capture (MCAP) with `/laser/raw` and the IMU.
    #[arg(long)]
    pub capture: PathBuf,
    /// Output CSV.
    #[arg(long)]
    pub out: PathBuf,
    /// Folder for plots.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Lane width for extending the parabolic fit (Eq. 3-2) [m] (12 ft).
    #[arg(long, default_value_t = 3.6576)]
    pub lane_width_m: f64,
    /// The van's centreline right of the lane's centre [m] (the seed assumes 0:
    /// the van in the middle of its lane).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub lane_offset_m: f64,
    /// Fits to compute.
    #[arg(long, value_enum, default_value_t = FitChoice::Both)]
    pub fit: FitChoice,
    /// Station spacing: samples averaged over this much travel [m]; 0 writes every
    /// sample.
    #[arg(long, default_value_t = 10.0)]
    pub interval_m: f64,
    /// Samples while slower than this are left out (standing still says nothing
    /// new about the road) [m/s].
    #[arg(long, default_value_t = 1.0)]
    pub min_speed_mps: f64,
    /// Use the forward filter's attitude instead of the RTS-smoothed one.
    #[arg(long)]
    pub no_smooth: bool,
    /// Replay without the capture's DMI.
    #[arg(long)]
    pub no_dmi: bool,
    /// Evaluation only: level the lasers with the simulator's true attitude instead
    /// of our solution (separates the fits' errors from the navigation's).
    #[arg(long)]
    pub truth_attitude: bool,
}

/// Settings of the computation.
#[derive(Debug, Clone, Copy)]
pub struct CrossSlopeOptions {
    pub lane: LaneAssumption,
    pub fit: FitChoice,
    pub interval_m: f64,
    pub min_speed_mps: f64,
    pub smooth: bool,
    pub use_dmi: bool,
    /// Level with the capture's truth attitude (evaluation only).
    pub truth_attitude: bool,
}

impl Default for CrossSlopeOptions {
    fn default() -> Self {
        Self {
            lane: LaneAssumption {
                lane_width_m: 3.6576,
                van_offset_m: 0.0,
            },
            fit: FitChoice::Both,
            interval_m: 10.0,
            min_speed_mps: 1.0,
            smooth: true,
            use_dmi: true,
            truth_attitude: false,
        }
    }
}

/// One row of `slopes.csv` (slopes in m/m here; the CSV writes %).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Station {
    pub sow: f64,
    pub distance_m: f64,
    pub samples: usize,
    pub linear: Option<f64>,
    pub parabolic: Option<f64>,
    pub bumper: f64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub r_linear: Option<f64>,
    pub r_parabolic: Option<f64>,
    pub truth: Option<f64>,
    pub true_blend: Option<f64>,
    pub grade: Option<f64>,
    pub true_grade: Option<f64>,
}

impl Station {
    /// The `--fit` choice.
    pub fn slope(&self, fit: FitChoice) -> Option<f64> {
        match fit {
            FitChoice::Linear => self.linear,
            FitChoice::Parabolic | FitChoice::Both => self.parabolic,
        }
    }
}

/// Where on the road a station lies (from the truth's blend).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Region {
    Crown,
    Runoff,
    Superelevation,
}

impl Region {
    pub fn of(blend: f64) -> Region {
        if blend < 1e-6 {
            Region::Crown
        } else if blend > 1.0 - 1e-6 {
            Region::Superelevation
        } else {
            Region::Runoff
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Region::Crown => "normal crown",
            Region::Runoff => "runoff (spirals)",
            Region::Superelevation => "superelevation",
        }
    }
}

/// Error statistics of one fit over some stations [m/m].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ErrorStats {
    pub n: usize,
    pub mean: f64,
    pub rms: f64,
    pub max_abs: f64,
}

impl ErrorStats {
    pub fn of(errors: impl Iterator<Item = f64>) -> ErrorStats {
        let e: Vec<f64> = errors.collect();
        if e.is_empty() {
            return ErrorStats::default();
        }
        let n = e.len() as f64;
        ErrorStats {
            n: e.len(),
            mean: e.iter().sum::<f64>() / n,
            rms: (e.iter().map(|x| x * x).sum::<f64>() / n).sqrt(),
            max_abs: e.iter().fold(0.0, |m, x| m.max(x.abs())),
        }
    }
}

/// A computed run.
#[derive(Debug, Clone)]
pub struct CrossSlopeRun {
    pub stations: Vec<Station>,
    /// Laser samples used, and left out (too slow, outside the solution, no fit).
    pub samples_used: usize,
    pub samples_skipped: usize,
    pub has_truth: bool,
}

/// The rear laser and the bumper laser in line with it (nearest laterally), as
/// indices into the device's channels.
fn grade_pair(dev: &LaserDevice) -> Option<(usize, usize)> {
    let rear = dev.channels.iter().position(|c| !c.bumper)?;
    let y = dev.channels[rear].mount_b_m[1];
    let front = dev
        .channels
        .iter()
        .enumerate()
        .filter(|(_, c)| c.bumper)
        .min_by(|a, b| {
            (a.1.mount_b_m[1] - y)
                .abs()
                .total_cmp(&(b.1.mount_b_m[1] - y).abs())
        })?
        .0;
    Some((front, rear))
}

impl CrossSlopeRun {
    /// Errors of one fit against the truth, over all stations or one region.
    pub fn errors(&self, fit: FitChoice, region: Option<Region>) -> ErrorStats {
        ErrorStats::of(self.stations.iter().filter_map(|s| {
            let r = Region::of(s.true_blend?);
            if region.is_some_and(|x| x != r) {
                return None;
            }
            Some(s.slope(fit)? - s.truth?)
        }))
    }
}

/// The bumper lasers of the device record, with their indices in the frame.
pub fn bumper_lasers(dev: &LaserDevice) -> (Vec<usize>, Vec<BumperLaser>) {
    dev.channels
        .iter()
        .enumerate()
        .filter(|(_, c)| c.bumper)
        .map(|(i, c)| {
            (
                i,
                BumperLaser {
                    mount_b: Vector3::from(c.mount_b_m),
                    beam_b: Vector3::from(c.beam_b).normalize(),
                },
            )
        })
        .unzip()
}

/// The attitude (roll, pitch) and distance travelled at `t` from a sequence of
/// navigation states (our solution), slerped between epochs; `None` outside them.
struct Attitude<'a> {
    sols: &'a [NavState],
    /// Horizontal distance travelled at each solution [m] (trapezoid on the speed).
    dist: Vec<f64>,
}

impl<'a> Attitude<'a> {
    fn new(sols: &'a [NavState]) -> Self {
        let mut dist = Vec::with_capacity(sols.len());
        let mut d = 0.0;
        for (k, s) in sols.iter().enumerate() {
            if k > 0 {
                let a = &sols[k - 1];
                let dt = s.t - a.t;
                d += 0.5 * dt * (a.v_n.xy().norm() + s.v_n.xy().norm());
            }
            dist.push(d);
        }
        Self { sols, dist }
    }

    /// The road's direction where the van's reference point (the IMU) was at
    /// distance `d`: (course over ground [rad], grade) from the velocity there;
    /// `None` outside the run or standing.
    fn road_at_distance(&self, d: f64) -> Option<(f64, f64)> {
        let j = self.dist.partition_point(|&x| x < d);
        if j == 0 || j >= self.sols.len() {
            return None;
        }
        let (a, b) = (&self.sols[j - 1], &self.sols[j]);
        let span = self.dist[j] - self.dist[j - 1];
        let f = if span > 0.0 {
            (d - self.dist[j - 1]) / span
        } else {
            0.0
        };
        let v = a.v_n * (1.0 - f) + b.v_n * f;
        let h = v.xy().norm();
        (h > 0.5).then(|| (v.y.atan2(v.x), -v.z / h))
    }

    /// The road frame at the bumper for a van at yaw `yaw` whose footprints are
    /// at distance `d`: the skew of the road there against the van and its grade.
    fn road_frame(&self, yaw: f64, d: f64) -> Option<RoadFrame> {
        let (course, grade) = self.road_at_distance(d)?;
        let skew = (course - yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        Some(RoadFrame {
            skew_rad: skew,
            grade,
        })
    }

    /// (roll, pitch, speed, distance) at `t`.
    fn at(&self, t: f64) -> Option<(f64, f64, f64, f64)> {
        self.pose(t).map(|p| (p.0, p.1, p.3, p.4))
    }

    /// (roll, pitch, yaw, speed, distance) at `t`.
    fn pose(&self, t: f64) -> Option<(f64, f64, f64, f64, f64)> {
        let j = self.sols.partition_point(|s| s.t < t);
        if j == 0 || j >= self.sols.len() {
            return None;
        }
        let (a, b) = (&self.sols[j - 1], &self.sols[j]);
        let f = (t - a.t) / (b.t - a.t);
        let q = crate::attitude::slerp(&a.q_nb, &b.q_nb, f);
        let e = crate::attitude::Euler::from_quaternion(&q);
        let speed = a.v_n.norm() * (1.0 - f) + b.v_n.norm() * f;
        let d = self.dist[j - 1] * (1.0 - f) + self.dist[j] * f;
        Some((e.roll, e.pitch, e.yaw, speed, d))
    }
}

/// The cross-slope of every laser sample, averaged into stations.
pub fn compute(
    laser: &[LaserSample],
    device: &LaserDevice,
    solutions: &[NavState],
    truth: &[TruthRoad],
    truth_nav: &[NavState],
    opts: &CrossSlopeOptions,
) -> CrossSlopeRun {
    let laser_of = |i: usize| {
        let c = &device.channels[i];
        BumperLaser {
            mount_b: Vector3::from(c.mount_b_m),
            beam_b: Vector3::from(c.beam_b).normalize(),
        }
    };
    let pair = grade_pair(device).map(|(f, r)| (f, r, laser_of(f), laser_of(r)));
    let true_att = Attitude::new(truth_nav);
    let (idx, lasers) = bumper_lasers(device);
    let front_x = lasers.iter().map(|l| l.mount_b.x).sum::<f64>() / lasers.len().max(1) as f64;
    let att = Attitude::new(solutions);
    // The truth record of a sample: the nearest in time, within a quarter period
    // (the decoded time carries the receive jitter).
    let tol = 0.25 / device.rate_hz;
    let truth_at = |t: f64| {
        let j = truth.partition_point(|r| r.t < t);
        [j.checked_sub(1), Some(j)]
            .into_iter()
            .flatten()
            .filter_map(|i| truth.get(i))
            .filter(|r| (r.t - t).abs() < tol)
            .min_by(|a, b| (a.t - t).abs().total_cmp(&(b.t - t).abs()))
    };
    let want_linear = opts.fit != FitChoice::Parabolic;
    let want_para = opts.fit != FitChoice::Linear;
    struct Acc {
        n: usize,
        sow: f64,
        dist: f64,
        lin: (f64, f64, usize),
        para: (f64, f64, usize),
        bumper: f64,
        roll: f64,
        pitch: f64,
        truth: (f64, f64, usize),
        grade: (f64, f64, usize),
        true_grade: (f64, f64, usize),
    }
    let empty = || Acc {
        n: 0,
        sow: 0.0,
        dist: 0.0,
        lin: (0.0, 0.0, 0),
        para: (0.0, 0.0, 0),
        bumper: 0.0,
        roll: 0.0,
        pitch: 0.0,
        truth: (0.0, 0.0, 0),
        grade: (0.0, 0.0, 0),
        true_grade: (0.0, 0.0, 0),
    };
    let finish = |a: &Acc| {
        let n = a.n as f64;
        let mean = |(s, r, k): (f64, f64, usize)| (k > 0).then(|| (s / k as f64, r / k as f64));
        let lin = mean(a.lin);
        let para = mean(a.para);
        let tr = mean(a.truth);
        Station {
            sow: a.sow / n,
            distance_m: a.dist / n,
            samples: a.n,
            linear: lin.map(|x| x.0),
            parabolic: para.map(|x| x.0),
            bumper: a.bumper / n,
            roll_rad: a.roll / n,
            pitch_rad: a.pitch / n,
            r_linear: lin.map(|x| x.1),
            r_parabolic: para.map(|x| x.1),
            truth: tr.map(|x| x.0),
            true_blend: tr.map(|x| x.1),
            grade: mean(a.grade).map(|x| x.0),
            true_grade: mean(a.true_grade).map(|x| x.0),
        }
    };
    let mut stations = Vec::new();
    let mut acc = empty();
    let mut station_k: Option<i64> = None;
    let (mut used, mut skipped) = (0, 0);
    for s in laser {
        let Some((roll, pitch, yaw, speed, dist)) = att.pose(s.t) else {
            skipped += 1;
            continue;
        };
        if speed < opts.min_speed_mps {
            skipped += 1;
            continue;
        }
        let ranges: Vec<Option<f64>> = idx
            .iter()
            .map(|&i| s.ranges_m.get(i).copied().flatten())
            .collect();
        // The road at the footprints: where our reference point passed (or will
        // pass) the bumper's station; near the ends of the run, square and level
        // along the pitch.
        let d = dist + front_x;
        let road = att.road_frame(yaw, d).unwrap_or(RoadFrame {
            skew_rad: 0.0,
            grade: pitch.tan(),
        });
        let Some(sl) = slopes(&lasers, &ranges, roll, pitch, &opts.lane, &road) else {
            skipped += 1;
            continue;
        };
        used += 1;
        let k = if opts.interval_m > 0.0 {
            (d / opts.interval_m).floor() as i64
        } else {
            used as i64
        };
        if station_k.is_some_and(|x| x != k) && acc.n > 0 {
            stations.push(finish(&acc));
            acc = empty();
        }
        station_k = Some(k);
        acc.n += 1;
        acc.sow += s.t;
        acc.dist += d;
        if want_linear {
            acc.lin.0 += sl.linear.a1;
            acc.lin.1 += sl.linear.r;
            acc.lin.2 += 1;
        }
        if want_para && let (Some(p), Some(f)) = (sl.parabolic_slope, sl.parabolic) {
            acc.para.0 += p;
            acc.para.1 += f.r;
            acc.para.2 += 1;
        }
        acc.bumper += sl.bumper_slope;
        acc.roll += roll;
        acc.pitch += pitch;
        if let Some((fi, ri, f, r)) = &pair
            && let (Some(Some(rf)), Some(Some(rr))) = (s.ranges_m.get(*fi), s.ranges_m.get(*ri))
            && let Some(g) = grade(f, *rf, r, *rr, roll, pitch)
        {
            acc.grade.0 += g;
            acc.grade.2 += 1;
        }
        if let Some((_, p, _, _)) = true_att.at(s.t) {
            acc.true_grade.0 += p.tan();
            acc.true_grade.2 += 1;
        }
        if let Some(tr) = truth_at(s.t) {
            acc.truth.0 += tr.lane_slope;
            acc.truth.1 += tr.blend;
            acc.truth.2 += 1;
        }
    }
    if acc.n > 0 {
        stations.push(finish(&acc));
    }
    CrossSlopeRun {
        has_truth: stations.iter().any(|s| s.truth.is_some()),
        stations,
        samples_used: used,
        samples_skipped: skipped,
    }
}

/// Decodes and replays the capture, then [`compute`].
pub fn cross_slope_capture(path: &Path, opts: &CrossSlopeOptions) -> Result<CrossSlopeRun> {
    let decoded = decode(path)?;
    let Some(device) = decoded.devices.laser.clone() else {
        bail!(
            "{}: no laser profile system in the capture's device record (georef.devices)",
            path.display()
        );
    };
    if decoded.laser.is_empty() {
        bail!("{}: no laser samples on /laser/raw", path.display());
    }
    let mut ropts = ReplayOptions {
        smooth: opts.smooth,
        ..Default::default()
    };
    capture_aiding(&decoded, &mut ropts, opts.use_dmi);
    let run = replay_capture(decoded, None, &ropts, |_| Ok(()))
        .with_context(|| format!("replaying {}", path.display()))?;
    let d = &run.decoded;
    let states: Vec<NavState> = if opts.truth_attitude {
        if d.truth.is_empty() {
            bail!(
                "{}: --truth-attitude needs a simulated capture's truth",
                path.display()
            );
        }
        d.truth.clone()
    } else {
        run.solutions.iter().map(|s| s.nav).collect()
    };
    Ok(compute(
        &d.laser,
        &device,
        &states,
        &d.truth_road,
        &d.truth,
        opts,
    ))
}

fn opt(v: Option<f64>, scale: f64, prec: usize) -> String {
    v.map_or_else(String::new, |x| format!("{:.prec$}", x * scale))
}

/// Writes `slopes.csv` (header in the module doc).
pub fn write_csv(path: &Path, run: &CrossSlopeRun, fit: FitChoice) -> Result<()> {
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    writeln!(
        w,
        "sow,distance_m,samples,slope_pct,linear_slope_pct,parabolic_slope_pct,bumper_slope_pct,roll_deg,pitch_deg,grade_pct,r_linear,r_parabolic,true_slope_pct,true_blend,true_grade_pct"
    )?;
    for s in &run.stations {
        writeln!(
            w,
            "{:.4},{:.3},{},{},{},{},{:.4},{:.5},{:.5},{},{},{},{},{},{}",
            s.sow,
            s.distance_m,
            s.samples,
            opt(s.slope(fit), 100.0, 4),
            opt(s.linear, 100.0, 4),
            opt(s.parabolic, 100.0, 4),
            s.bumper * 100.0,
            s.roll_rad.to_degrees(),
            s.pitch_rad.to_degrees(),
            opt(s.grade, 100.0, 4),
            opt(s.r_linear, 1.0, 5),
            opt(s.r_parabolic, 1.0, 5),
            opt(s.truth, 100.0, 4),
            opt(s.true_blend, 1.0, 3),
            opt(s.true_grade, 100.0, 4),
        )?;
    }
    w.flush()?;
    Ok(())
}

/// The summary printed after a run: counts, the errors against the truth by road
/// region, and the seed's Tables 4–5 in form at one station per road section.
pub fn describe(run: &CrossSlopeRun, opts: &CrossSlopeOptions) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "cross-slope: {} stations every {} m from {} laser samples ({} left out: standing, outside the solution or no fit); lane {:.3} m, van {:+.2} m right of its centre",
        run.stations.len(),
        opts.interval_m,
        run.samples_used,
        run.samples_skipped,
        opts.lane.lane_width_m,
        opts.lane.van_offset_m
    );
    if !run.has_truth {
        return t;
    }
    let _ = writeln!(
        t,
        "  error against the simulated road [% slope, absolute]:\n  {:<10} {:<18} {:>8} {:>9} {:>9} {:>10}",
        "fit", "region", "stations", "mean", "rms", "max |err|"
    );
    let fits: &[(FitChoice, &str)] = match opts.fit {
        FitChoice::Linear => &[(FitChoice::Linear, "linear")],
        FitChoice::Parabolic => &[(FitChoice::Parabolic, "parabolic")],
        FitChoice::Both => &[
            (FitChoice::Linear, "linear"),
            (FitChoice::Parabolic, "parabolic"),
        ],
    };
    for &(fit, name) in fits {
        for region in [
            None,
            Some(Region::Crown),
            Some(Region::Runoff),
            Some(Region::Superelevation),
        ] {
            let e = run.errors(fit, region);
            if e.n == 0 {
                continue;
            }
            let _ = writeln!(
                t,
                "  {:<10} {:<18} {:>8} {:>+9.4} {:>9.4} {:>10.4}",
                name,
                region.map_or("all", Region::name),
                e.n,
                e.mean * 100.0,
                e.rms * 100.0,
                e.max_abs * 100.0
            );
        }
    }
    let g = ErrorStats::of(
        run.stations
            .iter()
            .filter_map(|s| Some(s.grade? - s.true_grade?)),
    );
    if g.n > 0 {
        let _ = writeln!(
            t,
            "  grade (rear laser) against the true pitch [% grade]: {} stations, mean {:+.4}, rms {:.4}, max |err| {:.4}",
            g.n,
            g.mean * 100.0,
            g.rms * 100.0,
            g.max_abs * 100.0
        );
    }
    // Tables 4–5 in form: the middle station of each stretch of one road region.
    let _ = writeln!(
        t,
        "  stations (seed Tables 4–5 form; error % = |fit − true| / |true|):\n  {:>9} {:<18} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8} {:>8}",
        "dist [m]",
        "region",
        "true %",
        "linear %",
        "parab. %",
        "lin err%",
        "par err%",
        "R lin",
        "R par"
    );
    for s in table_stations(run) {
        let (Some(tr), Some(b)) = (s.truth, s.true_blend) else {
            continue;
        };
        let rel = |v: Option<f64>| {
            v.map_or_else(
                || "-".to_owned(),
                |v| format!("{:.2}", 100.0 * (v - tr).abs() / tr.abs().max(1e-9)),
            )
        };
        let pct =
            |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{:.3}", v * 100.0));
        let r = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.4}"));
        let _ = writeln!(
            t,
            "  {:>9.1} {:<18} {:>9.3} {:>9} {:>9} {:>8} {:>8} {:>8} {:>8}",
            s.distance_m,
            Region::of(b).name(),
            tr * 100.0,
            pct(s.linear),
            pct(s.parabolic),
            rel(s.linear),
            rel(s.parabolic),
            r(s.r_linear),
            r(s.r_parabolic)
        );
    }
    t
}

/// The middle station of each run of stations in one road region.
pub fn table_stations(run: &CrossSlopeRun) -> Vec<Station> {
    let mut out = Vec::new();
    let mut start = 0;
    let region = |s: &Station| s.true_blend.map(Region::of);
    for k in 1..=run.stations.len() {
        if k == run.stations.len() || region(&run.stations[k]) != region(&run.stations[start]) {
            out.push(run.stations[(start + k - 1) / 2]);
            start = k;
        }
    }
    out
}

/// A plotted series: legend, colour, line width, and the value of a station.
type SeriesSpec = (
    &'static str,
    RGBColor,
    u32,
    Box<dyn Fn(&Station) -> Option<f64>>,
);

struct SlopeFigure<'a> {
    run: &'a CrossSlopeRun,
    title: String,
}

impl Figure for SlopeFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, if self.run.has_truth { 900 } else { 600 })
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> PlotResult
    where
        DB::ErrorType: 'static,
    {
        let root = root.titled(&self.title, ("sans-serif", 22))?;
        let st = &self.run.stations;
        let (areas, err_area) = if self.run.has_truth {
            let (a, b) = root.split_vertically(600);
            (a, Some(b))
        } else {
            (root.clone(), None)
        };
        let x1 = st.iter().map(|s| s.distance_m).fold(1.0, f64::max);
        let x0 = st.iter().map(|s| s.distance_m).fold(x1, f64::min);
        let series: [SeriesSpec; 3] = [
            (
                "true lane slope (Eq. 3-2)",
                BLACK,
                3,
                Box::new(|s: &Station| s.truth),
            ),
            (
                "linear fit (Eq. 3-6)",
                RGBColor(31, 119, 180),
                1,
                Box::new(|s: &Station| s.linear),
            ),
            (
                "parabolic fit over the lane (Eq. 3-7, 3-2)",
                RGBColor(214, 39, 40),
                1,
                Box::new(|s: &Station| s.parabolic),
            ),
        ];
        let vals = || {
            st.iter()
                .flat_map(|s| series.iter().filter_map(move |f| f.3(s)))
                .map(|v| v * 100.0)
        };
        let lo = vals().fold(f64::INFINITY, f64::min);
        let hi = vals().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if lo <= hi { (lo, hi) } else { (-1.0, 1.0) };
        let pad = ((hi - lo) * 0.08).max(0.1);
        let mut chart = ChartBuilder::on(&areas)
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d(x0..x1, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .x_desc("distance along the run [m]")
            .y_desc("cross-slope [%], + falls to the right")
            .y_label_formatter(&|v| axis_label(*v, hi - lo))
            .draw()?;
        for (name, c, w, f) in &series {
            let pts: Vec<(f64, f64)> = st
                .iter()
                .filter_map(|s| Some((s.distance_m, f(s)? * 100.0)))
                .collect();
            if pts.is_empty() {
                continue;
            }
            let c = *c;
            chart
                .draw_series(LineSeries::new(pts, c.stroke_width(*w)))?
                .label(*name)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        if let Some(area) = err_area {
            let errs = |f: &dyn Fn(&Station) -> Option<f64>| -> Vec<(f64, f64)> {
                st.iter()
                    .filter_map(|s| Some((s.distance_m, (f(s)? - s.truth?) * 100.0)))
                    .collect()
            };
            let el = errs(&|s| s.linear);
            let ep = errs(&|s| s.parabolic);
            let m = el.iter().chain(&ep).map(|p| p.1.abs()).fold(0.12, f64::max) * 1.1;
            let mut chart = ChartBuilder::on(&area)
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(80)
                .build_cartesian_2d(x0..x1, -m..m)?;
            chart
                .configure_mesh()
                .x_desc("distance along the run [m]")
                .y_desc("fit − true [% slope]")
                .y_label_formatter(&|v| axis_label(*v, 2.0 * m))
                .draw()?;
            for bar in [-0.1, 0.1] {
                chart.draw_series(LineSeries::new(
                    [(x0, bar), (x1, bar)],
                    BLACK.mix(0.5).stroke_width(1),
                ))?;
            }
            for (pts, c, name) in [
                (el, RGBColor(31, 119, 180), "linear"),
                (ep, RGBColor(214, 39, 40), "parabolic"),
            ] {
                if pts.is_empty() {
                    continue;
                }
                chart
                    .draw_series(LineSeries::new(pts, c.stroke_width(1)))?
                    .label(name)
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c));
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
        Ok(())
    }
}

/// Writes `cross_slope.png` and `cross_slope.svg` into `dir`.
pub fn plot(dir: &Path, run: &CrossSlopeRun, name: &str) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let fig = SlopeFigure {
        run,
        title: format!("Cross-slope profile — {name}"),
    };
    let mut out = Vec::new();
    for ext in ["png", "svg"] {
        let p = dir.join(format!("cross_slope.{ext}"));
        save(&fig, &p).map_err(|e| anyhow::anyhow!("plotting {}: {e}", p.display()))?;
        out.push(p);
    }
    Ok(out)
}

pub fn run(a: CrossSlopeArgs) -> Result<()> {
    if !(a.lane_width_m > 1.0 && a.lane_width_m < 10.0) {
        bail!("--lane-width-m must be within (1, 10) m");
    }
    if a.lane_offset_m.is_nan() || a.lane_offset_m.abs() >= 0.5 * a.lane_width_m {
        bail!("--lane-offset-m must be less than half a lane");
    }
    if !(a.interval_m >= 0.0 && a.interval_m.is_finite()) {
        bail!("--interval-m must be ≥ 0");
    }
    let opts = CrossSlopeOptions {
        lane: LaneAssumption {
            lane_width_m: a.lane_width_m,
            van_offset_m: a.lane_offset_m,
        },
        fit: a.fit,
        interval_m: a.interval_m,
        min_speed_mps: a.min_speed_mps,
        smooth: !a.no_smooth,
        use_dmi: !a.no_dmi,
        truth_attitude: a.truth_attitude,
    };
    let run = cross_slope_capture(&a.capture, &opts)?;
    write_csv(&a.out, &run, a.fit)?;
    print!("{}", describe(&run, &opts));
    println!("  → {}", a.out.display());
    if let Some(dir) = &a.plot {
        let name = a
            .capture
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        for p in plot(dir, &run, &name)? {
            println!("  → {}", p.display());
        }
    }
    Ok(())
}
