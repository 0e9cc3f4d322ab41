//! `georef calibrate installation`: the IMU-to-vehicle mounting, the lever arms, the
//! DMI scale and the latencies from a normal drive.
//!
//! One forward pass of the navigator with every installation block the inputs can
//! inform (the mounting, the NHC point, the antenna's lever arm and latency, and with a
//! DMI its scale, wheel lever arm and latency), started from the configured values and
//! priors, with the RTS smoother over the trajectory. The installation parameters are
//! constants of the error state (no process noise), so their smoothed estimate and
//! covariance are the forward pass's final ones; the smoother gives the trajectory
//! (`--trajectory`). A parameter is *determined* when the drive shrank its σ to at most
//! half the prior; the others keep their configured value in the file written, and the
//! report says what motion would have shown them.

use super::capture_replay::{capture_aiding, decode, replay_capture};
use super::replay::{ReplayOptions, replay};
use crate::attitude::Euler;
use crate::config::Config;
use crate::datasets::{self, GnssFormat, ImuFormat};
use crate::filter::{Block, Installation, InstallationEstimate};
use anyhow::{Context, Result, bail};
use clap::Args;
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct InstallationArgs {
    /// A capture (MCAP) of the drive; its own configuration is the starting point
    /// unless --config is given.
    #[arg(long, conflicts_with_all = ["imu", "gnss"], required_unless_present = "imu")]
    pub capture: Option<PathBuf>,
    /// Or the drive as files: IMU …
    #[arg(long, requires = "gnss")]
    pub imu: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "kf-gins")]
    pub imu_format: ImuFormat,
    /// … GNSS …
    #[arg(long)]
    pub gnss: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "kf-gins")]
    pub gnss_format: GnssFormat,
    /// … and DMI ticks (CSV `sow,ticks`; with --dmi-scale or dmi.m_per_tick).
    #[arg(long)]
    pub dmi: Option<PathBuf>,
    #[arg(long)]
    pub dmi_scale: Option<f64>,
    /// The configuration to start from (the priors); default the capture's, else the
    /// defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Change one configuration value (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub set: Vec<crate::config::ConfigOverride>,
    /// Output: the installation as configuration sections (`--installation FILE` of
    /// `replay` and `run`).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the smoothed trajectory (KF-GINS text).
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
    /// The installation's truth (a simulated text run's `truth_installation.toml`; a
    /// simulated capture carries its own): every parameter is then checked against it.
    #[arg(long)]
    pub truth: Option<PathBuf>,
}

/// One parameter against the simulator's truth.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthCheck {
    pub name: String,
    /// Estimate − truth, in the parameter's printing units (the mounting: the rotation
    /// between estimate and truth about the vehicle axis [°]).
    pub error: f64,
    pub sigma: f64,
    pub determined: bool,
}

impl TruthCheck {
    /// The error is within 3σ (a 99.7 % band for a consistent estimate).
    pub fn covered(&self) -> bool {
        self.error.abs() <= 3.0 * self.sigma
    }
}

/// What `calibrate installation` found, with the checks against a simulator's truth
/// when there is one.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub calibration: Calibration,
    pub toml: String,
    pub stats: crate::fusion::NavStats,
    pub truth: Vec<TruthCheck>,
}

/// The mounting error between `c_vb` and `truth` as a rotation about the vehicle axes
/// (`C_vb,est = Exp(ψ) C_vb,true`) [rad]: the quantity the filter's mounting state
/// and σ describe. (Roll/pitch/yaw differences mix axes: with roll undetermined and a
/// 3° pitch, the Euler yaw carries sin 3° of the roll's error.)
pub fn mount_error_v(
    c_vb: &nalgebra::Matrix3<f64>,
    truth: &nalgebra::Matrix3<f64>,
) -> Vector3<f64> {
    nalgebra::Rotation3::from_matrix(&(c_vb * truth.transpose())).scaled_axis()
}

