//! Plots of the curve analysis a road engineer would show: radius along the run
//! (the seed's Figs. 38/40), lateral acceleration with the tangent band and the
//! segmentation shaded (Fig. 39), the plan view with the curves coloured, and the
//! radius profile of each curve through its spirals by every method (Fig. 43).
//! PNG through the project's plot helpers (embedded font).

use super::curves::{Curve, Direction, Profiles, Segmentation, Track};
use crate::eval::plot::{Figure, PALETTE, PlotResult, save};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// Radius axes stop here (the seed's Fig. 38 cut-off), so tangents do not squash
/// the curves.
const RADIUS_CAP_M: f64 = 2000.0;
const SPIRAL_FILL: RGBColor = RGBColor(255, 236, 179);
const ARC_FILL: RGBColor = RGBColor(255, 204, 128);

/// Every figure into `dir`; returns the file names.
pub fn plot_all(dir: &Path, track: &Track, seg: &Segmentation, pr: &Profiles) -> PlotResult2 {
    let mut names = Vec::new();
    let mut put = |name: String, fig: &dyn DynFigure| -> Result<(), String> {
        fig.save_to(&dir.join(&name)).map_err(|e| e.to_string())?;
        names.push(name);
        Ok(())
    };
    put(
        "radius.png".into(),
        &RadiusFigure {
            track,
            curves: &seg.curves,
            pr,
        },
    )?;
    put("lateral-accel.png".into(), &AccelFigure { track, seg })?;
    put(
        "track.png".into(),
        &TrackFigure {
            track,
            curves: &seg.curves,
        },
    )?;
    for c in &seg.curves {
        put(
            format!("curve-{:02}.png", c.id),
            &CurveFigure { track, c, pr },
        )?;
    }
    Ok(names)
}

pub type PlotResult2 = Result<Vec<String>, String>;

/// Object-safe wrapper of [`Figure`] + [`save`].
trait DynFigure {
    fn save_to(&self, path: &Path) -> PlotResult;
}

impl<T: Figure> DynFigure for T {
    fn save_to(&self, path: &Path) -> PlotResult {
        save(self, path)
    }
}

fn shade<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    curves: &[Curve],
    y0: f64,
    y1: f64,
) -> PlotResult
where
    DB::ErrorType: 'static,
{
    for c in curves {
        chart.draw_series([
            Rectangle::new([(c.start_m, y0), (c.arc_start_m, y1)], SPIRAL_FILL.filled()),
            Rectangle::new([(c.arc_end_m, y0), (c.end_m, y1)], SPIRAL_FILL.filled()),
            Rectangle::new([(c.arc_start_m, y0), (c.arc_end_m, y1)], ARC_FILL.filled()),
        ])?;
    }
    Ok(())
}

/// (distance, radius) points, radius capped; NaN curvature breaks the line.
fn radius_runs(track: &Track, k: &[f64], a: usize, b: usize, cap: f64) -> Vec<Vec<(f64, f64)>> {
    let mut runs = vec![Vec::new()];
    for (ki, si) in k[a..b].iter().zip(&track.distance_m[a..b]) {
        if ki.is_finite() {
            let r = (1.0 / ki.abs()).min(cap);
            if let Some(run) = runs.last_mut() {
                run.push((*si, r));
            }
        } else if runs.last().is_some_and(|r| !r.is_empty()) {
            runs.push(Vec::new());
        }
    }
    runs
}

/// Every `step`-th index (plots need not carry 200 Hz).
fn decimated(a: usize, b: usize, max: usize) -> usize {
    ((b.saturating_sub(a)) / max.max(1)).max(1)
}

struct RadiusFigure<'a> {
    track: &'a Track,
    curves: &'a [Curve],
    pr: &'a Profiles,
}

