//! `georef geometry curves`: horizontal curves of a survey run from its navigation
//! solution (see [`crate::geometry::curves`]).
//!
//! Writes `--out` (the contract's columns), and beside it `STEM-superelevation.csv`
//! (the e + f = v²/gR check) and `STEM-profile.csv` (curvature/radius through the
//! run by every method). With `--truth-route` (a simulated run) it also compares
//! with the route's true geometry and writes `STEM-truth.md`.

use crate::datasets::{self, ImuFormat};
use crate::earth;
use crate::geometry::curves::{self, Curve, Profiles, SegmentParams, Track};
use crate::geometry::{curves_plot, curves_truth};
use crate::sim::Route;
use anyhow::{Context, Result, bail};
use clap::Args;
use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Metres per international foot.
const M_PER_FT: f64 = 0.3048;
/// Metres per second per mile per hour.
const MPS_PER_MPH: f64 = 0.44704;

#[derive(Debug, Args)]
pub struct CurvesArgs {
    /// Navigation solution (KF-GINS nav format).
    #[arg(long)]
    pub nav: PathBuf,
    /// IMU increments (KF-GINS imu format).
    #[arg(long)]
    pub imu: Option<PathBuf>,
    /// DMI ticks, CSV `sow,ticks`.
    #[arg(long)]
    pub dmi: Option<PathBuf>,
    /// Output CSV.
    #[arg(long)]
    pub out: PathBuf,
    /// Folder for plots.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// DMI distance per tick [m]: the compass method's arc length then comes from
    /// the DMI, as in the seed. Default: calibrated against the solution's distance
    /// over the whole run (printed).
    #[arg(long)]
    pub dmi_scale: Option<f64>,
    /// Surveyed chord and middle offset of a curve, `CURVE:CHORD:OFFSET` (curve
    /// number as in the output; lengths in metres, or with a unit suffix `ft` or
    /// `in`, e.g. `2:100ft:3.4ft`). Repeatable. Printed beside the other methods.
    #[arg(long, value_name = "CURVE:B:M")]
    pub chord: Vec<String>,
    /// Design speed for the superelevation check [mph] (default: the speed driven
    /// on each arc).
    #[arg(long)]
    pub design_speed_mph: Option<f64>,
    /// Side friction factor f for the superelevation check.
    #[arg(long, default_value_t = 0.12)]
    pub side_friction: f64,
    /// Smoothing window of the lateral acceleration and heading rate [s].
    #[arg(long, default_value_t = 1.0)]
    pub smooth: f64,
    /// Band half-width in tangent σ to enter a curve (the seed's 3).
    #[arg(long, default_value_t = 3.0)]
    pub band_sigma: f64,
    /// 1σ of the nav file's speed [m/s] (a GNSS-aided solution: a few cm/s); it
    /// enters the recommended radius's σ as R σ_v / v.
    #[arg(long, default_value_t = 0.03)]
    pub speed_sigma: f64,
    /// Minimum curve length [m].
    #[arg(long, default_value_t = 20.0)]
    pub min_length: f64,
    /// A simulated run's route (TOML or shipped name): compare with its true
    /// curves and print the table of every method against the true radius.
    #[arg(long)]
    pub truth_route: Option<String>,
    /// Time of the simulated run's first epoch [s of week].
    #[arg(long, default_value_t = crate::app::simulate::SIM_T0_SOW)]
    pub truth_t0: f64,
}

/// A chord–offset survey of one curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChordSurvey {
    pub curve: usize,
    pub chord_m: f64,
    pub offset_m: f64,
}

fn parse_length(s: &str) -> Result<f64> {
    let s = s.trim();
    let (num, scale) = if let Some(n) = s.strip_suffix("ft") {
        (n, M_PER_FT)
    } else if let Some(n) = s.strip_suffix("in") {
        (n, M_PER_FT / 12.0)
    } else if let Some(n) = s.strip_suffix('m') {
        (n, 1.0)
    } else {
        (s, 1.0)
    };
    let v: f64 = num
        .trim()
        .parse()
        .with_context(|| format!("length `{s}`: not a number"))?;
    if !(v.is_finite() && v > 0.0) {
        bail!("length `{s}` must be positive");
    }
    Ok(v * scale)
}

/// Parses `CURVE:CHORD:OFFSET`.
pub fn parse_chord(s: &str) -> Result<ChordSurvey> {
    let parts: Vec<&str> = s.split(':').collect();
    if parts.len() != 3 {
        bail!("--chord `{s}`: expected CURVE:CHORD:OFFSET");
    }
    let curve: usize = parts[0]
        .trim()
        .parse()
        .with_context(|| format!("--chord `{s}`: curve number"))?;
    let chord_m = parse_length(parts[1])?;
    let offset_m = parse_length(parts[2])?;
    if offset_m >= 0.5 * chord_m {
        bail!("--chord `{s}`: the middle offset must be below half the chord");
    }
    Ok(ChordSurvey {
        curve,
        chord_m,
        offset_m,
    })
}

