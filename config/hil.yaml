# Hardware-in-the-loop: the service with the device drivers of a real cell, against
# `python -m sim_backend serve` (the simulated cell as CANopen devices and a camera).
# `cellctl sim exp1 --hil` and `make hil` use it; see docs/hil.md.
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
  host: 127.0.0.1
  port: 8080

# No soldering machine on the HIL bench: the service answers for it after 0.1 s, so a
# cable `cellctl run` produces leaves the cell (unset, the cable waits for a machine's
# REST call and ends in cycle_timeout). On the real cell leave this out.
production:
  simulated_solder_s: 0.1

zenoh:
  mode: peer
  listen: ["tcp/127.0.0.1:7447"]
  multicast_scouting: false

sim:
  param_error: 0.03
  seed: 0

vision:
  wire_width_px: 20.0       # the simulated camera's 1 mm wires at 20 px/mm
  gripper_radius_px: 44.0
  sheath_px: [250.0, 630.0]

# The devices, as on a real cell but for the bus interface: the HIL server emulates
# exactly what is listed here (node ids, EDS, units, rated torques).
drivers:
  motion:
    name: canopen402
    options:
      interface: remote
      channel: "ws://127.0.0.1:5400/"     # set per run by `cellctl sim --hil`
      bitrate: 1000000
      heartbeat_ms: 50                    # the drives' heartbeat (0x1017)
      heartbeat_timeout_ms: 400           # ours on it (default 3 x 50 ms: a real bus)
      master_node_id: 127
      master_heartbeat_ms: 20             # ours, sent from the loop
      master_heartbeat_timeout_ms: 400    # the drives stop after this silence (0x1016:1);
      #                                     this VM stalls a vCPU up to ~100 ms
      stale_s: 0.25                       # the WebSocket link on loopback stalls at times
      # 250 Hz SYNC: on this 2-core machine, with the renderer, the detector and the
      # emulated devices sharing the cores, the loopback WebSocket fell 50-100 ms behind
      # at 500 Hz and a cable over HIL completed about one time in two; at 250 Hz, 9 in
      # 10 and then, with the heartbeat timeout above, every one tried (docs/hil.md).
      sync_period_s: 0.004
      axes:
        - {node_id: 1, eds: eds/cellctl_cia402_drive.eds, counts_per_rev: 131072,
           gear_ratio: 50, direction: 1, rated_torque_mnm: 320, max_torque_permille: 1000}
        - {node_id: 2, eds: eds/cellctl_cia402_drive.eds, counts_per_rev: 131072,
           gear_ratio: 30, direction: 1, rated_torque_mnm: 250, max_torque_permille: 1000}
        - {node_id: 3, eds: eds/cellctl_cia402_drive.eds, counts_per_rev: 131072,
           gear_ratio: 1, direction: 1, kind: prismatic, lead_m: 0.005,
           rated_torque_mnm: 40, max_torque_permille: 1000}
  gripper:
    name: cia401
    options:
      interface: remote
      channel: "ws://127.0.0.1:5400/"
      node_id: 10
      eds: eds/cellctl_cia401_io.eds
      output_bit: 0                       # the valve
      feedback_bit: 1                     # the jaw switch
      stale_s: 0.25                       # as the drives': the loopback link stalls at times
      heartbeat_timeout_ms: 400           # the module's heartbeat (100 ms), as the drives'
  camera:
    name: shm
    # a camera silent for 0.5 s (the driver's default) ended the vision process on a
    # loaded 2-core machine; beyond loop.vision_lost_s (1 s) the loop's own
    # supervision holds the arm and names the fault (vision_lost), and a shorter
    # stall only holds it
    options: {name: cellctl_hil_camera, stall_timeout_s: 2.0}

hil:
  host: 127.0.0.1
  port: 5400
  camera_shm: cellctl_hil_camera
