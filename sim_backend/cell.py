"""The simulated cell over one cable after another: the MuJoCo world of the current
cable and its scenario's disturbances, shared by the `sim` drivers.

`load(seed)` is the simulated conveyor: a new cable (sheath position, wire shapes,
the arm's true parameters drawn from the seed) with the scenario's hands armed on
the world's events. Building the world takes ~75 ms; the runtime calls it between
cables, outside the cyclic timing.
"""

from __future__ import annotations

from cellctl.config import CellConfig, Recipe
from sim_backend.scenarios import Scenario, build
from sim_backend.world import SimWorld


class SimCell:
    def __init__(self, cfg: CellConfig, recipe: Recipe, scenario: str = "random"):
        self.cfg = cfg
        self.recipe = recipe
        self.scenario_name = scenario
        self.world: SimWorld | None = None
        self.scenario: Scenario | None = None
        self.seed: int | None = None

    def load(self, seed: int, scenario: str | None = None) -> Scenario:
        """Bring a new cable: build its world and arm its disturbances."""
        name = scenario or self.scenario_name
        sc = build(name, self.cfg, self.recipe, seed)
        world = SimWorld(self.cfg, self.recipe, sc.layout, seed=seed)
        world.hands = sc.hands
        for h in sc.hands:
            world.on_event(lambda t, ev, h=h: h.trigger.arm(t, ev))
        for f in sc.camera_faults:
            world.on_event(lambda t, ev, f=f: f.trigger.arm(t, ev))
        self.world, self.scenario, self.seed = world, sc, seed
        return sc
