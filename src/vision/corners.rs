//! Shi–Tomasi "good features to track" (Shi & Tomasi 1994; the behaviour of OpenCV's
//! `goodFeaturesToTrack`): the minimum eigenvalue of the gradient structure tensor
//! summed over a small window, a quality threshold relative to the strongest
//! response, 3×3 non-maximum suppression and a greedy minimum-distance filter in
//! order of decreasing response.
//!
//! Written here rather than taken from a crate: `imageproc` offers FAST and Harris-
//! style responses but not this min-eigenvalue detector with OpenCV's selection
//! rules, and kornia-rs's feature module targets its own tensor types; the detector
//! is ~100 lines and the acceptance criterion is defined in exactly these terms.

/// Gray image from an 8-bit Bayer RGGB mosaic (row 0: R G …, row 1: G B …).
///
/// Each output pixel (u, v) is the mean of the 2×2 mosaic window with top-left
/// (u, v) — every such window holds one R, two G and one B sample, so this is
/// (R + 2G + B)/4 at full resolution, centred at (u + ½, v + ½). The last row and
/// column reuse the window one pixel up/left. `gray` is resized to `width·height`.
pub fn bayer_rggb_to_gray(mosaic: &[u8], width: usize, height: usize, gray: &mut Vec<f32>) {
    gray.clear();
    gray.resize(width * height, 0.0);
    if width < 2 || height < 2 || mosaic.len() < width * height {
        return;
    }
    for v in 0..height {
        let v0 = v.min(height - 2);
        let (r0, r1) = (&mosaic[v0 * width..], &mosaic[(v0 + 1) * width..]);
        for u in 0..width {
            let u0 = u.min(width - 2);
            let s = r0[u0] as f32 + r0[u0 + 1] as f32 + r1[u0] as f32 + r1[u0 + 1] as f32;
            gray[v * width + u] = 0.25 * s;
        }
    }
}

/// 8-bit gray image from an 8-bit Bayer RGGB mosaic: the same 2×2-window mean as
/// [`bayer_rggb_to_gray`] ((R + 2G + B)/4, centred at (u + ½, v + ½)), rounded to
/// the nearest integer, for the tracker. `gray` is resized to `width·height`.
///
/// Not kornia-imgproc's Bayer conversion: that interpolates full RGB (three
/// planes) which the tracker would then reduce to gray again; this is one pass
/// and the window mean is exactly the luminance the detector was tuned on.
pub fn bayer_rggb_to_gray_u8(mosaic: &[u8], width: usize, height: usize, gray: &mut Vec<u8>) {
    gray.clear();
    gray.resize(width * height, 0);
    if width < 2 || height < 2 || mosaic.len() < width * height {
        return;
    }
    for v in 0..height {
        let v0 = v.min(height - 2);
        let (r0, r1) = (
            &mosaic[v0 * width..(v0 + 1) * width],
            &mosaic[(v0 + 1) * width..(v0 + 2) * width],
        );
        let out = &mut gray[v * width..(v + 1) * width];
        for (u, o) in out[..width - 1].iter_mut().enumerate() {
            let s = r0[u] as u16 + r0[u + 1] as u16 + r1[u] as u16 + r1[u + 1] as u16;
            *o = ((s + 2) >> 2) as u8;
        }
        out[width - 1] = out[width - 2];
    }
}

/// Half-resolution grey from an RGGB mosaic: each 2×2 quad (R, G, G, B) becomes one
/// pixel, (R + 2G + B)/4 rounded, centred at sensor (2u + ½, 2v + ½). The same
/// luminance as [`bayer_rggb_to_gray_u8`] at even positions, a quarter of the pixels
/// and no interpolation. `gray` is resized to `(width/2)·(height/2)`.
pub fn bayer_rggb_to_gray_half(mosaic: &[u8], width: usize, height: usize, gray: &mut Vec<u8>) {
    gray_half(mosaic, width, height, gray);
}

/// Half-resolution grey by 2×2 box averaging (rounded): output pixel (u, v) is the
/// mean of input pixels 2u…2u+1 × 2v…2v+1, centred at input (2u + ½, 2v + ½). For
/// an RGGB mosaic this is [`bayer_rggb_to_gray_half`].
pub fn gray_half(input: &[u8], width: usize, height: usize, out: &mut Vec<u8>) {
    let (w2, h2) = (width / 2, height / 2);
    out.clear();
    out.resize(w2 * h2, 0);
    if input.len() < width * height {
        return;
    }
    for v in 0..h2 {
        let r0 = &input[2 * v * width..(2 * v + 1) * width];
        let r1 = &input[(2 * v + 1) * width..(2 * v + 2) * width];
        for (u, o) in out[v * w2..(v + 1) * w2].iter_mut().enumerate() {
            let s =
                r0[2 * u] as u16 + r0[2 * u + 1] as u16 + r1[2 * u] as u16 + r1[2 * u + 1] as u16;
            *o = ((s + 2) >> 2) as u8;
        }
    }
}

