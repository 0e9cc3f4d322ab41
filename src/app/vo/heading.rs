//! Where the camera has been heading: the translation directions of the last
//! accepted pairs of `georef vo`, whose median is the cone the next pair's
//! direction must fall in (`vision.max_direction_change_deg`).

use crate::vision::motion::{DirectionGate, MotionStatus};
use nalgebra::Vector3;

/// The translation directions of the last accepted pairs (camera-0 coordinates of
/// each), whose median is where the next pair is expected to head.
#[derive(Debug, Default)]
pub(super) struct DirectionHistory {
    recent: std::collections::VecDeque<Vector3<f64>>,
    /// Pairs in a row since the last accepted one.
    refused: usize,
}

impl DirectionHistory {
    /// Directions kept; the median of fewer than `MIN` gates nothing.
    const KEEP: usize = 5;
    const MIN: usize = 3;
    /// After this many pairs in a row without an accepted one (a stop, a turn
    /// round, a re-mounted camera), the history is forgotten and re-learned.
    const FORGET_AFTER: usize = 3;

    /// The cone the next pair's direction is expected in.
    pub(super) fn gate(&self, max_angle_rad: f64) -> Option<DirectionGate> {
        if max_angle_rad <= 0.0 || max_angle_rad.is_nan() || self.recent.len() < Self::MIN {
            return None;
        }
        let median = |k: usize| {
            let mut v: Vec<f64> = self.recent.iter().map(|d| d[k]).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let m = Vector3::new(median(0), median(1), median(2));
        (m.norm() > 0.5).then(|| DirectionGate {
            c1_c0: m.normalize(),
            max_angle_rad,
        })
    }

    /// Records the pair given out: an `ok` one's direction joins the history.
    pub(super) fn record(&mut self, status: &str, t_c0: &Vector3<f64>) {
        if status == MotionStatus::Ok.as_str() {
            self.refused = 0;
            if self.recent.len() == Self::KEEP {
                self.recent.pop_front();
            }
            self.recent.push_back(*t_c0);
        } else {
            self.refused += 1;
            if self.refused >= Self::FORGET_AFTER {
                self.recent.clear();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONE: f64 = 0.2618; // 15°

    fn heading(deg: f64) -> Vector3<f64> {
        Vector3::new(deg.to_radians().sin(), 0.0, deg.to_radians().cos())
    }

    #[test]
    fn the_cone_follows_the_median_of_the_recent_directions() {
        let mut h = DirectionHistory::default();
        assert!(h.gate(CONE).is_none());
        for d in [2.0, 3.0] {
            h.record("ok", &heading(d));
        }
        assert!(
            h.gate(CONE).is_none(),
            "fewer than three directions gate nothing"
        );
        // One wild direction among them does not move the median.
        h.record("ok", &heading(70.0));
        h.record("ok", &heading(2.5));
        let g = h.gate(CONE).unwrap();
        assert!(g.admits(&heading(10.0)) && !g.admits(&heading(40.0)));
        assert!(h.gate(0.0).is_none(), "0 turns it off");
        // Only the last five count.
        for _ in 0..5 {
            h.record("ok", &heading(-30.0));
        }
        assert!(h.gate(CONE).unwrap().admits(&heading(-30.0)));
    }

    #[test]
    fn three_refused_pairs_in_a_row_forget_the_history() {
        let mut h = DirectionHistory::default();
        for _ in 0..5 {
            h.record("ok", &heading(0.0));
        }
        // A stop (no translation) or a turn round: two refusals keep the cone …
        h.record("no translation", &Vector3::z());
        h.record("inconsistent direction", &heading(180.0));
        assert!(h.gate(CONE).is_some());
        h.record("ok", &heading(1.0));
        h.record("inconsistent direction", &heading(180.0));
        h.record("inconsistent direction", &heading(180.0));
        assert!(
            h.gate(CONE).is_some(),
            "an accepted pair restarts the count"
        );
        // … the third forgets it, so reversing is learned again.
        h.record("inconsistent direction", &heading(180.0));
        assert!(h.gate(CONE).is_none());
        for _ in 0..3 {
            h.record("ok", &heading(180.0));
        }
        assert!(h.gate(CONE).unwrap().admits(&heading(178.0)));
    }
}
