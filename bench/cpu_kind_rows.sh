#!/usr/bin/env bash
# The figures of one CPU kind's table in docs/benchmarks.md ("CPU kinds: backends, threads and
# the ceiling"), one command after the other on a quiet machine. Run from the repository root
# after `make setup`:
#     bash bench/cpu_kind_rows.sh [OUT]          # default OUT: runs/cpu_kind
# Writes OUT/bench-*.json (one `remote bench --quick` per backend and precision at 224 x 224,
# each with its pairs-in-flight figure, and ONNX Runtime int8 at the checkpoint's 128 x 128)
# and OUT/evaluate-w{1,2}/run.json (`remote evaluate` of a 400-frame 475 x 475 simulated bag,
# one pair at a time and two in flight, ONNX Runtime int8) and OUT/live-*.json (tracker_node on
# a 30 fps stream at 224 x 224, pair_workers 1 and 2, and with the node's defaults at the
# checkpoint's size: bench/live_node_rate.py), then prints the
# CPU, per command its pairs/s, speedup, pairs-in-flight rate and load, evaluate's rate against
# the bench's, and the node's live rates.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source install/setup.bash
out=${1:-runs/cpu_kind}
mkdir -p "$out"

lscpu | grep -E "Model name" || true
grep -o -w -E "avx2|avx512f|avx512_bf16|avx512_vnni|amx_bf16|amx_int8" /proc/cpuinfo \
    | sort -u | tr '\n' ' '
echo

remote bench --quick --json "$out/bench-auto.json" > "$out/bench-auto.txt"
remote bench --quick --backend onnxruntime --precision int8 --json "$out/bench-ort-int8.json" \
    > "$out/bench-ort-int8.txt"
remote bench --quick --backend onnxruntime --precision fp32 --json "$out/bench-ort-fp32.json" \
    > "$out/bench-ort-fp32.txt"
remote bench --quick --backend torch --precision fp32 --json "$out/bench-torch-fp32.json" \
    > "$out/bench-torch-fp32.txt"
# At the shipped checkpoint's own input size, what `remote evaluate` runs, for the comparison.
remote bench --quick --size 128 128 --backend onnxruntime --precision int8 --no-tvl1 \
    --json "$out/bench-ort-int8-128.json" > "$out/bench-ort-int8-128.txt"

if [ ! -d "$out/long_bag" ]; then
    remote simulate --out "$out/long_sim" --frames 400 --size 475 475 --seed 9300 --quiet --force
    remote convert --format simcol "$out/long_sim" "$out/long_bag" --quiet
fi
for workers in 1 2; do
    remote evaluate "$out/long_bag" --backend onnxruntime --precision int8 --threads auto \
        --workers "$workers" --no-bag --out "$out/evaluate-w$workers" > /dev/null
done

python bench/live_node_rate.py --size 224 224 --workers 1 2 --backend torch \
    --json "$out/live-torch.json" > "$out/live-torch.txt"
python bench/live_node_rate.py --size 224 224 --workers 1 2 --backend onnxruntime \
    --precision int8 --json "$out/live-ort-int8.json" > "$out/live-ort-int8.txt"
# The node's defaults at the shipped checkpoint's size (issue 22's acceptance); the first
# start builds the int8 network into the build cache, so warm it, then measure.
python bench/live_node_rate.py --seconds 5 > /dev/null
python bench/live_node_rate.py --json "$out/live-defaults.json" > "$out/live-defaults.txt"

python - "$out" <<'EOF'
import json
import sys
from pathlib import Path

out = Path(sys.argv[1])
for name in ("auto", "ort-int8", "ort-fp32", "torch-fp32", "ort-int8-128"):
    r = json.loads((out / f"bench-{name}.json").read_text())
    p, w, env = r["pipeline"], r["workers"] or {}, r["environment"]
    print(
        f"bench {name}: {p['backend']} {p['precision']} {p['threads']} threads "
        f"{r['pairs_per_s']:.2f} pairs/s, {r['speedup']:.2f}x (baseline "
        f"{r['baseline_pairs_per_s']:.2f}), {100 * (r['fraction_of_peak'] or 0):.1f}% of peak, "
        f"RSS {r['memory']['pipeline_peak_rss_mb']} MB, ATE cost "
        f"{r['accuracy_cost'].get('ate_cost')}; in flight: {w.get('pairs_per_s')} pairs/s "
        f"({w.get('speedup')}x); load {env['load_average_before'][0]} / "
        f"{env['load_average_after'][0]}"
    )
bench = json.loads((out / "bench-ort-int8-128.json").read_text())
for workers, rate in ((1, bench["pairs_per_s"]), (2, bench["workers"]["pairs_per_s"])):
    run = json.loads((out / f"evaluate-w{workers}" / "run.json").read_text())
    print(
        f"evaluate, {workers} worker(s): {run['pairs_per_s']:.2f} pairs/s "
        f"({run['tracking_wall_s']:.1f} s); bench at 128 x 128: {rate:.2f} pairs/s "
        f"(evaluate / bench {run['pairs_per_s'] / rate:.2f})"
    )
for name in ("torch", "ort-int8", "defaults"):
    live = json.loads((out / f"live-{name}.json").read_text())
    for run in live["runs"]:
        print(
            f"live node {name}, pair_workers {run['pair_workers']}: {run['poses_per_s']:.2f} "
            f"poses/s (asked {run['keyframes_per_s_asked']:.2f}), {run['dropped']} of "
            f"{run['frames_sent']} frames dropped, latency median {run['latency_ms_median']} ms, "
            f"p90 {run['latency_ms_p90']} ms ({run['latency_pair_times_median']} / "
            f"{run['latency_pair_times_p90']} pair times)"
        )
EOF
