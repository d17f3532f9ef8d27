"""Cell configuration: one validated `CellConfig` loaded from YAML.

Errors name the file, the line where YAML has one, the dotted field path and the
reason, so `cellctl config check` can print every problem at once.

Environment overrides: any variable ``CELLCTL__A__B=value`` sets field ``a.b``
before validation (the value is parsed as YAML, so numbers and lists work).
Secrets (API tokens) and the bind host/port are meant to come from there, e.g.
``CELLCTL__API__PORT=8081`` or ``CELLCTL__API__TOKENS__MES=...``.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from cellctl.errors import CellctlError

ENV_PREFIX = "CELLCTL__"
REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = REPO_ROOT / "config" / "sim.yaml"

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
PosVec3 = Annotated[list[PositiveFloat], Field(min_length=3, max_length=3)]
PosVec2 = Annotated[list[PositiveFloat], Field(min_length=2, max_length=2)]


class ConfigError(CellctlError):
    """A configuration that cannot be used; `problems` lists (location, message)."""

    def __init__(self, source: str, problems: list[tuple[str, str]]):
        self.source = source
        self.problems = problems
        lines = [f"{source}: {loc}: {msg}" if loc else f"{source}: {msg}" for loc, msg in problems]
        super().__init__("\n".join(lines))


class _Strict(BaseModel):
    # A typo in a field name is an error, not a silently ignored setting; NaN and ±Inf
    # are refused in every float field (a NaN distortion or an infinite frame rate would
    # pass and break a run later).
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class CellIdentity(_Strict):
    line: str = Field("line1", pattern=r"^[A-Za-z0-9_-]+$")
    name: str = Field("cell1", pattern=r"^[A-Za-z0-9_-]+$")


class LinkParams(_Strict):
    length_m: PositiveFloat
    mass_kg: PositiveFloat
    com_m: NonNegFloat  # distance of the link's centre of mass from its proximal joint
    inertia_kgm2: NonNegFloat  # about the vertical axis through the centre of mass

    @model_validator(mode="after")
    def _com_on_link(self) -> LinkParams:
        if self.com_m > self.length_m:
            raise ValueError(f"com_m ({self.com_m}) lies beyond length_m ({self.length_m})")
        return self


class RobotConfig(_Strict):
    """3-axis SCARA: shoulder and elbow revolute about the vertical, prismatic Z."""

    kind: Literal["scara3"] = "scara3"
    base_xy_m: Vec2 = [0.0, 0.0]
    link1: LinkParams
    link2: LinkParams
    z_mass_kg: PositiveFloat  # quill + gripper, carried at the end of link 2 and lifted by Z
    z_inertia_kgm2: NonNegFloat = 0.0
    z_range_m: Vec2 = [0.0, 0.05]   # [min, max] of the quill's travel
    gravity_m_s2: float = 9.81
    tau_max: PosVec3  # N·m, N·m, N
    elbow: Literal["left", "right"] = "right"  # IK branch used to place the arm
    # [min, max] per axis (rad, rad, m), checked on the encoders every tick: outside
    # them the supervisor stops the cell. Z's default lies just beyond the simulated
    # quill's end stops, where it comes to rest when the drives are disabled.
    joint_limits: Annotated[list[Vec2], Field(min_length=3, max_length=3)] = [
        [-3.1, 3.1], [-2.9, 2.9], [-0.015, 0.065]]

    @model_validator(mode="after")
    def _limits_ordered(self) -> RobotConfig:
        for j, (lo, hi) in enumerate(self.joint_limits):
            if not lo < hi:
                raise ValueError(f"joint_limits[{j}]: min {lo} must be below max {hi}")
        lo, hi = self.z_range_m
        if not lo < hi:
            raise ValueError(f"z_range_m: min {lo} must be below max {hi}")
        return self


class CameraIntrinsics(_Strict):
    fx_px: PositiveFloat
    fy_px: PositiveFloat
    cx_px: float
    cy_px: float


class CameraPose(_Strict):
    """Camera frame in the world: position and roll-pitch-yaw (x-y-z fixed axes)."""

    position_m: Vec3
    rpy_rad: Vec3


class CameraConfig(_Strict):
    width_px: Annotated[int, Field(ge=64, le=8192)] = 1280     # a real sensor's range
    height_px: Annotated[int, Field(ge=64, le=8192)] = 1024
    fps: Annotated[float, Field(gt=0, le=1000)] = 60.0
    latency_s: Annotated[float, Field(ge=0, le=1.0)] = 0.015
    pixel_format: Literal["BayerBG8", "BayerRG8", "BayerGB8", "BayerGR8", "BGR8", "Mono8"] = (
        "BayerBG8"
    )
    intrinsics: CameraIntrinsics
    pose: CameraPose
    # `cellctl calibrate` output (relative to the config's folder): its intrinsics and
    # pose replace the ones above when the config is loaded
    calibration_file: str | None = None
    # k1 k2 p1 p2 k3 as calibrated: the detector undistorts its tips with it
    # (cellctl.vision.lens), so the pinhole model and the groove map see pinhole pixels
    distortion: Annotated[list[float], Field(max_length=5)] = []


class GripperLogicConfig(_Strict):
    """The gripper command the paper leaves implicit (see cellctl.control.grip)."""

    close_time_s: NonNegFloat = 0.04  # solenoid valve + jaw travel
    open_time_s: NonNegFloat = 0.04
    rest_speed_px_s: PositiveFloat = 150.0  # "nearly at rest" before closing
    close_radius_px: PositiveFloat = 6.0  # close only this near the grasp point (≤ κ_I·δ_I)
    # where the jaws close: this far behind the tip along the wire (0: on the tip), so
    # the held wire's end stays in sight beyond the gripper's silhouette and its tip is
    # measured while carried; needs the tip's direction from vision (else: on the tip)
    grasp_behind_m: NonNegFloat = 0.0
    seat_tol_px: PositiveFloat = 4.0  # release when the held wire is this near its groove
    # a seated wire seen farther than this from its groove for escape_window_s is not
    # in it (released short, the groove did not take it): taken again (0: only eq. (7)).
    # Above the seated tip's give plus the detector's error on it (black in a black
    # slot: 0.35 mm + up to 0.3 mm, read 11-14 px off while seated), below the groove's
    # mouth (1 mm: a wire farther out is not taken)
    seat_check_px: NonNegFloat = 16.0
    lost_window_s: NonNegFloat = 0.05  # w_i must stay < 0.5 this long to call the wire lost
    escape_window_s: NonNegFloat = 0.03  # a_j must stay > 0.5 this long to call it escaped
    max_regrasps: Annotated[int, Field(ge=0)] = 5  # losses of one wire before a fault
    # eq. (8)'s target never yet seen (a wire hidden under the others all along): the
    # fault `unseen:i` after waiting this long for it, rather than the cable's timeout
    # (0: no limit)
    unseen_limit_s: NonNegFloat = 5.0
    # the gripper sent to one wire for this long in all (GRASP, eq. (8)'s target)
    # without once shutting on it since it was last grasped: the fault `approach_limit:i`,
    # rather than chasing a sighting that never holds still until the cable's timeout
    # (0: no limit)
    approach_limit_s: NonNegFloat = 5.0
    # a carry that does not get on — for stall_s the jaws farther than stall_px from
    # where eq. (8) sends them (x_o) and no nearer, or the torque at its limit on some
    # axis all that time: the arm blocked — lets the wire go to grasp it again, a lost
    # grip; before, the cell pushed until the cable's timeout (0: no limit)
    stall_s: NonNegFloat = 1.0
    stall_px: PositiveFloat = 30.0
    # a seated wire whose groove lies this near the gripper may be hidden by it or by the
    # wire it carries: no escape is called for it until the gripper has moved on
    occlusion_radius_px: NonNegFloat = 120.0


class ControllerConfig(_Strict):
    """Parameters of eqs. 3–14. Defaults are the paper's experiment section where it
    gives them (δ, κ, α of the paper preset) and our tuned gains otherwise."""

    preset: Literal["tuned", "paper"] = "tuned"
    delta_I_px: PositiveFloat = 15.0
    delta_II_px: PositiveFloat = 30.0
    kappa_I: Annotated[float, Field(gt=0, lt=1)] = 0.7
    kappa_II: Annotated[float, Field(gt=0, lt=1)] = 0.7
    alpha_per_s: PositiveFloat | None = None  # None: the preset's value
    K_s: PosVec3 | None = None  # N·m·s/rad, N·m·s/rad, N·s/m
    K_p: PosVec2 | None = None  # N·m·rad/px² (torque = Jᵀ K_p Δx)
    k_g: NonNegFloat | None = None  # N·m, switching gain of the sgn term
    sgn_boundary: PositiveFloat = 0.02  # rad/s: sgn(s) is smoothed inside this band
    v_max_px_s: PositiveFloat | None = None  # limit on the commanded image speed α·|Δx|
    accel_filter_s: PositiveFloat = 0.004  # time constant of the filtered ẍ_o
    wire_vel_filter_s: PositiveFloat = 0.02  # time constant of the filtered ẋ_i
    xo_accel_max_px_s2: PositiveFloat = 2.0e5
    feedforward_max_px_s: PositiveFloat | None = None  # limit on |ẋ_o|; None: v_max
    grasp_offset_filter_s: PositiveFloat = 0.05  # the held wire's offset from the tool point
    z_work_m: float = 0.0005  # prismatic axis working height, held by the null-space term
    k_null_per_s: PositiveFloat = 20.0
    z_weight_scale: PositiveFloat = 1000.0  # J⁺ weighs Z velocity as if in mm (sliding.py)
    home_px: Vec2 = [820.0, 620.0]  # x_r of eq. 8
    grip: GripperLogicConfig = GripperLogicConfig()

    @model_validator(mode="after")
    def _close_radius_inside_grasp_region(self) -> ControllerConfig:
        if self.grip.close_radius_px > self.kappa_I * self.delta_I_px:
            raise ValueError(
                f"grip.close_radius_px ({self.grip.close_radius_px}) must not exceed "
                f"kappa_I*delta_I_px ({self.kappa_I * self.delta_I_px:g}), where w_i = 1"
            )
        if self.grip.seat_tol_px > self.kappa_II * self.delta_II_px:
            raise ValueError(
                f"grip.seat_tol_px ({self.grip.seat_tol_px}) must not exceed "
                f"kappa_II*delta_II_px ({self.kappa_II * self.delta_II_px:g}), where a_i = 0"
            )
        return self


class VisionConfig(_Strict):
    """The wire-tip detector (cellctl.vision.pipeline)."""

    colors_file: str | None = None      # taught colours (cellctl vision teach); None: recipe's
    wire_width_px: PositiveFloat = 20.0
    gripper_radius_px: PositiveFloat = 44.0   # the gripper's silhouette seen from above
    window_px: Annotated[int, Field(ge=16, le=512)] = 72
    sheath_px: Vec2 = [250.0, 630.0]    # first guess of where the wires leave the sheath
    # a tip reported with less confidence (e.g. its end runs on under another wire) is
    # not given to the estimator, which holds where the wire was last seen
    min_confidence: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5


class LoopConfig(_Strict):
    """The 1 kHz control process (cellctl.runtime) and its supervision."""

    rate_hz: Annotated[float, Field(ge=50, le=10000)] = 1000.0
    max_missed_in_row: Annotated[int, Field(ge=1)] = 20  # deadlines missed → fault
    max_stall_s: Annotated[float, Field(gt=0, le=10)] = 0.5  # one tick this late → fault
    sched_fifo_priority: Annotated[int, Field(ge=0, le=99)] = 80  # 0: no SCHED_FIFO
    # the control process' other threads — the drivers' bus receivers (canopen's and
    # python-can's notifiers) — SCHED_FIFO at this priority, off the loop's core: a TPDO
    # is taken when it arrives, not when the detector lets go of the other core.
    # 0: leave them under the normal scheduler
    io_thread_priority: Annotated[int, Field(ge=0, le=98)] = 70
    cpu: Annotated[int, Field(ge=0)] | None = None  # the control process' core; None: last
    spin_us: Annotated[float, Field(ge=0, le=2000)] = 150.0  # busy-wait before a deadline
    # PM QoS request while the loop runs (µs; 0: no deep idle); None: leave as it is
    cpu_dma_latency_us: Annotated[int, Field(ge=0)] | None = 0
    stop_ramp_s: Annotated[float, Field(ge=0, le=5)] = 0.2  # torque → 0 on a fault
    vision_stale_frames: Annotated[int, Field(ge=2)] = 10  # then hold, start nothing new
    vision_lost_s: PositiveFloat = 1.0  # then the fault vision_lost
    hold_kp: PosVec3 = [30.0, 10.0, 2000.0]  # N·m/rad, N·m/rad, N/m: holding position
    hold_kd: PosVec3 = [6.0, 1.0, 50.0]      # N·m·s/rad, N·m·s/rad, N·s/m
    torque_limit_margin: Annotated[float, Field(ge=1.0)] = 1.05  # measured vs tau_max
    recorder_s: Annotated[float, Field(ge=2.0, le=120.0)] = 4.0  # flight recorder span
    # at home, the longest wait for the vision's doubt about a seated wire to resolve
    # before the cable is called done (cellctl.runtime.verdict; 0: done at home at once)
    home_doubt_wait_s: Annotated[float, Field(ge=0, le=5)] = 0.6
    # ... and no doubt counts only on frames exposed this long after home or later (the
    # vision may run behind the loop; cellctl.runtime.verdict)
    home_settle_s: Annotated[float, Field(ge=0, le=1)] = 0.0
    # ... and it must last this long without a break (a doubt that lapses for one frame
    # between two readings of a wire lying out is still a doubt; cellctl.runtime.verdict)
    home_clear_s: Annotated[float, Field(ge=0, le=1)] = 0.05


class ApiConfig(_Strict):
    """REST for the MES and the soldering machine (docs/service.md)."""

    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=1, le=65535)] = 8080
    # Role → bearer token. Set them from the environment (CELLCTL__API__TOKENS__MES=…) or a
    # tokens file, never in a committed file.
    tokens: dict[Literal["mes", "solder", "operator", "viewer"], str] = {}
    tokens_file: str | None = None      # lines `role=token`; relative to the config's folder
    enabled: bool = True

    @field_validator("tokens")
    @classmethod
    def _tokens_long_enough(cls, v: dict[str, str]) -> dict[str, str]:
        short = [role for role, tok in v.items() if len(tok) < 16]
        if short:
            raise ValueError(f"tokens of {short} are shorter than 16 characters")
        return v


class ZenohConfig(_Strict):
    """Telemetry under cellctl/<line>/<cell>/… (docs/service.md)."""

    enabled: bool = True
    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = ["tcp/127.0.0.1:7447"]
    connect: list[str] = []
    multicast_scouting: bool = False
    config_file: str | None = None      # a full zenoh JSON5 config (TLS, ACL); overrides the above
    state_hz: Annotated[float, Field(ge=1, le=1000)] = 50.0
    control_hz: Annotated[float, Field(ge=1, le=1000)] = 100.0
    queue: Annotated[int, Field(ge=16, le=100000)] = 2048   # full: drop and count, never block
    # SCHED_FIFO priority of the telemetry threads (Zenoh's own and ours), below the
    # control loop's: they share a core with the vision process, which would otherwise
    # hold a sample back for a scheduler slice (0: the normal scheduler)
    sched_fifo_priority: Annotated[int, Field(ge=0, le=98)] = 10


class ProductionConfig(_Strict):
    """The cell supervisor's cycle (docs/service.md)."""

    cycle_timeout_s: Annotated[float, Field(gt=0, le=3600)] = 60.0   # cable in → cable out
    # How long the control process may take to begin a cable it is given: the simulated
    # cell builds the cable's world and waits up to 10 s for the vision process's scene
    # (a loaded 2-core machine took over 2 s); a real cell begins it in one tick.
    cable_start_timeout_s: Annotated[float, Field(gt=0, le=600)] = 15.0
    ideal_cycle_s: Annotated[float, Field(gt=0, le=3600)] = 3.6      # OEE performance
    # The embedded soldering machine of the simulated cell answers "soldered" this long
    # after a cable is ready; null: a real one answers over REST.
    simulated_solder_s: Annotated[float, Field(ge=0, le=600)] | None = None
    webhook_url: str | None = Field(None, pattern=r"^https?://")   # told "cable ready"
    webhook_timeout_s: Annotated[float, Field(gt=0, le=30)] = 2.0
    webhook_attempts: Annotated[int, Field(ge=1, le=20)] = 6        # back-off 0.25 s × 2^k


