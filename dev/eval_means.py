"""Means over cases of the whole pipeline's row and two baselines, from evaluate.py's results.json files, to six
decimals (evaluate.py's tables have four), with the validation score MPJPE + 5 Acc:

    python -m dev.eval_means cache/eval/compact_val_weights/results.json ...
"""
import json
import sys

import numpy as np

from nets.evaluation.evaluate import ROWS

SHOWN = ("MPJPE", "PA-MPJPE", "Acc", "MPVD", "PA-MPVD", "MDEL")

for path in sys.argv[1:]:
    r = json.load(open(path))
    print(f"## {path} ({len(r)} cases)")
    for row in (ROWS[2], ROWS[1], ROWS[0]):          # ours, the analytic rotations, the still T-pose
        # the means as evaluate.table takes them
        m = {k: float(np.nanmean([c["rows"][row][k] for c in r.values()])) for k in SHOWN}
        print(f"{row}: " + ", ".join(f"{k} {v:.6f}" for k, v in m.items()) + f"; MPJPE + 5 Acc {m['MPJPE'] + 5 * m['Acc']:.6f}")
