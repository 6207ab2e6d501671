"""SplatLoc on-device runtime - never imports torch."""

__version__ = "0.1.0"