class SimWireConfig(_Strict):
    """Each wire: a planar chain of capsule segments (a deformable linear object)."""

    length_m: PositiveFloat = 0.020
    segments: Annotated[int, Field(ge=3, le=40)] = 8
    radius_m: PositiveFloat = 0.0005
    bend_stiffness_nm_rad: PositiveFloat = 9e-4  # per joint (≈ EI / segment length)
    damping_nms_rad: PositiveFloat = 1.5e-5     # per joint: bending damping + table drag
    armature_kgm2: PositiveFloat = 3e-8         # keeps the light chain stable at 1 ms
    mass_kg_per_m: PositiveFloat = 2.0e-3


class SimGripperConfig(_Strict):
    close_time_s: NonNegFloat = 0.035   # the real valve; the controller waits its own time
    open_time_s: NonNegFloat = 0.035
    clamp_force_n: PositiveFloat = 3.7  # the paper's gripper
    friction: PositiveFloat = 0.3       # jaw–insulation: holding limit = friction × clamp
    stroke_m: PositiveFloat = 0.004     # the paper's gripper
    capture_radius_m: PositiveFloat = 0.0008  # a tip, or the wire, this near the jaws' centre
    capture_speed_m_s: PositiveFloat = 0.03   # closing while faster than this misses
    # accepted for old configs and ignored, with a note (IGNORED_SETTINGS)
    stiffness_n_m: PositiveFloat | None = None


