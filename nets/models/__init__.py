"""torch models (training and parity reference): SKR, SMRM (+ discriminator), SKIN, rotations, FK/LBS."""
