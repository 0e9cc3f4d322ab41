//! A scenario: everything the simulator needs to produce a capture of every sensor
//! (`config/scenarios/*.toml`, shipped ones embedded: [`Scenario::shipped`]).
//!
//! ```toml
//! name = "seed-sr26"
//! seed = 1                      # default; `--seed` overrides
//! [route]                       # start pose and segments, as config/routes/*.toml
//! [[outages]]                   # GPS outages, seconds from the start of the run
//! start_s = 200.0
//! duration_s = 60.0
//! [imu]                         # LN-200 error model (datasheet units)
//! [ln200]                       # the link: rate, scale factors, link mode, latency
//! [ln200_sim]                   # receive-time jitter and read batching
//! [gps]                         # the NMEA receiver: rate, noise, degradation, lever arm
//! [dmi]                         # wheel encoder: ticks per metre, scale error, rate
//! [tapes]                       # tape marks and the photo-eye trigger
//! [camera]                      # trigger, mount (Table 8), scene
//! [road]                        # optional: crown, lanes, superelevation runoff
//! [laser]                       # optional: the bumper and rear lasers (needs [road])
//! [installation]                # optional: IMU mount angles, IMU / antenna / DMI
//!                               # wheel positions on the vehicle, tape-measure error
//! ```
//!
//! `imu` and `gps` may also name a profile instead of a table: `imu = "mems"`,
//! `gps = "consumer"`.
//!
//! Every section has defaults (the seed's hardware), so a scenario names only what
//! differs. Times inside the device sections that the simulator fills in (GPS week,
//! outage windows in seconds of week) are set from the run, not from the file.

use super::dmi::DmiSimConfig;
use super::nmea::NmeaSimConfig;
use super::tapes::TapeSimConfig;
use super::{ImuErrorSpec, Route, SimError};
use crate::drivers::ln200::Ln200Config;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A GPS outage window, relative to the start of the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutageSpec {
    /// Start [s after the first epoch].
    pub start_s: f64,
    pub duration_s: f64,
}

/// Receive-side behaviour of the LN-200 link in the simulator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ln200SimConfig {
    /// Receive-time jitter on top of `ln200.latency_s`, uniform in [0, this) [s].
    pub receive_jitter_s: f64,
    /// Probability that a frame waits for the next read (a busy host batches reads).
    pub batch_probability: f64,
    /// Idle ones after each frame on the line (varies the frames' bit offsets).
    pub idle_bits: usize,
    /// Fraction of frames lost on the link (counted by the receiver from the MUX id).
    pub drop_probability: f64,
    /// IMU case temperature reported on the MUX channel [°C].
    pub temperature_c: f64,
}

impl Default for Ln200SimConfig {
    fn default() -> Self {
        Self {
            receive_jitter_s: 1e-4,
            batch_probability: 0.02,
            idle_bits: 13,
            drop_probability: 0.0,
            temperature_c: 35.0,
        }
    }
}

/// What fires the camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraSimConfig {
    pub enabled: bool,
    /// Trigger every this many metres of travel (the seed's 5 ft = 1.524 m); used
    /// when `rate_hz` is 0.
    pub trigger_distance_m: f64,
    /// Trigger at this fixed rate instead [Hz] (0: by distance).
    pub rate_hz: f64,
    /// The camera's readout limit [frames/s]: a trigger sooner than 1/this after the
    /// last frame is missed (counted), as on the real camera.
    pub max_rate_hz: f64,
    /// Exposure time [s]; the frame's time stamp is the middle of the exposure.
    pub exposure_s: f64,
    /// From the end of the exposure to the host's receive time [s] (readout and
    /// transfer of 1.3 MB).
    pub transfer_latency_s: f64,
    /// Camera → body rotation, Table 8 roll, pitch, yaw [rad].
    pub mount_rpy_rad: [f64; 3],
    /// Optical centre in the IMU body frame [m].
    pub lever_b_m: [f64; 3],
    /// The 3-D scene.
    pub scene: super::camera::SceneParams,
}