class SimGrooveConfig(_Strict):
    capture_radius_m: PositiveFloat = 0.001
    retention_force_n: PositiveFloat = 0.3
    stiffness_n_m: PositiveFloat | None = None   # ignored, with a note (IGNORED_SETTINGS)


class SimConfig(_Strict):
    """The simulated cell (sim_backend): its deviations from the nominal model included."""

    param_error: Annotated[float, Field(ge=0, lt=0.5)] = 0.03  # relative, on masses/inertias
    seed: int = 0
    timestep_s: Annotated[float, Field(gt=0, le=0.002)] = 0.001
    max_time_s: PositiveFloat = 20.0
    arm_damping: Annotated[list[NonNegFloat], Field(min_length=3, max_length=3)] = [
        0.02, 0.02, 2.0]
    arm_friction: Annotated[list[NonNegFloat], Field(min_length=3, max_length=3)] = [
        0.02, 0.02, 0.3]
    sheath_exit_px: Vec2 = [250.0, 630.0]   # where the wires leave the sheath (nominal)
    sheath_jitter_px: NonNegFloat = 40.0    # the cable lies a few mm differently each time
    camera_noise_px: NonNegFloat = 0.2
    camera_latency_jitter_s: NonNegFloat = 0.002
    # what the vision process of `cellctl run` gives the loop on the simulated cell:
    # rendered frames through the detector, or the projected true tips with noise
    service_vision: Literal["pipeline", "truth"] = "pipeline"
    scenario: Literal["exp1", "exp2", "exp3", "random"] = "random"  # of each cable
    # how the simulated camera draws a `random` cable: the renderer's plain look, or a
    # line's variety drawn from the seed (cut shapes, bare conductor, materials,
    # shadows, labels, a neighbour's wire: sim_backend/scene_style.py)
    scenes: Literal["classic", "varied"] = "classic"
    wire: SimWireConfig = SimWireConfig()
    gripper: SimGripperConfig = SimGripperConfig()
    groove: SimGrooveConfig = SimGrooveConfig()


