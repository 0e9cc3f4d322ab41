//! The `georef` binary: command-line wiring only; the work is in `georef::app`.

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use georef::app::replay::{ReplayOptions, replay};
use georef::app::simulate::{self, SimOptions};
use georef::config::Config;
use georef::datasets::{self, GnssFormat, ImuFormat};
use georef::output::{OutputFormat, SolutionRecord, SolutionSigma};
use std::path::{Path, PathBuf};

#[derive(Parser, Debug)]
#[command(
    name = "georef",
    version,
    about = "Geo-referenced navigation: strapdown INS fused with GNSS, vision and DMI"
)]
struct Cli {
    /// Log filter (tracing EnvFilter syntax), e.g. `info` or `georef=debug`.
    #[arg(long, global = true, default_value = "info", env = "GEOREF_LOG")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The daemon: read the devices, navigate, serve gpsd JSON / NMEA, log, record.
    Run(RunArgs),
    /// Record the running daemon's raw device bytes and solutions to MCAP (a second
    /// process on its bus) until SIGINT/SIGTERM.
    Record {
        #[arg(long)]
        out: PathBuf,
        /// Bus prefix of the daemon.
        #[arg(long, default_value = "georef")]
        prefix: String,
        /// Daemon configuration (for the devices and navigation records in the file).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Live summary of a running daemon's health and solution.
    Monitor {
        #[arg(long, default_value = "georef")]
        prefix: String,
        /// Refresh period [s].
        #[arg(long, default_value_t = 1.0)]
        interval: f64,
        /// Exit after this many refreshes.
        #[arg(long)]
        count: Option<usize>,
        /// JSON lines instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Replay recorded IMU and GNSS files through the navigation filter.
    Replay(ReplayArgs),
    /// Simulate a run: with --scenario, a capture (MCAP) of every sensor; with
    /// --route, IMU and GNSS in KF-GINS text formats.
    Simulate(SimulateArgs),
    /// Inspect or convert a capture (MCAP).
    #[command(subcommand)]
    Capture(CaptureCommand),
    /// Compare solutions with a reference trajectory: table, plots, GeoJSON, TUM.
    Eval(EvalArgs),
    /// Sensor calibration: `camera` intrinsics from circle-grid images.
    #[command(subcommand)]
    Calibrate(georef::app::calibrate::CalibrateCommand),
    /// Roadway geometry: curve radii and superelevation, cross-slope.
    #[command(subcommand)]
    Geometry(georef::app::geometry::GeometryCommand),
    /// Relative camera motion between frames of a data set (rel.csv).
    Vo(georef::app::vo::VoArgs),
    /// The built-in demonstration: simulate a highway run, replay it with and without
    /// GNSS outages, and print the accuracy summary.
    Demo(DemoArgs),
    /// Evaluate on real data, a EuRoC sequence (IMU + cam0 + GT): our visual odometry
    /// through the `--vo` path from the ground truth at the first frame, with and
    /// without vision; prints the figures.
    #[command(name = "eval-euroc")]
    EvalEuroc {
        /// EuRoC folder (with `mav0/` or the `mav0` folder itself).
        #[arg(long)]
        data: PathBuf,
        /// Configuration (TOML); default config/euroc.toml if present, else the built-in copy.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Folder for rel.csv.
        #[arg(long, default_value = "out/euroc")]
        work: PathBuf,
    },
    /// Evaluate on real data, KITTI-00 (IMU + GPS + GT): aided and with a 30 s outage
    /// in the sharpest curve; prints the table and writes SVG plots.
    #[command(name = "eval-kitti00")]
    EvalKitti00 {
        /// Folder with imu.txt, gps.txt, groundtruth_poses.txt, groundtruth_times.txt.
        #[arg(long)]
        data: PathBuf,
        /// Configuration (TOML); default config/kitti00.toml if present, else the built-in copy.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Folder for the plots.
        #[arg(long)]
        report: PathBuf,
    },
}

#[derive(Subcommand, Debug)]
enum CaptureCommand {
    /// Channels, message counts, time span, gaps and decoder errors per device.
    Info {
        file: PathBuf,
        /// Also count Shi–Tomasi corners in every camera frame (median, min, max).
        #[arg(long)]
        corners: bool,
    },
    /// Decoded IMU, GNSS (and truth, frames) for other tools.
    Export {
        file: PathBuf,
        #[arg(long, value_enum)]
        to: ExportFormat,
        /// Output folder.
        dir: PathBuf,
    },
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum ExportFormat {
    /// imu.txt, gnss.txt, truth.nav, georef.toml (KF-GINS).
    KfGins,
    /// mav0/{imu0,cam0,gnss0,state_groundtruth_estimate0} (EuRoC / ASL, for OpenVINS and evo).
    Euroc,
}

#[derive(Args, Debug)]
struct RunArgs {
    /// Daemon configuration (navigation + [ports], [gpsd], … sections).
    #[arg(long, env = "GEOREF_CONFIG")]
    config: Option<PathBuf>,
    /// The installation (`georef calibrate installation` output: mounting, lever
    /// arms, latencies) in force over --config.
    #[arg(long, env = "GEOREF_INSTALLATION")]
    installation: Option<PathBuf>,
    /// LN-200 HDLC bit-stream serial device (overrides [ports.imu]).
    #[arg(long)]
    imu_port: Option<PathBuf>,
    #[arg(long)]
    imu_baud: Option<u32>,
    /// GPS NMEA serial device (overrides [ports.gps]).
    #[arg(long)]
    gps_port: Option<PathBuf>,
    #[arg(long)]
    gps_baud: Option<u32>,
    /// gpsd JSON listen address (overrides [gpsd] listen).
    #[arg(long)]
    gpsd_listen: Option<std::net::SocketAddr>,
    /// Bus prefix (overrides [bus] prefix).
    #[arg(long)]
    bus_prefix: Option<String>,
    /// Record raw bytes and solutions to this MCAP file.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Solution log file (overrides [solution_log] path).
    #[arg(long)]
    solution_log: Option<PathBuf>,
    /// Seconds between health lines (overrides [health] period_s).
    #[arg(long)]
    health_period: Option<f64>,
    /// Shift every receive stamp by this many ns (hosts without GPS-disciplined
    /// time; bench feeds of recorded streams).
    #[arg(long, default_value_t = 0, allow_hyphen_values = true)]
    time_offset_ns: i64,
}

/// `--speed`: a real-time factor or `max`.
fn parse_speed(s: &str) -> Result<Option<f64>, String> {
    if s.eq_ignore_ascii_case("max") {
        return Ok(None);
    }
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(Some(v)),
        _ => Err(format!("`{s}`: a positive real-time factor or `max`")),
    }
}

#[derive(Args, Debug)]
struct ReplayArgs {
    /// Capture replay speed: `1` real time, `max` as fast as possible.
    #[arg(long, default_value = "max")]
    speed: String,
    /// Capture: decode it whole and run the navigator directly (no bus, no fusion
    /// loop thread): the reference the daemon path is compared with.
    #[arg(long)]
    direct: bool,
    /// A capture (MCAP) to replay: IMU from /ln200/raw, GNSS from /gps/nmea.
    #[arg(conflicts_with_all = ["imu", "gnss"])]
    capture: Option<PathBuf>,
    #[arg(long, required_unless_present = "capture")]
    imu: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "kf-gins")]
    imu_format: ImuFormat,
    /// Nominal IMU rate [Hz] (default: from the config, 100 for kitti00).
    #[arg(long)]
    imu_rate: Option<f64>,
    #[arg(long, requires = "gnss_format")]
    gnss: Option<PathBuf>,
    #[arg(long, value_enum)]
    gnss_format: Option<GnssFormat>,
    /// GNSS outage window START:END in seconds of week (repeatable).
    #[arg(long, value_parser = parse_window)]
    outage: Vec<(f64, f64)>,
    /// KF-GINS navigation file giving the initial state at --start.
    #[arg(long)]
    init_from: Option<PathBuf>,
    #[arg(long)]
    start: Option<f64>,
    #[arg(long)]
    end: Option<f64>,
    /// Configuration file (TOML); defaults are the LN-200 land-vehicle setup (for a
    /// capture: the configuration it carries).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The installation (`georef calibrate installation` output: mounting, lever
    /// arms, latencies) in force over --config (or the capture's own configuration).
    #[arg(long)]
    installation: Option<PathBuf>,
    /// Change one configuration value, on top of --config (or the capture's own
    /// configuration) and --installation: `--set gnss.correlated_fraction=0.5`
    /// (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    set: Vec<georef::config::ConfigOverride>,
    /// Solution file (default for a capture: FILE with extension .nav).
    #[arg(long, required_unless_present = "capture")]
    out: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "kf-gins")]
    out_format: OutputFormat,
    /// Output rate [Hz] (default: every IMU epoch).
    #[arg(long)]
    out_rate: Option<f64>,
    /// Relative poses between camera frames in the `georef vo` format (t0, t1 in GPS
    /// seconds of week): applied against the states cloned at both frame epochs.
    #[arg(long)]
    vo: Option<PathBuf>,
    /// DMI ticks, CSV `sow,ticks` (cumulative, signed). A capture's own DMI is used
    /// without it.
    #[arg(long, conflicts_with = "no_dmi")]
    dmi: Option<PathBuf>,
    /// DMI distance per tick [m] (default: the capture's `devices.dmi`, else
    /// `dmi.m_per_tick`).
    #[arg(long)]
    dmi_scale: Option<f64>,
    /// Ignore the DMI (a capture's included).
    #[arg(long)]
    no_dmi: bool,
    /// Camera–IMU calibration (`georef calibrate camera-imu` output): `R_body_cam`,
    /// `lever_body_m` (default: the capture's camera mount, else
    /// `vision_aiding.mount_rpy_deg`).
    #[arg(long)]
    camera_imu: Option<PathBuf>,
    /// Turn the non-holonomic constraint off.
    #[arg(long)]
    no_nhc: bool,
    /// Vision measurement model (default: `vision_aiding.formulation`, `clone`):
    /// `clone` (relative pose against cloned states) or `seed` (the seed's Eqs.
    /// 6-17 … 6-20, for comparison).
    #[arg(long, value_enum)]
    vision_formulation: Option<VisionFormulationArg>,
    /// Refine the camera–IMU mount rotation, lever arm and time offset online, as
    /// filter states (default: `vision_aiding.estimate_extrinsics`, off); the estimates
    /// are printed at the end.
    #[arg(long, conflicts_with = "fixed_camera_imu")]
    estimate_camera_imu: bool,
    /// Hold the camera–IMU calibration fixed (no online refinement).
    #[arg(long)]
    fixed_camera_imu: bool,
    /// Camera time offset [s]: a frame stamped t was exposed at IMU time t + this
    /// (default `vision_aiding.time_offset_s`).
    #[arg(long, allow_hyphen_values = true)]
    camera_time_offset: Option<f64>,
    /// How the relative poses reach the INS filter: `centralised` (every row
    /// straight in) or `decentralised` (the seed's: through a vision-only local
    /// Kalman filter first, whose long-run covariance sets the noise).
    #[arg(long, value_enum, default_value = "centralised")]
    vision_architecture: VisionArchitectureArg,
    /// Decentralised: window of the seed's moving median before the local filter
    /// (1: off).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..))]
    vision_median: u16,
    /// Decentralised: window of the seed's moving average after the median (1: off).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..))]
    vision_average: u16,
    /// Rauch–Tung–Striebel smoothing of the whole run: the solution file holds the
    /// smoothed trajectory (the office product).
    #[arg(long)]
    smooth: bool,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum VisionFormulationArg {
    /// Relative pose on SO(3) × S² against the states cloned at both frame epochs.
    Clone,
    /// The seed's unit vectors in the e-frame and orientation residual (Eqs. 6-17 … 6-20).
    Seed,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum VisionArchitectureArg {
    /// Every relative pose straight into the INS filter (ours).
    Centralised,
    /// Through the vision-only local filter first (the seed's §5).
    Decentralised,
}

/// The aiding inputs of `georef replay` (relative poses, DMI, camera mounting).
fn replay_aiding(a: &ReplayArgs, opts: &mut ReplayOptions) -> Result<()> {
    if let Some(p) = &a.vo {
        let (rows, skipped) = datasets::read_rel_poses(p)?;
        tracing::info!(
            rows = rows.len(),
            skipped,
            "{}: relative poses ({} without a usable motion skipped)",
            p.display(),
            skipped
        );
        opts.vo = rows;
    }
    if let Some(p) = &a.dmi {
        opts.dmi = datasets::read_dmi_csv(p)?;
        tracing::info!(readings = opts.dmi.len(), "{}: DMI ticks", p.display());
    }
    if let Some(m) = a.dmi_scale {
        if !(m.is_finite() && m > 0.0) {
            bail!("--dmi-scale {m}: the distance per tick must be a positive number of metres");
        }
        opts.dmi_m_per_tick = Some(m);
    }
    if let Some(p) = &a.camera_imu {
        opts.camera = Some(datasets::read_camera_imu(p)?.extrinsics());
    }
    opts.no_nhc = a.no_nhc;
    opts.vision_formulation = a.vision_formulation.map(|f| match f {
        VisionFormulationArg::Clone => georef::config::VisionFormulation::Clone,
        VisionFormulationArg::Seed => georef::config::VisionFormulation::Seed,
    });
    opts.vision_architecture = match a.vision_architecture {
        VisionArchitectureArg::Centralised => georef::config::VisionArchitecture::Centralised,
        VisionArchitectureArg::Decentralised => georef::config::VisionArchitecture::Decentralised,
    };
    opts.vision_local.median_window = a.vision_median.into();
    opts.vision_local.average_window = a.vision_average.into();
    opts.smooth = a.smooth;
    if let Some(dt) = a.camera_time_offset {
        if !dt.is_finite() {
            bail!("--camera-time-offset {dt}: not a number of seconds");
        }
        opts.camera_time_offset = Some(dt);
    }
    opts.estimate_camera_imu = match (a.estimate_camera_imu, a.fixed_camera_imu) {
        (true, _) => Some(true),
        (_, true) => Some(false),
        _ => None,
    };
    Ok(())
}

#[derive(Args, Debug)]
struct SimulateArgs {
    /// Scenario (TOML, or the name of a shipped one: seed-sr26, seed-i4, demo): write
    /// a capture of every sensor to --out FILE.mcap.
    #[arg(long, conflicts_with = "route")]
    scenario: Option<PathBuf>,
    /// Route description (TOML) or the name of a shipped route (highway-a|b|c): write
    /// KF-GINS text files to the folder --out.
    #[arg(long)]
    route: Option<String>,
    /// Seed (default: the scenario's, or 1).
    #[arg(long)]
    seed: Option<u64>,
    /// Cut the scenario after this many seconds.
    #[arg(long, requires = "scenario")]
    duration: Option<f64>,
    /// Leave the camera out of the capture.
    #[arg(long, requires = "scenario")]
    no_camera: bool,
    /// Replace the scenario's GPS outages by the three standard acceptance windows
    /// of this many seconds: centred on the longest straight, covering the reverse
    /// curve, inside the longest gentle curve's arc.
    #[arg(long, requires = "scenario", value_name = "SECONDS")]
    acceptance_outages: Option<f64>,
    /// Render camera frames only from this many seconds before each GPS outage to as
    /// many after it (much faster for batch runs; the default renders every frame).
    #[arg(long, requires = "scenario", value_name = "SECONDS")]
    camera_around_outages: Option<f64>,
    /// Render camera frames only within this many seconds of each tape-mark crossing
    /// (with --camera-around-outages: near either), e.g. a full-length run for
    /// `calibrate camera-imu` at a fraction of the rendering time.
    #[arg(long, requires = "scenario", value_name = "SECONDS")]
    camera_around_tapes: Option<f64>,
    /// IMU rate of a --route run [Hz] (default: 200, or 100 with --imu-profile mems).
    #[arg(long, conflicts_with = "scenario")]
    imu_rate: Option<f64>,
    /// IMU error figures: ln200 or mems (datasheet-class automotive MEMS). With
    /// --route also its rate and the config's [imu]; with --scenario the figures on
    /// the LN-200 link.
    #[arg(long, value_name = "PROFILE")]
    imu_profile: Option<String>,
    /// Receiver: default (DGPS class) or consumer (10 Hz, 1.5 m per axis, 70 % of it
    /// correlated over 60 s).
    #[arg(long, value_name = "PROFILE")]
    gnss_profile: Option<String>,
    /// The IMU's mounting against the vehicle, roll,pitch,yaw [deg] (C_vb): `0,0,0`
    /// gives the square twin of a mounted drive (same seed, same everything else). A
    /// scenario or route without an [installation] gets one (the reference point then
    /// moves to the road below the IMU).
    #[arg(long, value_name = "R,P,Y", value_parser = parse_rpy, allow_hyphen_values = true)]
    imu_to_vehicle_deg: Option<[f64; 3]>,
    /// Receiver solution latency [s]: a fix tagged t is the antenna position at t − this.
    #[arg(long, value_name = "SECONDS", allow_hyphen_values = true)]
    gnss_latency: Option<f64>,
    /// Uncompensated DMI latency [s]: a reading stamped t counts the ticks up to t − this.
    #[arg(long, value_name = "SECONDS", allow_hyphen_values = true)]
    dmi_latency: Option<f64>,
    /// 1σ jitter of the imu.txt stamps about their true times [s] (--route).
    #[arg(long, value_name = "SECONDS", conflicts_with = "scenario")]
    imu_stamp_jitter: Option<f64>,
    /// Probability that an imu.txt row is lost (--route).
    #[arg(long, value_name = "P", conflicts_with = "scenario")]
    imu_drop_probability: Option<f64>,
    /// Output: FILE.mcap with --scenario, a folder with --route.
    #[arg(long)]
    out: PathBuf,
}

/// `R,P,Y` in degrees.
fn parse_rpy(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|e| format!("`{x}`: {e}")))
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [r, p, y] if v.iter().all(|a| a.is_finite()) => Ok([*r, *p, *y]),
        _ => Err(format!("`{s}`: expected roll,pitch,yaw in degrees")),
    }
}