impl Default for CameraSimConfig {
    fn default() -> Self {
        let mount = super::camera::CameraMount::default();
        let (r, p, y) = super::camera::TABLE8_RPY_RAD;
        Self {
            enabled: true,
            trigger_distance_m: 1.524,
            rate_hz: 0.0,
            max_rate_hz: 3.3,
            exposure_s: 0.002,
            transfer_latency_s: 0.06,
            mount_rpy_rad: [r, p, y],
            lever_b_m: mount.lever_b.into(),
            scene: super::camera::SceneParams::default(),
        }
    }
}

/// Where captures go and how they are stored.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CaptureSimConfig {
    pub compression: crate::capture::ChunkCompression,
}

fn one() -> u64 {
    1
}

/// Something a scenario may name by a profile instead of writing out its table.
pub trait NamedProfile: Sized {
    /// The known names, for the error message.
    const PROFILES: &'static str;
    fn named(name: &str) -> Option<Self>;
}

impl NamedProfile for ImuErrorSpec {
    const PROFILES: &'static str = "ln200, mems";
    fn named(name: &str) -> Option<Self> {
        ImuErrorSpec::profile(name)
    }
}

impl NamedProfile for NmeaSimConfig {
    const PROFILES: &'static str = "default, consumer";
    fn named(name: &str) -> Option<Self> {
        NmeaSimConfig::profile(name)
    }
}

impl NamedProfile for super::GnssSimConfig {
    const PROFILES: &'static str = "default, consumer";
    fn named(name: &str) -> Option<Self> {
        super::GnssSimConfig::profile(name)
    }
}

/// `deserialize_with` for a section that may be a table or a profile's name
/// (`imu = "mems"`, `gps = "consumer"`); a table keeps the table's own error messages.
pub fn profile_or_table<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de> + NamedProfile,
{
    struct V<T>(std::marker::PhantomData<T>);
    impl<'de, T: Deserialize<'de> + NamedProfile> serde::de::Visitor<'de> for V<T> {
        type Value = T;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            write!(f, "a table or one of the profiles {}", T::PROFILES)
        }
        fn visit_str<E: serde::de::Error>(self, name: &str) -> Result<T, E> {
            T::named(name).ok_or_else(|| {
                E::custom(format!("unknown profile `{name}` (known: {})", T::PROFILES))
            })
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<T, A::Error> {
            T::deserialize(serde::de::value::MapAccessDeserializer::new(map))
        }
    }
    d.deserialize_any(V(std::marker::PhantomData))
}

/// A complete simulated run description.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Seed used when the command line gives none.
    #[serde(default = "one")]
    pub seed: u64,
    pub route: Route,
    #[serde(default)]
    pub outages: Vec<OutageSpec>,
    /// The IMU's error figures: a table, or a profile's name (`imu = "mems"`). The
    /// capture carries them on the LN-200 link at its rate (an error-model
    /// experiment for `mems`; a real MEMS unit's ~100 Hz stream is the text path's,
    /// `simulate --route … --imu-profile mems`).
    #[serde(default = "ImuErrorSpec::ln200", deserialize_with = "profile_or_table")]
    pub imu: ImuErrorSpec,
    #[serde(default)]
    pub ln200: Ln200Config,
    #[serde(default)]
    pub ln200_sim: Ln200SimConfig,
    /// The receiver: a table, or a profile's name (`gps = "consumer"`).
    #[serde(default, deserialize_with = "profile_or_table")]
    pub gps: NmeaSimConfig,
    #[serde(default)]
    pub dmi: DmiSimConfig,
    #[serde(default)]
    pub tapes: TapeSimConfig,
    #[serde(default)]
    pub camera: CameraSimConfig,
    #[serde(default)]
    pub capture: CaptureSimConfig,
    /// The road surface (crown, superelevation runoff); without it the vehicle rolls
    /// by the route's bank only, as before the model existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub road: Option<super::road::RoadSpec>,
    /// The laser profile system (needs `road`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub laser: Option<super::laser::LaserSimConfig>,
    /// Where the IMU, antenna and DMI wheel sit on the vehicle and how the IMU is
    /// turned ([`super::installation`]); without it the IMU is the vehicle reference
    /// point, square, as before the model existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub installation: Option<super::InstallationSpec>,
}