class DriverChoice(_Strict):
    """One device's driver, chosen by name from the registry (drivers.registry), and
    the options it takes (each driver names the ones it does not)."""

    name: str = Field("sim", pattern=r"^[A-Za-z0-9_-]+$")
    options: dict[str, Any] = {}


class DriversConfig(_Strict):
    """The cell's devices. `sim` everywhere is the in-process simulated cell."""

    motion: DriverChoice = DriverChoice()
    gripper: DriverChoice = DriverChoice()
    camera: DriverChoice = DriverChoice()

    @property
    def simulated(self) -> bool:
        return self.motion.name == "sim"


class HilConfig(_Strict):
    """`python -m sim_backend serve`: the simulated cell as devices (docs/hil.md)."""

    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=1, le=65535)] = 5400   # python-can-remote's WebSocket
    camera_shm: str = Field("cellctl_hil_camera", pattern=r"^[A-Za-z0-9_]+$")
    # The emulated devices' threads (bus, WebSocket, SYNC handler, heartbeats) run
    # SCHED_FIFO at this priority, below the control loop's: real drives have CPUs of
    # their own, and under the normal scheduler beside the detector the drives' answers
    # came 20-60 ms late. The renderer stays under the normal scheduler. 0: no SCHED_FIFO
    sched_fifo_priority: Annotated[int, Field(ge=0, le=98)] = 60


