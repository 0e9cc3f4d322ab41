//! Detected curves against a simulated route's true geometry: which curves were
//! found, false curves, radius errors of every method (the seed's Table 6 in form)
//! and the curvature error of each method's profile through the spirals (the
//! seed's claim that the modified kinematic method is best there).

use super::curves::{Curve, Direction, Profiles, Track};
use crate::sim::{Profile, Route, Segment, SimError, Turn};

/// One curve of the route, timed on the simulated run.
#[derive(Debug, Clone)]
pub struct TrueCurve {
    /// Index into `Route::segments`.
    pub segment: usize,
    pub direction: Direction,
    /// Horizontal radius of the arc [m] (level curves: `radius_m`).
    pub radius_m: f64,
    pub start_sow: f64,
    pub arc_start_sow: f64,
    pub arc_end_sow: f64,
    pub end_sow: f64,
    pub superelevation: f64,
}

/// The route's curves on a run whose first epoch is `t0_sow` (the simulator's
/// `SIM_T0_SOW`). Curve segments are driven at constant speed, so the arc ends are
/// the spiral lengths over that speed.
pub fn true_curves(route: &Route, t0_sow: f64) -> Result<(Profile, Vec<TrueCurve>), SimError> {
    let profile = Profile::new(route)?;
    let mut out = Vec::new();
    for span in profile.segment_spans(t0_sow) {
        if let Segment::Curve {
            radius_m,
            direction,
            spiral_in_m,
            spiral_out_m,
            superelevation,
            ..
        } = span.segment
        {
            let v = span.v_start_mps;
            let grade = profile.at(span.t_start - t0_sow).euler.pitch;
            out.push(TrueCurve {
                segment: span.index,
                direction: match direction {
                    Turn::Right => Direction::Right,
                    Turn::Left => Direction::Left,
                },
                radius_m: radius_m * grade.cos(),
                start_sow: span.t_start,
                arc_start_sow: span.t_start + spiral_in_m / v,
                arc_end_sow: span.t_end - spiral_out_m / v,
                end_sow: span.t_end,
                superelevation,
            });
        }
    }
    Ok((profile, out))
}

/// Methods in the order of the comparison columns.
pub const METHODS: [&str; 5] = [
    "kinematic",
    "geometric",
    "geometric_avg",
    "modified_kinematic",
    "compass",
];

/// One true curve and what was detected for it.
#[derive(Debug, Clone)]
pub struct CurveCheck {
    pub truth: TrueCurve,
    /// Index into the detected curves, when found (right direction, overlapping).
    pub detected: Option<usize>,
    /// Relative radius errors (R − R_true)/R_true: recommended, then [`METHODS`].
    pub radius_error: Option<f64>,
    pub method_error: [f64; 5],
    /// RMS curvature error through the spirals (their central 80 %) and on the arc,
    /// as a share of the true arc curvature, per method of [`METHODS`].
    pub spiral_rms: [f64; 5],
    pub arc_rms: [f64; 5],
    /// Boundary errors, detected − true [s]: start, arc start, arc end, end.
    pub timing_error_s: [f64; 4],
}

/// The whole comparison.
#[derive(Debug, Clone)]
pub struct Comparison {
    pub checks: Vec<CurveCheck>,
    /// Detected curves that match no true curve.
    pub false_curves: Vec<usize>,
}

fn overlap(a0: f64, a1: f64, b0: f64, b1: f64) -> f64 {
    (a1.min(b1) - a0.max(b0)).max(0.0)
}