/// The contract's header of `curves.csv`.
pub const CURVES_HEADER: &str = "curve,start_sow,end_sow,arc_start_sow,arc_end_sow,direction,radius_m,radius_sigma_m,radius_kinematic_m,radius_geometric_m,radius_geometric_avg_m,radius_modified_kinematic_m,radius_compass_m";

/// `dir/STEM-suffix.csv` beside `out`.
fn beside(out: &Path, suffix: &str, ext: &str) -> PathBuf {
    let stem = out
        .file_stem()
        .map_or_else(|| "curves".into(), |s| s.to_string_lossy().into_owned());
    out.with_file_name(format!("{stem}-{suffix}.{ext}"))
}

fn num(x: f64, digits: usize) -> String {
    if x.is_finite() {
        format!("{x:.digits$}")
    } else {
        "nan".into()
    }
}

/// Writes the contract CSV.
pub fn write_curves_csv(path: &Path, curves: &[Curve]) -> Result<()> {
    let mut s = String::new();
    s.push_str(CURVES_HEADER);
    s.push('\n');
    for c in curves {
        let _ = writeln!(
            s,
            "{},{:.3},{:.3},{:.3},{:.3},{},{},{},{},{},{},{},{}",
            c.id,
            c.start_sow,
            c.end_sow,
            c.arc_start_sow,
            c.arc_end_sow,
            c.direction.as_str(),
            num(c.radius_m, 2),
            num(c.radius_sigma_m, 2),
            num(c.radius_kinematic_m, 2),
            num(c.radius_geometric_m, 2),
            num(c.radius_geometric_avg_m, 2),
            num(c.radius_modified_kinematic_m, 2),
            num(c.radius_compass_m, 2),
        );
    }
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}

/// One row of the superelevation check.
#[derive(Debug, Clone, Copy)]
pub struct SuperelevationCheck {
    pub curve: usize,
    pub design_speed_mps: f64,
    pub e_measured: f64,
    pub e_required: f64,
    /// Side friction the driven speed demanded given the measured e.
    pub f_driven: f64,
    pub adequate: bool,
}

/// e + f = v²/(gR) at the design speed (or the driven one) for every curve.
pub fn superelevation_checks(
    curves: &[Curve],
    design_speed_mps: Option<f64>,
    f: f64,
    g: f64,
) -> Vec<SuperelevationCheck> {
    curves
        .iter()
        .map(|c| {
            let v = design_speed_mps.unwrap_or(c.arc_speed_mps);
            let e_required = curves::superelevation_required(v, c.radius_m, f, g).max(0.0);
            let f_driven = c.arc_speed_mps.powi(2) / (g * c.radius_m) - c.superelevation;
            SuperelevationCheck {
                curve: c.id,
                design_speed_mps: v,
                e_measured: c.superelevation,
                e_required,
                f_driven,
                adequate: c.superelevation >= e_required,
            }
        })
        .collect()
}

fn write_superelevation_csv(
    path: &Path,
    curves: &[Curve],
    checks: &[SuperelevationCheck],
    f: f64,
) -> Result<()> {
    let mut s = String::from(
        "curve,direction,radius_m,arc_speed_mps,design_speed_mps,side_friction,e_measured,e_required,f_driven,adequate\n",
    );
    for (c, k) in curves.iter().zip(checks) {
        let _ = writeln!(
            s,
            "{},{},{},{:.2},{:.2},{:.3},{:.4},{:.4},{:.4},{}",
            c.id,
            c.direction.as_str(),
            num(c.radius_m, 2),
            c.arc_speed_mps,
            k.design_speed_mps,
            f,
            k.e_measured,
            k.e_required,
            k.f_driven,
            k.adequate
        );
    }
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}

/// Which part of a curve epoch `t` lies in.
pub fn part_at(curves: &[Curve], t: f64) -> (usize, &'static str) {
    for c in curves {
        if t >= c.start_sow && t <= c.end_sow {
            let part = if t < c.arc_start_sow {
                "spiral_in"
            } else if t <= c.arc_end_sow {
                "arc"
            } else {
                "spiral_out"
            };
            return (c.id, part);
        }
    }
    (0, "tangent")
}

