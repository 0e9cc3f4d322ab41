//! `georef simulate --scenario … --out FILE.mcap`: a capture of every sensor, as the
//! recorder on the van would write it, from a scenario.
//!
//! Each device's byte stream is produced by the transmitting side of its own codec
//! (LN-200 HDLC frames, NMEA sentences, candump lines), stamped with the receive
//! time the host would see, and all streams are written in receive-time order.
//! Camera frames are rendered as their turn comes, so memory stays bounded by one
//! frame. Deterministic: the same scenario and seed give the same bytes.

use super::simulate::{SIM_T0_SOW, SIM_WEEK};
use crate::capture::foxglove;
use crate::capture::truth::{TruthImu, TruthNav};
use crate::capture::{self, CaptureOptions, CaptureWriter};
use crate::drivers::ln200::Ln200Transmitter;
use crate::drivers::nmea::NmeaDecoder;
use crate::eval::Reference;
use crate::gpstime::GpsTime;
use crate::sim::camera::{CameraModel, CameraMount, LocalFrame, Renderer, Scene, camera_pose};
use crate::sim::scenario::Scenario;
use crate::sim::{self, ImuErrorTruth};
use nalgebra::Vector3;
use prost::Message as _;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::Path;

/// Options given on the command line.
#[derive(Debug, Clone, Default)]
pub struct CaptureSimOptions {
    /// Overrides the scenario's seed.
    pub seed: Option<u64>,
    /// Cuts the run after this many seconds.
    pub duration_s: Option<f64>,
    /// Leaves the camera out (much smaller, much faster captures).
    pub no_camera: bool,
    /// Replaces the scenario's outages by the three standard acceptance windows of
    /// this length [s] (straight, reverse curve, long curve:
    /// [`sim::outage_windows_for`]).
    pub acceptance_outage_s: Option<f64>,
    /// Renders camera frames only from this many seconds before each GPS outage to
    /// as many after it (batch acceptance runs: the frames that matter, a fraction of
    /// the rendering time); `None` renders the whole run.
    pub camera_around_outages_s: Option<f64>,
    /// Renders camera frames only from this many seconds before each tape mark's
    /// crossing to as many after it (camera–IMU calibration from a full-length run);
    /// with `camera_around_outages_s` both sets of windows are kept.
    pub camera_around_tapes_s: Option<f64>,
    /// Show a progress bar on a terminal.
    pub progress: bool,
}

/// What was written.
#[derive(Debug, Clone, Default)]
pub struct CaptureSimReport {
    pub seed: u64,
    pub duration_s: f64,
    pub imu_frames: u64,
    pub imu_frames_dropped: u64,
    pub nmea_bursts: u64,
    pub dmi_frames: u64,
    pub tape_events: u64,
    /// Laser profiler frames written (0 without a `[laser]` section).
    pub laser_frames: u64,
    pub camera_frames: u64,
    pub camera_triggers_missed: u64,
    /// Wall time spent rendering [s] (frames/s = camera_frames / this).
    pub render_s: f64,
    pub messages: u64,
    pub bytes: u64,
    /// GPS outage windows [s of week].
    pub outages: Vec<(f64, f64)>,
    pub dmi_scale_error_ppm: f64,
    pub imu_errors: Option<ImuErrorTruth>,
    /// The true installation (with an `[installation]` section), as recorded in the
    /// capture's `georef.simulator` metadata (`installation_truth`).
    pub installation: Option<sim::InstallationTruth>,
}

#[derive(Debug, thiserror::Error)]
pub enum CaptureSimError {
    #[error(transparent)]
    Sim(#[from] sim::SimError),
    #[error(transparent)]
    Capture(#[from] capture::CaptureError),
}

/// What is due next, in receive-time order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Due {
    /// Truth and IMU records of epoch k (log time = the epoch).
    Truth(usize),
    Ln200(usize),
    Nmea(usize),
    Dmi(usize),
    Tape(usize),
    Camera(usize),
    Laser(usize),
}

/// The seed of one part of the simulation: independent streams per device.
fn part_seed(seed: u64, part: u64) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ part.wrapping_mul(0xD1B5_4A32_D192_ED03)
}