/// Selection parameters (OpenCV names).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoodFeatures {
    /// Keep at most this many corners (0: no limit).
    pub max_corners: usize,
    /// Minimum response as a fraction of the strongest one.
    pub quality_level: f64,
    /// Minimum Euclidean distance between kept corners [pixels].
    pub min_distance: f64,
    /// Structure-tensor window edge (odd: 3 or 5).
    pub block_size: usize,
}

impl Default for GoodFeatures {
    fn default() -> Self {
        Self {
            max_corners: 0,
            quality_level: 0.01,
            min_distance: 10.0,
            block_size: 3,
        }
    }
}

/// A detected corner at integer pixel position with its min-eigenvalue response.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corner {
    pub x: f32,
    pub y: f32,
    pub response: f32,
}

/// Detector with reusable buffers.
#[derive(Debug, Default)]
pub struct ShiTomasi {
    ixx: Vec<f32>,
    iyy: Vec<f32>,
    ixy: Vec<f32>,
    tmp: Vec<f32>,
    resp: Vec<f32>,
    cand: Vec<(f32, u32)>,
    grid: Vec<Vec<u32>>,
}

impl ShiTomasi {
    pub fn new() -> Self {
        Self::default()
    }

    /// Corners of a gray image (`width·height` samples), strongest first.
    pub fn detect(
        &mut self,
        gray: &[f32],
        width: usize,
        height: usize,
        p: &GoodFeatures,
    ) -> Vec<Corner> {
        let n = width * height;
        let mut out = Vec::new();
        if width < 5 || height < 5 || gray.len() < n {
            return out;
        }
        for b in [
            &mut self.ixx,
            &mut self.iyy,
            &mut self.ixy,
            &mut self.tmp,
            &mut self.resp,
        ] {
            b.clear();
            b.resize(n, 0.0);
        }
        // Sobel gradients (÷8), zero on the one-pixel border.
        for y in 1..height - 1 {
            for x in 1..width - 1 {
                let i = y * width + x;
                let g =
                    |dx: isize, dy: isize| gray[(i as isize + dy * width as isize + dx) as usize];
                let gx =
                    (g(1, -1) + 2.0 * g(1, 0) + g(1, 1) - g(-1, -1) - 2.0 * g(-1, 0) - g(-1, 1))
                        * 0.125;
                let gy =
                    (g(-1, 1) + 2.0 * g(0, 1) + g(1, 1) - g(-1, -1) - 2.0 * g(0, -1) - g(1, -1))
                        * 0.125;
                self.ixx[i] = gx * gx;
                self.iyy[i] = gy * gy;
                self.ixy[i] = gx * gy;
            }
        }
        let r = (p.block_size.max(1) / 2) as isize;
        for buf in [&mut self.ixx, &mut self.iyy, &mut self.ixy] {
            box_sum(buf, &mut self.tmp, width, height, r);
        }
        let margin = (r + 2) as usize;
        let mut max_r = 0.0f32;
        for y in margin..height.saturating_sub(margin) {
            for x in margin..width.saturating_sub(margin) {
                let i = y * width + x;
                let (a, b, c) = (self.ixx[i], self.ixy[i], self.iyy[i]);
                let half = 0.5 * (a - c);
                let l = 0.5 * (a + c) - (half * half + b * b).sqrt();
                self.resp[i] = l;
                max_r = max_r.max(l);
            }
        }
        if max_r <= 0.0 {
            return out;
        }
        let thr = (p.quality_level as f32 * max_r).max(f32::MIN_POSITIVE);
        self.cand.clear();
        for y in margin..height.saturating_sub(margin) {
            for x in margin..width.saturating_sub(margin) {
                let i = y * width + x;
                let v = self.resp[i];
                if v < thr {
                    continue;
                }
                // 3×3 local maximum (ties: keep the first in raster order).
                let mut is_max = true;
                'nb: for dy in -1isize..=1 {
                    for dx in -1isize..=1 {
                        if dx == 0 && dy == 0 {
                            continue;
                        }
                        let j = (i as isize + dy * width as isize + dx) as usize;
                        let w = self.resp[j];
                        if w > v || (w == v && j < i) {
                            is_max = false;
                            break 'nb;
                        }
                    }
                }
                if is_max {
                    self.cand.push((v, i as u32));
                }
            }
        }
        self.cand
            .sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        // Greedy minimum distance with a grid of cell = min_distance.
        let md = p.min_distance.max(0.0);
        let cell = md.max(1.0);
        let (gw, gh) = (
            ((width as f64) / cell).ceil() as usize,
            ((height as f64) / cell).ceil() as usize,
        );
        self.grid.resize(gw * gh, Vec::new());
        for g in &mut self.grid {
            g.clear();
        }
        let md2 = (md * md) as f32;
        for &(v, i) in &self.cand {
            let (x, y) = ((i as usize % width) as f32, (i as usize / width) as f32);
            let (cx, cy) = ((x as f64 / cell) as usize, (y as f64 / cell) as usize);
            let mut ok = true;
            'g: for gy in cy.saturating_sub(1)..=(cy + 1).min(gh - 1) {
                for gx in cx.saturating_sub(1)..=(cx + 1).min(gw - 1) {
                    for &k in &self.grid[gy * gw + gx] {
                        let c: &Corner = &out[k as usize];
                        let (dx, dy) = (c.x - x, c.y - y);
                        if dx * dx + dy * dy < md2 {
                            ok = false;
                            break 'g;
                        }
                    }
                }
            }
            if ok {
                self.grid[cy * gw + cx].push(out.len() as u32);
                out.push(Corner { x, y, response: v });
                if p.max_corners > 0 && out.len() >= p.max_corners {
                    break;
                }
            }
        }
        out
    }
}

