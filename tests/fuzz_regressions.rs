//! Every input that ever crashed a fuzz target (`fuzz/regressions/TARGET/`) and the
//! whole committed corpus (`fuzz/corpus/TARGET/`) through the same harness functions
//! the `cargo fuzz` targets call (`georef::fuzzing`), on the stable toolchain. A
//! harness panics when an invariant breaks, so a failure names the file.

use std::path::Path;

type Harness = fn(&[u8]);

const TARGETS: &[(&str, Harness)] = &[
    ("ln200_stream", georef::fuzzing::ln200_stream),
    ("ln200_payload", georef::fuzzing::ln200_payload),
    ("nmea", georef::fuzzing::nmea),
    ("can", georef::fuzzing::can),
    ("laser", georef::fuzzing::laser),
    ("capture", georef::fuzzing::capture),
    ("config", georef::fuzzing::config),
    ("gpsd_requests", georef::fuzzing::gpsd_requests),
];

/// Runs every file of `dir/TARGET/`; returns how many ran per target.
fn run_all(dir: &str) -> Vec<(&'static str, usize)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz").join(dir);
    let mut counts = Vec::new();
    for (name, harness) in TARGETS {
        let mut n = 0;
        let Ok(entries) = std::fs::read_dir(root.join(name)) else {
            counts.push((*name, 0));
            continue;
        };
        let mut files: Vec<_> = entries.filter_map(|e| e.ok()).map(|e| e.path()).collect();
        files.sort();
        for f in files.iter().filter(|f| f.is_file()) {
            let bytes = std::fs::read(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            let r = std::panic::catch_unwind(|| harness(&bytes));
            assert!(r.is_ok(), "{name}: {} breaks an invariant", f.display());
            n += 1;
        }
        counts.push((*name, n));
    }
    counts
}

#[test]
fn every_regression_input_passes() {
    let counts = run_all("regressions");
    println!("regressions: {counts:?}");
    let total: usize = counts.iter().map(|c| c.1).sum();
    assert!(
        total > 0,
        "no regression inputs found under fuzz/regressions"
    );
}

#[test]
fn every_corpus_input_passes() {
    let counts = run_all("corpus");
    println!("corpus: {counts:?}");
    for (name, n) in counts {
        assert!(n > 0, "fuzz/corpus/{name} is empty or missing");
    }
}

/// The harnesses must be able to fail: a stream decoder that depended on chunking,
/// or a counter that lost a frame, would panic. Spot-check on inputs whose result is
/// known, so a harness that checks nothing is noticed.
#[test]
fn harnesses_check_something() {
    // A valid candump line with a 12-digit timestamp overflows i64 nanoseconds: the
    // parser must refuse it (it once panicked on the overflow).
    let line = b"\0\0(999999999999.000000) can0 310#E8030000F4010700\n";
    georef::fuzzing::can(line);
    assert!(georef::drivers::can::CandumpLine::parse(&line[2..]).is_err());
    // pieces() covers the body exactly, whatever the seed.
    for seed in [0u32, 1, 0xFFFF, 0x1234] {
        let body: Vec<u8> = (0..=255).collect();
        let joined: Vec<u8> = georef::fuzzing::pieces(seed, &body).concat();
        assert_eq!(joined, body);
    }
}
