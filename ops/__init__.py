"""Blender operators of Scan Retarget (``scan_retarget.*``): thin wrappers that read
properties, call ``nets`` and the ``addon`` writers, and report."""

classes: tuple = ()
