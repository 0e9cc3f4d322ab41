//! Straight line segments in a grey image: an LSD-style detector (von Gioi, Jakubowicz,
//! Morel, Randall, "LSD: a Line Segment Detector", IPOL 2012) followed by a sub-pixel
//! edge refinement.
//!
//! Written here because no maintained pure-Rust crate implements LSD (the C reference
//! is GPL-free but C; `imageproc` only has Hough lines, without sub-pixel endpoints).
//!
//! Steps, as LSD unless said otherwise:
//! 1. Sobel gradient (÷ 8, grey levels per pixel), its magnitude and unit direction;
//!    pixels under `min_gradient` (LSD: q/sin τ with quantisation noise q = 2) or
//!    whose 3×3 support touches an invalid pixel take no part. Sobel instead of LSD's
//!    2×2 because we skip LSD's 0.8× Gaussian down-scaling (the vo path already bins
//!    2×2 and the refinement below, not the region, sets the accuracy): unsmoothed
//!    2×2 directions are noisy enough at σ 2 grey levels to scatter stray pixels into
//!    regions and fail the density test, Sobel's smoothing keeps them compact.
//! 2. Pseudo-ordering by gradient magnitude (1024 bins, strongest first).
//! 3. Region growing from each unused seed over 8-neighbours whose level-line
//!    direction lies within τ = 22.5° of the region's running mean direction.
//!    Directions keep their sign, so a region has one edge polarity.
//! 4. Rectangle approximation (magnitude-weighted centroid and principal axis); when
//!    fewer than `min_density` of the rectangle's pixels belong to the region, one
//!    re-growth with τ/2 then LSD's radius reduction around the seed.
//! 5. Validation by LSD's a-contrario test: the number of false alarms
//!    NFA = N_tests · P[Bin(n, p) ≥ k] (n pixels in the rectangle, k aligned with it
//!    within p·π, p = τ/π) must stay under 10^`log_eps`. Chosen over a plain density +
//!    length rule because it adapts the needed evidence to the rectangle's size and
//!    the image's size, so pure noise yields ≈ no segment at any image size.
//! 6. Sub-pixel refinement (ours): at every `sample_step_px` along the segment the
//!    image is sampled (bilinear) across the edge at 1 px spacing; the edge point is
//!    the centroid of the directional differences within ±2 px of the strongest one.
//!    The centroid, not a parabola through the gradient-magnitude peak, because it is
//!    exact for an area-sampled step edge (the differences telescope to the covered
//!    fraction) while a parabola has a sub-pixel-phase bias of several hundredths of a
//!    pixel, which a line at a constant phase (near-axis-aligned) does not average out.
//!    A total-least-squares line through the points with two rounds of robust
//!    (MAD) outlier rejection, a second sampling pass along the fitted normal, and the
//!    extreme inliers projected on the line as endpoints.
//!
//! Coordinates: pixel (u, v) has its centre at (u, v), u right, v down (as
//! [`CameraModel`](crate::vision::CameraModel)).

use super::Segment;
use serde::{Deserialize, Serialize};

/// Tuning of [`LineDetector`]; lengths are in pixels of the image given to
/// [`LineDetector::detect`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LineDetectorConfig {
    /// Smallest 2×2 gradient magnitude a region pixel may have [grey levels/px].
    /// LSD's q/sin τ with q = 2 grey levels of quantisation noise: 5.2.
    pub min_gradient: f32,
    /// Region-growing tolerance between a pixel's level-line direction and the
    /// region's [deg]. LSD: 22.5.
    pub angle_tolerance_deg: f64,
    /// Smallest fraction of a region's rectangle its pixels must fill [-]. LSD: 0.7.
    pub min_density: f64,
    /// log10 of the largest accepted number of false alarms [-]. LSD: 0 (ε = 1).
    pub log_eps: f64,
    /// Shortest segment kept, after refinement [px].
    pub min_length_px: f64,
    /// At most this many segments are kept, longest first [-].
    pub max_segments: usize,
    /// Spacing of the refinement's edge samples along a segment [px].
    pub sample_step_px: f64,
    /// Half length of the profile sampled across the edge [px] (at 1 px spacing).
    pub profile_half_width_px: usize,
    /// Distance from the line at which `left`/`right` grey levels are sampled [px].
    pub side_offset_px: f64,
    /// Segments whose edge points scatter more than this about the line are dropped
    /// (RMS perpendicular residual) [px].
    pub max_sigma_px: f64,
}

impl Default for LineDetectorConfig {
    fn default() -> Self {
        Self {
            min_gradient: 5.2,
            angle_tolerance_deg: 22.5,
            min_density: 0.7,
            log_eps: 0.0,
            min_length_px: 20.0,
            max_segments: 300,
            sample_step_px: 1.0,
            profile_half_width_px: 4,
            side_offset_px: 2.5,
            max_sigma_px: 0.7,
        }
    }
}

impl LineDetectorConfig {
    /// Checks every field's range; the message names the first bad one.
    pub fn validate(&self) -> Result<(), String> {
        let c = self;
        if !(c.min_gradient.is_finite() && c.min_gradient > 0.0) {
            return Err(format!("min_gradient {} must be > 0", c.min_gradient));
        }
        if !(c.angle_tolerance_deg > 1.0 && c.angle_tolerance_deg < 90.0) {
            return Err(format!(
                "angle_tolerance_deg {} must lie in (1, 90)",
                c.angle_tolerance_deg
            ));
        }
        if !(c.min_density > 0.0 && c.min_density <= 1.0) {
            return Err(format!("min_density {} must lie in (0, 1]", c.min_density));
        }
        if !c.log_eps.is_finite() {
            return Err("log_eps must be finite".into());
        }
        if !(c.min_length_px.is_finite() && c.min_length_px >= 3.0) {
            return Err(format!("min_length_px {} must be ≥ 3", c.min_length_px));
        }
        if c.max_segments == 0 {
            return Err("max_segments must be ≥ 1".into());
        }
        if !(c.sample_step_px >= 0.25 && c.sample_step_px <= 10.0) {
            return Err(format!(
                "sample_step_px {} must lie in [0.25, 10]",
                c.sample_step_px
            ));
        }
        if !(3..=10).contains(&c.profile_half_width_px) {
            return Err(format!(
                "profile_half_width_px {} must lie in 3..=10",
                c.profile_half_width_px
            ));
        }
        if !(c.side_offset_px > 0.5 && c.side_offset_px <= 10.0) {
            return Err(format!(
                "side_offset_px {} must lie in (0.5, 10]",
                c.side_offset_px
            ));
        }
        if !(c.max_sigma_px > 0.0 && c.max_sigma_px.is_finite()) {
            return Err(format!("max_sigma_px {} must be > 0", c.max_sigma_px));
        }
        Ok(())
    }
}

