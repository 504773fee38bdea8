"""Reading ``.safetensors`` weight files in numpy alone (no torch, no package, no pickle).

The format: an 8-byte little-endian header length, a JSON header (dtype,
shape, byte offsets per tensor, and ``__metadata__``), then the raw arrays.
Hand-written because the ``safetensors`` package is not in a stock Blender.
"""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

_DTYPES = {"F32": np.float32, "F64": np.float64, "F16": np.float16, "I64": np.int64, "I32": np.int32}


def read_safetensors(path) -> tuple[dict[str, np.ndarray], dict]:
    """Tensors and metadata of a ``.safetensors`` file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"weights {path} not found")
    raw = path.read_bytes()
    if len(raw) < 8:
        raise ValueError(f"{path} is not a safetensors file")
    n = struct.unpack("<Q", raw[:8])[0]
    if n > len(raw) - 8:
        raise ValueError(f"{path} is not a safetensors file")
    header = json.loads(raw[8:8 + n])
    meta = header.pop("__metadata__", {}) or {}
    body = memoryview(raw)[8 + n:]
    out = {}
    for k, info in header.items():
        a, b = info["data_offsets"]
        out[k] = np.frombuffer(body[a:b], dtype=_DTYPES[info["dtype"]]).reshape(info["shape"]).copy()
    return out, meta


class Params:
    """Strict access to a state dict: reports keys the network never read."""

    def __init__(self, tensors: dict[str, np.ndarray]):
        self.t, self.used = tensors, set()

    def __getitem__(self, k):
        self.used.add(k)
        return self.t[k]

    def check_all_used(self, name):
        unused = set(self.t) - self.used
        if unused:
            raise ValueError(f"{name}: weights not used by the numpy runtime: {sorted(unused)[:5]}")


def load(folder: Path, name: str) -> tuple[Params, dict]:
    """The parameters and the stored config of ``folder/name.safetensors``."""
    tensors, meta = read_safetensors(Path(folder) / f"{name}.safetensors")
    return Params(tensors), json.loads(meta["config"])
