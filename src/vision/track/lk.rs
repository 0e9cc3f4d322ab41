//! Image pyramid and pyramidal Lucas–Kanade (Bouguet's formulation, as OpenCV's
//! `calcOpticalFlowPyrLK`): template and gradients from the previous image, Gauss–
//! Newton on the 2-D translation at each level from the coarsest down, the flow
//! doubled between levels, bilinear sub-pixel sampling.
//!
//! Written here rather than wrapping kornia-imgproc 0.2's `calc_optical_flow_pyr_lk`.
//! Measured on this machine (one rayon thread, release, 1300×1030 f32 image pair,
//! 1000 points, 4 levels): its `build_lk_precomputed` takes 48–53 ms (it allocates
//! both pyramids and both gradient pyramids anew on every call) and the tracking
//! 25 ms, 75 ms in all without the backward pass, against a ~20 ms budget for
//! demosaic + detection + tracking; its window is fixed at 21×21 and it cannot keep
//! its buffers between frames. This one keeps its pyramids (no allocation after the
//! first frame), computes template gradients only inside the windows (no gradient
//! pyramid) and samples with weights fixed per window.

/// A Gaussian pyramid of f32 images; level `l` pixel (x, y) is level-0 pixel
/// (2ˡx, 2ˡy) (the 3-tap binomial below is centred on the even samples).
#[derive(Debug, Default, Clone)]
pub struct Pyramid {
    levels: Vec<Level>,
    row: Vec<f32>,
}

#[derive(Debug, Default, Clone)]
pub struct Level {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Level {
    #[inline]
    fn row(&self, y: usize) -> &[f32] {
        &self.data[y * self.width..(y + 1) * self.width]
    }
}

impl Pyramid {
    /// Rebuilds the pyramid from an 8-bit image (`levels` ≥ 1 levels, level 0 the
    /// image itself), reusing the buffers.
    pub fn build(&mut self, image: &[u8], width: usize, height: usize, levels: usize) {
        let levels = levels.max(1);
        self.levels.resize_with(levels, Level::default);
        let l0 = &mut self.levels[0];
        l0.width = width;
        l0.height = height;
        l0.data.clear();
        l0.data
            .extend(image[..width * height].iter().map(|&v| v as f32));
        for l in 1..levels {
            let (done, rest) = self.levels.split_at_mut(l);
            downsample(&done[l - 1], &mut rest[0], &mut self.row);
        }
    }

    pub fn levels(&self) -> &[Level] {
        &self.levels
    }

    pub fn level0(&self) -> &Level {
        &self.levels[0]
    }
}

/// Halves `src` into `dst` with the separable kernel [1 2 1]/4 evaluated at the
/// even samples (borders replicated): dst(x, y) ≈ src(2x, 2y) smoothed.
fn downsample(src: &Level, dst: &mut Level, tmp: &mut Vec<f32>) {
    let (w, h) = (src.width, src.height);
    let (dw, dh) = (w.div_ceil(2), h.div_ceil(2));
    dst.width = dw;
    dst.height = dh;
    dst.data.clear();
    dst.data.resize(dw * dh, 0.0);
    tmp.clear();
    tmp.resize(w + 2, 0.0);
    if w == 0 || h == 0 {
        return;
    }
    for y in 0..dh {
        let yc = 2 * y;
        let (r0, r1, r2) = (
            src.row(yc.saturating_sub(1)),
            src.row(yc),
            src.row((yc + 1).min(h - 1)),
        );
        // tmp[x + 1] = vertical sum at column x; replicated at both ends.
        for (t, ((a, b), c)) in tmp[1..w + 1].iter_mut().zip(r0.iter().zip(r1).zip(r2)) {
            *t = a + 2.0 * b + c;
        }
        tmp[0] = tmp[1];
        tmp[w + 1] = tmp[w];
        let out = &mut dst.data[y * dw..(y + 1) * dw];
        for (x, o) in out.iter_mut().enumerate() {
            let i = 2 * x + 1;
            *o = (tmp[i - 1] + 2.0 * tmp[i] + tmp[i + 1]) * (1.0 / 16.0);
        }
    }
}

/// Lucas–Kanade parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LkParams {
    /// Window half-size r: the window is (2r+1)² pixels at every level.
    pub half_window: usize,
    /// Gauss–Newton iterations per level at most.
    pub max_iterations: usize,
    /// Stop a level when the update is below this [level pixels].
    pub epsilon_px: f32,
    /// Minimum eigenvalue of the window's gradient matrix divided by the window
    /// area [(DN/px)²]; below it the window is too flat to track. 0.1 is what
    /// OpenCV's default `minEigThreshold` = 1e-4 amounts to in these units (its
    /// Scharr derivatives are ×32 and its matrix is scaled by 2⁻²⁰).
    pub min_eigen: f32,
}

