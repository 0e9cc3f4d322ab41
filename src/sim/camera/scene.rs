//! The static 3-D world the camera looks at, built once from a trajectory:
//! a road ribbon that follows the driven path (its grade and superelevation from
//! the truth attitude), markings, verges, and objects beside it, plus optional
//! vehicles driving at constant speed.
//!
//! The road is a sequence of *stations* every `station_spacing_m` of along-track
//! distance s: the road-surface point under the IMU (the centre of the driven right
//! lane), and the body axes there (tangent t = body x, lateral e = body y rolled by
//! the bank, surface normal n = body z, pointing down). Between stations everything
//! is interpolated linearly, so the surface is continuous and a point's road
//! coordinates (s, w) — along-track, lateral (+ right) — are fixed in the world:
//! textures and markings drawn in (s, w) stay put from frame to frame.

use super::mount::{DEFAULT_IMU_HEIGHT_M, LocalFrame};
use crate::sim::{SimError, Trajectory};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Scene layout and object densities; every field has a default so a scenario
/// TOML can carry a partial `[scene]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneParams {
    /// Height of the IMU above the road surface [m] (see
    /// [`CameraMount::survey_van`](super::CameraMount::survey_van)). Without an
    /// installation only: with one the road passes through the vehicle reference
    /// point and the IMU's height is the installation's.
    pub imu_height_m: f64,
    /// Lane width [m].
    pub lane_width_m: f64,
    /// Lanes per direction (the vehicle drives the rightmost one).
    pub lanes_each_way: u32,
    /// Paved shoulder width on both outer edges [m].
    pub shoulder_m: f64,
    /// Grass verge with a shallow ditch beyond each shoulder [m].
    pub verge_m: f64,
    /// Ditch depth at the verge centre [m].
    pub ditch_depth_m: f64,
    /// Ground modelled up to this lateral distance from the driven lane [m].
    pub ground_half_width_m: f64,
    /// Lane-line dash and gap lengths [m].
    pub dash_m: f64,
    pub gap_m: f64,
    /// Paint wear, 0 (new) … 1 (mostly gone).
    pub marking_wear: f64,
    /// Mean spacing of utility poles (right side) [m]; 0 disables.
    pub pole_spacing_m: f64,
    /// Mean spacing of road signs [m]; 0 disables.
    pub sign_spacing_m: f64,
    /// Mean spacing of trees per side [m]; 0 disables.
    pub tree_spacing_m: f64,
    /// Mean spacing of buildings per side [m]; 0 disables.
    pub building_spacing_m: f64,
    /// Building setback range from the driven lane centre [m].
    pub building_setback_min_m: f64,
    pub building_setback_max_m: f64,
    /// Other vehicles per km of road (half same direction, half oncoming); 0 disables.
    pub vehicles_per_km: f64,
    /// Along-track distance between road stations [m].
    pub station_spacing_m: f64,
    /// Road modelled this far beyond the route's ends [m].
    pub extension_m: f64,
}

impl Default for SceneParams {
    fn default() -> Self {
        Self {
            imu_height_m: DEFAULT_IMU_HEIGHT_M,
            lane_width_m: 3.66,
            lanes_each_way: 2,
            shoulder_m: 3.0,
            verge_m: 8.0,
            ditch_depth_m: 0.4,
            ground_half_width_m: 90.0,
            dash_m: 3.0,
            gap_m: 9.0,
            marking_wear: 0.3,
            pole_spacing_m: 45.0,
            sign_spacing_m: 160.0,
            tree_spacing_m: 14.0,
            building_spacing_m: 45.0,
            building_setback_min_m: 18.0,
            building_setback_max_m: 70.0,
            vehicles_per_km: 6.0,
            station_spacing_m: 1.0,
            extension_m: 600.0,
        }
    }
}