class CellConfig(_Strict):
    schema_version: Literal[1] = 1
    cell: CellIdentity = CellIdentity()
    robot: RobotConfig
    camera: CameraConfig
    controller: ControllerConfig = ControllerConfig()
    recipe: str = "usb4"
    recipes_dir: str = "recipes"  # relative to the config file's folder
    vision: VisionConfig = VisionConfig()
    loop: LoopConfig = LoopConfig()
    api: ApiConfig = ApiConfig()
    zenoh: ZenohConfig = ZenohConfig()
    production: ProductionConfig = ProductionConfig()
    sim: SimConfig = SimConfig()
    drivers: DriversConfig = DriversConfig()
    hil: HilConfig = HilConfig()

    # Not part of the file: where it was loaded from, to resolve relative paths.
    source_dir: str = Field(default=".", exclude=True)

    @model_validator(mode="after")
    def _priorities_below_the_loop(self) -> CellConfig:
        """Every other real-time thread below the loop: telemetry must never delay a
        tick; the drivers' bus threads and the emulated devices answer to it."""
        loop = self.loop.sched_fifo_priority
        others = (("zenoh.sched_fifo_priority", self.zenoh.sched_fifo_priority,
                   "telemetry must never delay a control tick"),
                  ("loop.io_thread_priority", self.loop.io_thread_priority,
                   "the drivers' bus threads serve the loop"),
                  ("hil.sched_fifo_priority", self.hil.sched_fifo_priority,
                   "the emulated devices must not preempt the loop they serve"))
        for name, prio, why in others:
            if loop > 0 and prio >= loop:
                raise ValueError(f"{name} ({prio}) must be below loop.sched_fifo_priority "
                                 f"({loop}): {why}")
        return self

    def recipe_path(self, name: str | None = None) -> Path:
        return Path(self.source_dir) / self.recipes_dir / f"{name or self.recipe}.yaml"

    def load_recipe(self, name: str | None = None) -> Recipe:
        return load_recipe(self.recipe_path(name))


