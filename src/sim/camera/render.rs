//! The frame renderer: one ray per *distorted* pixel, cast into the [`Scene`].
//!
//! Why ray casting and not a z-buffered rasterizer: the Table 7 lens is strongly
//! barrel-distorted (an edge pixel sees 33° off-axis, a corner 45°), so an ideal
//! pinhole render to be remapped would need a field of view of ~90° and very uneven
//! sampling; casting the closed-form ray of each distorted pixel is exact and needs
//! no remap or inverse distortion. The road is not a triangle mesh but a ruled
//! surface over the stations, intersected by a bracketed regula-falsi search in the
//! along-track coordinate, which gives every ground hit its road coordinates
//! (s, w) directly — what the markings and asphalt textures are defined in.
//! Objects are binned per frame into 32×32-pixel tiles by a cone test of their
//! bounding spheres against each tile's precomputed ray cone, so a pixel tests
//! only the few primitives that can cover it.
//!
//! Everything per frame happens in the camera frame `c` (stations and primitives
//! are transformed once per frame), which keeps coordinates small. Rows are shared
//! between worker threads in tile-row bands; each band's output depends only on
//! the scene, the pose and the frame seed, so the bytes are identical for any
//! thread count.

use super::mount::CameraPose;
use super::scene::{Material, Primitive, Scene, Shape};
use super::texture::{
    Footprint, band_coverage, fbm2, fbm2_aniso, fbm3, floor_fast, hash3, pulse_coverage, unit,
    value2,
};
use crate::vision::camera_model::CameraModel;
use nalgebra::{Matrix3, Vector2, Vector3};
use rand::Rng;
use std::sync::Mutex;

/// Tile edge [pixels].
const TILE: usize = 32;

/// Photometric and performance settings.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderConfig {
    /// Full-well capacity [e⁻]; the 8-bit output spans 0 … full well.
    pub full_well_e: f64,
    /// Read noise [e⁻ rms].
    pub read_noise_e: f64,
    /// Fraction of full well reached by a radiance of 1 (white paper in sun).
    pub exposure: f64,
    /// Black level [DN].
    pub black_dn: f64,
    /// Direction to the sun in the local NED frame `l` (unit vector).
    pub sun_l: Vector3<f64>,
    /// Scene modelled up to this far ahead [m].
    pub max_range_m: f64,
    /// Worker threads (output does not depend on it).
    pub threads: usize,
}

impl Default for RenderConfig {
    fn default() -> Self {
        let (el, az) = (40f64.to_radians(), 150f64.to_radians());
        Self {
            full_well_e: 12_000.0,
            read_noise_e: 12.0,
            exposure: 0.8,
            black_dn: 3.0,
            sun_l: Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), -el.sin()),
            max_range_m: 450.0,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get().min(4)),
        }
    }
}

/// A tile's ray cone: unit axis, cos and sin of its half-angle.
#[derive(Debug, Clone, Copy)]
struct Tile {
    axis: Vector3<f64>,
    cos_h: f64,
    sin_h: f64,
}

/// A station in camera coordinates.
#[derive(Debug, Clone, Copy, Default)]
struct CamStation {
    c: Vector3<f64>,
    t: Vector3<f64>,
    e: Vector3<f64>,
    n: Vector3<f64>,
}

/// A tape mark in camera coordinates (index into `Scene::tapes`).
#[derive(Debug, Clone, Copy)]
struct CamTape {
    idx: usize,
    c: Vector3<f64>,
    t: Vector3<f64>,
    e: Vector3<f64>,
}

/// A primitive prepared for one frame.
#[derive(Debug, Clone, Copy)]
struct FramePrim {
    /// `C_oc`: camera → object.
    c_oc: Matrix3<f64>,
    /// Camera centre in the object frame.
    cam_o: Vector3<f64>,
    /// Sun direction in the object frame.
    sun_o: Vector3<f64>,
    shape: Shape,
    material: Material,
}

/// Everything a worker needs for one frame (shared, read-only).
struct FrameCtx<'a> {
    cam: &'a CameraModel,
    cfg: &'a RenderConfig,
    scene: &'a Scene,
    rays: &'a [[f32; 4]],
    tiles_x: usize,
    tile_offsets: &'a [usize],
    tile_items: &'a [u32],
    prims: &'a [FramePrim],
    stations: &'a [CamStation],
    tapes: &'a [CamTape],
    /// Along-track distance of `stations[0]` and the camera's window index.
    s_win0: f64,
    sig_cam: f64,
    /// Rays whose elevation sine exceeds this cannot reach the ground (sky).
    ground_max_up: f64,
    sun_c: Vector3<f64>,
    down_c: Vector3<f64>,
    frame_seed: u64,
}

/// Renders Bayer RGGB frames; all buffers are allocated in [`Renderer::new`]
/// (per-frame lists only grow to their working size once).
#[derive(Debug)]
pub struct Renderer {
    camera: CameraModel,
    pub config: RenderConfig,
    /// Per pixel: camera-frame unit ray (x, y, z) and angular size [rad].
    rays: Vec<[f32; 4]>,
    tiles: Vec<Tile>,
    tiles_x: usize,
    stations: Vec<CamStation>,
    tapes: Vec<CamTape>,
    prims: Vec<FramePrim>,
    vehicle_prims: Vec<Primitive>,
    /// Per frame primitive: bounding-sphere direction, cos β, sin β (β its angular
    /// radius), or `None` when the camera is inside it (every tile).
    bound_dirs: Vec<Option<(Vector3<f64>, f64, f64)>>,
    tile_offsets: Vec<usize>,
    tile_items: Vec<u32>,
    image: Vec<u8>,
}

