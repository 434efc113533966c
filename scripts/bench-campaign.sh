#!/usr/bin/env bash
# Campaign speed-up on two cores against one: the same 40 runs of floor-deploy-2
# (configs/campaigns/floor-deploy-2-bench.toml), flown by `sim-backend campaign run` pinned to
# core 0 (`taskset -c 0`, one run thread) and to cores 0 and 1 (`taskset -c 0,1`, two), alternately,
# three times each. Writes the times and the median ratio to a JSON file (default
# target/bench-campaign.json) and prints it.
#
#   scripts/bench-campaign.sh [sim-backend binary] [output json]
#
# Build the binary first (cargo build --release -p sim-backend). Give the machine to the
# benchmark: other load on either core skews the ratio.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
bin="${1:-$root/target/release/sim-backend}"
json="${2:-$root/target/bench-campaign.json}"
campaign="$root/configs/campaigns/floor-deploy-2-bench.toml"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

one=()
two=()
for i in 1 2 3; do
    for cores in 0 0,1; do
        out="$work/out-$i-$cores"
        start=$(date +%s.%N)
        TESTBED_LOG=off taskset -c "$cores" "$bin" campaign run "$campaign" --out "$out" --quiet >/dev/null
        end=$(date +%s.%N)
        t=$(echo "$end - $start" | bc -l)
        echo "round $i, cores $cores: $t s" >&2
        if [ "$cores" = 0 ]; then one+=("$t"); else two+=("$t"); fi
        # The same runs give the same table on one core and on two.
        if [ -f "$work/ref.csv" ]; then
            cmp -s "$work/ref.csv" "$out/runs.csv" || { echo "bench: tables differ" >&2; exit 1; }
        else
            cp "$out/runs.csv" "$work/ref.csv"
        fi
        rm -rf "$out"
    done
done
python3 - "$json" "${one[@]}" "${two[@]}" <<'PY'
import json, statistics, sys
path, t = sys.argv[1], [float(x) for x in sys.argv[2:]]
one, two = t[:3], t[3:]
ratios = [a / b for a, b in zip(one, two)]
out = {
    "campaign": "configs/campaigns/floor-deploy-2-bench.toml",
    "runs": 40,
    "one_core_s": one,
    "two_cores_s": two,
    "ratios": ratios,
    "median_one_core_s": statistics.median(one),
    "median_two_cores_s": statistics.median(two),
    "median_ratio": statistics.median(ratios),
}
with open(path, "w") as f:
    json.dump(out, f, indent=2)
    f.write("\n")
print(json.dumps(out, indent=2))
PY