#[derive(Args, Debug)]
struct EvalArgs {
    /// Solution `[LABEL=]FILE` (repeatable): KF-GINS nav or georef CSV with σ, told
    /// by content; the label defaults to the file stem.
    #[arg(long, required = true, value_parser = georef::app::eval::parse_solution_arg)]
    solution: Vec<georef::app::eval::SolutionArg>,
    /// Reference: KF-GINS nav, georef CSV, or a simulated capture (.mcap, its truth).
    #[arg(long)]
    truth: PathBuf,
    /// Outage window START:END in GPS seconds of week (repeatable; default: the
    /// capture's own when --truth is one).
    #[arg(long, value_parser = parse_window)]
    outage: Vec<(f64, f64)>,
    /// Folder for summary.md/.csv, plots (SVG + PNG), tracks.geojson and TUM files.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Count only epochs from this GPS second of week (e.g. after the alignment).
    #[arg(long)]
    start: Option<f64>,
    /// Count only epochs up to this GPS second of week.
    #[arg(long)]
    end: Option<f64>,
}

#[derive(Args, Debug)]
struct DemoArgs {
    /// Scenario to run (a shipped name or a TOML file).
    #[arg(long, default_value = "demo")]
    scenario: PathBuf,
    /// Seed (default: the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// Leave the camera out (faster, much smaller capture).
    #[arg(long)]
    no_camera: bool,
    /// Folder for the capture, the solution and the plot.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
}

