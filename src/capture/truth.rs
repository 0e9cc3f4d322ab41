//! The simulator's truth channels, one JSON message each (`/truth/nav` per IMU epoch,
//! `/truth/imu` per IMU epoch, `/truth/tapes` per tape mark). Field names and units
//! are part of the capture format (README); angles in degrees, as people read them.

use crate::attitude::Euler;
use crate::earth::Geodetic;
use crate::ins::{ImuSample, NavState};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// `/truth/nav`: the IMU's true state at one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthNav {
    pub week: u32,
    pub sow: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Ellipsoidal height [m].
    pub h_m: f64,
    /// Velocity w.r.t. the Earth, NED [m/s].
    pub v_ned: [f64; 3],
    /// Roll, pitch, yaw of body → NED (Tate–Bryant) [deg].
    pub rpy_deg: [f64; 3],
}

impl TruthNav {
    pub fn from_state(week: u32, s: &NavState) -> Self {
        let e = Euler::from_quaternion(&s.q_nb);
        Self {
            week,
            sow: s.t,
            lat_deg: s.pos.lat.to_degrees(),
            lon_deg: s.pos.lon.to_degrees(),
            h_m: s.pos.h,
            v_ned: s.v_n.into(),
            rpy_deg: [
                e.roll.to_degrees(),
                e.pitch.to_degrees(),
                e.yaw.to_degrees(),
            ],
        }
    }

    pub fn to_state(&self) -> NavState {
        let [r, p, y] = self.rpy_deg;
        NavState {
            t: self.sow,
            pos: Geodetic {
                lat: self.lat_deg.to_radians(),
                lon: self.lon_deg.to_radians(),
                h: self.h_m,
            },
            v_n: Vector3::from(self.v_ned),
            q_nb: Euler::from_degrees(r, p, y).to_quaternion(),
        }
    }
}

/// `/truth/imu`: the error-free increments over the interval ending at `sow`, IMU
/// axes (Δθ [rad], Δv [m/s]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthImu {
    pub sow: f64,
    pub dtheta: [f64; 3],
    pub dvel: [f64; 3],
}

impl TruthImu {
    pub fn from_sample(s: &ImuSample) -> Self {
        Self {
            sow: s.t,
            dtheta: s.dtheta_b.into(),
            dvel: s.dvel_b.into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nav_json_round_trip_is_exact_enough() {
        let s = NavState {
            t: 356_400.005,
            pos: Geodetic {
                lat: 0.5175,
                lon: -1.4368,
                h: 31.2,
            },
            v_n: Vector3::new(12.0, -3.0, 0.1),
            q_nb: Euler::from_degrees(1.0, -2.0, 135.0).to_quaternion(),
        };
        let j = serde_json::to_string(&TruthNav::from_state(2390, &s)).unwrap();
        assert!(
            j.starts_with(r#"{"week":2390,"sow":356400.005,"lat_deg":"#),
            "{j}"
        );
        let back: TruthNav = serde_json::from_str(&j).unwrap();
        let b = back.to_state();
        assert!((b.pos.lat - s.pos.lat).abs() < 1e-15 && (b.pos.h - s.pos.h).abs() < 1e-12);
        assert!(crate::attitude::angle_between(&b.q_nb, &s.q_nb) < 1e-12);
    }
}
