"""Blender side of Scan Retarget: scene building, properties, preferences, pictures.

Modules here take numpy arrays from ``nets`` and turn them into Blender data.
"""

# Blender classes (property groups, preferences) registered by the root __init__, in order.
classes: tuple = ()