fn unix_ns(sow: f64) -> i64 {
    GpsTime {
        week: SIM_WEEK,
        sow,
    }
    .to_unix_ns(crate::gpstime::LEAP_SECONDS_2017)
}

/// Camera trigger times [s of week] and how many triggers the camera missed.
fn camera_triggers(traj: &sim::Trajectory, c: &sim::scenario::CameraSimConfig) -> (Vec<f64>, u64) {
    let t_end = traj.t_end_sow();
    let mut wanted = Vec::new();
    if c.rate_hz > 0.0 {
        let mut k = 1.0;
        while traj.t0_sow + k / c.rate_hz < t_end {
            wanted.push(traj.t0_sow + k / c.rate_hz);
            k += 1.0;
        }
    } else {
        // Distance crossings, linear between truth epochs (5 ms apart: < 1 mm).
        let mut next = c.trigger_distance_m;
        for k in 1..traj.distance_m.len() {
            let (d0, d1) = (traj.distance_m[k - 1], traj.distance_m[k]);
            while d1 >= next && d1 > d0 {
                let f = (next - d0) / (d1 - d0);
                wanted.push(traj.truth[k - 1].t + f * (traj.truth[k].t - traj.truth[k - 1].t));
                next += c.trigger_distance_m;
            }
        }
    }
    let min_gap = 1.0 / c.max_rate_hz;
    let mut taken: Vec<f64> = Vec::new();
    let mut missed = 0;
    for t in wanted {
        if taken.last().is_some_and(|l| t - l < min_gap - 1e-9) {
            missed += 1;
        } else {
            taken.push(t);
        }
    }
    (taken, missed)
}

/// The seed in force, the truth trajectory, and the IMU increments the simulated
/// LN-200 measured (error model applied, before its own quantisation), with the
/// drawn errors: what a decoded capture must give back to within a count.
pub fn imu_as_sent(
    scenario: &Scenario,
    opts: &CaptureSimOptions,
) -> Result<
    (
        u64,
        sim::Trajectory,
        Vec<crate::ins::ImuSample>,
        ImuErrorTruth,
    ),
    sim::SimError,
> {
    let seed = opts.seed.unwrap_or(scenario.seed);
    let rate = scenario.ln200.rate_hz;
    let mount = scenario.installation.as_ref().map(|i| i.mount());
    let mut traj = sim::generate_mounted(
        &scenario.route,
        scenario.road.as_ref(),
        mount.as_ref(),
        rate,
        SIM_T0_SOW,
    )?;
    if let Some(d) = opts.duration_s {
        traj.truncate((d * rate).floor() as usize + 1);
    }
    // The LN-200's own quantiser (residual carried) runs in the transmitter, so the
    // error model must not quantise a second time.
    let mut spec = scenario.imu.clone();
    spec.quantize = false;
    let (imu, errors) = spec.to_model().corrupt(&traj.imu, part_seed(seed, 1));
    Ok((seed, traj, imu, errors))
}

