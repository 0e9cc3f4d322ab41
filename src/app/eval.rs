//! `georef eval`: solutions against a truth trajectory — the comparison table (one
//! row per solution, the form of the seed's Tables 9 and 10), and in the report
//! folder the same table as Markdown and CSV, the plots, the tracks as GeoJSON and
//! every trajectory as TUM for evo.
//!
//! Units at this edge: metres and degrees. The figures themselves come from
//! [`crate::eval`]; this module reads the files, formats and writes.

use crate::eval::input::{Track, TrackFormat, read_track};
use crate::eval::map::{MapTrack, outage_index, tracks_geojson};
use crate::eval::plot::{self, PlanTrack, TimePanel, TimeSeries};
use crate::eval::table::{SolutionRow, solution_row};
use crate::eval::{EpochError, Reference, local_ned, track_errors};
use crate::ins::NavState;
use crate::output::{SolutionRecord, SolutionWriter, TumWriter};
use anyhow::{Context, Result, bail};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// `--solution [LABEL=]FILE`.
#[derive(Debug, Clone, PartialEq)]
pub struct SolutionArg {
    pub label: String,
    pub path: PathBuf,
}

/// Parses `[LABEL=]FILE`: the text before the first `=` is a label unless the whole
/// argument names an existing file; the label defaults to the file stem.
pub fn parse_solution_arg(s: &str) -> Result<SolutionArg, String> {
    let (label, path) = match s.split_once('=') {
        Some((l, p)) if !Path::new(s).exists() && !l.trim().is_empty() => {
            (Some(l.trim().to_string()), PathBuf::from(p))
        }
        _ => (None, PathBuf::from(s)),
    };
    if path.as_os_str().is_empty() {
        return Err(format!("no file in {s:?}"));
    }
    let label = label.unwrap_or_else(|| {
        path.file_stem()
            .map_or_else(|| s.to_string(), |x| x.to_string_lossy().into_owned())
    });
    Ok(SolutionArg { label, path })
}

#[derive(Debug, Clone, Default)]
pub struct EvalOptions {
    pub solutions: Vec<SolutionArg>,
    pub truth: PathBuf,
    /// Outage windows (s of week); empty: the truth file's own (a capture's).
    pub outages: Vec<(f64, f64)>,
    /// Folder for the report files; `None`: the table only.
    pub report: Option<PathBuf>,
    /// Only epochs at or after / at or before these times (s of week) count in the
    /// table and the error plots (e.g. to leave out the initial alignment).
    pub start: Option<f64>,
    pub end: Option<f64>,
}

/// Where the outage windows came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutageSource {
    CommandLine,
    Capture,
    None,
}

/// One evaluated solution.
#[derive(Debug, Clone)]
pub struct EvaluatedSolution {
    pub arg: SolutionArg,
    pub format: TrackFormat,
    /// File-name stem of its report files (unique, never `truth`).
    pub slug: String,
    pub track: Track,
    pub errors: Vec<EpochError>,
    pub row: SolutionRow,
}

/// The evaluation's results.
#[derive(Debug, Clone)]
pub struct EvalReport {
    pub truth_path: PathBuf,
    pub truth: Track,
    pub outages: Vec<(f64, f64)>,
    pub outage_source: OutageSource,
    /// `--start`, `--end`.
    pub window: (Option<f64>, Option<f64>),
    pub solutions: Vec<EvaluatedSolution>,
    /// The report files written.
    pub files: Vec<PathBuf>,
}