/// Every parameter of `c` against `truth`.
pub fn check_against_truth(
    c: &Calibration,
    truth: &crate::sim::InstallationTruth,
) -> Vec<TruthCheck> {
    let est = &c.estimate.estimated;
    let psi = mount_error_v(&est.c_vb, &truth.c_vb());
    let mut out = Vec::new();
    for p in &c.parameters {
        let n = p.name.as_str();
        let axis = |s: &str| {
            ["x", "y", "z"]
                .iter()
                .position(|a| n.contains(&format!("lever arm {a}")))
                .or(["roll", "pitch", "yaw"]
                    .iter()
                    .position(|a| s.ends_with(&format!("{a} [°]"))))
        };
        let error = if n.starts_with("IMU-to-vehicle") {
            axis(n).map(|k| psi[k].to_degrees())
        } else if n.starts_with("NHC point") {
            axis(n).map(|k| est.nhc_lever_b[k] - truth.nhc_lever_b_m[k])
        } else if n.starts_with("antenna") {
            axis(n).map(|k| est.antenna.lever_b[k] - truth.gnss_lever_b_m[k])
        } else if n.starts_with("DMI wheel") {
            axis(n).map(|k| est.dmi_lever_b[k] - truth.dmi_lever_b_m[k])
        } else if n.starts_with("GNSS latency") {
            Some((est.antenna.latency - truth.gnss_latency_s) * 1e3)
        } else if n.starts_with("DMI latency") {
            Some((est.dmi_latency - truth.dmi_latency_s) * 1e3)
        } else {
            // The DMI scale drifts (warm-up, load) in the simulator: its truth is not
            // one number, so it is not checked.
            None
        };
        if let Some(error) = error {
            out.push(TruthCheck {
                name: p.name.clone(),
                error,
                sigma: p.sigma,
                determined: p.determined,
            });
        }
    }
    out
}

/// The truth checks as text.
pub fn describe_truth(checks: &[TruthCheck]) -> String {
    let mut t = String::from(
        "Against the simulator's truth (error = estimate − truth; the mounting about the vehicle axes):\n",
    );
    for c in checks {
        let _ = writeln!(
            t,
            "  {:<28} error {:>+9.4}  1σ {:>8.4}  {:>5.1}σ  {}",
            c.name,
            c.error,
            c.sigma,
            c.error.abs() / c.sigma.max(1e-12),
            match (c.determined, c.covered()) {
                (true, true) => "determined, within 3σ",
                (true, false) => "determined, OUTSIDE 3σ",
                (false, true) => "not determined, within 3σ",
                (false, false) => "not determined, OUTSIDE 3σ",
            }
        );
    }
    let bad = checks
        .iter()
        .filter(|c| c.determined && !c.covered())
        .count();
    let _ = writeln!(
        t,
        "  {} of {} determined parameters within 3σ of the truth",
        checks.iter().filter(|c| c.determined).count() - bad,
        checks.iter().filter(|c| c.determined).count()
    );
    t
}

/// One parameter's result.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    pub name: String,
    /// Estimate, configured value and their 1σ in the units printed [°, m, ms, ppm].
    pub estimate: f64,
    pub configured: f64,
    pub sigma: f64,
    pub prior_sigma: f64,
    pub determined: bool,
    /// What motion shows it (for the undetermined).
    pub needs: &'static str,
}

/// What the calibration found.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub estimate: InstallationEstimate,
    pub parameters: Vec<Parameter>,
    /// The drive's length [s] and the number of NHC, GNSS and DMI updates.
    pub duration_s: f64,
    pub updates: (u64, u64, u64),
}

/// A component is determined when the drive shrank its σ to at most this share of the
/// prior.
pub const DETERMINED_BELOW: f64 = 0.5;

/// The motion that makes each component observable.
fn needs(b: Block, axis: usize) -> &'static str {
    match (b, axis) {
        (Block::Mount, 0) => "turns with the NHC point off the IMU (a lever arm), or bank changes",
        (Block::Mount, _) => "driving above the NHC's minimum speed",
        (Block::NhcLever, 0) => "turns",
        (Block::NhcLever, _) => "roll and pitch motion (bank changes, bumps)",
        (Block::GnssLever, 2) => "pitch and roll motion; rarely determined on a road",
        (Block::GnssLever, _) => "turns",
        (Block::GnssLatency, _) => "turns and speed changes",
        (Block::DmiScale, _) => "GNSS while the wheel turns",
        (Block::DmiLever, 0) => {
            "nothing: the wheel's place along the car does not change its distance"
        }
        (Block::DmiLever, 1) => "turns",
        (Block::DmiLever, _) => "pitch motion",
        (Block::DmiLatency, _) => "speed changes",
        _ => "",
    }
}

