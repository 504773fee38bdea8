"""The headless command (SPEC 7), numpy only: ``python -m nets.retarget --source S --target T --out OUT.npz``.

The implementation is ``nets.runtime`` (:class:`nets.runtime.Retargeter`, the
command in ``nets.runtime.cli``); this module is the name SPEC 7 gives it.
"""
import sys

from .runtime.cli import main
from .runtime.retargeter import WEIGHTS_DIR, Retargeter  # noqa: F401

if __name__ == "__main__":
    sys.exit(main())
