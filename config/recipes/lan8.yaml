# Eight-wire LAN cable in T568B order: the structure of eq. 8 extended to N = 8.
# Grooves at a 2 mm (40 px) pitch.
name: lan8
description: Cat 5e/6 cable, T568B pin order
wires:
  - {color: white-orange, groove_px: [531.0, 480.0], display_rgb: [240, 205, 170]}
  - {color: orange,       groove_px: [531.0, 520.0], display_rgb: [235, 120, 20]}
  - {color: white-green,  groove_px: [531.0, 560.0], display_rgb: [190, 230, 190]}
  - {color: blue,         groove_px: [531.0, 600.0], display_rgb: [30, 60, 190]}
  - {color: white-blue,   groove_px: [531.0, 640.0], display_rgb: [190, 200, 240]}
  - {color: green,        groove_px: [531.0, 680.0], display_rgb: [35, 150, 60]}
  - {color: white-brown,  groove_px: [531.0, 720.0], display_rgb: [215, 190, 165]}
  - {color: brown,        groove_px: [531.0, 760.0], display_rgb: [110, 60, 25]}
