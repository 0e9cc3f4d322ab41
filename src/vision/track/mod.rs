//! KLT feature tracking "with replacement" (Randeniya 2007 §4: KLT tracks, of which
//! those seen in more than five images feed the motion estimate).
//!
//! [`Tracker::process`] takes one 8-bit grey image per call (from the Bayer mosaic
//! through [`bayer_rggb_to_gray_u8`](crate::vision::bayer_rggb_to_gray_u8)) and
//!
//! 1. builds its Gaussian pyramid (two pyramids kept and swapped: no allocation
//!    after the first frames);
//! 2. tracks every live track from the previous frame by pyramidal Lucas–Kanade
//!    ([`lk`]), starting from a constant-velocity prediction, and tracks the result
//!    back into the previous frame: a track whose backward result misses its start
//!    by more than [`TrackerConfig::fb_threshold_px`] is dropped (forward–backward
//!    check), as are tracks that leave the image or enter the mask;
//! 3. replaces lost tracks: in every grid cell with fewer tracks than its share of
//!    [`TrackerConfig::max_features`], Shi–Tomasi corners ([`detect`]) at least
//!    [`TrackerConfig::min_distance_px`] from every track start new tracks, outside
//!    the mask (e.g. the vehicle's hood).
//!
//! Positions are in pixels of the grey image (x right, y down, origin at the
//! centre of the top-left pixel). For a grey image from
//! `bayer_rggb_to_gray_u8`, add [`BAYER_GRAY_OFFSET_PX`] to get sensor pixels.
//!
//! [`Tracker::correspondences`] returns the matched positions of two frames for
//! tracks seen in at least `min_track_len` frames *so far*: a track's length counts
//! the frames after `frame_b` too. Processed online (frame_b the newest), the first
//! correspondences with `min_track_len = 5` appear for the pair (3, 4) of a
//! sequence; to use a young track's early frames, process with a lookahead (call
//! `correspondences(k−1, k, 5)` after frame k + 3 has been processed) —
//! [`TrackerConfig::history_frames`] bounds how far back a query can reach.

pub mod detect;
pub mod flow;
pub mod lk;

pub use flow::{FlowCheck, FlowField, Pinhole};
pub use lk::{LkFailure, LkParams, Pyramid};

use detect::CellScratch;
use lk::LkScratch;
use nalgebra::Vector2;

/// Offset from grey-image pixels (2×2-window demosaic) to sensor pixels: grey
/// pixel (u, v) is the mean of the mosaic window centred at (u + ½, v + ½).
pub const BAYER_GRAY_OFFSET_PX: f64 = 0.5;

/// The (and the seed's) minimum track length for motion estimation.
pub const MIN_TRACK_LEN: usize = 5;

/// Identifier of a track, unique within a [`Tracker`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TrackId(pub u64);

/// A region where no feature is detected or kept, in grey-image pixels.
#[derive(Debug, Clone, PartialEq)]
pub enum MaskRegion {
    /// Axis-aligned rectangle [x0, x1) × [y0, y1).
    Rect { x0: f64, y0: f64, x1: f64, y1: f64 },
    /// Simple polygon (vertices in order, closed implicitly).
    Polygon(Vec<[f64; 2]>),
}

impl MaskRegion {
    /// The region with `f` applied to every coordinate (e.g. sensor pixels into a
    /// binned image's pixels).
    pub fn mapped(&self, f: impl Fn(f64) -> f64) -> Self {
        match self {
            MaskRegion::Rect { x0, y0, x1, y1 } => MaskRegion::Rect {
                x0: f(*x0),
                y0: f(*y0),
                x1: f(*x1),
                y1: f(*y1),
            },
            MaskRegion::Polygon(v) => {
                MaskRegion::Polygon(v.iter().map(|p| [f(p[0]), f(p[1])]).collect())
            }
        }
    }

