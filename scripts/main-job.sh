#!/usr/bin/env bash
# The main job: the lockstep hardware-in-the-loop scenarios on the simulated rig, with the
# flight software in-process. Results go to out/<scenario>/: summary.json, log.mcap (open in
# Foxglove Studio) and PNG plots.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh

cargo build --release --locked -p sim-backend
for scenario in station-keep slew; do
    target/release/sim-backend run "configs/scenarios/$scenario.toml" --out "out/$scenario"
done
