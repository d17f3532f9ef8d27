"""cellctl: real-time controller of a USB-cable wire-alignment robot cell."""

__version__ = "0.1.0"