/// Lateral layout of the cross-section, w measured from the driven lane centre
/// (+ right) [m].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrossSection {
    pub lane_width: f64,
    pub lanes_each_way: u32,
    /// Right edge of the travelled way (our direction).
    pub right_edge: f64,
    /// Centre line between the directions.
    pub centre: f64,
    /// Left edge of the travelled way (oncoming direction's right edge).
    pub left_edge: f64,
    pub shoulder: f64,
    pub verge: f64,
    pub ditch_depth: f64,
    pub half_width: f64,
}

impl CrossSection {
    fn new(p: &SceneParams) -> Self {
        let lw = p.lane_width_m;
        let n = p.lanes_each_way.max(1) as f64;
        let right_edge = 0.5 * lw;
        let centre = right_edge - n * lw;
        Self {
            lane_width: lw,
            lanes_each_way: p.lanes_each_way.max(1),
            right_edge,
            centre,
            left_edge: centre - n * lw,
            shoulder: p.shoulder_m,
            verge: p.verge_m,
            ditch_depth: p.ditch_depth_m,
            half_width: p.ground_half_width_m,
        }
    }

    /// Outer edges of the paved surface (travelled way + shoulders).
    pub fn paved(&self) -> (f64, f64) {
        (
            self.left_edge - self.shoulder,
            self.right_edge + self.shoulder,
        )
    }

    /// Depth of the ground below the banked road plane at lateral offset w [m]
    /// (positive down): 0 on the pavement, a smooth ditch across each verge.
    pub fn depth(&self, w: f64) -> f64 {
        let (l, r) = self.paved();
        let x = if w > r {
            w - r
        } else if w < l {
            l - w
        } else {
            return 0.0;
        };
        if x >= self.verge || self.verge <= 0.0 {
            return 0.0;
        }
        let s = (std::f64::consts::PI * x / self.verge).sin();
        self.ditch_depth * s * s
    }
}

/// One road station (all vectors in the scene frame `l`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Station {
    /// Road surface point under the IMU, centre of the driven lane [m].
    pub c_l: Vector3<f64>,
    /// Road tangent (body x), lateral (body y, banked) and surface normal (body z,
    /// down), unit vectors in `l`.
    pub t_l: Vector3<f64>,
    pub e_l: Vector3<f64>,
    pub n_l: Vector3<f64>,
    /// Local geodetic down at the station, in `l`.
    pub down_l: Vector3<f64>,
}

/// Surface appearance of an object primitive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Material {
    /// Galvanized pole.
    Metal,
    /// Sign panel with a high-contrast pattern; `style` picks colours.
    Sign {
        seed: u64,
        style: u8,
    },
    Bark {
        seed: u64,
    },
    Foliage {
        seed: u64,
    },
    /// Facade with a window grid; `wall` RGB albedo.
    Facade {
        seed: u64,
        wall: [f32; 3],
    },
    Roof,
    /// Car body colour.
    Paint {
        rgb: [f32; 3],
    },
    /// Car windows and tyres.
    DarkGlass,
}

/// Primitive shapes in an object's own frame `o` (x along the road, y right,
/// z down; origin on the ground).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Vertical cylinder, axis along z from z = 0 (ground) up to z = −height.
    Cylinder { radius: f64, height: f64 },
    /// Axis-aligned box between two corners.
    Box {
        min: Vector3<f64>,
        max: Vector3<f64>,
    },
    /// Sphere.
    Sphere { centre: Vector3<f64>, radius: f64 },
}

/// A placed primitive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Primitive {
    /// Along-track position (for windowing) [m].
    pub s: f64,
    /// Origin of the object frame in `l` [m].
    pub origin_l: Vector3<f64>,
    /// `C_lo`: object → local.
    pub c_lo: Matrix3<f64>,
    pub shape: Shape,
    pub material: Material,
    /// Bounding sphere in the object frame: centre and radius [m].
    pub bound_o: Vector3<f64>,
    pub bound_r: f64,
}

