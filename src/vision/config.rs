//! The `[vision]` section of the configuration: tracker, track rule, covariance floor
//! and the image mask (the vehicle's hood or dashboard), in image pixels.

use super::lines::detect::LineDetectorConfig;
use super::track::{MaskRegion, TrackerConfig};
use crate::config::ConfigError;
use serde::{Deserialize, Serialize};

/// Tracks used for motion are seen in at least this many frames (the seed's rule).
pub const MIN_TRACK_LEN: usize = 5;
/// 1σ of the tracking error common to all tracks of a pair [px], added to the
/// rotation covariance (`MotionOptions::rotation_sigma_floor` = this / fx). The
/// smallest value with the rotation NEES mean ≤ 3 on `kitti-odom-a` (README).
pub const ROTATION_FLOOR_PX: f64 = 0.15;

/// Frames whose smaller side has at least this many pixels are binned 2×2 when
/// `bin = 0`.
pub const AUTO_BIN_MIN_SIDE_PX: usize = 800;

/// The bin factor in force: `bin` itself when 1 or 2; for 0, 2 when both sides of
/// the frame have at least [`AUTO_BIN_MIN_SIDE_PX`] pixels, else 1. Tracking cost is
/// per track, but the pyramid and detection are per pixel, and a binned DVC-1310C
/// frame (650×515 at fx 1446 px) keeps its rendered accuracy (README), while binning
/// KITTI's 370-row frames loses it (stride 3 rotation median 0.024° → 0.08°).
pub fn resolve_bin(bin: usize, width: usize, height: usize) -> usize {
    match bin {
        0 if width.min(height) >= AUTO_BIN_MIN_SIDE_PX => 2,
        0 => 1,
        b => b,
    }
}

/// Which correspondences the relative motion is estimated from.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Features {
    /// Tracked points, two views (`vision::motion`).
    Points,
    /// Line segments over three views (`vision::lines`); the points still guide the
    /// matching and start the estimate.
    Lines,
    /// Lines and points jointly over three views.
    #[default]
    Both,
}

impl Features {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Points => "points",
            Self::Lines => "lines",
            Self::Both => "both",
        }
    }

    pub fn uses_lines(self) -> bool {
        self != Self::Points
    }
}

/// `[vision]`: what `georef vo` (and, later, the fusion loop) uses for the camera.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct VisionConfig {
    /// Tracks kept at most.
    pub max_features: usize,
    /// Detection grid (columns, rows): features are spread over its cells.
    pub grid: [usize; 2],
    /// Image pyramid levels of the Lucas–Kanade tracker.
    pub pyramid_levels: usize,
    /// Forward–backward check: a track whose backward track misses by more is lost [px].
    pub fb_threshold_px: f64,
    /// Smallest distance between features [px].
    pub min_distance_px: f64,
    /// Tracks used for motion are seen in at least this many frames (the seed's 5).
    pub min_track_len: usize,
    /// 1σ of a tracking error common to all tracks of a pair, added to the rotation
    /// covariance [px].
    pub rotation_floor_px: f64,
    /// Track on the full image (1), on 2×2 bins (2: a Bayer quad per pixel, 0.7 of
    /// the frame time for 1300×1030 frames), or choose by the frame size (0, the
    /// default: see [`resolve_bin`]).
    pub bin: usize,
    /// Regions where no feature is detected or kept, in pixels of the full frame:
    /// `{ rect = [x0, y0, x1, y1] }` (x0 ≤ x < x1, y0 ≤ y < y1) or
    /// `{ polygon = [[x, y], …] }` (three or more vertices, even-odd rule).
    pub mask: Vec<MaskConfig>,
    /// Correspondences the motion comes from: `points`, `lines` or `both`.
    pub features: Features,
    /// A pair whose translation direction is further than this from the median of
    /// the last few pairs' is refused (`inconsistent direction`), and RANSAC only
    /// tries directions inside that cone [deg]. A road vehicle's camera keeps moving
    /// forward in its own frame (sideslip and the chord of a curve turn it by a few
    /// degrees); a close moving vehicle's features do not. 0 turns it off (e.g. for
    /// a hand-held or flying camera).
    pub max_direction_change_deg: f64,
    /// With lines: each pair's motion fuses the estimates of the two three-frame
    /// windows that hold it (covariance intersection), instead of the later
    /// window's alone.
    pub fuse_windows: bool,
    /// The line-segment detector (`features` = `lines` or `both`).
    pub lines: LineDetectorConfig,
}

/// One mask region of [`VisionConfig::mask`].
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum MaskConfig {
    Rect([f64; 4]),
    Polygon(Vec<[f64; 2]>),
}

impl Default for VisionConfig {
    fn default() -> Self {
        let t = TrackerConfig::default();
        Self {
            max_features: t.max_features,
            grid: [t.grid.0, t.grid.1],
            pyramid_levels: t.levels,
            fb_threshold_px: f64::from(t.fb_threshold_px),
            min_distance_px: f64::from(t.min_distance_px),
            min_track_len: MIN_TRACK_LEN,
            rotation_floor_px: ROTATION_FLOOR_PX,
            bin: 0,
            mask: Vec::new(),
            features: Features::default(),
            max_direction_change_deg: 15.0,
            fuse_windows: true,
            lines: LineDetectorConfig::default(),
        }
    }
}

