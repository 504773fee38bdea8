"""The data engine: CMU BVH conversion, Anny bodies, posing and scan synthesis, the training pool, datasets."""