# ---------------------------------------------------------------- recipes

class WireSpec(_Strict):
    color: str = Field(pattern=r"^[a-z][a-z0-9_-]*$")
    groove_px: Vec2  # x_di of the paper, image pixels
    display_rgb: Annotated[list[Annotated[int, Field(ge=0, le=255)]], Field(
        min_length=3, max_length=3)] | None = None


class Recipe(_Strict):
    """A cable type: the colour code (priority order of eq. 8) and the groove map."""

    name: str
    description: str = ""
    wires: Annotated[list[WireSpec], Field(min_length=1, max_length=32)]

    @model_validator(mode="after")
    def _unique(self) -> Recipe:
        colors = [w.color for w in self.wires]
        dup = {c for c in colors if colors.count(c) > 1}
        if dup:
            raise ValueError(f"wire colours repeat: {sorted(dup)}")
        return self

    @property
    def colors(self) -> list[str]:
        return [w.color for w in self.wires]


# ---------------------------------------------------------------- loading

def _line_map(node: yaml.Node, prefix: tuple = ()) -> dict[tuple, int]:
    """Dotted path → 1-based line of every node in a composed YAML document."""
    lines: dict[tuple, int] = {prefix: node.start_mark.line + 1}
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            lines[(*prefix, key.value)] = key.start_mark.line + 1
            lines.update(_line_map(value, (*prefix, key.value)))
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            lines.update(_line_map(item, (*prefix, i)))
    return lines


