"""One base for the operators: a user-facing error becomes a report and CANCELLED; shared checks."""
from __future__ import annotations

import traceback

import bpy


class RetargetError(RuntimeError):
    """A problem the user can act on; the message says what to do."""


def known_error(e: BaseException) -> bool:
    from ..nets.core.inputs import InputError
    return isinstance(e, (RetargetError, InputError, FileNotFoundError, PermissionError, IsADirectoryError))


class ReportingOperator:
    """Mixin: ``run(context)`` does the work; exceptions are reported, the operator is CANCELLED.

    ``run`` must leave the scene as it was when it raises (see ``addon.state``).
    """

    def execute(self, context):
        try:
            return self.run(context) or {"FINISHED"}
        except Exception as e:  # noqa: BLE001 - every failure is reported, never a traceback dialog
            return self.fail(e)

    def fail(self, e: BaseException):
        known = known_error(e)
        msg = str(e) if known else f"{type(e).__name__}: {e}"
        if not known:
            traceback.print_exc()
        self.report({"ERROR"}, msg.splitlines()[0] if msg else type(e).__name__)
        return {"CANCELLED"}


def settings(context):
    return context.scene.scan_retarget


def object_mode_message(context) -> str:
    """Why an operator that changes objects cannot run in this mode ('' when in Object Mode)."""
    if context.mode == "OBJECT":
        return ""
    obj = context.active_object
    what = f"{obj.name} is in {obj.mode.replace('_', ' ').title()} Mode" if obj else f"{context.mode} mode"
    return f"{what}: Scan Retarget works in Object Mode (press Tab)"


class ObjectModePoll:
    """``poll()`` for operators that work in Object Mode only: greyed out elsewhere, saying why."""

    @classmethod
    def poll(cls, context):
        msg = object_mode_message(context)
        if msg:
            cls.poll_message_set(msg)
        return not msg


def editable_message(obj, what: str) -> str:
    """Why ``obj`` cannot be changed by Retarget ('' if it can): linked, overridden or shared data."""
    if obj.library is not None or (obj.data is not None and obj.data.library is not None):
        return f"the {what} {obj.name} is linked from a library: make it local first (Object > Relations)"
    if obj.override_library is not None:
        return f"the {what} {obj.name} is a library override: make it editable (Object > Library Override)"
    if obj.data is not None:
        users = [o.name for o in bpy.data.objects if o.data == obj.data]
        if len(users) > 1:
            return (f"the {what} {obj.name} shares its mesh with {', '.join(u for u in users if u != obj.name)}: "
                    "make it single user first (Object > Relations > Make Single User)")
    return ""


def in_scene(context, obj) -> bool:
    return obj is not None and context.scene.objects.get(obj.name) == obj
