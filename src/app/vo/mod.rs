//! `georef vo`: relative camera motion between frames of a data set, from the KLT
//! tracker (`vision::track`), the camera model (`vision::camera_model`) and the
//! essential-matrix estimator (`vision::motion`), written as `rel.csv`.
//!
//! Frames are processed in order with a lookahead of [`LOOKAHEAD`] frames, so that a
//! pair (a, b) is estimated from tracks seen in at least [`MIN_TRACK_LEN`] frames
//! (the seed's rule), counting frames after b. With `--poses` (KITTI `poses.txt`, the
//! default for `--format kitti` when present) the rotation and translation-direction
//! errors against the reference are printed.

pub mod capture;
pub mod dataset;
pub mod gyro;
mod heading;
pub mod lines;
pub mod plot;

use crate::sim::target::read_gray_png;
use crate::vision::bayer_rggb_to_gray_u8;
use crate::vision::lines::detect::LineDetectorConfig;
use crate::vision::lines::matching::LineFeature;
use crate::vision::lines::motion::fuse_pair_estimates;
use crate::vision::motion::{MotionOptions, MotionStatus, estimate_motion};
use crate::vision::{CameraModel, Tracker, TrackerConfig};
use anyhow::{Context, Result, bail};
use heading::DirectionHistory;
pub use lines::Features;
use lines::{LineFront, LinePathOptions, PointPair};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
use std::io::Write;
use std::path::{Path, PathBuf};

pub use crate::vision::config::{MIN_TRACK_LEN, ROTATION_FLOOR_PX};
/// Frames processed after b before the pair (a, b) is estimated.
pub const LOOKAHEAD: usize = MIN_TRACK_LEN - 1;

#[derive(clap::Args, Debug)]
pub struct VoArgs {
    /// Data set folder (KITTI odometry sequence, EuRoC `mav0`'s parent or `mav0`).
    #[arg(long)]
    pub dataset: PathBuf,
    #[arg(long, value_enum)]
    pub format: VoFormat,
    /// Camera model: our TOML; default the data set's own calibration.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Use every K-th frame (3 on 10 Hz KITTI is the seed's ~3 frames/s).
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// First frame index.
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// Number of frames to use (after striding); default all.
    #[arg(long)]
    pub count: Option<usize>,
    #[arg(long)]
    pub out: PathBuf,
    /// Reference poses (KITTI `poses.txt` layout) to evaluate against.
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// Configuration file: its `[vision]` section (tracker, mask, track rule, floor)
    /// is used; the other sections are ignored here.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Tracks used for motion are seen in at least this many frames [default: the
    /// configuration's `vision.min_track_len`, 5].
    #[arg(long)]
    pub min_track_len: Option<usize>,
    /// Do not use the data set's gyro as a rotation prior.
    #[arg(long)]
    pub no_gyro_prior: bool,
    /// Per-pair errors against the reference, as CSV.
    #[arg(long)]
    pub errors: Option<PathBuf>,
    /// Track on 2×2 bins (2), the full image (1), or by frame size (0) [default:
    /// `vision.bin`, 0].
    #[arg(long)]
    pub bin: Option<usize>,
    /// Rotation covariance floor: 1σ of an image shift common to all tracks [px]
    /// [default: the configuration's `vision.rotation_floor_px`, 0.15].
    #[arg(long)]
    pub rotation_floor_px: Option<f64>,
    /// Correspondences the motion comes from [default: the configuration's
    /// `vision.features`, `both`].
    #[arg(long, value_enum)]
    pub features: Option<Features>,
    /// Folder for the rotation plots (the seed's Figs. 49–50: points, lines and both
    /// against the reference, raw and median + moving-average filtered); all three
    /// feature sets are then estimated and reported.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum VoFormat {
    /// KITTI odometry sequence: `image_0/`, `calib.txt`, `times.txt`, `poses.txt`.
    Kitti,
    /// EuRoC ASL layout: `mav0/cam0` (and `mav0/imu0` as the gyro reference).
    Euroc,
    /// A georef capture (`.mcap`) with `/camera/image`; the LN-200 gives the gyro
    /// prior, `/truth/nav` (simulated captures) the reference.
    Capture,
}

/// A frame of a data set: its index, time [s] and image, not yet decoded (frames
/// the stride skips are never decoded).
#[derive(Debug, Clone)]
pub struct RawFrame {
    pub index: usize,
    pub t: f64,
    pub image: RawImage,
}

#[derive(Debug, Clone)]
pub enum RawImage {
    /// An 8-bit PNG file (grey or colour, reduced to grey).
    Png(PathBuf),
    /// 8-bit Bayer RGGB mosaic, row-major.
    BayerRggb {
        width: usize,
        height: usize,
        data: Vec<u8>,
    },
    /// 8-bit grey, row-major.
    Gray {
        width: usize,
        height: usize,
        data: Vec<u8>,
    },
}

impl RawImage {
    /// Width, height and 8-bit grey pixels.
    pub fn to_gray(&self) -> Result<(usize, usize, Vec<u8>)> {
        match self {
            Self::Png(p) => read_gray_png(p).with_context(|| format!("{}", p.display())),
            Self::BayerRggb {
                width,
                height,
                data,
            } => {
                let mut gray = Vec::new();
                bayer_rggb_to_gray_u8(data, *width, *height, &mut gray);
                Ok((*width, *height, gray))
            }
            Self::Gray {
                width,
                height,
                data,
            } => Ok((*width, *height, data.clone())),
        }
    }
}

/// The tracker's grey image of a frame and how its pixels map to the sensor's:
/// sensor pixel = `scale · p + offset` (what the camera model takes).
#[derive(Debug, Clone)]
pub struct TrackerImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
    pub scale: f64,
    pub offset: f64,
}