MAX_YAML_BYTES = 1 << 20      # a config or recipe is a few kB
MAX_YAML_ALIASES = 20         # nested aliases make an exponential walk ("billion laughs")


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader that refuses many aliases and repeated keys in a mapping."""

    def __init__(self, stream):
        super().__init__(stream)
        self._aliases = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_YAML_ALIASES:
                ev = self.peek_event()
                raise yaml.constructor.ConstructorError(
                    None, None, f"more than {MAX_YAML_ALIASES} aliases (*name)", ev.start_mark)
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if isinstance(key, str | int | float | bool) and key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (first on line {seen[key]})",
                    key_node.start_mark)
            if isinstance(key, str | int | float | bool):
                seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep)


def _read_yaml(path: Path) -> tuple[Any, dict[tuple, int]]:
    src = str(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ConfigError(src, [("", f"cannot read: {e.strerror or e}")]) from None
    if len(raw) > MAX_YAML_BYTES:
        raise ConfigError(src, [("", f"{len(raw)} bytes: larger than a config can be "
                                     f"({MAX_YAML_BYTES} bytes)")])
    if b"\x00" in raw:
        raise ConfigError(src, [("", "a binary file, not YAML text")])
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(src, [("", f"not UTF-8 text (byte {e.start})")]) from None
    try:
        loader = _BoundedLoader(text)
        try:
            node = loader.get_single_node()
        finally:
            loader.dispose()
        loader = _BoundedLoader(text)
        try:
            data = loader.get_single_data()
        finally:
            loader.dispose()
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        reason = getattr(e, "problem", None) or str(e)
        raise ConfigError(src, [(where, f"YAML syntax: {reason}")]) from None
    return data, (_line_map(node) if node is not None else {})


def _apply_env(data: dict, environ: dict[str, str]) -> dict[tuple, str]:
    """Set CELLCTL__A__B overrides into `data`; returns path → variable name."""
    origin: dict[tuple, str] = {}
    for var in sorted(environ):
        if not var.startswith(ENV_PREFIX):
            continue
        path = tuple(p.lower() for p in var[len(ENV_PREFIX):].split("__") if p)
        if not path:
            continue
        try:
            value = yaml.safe_load(environ[var])
        except yaml.YAMLError:
            value = environ[var]
        cursor = data
        for key in path[:-1]:
            nxt = cursor.get(key)
            if not isinstance(nxt, dict):
                nxt = {}
                cursor[key] = nxt
            cursor = nxt
        cursor[path[-1]] = value
        origin[path] = var
    return origin


def _format_errors(err: ValidationError, lines: dict[tuple, int],
                   env: dict[tuple, str]) -> list[tuple[str, str]]:
    problems = []
    for e in err.errors():
        loc = tuple(str(p) if not isinstance(p, int) else p for p in e["loc"])
        # Pydantic puts the model name of a model-level validator in loc; drop such tails.
        dotted = ".".join(str(p) for p in loc) or "(top level)"
        where = dotted
        for k in range(len(loc), -1, -1):
            if loc[:k] in env:
                where = f"{dotted} (from environment {env[loc[:k]]})"
                break
            if loc[:k] in lines and k > 0:
                where = f"line {lines[loc[:k]]}: {dotted}"
                break
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] not in ("missing", "extra_forbidden") and "input" in e:
            shown = repr(e["input"])
            if len(shown) <= 60:
                msg += f" (got {shown})"
        if e["type"] == "extra_forbidden":
            msg = "unknown field (check the spelling)"
        problems.append((where, msg))
    return problems


# Settings older configs may carry that no longer do anything: accepted, so that such a
# config still loads, but each one given is named by `ignored_settings` (printed by
# `cellctl config check`, logged at load) rather than silently dropped.
IGNORED_SETTINGS: dict[tuple[str, ...], str] = {
    ("sim", "gripper", "stiffness_n_m"):
        "ignored: the simulated clamp is a MuJoCo connect constraint, as stiff as the "
        "timestep allows",
    ("sim", "groove", "stiffness_n_m"):
        "ignored: the simulated groove holds the tip with a MuJoCo connect constraint "
        "whose give (~0.3 mm under the wire's own pull) is not set by a stiffness",
}


def ignored_settings(cfg: CellConfig) -> list[str]:
    """The settings of IGNORED_SETTINGS that `cfg` gives, each with why it does nothing."""
    out = []
    for path, why in IGNORED_SETTINGS.items():
        node: Any = cfg
        for key in path:
            node = getattr(node, key)
        if node is not None:
            out.append(f"{'.'.join(path)}: {why}")
    return out


def load_config(path: str | os.PathLike | None = None,
                environ: dict[str, str] | None = None) -> CellConfig:
    """Load and validate a cell configuration; raises ConfigError naming every problem."""
    p = Path(path) if path is not None else DEFAULT_CONFIG
    data, lines = _read_yaml(p)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(str(p), [("", "the top level must be a mapping of fields")])
    env = _apply_env(data, dict(os.environ if environ is None else environ))
    _merge_calibration(data, p)
    data["source_dir"] = str(p.resolve().parent)
    try:
        cfg = CellConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(str(p), _format_errors(e, lines, env)) from None
    # The recipe is part of a usable config: check it now, not at the first cable.
    rp = cfg.recipe_path()
    if not rp.is_file():
        raise ConfigError(str(p), [(f"line {lines.get(('recipe',), '?')}: recipe",
                                    f"no recipe file {rp}")])
    recipe = load_recipe(rp)
    problems = _cell_geometry_problems(cfg, lines)
    problems += [(where, msg) for where, msg in _recipe_geometry_problems(cfg, recipe)]
    if problems:
        raise ConfigError(str(p), problems)
    for note in ignored_settings(cfg):
        logging.getLogger("cellctl.config").warning("%s: %s", p, note)
    return cfg


def _at(lines: dict, *path) -> str:
    line = lines.get(tuple(path))
    dotted = ".".join(str(k) for k in path)
    return f"line {line}: {dotted}" if line else dotted


def _cell_geometry_problems(cfg: CellConfig, lines: dict) -> list[tuple[str, str]]:
    """Cross-field checks of the cell: the camera above the table, looking down; home
    inside the image and within the arm's reach."""
    from cellctl.model.camera import PinholeCamera, rpy_matrix

    out = []
    cam = cfg.camera
    z_cam = cam.pose.position_m[2]
    if z_cam <= cfg.controller.z_work_m + 0.01:
        out.append((_at(lines, "camera", "pose", "position_m"),
                    f"the camera is at z = {z_cam} m, not above the work plane "
                    f"(z = {cfg.controller.z_work_m} m)"))
        return out
    axis_z = float(rpy_matrix(*cam.pose.rpy_rad)[2, 2])
    if axis_z > -0.5:
        out.append((_at(lines, "camera", "pose", "rpy_rad"),
                    "the camera does not look down at the table (its optical axis points "
                    f"{'up' if axis_z > 0 else 'sideways'})"))
        return out
    hx, hy = cfg.controller.home_px
    if not (0 <= hx < cam.width_px and 0 <= hy < cam.height_px):
        out.append((_at(lines, "controller", "home_px"),
                    f"({hx}, {hy}) lies outside the {cam.width_px}x{cam.height_px} image"))
    else:
        try:
            p = PinholeCamera.from_config(cam).backproject(hx, hy, cfg.controller.z_work_m)
            reach = _reach_problem(cfg, p)
        except ValueError as e:
            reach = f"({hx}, {hy}) does not see the work plane: {e}"
        if reach:
            out.append((_at(lines, "controller", "home_px"), reach))
    return out


