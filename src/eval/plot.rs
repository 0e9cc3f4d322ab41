//! Plots a person would look at: error against time with the filter's ±3σ, the
//! track in plan view, and quantities of several solutions against the truth over
//! time. Each figure is drawn by plotters as SVG or PNG, chosen by the file's
//! extension.
//!
//! Text is rendered with an embedded subset of DejaVu Sans (`font/`, its licence
//! beside it) through plotters' pure-Rust `ab_glyph` path, so PNGs need no system
//! fonts or fontconfig; the SVGs name `sans-serif` and the viewer picks the face.

use super::EpochError;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

pub type PlotResult = Result<(), Box<dyn std::error::Error>>;

static FONT: &[u8] = include_bytes!("font/DejaVuSans-subset.ttf");

/// Registers the embedded font as plotters' `sans-serif` (once per process). Every
/// drawing function calls it: with the `ab_glyph` feature plotters knows no fonts
/// but the registered ones.
pub(crate) fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_err() {
            tracing::error!("the embedded plot font did not parse; plots will fail");
        }
    });
}

/// A figure that can be drawn on any plotters backend.
pub(crate) trait Figure {
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> PlotResult
    where
        DB::ErrorType: 'static;
}

/// Draws `fig` into `path`: PNG for a `.png` name, else SVG.
pub(crate) fn save(fig: &impl Figure, path: &Path) -> PlotResult {
    register_font();
    let (w, h) = fig.size();
    let png = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !png {
        let root = SVGBackend::new(path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        fig.draw(&root)?;
        root.present()?;
        return Ok(());
    }
    // Rendered into memory and encoded with the `png` crate (plotters' own PNG
    // encoder would pull in the whole `image` crate).
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        fig.draw(&root)?;
        root.present()?;
    }
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut enc = png::Encoder::new(file, w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header()?;
    writer.write_image_data(&buf)?;
    writer.finish()?;
    Ok(())
}

/// Line colours of the solutions (the truth is black).
pub const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];
const OUTAGE_FILL: RGBColor = RGBColor(255, 228, 196);

/// Every n-th index so that about `max` points remain (plot size, not accuracy).
fn stride(len: usize, max: usize) -> usize {
    len.div_ceil(max).max(1)
}

fn shade_outages<DB: DrawingBackend, CT>(
    chart: &mut ChartContext<'_, DB, CT>,
    outages: &[(f64, f64)],
    t0: f64,
    (y0, y1): (f64, f64),
) -> PlotResult
where
    DB::ErrorType: 'static,
    CT: CoordTranslate<From = (f64, f64)>,
{
    for (i, (a, b)) in outages.iter().enumerate() {
        let s = chart.draw_series(std::iter::once(Rectangle::new(
            [(a - t0, y0), (b - t0, y1)],
            OUTAGE_FILL.filled(),
        )))?;
        if i == 0 {
            s.label("GPS outage").legend(|(x, y)| {
                Rectangle::new([(x, y - 5), (x + 20, y + 5)], OUTAGE_FILL.filled())
            });
        }
    }
    Ok(())
}

struct ErrorFigure<'a> {
    title: &'a str,
    errors: &'a [EpochError],
    outages: &'a [(f64, f64)],
}