    /// Does the region contain point (x, y)?
    pub fn contains(&self, x: f64, y: f64) -> bool {
        match self {
            MaskRegion::Rect { x0, y0, x1, y1 } => x >= *x0 && x < *x1 && y >= *y0 && y < *y1,
            MaskRegion::Polygon(v) => {
                // Even-odd rule.
                let mut inside = false;
                let n = v.len();
                for i in 0..n {
                    let (a, b) = (v[i], v[(i + n - 1) % n]);
                    if (a[1] > y) != (b[1] > y) {
                        let xc = a[0] + (y - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
                        if x < xc {
                            inside = !inside;
                        }
                    }
                }
                inside
            }
        }
    }
}

/// Tracker settings.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerConfig {
    /// Pyramid levels including the full-resolution one.
    pub levels: usize,
    /// Lucas–Kanade window, iterations and conditioning.
    pub lk: LkParams,
    /// Forward–backward check threshold [px]; `f32::INFINITY` disables it.
    pub fb_threshold_px: f32,
    /// Most live tracks.
    pub max_features: usize,
    /// Detection grid (columns, rows); each cell aims at `max_features / cells`.
    pub grid: (usize, usize),
    /// New corners keep at least this distance from every live track [px].
    pub min_distance_px: f32,
    /// Shi–Tomasi response threshold relative to the cell's strongest.
    pub quality_level: f32,
    /// Absolute Shi–Tomasi floor [(DN/px)², 3×3 sum].
    pub min_response: f32,
    /// Tracks and detections keep this far from the image edge [px].
    pub border_px: usize,
    /// Start each LK search at the constant-velocity prediction.
    pub predict: bool,
    /// Masked regions (the vehicle's hood, dashboard …).
    pub mask: Vec<MaskRegion>,
    /// A cell where detection started no track is not searched again for this
    /// many frames (sky, plain asphalt: saves most of the detection time).
    pub barren_retry_frames: u64,
    /// Positions of this many most recent frames are kept per track; ended
    /// tracks are forgotten after this many frames.
    pub history_frames: usize,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            levels: 4,
            lk: LkParams::default(),
            fb_threshold_px: 0.5,
            max_features: 800,
            grid: (16, 12),
            min_distance_px: 15.0,
            quality_level: 0.05,
            min_response: 30.0,
            border_px: 12,
            predict: true,
            mask: Vec::new(),
            barren_retry_frames: 4,
            history_frames: 32,
        }
    }
}

/// One track: consecutive positions from `first_frame` on.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    pub id: TrackId,
    /// Frame index of `positions[0]`.
    pub first_frame: u64,
    /// Positions in consecutive frames [grey-image px] (the most recent
    /// `history_frames` of them).
    pub positions: Vec<[f32; 2]>,
    /// Frames in which the track has been seen in all (not only those kept).
    pub age: usize,
    /// Last frame in which it was seen.
    pub last_seen: u64,
    /// Still tracked in the newest frame.
    pub alive: bool,
}

impl Track {
    /// Position in frame `k`, when the track was seen there and it is kept.
    pub fn position(&self, k: u64) -> Option<Vector2<f64>> {
        if k < self.first_frame || k > self.last_seen {
            return None;
        }
        let p = self.positions.get((k - self.first_frame) as usize)?;
        Some(Vector2::new(p[0] as f64, p[1] as f64))
    }
}

/// What happened in one call of [`Tracker::process`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameStats {
    /// Live tracks entering the frame.
    pub attempted: usize,
    /// Tracks carried into this frame.
    pub tracked: usize,
    /// Lost by LK: window too flat at full resolution.
    pub lost_flat: usize,
    /// Lost by LK: the window left the image.
    pub lost_outside: usize,
    /// Lost by the forward–backward check.
    pub lost_fb: usize,
    /// Lost by leaving the border or entering the mask.
    pub lost_border: usize,
    /// New tracks started.
    pub detected: usize,
}

/// Why a track ended.
#[derive(Debug, Clone, Copy)]
enum Lost {
    Lk(LkFailure),
    ForwardBackward,
    Masked,
}

