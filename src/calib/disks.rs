//! Sub-pixel centres of the dark control-point disks on a tape mark's bright
//! stripe, searched in a window around a predicted position.
//!
//! Not [`crate::vision::blobs::detect_dark_blobs`]: that thresholds the whole
//! image (Otsu) and takes the white level on a box ring, which on a road scene puts
//! the asphalt into the dark class and the ring partly off the stripe. Here the
//! window's own levels set the threshold (the disk is darker than the asphalt, the
//! stripe brighter), the disk must be a component enclosed by the stripe, and the
//! white level is the mean of a ring of stripe pixels around the component, so
//! the grey-level moments `Σ (white − I)·x / Σ (white − I)` over the component and
//! its anti-aliased edge are unbiased.

use nalgebra::Vector2;

/// A detected disk.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disk {
    /// Centroid in the image's pixel coordinates [px].
    pub centre: Vector2<f64>,
    /// Area [px²] (sum of the darkness weights).
    pub area_px: f64,
    /// Stripe level minus disk level [grey levels].
    pub contrast: f64,
}

/// Pixels within Chebyshev distance `r` of `mask` (separable max filter).
fn dilate(mask: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    let mut tmp = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            tmp[y * w + x] = (a..=b).any(|xx| mask[y * w + xx]);
        }
    }
    let mut out = vec![false; w * h];
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            out[y * w + x] = (a..=b).any(|yy| tmp[yy * w + x]);
        }
    }
    out
}