impl Shape {
    fn bound(&self) -> (Vector3<f64>, f64) {
        match *self {
            Shape::Cylinder { radius, height } => (
                Vector3::new(0.0, 0.0, -0.5 * height),
                (radius * radius + 0.25 * height * height).sqrt(),
            ),
            Shape::Box { min, max } => ((min + max) * 0.5, (max - min).norm() * 0.5),
            Shape::Sphere { centre, radius } => (centre, radius),
        }
    }
}

/// Another car driving along the road at constant speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vehicle {
    /// Along-track position at the trajectory's first epoch [m].
    pub s0: f64,
    /// Along-track speed [m/s] (negative: oncoming).
    pub speed: f64,
    /// Lateral offset of its centre [m].
    pub w: f64,
    /// Length, width, body height [m].
    pub size: Vector3<f64>,
    pub rgb: [f32; 3],
}

/// A tape mark painted on the road: a bright stripe with dark disks on its
/// centre line (see [`crate::sim::tapes::TapeTarget`]). Its geometry is the mark's
/// true surface frame, not the road coordinates (s, w): the disks are drawn around
/// their true 3-D positions, so their images are what the survey predicts, to the
/// station interpolation's height error (≪ 1 mm).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneTape {
    /// Along-track position [m].
    pub s: f64,
    /// Centre of the stripe on the lane centre, in `l` [m].
    pub c_l: Vector3<f64>,
    /// Along-travel and across (right) unit axes of the mark's surface, in `l`.
    pub t_l: Vector3<f64>,
    pub e_l: Vector3<f64>,
    pub half_width_m: f64,
    pub half_length_m: f64,
    /// Lateral offsets of the disk centres along `e_l` [m] and their radius.
    pub dots_w_m: Vec<f64>,
    pub dot_radius_m: f64,
}

/// The world: road stations, static primitives sorted by s, vehicles.
#[derive(Debug, Clone)]
pub struct Scene {
    pub frame: LocalFrame,
    pub params: SceneParams,
    pub section: CrossSection,
    /// Along-track distance of `stations[0]` [m] (negative: extension before start).
    pub s_first: f64,
    pub ds: f64,
    pub stations: Vec<Station>,
    pub primitives: Vec<Primitive>,
    pub vehicles: Vec<Vehicle>,
    /// Time of the trajectory's first epoch (vehicle motion reference) [s].
    pub t0: f64,
    /// Seed for textures.
    pub seed: u64,
    /// Tape marks, sorted by s (none unless [`Scene::add_tapes`] is called).
    pub tapes: Vec<SceneTape>,
}

fn param_err(name: &'static str, value: f64, reason: &'static str) -> SimError {
    SimError::Parameter {
        name,
        value,
        reason,
    }
}

fn orthonormal(t: Vector3<f64>, e: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let t = t.normalize();
    let e = (e - t * t.dot(&e)).normalize();
    (t, e, t.cross(&e))
}

impl Scene {
    /// Builds the scene along `traj` (its first epoch is the origin of `l`), placing
    /// objects deterministically from `seed`.
    pub fn from_trajectory(
        traj: &Trajectory,
        params: &SceneParams,
        seed: u64,
    ) -> Result<Scene, SimError> {
        // The road hangs on the vehicle track (the reference point's with a mount).
        let track = traj.vehicle_truth();
        let road_depth = traj.road_depth_m(params.imu_height_m);
        let first = track
            .first()
            .ok_or(param_err("truth.len", 0.0, "trajectory is empty"))?;
        let p = params;
        for (name, v) in [
            ("station_spacing_m", p.station_spacing_m),
            ("lane_width_m", p.lane_width_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(param_err(name, v, "must be finite and > 0"));
            }
        }
        for (name, v) in [
            ("imu_height_m", p.imu_height_m),
            ("shoulder_m", p.shoulder_m),
            ("verge_m", p.verge_m),
            ("extension_m", p.extension_m),
            ("dash_m", p.dash_m),
            ("gap_m", p.gap_m),
            ("pole_spacing_m", p.pole_spacing_m),
            ("sign_spacing_m", p.sign_spacing_m),
            ("tree_spacing_m", p.tree_spacing_m),
            ("building_spacing_m", p.building_spacing_m),
            ("vehicles_per_km", p.vehicles_per_km),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(param_err(name, v, "must be finite and ≥ 0"));
            }
        }
        if traj.distance_m.len() != track.len() {
            return Err(param_err(
                "distance_m.len",
                traj.distance_m.len() as f64,
                "must match truth.len",
            ));
        }
        let frame = LocalFrame::new(first.pos);
        let ds = p.station_spacing_m;
        let length = traj.distance_m.last().copied().unwrap_or(0.0);
        let ext = p.extension_m;
        let n_before = (ext / ds).ceil() as usize;
        let n_route = (length / ds).floor() as usize;
        let n_after = (ext / ds).ceil() as usize;
        let mut stations = Vec::with_capacity(n_before + n_route + n_after + 1);

