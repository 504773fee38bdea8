"""Stage-wise training of the three networks, and the ablations."""