/// Matches detected curves to the route's (largest time overlap, same direction,
/// one to one) and measures the errors.
pub fn compare(
    track: &Track,
    curves: &[Curve],
    profiles: &Profiles,
    profile: &Profile,
    t0_sow: f64,
    truth: &[TrueCurve],
) -> Comparison {
    let mut used = vec![false; curves.len()];
    let mut checks = Vec::new();
    for tc in truth {
        let best = curves
            .iter()
            .enumerate()
            .filter(|(k, c)| !used[*k] && c.direction == tc.direction)
            .map(|(k, c)| (k, overlap(c.start_sow, c.end_sow, tc.start_sow, tc.end_sow)))
            .filter(|(_, o)| *o > 0.0)
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(k, _)| k);
        if let Some(k) = best {
            used[k] = true;
        }
        let rel = |r: f64| (r - tc.radius_m) / tc.radius_m;
        let (radius_error, method_error, timing) = match best {
            Some(k) => {
                let c = &curves[k];
                (
                    Some(rel(c.radius_m)),
                    [
                        rel(c.radius_kinematic_m),
                        rel(c.radius_geometric_m),
                        rel(c.radius_geometric_avg_m),
                        rel(c.radius_modified_kinematic_m),
                        rel(c.radius_compass_m),
                    ],
                    [
                        c.start_sow - tc.start_sow,
                        c.arc_start_sow - tc.arc_start_sow,
                        c.arc_end_sow - tc.arc_end_sow,
                        c.end_sow - tc.end_sow,
                    ],
                )
            }
            None => (None, [f64::NAN; 5], [f64::NAN; 4]),
        };
        let k0 = 1.0 / tc.radius_m;
        let series: [&Vec<f64>; 5] = [
            &profiles.kinematic,
            &profiles.geometric,
            &profiles.geometric_avg,
            &profiles.modified_kinematic,
            &profiles.compass,
        ];
        let rms = |ranges: &[(f64, f64)]| -> [f64; 5] {
            let mut out = [f64::NAN; 5];
            for (m, s) in series.iter().enumerate() {
                let mut sum = 0.0;
                let mut n = 0usize;
                for &(a, b) in ranges {
                    let (ia, ib) = (track.index_at(a), track.index_at(b));
                    for i in ia..=ib {
                        let kt = tc.direction.sign()
                            * profile.at(track.t[i] - t0_sow).curvature_per_m.abs();
                        if s[i].is_finite() {
                            sum += ((s[i] - kt) / k0).powi(2);
                            n += 1;
                        }
                    }
                }
                if n > 0 {
                    out[m] = (sum / n as f64).sqrt();
                }
            }
            out
        };
        let inner = |a: f64, b: f64| (a + 0.1 * (b - a), b - 0.1 * (b - a));
        let spiral_rms = rms(&[
            inner(tc.start_sow, tc.arc_start_sow),
            inner(tc.arc_end_sow, tc.end_sow),
        ]);
        let arc_rms = rms(&[inner(tc.arc_start_sow, tc.arc_end_sow)]);
        checks.push(CurveCheck {
            truth: tc.clone(),
            detected: best,
            radius_error,
            method_error,
            spiral_rms,
            arc_rms,
            timing_error_s: timing,
        });
    }
    let false_curves = (0..curves.len()).filter(|k| !used[*k]).collect();
    Comparison {
        checks,
        false_curves,
    }
}

/// The comparison as a markdown table (radius errors, the seed's Table 6 in form)
/// and a second one of the profile errors through the spirals.
pub fn markdown(cmp: &Comparison, curves: &[Curve]) -> String {
    let pct = |x: f64| {
        if x.is_finite() {
            format!("{:+.2}", 100.0 * x)
        } else {
            "—".into()
        }
    };
    let mut s = String::new();
    s.push_str("| curve | dir | R true (m) | found | R rec (m) ± σ | rec % | kinematic % | geometric % | geometric 10-pt % | modified kin. % | compass % | start/arc/arc/end Δt (s) |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for c in &cmp.checks {
        let (found, rec) = match c.detected {
            Some(k) => (
                format!("#{}", curves[k].id),
                format!(
                    "{:.1} ± {:.1}",
                    curves[k].radius_m, curves[k].radius_sigma_m
                ),
            ),
            None => ("**missed**".into(), "—".into()),
        };
        let t = c.timing_error_s;
        s.push_str(&format!(
            "| seg {} | {} | {:.0} | {} | {} | {} | {} | {} | {} | {} | {} | {:+.2} {:+.2} {:+.2} {:+.2} |\n",
            c.truth.segment,
            c.truth.direction.as_str(),
            c.truth.radius_m,
            found,
            rec,
            c.radius_error.map_or("—".into(), pct),
            pct(c.method_error[0]),
            pct(c.method_error[1]),
            pct(c.method_error[2]),
            pct(c.method_error[3]),
            pct(c.method_error[4]),
            t[0],
            t[1],
            t[2],
            t[3],
        ));
    }
    s.push_str(&format!("\nfalse curves: {}\n\n", cmp.false_curves.len()));
    s.push_str("Curvature profile error, RMS as % of the arc curvature 1/R (spirals | arc):\n\n");
    s.push_str("| curve | kinematic | geometric | geometric 10-pt | modified kin. | compass |\n");
    s.push_str("|---|---|---|---|---|---|\n");
    let f = |x: f64| {
        if x.is_finite() {
            format!("{:.1}", 100.0 * x)
        } else {
            "—".into()
        }
    };
    for c in &cmp.checks {
        s.push_str(&format!(
            "| seg {} R {:.0} |",
            c.truth.segment, c.truth.radius_m
        ));
        for m in 0..5 {
            s.push_str(&format!(
                " {} \\| {} |",
                f(c.spiral_rms[m]),
                f(c.arc_rms[m])
            ));
        }
        s.push('\n');
    }
    s
}