        // Road station at an epoch: surface point imu_height below along body z
        // (with a mount: the reference point itself, on the road, vehicle axes).
        let at_epoch = |k: usize| {
            let st = &track[k];
            let c_lb = frame.c_lb(st);
            let p_l = frame.to_local(&st.pos);
            let down_l = frame.c_ln(&st.pos) * Vector3::z();
            (
                p_l + c_lb.column(2) * road_depth,
                c_lb.column(0).into_owned(),
                c_lb.column(1).into_owned(),
                down_l,
            )
        };
        let (c0, t0v, e0v, d0) = at_epoch(0);
        let (t0v, e0v, n0v) = orthonormal(t0v, e0v);
        for i in (1..=n_before).rev() {
            stations.push(Station {
                c_l: c0 - t0v * (i as f64 * ds),
                t_l: t0v,
                e_l: e0v,
                n_l: n0v,
                down_l: d0,
            });
        }
        let mut k = 0usize;
        let last = track.len() - 1;
        for i in 0..=n_route {
            let s = i as f64 * ds;
            while k + 1 < last && traj.distance_m[k + 1] <= s {
                k += 1;
            }
            let (ka, kb) = (k, (k + 1).min(last));
            let (sa, sb) = (traj.distance_m[ka], traj.distance_m[kb]);
            let a = if sb > sa {
                ((s - sa) / (sb - sa)).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (ca, ta, ea, da) = at_epoch(ka);
            let (cb, tb, eb, db) = at_epoch(kb);
            let (t, e, n) = orthonormal(ta.lerp(&tb, a), ea.lerp(&eb, a));
            stations.push(Station {
                c_l: ca.lerp(&cb, a),
                t_l: t,
                e_l: e,
                n_l: n,
                down_l: da.lerp(&db, a).normalize(),
            });
        }
        let end = stations[stations.len() - 1];
        for i in 1..=n_after {
            stations.push(Station {
                c_l: end.c_l + end.t_l * (i as f64 * ds),
                ..end
            });
        }
        let mut scene = Scene {
            frame,
            params: p.clone(),
            section: CrossSection::new(p),
            s_first: -(n_before as f64) * ds,
            ds,
            stations,
            primitives: Vec::new(),
            vehicles: Vec::new(),
            t0: traj.t0_sow,
            seed,
            tapes: Vec::new(),
        };
        scene.place_objects(seed);
        Ok(scene)
    }

    /// Paints the tape marks of a simulation (their true surface frames and control
    /// points) on the road.
    pub fn add_tapes(&mut self, marks: &[crate::sim::TapeMark], target: &crate::sim::TapeTarget) {
        for m in marks {
            let c_ln = self.frame.c_ln(&m.pos);
            let c_ls = c_ln * m.c_ns;
            self.tapes.push(SceneTape {
                s: m.s_m,
                c_l: self.frame.to_local(&m.pos),
                t_l: c_ls.column(0).into_owned(),
                e_l: c_ls.column(1).into_owned(),
                half_width_m: 0.5 * target.stripe_width_m,
                half_length_m: 0.5 * target.stripe_length_m,
                dots_w_m: target.points_w_m.clone(),
                dot_radius_m: target.dot_radius_m,
            });
        }
        self.tapes.sort_by(|a, b| a.s.total_cmp(&b.s));
    }

