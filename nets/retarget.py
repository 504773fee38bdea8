"""The headless command (SPEC 7), numpy only: ``python -m nets.retarget --source S --target T --out OUT.npz``.

The implementation is ``nets.runtime`` (:class:`nets.runtime.Retargeter`, the
command in ``nets.runtime.cli``); this module is the name SPEC 7 gives it.
Run as a command, it sets the BLAS/OpenMP threads to 1 unless the caller set them,
before numpy is loaded: the runtime's matrices are small (a frame is a few
hundred points), BLAS threads cost more than they give there (``docs/benchmark.md``
measures 1 against 2), and the runtime spreads batches of frames over the cores
itself (``nets.runtime.retargeter.WORKERS``).
"""
import os
import sys

if __name__ == "__main__":
    for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_v, "1")

from .runtime.cli import main  # noqa: E402
from .runtime.retargeter import WEIGHTS_DIR, Retargeter  # noqa: E402,F401

if __name__ == "__main__":
    sys.exit(main())
