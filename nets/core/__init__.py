"""numpy core that every part may use: the skeleton (SPEC 3), quaternions, FK/LBS, analytic rotations,
SKR's canonical frame, network configs, the root filter, and reading user files (SPEC 7)."""