impl TrackerImage {
    /// Tracker pixel → sensor pixel.
    pub fn to_sensor(&self, p: &Vector2<f64>) -> Vector2<f64> {
        p * self.scale + Vector2::repeat(self.offset)
    }
}

impl RawImage {
    /// The grey image the tracker sees, at full resolution (`bin` 1) or binned 2×2
    /// (`bin` 2: a Bayer quad per pixel, a quarter of the tracking cost).
    pub fn to_tracker_image(&self, bin: usize) -> Result<TrackerImage> {
        let bayer = matches!(self, Self::BayerRggb { .. });
        let (w, h, full) = match (self, bin) {
            (
                Self::BayerRggb {
                    width,
                    height,
                    data,
                },
                2,
            ) => {
                let mut g = Vec::new();
                crate::vision::bayer_rggb_to_gray_half(data, *width, *height, &mut g);
                return Ok(TrackerImage {
                    width: width / 2,
                    height: height / 2,
                    data: g,
                    scale: 2.0,
                    offset: 0.5,
                });
            }
            _ => self.to_gray()?,
        };
        match bin {
            // The Bayer window mean at u is centred at sensor u + ½.
            1 => Ok(TrackerImage {
                width: w,
                height: h,
                data: full,
                scale: 1.0,
                offset: if bayer { 0.5 } else { 0.0 },
            }),
            2 => {
                let mut g = Vec::new();
                crate::vision::gray_half(&full, w, h, &mut g);
                Ok(TrackerImage {
                    width: w / 2,
                    height: h / 2,
                    data: g,
                    scale: 2.0,
                    offset: 0.5,
                })
            }
            _ => bail!("bin {bin}: only 1 and 2 are supported"),
        }
    }
}

/// Frames in time order (a capture is read as it goes, so memory stays at a few frames).
pub type Frames = Box<dyn Iterator<Item = Result<RawFrame>>>;

/// What a data set gives besides its frames.
#[allow(missing_debug_implementations)] // holds an iterator and a trait object
pub struct Dataset {
    pub frames: Frames,
    pub camera: CameraModel,
    /// The data set's own reference for the evaluation, if it has one.
    pub reference: Option<Box<dyn Reference>>,
    /// Gyro-predicted rotation between two frame times, if the data set has a gyro.
    pub gyro: Option<gyro::GyroPrior>,
}

/// A reference relative motion for a pair of frames.
pub trait Reference {
    /// A short description for the report.
    fn name(&self) -> String;
    /// `R_c0_c1` (camera-1 coordinates into camera-0 coordinates) and, when the
    /// reference has positions, camera 1's centre in camera-0 coordinates [m].
    fn relative(&self, row: &RelRow) -> Option<(Matrix3<f64>, Option<Vector3<f64>>)>;
    /// Pairs whose reference is not a measurement (e.g. interpolated across a gap),
    /// reported and left out of the figures; see [`constant_increments`].
    fn unmeasured(&self) -> Vec<usize> {
        Vec::new()
    }
}

/// One `rel.csv` row.
#[derive(Debug, Clone)]
pub struct RelRow {
    pub frame0: usize,
    pub frame1: usize,
    pub t0: f64,
    pub t1: f64,
    /// Rotates camera-1 coordinates into camera-0 coordinates.
    pub q_c0_c1: UnitQuaternion<f64>,
    /// Unit direction of camera 1's centre in camera-0 coordinates.
    pub t_c0: Vector3<f64>,
    pub inliers: usize,
    pub status: String,
    /// Covariance of the rotation error `log(R_true R̂ᵀ)` [rad², camera-0 axes] from
    /// the estimator (not written to `rel.csv`; the evaluation checks it).
    pub rot_cov: Matrix3<f64>,
}

pub const REL_HEADER: &str = "frame0,frame1,t0,t1,qw,qx,qy,qz,tx,ty,tz,inliers,status";

pub fn run(a: VoArgs) -> Result<()> {
    if a.stride == 0 {
        bail!("--stride must be at least 1");
    }
    let mut vision = match &a.config {
        Some(p) => crate::config::Config::load(p)?.vision,
        None => crate::vision::VisionConfig::default(),
    };
    if let Some(n) = a.min_track_len {
        vision.min_track_len = n;
    }
    if let Some(f) = a.rotation_floor_px {
        vision.rotation_floor_px = f;
    }
    if let Some(b) = a.bin {
        vision.bin = b;
    }
    if let Some(f) = a.features {
        vision.features = f;
    }
    vision
        .validate()
        .map_err(|e| anyhow::anyhow!("{e} (from --config or the command line)"))?;
    crate::config::log_values(&VisionSection { vision: &vision });
    let ds = open_dataset(&a)?;
    let camera = match &a.calib {
        Some(p) => CameraModel::from_toml(p).with_context(|| format!("{}", p.display()))?,
        None => ds.camera,
    };
    let reference: Option<Box<dyn Reference>> = match &a.poses {
        Some(p) => Some(Box::new(KittiPoses::read(p)?)),
        None => ds.reference,
    };
    tracing::info!(
        "vo: {} (stride {}, start {}), camera {}×{} fx {:.2} fy {:.2} cx {:.2} cy {:.2}, gyro prior {}",
        a.dataset.display(),
        a.stride,
        a.start,
        camera.width,
        camera.height,
        camera.fx,
        camera.fy,
        camera.cx,
        camera.cy,
        if ds.gyro.is_some() && !a.no_gyro_prior {
            "on"
        } else {
            "off"
        }
    );
    let frames = ds
        .frames
        .skip(a.start)
        .step_by(a.stride)
        .take(a.count.unwrap_or(usize::MAX));
    let mut settings =
        VoSettings::from_config(&vision, if a.no_gyro_prior { None } else { ds.gyro });
    settings.compare = a.plot.is_some();
    let (rows, compared) = estimate_compared(frames, &camera, &settings)?;
    if rows.is_empty() {
        bail!("fewer than 2 frames selected");
    }
    write_rel(&a.out, &rows)?;
    println!("{} pairs written to {}", rows.len(), a.out.display());
    let mut counts = std::collections::BTreeMap::<&str, usize>::new();
    for r in &rows {
        *counts.entry(r.status.as_str()).or_default() += 1;
    }
    let counts: Vec<String> = counts.iter().map(|(s, n)| format!("{n} {s}")).collect();
    println!("status: {}", counts.join(", "));
    let mags: Vec<f64> = rows
        .iter()
        .map(|r| r.q_c0_c1.angle().to_degrees())
        .collect();
    println!(
        "rotation per pair: median {:.4}° max {:.4}°",
        quantile(&mags, 0.5),
        quantile(&mags, 1.0)
    );
    if let Some(reference) = reference {
        println!("features: {}", settings.features.as_str());
        report(&rows, reference.as_ref(), a.errors.as_deref())?;
        for (f, alt) in &compared {
            if *f != settings.features {
                println!("features: {} (for comparison)", f.as_str());
                report(alt, reference.as_ref(), None)?;
            }
        }
        if let Some(dir) = &a.plot {
            plot::rotation_figures(dir, &compared, reference.as_ref())?;
            println!("rotation plots written to {}", dir.display());
        }
    }
    Ok(())
}