/// Gradient-cell states.
const NONE: u8 = 0; // under the threshold: never in a region, never aligned
const FREE: u8 = 1; // candidate, not yet in a region
const USED: u8 = 2; // taken by a region (accepted or not)
const MASKED: u8 = 3; // at or next to an invalid pixel: not counted in any rectangle

/// Number of magnitude bins of the pseudo-ordering (LSD: 1024).
const BINS: usize = 1024;

/// A rectangle approximating a region, in image pixel coordinates.
#[derive(Debug, Clone, Copy)]
struct Rect {
    /// Centre.
    cx: f64,
    cy: f64,
    /// Unit direction, oriented by polarity (bright on the right).
    dx: f64,
    dy: f64,
    /// Extents along the direction and along its right normal, from the centre.
    l0: f64,
    l1: f64,
    w0: f64,
    w1: f64,
}

impl Rect {
    fn length(&self) -> f64 {
        self.l1 - self.l0
    }
    fn width(&self) -> f64 {
        self.w1 - self.w0
    }
}

/// An edge point found by the refinement.
#[derive(Debug, Clone, Copy)]
struct EdgePoint {
    x: f64,
    y: f64,
    /// Strongest directional difference of its profile [grey levels/px].
    peak: f32,
}

/// The detector; holds its buffers, so repeated calls on images of one size do not
/// allocate after the first.
#[derive(Debug, Clone)]
pub struct LineDetector {
    cfg: LineDetectorConfig,
    /// Sobel gradient magnitude ÷ 8 per pixel (centred on it), w·h; meaningful only
    /// where the state is not `MASKED`.
    mag: Vec<f32>,
    /// Unit level-line direction per cell, x and y side by side (region growing
    /// reads both: one cache line instead of two).
    dir: Vec<[f32; 2]>,
    state: Vec<u8>,
    /// Pixels whose 3×3 neighbourhood is valid (only with a validity mask).
    pix_ok: Vec<u8>,
    /// The validity mask `pix_ok` was eroded from.
    mask_src: Vec<u8>,
    row_tmp: Vec<u8>,
    order: Vec<u32>,
    bins: Vec<u32>,
    region: Vec<u32>,
    points: Vec<EdgePoint>,
    resid: Vec<f64>,
    profile: Vec<f32>,
    segments: Vec<Segment>,
}