/// Time per stage of the last [`Tracker::process`] call [s].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    pub pyramid_s: f64,
    pub track_s: f64,
    pub detect_s: f64,
}

/// The KLT tracker (see the module documentation).
#[derive(Debug, Clone)]
pub struct Tracker {
    pub config: TrackerConfig,
    prev: Pyramid,
    cur: Pyramid,
    width: usize,
    height: usize,
    frame: Option<u64>,
    next_id: u64,
    tracks: Vec<Track>,
    mask: Vec<bool>,
    lk_scratch: LkScratch,
    cell_scratch: CellScratch,
    cand: Vec<(f32, f32, f32)>,
    cell_count: Vec<usize>,
    /// Per cell: first frame at which a barren cell is searched again.
    retry_at: Vec<u64>,
    occupied: Vec<Vec<[f32; 2]>>,
    stats: FrameStats,
    times: StageTimes,
}

impl Tracker {
    pub fn new(config: TrackerConfig) -> Self {
        Self {
            config,
            prev: Pyramid::default(),
            cur: Pyramid::default(),
            width: 0,
            height: 0,
            frame: None,
            next_id: 0,
            tracks: Vec::new(),
            mask: Vec::new(),
            lk_scratch: LkScratch::default(),
            cell_scratch: CellScratch::default(),
            cand: Vec::new(),
            cell_count: Vec::new(),
            retry_at: Vec::new(),
            occupied: Vec::new(),
            stats: FrameStats::default(),
            times: StageTimes::default(),
        }
    }

    /// Index of the newest processed frame (0 for the first).
    pub fn frame(&self) -> Option<u64> {
        self.frame
    }

    /// Tracks kept (live ones and recently ended ones).
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// Live tracks in the newest frame.
    pub fn live(&self) -> impl Iterator<Item = &Track> {
        self.tracks.iter().filter(|t| t.alive)
    }

    pub fn stats(&self) -> FrameStats {
        self.stats
    }

    pub fn stage_times(&self) -> StageTimes {
        self.times
    }

    /// The newest frame's pyramid.
    pub fn pyramid(&self) -> &Pyramid {
        &self.cur
    }

    fn masked(&self, x: f32, y: f32) -> bool {
        let b = self.config.border_px as f32;
        if !(x >= b && y >= b && x < (self.width as f32 - b) && y < (self.height as f32 - b)) {
            return true;
        }
        self.mask[y as usize * self.width + x as usize]
    }

    /// Processes the next grey image (`width·height` bytes, row-major). The image
    /// size must stay the same; a different size restarts the tracker.
    pub fn process(&mut self, gray: &[u8], width: usize, height: usize) -> FrameStats {
        assert!(gray.len() >= width * height, "image buffer too short");
        if width != self.width || height != self.height {
            self.restart(width, height);
        }
        let t0 = std::time::Instant::now();
        std::mem::swap(&mut self.prev, &mut self.cur);
        self.cur.build(gray, width, height, self.usable_levels());
        let t1 = std::time::Instant::now();
        let k = self.frame.map_or(0, |f| f + 1);
        self.frame = Some(k);
        let mut st = FrameStats::default();
        if k > 0 {
            self.track_all(k, &mut st);
        }
        let t2 = std::time::Instant::now();
        self.detect(k, &mut st);
        let hist = self.config.history_frames.max(2) as u64;
        self.tracks.retain(|t| t.alive || t.last_seen + hist > k);
        self.stats = st;
        self.times = StageTimes {
            pyramid_s: (t1 - t0).as_secs_f64(),
            track_s: (t2 - t1).as_secs_f64(),
            detect_s: t2.elapsed().as_secs_f64(),
        };
        st
    }

    fn usable_levels(&self) -> usize {
        // The coarsest level keeps at least two windows across.
        let win = 2 * self.config.lk.half_window + 3;
        let mut l = 1;
        while l < self.config.levels.max(1) && (self.width.min(self.height) >> l) >= 2 * win {
            l += 1;
        }
        l
    }

