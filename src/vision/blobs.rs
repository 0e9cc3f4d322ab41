//! Dark circular blobs of a calibration target: Otsu threshold, 8-connected
//! components, sub-pixel centres from grey-level moments, and the ordering of the
//! blobs into the target's R × C grid.
//!
//! Written here rather than taken from a crate: the repository has no image-
//! processing dependency (kornia-rs 0.2 has thresholding but no component
//! labelling with moments), and the calibration needs grey-level (anti-aliasing-
//! aware) moments with a locally estimated white level, which generic blob
//! detectors do not give.

use nalgebra::{Matrix2, Vector2};

/// A dark blob: area-weighted moments of `(white − I)/(white − black)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Centroid [px].
    pub centre: Vector2<f64>,
    /// Area [px²] (sum of the coverage weights).
    pub area_px: f64,
    /// Second central moments [px²] (for a filled ellipse with semi-axes a, b the
    /// eigenvalues are a²/4 and b²/4).
    pub cov: Matrix2<f64>,
}

/// Detection limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlobParams {
    /// Area range of accepted components [px²].
    pub min_area_px: f64,
    pub max_area_px: f64,
    /// Accepted range of area / (4π·√det cov) (1 for a filled ellipse).
    pub min_fill: f64,
    pub max_fill: f64,
    /// Margin around each component's bounding box for the moments [px].
    pub margin_px: usize,
}

impl Default for BlobParams {
    fn default() -> Self {
        Self {
            min_area_px: 12.0,
            max_area_px: 1e6,
            min_fill: 0.85,
            max_fill: 1.15,
            margin_px: 3,
        }
    }
}

/// Otsu's threshold of an 8-bit image: the level maximising the between-class
/// variance; returns (threshold, dark-class mean, bright-class mean). Pixels `< t`
/// are dark.
pub fn otsu(img: &[u8]) -> (u8, f64, f64) {
    let mut hist = [0u64; 256];
    for &p in img {
        hist[p as usize] += 1;
    }
    let total = img.len() as f64;
    let sum_all: f64 = hist
        .iter()
        .enumerate()
        .map(|(i, &n)| i as f64 * n as f64)
        .sum();
    let (mut best, mut best_t) = (-1.0, 128usize);
    let (mut w0, mut s0) = (0.0, 0.0);
    for t in 1..256 {
        w0 += hist[t - 1] as f64;
        s0 += (t - 1) as f64 * hist[t - 1] as f64;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (s0 / w0, (sum_all - s0) / w1);
        let between = w0 * w1 * (m0 - m1).powi(2);
        if between > best {
            best = between;
            best_t = t;
        }
    }
    let (mut n0, mut a0, mut n1, mut a1) = (0.0, 0.0, 0.0, 0.0);
    for (i, &n) in hist.iter().enumerate() {
        if i < best_t {
            n0 += n as f64;
            a0 += i as f64 * n as f64;
        } else {
            n1 += n as f64;
            a1 += i as f64 * n as f64;
        }
    }
    (best_t as u8, a0 / n0.max(1.0), a1 / n1.max(1.0))
}

