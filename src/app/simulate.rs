//! `georef simulate`: a simulated run (truth, corrupted IMU, GNSS) written in the
//! KF-GINS text formats, so the same files feed `georef replay`, KF-GINS itself and
//! any other tool that reads them.
//!
//! With an installation (a route file's `[installation]`, or `--imu-to-vehicle-deg`)
//! the truth is the mounted IMU's, the antenna and DMI wheel sit where the
//! installation puts them, `georef.toml` carries what the crew measured and
//! `truth_installation.toml` the truth. A DMI (`[sim.dmi]`, or any installation)
//! adds `dmi.csv` (`sow,ticks`, for `replay --dmi`). The host's IMU stamps may
//! jitter and rows may be lost (`imu_stamp_jitter_s`, `imu_drop_probability`): each
//! row still holds the increments of its true interval.

use crate::ins::{ImuSample, NavState};
use crate::measurement::GnssFix;
use crate::output::fixed::push_fixed;
use crate::output::{KfGinsNavWriter, SolutionRecord, SolutionWriter};
use crate::sim::scenario::OutageSpec;
use crate::sim::{
    self, CrewLevers, DmiSimConfig, GnssSimConfig, ImuErrorModel, ImuErrorSpec, ImuErrorTruth,
    InstallationSpec, InstallationTruth, Route, SimError,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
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
    /// True end time of each row of `imu` [s of week] (its stamp is `imu[k].t`).
    pub imu_true_t: Vec<f64>,
    /// IMU rows lost (not in `imu`).
    pub imu_dropped: usize,
    /// DMI readings `(stamp [s of week], ticks)` (empty without a DMI) and the
    /// configured distance per tick [m].
    pub dmi: Vec<(f64, i64)>,
    pub dmi_m_per_tick: f64,
    /// The true installation and what the crew measured (with an installation).
    pub installation: Option<InstallationTruth>,
    pub crew: Option<CrewLevers>,
    /// The installation as simulated, to write the crew's config.
    pub installation_spec: Option<InstallationSpec>,
    /// The IMU's datasheet figures for the config's `[imu]` (`None`: the defaults).
    pub imu_datasheet: Option<ImuErrorSpec>,
    /// The receiver's correlated share and its time (for the config's `[gnss]`).
    pub gnss_correlation: Option<(f64, f64)>,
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
    /// Outage windows of the route file (seconds from the start) instead of the
    /// acceptance windows; returned, not applied, as those.
    pub outages: Option<Vec<OutageSpec>>,
    /// The installation; `None`: the IMU is the reference point, square.
    pub installation: Option<InstallationSpec>,
    /// A DMI (with an installation, on its wheel); `None`: none, unless there is an
    /// installation, which brings the default one.
    pub dmi: Option<DmiSimConfig>,
    /// 1σ of each row's stamp about its true time [s] (Gaussian, held within ±0.45
    /// of an interval so the rows stay in order).
    pub imu_stamp_jitter_s: f64,
    /// Probability that a row is lost.
    pub imu_drop_probability: f64,
    /// The IMU's datasheet figures, written into the config's `[imu]` (`None`: the
    /// config's LN-200 defaults).
    pub imu_datasheet: Option<ImuErrorSpec>,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            imu_rate_hz: 200.0,
            seed: 1,
            imu_model: ImuErrorModel::ln200(),
            gnss: GnssSimConfig::default(),
            outage_s: 60.0,
            outages: None,
            installation: None,
            dmi: None,
            imu_stamp_jitter_s: 0.0,
            imu_drop_probability: 0.0,
            imu_datasheet: None,
        }
    }
}

/// The seed of one part of a text run (independent streams).
fn part_seed(seed: u64, part: u64) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ part
}

