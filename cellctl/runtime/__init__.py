"""The real-time runtime: the control loop's cycle, its supervision and flight
recorder, the shared-memory channels, and the control and vision processes."""
