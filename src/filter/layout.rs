//! The error state as typed blocks, enabled by configuration.
//!
//! Each estimated quantity is a [`Block`] that knows its size; a [`Layout`] lists the
//! blocks one run estimates and gives each its offset into the state vector and the
//! covariance (the idea of OpenVINS's `Type`/`StateHelper`): a plain GNSS/INS run
//! carries the 21 strapdown states, and each aid adds only its own block. Only
//! [`super::covariance::Covariance`] touches `P`; measurement models name blocks, never
//! offsets, so a model works unchanged whatever else is estimated, and a block a run
//! does not estimate is simply held at its configured value.
//!
//! Every error is *estimated minus true* (Groves' convention):
//! * `Pos` δr^n — NED position error of the IMU [m];
//! * `Vel` δv^n — NED velocity error [m/s];
//! * `Att` φ — attitude error in the navigation frame [rad], defined by
//!   `C_nb(est) = (I − [φ×]) · C_nb(true)`, so the correction is `q_nb ← Exp(φ) · q_nb`;
//! * `GyroBias`, `AccelBias` — gyro [rad/s] and accelerometer [m/s²] bias estimate
//!   errors; `GyroScale`, `AccelScale` — their scale-factor estimate errors [–]
//!   (`imu.estimate_scale_factors`);
//! * `Mount` ψ — the IMU-to-vehicle mounting error in vehicle axes, defined by
//!   `C_vb(est) = (I − [ψ×]) · C_vb(true)` like `Att` (`C_vb` maps IMU body axes into
//!   the vehicle's), so the correction is `C_vb ← Exp(ψ) · C_vb`
//!   (`installation.estimate_imu_to_vehicle`, with NHC or DMI aiding);
//! * `NhcLever`, `GnssLever`, `DmiLever` — lever-arm estimate errors `l̂ − l` [m, body]
//!   of the constrained point, the antenna and the wheel;
//! * `GnssLatency`, `DmiLatency` — latency estimate errors `τ̂ − τ` [s] (a fix tagged
//!   `t` is the antenna position at `t − τ`; a DMI reading stamped `t` counts the ticks
//!   up to `t − τ`);
//! * `DmiScale` — DMI scale-factor estimate error [–]: the distance is
//!   `ticks · m_per_tick · (1 + k)`, and this is `k̂ − k`;
//! * `CamAtt`, `CamLever`, `CamDt` — camera–IMU calibration errors: the mounting
//!   rotation error ψ_c in body axes, `C_bc(est) = Exp(−ψ_c) · C_bc(true)` (correction
//!   `C_bc ← Exp(ψ_c) · C_bc`); the lever-arm error [m, body]; the time-offset error
//!   `t̂_d − t_d` [s], where a camera timestamp `t` was exposed at IMU time `t + t_d`;
//! * `GnssBias` δg = ĝ − g — the time-correlated part of the GNSS receiver's position
//!   error, per NED axis, in units of `√c · σ_fix` (see
//!   [`super::measurements::gnss_position`]);
//! * `ClonePos`, `CloneAtt` — a stochastic clone (Roumeliotis & Burdick 2002) of the
//!   position and attitude errors at the last camera frame epoch, in the conventions of
//!   `Pos` and `Att`. They come last (the covariance check treats them on their own).
//!
//! The strapdown blocks `Pos`…`AccelBias` are always present, at fixed offsets
//! ([`POS`]…[`BA`]). Of the rest only the IMU errors and `GnssBias` have dynamics (a
//! decay `−δx/τ` with process noise); the installation, camera and clone blocks are
//! constants with none.

use crate::config::FilterParams;

/// One block of the error state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Block {
    Pos,
    Vel,
    Att,
    GyroBias,
    AccelBias,
    GyroScale,
    AccelScale,
    Mount,
    NhcLever,
    GnssLever,
    GnssLatency,
    DmiScale,
    DmiLever,
    DmiLatency,
    CamAtt,
    CamLever,
    CamDt,
    GnssBias,
    ClonePos,
    CloneAtt,
}