impl Figure for ErrorFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1200, 900)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> PlotResult
    where
        DB::ErrorType: 'static,
    {
        let errors = self.errors;
        let root = root.titled(self.title, ("sans-serif", 22))?;
        let panels = root.split_evenly((3, 1));
        let t0 = errors.first().map(|e| e.t).unwrap_or(0.0);
        let t1 = errors.last().map(|e| e.t).unwrap_or(1.0).max(t0 + 1.0);
        let with_sigma = errors.iter().any(|e| e.sigma_pos_ned.max() > 0.0);
        for (axis, (panel, name)) in panels.iter().zip(["north", "east", "down"]).enumerate() {
            let bound = errors
                .iter()
                .map(|e| e.pos_ned[axis].abs().max(3.0 * e.sigma_pos_ned[axis]))
                .filter(|x| x.is_finite())
                .fold(0.1f64, f64::max)
                .min(1e5)
                * 1.05;
            let mut chart = ChartBuilder::on(panel)
                .margin(8)
                .x_label_area_size(35)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..t1 - t0, -bound..bound)?;
            chart
                .configure_mesh()
                .x_desc(format!("time since {t0:.1} s of week [s]"))
                .y_desc(format!("{name} error [m]"))
                .draw()?;
            shade_outages(&mut chart, self.outages, t0, (-bound, bound))?;
            let step = stride(errors.len(), 4000);
            let pts = |f: &dyn Fn(&EpochError) -> f64| -> Vec<(f64, f64)> {
                errors
                    .iter()
                    .step_by(step)
                    .map(|e| (e.t - t0, f(e)))
                    .collect()
            };
            let blue = PALETTE[0];
            chart
                .draw_series(LineSeries::new(
                    pts(&|e| e.pos_ned[axis]),
                    blue.stroke_width(1),
                ))?
                .label("error")
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], blue));
            if with_sigma {
                let red = PALETTE[1];
                chart
                    .draw_series(LineSeries::new(
                        pts(&|e| 3.0 * e.sigma_pos_ned[axis]),
                        red.stroke_width(1),
                    ))?
                    .label("±3σ")
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], red));
                chart.draw_series(LineSeries::new(
                    pts(&|e| -3.0 * e.sigma_pos_ned[axis]),
                    red.stroke_width(1),
                ))?;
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

/// North, east, down position errors against time, one panel each, with the ±3σ
/// envelopes when the errors carry σ and the outage windows shaded.
pub fn position_errors(
    path: &Path,
    title: &str,
    errors: &[EpochError],
    outages: &[(f64, f64)],
) -> PlotResult {
    save(
        &ErrorFigure {
            title,
            errors,
            outages,
        },
        path,
    )
}

/// A track in plan view: (east, north) [m] of a common origin, and whether each
/// point lies in a GPS outage.
#[derive(Debug, Clone, Default)]
pub struct PlanTrack {
    pub name: String,
    pub en: Vec<(f64, f64)>,
    pub in_outage: Vec<bool>,
}

struct TrackFigure<'a> {
    title: &'a str,
    reference: &'a PlanTrack,
    estimates: &'a [PlanTrack],
}

/// Splits a track into maximal runs of points with the same outage flag; runs
/// share their boundary point.
fn flagged_runs(t: &PlanTrack) -> Vec<(bool, Vec<(f64, f64)>)> {
    let mut out: Vec<(bool, Vec<(f64, f64)>)> = Vec::new();
    let step = stride(t.en.len(), 20_000);
    for (i, &p) in t.en.iter().enumerate() {
        let flag = t.in_outage.get(i).copied().unwrap_or(false);
        let keep = i % step == 0 || i + 1 == t.en.len();
        match out.last_mut() {
            Some((f, pts)) if *f == flag => {
                if keep {
                    pts.push(p);
                }
            }
            Some((_, pts)) => {
                pts.push(p);
                out.push((flag, vec![p]));
            }
            None => out.push((flag, vec![p])),
        }
    }
    out
}