impl Figure for RadiusFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 600)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> PlotResult
    where
        DB::ErrorType: 'static,
    {
        let n = self.track.len();
        let x1 = self
            .track
            .distance_m
            .last()
            .copied()
            .unwrap_or(1.0)
            .max(1.0);
        let mut chart = ChartBuilder::on(root)
            .caption(
                "Radius along the run (modified kinematic v/(dψ/dt), capped at 2000 m)",
                ("sans-serif", 22),
            )
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..x1, 0.0..RADIUS_CAP_M * 1.02)?;
        chart
            .configure_mesh()
            .x_desc("distance along the run [m]")
            .y_desc("radius [m]")
            .draw()?;
        shade(&mut chart, self.curves, 0.0, RADIUS_CAP_M * 1.02)?;
        let step = decimated(0, n, 8000);
        let k: Vec<f64> = self.pr.modified_kinematic.clone();
        let idx: Vec<usize> = (0..n).step_by(step).collect();
        let mut pts = Vec::new();
        for &i in &idx {
            if k[i].is_finite() {
                pts.push((
                    self.track.distance_m[i],
                    (1.0 / k[i].abs()).min(RADIUS_CAP_M),
                ));
            }
        }
        chart
            .draw_series(LineSeries::new(pts, PALETTE[0].stroke_width(1)))?
            .label("modified kinematic")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], PALETTE[0]));
        for c in self.curves {
            chart.draw_series([PathElement::new(
                [(c.arc_start_m, c.radius_m), (c.arc_end_m, c.radius_m)],
                BLACK.stroke_width(3),
            )])?;
            chart.draw_series([Text::new(
                format!("#{} {} R {:.0} m", c.id, c.direction.as_str(), c.radius_m),
                (c.start_m, (c.radius_m + 150.0).min(RADIUS_CAP_M * 0.95)),
                ("sans-serif", 14),
            )])?;
        }
        chart
            .draw_series([PathElement::new([(0.0, -10.0), (0.0, -10.0)], BLACK)])?
            .label("recommended radius on the arc")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(3)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    }
}

struct AccelFigure<'a> {
    track: &'a Track,
    seg: &'a Segmentation,
}

impl Figure for AccelFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 600)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> PlotResult
    where
        DB::ErrorType: 'static,
    {
        let b = &self.seg.band;
        let n = self.track.len();
        let x1 = self
            .track
            .distance_m
            .last()
            .copied()
            .unwrap_or(1.0)
            .max(1.0);
        let amax =
            b.accel_smooth.iter().fold(
                0.5_f64,
                |m, a| if a.is_finite() { m.max(a.abs()) } else { m },
            ) * 1.1;
        let mut chart = ChartBuilder::on(root)
            .caption(
                "Lateral acceleration (level frame, right +), tangent band mean ± 3σ; spirals light, arcs dark",
                ("sans-serif", 20),
            )
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..x1, -amax..amax)?;
        chart
            .configure_mesh()
            .x_desc("distance along the run [m]")
            .y_desc("lateral acceleration [m/s²]")
            .draw()?;
        shade(&mut chart, &self.seg.curves, -amax, amax)?;
        let step = decimated(0, n, 8000);
        let pts: Vec<(f64, f64)> = (0..n)
            .step_by(step)
            .map(|i| (self.track.distance_m[i], b.accel_smooth[i]))
            .collect();
        chart
            .draw_series(LineSeries::new(pts, PALETTE[0].stroke_width(1)))?
            .label("lateral acceleration (1 s mean)")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], PALETTE[0]));
        for (k, label) in [(3.0, "tangent mean ± 3σ"), (-3.0, "")] {
            let y = b.accel_mu + k * b.accel_sigma;
            let s = chart.draw_series([PathElement::new([(0.0, y), (x1, y)], PALETTE[1])])?;
            if !label.is_empty() {
                s.label(format!(
                    "{label} = {:+.3} ± {:.3} m/s²",
                    b.accel_mu,
                    3.0 * b.accel_sigma
                ))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], PALETTE[1]));
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    }
}

struct TrackFigure<'a> {
    track: &'a Track,
    curves: &'a [Curve],
}

