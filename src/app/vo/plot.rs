//! The seed's Figs. 49–50 in form: per-pair rotations from points, lines and both
//! against the reference, raw (`rotations.png`) and after the seed's moving median
//! and moving average (`rotations_filtered.png`), plus the errors
//! (`rotation_errors.png`).
//!
//! Components are those of the rotation vector of `R_c0_c1` (camera-1 → camera-0)
//! in camera-0 axes: roll about z (forward), pitch about x (right), yaw about y
//! (down), in degrees, against the time of frame 0.

use super::{Features, Reference, RelRow};
use crate::eval::plot::{TimePanel, TimeSeries, time_panels};
use crate::vision::motion::smoothing::median_moving_average;
use anyhow::{Context, Result};
use nalgebra::{Rotation3, Vector3};
use std::path::Path;

/// Windows of the filtered figure (samples): the seed's median then average.
pub const MEDIAN_WINDOW: usize = 5;
pub const AVERAGE_WINDOW: usize = 3;

/// A named series of (time, [roll, pitch, yaw]) samples.
type Named = (String, Vec<(f64, [f64; 3])>);

/// [roll, pitch, yaw] [deg] of a rotation camera-1 → camera-0 (see the module doc).
pub fn roll_pitch_yaw_deg(r_c0_c1: &Rotation3<f64>) -> [f64; 3] {
    let v: Vector3<f64> = r_c0_c1.scaled_axis();
    [v.z.to_degrees(), v.x.to_degrees(), v.y.to_degrees()]
}

/// Writes the three figures into `dir` (created if needed).
pub fn rotation_figures(
    dir: &Path,
    compared: &[(Features, Vec<RelRow>)],
    reference: &dyn Reference,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
    let Some((_, base)) = compared.first() else {
        return Ok(());
    };
    // The reference at the pairs of the first set (all sets share the pairs).
    let reference_rpy: Vec<(f64, [f64; 3])> = base
        .iter()
        .filter_map(|r| {
            let (m, _) = reference.relative(r)?;
            Some((r.t0, roll_pitch_yaw_deg(&Rotation3::from_matrix(&m))))
        })
        .collect();
    let estimate_rpy = |rows: &[RelRow]| -> Vec<(f64, [f64; 3])> {
        rows.iter()
            .map(|r| (r.t0, roll_pitch_yaw_deg(&r.q_c0_c1.to_rotation_matrix())))
            .collect()
    };
    let filtered = |s: &[(f64, [f64; 3])]| -> Vec<(f64, [f64; 3])> {
        let v: Vec<[f64; 3]> = s.iter().map(|x| x.1).collect();
        let f = median_moving_average(&v, MEDIAN_WINDOW, AVERAGE_WINDOW);
        s.iter().zip(f).map(|(a, b)| (a.0, b)).collect()
    };
    let names = [
        "roll (about z, forward) [°]",
        "pitch (about x, right) [°]",
        "yaw (about y, down) [°]",
    ];
    let panels = |sets: &[Named]| -> Vec<TimePanel> {
        (0..3)
            .map(|c| TimePanel {
                y_desc: names[c].to_string(),
                series: sets
                    .iter()
                    .map(|(name, s)| {
                        let pts: Vec<(f64, f64)> = s.iter().map(|x| (x.0, x.1[c])).collect();
                        TimeSeries::new(name, &pts, f64::INFINITY, 4000)
                    })
                    .collect(),
            })
            .collect()
    };
    let mut raw = vec![("reference".to_string(), reference_rpy.clone())];
    let mut smooth = vec![("reference".to_string(), filtered(&reference_rpy))];
    let mut errors = Vec::new();
    for (f, rows) in compared {
        let est = estimate_rpy(rows);
        raw.push((f.as_str().to_string(), est.clone()));
        smooth.push((f.as_str().to_string(), filtered(&est)));
        let err: Vec<(f64, [f64; 3])> = rows
            .iter()
            .filter_map(|r| {
                let (m, _) = reference.relative(r)?;
                let e = Rotation3::from_matrix(&m) * r.q_c0_c1.to_rotation_matrix().inverse();
                Some((r.t0, roll_pitch_yaw_deg(&e)))
            })
            .collect();
        errors.push((f.as_str().to_string(), err));
    }
    let draw = |file: &str, title: &str, p: Vec<TimePanel>, truth_first: bool| -> Result<()> {
        let path = dir.join(file);
        time_panels(&path, title, &p, &[], truth_first)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    };
    draw(
        "rotations.png",
        "Relative rotation per pair: reference, points, lines, both (the seed's Fig. 49)",
        panels(&raw),
        true,
    )?;
    draw(
        "rotations_filtered.png",
        &format!(
            "After a moving median ({MEDIAN_WINDOW}) and moving average ({AVERAGE_WINDOW}) (the seed's Fig. 50)"
        ),
        panels(&smooth),
        true,
    )?;
    draw(
        "rotation_errors.png",
        "Rotation error per pair, reference · estimateᵀ",
        panels(&errors),
        false,
    )?;
    Ok(())
}