/// Reads, evaluates and (with `report`) writes the report folder.
pub fn run(opts: &EvalOptions) -> Result<EvalReport> {
    if opts.solutions.is_empty() {
        bail!("no --solution given");
    }
    let truth = read_track(&opts.truth)?;
    let reference = Reference::new(truth.states())
        .map_err(|e| anyhow::anyhow!("{}: {e}", opts.truth.display()))?;
    let (outages, outage_source) = if !opts.outages.is_empty() {
        (opts.outages.clone(), OutageSource::CommandLine)
    } else if !truth.outages.is_empty() {
        (truth.outages.clone(), OutageSource::Capture)
    } else {
        (Vec::new(), OutageSource::None)
    };
    let mut used = vec!["truth".to_string()];
    let mut solutions = Vec::new();
    for arg in &opts.solutions {
        let track = read_track(&arg.path)?;
        let mut errors = track_errors(&track.epochs, &reference);
        errors.retain(|e| opts.start.is_none_or(|a| e.t >= a) && opts.end.is_none_or(|b| e.t <= b));
        if errors.is_empty() {
            bail!(
                "{}: no epoch inside the truth's time span {:?}{}",
                arg.path.display(),
                reference.span(),
                if opts.start.is_some() || opts.end.is_some() {
                    " and --start/--end"
                } else {
                    ""
                }
            );
        }
        let row = solution_row(&arg.label, &errors, &outages);
        solutions.push(EvaluatedSolution {
            arg: arg.clone(),
            format: track.format,
            slug: unique_slug(&arg.label, &mut used),
            track,
            errors,
            row,
        });
    }
    let mut report = EvalReport {
        truth_path: opts.truth.clone(),
        truth,
        outages,
        outage_source,
        window: (opts.start, opts.end),
        solutions,
        files: Vec::new(),
    };
    if let Some(dir) = &opts.report {
        report.files = write_report(&report, dir)?;
    }
    Ok(report)
}

/// A file-name stem from a label: lower-case ASCII letters and digits, `_` between
/// words, made unique against `used`.
fn unique_slug(label: &str, used: &mut Vec<String>) -> String {
    let mut base = String::new();
    for c in label.chars() {
        if c.is_ascii_alphanumeric() {
            base.push(c.to_ascii_lowercase());
        } else if !base.ends_with('_') && !base.is_empty() {
            base.push('_');
        }
    }
    let base = base.trim_end_matches('_').to_string();
    let base = if base.is_empty() {
        "solution".to_string()
    } else {
        base
    };
    let mut slug = base.clone();
    let mut k = 2;
    while used.contains(&slug) {
        slug = format!("{base}_{k}");
        k += 1;
    }
    used.push(slug.clone());
    slug
}

// ---- the table -------------------------------------------------------------

/// The columns of the table: header and one cell per row (`None`: no value).
fn columns(r: &EvalReport, per_outage: bool) -> Vec<(String, Vec<Option<String>>)> {
    let rows: Vec<&SolutionRow> = r.solutions.iter().map(|s| &s.row).collect();
    let m = |x: f64| Some(format!("{x:.3}"));
    let deg = |x: f64| Some(format!("{:.4}", x.to_degrees()));
    let col = |name: &str, f: &dyn Fn(&SolutionRow) -> Option<String>| {
        (name.to_string(), rows.iter().map(|r| f(r)).collect())
    };
    let mut c = vec![
        col("solution", &|r| Some(r.label.clone())),
        col("epochs", &|r| Some(r.whole.epochs.to_string())),
        col("H RMS [m]", &|r| m(r.whole.horizontal_rms)),
        col("H max [m]", &|r| m(r.whole.horizontal_max)),
        col("V RMS [m]", &|r| m(r.whole.vertical_rms)),
        col("V max [m]", &|r| m(r.whole.vertical_max)),
        col("roll RMS [°]", &|r| deg(r.whole.roll_rms)),
        col("pitch RMS [°]", &|r| deg(r.whole.pitch_rms)),
        col("yaw RMS [°]", &|r| deg(r.whole.yaw_rms)),
    ];
    if !r.outages.is_empty() {
        c.push(col("H RMS in outages [m]", &|r| {
            r.in_outage.and_then(|s| m(s.horizontal_rms))
        }));
        if per_outage {
            for k in 0..r.outages.len() {
                c.push(col(&format!("end H #{} [m]", k + 1), &|r| {
                    r.outage_ends[k].and_then(|o| m(o.horizontal))
                }));
            }
        }
        c.push(col("end H median [m]", &|r| {
            r.end_horizontal_median().and_then(m)
        }));
        c.push(col("end H max [m]", &|r| {
            r.end_horizontal_max().and_then(m)
        }));
        c.push(col("end |yaw| max [°]", &|r| {
            r.end_yaw_max().and_then(deg)
        }));
    }
    let nees = |r: &SolutionRow| (r.whole.nees_epochs > 0).then_some(r.whole);
    c.push(col("pos NEES (3 dof)", &|r| {
        nees(r).map(|s| format!("{:.2}", s.mean_pos_nees))
    }));
    c.push(col("in 3σ [%]", &|r| {
        nees(r).map(|s| format!("{:.1}", 100.0 * s.within_3sigma))
    }));
    c
}

