"""The package's version: what ``fgmc --version`` prints and an experiment folder records."""

__version__ = "0.4.0"
