//! One row per solution of the comparison table (the form of the seed's Tables 9
//! and 10): whole-run error figures, the figures inside the GPS outages and the
//! error at the end of each outage.

use super::{EpochError, Summary, error_at, summarize};

/// The error when an outage ends (the last solution epoch at or before its end,
/// within 1 s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutageEnd {
    pub start: f64,
    pub end: f64,
    /// Time of the epoch used.
    pub t: f64,
    pub horizontal: f64,
    /// Down error [m] (signed).
    pub down: f64,
    /// Heading (yaw) error [rad] (signed, wrapped).
    pub yaw: f64,
    /// The solution's own 1σ of that heading [rad], when it has one.
    pub yaw_sigma: Option<f64>,
    /// Heading error [rad] and its 1σ when the outage began (the last epoch at or
    /// before `start`): what the aided stretch before the outage left, which no
    /// relative measurement inside it can correct.
    pub start_yaw: Option<(f64, Option<f64>)>,
}

/// A solution's line of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct SolutionRow {
    pub label: String,
    /// Over every epoch the solution and the truth share.
    pub whole: Summary,
    /// Over the epochs inside any outage window (`None` when no epoch is).
    pub in_outage: Option<Summary>,
    /// One per outage window, in the order given; `None` where the solution has no
    /// epoch near the window's end.
    pub outage_ends: Vec<Option<OutageEnd>>,
}

impl SolutionRow {
    fn end_horizontals(&self) -> Vec<f64> {
        self.outage_ends
            .iter()
            .flatten()
            .map(|o| o.horizontal)
            .collect()
    }

    /// Median over the outages of the end-of-outage horizontal error.
    pub fn end_horizontal_median(&self) -> Option<f64> {
        median(self.end_horizontals())
    }

    pub fn end_horizontal_max(&self) -> Option<f64> {
        self.end_horizontals().into_iter().reduce(f64::max)
    }

    /// Largest |heading error| at an outage end [rad].
    pub fn end_yaw_max(&self) -> Option<f64> {
        self.outage_ends
            .iter()
            .flatten()
            .map(|o| o.yaw.abs())
            .reduce(f64::max)
    }
}

/// The table row of one solution's errors (sorted by time) for the given outage
/// windows `(start, end)` [s].
pub fn solution_row(label: &str, errors: &[EpochError], outages: &[(f64, f64)]) -> SolutionRow {
    let inside = |t: f64| outages.iter().any(|&(a, b)| t >= a && t <= b);
    let in_outage = summarize(errors.iter().filter(|e| inside(e.t)));
    SolutionRow {
        label: label.to_string(),
        whole: summarize(errors),
        in_outage: (in_outage.epochs > 0).then_some(in_outage),
        outage_ends: outages
            .iter()
            .map(|&(start, end)| {
                error_at(errors, end).map(|e| OutageEnd {
                    start,
                    end,
                    t: e.t,
                    horizontal: e.horizontal(),
                    down: e.pos_ned.z,
                    yaw: e.rpy.z,
                    yaw_sigma: e.sigma_yaw,
                    start_yaw: error_at(errors, start).map(|s| (s.rpy.z, s.sigma_yaw)),
                })
            })
            .collect(),
    }
}

