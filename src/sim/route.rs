//! Route description: a start pose and a list of road segments, loadable from TOML.
//!
//! A route is driven by a single vehicle whose body x axis always points along the
//! velocity (no side slip, no vertical slip — the non-holonomic constraints hold
//! exactly). Geometry is described as a function of the along-track (3-D path)
//! distance `s`:
//!
//! * heading ψ(s): yaw, clockwise from north (NED convention); a **right** turn has
//!   dψ/ds > 0, a **left** turn dψ/ds < 0;
//! * curvature κ(s) = dψ/ds [1/m], linear in `s` inside spirals (clothoids), so the
//!   yaw rate is continuous;
//! * grade angle γ(s) = atan(grade) where grade is rise/run; pitch = γ (nose up when
//!   climbing);
//! * bank φ(s) = atan(superelevation) on the circular arc of a curve, banked *into*
//!   the turn (right turn → right side low → positive roll), ramped with a cubic
//!   smoothstep over the spirals so roll and roll rate are continuous.
//!
//! Speed is changed only by [`Segment::Speed`] (on a straight at the current grade);
//! every geometric segment is driven at constant speed.
//!
//! # TOML form
//! ```toml
//! name = "example"
//! start_lat_deg = 29.65
//! start_lon_deg = -82.32
//! start_h_m = 30.0
//! start_heading_deg = 35.0   # clockwise from north
//!
//! [[segments]]
//! kind = "stop"
//! duration_s = 60.0
//!
//! [[segments]]
//! kind = "speed"
//! to_mps = 26.8
//! accel_mps2 = 1.0           # mean acceleration; the peak is twice this
//!
//! [[segments]]
//! kind = "curve"
//! radius_m = 110.0
//! direction = "right"
//! arc_length_m = 80.0
//! spiral_in_m = 50.0
//! spiral_out_m = 50.0
//! superelevation = 0.06
//! ```

use super::error::{SegmentProblem, SimError};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Turn direction of a [`Segment::Curve`], as seen by the driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Turn {
    /// Clockwise seen from above: heading (yaw) increases, positive yaw rate.
    Right,
    /// Counter-clockwise seen from above: heading decreases, negative yaw rate.
    Left,
}

impl Turn {
    /// +1 for right (yaw increases), −1 for left.
    pub fn sign(self) -> f64 {
        match self {
            Turn::Right => 1.0,
            Turn::Left => -1.0,
        }
    }
}

/// One piece of road. All lengths are along-track (path) distances in metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Segment {
    /// Standing still for `duration_s` seconds. Only valid at zero speed.
    Stop { duration_s: f64 },
    /// Change speed to `to_mps` on a straight at the current grade. The acceleration
    /// is a sin² pulse a(τ) = 2·ā·sin²(πτ/T) with mean ā = `accel_mps2` (peak 2ā)
    /// over T = |Δv|/ā, so acceleration and jerk are continuous. `to_mps` equal to
    /// the current speed is a zero-length no-op.
    Speed { to_mps: f64, accel_mps2: f64 },
    /// Constant heading, constant grade, zero bank, constant speed.
    Straight { length_m: f64 },
    /// Horizontal curve: entry clothoid of `spiral_in_m` (curvature 0 → 1/R), circular
    /// arc of `arc_length_m` at radius `radius_m`, exit clothoid of `spiral_out_m`
    /// (1/R → 0). Bank ramps 0 → atan(`superelevation`) over the entry spiral and back
    /// over the exit spiral (smoothstep); it is banked into the turn. A zero-length
    /// spiral is allowed (curvature then steps) only without superelevation.
    Curve {
        radius_m: f64,
        direction: Turn,
        arc_length_m: f64,
        spiral_in_m: f64,
        spiral_out_m: f64,
        superelevation: f64,
    },
    /// Vertical curve on a straight: the grade angle goes from the current one to
    /// atan(`to_grade`) over `length_m` with a cubic smoothstep in angle, so pitch and
    /// pitch rate are continuous.
    Grade { length_m: f64, to_grade: f64 },
}

impl Segment {
    /// The TOML `kind` tag of this segment.
    pub fn kind(&self) -> &'static str {
        match self {
            Segment::Stop { .. } => "stop",
            Segment::Speed { .. } => "speed",
            Segment::Straight { .. } => "straight",
            Segment::Curve { .. } => "curve",
            Segment::Grade { .. } => "grade",
        }
    }
}