/// Prints the figures against `reference` (all pairs, and without the pairs whose
/// reference is not a measurement) and optionally writes the per-pair errors.
fn report(rows: &[RelRow], reference: &dyn Reference, errors_csv: Option<&Path>) -> Result<()> {
    let unmeasured = reference.unmeasured();
    let e = evaluate(rows, reference, &[]);
    let line = |what: &str, e: &VoErrors| {
        let dir = if e.dir_deg.is_empty() {
            String::new()
        } else {
            format!(
                "; translation direction median {:.2}° p90 {:.2}°",
                quantile(&e.dir_deg, 0.5),
                quantile(&e.dir_deg, 0.9)
            )
        };
        println!(
            "against {} ({what}): {} pairs, rotation error median {:.4}° p90 {:.4}° max {:.4}°{dir}",
            reference.name(),
            e.rot_deg.len(),
            quantile(&e.rot_deg, 0.5),
            quantile(&e.rot_deg, 0.9),
            quantile(&e.rot_deg, 1.0),
        );
        if !e.rot_nees.is_empty() {
            let n = e.rot_nees.len() as f64;
            // χ²₃: mean 3, median 2.37, 95 % below 7.81.
            println!(
                "  rotation NEES ({} pairs): mean {:.2} median {:.2} (χ²₃: 3, 2.37), {:.0} % above 7.81 (χ²₃: 5 %)",
                e.rot_nees.len(),
                e.rot_nees.iter().sum::<f64>() / n,
                quantile(&e.rot_nees, 0.5),
                100.0 * e.rot_nees.iter().filter(|x| **x > 7.81).count() as f64 / n
            );
        }
    };
    line("all pairs", &e);
    if !unmeasured.is_empty() {
        let frames: Vec<String> = unmeasured.iter().map(usize::to_string).collect();
        println!(
            "reference not measured (constant increments: interpolated) from frame to frame+1 for frames {}",
            frames.join(" ")
        );
        line(
            "measured reference only",
            &evaluate(rows, reference, &unmeasured),
        );
    }
    if let Some(p) = errors_csv {
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("{}", p.display()))?,
        );
        writeln!(
            f,
            "frame0,frame1,rotation_error_deg,direction_error_deg,reference_measured"
        )?;
        for (k, r) in e.rows.iter().enumerate() {
            let d = e.row_dir[k].map_or(String::new(), |d| format!("{d:.6}"));
            writeln!(
                f,
                "{},{},{:.6},{},{}",
                rows[*r].frame0,
                rows[*r].frame1,
                e.rot_deg[k],
                d,
                !spans(&rows[*r], &unmeasured)
            )?;
        }
        f.flush()?;
    }
    Ok(())
}

fn open_dataset(a: &VoArgs) -> Result<Dataset> {
    match a.format {
        VoFormat::Kitti => dataset::kitti(&a.dataset),
        VoFormat::Euroc => dataset::euroc(&a.dataset),
        VoFormat::Capture => capture::open(&a.dataset, a.calib.is_some()),
    }
}

/// `[vision]` as a section, for logging the values in force.
#[derive(serde::Serialize)]
struct VisionSection<'a> {
    vision: &'a crate::vision::VisionConfig,
}

/// How `estimate` works through the frames.
#[derive(Debug)]
pub struct VoSettings {
    /// Tracks used for motion are seen in at least this many frames; the pair (a, b)
    /// is estimated `min_track_len − 1` frames after b.
    pub min_track_len: usize,
    pub tracker: TrackerConfig,
    pub motion: MotionOptions,
    /// The gyro-predicted rotation as a prior of the motion estimate.
    pub gyro: Option<gyro::GyroPrior>,
    /// See [`ROTATION_FLOOR_PX`].
    pub rotation_floor_px: f64,
    /// Track on the full image (1), on 2×2 bins (2), or choose by size (0, see
    /// [`crate::vision::config::resolve_bin`]).
    pub bin: usize,
    /// Correspondences the motion comes from.
    pub features: Features,
    /// The line-segment detector (`features` lines or both).
    pub lines: LineDetectorConfig,
    /// Estimate all three feature sets for every pair (for the comparison plots).
    pub compare: bool,
    /// Fuse each pair's two three-view estimates (see [`fuse_pair_estimates`]).
    pub fuse_windows: bool,
    /// See `vision.max_direction_change_deg` [rad]; 0: off.
    pub max_direction_change: f64,
}