/// Detects dark blobs in a grey image (`width × height`, row-major). Components
/// touching the image border are dropped. The black level is the median of all
/// dark pixels, the white level of each blob the mean over the one-pixel ring just
/// outside its box (box = bounding box + `margin_px`), so the weights are unbiased
/// under noise (they are not clamped).
pub fn detect_dark_blobs(img: &[u8], width: usize, height: usize, p: &BlobParams) -> Vec<Blob> {
    let (w, h) = (width, height);
    if img.len() < w * h || w < 3 || h < 3 {
        return Vec::new();
    }
    let (thr, _, _) = otsu(&img[..w * h]);
    let dark = |i: usize| img[i] < thr;
    let mut dark_hist = [0u64; 256];
    for &v in &img[..w * h] {
        if v < thr {
            dark_hist[v as usize] += 1;
        }
    }
    let n_dark: u64 = dark_hist.iter().sum();
    let mut acc = 0;
    let mut black = 0.0;
    for (i, &n) in dark_hist.iter().enumerate() {
        acc += n;
        if 2 * acc >= n_dark {
            black = i as f64;
            break;
        }
    }
    // 8-connected labelling by an explicit stack (flood fill).
    let mut label = vec![0u32; w * h];
    let mut comps: Vec<(usize, usize, usize, usize, usize)> = Vec::new(); // x0 y0 x1 y1 n
    let mut stack = Vec::new();
    for start in 0..w * h {
        if label[start] != 0 || !dark(start) {
            continue;
        }
        let id = comps.len() as u32 + 1;
        label[start] = id;
        stack.push(start);
        let (mut x0, mut y0, mut x1, mut y1, mut n) = (w, h, 0, 0, 0);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            n += 1;
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if label[j] == 0 && dark(j) {
                        label[j] = id;
                        stack.push(j);
                    }
                }
            }
        }
        comps.push((x0, y0, x1, y1, n));
    }
    let m = p.margin_px;
    let mut out = Vec::new();
    for (k, &(x0, y0, x1, y1, n)) in comps.iter().enumerate() {
        let id = k as u32 + 1;
        if (n as f64) < 0.5 * p.min_area_px || (n as f64) > p.max_area_px {
            continue;
        }
        // The box with its ring must stay inside the image.
        if x0 < m + 1 || y0 < m + 1 || x1 + m + 1 >= w || y1 + m + 1 >= h {
            continue;
        }
        let (bx0, by0, bx1, by1) = (x0 - m, y0 - m, x1 + m, y1 + m);
        let (mut ring_sum, mut ring_n) = (0.0, 0.0);
        for y in by0 - 1..=by1 + 1 {
            for x in bx0 - 1..=bx1 + 1 {
                if x == bx0 - 1 || x == bx1 + 1 || y == by0 - 1 || y == by1 + 1 {
                    let i = y * w + x;
                    if label[i] == 0 {
                        ring_sum += f64::from(img[i]);
                        ring_n += 1.0;
                    }
                }
            }
        }
        if ring_n < 4.0 {
            continue;
        }
        let white = ring_sum / ring_n;
        let contrast = white - black;
        if contrast < 10.0 {
            continue;
        }
        let (mut m0, mut mx, mut my) = (0.0, 0.0, 0.0);
        let (mut mxx, mut mxy, mut myy) = (0.0, 0.0, 0.0);
        let mut foreign = false;
        for y in by0..=by1 {
            for x in bx0..=bx1 {
                let i = y * w + x;
                if label[i] != 0 && label[i] != id {
                    foreign = true;
                    continue;
                }
                let wt = (white - f64::from(img[i])) / contrast;
                // Coordinates relative to the box corner keep the sums well scaled.
                let (fx, fy) = ((x - bx0) as f64, (y - by0) as f64);
                m0 += wt;
                mx += wt * fx;
                my += wt * fy;
                mxx += wt * fx * fx;
                mxy += wt * fx * fy;
                myy += wt * fy * fy;
            }
        }
        if foreign || m0 < p.min_area_px || m0 > p.max_area_px {
            continue;
        }
        let (cx, cy) = (mx / m0, my / m0);
        let cov = Matrix2::new(
            mxx / m0 - cx * cx,
            mxy / m0 - cx * cy,
            mxy / m0 - cx * cy,
            myy / m0 - cy * cy,
        );
        let det = cov.determinant();
        if det <= 0.0 {
            continue;
        }
        let fill = m0 / (4.0 * std::f64::consts::PI * det.sqrt());
        if !(p.min_fill..=p.max_fill).contains(&fill) {
            continue;
        }
        out.push(Blob {
            centre: Vector2::new(bx0 as f64 + cx, by0 as f64 + cy),
            area_px: m0,
            cov,
        });
    }
    out
}

/// Why blobs could not be ordered into the grid.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GridError {
    #[error("{found} blobs, fewer than the {needed} of the grid")]
    TooFew { found: usize, needed: usize },
    #[error("the blob neighbourhood is not a grid: {0}")]
    NotAGrid(&'static str),
    #[error("grew {4} nodes spanning {0} × {1}, not the {2} × {3} grid")]
    WrongSize(usize, usize, usize, usize, usize),
}