/// A complete test drive: start pose plus segments driven in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Route {
    pub name: String,
    /// Geodetic latitude of the IMU at the start [deg] (with an installation: of the
    /// vehicle reference point, the rear-axle centre on the road).
    pub start_lat_deg: f64,
    /// Longitude of the IMU (reference point) at the start [deg].
    pub start_lon_deg: f64,
    /// Ellipsoidal height of the IMU (reference point: the road) at the start [m].
    pub start_h_m: f64,
    /// Initial heading (yaw), clockwise from north [deg].
    pub start_heading_deg: f64,
    /// Initial speed [m/s] (default 0: the usual start at standstill). Lets tests
    /// begin directly on, e.g., a circle at constant speed.
    #[serde(default)]
    pub start_speed_mps: f64,
    pub segments: Vec<Segment>,
}

/// Largest accepted |grade| (rise/run).
pub const MAX_GRADE: f64 = 0.3;
/// Largest accepted superelevation (rise/run across the lane).
pub const MAX_SUPERELEVATION: f64 = 0.2;

/// Names of the routes shipped in `config/routes/` (embedded in the library).
pub const SHIPPED_ROUTES: [&str; 3] = ["highway-a", "highway-b", "highway-c"];

impl Route {
    /// Parses a route from TOML text and validates it.
    pub fn from_toml_str(text: &str) -> Result<Route, SimError> {
        let route: Route = toml::from_str(text)?;
        route.validate()?;
        Ok(route)
    }

    /// Reads, parses and validates a route file.
    pub fn load(path: impl AsRef<Path>) -> Result<Route, SimError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text)
    }

    /// One of the [`SHIPPED_ROUTES`] by name (the TOML is compiled into the library,
    /// so acceptance tests need no file paths). `None` for an unknown name.
    pub fn shipped(name: &str) -> Option<Result<Route, SimError>> {
        let text = match name {
            "highway-a" => include_str!("../../config/routes/highway-a.toml"),
            "highway-b" => include_str!("../../config/routes/highway-b.toml"),
            "highway-c" => include_str!("../../config/routes/highway-c.toml"),
            _ => return None,
        };
        Some(Self::from_toml_str(text))
    }

    /// Checks every field and the speed bookkeeping between segments: lengths,
    /// durations, radii and accelerations > 0, spirals and speeds ≥ 0, grades and
    /// superelevation within range, `stop` only at zero speed, geometric segments only
    /// at speed > 0, superelevation only with both spirals.
    pub fn validate(&self) -> Result<(), SimError> {
        let route_err = |reason: String| SimError::Route {
            route: self.name.clone(),
            reason,
        };
        if !(self.start_lat_deg.is_finite() && self.start_lat_deg.abs() < 89.0) {
            return Err(route_err(format!(
                "start_lat_deg must be within (−89°, 89°), got {}",
                self.start_lat_deg
            )));
        }
        for (field, value) in [
            ("start_lon_deg", self.start_lon_deg),
            ("start_h_m", self.start_h_m),
            ("start_heading_deg", self.start_heading_deg),
        ] {
            if !value.is_finite() {
                return Err(route_err(format!("{field} must be finite, got {value}")));
            }
        }
        if !(self.start_speed_mps.is_finite() && self.start_speed_mps >= 0.0) {
            return Err(route_err(format!(
                "start_speed_mps must be finite and ≥ 0, got {}",
                self.start_speed_mps
            )));
        }
        if self.segments.is_empty() {
            return Err(route_err("a route needs at least one segment".into()));
        }
        let mut speed = self.start_speed_mps;
        for (index, seg) in self.segments.iter().enumerate() {
            check_segment(seg, speed).map_err(|problem| SimError::Segment {
                route: self.name.clone(),
                index,
                kind: seg.kind(),
                problem,
            })?;
            if let Segment::Speed { to_mps, .. } = seg {
                speed = *to_mps;
            }
        }
        Ok(())
    }
}

fn positive(field: &'static str, value: f64) -> Result<(), SegmentProblem> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(SegmentProblem::NotPositive { field, value })
    }
}

fn non_negative(field: &'static str, value: f64) -> Result<(), SegmentProblem> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(SegmentProblem::Negative { field, value })
    }
}

fn in_range(field: &'static str, value: f64, min: f64, max: f64) -> Result<(), SegmentProblem> {
    if value.is_finite() && (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(SegmentProblem::OutOfRange {
            field,
            value,
            min,
            max,
        })
    }
}