impl Default for VoSettings {
    fn default() -> Self {
        Self {
            min_track_len: MIN_TRACK_LEN,
            tracker: TrackerConfig::default(),
            motion: MotionOptions::default(),
            gyro: None,
            rotation_floor_px: ROTATION_FLOOR_PX,
            bin: 0,
            features: Features::default(),
            lines: LineDetectorConfig::default(),
            compare: false,
            fuse_windows: true,
            max_direction_change: 15f64.to_radians(),
        }
    }
}

impl VoSettings {
    /// The settings a `[vision]` section gives, with or without a gyro prior.
    pub fn from_config(
        vision: &crate::vision::VisionConfig,
        gyro: Option<gyro::GyroPrior>,
    ) -> Self {
        Self {
            min_track_len: vision.min_track_len,
            tracker: vision.tracker(),
            gyro,
            rotation_floor_px: vision.rotation_floor_px,
            bin: vision.bin,
            features: vision.features,
            fuse_windows: vision.fuse_windows,
            max_direction_change: vision.max_direction_change_deg.to_radians(),
            lines: vision.lines,
            ..Self::default()
        }
    }
}

/// Tracks every frame and estimates each consecutive pair (a loop over
/// [`VoStream`]).
pub fn estimate(
    frames: impl Iterator<Item = Result<RawFrame>>,
    camera: &CameraModel,
    s: &VoSettings,
) -> Result<Vec<RelRow>> {
    Ok(estimate_compared(frames, camera, s)?.0)
}

/// The rows of every feature set estimated, by feature set.
pub type ComparedRows = Vec<(Features, Vec<RelRow>)>;

/// [`estimate`], and with `s.compare` the rows of every feature set.
pub fn estimate_compared(
    frames: impl Iterator<Item = Result<RawFrame>>,
    camera: &CameraModel,
    s: &VoSettings,
) -> Result<(Vec<RelRow>, ComparedRows)> {
    let mut vo = VoStream::new(camera, s);
    let mut rows = Vec::new();
    for f in frames {
        rows.extend(vo.push(&f?)?);
    }
    rows.extend(vo.finish());
    Ok((rows, vo.take_compared()))
}

/// The rows of one pair for every feature set computed.
#[derive(Debug, Clone)]
struct PairRows {
    points: RelRow,
    lines: Option<RelRow>,
    both: Option<RelRow>,
}

/// Visual odometry one frame at a time: [`VoStream::push`] tracks a frame and returns
/// the pair (j, j+1) once `min_track_len − 1` frames after j+1 are in (tracks must be
/// seen in that many frames), so a pair comes out that many frames after its `t1`;
/// [`VoStream::finish`] gives the last pairs with the lookahead there is. The daemon's
/// VO worker runs it on the frames of the bus; [`estimate`] on a data set's.
#[allow(missing_debug_implementations)] // holds the tracker
pub struct VoStream<'a> {
    camera: &'a CameraModel,
    s: &'a VoSettings,
    lookahead: usize,
    bin: usize,
    tracker: Option<Tracker>,
    /// Tracker pixel → sensor pixel: scale, offset (see `TrackerImage`).
    to_sensor: (f64, f64),
    /// (data-set index, time) of the frames from sequence number `seen_base` on.
    seen: std::collections::VecDeque<(usize, f64)>,
    /// The line segments of the same frames (when lines are used).
    line_features: std::collections::VecDeque<Vec<LineFeature>>,
    line_front: Option<LineFront>,
    seen_base: usize,
    /// Frames pushed.
    count: usize,
    /// The point pair last estimated (a window's second pair is the next window's
    /// first).
    point_cache: Option<(usize, PointPair)>,
    /// Every feature set's rows, with `s.compare`.
    compared: Vec<PairRows>,
    /// The three-view estimates of the window last used.
    window_cache: Option<WindowCache>,
    /// Where the camera has been heading (see [`DirectionHistory`]).
    heading: DirectionHistory,
}

/// The line-path estimates of one window `(w, w+1, w+2)`: it gives pair `(w, w+1)`
/// now and, fused with the next window's, pair `(w+1, w+2)`.
struct WindowCache {
    window: usize,
    lines: Option<lines::WindowEstimate>,
    both: Option<lines::WindowEstimate>,
}