/// Median (mean of the two middle values for an even count); `None` when empty.
pub fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::input::TrackEpoch;
    use super::super::{Reference, track_errors};
    use super::*;
    use crate::attitude::Euler;
    use crate::earth::Geodetic;
    use crate::ins::NavState;
    use nalgebra::Vector3;

    const T0: f64 = 1000.0;

    /// A straight drive north at 10 m/s, heading 0, 10 Hz for 100 s.
    fn truth() -> Vec<NavState> {
        let o = Geodetic::from_degrees(29.65, -82.33, 20.0);
        (0..=1000u32)
            .map(|k| {
                let t = T0 + f64::from(k) / 10.0;
                NavState {
                    t,
                    pos: o.offset_ned(&Vector3::new(10.0 * (t - T0), 0.0, 0.0)),
                    v_n: Vector3::new(10.0, 0.0, 0.0),
                    q_nb: Euler::new(0.0, 0.0, 0.0).to_quaternion(),
                }
            })
            .collect()
    }

    /// The truth displaced by `d_ned(t)` with attitude offsets `rpy(t)`, σ given.
    fn solution(
        truth: &[NavState],
        d_ned: impl Fn(f64) -> Vector3<f64>,
        rpy: Vector3<f64>,
        sigma: Option<Vector3<f64>>,
    ) -> Vec<TrackEpoch> {
        truth
            .iter()
            .map(|s| TrackEpoch {
                nav: NavState {
                    pos: s.pos.offset_ned(&d_ned(s.t)),
                    q_nb: Euler::new(rpy.x, rpy.y, rpy.z).to_quaternion(),
                    ..*s
                },
                sigma_pos_ned: sigma,
                sigma_rpy: None,
            })
            .collect()
    }

    #[test]
    fn constant_offsets_give_exact_figures() {
        let t = truth();
        let r = Reference::new(t.clone()).unwrap();
        // 3 m north, 4 m east (5 m horizontal), 2 m down; roll 0.1°, pitch −0.2°, yaw 0.5°.
        let rpy = Vector3::new(0.1f64, -0.2, 0.5).map(f64::to_radians);
        // σ = (3, 4, 2) m: each axis is exactly 1σ off, so NEES = 3 and all inside 3σ.
        let sol = solution(
            &t,
            |_| Vector3::new(3.0, 4.0, 2.0),
            rpy,
            Some(Vector3::new(3.0, 4.0, 2.0)),
        );
        let e = track_errors(&sol, &r);
        assert_eq!(e.len(), 1001);
        let row = solution_row("offset", &e, &[]);
        let w = row.whole;
        // offset_ned and ned_from are inverse to ~µm over 1 km.
        assert!((w.horizontal_rms - 5.0).abs() < 1e-4, "{w:?}");
        assert!((w.horizontal_max - 5.0).abs() < 1e-4);
        assert!((w.vertical_rms - 2.0).abs() < 1e-4);
        assert!((w.vertical_max - 2.0).abs() < 1e-4);
        assert!((w.roll_rms.to_degrees() - 0.1).abs() < 1e-9);
        assert!((w.pitch_rms.to_degrees() - 0.2).abs() < 1e-9);
        assert!((w.yaw_rms.to_degrees() - 0.5).abs() < 1e-9);
        assert_eq!(w.nees_epochs, 1001);
        assert!((w.mean_pos_nees - 3.0).abs() < 1e-4);
        assert!((w.within_3sigma - 1.0).abs() < 1e-12);
        assert!(row.in_outage.is_none() && row.outage_ends.is_empty());
        assert!(row.end_horizontal_median().is_none());
    }

    #[test]
    fn nees_scales_with_the_variance() {
        let t = truth();
        let r = Reference::new(t.clone()).unwrap();
        // Error (1, 1, 1) m against σ = 0.5 m: eᵀP⁻¹e = 3 · 4 = 12; 1 m < 1.5 m inside 3σ.
        let sol = solution(
            &t,
            |_| Vector3::repeat(1.0),
            Vector3::zeros(),
            Some(Vector3::repeat(0.5)),
        );
        let w = summarize(&track_errors(&sol, &r));
        assert!((w.mean_pos_nees - 12.0).abs() < 1e-4, "{}", w.mean_pos_nees);
        assert_eq!(w.within_3sigma, 1.0);
        // σ = 0.25 m: 1 m > 0.75 m, outside 3σ at every epoch; NEES 48.
        let sol = solution(
            &t,
            |_| Vector3::repeat(1.0),
            Vector3::zeros(),
            Some(Vector3::repeat(0.25)),
        );
        let w = summarize(&track_errors(&sol, &r));
        assert!((w.mean_pos_nees - 48.0).abs() < 1e-3);
        assert_eq!(w.within_3sigma, 0.0);
        // No σ: no NEES.
        let sol = solution(&t, |_| Vector3::repeat(1.0), Vector3::zeros(), None);
        let w = summarize(&track_errors(&sol, &r));
        assert_eq!((w.nees_epochs, w.mean_pos_nees), (0, 0.0));
    }

    #[test]
    fn ramps_inside_outages() {
        let t = truth();
        let r = Reference::new(t.clone()).unwrap();
        // East error grows at 0.2 m/s inside [1020, 1040] and 0.5 m/s inside
        // [1060, 1070], zero outside: end errors 4 m and 5 m.
        let outages = [(1020.0, 1040.0), (1060.0, 1070.0), (1200.0, 1210.0)];
        let ramp = |t: f64| {
            let e = if (1020.0..=1040.0).contains(&t) {
                0.2 * (t - 1020.0)
            } else if (1060.0..=1070.0).contains(&t) {
                0.5 * (t - 1060.0)
            } else {
                0.0
            };
            Vector3::new(0.0, e, 0.0)
        };
        let e = track_errors(&solution(&t, ramp, Vector3::zeros(), None), &r);
        let row = solution_row("ramp", &e, &outages);
        let ends = &row.outage_ends;
        assert_eq!(ends.len(), 3);
        let a = ends[0].unwrap();
        let b = ends[1].unwrap();
        assert!((a.horizontal - 4.0).abs() < 1e-4, "{a:?}");
        assert!((b.horizontal - 5.0).abs() < 1e-4, "{b:?}");
        assert!((a.t - 1040.0).abs() < 1e-6);
        // The third window lies past the data: no end epoch within 1 s.
        assert!(ends[2].is_none());
        assert!((row.end_horizontal_median().unwrap() - 4.5).abs() < 1e-4);
        assert!((row.end_horizontal_max().unwrap() - 5.0).abs() < 1e-4);
        assert!(row.end_yaw_max().unwrap() < 1e-12);
        // RMS of a ramp 0..E sampled at n+1 points: E·sqrt((2n+1)/(6n)); the two
        // windows hold 201 and 101 epochs.
        let sq = |e_end: f64, n: f64| e_end * e_end * (n + 1.0) * (2.0 * n + 1.0) / (6.0 * n);
        let expect = ((sq(4.0, 200.0) + sq(5.0, 100.0)) / 302.0).sqrt();
        let io = row.in_outage.unwrap();
        assert_eq!(io.epochs, 302);
        assert!(
            (io.horizontal_rms - expect).abs() < 1e-4,
            "{} vs {expect}",
            io.horizontal_rms
        );
        assert!((io.horizontal_max - 5.0).abs() < 1e-4);
        // Whole run: the same squares over all 1001 epochs.
        let whole = ((sq(4.0, 200.0) + sq(5.0, 100.0)) / 1001.0).sqrt();
        assert!((row.whole.horizontal_rms - whole).abs() < 1e-4);
    }

    #[test]
    fn end_of_outage_heading_error_is_signed() {
        let t = truth();
        let r = Reference::new(t.clone()).unwrap();
        let sol = solution(
            &t,
            |_| Vector3::zeros(),
            Vector3::new(0.0, 0.0, -0.02),
            None,
        );
        let row = solution_row("yaw", &track_errors(&sol, &r), &[(1010.0, 1050.0)]);
        let end = row.outage_ends[0].unwrap();
        assert!((end.yaw + 0.02).abs() < 1e-12);
        assert!((row.end_yaw_max().unwrap() - 0.02).abs() < 1e-12);
    }

    #[test]
    fn median_even_and_odd() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(vec![]), None);
    }
}
