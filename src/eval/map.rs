//! The tracks on a map: one GeoJSON (RFC 7946) FeatureCollection holding the truth
//! and every solution as LineStrings, each track cut where GPS outages begin and
//! end so that a map viewer can style the outage parts on their own.
//!
//! Every feature has the properties `name` (the track's label), `role` (`truth` or
//! `solution`), `outage` (bool), `outage_index` (1-based window number, or null),
//! `start_sow` and `end_sow`. Positions are `[lon, lat, h]` (degrees rounded to 1e-8
//! ≈ 1 mm, ellipsoidal height in metres rounded to mm). Consecutive parts share
//! their boundary position so the drawn line has no gaps.

use crate::ins::NavState;
use serde_json::{Value, json};
use std::ops::Range;

/// A track to put on the map.
#[derive(Debug, Clone, Copy)]
pub struct MapTrack<'a> {
    pub name: &'a str,
    /// `truth` or `solution`.
    pub role: &'a str,
    pub states: &'a [NavState],
}

/// Which outage window (index into `outages`) holds `t`, if any.
pub fn outage_index(t: f64, outages: &[(f64, f64)]) -> Option<usize> {
    outages.iter().position(|&(a, b)| t >= a && t <= b)
}

/// Maximal runs of consecutive epochs in the same outage window (or in none).
pub fn runs(times: &[f64], outages: &[(f64, f64)]) -> Vec<(Range<usize>, Option<usize>)> {
    let mut out: Vec<(Range<usize>, Option<usize>)> = Vec::new();
    for (i, &t) in times.iter().enumerate() {
        let k = outage_index(t, outages);
        match out.last_mut() {
            Some((r, last)) if *last == k => r.end = i + 1,
            _ => out.push((i..i + 1, k)),
        }
    }
    out
}

fn round(x: f64, scale: f64) -> f64 {
    (x * scale).round() / scale
}

fn position(s: &NavState) -> Value {
    json!([
        round(s.pos.lon.to_degrees(), 1e8),
        round(s.pos.lat.to_degrees(), 1e8),
        round(s.pos.h, 1e3)
    ])
}

/// The FeatureCollection of `tracks` cut at `outages`; each track is thinned to
/// about `max_points` positions (every n-th epoch, always keeping the ends of each
/// part).
pub fn tracks_geojson(tracks: &[MapTrack<'_>], outages: &[(f64, f64)], max_points: usize) -> Value {
    let mut features = Vec::new();
    for tr in tracks {
        let s = tr.states;
        let step = s.len().div_ceil(max_points.max(2)).max(1);
        let times: Vec<f64> = s.iter().map(|x| x.t).collect();
        for (r, k) in runs(&times, outages) {
            // Up to and including the next part's first epoch: the parts join.
            let end = (r.end + 1).min(s.len());
            let mut coords: Vec<Value> = (r.start..end)
                .filter(|&i| (i - r.start) % step == 0 || i + 1 == end)
                .map(|i| position(&s[i]))
                .collect();
            if coords.len() == 1 {
                coords.push(coords[0].clone());
            }
            features.push(json!({
                "type": "Feature",
                "properties": {
                    "name": tr.name,
                    "role": tr.role,
                    "outage": k.is_some(),
                    "outage_index": k.map(|k| k + 1),
                    "start_sow": s[r.start].t,
                    "end_sow": s[end - 1].t,
                },
                "geometry": {"type": "LineString", "coordinates": coords},
            }));
        }
    }
    json!({"type": "FeatureCollection", "features": features})
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::earth::Geodetic;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn tracks_are_cut_at_outages_and_parts_join() {
        let o = Geodetic::from_degrees(29.65, -82.33, 20.0);
        let states: Vec<NavState> = (0..10)
            .map(|k| NavState {
                t: f64::from(k),
                pos: o.offset_ned(&Vector3::new(f64::from(k), 0.0, 0.0)),
                v_n: Vector3::zeros(),
                q_nb: UnitQuaternion::identity(),
            })
            .collect();
        let outages = [(3.0, 5.0), (9.0, 20.0)];
        let t: Vec<f64> = states.iter().map(|s| s.t).collect();
        let r = runs(&t, &outages);
        assert_eq!(
            r,
            vec![
                (0..3, None),
                (3..6, Some(0)),
                (6..9, None),
                (9..10, Some(1))
            ]
        );
        let g = tracks_geojson(
            &[MapTrack {
                name: "truth",
                role: "truth",
                states: &states,
            }],
            &outages,
            1000,
        );
        let f = g["features"].as_array().unwrap();
        assert_eq!(f.len(), 4);
        assert_eq!(f[1]["properties"]["outage"], true);
        assert_eq!(f[1]["properties"]["outage_index"], 1);
        assert_eq!(f[0]["properties"]["outage_index"], Value::Null);
        // Part 0 holds epochs 0..=3 (3 is the outage's first), so it meets part 1.
        let c0 = f[0]["geometry"]["coordinates"].as_array().unwrap();
        let c1 = f[1]["geometry"]["coordinates"].as_array().unwrap();
        assert_eq!(c0.len(), 4);
        assert_eq!(c0[3], c1[0]);
        // The last part has one epoch, written twice (a LineString needs two).
        let c3 = f[3]["geometry"]["coordinates"].as_array().unwrap();
        assert_eq!(c3.len(), 2);
        assert_eq!(c0[0][1].as_f64().unwrap(), 29.65);
        // Thinned to every 2nd epoch, ends kept.
        let g = tracks_geojson(
            &[MapTrack {
                name: "x",
                role: "solution",
                states: &states,
            }],
            &[],
            5,
        );
        let c = g["features"][0]["geometry"]["coordinates"]
            .as_array()
            .unwrap();
        assert_eq!(c.len(), 6, "{c:?}");
    }
}
