#!/usr/bin/env bash
# Generation speed side by side with the usual MuJoCo recipe
# (benches/peer_mujoco.py), in interleaved rounds on this machine, so that
# both see the same load. Prints one line per run and a table of medians.
# `default` is configs/generate/cuts_128x256.ron (0-2 earlier cuts, as episodes),
# `independent` the same with every sample its own world (episodes: false),
# `single-cuts` the same with no earlier cuts.
#
#   MANDOLINE_BIN=target/release/mandoline PEER_PYTHON=../peer-venv/bin/python \
#     ROUNDS=3 SAMPLES=1024 bash benches/generate_vs_mujoco.sh
#
# PEER_PYTHON is a Python with `mujoco` and `numpy`
# (python3 -m venv ../peer-venv && ../peer-venv/bin/pip install mujoco numpy).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="${MANDOLINE_BIN:-target/release/mandoline}"
PY="${PEER_PYTHON:-../peer-venv/bin/python}"
ROUNDS="${ROUNDS:-3}"
SAMPLES="${SAMPLES:-1024}"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
chmod 700 "$XDG_RUNTIME_DIR"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

config() { # resolution earlier-cuts episodes(true|false) -> config path
    local f="$tmp/cuts_$1_${2/, /-}_$3.ron" h="${1%x*}" w="${1#*x}"
    sed -e "s/resolution: (height: 128, width: 256)/resolution: (height: $h, width: $w)/" \
        -e "s/earlier_cuts: ([0-9]*, [0-9]*)/earlier_cuts: ($2)/" \
        -e "s/episodes: [a-z]*/episodes: $3/" configs/generate/cuts_128x256.ron >"$f"
    grep -q "earlier_cuts: ($2)" "$f" && grep -q "episodes: $3" "$f"
    echo "$f"
}
mandoline() { # label resolution earlier-cuts jobs [episodes]
    local cfg out rate
    cfg="$(config "$2" "$3" "${5:-false}")"
    out="$tmp/out"
    rm -rf "$out"
    rate="$("$BIN" generate "$cfg" --out "$out" --samples "$SAMPLES" --jobs "$4" -q --preview 0 2>/dev/null |
        sed -n 's/.*; \([0-9.]*\) samples\/s.*/\1/p')"
    echo "$1 $2 jobs=$4 $rate"
}
peer() { # resolution workers
    local rate
    rate="$("$PY" benches/peer_mujoco.py --samples "$SAMPLES" --workers "$2" --height "${1%x*}" --width "${1#*x}" |
        sed -n 's/.*"samples_per_second": \([0-9.]*\).*/\1/p')"
    echo "mujoco-recipe $1 jobs=$2 $rate"
}

for round in $(seq "$ROUNDS"); do
    echo "# round $round"
    for jobs in 2 1; do
        peer 128x256 "$jobs"
        mandoline default 128x256 "0, 2" "$jobs" true
        mandoline independent 128x256 "0, 2" "$jobs" false
        mandoline single-cuts 128x256 "0, 0" "$jobs"
    done
    peer 64x128 2
    mandoline default 64x128 "0, 2" 2 true
    mandoline independent 64x128 "0, 2" 2 false
    mandoline single-cuts 64x128 "0, 0" 2
done | tee "$tmp/runs.txt"

echo
echo "| run | resolution | jobs | samples/s, each round | median | ratio to the recipe's median |"
echo "| --- | --- | --- | --- | --- | --- |"
python3 - "$tmp/runs.txt" <<'PY'
import sys, statistics, collections
runs = collections.defaultdict(list)
for line in open(sys.argv[1]):
    if line.startswith("#") or not line.strip():
        continue
    label, res, jobs, rate = line.split()
    runs[(label, res, jobs)].append(float(rate))
for (label, res, jobs), rates in runs.items():
    peer = statistics.median(runs[("mujoco-recipe", res, jobs)]) if ("mujoco-recipe", res, jobs) in runs else None
    med = statistics.median(rates)
    ratio = f"{med / peer:.2f}x" if peer else "-"
    each = ", ".join(f"{r:.1f}" for r in rates)
    print(f"| {label} | {res} | {jobs.split('=')[1]} | {each} | {med:.1f} | {ratio} |")
PY