impl Block {
    /// Every block, in state order.
    pub const ALL: [Block; 20] = [
        Block::Pos,
        Block::Vel,
        Block::Att,
        Block::GyroBias,
        Block::AccelBias,
        Block::GyroScale,
        Block::AccelScale,
        Block::Mount,
        Block::NhcLever,
        Block::GnssLever,
        Block::GnssLatency,
        Block::DmiScale,
        Block::DmiLever,
        Block::DmiLatency,
        Block::CamAtt,
        Block::CamLever,
        Block::CamDt,
        Block::GnssBias,
        Block::ClonePos,
        Block::CloneAtt,
    ];

    /// Number of states in the block.
    pub const fn dim(self) -> usize {
        match self {
            Block::GnssLatency | Block::DmiScale | Block::DmiLatency | Block::CamDt => 1,
            _ => 3,
        }
    }

    /// For logs and diagnostics.
    pub const fn name(self) -> &'static str {
        match self {
            Block::Pos => "position",
            Block::Vel => "velocity",
            Block::Att => "attitude",
            Block::GyroBias => "gyro bias",
            Block::AccelBias => "accel bias",
            Block::GyroScale => "gyro scale",
            Block::AccelScale => "accel scale",
            Block::Mount => "IMU-to-vehicle mounting",
            Block::NhcLever => "NHC lever arm",
            Block::GnssLever => "GNSS lever arm",
            Block::GnssLatency => "GNSS latency",
            Block::DmiScale => "DMI scale",
            Block::DmiLever => "DMI lever arm",
            Block::DmiLatency => "DMI latency",
            Block::CamAtt => "camera mounting",
            Block::CamLever => "camera lever arm",
            Block::CamDt => "camera time offset",
            Block::GnssBias => "receiver correlated error",
            Block::ClonePos => "clone position",
            Block::CloneAtt => "clone attitude",
        }
    }

    const fn index(self) -> usize {
        self as usize
    }
}

/// The most states any layout can hold (every block enabled).
pub const MAX_STATES: usize = {
    let mut n = 0;
    let mut i = 0;
    while i < Block::ALL.len() {
        n += Block::ALL[i].dim();
        i += 1;
    }
    n
};

/// Offsets of the strapdown blocks, the same in every layout.
pub const POS: usize = 0;
pub const VEL: usize = 3;
pub const ATT: usize = 6;
pub const BG: usize = 9;
pub const BA: usize = 12;
/// End of the navigation rows (position, velocity, attitude): the only rows of F with
/// dense blocks.
pub const NAV: usize = 9;

/// An error-state vector of any layout: the first [`Layout::n`] entries are used.
/// Fixed capacity, so updates and feedback allocate nothing.
pub type StateVector = nalgebra::SVector<f64, MAX_STATES>;

const ABSENT: u8 = u8::MAX;

/// Which blocks a run estimates, and where each sits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    offsets: [u8; Block::ALL.len()],
    n: u8,
}

impl Layout {
    /// The layout of the blocks `enabled` accepts (the strapdown blocks always), in
    /// [`Block::ALL`] order.
    pub fn with(enabled: impl Fn(Block) -> bool) -> Self {
        let mut offsets = [ABSENT; Block::ALL.len()];
        let mut n = 0usize;
        for b in Block::ALL {
            let always = matches!(
                b,
                Block::Pos | Block::Vel | Block::Att | Block::GyroBias | Block::AccelBias
            );
            if always || enabled(b) {
                offsets[b.index()] = n as u8;
                n += b.dim();
            }
        }
        Self {
            offsets,
            n: n as u8,
        }
    }

    /// Every block (tests, and the widest state).
    pub fn full() -> Self {
        Self::with(|_| true)
    }

    /// The blocks `params` asks for: the IMU scale factors when estimated, the
    /// mounting when NHC or DMI aiding can see it, each aid's own lever arm, latency
    /// and scale when estimated, the camera calibration and the clone when relative
    /// poses are used, the receiver's correlated error when modelled.
    pub fn for_params(p: &FilterParams) -> Self {
        let dmi = p.dmi.as_ref().filter(|d| d.m_per_tick > 0.0);
        let camera = p.vision.as_ref().filter(|v| v.c_bc.is_some());
        Self::with(|b| match b {
            Block::GyroScale | Block::AccelScale => p.estimate_scale_factors,
            Block::Mount => p.mount_sigma.is_some() && (p.nhc.is_some() || dmi.is_some()),
            Block::NhcLever => p.nhc.as_ref().is_some_and(|n| n.lever_sigma.is_some()),
            Block::GnssLever => p.gnss_lever_sigma.is_some(),
            Block::GnssLatency => p.gnss_latency_sigma.is_some(),
            Block::DmiScale => dmi.is_some(),
            Block::DmiLever => dmi.is_some_and(|d| d.lever_sigma.is_some()),
            Block::DmiLatency => dmi.is_some_and(|d| d.latency_sigma.is_some()),
            Block::CamAtt | Block::CamLever | Block::CamDt => {
                camera.is_some_and(|v| v.estimate_extrinsics)
            }
            Block::GnssBias => p.gnss_error.is_some(),
            Block::ClonePos | Block::CloneAtt => camera.is_some(),
            Block::Pos | Block::Vel | Block::Att | Block::GyroBias | Block::AccelBias => true,
        })
    }

