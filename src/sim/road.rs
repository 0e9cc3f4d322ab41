//! Road surface model (the scenario's optional `[road]` section): the cross-section
//! the van drives on, for the cross-slope laser channel and for the vehicle's roll.
//!
//! The cross-section is described across the road, in the vertical plane at right
//! angles to the heading, as a function of the horizontal distance `d` to the right
//! of the crown line [m]. `drop(d)` is how far the surface lies *below* the crown
//! line's surface point (down positive, so a positive slope falls to the right,
//! the same sign as the vehicle's roll):
//!
//! * normal crown (tangents), planar: `drop = σ·|d|`, each side falls away from the
//!   crown at σ (`cross_slope`, e.g. 0.02);
//! * normal crown, parabolic: `drop = σ·d²/w` (w the lane width): the first lane's
//!   mean slope (Eq. 3-2: height difference over lane width) is σ, and it steepens
//!   outwards, which is what a straight-line fit across a 1.7 m bumper misses;
//! * superelevation on a curve's arc: the whole section rotated about the crown
//!   line, `drop = e_s·d` with `e_s = ±superelevation` (+ on a right curve: falls to
//!   the right, into the turn);
//! * through the spirals the section blends from the crown to the superelevation,
//!   `drop = (1 − b)·crown(d) + b·e_s·d`, b rising 0 → 1 over the entry spiral by the
//!   same cubic smoothstep the route uses for the bank (the superelevation runoff).
//!
//! The van drives in lane `lane` (1 = next to the crown line, counting to the right)
//! at `lane_offset_m` right of its centre. Its wheels rest on the surface, so its
//! roll is the slope of the secant between the wheel contacts, atan(σ_v), plus the
//! body's suspension roll (outwards in a turn, proportional to the centripetal
//! acceleration). Without a `[road]` section the route's own bank is used and the
//! road is whatever the vehicle rolls on (the behaviour before this model existed).

use serde::{Deserialize, Serialize};

/// Shape of the normal crown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CrownShape {
    /// Two planes meeting at the crown line.
    #[default]
    Planar,
    /// One parabola through the crown line (older two-lane roads).
    Parabolic,
}

/// The scenario's `[road]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RoadSpec {
    /// Normal cross-slope σ on tangents, falling away from the crown line [m/m].
    pub cross_slope: f64,
    pub crown: CrownShape,
    pub lane_width_m: f64,
    /// Lane the van drives in, counted from the crown line to the right (1, 2, …).
    pub lane: u32,
    /// The van's centreline right of its lane's centre [m].
    pub lane_offset_m: f64,
    /// Distance between the left and right wheel contacts [m].
    pub wheel_track_m: f64,
    /// Body roll on its suspension per g of centripetal acceleration, outwards [deg/g].
    pub suspension_roll_deg_per_g: f64,
}

impl Default for RoadSpec {
    fn default() -> Self {
        Self {
            cross_slope: 0.02,
            crown: CrownShape::Planar,
            lane_width_m: 3.6576, // 12 ft
            lane: 1,
            lane_offset_m: 0.0,
            wheel_track_m: 1.75,
            suspension_roll_deg_per_g: 0.0,
        }
    }
}

/// The road section's state at one along-track distance.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RoadState {
    /// Blend from the normal crown (0) to full superelevation (1).
    pub blend: f64,
    /// Signed superelevation of the curve being driven (+ falls to the right) [m/m];
    /// 0 on tangents.
    pub superelevation: f64,
}

impl RoadSpec {
    /// Checks the values (called from the scenario's validation).
    pub fn validate(&self) -> Result<(), String> {
        let ok = self.cross_slope.is_finite()
            && self.cross_slope.abs() <= 0.1
            && self.lane_width_m > 1.0
            && self.lane_width_m < 10.0
            && self.lane >= 1
            && self.lane_offset_m.abs() < 0.5 * self.lane_width_m
            && self.wheel_track_m > 0.5
            && self.wheel_track_m < self.lane_width_m
            && self.suspension_roll_deg_per_g.is_finite()
            && self.suspension_roll_deg_per_g.abs() <= 15.0;
        if ok {
            Ok(())
        } else {
            Err(format!(
                "road: |cross_slope| ≤ 0.1, lane width in (1, 10) m, lane ≥ 1, |lane offset| < half a lane, wheel track in (0.5 m, lane width), |suspension roll| ≤ 15°/g required; got {self:?}"
            ))
        }
    }