impl LineDetector {
    /// A detector with `cfg` (checked: see [`LineDetectorConfig::validate`]).
    pub fn new(cfg: LineDetectorConfig) -> Result<Self, String> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            mag: Vec::new(),
            dir: Vec::new(),
            state: Vec::new(),
            pix_ok: Vec::new(),
            mask_src: Vec::new(),
            row_tmp: Vec::new(),
            order: Vec::new(),
            bins: Vec::new(),
            region: Vec::new(),
            points: Vec::new(),
            resid: Vec::new(),
            profile: Vec::new(),
            segments: Vec::new(),
        })
    }

    pub fn config(&self) -> &LineDetectorConfig {
        &self.cfg
    }

    /// The segments of the `w`×`h` grey image `gray` (row-major), longest first, in
    /// its pixel coordinates. `valid` (same size, 0 = invalid, e.g. outside an
    /// undistorted image) keeps gradients at and next to invalid pixels out, so the
    /// border of valid data makes no segment. An image smaller than 8×8 or a buffer
    /// of the wrong size gives no segment.
    pub fn detect(&mut self, gray: &[u8], w: usize, h: usize, valid: Option<&[u8]>) -> &[Segment] {
        self.segments.clear();
        if w < 8 || h < 8 || gray.len() < w * h || valid.is_some_and(|m| m.len() < w * h) {
            return &self.segments;
        }
        self.prepare(gray, w, h, valid);
        self.grow_all(gray, w, h, valid.is_some());
        let segs = &mut self.segments;
        segs.sort_by(|a, b| b.length().total_cmp(&a.length()));
        segs.truncate(self.cfg.max_segments);
        &self.segments
    }

    /// Steps 1–2: gradient grid, states, pseudo-ordering.
    fn prepare(&mut self, gray: &[u8], w: usize, h: usize, valid: Option<&[u8]>) {
        let n = w * h;
        self.mag.resize(n, 0.0);
        self.dir.resize(n, [0.0; 2]);
        self.state.resize(n, MASKED);
        match valid {
            // The mask is the undistortion's, the same every frame: eroded once.
            Some(m) if self.mask_src[..] != m[..n] || self.pix_ok.len() != n => {
                self.mask_src.clear();
                self.mask_src.extend_from_slice(&m[..n]);
                erode3(m, w, h, &mut self.row_tmp, &mut self.pix_ok);
            }
            None if !self.mask_src.is_empty() || self.pix_ok.len() != n => {
                self.mask_src.clear();
                self.pix_ok.clear();
                self.pix_ok.resize(n, 1);
            }
            _ => {}
        }
        // Sobel in integers (exact), the threshold on its square: 64 = 8² for the ÷ 8.
        let thr2 = (64.0 * self.cfg.min_gradient * self.cfg.min_gradient).ceil() as i32;
        let mut max_m2 = 0i32;
        // The image's outer ring has no full 3×3 support: masked, and so never in a
        // region, which lets region growing skip bounds checks.
        self.state[..w].fill(MASKED);
        self.state[(h - 1) * w..].fill(MASKED);
        for y in 1..h - 1 {
            let r0 = &gray[(y - 1) * w..y * w];
            let r1 = &gray[y * w..(y + 1) * w];
            let r2 = &gray[(y + 1) * w..(y + 2) * w];
            let row = y * w..(y + 1) * w;
            let (st, mag) = (&mut self.state[row.clone()], &mut self.mag[row.clone()]);
            let dir = &mut self.dir[row.clone()];
            let ok = &self.pix_ok[row];
            st[0] = MASKED;
            st[w - 1] = MASKED;
            // Branch-free, so that it vectorises: every cell is written (no clearing
            // pass), under-threshold cells with a zero direction (never aligned in
            // `rect_nfa`).
            for x in 1..w - 1 {
                let f = |r: &[u8], k: usize| i32::from(r[k]);
                let gx =
                    f(r0, x + 1) - f(r0, x - 1) + 2 * (f(r1, x + 1) - f(r1, x - 1)) + f(r2, x + 1)
                        - f(r2, x - 1);
                let gy = f(r2, x - 1) - f(r0, x - 1) + 2 * (f(r2, x) - f(r0, x)) + f(r2, x + 1)
                    - f(r0, x + 1);
                let m2 = gx * gx + gy * gy;
                let on = (m2 >= thr2) & (ok[x] != 0);
                max_m2 = max_m2.max(if on { m2 } else { 0 });
                // Grey levels per pixel (÷ 8).
                let m = 0.125 * (m2 as f32).sqrt();
                let inv = if on { 0.125 / m } else { 0.0 };
                mag[x] = m;
                // Level-line direction (g.y, −g.x): the brighter side on its right.
                dir[x] = [gy as f32 * inv, -(gx as f32) * inv];
                st[x] = if ok[x] == 0 {
                    MASKED
                } else if on {
                    FREE
                } else {
                    NONE
                };
            }
        }
        let max_mag = if max_m2 >= thr2 {
            0.125 * (max_m2 as f32).sqrt()
        } else {
            0.0
        };
        // Counting sort of the candidates by magnitude bin, strongest first.
        self.bins.clear();
        self.bins.resize(BINS + 1, 0);
        self.order.clear();
        if max_mag <= 0.0 {
            return;
        }
        let k = (BINS - 1) as f32 / max_mag;
        let bin_of = |m: f32| BINS - 1 - ((m * k) as usize).min(BINS - 1);
        for (i, &s) in self.state.iter().enumerate() {
            if s == FREE {
                self.bins[bin_of(self.mag[i]) + 1] += 1;
            }
        }
        for b in 1..=BINS {
            self.bins[b] += self.bins[b - 1];
        }
        let total = self.bins[BINS] as usize;
        self.order.resize(total, 0);
        for (i, &s) in self.state.iter().enumerate() {
            if s == FREE {
                let b = bin_of(self.mag[i]);
                self.order[self.bins[b] as usize] = i as u32;
                self.bins[b] += 1;
            }
        }
    }

    /// Steps 3–6 over all seeds.
    fn grow_all(&mut self, gray: &[u8], w: usize, h: usize, masked: bool) {
        let (gw, gh) = (w, h);
        let tau = self.cfg.angle_tolerance_deg.to_radians();
        let p = tau / std::f64::consts::PI;
        let log_nt = 2.5 * ((gw as f64).log10() + (gh as f64).log10()) + 11f64.log10();
        // A region needs about min_length pixels along the edge; half of it allows
        // for the steps of a diagonal edge.
        let min_region = ((0.5 * self.cfg.min_length_px) as usize).max(4);
        for oi in 0..self.order.len() {
            let seed = self.order[oi] as usize;
            if self.state[seed] != FREE {
                continue;
            }
            self.grow(seed, gw, tau.cos() as f32);
            if self.region.len() < min_region {
                continue;
            }
            let Some(rect) = self.fit_density(seed, gw, tau, min_region) else {
                continue;
            };
            // The refined segment spans the rectangle's cells ± about one pixel.
            if rect.length() + 2.0 < self.cfg.min_length_px {
                continue;
            }
            let nfa = self.rect_nfa(&rect, gw, gh, p, log_nt);
            if nfa <= self.cfg.log_eps {
                continue;
            }
            if let Some(s) = self.refine(gray, w, h, &rect, masked) {
                self.segments.push(s);
            }
        }
    }

    /// Region growing from `seed` with tolerance cos τ = `cos_tol`, into `self.region`.
    fn grow(&mut self, seed: usize, gw: usize, cos_tol: f32) {
        self.region.clear();
        self.region.push(seed as u32);
        self.state[seed] = USED;
        let [mut sx, mut sy] = self.dir[seed];
        let (mut dx, mut dy) = (sx, sy);
        // Region cells are never on the image's outer ring (masked in `prepare`), so
        // all eight neighbours exist.
        let neighbours = [
            -(gw as isize) - 1,
            -(gw as isize),
            -(gw as isize) + 1,
            -1,
            1,
            gw as isize - 1,
            gw as isize,
            gw as isize + 1,
        ];
        let mut i = 0;
        while i < self.region.len() {
            let c = self.region[i] as usize;
            i += 1;
            for off in neighbours {
                let j = c.wrapping_add_signed(off);
                if self.state[j] != FREE {
                    continue;
                }
                let [ax, ay] = self.dir[j];
                if ax * dx + ay * dy >= cos_tol {
                    self.state[j] = USED;
                    self.region.push(j as u32);
                    sx += ax;
                    sy += ay;
                    let n = (sx * sx + sy * sy).sqrt().max(1e-12);
                    (dx, dy) = (sx / n, sy / n);
                }
            }
        }
    }

    /// The region's rectangle (step 4), with LSD's two density fixes.
    fn fit_density(&mut self, seed: usize, gw: usize, tau: f64, min_region: usize) -> Option<Rect> {
        let rect = self.region_rect(gw)?;
        if self.density(&rect) >= self.cfg.min_density {
            return Some(rect);
        }
        // Re-grow from the seed with half the tolerance (LSD derives a tolerance from
        // the angles near the seed; a fixed τ/2 does the same job more simply).
        for &c in &self.region {
            self.state[c as usize] = FREE;
        }
        self.grow(seed, gw, (0.5 * tau).cos() as f32);
        if self.region.len() < min_region {
            return None;
        }
        let mut rect = self.region_rect(gw)?;
        // Radius reduction: drop the pixels farthest from the seed until dense enough.
        let (sx, sy) = ((seed % gw) as f64, (seed / gw) as f64);
        let d2 = |c: u32| {
            let (x, y) = ((c as usize % gw) as f64, (c as usize / gw) as f64);
            (x - sx).powi(2) + (y - sy).powi(2)
        };
        let mut rad2 = self.region.iter().map(|&c| d2(c)).fold(0.0, f64::max);
        while self.density(&rect) < self.cfg.min_density {
            rad2 *= 0.75 * 0.75;
            let mut k = 0;
            for i in 0..self.region.len() {
                let c = self.region[i];
                if d2(c) <= rad2 {
                    self.region[k] = c;
                    k += 1;
                } else {
                    self.state[c as usize] = FREE;
                }
            }
            self.region.truncate(k);
            if self.region.len() < min_region {
                return None;
            }
            rect = self.region_rect(gw)?;
        }
        Some(rect)
    }

    fn density(&self, r: &Rect) -> f64 {
        // LSD's measure: cell-centre extents, the width at least one cell.
        self.region.len() as f64 / (r.length().max(1.0) * r.width().max(1.0))
    }

    /// Magnitude-weighted centroid and principal axis of the region.
    fn region_rect(&self, gw: usize) -> Option<Rect> {
        let pos = |c: u32| ((c as usize % gw) as f64, (c as usize / gw) as f64);
        // Moments about the region's first pixel in one pass (about a nearby point,
        // so the raw second moments do not cancel).
        let (ox, oy) = pos(*self.region.first()?);
        let (mut sw, mut sx, mut sy, mut dirx, mut diry) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for &c in &self.region {
            let m = self.mag[c as usize] as f64;
            let (x, y) = pos(c);
            let (x, y) = (x - ox, y - oy);
            sw += m;
            sx += m * x;
            sy += m * y;
            sxx += m * x * x;
            sxy += m * x * y;
            syy += m * y * y;
            dirx += self.dir[c as usize][0] as f64;
            diry += self.dir[c as usize][1] as f64;
        }
        if sw <= 0.0 {
            return None;
        }
        let (mx, my) = (sx / sw, sy / sw);
        let (cxx, cxy, cyy) = (sxx - sw * mx * mx, sxy - sw * mx * my, syy - sw * my * my);
        let (cx, cy) = (mx + ox, my + oy);
        let th = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
        let (mut dx, mut dy) = (th.cos(), th.sin());
        // A region thinner than it is long has a well-defined axis; a round blob's
        // axis is arbitrary, so then use the mean level-line direction.
        if (cxx - cyy).hypot(2.0 * cxy) < 1e-9 * (cxx + cyy) {
            let n = dirx.hypot(diry);
            if n <= 0.0 {
                return None;
            }
            (dx, dy) = (dirx / n, diry / n);
        }
        if dx * dirx + dy * diry < 0.0 {
            (dx, dy) = (-dx, -dy);
        }
        let (mut l0, mut l1, mut w0, mut w1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &c in &self.region {
            let (x, y) = pos(c);
            let (ex, ey) = (x - cx, y - cy);
            let l = ex * dx + ey * dy;
            let wv = -ex * dy + ey * dx;
            l0 = l0.min(l);
            l1 = l1.max(l);
            w0 = w0.min(wv);
            w1 = w1.max(wv);
        }
        Some(Rect {
            cx,
            cy,
            dx,
            dy,
            l0,
            l1,
            w0,
            w1,
        })
    }

    /// −log10 NFA of the rectangle (LSD's `rect_nfa`): larger is more meaningful.
    fn rect_nfa(&self, r: &Rect, gw: usize, gh: usize, p: f64, log_nt: f64) -> f64 {
        let cos_p = (p * std::f64::consts::PI).cos() as f32;
        let (l0, l1, w0, w1) = (r.l0 - 0.5, r.l1 + 0.5, r.w0 - 0.5, r.w1 + 0.5);
        let corners = [(l0, w0), (l0, w1), (l1, w0), (l1, w1)]
            .map(|(l, wv)| (r.cx + l * r.dx - wv * r.dy, r.cy + l * r.dy + wv * r.dx));
        // The pixel range the corners span along one axis, clipped to the image.
        let span = |coord: fn(&(f64, f64)) -> f64, size: usize| {
            let lo = corners.iter().map(coord).fold(f64::MAX, f64::min);
            let hi = corners.iter().map(coord).fold(f64::MIN, f64::max);
            (
                lo.floor().max(0.0) as usize,
                (hi.ceil() as usize).min(size - 1),
            )
        };
        let (xmin, xmax) = span(|c| c.0, gw);
        let (ymin, ymax) = span(|c| c.1, gh);
        let (dx, dy) = (r.dx as f32, r.dy as f32);
        let (mut n, mut k) = (0u64, 0u64);
        for y in ymin..=ymax {
            for x in xmin..=xmax {
                let (ex, ey) = (x as f64 - r.cx, y as f64 - r.cy);
                let l = ex * r.dx + ey * r.dy;
                let wv = -ex * r.dy + ey * r.dx;
                if l < l0 || l > l1 || wv < w0 || wv > w1 {
                    continue;
                }
                let i = y * gw + x;
                if self.state[i] == MASKED {
                    continue;
                }
                n += 1;
                if self.dir[i][0] * dx + self.dir[i][1] * dy >= cos_p {
                    k += 1;
                }
            }
        }
        nfa(n, k, p, log_nt)
    }

    /// Step 6: the sub-pixel segment along `r`, or `None` if the edge does not hold.
    fn refine(
        &mut self,
        gray: &[u8],
        w: usize,
        h: usize,
        r: &Rect,
        masked: bool,
    ) -> Option<Segment> {
        let m = self.cfg.profile_half_width_px;
        self.profile.resize(2 * m + 1, 0.0);
        // Pass 1 along the rectangle's axis, one pixel beyond its ends.
        let (mut ox, mut oy, mut dx, mut dy) = (r.cx, r.cy, r.dx, r.dy);
        let (mut s0, mut s1) = (r.l0 - 1.0, r.l1 + 1.0);
        let mut fit = None;
        for _pass in 0..2 {
            self.sample_edge(gray, w, h, masked, (ox, oy), (dx, dy), (s0, s1));
            let f = self.fit_line()?;
            (ox, oy, dx, dy) = (f.0, f.1, f.2, f.3);
            // The next pass samples the fitted line between the extreme inliers.
            (s0, s1) = (f.4 - 1.0, f.5 + 1.0);
            fit = Some(f);
        }
        let (ox, oy, dx, dy, t0, t1, sigma) = fit?;
        let len = t1 - t0;
        if len < self.cfg.min_length_px || sigma > self.cfg.max_sigma_px {
            return None;
        }
        let (a, b) = ((ox + t0 * dx, oy + t0 * dy), (ox + t1 * dx, oy + t1 * dy));
        // Side grey levels and contrast over the inliers.
        let (nx, ny) = (-dy, dx);
        let so = self.cfg.side_offset_px;
        let (mut gl, mut gr, mut gc, mut cnt) = (0.0f64, 0.0f64, 0.0f64, 0usize);
        for p in &self.points {
            let (lx, ly) = (p.x - so * nx, p.y - so * ny);
            let (rx, ry) = (p.x + so * nx, p.y + so * ny);
            if let (Some(vl), Some(vr)) = (
                bilinear(gray, None, w, h, lx, ly),
                bilinear(gray, None, w, h, rx, ry),
            ) {
                gl += vl as f64;
                gr += vr as f64;
                gc += p.peak as f64;
                cnt += 1;
            }
        }
        if cnt == 0 {
            return None;
        }
        let c = cnt as f64;
        Some(Segment {
            a: nalgebra::Vector2::new(a.0, a.1),
            b: nalgebra::Vector2::new(b.0, b.1),
            contrast: (gc / c) as f32,
            left: (gl / c) as f32,
            right: (gr / c) as f32,
            sigma_px: sigma as f32,
        })
    }

    /// Edge points along the line `o + s·d`, s ∈ [s0, s1], into `self.points`.
    #[allow(clippy::too_many_arguments)]
    fn sample_edge(
        &mut self,
        gray: &[u8],
        w: usize,
        h: usize,
        masked: bool,
        o: (f64, f64),
        d: (f64, f64),
        (s0, s1): (f64, f64),
    ) {
        self.points.clear();
        let m = self.cfg.profile_half_width_px;
        let step = self.cfg.sample_step_px;
        let (nx, ny) = (-d.1, d.0);
        let ns = ((s1 - s0) / step).floor().max(0.0) as usize + 1;
        // No weaker than the threshold of region pixels (a 2×2 gradient of g is a
        // 1-px difference of about g).
        let min_peak = 0.5 * self.cfg.min_gradient;
        let mask = masked.then_some(&self.pix_ok[..]);
        for i in 0..ns {
            let s = s0 + i as f64 * step;
            let (qx, qy) = (o.0 + s * d.0, o.1 + s * d.1);
            let mut inside = true;
            for j in 0..=2 * m {
                let t = j as f64 - m as f64;
                match bilinear(gray, mask, w, h, qx + t * nx, qy + t * ny) {
                    Some(v) => self.profile[j] = v,
                    None => {
                        inside = false;
                        break;
                    }
                }
            }
            if !inside {
                continue;
            }
            // Differences D_j = I(t_{j+1}) − I(t_j) at t_j + ½; positive towards bright.
            let pr = &self.profile;
            let nd = 2 * m;
            let (mut jb, mut best) = (0usize, f32::MIN);
            for j in 0..nd {
                let dj = pr[j + 1] - pr[j];
                if dj > best {
                    best = dj;
                    jb = j;
                }
            }
            // The centroid window ±2 must lie inside the profile.
            if best < min_peak || jb < 2 || jb + 2 >= nd {
                continue;
            }
            let (mut sd, mut std_) = (0.0f64, 0.0f64);
            for j in jb - 2..=jb + 2 {
                let dj = (pr[j + 1] - pr[j]) as f64;
                sd += dj;
                std_ += dj * (j as f64 - m as f64 + 0.5);
            }
            if sd <= 0.0 {
                continue;
            }
            let t = std_ / sd;
            // A step edge's centroid lies inside its window; outside it, the
            // differences change sign (a thin line, not an edge) and the ratio is
            // meaningless (it reached thousands of pixels).
            let lo = jb as f64 - m as f64 - 1.5;
            if !(t >= lo && t <= lo + 4.0) {
                continue;
            }
            self.points.push(EdgePoint {
                x: qx + t * nx,
                y: qy + t * ny,
                peak: best,
            });
        }
        // Samples past an end of the edge or across a crossing edge are weak.
        if self.points.len() >= 3 {
            self.resid.clear();
            self.resid.extend(self.points.iter().map(|p| p.peak as f64));
            let med = median(&mut self.resid);
            let floor = 0.5 * med;
            self.points.retain(|p| p.peak as f64 >= floor);
        }
    }

    /// Total-least-squares line through `self.points` with two rounds of MAD outlier
    /// rejection (dropped points are removed). Returns (origin x, y, unit direction
    /// x, y — kept on the side of the previous direction by construction of the
    /// samples —, extreme inlier projections t0, t1, RMS residual).
    #[allow(clippy::type_complexity)]
    fn fit_line(&mut self) -> Option<(f64, f64, f64, f64, f64, f64, f64)> {
        // Orientation reference: the sampling direction (first → last point).
        let (first, last) = (*self.points.first()?, *self.points.last()?);
        let (rx, ry) = (last.x - first.x, last.y - first.y);
        let mut out = None;
        for round in 0..3 {
            let n = self.points.len();
            if n < 5 {
                return None;
            }
            let (mut mx, mut my) = (0.0, 0.0);
            for p in &self.points {
                mx += p.x;
                my += p.y;
            }
            mx /= n as f64;
            my /= n as f64;
            let (mut cxx, mut cxy, mut cyy) = (0.0, 0.0, 0.0);
            for p in &self.points {
                let (ex, ey) = (p.x - mx, p.y - my);
                cxx += ex * ex;
                cxy += ex * ey;
                cyy += ey * ey;
            }
            let th = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
            let (mut dx, mut dy) = (th.cos(), th.sin());
            if dx * rx + dy * ry < 0.0 {
                (dx, dy) = (-dx, -dy);
            }
            let (nx, ny) = (-dy, dx);
            self.resid.clear();
            self.resid.extend(
                self.points
                    .iter()
                    .map(|p| ((p.x - mx) * nx + (p.y - my) * ny).abs()),
            );
            let rms = (self.resid.iter().map(|r| r * r).sum::<f64>() / n as f64).sqrt();
            let (mut t0, mut t1) = (f64::MAX, f64::MIN);
            for p in &self.points {
                let t = (p.x - mx) * dx + (p.y - my) * dy;
                t0 = t0.min(t);
                t1 = t1.max(t);
            }
            out = Some((mx, my, dx, dy, t0, t1, rms));
            if round == 2 {
                break;
            }
            let mut r = std::mem::take(&mut self.resid);
            let mad = 1.4826 * median(&mut r);
            // The floor keeps an exact edge's points when the scatter is ~0.
            let lim = (2.5 * mad).max(0.1);
            let mut k = 0;
            for i in 0..self.points.len() {
                let p = self.points[i];
                if ((p.x - mx) * nx + (p.y - my) * ny).abs() <= lim {
                    self.points[k] = p;
                    k += 1;
                }
            }
            self.points.truncate(k);
            self.resid = r;
            if k == n {
                break;
            }
        }
        out
    }
}

