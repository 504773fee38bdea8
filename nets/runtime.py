"""Choose the inference runtime: torch when it can be imported, else numpy (``nets.runtime_np``)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

RUNTIMES = ("auto", "torch", "numpy")


def torch_available() -> bool:
    """Whether ``import torch`` works here (a missing, broken or blocked install counts as missing)."""
    try:
        if importlib.util.find_spec("torch") is None:
            return False
        import torch  # noqa: F401
    except Exception:
        return False
    return True


def resolve(runtime: str = "auto") -> str:
    if runtime not in RUNTIMES:
        raise ValueError(f"runtime must be one of {RUNTIMES}, got {runtime!r}")
    if runtime == "auto":
        return "torch" if torch_available() else "numpy"
    return runtime


def create_retargeter(target_points, faces=None, weights_dir: Path | None = None, preset: str = "compact",
                      runtime: str = "auto", n_points: int | None = None):
    """A ``Retargeter`` (torch) or ``NumpyRetargeter``: ``step()``, ``run()``, ``reset()``, ``static_outputs()``."""
    if resolve(runtime) == "torch":
        from .retarget import Retargeter
        return Retargeter(target_points, faces, weights_dir, preset, n_points)
    from .runtime_np import NumpyRetargeter
    return NumpyRetargeter(target_points, faces, weights_dir, preset, n_points)
