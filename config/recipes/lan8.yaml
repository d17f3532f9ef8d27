# Eight-wire LAN cable in T568B order: the structure of eq. 8 extended to N = 8.
name: lan8
description: Cat 5e/6 cable, T568B pin order
wires:
  - {color: white-orange, groove_px: [531.0, 420.0], display_rgb: [240, 205, 170]}
  - {color: orange,       groove_px: [531.0, 470.0], display_rgb: [235, 120, 20]}
  - {color: white-green,  groove_px: [531.0, 520.0], display_rgb: [190, 230, 190]}
  - {color: blue,         groove_px: [531.0, 570.0], display_rgb: [30, 60, 190]}
  - {color: white-blue,   groove_px: [531.0, 620.0], display_rgb: [190, 200, 240]}
  - {color: green,        groove_px: [531.0, 670.0], display_rgb: [35, 150, 60]}
  - {color: white-brown,  groove_px: [531.0, 720.0], display_rgb: [215, 190, 165]}
  - {color: brown,        groove_px: [531.0, 770.0], display_rgb: [110, 60, 25]}