def _camera_sees_table(cfg: CellConfig) -> bool:
    from cellctl.model.camera import rpy_matrix

    cam = cfg.camera
    return (cam.pose.position_m[2] > cfg.controller.z_work_m + 0.01
            and float(rpy_matrix(*cam.pose.rpy_rad)[2, 2]) <= -0.5)


def _reach_problem(cfg: CellConfig, p) -> str | None:
    r = cfg.robot
    bx, by = r.base_xy_m
    d = float(((p[0] - bx) ** 2 + (p[1] - by) ** 2) ** 0.5)
    l1, l2 = r.link1.length_m, r.link2.length_m
    if not abs(l1 - l2) + 1e-6 <= d <= l1 + l2 - 1e-6:
        return (f"seen at ({p[0]:.3f}, {p[1]:.3f}) m on the work plane, {d:.3f} m from the "
                f"arm's base: outside its reach ({abs(l1 - l2):.3f}..{l1 + l2:.3f} m)")
    return None


def _recipe_geometry_problems(cfg: CellConfig, recipe: Recipe) -> list[tuple[str, str]]:
    """Grooves inside the image, within the arm's reach, and apart from each other."""
    from cellctl.model.camera import PinholeCamera

    cam = cfg.camera
    out = []
    if not _camera_sees_table(cfg):
        return out            # said by _cell_geometry_problems; no pixel maps to the table
    pin = PinholeCamera.from_config(cam)
    apart = 2.0 * cfg.controller.grip.seat_tol_px
    gs = [w.groove_px for w in recipe.wires]
    for i, (u, v) in enumerate(gs):
        where = f"recipe {recipe.name}: wires.{i}.groove_px ({recipe.wires[i].color})"
        if not (0 <= u < cam.width_px and 0 <= v < cam.height_px):
            out.append((where, f"({u}, {v}) lies outside the {cam.width_px}x{cam.height_px} "
                               "image"))
            continue
        try:
            reach = _reach_problem(cfg, pin.backproject(u, v, cfg.controller.z_work_m))
        except ValueError as e:
            reach = f"({u}, {v}) does not see the work plane: {e}"
        if reach:
            out.append((where, reach))
        for j in range(i):
            du, dv = u - gs[j][0], v - gs[j][1]
            if (du * du + dv * dv) ** 0.5 < apart:
                out.append((where, f"{((du * du + dv * dv) ** 0.5):.1f} px from "
                                   f"{recipe.wires[j].color}'s groove: grooves must be at "
                                   f"least 2 x controller.grip.seat_tol_px ({apart:g} px) "
                                   "apart"))
    return out


def _merge_calibration(data: dict, config_path: Path) -> None:
    cam = data.get("camera")
    if not isinstance(cam, dict) or not cam.get("calibration_file"):
        return
    cp = Path(cam["calibration_file"])
    if not cp.is_absolute():
        cp = config_path.resolve().parent / cp
    cal, _ = _read_yaml(cp)
    if not isinstance(cal, dict) or not ({"intrinsics", "pose"} & set(cal)):
        raise ConfigError(str(cp), [("", "a calibration file has intrinsics: and/or pose:")])
    for key in ("intrinsics", "pose", "distortion"):
        if key in cal:
            cam[key] = cal[key]


def load_recipe(path: str | os.PathLike) -> Recipe:
    p = Path(path)
    data, lines = _read_yaml(p)
    if not isinstance(data, dict):
        raise ConfigError(str(p), [("", "a recipe must be a mapping with 'name' and 'wires'")])
    try:
        return Recipe.model_validate(data)
    except ValidationError as e:
        raise ConfigError(str(p), _format_errors(e, lines, {})) from None