fn parse_window(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(':')
        .ok_or_else(|| format!("expected START:END, got {s:?}"))?;
    let a: f64 = a
        .trim()
        .parse()
        .map_err(|e| format!("bad start {a:?}: {e}"))?;
    let b: f64 = b
        .trim()
        .parse()
        .map_err(|e| format!("bad end {b:?}: {e}"))?;
    if !(a.is_finite() && b.is_finite() && b > a) {
        return Err(format!("window {s:?} must have finite START < END"));
    }
    Ok((a, b))
}

fn main() {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_new(&cli.log).unwrap_or_else(|_| "info".into());
    // Colour only on a terminal: journald and log files get plain text.
    use std::io::IsTerminal;
    // Lines are written by a logging thread: the fusion loop's thread never blocks on
    // stderr (a slow journald). When its queue is full, lines are dropped and counted.
    let (writer, log_guard) = tracing_appender::non_blocking(std::io::stderr());
    let dropped_lines = writer.error_counter();
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false)
        .init();
    let result = match cli.command {
        Command::Run(a) => georef::daemon::run::run(georef::daemon::run::RunOptions {
            config: a.config,
            installation: a.installation,
            imu_port: a.imu_port,
            gps_port: a.gps_port,
            imu_baud: a.imu_baud,
            gps_baud: a.gps_baud,
            gpsd_listen: a.gpsd_listen,
            bus_prefix: a.bus_prefix,
            record: a.record,
            solution_log: a.solution_log,
            health_period_s: a.health_period,
            time_offset_ns: a.time_offset_ns,
        }),
        Command::Record {
            out,
            prefix,
            config,
        } => cmd_record(&out, &prefix, config.as_deref()),
        Command::Monitor {
            prefix,
            interval,
            count,
            json,
        } => {
            use std::io::IsTerminal;
            let opts = georef::app::monitor::MonitorOptions {
                interval: std::time::Duration::from_secs_f64(interval.max(0.05)),
                count,
                json,
                ansi: std::io::stdout().is_terminal() && !json,
                ..Default::default()
            };
            georef::app::monitor::monitor(&prefix, &opts, &mut std::io::stdout().lock())
                .map_err(anyhow::Error::from)
        }
        Command::Replay(a) => cmd_replay(a),
        Command::Simulate(a) => cmd_simulate(a),
        Command::Capture(c) => cmd_capture(c),
        Command::Eval(a) => cmd_eval(a),
        Command::Calibrate(c) => georef::app::calibrate::run(c),
        Command::Vo(a) => georef::app::vo::run(a),
        Command::Geometry(c) => georef::app::geometry::run(c),
        Command::Demo(a) => cmd_demo(a),
        Command::EvalEuroc { data, config, work } => {
            cmd_eval_euroc(&data, config.as_deref(), &work)
        }
        Command::EvalKitti00 {
            data,
            config,
            report,
        } => cmd_eval_kitti00(&data, config.as_deref(), &report),
    };
    let dropped = dropped_lines.dropped_lines();
    if dropped > 0 {
        tracing::warn!("{dropped} log lines were dropped (the log output could not keep up)");
    }
    // Flushes the queued lines (`exit` would skip it).
    drop(log_guard);
    if let Err(e) = result {
        eprintln!("georef: error: {e:#}");
        std::process::exit(1);
    }
}