/// Finds the dark disk nearest `predicted` within `half_window` pixels in the
/// grey image `img` (`width × height`, row-major). `None` when there is no dark
/// component enclosed by bright stripe pixels there.
pub fn find_disk(
    img: &[f32],
    width: usize,
    height: usize,
    predicted: Vector2<f64>,
    half_window: usize,
) -> Option<Disk> {
    // The window, clipped to the image (components touching its edge are refused).
    let hw = half_window as i64;
    let (cu, cv) = (predicted.x.round() as i64, predicted.y.round() as i64);
    let (u0, v0) = ((cu - hw).max(0), (cv - hw).max(0));
    let (u1, v1) = (
        (cu + hw).min(width as i64 - 1),
        (cv + hw).min(height as i64 - 1),
    );
    if u1 - u0 < 8 || v1 - v0 < 8 || img.len() < width * height {
        return None;
    }
    let (u0, v0) = (u0 as usize, v0 as usize);
    let (nx, ny) = ((u1 - u0 as i64 + 1) as usize, (v1 - v0 as i64 + 1) as usize);
    let (pcx, pcy) = (predicted.x - u0 as f64, predicted.y - v0 as f64);
    let win: Vec<f32> = (0..nx * ny)
        .map(|i| img[(v0 + i / nx) * width + u0 + i % nx])
        .collect();
    let mut sorted = win.clone();
    sorted.sort_by(f32::total_cmp);
    let black = f64::from(sorted[sorted.len() / 200]);
    let white = f64::from(sorted[sorted.len() * 97 / 100]);
    if white - black < 40.0 {
        return None;
    }
    let thr = (0.5 * (white + black)) as f32;
    // 8-connected components of dark pixels not touching the window's border.
    let mut label = vec![0u32; nx * ny];
    let mut stack = Vec::new();
    let mut best: Option<(f64, Vec<usize>)> = None;
    let mut next = 0u32;
    for start in 0..nx * ny {
        if label[start] != 0 || win[start] >= thr {
            continue;
        }
        next += 1;
        label[start] = next;
        stack.push(start);
        let mut members = Vec::new();
        let mut border = false;
        while let Some(i) = stack.pop() {
            members.push(i);
            let (x, y) = (i % nx, i / nx);
            if x == 0 || y == 0 || x == nx - 1 || y == ny - 1 {
                border = true;
            }
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (px, py) = (x as i64 + dx, y as i64 + dy);
                    if px < 0 || py < 0 || px >= nx as i64 || py >= ny as i64 {
                        continue;
                    }
                    let j = py as usize * nx + px as usize;
                    if label[j] == 0 && win[j] < thr {
                        label[j] = next;
                        stack.push(j);
                    }
                }
            }
        }
        if border || members.len() < 6 {
            continue;
        }
        let (sx, sy) = members.iter().fold((0.0, 0.0), |(a, b), &i| {
            (a + (i % nx) as f64, b + (i / nx) as f64)
        });
        let m = members.len() as f64;
        let d = ((sx / m - pcx).powi(2) + (sy / m - pcy).powi(2)).sqrt();
        if best.as_ref().is_none_or(|(bd, _)| d < *bd) {
            best = Some((d, members));
        }
    }
    let (_, members) = best?;
    let mut mask = vec![false; nx * ny];
    for &i in &members {
        mask[i] = true;
    }
    // Support: the component and its anti-aliased edge (2 px: the renderer's
    // footprint and the 2×2 Bayer mean each blur by up to a pixel); ring: the
    // pixels 3 px out, which must be stripe (bright) all round.
    let support = dilate(&mask, nx, ny, 2);
    let outer = dilate(&mask, nx, ny, 3);
    let (mut ring_sum, mut ring_n, mut ring_dark) = (0.0, 0usize, 0usize);
    for i in 0..nx * ny {
        if outer[i] && !support[i] {
            ring_sum += f64::from(win[i]);
            ring_n += 1;
            if win[i] < thr {
                ring_dark += 1;
            }
        }
    }
    if ring_n < 8 || ring_dark * 50 > ring_n {
        return None;
    }
    let white_l = ring_sum / ring_n as f64;
    let (mut m0, mut mx, mut my, mut dark_min) = (0.0, 0.0, 0.0, f64::INFINITY);
    for i in 0..nx * ny {
        if !support[i] {
            continue;
        }
        let v = f64::from(win[i]);
        dark_min = dark_min.min(v);
        let wt = white_l - v;
        m0 += wt;
        mx += wt * (i % nx) as f64;
        my += wt * (i / nx) as f64;
    }
    let contrast = white_l - dark_min;
    if m0 <= 0.0 || contrast < 40.0 {
        return None;
    }
    Some(Disk {
        centre: Vector2::new(u0 as f64 + mx / m0, v0 as f64 + my / m0),
        area_px: m0 / contrast,
        contrast,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stripe with an anti-aliased ellipse, supersampled 8×8 per pixel.
    fn image(cx: f64, cy: f64, a: f64, b: f64) -> (Vec<f32>, usize, usize) {
        let (w, h) = (200usize, 120usize);
        let mut img = vec![0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for sy in 0..8 {
                    for sx in 0..8 {
                        let (px, py) = (
                            x as f64 + (sx as f64 + 0.5) / 8.0 - 0.5,
                            y as f64 + (sy as f64 + 0.5) / 8.0 - 0.5,
                        );
                        let inside_stripe = (py - 60.0).abs() < 25.0;
                        let inside_disk = ((px - cx) / a).powi(2) + ((py - cy) / b).powi(2) < 1.0;
                        acc += if inside_disk {
                            8.0
                        } else if inside_stripe {
                            180.0
                        } else {
                            60.0
                        };
                    }
                }
                img[y * w + x] = (acc / 64.0) as f32;
            }
        }
        (img, w, h)
    }

    #[test]
    fn centre_of_a_thin_anti_aliased_ellipse_to_a_few_hundredths_of_a_pixel() {
        for (cx, cy, a, b) in [(100.3, 60.7, 22.0, 4.0), (97.77, 58.21, 30.0, 9.5)] {
            let (img, w, h) = image(cx, cy, a, b);
            let d = find_disk(&img, w, h, Vector2::new(cx + 7.0, cy - 3.0), 40).unwrap();
            assert!(
                (d.centre - Vector2::new(cx, cy)).norm() < 0.03,
                "{} vs ({cx}, {cy})",
                d.centre
            );
            let area = std::f64::consts::PI * a * b;
            assert!(
                (d.area_px / area - 1.0).abs() < 0.05,
                "{} vs {area}",
                d.area_px
            );
        }
    }

    #[test]
    fn a_disk_touching_the_asphalt_is_refused() {
        // The ellipse reaches beyond the stripe: no enclosing bright ring.
        let (img, w, h) = image(100.0, 80.0, 20.0, 8.0);
        assert!(find_disk(&img, w, h, Vector2::new(100.0, 80.0), 30).is_none());
    }
}
