"""Means over cases of the whole pipeline's row and two baselines, from evaluate.py's results.json files:

    python -m dev.eval_means cache/eval/compact_val_weights/results.json ...
"""
import json, sys
for path in sys.argv[1:]:
    r = json.load(open(path))
    print(f"## {path} ({len(r)} cases)")
    for row in ("ours (SKR + SMRM + SKIN)", "analytic rotations from our SKR joints + our SKIN",
                "still T-pose (root by SPEC 5 on the true source pelvis)"):
        m = {k: sum(c["rows"][row][k] for c in r.values()) / len(r) for k in ("MPJPE", "PA-MPJPE", "Acc", "MPVD", "PA-MPVD", "MDEL")}
        print(f"{row}: " + ", ".join(f"{k} {v:.6f}" for k, v in m.items()) + f"; MPJPE + 5 Acc {m['MPJPE'] + 5 * m['Acc']:.6f}")
