# USB 2.0 cable, four wires. Order = priority of eq. 8 (Red → White → Green → Black).
# Groove map x_d1..x_d4: the paper's experiment section, image pixels.
name: usb4
description: USB 2.0 (VBUS red, D- white, D+ green, GND black)
wires:
  - {color: red,   groove_px: [531.0, 535.0], display_rgb: [200, 30, 35]}
  - {color: white, groove_px: [538.0, 610.0], display_rgb: [232, 232, 228]}
  - {color: green, groove_px: [530.0, 665.0], display_rgb: [35, 150, 60]}
  - {color: black, groove_px: [531.0, 719.0], display_rgb: [28, 28, 30]}