/// Scenarios shipped in `config/scenarios/` (embedded in the library).
pub const SHIPPED_SCENARIOS: [(&str, &str); 5] = [
    (
        "seed-sr26",
        include_str!("../../config/scenarios/seed-sr26.toml"),
    ),
    (
        "seed-i4",
        include_str!("../../config/scenarios/seed-i4.toml"),
    ),
    ("demo", include_str!("../../config/scenarios/demo.toml")),
    (
        "cross-slope",
        include_str!("../../config/scenarios/cross-slope.toml"),
    ),
    (
        "mount-ln200",
        include_str!("../../config/scenarios/mount-ln200.toml"),
    ),
];

/// Route files for the text path shipped in `config/routes/` with run sections
/// (embedded; `simulate --route NAME`).
pub const SHIPPED_ROUTE_RUNS: [(&str, &str); 1] = [(
    "mount-mems",
    include_str!("../../config/routes/mount-mems.toml"),
)];

impl Scenario {
    /// Parses and validates scenario TOML.
    pub fn from_toml_str(text: &str) -> Result<Scenario, SimError> {
        let s: Scenario = toml::from_str(text)?;
        s.validate()?;
        Ok(s)
    }

    /// Reads a scenario file; a bare name (no `/`, no `.toml`) picks a shipped one.
    pub fn load(path: &Path) -> Result<Scenario, SimError> {
        if let Some(name) = path.to_str()
            && !name.contains('/')
            && !name.ends_with(".toml")
            && let Some(s) = Self::shipped(name)
        {
            return s;
        }
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text)
    }

    /// A shipped scenario by name.
    pub fn shipped(name: &str) -> Option<Result<Scenario, SimError>> {
        SHIPPED_SCENARIOS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, text)| Self::from_toml_str(text))
    }

    /// Checks what serde cannot.
    pub fn validate(&self) -> Result<(), SimError> {
        self.route.validate()?;
        self.dmi.validate().map_err(SimError::Invalid)?;
        if let Some(i) = &self.installation {
            i.validate().map_err(SimError::Invalid)?;
            if self.gps.lever_b_m != NmeaSimConfig::default().lever_b_m {
                return Err(SimError::Invalid(
                    "scenario: with an [installation] the antenna is installation.antenna_v_m; leave gps.lever_b_m out".into(),
                ));
            }
        }
        let g = self.gps.solution_latency_s;
        if !(g.is_finite() && g.abs() <= 1.0) {
            return Err(SimError::Invalid(format!(
                "gps.solution_latency_s must be within ±1 s, got {g}"
            )));
        }
        self.ln200.validate().map_err(SimError::Invalid)?;
        if !self.gps.outages.is_empty() {
            return Err(SimError::Invalid(
                "scenario: give GPS outages as [[outages]] (seconds from the start), not gps.outages".into(),
            ));
        }
        let (c, tau) = (self.gps.correlated_fraction, self.gps.correlation_time_s);
        if !((0.0..1.0).contains(&c) && tau > 0.0 && tau.is_finite()) {
            return Err(SimError::Invalid(format!(
                "scenario gps: correlated_fraction in [0, 1) and correlation_time_s > 0 required, \
                 got {c} and {tau}"
            )));
        }
        for o in &self.outages {
            if !(o.start_s >= 0.0
                && o.duration_s > 0.0
                && o.start_s.is_finite()
                && o.duration_s.is_finite())
            {
                return Err(SimError::Invalid(format!(
                    "scenario outage {o:?}: start_s ≥ 0 and duration_s > 0 required"
                )));
            }
        }
        let c = &self.camera;
        if c.enabled
            && !(c.max_rate_hz > 0.0
                && c.exposure_s >= 0.0
                && c.transfer_latency_s >= 0.0
                && (c.rate_hz > 0.0 || c.trigger_distance_m > 0.0))
        {
            return Err(SimError::Invalid(
                "camera: max_rate_hz > 0, exposure and latency ≥ 0, and a rate or a trigger distance required".into(),
            ));
        }
        if let Some(r) = &self.road {
            r.validate().map_err(SimError::Invalid)?;
        }
        if let Some(l) = &self.laser {
            if self.road.is_none() {
                return Err(SimError::Invalid(
                    "laser: the lasers need a road surface: add a [road] section".into(),
                ));
            }
            l.validate(self.ln200.rate_hz).map_err(SimError::Invalid)?;
        }
        let p = self.ln200_sim.batch_probability;
        let d = self.ln200_sim.drop_probability;
        if !((0.0..1.0).contains(&p)
            && (0.0..1.0).contains(&d)
            && self.ln200_sim.receive_jitter_s >= 0.0)
        {
            return Err(SimError::Invalid(
                "ln200_sim: probabilities in [0, 1) and jitter ≥ 0 required".into(),
            ));
        }
        Ok(())
    }

    /// The installation, creating it from the square geometry when the scenario has
    /// none: the IMU `camera.scene.imu_height_m` above the reference point, the
    /// antenna at `gps.lever_b_m` from the IMU, the DMI on the centre line (so a
    /// mount or latency override has something to apply to). The reference point
    /// then moves from the IMU to the road below it: not the unmounted bytes.
    pub fn installation_mut(&mut self) -> &mut super::InstallationSpec {
        let imu_height = self.camera.scene.imu_height_m;
        let lever = self.gps.lever_b_m;
        let default_lever = NmeaSimConfig::default().lever_b_m;
        let created = self.installation.is_none();
        let inst = self
            .installation
            .get_or_insert_with(|| super::InstallationSpec {
                imu_v_m: [0.0, 0.0, -imu_height],
                antenna_v_m: [lever[0], lever[1], lever[2] - imu_height],
                dmi_wheel_v_m: [0.0; 3],
                ..super::InstallationSpec::default()
            });
        if created {
            self.gps.lever_b_m = default_lever;
        }
        inst
    }

    /// Outage windows in seconds of week for a run starting at `t0_sow`.
    pub fn outage_windows(&self, t0_sow: f64) -> Vec<(f64, f64)> {
        self.outages
            .iter()
            .map(|o| (t0_sow + o.start_s, t0_sow + o.start_s + o.duration_s))
            .collect()
    }
}