impl Renderer {
    pub fn new(camera: CameraModel) -> Self {
        Self::with_config(camera, RenderConfig::default())
    }

    pub fn with_config(camera: CameraModel, config: RenderConfig) -> Self {
        let (w, h) = (camera.width, camera.height);
        // One lens inversion per pixel centre on a grid with a one-pixel apron;
        // the angular size is the central difference of the neighbours' rays.
        let (gw, gh) = (w + 2, h + 2);
        let mut grid = Vec::with_capacity(gw * gh);
        for v in 0..gh {
            for u in 0..gw {
                let px = Vector2::new(u as f64 - 1.0, v as f64 - 1.0);
                grid.push(camera.pixel_ray(px));
            }
        }
        let mut rays = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let at = |du: usize, dv: usize| &grid[(v + dv) * gw + u + du];
                let r = at(1, 1);
                let du = 0.5 * (at(2, 1) - at(0, 1)).norm();
                let dv = 0.5 * (at(1, 2) - at(1, 0)).norm();
                rays.push([r.x as f32, r.y as f32, r.z as f32, du.max(dv) as f32]);
            }
        }
        drop(grid);
        let tiles_x = w.div_ceil(TILE);
        let tiles_y = h.div_ceil(TILE);
        let mut tiles = Vec::with_capacity(tiles_x * tiles_y);
        for ty in 0..tiles_y {
            for tx in 0..tiles_x {
                let (u0, u1) = (tx * TILE, ((tx + 1) * TILE).min(w));
                let (v0, v1) = (ty * TILE, ((ty + 1) * TILE).min(h));
                let at = |u: usize, v: usize| {
                    let r = rays[v * w + u];
                    Vector3::new(r[0] as f64, r[1] as f64, r[2] as f64)
                };
                let mut sum = Vector3::zeros();
                for v in v0..v1 {
                    for u in u0..u1 {
                        sum += at(u, v);
                    }
                }
                let axis = sum.normalize();
                let mut half: f64 = 0.0;
                for v in v0..v1 {
                    for u in u0..u1 {
                        // Each pixel's ray cone is half its angular size wide.
                        let a =
                            axis.dot(&at(u, v)).clamp(-1.0, 1.0).acos() + rays[v * w + u][3] as f64;
                        half = half.max(a);
                    }
                }
                half += 1e-4;
                tiles.push(Tile {
                    axis,
                    cos_h: half.cos(),
                    sin_h: half.sin(),
                });
            }
        }
        let n_tiles = tiles.len();
        let n_st = (config.max_range_m * 2.0) as usize + 64;
        Self {
            camera,
            config,
            rays,
            tiles,
            tiles_x,
            stations: Vec::with_capacity(n_st),
            tapes: Vec::with_capacity(16),
            prims: Vec::with_capacity(4096),
            vehicle_prims: Vec::with_capacity(256),
            bound_dirs: Vec::with_capacity(4096),
            tile_offsets: Vec::with_capacity(n_tiles + 1),
            tile_items: Vec::with_capacity(n_tiles * 16),
            image: vec![0; w * h],
        }
    }

    /// Largest elevation sine (against `down_c`) of the modelled ground seen from
    /// the camera, sampled at five lateral offsets per station, plus a margin for
    /// the ruled surface between samples (1: no sky early-out, e.g. with the
    /// camera under the road).
    fn ground_max_up(&self, down_c: Vector3<f64>, half_width: f64) -> f64 {
        let mut m = -1.0f64;
        for st in &self.stations {
            for k in [-1.0, -0.5, 0.0, 0.5, 1.0] {
                let p = st.c + st.e * (k * half_width);
                let d = p.norm();
                if d < 1.0 {
                    return 1.0;
                }
                m = m.max(-p.dot(&down_c) / d);
            }
        }
        if !m.is_finite() {
            return 1.0;
        }
        (m + 0.02).min(1.0)
    }

    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// The last rendered frame.
    pub fn image(&self) -> &[u8] {
        &self.image
    }

    /// Renders the frame seen from `pose` at time `t` [s] (moves the vehicles) as an
    /// 8-bit Bayer RGGB mosaic, row-major `width × height` (row 0: R G R G …,
    /// row 1: G B G B …). `rng` draws one seed for this frame's sensor noise.
    pub fn render(
        &mut self,
        scene: &Scene,
        pose: &CameraPose,
        t: f64,
        rng: &mut impl Rng,
    ) -> &[u8] {
        let frame_seed: u64 = rng.random();
        let c_cl = pose.c_lc.transpose();
        let to_c = |p_l: &Vector3<f64>| c_cl * (p_l - pose.p_l);

        // Road window around the camera.
        let k_cam = scene.nearest_station(&pose.p_l);
        let back = (10.0 / scene.ds).ceil() as usize;
        let ahead = (self.config.max_range_m / scene.ds).ceil() as usize;
        let k0 = k_cam.saturating_sub(back);
        let k1 = (k_cam + ahead).min(scene.stations.len() - 1);
        self.stations.clear();
        for st in &scene.stations[k0..=k1] {
            self.stations.push(CamStation {
                c: to_c(&st.c_l),
                t: c_cl * st.t_l,
                e: c_cl * st.e_l,
                n: c_cl * st.n_l,
            });
        }
        let s_cam = scene.s_first + k_cam as f64 * scene.ds;
        let s_win0 = scene.s_first + k0 as f64 * scene.ds;
        self.tapes.clear();
        for (idx, tp) in scene.tapes.iter().enumerate() {
            if tp.s > s_cam - 20.0 && tp.s < s_cam + self.config.max_range_m {
                self.tapes.push(CamTape {
                    idx,
                    c: to_c(&tp.c_l),
                    t: c_cl * tp.t_l,
                    e: c_cl * tp.e_l,
                });
            }
        }
        let sun_c = c_cl * self.config.sun_l;
        let down_c = c_cl * scene.stations[k_cam].down_l;

        // Primitives in the window, prepared in camera coordinates.
        let (s_lo, s_hi) = (s_cam - 40.0, s_cam + self.config.max_range_m);
        let i0 = scene.primitives.partition_point(|p| p.s < s_lo);
        let i1 = scene.primitives.partition_point(|p| p.s < s_hi);
        scene.vehicle_primitives(t, &mut self.vehicle_prims);
        self.prims.clear();
        self.tile_offsets.clear();
        self.tile_items.clear();
        let all = scene.primitives[i0..i1].iter().chain(
            self.vehicle_prims
                .iter()
                .filter(|p| p.s > s_lo && p.s < s_hi),
        );
        let dirs = &mut self.bound_dirs;
        dirs.clear();
        for p in all {
            let c_oc = p.c_lo.transpose() * pose.c_lc;
            let centre_c = to_c(&(p.origin_l + p.c_lo * p.bound_o));
            let dist = centre_c.norm();
            if !dist.is_finite() {
                continue;
            }
            let d = if dist <= p.bound_r * 1.001 {
                None
            } else {
                let sb = p.bound_r / dist;
                Some((centre_c / dist, (1.0 - sb * sb).sqrt(), sb))
            };
            // Entirely behind the camera plane: skip.
            if centre_c.z + p.bound_r < 0.0 {
                continue;
            }
            dirs.push(d);
            self.prims.push(FramePrim {
                c_oc,
                cam_o: p.c_lo.transpose() * (pose.p_l - p.origin_l),
                sun_o: p.c_lo.transpose() * self.config.sun_l,
                shape: p.shape,
                material: p.material,
            });
        }
        for tile in &self.tiles {
            self.tile_offsets.push(self.tile_items.len());
            for (i, d) in dirs.iter().enumerate() {
                let hit = match d {
                    None => true,
                    Some((dir, cb, sb)) => {
                        // Angle(axis, dir) ≤ h + β  ⇔  cos ≥ cos(h + β) (when h + β < π).
                        let cos_sum = tile.cos_h * cb - tile.sin_h * sb;
                        let sin_sum = tile.sin_h * cb + tile.cos_h * sb;
                        sin_sum < 0.0 || tile.axis.dot(dir) >= cos_sum
                    }
                };
                if hit {
                    self.tile_items.push(i as u32);
                }
            }
        }
        self.tile_offsets.push(self.tile_items.len());

        let ctx = FrameCtx {
            cam: &self.camera,
            cfg: &self.config,
            scene,
            rays: &self.rays,
            tiles_x: self.tiles_x,
            tile_offsets: &self.tile_offsets,
            tile_items: &self.tile_items,
            prims: &self.prims,
            stations: &self.stations,
            tapes: &self.tapes,
            s_win0,
            sig_cam: (k_cam - k0) as f64,
            ground_max_up: self.ground_max_up(down_c, scene.section.half_width),
            sun_c,
            down_c,
            frame_seed,
        };
        let width = self.camera.width;
        let threads = self.config.threads.max(1);
        if threads == 1 {
            for (ty, band) in self.image.chunks_mut(TILE * width).enumerate() {
                ctx.render_band(ty, band);
            }
        } else {
            let bands = Mutex::new(self.image.chunks_mut(TILE * width).enumerate());
            std::thread::scope(|sc| {
                for _ in 0..threads {
                    sc.spawn(|| {
                        loop {
                            let next = match bands.lock() {
                                Ok(mut it) => it.next(),
                                Err(_) => None,
                            };
                            let Some((ty, band)) = next else { break };
                            ctx.render_band(ty, band);
                        }
                    });
                }
            });
        }
        &self.image
    }
}

