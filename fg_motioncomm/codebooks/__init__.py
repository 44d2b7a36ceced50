"""Codebooks as the receiver meets them: can the model decode one (``check``), how distinguishable its
classes are and a design for messages (``design``). The file format itself is ``formats.codebook``."""
