"""The 3D viewport sidebar tab "Retarget" (drawing only)."""

classes: tuple = ()