impl Figure for TrackFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1000, 1000)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> PlotResult
    where
        DB::ErrorType: 'static,
    {
        let all = self
            .reference
            .en
            .iter()
            .chain(self.estimates.iter().flat_map(|t| t.en.iter()))
            .filter(|(x, y)| x.is_finite() && y.is_finite());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for (x, y) in all {
            x0 = x0.min(*x);
            x1 = x1.max(*x);
            y0 = y0.min(*y);
            y1 = y1.max(*y);
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        // Equal scales on both axes.
        let half = ((x1 - x0).max(y1 - y0) / 2.0).max(1.0) * 1.05;
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let mut chart = ChartBuilder::on(root)
            .caption(self.title, ("sans-serif", 22))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(70)
            .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)?;
        chart
            .configure_mesh()
            .x_desc("east [m]")
            .y_desc("north [m]")
            .draw()?;
        // The truth's outage parts as a wide band under everything.
        let mut first_band = true;
        for (flag, pts) in flagged_runs(self.reference) {
            if flag {
                let s = chart.draw_series(LineSeries::new(pts, OUTAGE_FILL.stroke_width(12)))?;
                if std::mem::take(&mut first_band) {
                    s.label("GPS outage").legend(|(x, y)| {
                        Rectangle::new([(x, y - 5), (x + 20, y + 5)], OUTAGE_FILL.filled())
                    });
                }
            }
        }
        chart
            .draw_series(LineSeries::new(
                self.reference.en.iter().copied(),
                BLACK.stroke_width(2),
            ))?
            .label(self.reference.name.as_str())
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK));
        for (i, t) in self.estimates.iter().enumerate() {
            let c = PALETTE[i % PALETTE.len()];
            let mut labelled = false;
            for (flag, pts) in flagged_runs(t) {
                // Outage parts dashed-looking: thicker, so the drift stands out.
                let width = if flag { 3 } else { 1 };
                let s = chart.draw_series(LineSeries::new(pts, c.stroke_width(width)))?;
                if !std::mem::replace(&mut labelled, true) {
                    s.label(t.name.as_str())
                        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c));
                }
            }
            // Where each outage ends: the point the table's end-of-outage error is
            // measured at.
            let ends = t
                .in_outage
                .windows(2)
                .zip(t.en.iter())
                .filter(|(w, _)| w[0] && !w[1])
                .map(|(_, p)| Cross::new(*p, 6, c.stroke_width(2)));
            chart.draw_series(ends)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    }
}

/// Plan view of estimated tracks against a reference, in metres east/north of an
/// origin, the outage parts drawn wider (and the truth's underlaid with a band).
pub fn track_map(
    path: &Path,
    title: &str,
    reference: &PlanTrack,
    estimates: &[PlanTrack],
) -> PlotResult {
    save(
        &TrackFigure {
            title,
            reference,
            estimates,
        },
        path,
    )
}

/// [`track_map`] without outages, from plain point lists.
pub fn tracks(
    path: &Path,
    title: &str,
    reference: &[(f64, f64)],
    estimates: &[(&str, Vec<(f64, f64)>)],
) -> PlotResult {
    let plain = |name: &str, en: &[(f64, f64)]| PlanTrack {
        name: name.to_string(),
        en: en.to_vec(),
        in_outage: Vec::new(),
    };
    let est: Vec<PlanTrack> = estimates.iter().map(|(n, v)| plain(n, v)).collect();
    track_map(path, title, &plain("reference", reference), &est)
}

/// One named line of a time panel: pieces of (t [s of week], value); the pieces are
/// drawn unconnected (e.g. yaw split where it wraps).
#[derive(Debug, Clone, Default)]
pub struct TimeSeries {
    pub name: String,
    pub pieces: Vec<Vec<(f64, f64)>>,
}

impl TimeSeries {
    /// A series from samples, cut wherever the value jumps by more than `wrap_jump`
    /// (use `f64::INFINITY` for none), thinned to about `max` points.
    pub fn new(name: &str, samples: &[(f64, f64)], wrap_jump: f64, max: usize) -> Self {
        let step = stride(samples.len(), max);
        let mut pieces: Vec<Vec<(f64, f64)>> = Vec::new();
        let mut last: Option<f64> = None;
        for (i, &(t, v)) in samples.iter().enumerate() {
            let jump = last.is_some_and(|l| (v - l).abs() > wrap_jump);
            last = Some(v);
            if jump || pieces.is_empty() {
                pieces.push(Vec::new());
            }
            if (jump || i % step == 0 || i + 1 == samples.len())
                && let Some(p) = pieces.last_mut()
            {
                p.push((t, v));
            }
        }
        Self {
            name: name.to_string(),
            pieces,
        }
    }
}