fn write_profile_csv(
    path: &Path,
    track: &Track,
    curves: &[Curve],
    pr: &Profiles,
    band: &curves::Band,
) -> Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(
        w,
        "sow,distance_m,east_m,north_m,curve,part,speed_mps,lat_accel_mps2,heading_rate_dps,curvature_modified_kinematic_per_m,radius_kinematic_m,radius_geometric_m,radius_geometric_avg_m,radius_modified_kinematic_m,radius_compass_m"
    )?;
    // 10 Hz is plenty for a profile and keeps the file small.
    let mut next = f64::NEG_INFINITY;
    let r = |k: f64| num(1.0 / k.abs(), 2);
    for i in 0..track.len() {
        if track.t[i] < next {
            continue;
        }
        next = track.t[i] + 0.1 - 1e-6;
        let (id, part) = part_at(curves, track.t[i]);
        writeln!(
            w,
            "{:.3},{:.2},{:.3},{:.3},{},{},{:.3},{:.4},{:.4},{},{},{},{},{},{}",
            track.t[i],
            track.distance_m[i],
            track.east_m[i],
            track.north_m[i],
            id,
            part,
            track.speed_mps[i],
            band.accel_smooth[i],
            band.rate_smooth[i].to_degrees(),
            num(pr.modified_kinematic[i], 7),
            r(pr.kinematic[i]),
            r(pr.geometric[i]),
            r(pr.geometric_avg[i]),
            r(pr.modified_kinematic[i]),
            r(pr.compass[i]),
        )?;
    }
    w.flush()?;
    Ok(())
}

/// The table printed on stdout: every method side by side.
fn print_table(curves: &[Curve], chords: &[ChordSurvey], track: &Track) {
    println!(
        "curves: {} (lateral acceleration {}, distance {})",
        curves.len(),
        if track.from_imu {
            "and heading rate from the IMU"
        } else {
            "and heading rate from the nav file"
        },
        if track.distance_from_dmi {
            "from the DMI"
        } else {
            "from the nav speed"
        }
    );
    println!(
        "{:>3} {:>5} {:>12} {:>7} {:>7} {:>7} {:>7} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8}",
        "#",
        "dir",
        "start_sow",
        "L_in_m",
        "arc_m",
        "L_out_m",
        "defl°",
        "v_mps",
        "kinem.",
        "geom.",
        "geom10",
        "mod.kin",
        "compass",
        "chord",
        "R ± σ"
    );
    for c in curves {
        let chord = chords
            .iter()
            .find(|s| s.curve == c.id)
            .map_or("—".to_string(), |s| {
                format!("{:.1}", curves::chord_offset_radius(s.chord_m, s.offset_m))
            });
        println!(
            "{:>3} {:>5} {:>12.3} {:>7.1} {:>7.1} {:>7.1} {:>7.2} {:>8.2} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9} {:.1} ± {:.1}",
            c.id,
            c.direction.as_str(),
            c.start_sow,
            c.spiral_in_m(),
            c.arc_m(),
            c.spiral_out_m(),
            c.deflection_rad.to_degrees(),
            c.arc_speed_mps,
            c.radius_kinematic_m,
            c.radius_geometric_m,
            c.radius_geometric_avg_m,
            c.radius_modified_kinematic_m,
            c.radius_compass_m,
            chord,
            c.radius_m,
            c.radius_sigma_m
        );
    }
}

