"""Scan Retarget core: plain Python (torch + numpy), no Blender.

Everything Blender-independent lives here: the skeleton of SPEC section 3,
rotations and kinematics (section 5), the CMU BVH conversion, Anny bodies,
scan synthesis (section 6), datasets and the metrics of section 8.
Nothing in this package imports ``bpy`` or reaches outside itself.
"""