    fn restart(&mut self, width: usize, height: usize) {
        self.width = width;
        self.height = height;
        self.frame = None;
        self.tracks.clear();
        self.mask.clear();
        self.mask.resize(width * height, false);
        for v in 0..height {
            for u in 0..width {
                let (x, y) = (u as f64, v as f64);
                if self.config.mask.iter().any(|m| m.contains(x, y)) {
                    self.mask[v * width + u] = true;
                }
            }
        }
    }

    fn track_all(&mut self, k: u64, st: &mut FrameStats) {
        let cfg = self.config.lk;
        let hist = self.config.history_frames.max(2);
        let fb = self.config.fb_threshold_px;
        for i in 0..self.tracks.len() {
            if !self.tracks[i].alive {
                continue;
            }
            st.attempted += 1;
            let t = &self.tracks[i];
            let n = t.positions.len();
            let p = t.positions[n - 1];
            let guess = if self.config.predict && n >= 2 {
                let q = t.positions[n - 2];
                [2.0 * p[0] - q[0], 2.0 * p[1] - q[1]]
            } else {
                p
            };
            let fwd = lk::track_point(&self.prev, &self.cur, p, guess, &cfg, &mut self.lk_scratch);
            let verdict = match fwd {
                Err(e) => Err(Lost::Lk(e)),
                Ok(q) if fb.is_finite() => {
                    match lk::track_point(&self.cur, &self.prev, q, p, &cfg, &mut self.lk_scratch) {
                        Ok(b) if (b[0] - p[0]).hypot(b[1] - p[1]) <= fb => Ok(q),
                        Ok(_) => Err(Lost::ForwardBackward),
                        Err(e) => Err(Lost::Lk(e)),
                    }
                }
                Ok(q) => Ok(q),
            };
            let verdict = match verdict {
                Ok(q) if self.masked(q[0], q[1]) => Err(Lost::Masked),
                v => v,
            };
            let t = &mut self.tracks[i];
            match verdict {
                Ok(q) => {
                    if t.positions.len() >= hist {
                        t.positions.remove(0);
                        t.first_frame += 1;
                    }
                    t.positions.push(q);
                    t.age += 1;
                    t.last_seen = k;
                    st.tracked += 1;
                }
                Err(reason) => {
                    t.alive = false;
                    match reason {
                        Lost::Lk(LkFailure::Flat) => st.lost_flat += 1,
                        Lost::Lk(LkFailure::OutOfImage) => st.lost_outside += 1,
                        Lost::ForwardBackward => st.lost_fb += 1,
                        Lost::Masked => st.lost_border += 1,
                    }
                }
            }
        }
    }

