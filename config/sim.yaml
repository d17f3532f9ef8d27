# cellctl embedded default: the in-process simulated cell (docs/design.md 3.1).
# SI units inside the robot model, pixels in image space. `cellctl config check` validates it.
schema_version: 1
cell:
  line: line1
  name: cell1

# A small 3-axis SCARA (shoulder, elbow about the vertical; prismatic Z) whose base sits
# 0.35 m from the middle of the work area. Inertias are about each link's centre of mass
# and include the reflected rotor inertia of the geared motors.
robot:
  kind: scara3
  base_xy_m: [0.0, 0.0]
  link1: {length_m: 0.25, mass_kg: 3.0, com_m: 0.125, inertia_kgm2: 0.020}
  link2: {length_m: 0.20, mass_kg: 1.8, com_m: 0.090, inertia_kgm2: 0.008}
  z_mass_kg: 0.6
  z_inertia_kgm2: 0.0005
  z_range_m: [0.0, 0.05]
  gravity_m_s2: 9.81
  tau_max: [12.0, 6.0, 30.0]   # N·m, N·m, N
  elbow: right

# Basler acA1300-60gc (1280×1024, 5.3 µm pixels) with a 35 mm lens, 0.33 m above the
# work plane looking down: about 20 px/mm, a 64 mm × 51 mm field of view.
camera:
  width_px: 1280
  height_px: 1024
  fps: 60
  latency_s: 0.015
  pixel_format: BayerBG8
  intrinsics: {fx_px: 6600.0, fy_px: 6600.0, cx_px: 640.0, cy_px: 512.0}
  pose:
    position_m: [0.35, 0.0, 0.33]
    rpy_rad: [3.1316, 0.012, 0.018]   # looking down, within a degree of plumb

controller:
  preset: tuned          # "paper" gives the paper's α, K_s, K_p (see README)
  delta_I_px: 15.0       # δ_I, eq. 3
  delta_II_px: 30.0      # δ_II, eq. 6
  kappa_I: 0.7           # κ_I, eq. 4
  kappa_II: 0.7          # κ_II, eq. 7
  home_px: [820.0, 620.0]  # x_r, eq. 8
  z_work_m: 0.0005        # the wires' centre line: 1 mm wires on the table
  grip:
    close_time_s: 0.04
    open_time_s: 0.04

recipe: usb4
recipes_dir: recipes

loop:
  rate_hz: 1000
  max_missed_in_row: 20

api:
  host: 127.0.0.1          # beyond loopback only with tokens (docs/service.md)
  port: 8080

# The cell supervisor's cycle. The embedded soldering machine answers "soldered" this long
# after a cable is ready; a real cell leaves it out and the machine answers over REST.
production:
  cycle_timeout_s: 60
  ideal_cycle_s: 3.6
  simulated_solder_s: 0.1

zenoh:
  mode: peer
  listen: ["tcp/127.0.0.1:7447"]
  multicast_scouting: false

sim:
  param_error: 0.03
  seed: 0