/// `deserialize_with` for an optional section that may be a table or a profile name.
pub fn opt_profile_or_table<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de> + NamedProfile,
{
    profile_or_table(d).map(Some)
}

/// The text path's run settings in a route file's optional `[sim]` table
/// (`georef simulate --route FILE`); the command line overrides them.
///
/// ```toml
/// [sim]
/// seed = 3
/// imu = "mems"                 # or an [sim.imu] table (datasheet units)
/// imu_rate_hz = 100.0
/// imu_stamp_jitter_s = 0.002   # each imu.txt stamp = true time + N(0, σ²)
/// imu_drop_probability = 0.001 # rows lost
/// gnss = "consumer"            # or an [sim.gnss] table
/// [sim.dmi]                    # a DMI: dmi.csv (sow,ticks)
/// ticks_per_m = 50.0
/// [[sim.outages]]              # GNSS outage windows (written, not applied)
/// start_s = 200.0
/// duration_s = 40.0
/// ```
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RouteSim {
    pub seed: Option<u64>,
    #[serde(
        deserialize_with = "opt_profile_or_table",
        skip_serializing_if = "Option::is_none"
    )]
    pub imu: Option<ImuErrorSpec>,
    pub imu_rate_hz: Option<f64>,
    pub imu_stamp_jitter_s: f64,
    pub imu_drop_probability: f64,
    #[serde(
        deserialize_with = "opt_profile_or_table",
        skip_serializing_if = "Option::is_none"
    )]
    pub gnss: Option<super::GnssSimConfig>,
    pub dmi: Option<DmiSimConfig>,
    pub outages: Vec<OutageSpec>,
}

/// A route file for the text path: the route's own keys, and optionally an
/// `[installation]` and a `[sim]` table ([`RouteSim`]). A plain route file is one.
#[derive(Debug, Clone, PartialEq)]
pub struct RouteRun {
    pub route: Route,
    pub installation: Option<super::InstallationSpec>,
    pub sim: RouteSim,
}