/// The parameters of `e` in printing units.
pub fn parameters(e: &InstallationEstimate) -> Vec<Parameter> {
    let (est, cfg) = (&e.estimated, &e.configured);
    let mut out = Vec::new();
    let mut push = |name: String, v: f64, c: f64, s: f64, p: f64, needs: &'static str| {
        out.push(Parameter {
            name,
            estimate: v,
            configured: c,
            sigma: s,
            prior_sigma: p,
            determined: s <= DETERMINED_BELOW * p,
            needs,
        })
    };
    for (b, s, p) in &e.sigma {
        match b {
            Block::Mount => {
                let (a, c) = (Euler::from_dcm(&est.c_vb), Euler::from_dcm(&cfg.c_vb));
                for (k, (name, v, cv)) in [
                    ("IMU-to-vehicle roll [°]", a.roll, c.roll),
                    ("IMU-to-vehicle pitch [°]", a.pitch, c.pitch),
                    ("IMU-to-vehicle yaw [°]", a.yaw, c.yaw),
                ]
                .into_iter()
                .enumerate()
                {
                    push(
                        name.into(),
                        v.to_degrees(),
                        cv.to_degrees(),
                        s[k].to_degrees(),
                        p[k].to_degrees(),
                        needs(*b, k),
                    );
                }
            }
            Block::NhcLever | Block::GnssLever | Block::DmiLever => {
                let (v, c, what) = match b {
                    Block::NhcLever => (est.nhc_lever_b, cfg.nhc_lever_b, "NHC point"),
                    Block::GnssLever => (est.antenna.lever_b, cfg.antenna.lever_b, "antenna"),
                    _ => (est.dmi_lever_b, cfg.dmi_lever_b, "DMI wheel"),
                };
                for (k, axis) in ["x", "y", "z"].into_iter().enumerate() {
                    push(
                        format!("{what} lever arm {axis} [m]"),
                        v[k],
                        c[k],
                        s[k],
                        p[k],
                        needs(*b, k),
                    );
                }
            }
            Block::GnssLatency => push(
                "GNSS latency [ms]".into(),
                est.antenna.latency * 1e3,
                cfg.antenna.latency * 1e3,
                s.x * 1e3,
                p.x * 1e3,
                needs(*b, 0),
            ),
            Block::DmiLatency => push(
                "DMI latency [ms]".into(),
                est.dmi_latency * 1e3,
                cfg.dmi_latency * 1e3,
                s.x * 1e3,
                p.x * 1e3,
                needs(*b, 0),
            ),
            Block::DmiScale => push(
                "DMI scale error [ppm]".into(),
                e.dmi_scale * 1e6,
                0.0,
                s.x * 1e6,
                p.x * 1e6,
                needs(*b, 0),
            ),
            _ => {}
        }
    }
    out
}

/// The configuration the calibration runs with: `base` with every installation block
/// the inputs can inform switched on.
pub fn calibration_config(base: &Config, has_dmi: bool) -> Config {
    let mut c = base.clone();
    c.installation.estimate_imu_to_vehicle = true;
    c.nhc.estimate_lever_arm = c.nhc.enabled;
    c.gnss.estimate_lever_arm = true;
    c.gnss.estimate_latency = true;
    if has_dmi {
        c.dmi.estimate_lever_arm = true;
        c.dmi.estimate_latency = true;
    }
    c
}

pub fn run(a: &InstallationArgs) -> Result<()> {
    let o = calibrate(a)?;
    print!("{}", describe(&o.calibration));
    print!("{}", super::capture_tools::describe_consistency(&o.stats));
    if !o.truth.is_empty() {
        print!("{}", describe_truth(&o.truth));
    }
    println!("written: {}", a.out.display());
    Ok(())
}

