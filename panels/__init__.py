"""The 3D viewport sidebar tab "Retarget", the status-bar progress, the menu entries (drawing only)."""
from . import menus, sidebar
from .sidebar import VIEW3D_PT_scan_retarget

classes = (VIEW3D_PT_scan_retarget,)


def register():
    menus.register()
    sidebar.register()


def unregister():
    sidebar.unregister()
    menus.unregister()
