"""Blender operators of Scan Retarget (``scan_retarget.*``): thin wrappers that read
properties, call ``nets`` and the ``addon`` writers, and report; and the viewport's drop handlers."""
from . import retarget
from .export import SCAN_RETARGET_OT_export
from .file_handlers import classes as _file_handlers
from .import_scans import SCAN_RETARGET_OT_import_scans
from .import_target import SCAN_RETARGET_OT_import_target
from .retarget import SCAN_RETARGET_OT_retarget

classes = (SCAN_RETARGET_OT_import_scans, SCAN_RETARGET_OT_import_target, SCAN_RETARGET_OT_retarget,
           SCAN_RETARGET_OT_export) + _file_handlers


def unregister():
    retarget.unregister()