impl RouteRun {
    /// Parses a route file with the optional run sections.
    pub fn from_toml_str(text: &str) -> Result<RouteRun, SimError> {
        let mut table: toml::Table = toml::from_str(text)?;
        let take = |t: &mut toml::Table, k: &str| t.remove(k);
        let installation = match take(&mut table, "installation") {
            Some(v) => {
                let i: super::InstallationSpec = v.try_into()?;
                i.validate().map_err(SimError::Invalid)?;
                Some(i)
            }
            None => None,
        };
        let sim: RouteSim = match take(&mut table, "sim") {
            Some(v) => v.try_into()?,
            None => RouteSim::default(),
        };
        if let Some(d) = &sim.dmi {
            d.validate().map_err(SimError::Invalid)?;
        }
        let j = sim.imu_stamp_jitter_s;
        let p = sim.imu_drop_probability;
        if !(j.is_finite() && j >= 0.0 && (0.0..0.5).contains(&p)) {
            return Err(SimError::Invalid(format!(
                "sim: imu_stamp_jitter_s ≥ 0 and imu_drop_probability in [0, 0.5) required, got {j} and {p}"
            )));
        }
        let route: Route = table.try_into()?;
        route.validate()?;
        Ok(RouteRun {
            route,
            installation,
            sim,
        })
    }

