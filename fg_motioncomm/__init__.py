"""fg-motioncomm: active motion-based communication with a monocular camera.

A sender robot encodes a message in the trajectory it flies; a receiver with one camera and
an unknown relative pose decodes which codebook trajectory it is watching (multi-hypothesis
EKF or per-hypothesis iSAM2 graphs) and moves so as to disambiguate (MCTS-DPW).
"""

__version__ = "0.1.0"
