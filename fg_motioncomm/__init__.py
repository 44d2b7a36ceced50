"""fg-motioncomm: active motion-based communication with a monocular camera.

A sender robot encodes a message in the trajectory it flies; a receiver with one camera and
an unknown relative pose decodes which codebook trajectory it is watching (multi-hypothesis
EKF or per-hypothesis iSAM2 graphs) and moves so as to disambiguate (MCTS-DPW).
"""

from fg_motioncomm.version import __version__

__all__ = ["Receiver", "__version__", "replay"]


def __dir__() -> list[str]:
    """The lazy names too, so that ``fg_motioncomm.Receiver`` completes in an interactive shell."""
    return sorted({*globals(), *__all__})


def __getattr__(name: str):
    """Lazy top-level API: ``fg_motioncomm.replay(log)``, ``fg_motioncomm.Receiver(codebook, camera, rng=0)``."""
    if name == "replay":
        from fg_motioncomm.running.replay import replay

        return replay
    if name == "Receiver":
        from fg_motioncomm.running.receiver import Receiver

        return Receiver
    raise AttributeError(f"module 'fg_motioncomm' has no attribute {name!r}")
