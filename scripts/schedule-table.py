#!/usr/bin/env python3
"""docs/data-scaling.md "The longer schedules": one model's rows at 1×, 2× and 4× from the
evaluation JSON `scripts/data-scaling.sh` writes (means only, as committed).

    python3 scripts/schedule-table.py base      # the regression baseline
    python3 scripts/schedule-table.py sage      # SAGE cpu-64
    python3 scripts/schedule-table.py par sage  # a run beside the stratified SAGE rows

Rows: the CMU-only model (`<kind>-b0`), + 100 % Bandai-2 at 1× (`<kind>-b100`), at 2×
(`<kind>-b100-x2`) and at 4× (`<kind>-b100-x4`); a run whose files are missing is left out.
Columns as in the doc: CMU MPJPE, Lower PE, Hand PE, MPJRE, Jitter, solved; Bandai-2 MPJPE,
Lower PE, Hand PE, MPJRE, solved.
"""
import json, os, sys

D = "docs/data-scaling"
COLS = [("cmu", "", "mpjpe"), ("cmu", "", "lower_pe"), ("cmu", "", "hand_pe"), ("cmu", "", "mpjre"),
        ("cmu", "", "jitter"), ("cmu", "-solve", "mpjpe"), ("bandai2", "", "mpjpe"),
        ("bandai2", "", "lower_pe"), ("bandai2", "", "hand_pe"), ("bandai2", "", "mpjre"),
        ("bandai2", "-solve", "mpjpe")]
HEAD = ["CMU MPJPE", "CMU Lower PE", "CMU Hand PE", "CMU MPJRE", "CMU Jitter", "CMU solved",
        "Bandai-2 MPJPE", "Bandai-2 Lower PE", "Bandai-2 Hand PE", "Bandai-2 MPJRE", "Bandai-2 solved"]
NAMES = {"base": "regression baseline", "sage": "SAGE cpu-64", "par": "SAGE, parallel diffusion",
         "nodis": "SAGE, one latent space", "mixsage": "SAGE, mix 1 : 1", "mixbase": "baseline, mix 1 : 1"}


def mean(run, test, var):
    f = f"{D}/{run}-{test}{var}.json"
    return json.load(open(f))["mean"] if os.path.exists(f) else None


def rows(kind):
    out = []
    for run, label in [(f"{kind}-b0", "CMU only (1×)"), (f"{kind}-b100", "CMU + 100 % Bandai-2, 1×"),
                       (f"{kind}-b100-x2", "CMU + 100 % Bandai-2, 2×"),
                       (f"{kind}-b100-x4", "CMU + 100 % Bandai-2, 4×")]:
        cells = []
        for test, var, key in COLS:
            m = mean(run, test, var)
            cells.append("—" if m is None else f"{m[key]:.2f}")
        if any(c != "—" for c in cells):
            out.append(f"| {NAMES.get(kind, kind)}: {label} | " + " | ".join(cells) + " |")
    return out


kinds = sys.argv[1:] or ["base"]
print("| model | " + " | ".join(HEAD) + " |")
print("|---|" + "---|" * len(HEAD))
for k in kinds:
    print("\n".join(rows(k)))