/// Bilinear sample at (x, y) (pixel centres at integers), `None` outside the image
/// or where `mask` (if any) is 0 at the top-left tap.
fn bilinear(img: &[u8], mask: Option<&[u8]>, w: usize, h: usize, x: f64, y: f64) -> Option<f32> {
    if !(x >= 0.0 && y >= 0.0) {
        return None;
    }
    let (x0, y0) = (x as usize, y as usize);
    if x0 + 1 >= w || y0 + 1 >= h {
        return None;
    }
    let i = y0 * w + x0;
    if mask.is_some_and(|m| m[i] == 0) {
        return None;
    }
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let (a, b, c, d) = (
        img[i] as f32,
        img[i + 1] as f32,
        img[i + w] as f32,
        img[i + w + 1] as f32,
    );
    let top = a + fx * (b - a);
    let bot = c + fx * (d - c);
    Some(top + fy * (bot - top))
}

/// Median (reorders `v`); 0 for an empty slice.
fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let k = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(k, f64::total_cmp);
    *m
}

/// `out` = 1 where every pixel of the 3×3 neighbourhood of `mask` is non-zero (a
/// pixel on the image edge counts as valid there: only data validity matters).
fn erode3(mask: &[u8], w: usize, h: usize, tmp: &mut Vec<u8>, out: &mut Vec<u8>) {
    tmp.clear();
    tmp.extend(mask[..w * h].iter().map(|&v| u8::from(v != 0)));
    out.clear();
    out.resize(w * h, 0);
    // Horizontal pass into `out`, vertical pass back into `tmp`, then swap.
    for (r, o) in tmp.chunks_exact(w).zip(out.chunks_exact_mut(w)) {
        o[0] = r[0] & r[1.min(w - 1)];
        o[w - 1] = r[w - 1] & r[w.saturating_sub(2)];
        for x in 1..w - 1 {
            o[x] = r[x - 1] & r[x] & r[x + 1];
        }
    }
    tmp.copy_from_slice(out);
    for y in 0..h {
        let (lo, hi) = (y.saturating_sub(1), (y + 1).min(h - 1));
        let o = &mut out[y * w..(y + 1) * w];
        let (a, b, c) = (
            &tmp[lo * w..lo * w + w],
            &tmp[y * w..y * w + w],
            &tmp[hi * w..hi * w + w],
        );
        for x in 0..w {
            o[x] = a[x] & b[x] & c[x];
        }
    }
}

