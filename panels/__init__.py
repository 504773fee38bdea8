"""The 3D viewport sidebar tab "Retarget" (drawing only)."""
from .sidebar import VIEW3D_PT_scan_retarget

classes = (VIEW3D_PT_scan_retarget,)
