"""Inference in numpy alone (the extension's runtime): the three networks, the online state machine, the command."""
from .retargeter import WEIGHTS_DIR, Retargeter  # noqa: F401