/// A panel: a y-axis label and its series; series 0 is the truth (black, wider),
/// the others take [`PALETTE`] in order.
#[derive(Debug, Clone, Default)]
pub struct TimePanel {
    pub y_desc: String,
    pub series: Vec<TimeSeries>,
}

struct TimeFigure<'a> {
    title: &'a str,
    panels: &'a [TimePanel],
    outages: &'a [(f64, f64)],
    /// The first series is the truth (drawn black).
    truth_first: bool,
}

impl Figure for TimeFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1200, 300 * self.panels.len().max(1) as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> PlotResult
    where
        DB::ErrorType: 'static,
    {
        let root = root.titled(self.title, ("sans-serif", 22))?;
        let areas = root.split_evenly((self.panels.len().max(1), 1));
        let pts = || {
            self.panels
                .iter()
                .flat_map(|p| p.series.iter())
                .flat_map(|s| s.pieces.iter().flatten())
                .filter(|(t, v)| t.is_finite() && v.is_finite())
        };
        let t0 = pts().map(|p| p.0).fold(f64::INFINITY, f64::min);
        let t0 = if t0.is_finite() { t0 } else { 0.0 };
        let t1 = pts().map(|p| p.0).fold(t0 + 1.0, f64::max);
        for (panel, area) in self.panels.iter().zip(areas.iter()) {
            let vals = || {
                panel
                    .series
                    .iter()
                    .flat_map(|s| s.pieces.iter().flatten())
                    .map(|p| p.1)
                    .filter(|v| v.is_finite())
            };
            let (lo, hi) = (
                vals().fold(f64::INFINITY, f64::min),
                vals().fold(f64::NEG_INFINITY, f64::max),
            );
            let (lo, hi) = if lo <= hi { (lo, hi) } else { (0.0, 1.0) };
            let pad = ((hi - lo) * 0.05).max(1e-9 * hi.abs().max(1.0));
            let (y0, y1) = (lo - pad, hi + pad);
            let mut chart = ChartBuilder::on(area)
                .margin(8)
                .x_label_area_size(35)
                .y_label_area_size(110)
                .build_cartesian_2d(0.0..t1 - t0, y0..y1)?;
            chart
                .configure_mesh()
                .x_desc(format!("time since {t0:.1} s of week [s]"))
                .y_desc(panel.y_desc.as_str())
                .y_label_formatter(&|v| axis_label(*v, y1 - y0))
                .draw()?;
            shade_outages(&mut chart, self.outages, t0, (y0, y1))?;
            for (i, s) in panel.series.iter().enumerate() {
                let (c, w) = match (self.truth_first, i) {
                    (true, 0) => (BLACK, 2),
                    (true, k) => (PALETTE[(k - 1) % PALETTE.len()], 1),
                    (false, k) => (PALETTE[k % PALETTE.len()], 1),
                };
                for (j, piece) in s.pieces.iter().enumerate() {
                    let shifted = piece.iter().map(|&(t, v)| (t - t0, v));
                    let d = chart.draw_series(LineSeries::new(shifted, c.stroke_width(w)))?;
                    if j == 0 {
                        d.label(s.name.as_str())
                            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c));
                    }
                }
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

/// Tick labels with as many decimals as the axis span needs (latitudes in degrees
/// over a few hundred metres need 5 or 6).
pub(crate) fn axis_label(v: f64, span: f64) -> String {
    let decimals = if span > 0.0 {
        (2.0 - span.log10().floor()).clamp(0.0, 9.0) as usize
    } else {
        3
    };
    format!("{v:.decimals$}")
}

/// Panels of quantities against time, several solutions against the truth (the
/// form of the seed's Figs. 53 and 55): in each panel series 0 is the truth when
/// `truth_first`. Outage windows shaded.
pub fn time_panels(
    path: &Path,
    title: &str,
    panels: &[TimePanel],
    outages: &[(f64, f64)],
    truth_first: bool,
) -> PlotResult {
    save(
        &TimeFigure {
            title,
            panels,
            outages,
            truth_first,
        },
        path,
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn err(t: f64) -> EpochError {
        EpochError {
            t,
            pos_ned: Vector3::new(t.sin(), t.cos(), 0.1 * t),
            vel_ned: Vector3::zeros(),
            rpy: Vector3::zeros(),
            att_ned: Vector3::zeros(),
            sigma_pos_ned: Vector3::repeat(0.5 + 0.01 * t),
            sigma_yaw: None,
            pos_nees: None,
        }
    }

    #[test]
    fn png_and_svg_are_written_with_text() {
        let dir = tempfile::tempdir().unwrap();
        let errors: Vec<EpochError> = (0..200).map(|k| err(f64::from(k) * 0.1)).collect();
        let png = dir.path().join("e.png");
        position_errors(&png, "Position error ±3σ", &errors, &[(5.0, 8.0)]).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        // Decode and check it is not blank: axes, curves and text darken pixels.
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut rd = dec.read_info().unwrap();
        let mut buf = vec![0; rd.output_buffer_size()];
        let info = rd.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (1200, 900));
        let dark = buf[..info.buffer_size()]
            .chunks(3)
            .filter(|p| p.iter().all(|&c| c < 80))
            .count();
        assert!(dark > 2000, "{dark} dark pixels");
        let svg = dir.path().join("e.svg");
        position_errors(&svg, "Position error", &errors, &[]).unwrap();
        let s = std::fs::read_to_string(&svg).unwrap();
        assert!(s.contains("north error [m]") && s.contains("±3σ"));
    }

    #[test]
    fn title_text_reaches_the_bitmap() {
        // The same empty-data figure with and without a long title: the glyphs of
        // the embedded font must put ink on the canvas.
        let dir = tempfile::tempdir().unwrap();
        let ink = |title: &str| {
            let p = dir.path().join("t.png");
            time_panels(&p, title, &[TimePanel::default()], &[], true).unwrap();
            let dec = png::Decoder::new(std::io::Cursor::new(std::fs::read(&p).unwrap()));
            let mut rd = dec.read_info().unwrap();
            let mut buf = vec![0; rd.output_buffer_size()];
            let info = rd.next_frame(&mut buf).unwrap();
            buf[..info.buffer_size()]
                .iter()
                .filter(|&&c| c < 128)
                .count()
        };
        assert!(ink("WWWWWWWWWWWWWWWWWWWWWWWWWWWWWWWWWWWWWWWWW") > ink("") + 1000);
    }

    #[test]
    fn series_split_at_wraps_and_thinned() {
        let s: Vec<(f64, f64)> = (0..100)
            .map(|k| (f64::from(k), (f64::from(k) * 10.0).rem_euclid(360.0)))
            .collect();
        let ts = TimeSeries::new("yaw", &s, 180.0, 1000);
        // Wraps after 35, 71: three pieces.
        assert_eq!(ts.pieces.len(), 3);
        assert_eq!(ts.pieces.iter().map(Vec::len).sum::<usize>(), 100);
        let thin = TimeSeries::new("x", &s, f64::INFINITY, 10);
        assert_eq!(thin.pieces.len(), 1);
        assert_eq!(thin.pieces[0].len(), 11);
    }

    #[test]
    fn tick_decimals_follow_the_span() {
        assert_eq!(axis_label(29.651234, 0.004), "29.65123");
        assert_eq!(axis_label(12.3456, 50.0), "12.3");
        assert_eq!(axis_label(1234.0, 5000.0), "1234");
    }
}