    fn detect(&mut self, k: u64, st: &mut FrameStats) {
        let (gc, gr) = (self.config.grid.0.max(1), self.config.grid.1.max(1));
        let cells = gc * gr;
        let (w, h) = (self.width, self.height);
        let margin = self.config.border_px.max(3);
        if w <= 2 * margin + gc || h <= 2 * margin + gr {
            return;
        }
        let cell_of = |x: f32, y: f32| -> usize {
            let cx = ((x as usize).saturating_sub(margin) * gc / (w - 2 * margin)).min(gc - 1);
            let cy = ((y as usize).saturating_sub(margin) * gr / (h - 2 * margin)).min(gr - 1);
            cy * gc + cx
        };
        self.cell_count.clear();
        self.cell_count.resize(cells, 0);
        if k == 0 || self.retry_at.len() != cells {
            self.retry_at.clear();
            self.retry_at.resize(cells, 0);
        }
        self.occupied.resize_with(cells, Vec::new);
        for o in &mut self.occupied {
            o.clear();
        }
        let mut live = 0usize;
        for t in self.tracks.iter().filter(|t| t.alive) {
            let p = t.positions[t.positions.len() - 1];
            let c = cell_of(p[0], p[1]);
            self.cell_count[c] += 1;
            self.occupied[c].push(p);
            live += 1;
        }
        let per_cell = (self.config.max_features / cells).max(1);
        let md2 = self.config.min_distance_px * self.config.min_distance_px;
        let l0 = self.cur.level0();
        for c in 0..cells {
            if live >= self.config.max_features {
                break;
            }
            if self.cell_count[c] >= per_cell || self.retry_at[c] > k {
                continue;
            }
            let (cx, cy) = (c % gc, c / gc);
            let x0 = margin + cx * (w - 2 * margin) / gc;
            let x1 = margin + (cx + 1) * (w - 2 * margin) / gc;
            let y0 = margin + cy * (h - 2 * margin) / gr;
            let y1 = margin + (cy + 1) * (h - 2 * margin) / gr;
            // Skip cells wholly inside the mask.
            if self.mask[y0 * w + x0]
                && self.mask[(y1 - 1) * w + x0]
                && self.mask[y0 * w + x1 - 1]
                && self.mask[(y1 - 1) * w + x1 - 1]
                && !self.config.mask.is_empty()
                && self.cell_fully_masked(x0, y0, x1, y1)
            {
                continue;
            }
            detect::cell_corners(
                &l0.data,
                w,
                (x0, y0, x1, y1),
                self.config.quality_level,
                self.config.min_response,
                8 * per_cell,
                &mut self.cell_scratch,
                &mut self.cand,
            );
            let mut need = per_cell - self.cell_count[c];
            let before = need;
            for &(x, y, _) in &self.cand {
                if need == 0 || live >= self.config.max_features {
                    break;
                }
                if self.mask[y as usize * w + x as usize] {
                    continue;
                }
                // Neighbouring cells' tracks count too.
                let mut far = true;
                'n: for ny in cy.saturating_sub(1)..=(cy + 1).min(gr - 1) {
                    for nx in cx.saturating_sub(1)..=(cx + 1).min(gc - 1) {
                        for q in &self.occupied[ny * gc + nx] {
                            let (dx, dy) = (q[0] - x, q[1] - y);
                            if dx * dx + dy * dy < md2 {
                                far = false;
                                break 'n;
                            }
                        }
                    }
                }
                if !far {
                    continue;
                }
                self.occupied[c].push([x, y]);
                self.tracks.push(Track {
                    id: TrackId(self.next_id),
                    first_frame: k,
                    positions: {
                        // Room for the whole history: tracking never reallocates.
                        let mut v = Vec::with_capacity(self.config.history_frames.max(2));
                        v.push([x, y]);
                        v
                    },
                    age: 1,
                    last_seen: k,
                    alive: true,
                });
                self.next_id += 1;
                need -= 1;
                live += 1;
                st.detected += 1;
            }
            if need == before {
                self.retry_at[c] = k + self.config.barren_retry_frames.max(1);
            }
        }
    }

    fn cell_fully_masked(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> bool {
        (y0..y1).all(|y| {
            self.mask[y * self.width + x0..y * self.width + x1]
                .iter()
                .all(|&m| m)
        })
    }

    /// Pixel positions in frames `frame_a` and `frame_b` of every track seen in
    /// both (and so in every frame between) and in at least `min_track_len` frames
    /// so far, with the track ids (see the module documentation on lookahead).
    pub fn correspondences(
        &self,
        frame_a: u64,
        frame_b: u64,
        min_track_len: usize,
    ) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>, Vec<TrackId>) {
        let (mut a, mut b, mut ids) = (Vec::new(), Vec::new(), Vec::new());
        for t in &self.tracks {
            if t.age < min_track_len {
                continue;
            }
            if let (Some(pa), Some(pb)) = (t.position(frame_a), t.position(frame_b)) {
                a.push(pa);
                b.push(pb);
                ids.push(t.id);
            }
        }
        (a, b, ids)
    }
}

#[cfg(test)]
mod tests;