/// The configuration file, or the defaults. The caller logs it once every value in
/// force is settled.
fn load_config(path: Option<&Path>) -> Result<Config> {
    Ok(match path {
        Some(p) => Config::load(p)?,
        None => Config::default(),
    })
}

/// Median IMU interval [s] of a sample series.
fn median_interval(imu: &[georef::ins::ImuSample]) -> Option<f64> {
    let mut dts: Vec<f64> = imu.iter().map(|s| s.dt).filter(|d| *d > 0.0).collect();
    if dts.is_empty() {
        return None;
    }
    let mid = dts.len() / 2;
    let (_, m, _) = dts.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m)
}

fn record(week: u32, s: &georef::fusion::Solution) -> SolutionRecord {
    SolutionRecord {
        week,
        nav: s.nav,
        sigma: Some(SolutionSigma {
            pos_ned_m: s.sigma.pos_ned,
            vel_ned_mps: s.sigma.vel_ned,
            att_rpy_rad: s.sigma.att_ned,
        }),
    }
}

fn cmd_replay(a: ReplayArgs) -> Result<()> {
    if let Some(file) = &a.capture {
        return cmd_replay_capture(file, &a);
    }
    let (Some(imu_path), Some(out_path)) = (a.imu.as_deref(), a.out.as_deref()) else {
        bail!("--imu and --out are needed unless a capture is given");
    };
    // A config error is reported once (the error's own text already includes its
    // source, which `{:#}` would print a second time) and names the file, which
    // validation errors (a value out of range) do not do by themselves.
    let cfg = load_config(a.config.as_deref()).map_err(|e| {
        let msg = e.to_string();
        match a.config.as_deref().map(|p| p.display().to_string()) {
            Some(path) if !msg.contains(&path) => anyhow::anyhow!("{path}: {msg}"),
            _ => anyhow::anyhow!(msg),
        }
    })?;
    let cfg = match &a.installation {
        Some(p) => cfg.with_file(p)?,
        None => cfg,
    };
    let mut cfg = cfg.with_overrides(&a.set)?;
    let default_rate = match a.imu_format {
        ImuFormat::Kitti00 => Some(datasets::KITTI00_IMU_RATE_HZ),
        _ => None,
    };
    if let Some(r) = a.imu_rate
        && !(r.is_finite() && r > 0.0)
    {
        bail!("--imu-rate {r}: the IMU rate must be a positive number of Hz");
    }
    let explicit_rate = a.imu_rate.or(default_rate);
    if let Some(r) = explicit_rate {
        cfg.imu.rate_hz = r;
    }
    // Without an explicit rate the first interval comes from the data, and a file whose
    // rate differs from the configuration wins (with a warning): the detector, ZUPT
    // and NHC schedules depend on it.
    let imu = datasets::read_imu(imu_path, a.imu_format, explicit_rate)?;
    if explicit_rate.is_none()
        && let Some(dt) = median_interval(&imu)
        && (dt * cfg.imu.rate_hz - 1.0).abs() > 0.05
    {
        tracing::warn!(
            file_hz = 1.0 / dt,
            config_hz = cfg.imu.rate_hz,
            "{}: the IMU runs at {:.2} Hz, not the configured {} Hz: using the file's rate (set imu.rate_hz or --imu-rate)",
            imu_path.display(),
            1.0 / dt,
            cfg.imu.rate_hz
        );
        // To 0.01 Hz: the median interval carries the file's time-stamp rounding.
        cfg.imu.rate_hz = (100.0 / dt).round() / 100.0;
    }
    cfg.log();
    let params = cfg.params()?;
    let gnss = match (&a.gnss, a.gnss_format) {
        (Some(p), Some(f)) => datasets::read_gnss_with_sigma(p, f, cfg.gnss.unreported_sigma_m)?,
        _ => Vec::new(),
    };
    let mut week = 0;
    let init = match &a.init_from {
        Some(p) => {
            let recs = datasets::read_kfgins_nav(p)?;
            let t = a.start.or(imu.first().map(|s| s.t - s.dt)).unwrap_or(0.0);
            let states: Vec<_> = recs.iter().map(|r| r.nav).collect();
            week = recs.first().map(|r| r.week).unwrap_or(0);
            let reference = georef::eval::Reference::new(states).map_err(anyhow::Error::msg)?;
            Some(
                reference
                    .at(t)
                    .with_context(|| format!("{}: no state at start time {t} s", p.display()))?,
            )
        }
        None => None,
    };
    let mut opts = ReplayOptions {
        outages: a.outage.clone(),
        init,
        start: a.start.or(init.map(|s| s.t)),
        end: a.end,
        out_rate: a.out_rate,
        progress: true,
        ..Default::default()
    };
    replay_aiding(&a, &mut opts)?;
    let mut writer = georef::output::create_writer(out_path, a.out_format)
        .with_context(|| format!("cannot create {}", out_path.display()))?;
    let wall = std::time::Instant::now();
    let report = replay(&imu, &gnss, &params, &opts, |s| {
        writer.write(&record(week, s))
    })?;
    writer.finish()?;
    tracing::info!(
        solutions = report.solutions,
        gnss_used = report.stats.gnss_used,
        gnss_rejected = report.stats.gnss_rejected,
        gnss_in_outages = report.gnss_in_outages,
        nhc = report.stats.nhc_updates,
        zupt = report.stats.zupt_updates,
        late = report.late_measurements,
        wall_s = wall.elapsed().as_secs_f64(),
        "replay finished: {}",
        out_path.display()
    );
    eprint!(
        "{}{}{}",
        georef::app::capture_tools::describe_aiding(&report.stats),
        georef::app::capture_tools::describe_consistency(&report.stats),
        report
            .installation
            .as_ref()
            .map(georef::app::capture_tools::describe_installation)
            .unwrap_or_default()
    );
    if report.solutions == 0 {
        bail!(
            "no solution was produced (alignment never completed: check that GNSS covers the start)"
        );
    }
    Ok(())
}