/// In-place (2r+1)×(2r+1) box sum, zero outside the image (separable).
fn box_sum(buf: &mut [f32], tmp: &mut [f32], w: usize, h: usize, r: isize) {
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for d in -r..=r {
                let xx = x as isize + d;
                if xx >= 0 && (xx as usize) < w {
                    s += buf[y * w + xx as usize];
                }
            }
            tmp[y * w + x] = s;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for d in -r..=r {
                let yy = y as isize + d;
                if yy >= 0 && (yy as usize) < h {
                    s += tmp[yy as usize * w + x];
                }
            }
            buf[y * w + x] = s;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checkerboard(w: usize, h: usize, sq: usize) -> Vec<f32> {
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                if ((x / sq) + (y / sq)).is_multiple_of(2) {
                    200.0
                } else {
                    30.0
                }
            })
            .collect()
    }

    #[test]
    fn checkerboard_corners_are_found_where_expected() {
        let (w, h, sq) = (200, 160, 20);
        let img = checkerboard(w, h, sq);
        let mut st = ShiTomasi::new();
        for block_size in [3, 5] {
            let p = GoodFeatures {
                block_size,
                ..Default::default()
            };
            let c = st.detect(&img, w, h, &p);
            // Interior corners: (w/sq − 1)·(h/sq − 1) = 9·7.
            assert_eq!(c.len(), 63, "block {block_size}");
            for k in &c {
                // Corners lie between pixels sq·i − 1 and sq·i.
                let ex = ((k.x + 0.5) / sq as f32).round() * sq as f32 - 0.5;
                let ey = ((k.y + 0.5) / sq as f32).round() * sq as f32 - 0.5;
                // The response is flat over block_size − 1 pixels around an ideal
                // corner; the first pixel of the plateau wins the tie.
                let tol = (block_size / 2) as f32;
                assert!((k.x - ex).abs() <= tol && (k.y - ey).abs() <= tol, "{k:?}");
            }
        }
        // Limits and ordering.
        let c = st.detect(
            &img,
            w,
            h,
            &GoodFeatures {
                max_corners: 10,
                ..Default::default()
            },
        );
        assert_eq!(c.len(), 10);
        assert!(c.windows(2).all(|p| p[0].response >= p[1].response));
        // min_distance larger than the square suppresses neighbours.
        let c = st.detect(
            &img,
            w,
            h,
            &GoodFeatures {
                min_distance: 30.0,
                ..Default::default()
            },
        );
        assert!(c.len() < 63 && c.len() >= 16, "{}", c.len());
    }

    #[test]
    fn flat_and_edge_images_have_no_corners() {
        let (w, h) = (64, 48);
        let mut st = ShiTomasi::new();
        let flat = vec![100.0; w * h];
        assert!(st.detect(&flat, w, h, &GoodFeatures::default()).is_empty());
        let edge: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 30 { 10.0 } else { 200.0 })
            .collect();
        assert!(st.detect(&edge, w, h, &GoodFeatures::default()).is_empty());
        assert!(st.detect(&[], 0, 0, &GoodFeatures::default()).is_empty());
    }

    #[test]
    fn demosaic_u8_matches_the_f32_version_rounded() {
        let (w, h) = (9, 7);
        let m: Vec<u8> = (0..w * h).map(|i| ((i * 37 + 11) % 256) as u8).collect();
        let (mut g, mut gu) = (Vec::new(), Vec::new());
        bayer_rggb_to_gray(&m, w, h, &mut g);
        bayer_rggb_to_gray_u8(&m, w, h, &mut gu);
        assert_eq!(gu.len(), w * h);
        for (a, b) in g.iter().zip(&gu) {
            assert!((a - *b as f32).abs() <= 0.5, "{a} vs {b}");
        }
    }

    #[test]
    fn demosaic_averages_each_2x2_window() {
        // R=100, G=50, B=0 everywhere → gray (100 + 2·50 + 0)/4 = 50.
        let (w, h) = (6, 4);
        let m: Vec<u8> = (0..w * h)
            .map(|i| match ((i / w) % 2, (i % w) % 2) {
                (0, 0) => 100,
                (1, 1) => 0,
                _ => 50,
            })
            .collect();
        let mut g = Vec::new();
        bayer_rggb_to_gray(&m, w, h, &mut g);
        assert_eq!(g.len(), w * h);
        assert!(g.iter().all(|&x| (x - 50.0).abs() < 1e-6));
    }
}
