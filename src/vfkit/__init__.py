"""vfkit: virtual-fixture primitives and a simulated PUMA 560 station for shared control."""

__version__ = "0.1.0"
