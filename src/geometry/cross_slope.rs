//! Cross-slope from the bumper laser ranges and the IMU's roll and pitch (the
//! seed's §3.2, Eqs. 3-2 … 3-7, derived here from first principles).
//!
//! Each bumper laser's footprint is `p_b = mount_b + r·beam_b` in the body frame.
//! The seed's Eqs. 3-4/3-5 rotate the bumper coordinates by the roll into a
//! horizontal–vertical frame; done fully, the footprint in the *level frame* (the
//! NED frame turned by −yaw: x forward horizontal, y right horizontal, z down) is
//! `p_l = Ry(pitch)·Rx(roll)·p_b`, since `C_nb = Rz(yaw)·Ry(pitch)·Rx(roll)` maps
//! body → NED. The road's cross-section is then sampled at the points
//! `(y_i, z_i)` = (right, down) of the footprints, and least squares fits
//!
//! * linear (Eq. 3-6): `z = a₁·y + a₀`, cross-slope `a₁`;
//! * parabolic (Eq. 3-7): `z = a₂·y² + a₁·y + a₀`, extended to the assumed lane
//!   edges `y_L`, `y_R` and the slope taken by Eq. 3-2 as the height difference
//!   over the lane width, `(z(y_R) − z(y_L))/(y_R − y_L) = a₁ + a₂·(y_L + y_R)`:
//!   the derivative at the lane centre.
//!
//! Slopes are positive when the surface falls to the right (z down grows with y
//! right), the sign of the roll of a van standing on it. For a planar lane both fits
//! are exact; on a curved (parabolic) crown the straight line through four lasers
//! that are not symmetric about the bumper's centre reads the slope at some point
//! other than the lane centre, which the parabola, extended over the lane, does not.
//! The small-angle form of the seed's Eq. 3-3, Φ = θ − α (roll less the slope seen
//! by the lasers in the bumper frame), is what the linear fit reduces to.

use nalgebra::{Matrix3, Vector3};

/// One bumper laser: mount and unit beam direction in the body frame (x forward,
/// y right, z down) [m].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BumperLaser {
    pub mount_b: Vector3<f64>,
    pub beam_b: Vector3<f64>,
}

/// A straight line `z = a1·y + a0` or a parabola `z = a2·y² + a1·y + a0` (a2 = 0
/// for the line), with the fit's correlation coefficient R = √(1 − SS_res/SS_tot).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    pub a2: f64,
    pub a1: f64,
    pub a0: f64,
    pub r: f64,
}

impl Fit {
    pub fn at(&self, y: f64) -> f64 {
        (self.a2 * y + self.a1) * y + self.a0
    }

    /// Eq. 3-2 between `y_left` and `y_right`: height difference over the width.
    pub fn secant_slope(&self, y_left: f64, y_right: f64) -> f64 {
        (self.at(y_right) - self.at(y_left)) / (y_right - y_left)
    }
}

/// Least-squares polynomial of degree 1 or 2 through `pts` (y, z); `None` with too
/// few points or a degenerate spread. Solved in coordinates centred on the mean y
/// (the normal equations are then well conditioned), then expanded back.
fn poly_fit(pts: &[(f64, f64)], degree: usize) -> Option<Fit> {
    if pts.len() < degree + 1 || !(1..=2).contains(&degree) {
        return None;
    }
    let n = pts.len() as f64;
    let ym = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let zm = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let k = degree + 1;
    let mut ata = Matrix3::<f64>::zeros();
    let mut atb = Vector3::<f64>::zeros();
    for &(y, z) in pts {
        let u = y - ym;
        let row = [1.0, u, u * u];
        for i in 0..k {
            atb[i] += row[i] * (z - zm);
            for j in 0..k {
                ata[(i, j)] += row[i] * row[j];
            }
        }
    }
    if degree == 1 {
        ata[(2, 2)] = 1.0;
    }
    let c = ata.lu().solve(&atb)?;
    if !c.iter().all(|x| x.is_finite()) {
        return None;
    }
    let (c0, c1, c2) = (c[0], c[1], if degree == 2 { c[2] } else { 0.0 });
    // z − zm = c0 + c1·(y − ym) + c2·(y − ym)²
    let fit = Fit {
        a2: c2,
        a1: c1 - 2.0 * c2 * ym,
        a0: zm + c0 - c1 * ym + c2 * ym * ym,
        r: 0.0,
    };
    let ss_tot: f64 = pts.iter().map(|p| (p.1 - zm).powi(2)).sum();
    let ss_res: f64 = pts.iter().map(|p| (p.1 - fit.at(p.0)).powi(2)).sum();
    let r = if ss_tot > 0.0 {
        (1.0 - ss_res / ss_tot).max(0.0).sqrt()
    } else {
        1.0
    };
    Some(Fit { r, ..fit })
}