/// Runs the calibration, writes `--out` (and `--trajectory`).
pub fn calibrate(a: &InstallationArgs) -> Result<Outcome> {
    let mut opts = ReplayOptions {
        smooth: true,
        progress: true,
        ..Default::default()
    };
    if let Some(m) = a.dmi_scale {
        if !(m.is_finite() && m > 0.0) {
            bail!("--dmi-scale {m}: the distance per tick must be a positive number of metres");
        }
        opts.dmi_m_per_tick = Some(m);
    }
    let loaded = match &a.config {
        Some(p) => Some(Config::load(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?),
        None => None,
    };
    let mut trajectory = Vec::new();
    let mut truth = None;
    let (report, base, source) = if let Some(cap) = &a.capture {
        let d = decode(cap).with_context(|| format!("reading {}", cap.display()))?;
        let base = match (loaded, &d.config_toml) {
            (Some(c), _) => c,
            (None, Some(t)) => Config::from_toml(t)?,
            (None, None) => Config::default(),
        }
        .with_overrides(&a.set)?;
        capture_aiding(&d, &mut opts, true);
        if let Some(t) = d.simulator.get("installation_truth") {
            truth = Some(crate::sim::InstallationTruth::from_toml(t).map_err(anyhow::Error::msg)?);
        }
        let cfg = calibration_config(&base, !opts.dmi.is_empty());
        let run = replay_capture(d, Some(cfg), &opts, |s| {
            trajectory.push(*s);
            Ok(())
        })?;
        (run.report, base, cap.display().to_string())
    } else {
        let (Some(imu_path), Some(gnss_path)) = (&a.imu, &a.gnss) else {
            bail!("give --capture, or --imu and --gnss");
        };
        let base = loaded.unwrap_or_default().with_overrides(&a.set)?;
        let imu = datasets::read_imu(imu_path, a.imu_format, None)?;
        let gnss =
            datasets::read_gnss_with_sigma(gnss_path, a.gnss_format, base.gnss.unreported_sigma_m)?;
        if let Some(p) = &a.dmi {
            opts.dmi = datasets::read_dmi_csv(p)?;
        }
        let cfg = calibration_config(&base, !opts.dmi.is_empty());
        cfg.log();
        let report = replay(&imu, &gnss, &cfg.params()?, &opts, |s| {
            trajectory.push(*s);
            Ok(())
        })?;
        (report, base, imu_path.display().to_string())
    };
    let Some(estimate) = report.installation.clone() else {
        bail!("the navigator never aligned: no installation could be estimated");
    };
    let duration_s = match (trajectory.first(), trajectory.last()) {
        (Some(a), Some(b)) => b.nav.t - a.nav.t,
        _ => 0.0,
    };
    let cal = Calibration {
        parameters: parameters(&estimate),
        estimate,
        duration_s,
        updates: (
            report.stats.nhc_updates,
            report.stats.gnss_used,
            report.stats.dmi_used,
        ),
    };
    let text = installation_toml(&cal, &base, &source);
    std::fs::write(&a.out, &text).with_context(|| format!("writing {}", a.out.display()))?;
    if let Some(p) = &a.trajectory {
        let mut w = crate::output::create_writer(p, crate::output::OutputFormat::KfGins)
            .with_context(|| format!("cannot create {}", p.display()))?;
        for s in &trajectory {
            w.write(&crate::output::SolutionRecord {
                week: 0,
                nav: s.nav,
                sigma: None,
            })?;
        }
        w.finish()?;
    }
    if let Some(p) = &a.truth {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        truth = Some(
            crate::sim::InstallationTruth::from_toml(&text)
                .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
        );
    }
    Ok(Outcome {
        truth: truth
            .map(|t| check_against_truth(&cal, &t))
            .unwrap_or_default(),
        calibration: cal,
        toml: text,
        stats: report.stats,
    })
}

/// The report: every parameter with its estimate, σ, prior and whether the drive
/// determined it (and, if not, what would).
pub fn describe(c: &Calibration) -> String {
    let mut t = String::new();
    let (nhc, gnss, dmi) = c.updates;
    let _ = writeln!(
        t,
        "Installation from {:.0} s of driving ({nhc} NHC, {gnss} GNSS, {dmi} DMI updates):",
        c.duration_s
    );
    let _ = writeln!(
        t,
        "  {:<28} {:>10} {:>9} {:>9} {:>10}  observable?",
        "parameter", "estimate", "1σ", "prior 1σ", "configured"
    );
    for p in &c.parameters {
        let verdict = if p.determined {
            "determined".to_owned()
        } else if let Some(why) = p.needs.strip_prefix("nothing: ") {
            format!("not determinable on any drive ({why})")
        } else {
            format!("not determined by this drive (needs {})", p.needs)
        };
        let _ = writeln!(
            t,
            "  {:<28} {:>+10.4} {:>9.4} {:>9.4} {:>+10.4}  {verdict}",
            p.name, p.estimate, p.sigma, p.prior_sigma, p.configured
        );
    }
    t
}

/// Formats a vector for TOML.
fn v3(v: &Vector3<f64>, decimals: usize) -> String {
    format!("[{:.d$}, {:.d$}, {:.d$}]", v.x, v.y, v.z, d = decimals)
}

/// The installation as configuration sections: the determined parameters at their
/// estimate with their σ as the prior of the next run, the others as configured.
pub fn installation_toml(c: &Calibration, base: &Config, source: &str) -> String {
    let e = &c.estimate;
    let (est, cfg): (&Installation, &Installation) = (&e.estimated, &e.configured);
    let det = |name: &str| {
        c.parameters
            .iter()
            .find(|p| p.name.starts_with(name))
            .is_some_and(|p| p.determined)
    };
    let mut t = String::new();
    let _ = writeln!(
        t,
        "# georef calibrate installation, from {source} ({:.0} s of driving).\n\
         # Lever arms from the IMU in its own axes. Parameters the drive did not determine\n\
         # keep their configured value. Read with `georef replay|run --installation FILE`.",
        c.duration_s
    );
    for p in &c.parameters {
        let _ = writeln!(
            t,
            "# {:<28} {:+.4} ± {:.4} (prior {:.4}){}",
            p.name,
            p.estimate,
            p.sigma,
            p.prior_sigma,
            if p.determined { "" } else { ", not determined" }
        );
    }
    // The mounting: the correction the drive determined, about the vehicle axes (the
    // filter's state), applied to the configured one; an undetermined axis keeps its
    // configured value. (Copying Euler angles would carry an undetermined roll's error
    // into the yaw through the pitch.)
    let (sm, pm) = e.sigma_of(Block::Mount);
    let axes = ["roll", "pitch", "yaw"];
    let mut psi = mount_error_v(&est.c_vb, &cfg.c_vb);
    for k in 0..3 {
        if !det(&format!("IMU-to-vehicle {}", axes[k])) {
            psi[k] = 0.0;
        }
    }
    let written = Euler::from_dcm(&(nalgebra::Rotation3::new(psi).matrix() * cfg.c_vb));
    let mut rpy = [0.0; 3];
    let mut sig = [0.0; 3];
    for k in 0..3 {
        let d = det(&format!("IMU-to-vehicle {}", axes[k]));
        rpy[k] = [written.roll, written.pitch, written.yaw][k].to_degrees();
        // A floor keeps the next run's prior from freezing the mounting outright.
        sig[k] = if d {
            sm[k].max(0.01f64.to_radians())
        } else {
            pm[k]
        }
        .to_degrees();
    }
    let _ = writeln!(
        t,
        "\n[installation]\nimu_to_vehicle_rpy_deg = {}\nimu_to_vehicle_sigma_deg = {}\nlever_arm_frame = \"imu\"",
        v3(&Vector3::from(rpy), 4),
        v3(&Vector3::from(sig), 4)
    );
    let lever = |block: Block, name: &str, v: &Vector3<f64>, c: &Vector3<f64>| -> Vector3<f64> {
        if !e.estimates(block) {
            return *c;
        }
        Vector3::from_fn(|k, _| {
            if det(&format!("{name} lever arm {}", ["x", "y", "z"][k])) {
                v[k]
            } else {
                c[k]
            }
        })
    };
    let _ = writeln!(
        t,
        "\n[gnss]\nlever_arm_m = {}",
        v3(
            &lever(
                Block::GnssLever,
                "antenna",
                &est.antenna.lever_b,
                &cfg.antenna.lever_b
            ),
            4
        )
    );
    if e.estimates(Block::GnssLatency) {
        let l = if det("GNSS latency") {
            est.antenna.latency
        } else {
            cfg.antenna.latency
        };
        let _ = writeln!(t, "latency_s = {l:.4}");
    }
    if base.nhc.enabled {
        let _ = writeln!(
            t,
            "\n[nhc]\nlever_arm_m = {}",
            v3(
                &lever(
                    Block::NhcLever,
                    "NHC point",
                    &est.nhc_lever_b,
                    &cfg.nhc_lever_b
                ),
                4
            )
        );
    }
    if e.estimates(Block::DmiScale) {
        let m = base.dmi.m_per_tick;
        let _ = writeln!(t, "\n[dmi]");
        if m > 0.0 && det("DMI scale") {
            let _ = writeln!(t, "m_per_tick = {:.9}", m * (1.0 + e.dmi_scale));
        } else if det("DMI scale") {
            let _ = writeln!(
                t,
                "# scale error {:+.0} ppm of the capture's distance per tick",
                e.dmi_scale * 1e6
            );
        }
        let _ = writeln!(
            t,
            "lever_arm_m = {}",
            v3(
                &lever(
                    Block::DmiLever,
                    "DMI wheel",
                    &est.dmi_lever_b,
                    &cfg.dmi_lever_b
                ),
                4
            )
        );
        if e.estimates(Block::DmiLatency) {
            let l = if det("DMI latency") {
                est.dmi_latency
            } else {
                cfg.dmi_latency
            };
            let _ = writeln!(t, "latency_s = {l:.4}");
        }
    }
    t
}