/// Validates one segment entered at `speed` [m/s].
fn check_segment(seg: &Segment, speed: f64) -> Result<(), SegmentProblem> {
    let moving = || {
        if speed > 0.0 {
            Ok(())
        } else {
            Err(SegmentProblem::NotMoving)
        }
    };
    match *seg {
        Segment::Stop { duration_s } => {
            positive("duration_s", duration_s)?;
            if speed != 0.0 {
                return Err(SegmentProblem::StopWhileMoving { speed_mps: speed });
            }
        }
        Segment::Speed { to_mps, accel_mps2 } => {
            non_negative("to_mps", to_mps)?;
            positive("accel_mps2", accel_mps2)?;
        }
        Segment::Straight { length_m } => {
            positive("length_m", length_m)?;
            moving()?;
        }
        Segment::Curve {
            radius_m,
            arc_length_m,
            spiral_in_m,
            spiral_out_m,
            superelevation,
            ..
        } => {
            positive("radius_m", radius_m)?;
            positive("arc_length_m", arc_length_m)?;
            non_negative("spiral_in_m", spiral_in_m)?;
            non_negative("spiral_out_m", spiral_out_m)?;
            in_range("superelevation", superelevation, 0.0, MAX_SUPERELEVATION)?;
            if superelevation > 0.0 && (spiral_in_m == 0.0 || spiral_out_m == 0.0) {
                return Err(SegmentProblem::BankWithoutSpiral { superelevation });
            }
            moving()?;
        }
        Segment::Grade { length_m, to_grade } => {
            positive("length_m", length_m)?;
            in_range("to_grade", to_grade, -MAX_GRADE, MAX_GRADE)?;
            moving()?;
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    const HEADER: &str = r#"
name = "t"
start_lat_deg = 29.65
start_lon_deg = -82.32
start_h_m = 30.0
start_heading_deg = 10.0
"#;

    fn with_segments(body: &str) -> String {
        format!("{HEADER}\n{body}")
    }

    fn segment_problem(text: &str) -> (usize, SegmentProblem) {
        match Route::from_toml_str(text) {
            Err(SimError::Segment { index, problem, .. }) => (index, problem),
            other => panic!("expected a segment error, got {other:?}"),
        }
    }

    #[test]
    fn parses_every_segment_kind() {
        let text = with_segments(
            r#"
[[segments]]
kind = "stop"
duration_s = 5.0
[[segments]]
kind = "speed"
to_mps = 20.0
accel_mps2 = 1.5
[[segments]]
kind = "straight"
length_m = 100.0
[[segments]]
kind = "curve"
radius_m = 110.0
direction = "right"
arc_length_m = 60.0
spiral_in_m = 40.0
spiral_out_m = 45.0
superelevation = 0.06
[[segments]]
kind = "grade"
length_m = 200.0
to_grade = -0.02
"#,
        );
        let r = Route::from_toml_str(&text).unwrap();
        assert_eq!(r.start_speed_mps, 0.0);
        assert_eq!(r.segments.len(), 5);
        assert_eq!(r.segments[0], Segment::Stop { duration_s: 5.0 });
        assert_eq!(
            r.segments[3],
            Segment::Curve {
                radius_m: 110.0,
                direction: Turn::Right,
                arc_length_m: 60.0,
                spiral_in_m: 40.0,
                spiral_out_m: 45.0,
                superelevation: 0.06,
            }
        );
        assert_eq!(
            r.segments[4],
            Segment::Grade {
                length_m: 200.0,
                to_grade: -0.02
            }
        );
        // Serialising and parsing again gives the same route.
        let back = Route::from_toml_str(&toml::to_string(&r).unwrap()).unwrap();
        assert_eq!(back, r);
    }

    #[test]
    fn rejects_unknown_fields_and_kinds() {
        let typo = with_segments("[[segments]]\nkind = \"stop\"\nduraton_s = 5.0\n");
        assert!(matches!(
            Route::from_toml_str(&typo),
            Err(SimError::Parse(_))
        ));
        let kind = with_segments("[[segments]]\nkind = \"hover\"\nduration_s = 5.0\n");
        assert!(matches!(
            Route::from_toml_str(&kind),
            Err(SimError::Parse(_))
        ));
        let dir = with_segments(
            "[[segments]]\nkind = \"speed\"\nto_mps = 5.0\naccel_mps2 = 1.0\n[[segments]]\nkind = \"curve\"\nradius_m = 50.0\ndirection = \"up\"\narc_length_m = 5.0\nspiral_in_m = 0.0\nspiral_out_m = 0.0\nsuperelevation = 0.0\n",
        );
        assert!(matches!(
            Route::from_toml_str(&dir),
            Err(SimError::Parse(_))
        ));
    }

    #[test]
    fn validation_errors_name_segment_and_problem() {
        let stop_moving = with_segments(
            "[[segments]]\nkind = \"speed\"\nto_mps = 5.0\naccel_mps2 = 1.0\n[[segments]]\nkind = \"stop\"\nduration_s = 5.0\n",
        );
        assert_eq!(
            segment_problem(&stop_moving),
            (1, SegmentProblem::StopWhileMoving { speed_mps: 5.0 })
        );
        let straight_at_rest = with_segments("[[segments]]\nkind = \"straight\"\nlength_m = 5.0\n");
        assert_eq!(
            segment_problem(&straight_at_rest),
            (0, SegmentProblem::NotMoving)
        );
        let neg_len = with_segments(
            "[[segments]]\nkind = \"speed\"\nto_mps = 5.0\naccel_mps2 = 1.0\n[[segments]]\nkind = \"straight\"\nlength_m = -1.0\n",
        );
        assert_eq!(
            segment_problem(&neg_len),
            (
                1,
                SegmentProblem::NotPositive {
                    field: "length_m",
                    value: -1.0
                }
            )
        );
        let zero_radius = with_segments(
            "[[segments]]\nkind = \"speed\"\nto_mps = 5.0\naccel_mps2 = 1.0\n[[segments]]\nkind = \"curve\"\nradius_m = 0.0\ndirection = \"left\"\narc_length_m = 5.0\nspiral_in_m = 1.0\nspiral_out_m = 1.0\nsuperelevation = 0.0\n",
        );
        assert_eq!(
            segment_problem(&zero_radius),
            (
                1,
                SegmentProblem::NotPositive {
                    field: "radius_m",
                    value: 0.0
                }
            )
        );
        let bank_no_spiral = with_segments(
            "[[segments]]\nkind = \"speed\"\nto_mps = 5.0\naccel_mps2 = 1.0\n[[segments]]\nkind = \"curve\"\nradius_m = 100.0\ndirection = \"left\"\narc_length_m = 5.0\nspiral_in_m = 0.0\nspiral_out_m = 1.0\nsuperelevation = 0.05\n",
        );
        assert_eq!(
            segment_problem(&bank_no_spiral),
            (
                1,
                SegmentProblem::BankWithoutSpiral {
                    superelevation: 0.05
                }
            )
        );
        let neg_speed =
            with_segments("[[segments]]\nkind = \"speed\"\nto_mps = -3.0\naccel_mps2 = 1.0\n");
        assert_eq!(
            segment_problem(&neg_speed),
            (
                0,
                SegmentProblem::Negative {
                    field: "to_mps",
                    value: -3.0
                }
            )
        );
        let zero_accel =
            with_segments("[[segments]]\nkind = \"speed\"\nto_mps = 3.0\naccel_mps2 = 0.0\n");
        assert_eq!(
            segment_problem(&zero_accel),
            (
                0,
                SegmentProblem::NotPositive {
                    field: "accel_mps2",
                    value: 0.0
                }
            )
        );
        let steep = with_segments(
            "[[segments]]\nkind = \"speed\"\nto_mps = 5.0\naccel_mps2 = 1.0\n[[segments]]\nkind = \"grade\"\nlength_m = 10.0\nto_grade = 0.5\n",
        );
        assert!(matches!(
            segment_problem(&steep),
            (
                1,
                SegmentProblem::OutOfRange {
                    field: "to_grade",
                    ..
                }
            )
        ));
        let nan_stop = with_segments("[[segments]]\nkind = \"stop\"\nduration_s = nan\n");
        assert!(matches!(
            segment_problem(&nan_stop),
            (
                0,
                SegmentProblem::NotPositive {
                    field: "duration_s",
                    ..
                }
            )
        ));
        // The message names route, segment and field.
        let msg = Route::from_toml_str(&neg_len).unwrap_err().to_string();
        assert!(
            msg.contains("route `t`")
                && msg.contains("segment 1 (straight)")
                && msg.contains("length_m"),
            "{msg}"
        );
    }

    #[test]
    fn route_level_errors() {
        let empty = HEADER.to_string() + "segments = []\n";
        assert!(matches!(
            Route::from_toml_str(&empty),
            Err(SimError::Route { .. })
        ));
        let polar =
            HEADER.replace("29.65", "89.5") + "[[segments]]\nkind = \"stop\"\nduration_s = 1.0\n";
        assert!(matches!(
            Route::from_toml_str(&polar),
            Err(SimError::Route { .. })
        ));
        let missing = Route::load("/nonexistent/route.toml");
        assert!(matches!(missing, Err(SimError::Io { .. })));
    }

    #[test]
    fn shipped_routes_load_and_validate() {
        for name in SHIPPED_ROUTES {
            let r = Route::shipped(name).unwrap().unwrap();
            assert_eq!(r.name, name);
            let from_file = Route::load(format!(
                "{}/config/routes/{name}.toml",
                env!("CARGO_MANIFEST_DIR")
            ))
            .unwrap();
            assert_eq!(from_file, r);
        }
        assert!(Route::shipped("nope").is_none());
    }
}