pub fn run(a: CurvesArgs) -> Result<()> {
    let chords = a
        .chord
        .iter()
        .map(|s| parse_chord(s))
        .collect::<Result<Vec<_>>>()?;
    if !(a.side_friction.is_finite() && a.side_friction >= 0.0) {
        bail!("--side-friction must be ≥ 0");
    }
    let design = a.design_speed_mph.map(|v| v * MPS_PER_MPH);
    let nav = datasets::read_kfgins_nav(&a.nav)?;
    if nav.len() < 10 {
        bail!("{}: too few epochs ({})", a.nav.display(), nav.len());
    }
    let imu = match &a.imu {
        Some(p) => Some(datasets::read_imu(p, ImuFormat::KfGins, None)?),
        None => None,
    };
    let dmi = match &a.dmi {
        Some(p) => {
            let ticks = datasets::read_dmi_csv(p)?;
            let scale = match a.dmi_scale {
                Some(s) => s,
                None => {
                    let nav_only = Track::from_nav(&nav, None, None);
                    let Some(s) = curves::dmi_scale_from_nav(&nav_only, &ticks) else {
                        bail!(
                            "{}: cannot calibrate the DMI against the solution (under 100 m of travel in common); give --dmi-scale M_PER_TICK",
                            p.display()
                        );
                    };
                    println!(
                        "DMI scale {s:.7} m/tick from the solution's distance (no --dmi-scale given)"
                    );
                    s
                }
            };
            Some((ticks, scale))
        }
        None => None,
    };
    let track = Track::from_nav(
        &nav,
        imu.as_deref(),
        dmi.as_ref().map(|(d, s)| (d.as_slice(), *s)),
    );
    let params = SegmentParams {
        smooth_s: a.smooth,
        k_enter: a.band_sigma,
        min_length_m: a.min_length,
        speed_sigma_mps: a.speed_sigma,
        ..SegmentParams::default()
    };
    let seg = curves::segment(&track, &params);
    println!(
        "tangent band: lateral acceleration μ {:+.4} σ {:.4} m/s², heading rate μ {:+.4} σ {:.4} °/s",
        seg.band.accel_mu,
        seg.band.accel_sigma,
        seg.band.rate_mu.to_degrees(),
        seg.band.rate_sigma.to_degrees()
    );
    print_table(&seg.curves, &chords, &track);
    for c in &seg.rejected {
        println!(
            "rejected candidate {} at {:.3}–{:.3} s: R {:.1} ± {:.1} m is not a constant-curvature arc (σ/R > {:.0} %)",
            c.direction.as_str(),
            c.start_sow,
            c.end_sow,
            c.radius_m,
            c.radius_sigma_m,
            100.0 * params.max_sigma_ratio
        );
    }
    for s in &chords {
        if !seg.curves.iter().any(|c| c.id == s.curve) {
            println!(
                "chord–offset for curve {} (no such curve detected): R = {:.1} m",
                s.curve,
                curves::chord_offset_radius(s.chord_m, s.offset_m)
            );
        }
    }
    write_curves_csv(&a.out, &seg.curves)?;
    let origin = track.origin.unwrap_or(earth::Geodetic::new(0.0, 0.0, 0.0));
    let g = earth::normal_gravity(origin.lat, origin.h);
    let checks = superelevation_checks(&seg.curves, design, a.side_friction, g);
    println!(
        "superelevation (e + f = v²/gR, f = {:.3}, design speed {}):",
        a.side_friction,
        design.map_or("= driven speed".to_string(), |v| format!(
            "{:.1} mph",
            v / MPS_PER_MPH
        ))
    );
    println!(
        "{:>3} {:>9} {:>11} {:>10} {:>10} {:>9}  verdict",
        "#", "R_m", "v_design", "e_meas", "e_req", "f_driven"
    );
    for (c, k) in seg.curves.iter().zip(&checks) {
        println!(
            "{:>3} {:>9.1} {:>7.1} mph {:>10.4} {:>10.4} {:>9.3}  {}",
            c.id,
            c.radius_m,
            k.design_speed_mps / MPS_PER_MPH,
            k.e_measured,
            k.e_required,
            k.f_driven,
            if k.adequate { "ok" } else { "INADEQUATE" }
        );
    }
    let se_path = beside(&a.out, "superelevation", "csv");
    write_superelevation_csv(&se_path, &seg.curves, &checks, a.side_friction)?;
    let pr = curves::profiles(&track, &seg.band, &params);
    let prof_path = beside(&a.out, "profile", "csv");
    write_profile_csv(&prof_path, &track, &seg.curves, &pr, &seg.band)?;
    println!(
        "wrote {}, {}, {}",
        a.out.display(),
        se_path.display(),
        prof_path.display()
    );
    if let Some(dir) = &a.plot {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let files = curves_plot::plot_all(dir, &track, &seg, &pr)
            .map_err(|e| anyhow::anyhow!("plotting: {e}"))?;
        println!("plots: {}", files.join(", "));
    }
    if let Some(name) = &a.truth_route {
        let route = match Route::shipped(name) {
            Some(r) => r?,
            None => Route::load(name)?,
        };
        let (profile, truth) = curves_truth::true_curves(&route, a.truth_t0)?;
        let cmp = curves_truth::compare(&track, &seg.curves, &pr, &profile, a.truth_t0, &truth);
        let md = curves_truth::markdown(&cmp, &seg.curves);
        println!("\nagainst the route `{}`:\n\n{md}", route.name);
        let md_path = beside(&a.out, "truth", "md");
        std::fs::write(&md_path, md).with_context(|| format!("writing {}", md_path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn chord_argument_units() {
        let c = parse_chord("2:100ft:3.4ft").unwrap();
        assert_eq!(c.curve, 2);
        assert!((c.chord_m - 30.48).abs() < 1e-12);
        assert!((c.offset_m - 3.4 * 0.3048).abs() < 1e-12);
        let m = parse_chord("1:30:1.2").unwrap();
        assert_eq!((m.chord_m, m.offset_m), (30.0, 1.2));
        let i = parse_chord("1:30m:40in").unwrap();
        assert!((i.offset_m - 1.016).abs() < 1e-12);
        assert!(parse_chord("1:30").is_err());
        assert!(parse_chord("1:30:-1").is_err());
        assert!(parse_chord("1:30:16").is_err());
        assert!(parse_chord("x:30:1").is_err());
    }

    #[test]
    fn outputs_beside_out() {
        assert_eq!(
            beside(Path::new("/a/b/curves.csv"), "superelevation", "csv"),
            PathBuf::from("/a/b/curves-superelevation.csv")
        );
    }
}