/// −log10 of LSD's number of false alarms: −log10(N_tests · P[Bin(n, p) ≥ k]), with
/// log10 N_tests = `log_nt`. The tail is summed in log space relative to its first
/// term, so very significant rectangles do not underflow.
fn nfa(n: u64, k: u64, p: f64, log_nt: f64) -> f64 {
    if n == 0 || k == 0 {
        return -log_nt;
    }
    if n == k {
        return -log_nt - n as f64 * p.log10();
    }
    let (nf, kf) = (n as f64, k as f64);
    let ln_first = ln_gamma(nf + 1.0) - ln_gamma(kf + 1.0) - ln_gamma(nf - kf + 1.0)
        + kf * p.ln()
        + (nf - kf) * (1.0 - p).ln();
    // Terms i > k relative to the first: ratio (n−i+1)/i · p/(1−p), decreasing.
    let q = p / (1.0 - p);
    let (mut rel, mut sum) = (1.0f64, 1.0f64);
    for i in (k + 1)..=n {
        rel *= (n - i + 1) as f64 / i as f64 * q;
        sum += rel;
        if rel < 1e-10 * sum {
            break;
        }
    }
    let log_tail = (ln_first + sum.ln()) / std::f64::consts::LN_10;
    -log_tail.min(0.0) - log_nt
}

