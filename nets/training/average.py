"""Average the weights of networks fine-tuned from the same starting weights (a "model soup").

    python -m nets.training.average --out nets/weights/compact/skr.safetensors A.safetensors B.safetensors ...

Fine-tunes that start from the same weights stay in one basin of the loss, so their mean is a network of its
own, often better than each (Wortsman et al., "Model soups", ICML 2022). Every file must hold the same
tensors under the same config (checked); the output keeps the config and preset of the metadata (not the
runs' steps and validation figures) and lists its sources.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path


def average(paths: list[Path], out: Path) -> None:
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file
    if len(paths) < 2:
        raise ValueError("give at least two weight files to average")
    metas, states = [], []
    for p in paths:
        with safe_open(str(p), framework="pt") as f:
            metas.append(f.metadata() or {})
        states.append(load_file(str(p)))
    for p, m, s in zip(paths[1:], metas[1:], states[1:]):
        if m.get("config") != metas[0].get("config") or s.keys() != states[0].keys() or \
                any(s[k].shape != states[0][k].shape for k in s):
            raise ValueError(f"{p} is not the same network as {paths[0]} (config or tensors differ)")
    mean = {}
    for k, t in states[0].items():
        if t.is_floating_point():
            mean[k] = (sum(s[k].double() for s in states) / len(states)).to(t.dtype).contiguous()
        elif all((s[k] == t).all() for s in states[1:]):      # counters and the like: equal, or no mean exists
            mean[k] = t.contiguous()
        else:
            raise ValueError(f"{k} is an integer tensor that differs between the files: it has no mean")
    # the network's own metadata only: the first run's step and validation figures are not the average's
    meta = {k: v for k, v in metas[0].items() if k in ("config", "preset")}
    meta["averaged_from"] = json.dumps([str(p) for p in paths])
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file(mean, str(out), metadata=meta)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nets.training.average", description=__doc__.splitlines()[0])
    ap.add_argument("weights", type=Path, nargs="+")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    average(a.weights, a.out)
    print(f"wrote {a.out}: the mean of {len(a.weights)} files")


if __name__ == "__main__":
    main()