impl<'a> VoStream<'a> {
    pub fn new(camera: &'a CameraModel, s: &'a VoSettings) -> Self {
        Self {
            camera,
            s,
            lookahead: s.min_track_len.saturating_sub(1),
            bin: crate::vision::config::resolve_bin(s.bin, camera.width, camera.height),
            tracker: None,
            to_sensor: (1.0, 0.0),
            seen: std::collections::VecDeque::new(),
            line_features: std::collections::VecDeque::new(),
            line_front: None,
            seen_base: 0,
            count: 0,
            point_cache: None,
            compared: Vec::new(),
            window_cache: None,
            heading: DirectionHistory::default(),
        }
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> usize {
        self.count
    }

    /// Tracks `f`; returns the pair that became due with it, if any.
    pub fn push(&mut self, f: &RawFrame) -> Result<Option<RelRow>> {
        let bin = self.bin;
        let camera = self.camera;
        let img = f.image.to_tracker_image(bin)?;
        let sensor = (img.width * bin, img.height * bin);
        if sensor.0.abs_diff(camera.width) >= bin || sensor.1.abs_diff(camera.height) >= bin {
            bail!(
                "frame {}: {}×{} pixels (bin {}), the camera model is {}×{}",
                f.index,
                img.width,
                img.height,
                bin,
                camera.width,
                camera.height
            );
        }
        let s = self.s;
        let t = self.tracker.get_or_insert_with(|| {
            // The mask is given in sensor pixels: map it into the tracker's image.
            let mut c = s.tracker.clone();
            let m = |x: f64| (x - img.offset) / img.scale;
            c.mask = c.mask.iter().map(|r| r.mapped(m)).collect();
            Tracker::new(c)
        });
        self.to_sensor = (img.scale, img.offset);
        t.process(&img.data, img.width, img.height);
        if s.features.uses_lines() || s.compare {
            let front = match &mut self.line_front {
                Some(f) => f,
                None => self.line_front.insert(LineFront::new(&s.lines)?),
            };
            self.line_features.push_back(front.features(camera, &img));
        }
        self.seen.push_back((f.index, f.t));
        let k = self.count;
        self.count += 1;
        // Only the frames of pairs still to come are kept.
        while self.seen.len() > self.lookahead + 2 {
            self.seen.pop_front();
            self.line_features.pop_front();
            self.seen_base += 1;
        }
        // Pair (j, j+1) once `lookahead` frames after j+1 are in.
        Ok((k > self.lookahead).then(|| self.pair(k - self.lookahead - 1)))
    }

    /// The pairs not yet given, with the lookahead there is.
    pub fn finish(&mut self) -> Vec<RelRow> {
        if self.tracker.is_none() {
            return Vec::new();
        }
        let first_left = self.count.saturating_sub(self.lookahead + 1);
        (first_left..self.count.saturating_sub(1))
            .map(|j| self.pair(j))
            .collect()
    }

    /// Every feature set's rows so far (with `compare`), by feature set.
    pub fn take_compared(&mut self) -> ComparedRows {
        let rows = std::mem::take(&mut self.compared);
        if rows.is_empty() {
            return Vec::new();
        }
        let mut out = vec![(
            Features::Points,
            rows.iter().map(|r| r.points.clone()).collect(),
        )];
        for (f, pick) in [
            (
                Features::Lines,
                (|r: &PairRows| r.lines.clone()) as fn(&PairRows) -> Option<RelRow>,
            ),
            (Features::Both, |r: &PairRows| r.both.clone()),
        ] {
            let v: Vec<RelRow> = rows.iter().filter_map(pick).collect();
            if !v.is_empty() {
                out.push((f, v));
            }
        }
        out
    }

    /// Ideal normalised coordinates of a tracker pixel.
    fn normalized(&self, p: &Vector2<f64>) -> Vector2<f64> {
        let camera = self.camera;
        let sensor = p * self.to_sensor.0 + Vector2::repeat(self.to_sensor.1);
        camera.undistort(camera.pixel_to_normalized(sensor))
    }

    /// (data-set index, time) of frame number `k`.
    fn frame_at(&self, k: usize) -> (usize, f64) {
        self.seen[k - self.seen_base]
    }

    /// Point correspondences and motion of frames number `k` and `k + 1`.
    fn point_pair(&mut self, k: usize) -> PointPair {
        if let Some((j, p)) = &self.point_cache
            && *j == k
        {
            return p.clone();
        }
        let s = self.s;
        let Some(tracker) = &self.tracker else {
            unreachable!("pairs only after a frame")
        };
        let ((_, t0), (_, t1)) = (self.frame_at(k), self.frame_at(k + 1));
        let (pa, pb, _) = tracker.correspondences(k as u64, k as u64 + 1, s.min_track_len);
        // Ideal (undistorted) normalized coordinates: the epipolar geometry holds
        // for those, not for the distorted ones the pixels give directly.
        let x0: Vec<Vector2<f64>> = pa.iter().map(|p| self.normalized(p)).collect();
        let x1: Vec<Vector2<f64>> = pb.iter().map(|p| self.normalized(p)).collect();
        let mut opts = s.motion.clone();
        opts.rotation_sigma_floor = s.rotation_floor_px / self.camera.fx;
        let prior = s.gyro.as_ref().and_then(|g| g.prior(t0, t1));
        opts.rotation_prior = prior;
        opts.direction_gate = self.heading.gate(s.max_direction_change);
        let motion = estimate_motion(&x0, &x1, &opts);
        let p = PointPair {
            x0,
            x1,
            motion,
            prior,
            t0,
            t1,
        };
        self.point_cache = Some((k, p.clone()));
        p
    }

    /// Normalised positions in frames `w`, `w+1`, `w+2` of the tracks seen in all
    /// three (and in at least `min_track_len` frames).
    fn track_triples(&self, w: usize) -> Vec<[Vector2<f64>; 3]> {
        let Some(tracker) = &self.tracker else {
            return Vec::new();
        };
        let k = w as u64;
        tracker
            .tracks()
            .iter()
            .filter(|t| t.age >= self.s.min_track_len)
            .filter_map(|t| {
                Some([
                    self.normalized(&t.position(k)?),
                    self.normalized(&t.position(k + 1)?),
                    self.normalized(&t.position(k + 2)?),
                ])
            })
            .collect()
    }

    /// The pair of frames number `k` and `k + 1`, from the feature set in force,
    /// refused (`inconsistent direction`) when it heads out of the recent pairs'
    /// cone.
    fn pair(&mut self, k: usize) -> RelRow {
        let gate = self.heading.gate(self.s.max_direction_change);
        let mut row = self.estimate_pair(k);
        if row.status == MotionStatus::Ok.as_str() && gate.is_some_and(|g| !g.admits(&row.t_c0)) {
            tracing::debug!(
                "pair {}-{}: direction {:.3} {:.3} {:.3} outside the recent pairs' cone",
                row.frame0,
                row.frame1,
                row.t_c0.x,
                row.t_c0.y,
                row.t_c0.z
            );
            row.status = MotionStatus::InconsistentDirection.to_string();
        }
        self.heading.record(&row.status, &row.t_c0);
        row
    }

    /// See [`Self::pair`].
    fn estimate_pair(&mut self, k: usize) -> RelRow {
        let ((i0, t0), (i1, t1)) = (self.frame_at(k), self.frame_at(k + 1));
        let p = self.point_pair(k);
        let row = |q: UnitQuaternion<f64>,
                   t: Vector3<f64>,
                   inliers: usize,
                   status: String,
                   cov: Matrix3<f64>| RelRow {
            frame0: i0,
            frame1: i1,
            t0,
            t1,
            q_c0_c1: q,
            t_c0: t,
            inliers,
            status,
            rot_cov: cov,
        };
        let m = &p.motion;
        let points = row(
            m.q_c0_c1,
            m.t_c0.into_inner(),
            m.n_inliers,
            m.status.to_string(),
            m.covariance.fixed_view::<3, 3>(0, 0).into_owned(),
        );
        let want = self.s.features;
        if !want.uses_lines() && !self.s.compare {
            return points;
        }
        // The window of three frames: (k, k+1, k+2) while k+2 is in, else
        // (k−1, k, k+1) at the end of the data.
        let (w, second) = if k + 2 < self.count {
            (k, false)
        } else if k > self.seen_base {
            (k - 1, true)
        } else {
            return points;
        };
        let (p01, p12) = if second {
            (self.point_pair(w), p)
        } else {
            let p12 = self.point_pair(w + 1);
            (p, p12)
        };
        let compare = self.s.compare;
        let need_lines = compare || want == Features::Lines;
        let need_both = compare || want == Features::Both;
        // The window before this one estimated this pair as its second pair; at the
        // end of the data (`second`) this pair's window is the cached one itself.
        let (same, earlier) = match self.window_cache.take() {
            Some(c) if c.window == w => (Some(c), None),
            Some(c) if c.window + 1 == w && !second => (None, Some(c)),
            _ => (None, None),
        };
        let current = match same {
            Some(c) => c,
            None => {
                let tracks = self.track_triples(w);
                let b = w - self.seen_base;
                let f = [
                    &self.line_features[b][..],
                    &self.line_features[b + 1][..],
                    &self.line_features[b + 2][..],
                ];
                let o = LinePathOptions {
                    matching: Default::default(),
                    motion: crate::vision::lines::motion::LineMotionOptions {
                        rotation_sigma_floor: self.s.rotation_floor_px / self.camera.fx,
                        ..Default::default()
                    },
                    focal_px: self.camera.fx,
                };
                let est = |with_points: bool| {
                    let e = lines::estimate_window(f, &p01, &p12, &tracks, with_points, &o)?;
                    tracing::debug!(
                        "window {w} ({}): segments {} / {} / {}, matched {}, line inliers {}, rms {:.2} px, status {}",
                        if with_points { "both" } else { "lines" },
                        f[0].len(),
                        f[1].len(),
                        f[2].len(),
                        e.n_matched,
                        e.motion.line_inliers.iter().filter(|x| **x).count(),
                        e.motion.rms_line * self.camera.fx,
                        e.motion.status
                    );
                    Some(e)
                };
                WindowCache {
                    window: w,
                    lines: need_lines.then(|| est(false)).flatten(),
                    both: need_both.then(|| est(true)).flatten(),
                }
            }
        };
        let fuse = self.s.fuse_windows;
        let row_of = |e: &lines::WindowEstimate,
                      before: Option<&lines::WindowEstimate>,
                      with_points: bool| {
            let m = &e.motion;
            let mut pm = if second { m.pair_12() } else { m.pair_01() };
            if let Some(b) = before
                .filter(|b| fuse && lines::determined(m.status) && b.motion.status == m.status)
            {
                match fuse_pair_estimates(&pm, &b.motion.pair_12()) {
                    Some(f) => pm = f,
                    None => tracing::debug!(
                        "pair {i0}-{i1}: its two window estimates do not fuse (covariance not positive definite or not finite), the later one stands"
                    ),
                }
            }
            let n = m.line_inliers.iter().filter(|x| **x).count()
                + if with_points {
                    let pts = if second {
                        &m.point_inliers_12
                    } else {
                        &m.point_inliers_01
                    };
                    pts.iter().filter(|x| **x).count()
                } else {
                    0
                };
            row(
                pm.q_c0_c1,
                pm.t_c0.into_inner(),
                n,
                m.status.to_string(),
                pm.covariance.fixed_view::<3, 3>(0, 0).into_owned(),
            )
        };
        let lines_row = current
            .lines
            .as_ref()
            .map(|e| row_of(e, earlier.as_ref().and_then(|c| c.lines.as_ref()), false));
        let both_row = current
            .both
            .as_ref()
            .map(|e| row_of(e, earlier.as_ref().and_then(|c| c.both.as_ref()), true));
        self.window_cache = Some(current);
        // Without a prediction (points and gyro both failed) the line path has
        // nothing to match under: the points' row, with its failure status, stands.
        let chosen = match want {
            Features::Points => points.clone(),
            Features::Lines => lines_row.clone().unwrap_or_else(|| points.clone()),
            Features::Both => both_row.clone().unwrap_or_else(|| points.clone()),
        };
        if compare {
            self.compared.push(PairRows {
                points,
                lines: lines_row,
                both: both_row,
            });
        }
        chosen
    }
}

pub fn write_rel(path: &Path, rows: &[RelRow]) -> Result<()> {
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("{}", path.display()))?,
    );
    writeln!(f, "{REL_HEADER}")?;
    for r in rows {
        let q = r.q_c0_c1.quaternion();
        writeln!(
            f,
            "{},{},{:.6},{:.6},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{},{}",
            r.frame0,
            r.frame1,
            r.t0,
            r.t1,
            q.w,
            q.i,
            q.j,
            q.k,
            r.t_c0.x,
            r.t_c0.y,
            r.t_c0.z,
            r.inliers,
            r.status
        )?;
    }
    f.flush()?;
    Ok(())
}