/// A ray–primitive hit in the object frame.
#[derive(Debug, Clone, Copy)]
struct Hit {
    t: f64,
    p_o: Vector3<f64>,
    n_o: Vector3<f64>,
    prim: usize,
}

fn intersect(shape: &Shape, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
    const T_MIN: f64 = 1e-3;
    match *shape {
        Shape::Cylinder { radius, height } => {
            let a = d.x * d.x + d.y * d.y;
            if a < 1e-12 {
                return None;
            }
            let b = o.x * d.x + o.y * d.y;
            let c = o.x * o.x + o.y * o.y - radius * radius;
            let disc = b * b - a * c;
            if disc < 0.0 || c < 0.0 {
                return None;
            }
            let t = (-b - disc.sqrt()) / a;
            let z = o.z + t * d.z;
            (t > T_MIN && z <= 0.0 && z >= -height).then(|| {
                let p = o + d * t;
                (t, Vector3::new(p.x, p.y, 0.0) / radius)
            })
        }
        Shape::Box { min, max } => {
            let mut t_in = f64::NEG_INFINITY;
            let mut t_out = f64::INFINITY;
            let mut axis = 0usize;
            let mut sign = 0.0;
            for k in 0..3 {
                if d[k].abs() < 1e-15 {
                    if o[k] < min[k] || o[k] > max[k] {
                        return None;
                    }
                    continue;
                }
                let inv = 1.0 / d[k];
                let (mut t0, mut t1) = ((min[k] - o[k]) * inv, (max[k] - o[k]) * inv);
                let mut s = -1.0;
                if t0 > t1 {
                    std::mem::swap(&mut t0, &mut t1);
                    s = 1.0;
                }
                if t0 > t_in {
                    t_in = t0;
                    axis = k;
                    sign = s;
                }
                t_out = t_out.min(t1);
            }
            if t_in > t_out || t_in <= T_MIN || !t_in.is_finite() {
                return None;
            }
            let mut n = Vector3::zeros();
            n[axis] = sign;
            Some((t_in, n))
        }
        Shape::Sphere { centre, radius } => {
            let oc = o - centre;
            let b = oc.dot(d);
            let c = oc.norm_squared() - radius * radius;
            let disc = b * b - c;
            if disc < 0.0 || c < 0.0 {
                return None;
            }
            let t = -b - disc.sqrt();
            (t > T_MIN).then(|| (t, (oc + d * t) / radius))
        }
    }
}