impl Figure for TrackFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1000, 1000)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> PlotResult
    where
        DB::ErrorType: 'static,
    {
        let t = self.track;
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for i in 0..t.len() {
            x0 = x0.min(t.east_m[i]);
            x1 = x1.max(t.east_m[i]);
            y0 = y0.min(t.north_m[i]);
            y1 = y1.max(t.north_m[i]);
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        let half = ((x1 - x0).max(y1 - y0) / 2.0).max(1.0) * 1.05;
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let mut chart = ChartBuilder::on(root)
            .caption(
                "Plan view: tangents grey, right curves red, left blue (spirals thin)",
                ("sans-serif", 20),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(70)
            .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)?;
        chart
            .configure_mesh()
            .x_desc("east [m]")
            .y_desc("north [m]")
            .draw()?;
        let step = decimated(0, t.len(), 20000);
        let pts = |a: usize, b: usize| -> Vec<(f64, f64)> {
            (a..b.min(t.len()))
                .step_by(step)
                .chain(std::iter::once(b.min(t.len()).saturating_sub(1)))
                .map(|i| (t.east_m[i], t.north_m[i]))
                .collect()
        };
        chart.draw_series(LineSeries::new(
            pts(0, t.len()),
            RGBColor(150, 150, 150).stroke_width(2),
        ))?;
        for c in self.curves {
            let colour = match c.direction {
                Direction::Right => PALETTE[1],
                Direction::Left => PALETTE[0],
            };
            let (a, b) = (t.index_at(c.start_sow), t.index_at(c.end_sow));
            let (aa, ab) = (t.index_at(c.arc_start_sow), t.index_at(c.arc_end_sow));
            chart.draw_series(LineSeries::new(pts(a, b + 1), colour.stroke_width(3)))?;
            chart.draw_series(LineSeries::new(pts(aa, ab + 1), colour.stroke_width(7)))?;
            let m = (aa + ab) / 2;
            chart.draw_series([Text::new(
                format!("#{} R {:.0}", c.id, c.radius_m),
                (t.east_m[m], t.north_m[m]),
                ("sans-serif", 16),
            )])?;
        }
        Ok(())
    }
}

struct CurveFigure<'a> {
    track: &'a Track,
    c: &'a Curve,
    pr: &'a Profiles,
}

impl Figure for CurveFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1100, 600)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> PlotResult
    where
        DB::ErrorType: 'static,
    {
        let (t, c) = (self.track, self.c);
        let margin = 0.3 * (c.end_m - c.start_m);
        let (s0, s1) = (c.start_m - margin, c.end_m + margin);
        let cap = 3.0 * c.radius_m;
        let a = t.index_at(t.time_at_distance(s0));
        let b = t.index_at(t.time_at_distance(s1)) + 1;
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!(
                    "Curve #{} ({}): radius through the spirals by every method (capped at 3R)",
                    c.id,
                    c.direction.as_str()
                ),
                ("sans-serif", 20),
            )
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(s0..s1, 0.0..cap * 1.02)?;
        chart
            .configure_mesh()
            .x_desc("distance along the run [m]")
            .y_desc("radius [m]")
            .draw()?;
        shade(&mut chart, std::slice::from_ref(c), 0.0, cap * 1.02)?;
        let series: [(&str, &Vec<f64>, RGBColor); 5] = [
            (
                "geometric (raw)",
                &self.pr.geometric,
                RGBColor(200, 200, 200),
            ),
            (
                "geometric (10-point mean)",
                &self.pr.geometric_avg,
                PALETTE[2],
            ),
            ("kinematic v²/a", &self.pr.kinematic, PALETTE[1]),
            ("compass Δs/Δψ", &self.pr.compass, PALETTE[4]),
            (
                "modified kinematic v/(dψ/dt)",
                &self.pr.modified_kinematic,
                PALETTE[0],
            ),
        ];
        for (m, (name, k, colour)) in series.into_iter().enumerate() {
            // The noisy geometric lines thin, underneath.
            let width = if m < 2 { 1 } else { 2 };
            let mut first = true;
            for run in radius_runs(t, k, a, b.min(t.len()), cap) {
                if run.is_empty() {
                    continue;
                }
                let s = chart.draw_series(LineSeries::new(run, colour.stroke_width(width)))?;
                if std::mem::take(&mut first) {
                    s.label(name)
                        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour));
                }
            }
        }
        chart
            .draw_series([PathElement::new(
                [(c.arc_start_m, c.radius_m), (c.arc_end_m, c.radius_m)],
                BLACK.stroke_width(2),
            )])?
            .label(format!(
                "recommended {:.1} ± {:.1} m",
                c.radius_m, c.radius_sigma_m
            ))
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    }
}