impl Default for LkParams {
    fn default() -> Self {
        Self {
            half_window: 7,
            max_iterations: 20,
            epsilon_px: 0.01,
            min_eigen: 0.1,
        }
    }
}

/// Scratch buffers for one point (sized on first use).
#[derive(Debug, Default, Clone)]
pub struct LkScratch {
    patch: Vec<f32>,
    tmpl: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
    cur: Vec<f32>,
}

/// Why a point was not tracked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LkFailure {
    /// The window is too flat (minimum eigenvalue below [`LkParams::min_eigen`]).
    Flat,
    /// The window left the image.
    OutOfImage,
}

/// Samples the (n×n) window with top-left at (x0, y0) (real coordinates) of
/// `img` bilinearly into `out`. Where the window needs pixels outside the image
/// it is sampled with clamped coordinates when `clamp` is set (coarse levels) and
/// refused otherwise (returns false).
#[inline]
fn sample_window(img: &Level, x0: f32, y0: f32, n: usize, out: &mut [f32], clamp: bool) -> bool {
    let (fx, fy) = (x0.floor(), y0.floor());
    let (ax, ay) = (x0 - fx, y0 - fy);
    let w00 = (1.0 - ax) * (1.0 - ay);
    let w01 = ax * (1.0 - ay);
    let w10 = (1.0 - ax) * ay;
    let w11 = ax * ay;
    if !(fx.is_finite() && fy.is_finite()) {
        return false;
    }
    let inside =
        fx >= 0.0 && fy >= 0.0 && (fx as usize) + n < img.width && (fy as usize) + n < img.height;
    if inside {
        let (ix, iy) = (fx as usize, fy as usize);
        // Four shifted slices of equal length: no bounds checks in the loop, so it
        // vectorises (same operations in the same order as the clamped path).
        for (j, o) in out.chunks_exact_mut(n).take(n).enumerate() {
            let r0 = &img.row(iy + j)[ix..ix + n + 1];
            let r1 = &img.row(iy + j + 1)[ix..ix + n + 1];
            let (a0, a1, b0, b1) = (&r0[..n], &r0[1..], &r1[..n], &r1[1..]);
            for ((((v, &p00), &p01), &p10), &p11) in o.iter_mut().zip(a0).zip(a1).zip(b0).zip(b1) {
                *v = w00 * p00 + w01 * p01 + w10 * p10 + w11 * p11;
            }
        }
        return true;
    }
    // The window's centre must still lie in the image.
    let half = (n / 2) as f32;
    let (cx, cy) = (x0 + half, y0 + half);
    if !clamp || cx < 0.0 || cy < 0.0 || cx > (img.width - 1) as f32 || cy > (img.height - 1) as f32
    {
        return false;
    }
    let (mx, my) = ((img.width - 1) as i64, (img.height - 1) as i64);
    let (ix, iy) = (fx as i64, fy as i64);
    for (j, o) in out.chunks_exact_mut(n).take(n).enumerate() {
        let y_0 = (iy + j as i64).clamp(0, my) as usize;
        let y_1 = (iy + j as i64 + 1).clamp(0, my) as usize;
        let (r0, r1) = (img.row(y_0), img.row(y_1));
        for (i, v) in o.iter_mut().enumerate() {
            let x_0 = (ix + i as i64).clamp(0, mx) as usize;
            let x_1 = (ix + i as i64 + 1).clamp(0, mx) as usize;
            *v = w00 * r0[x_0] + w01 * r0[x_1] + w10 * r1[x_0] + w11 * r1[x_1];
        }
    }
    true
}

/// Σ (t − c)·gx and Σ (t − c)·gy, in eight lanes so that the sums vectorise.
#[inline]
fn mismatch(t: &[f32], c: &[f32], gx: &[f32], gy: &[f32]) -> (f32, f32) {
    const L: usize = 8;
    let (mut ax, mut ay) = ([0.0f32; L], [0.0f32; L]);
    let m = t.len().min(c.len()).min(gx.len()).min(gy.len());
    let full = m / L * L;
    // Fixed-size chunks: the lane loop compiles to packed arithmetic.
    let (t8, _) = t[..full].as_chunks::<L>();
    let (c8, _) = c[..full].as_chunks::<L>();
    let (x8, _) = gx[..full].as_chunks::<L>();
    let (y8, _) = gy[..full].as_chunks::<L>();
    for (((tc, cc), xc), yc) in t8.iter().zip(c8).zip(x8).zip(y8) {
        for l in 0..L {
            let e = tc[l] - cc[l];
            ax[l] += e * xc[l];
            ay[l] += e * yc[l];
        }
    }
    let (mut bx, mut by) = (ax.iter().sum::<f32>(), ay.iter().sum::<f32>());
    for k in full..m {
        let e = t[k] - c[k];
        bx += e * gx[k];
        by += e * gy[k];
    }
    (bx, by)
}