#[inline]
fn lerp3(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline]
fn scale3(a: [f64; 3], k: f64) -> [f64; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}

/// Zero-mean, unit-variance, near-Gaussian deviate from a 64-bit hash: the
/// Irwin–Hall sum of its four 16-bit quarters as uniforms (bounded at ±3.5σ, which
/// is immaterial for sensor noise, and free of the `ln`/`cos` of Box–Muller).
#[inline]
fn gauss(h: u64) -> f64 {
    let s = (h & 0xffff) + ((h >> 16) & 0xffff) + ((h >> 32) & 0xffff) + (h >> 48);
    // Σ of 4 U(0,1): mean 2, variance 1/3.
    (s as f64 * (1.0 / 65_536.0) - 2.0 + 2.0 / 65_536.0) * 3f64.sqrt()
}

/// Warm start for the ground search: the previous pixel's root (window index) and
/// how much it changed from the pixel before.
#[derive(Debug, Clone, Copy, Default)]
struct GroundHint {
    sig: f64,
    dsig: f64,
    /// dh/dσ at the last root (0: unknown).
    slope: f64,
    valid: bool,
}

/// A ground crossing: height below the surface, ray distance, lateral offset and
/// the interpolated station.
#[derive(Debug, Clone, Copy)]
struct GroundEval {
    h: f64,
    tau: f64,
    w: f64,
    st: CamStation,
}