    /// Along-track distance of the last station [m].
    pub fn s_last(&self) -> f64 {
        self.s_first + (self.stations.len() - 1) as f64 * self.ds
    }

    /// Station interpolated at along-track distance `s` (clamped to the ends).
    pub fn station_at(&self, s: f64) -> Station {
        let x = ((s - self.s_first) / self.ds).clamp(0.0, (self.stations.len() - 1) as f64);
        let i = (x.floor() as usize).min(self.stations.len().saturating_sub(2));
        let a = x - i as f64;
        let (p, q) = (
            &self.stations[i],
            &self.stations[(i + 1).min(self.stations.len() - 1)],
        );
        Station {
            c_l: p.c_l.lerp(&q.c_l, a),
            t_l: p.t_l.lerp(&q.t_l, a),
            e_l: p.e_l.lerp(&q.e_l, a),
            n_l: p.n_l.lerp(&q.n_l, a),
            down_l: p.down_l.lerp(&q.down_l, a),
        }
    }

    /// Ground surface point at road coordinates (s, w), in `l`.
    pub fn ground_point(&self, s: f64, w: f64) -> Vector3<f64> {
        let st = self.station_at(s);
        st.c_l + st.e_l * w + st.n_l * self.section.depth(w)
    }

    /// Index of the station nearest to `p_l` (exhaustive scan: deterministic and
    /// independent of any history; ~20 µs for a 20 km route).
    pub fn nearest_station(&self, p_l: &Vector3<f64>) -> usize {
        let mut best = (f64::INFINITY, 0usize);
        for (i, st) in self.stations.iter().enumerate() {
            let d = (st.c_l - p_l).norm_squared();
            if d < best.0 {
                best = (d, i);
            }
        }
        best.1
    }

    /// Object frame at road coordinates (s, w): origin on the ground, z along the
    /// local geodetic vertical (down), x the road direction levelled, y = z × x.
    /// Returns (origin_l, `C_lo`).
    fn object_frame(&self, s: f64, w: f64) -> (Vector3<f64>, Matrix3<f64>) {
        let st = self.station_at(s);
        let z = st.down_l.normalize();
        let x = (st.t_l - z * z.dot(&st.t_l)).normalize();
        let y = z.cross(&x);
        (self.ground_point(s, w), Matrix3::from_columns(&[x, y, z]))
    }

    fn push(&mut self, s: f64, w: f64, shape: Shape, material: Material) {
        let (origin_l, c_lo) = self.object_frame(s, w);
        let (bound_o, bound_r) = shape.bound();
        self.primitives.push(Primitive {
            s,
            origin_l,
            c_lo,
            shape,
            material,
            bound_o,
            bound_r,
        });
    }

    fn place_objects(&mut self, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5ce4_e000);
        let p = self.params.clone();
        let cs = self.section;
        let (pl, pr) = cs.paved();
        let (s0, s1) = (self.s_first + 5.0, self.s_last() - 5.0);
        let gap = |rng: &mut ChaCha8Rng, mean: f64| mean * (0.4 + 1.2 * rng.random::<f64>());