/// Tracks `p_prev` (level-0 pixels) from `prev` into `next`, starting from the
/// guess `p_guess`; returns the level-0 position in `next`.
pub fn track_point(
    prev: &Pyramid,
    next: &Pyramid,
    p_prev: [f32; 2],
    p_guess: [f32; 2],
    params: &LkParams,
    s: &mut LkScratch,
) -> Result<[f32; 2], LkFailure> {
    let r = params.half_window.max(1);
    let n = 2 * r + 1;
    let np = n + 2; // template with a one-pixel apron for the gradients
    s.patch.resize(np * np, 0.0);
    s.tmpl.resize(n * n, 0.0);
    s.gx.resize(n * n, 0.0);
    s.gy.resize(n * n, 0.0);
    s.cur.resize(n * n, 0.0);
    let nlev = prev.levels.len().min(next.levels.len());
    let top = nlev - 1;
    let sc = 1.0 / (1u32 << top) as f32;
    // Flow at the current level [level pixels].
    let mut g = [(p_guess[0] - p_prev[0]) * sc, (p_guess[1] - p_prev[1]) * sc];
    let area = (n * n) as f32;
    for l in (0..nlev).rev() {
        let scale = 1.0 / (1u32 << l) as f32;
        let (px, py) = (p_prev[0] * scale, p_prev[1] * scale);
        let (pl, nl) = (&prev.levels[l], &next.levels[l]);
        if !sample_window(
            pl,
            px - (r + 1) as f32,
            py - (r + 1) as f32,
            np,
            &mut s.patch,
            l > 0,
        ) {
            return Err(LkFailure::OutOfImage);
        }
        // Template and Scharr gradients (÷32: DN per level pixel).
        // Per row: the gradients over shifted slices (vectorises), then the sums
        // of the gradient matrix in the original order (bit-identical results).
        let (mut gxx, mut gxy, mut gyy) = (0.0f32, 0.0f32, 0.0f32);
        for j in 0..n {
            let (a, b, c) = (
                &s.patch[j * np..(j + 1) * np],
                &s.patch[(j + 1) * np..(j + 2) * np],
                &s.patch[(j + 2) * np..(j + 3) * np],
            );
            let row = j * n..(j + 1) * n;
            s.tmpl[row.clone()].copy_from_slice(&b[1..n + 1]);
            let (gx, gy) = (&mut s.gx[row.clone()], &mut s.gy[row]);
            let (gx, gy) = (&mut gx[..n], &mut gy[..n]);
            let (a0, a1, a2) = (&a[..n], &a[1..n + 1], &a[2..n + 2]);
            let (b0, b2) = (&b[..n], &b[2..n + 2]);
            let (c0, c1, c2) = (&c[..n], &c[1..n + 1], &c[2..n + 2]);
            for (i, (x, y)) in gx.iter_mut().zip(gy.iter_mut()).enumerate() {
                *x = (3.0 * (a2[i] - a0[i]) + 10.0 * (b2[i] - b0[i]) + 3.0 * (c2[i] - c0[i]))
                    * (1.0 / 32.0);
                *y = (3.0 * (c0[i] - a0[i]) + 10.0 * (c1[i] - a1[i]) + 3.0 * (c2[i] - a2[i]))
                    * (1.0 / 32.0);
            }
            for (&dx, &dy) in gx.iter().zip(gy.iter()) {
                gxx += dx * dx;
                gxy += dx * dy;
                gyy += dy * dy;
            }
        }
        let half = 0.5 * (gxx - gyy);
        let min_eig = 0.5 * (gxx + gyy) - (half * half + gxy * gxy).sqrt();
        // A window that is flat only at a coarse level (fine texture smoothed
        // away) keeps the coarser estimate; at full resolution it is refused.
        let flat = min_eig < params.min_eigen * area;
        if flat && l == 0 {
            return Err(LkFailure::Flat);
        }
        let det = gxx * gyy - gxy * gxy;
        let inv = 1.0 / det;
        let iterations = if flat {
            0
        } else {
            params.max_iterations.max(1)
        };
        for _ in 0..iterations {
            let (qx, qy) = (px + g[0], py + g[1]);
            if !sample_window(nl, qx - r as f32, qy - r as f32, n, &mut s.cur, l > 0) {
                return Err(LkFailure::OutOfImage);
            }
            let (bx, by) = mismatch(&s.tmpl, &s.cur, &s.gx, &s.gy);
            let dx = inv * (gyy * bx - gxy * by);
            let dy = inv * (gxx * by - gxy * bx);
            g[0] += dx;
            g[1] += dy;
            if dx * dx + dy * dy < params.epsilon_px * params.epsilon_px {
                break;
            }
        }
        if l > 0 {
            g[0] *= 2.0;
            g[1] *= 2.0;
        }
    }
    Ok([p_prev[0] + g[0], p_prev[1] + g[1]])
}
