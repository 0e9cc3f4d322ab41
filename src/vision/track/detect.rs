//! Shi–Tomasi corners inside one rectangle of an image (one grid cell), for the
//! tracker's replacement of lost tracks.
//!
//! [`ShiTomasi`](crate::vision::ShiTomasi) computes the response over the whole
//! image with per-pixel bounds checks (≈ 25 ms at 1300×1030 here) and thresholds
//! against the global maximum; the tracker only needs the cells that lack tracks,
//! so this computes the same min-eigenvalue response (Sobel ÷ 8, 3×3 block) on a
//! cell's rows with slices, and thresholds per cell. kornia-imgproc's FAST gives no
//! structure-tensor response, which is what LK's conditioning depends on.

/// Scratch buffers for [`cell_corners`].
#[derive(Debug, Default, Clone)]
pub struct CellScratch {
    ixx: Vec<f32>,
    ixy: Vec<f32>,
    iyy: Vec<f32>,
    resp: Vec<f32>,
    tmp: Vec<f32>,
    cand: Vec<(f32, u32)>,
}

/// Candidate corners (x, y, response) in the rectangle [x0, x1) × [y0, y1) of
/// `img` (`width` wide), strongest first: 3×3 local maxima of the minimum
/// eigenvalue of the 3×3-summed structure tensor that reach
/// `max(min_response, quality · cell maximum)`, at most `keep` of them. The
/// rectangle must keep 3 pixels from the image edges. `out` is cleared first.
#[allow(clippy::too_many_arguments)]
pub fn cell_corners(
    img: &[f32],
    width: usize,
    rect: (usize, usize, usize, usize),
    quality: f32,
    min_response: f32,
    keep: usize,
    s: &mut CellScratch,
    out: &mut Vec<(f32, f32, f32)>,
) {
    out.clear();
    let (x0, y0, x1, y1) = rect;
    if x1 <= x0 + 2 || y1 <= y0 + 2 {
        return;
    }
    // Gradient products on [x0-2, x1+2) × [y0-2, y1+2): the response on
    // [x0-1, x1+1) × [y0-1, y1+1) (one-pixel apron for the local-maximum test).
    let (gx0, gy0) = (x0 - 2, y0 - 2);
    let (gw, gh) = (x1 - x0 + 4, y1 - y0 + 4);
    for b in [&mut s.ixx, &mut s.ixy, &mut s.iyy] {
        b.clear();
        b.resize(gw * gh, 0.0);
    }
    for j in 0..gh {
        let y = gy0 + j;
        let span = |r: usize| &img[r * width + gx0 - 1..r * width + gx0 + gw + 1];
        let (ra, rb, rc) = (span(y - 1), span(y), span(y + 1));
        let o = j * gw;
        let (oxx, oxy, oyy) = (
            &mut s.ixx[o..o + gw],
            &mut s.ixy[o..o + gw],
            &mut s.iyy[o..o + gw],
        );
        // Shifted slices of length gw: no bounds checks, the loop vectorises.
        let (a0, a1, a2) = (&ra[..gw], &ra[1..gw + 1], &ra[2..gw + 2]);
        let (b0, b2) = (&rb[..gw], &rb[2..gw + 2]);
        let (c0, c1, c2) = (&rc[..gw], &rc[1..gw + 1], &rc[2..gw + 2]);
        let out = oxx.iter_mut().zip(oxy.iter_mut()).zip(oyy.iter_mut());
        for (i, ((xx, xy), yy)) in out.enumerate() {
            let gx = (a2[i] - a0[i] + 2.0 * (b2[i] - b0[i]) + c2[i] - c0[i]) * 0.125;
            let gy = (c0[i] - a0[i] + 2.0 * (c1[i] - a1[i]) + c2[i] - a2[i]) * 0.125;
            *xx = gx * gx;
            *xy = gx * gy;
            *yy = gy * gy;
        }
    }
    let (rw, rh) = (gw - 2, gh - 2);
    box3(&mut s.ixx, gw, gh, &mut s.tmp);
    box3(&mut s.ixy, gw, gh, &mut s.tmp);
    box3(&mut s.iyy, gw, gh, &mut s.tmp);
    s.resp.clear();
    s.resp.resize(rw * rh, 0.0);
    for (r, ((a, b), c)) in s.resp.iter_mut().zip(s.ixx.iter().zip(&s.ixy).zip(&s.iyy)) {
        let half = 0.5 * (a - c);
        *r = 0.5 * (a + c) - (half * half + b * b).sqrt();
    }
    // The apron belongs to neighbouring cells.
    let mut max_r = 0.0f32;
    for j in 1..rh - 1 {
        for &v in &s.resp[j * rw + 1..(j + 1) * rw - 1] {
            max_r = max_r.max(v);
        }
    }
    let thr = min_response.max(quality * max_r).max(f32::MIN_POSITIVE);
    s.cand.clear();
    for j in 1..rh - 1 {
        for i in 1..rw - 1 {
            let k = j * rw + i;
            let v = s.resp[k];
            if v < thr {
                continue;
            }
            let mut is_max = true;
            'nb: for dj in 0..3 {
                for di in 0..3 {
                    let q = (j + dj - 1) * rw + i + di - 1;
                    if q != k && (s.resp[q] > v || (s.resp[q] == v && q < k)) {
                        is_max = false;
                        break 'nb;
                    }
                }
            }
            if is_max {
                s.cand.push((v, k as u32));
            }
        }
    }
    // Only the strongest `keep` are needed (the caller takes a few per cell).
    let order = |a: &(f32, u32), b: &(f32, u32)| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1));
    if s.cand.len() > keep {
        s.cand.select_nth_unstable_by(keep, order);
        s.cand.truncate(keep);
    }
    s.cand.sort_unstable_by(order);
    for &(v, k) in &s.cand {
        let (i, j) = (k as usize % rw, k as usize / rw);
        // resp index (i, j) is pixel (x0 - 1 + i, y0 - 1 + j).
        out.push(((x0 + i - 1) as f32, (y0 + j - 1) as f32, v));
    }
}

/// In-place 3×3 box sum of a `w × h` buffer: afterwards element (i, j) of the
/// leading `(w−2) × (h−2)` block (row stride w−2) is the sum over
/// [i, i+2] × [j, j+2] of the input.
fn box3(buf: &mut Vec<f32>, w: usize, h: usize, tmp: &mut Vec<f32>) {
    let (rw, rh) = (w - 2, h - 2);
    tmp.clear();
    tmp.resize(rw * h, 0.0);
    for j in 0..h {
        let src = &buf[j * w..(j + 1) * w];
        let (s0, s1, s2) = (&src[..rw], &src[1..rw + 1], &src[2..rw + 2]);
        for (((t, &p0), &p1), &p2) in tmp[j * rw..(j + 1) * rw].iter_mut().zip(s0).zip(s1).zip(s2) {
            *t = p0 + p1 + p2;
        }
    }
    buf.clear();
    buf.resize(rw * rh, 0.0);
    for j in 0..rh {
        let (a, b, c) = (
            &tmp[j * rw..(j + 1) * rw],
            &tmp[(j + 1) * rw..(j + 2) * rw],
            &tmp[(j + 2) * rw..(j + 3) * rw],
        );
        for (((o, &p), &q), &r) in buf[j * rw..(j + 1) * rw].iter_mut().zip(a).zip(b).zip(c) {
            *o = p + q + r;
        }
    }
}