/// Eq. 3-6: the least-squares line.
pub fn fit_linear(pts: &[(f64, f64)]) -> Option<Fit> {
    poly_fit(pts, 1)
}

/// Eq. 3-7: the least-squares parabola (needs three points).
pub fn fit_parabolic(pts: &[(f64, f64)]) -> Option<Fit> {
    poly_fit(pts, 2)
}

/// `Ry(pitch)·Rx(roll)`: body → level frame (NED turned by −yaw).
pub fn c_lb(roll: f64, pitch: f64) -> Matrix3<f64> {
    crate::attitude::Euler::new(roll, pitch, 0.0).to_dcm()
}

/// The road's direction where the bumper footprints are, relative to the van.
///
/// On a curve the bumper, a few metres ahead of the point that follows the path,
/// stands askew to the road's cross-section by δ ≈ κ·(lever), and on a grade a
/// line askew by δ picks up the grade: across the bumper the surface falls at
/// σ·cos δ − g·sin δ, not σ (0.035 % on a 3 % grade in a 250 m curve). The
/// footprints are therefore resolved in the road's own frame: w across the road
/// (horizontal, right), u along it (horizontal), and the grade's part g·u taken out
/// of their heights before the fits.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RoadFrame {
    /// The road's heading at the footprints less the van's yaw [rad] (+ clockwise).
    pub skew_rad: f64,
    /// The road's grade there (rise over run, + climbing).
    pub grade: f64,
}

/// Footprints of the lasers with a range, as (across, down) in the road frame at
/// the bumper (see [`RoadFrame`]) [m]; with [`RoadFrame::default`] these are
/// (right, down) in the level frame.
pub fn section_points(
    lasers: &[BumperLaser],
    ranges_m: &[Option<f64>],
    roll: f64,
    pitch: f64,
    road: &RoadFrame,
) -> Vec<(f64, f64, f64)> {
    let c = c_lb(roll, pitch);
    let (sd, cd) = road.skew_rad.sin_cos();
    lasers
        .iter()
        .zip(ranges_m)
        .filter_map(|(l, r)| {
            let p = c * (l.mount_b + l.beam_b * (*r)?);
            // Level frame → road frame: a turn by δ about the vertical.
            let u = p.x * cd + p.y * sd;
            let w = -p.x * sd + p.y * cd;
            Some((w, p.z, u))
        })
        .collect()
}

/// [`section_points`] with the grade taken out: (across, down + g·(u − ū)).
fn corrected_points(pts: &[(f64, f64, f64)], grade: f64) -> Vec<(f64, f64)> {
    let um = pts.iter().map(|p| p.2).sum::<f64>() / pts.len().max(1) as f64;
    pts.iter()
        .map(|&(w, z, u)| (w, z + grade * (u - um)))
        .collect()
}

/// Road grade (rise over run, + climbing) from a bumper laser and the rear laser in
/// line with it: the chord between their footprints in the level frame. `None` if
/// the footprints are less than half a metre apart along the road.
pub fn grade(
    front: &BumperLaser,
    r_front: f64,
    rear: &BumperLaser,
    r_rear: f64,
    roll: f64,
    pitch: f64,
) -> Option<f64> {
    let c = c_lb(roll, pitch);
    let f = c * (front.mount_b + front.beam_b * r_front);
    let b = c * (rear.mount_b + rear.beam_b * r_rear);
    let run = f.x - b.x;
    // z is down: a climbing road has the front footprint higher (smaller z).
    (run.abs() > 0.5).then(|| (b.z - f.z) / run)
}

/// Where the van is assumed to be in its lane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaneAssumption {
    pub lane_width_m: f64,
    /// The van's centreline right of the lane's centre [m] (the seed assumes 0).
    pub van_offset_m: f64,
}

