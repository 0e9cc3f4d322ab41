#!/usr/bin/env bash
# Rebuilds the regression captures in tests/captures/ from the scenarios in
# tests/captures/scenarios/, then (unless --no-golden) their golden solution files.
# Deterministic: the same binary gives the same bytes. Usage:
#   tests/captures/make.sh [--no-golden]
set -euo pipefail
cd "$(dirname "$0")/../.."
here=tests/captures
work=target/regress-make
mkdir -p "$work"
cargo build --release --quiet
georef=target/release/georef

# name | extra trimming flags (see make_regression_capture in tests/regress.rs)
captures=(
    "gnss-drive|"
    "gnss-outage|"
    "imu-bit-errors|REGRESS_BIT_ERRORS=1"
    "dmi-tapes|REGRESS_KEEP_DMI=1"
    "gnss-10hz|"
)
for c in "${captures[@]}"; do
    name=${c%%|*}
    flags=${c#*|}
    "$georef" simulate --scenario "$here/scenarios/$name.toml" --no-camera --out "$work/$name.sim.mcap"
    # shellcheck disable=SC2086 # the flags are meant to split
    env REGRESS_IN="$work/$name.sim.mcap" REGRESS_OUT="$here/$name.mcap" REGRESS_STATIC_S=12 $flags \
        cargo test --release --quiet --test regress -- --ignored --exact make_regression_capture --nocapture 2>&1 \
        | grep ' → '
done
ls -l "$here"/*.mcap
if [ "${1:-}" != "--no-golden" ]; then
    REGENERATE=1 cargo test --release --test regress -- --nocapture captures_match_their_golden_solutions 2>&1 \
        | grep -E 'golden|REGENERATED|unchanged|lines differ|largest change|test result'
fi
