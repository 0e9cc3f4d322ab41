//! `georef simulate`: a simulated run (truth, corrupted IMU, GNSS) written in the
//! KF-GINS text formats, so the same files feed `georef replay`, KF-GINS itself and
//! any other tool that reads them.

use crate::ins::{ImuSample, NavState};
use crate::measurement::GnssFix;
use crate::output::fixed::push_fixed;
use crate::output::{KfGinsNavWriter, SolutionRecord, SolutionWriter};
use crate::sim::{self, GnssSimConfig, ImuErrorModel, ImuErrorTruth, Route, SimError};
use std::io::{self, BufWriter, Write};
use std::path::Path;

/// GPS week written to simulated files (the simulator works in seconds of week).
pub const SIM_WEEK: u32 = 2390;
/// Seconds of week of the first simulated epoch.
pub const SIM_T0_SOW: f64 = 356_400.0;

/// A simulated run held in memory.
#[derive(Debug, Clone)]
pub struct SimRun {
    pub truth: Vec<NavState>,
    /// IMU as measured (with the error model), sensor = body frame.
    pub imu: Vec<ImuSample>,
    pub gnss: Vec<GnssFix>,
    /// The three acceptance outage windows (straight, reverse curve, long curve).
    pub outages: Vec<(f64, f64)>,
    pub imu_errors: ImuErrorTruth,
    /// Time the vehicle starts moving (end of the initial stop) [s of week].
    pub motion_start: f64,
    /// GNSS antenna lever arm used by the simulation, body frame [m]: the value the
    /// filter's configuration must carry for these files.
    pub gnss_lever_b: nalgebra::Vector3<f64>,
    /// IMU rate of the simulation [Hz].
    pub imu_rate_hz: f64,
}

/// Options of a simulated run.
#[derive(Debug, Clone)]
pub struct SimOptions {
    pub imu_rate_hz: f64,
    pub seed: u64,
    pub imu_model: ImuErrorModel,
    pub gnss: GnssSimConfig,
    /// Length of each acceptance outage [s] (they are returned, not applied, so the
    /// same files serve aided and outage replays).
    pub outage_s: f64,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            imu_rate_hz: 200.0,
            seed: 1,
            imu_model: ImuErrorModel::ln200(),
            gnss: GnssSimConfig::default(),
            outage_s: 60.0,
        }
    }
}

/// Generates truth, measurements and the acceptance outage windows for `route`.
pub fn simulate(route: &Route, opts: &SimOptions) -> Result<SimRun, SimError> {
    let traj = sim::generate(route, opts.imu_rate_hz, SIM_T0_SOW)?;
    // Independent streams: changing the IMU model does not change the GNSS noise.
    let (imu, imu_errors) = opts.imu_model.corrupt(&traj.imu, opts.seed);
    let gnss = sim::simulate_gnss(
        &traj.truth,
        &opts.gnss,
        opts.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5EED,
    );
    let outages = sim::outage_windows_for(&traj, opts.outage_s)
        .map(|o| o.to_vec())
        .unwrap_or_default();
    let motion_start = traj
        .segment_spans
        .iter()
        .find(|s| !matches!(s.segment, sim::Segment::Stop { .. }))
        .map(|s| s.t_start)
        .unwrap_or(SIM_T0_SOW);
    let l = opts.gnss.lever_b_m;
    Ok(SimRun {
        truth: traj.truth,
        imu,
        gnss,
        outages,
        imu_errors,
        motion_start,
        gnss_lever_b: nalgebra::Vector3::new(l[0], l[1], l[2]),
        imu_rate_hz: opts.imu_rate_hz,
    })
}

/// The installation a simulated run implies (IMU rate, antenna lever arm), as the
/// configuration `georef replay --config` should be given for its files.
pub fn installation_config(run: &SimRun) -> crate::config::Config {
    let mut cfg = crate::config::Config::default();
    cfg.imu.rate_hz = run.imu_rate_hz;
    cfg.gnss.lever_arm_m = [run.gnss_lever_b.x, run.gnss_lever_b.y, run.gnss_lever_b.z];
    cfg
}

/// Writes `imu.txt`, `gnss.txt`, `truth.nav` (KF-GINS formats), `outages.txt` and the
/// matching `georef.toml` into `dir`.
pub fn write_kfgins(run: &SimRun, dir: &Path) -> io::Result<()> {
    let cfg = toml::to_string(&installation_config(run)).map_err(io::Error::other)?;
    write_kfgins_parts(
        dir,
        &run.imu,
        &run.gnss,
        &run.truth,
        SIM_WEEK,
        &format!(
            "# Configuration matching this simulated run (IMU rate, antenna lever arm).\n{cfg}"
        ),
    )?;
    write_outages(dir, &run.outages)
}

/// Writes `imu.txt`, `gnss.txt`, `truth.nav` (when `truth` is not empty) and
/// `georef.toml` (`config_toml`) into `dir`.
pub fn write_kfgins_parts(
    dir: &Path,
    imu_samples: &[ImuSample],
    fixes: &[GnssFix],
    truth_states: &[NavState],
    week: u32,
    config_toml: &str,
) -> io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut line = Vec::with_capacity(160);
    let mut imu = BufWriter::with_capacity(1 << 18, std::fs::File::create(dir.join("imu.txt"))?);
    for s in imu_samples {
        push_fixed(&mut line, s.t, 6);
        for v in s.dtheta_b.iter().chain(s.dvel_b.iter()) {
            line.push(b' ');
            // 1e-13 rad and 1e-12 m/s: far below the LN-200's 2⁻¹⁹ rad / 2⁻¹⁴ m/s counts.
            push_fixed(&mut line, *v, 13);
        }
        line.push(b'\n');
        imu.write_all(&line)?;
        line.clear();
    }
    imu.flush()?;
    let mut gnss = BufWriter::new(std::fs::File::create(dir.join("gnss.txt"))?);
    for f in fixes {
        push_fixed(&mut line, f.t, 6);
        for (v, d) in [
            (f.pos.lat.to_degrees(), 11),
            (f.pos.lon.to_degrees(), 11),
            (f.pos.h, 4),
        ] {
            line.push(b' ');
            push_fixed(&mut line, v, d);
        }
        for s in f.sigma_ned.iter() {
            line.push(b' ');
            push_fixed(&mut line, *s, 4);
        }
        line.push(b'\n');
        gnss.write_all(&line)?;
        line.clear();
    }
    gnss.flush()?;
    if !truth_states.is_empty() {
        let mut truth = KfGinsNavWriter::new(BufWriter::with_capacity(
            1 << 18,
            std::fs::File::create(dir.join("truth.nav"))?,
        ));
        for s in truth_states {
            truth.write(&SolutionRecord {
                week,
                nav: *s,
                sigma: None,
            })?;
        }
        truth.finish()?;
    }
    std::fs::write(dir.join("georef.toml"), config_toml)
}

fn write_outages(dir: &Path, outages: &[(f64, f64)]) -> io::Result<()> {
    let mut o =
        String::from("# GNSS outage windows used by the acceptance runs (start end, s of week)\n");
    for (a, b) in outages {
        o.push_str(&format!("{a:.3} {b:.3}\n"));
    }
    std::fs::write(dir.join("outages.txt"), o)
}