        // Utility poles, right side beyond the ditch.
        if p.pole_spacing_m > 0.0 {
            let mut s = s0 + gap(&mut rng, p.pole_spacing_m);
            while s < s1 {
                let w = pr + cs.verge + 1.0 + rng.random::<f64>();
                let h = 9.0 + 2.0 * rng.random::<f64>();
                self.push(
                    s,
                    w,
                    Shape::Cylinder {
                        radius: 0.14,
                        height: h,
                    },
                    Material::Metal,
                );
                // Cross-arm.
                let arm = Shape::Box {
                    min: Vector3::new(-0.08, -1.2, -h + 0.8),
                    max: Vector3::new(0.08, 1.2, -h + 0.6),
                };
                self.push(s, w, arm, Material::Metal);
                s += p.pole_spacing_m * (0.9 + 0.2 * rng.random::<f64>());
            }
        }
        // Signs on posts on both shoulders' outer edges.
        if p.sign_spacing_m > 0.0 {
            let mut s = s0 + gap(&mut rng, p.sign_spacing_m);
            while s < s1 {
                let right = rng.random::<f64>() < 0.7;
                let w = if right { pr + 1.5 } else { pl - 1.5 };
                let width = 1.2 + 1.8 * rng.random::<f64>();
                let height = 0.8 + 1.2 * rng.random::<f64>();
                let bottom = 2.0 + 0.8 * rng.random::<f64>();
                let top = bottom + height;
                self.push(
                    s,
                    w,
                    Shape::Cylinder {
                        radius: 0.05,
                        height: top,
                    },
                    Material::Metal,
                );
                // Panel faces oncoming traffic of its side: a thin slab across x.
                self.push(
                    s,
                    w,
                    Shape::Box {
                        min: Vector3::new(-0.06, -0.5 * width, -top),
                        max: Vector3::new(-0.02, 0.5 * width, -bottom),
                    },
                    Material::Sign {
                        seed: rng.random(),
                        style: rng.random_range(0..3),
                    },
                );
                s += gap(&mut rng, p.sign_spacing_m);
            }
        }
        // Trees on both sides beyond the verges.
        if p.tree_spacing_m > 0.0 {
            for side in [1.0, -1.0] {
                let edge = if side > 0.0 {
                    pr + cs.verge
                } else {
                    pl - cs.verge
                };
                let mut s = s0 + gap(&mut rng, p.tree_spacing_m);
                while s < s1 {
                    let w = edge + side * (1.5 + 22.0 * rng.random::<f64>().powi(2));
                    let trunk_h = 1.8 + 2.0 * rng.random::<f64>();
                    let crown_r = 1.5 + 2.5 * rng.random::<f64>();
                    let trunk_r = 0.12 + 0.15 * rng.random::<f64>();
                    self.push(
                        s,
                        w,
                        Shape::Cylinder {
                            radius: trunk_r,
                            height: trunk_h + crown_r,
                        },
                        Material::Bark { seed: rng.random() },
                    );
                    self.push(
                        s,
                        w,
                        Shape::Sphere {
                            centre: Vector3::new(0.0, 0.0, -(trunk_h + crown_r * 0.9)),
                            radius: crown_r,
                        },
                        Material::Foliage { seed: rng.random() },
                    );
                    s += gap(&mut rng, p.tree_spacing_m);
                }
            }
        }
        // Buildings at varied setbacks: wall boxes with window facades and a roof slab.
        if p.building_spacing_m > 0.0 {
            for side in [1.0, -1.0] {
                let edge = if side > 0.0 { 0.0 } else { cs.left_edge };
                let mut s = s0 + gap(&mut rng, p.building_spacing_m);
                while s < s1 {
                    let len = 8.0 + 22.0 * rng.random::<f64>();
                    let depth = 8.0 + 12.0 * rng.random::<f64>();
                    let height = 3.5 + 3.2 * rng.random_range(1..6) as f64;
                    let setback = p.building_setback_min_m
                        + (p.building_setback_max_m - p.building_setback_min_m).max(0.0)
                            * rng.random::<f64>();
                    let w = edge + side * (setback + 0.5 * depth);
                    let shade = 0.35 + 0.4 * rng.random::<f32>();
                    let tint = [
                        shade * (0.9 + 0.25 * rng.random::<f32>()),
                        shade * (0.85 + 0.15 * rng.random::<f32>()),
                        shade * (0.7 + 0.2 * rng.random::<f32>()),
                    ];
                    self.push(
                        s + 0.5 * len,
                        w,
                        Shape::Box {
                            min: Vector3::new(-0.5 * len, -0.5 * depth, -height),
                            max: Vector3::new(0.5 * len, 0.5 * depth, 0.5),
                        },
                        Material::Facade {
                            seed: rng.random(),
                            wall: tint,
                        },
                    );
                    self.push(
                        s + 0.5 * len,
                        w,
                        Shape::Box {
                            min: Vector3::new(-0.5 * len - 0.3, -0.5 * depth - 0.3, -height - 0.4),
                            max: Vector3::new(0.5 * len + 0.3, 0.5 * depth + 0.3, -height),
                        },
                        Material::Roof,
                    );
                    s += len + gap(&mut rng, p.building_spacing_m);
                }
            }
        }
        self.primitives.sort_by(|a, b| a.s.total_cmp(&b.s));

