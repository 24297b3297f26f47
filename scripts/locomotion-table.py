#!/usr/bin/env python3
"""Prints docs/solve.md's locomotion tables from the JSONs scripts/locomotion.sh writes."""
import json, os, sys

d = sys.argv[1] if len(sys.argv) > 1 else "docs/solve/locomotion"
rows = [
    ("raw (placed by the ground-truth head)", "raw"),
    ("solved, before (no locomotion state)", "before"),
    ("solved, no lean (`max_lean=0`)", "nolean"),
    ("solved, the defaults of 2026-12-21", "solved-1221"),
    ("**solved** (`SolveSettings::default()`)", "solved"),
    ("solved before, plugin default (`game()`, no locomotion state)", "before-game"),
    ("solved, plugin default of 2026-12-21", "game-1221"),
    ("**solved, plugin default** (`game()`: + grounding)", "game"),
    ("solved, the model's walking steps (`model_walk()`)", "modelwalk"),
    ("solved, plugin settings + the model's walking steps (`game()` + `model_walk()`)", "modelwalk-game"),
    ("solved, phase-timed walking steps", "phase"),
    ("solved, walking on the gait phase (`phase_gait`)", "gait"),
]
cols = [("MPJPE", "mpjpe"), ("Lower PE", "lower_pe"), ("Jitter", "jitter"),
        ("skate standing", "foot_skate_standing"), ("GT standing", "gt_foot_skate_standing"),
        ("skate walking", "foot_skate_walking"), ("skate running", "foot_skate_running"),
        ("phantom steps /min", "phantom_steps"), ("step phase error ms", "step_phase_error"),
        ("floating %", "floating")]
for ds in ["cmu", "bandai2"]:
    print(f"\n{ds}:\n")
    print("| solve | trackers | " + " | ".join(c[0] for c in cols) + " |")
    print("|---|---|" + "---|" * len(cols))
    for label, key in rows:
        for noise, x in [("clean", ""), ("headset noise", "-noise")]:
            p = os.path.join(d, f"{ds}-{key}{x}.json")
            if not os.path.exists(p):
                continue
            m = json.load(open(p))["mean"]
            print(f"| {label} | {noise} | " + " | ".join((f"{m[c[1]]:.2f}" if c[1] in m else "–") for c in cols) + " |")