impl FrameCtx<'_> {
    fn render_band(&self, ty: usize, band: &mut [u8]) {
        let w = self.cam.width;
        let rows = band.len() / w;
        let cfg = self.cfg;
        let dn_per_e = 255.0 / cfg.full_well_e;
        for dv in 0..rows {
            let v = ty * TILE + dv;
            // Ground root of the previous pixel in this row (rows are rendered left
            // to right by one thread, so the warm start is thread-count independent).
            let mut hint = GroundHint::default();
            for u in 0..w {
                let tile = ty * self.tiles_x + u / TILE;
                let rgb = self.shade_pixel(u, v, tile, &mut hint);
                // RGGB: even row R G, odd row G B.
                let ch = (v & 1) + (u & 1);
                let radiance = rgb[ch].max(0.0);
                let e = radiance * cfg.exposure * cfg.full_well_e;
                let noise = (e + cfg.read_noise_e * cfg.read_noise_e).sqrt()
                    * gauss(hash3(u as i64, v as i64, 0x0b5e, self.frame_seed));
                let dn = (e + noise) * dn_per_e + cfg.black_dn;
                // Round to nearest (the cast truncates the non-negative value).
                band[dv * w + u] = (dn + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }

    fn shade_pixel(&self, u: usize, v: usize, tile: usize, hint: &mut GroundHint) -> [f64; 3] {
        let ray = self.rays[v * self.cam.width + u];
        let r = Vector3::new(ray[0] as f64, ray[1] as f64, ray[2] as f64);
        let alpha = ray[3] as f64;

        let mut best: Option<Hit> = None;
        let items = &self.tile_items[self.tile_offsets[tile]..self.tile_offsets[tile + 1]];
        for &i in items {
            let p = &self.prims[i as usize];
            let d_o = p.c_oc * r;
            if let Some((t, n_o)) = intersect(&p.shape, &p.cam_o, &d_o)
                && best.is_none_or(|b| t < b.t)
            {
                best = Some(Hit {
                    t,
                    p_o: p.cam_o + d_o * t,
                    n_o,
                    prim: i as usize,
                });
            }
        }
        let t_obj = best.map_or(f64::INFINITY, |b| b.t);
        let (rgb, dist) = match self.ground(&r, t_obj, alpha, hint) {
            Some((tau, s, w, st_n, st_t, st_e)) => (
                self.shade_ground(&r, tau, s, w, &st_n, &st_t, &st_e, alpha),
                tau,
            ),
            None => match best {
                Some(h) => (self.shade_object(&h, &r, alpha), h.t),
                None => return self.background(&r),
            },
        };
        // Aerial perspective 1 − e^(−d/2500 m): by its series inside the modelled
        // range (x ≤ 0.25: error < 1e-5), `exp` beyond.
        let x = dist / 2500.0;
        let haze = if x < 0.25 {
            x * (1.0 - x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0))))
        } else {
            1.0 - (-x).exp()
        };
        lerp3(rgb, [0.62, 0.68, 0.75], haze)
    }

    fn background(&self, r: &Vector3<f64>) -> [f64; 3] {
        let up = -r.dot(&self.down_c);
        if up < 0.0 {
            // Beyond the modelled ground: distant fields in haze.
            return [0.2, 0.28, 0.14];
        }
        // up^0.625 (= √up · up^⅛) by square roots instead of `powf`.
        let q = up.min(1.0).sqrt();
        let k = q * q.sqrt().sqrt().sqrt();
        let base = lerp3([0.78, 0.82, 0.86], [0.36, 0.52, 0.82], k);
        // Soft clouds on the sky dome (no sharp edges: no corners).
        let c = value2(r.x / (up + 0.1) * 3.0, r.z / (up + 0.1) * 3.0, 77);
        let cloud = ((c - 0.55) * 3.0).clamp(0.0, 1.0) * 0.5;
        lerp3(base, [0.92, 0.92, 0.94], cloud)
    }

    /// Station interpolated at window index `sig`.
    fn station(&self, sig: f64) -> CamStation {
        let n = self.stations.len();
        let x = sig.clamp(0.0, (n - 1) as f64);
        // x ≥ 0: the cast is the floor.
        let i = (x as usize).min(n.saturating_sub(2));
        let a = x - i as f64;
        let (p, q) = (&self.stations[i], &self.stations[(i + 1).min(n - 1)]);
        CamStation {
            c: p.c.lerp(&q.c, a),
            t: p.t.lerp(&q.t, a),
            e: p.e.lerp(&q.e, a),
            n: p.n.lerp(&q.n, a),
        }
    }

    /// Height of the ray below the ground surface where it crosses the
    /// cross-section plane at window index `sig` (> 0: below ground), with the
    /// ray distance, lateral offset and station there. `None` if it does not cross
    /// ahead.
    #[inline]
    fn ground_f(&self, r: &Vector3<f64>, sig: f64) -> Option<GroundEval> {
        let st = self.station(sig);
        let rt = r.dot(&st.t);
        if rt < 1e-3 {
            return None;
        }
        let tau = st.c.dot(&st.t) / rt;
        if tau <= 0.0 {
            return None;
        }
        let d = r * tau - st.c;
        let w = d.dot(&st.e);
        let h = d.dot(&st.n) - self.scene.section.depth(w);
        Some(GroundEval { h, tau, w, st })
    }

    /// Height tolerance of the root: a few per cent of the pixel footprint (a
    /// height error h shifts the texture lookup by at most h/(τ·α) pixels), never
    /// finer than 0.1 mm.
    #[inline]
    fn ground_tol(tau: f64, alpha: f64) -> f64 {
        (0.03 * tau * alpha).max(1e-4)
    }

    /// First ground hit along the ray nearer than `t_max`: (distance, s, w, and the
    /// station's normal, tangent and lateral axes in camera coordinates).
    ///
    /// Starts with a secant iteration from the previous pixel's root (`hint`),
    /// which on the smooth road surface converges in one or two evaluations, and
    /// falls back to the bracketed search from the camera's tangent plane.
    #[allow(clippy::type_complexity)]
    fn ground(
        &self,
        r: &Vector3<f64>,
        t_max: f64,
        alpha: f64,
        hint: &mut GroundHint,
    ) -> Option<(f64, f64, f64, Vector3<f64>, Vector3<f64>, Vector3<f64>)> {
        let n_st = self.stations.len();
        if n_st < 2 || -r.dot(&self.down_c) > self.ground_max_up {
            hint.valid = false;
            return None;
        }
        let ds = self.scene.ds;
        let root = match self.ground_warm(r, alpha, hint) {
            Some(x) => Some(x),
            None => self.ground_bracketed(r, alpha).map(|(x, g)| (x, g, 0.0)),
        };
        let Some((x, g, slope)) = root else {
            hint.valid = false;
            return None;
        };
        *hint = GroundHint {
            sig: x,
            dsig: if hint.valid { x - hint.sig } else { 0.0 },
            slope,
            valid: true,
        };
        if g.tau >= t_max || g.w.abs() > self.scene.section.half_width {
            return None;
        }
        Some((g.tau, self.s_win0 + x * ds, g.w, g.st.n, g.st.t, g.st.e))
    }

    /// Secant iteration from the previous pixel's root extrapolated by its last
    /// step, with the previous slope dh/dσ as the first secant; `None` if it does
    /// not converge quickly (then the caller brackets). Returns the root, the
    /// crossing there and the updated slope.
    fn ground_warm(
        &self,
        r: &Vector3<f64>,
        alpha: f64,
        hint: &GroundHint,
    ) -> Option<(f64, GroundEval, f64)> {
        if !hint.valid {
            return None;
        }
        let sig_lo = self.sig_cam;
        let sig_hi = (self.stations.len() - 1) as f64;
        let mut x1 = (hint.sig + hint.dsig).clamp(sig_lo, sig_hi);
        let mut g1 = self.ground_f(r, x1)?;
        if g1.h.abs() < Self::ground_tol(g1.tau, alpha) {
            return Some((x1, g1, hint.slope));
        }
        // The second point: a Newton step with the previous slope, or the
        // previous root itself.
        let (mut x0, mut g0) = (x1, g1);
        x1 = if hint.slope != 0.0 {
            x1 - g1.h / hint.slope
        } else if hint.dsig.abs() > 1e-9 {
            hint.sig
        } else {
            x1 + 0.01 / self.scene.ds
        }
        .clamp(sig_lo, sig_hi);
        if !x1.is_finite() || x1 == x0 {
            return None;
        }
        g1 = self.ground_f(r, x1)?;
        for _ in 0..4 {
            let den = g1.h - g0.h;
            if den == 0.0 {
                return None;
            }
            let slope = den / (x1 - x0);
            if g1.h.abs() < Self::ground_tol(g1.tau, alpha) {
                return Some((x1, g1, slope));
            }
            let x2 = (x1 - g1.h / slope).clamp(sig_lo, sig_hi);
            if !x2.is_finite() || x2 == x1 {
                return None;
            }
            let g2 = self.ground_f(r, x2)?;
            (x0, g0, x1, g1) = (x1, g1, x2, g2);
        }
        None
    }

    /// Bracketed Illinois search starting at the camera's tangent plane.
    fn ground_bracketed(&self, r: &Vector3<f64>, alpha: f64) -> Option<(f64, GroundEval)> {
        let n_st = self.stations.len();
        let ds = self.scene.ds;
        let sig_lo = self.sig_cam;
        let sig_hi = (n_st - 1) as f64;
        let f = |sig: f64| self.ground_f(r, sig);
        let h = |g: &Option<GroundEval>| g.as_ref().map_or(-1.0, |x| x.h);
        // Initial guess: the tangent plane at the camera's station.
        let st = self.station(self.sig_cam);
        let rn = r.dot(&st.n);
        let guess = if rn > 1e-6 {
            let tau0 = st.c.dot(&st.n) / rn;
            self.sig_cam + (r * tau0 - st.c).dot(&st.t) / ds
        } else {
            sig_hi
        };
        let s0 = if guess.is_finite() {
            guess.clamp(sig_lo, sig_hi)
        } else {
            sig_hi
        };
        let g0 = f(s0);
        let f0 = h(&g0);
        // The tangent-plane guess is usually within centimetres; the bracket doubles.
        let step0 = 0.1 / ds;
        let (mut a, mut fa, mut b, mut fb);
        let mut last = g0;
        if f0 > 0.0 {
            (b, fb) = (s0, f0);
            let mut step = step0;
            loop {
                a = (b - step).max(sig_lo);
                let ga = f(a);
                fa = h(&ga);
                if fa <= 0.0 {
                    break;
                }
                if a <= sig_lo {
                    return None;
                }
                (b, fb) = (a, fa);
                step *= 2.0;
            }
        } else {
            (a, fa) = (s0, f0);
            let mut step = step0;
            loop {
                if a >= sig_hi {
                    return None;
                }
                b = (a + step).min(sig_hi);
                let gb = f(b);
                fb = h(&gb);
                if fb > 0.0 {
                    break;
                }
                (a, fa) = (b, fb);
                step *= 2.0;
            }
        }
        // Illinois regula falsi on [a, b] with f(a) ≤ 0 < f(b).
        let mut side = 0i8;
        let mut x = b;
        for _ in 0..30 {
            if fa == -1.0 || (b - a) * ds < 1e-4 {
                x = 0.5 * (a + b);
            } else {
                x = (a * fb - b * fa) / (fb - fa);
            }
            last = f(x);
            let fx = h(&last);
            let tol = last
                .as_ref()
                .map_or(1e-4, |g| Self::ground_tol(g.tau, alpha));
            if fx.abs() < tol || (b - a) * ds < 1e-5 {
                break;
            }
            if fx > 0.0 {
                (b, fb) = (x, fx);
                if side == 1 {
                    fa *= 0.5;
                }
                side = 1;
            } else {
                (a, fa) = (x, fx);
                if side == -1 {
                    fb *= 0.5;
                }
                side = -1;
            }
        }
        last.map(|g| (x, g))
    }

    #[allow(clippy::too_many_arguments)]
    fn shade_ground(
        &self,
        r: &Vector3<f64>,
        tau: f64,
        s: f64,
        w: f64,
        n: &Vector3<f64>,
        t: &Vector3<f64>,
        e: &Vector3<f64>,
        alpha: f64,
    ) -> [f64; 3] {
        // Anisotropic footprint of the pixel on the ground: an ellipse `base` wide
        // and base / cos_i long along the ray's ground track (a_t, a_e) in (s, w),
        // whose extents along s and w filter the markings.
        let cos_i = r.dot(n).abs().max(0.02);
        let sin_i = (1.0 - cos_i * cos_i).sqrt().max(1e-6);
        let (mut a_t, mut a_e) = (r.dot(t) / sin_i, r.dot(e) / sin_i);
        let base = tau * alpha;
        let fp_s = base * ((a_t / cos_i).powi(2) + a_e * a_e).sqrt();
        let fp_w = base * ((a_e / cos_i).powi(2) + a_t * a_t).sqrt();
        let norm = (a_t * a_t + a_e * a_e).sqrt();
        if norm > 1e-9 {
            (a_t, a_e) = (a_t / norm, a_e / norm);
        } else {
            (a_t, a_e) = (1.0, 0.0);
        }
        let fp = Footprint {
            minor: base,
            major: base / cos_i,
            dir: (a_t, a_e),
        };
        let seed = self.scene.seed;
        let cs = &self.scene.section;
        let (pl, pr) = cs.paved();
        let albedo = if w >= pl && w <= pr {
            // Asphalt: large patches, aggregate, darker wheel paths.
            let patches = fbm2_aniso(s, w, 6.0, 0.8, 0.6, &fp, seed);
            let aggregate = fbm2_aniso(s, w, 0.4, 0.008, 0.8, &fp, seed.wrapping_add(11));
            let lane_w = (w - cs.right_edge + 0.5 * cs.lane_width).rem_euclid(cs.lane_width);
            let track =
                band_coverage(lane_w, 0.5, 1.2, fp_w) + band_coverage(lane_w, 2.4, 3.1, fp_w);
            let g = 0.2 + 0.08 * patches + 0.16 * aggregate - 0.03 * track;
            let mut col = [g, g, g * 1.03];
            if w > cs.right_edge || w < cs.left_edge {
                col = scale3(col, 1.1);
            }
            let (cov, paint) = self.markings(s, w, fp_s, fp_w);
            let col = lerp3(col, paint, cov);
            if self.tapes.is_empty() {
                col
            } else {
                self.paint_tapes(col, s, &(r * tau), fp_s, fp_w)
            }
        } else {
            // Grass verge and fields: clumps, soil patches, gravel strip at the edge.
            let x = if w > pr { w - pr } else { pl - w };
            // Grass is left isotropically filtered (its near-field detail is not
            // what the tracker should lock on to, and it covers much of the frame).
            let fp_iso = fp_s.max(fp_w);
            let clumps = fbm2(s, w, 2.0, 0.02, 0.75, fp_iso, seed.wrapping_add(23));
            let soil =
                (fbm2(s, w, 12.0, 1.5, 0.5, fp_iso, seed.wrapping_add(31)) * 2.5).clamp(0.0, 1.0);
            let grass = [
                0.13 + 0.1 * clumps,
                0.25 + 0.16 * clumps,
                0.07 + 0.05 * clumps,
            ];
            let dirt = [0.3 + 0.1 * clumps, 0.26 + 0.08 * clumps, 0.18];
            let col = lerp3(grass, dirt, soil * 0.6);
            let gravel = band_coverage(x, -1.0, 0.4, fp_w);
            lerp3(
                col,
                [0.35 + 0.15 * clumps, 0.33 + 0.14 * clumps, 0.3],
                gravel,
            )
        };
        let up = -*n;
        let light = 0.45 + 0.7 * up.dot(&self.sun_c).max(0.0);
        scale3(albedo, light)
    }

    /// The tape marks over the asphalt colour `col` at the ground point `p` (camera
    /// coordinates, road coordinate `s`): stripe and disks box-filtered over the
    /// pixel footprint (`fp_s` along, `fp_w` across the road), so that the grey-level
    /// centroid of a disk is unbiased.
    fn paint_tapes(
        &self,
        mut col: [f64; 3],
        s: f64,
        p: &Vector3<f64>,
        fp_s: f64,
        fp_w: f64,
    ) -> [f64; 3] {
        const STRIPE: [f64; 3] = [0.9, 0.9, 0.9];
        const DOT: [f64; 3] = [0.03, 0.03, 0.03];
        for ct in self.tapes {
            let tp = &self.scene.tapes[ct.idx];
            if (s - tp.s).abs() > tp.half_width_m + fp_s + 0.5 {
                continue;
            }
            let d = p - ct.c;
            let (a, b) = (d.dot(&ct.t), d.dot(&ct.e));
            let stripe = band_coverage(a, -tp.half_width_m, tp.half_width_m, fp_s)
                * band_coverage(b, -tp.half_length_m, tp.half_length_m, fp_w);
            if stripe <= 0.0 {
                continue;
            }
            col = lerp3(col, STRIPE, stripe);
            for &w in &tp.dots_w_m {
                let db = b - w;
                let r = (a * a + db * db).sqrt();
                if r > tp.dot_radius_m + fp_s.max(fp_w) {
                    continue;
                }
                // Footprint across the boundary: the extent of the pixel's footprint
                // ellipse along the radial direction.
                let (ga, gb) = if r > 1e-9 {
                    (a / r, db / r)
                } else {
                    (1.0, 0.0)
                };
                let fp = ((ga * fp_s).powi(2) + (gb * fp_w).powi(2)).sqrt().max(1e-6);
                let cov = (0.5 - (r - tp.dot_radius_m) / fp).clamp(0.0, 1.0);
                col = lerp3(col, DOT, cov);
            }
        }
        col
    }

    /// Paint coverage and colour at (s, w).
    fn markings(&self, s: f64, w: f64, fp_s: f64, fp_w: f64) -> (f64, [f64; 3]) {
        let cs = &self.scene.section;
        let p = &self.scene.params;
        let white = [0.8, 0.8, 0.78];
        let yellow = [0.8, 0.65, 0.15];
        let period = (p.dash_m + p.gap_m).max(0.1);
        let duty = p.dash_m / period;
        let mut cov = band_coverage(w, cs.right_edge - 0.15, cs.right_edge, fp_w)
            .max(band_coverage(w, cs.left_edge, cs.left_edge + 0.15, fp_w));
        let mut col = white;
        for k in 1..cs.lanes_each_way {
            let x = cs.right_edge - k as f64 * cs.lane_width;
            let c =
                band_coverage(w, x - 0.06, x + 0.06, fp_w) * pulse_coverage(s, period, duty, fp_s);
            cov = cov.max(c);
            let x = cs.centre - k as f64 * cs.lane_width;
            let c = band_coverage(w, x - 0.06, x + 0.06, fp_w)
                * pulse_coverage(s + 4.0, period, duty, fp_s);
            cov = cov.max(c);
        }
        let yc = if cs.lanes_each_way >= 2 {
            band_coverage(w, cs.centre - 0.17, cs.centre - 0.05, fp_w).max(band_coverage(
                w,
                cs.centre + 0.05,
                cs.centre + 0.17,
                fp_w,
            ))
        } else {
            band_coverage(w, cs.centre - 0.06, cs.centre + 0.06, fp_w)
                * pulse_coverage(s, period, duty, fp_s)
        };
        if yc > cov {
            cov = yc;
            col = yellow;
        }
        if cov <= 0.0 {
            return (0.0, col);
        }
        // Wear: paint missing in blotches, more at small scale.
        let wear = p.marking_wear.clamp(0.0, 1.0);
        let n = fbm2(
            s,
            w,
            0.5,
            0.02,
            0.7,
            fp_s.max(fp_w),
            self.scene.seed.wrapping_add(41),
        );
        let keep = (1.0 - wear * (0.6 + 2.0 * n)).clamp(0.0, 1.0);
        (cov * keep, col)
    }

    fn shade_object(&self, h: &Hit, r: &Vector3<f64>, alpha: f64) -> [f64; 3] {
        let prim = &self.prims[h.prim];
        let d_o = prim.c_oc * r;
        let cos_i = h.n_o.dot(&d_o).abs().max(0.2);
        let fp = h.t * alpha / cos_i;
        let p = h.p_o;
        let n = h.n_o;
        let (albedo, normal) = match prim.material {
            Material::Metal => {
                let g = 0.45 + 0.1 * fbm3(p.x, p.y, p.z, 0.5, 0.05, 0.6, fp, 5);
                ([g, g, g * 1.02], n)
            }
            Material::Sign { seed, style } => (self.sign(&prim.shape, &p, &n, seed, style, fp), n),
            Material::Bark { seed } => {
                let g = fbm3(
                    p.x * 3.0,
                    p.y * 3.0,
                    p.z * 0.5,
                    0.6,
                    0.02,
                    0.7,
                    fp * 3.0,
                    seed,
                );
                let k = 0.22 + 0.25 * g;
                ([k, k * 0.8, k * 0.6], n)
            }
            Material::Foliage { seed } => {
                let a = fbm3(p.x, p.y, p.z, 1.2, 0.03, 0.75, fp, seed);
                let gap = ((a + 0.1) * 4.0).clamp(0.0, 1.0);
                let k = 0.35 + 1.1 * gap;
                let hue = unit(seed) * 0.08;
                (
                    [(0.08 + hue) * k, 0.22 * k, 0.06 * k],
                    n * (0.6 + 0.8 * gap),
                )
            }
            Material::Facade { seed, wall } => {
                (self.facade(&prim.shape, &p, &n, seed, wall, fp), n)
            }
            Material::Roof => ([0.22, 0.2, 0.2], n),
            Material::Paint { rgb } => ([rgb[0] as f64, rgb[1] as f64, rgb[2] as f64], n),
            Material::DarkGlass => ([0.05, 0.06, 0.07], n),
        };
        let light = 0.45 + 0.7 * (-normal).dot(&prim.sun_o).clamp(0.0, 1.5);
        let up = -n.z;
        scale3(albedo, light * (0.9 + 0.1 * up))
    }

    fn sign(
        &self,
        shape: &Shape,
        p: &Vector3<f64>,
        n: &Vector3<f64>,
        seed: u64,
        style: u8,
        fp: f64,
    ) -> [f64; 3] {
        let Shape::Box { min, max } = *shape else {
            return [0.5, 0.5, 0.5];
        };
        if n.x > -0.5 {
            return [0.4, 0.4, 0.42]; // back and edges: bare aluminium
        }
        let (y, z) = (
            (p.y - min.y) / (max.y - min.y),
            (p.z - min.z) / (max.z - min.z),
        );
        let (wdt, hgt) = (max.y - min.y, max.z - min.z);
        let yb = p.y - min.y;
        let zb = p.z - min.z;
        let border =
            1.0 - band_coverage(yb, 0.08, wdt - 0.08, fp) * band_coverage(zb, 0.08, hgt - 0.08, fp);
        let (bg, fg) = match style {
            0 => ([0.05, 0.35, 0.15], [0.9, 0.9, 0.9]),
            1 => ([0.85, 0.7, 0.05], [0.04, 0.04, 0.04]),
            _ => ([0.9, 0.9, 0.9], [0.6, 0.05, 0.05]),
        };
        // "Lettering": a grid of 12-cm blocks, hashed on/off, in rows with gaps.
        let cell = 0.12;
        let (cy, cz) = (floor_fast(yb / cell) as i64, floor_fast(zb / cell) as i64);
        let inside = y > 0.12 && y < 0.88 && z > 0.15 && z < 0.85 && cz % 3 != 2;
        let on = inside && unit(hash3(cy, cz, 0, seed)) < 0.55;
        let mut col = if on { fg } else { bg };
        if border > 0.0 {
            col = lerp3(col, fg, border.min(1.0));
        }
        col
    }

    fn facade(
        &self,
        shape: &Shape,
        p: &Vector3<f64>,
        n: &Vector3<f64>,
        seed: u64,
        wall: [f32; 3],
        fp: f64,
    ) -> [f64; 3] {
        let Shape::Box { min, .. } = *shape else {
            return [0.5, 0.5, 0.5];
        };
        let wall = [wall[0] as f64, wall[1] as f64, wall[2] as f64];
        // Face coordinates: horizontal along the face, height above the base.
        let along = if n.y.abs() > 0.5 {
            p.x - min.x
        } else {
            p.y - min.y
        };
        let height = -p.z;
        let brick = fbm2(along, height, 0.8, 0.05, 0.6, fp, seed);
        let wall = scale3(wall, 0.9 + 0.3 * brick);
        if n.z.abs() > 0.5 {
            return wall;
        }
        let (pitch_h, win_w) = (2.6, 1.3);
        let (pitch_v, win_h, sill) = (3.2, 1.5, 0.9);
        let cx = pulse_coverage(along - 0.6, pitch_h, win_w / pitch_h, fp);
        let cz = pulse_coverage(height - sill, pitch_v, win_h / pitch_v, fp);
        let cov = cx * cz;
        if cov <= 0.0 {
            return wall;
        }
        let (ix, iz) = (
            floor_fast((along - 0.6) / pitch_h) as i64,
            floor_fast((height - sill) / pitch_v) as i64,
        );
        let h = hash3(ix, iz, 1, seed);
        let glass = 0.05 + 0.25 * unit(h);
        let win = [glass * 0.8, glass * 0.9, glass];
        lerp3(wall, win, cov)
    }
}