/// Orders blobs into the `rows × cols` grid; returns blob indices row-major
/// (index = row·cols + col).
///
/// Method (robust to perspective and to strong lens distortion, which only bend
/// the grid smoothly): start at the blob nearest the median position, take its
/// four nearest neighbours as two opposite pairs (the local grid axes), then grow
/// breadth-first: from a placed blob, predict each neighbour at ± the local axis
/// vector, accept the nearest blob within 0.3 of the axis length, and carry the
/// measured displacement forward as that node's local axis. The grown lattice
/// must have extents {rows, cols}; the axis with `cols` nodes is the target X.
///
/// Orientation: the target seen from its front keeps its handedness, so X × Y
/// must point into the image (u right, v down: `x_u·y_v − x_v·y_u > 0`); the row
/// order is flipped if not. A circle grid is still symmetric under a 180° turn
/// (and a 90° turn if rows = cols); of these labellings the one whose (0, 0) blob
/// is nearest the image's top-left corner (smallest u + v) is chosen. The
/// symmetry only changes the per-view target pose, never the intrinsics.
pub fn order_grid(
    centres: &[Vector2<f64>],
    rows: usize,
    cols: usize,
) -> Result<Vec<usize>, GridError> {
    let needed = rows * cols;
    if centres.len() < needed || needed < 4 || rows < 2 || cols < 2 {
        return Err(GridError::TooFew {
            found: centres.len(),
            needed,
        });
    }
    let nearest_to = |q: Vector2<f64>| -> (usize, f64) {
        centres
            .iter()
            .enumerate()
            .map(|(i, c)| (i, (c - q).norm()))
            .fold((0, f64::MAX), |a, b| if b.1 < a.1 { b } else { a })
    };
    let median = |f: fn(&Vector2<f64>) -> f64| {
        let mut v: Vec<f64> = centres.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let seed = nearest_to(Vector2::new(median(|c| c.x), median(|c| c.y))).0;
    // Local lattice basis at the seed (Lagrange-reduced): among its eight nearest
    // neighbours, opposite pairs (d, −d') of similar length give axis candidates
    // (d − d')/2; a is the shortest, b the shortest not parallel to a. Averaging
    // the pair cancels the first-order perspective change of the spacing.
    let mut nb: Vec<(usize, f64)> = centres
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != seed)
        .map(|(i, c)| (i, (c - centres[seed]).norm()))
        .collect();
    nb.sort_by(|a, b| a.1.total_cmp(&b.1));
    let d: Vec<Vector2<f64>> = nb
        .iter()
        .take(8)
        .map(|(i, _)| centres[*i] - centres[seed])
        .collect();
    let cosang = |a: &Vector2<f64>, b: &Vector2<f64>| a.dot(b) / (a.norm() * b.norm());
    let mut axes: Vec<Vector2<f64>> = Vec::new();
    for i in 0..d.len() {
        for j in i + 1..d.len() {
            let ratio = d[i].norm() / d[j].norm();
            if cosang(&d[i], &d[j]) < -0.9 && (0.7..1.43).contains(&ratio) {
                axes.push(0.5 * (d[i] - d[j]));
            }
        }
    }
    axes.sort_by(|a, b| a.norm().total_cmp(&b.norm()));
    let a0 = *axes.first().ok_or(GridError::NotAGrid(
        "no opposite neighbour pair at the seed",
    ))?;
    let b0 = *axes
        .iter()
        .find(|b| cosang(&a0, b).abs() < 0.7)
        .ok_or(GridError::NotAGrid("the seed's neighbours are collinear"))?;
    // BFS over lattice coordinates.
    use std::collections::{HashMap, VecDeque};
    let mut at: HashMap<(i64, i64), usize> = HashMap::new();
    let mut coord: Vec<Option<(i64, i64)>> = vec![None; centres.len()];
    at.insert((0, 0), seed);
    coord[seed] = Some((0, 0));
    let mut queue = VecDeque::new();
    queue.push_back(seed);
    // Distance of each blob to its nearest other blob (the smaller local spacing).
    let nn_dist = |i: usize| {
        centres
            .iter()
            .enumerate()
            .filter(|(k, _)| *k != i)
            .map(|(_, c)| (c - centres[i]).norm())
            .fold(f64::MAX, f64::min)
    };
    while let Some(i) = queue.pop_front() {
        let Some((ci, cj)) = coord[i] else { continue };
        let tol_base = nn_dist(i);
        for (di, dj) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
            let key = (ci + di, cj + dj);
            if at.contains_key(&key) {
                continue;
            }
            let get = |k: (i64, i64)| at.get(&k).map(|&n| centres[n]);
            let p0 = centres[i];
            // Predict the neighbour: quadratic or linear extrapolation along the
            // same grid line, else the step of an adjacent parallel line, else the
            // seed's axis.
            let pred = match (get((ci - di, cj - dj)), get((ci - 2 * di, cj - 2 * dj))) {
                (Some(p1), Some(p2)) => 3.0 * p0 - 3.0 * p1 + p2,
                (Some(p1), None) => 2.0 * p0 - p1,
                _ => [(dj, di), (-dj, -di)]
                    .iter()
                    .find_map(|&(si, sj)| {
                        let q0 = get((ci + si, cj + sj))?;
                        let q1 = get((ci + si + di, cj + sj + dj))?;
                        Some(p0 + (q1 - q0))
                    })
                    .unwrap_or(p0 + a0 * di as f64 + b0 * dj as f64),
            };
            let (k, dist) = nearest_to(pred);
            if dist > 0.3 * tol_base.min((pred - p0).norm()) {
                continue;
            }
            if coord[k].is_some() {
                // A poor prediction reached a placed blob: no link here.
                continue;
            }
            at.insert(key, k);
            coord[k] = Some(key);
            queue.push_back(k);
        }
    }
    let (imin, imax) = at.keys().fold((i64::MAX, i64::MIN), |(lo, hi), k| {
        (lo.min(k.0), hi.max(k.0))
    });
    let (jmin, jmax) = at.keys().fold((i64::MAX, i64::MIN), |(lo, hi), k| {
        (lo.min(k.1), hi.max(k.1))
    });
    let (ni, nj) = ((imax - imin + 1) as usize, (jmax - jmin + 1) as usize);
    if at.len() != needed || !((ni == cols && nj == rows) || (ni == rows && nj == cols)) {
        return Err(GridError::WrongSize(
            nj.min(ni),
            ni.max(nj),
            rows,
            cols,
            at.len(),
        ));
    }
    // (row, col) of lattice node (i, j): first with i along X when it has `cols`
    // nodes (if rows = cols, i is X).
    let i_is_x = ni == cols;
    let mut grid = vec![0usize; needed];
    for (&(i, j), &k) in &at {
        let (x, y) = ((i - imin) as usize, (j - jmin) as usize);
        let (r, c) = if i_is_x { (y, x) } else { (x, y) };
        grid[r * cols + c] = k;
    }
    let pos = |g: &[usize], r: usize, c: usize| centres[g[r * cols + c]];
    // Handedness: X × Y into the image.
    let ex = pos(&grid, 0, 1) - pos(&grid, 0, 0);
    let ey = pos(&grid, 1, 0) - pos(&grid, 0, 0);
    if ex.x * ey.y - ex.y * ey.x < 0.0 {
        let flipped: Vec<usize> = (0..needed)
            .map(|n| grid[(rows - 1 - n / cols) * cols + n % cols])
            .collect();
        grid = flipped;
    }
    // Symmetric labellings: identity, 180°, and 90°/270° if square.
    let rot180: Vec<usize> = (0..needed).map(|n| grid[needed - 1 - n]).collect();
    let mut candidates = vec![grid, rot180];
    if rows == cols {
        let g = &candidates[0];
        // 90°: new (r, c) = old (n−1−c, r), a rotation (keeps handedness).
        let rot90: Vec<usize> = (0..needed)
            .map(|n| g[(rows - 1 - n % cols) * cols + n / cols])
            .collect();
        let rot270: Vec<usize> = (0..needed).map(|n| rot90[needed - 1 - n]).collect();
        candidates.push(rot90);
        candidates.push(rot270);
    }
    candidates
        .into_iter()
        .min_by(|a, b| {
            let s = |g: &[usize]| centres[g[0]].x + centres[g[0]].y;
            s(a).total_cmp(&s(b))
        })
        .ok_or(GridError::NotAGrid("no labelling"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Grid of points under a projective map (tilted-plane homography) with roll.
    fn projected_grid(rows: usize, cols: usize, roll: f64, tilt: f64) -> Vec<Vector2<f64>> {
        let mut pts = Vec::new();
        for r in 0..rows {
            for c in 0..cols {
                let (x, y) = (c as f64 - 0.5 * cols as f64, r as f64 - 0.5 * rows as f64);
                let (xr, yr) = (
                    x * roll.cos() - y * roll.sin(),
                    x * roll.sin() + y * roll.cos(),
                );
                let z = 20.0 + tilt * xr;
                pts.push(Vector2::new(400.0 + 900.0 * xr / z, 300.0 + 900.0 * yr / z));
            }
        }
        pts
    }

    #[test]
    fn otsu_splits_a_bimodal_image() {
        let mut img = vec![30u8; 500];
        img.extend(vec![220u8; 1500]);
        let (t, lo, hi) = otsu(&img);
        assert!(t > 30 && t <= 220, "{t}");
        assert_eq!((lo, hi), (30.0, 220.0));
    }

    proptest! {
        #[test]
        fn order_grid_recovers_a_shuffled_perspective_grid(
            roll in -0.6f64..0.6, tilt in -0.6f64..0.6, seed in 0u64..1000
        ) {
            let (rows, cols) = (5, 7);
            let truth = projected_grid(rows, cols, roll, tilt);
            // Shuffle deterministically.
            let mut idx: Vec<usize> = (0..truth.len()).collect();
            let mut s = seed;
            for i in (1..idx.len()).rev() {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                idx.swap(i, (s >> 33) as usize % (i + 1));
            }
            let shuffled: Vec<Vector2<f64>> = idx.iter().map(|&i| truth[i]).collect();
            let order = order_grid(&shuffled, rows, cols).unwrap();
            // Same labelling as the truth (its (0,0) is the top-left-most corner) or
            // its 180° turn when the roll makes the far corner smaller in u + v.
            let labels: Vec<usize> = order.iter().map(|&k| idx[k]).collect();
            let ident: Vec<usize> = (0..rows * cols).collect();
            let turned: Vec<usize> = ident.iter().rev().copied().collect();
            prop_assert!(labels == ident || labels == turned, "{:?}", labels);
            let first = shuffled[order[0]];
            let last = shuffled[order[rows * cols - 1]];
            prop_assert!(first.x + first.y <= last.x + last.y);
        }
    }

    #[test]
    fn a_mirrored_or_incomplete_grid_is_handled() {
        let pts = projected_grid(4, 6, 0.1, 0.2);
        // Mirror image (v → −v): the ordering flips rows to keep X × Y positive.
        let mirrored: Vec<Vector2<f64>> =
            pts.iter().map(|p| Vector2::new(p.x, 600.0 - p.y)).collect();
        let order = order_grid(&mirrored, 4, 6).unwrap();
        let ex = mirrored[order[1]] - mirrored[order[0]];
        let ey = mirrored[order[6]] - mirrored[order[0]];
        assert!(ex.x * ey.y - ex.y * ey.x > 0.0);
        // Wrong size and missing blobs are errors.
        assert!(matches!(
            order_grid(&pts, 5, 6),
            Err(GridError::TooFew { .. })
        ));
        assert!(matches!(
            order_grid(&pts, 3, 8),
            Err(GridError::WrongSize(..))
        ));
        let mut holes = pts.clone();
        holes.remove(8);
        holes.push(Vector2::new(5000.0, 5000.0));
        assert!(order_grid(&holes, 4, 6).is_err());
    }
}