fn cmd_simulate(a: SimulateArgs) -> Result<()> {
    if let Some(path) = &a.scenario {
        return cmd_simulate_capture(path, &a);
    }
    let run_file =
        georef::sim::scenario::RouteRun::load(a.route.as_deref().unwrap_or("highway-a"))?;
    let route = run_file.route;
    let sim = run_file.sim;
    let seed = a.seed.or(sim.seed).unwrap_or(1);
    let profile = match &a.imu_profile {
        Some(name) => Some(
            georef::sim::ImuErrorSpec::profile(name)
                .with_context(|| format!("--imu-profile {name}: ln200 or mems"))?,
        ),
        None => sim.imu.clone(),
    };
    let mems = profile.as_ref() == Some(&georef::sim::ImuErrorSpec::mems());
    let default_rate = if mems { 100.0 } else { 200.0 };
    let mut gnss = match &a.gnss_profile {
        Some(name) => georef::sim::GnssSimConfig::profile(name)
            .with_context(|| format!("--gnss-profile {name}: default or consumer"))?,
        None => sim.gnss.clone().unwrap_or_default(),
    };
    if let Some(l) = a.gnss_latency {
        gnss.solution_latency_s = l;
    }
    let mut installation = run_file.installation;
    if let Some(rpy) = a.imu_to_vehicle_deg {
        installation
            .get_or_insert_with(|| georef::sim::InstallationSpec {
                antenna_v_m: {
                    let l = gnss.lever_b_m;
                    let imu = georef::sim::InstallationSpec::default().imu_v_m;
                    [imu[0] + l[0], imu[1] + l[1], imu[2] + l[2]]
                },
                ..Default::default()
            })
            .imu_to_vehicle_rpy_deg = rpy;
    }
    let mut dmi = sim.dmi.clone();
    if let Some(l) = a.dmi_latency {
        dmi.get_or_insert_with(Default::default).latency_s = l;
    }
    let opts = SimOptions {
        seed,
        imu_rate_hz: a.imu_rate.or(sim.imu_rate_hz).unwrap_or(default_rate),
        imu_model: profile
            .as_ref()
            .map_or_else(georef::sim::ImuErrorModel::ln200, |p| p.to_model()),
        imu_datasheet: profile.filter(|p| *p != georef::sim::ImuErrorSpec::ln200()),
        gnss,
        outages: (!sim.outages.is_empty()).then_some(sim.outages.clone()),
        installation,
        dmi,
        imu_stamp_jitter_s: a.imu_stamp_jitter.unwrap_or(sim.imu_stamp_jitter_s),
        imu_drop_probability: a.imu_drop_probability.unwrap_or(sim.imu_drop_probability),
        ..Default::default()
    };
    let run = simulate::simulate(&route, &opts)?;
    simulate::write_kfgins(&run, &a.out)?;
    println!(
        "simulated {} (seed {}): {} IMU samples, {} GNSS fixes, motion starts at {:.3} s; files in {}",
        route.name,
        seed,
        run.imu.len(),
        run.gnss.len(),
        run.motion_start,
        a.out.display()
    );
    let kind = if opts.outages.is_some() {
        "outage"
    } else {
        "acceptance outage"
    };
    for (s, e) in &run.outages {
        println!("  {kind} {s:.3}:{e:.3}");
    }
    if run.imu_dropped > 0 || opts.imu_stamp_jitter_s > 0.0 {
        println!(
            "  IMU rows: {} lost, stamps jittered by {} s (1σ)",
            run.imu_dropped, opts.imu_stamp_jitter_s
        );
    }
    if !run.dmi.is_empty() {
        println!(
            "  DMI: {} readings in dmi.csv, {} m per tick",
            run.dmi.len(),
            run.dmi_m_per_tick
        );
    }
    if let Some(t) = &run.installation {
        println!(
            "  installation: IMU at {:?} deg to the vehicle, GNSS latency {} s, DMI latency {} s (truth in truth_installation.toml)",
            t.imu_to_vehicle_rpy_deg, t.gnss_latency_s, t.dmi_latency_s
        );
    }
    println!(
        "  replay with --config {}",
        a.out.join("georef.toml").display()
    );
    Ok(())
}

