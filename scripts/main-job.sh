#!/usr/bin/env bash
# The main job: the three tethered simulators deploying the spinning formation on the floor
# (Deployment II, with Deployment I flown for the comparison), the single-simulator lockstep
# hardware-in-the-loop scenarios, the reel bench, and the offline deployment plan of the
# paper's orbit case and its ten closed-loop orbit runs (out/paper-orbit-flown/: figures 19-26,
# table.md). Results go to out/<scenario>/: summary.json (plan.json for the plan),
# log.mcap (open in Foxglove Studio) and PNG plots.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh

cargo build --release --locked -p sim-backend -p guidance -p orbit-sim
for scenario in floor-deploy-2 station-keep slew reel-bench; do
    target/release/sim-backend run "configs/scenarios/$scenario.toml" --out "out/$scenario"
done
target/release/formation-planner configs/scenarios/paper-orbit.toml --out out/paper-orbit
target/release/orbit-sim figures configs/scenarios/paper-orbit.toml --out out/paper-orbit-flown