        // Vehicles: same direction in the lanes left of ours, oncoming beyond the
        // centre line; constant speeds.
        if p.vehicles_per_km > 0.0 {
            let n = ((s1 - s0) / 1000.0 * p.vehicles_per_km).round() as usize;
            for i in 0..n {
                let oncoming = i % 2 == 1 || cs.lanes_each_way < 2;
                let w = if oncoming {
                    let lane = rng.random_range(0..cs.lanes_each_way) as f64;
                    cs.centre - (lane + 0.5) * cs.lane_width
                } else {
                    -(rng.random_range(1..cs.lanes_each_way) as f64) * cs.lane_width
                };
                let speed = 20.0 + 10.0 * rng.random::<f64>();
                let colours = [
                    [0.8, 0.1, 0.1],
                    [0.1, 0.2, 0.6],
                    [0.85, 0.85, 0.85],
                    [0.1, 0.1, 0.1],
                    [0.5, 0.5, 0.55],
                ];
                self.vehicles.push(Vehicle {
                    s0: s0 + (s1 - s0) * rng.random::<f64>(),
                    speed: if oncoming { -speed } else { speed },
                    w,
                    size: Vector3::new(4.6, 1.8, 1.0 + 0.5 * rng.random::<f64>()),
                    rgb: colours[rng.random_range(0..colours.len())],
                });
            }
        }
    }

    /// The vehicles' primitives at time `t` [s], appended to `out` (cleared first).
    /// Vehicles on the driven lane itself are never generated; those off the modelled
    /// road are skipped.
    pub fn vehicle_primitives(&self, t: f64, out: &mut Vec<Primitive>) {
        out.clear();
        for v in &self.vehicles {
            let s = v.s0 + v.speed * (t - self.t0);
            if !(s > self.s_first && s < self.s_last()) {
                continue;
            }
            let st = self.station_at(s);
            let (x, e, z) = orthonormal(st.t_l, st.e_l);
            let x = if v.speed < 0.0 { -x } else { x };
            let e = if v.speed < 0.0 { -e } else { e };
            let c_lo = Matrix3::from_columns(&[x, e, z]);
            let origin_l = self.ground_point(s, v.w);
            let (l, w, h) = (v.size.x, v.size.y, v.size.z);
            let parts = [
                (
                    Shape::Box {
                        min: Vector3::new(-0.5 * l, -0.5 * w, -(h + 0.3)),
                        max: Vector3::new(0.5 * l, 0.5 * w, -0.3),
                    },
                    Material::Paint { rgb: v.rgb },
                ),
                (
                    Shape::Box {
                        min: Vector3::new(-0.3 * l, -0.45 * w, -(h + 0.75)),
                        max: Vector3::new(0.2 * l, 0.45 * w, -h),
                    },
                    Material::DarkGlass,
                ),
                (
                    Shape::Box {
                        min: Vector3::new(-0.4 * l, -0.48 * w, -0.4),
                        max: Vector3::new(0.4 * l, 0.48 * w, 0.0),
                    },
                    Material::DarkGlass,
                ),
            ];
            for (shape, material) in parts {
                let (bound_o, bound_r) = shape.bound();
                out.push(Primitive {
                    s,
                    origin_l,
                    c_lo,
                    shape,
                    material,
                    bound_o,
                    bound_r,
                });
            }
        }
    }
}
