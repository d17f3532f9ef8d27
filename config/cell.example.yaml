# A real cell: CiA 402 drives and a CiA 401 valve module on can0, a Basler camera.
# Copy it next to your recipes and EDS files, set what your cell has, then
#   cellctl config check cell.yaml
# Secrets (API tokens) come from the environment, never from this file.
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

zenoh:
  mode: peer
  listen: ["tcp/127.0.0.1:7447"]
  multicast_scouting: false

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
      interface: socketcan
      channel: can0
      bitrate: 1000000
      heartbeat_ms: 50                    # each drive's heartbeat (written to 0x1017)
      heartbeat_timeout_ms: 150           # ours: a drive not heard for this long → fault
      master_node_id: 127
      master_heartbeat_ms: 20             # ours, sent from the 1 kHz loop
      master_heartbeat_timeout_ms: 100    # the drives stop after this (0x1016:1)
      stale_s: 0.01
      quick_stop_option: 2
      receive: loop                       # the 1 kHz loop reads the bus (thread: a listener)
      frames_per_tick: 16                 # at most per tick: 3 drives at 1 kHz send ~6
      axes:
        # eds: your drive's EDS or DCF (the vendor's file; ours describes the HIL drive)
        # rated_torque_mnm: leave out to read 0x6076 from the drive; sdo: any further
        # commissioning value, written and read back (e.g. current limits, filters)
        - {node_id: 1, eds: eds/cellctl_cia402_drive.eds, counts_per_rev: 131072, gear_ratio: 50,
           direction: 1, max_torque_permille: 1000, sdo: {"0x6073": 1500}}
        - {node_id: 2, eds: eds/cellctl_cia402_drive.eds, counts_per_rev: 131072, gear_ratio: 30,
           direction: 1, max_torque_permille: 1000}
        - {node_id: 3, eds: eds/cellctl_cia402_drive.eds, counts_per_rev: 131072, gear_ratio: 1,
           direction: 1, kind: prismatic, lead_m: 0.005, max_torque_permille: 1000}
  gripper:
    name: cia401
    options:
      interface: socketcan
      channel: can0
      node_id: 10
      eds: eds/cellctl_cia401_io.eds
      output_bit: 0                       # the valve's solenoid
      feedback_bit: 1                     # the jaw switch (leave out if none is wired)
      switch_time_s: 0.035
      heartbeat_ms: 100                   # the module's heartbeat (0x1017)
      heartbeat_timeout_ms: 300           # ours on it: not heard this long → gripper_fault
  camera:
    name: pylon
    options:
      serial: "40012345"
      pixel_format: BayerBG8
      exposure_us: 2500
      frame_rate: 60