fn ln_gamma(x: f64) -> f64 {
    statrs::function::gamma::ln_gamma(x)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::Vector2;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// Renders a convex polygon (vertices in order, either winding) of grey `inside`
    /// on `outside`, area-sampled (16×16 sub-samples where a pixel meets an edge), plus
    /// Gaussian noise of σ `noise` grey levels.
    pub(crate) fn render_polygon(
        w: usize,
        h: usize,
        poly: &[Vector2<f64>],
        inside: f64,
        outside: f64,
        noise: f64,
        seed: u64,
    ) -> Vec<u8> {
        let n = poly.len();
        let centroid = poly.iter().sum::<Vector2<f64>>() / n as f64;
        // Inward unit normals and offsets: inside ⟺ nᵢ·p − cᵢ ≥ 0 for all i.
        let planes: Vec<(Vector2<f64>, f64)> = (0..n)
            .map(|i| {
                let (a, b) = (poly[i], poly[(i + 1) % n]);
                let d = (b - a).normalize();
                let mut nrm = Vector2::new(-d.y, d.x);
                if nrm.dot(&(centroid - a)) < 0.0 {
                    nrm = -nrm;
                }
                (nrm, nrm.dot(&a))
            })
            .collect();
        render(w, h, noise, seed, inside, outside, |p| {
            planes
                .iter()
                .map(|(nrm, c)| nrm.dot(p) - c)
                .fold(f64::MAX, f64::min)
        })
    }

    /// Area-samples the region `sd(p) ≥ 0` (`sd` a signed distance, px) as `inside`.
    pub(crate) fn render(
        w: usize,
        h: usize,
        noise: f64,
        seed: u64,
        inside: f64,
        outside: f64,
        sd: impl Fn(&Vector2<f64>) -> f64,
    ) -> Vec<u8> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let normal = Normal::new(0.0, noise.max(1e-12)).unwrap();
        let mut img = vec![0u8; w * h];
        const S: usize = 16;
        for y in 0..h {
            for x in 0..w {
                let c = Vector2::new(x as f64, y as f64);
                let d = sd(&c);
                let cov = if d > 1.0 {
                    1.0
                } else if d < -1.0 {
                    0.0
                } else {
                    let mut k = 0;
                    for j in 0..S {
                        for i in 0..S {
                            let o = Vector2::new(
                                (i as f64 + 0.5) / S as f64 - 0.5,
                                (j as f64 + 0.5) / S as f64 - 0.5,
                            );
                            if sd(&(c + o)) >= 0.0 {
                                k += 1;
                            }
                        }
                    }
                    k as f64 / (S * S) as f64
                };
                let mut v = outside + (inside - outside) * cov;
                if noise > 0.0 {
                    v += normal.sample(&mut rng);
                }
                img[y * w + x] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
        img
    }

    fn detector() -> LineDetector {
        LineDetector::new(LineDetectorConfig::default()).unwrap()
    }

    /// Signed distance of `p` from the line through `a`, `b`.
    fn dist(a: &Vector2<f64>, b: &Vector2<f64>, p: &Vector2<f64>) -> f64 {
        let d = (b - a).normalize();
        (p - a).perp(&d)
    }

    /// For every polygon edge, the detected segment lying along it: returns the worst
    /// endpoint distance from the true line [px] and the worst direction error [deg];
    /// checks polarity (the bright interior on the right walking a → b).
    fn check_polygon(segs: &[Segment], poly: &[Vector2<f64>], bright_inside: bool) -> (f64, f64) {
        let n = poly.len();
        let centroid = poly.iter().sum::<Vector2<f64>>() / n as f64;
        let (mut worst_d, mut worst_a) = (0.0f64, 0.0f64);
        for i in 0..n {
            let (p, q) = (poly[i], poly[(i + 1) % n]);
            let s = segs
                .iter()
                .filter(|s| dist(&p, &q, &s.a).abs() < 1.0 && dist(&p, &q, &s.b).abs() < 1.0)
                .max_by(|a, b| a.length().total_cmp(&b.length()))
                .unwrap_or_else(|| panic!("edge {i} not found in {segs:?}"));
            assert!(
                s.length() > 0.8 * (q - p).norm() - 8.0,
                "edge {i}: {} of {}",
                s.length(),
                (q - p).norm()
            );
            worst_d = worst_d
                .max(dist(&p, &q, &s.a).abs())
                .max(dist(&p, &q, &s.b).abs());
            let d = s.direction();
            let right = Vector2::new(-d.y, d.x);
            let interior_right = right.dot(&(centroid - s.midpoint())) > 0.0;
            assert_eq!(interior_right, bright_inside, "polarity of edge {i}");
            assert!(
                s.right > s.left + 20.0,
                "grey levels {} {}",
                s.left,
                s.right
            );
            let true_d = (q - p).normalize();
            let ang = true_d.perp(&d).asin().abs().to_degrees();
            worst_a = worst_a.max(ang);
        }
        (worst_d, worst_a)
    }

    fn quad(cx: f64, cy: f64, a: f64, b: f64, rot: f64) -> Vec<Vector2<f64>> {
        let (c, s) = (rot.cos(), rot.sin());
        [(-a, -b), (a, -b), (a, b), (-a, b)]
            .iter()
            .map(|&(x, y)| Vector2::new(cx + c * x - s * y, cy + s * x + c * y))
            .collect()
    }

    #[test]
    fn noiseless_polygon_edges_are_sub_pixel_exact_with_polarity() {
        let (w, h) = (240, 200);
        let mut det = detector();
        for (k, rot) in [0.0f64, 0.3, 17f64.to_radians(), 1.1]
            .into_iter()
            .enumerate()
        {
            let poly = quad(120.37, 98.81, 70.0, 45.0, rot);
            for (inside, outside, bright) in [(190.0, 40.0, true), (40.0, 190.0, false)] {
                let img = render_polygon(w, h, &poly, inside, outside, 0.0, k as u64);
                let segs = det.detect(&img, w, h, None).to_vec();
                let (d, a) = check_polygon(&segs, &poly, bright);
                eprintln!("noiseless rot {rot:.3}: worst endpoint {d:.4} px, angle {a:.4}°");
                assert!(d <= 0.02, "rot {rot}: endpoint distance {d} px");
                assert!(a <= 0.02, "rot {rot}: angle error {a}°");
                assert!(segs.len() <= 6, "{} segments", segs.len());
            }
        }
    }

    #[test]
    fn noisy_polygon_edges_stay_within_a_tenth_of_a_pixel() {
        let (w, h) = (240, 200);
        let mut det = detector();
        let mut worst = 0.0f64;
        for seed in 0..4u64 {
            let rot = 0.2 + 0.4 * seed as f64;
            let poly = quad(119.6, 101.2, 75.0, 50.0, rot);
            let img = render_polygon(w, h, &poly, 170.0, 70.0, 2.0, seed);
            let segs = det.detect(&img, w, h, None).to_vec();
            let (d, a) = check_polygon(&segs, &poly, true);
            eprintln!("σ 2 seed {seed}: worst endpoint {d:.4} px, angle {a:.4}°");
            assert!(a <= 0.1, "angle error {a}°");
            worst = worst.max(d);
            for s in &segs {
                assert!(s.sigma_px < 0.3, "sigma {}", s.sigma_px);
            }
        }
        assert!(worst <= 0.06, "endpoint distance {worst} px");
    }

    #[test]
    fn pure_noise_gives_no_segment() {
        let (w, h) = (320, 240);
        let mut det = detector();
        let mut total = 0;
        for seed in 0..3 {
            let img = render(w, h, 10.0, 100 + seed, 128.0, 128.0, |_| -1.0);
            total += det.detect(&img, w, h, None).len();
        }
        assert_eq!(total, 0);
    }

    #[test]
    fn invalid_pixels_make_no_border_segments() {
        let (w, h) = (200, 160);
        // Valid data (uniform grey + noise) inside a disc, 0 outside, as a remapped
        // image's border looks.
        let c = Vector2::new(97.3, 81.6);
        let img = render(w, h, 1.5, 7, 150.0, 0.0, |p| 70.0 - (p - c).norm());
        let mask: Vec<u8> = (0..w * h)
            .map(|i| {
                let p = Vector2::new((i % w) as f64, (i / w) as f64);
                // Pixels partly covered are invalid too (the remap marks any pixel
                // whose source is not fully inside).
                u8::from(70.0 - (p - c).norm() > 1.0)
            })
            .collect();
        // A straight border instead of the disc is found without the mask...
        let half = render(w, h, 1.5, 7, 150.0, 0.0, |p| p.x - 60.3);
        let mask_half: Vec<u8> = (0..w * h)
            .map(|i| u8::from((i % w) as f64 > 61.3))
            .collect();
        let mut det = detector();
        assert!(!det.detect(&half, w, h, None).is_empty());
        // ...and neither the straight nor the curved border with it.
        assert!(det.detect(&half, w, h, Some(&mask_half)).is_empty());
        assert!(det.detect(&img, w, h, Some(&mask)).is_empty());
    }

    #[test]
    fn a_ridge_gives_no_edge_point_off_the_profile() {
        // Columns: dark, a one-pixel bright ridge (or not), then a slightly brighter
        // plateau. Across the ridge the differences rise and fall: their sum over the
        // centroid window is small and positive, and the ratio once put "edge points"
        // many pixels off the line (hundreds on real frames), which wrecked the fit.
        let (w, h) = (40, 30);
        let image = |ridge: u8| -> Vec<u8> {
            (0..w * h)
                .map(|i| match i % w {
                    x if x < 20 => 10,
                    20 => ridge,
                    _ => 22,
                })
                .collect()
        };
        let mut det = detector();
        det.profile
            .resize(2 * det.cfg.profile_half_width_px + 1, 0.0);
        let m = det.cfg.profile_half_width_px as f64;
        // Sampling down the column x = 19.7, the profile running along +x.
        let mut points = |img: &[u8]| {
            det.sample_edge(img, w, h, false, (19.7, 5.0), (0.0, -1.0), (-20.0, 0.0));
            det.points.iter().map(|p| p.x).collect::<Vec<_>>()
        };
        // The plain step: its edge points, at the step (x = 19.5).
        let step = points(&image(22));
        assert!(step.len() >= 15, "{step:?}");
        assert!(step.iter().all(|x| (x - 19.5).abs() < 0.05), "{step:?}");
        for x in points(&image(200)) {
            assert!(
                (x - 19.7).abs() <= m,
                "edge point at x {x}, off the profile"
            );
        }
    }

    #[test]
    fn config_round_trips_and_validates() {
        let c = LineDetectorConfig::default();
        assert!(c.validate().is_ok());
        let s = toml::to_string(&c).unwrap();
        let back: LineDetectorConfig = toml::from_str(&s).unwrap();
        assert_eq!(back, c);
        let bad = LineDetectorConfig {
            min_length_px: 1.0,
            ..c
        };
        assert!(bad.validate().is_err());
        assert!(LineDetector::new(bad).is_err());
    }

    #[test]
    fn nfa_matches_a_direct_binomial_tail() {
        // P[Bin(20, 1/8) ≥ 10], summed directly.
        let (n, k, p) = (20u64, 10u64, 0.125f64);
        let mut tail = 0.0;
        for i in k..=n {
            let c = (ln_gamma(n as f64 + 1.0)
                - ln_gamma(i as f64 + 1.0)
                - ln_gamma((n - i) as f64 + 1.0))
            .exp();
            tail += c * p.powi(i as i32) * (1.0 - p).powi((n - i) as i32);
        }
        assert!((nfa(n, k, p, 0.0) + tail.log10()).abs() < 1e-9);
        // Huge rectangles do not underflow.
        assert!(nfa(5000, 4000, p, 10.0).is_finite());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// A straight edge at a random position and angle, with σ 1 noise, is found
        /// across the image within 0.1 px and 0.1°, with its polarity.
        #[test]
        fn random_edges_are_recovered(
            ang in 0.0f64..std::f64::consts::TAU,
            off in -20.0f64..20.0,
            contrast in 30.0f64..150.0,
            seed in 0u64..1000,
        ) {
            let (w, h) = (160usize, 120usize);
            let c = Vector2::new(79.5 + off * 0.3, 59.5 + off);
            let nrm = Vector2::new(ang.cos(), ang.sin());
            // Bright where nrm·(p − c) ≥ 0.
            let img = render(w, h, 1.0, seed, 60.0 + contrast, 60.0, |p| nrm.dot(&(p - c)));
            let mut det = detector();
            let segs = det.detect(&img, w, h, None);
            let s = segs.first().copied();
            prop_assert!(s.is_some(), "no segment");
            let s = s.unwrap();
            prop_assert!(s.length() > 60.0, "length {}", s.length());
            let da = nrm.dot(&(s.a - c));
            let db = nrm.dot(&(s.b - c));
            prop_assert!(da.abs() < 0.1 && db.abs() < 0.1, "distances {da} {db}");
            let d = s.direction();
            // The bright side (along nrm) is on the right of a → b.
            prop_assert!(Vector2::new(-d.y, d.x).dot(&nrm) > 0.999_998);
        }
    }
}