/// The host's view of the IMU rows: stamps with jitter, lost rows left out; the
/// increments of each kept row cover its true interval, and its `dt` is the stamp
/// difference a reader of `imu.txt` computes. Returns the rows, their true end times
/// and the count lost.
fn host_rows(
    imu: Vec<crate::ins::ImuSample>,
    jitter_s: f64,
    drop_probability: f64,
    seed: u64,
) -> (Vec<crate::ins::ImuSample>, Vec<f64>, usize) {
    let true_t: Vec<f64> = imu.iter().map(|s| s.t).collect();
    if jitter_s == 0.0 && drop_probability == 0.0 {
        return (imu, true_t, 0);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rows = Vec::with_capacity(imu.len());
    let mut kept_t = Vec::with_capacity(imu.len());
    let mut dropped = 0;
    let mut last_stamp: Option<f64> = None;
    for s in imu {
        let bound = 0.45 * s.dt;
        let e = (rng.sample::<f64, _>(StandardNormal) * jitter_s).clamp(-bound, bound);
        if rng.random::<f64>() < drop_probability {
            dropped += 1;
            continue;
        }
        let stamp = s.t + e;
        let dt = last_stamp.map_or(s.dt, |l| stamp - l);
        last_stamp = Some(stamp);
        kept_t.push(s.t);
        rows.push(crate::ins::ImuSample { t: stamp, dt, ..s });
    }
    (rows, kept_t, dropped)
}

/// Generates truth, measurements and the acceptance outage windows for `route`.
pub fn simulate(route: &Route, opts: &SimOptions) -> Result<SimRun, SimError> {
    let inst = opts.installation.as_ref();
    let mount = inst.map(|i| i.mount());
    let traj = sim::generate_mounted(route, None, mount.as_ref(), opts.imu_rate_hz, SIM_T0_SOW)?;
    // Independent streams: changing the IMU model does not change the GNSS noise.
    let (imu, imu_errors) = opts.imu_model.corrupt(&traj.imu, opts.seed);
    let mut gnss_cfg = opts.gnss.clone();
    if let Some(i) = inst {
        gnss_cfg.lever_b_m = i.levers_b()[0].into();
    }
    let gnss = sim::simulate_gnss(
        &traj.truth,
        &gnss_cfg,
        opts.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5EED,
    );
    let outages = match &opts.outages {
        Some(o) => o
            .iter()
            .map(|o| {
                (
                    SIM_T0_SOW + o.start_s,
                    SIM_T0_SOW + o.start_s + o.duration_s,
                )
            })
            .collect(),
        None => sim::outage_windows_for(&traj, opts.outage_s)
            .map(|o| o.to_vec())
            .unwrap_or_default(),
    };
    let (imu, imu_true_t, imu_dropped) = host_rows(
        imu,
        opts.imu_stamp_jitter_s,
        opts.imu_drop_probability,
        part_seed(opts.seed, 0x57A3),
    );
    let dmi_cfg = opts
        .dmi
        .clone()
        .or_else(|| inst.map(|_| DmiSimConfig::default()));
    let (dmi, dmi_m_per_tick, dmi_scale_ppm) = match &dmi_cfg {
        Some(cfg) => {
            let wheel = inst.map(|i| nalgebra::Vector3::from(i.dmi_wheel_v_m));
            let out = sim::simulate_dmi_on_wheel(
                &traj,
                cfg,
                wheel.as_ref(),
                part_seed(opts.seed, 0xD111),
            );
            let readings = out
                .latches
                .iter()
                .zip(&out.sent)
                .filter(|(_, sent)| **sent)
                .map(|(l, _)| (l.0, l.2))
                .collect();
            (readings, 1.0 / cfg.ticks_per_m, out.scale_error_ppm)
        }
        None => (Vec::new(), 0.0, 0.0),
    };
    let crew = inst.map(|i| i.crew_levers(part_seed(opts.seed, 0x7A9E)));
    let installation = match (inst, &crew) {
        (Some(i), Some(c)) => Some(i.truth(
            c,
            opts.gnss.solution_latency_s,
            dmi_cfg.as_ref().map_or(0.0, |d| d.latency_s),
            dmi_scale_ppm,
            dmi_m_per_tick,
        )),
        _ => None,
    };
    let motion_start = traj
        .segment_spans
        .iter()
        .find(|s| !matches!(s.segment, sim::Segment::Stop { .. }))
        .map(|s| s.t_start)
        .unwrap_or(SIM_T0_SOW);
    let l = gnss_cfg.lever_b_m;
    Ok(SimRun {
        truth: traj.truth,
        imu,
        gnss,
        outages,
        imu_errors,
        motion_start,
        gnss_lever_b: nalgebra::Vector3::new(l[0], l[1], l[2]),
        imu_rate_hz: opts.imu_rate_hz,
        imu_true_t,
        imu_dropped,
        dmi,
        dmi_m_per_tick,
        installation,
        crew,
        installation_spec: opts.installation.clone(),
        imu_datasheet: opts.imu_datasheet.clone(),
        gnss_correlation: (opts.gnss.correlated_fraction > 0.0)
            .then_some((opts.gnss.correlated_fraction, opts.gnss.correlation_time_s)),
    })
}

/// The installation a simulated run implies (IMU rate, antenna lever arm), as the
/// configuration `georef replay --config` should be given for its files. With an
/// installation: the crew's lever arms (antenna, NHC point, DMI wheel) in the crew's
/// frame, never the true mounting angles or latencies; with a DMI its distance per
/// tick; with a datasheet (`--imu-profile mems`) its `[imu]` figures; with a
/// correlated receiver its share and time.
pub fn installation_config(run: &SimRun) -> crate::config::Config {
    let mut cfg = crate::config::Config::default();
    if let Some(spec) = &run.imu_datasheet {
        cfg.imu = spec.to_imu_config(run.imu_rate_hz);
    }
    cfg.imu.rate_hz = run.imu_rate_hz;
    cfg.gnss.lever_arm_m = [run.gnss_lever_b.x, run.gnss_lever_b.y, run.gnss_lever_b.z];
    if let Some((c, tau)) = run.gnss_correlation {
        cfg.gnss.correlated_fraction = c;
        cfg.gnss.correlation_time_s = tau;
    }
    if let (Some(i), Some(crew)) = (&run.installation_spec, &run.crew) {
        i.apply_to_config(crew, &mut cfg);
    }
    if !run.dmi.is_empty() {
        cfg.dmi.m_per_tick = run.dmi_m_per_tick;
    }
    cfg
}

/// Writes `imu.txt`, `gnss.txt`, `truth.nav` (KF-GINS formats), `outages.txt` and the
/// matching `georef.toml` into `dir`; with a DMI `dmi.csv`, with an installation
/// `truth_installation.toml` (and the truth as a comment in `georef.toml`).
pub fn write_kfgins(run: &SimRun, dir: &Path) -> io::Result<()> {
    let cfg = toml::to_string(&installation_config(run)).map_err(io::Error::other)?;
    let header = match &run.installation {
        None => "# Configuration matching this simulated run (IMU rate, antenna lever arm).\n"
            .to_owned(),
        Some(t) => {
            let truth: String = t.to_toml().lines().map(|l| format!("#   {l}\n")).collect();
            format!(
                "# Configuration a survey crew would write for this simulated run: IMU rate,\n\
                 # the lever arms as measured (antenna, NHC point, DMI wheel), the DMI scale.\n\
                 # The mounting angles and latencies are left for the estimator to find.\n\
                 # The truth (also in truth_installation.toml):\n{truth}"
            )
        }
    };
    write_kfgins_parts(
        dir,
        &run.imu,
        &run.gnss,
        &run.truth,
        SIM_WEEK,
        &format!("{header}{cfg}"),
    )?;
    if let Some(t) = &run.installation {
        std::fs::write(
            dir.join("truth_installation.toml"),
            format!(
                "# The true installation of this simulated run (lever arms from the IMU; _b_m in IMU axes, _v_m in vehicle axes).\n{}",
                t.to_toml()
            ),
        )?;
    }
    if !run.dmi.is_empty() {
        write_dmi(dir, &run.dmi)?;
    }
    write_outages(dir, &run.outages)
}

/// `dmi.csv`: `sow,ticks` (the format `replay --dmi` reads).
fn write_dmi(dir: &Path, readings: &[(f64, i64)]) -> io::Result<()> {
    let mut out = BufWriter::new(std::fs::File::create(dir.join("dmi.csv"))?);
    let mut line = Vec::with_capacity(40);
    out.write_all(b"sow,ticks\n")?;
    for (t, ticks) in readings {
        push_fixed(&mut line, *t, 6);
        line.extend_from_slice(format!(",{ticks}\n").as_bytes());
        out.write_all(&line)?;
        line.clear();
    }
    out.flush()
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

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::sim::{Segment, Turn};

    fn short_route() -> Route {
        Route {
            name: "t".into(),
            start_lat_deg: 29.65,
            start_lon_deg: -82.32,
            start_h_m: 30.0,
            start_heading_deg: 40.0,
            start_speed_mps: 0.0,
            segments: vec![
                Segment::Stop { duration_s: 5.0 },
                Segment::Speed {
                    to_mps: 15.0,
                    accel_mps2: 1.5,
                },
                Segment::Curve {
                    radius_m: 80.0,
                    direction: Turn::Left,
                    arc_length_m: 100.0,
                    spiral_in_m: 30.0,
                    spiral_out_m: 30.0,
                    superelevation: 0.04,
                },
                Segment::Straight { length_m: 100.0 },
            ],
        }
    }

    /// Host stamps: each row's stamp scatters about its true time with the
    /// configured σ (mean 0), rows are lost at the configured rate, the increments
    /// are the true intervals' and `dt` is the stamp difference; deterministic.
    #[test]
    fn stamp_jitter_and_lost_rows() {
        let n = 40_000;
        let dt = 0.01;
        let rows: Vec<crate::ins::ImuSample> = (0..n)
            .map(|k| crate::ins::ImuSample {
                t: 1000.0 + (k + 1) as f64 * dt,
                dt,
                dtheta_b: nalgebra::Vector3::new(k as f64, 0.0, 0.0),
                dvel_b: nalgebra::Vector3::zeros(),
            })
            .collect();
        let (sigma, p) = (0.001, 0.01);
        let (out, true_t, dropped) = host_rows(rows.clone(), sigma, p, 9);
        assert_eq!(out.len() + dropped, n);
        let expect = p * n as f64;
        assert!(
            (dropped as f64 - expect).abs() < 4.0 * expect.sqrt(),
            "{dropped} lost"
        );
        let e: Vec<f64> = out.iter().zip(&true_t).map(|(s, t)| s.t - t).collect();
        let m = e.iter().sum::<f64>() / e.len() as f64;
        let sd = (e.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / e.len() as f64).sqrt();
        eprintln!("stamps: mean {m:.2e} s, σ {sd:.3e} s; {dropped} of {n} rows lost");
        assert!(m.abs() < 3.0 * sigma / (e.len() as f64).sqrt());
        assert!((sd / sigma - 1.0).abs() < 0.03, "σ {sd}");
        for (w, tt) in out.windows(2).zip(true_t.windows(2)) {
            assert!(w[1].t > w[0].t, "stamps in order");
            assert!((w[1].dt - (w[1].t - w[0].t)).abs() < 1e-12);
            // The increments are the row's own: its true index.
            let k = ((tt[1] - 1000.0) / dt).round() as usize - 1;
            assert_eq!(w[1].dtheta_b.x, k as f64);
        }
        assert_eq!(host_rows(rows.clone(), sigma, p, 9).0, out);
        // Off: the rows pass through untouched.
        assert_eq!(host_rows(rows.clone(), 0.0, 0.0, 9).0, rows);
    }

    /// A mounted text run: the crew's config (lever arms, DMI scale, the MEMS
    /// figures) reads back and carries no true angle or latency, dmi.csv reads back
    /// with `replay`'s reader, the truth file round-trips; the square twin has the
    /// same DMI readings (the wheel is on the vehicle) and the same GNSS noise.
    #[test]
    fn a_mounted_text_run_writes_what_the_crew_and_the_truth_know() {
        let installation = InstallationSpec {
            imu_to_vehicle_rpy_deg: [0.6, 3.0, 1.0],
            tape_sigma_m: 0.01,
            ..Default::default()
        };
        let opts = SimOptions {
            imu_rate_hz: 100.0,
            imu_model: ImuErrorSpec::mems().to_model(),
            imu_datasheet: Some(ImuErrorSpec::mems()),
            gnss: GnssSimConfig {
                solution_latency_s: 0.1,
                ..GnssSimConfig::consumer()
            },
            installation: Some(installation.clone()),
            dmi: Some(DmiSimConfig {
                ticks_per_m: 50.0,
                rate_hz: 50.0,
                latency_s: 0.04,
                ..Default::default()
            }),
            imu_stamp_jitter_s: 0.001,
            imu_drop_probability: 0.002,
            outages: Some(vec![OutageSpec {
                start_s: 10.0,
                duration_s: 5.0,
            }]),
            ..Default::default()
        };
        let run = simulate(&short_route(), &opts).unwrap();
        let dir = tempfile::tempdir().unwrap();
        write_kfgins(&run, dir.path()).unwrap();
        let cfg = crate::config::Config::load(&dir.path().join("georef.toml")).unwrap();
        assert_eq!(cfg.imu, ImuErrorSpec::mems().to_imu_config(100.0));
        assert_eq!(cfg.installation.imu_to_vehicle_rpy_deg, [0.0; 3]);
        assert_eq!((cfg.gnss.latency_s, cfg.dmi.latency_s), (0.0, 0.0));
        assert_eq!(cfg.dmi.m_per_tick, 0.02);
        assert_eq!(cfg.gnss.correlated_fraction, 0.7);
        let crew = run.crew.unwrap();
        assert_eq!(cfg.nhc.lever_arm_m, crew.nhc);
        let truth = InstallationTruth::from_toml(
            &std::fs::read_to_string(dir.path().join("truth_installation.toml")).unwrap(),
        )
        .unwrap();
        assert_eq!(Some(&truth), run.installation.as_ref());
        assert_eq!((truth.gnss_latency_s, truth.dmi_latency_s), (0.1, 0.04));
        assert_eq!(truth.imu_to_vehicle_rpy_deg, [0.6, 3.0, 1.0]);
        let text = std::fs::read_to_string(dir.path().join("georef.toml")).unwrap();
        assert!(
            text.contains("#   imu_to_vehicle_rpy_deg = [0.6, 3.0, 1.0]"),
            "{text}"
        );
        let dmi = crate::datasets::read_dmi_csv(dir.path().join("dmi.csv")).unwrap();
        assert_eq!(dmi.len(), run.dmi.len());
        assert!(
            dmi.iter()
                .zip(&run.dmi)
                .all(|(a, b)| (a.t - b.0).abs() < 1e-6 && a.ticks == b.1)
        );
        let imu = crate::datasets::read_imu(
            dir.path().join("imu.txt"),
            crate::datasets::ImuFormat::KfGins,
            Some(100.0),
        )
        .unwrap();
        assert_eq!(imu.len(), run.imu.len());
        assert!(run.imu_dropped > 0);
        // The outages of the run file are the windows written (not applied).
        assert_eq!(run.outages, vec![(SIM_T0_SOW + 10.0, SIM_T0_SOW + 15.0)]);
        assert!(
            run.gnss
                .iter()
                .any(|f| f.t > SIM_T0_SOW + 10.0 && f.t < SIM_T0_SOW + 15.0)
        );

        // The square twin.
        let twin = simulate(
            &short_route(),
            &SimOptions {
                installation: Some(InstallationSpec {
                    imu_to_vehicle_rpy_deg: [0.0; 3],
                    ..installation
                }),
                ..opts.clone()
            },
        )
        .unwrap();
        assert_eq!(twin.dmi, run.dmi);
        assert_eq!(
            twin.imu_errors.gyro_bias_const_b,
            run.imu_errors.gyro_bias_const_b
        );
        assert_eq!(twin.imu.len(), run.imu.len());
        assert!(twin.imu.iter().zip(&run.imu).all(|(a, b)| a.t == b.t));
        // Same noise, same antenna point: the fixes differ only by the turned
        // lever arm's rounding.
        let d = twin.gnss[3].pos.ned_from(&run.gnss[3].pos).norm();
        assert!(d < 1e-6, "{d}");
        assert!(twin.truth[500].q_nb.angle_to(&run.truth[500].q_nb) > 0.05);
    }

    /// Without any of the new settings, a run is what it was: no DMI, no truth
    /// file, the old config.
    #[test]
    fn the_plain_run_is_unchanged() {
        let run = simulate(&short_route(), &SimOptions::default()).unwrap();
        assert!(run.dmi.is_empty() && run.installation.is_none() && run.imu_dropped == 0);
        let mut expect = crate::config::Config::default();
        expect.imu.rate_hz = 200.0;
        expect.gnss.lever_arm_m = [0.0, 0.0, -1.5];
        assert_eq!(installation_config(&run), expect);
        assert!(run.imu.iter().zip(&run.imu_true_t).all(|(s, t)| s.t == *t));
    }
}