/// Cross-slopes of one laser sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlopeSample {
    /// Linear fit in the level frame (Eq. 3-6) [m/m, + falls right].
    pub linear: Fit,
    /// Parabolic fit (Eq. 3-7) extended over the assumed lane (Eq. 3-2) [m/m].
    pub parabolic: Option<Fit>,
    pub parabolic_slope: Option<f64>,
    /// The lasers' own line in the bumper (body) frame: the seed's tan α.
    pub bumper_slope: f64,
}

/// Both fits for one sample. The lane centre's across-road coordinate is the
/// van's centreline at the road (the body's centreline point at the footprints'
/// depth) less the assumed offset.
pub fn slopes(
    lasers: &[BumperLaser],
    ranges_m: &[Option<f64>],
    roll: f64,
    pitch: f64,
    lane: &LaneAssumption,
    road: &RoadFrame,
) -> Option<SlopeSample> {
    let pts = corrected_points(
        &section_points(lasers, ranges_m, roll, pitch, road),
        road.grade,
    );
    let linear = fit_linear(&pts)?;
    let body: Vec<(f64, f64)> = lasers
        .iter()
        .zip(ranges_m)
        .filter_map(|(l, r)| {
            let p = l.mount_b + l.beam_b * (*r)?;
            Some((p.y, p.z))
        })
        .collect();
    let bumper_slope = fit_linear(&body)?.a1;
    // The van's centreline where the beams meet the road.
    let depth = body.iter().map(|p| p.1).sum::<f64>() / body.len() as f64;
    let x = lasers.iter().map(|l| l.mount_b.x).sum::<f64>() / lasers.len() as f64;
    let centre = c_lb(roll, pitch) * Vector3::new(x, 0.0, depth);
    let (sd, cd) = road.skew_rad.sin_cos();
    let yc = -centre.x * sd + centre.y * cd - lane.van_offset_m;
    let half = 0.5 * lane.lane_width_m;
    let parabolic = fit_parabolic(&pts);
    let parabolic_slope = parabolic.map(|f| f.secant_slope(yc - half, yc + half));
    Some(SlopeSample {
        linear,
        parabolic,
        parabolic_slope,
        bumper_slope,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn mpsv() -> Vec<BumperLaser> {
        [0.0, 33.25, 54.25, 68.0]
            .iter()
            .map(|i| BumperLaser {
                mount_b: Vector3::new(2.9, 0.8636 - i * 0.0254, 0.6),
                beam_b: Vector3::new(0.0, 0.0, 1.0),
            })
            .collect()
    }

    #[test]
    fn fits_recover_closed_form_lines_and_parabolas() {
        let ys = [-0.9, -0.3, 0.05, 0.8];
        let line: Vec<(f64, f64)> = ys.iter().map(|&y| (y, 0.021 * y + 0.4)).collect();
        let f = fit_linear(&line).unwrap();
        assert!((f.a1 - 0.021).abs() < 1e-14 && (f.a0 - 0.4).abs() < 1e-14);
        assert!((f.r - 1.0).abs() < 1e-12);
        let para: Vec<(f64, f64)> = ys
            .iter()
            .map(|&y| (y, 0.0055 * y * y - 0.03 * y + 1.2))
            .collect();
        let p = fit_parabolic(&para).unwrap();
        assert!((p.a2 - 0.0055).abs() < 1e-12);
        assert!((p.a1 + 0.03).abs() < 1e-12);
        assert!((p.a0 - 1.2).abs() < 1e-12);
        // Eq. 3-2 over a symmetric lane is the derivative at its centre.
        assert!((p.secant_slope(-1.0, 2.0) - (-0.03 + 2.0 * 0.0055 * 0.5)).abs() < 1e-12);
        // A line through a parabola's samples is not its centre slope.
        let l = fit_linear(&para).unwrap();
        assert!((l.a1 + 0.03).abs() > 1e-4);
        assert!(l.r < 1.0);
        assert!(fit_parabolic(&line[..2]).is_none());
        assert!(fit_linear(&[(1.0, 0.0), (1.0, 1.0)]).is_none());
    }

    /// Ranges a rolled, pitched van would measure to the plane z = s·y + h (level
    /// frame), by intersecting each beam with it in closed form.
    fn ranges_to_plane(
        lasers: &[BumperLaser],
        roll: f64,
        pitch: f64,
        s: f64,
        h: f64,
    ) -> Vec<Option<f64>> {
        let c = c_lb(roll, pitch);
        lasers
            .iter()
            .map(|l| {
                let (m, u) = (c * l.mount_b, c * l.beam_b);
                // m.z + r·u.z = s·(m.y + r·u.y) + h
                Some((s * m.y + h - m.z) / (u.z - s * u.y))
            })
            .collect()
    }

    #[test]
    fn a_van_askew_to_a_graded_road_reads_its_cross_slope() {
        // Road frame turned by δ from the van's level frame, grade g, slope σ:
        // z = −g·u + σ·w + h with u = x cos δ + y sin δ, w = −x sin δ + y cos δ,
        // i.e. the plane z = A·x + B·y + h.
        let lasers = mpsv();
        let lane = LaneAssumption {
            lane_width_m: 3.6576,
            van_offset_m: 0.0,
        };
        let (delta, g, sigma) = (0.0116f64, 0.03, 0.06);
        let a = -g * delta.cos() - sigma * delta.sin();
        let b = -g * delta.sin() + sigma * delta.cos();
        let (roll, pitch) = (0.06f64.atan(), 0.03f64.atan());
        let c = c_lb(roll, pitch);
        let r: Vec<Option<f64>> = lasers
            .iter()
            .map(|l| {
                let (m, u) = (c * l.mount_b, c * l.beam_b);
                Some((a * m.x + b * m.y + 1.0 - m.z) / (u.z - a * u.x - b * u.y))
            })
            .collect();
        let road = RoadFrame {
            skew_rad: delta,
            grade: g,
        };
        let s = slopes(&lasers, &r, roll, pitch, &lane, &road).unwrap();
        assert!((s.linear.a1 - sigma).abs() < 1e-12, "{}", s.linear.a1);
        assert!((s.parabolic_slope.unwrap() - sigma).abs() < 1e-9);
        // Ignoring the skew reads σ cos δ − g sin δ: 0.035 % low.
        let naive = slopes(&lasers, &r, roll, pitch, &lane, &RoadFrame::default()).unwrap();
        assert!((naive.linear.a1 - b).abs() < 1e-4 && sigma - naive.linear.a1 > 2.5e-4);
    }

    #[test]
    fn a_rolled_van_on_a_plane_reads_the_plane_slope() {
        let lasers = mpsv();
        let lane = LaneAssumption {
            lane_width_m: 3.6576,
            van_offset_m: 0.0,
        };
        for (roll_deg, pitch_deg, slope) in
            [(1.146, 0.3, 0.02), (-2.0, -1.0, 0.02), (3.4, 2.0, -0.06)]
        {
            let (roll, pitch) = (f64::to_radians(roll_deg), f64::to_radians(pitch_deg));
            let r = ranges_to_plane(&lasers, roll, pitch, slope, 1.0);
            let s = slopes(&lasers, &r, roll, pitch, &lane, &RoadFrame::default()).unwrap();
            assert!(
                (s.linear.a1 - slope).abs() < 1e-12,
                "{roll_deg}: {}",
                s.linear.a1
            );
            assert!((s.parabolic_slope.unwrap() - slope).abs() < 1e-9);
            // The seed's Eq. 3-3 to first order: tan Φ ≈ tan θ + tan α.
            assert!((s.bumper_slope + roll.tan() - slope).abs() < 2e-3);
        }
        // Grade: a van pitched up on a 3 % climb, lasers at its rest heights.
        let g = 0.03f64;
        let (front, rear) = (
            lasers[1],
            BumperLaser {
                mount_b: Vector3::new(-2.7, lasers[1].mount_b.y, 0.55),
                beam_b: Vector3::new(0.0, 0.0, 1.0),
            },
        );
        let got = grade(&front, 0.4, &rear, 0.45, 0.0, g.atan()).unwrap();
        assert!((got - g).abs() < 1e-12, "{got}");
        // A wrong roll moves the slope by the roll error (tan), as Eq. 3-3 says.
        let r = ranges_to_plane(&lasers, 0.02, 0.0, 0.02, 1.0);
        let s = slopes(&lasers, &r, 0.02 + 1e-3, 0.0, &lane, &RoadFrame::default()).unwrap();
        assert!((s.linear.a1 - 0.02 - 1e-3).abs() < 5e-5);
    }
}
