"""Scan Retarget, Blender-independent (no ``bpy``, nothing reached outside this package).

- ``core``: numpy only, used by everything: skeleton, quaternions, FK/LBS, analytic rotations, configs, files.
- ``runtime``: numpy inference (what the extension ships): networks, online ``Retargeter``, the command.
- ``models``: the torch networks.  ``engine``: the data engine (BVH, bodies, scans, pool, datasets).
- ``training``: training and ablations.  ``evaluation``: metrics, evaluation, benchmarks, demo pictures.

Imports flow one way: core <- runtime; core <- models <- engine <- training; runtime <- training (SMRM's
windows read by the runtime itself, ``nets.training.skr_windows --runtime``); everything <- evaluation.
"""
