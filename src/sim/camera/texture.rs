//! Procedural textures: integer hashing and band-limited value noise in world
//! (surface) coordinates, so a surface point has the same appearance in every frame.
//!
//! Band-limiting: each octave fades out as the pixel footprint approaches its
//! wavelength (`lod`), which keeps distant or compressed (lens-corner) texture from
//! aliasing into frame-to-frame flicker that a tracker would take for corners.

/// 64-bit mix (SplitMix64 finalizer).
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Hash of integer lattice coordinates and a seed.
#[inline]
pub fn hash3(x: i64, y: i64, z: i64, seed: u64) -> u64 {
    // One finalizer over odd-multiplier-spread coordinates: plenty for textures.
    mix64(
        seed.wrapping_mul(0xd6e8_feb8_6659_fd93)
            ^ (x as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (y as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
            ^ (z as u64).wrapping_mul(0x1656_67b1_9e37_79f9),
    )
}

/// Uniform in [0, 1) from a hash.
#[inline]
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

#[inline]
fn fade(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// `x.floor()` without the libm call (the baseline x86-64 target has no `roundsd`);
/// exact for |x| < 2⁶³, saturating beyond.
#[inline]
pub fn floor_fast(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

/// Cheap lattice hash for the value noise: the coordinates are spread by odd
/// multipliers (shared between the four corners of a cell), folded and finished by
/// one multiply–xorshift round; the top 24 bits give a uniform in [0, 1).
#[inline]
fn lattice(hx: u64, hy: u64) -> f64 {
    let mut z = hx ^ hy;
    z ^= z >> 29;
    z = z.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    ((z >> 40) as f64) * (1.0 / (1u64 << 24) as f64)
}

/// 2-D value noise in [0, 1), lattice spacing 1.
#[inline]
pub fn value2(x: f64, y: f64, seed: u64) -> f64 {
    value2_h(x, y, mix64(seed))
}

/// Floor and lattice index of `x` by the 1.5·2⁵² rounding trick (no saturating
/// float → int conversion): exact for |x| < 2³¹, which texture coordinates are
/// (route length / finest wavelength ≲ 10⁸ would still only wrap the lattice).
#[inline]
fn floor_index(x: f64) -> (f64, u64) {
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5·2⁵²
    let b = x + MAGIC;
    let r = b - MAGIC; // x rounded to nearest
    let i = b.to_bits() as u32 as i32; // the same integer, two's complement
    let below = r > x;
    let f = if below { r - 1.0 } else { r };
    (f, i.wrapping_sub(below as i32) as i64 as u64)
}

/// [`value2`] with the seed already hashed.
#[inline]
fn value2_h(x: f64, y: f64, seed_h: u64) -> f64 {
    let (fx, ix) = floor_index(x);
    let (fy, iy) = floor_index(y);
    let (tx, ty) = (fade(x - fx), fade(y - fy));
    const KX: u64 = 0x9e37_79b9_7f4a_7c15;
    const KY: u64 = 0xc2b2_ae3d_27d4_eb4f;
    let hx0 = ix.wrapping_mul(KX);
    let hx1 = hx0.wrapping_add(KX);
    let hy0 = iy.wrapping_mul(KY).wrapping_add(seed_h);
    let hy1 = hy0.wrapping_add(KY);
    let (v00, v10) = (lattice(hx0, hy0), lattice(hx1, hy0));
    let (v01, v11) = (lattice(hx0, hy1), lattice(hx1, hy1));
    let a = v00 + (v10 - v00) * tx;
    let b = v01 + (v11 - v01) * tx;
    a + (b - a) * ty
}

/// Seed hash of octave `k` of a fractal noise with seed `seed`.
#[inline]
fn octave_seed(seed_h: u64, k: u64) -> u64 {
    seed_h.wrapping_add(k.wrapping_mul(0xa076_1d64_78bd_642f))
}

/// 3-D value noise in [0, 1), lattice spacing 1.
pub fn value3(x: f64, y: f64, z: f64, seed: u64) -> f64 {
    let (fx, fy, fz) = (floor_fast(x), floor_fast(y), floor_fast(z));
    let (ix, iy, iz) = (fx as i64, fy as i64, fz as i64);
    let (tx, ty, tz) = (fade(x - fx), fade(y - fy), fade(z - fz));
    let v = |dx: i64, dy: i64, dz: i64| unit(hash3(ix + dx, iy + dy, iz + dz, seed));
    let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
    let z0 = lerp(
        lerp(v(0, 0, 0), v(1, 0, 0), tx),
        lerp(v(0, 1, 0), v(1, 1, 0), tx),
        ty,
    );
    let z1 = lerp(
        lerp(v(0, 0, 1), v(1, 0, 1), tx),
        lerp(v(0, 1, 1), v(1, 1, 1), tx),
        ty,
    );
    lerp(z0, z1, tz)
}

/// Weight of a texture feature of wavelength `lambda` seen with pixel footprint
/// `footprint` (same unit): 1 while well resolved, 0 beyond the Nyquist limit.
#[inline]
pub fn lod(lambda: f64, footprint: f64) -> f64 {
    (2.0 - 2.0 * footprint / lambda).clamp(0.0, 1.0)
}

/// Band-limited fractal value noise in 2-D: octaves of wavelength `lambda0`,
/// `lambda0/2`, … down to `lambda_min`, amplitude ×`gain` per octave, each faded by
/// [`lod`]; returns a zero-mean value (≈ ±0.5·Σamplitudes).
pub fn fbm2(
    x: f64,
    y: f64,
    lambda0: f64,
    lambda_min: f64,
    gain: f64,
    footprint: f64,
    seed: u64,
) -> f64 {
    let seed_h = mix64(seed);
    octaves(lambda0, lambda_min, gain, footprint, |lambda, k| {
        let inv = 1.0 / lambda;
        value2_h(x * inv, y * inv, octave_seed(seed_h, k))
    })
}

/// The octave sum shared by the fractal noises: Σ lod(λ)·gainᵏ·(noise(λ, k) − ½) for
/// λ = `lambda0`, `lambda0`/2, … ≥ `lambda_min`, stopping at the first octave the
/// footprint `width` cannot resolve.
#[inline]
fn octaves(
    lambda0: f64,
    lambda_min: f64,
    gain: f64,
    width: f64,
    mut noise: impl FnMut(f64, u64) -> f64,
) -> f64 {
    let mut lambda = lambda0;
    let mut amp = 1.0;
    let mut sum = 0.0;
    let mut k = 0u64;
    while lambda >= lambda_min {
        let w = lod(lambda, width);
        if w <= 0.0 {
            break;
        }
        sum += w * amp * (noise(lambda, k) - 0.5);
        lambda *= 0.5;
        amp *= gain;
        k += 1;
    }
    sum
}

/// A pixel's footprint on a textured surface in the texture's (x, y)
/// coordinates: an ellipse `minor` wide across and `major` long along the unit
/// direction `dir` (on a road seen at a grazing angle the major axis is the
/// foreshortened along-ray direction).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    pub minor: f64,
    pub major: f64,
    pub dir: (f64, f64),
}

/// Largest footprint elongation filtered properly; beyond it the filter width
/// grows with the major axis (major / `MAX_ANISO`).
pub const MAX_ANISO: f64 = 3.0;

/// Taps along the major axis (1: filter width from the clamped minor axis only;
/// more cost proportionally more in the fine octaves for less aliasing along the
/// major axis — corner counts were the same with 2 or 4 taps).
pub const MAX_TAPS: usize = 1;

impl Footprint {
    /// An isotropic footprint of width `fp`.
    pub fn isotropic(fp: f64) -> Self {
        Self {
            minor: fp,
            major: fp,
            dir: (1.0, 0.0),
        }
    }
}

/// Anisotropically filtered [`fbm2`]: each octave is faded by [`lod`] of the
/// footprint's *minor* width (clamped to major / [`MAX_ANISO`]), and octaves the
/// major axis would alias are averaged over up to `MAX_ANISO` taps spread along
/// it — the texture-space equivalent of GPU anisotropic filtering. Near the van
/// the road is foreshortened 2–4×; filtering with the major axis alone (the
/// isotropic [`fbm2`]) would wipe out the aggregate there.
#[allow(clippy::too_many_arguments)]
pub fn fbm2_aniso(
    x: f64,
    y: f64,
    lambda0: f64,
    lambda_min: f64,
    gain: f64,
    fp: &Footprint,
    seed: u64,
) -> f64 {
    let width = fp.minor.max(fp.major / MAX_ANISO).max(1e-9);
    let taps = ((fp.major / width).ceil() as usize).clamp(1, MAX_TAPS);
    // Tap offsets along the major axis: centres of `taps` equal parts of it.
    let step = fp.major / taps as f64;
    let o0 = -0.5 * fp.major + 0.5 * step;
    let (dx, dy) = (fp.dir.0 * step, fp.dir.1 * step);
    let (x0, y0) = (x + fp.dir.0 * o0, y + fp.dir.1 * o0);
    let inv_taps = 1.0 / taps as f64;
    let seed_h = mix64(seed);
    octaves(lambda0, lambda_min, gain, width, |lambda, k| {
        let inv = 1.0 / lambda;
        let sh = octave_seed(seed_h, k);
        if taps == 1 || lambda >= fp.major {
            value2_h(x * inv, y * inv, sh)
        } else {
            let mut acc = 0.0;
            for j in 0..taps {
                let t = j as f64;
                acc += value2_h((x0 + dx * t) * inv, (y0 + dy * t) * inv, sh);
            }
            acc * inv_taps
        }
    })
}

/// Band-limited fractal value noise in 3-D (see [`fbm2`]).
#[allow(clippy::too_many_arguments)]
pub fn fbm3(
    x: f64,
    y: f64,
    z: f64,
    lambda0: f64,
    lambda_min: f64,
    gain: f64,
    footprint: f64,
    seed: u64,
) -> f64 {
    octaves(lambda0, lambda_min, gain, footprint, |lambda, k| {
        let inv = 1.0 / lambda;
        value3(x * inv, y * inv, z * inv, seed.wrapping_add(k))
    })
}

/// Fraction of the interval [x − fp/2, x + fp/2] inside the band [a, b]: an
/// analytically box-filtered stripe (lane lines, window edges).
#[inline]
pub fn band_coverage(x: f64, a: f64, b: f64, footprint: f64) -> f64 {
    let h = 0.5 * footprint.max(1e-6);
    let lo = (x - h).max(a);
    let hi = (x + h).min(b);
    ((hi - lo) / (2.0 * h)).clamp(0.0, 1.0)
}

/// Box-filtered periodic pulse: fraction of [x ± fp/2] inside the "on" part
/// [0, duty·period) of each period.
pub fn pulse_coverage(x: f64, period: f64, duty: f64, footprint: f64) -> f64 {
    let fp = footprint.max(1e-6);
    if fp >= period {
        return duty;
    }
    // Integral of the pulse train from 0 to x.
    let integral = |x: f64| {
        let n = floor_fast(x / period);
        let r = x - n * period;
        n * duty * period + r.min(duty * period)
    };
    ((integral(x + 0.5 * fp) - integral(x - 0.5 * fp)) / fp).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_continuous_bounded_and_deterministic() {
        for i in 0..1000 {
            let x = i as f64 * 0.137 - 50.0;
            let y = i as f64 * -0.291 + 7.0;
            let a = value2(x, y, 3);
            assert!((0.0..1.0).contains(&a));
            assert_eq!(a, value2(x, y, 3));
            assert!((a - value2(x + 1e-7, y, 3)).abs() < 1e-5);
            let b = value3(x, y, 0.5 * x, 9);
            assert!((0.0..1.0).contains(&b));
        }
        assert_ne!(value2(0.5, 0.5, 1), value2(0.5, 0.5, 2));
    }

    #[test]
    fn coverages_integrate_correctly() {
        assert_eq!(band_coverage(0.0, -1.0, 1.0, 0.1), 1.0);
        assert!((band_coverage(1.0, -1.0, 1.0, 0.2) - 0.5).abs() < 1e-12);
        assert!((pulse_coverage(3.0, 12.0, 0.25, 0.2) - 0.5).abs() < 1e-12);
        assert!((pulse_coverage(1.5, 12.0, 0.25, 0.2) - 1.0).abs() < 1e-12);
        assert!((pulse_coverage(7.0, 12.0, 0.25, 0.2)).abs() < 1e-12);
        assert!((pulse_coverage(7.0, 12.0, 0.25, 100.0) - 0.25).abs() < 1e-12);
    }
}
