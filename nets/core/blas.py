"""One BLAS thread while the runtime works: its matrices are small, and it spreads work over the cores itself.

numpy's OpenBLAS starts one thread per core. The runtime's products are a few hundred points by a few
dozen channels, where BLAS threads cost more than they give, and the runtime runs its own threads
(``nets.runtime.retargeter.WORKERS``); BLAS threads on top of those oversubscribe the cores (measured
once on this 2-core machine while this was written: the shipped settings' online step took 14.4 ms with
BLAS at 2 threads and 5.9 ms at 1; ``docs/benchmark.md`` now times the runtime with this module in place).
The headless command sets ``OPENBLAS_NUM_THREADS=1`` before numpy loads; inside Blender numpy
is loaded already, so :func:`one_blas_thread` sets OpenBLAS's thread count for the duration of a call and
restores it after, through OpenBLAS's own ``openblas_set_num_threads``. The count is the process's: while
a runtime call runs, other numpy work in the process (another add-on's) runs at one BLAS thread too.

That is what ``threadpoolctl`` does; it is written here by hand because a stock Blender's Python does not
have threadpoolctl and an extension cannot install it. Only OpenBLAS (what numpy's wheels and Blender's
numpy ship) is handled; with another BLAS, or none found, :func:`blas_threads` answers None and nothing
is changed.
"""
from __future__ import annotations

import ctypes
import os
import threading
from contextlib import contextmanager
from pathlib import Path

# (get, set) symbol pairs of the OpenBLAS builds numpy has shipped: 64-bit integer builds (numpy 1.2x wheels),
# the scipy-openblas builds of numpy 2.x, and plain builds
_SYMBOLS = (("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
            ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
            ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
            ("openblas_get_num_threads", "openblas_set_num_threads"))
_api = None              # (get, set) once found; False when looked for and not found
_lock = threading.RLock()
_depth = 0               # nested one_blas_thread calls (threads of one call share the setting)
_saved = None


def _candidates() -> list[Path]:
    """Files that may be the process's OpenBLAS: the libraries numpy's wheels carry, and on Linux the
    ones the process has mapped."""
    import numpy
    base = Path(numpy.__file__).resolve().parent
    out = [p for d in (base / ".libs", base.parent / "numpy.libs", base / ".dylibs")
           if d.is_dir() for p in sorted(d.iterdir()) if "openblas" in p.name.lower()]
    try:
        with open("/proc/self/maps") as maps:    # address perms offset dev inode path (the path may have spaces)
            rows = [line.rstrip("\n").split(maxsplit=5) for line in maps]
        out += [Path(r[5]) for r in rows if len(r) == 6 and "openblas" in r[5].lower()]
    except OSError:
        pass
    return list(dict.fromkeys(p for p in out if p.is_absolute()))


def _loaded(path: Path):
    """The library at ``path`` if the process has it loaded already, else None (never loads a second copy)."""
    try:
        if os.name == "nt":
            kernel32 = ctypes.WinDLL("kernel32", use_last_error=True)
            kernel32.GetModuleHandleW.restype = ctypes.c_void_p
            kernel32.GetModuleHandleW.argtypes = [ctypes.c_wchar_p]
            handle = kernel32.GetModuleHandleW(str(path))
            return ctypes.CDLL(str(path), handle=handle) if handle else None
        return ctypes.CDLL(str(path), mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
    except (OSError, AttributeError):
        return None


def _find():
    global _api
    with _lock:
        if _api is None:
            found = False
            for path in _candidates():
                lib = _loaded(path)
                if lib is None:
                    continue
                for get, set_ in _SYMBOLS:
                    if hasattr(lib, get) and hasattr(lib, set_):
                        g, s = getattr(lib, get), getattr(lib, set_)
                        g.restype, g.argtypes = ctypes.c_int, []
                        s.restype, s.argtypes = None, [ctypes.c_int]
                        found = (g, s)
                        break
                if found:
                    break
            _api = found
    return _api or None


def blas_threads() -> int | None:
    """OpenBLAS's thread count now, or None when it cannot be read (another BLAS, or none found)."""
    api = _find()
    return int(api[0]()) if api else None


@contextmanager
def one_blas_thread():
    """OpenBLAS at one thread inside the block (nested blocks share it), its count before restored after."""
    global _depth, _saved
    api = _find()
    if not api:
        yield
        return
    with _lock:
        if _depth == 0:
            _saved = int(api[0]())
            if _saved != 1:
                api[1](1)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0 and _saved not in (None, 1):
                api[1](_saved)


def single_threaded() -> bool:
    """Whether BLAS runs one thread (read, or set so by the environment before numpy loaded): only then do
    the runtime's own threads not oversubscribe the cores."""
    n = blas_threads()
    if n is not None:
        return n == 1
    return any(os.environ.get(v) == "1" for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"))