/// KITTI `poses.txt`: per line the 3×4 `[R|t]` of camera i in camera 0's frame.
pub fn read_kitti_poses(path: &Path) -> Result<Vec<(Matrix3<f64>, Vector3<f64>)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let mut out = Vec::new();
    for (n, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .with_context(|| format!("{} line {}", path.display(), n + 1))?;
        if v.len() != 12 {
            bail!(
                "{} line {}: {} numbers, not 12",
                path.display(),
                n + 1,
                v.len()
            );
        }
        // `parse` takes "nan" and "inf"; a non-finite pose would also stall the
        // evaluation (nalgebra's rotation projection does not converge on it).
        if let Some(x) = v.iter().find(|x| !x.is_finite()) {
            bail!(
                "{} line {}: {x} is not a finite number",
                path.display(),
                n + 1
            );
        }
        let r = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
        out.push((r, Vector3::new(v[3], v[7], v[11])));
    }
    Ok(out)
}

/// Per-pair errors against a reference [deg].
#[derive(Debug, Default)]
pub struct VoErrors {
    pub rot_deg: Vec<f64>,
    pub dir_deg: Vec<f64>,
    /// Index into the rows of each `rot_deg` entry.
    pub rows: Vec<usize>,
    /// Direction error of each `rot_deg` entry, where there is one.
    pub row_dir: Vec<Option<f64>>,
    /// Rotation NEES `δθᵀ P⁻¹ δθ` (χ² with 3 degrees of freedom when the covariance
    /// is honest), for the rows with an invertible covariance.
    pub rot_nees: Vec<f64>,
}

