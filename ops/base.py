"""One base for the operators: a user-facing error becomes a report and CANCELLED."""
from __future__ import annotations

import traceback

import bpy


class RetargetError(RuntimeError):
    """A problem the user can act on; the message says what to do."""


class ReportingOperator:
    """Mixin: ``run(context)`` does the work; exceptions are reported, the operator is CANCELLED."""

    def execute(self, context):
        try:
            return self.run(context) or {"FINISHED"}
        except Exception as e:  # noqa: BLE001 - every failure is reported, never a traceback dialog
            from ..nets.scanfiles import InputError
            known = isinstance(e, (RetargetError, InputError, FileNotFoundError))
            msg = str(e) if known else f"{type(e).__name__}: {e}"
            if not known:
                traceback.print_exc()
            self.report({"ERROR"}, msg)
            return {"CANCELLED"}


def settings(context):
    return context.scene.scan_retarget
