//! Helpers for the tests that drive the `georef` binary. Included by path
//! (`#[path = "common/cli.rs"] mod cli;`), so a test binary takes only these and not
//! the counting allocator of `common/mod.rs`.
#![allow(dead_code)] // each test binary uses its own part

use std::path::Path;
use std::process::{Command, Stdio};

/// The number after `key` in `text` (a figure of a command's report).
pub fn figure(text: &str, key: &str) -> f64 {
    let at = text
        .find(key)
        .unwrap_or_else(|| panic!("`{key}` in {text}"))
        + key.len();
    text[at..]
        .trim_start()
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

/// `georef simulate --scenario demo --no-camera --duration S --out OUT`.
pub fn simulate_demo(out: &Path, duration_s: f64) {
    let st = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args([
            "simulate",
            "--scenario",
            "demo",
            "--no-camera",
            "--duration",
        ])
        .arg(duration_s.to_string())
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success(), "georef simulate failed");
}

/// A loopback TCP port free at the time of asking.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}