    /// Number of states.
    pub fn n(&self) -> usize {
        usize::from(self.n)
    }

    /// Offset of `b`, if estimated.
    pub fn offset(&self, b: Block) -> Option<usize> {
        let o = self.offsets[b.index()];
        (o != ABSENT).then_some(usize::from(o))
    }

    pub fn has(&self, b: Block) -> bool {
        self.offset(b).is_some()
    }

    /// The estimated blocks with their offsets, in state order.
    pub fn blocks(&self) -> impl Iterator<Item = (Block, usize)> + '_ {
        Block::ALL
            .into_iter()
            .filter_map(|b| self.offset(b).map(|o| (b, o)))
    }

    /// Where the clone begins (the end of the state when there is none).
    pub fn clone_start(&self) -> usize {
        self.offset(Block::ClonePos).unwrap_or(self.n())
    }

    /// "position 0–2, velocity 3–5, …": for the start-up log.
    pub fn describe(&self) -> String {
        let mut s = String::new();
        for (b, o) in self.blocks() {
            if !s.is_empty() {
                s.push_str(", ");
            }
            let end = o + b.dim() - 1;
            if end == o {
                s.push_str(&format!("{} {o}", b.name()));
            } else {
                s.push_str(&format!("{} {o}–{end}", b.name()));
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    #[test]
    fn blocks_are_packed_in_order_with_the_strapdown_first() {
        let full = Layout::full();
        assert_eq!(full.n(), MAX_STATES);
        assert_eq!(MAX_STATES, 52);
        let mut next = 0;
        for (b, o) in full.blocks() {
            assert_eq!(o, next, "{b:?}");
            next += b.dim();
        }
        for (b, o) in [
            (Block::Pos, POS),
            (Block::Vel, VEL),
            (Block::Att, ATT),
            (Block::GyroBias, BG),
            (Block::AccelBias, BA),
        ] {
            assert_eq!(Layout::with(|_| false).offset(b), Some(o));
            assert_eq!(full.offset(b), Some(o));
        }
        assert_eq!(Layout::with(|_| false).n(), 15);
        assert_eq!(full.clone_start(), MAX_STATES - 6);
    }

    #[test]
    fn the_configuration_chooses_the_blocks() {
        let mut cfg = Config::default();
        // Plain GNSS/INS: the 21 strapdown states.
        cfg.nhc.enabled = false;
        cfg.dmi.enabled = false;
        cfg.vision_aiding.enabled = false;
        let l = Layout::for_params(&cfg.params().expect("valid"));
        assert_eq!(l.n(), 21, "{}", l.describe());
        cfg.imu.estimate_scale_factors = false;
        assert_eq!(Layout::for_params(&cfg.params().expect("valid")).n(), 15);
        // The default: NHC with the mounting states; DMI only once its scale is known.
        let p = Config::default().params().expect("valid");
        let l = Layout::for_params(&p);
        assert_eq!(l.n(), 24, "{}", l.describe());
        assert!(l.has(Block::Mount) && !l.has(Block::DmiScale) && !l.has(Block::ClonePos));
        let mut cfg = Config::default();
        cfg.dmi.m_per_tick = 1e-3;
        cfg.dmi.estimate_latency = true;
        cfg.gnss.estimate_lever_arm = true;
        cfg.gnss.correlated_fraction = 0.5;
        let l = Layout::for_params(&cfg.params().expect("valid"));
        assert_eq!(l.n(), 24 + 1 + 1 + 3 + 3, "{}", l.describe());
        assert!(l.describe().contains("DMI latency"));
    }
}