fn cmd_eval(a: EvalArgs) -> Result<()> {
    let report = georef::app::eval::run(&georef::app::eval::EvalOptions {
        solutions: a.solution,
        truth: a.truth,
        outages: a.outage,
        report: a.report,
        start: a.start,
        end: a.end,
    })?;
    print!("{}", georef::app::eval::printed(&report));
    Ok(())
}

fn cmd_record(out: &Path, prefix: &str, config: Option<&Path>) -> Result<()> {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let (nav, d) = match config {
        Some(p) => georef::daemon::config::DaemonConfig::load(p)?,
        None => Default::default(),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let counters = Arc::new(georef::daemon::recorder::RecorderCounters::default());
    let handle = georef::daemon::recorder::spawn_recorder(
        prefix,
        out,
        d.devices.to_toml(),
        toml::to_string(&nav).ok(),
        &georef::daemon::recorder::RecorderOptions::default(),
        counters,
        stop.clone(),
    )?;
    tracing::info!(
        "recording bus `{prefix}` to {} (SIGINT/SIGTERM to stop)",
        out.display()
    );
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
        std::io::Result::Ok(())
    })?;
    stop.store(true, Ordering::Relaxed);
    let s = handle
        .join()
        .map_err(|_| anyhow::anyhow!("recorder thread panicked"))??;
    println!(
        "Recorded {} messages ({} bytes), {} dropped → {}",
        s.messages,
        s.bytes,
        s.dropped,
        out.display()
    );
    Ok(())
}