/// Rotation error (angle of R̂ᵀR) and translation-direction error of every row the
/// reference covers, leaving out the rows spanning a frame increment in `skip`.
pub fn evaluate(rows: &[RelRow], reference: &dyn Reference, skip: &[usize]) -> VoErrors {
    let mut e = VoErrors::default();
    for (k, r) in rows.iter().enumerate() {
        if spans(r, skip) {
            continue;
        }
        let Some((r_ab, t_ab)) = reference.relative(r) else {
            continue;
        };
        let r_est = r.q_c0_c1.to_rotation_matrix();
        let err = Rotation3::from_matrix(&(r_est.matrix().transpose() * r_ab));
        e.rot_deg.push(err.angle().to_degrees());
        e.rows.push(k);
        // The estimator's error convention: R_true = Exp(δθ) R̂, camera-0 axes.
        // (from_matrix re-orthonormalises: reference files are rounded.)
        let dtheta = Rotation3::from_matrix(&(r_ab * r_est.matrix().transpose())).scaled_axis();
        let informative = r.rot_cov.iter().all(|v| v.is_finite()) && r.rot_cov.trace() < 1.0;
        if let Some(info) = r.rot_cov.try_inverse().filter(|_| informative) {
            let nees = (dtheta.transpose() * info * dtheta)[0];
            if nees.is_finite() {
                e.rot_nees.push(nees);
            }
        }
        let dir = t_ab
            .filter(|t| t.norm() > 1e-6 && r.t_c0.norm() > 0.5 && r.status == "ok")
            .map(|t| {
                let c = (t.normalize().dot(&r.t_c0.normalize())).clamp(-1.0, 1.0);
                c.acos().to_degrees()
            });
        if let Some(d) = dir {
            e.dir_deg.push(d);
        }
        e.row_dir.push(dir);
    }
    e
}

/// Reference poses in the KITTI `poses.txt` layout, indexed by frame.
#[derive(Debug)]
pub struct KittiPoses {
    name: String,
    poses: Vec<(Matrix3<f64>, Vector3<f64>)>,
}

impl KittiPoses {
    pub fn read(path: &Path) -> Result<Self> {
        Ok(Self {
            name: path.display().to_string(),
            poses: read_kitti_poses(path)?,
        })
    }
}

impl Reference for KittiPoses {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn relative(&self, row: &RelRow) -> Option<(Matrix3<f64>, Option<Vector3<f64>>)> {
        let (ra, ta) = self.poses.get(row.frame0)?;
        let (rb, tb) = self.poses.get(row.frame1)?;
        // Camera b in camera a: R_ab = R_aᵀ R_b, t_ab = R_aᵀ (t_b − t_a).
        Some((ra.transpose() * rb, Some(ra.transpose() * (tb - ta))))
    }

    fn unmeasured(&self) -> Vec<usize> {
        constant_increments(&self.poses)
    }
}

