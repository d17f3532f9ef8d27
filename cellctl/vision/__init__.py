"""Vision: from camera frames to wire-tip estimates for the 1 kHz loop."""