/// Simulates `scenario` into the capture file `out`.
pub fn simulate_capture(
    scenario: &Scenario,
    opts: &CaptureSimOptions,
    out: &Path,
) -> Result<CaptureSimReport, CaptureSimError> {
    let (seed, traj, imu, imu_errors) = imu_as_sent(scenario, opts)?;
    let rate = scenario.ln200.rate_hz;
    let t0 = traj.t0_sow;
    let t_end = traj.t_end_sow();
    let windows = match opts.acceptance_outage_s {
        Some(d) => sim::outage_windows_for(&traj, d)?.to_vec(),
        None => scenario.outage_windows(t0),
    };
    let outages: Vec<(f64, f64)> = windows
        .into_iter()
        .filter(|(a, _)| *a < t_end)
        .map(|(a, b)| (a, b.min(t_end)))
        .collect();
    let mut report = CaptureSimReport {
        seed,
        duration_s: t_end - t0,
        outages: outages.clone(),
        imu_errors: Some(imu_errors),
        ..Default::default()
    };

    // Device streams from their simulators, with the run's week and outages.
    let inst = scenario.installation.as_ref();
    let mut gps_cfg = scenario.gps.clone();
    gps_cfg.gps_week = SIM_WEEK;
    gps_cfg.outages = outages.clone();
    if let Some(i) = inst {
        gps_cfg.lever_b_m = i.levers_b()[0].into();
    }
    let nmea = sim::simulate_nmea(&traj.truth, &gps_cfg, part_seed(seed, 2));
    let mut dmi_cfg = scenario.dmi.clone();
    dmi_cfg.gps_week = SIM_WEEK;
    let wheel = inst.map(|i| Vector3::from(i.dmi_wheel_v_m));
    let dmi = sim::simulate_dmi_on_wheel(&traj, &dmi_cfg, wheel.as_ref(), part_seed(seed, 3));
    report.dmi_scale_error_ppm = dmi.scale_error_ppm;
    let mut tape_cfg = scenario.tapes.clone();
    tape_cfg.gps_week = SIM_WEEK;
    // One vehicle geometry: the photo-eye looks at the same road surface the camera
    // scene is built on.
    let imu_height = scenario.camera.scene.imu_height_m;
    let tapes = match &traj.mount {
        Some(m) => {
            tape_cfg.trigger_height_m = sim::TapeGeometry::eye_height_m(&tape_cfg, m);
            let geometry = sim::TapeGeometry::mounted(&tape_cfg, m);
            sim::simulate_tapes_at(&traj, &tape_cfg, &geometry, part_seed(seed, 4))
        }
        None => {
            tape_cfg.trigger_height_m = imu_height - tape_cfg.trigger_lever_b_m[2];
            sim::simulate_tapes(&traj, &tape_cfg, part_seed(seed, 4))
        }
    };
    // Lasers: their own noise and jitter streams (8, 9), so the other devices' bytes
    // do not depend on whether the van carries them.
    let laser = match (&scenario.laser, &scenario.road) {
        (Some(l), Some(road)) => Some(
            sim::laser::simulate_laser(&traj, road, l, imu_height, part_seed(seed, 8))
                .map_err(sim::SimError::Invalid)?,
        ),
        _ => None,
    };
    let laser_reads: Vec<(i64, Vec<u8>)> = match (&laser, &scenario.laser) {
        (Some(out), Some(l)) => {
            let mut jitter = ChaCha8Rng::seed_from_u64(part_seed(seed, 9));
            out.samples
                .iter()
                .map(|s| {
                    let frame = crate::drivers::laser::LaserFrame {
                        counter: s.counter,
                        device_us: ((s.t - t0) * 1e6).round() as u64 as u32,
                        ranges_m: s.measured_m.clone(),
                    };
                    let t_rx = s.t + l.latency_s + jitter.random::<f64>() * l.receive_jitter_s;
                    (unix_ns(t_rx), crate::drivers::laser::encode(&frame))
                })
                .collect()
        }
        _ => Vec::new(),
    };

    let camera_on = scenario.camera.enabled && !opts.no_camera;
    let (triggers, missed) = if camera_on {
        let (mut triggers, missed) = camera_triggers(&traj, &scenario.camera);
        if opts.camera_around_outages_s.is_some() || opts.camera_around_tapes_s.is_some() {
            let near_outage = |t: f64| {
                opts.camera_around_outages_s
                    .is_some_and(|m| outages.iter().any(|(a, b)| a - m <= t && t <= b + m))
            };
            let near_tape = |t: f64| {
                opts.camera_around_tapes_s
                    .is_some_and(|m| tapes.marks.iter().any(|k| (k.t_cross_sow - t).abs() <= m))
            };
            triggers.retain(|t| near_outage(*t) || near_tape(*t));
        }
        (triggers, missed)
    } else {
        (Vec::new(), 0)
    };
    report.camera_triggers_missed = missed;

    // LN-200 reads: one per frame as an HDLC card delivers them, sometimes batched;
    // dropped frames never reach the host.
    let mut rng = ChaCha8Rng::seed_from_u64(part_seed(seed, 5));
    let ls = &scenario.ln200_sim;
    let mut tx = Ln200Transmitter::new(&scenario.ln200, ls.idle_bits);
    let mut ln200_reads: Vec<(i64, Vec<u8>)> = Vec::with_capacity(imu.len());
    let mut pending: Vec<u8> = Vec::new();
    for (k, s) in imu.iter().enumerate() {
        let mux_id = (k % usize::from(scenario.ln200.mux_cycle.max(1))) as u16;
        // MUX channel 0: case temperature in 1/100 °C.
        let mux_data = if mux_id == 0 {
            (ls.temperature_c * 100.0) as u16
        } else {
            0
        };
        let frame = tx.frame_for(&s.dtheta_b, &s.dvel_b, 0, (mux_id, mux_data));
        let bytes = tx.transmit(&frame);
        if rng.random::<f64>() < ls.drop_probability {
            report.imu_frames_dropped += 1;
            continue;
        }
        pending.extend_from_slice(&bytes);
        if rng.random::<f64>() < ls.batch_probability && k + 1 < imu.len() {
            continue;
        }
        let t_rx = s.t + scenario.ln200.latency_s + rng.random::<f64>() * ls.receive_jitter_s;
        ln200_reads.push((unix_ns(t_rx), std::mem::take(&mut pending)));
    }
    report.imu_frames = imu.len() as u64 - report.imu_frames_dropped;

    // Camera: scene, renderer, and each trigger's receive time. The camera hangs on
    // the IMU (its Table 8 mount is a camera → IMU calibration); the scene's frame is
    // the vehicle track's first point, where the scene puts its origin.
    let frame = LocalFrame::new(traj.vehicle_truth()[0].pos);
    let mount = CameraMount::from_table8(
        scenario.camera.mount_rpy_rad[0],
        scenario.camera.mount_rpy_rad[1],
        scenario.camera.mount_rpy_rad[2],
        Vector3::from(scenario.camera.lever_b_m),
    );
    let (scene, mut renderer) = if camera_on {
        let mut scene = Scene::from_trajectory(&traj, &scenario.camera.scene, part_seed(seed, 6))?;
        // The marks the photo-eye sees are painted where the camera sees them.
        scene.add_tapes(&tapes.marks, &tape_cfg.target);
        (Some(scene), Some(Renderer::new(CameraModel::dvc1310c())))
    } else {
        (None, None)
    };
    let exposure = scenario.camera.exposure_s;
    let cam_rx: Vec<i64> = triggers
        .iter()
        .map(|t| unix_ns(t + exposure + scenario.camera.transfer_latency_s))
        .collect();
    let reference = Reference::new(traj.truth.clone()).map_err(sim::SimError::Invalid)?;

    // The merge: every message's receive time, then its kind (ties in a fixed order).
    let mut due: Vec<(i64, Due)> = Vec::new();
    due.extend(
        traj.truth
            .iter()
            .enumerate()
            .map(|(k, s)| (unix_ns(s.t), Due::Truth(k))),
    );
    due.extend(
        ln200_reads
            .iter()
            .enumerate()
            .map(|(k, r)| (r.0, Due::Ln200(k))),
    );
    due.extend(
        nmea.bursts
            .iter()
            .enumerate()
            .map(|(k, r)| (r.0, Due::Nmea(k))),
    );
    due.extend(
        dmi.frames
            .iter()
            .enumerate()
            .map(|(k, r)| (r.0, Due::Dmi(k))),
    );
    due.extend(
        tapes
            .frames
            .iter()
            .enumerate()
            .map(|(k, r)| (r.0, Due::Tape(k))),
    );
    due.extend(cam_rx.iter().enumerate().map(|(k, t)| (*t, Due::Camera(k))));
    due.extend(
        laser_reads
            .iter()
            .enumerate()
            .map(|(k, r)| (r.0, Due::Laser(k))),
    );
    due.sort();

    let mut w = CaptureWriter::create(
        out,
        CaptureOptions {
            compression: scenario.capture.compression,
            ..Default::default()
        },
    )?;
    let crew = inst.map(|i| i.crew_levers(part_seed(seed, 10)));
    if let (Some(i), Some(c)) = (inst, &crew) {
        report.installation = Some(i.truth(
            c,
            scenario.gps.solution_latency_s,
            scenario.dmi.latency_s,
            dmi.scale_error_ppm,
            1.0 / scenario.dmi.ticks_per_m,
        ));
    }
    let mut devices = device_config(scenario, &mount);
    if let (Some(m), Some(c)) = (&traj.mount, &crew) {
        // The recorder's record of the crew's set-up; the truth is the simulator's.
        devices.gps.lever_b_m = c.in_imu_axes(c.gnss);
        let spot_v = sim::TapeGeometry::mounted(&tape_cfg, m).spot_v;
        devices.events.trigger_lever_b_m = m.lever_b(&spot_v).into();
    }
    if let (Some(l), Some(out)) = (&scenario.laser, &laser) {
        devices.laser = Some(capture::devices::LaserDevice {
            rate_hz: l.rate_hz,
            latency_s: l.latency_s,
            channels: out.channels.clone(),
        });
    }
    w.write_metadata(
        capture::META_DEVICES,
        BTreeMap::from([("toml".to_owned(), devices.to_toml())]),
    )?;
    let installation = installation_toml(scenario, crew.as_ref());
    w.write_metadata(
        capture::META_CONFIG,
        BTreeMap::from([("toml".to_owned(), installation)]),
    )?;
    w.write_metadata(
        capture::META_SIMULATOR,
        simulator_metadata(scenario, seed, &report, &tapes),
    )?;
    let meta = |pairs: &[(&str, String)]| -> BTreeMap<String, String> {
        pairs
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect()
    };
    let ch_ln200 = w.add_raw_channel(
        capture::TOPIC_LN200,
        match scenario.ln200.link {
            crate::drivers::ln200::LinkMode::Hdlc => capture::ENC_LN200_HDLC,
            crate::drivers::ln200::LinkMode::Frames => capture::ENC_LN200_FRAME,
        },
        &meta(&[
            ("device", "Northrop Grumman LN-200".into()),
            ("rate_hz", rate.to_string()),
        ]),
    )?;
    let ch_nmea = w.add_raw_channel(
        capture::TOPIC_NMEA,
        capture::ENC_NMEA,
        &meta(&[("baud", gps_cfg.baud.to_string())]),
    )?;
    let ch_dmi = w.add_raw_channel(
        capture::TOPIC_DMI,
        capture::ENC_CANDUMP,
        &meta(&[("can_id", "0x310".into())]),
    )?;
    let ch_events = w.add_raw_channel(
        capture::TOPIC_EVENTS,
        capture::ENC_CANDUMP,
        &meta(&[("can_id", "0x320".into())]),
    )?;
    let ch_fix = w.add_location_fix_channel(capture::TOPIC_GPS_FIX, &BTreeMap::new())?;
    let ch_cam = if camera_on {
        Some(w.add_raw_image_channel(
            capture::TOPIC_CAMERA,
            &meta(&[("device", "DVC-1310C".into())]),
        )?)
    } else {
        None
    };
    let ch_tnav = w.add_json_channel(capture::TOPIC_TRUTH_NAV, &BTreeMap::new())?;
    let ch_timu = w.add_json_channel(capture::TOPIC_TRUTH_IMU, &BTreeMap::new())?;
    let ch_ttapes = w.add_json_channel(capture::TOPIC_TRUTH_TAPES, &BTreeMap::new())?;
    let ch_laser = match &scenario.laser {
        Some(l) => Some((
            w.add_raw_channel(
                capture::TOPIC_LASER,
                capture::ENC_LASER,
                &meta(&[
                    ("device", "laser profile system (bumper + rear)".into()),
                    ("rate_hz", l.rate_hz.to_string()),
                ]),
            )?,
            w.add_json_channel(capture::TOPIC_TRUTH_ROAD, &BTreeMap::new())?,
        )),
        None => None,
    };

    let mut nmea_rx = NmeaDecoder::new(devices.nmea_decoder());
    let mut cam_rng = ChaCha8Rng::seed_from_u64(part_seed(seed, 7));
    let bar = super::replay::progress_bar(opts.progress, due.len() as u64);
    let mut buf = Vec::with_capacity(256);
    let mut tape_k = 0usize;
    for (n, (t_ns, item)) in due.iter().enumerate() {
        let t = *t_ns as u64;
        if n % 4096 == 0
            && let Some(b) = &bar
        {
            b.set_position(n as u64);
        }
        match *item {
            Due::Truth(k) => {
                buf.clear();
                let _ = serde_json::to_writer(
                    &mut buf,
                    &TruthNav::from_state(SIM_WEEK, &traj.truth[k]),
                );
                w.write(ch_tnav, t, t, &buf)?;
                if k > 0 {
                    buf.clear();
                    let _ =
                        serde_json::to_writer(&mut buf, &TruthImu::from_sample(&traj.imu[k - 1]));
                    w.write(ch_timu, t, t, &buf)?;
                }
                // Tape marks: published when crossed.
                while let Some(m) = tapes.marks.get(tape_k)
                    && m.t_cross_sow <= traj.truth[k].t
                {
                    buf.clear();
                    let _ = serde_json::to_writer(&mut buf, m);
                    w.write(ch_ttapes, t, unix_ns(m.t_cross_sow) as u64, &buf)?;
                    tape_k += 1;
                }
            }
            Due::Ln200(k) => w.write(ch_ln200, t, t, &ln200_reads[k].1)?,
            Due::Nmea(k) => {
                let bytes = &nmea.bursts[k].1;
                w.write(ch_nmea, t, t, bytes)?;
                report.nmea_bursts += 1;
                // The recorder's view for Foxglove: the fixes decoded from these bytes.
                let mut fixes = Vec::new();
                nmea_rx.push(*t_ns, bytes, |e| fixes.push(e));
                for e in fixes {
                    if let Some(f) = e.to_gnss_fix(&crate::drivers::nmea::FixPolicy::default()) {
                        let msg = foxglove::LocationFix::new(
                            &f.pos,
                            Some(f.sigma_ned),
                            unix_ns(f.t) as u64,
                            "gps_antenna",
                        );
                        w.write(ch_fix, t, unix_ns(f.t) as u64, &msg.encode_to_vec())?;
                    }
                }
            }
            Due::Dmi(k) => {
                w.write(ch_dmi, t, t, &dmi.frames[k].1)?;
                report.dmi_frames += 1;
            }
            Due::Tape(k) => {
                w.write(ch_events, t, t, &tapes.frames[k].1)?;
                report.tape_events += 1;
            }
            Due::Laser(k) => {
                let (Some((ch_raw, ch_truth)), Some(out)) = (ch_laser, &laser) else {
                    continue;
                };
                w.write(ch_raw, t, t, &laser_reads[k].1)?;
                let s = &out.samples[k];
                let truth = crate::capture::decode::TruthRoad {
                    t: s.t,
                    distance_m: s.bumper_distance_m,
                    lane_slope: s.lane_slope,
                    blend: s.road.blend,
                    superelevation: s.road.superelevation,
                };
                buf.clear();
                let _ = serde_json::to_writer(&mut buf, &truth);
                w.write(ch_truth, t, unix_ns(s.t) as u64, &buf)?;
                report.laser_frames += 1;
            }
            Due::Camera(k) => {
                let (Some(scene), Some(r), Some(ch)) = (&scene, renderer.as_mut(), ch_cam) else {
                    continue;
                };
                let t_mid = triggers[k] + 0.5 * exposure;
                let Some(state) = reference.at(t_mid) else {
                    continue;
                };
                let pose = camera_pose(&state, &mount, &frame);
                let started = std::time::Instant::now();
                let mosaic = r.render(scene, &pose, t_mid - t0, &mut cam_rng);
                report.render_s += started.elapsed().as_secs_f64();
                let (width, height) = crate::sim::camera::DVC1310C_SIZE_PX;
                let img = foxglove::RawImage {
                    timestamp: Some(foxglove::Timestamp::from_unix_ns(unix_ns(t_mid) as u64)),
                    width: width as u32,
                    height: height as u32,
                    encoding: "bayer_rggb8".into(),
                    step: width as u32,
                    data: mosaic.to_vec(),
                    frame_id: "camera".into(),
                };
                w.write(ch, t, unix_ns(t_mid) as u64, &img.encode_to_vec())?;
                report.camera_frames += 1;
            }
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    report.messages = w.messages();
    w.finish()?;
    report.bytes = std::fs::metadata(out).map(|m| m.len()).unwrap_or(0);
    Ok(report)
}

/// The devices as installed in the simulated van.
pub fn device_config(s: &Scenario, mount: &CameraMount) -> capture::devices::DeviceConfig {
    let mut d = capture::devices::DeviceConfig {
        ln200: s.ln200.clone(),
        ..Default::default()
    };
    d.gps.lever_b_m = s.gps.lever_b_m;
    d.gps.leap_seconds = s.gps.leap_seconds;
    d.gps.uere_m = s.gps.uere_m;
    d.gps.sentences = ["RMC", "VTG", "GGA", "GST"]
        .iter()
        .filter(|n| (**n != "GST" || s.gps.gst) && (**n != "VTG" || s.gps.vtg))
        .map(|n| (*n).to_owned())
        .collect();
    d.dmi.ticks_per_m = s.dmi.ticks_per_m;
    d.dmi.bus_latency_s = s.dmi.bus_latency_s;
    d.events.bus_latency_s = s.tapes.bus_latency_s;
    let l = s.tapes.trigger_lever_b_m;
    d.events.trigger_lever_b_m = [l[0], l[1], s.camera.scene.imu_height_m];
    d.camera = capture::devices::CameraDevice::new(
        &CameraModel::dvc1310c(),
        s.camera.mount_rpy_rad,
        mount.lever_b.into(),
        s.camera.exposure_s,
    );
    d
}

/// The navigation configuration for this installation: IMU rate, antenna lever arm,
/// and the receiver's error model (the time-correlated share of its reported σ²),
/// which a crew sets from the receiver's characterisation as it sets the IMU's noise
/// from the LN-200 datasheet. With an `[installation]`, `crew` holds what the crew
/// measured: the antenna, NHC-point (rear-axle centre on the road) and DMI-wheel lever
/// arms with their tape-measure errors, in the crew's frame, and the mounting angles
/// only if the scenario says they were measured; the latencies and unmeasured angles
/// are left at their defaults for the estimator to find. A non-LN-200 `[imu]` (a MEMS
/// profile) is written as its datasheet figures.
pub fn installation_toml(s: &Scenario, crew: Option<&sim::CrewLevers>) -> String {
    let mut cfg = crate::config::Config::default();
    cfg.imu.rate_hz = s.ln200.rate_hz;
    if s.imu != sim::ImuErrorSpec::ln200() {
        cfg.imu = s.imu.to_imu_config(s.ln200.rate_hz);
    }
    cfg.gnss.lever_arm_m = s.gps.lever_b_m;
    if s.gps.correlated_fraction > 0.0 {
        cfg.gnss.correlated_fraction = s.gps.correlated_fraction;
        cfg.gnss.correlation_time_s = s.gps.correlation_time_s;
    }
    if let (Some(i), Some(c)) = (&s.installation, crew) {
        i.apply_to_config(c, &mut cfg);
    }
    format!(
        "# Navigation configuration matching the simulated installation.\n{}",
        toml::to_string(&cfg).unwrap_or_default()
    )
}

fn simulator_metadata(
    s: &Scenario,
    seed: u64,
    r: &CaptureSimReport,
    tapes: &sim::TapeSimOutput,
) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("scenario".into(), s.name.clone());
    m.insert("seed".into(), seed.to_string());
    m.insert(
        "scenario_toml".into(),
        toml::to_string(s).unwrap_or_default(),
    );
    m.insert("duration_s".into(), format!("{:.3}", r.duration_s));
    m.insert(
        "dmi_scale_error_ppm".into(),
        format!("{:.3}", r.dmi_scale_error_ppm),
    );
    m.insert("tape_marks".into(), tapes.marks.len().to_string());
    m.insert(
        "outages_sow".into(),
        r.outages
            .iter()
            .map(|(a, b)| format!("{a:.3}-{b:.3}"))
            .collect::<Vec<_>>()
            .join(","),
    );
    if let Some(e) = &r.imu_errors {
        m.insert("imu_errors".into(), format!("{e:?}"));
    }
    if let Some(i) = &r.installation {
        m.insert("installation_truth".into(), i.to_toml());
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The capture's configuration describes the simulated receiver: a correlated
    /// receiver (seed-i4) gets the receiver-error states, a white one (seed-sr26)
    /// keeps the default white model, and both configurations validate.
    #[test]
    fn installation_config_carries_the_receiver_error_model() {
        for (name, c) in [("seed-i4", 0.5), ("seed-sr26", 0.0)] {
            let s = Scenario::shipped(name).unwrap().unwrap();
            assert_eq!(s.gps.correlated_fraction, c, "{name}");
            let inst = s.installation.as_ref().unwrap();
            let crew = inst.crew_levers(part_seed(s.seed, 10));
            let cfg =
                crate::config::Config::from_toml(&installation_toml(&s, Some(&crew))).unwrap();
            assert_eq!(cfg.gnss.correlated_fraction, c, "{name}");
            assert_eq!(
                cfg.gnss.correlation_time_s, s.gps.correlation_time_s,
                "{name}"
            );
            // No tape error in the seed scenarios: the true lever arms, IMU axes.
            let [g, n, d] = inst.levers_b().map(<[f64; 3]>::from);
            assert_eq!(cfg.gnss.lever_arm_m, g, "{name}");
            assert_eq!((cfg.nhc.lever_arm_m, cfg.dmi.lever_arm_m), (n, d), "{name}");
        }
    }

    /// What the crew writes for a mounted drive: its tape-measured lever arms
    /// (within a few σ of the truth), never the true mounting angles or latencies;
    /// the truth goes with the capture's simulator metadata.
    #[test]
    fn the_crew_config_leaves_the_mount_and_latencies_to_the_estimator() {
        let s = Scenario::shipped("mount-ln200").unwrap().unwrap();
        let inst = s.installation.as_ref().unwrap();
        let crew = inst.crew_levers(part_seed(s.seed, 10));
        let text = installation_toml(&s, Some(&crew));
        let cfg = crate::config::Config::from_toml(&text).unwrap();
        assert_eq!(cfg.installation.imu_to_vehicle_rpy_deg, [0.0; 3]);
        assert_eq!((cfg.gnss.latency_s, cfg.dmi.latency_s), (0.0, 0.0));
        assert!(s.gps.solution_latency_s > 0.0 && s.dmi.latency_s > 0.0);
        let truth = inst.levers_b();
        for (got, want) in [
            cfg.gnss.lever_arm_m,
            cfg.nhc.lever_arm_m,
            cfg.dmi.lever_arm_m,
        ]
        .iter()
        .zip(truth)
        {
            let err = nalgebra::Vector3::from(*got) - want;
            assert!(
                err.norm() > 0.0 && err.amax() < 5.0 * inst.tape_sigma_m,
                "{err}"
            );
        }
        // A crew that measured along the car, and the mounting with a protractor.
        let mut v = s.clone();
        if let Some(i) = v.installation.as_mut() {
            i.crew_lever_arm_frame = crate::config::LeverArmFrame::Vehicle;
            i.crew_imu_to_vehicle_rpy_deg = Some([0.0, 2.9, 1.1]);
        }
        let vi = v.installation.as_ref().unwrap();
        let crew = vi.crew_levers(1);
        let cfg = crate::config::Config::from_toml(&installation_toml(&v, Some(&crew))).unwrap();
        assert_eq!(
            cfg.installation.lever_arm_frame,
            crate::config::LeverArmFrame::Vehicle
        );
        assert_eq!(cfg.installation.imu_to_vehicle_rpy_deg, [0.0, 2.9, 1.1]);
        let err = nalgebra::Vector3::from(cfg.nhc.lever_arm_m) - vi.levers_v()[1];
        assert!(err.amax() < 0.05, "{err}");
    }
}
