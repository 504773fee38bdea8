"""The headless command (SPEC 7), numpy only: ``python -m nets.retarget --source S --target T --out OUT.npz``.

The implementation is ``nets.runtime`` (:class:`nets.runtime.Retargeter`, the
command in ``nets.runtime.cli``); this module is the name SPEC 7 gives it.
Run as a command, it sets the BLAS/OpenMP threads to 1 unless the caller set them,
before numpy is loaded: the runtime's matrices are small (a frame is a few
hundred points), BLAS threads cost more than they give there (``docs/benchmark.md``
measures 1 against 2), and the runtime spreads batches of frames over the cores
itself (``nets.runtime.retargeter.WORKERS``).

Run as a command, a Ctrl-C from the moment this module starts ends the run with exit code 130 and one line,
never a traceback. During the imports (numpy and the runtime, about 0.3 s) it is held and acted on once they
are done: raised inside them it printed a traceback of whichever module was loading, and inside numpy's C
extension it even came out as numpy's "Importing the numpy C-extensions failed" (a probe of bad input).
"""
import _signal        # built in and loaded with the interpreter: holding Ctrl-C costs no import of its own
import os
import sys

_CAUGHT: list = []


def _stopped() -> int:
    """After a Ctrl-C outside the command's own handling: one line, exit code 130. A second Ctrl-C from here on
    ends the process as the signal's default does (the shell says 130 too), not with a traceback of this."""
    try:
        _signal.signal(_signal.SIGINT, _signal.SIG_DFL)
        print("error: interrupted; nothing was written", file=sys.stderr, flush=True)
    except (KeyboardInterrupt, OSError, ValueError):
        pass
    return 130


if __name__ == "__main__":
    # Ctrl-C held from here to the end of the imports (a handler that only records it: nothing can raise inside
    # them), then acted on
    _held = _signal.signal(_signal.SIGINT, lambda signum, frame: _CAUGHT.append(signum))
    for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_v, "1")

from .runtime.cli import main  # noqa: E402
from .runtime.retargeter import WEIGHTS_DIR, Retargeter  # noqa: E402,F401

if __name__ == "__main__":
    try:
        _signal.signal(_signal.SIGINT, _held)
        _rc = _stopped() if _CAUGHT else main()
    except KeyboardInterrupt:            # outside main's own handling (parsing the arguments, its last lines)
        _rc = _stopped()
    finally:     # the run is over: a Ctrl-C while the interpreter shuts down (joining threads) ends it as the
        _signal.signal(_signal.SIGINT, _signal.SIG_DFL)     # signal's default does, not with "Exception ignored"
    sys.exit(_rc)