    /// Normal-crown drop at `d` right of the crown line [m, down positive].
    pub fn crown_drop(&self, d: f64) -> f64 {
        match self.crown {
            CrownShape::Planar => self.cross_slope * d.abs(),
            CrownShape::Parabolic => self.cross_slope * d * d / self.lane_width_m,
        }
    }

    /// Cross-section drop at `d` right of the crown line in state `r` [m].
    pub fn drop_m(&self, r: &RoadState, d: f64) -> f64 {
        (1.0 - r.blend) * self.crown_drop(d) + r.blend * r.superelevation * d
    }

    /// Distance of the van's centreline right of the crown line [m].
    pub fn van_offset_m(&self) -> f64 {
        (f64::from(self.lane) - 0.5) * self.lane_width_m + self.lane_offset_m
    }

    /// Secant slope of the normal crown between the van's wheel contacts.
    fn crown_wheel_slope(&self) -> f64 {
        let (d, h) = (self.van_offset_m(), 0.5 * self.wheel_track_m);
        (self.crown_drop(d + h) - self.crown_drop(d - h)) / self.wheel_track_m
    }

    /// Slope under the van's wheels (+ falls to the right) [m/m] and its derivative
    /// with respect to the blend (the section is linear in the blend).
    pub fn wheel_slope(&self, r: &RoadState) -> (f64, f64) {
        let c = self.crown_wheel_slope();
        (
            (1.0 - r.blend) * c + r.blend * r.superelevation,
            r.superelevation - c,
        )
    }

    /// The van's lane's cross-slope as the seed's Eq. 3-2 defines it: the height
    /// difference between the lane's edges over its width (+ falls to the right).
    pub fn lane_slope(&self, r: &RoadState) -> f64 {
        let w = self.lane_width_m;
        let left = (f64::from(self.lane) - 1.0) * w;
        (self.drop_m(r, left + w) - self.drop_m(r, left)) / w
    }

    /// Suspension roll gain [rad per m/s² of centripetal acceleration].
    pub fn suspension_gain(&self) -> f64 {
        self.suspension_roll_deg_per_g.to_radians() / super::G0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crown_and_superelevation_slopes() {
        let mut r = RoadSpec::default();
        let crown = RoadState::default();
        // Planar crown: every lane and the wheels see σ, falling right.
        assert!((r.lane_slope(&crown) - 0.02).abs() < 1e-15);
        assert!((r.wheel_slope(&crown).0 - 0.02).abs() < 1e-15);
        // Superelevated left curve: the section falls to the left at e.
        let left = RoadState {
            blend: 1.0,
            superelevation: -0.06,
        };
        assert!((r.lane_slope(&left) + 0.06).abs() < 1e-15);
        // Parabolic crown: lane 1's mean slope is σ, lane 2's 3σ; the wheel secant
        // of a van centred in lane 1 is the derivative at the lane centre, σ too.
        r.crown = CrownShape::Parabolic;
        assert!((r.lane_slope(&crown) - 0.02).abs() < 1e-15);
        assert!((r.wheel_slope(&crown).0 - 0.02).abs() < 1e-15);
        r.lane = 2;
        assert!((r.lane_slope(&crown) - 0.06).abs() < 1e-15);
        // Half way through the runoff, halfway between.
        r.lane = 1;
        let half = RoadState {
            blend: 0.5,
            superelevation: 0.06,
        };
        assert!((r.lane_slope(&half) - 0.04).abs() < 1e-15);
        assert!(r.validate().is_ok());
        r.lane_offset_m = 2.0;
        assert!(r.validate().is_err());
    }
}