impl VisionConfig {
    /// Checks every value.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(format!("vision.{m}")));
        if self.max_features == 0 {
            return bad("max_features must be at least 1".into());
        }
        if self.grid[0] == 0 || self.grid[1] == 0 {
            return bad(format!("grid must be at least [1, 1], got {:?}", self.grid));
        }
        if !(1..=8).contains(&self.pyramid_levels) {
            return bad(format!(
                "pyramid_levels must be 1–8, got {}",
                self.pyramid_levels
            ));
        }
        for (name, v) in [
            ("fb_threshold_px", self.fb_threshold_px),
            ("min_distance_px", self.min_distance_px),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} must be a positive number, got {v}"));
            }
        }
        if !(self.rotation_floor_px.is_finite() && self.rotation_floor_px >= 0.0) {
            return bad(format!(
                "rotation_floor_px must be ≥ 0, got {}",
                self.rotation_floor_px
            ));
        }
        if !(self.max_direction_change_deg.is_finite()
            && (0.0..180.0).contains(&self.max_direction_change_deg))
        {
            return bad(format!(
                "max_direction_change_deg must be 0 (off) up to below 180, got {}",
                self.max_direction_change_deg
            ));
        }
        if self.bin > 2 {
            return bad(format!(
                "bin must be 0 (by frame size), 1 or 2, got {}",
                self.bin
            ));
        }
        if self.min_track_len < 2 {
            return bad(format!(
                "min_track_len must be at least 2, got {}",
                self.min_track_len
            ));
        }
        for (k, m) in self.mask.iter().enumerate() {
            match m {
                MaskConfig::Rect(r) => {
                    if !r.iter().all(|v| v.is_finite()) || r[2] <= r[0] || r[3] <= r[1] {
                        return bad(format!(
                            "mask[{k}]: rect [x0, y0, x1, y1] needs x1 > x0 and y1 > y0, got {r:?}"
                        ));
                    }
                }
                MaskConfig::Polygon(p) => {
                    if p.len() < 3 || !p.iter().flatten().all(|v| v.is_finite()) {
                        return bad(format!(
                            "mask[{k}]: a polygon needs three or more finite vertices, got {p:?}"
                        ));
                    }
                }
            }
        }
        self.lines
            .validate()
            .map_err(|e| ConfigError::Invalid(format!("vision.lines: {e}")))?;
        Ok(())
    }

    /// The tracker's configuration (defaults for what the section does not set).
    pub fn tracker(&self) -> TrackerConfig {
        let mut t = TrackerConfig {
            max_features: self.max_features,
            grid: (self.grid[0], self.grid[1]),
            levels: self.pyramid_levels,
            fb_threshold_px: self.fb_threshold_px as f32,
            min_distance_px: self.min_distance_px as f32,
            ..TrackerConfig::default()
        };
        t.mask = self
            .mask
            .iter()
            .map(|m| match m {
                MaskConfig::Rect([x0, y0, x1, y1]) => MaskRegion::Rect {
                    x0: *x0,
                    y0: *y0,
                    x1: *x1,
                    y1: *y1,
                },
                MaskConfig::Polygon(p) => MaskRegion::Polygon(p.clone()),
            })
            .collect();
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hood_mask_and_tracker_settings_parse_validate_and_reach_the_tracker() {
        let c: VisionConfig = toml::from_str(
            r#"
max_features = 500
mask = [ { rect = [0, 900, 1300, 1030] }, { polygon = [[0, 700], [200, 1030], [0, 1030]] } ]
"#,
        )
        .unwrap();
        c.validate().unwrap();
        let t = c.tracker();
        assert_eq!(t.max_features, 500);
        assert_eq!(t.mask.len(), 2);
        assert!(t.mask[0].contains(650.0, 1000.0) && !t.mask[0].contains(650.0, 899.0));
        assert!(t.mask[1].contains(20.0, 1000.0) && !t.mask[1].contains(190.0, 750.0));
        // What is logged parses back to the same values.
        let back: VisionConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn bin_by_frame_size_bins_the_dvc_frames_only() {
        assert_eq!(resolve_bin(0, 1300, 1030), 2);
        assert_eq!(resolve_bin(0, 1226, 370), 1);
        assert_eq!(resolve_bin(0, 752, 480), 1);
        assert_eq!(resolve_bin(1, 1300, 1030), 1);
        assert_eq!(resolve_bin(2, 752, 480), 2);
    }

    #[test]
    fn bad_values_are_named() {
        let bad = |text: &str| {
            let c: VisionConfig = toml::from_str(text).unwrap();
            c.validate().unwrap_err().to_string()
        };
        assert!(bad("mask = [ { rect = [10, 0, 5, 20] } ]").contains("vision.mask[0]"));
        assert!(bad("mask = [ { polygon = [[0, 0], [1, 1]] } ]").contains("three or more"));
        assert!(bad("min_track_len = 1").contains("min_track_len"));
        assert!(bad("pyramid_levels = 0").contains("pyramid_levels"));
        assert!(toml::from_str::<VisionConfig>("mask = [ { circle = [1, 2, 3] } ]").is_err());
    }
}
