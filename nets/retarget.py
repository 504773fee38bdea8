"""The headless command (SPEC 7), numpy only: ``python -m nets.retarget --source S --target T --out OUT.npz``.

The implementation is ``nets.runtime`` (:class:`nets.runtime.Retargeter`, the
command in ``nets.runtime.cli``); this module is the name SPEC 7 gives it.
Run as a command, it caps the BLAS/OpenMP threads at min(4, cores) unless the
caller set them, before numpy is loaded, so a shared machine does not collapse.
"""
import os
import sys

if __name__ == "__main__":
    _n = str(min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1))
    for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_v, _n)

from .runtime.cli import main  # noqa: E402
from .runtime.retargeter import WEIGHTS_DIR, Retargeter  # noqa: E402,F401

if __name__ == "__main__":
    sys.exit(main())
