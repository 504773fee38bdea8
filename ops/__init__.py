"""Blender operators of Scan Retarget (``scan_retarget.*``): thin wrappers that read
properties, call ``nets`` and the ``addon`` writers, and report."""
from .export import SCAN_RETARGET_OT_export
from .import_scans import SCAN_RETARGET_OT_import_scans
from .import_target import SCAN_RETARGET_OT_import_target
from .retarget import SCAN_RETARGET_OT_retarget

classes = (SCAN_RETARGET_OT_import_scans, SCAN_RETARGET_OT_import_target, SCAN_RETARGET_OT_retarget,
           SCAN_RETARGET_OT_export)