/// Per-outage columns in the printed table only up to this many windows (the
/// Markdown and CSV files always have them).
const PRINTED_OUTAGE_COLUMNS: usize = 6;

/// The table as aligned text, as printed.
pub fn text_table(r: &EvalReport) -> String {
    let cols = columns(r, r.outages.len() <= PRINTED_OUTAGE_COLUMNS);
    let cell = |v: &Option<String>| v.clone().unwrap_or_else(|| "–".into());
    let widths: Vec<usize> = cols
        .iter()
        .map(|(h, v)| {
            v.iter()
                .map(|x| cell(x).chars().count())
                .chain(std::iter::once(h.chars().count()))
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut out = String::new();
    let pad = |s: &str, w: usize, left: bool| {
        let n = w.saturating_sub(s.chars().count());
        if left {
            format!("{s}{}", " ".repeat(n))
        } else {
            format!("{}{s}", " ".repeat(n))
        }
    };
    let line: Vec<String> = cols
        .iter()
        .zip(&widths)
        .enumerate()
        .map(|(i, ((h, _), w))| pad(h, *w, i == 0))
        .collect();
    let _ = writeln!(out, "{}", line.join("  "));
    let total: usize = widths.iter().sum::<usize>() + 2 * widths.len().saturating_sub(1);
    let _ = writeln!(out, "{}", "-".repeat(total));
    for k in 0..r.solutions.len() {
        let line: Vec<String> = cols
            .iter()
            .zip(&widths)
            .enumerate()
            .map(|(i, ((_, v), w))| pad(&cell(&v[k]), *w, i == 0))
            .collect();
        let _ = writeln!(out, "{}", line.join("  "));
    }
    out
}

/// What the columns mean, for the printed output and the Markdown file.
pub fn legend(r: &EvalReport) -> String {
    let mut s = String::from(
        "H: horizontal, V: vertical (down) position error against the truth (interpolated to \
         each solution epoch), over every epoch both share. roll/pitch/yaw: Tate–Bryant angle \
         differences.\n",
    );
    if !r.outages.is_empty() {
        s.push_str(
            "In outages: epochs inside any outage window. end H #k: horizontal error at the \
             last solution epoch at or before window k's end (within 1 s); median/max over the \
             windows; end |yaw|: heading error there.\n",
        );
    }
    s.push_str(
        "pos NEES: mean of eᵀP⁻¹e for the 3-D position error with P = diag(σN², σE², σD²) from \
         the solution file (not normalised: 3 degrees of freedom, ≈ 3 when consistent; the \
         files carry no cross-covariances). in 3σ: share of those epochs with |δN|, |δE| and \
         |δD| all within 3σ (≈ 99.2 % when consistent). Only solutions written with σ (CSV) \
         have them.\n",
    );
    s
}

fn header_lines(r: &EvalReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "truth: {} ({}, {} epochs)",
        r.truth_path.display(),
        r.truth.format,
        r.truth.epochs.len()
    );
    for e in &r.solutions {
        let _ = writeln!(
            s,
            "solution {:?}: {} ({}, {} epochs, {} against the truth)",
            e.arg.label,
            e.arg.path.display(),
            e.format,
            e.track.epochs.len(),
            e.errors.len()
        );
    }
    if r.window != (None, None) {
        let f = |x: Option<f64>| x.map_or_else(|| "…".to_string(), |t| format!("{t:.3}"));
        let _ = writeln!(
            s,
            "counted: epochs in {}:{} s of week",
            f(r.window.0),
            f(r.window.1)
        );
    }
    let src = match r.outage_source {
        OutageSource::CommandLine => "--outage",
        OutageSource::Capture => "the capture's simulator record",
        OutageSource::None => "none given",
    };
    if r.outages.is_empty() {
        let _ = writeln!(s, "outages: {src}");
    } else {
        let w: Vec<String> = r
            .outages
            .iter()
            .enumerate()
            .map(|(k, (a, b))| format!("#{} {a:.3}:{b:.3}", k + 1))
            .collect();
        let _ = writeln!(s, "outages ({src}): {}", w.join(", "));
    }
    s
}

/// Everything printed by `georef eval`.
pub fn printed(r: &EvalReport) -> String {
    let mut s = header_lines(r);
    s.push('\n');
    s.push_str(&text_table(r));
    s.push('\n');
    s.push_str(&legend(r));
    if !r.files.is_empty() {
        let _ = writeln!(s, "\nreport:");
        for f in &r.files {
            let _ = writeln!(s, "  {}", f.display());
        }
    }
    s
}

/// The table as Markdown (with the inputs and the legend).
pub fn markdown(r: &EvalReport) -> String {
    let cols = columns(r, true);
    let mut s = String::from("# georef eval\n\n");
    for l in header_lines(r).lines() {
        let _ = writeln!(s, "- {l}");
    }
    s.push('\n');
    let esc = |x: &str| x.replace('|', "\\|");
    let heads: Vec<String> = cols.iter().map(|(h, _)| esc(h)).collect();
    let _ = writeln!(s, "| {} |", heads.join(" | "));
    let align: Vec<&str> = (0..cols.len())
        .map(|i| if i == 0 { ":--" } else { "--:" })
        .collect();
    let _ = writeln!(s, "|{}|", align.join("|"));
    for k in 0..r.solutions.len() {
        let cells: Vec<String> = cols
            .iter()
            .map(|(_, v)| v[k].as_deref().map_or_else(|| "–".into(), esc))
            .collect();
        let _ = writeln!(s, "| {} |", cells.join(" | "));
    }
    s.push('\n');
    for l in legend(r).lines() {
        let _ = writeln!(s, "{l}\n");
    }
    s
}

/// The table as CSV: one row per solution, plain ASCII column names with units,
/// empty where no value; more digits than the printed table, plus the signed
/// end-of-outage heading error per window.
pub fn csv(r: &EvalReport) -> String {
    let mut head: Vec<String> = [
        "solution",
        "file",
        "format",
        "epochs",
        "h_rms_m",
        "h_max_m",
        "v_rms_m",
        "v_max_m",
        "roll_rms_deg",
        "pitch_rms_deg",
        "yaw_rms_deg",
        "yaw_max_deg",
        "outage_epochs",
        "outage_h_rms_m",
        "outage_h_max_m",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for k in 1..=r.outages.len() {
        head.push(format!("end{k}_h_m"));
        head.push(format!("end{k}_yaw_deg"));
    }
    head.extend(
        [
            "end_h_median_m",
            "end_h_max_m",
            "end_abs_yaw_max_deg",
            "nees_epochs",
            "pos_nees_mean_3dof",
            "within_3sigma",
        ]
        .map(String::from),
    );
    for k in 1..=r.outages.len() {
        head.push(format!("end{k}_yaw_sigma_deg"));
        head.push(format!("start{k}_yaw_deg"));
        head.push(format!("start{k}_yaw_sigma_deg"));
    }
    let f = |x: f64| format!("{x:.6}");
    let d = |x: f64| format!("{:.6}", x.to_degrees());
    let opt = |x: Option<String>| x.unwrap_or_default();
    let quote = |x: &str| {
        if x.contains([',', '"', '\n']) {
            format!("\"{}\"", x.replace('"', "\"\""))
        } else {
            x.to_string()
        }
    };
    let mut s = head.join(",");
    s.push('\n');
    for e in &r.solutions {
        let w = &e.row.whole;
        let io = e.row.in_outage;
        let mut c: Vec<String> = vec![
            quote(&e.row.label),
            quote(&e.arg.path.display().to_string()),
            quote(&e.format.to_string()),
            w.epochs.to_string(),
            f(w.horizontal_rms),
            f(w.horizontal_max),
            f(w.vertical_rms),
            f(w.vertical_max),
            d(w.roll_rms),
            d(w.pitch_rms),
            d(w.yaw_rms),
            d(w.yaw_max),
            io.map_or(0, |s| s.epochs).to_string(),
            opt(io.map(|s| f(s.horizontal_rms))),
            opt(io.map(|s| f(s.horizontal_max))),
        ];
        for o in &e.row.outage_ends {
            c.push(opt(o.map(|o| f(o.horizontal))));
            c.push(opt(o.map(|o| d(o.yaw))));
        }
        c.push(opt(e.row.end_horizontal_median().map(f)));
        c.push(opt(e.row.end_horizontal_max().map(f)));
        c.push(opt(e.row.end_yaw_max().map(d)));
        c.push(w.nees_epochs.to_string());
        let with = w.nees_epochs > 0;
        c.push(opt(with.then(|| f(w.mean_pos_nees))));
        c.push(opt(with.then(|| f(w.within_3sigma))));
        for o in &e.row.outage_ends {
            c.push(opt(o.and_then(|o| o.yaw_sigma).map(d)));
            c.push(opt(o.and_then(|o| o.start_yaw).map(|(y, _)| d(y))));
            c.push(opt(o.and_then(|o| o.start_yaw?.1).map(d)));
        }
        s.push_str(&c.join(","));
        s.push('\n');
    }
    s
}

// ---- the report folder -----------------------------------------------------

fn plot_err(what: &Path) -> impl Fn(Box<dyn std::error::Error>) -> anyhow::Error + '_ {
    move |e| anyhow::anyhow!("plot {}: {e}", what.display())
}

/// Writes the report files into `dir` (created); returns their paths.
pub fn write_report(r: &EvalReport, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut files = Vec::new();
    let mut put = |name: &str, text: String| -> Result<()> {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
        files.push(p);
        Ok(())
    };
    put("summary.md", markdown(r))?;
    put("summary.csv", csv(r))?;
    let truth_states = r.truth.states();
    let sol_states: Vec<Vec<NavState>> = r.solutions.iter().map(|s| s.track.states()).collect();
    let mut map_tracks = vec![MapTrack {
        name: "truth",
        role: "truth",
        states: &truth_states,
    }];
    for (s, st) in r.solutions.iter().zip(&sol_states) {
        map_tracks.push(MapTrack {
            name: &s.row.label,
            role: "solution",
            states: st,
        });
    }
    let map = tracks_geojson(&map_tracks, &r.outages, 20_000);
    put("tracks.geojson", serde_json::to_string(&map)?)?;

    let Some(origin) = truth_states.first().map(|s| s.pos) else {
        bail!("empty truth");
    };
    let tum = |name: &str, states: &[NavState]| -> Result<PathBuf> {
        let p = dir.join(name);
        let f = std::fs::File::create(&p).with_context(|| format!("writing {}", p.display()))?;
        let mut w = TumWriter::with_origin(std::io::BufWriter::new(f), &origin);
        for nav in states {
            w.write(&SolutionRecord {
                week: 0,
                nav: *nav,
                sigma: None,
            })?;
        }
        w.finish()?;
        Ok(p)
    };
    files.push(tum("truth.tum", &truth_states)?);
    for (s, st) in r.solutions.iter().zip(&sol_states) {
        files.push(tum(&format!("{}.tum", s.slug), st)?);
    }

    let both = |stem: &str| ["svg", "png"].map(|e| dir.join(format!("{stem}.{e}")));
    // Error against time, one figure per solution.
    for s in &r.solutions {
        for p in both(&format!("errors_{}", s.slug)) {
            let title = format!("{}: position error against the truth", s.row.label);
            let title = if s.track.has_sigma() {
                format!("{title} (±3σ)")
            } else {
                title
            };
            plot::position_errors(&p, &title, &s.errors, &r.outages).map_err(plot_err(&p))?;
            files.push(p);
        }
    }
    // Horizontal error of every solution on one time axis.
    let herr = TimePanel {
        y_desc: "horizontal error [m]".into(),
        series: r
            .solutions
            .iter()
            .map(|s| {
                let v: Vec<(f64, f64)> = s.errors.iter().map(|e| (e.t, e.horizontal())).collect();
                TimeSeries::new(&s.row.label, &v, f64::INFINITY, 4000)
            })
            .collect(),
    };
    for p in both("horizontal_error") {
        plot::time_panels(
            &p,
            "Horizontal position error",
            std::slice::from_ref(&herr),
            &r.outages,
            false,
        )
        .map_err(plot_err(&p))?;
        files.push(p);
    }
    // Plan view.
    let plan = |name: &str, states: &[NavState]| PlanTrack {
        name: name.to_string(),
        en: states
            .iter()
            .map(|s| {
                let d = local_ned(&origin, &s.pos);
                (d.y, d.x)
            })
            .collect(),
        in_outage: states
            .iter()
            .map(|s| outage_index(s.t, &r.outages).is_some())
            .collect(),
    };
    let truth_plan = plan("truth", &truth_states);
    let sol_plans: Vec<PlanTrack> = r
        .solutions
        .iter()
        .zip(&sol_states)
        .map(|(s, st)| plan(&s.row.label, st))
        .collect();
    for p in both("tracks") {
        let title = format!(
            "Tracks, metres east/north of {:.6}°, {:.6}°",
            origin.lat.to_degrees(),
            origin.lon.to_degrees()
        );
        plot::track_map(&p, &title, &truth_plan, &sol_plans).map_err(plot_err(&p))?;
        files.push(p);
    }
    // Latitude, longitude, height and roll, pitch, yaw against time.
    let series = |f: &dyn Fn(&NavState) -> f64, wrap: f64| -> Vec<TimeSeries> {
        std::iter::once(("truth", &truth_states))
            .chain(
                r.solutions
                    .iter()
                    .zip(&sol_states)
                    .map(|(s, st)| (s.row.label.as_str(), st)),
            )
            .map(|(name, st)| {
                let v: Vec<(f64, f64)> = st.iter().map(|s| (s.t, f(s))).collect();
                TimeSeries::new(name, &v, wrap, 4000)
            })
            .collect()
    };
    let panel = |y: &str, f: &dyn Fn(&NavState) -> f64, wrap: f64| TimePanel {
        y_desc: y.into(),
        series: series(f, wrap),
    };
    let rpy = |s: &NavState| crate::attitude::Euler::from_quaternion(&s.q_nb);
    let position = [
        panel("latitude [°]", &|s| s.pos.lat.to_degrees(), f64::INFINITY),
        panel("longitude [°]", &|s| s.pos.lon.to_degrees(), 180.0),
        panel("height [m]", &|s| s.pos.h, f64::INFINITY),
    ];
    for p in both("position_vs_time") {
        plot::time_panels(
            &p,
            "Latitude, longitude, height",
            &position,
            &r.outages,
            true,
        )
        .map_err(plot_err(&p))?;
        files.push(p);
    }
    let attitude = [
        panel("roll [°]", &|s| rpy(s).roll.to_degrees(), 180.0),
        panel("pitch [°]", &|s| rpy(s).pitch.to_degrees(), f64::INFINITY),
        panel("yaw [°]", &|s| yaw_0_360(rpy(s).yaw.to_degrees()), 180.0),
    ];
    for p in both("attitude_vs_time") {
        plot::time_panels(&p, "Roll, pitch, yaw", &attitude, &r.outages, true)
            .map_err(plot_err(&p))?;
        files.push(p);
    }
    Ok(files)
}

fn yaw_0_360(deg: f64) -> f64 {
    let y = deg.rem_euclid(360.0);
    if y >= 360.0 { 0.0 } else { y }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn solution_args() {
        let a = parse_solution_arg("IMU only=out/imu.nav").unwrap();
        assert_eq!(a.label, "IMU only");
        assert_eq!(a.path, PathBuf::from("out/imu.nav"));
        let b = parse_solution_arg("out/vis.csv").unwrap();
        assert_eq!(
            (b.label.as_str(), b.path.to_str()),
            ("vis", Some("out/vis.csv"))
        );
        assert!(parse_solution_arg("x=").is_err());
        // A file whose name holds '=' is taken whole.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a=b.nav");
        std::fs::write(&p, "").unwrap();
        let c = parse_solution_arg(p.to_str().unwrap()).unwrap();
        assert_eq!((c.label.as_str(), c.path), ("a=b", p));
    }

    #[test]
    fn slugs_are_unique_and_never_truth() {
        let mut used = vec!["truth".to_string()];
        assert_eq!(unique_slug("IMU/vision/DMI", &mut used), "imu_vision_dmi");
        assert_eq!(unique_slug("Truth", &mut used), "truth_2");
        assert_eq!(unique_slug("imu vision dmi", &mut used), "imu_vision_dmi_2");
        assert_eq!(unique_slug("→", &mut used), "solution");
    }
}
