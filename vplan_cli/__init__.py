"""vplan: uncalibrated image-space path planning for a fixed camera (Liang, Huang, Wang 2013)."""

__version__ = "0.1.0"
