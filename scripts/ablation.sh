#!/usr/bin/env bash
# The ablation table of docs/experiments/ablation.md (issue 9): each row trains for the same
# wall-clock budget on the same data with the same seed, then is judged on
# the same test samples with eval-predict. Resumable: run it again and it
# finishes the rows left unfinished (each row's budget counts the training
# seconds its losses.csv already holds).
#
#   scripts/ablation.sh [DATA] [OUT] [MINUTES] [LIMIT]
#   scripts/ablation.sh ../data/cuts_64x128_20k ../runs/ablation 30 400
#   MANDOLINE_BIN=../runs/bin/mandoline scripts/ablation.sh ...
#
# Rows: the paper network; the compositing default; the default without
# compositing, without skips, without the plane channels, without the
# change-weighted loss, and with the margin loss against the initial
# state. Each row's cosine schedule spans the steps it makes in MINUTES on
# 2 cores (step times measured in the
# real run and the 30-min paper row), so every row ends its schedule near
# its budget.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-../data/cuts_64x128_20k}
OUT=${2:-../runs/ablation}
MINUTES=${3:-30}
LIMIT=${4:-400}
mkdir -p "$OUT"
# MANDOLINE_BIN runs a frozen copy of the binary, so that builds made
# meanwhile cannot change the rows still to come.
if [ -z "${MANDOLINE_BIN:-}" ]; then
  cargo build --release --quiet
fi
BIN=${MANDOLINE_BIN:-${CARGO_TARGET_DIR:-target}/release/mandoline}
BASE=configs/train/train_compose_64x128.ron

# name | seconds a step on 2 cores | sed edits of the base config
ROWS=(
  "paper|1.6|s/network: Compose((/network: Paper((channels: [32, 32, 64, 128, 256, 512, 512], strides: [1, 2, 2, 2, 2, 2, 2], /; s/        channels: \[16, 32, 64, 96\],//; s/        manipulation_blocks: 1,//; s/learning_rate: 0.001/learning_rate: 0.0003/; s/loss_weights: (s: 1.0, change: 10.0, change_dilate_px: 2)/loss_weights: (s: 1.0, c: 1.0, r: 1.0)/"
  "compose|1.25|"
  "no_compositing|1.25|s/manipulation_blocks: 1,/manipulation_blocks: 1, compose: false,/"
  "no_skips|1.05|s/manipulation_blocks: 1,/manipulation_blocks: 1, skips: false,/"
  "no_plane_channels|1.15|s/manipulation_blocks: 1,/manipulation_blocks: 1, plane_channels: false,/"
  "no_change_weighting|1.25|s/change: 10.0/change: 0.0/"
  "with_margin_loss|1.3|s/change_dilate_px: 2)/change_dilate_px: 2, margin: 1.0)/"
)

for row in "${ROWS[@]}"; do
  IFS='|' read -r name step_s edits <<<"$row"
  steps=$(python3 -c "print(max(300, int($MINUTES * 60 / $step_s)))")
  cfg="$OUT/$name.ron"
  sed -e "$edits" -e "s|name: \"compose_64x128\"|name: \"$name\"|" -e "s|data: \"[^\"]*\"|data: \"$DATA\"|" \
      -e "s|out: \"[^\"]*\"|out: \"$OUT/$name\"|" -e "s/max_steps: [0-9]*/max_steps: $steps/" \
      -e "s/warmup_steps: 200/warmup_steps: 100/" "$BASE" >"$cfg"
  spent=$(python3 -c "
import csv, os
p = '$OUT/$name/losses.csv'
print(sum(float(r['seconds']) for r in csv.DictReader(open(p)) if r['split'] == 'train') / 60 if os.path.exists(p) else 0)")
  left=$(python3 -c "print(round($MINUTES - $spent, 2))")
  if python3 -c "import sys; sys.exit(0 if $left > 0.2 else 1)"; then
    echo "== $name: training $left of $MINUTES min (cosine over $steps steps)"
    "$BIN" train "$cfg" --minutes "$left" --quiet
  fi
  if [ ! -f "$OUT/$name.json" ]; then
    echo "== $name: eval-predict on $LIMIT test samples"
    "$BIN" eval-predict --model "$OUT/$name" --data "$DATA" --split test --limit "$LIMIT" --json "$OUT/$name.json" -q
  fi
done

python3 - "$OUT" "${ROWS[@]}" <<'PY'
import csv, json, sys
out, rows = sys.argv[1], [r.split("|")[0] for r in sys.argv[2:]]
print("| row | test loss_s | cut discrimination @1cm (all) | single | sequential | ±1 / ±2 / ±4 cm | blurred 2 px | steps | minutes |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
pct = lambda t: f"{100 * t['correct'] / max(t['judged'], 1):.1f} %"
for name in rows:
    r = json.load(open(f"{out}/{name}.json"))
    train = [x for x in csv.DictReader(open(f"{out}/{name}/losses.csv")) if x["split"] == "train"]
    shifts = " / ".join(pct(t) for _, t in r["by_shift"])
    print(f"| {name} | {r['losses']['loss_s']:.6f} | {pct(r['cut_discrimination_1cm'])} ({r['cut_discrimination_1cm']['judged']}) "
          f"| {pct(r['single_cuts'])} | {pct(r['sequential_cuts'])} | {shifts} | {pct(r['blurred']['all'])} "
          f"| {len(train)} | {sum(float(x['seconds']) for x in train) / 60:.1f} |")
PY