fn cmd_replay_capture(file: &Path, a: &ReplayArgs) -> Result<()> {
    let cfg = match &a.config {
        Some(p) => Some(Config::load(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?),
        None => None,
    };
    // Overrides apply to the configuration that would be in force: the file, else the
    // capture's own, else the defaults.
    let cfg = if a.set.is_empty() && a.installation.is_none() {
        cfg
    } else {
        let base = match cfg {
            Some(c) => c,
            None => match georef::capture::read_config_toml(file)? {
                Some(t) => Config::from_toml(&t)
                    .map_err(|e| anyhow::anyhow!("{}: its configuration: {e}", file.display()))?,
                None => Config::default(),
            },
        };
        let base = match &a.installation {
            Some(p) => base.with_file(p)?,
            None => base,
        };
        Some(base.with_overrides(&a.set)?)
    };
    let direct_only = !a.outage.is_empty()
        || a.start.is_some()
        || a.end.is_some()
        || a.out_rate.is_some()
        || a.vo.is_some()
        || a.dmi.is_some()
        || a.dmi_scale.is_some()
        || a.no_dmi
        || a.camera_imu.is_some()
        || a.no_nhc
        || a.vision_formulation.is_some()
        || a.estimate_camera_imu
        || a.fixed_camera_imu
        || a.camera_time_offset.is_some()
        || a.vision_architecture != VisionArchitectureArg::Centralised
        || a.vision_median != 1
        || a.vision_average != 1
        || a.smooth;
    if !a.direct {
        if direct_only {
            bail!(
                "--outage, --start, --end, --out-rate and the aiding options (--vo, --dmi, --dmi-scale, --no-dmi, --camera-imu, --no-nhc, --vision-formulation, --estimate-camera-imu, --fixed-camera-imu, --camera-time-offset, --vision-architecture, --vision-median, --vision-average) and --smooth need --direct (the daemon path replays the whole capture as recorded)"
            );
        }
        return cmd_replay_capture_bus(file, a, cfg);
    }
    let out = a.out.clone().unwrap_or_else(|| file.with_extension("nav"));
    let mut writer = georef::output::create_writer(&out, a.out_format)
        .with_context(|| format!("cannot create {}", out.display()))?;
    let mut opts = ReplayOptions {
        outages: a.outage.clone(),
        start: a.start,
        end: a.end,
        out_rate: a.out_rate,
        progress: true,
        ..Default::default()
    };
    replay_aiding(a, &mut opts)?;
    let wall = std::time::Instant::now();
    let decoded = georef::app::capture_replay::decode(file)?;
    georef::app::capture_replay::capture_aiding(&decoded, &mut opts, !a.no_dmi);
    let week = decoded.week.unwrap_or(0);
    let run = georef::app::capture_replay::replay_capture(decoded, cfg, &opts, |s| {
        writer.write(&record(week, s))
    })?;
    writer.finish()?;
    print!(
        "{}",
        georef::app::capture_tools::describe_replay(file, &run, &out, wall.elapsed().as_secs_f64())
    );
    Ok(())
}

/// The capture through the daemon's pipelines, bus and fusion loop.
fn cmd_replay_capture_bus(file: &Path, a: &ReplayArgs, cfg: Option<Config>) -> Result<()> {
    use georef::daemon::replay::{BusReplayOptions, replay};
    let out = a.out.clone().unwrap_or_else(|| file.with_extension("nav"));
    let writer = georef::output::create_writer(&out, a.out_format)
        .with_context(|| format!("cannot create {}", out.display()))?;
    let opts = BusReplayOptions {
        speed: parse_speed(&a.speed).map_err(|e| anyhow::anyhow!("--speed {e}"))?,
        ..Default::default()
    };
    let wall = std::time::Instant::now();
    let sink = ReplaySink {
        writer,
        solutions: Vec::new(),
        error: None,
    };
    let (run, mut sink) = replay(file, cfg, &opts, sink)?;
    let wall_s = wall.elapsed().as_secs_f64();
    if let Some(e) = sink.error.take() {
        return Err(e).with_context(|| format!("writing {}", out.display()));
    }
    sink.writer.finish()?;
    let (_, accuracy) =
        georef::app::capture_replay::evaluate(&run.truth, &run.simulator, &sink.solutions)
            .map_err(|e| anyhow::anyhow!(e))?;
    print!("{}", run.describe(file, &out, wall_s, accuracy.as_ref()));
    Ok(())
}

/// The bus replay's solution sink (on the nav subscriber thread): writes every
/// solution, keeps them for the evaluation, remembers the first write error.
struct ReplaySink {
    writer: Box<dyn georef::output::SolutionWriter + Send>,
    solutions: Vec<georef::fusion::Solution>,
    error: Option<std::io::Error>,
}

impl georef::daemon::replay::NavSink for ReplaySink {
    fn nav(&mut self, m: &georef::bus::NavMsg) {
        if self.error.is_none()
            && let Err(e) = self.writer.write(&georef::daemon::run::record_of(m))
        {
            self.error = Some(e);
        }
        self.solutions.push(m.solution());
    }
}

fn cmd_simulate_capture(path: &Path, a: &SimulateArgs) -> Result<()> {
    use georef::app::capture_sim::{CaptureSimOptions, simulate_capture};
    let mut scenario = georef::sim::scenario::Scenario::load(path)?;
    if let Some(name) = &a.imu_profile {
        scenario.imu = georef::sim::ImuErrorSpec::profile(name)
            .with_context(|| format!("--imu-profile {name}: ln200 or mems"))?;
    }
    if let Some(name) = &a.gnss_profile {
        let keep = scenario.gps.clone();
        scenario.gps = georef::sim::NmeaSimConfig::profile(name)
            .with_context(|| format!("--gnss-profile {name}: default or consumer"))?;
        scenario.gps.lever_b_m = keep.lever_b_m;
        scenario.gps.solution_latency_s = keep.solution_latency_s;
    }
    if let Some(rpy) = a.imu_to_vehicle_deg {
        scenario.installation_mut().imu_to_vehicle_rpy_deg = rpy;
    }
    if let Some(l) = a.gnss_latency {
        scenario.gps.solution_latency_s = l;
    }
    if let Some(l) = a.dmi_latency {
        scenario.dmi.latency_s = l;
    }
    scenario.validate()?;
    tracing::info!(scenario = %scenario.name, "{}", scenario.description);
    let opts = CaptureSimOptions {
        seed: a.seed,
        duration_s: a.duration,
        no_camera: a.no_camera,
        acceptance_outage_s: a.acceptance_outages,
        camera_around_outages_s: a.camera_around_outages,
        camera_around_tapes_s: a.camera_around_tapes,
        progress: true,
    };
    let r = simulate_capture(&scenario, &opts, &a.out)?;
    println!(
        "{}",
        georef::app::capture_tools::describe_simulation(&scenario, &r, &a.out)
    );
    Ok(())
}

fn cmd_capture(c: CaptureCommand) -> Result<()> {
    use georef::app::capture_tools;
    match c {
        CaptureCommand::Info { file, corners } => {
            print!("{}", capture_tools::info(&file, corners)?);
        }
        CaptureCommand::Export { file, to, dir } => {
            let summary = match to {
                ExportFormat::KfGins => capture_tools::export_kfgins(&file, &dir)?,
                ExportFormat::Euroc => capture_tools::export_euroc(&file, &dir)?,
            };
            println!("{summary}");
        }
    }
    Ok(())
}

fn cmd_demo(a: DemoArgs) -> Result<()> {
    use georef::app::{capture_replay, capture_sim, capture_tools};
    let scenario = georef::sim::scenario::Scenario::load(&a.scenario)?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let capture = a.out.join(format!("{}.mcap", scenario.name));
    let opts = capture_sim::CaptureSimOptions {
        seed: a.seed,
        no_camera: a.no_camera,
        progress: true,
        ..Default::default()
    };
    // 1. The van: every sensor's bytes into a capture.
    let sim = capture_sim::simulate_capture(&scenario, &opts, &capture)?;
    println!(
        "{}",
        capture_tools::describe_simulation(&scenario, &sim, &capture)
    );
    // 2. The office: what the capture holds, then the navigation core on it.
    let wall = std::time::Instant::now();
    let decoded = capture_replay::decode(&capture)?;
    print!("{}", capture_tools::describe_capture(&capture, &decoded));
    // The office replay goes through the daemon's pipelines, bus and fusion loop.
    let nav = a.out.join(format!("{}.nav", scenario.name));
    let sink = ReplaySink {
        writer: georef::output::create_writer(&nav, OutputFormat::KfGins)?,
        solutions: Vec::new(),
        error: None,
    };
    let (bus_run, mut sink) = georef::daemon::replay::replay(
        &capture,
        None,
        &georef::daemon::replay::BusReplayOptions::default(),
        sink,
    )?;
    if let Some(e) = sink.error.take() {
        return Err(e).with_context(|| format!("writing {}", nav.display()));
    }
    sink.writer.finish()?;
    let (errors, accuracy) =
        capture_replay::evaluate(&bus_run.truth, &bus_run.simulator, &sink.solutions)
            .map_err(|e| anyhow::anyhow!(e))?;
    println!();
    print!(
        "{}",
        bus_run.describe(
            &capture,
            &nav,
            wall.elapsed().as_secs_f64(),
            accuracy.as_ref()
        )
    );
    let plot = a.out.join("position_errors.svg");
    let outages = accuracy
        .as_ref()
        .map(|x| x.outages.iter().map(|o| (o.0, o.1)).collect::<Vec<_>>())
        .unwrap_or_default();
    georef::eval::plot::position_errors(
        &plot,
        "Position error against the truth (±3σ)",
        &errors,
        &outages,
    )
    .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    println!("\nPlot: {}", plot.display());
    Ok(())
}

fn cmd_eval_kitti00(data: &Path, config: Option<&Path>, report: &Path) -> Result<()> {
    let default = Path::new("config/kitti00.toml");
    let cfg = match config {
        Some(p) => Config::load(p)?,
        None if default.is_file() => Config::load(default)?,
        None => Config::from_toml(include_str!("../config/kitti00.toml"))?,
    };
    cfg.log();
    let r = georef::app::kitti::evaluate(data, &cfg.params()?, Some(report))?;
    print!("{r}");
    Ok(())
}

fn cmd_eval_euroc(data: &Path, config: Option<&Path>, work: &Path) -> Result<()> {
    let default = Path::new("config/euroc.toml");
    let cfg = match config {
        Some(p) => Config::load(p)?,
        None if default.is_file() => Config::load(default)?,
        None => Config::from_toml(georef::app::euroc_eval::EUROC_CONFIG)?,
    };
    cfg.log();
    let r = georef::app::euroc_eval::evaluate(data, &cfg, work)?;
    print!("{r}");
    Ok(())
}