    /// A shipped route (or route run, [`SHIPPED_ROUTE_RUNS`]) by name, else a route
    /// file.
    pub fn load(arg: &str) -> Result<RouteRun, SimError> {
        if let Some((_, text)) = SHIPPED_ROUTE_RUNS.iter().find(|(n, _)| *n == arg) {
            return Self::from_toml_str(text);
        }
        if let Some(r) = Route::shipped(arg) {
            return Ok(RouteRun {
                route: r?,
                installation: None,
                sim: RouteSim::default(),
            });
        }
        let text = std::fs::read_to_string(arg).map_err(|source| SimError::Io {
            path: arg.into(),
            source,
        })?;
        Self::from_toml_str(&text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_scenarios_parse_and_generate() {
        for (name, _) in SHIPPED_SCENARIOS {
            let s = Scenario::shipped(name).unwrap().unwrap();
            let tr = super::super::generate(&s.route, 200.0, 356_400.0).unwrap();
            assert!(tr.t_end_sow() - 356_400.0 > 60.0, "{name}");
            for (a, b) in s.outage_windows(356_400.0) {
                assert!(b < tr.t_end_sow(), "{name}: outage after the end");
                assert!(a > 356_400.0 + 60.0, "{name}: outage during alignment");
            }
        }
    }

    /// `imu` and `gps` by profile name; the installation section, round trips
    /// through the TOML a capture's metadata carries, and its refusals.
    #[test]
    fn profiles_and_the_installation_section() {
        let demo = SHIPPED_SCENARIOS[2].1;
        let s = Scenario::from_toml_str(&format!("imu = \"mems\"\n{demo}")).unwrap();
        assert_eq!(s.imu, ImuErrorSpec::mems());
        let e = Scenario::from_toml_str(&format!("imu = \"hg1700\"\n{demo}")).unwrap_err();
        assert!(
            e.to_string()
                .contains("unknown profile `hg1700` (known: ln200, mems)"),
            "{e}"
        );
        let no_gps = demo.split("[gps]").next().unwrap();
        let s = Scenario::from_toml_str(&format!("gps = \"consumer\"\n{no_gps}")).unwrap();
        assert_eq!(s.gps, NmeaSimConfig::consumer());
        for name in ["mount-ln200", "seed-sr26", "seed-i4"] {
            let s = Scenario::shipped(name).unwrap().unwrap();
            let i = s.installation.as_ref().unwrap();
            assert!(i.imu_to_vehicle_rpy_deg.iter().any(|a| *a != 0.0), "{name}");
            let back = Scenario::from_toml_str(&toml::to_string(&s).unwrap()).unwrap();
            assert_eq!(back, s, "{name}");
        }
        let m = Scenario::shipped("mount-ln200").unwrap().unwrap();
        assert_eq!(
            m.installation.unwrap().imu_to_vehicle_rpy_deg,
            [0.4, 3.0, 1.0]
        );
        assert!(m.route.segments.len() > 20 && m.outages.len() == 3);
        let sr26 = SHIPPED_SCENARIOS[0].1;
        let e = Scenario::from_toml_str(&sr26.replacen(
            "[gps]",
            "[gps]\nlever_b_m = [0.0, 0.0, -1.0]",
            1,
        ))
        .unwrap_err();
        assert!(e.to_string().contains("installation.antenna_v_m"), "{e}");
        let e = Scenario::from_toml_str(&sr26.replace(
            "dmi_wheel_v_m = [0.0, -0.85, 0.0]",
            "dmi_wheel_v_m = [0.0, -0.85, -0.3]",
        ))
        .unwrap_err();
        assert!(e.to_string().contains("on the road"), "{e}");
        // A scenario without one gets the square geometry as a starting point.
        let mut d = Scenario::shipped("demo").unwrap().unwrap();
        let lever = d.gps.lever_b_m;
        let i = d.installation_mut().clone();
        assert_eq!(i.imu_v_m, [0.0, 0.0, -d.camera.scene.imu_height_m]);
        assert_eq!(i.antenna_v_m[2], lever[2] - d.camera.scene.imu_height_m);
        assert!(d.validate().is_ok());
    }

    /// Route files for the text path: the shipped MEMS drive with its run settings,
    /// plain routes as before, unknown run keys refused.
    #[test]
    fn route_runs() {
        let r = RouteRun::load("mount-mems").unwrap();
        assert_eq!(r.sim.imu, Some(ImuErrorSpec::mems()));
        assert_eq!(r.sim.imu_rate_hz, Some(100.0));
        let g = r.sim.gnss.as_ref().unwrap();
        assert_eq!((g.rate_hz, g.solution_latency_s), (10.0, 0.1));
        assert_eq!(r.sim.outages.len(), 3);
        assert_eq!(r.sim.dmi.as_ref().unwrap().ticks_per_m, 50.0);
        let i = r.installation.unwrap();
        assert_eq!(i.imu_to_vehicle_rpy_deg, [0.6, 3.0, 1.0]);
        // The same road as mount-ln200.
        let m = Scenario::shipped("mount-ln200").unwrap().unwrap();
        assert_eq!(r.route.segments, m.route.segments);
        let plain = RouteRun::load("highway-a").unwrap();
        assert!(plain.installation.is_none() && plain.sim == RouteSim::default());
        let text = SHIPPED_ROUTE_RUNS[0].1;
        let e = RouteRun::from_toml_str(&text.replace("imu_rate_hz = 100.0", "imu_hz = 100.0"))
            .unwrap_err();
        assert!(e.to_string().contains("imu_hz"), "{e}");
        let e = RouteRun::from_toml_str(&text.replace("imu = \"mems\"", "imu = \"tactical\""))
            .unwrap_err();
        assert!(e.to_string().contains("unknown profile"), "{e}");
    }

    #[test]
    fn bad_scenarios_are_refused_with_the_reason() {
        let base = SHIPPED_SCENARIOS[2].1;
        let e =
            Scenario::from_toml_str(&base.replace("start_s = 75.0", "start_s = -5.0")).unwrap_err();
        assert!(e.to_string().contains("start_s ≥ 0"), "{e}");
        let e =
            Scenario::from_toml_str(&format!("{base}\n[ln200]\nrate_hz = 100.0\n")).unwrap_err();
        assert!(e.to_string().contains("200 or 400"), "{e}");
        let e =
            Scenario::from_toml_str(&base.replacen("[gps]", "[gps]\ncorrelated_fraction = 1.0", 1))
                .unwrap_err();
        assert!(
            e.to_string().contains("correlated_fraction in [0, 1)"),
            "{e}"
        );
        let e = Scenario::from_toml_str(&format!("bogus = 1\n{base}")).unwrap_err();
        assert!(e.to_string().contains("bogus"), "{e}");
    }
}
