#!/usr/bin/env python3
"""The active-learning experiment's curves and table (docs/active.md).

  python3 scripts/active/curves.py RUNS_DIR OUT_DIR

RUNS_DIR holds one folder per run, named CRITERION_sSEED (random_s1, ...),
each with the rounds.csv that `mandoline active` writes. Writes
OUT_DIR/active_curves.png and prints the markdown tables: per criterion
and round, the mean over seeds; and the samples and minutes to reach 80 %
and 90 % (the first round at or above, per seed). Needs matplotlib.
"""
import csv
import os
import sys
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ORDER = ["random", "error", "on_policy", "disagreement", "progress"]


def load(runs):
    out = defaultdict(dict)
    for name in sorted(os.listdir(runs)):
        path = os.path.join(runs, name, "rounds.csv")
        if "_s" not in name or not os.path.exists(path):
            continue
        crit, seed = name.rsplit("_s", 1)
        with open(path) as f:
            rows = list(csv.DictReader(f))
        if rows:
            out[crit][int(seed)] = rows
    return out


def first_reach(rows, key, level):
    for r in rows:
        if float(r[key]) >= level:
            return int(r["samples"]), float(r["wall_seconds"]) / 60
    return None


def main():
    runs, out_dir = sys.argv[1], sys.argv[2]
    data = load(runs)
    crits = [c for c in ORDER if c in data] + [c for c in data if c not in ORDER]
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    panels = [
        ("test_expected_1cm", "samples", "cut discrimination @1cm (expected)"),
        ("test_expected_1cm", "wall_seconds", "cut discrimination @1cm (expected)"),
        ("test_plan_success", "samples", "cem executed-plan success"),
        ("test_plan_success", "wall_seconds", "cem executed-plan success"),
    ]
    colors = dict(zip(ORDER, ["black", "tab:red", "tab:blue", "tab:green", "tab:orange"]))
    for ax, (key, x, label) in zip(axes.flat, panels):
        for c in crits:
            for seed, rows in sorted(data[c].items()):
                xs = [float(r[x]) / (60 if x == "wall_seconds" else 1) for r in rows]
                ys = [100 * float(r[key]) for r in rows]
                ax.plot(xs, ys, marker="o", ms=3, color=colors.get(c), alpha=0.9 if seed == 1 else 0.5,
                        ls="-" if seed == 1 else "--", label=f"{c} s{seed}")
        ax.set_xlabel("simulated samples in the data set" if x == "samples" else "wall-clock minutes")
        ax.set_ylabel(label + " %")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=2)
    fig.suptitle(f"Active learning on the held-out set ({runs})", fontsize=10)
    fig.tight_layout()
    os.makedirs(out_dir, exist_ok=True)
    fig.savefig(os.path.join(out_dir, "active_curves.png"), dpi=110)

    print("| criterion | round | samples | steps | expected @1cm % (mean of seeds) | cem success % | test loss_s | wall min | seeds |")
    print("|---|---|---|---|---|---|---|---|---|")
    for c in crits:
        seeds = data[c]
        n = min(len(r) for r in seeds.values())
        for i in range(n):
            rows = [seeds[s][i] for s in sorted(seeds)]
            mean = lambda k: sum(float(r[k]) for r in rows) / len(rows)  # noqa: E731
            judged = rows[0]["test_judged"]
            each = ", ".join("%.1f" % (100 * float(r["test_expected_1cm"])) for r in rows)
            print(f"| {c} | {i} | {rows[0]['samples']} | {rows[0]['steps']} | "
                  f"{100 * mean('test_expected_1cm'):.1f} ({each}; {judged} judged) | "
                  f"{100 * mean('test_plan_success'):.1f} | {mean('test_loss_s'):.6f} | {mean('wall_seconds') / 60:.1f} | {len(rows)} |")
    print()
    print("| criterion | seed | samples to 80 % | minutes to 80 % | samples to 90 % | minutes to 90 % | best expected @1cm % (samples) |")
    print("|---|---|---|---|---|---|---|")
    for c in crits:
        for seed, rows in sorted(data[c].items()):
            cells = []
            for level in (0.8, 0.9):
                r = first_reach(rows, "test_expected_1cm", level)
                cells += [str(r[0]), f"{r[1]:.1f}"] if r else ["not reached", "-"]
            best = max(rows, key=lambda r: float(r["test_expected_1cm"]))
            print(f"| {c} | {seed} | {' | '.join(cells)} | {100 * float(best['test_expected_1cm']):.1f} ({best['samples']}) |")


if __name__ == "__main__":
    main()
