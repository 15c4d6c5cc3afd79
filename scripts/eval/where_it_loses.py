#!/usr/bin/env python3
"""Where a model still loses: its cut discrimination @1cm by ingredient and
by |yaw| band, beside the ceilings, from one `eval-predict --json` report.

    python3 scripts/eval/where_it_loses.py assets/models/default/eval_test_400.json

Columns: the model against expected outcomes and against the one stored
settle, then every baseline of the report on the same samples (one
settle, and against expected outcomes where judged). Markdown on stdout.
"""
import json
import sys


def pct(t):
    if not t or not t.get("judged"):
        return "–"
    return f"{100.0 * t['correct'] / t['judged']:.1f} % ({t['correct']}/{t['judged']})"


def main(path):
    r = json.load(open(path))
    bases = [b for b in r.get("baselines", []) if b["name"] != "copy-initial"]
    head = ["model, expected", "model, one settle"]
    for b in bases:
        head += [f"{b['name']}, expected", f"{b['name']}, one settle"]

    def rows(title, model_exp, model_one, key):
        print(f"| {title} | " + " | ".join(head) + " |")
        print("|" + "---|" * (len(head) + 1))
        for name in key(model_one):
            cells = [pct(model_exp.get(name)), pct(model_one.get(name))]
            for b in bases:
                cells += [pct(key_get(b["expected"], title, name)), pct(key_get(b["whole_image"], title, name))]
            print(f"| {name} | " + " | ".join(cells) + " |")
        print()

    def key_get(d, title, name):
        if not d:
            return None
        if title == "ingredient":
            return d.get("by_ingredient", {}).get(name)
        return dict(yaw_rows(d.get("by_yaw", []))).get(name)

    def yaw_rows(by_yaw):
        out, lo = [], 0.0
        for edge, t in by_yaw:
            out.append((f"{lo:.2f}-{edge:.2f}", t))
            lo = edge
        return out

    exp = r.get("expected") or {}
    rows("ingredient", exp.get("by_ingredient", {}), r["by_ingredient"], lambda d: sorted(d))
    rows("abs(yaw), rad", dict(yaw_rows(exp.get("by_yaw", []))), dict(yaw_rows(r["by_yaw"])),
         lambda d: list(d))


if __name__ == "__main__":
    main(sys.argv[1])