/// Frames `i` whose reference rotation increment to `i + 1` repeats a neighbour's to
/// within [`CONSTANT_INCREMENT_RAD`] in every component, in runs of at least three.
/// A measured trajectory never does that (a car's attitude wanders by 1e-4–4e-3 rad
/// per frame in `kitti-odom-a`); a reference interpolated or extrapolated across a
/// gap in its own source does. Frames 0–10 of `kitti-odom-a` are such a run: their
/// increments agree to ≤ 8.4e-6 rad, the rounding of its 7-digit matrices.
/// Tolerance of [`constant_increments`]: twice the rounding of 7-digit pose files,
/// a seventh of the smallest natural change seen.
pub const CONSTANT_INCREMENT_RAD: f64 = 2e-5;

pub fn constant_increments(poses: &[(Matrix3<f64>, Vector3<f64>)]) -> Vec<usize> {
    let inc: Vec<Vector3<f64>> = poses
        .windows(2)
        .map(|w| {
            // The vee of the antisymmetric part (sin θ · axis): linear in the file's
            // rounding, where the trace-based angle would amplify it to √ε.
            let m = w[0].0.transpose() * w[1].0;
            Vector3::new(
                m[(2, 1)] - m[(1, 2)],
                m[(0, 2)] - m[(2, 0)],
                m[(1, 0)] - m[(0, 1)],
            ) * 0.5
        })
        .collect();
    let same = |i: usize, j: usize| (inc[i] - inc[j]).amax() < CONSTANT_INCREMENT_RAD;
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=inc.len() {
        if i < inc.len() && same(i - 1, i) {
            continue;
        }
        if i - start >= 3 {
            out.extend(start..i);
        }
        start = i;
    }
    out
}

/// Whether the row's frames span one of the increments `i → i + 1` in `increments`.
fn spans(r: &RelRow, increments: &[usize]) -> bool {
    increments
        .iter()
        .any(|&i| i >= r.frame0.min(r.frame1) && i < r.frame0.max(r.frame1))
}

/// The `q` quantile (nearest rank) of `v`; NaN when empty.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((q * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evaluation_of_the_reference_itself_is_zero_and_of_a_known_error_is_that_error() {
        let yaw = |a: f64| *Rotation3::from_axis_angle(&Vector3::y_axis(), a).matrix();
        let poses = KittiPoses {
            name: "test".into(),
            poses: vec![
                (Matrix3::identity(), Vector3::zeros()),
                (yaw(0.01), Vector3::new(0.0, 0.0, 1.0)),
            ],
        };
        let row = |q: UnitQuaternion<f64>, t: Vector3<f64>| RelRow {
            frame0: 0,
            frame1: 1,
            t0: 0.0,
            t1: 0.1,
            q_c0_c1: q,
            t_c0: t,
            inliers: 100,
            status: "ok".into(),
            rot_cov: Matrix3::identity() * 1e-8,
        };
        let exact = row(
            UnitQuaternion::from_matrix(&yaw(0.01)),
            Vector3::new(0.0, 0.0, 1.0),
        );
        let e = evaluate(&[exact], &poses, &[]);
        assert!(e.rot_deg[0] < 1e-9 && e.dir_deg[0] < 1e-6);
        let off = row(
            UnitQuaternion::from_matrix(&yaw(0.01 + 0.001)),
            Vector3::new(0.0, 0.1f64.sin(), 0.1f64.cos()),
        );
        let e = evaluate(&[off], &poses, &[]);
        assert!((e.rot_deg[0] - 0.001f64.to_degrees()).abs() < 1e-9);
        assert!((e.dir_deg[0] - 0.1f64.to_degrees()).abs() < 1e-9);
    }

    #[test]
    fn kitti_poses_with_a_non_finite_number_are_an_error_naming_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("poses.txt");
        let good = "1 0 0 0 0 1 0 0 0 0 1 0\n";
        std::fs::write(&path, format!("{good}{good}")).unwrap();
        assert_eq!(read_kitti_poses(&path).unwrap().len(), 2);
        std::fs::write(&path, format!("{good}1 0 0 0 0 NaN 0 0 0 0 1 0\n")).unwrap();
        let e = read_kitti_poses(&path).unwrap_err().to_string();
        assert!(
            e.contains("line 2") && e.contains("NaN is not a finite number"),
            "{e}"
        );
    }

    #[test]
    fn constant_rotation_increments_are_found_and_measured_ones_are_not() {
        // A wandering attitude (as measured), with frames 3–8 interpolated at a
        // constant rate, rounded to 7 digits as in KITTI pose files.
        let round7 = |m: Matrix3<f64>| m.map(|v| format!("{v:.6e}").parse::<f64>().unwrap());
        let mut r = Matrix3::identity();
        let mut poses = Vec::new();
        for i in 0..15 {
            poses.push((round7(r), Vector3::new(0.0, 0.0, i as f64)));
            let w = if (3..9).contains(&i) {
                Vector3::new(1e-4, -7e-4, 7e-4)
            } else {
                let s = (i as f64 * 1.7).sin();
                Vector3::new(3e-4 * s, -7e-4 + 5e-4 * s, 7e-4 - 4e-4 * (i as f64).cos())
            };
            r *= Rotation3::from_scaled_axis(w).matrix();
        }
        assert_eq!(constant_increments(&poses), (3..9).collect::<Vec<_>>());
        // A pair spanning one of them is left out; one beside them is not.
        let row = |a: usize, b: usize| RelRow {
            frame0: a,
            frame1: b,
            t0: 0.0,
            t1: 0.0,
            q_c0_c1: UnitQuaternion::identity(),
            t_c0: Vector3::z(),
            inliers: 0,
            status: "ok".into(),
            rot_cov: Matrix3::identity(),
        };
        let skip = constant_increments(&poses);
        assert!(spans(&row(8, 11), &skip));
        assert!(!spans(&row(9, 12), &skip));
        assert!(spans(&row(0, 3), &[2]) && !spans(&row(0, 3), &[3]));
    }
}
