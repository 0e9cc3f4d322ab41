//! Northrop Grumman LN-200 IMU link: HDLC/SDLC framing ([`hdlc`]) carrying the
//! 13-word data payload ([`payload`]).

pub mod hdlc;
pub mod payload;
pub mod stream;

pub use stream::{
    FrameClock, LinkMode, Ln200Config, Ln200Decoder, Ln200Sample, Ln200Stats, Ln200Transmitter,
};

/// Largest frame the receiver accepts (payload + FCS, with margin for other message
/// types on the link).
pub const MAX_FRAME: usize = 64;

#[cfg(test)]
mod tests {
    use super::hdlc::{Deframer, Framer};
    use super::payload::{Frame, Quantizer, Scale};
    use nalgebra::Vector3;
    use rand::{Rng, SeedableRng};

    /// One bit in 10⁴ flipped: exactly the frames whose bits were hit are lost (FCS or
    /// abort, counted), every other frame arrives, and no damaged sample gets through.
    #[test]
    fn bit_errors_lose_exactly_the_damaged_frames() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
        let mut q = Quantizer::new(Scale::default());
        let mut framer = Framer::new();
        framer.idle_bits(3);
        let mut frames = Vec::new();
        let mut spans = Vec::new();
        for k in 0..5000u32 {
            let dth = Vector3::new(
                rng.random_range(-1e-3..1e-3),
                rng.random_range(-1e-3..1e-3),
                2e-5,
            );
            let dv = Vector3::new(rng.random_range(-0.05..0.05), 0.0, -0.049);
            let (t, v) = q.counts(&dth, &dv);
            let f = Frame {
                dvel: v,
                dtheta: t,
                status: 0,
                mux_id: (k % 8) as u16,
                mux_data: k as u16,
                raw_gyro: [0; 3],
            };
            let start = framer.bit_len();
            framer.frame(&f.encode());
            spans.push((start, framer.bit_len()));
            framer.idle_bits(9);
            frames.push(f);
        }
        let mut bytes = framer.finish();
        let mut flipped = Vec::new();
        for bit in 0..bytes.len() * 8 {
            if rng.random_range(0..10_000) == 0 {
                bytes[bit / 8] ^= 1 << (bit % 8);
                flipped.push(bit);
            }
        }
        let damaged: Vec<bool> = spans
            .iter()
            .map(|(a, b)| flipped.iter().any(|x| x >= a && x < b))
            .collect();
        let mut d = Deframer::<{ super::MAX_FRAME }>::new();
        let mut got = Vec::new();
        let mut bad_payload = 0;
        for chunk in bytes.chunks(37) {
            d.push(chunk, |p| match Frame::decode(p) {
                Ok(f) => got.push(f),
                Err(_) => bad_payload += 1,
            });
        }
        let expected: Vec<Frame> = frames
            .iter()
            .zip(&damaged)
            .filter(|(_, dmg)| !**dmg)
            .map(|(f, _)| *f)
            .collect();
        let n_damaged = damaged.iter().filter(|x| **x).count() as u64;
        assert!(n_damaged > 10, "test must hit some frames ({n_damaged})");
        assert_eq!(got, expected, "exactly the undamaged frames, in order");
        assert_eq!(bad_payload, 0, "the FCS must catch every damaged frame");
        let s = d.stats;
        assert_eq!(s.frames, expected.len() as u64);
        // Every loss is counted: a hit flag can merge two frames into one counted loss,
        // a false flag can split one into two.
        let counted = s.fcs_errors + s.aborted + s.oversize + s.runts;
        let flips = flipped.len() as u64;
        assert!(
            counted >= n_damaged / 2 && counted <= n_damaged + flips,
            "{counted} counted for {n_damaged} damaged frames and {flips} flipped bits"
        );
    }
}
