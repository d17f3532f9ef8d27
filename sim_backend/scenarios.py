"""Scenarios of `cellctl sim`: the paper's experiments and randomized cables.

- exp1: all wires loose; grasp, manipulate, align in colour order (paper Fig. 4).
- exp2: the Green wire is pulled out of the gripper after it was grasped (Fig. 6).
- exp3: the Red wire is pulled out of its groove while a later wire is handled.
- random: random wire poses from the seed and at least one random disturbance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cellctl.config import CellConfig, Recipe
from sim_backend.disturbances import CameraFault, Hand, Trigger
from sim_backend.layout import CellLayout, random_layout

SCENARIOS = ("exp1", "exp2", "exp3", "random")


@dataclass
class Scenario:
    name: str
    layout: CellLayout
    hands: list[Hand] = field(default_factory=list)
    camera_faults: list[CameraFault] = field(default_factory=list)
    description: str = ""


def _index(recipe: Recipe, color: str, fallback: int) -> int:
    return recipe.colors.index(color) if color in recipe.colors else fallback


def build(name: str, cfg: CellConfig, recipe: Recipe, seed: int) -> Scenario:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    rng = np.random.default_rng([seed, 0xCAB1E])
    layout = random_layout(cfg, recipe, rng)
    n = len(recipe.wires)
    if name == "exp1":
        return Scenario(name, layout, description="all wires loose, aligned in colour order")
    if name == "exp2":
        g = _index(recipe, "green", min(2, n - 1))
        hand = Hand(g, (-0.004, 0.0015), Trigger(after_event=("grasped", g), delay_s=0.12))
        return Scenario(name, layout, [hand], description=f"{recipe.colors[g]} pulled out of "
                        "the gripper after it was grasped")
    if name == "exp3":
        r = 0
        later = min(2, n - 1)
        hand = Hand(r, (-0.003, -0.002), Trigger(after_event=("grasped", later), delay_s=0.05))
        return Scenario(name, layout, [hand], description=f"{recipe.colors[r]} pulled out of "
                        f"its groove while {recipe.colors[later]} is handled")
    return _random(cfg, recipe, layout, rng)


def _random(cfg: CellConfig, recipe: Recipe, layout: CellLayout,
            rng: np.random.Generator) -> Scenario:
    n = len(recipe.wires)
    kinds = ["pull_gripper", "pull_groove", "drop", "late", "hide"]
    chosen = rng.choice(kinds, size=int(rng.integers(1, 3)), replace=False)
    hands, faults, said = [], [], []
    for kind in chosen:
        if kind == "pull_gripper":
            w = int(rng.integers(0, n))
            ang = rng.uniform(0, 2 * np.pi)
            off = 0.004 * np.array([np.cos(ang), np.sin(ang)])
            hands.append(Hand(w, tuple(off), Trigger(after_event=("grasped", w),
                                                      delay_s=float(rng.uniform(0.05, 0.25)))))
            said.append(f"{recipe.colors[w]} pulled out of the gripper")
        elif kind == "pull_groove" and n >= 2:
            w = int(rng.integers(0, n - 1))
            later = int(rng.integers(w + 1, n))
            ang = rng.uniform(0, 2 * np.pi)
            off = 0.0035 * np.array([np.cos(ang), np.sin(ang)])
            hands.append(Hand(w, tuple(off), Trigger(after_event=("grasped", later),
                                                      delay_s=float(rng.uniform(0.0, 0.2)))))
            said.append(f"{recipe.colors[w]} pulled out of its groove")
        elif kind == "drop":
            faults.append(CameraFault("drop", Trigger(at_s=float(rng.uniform(0.2, 3.0))),
                                      duration_s=float(rng.uniform(0.03, 0.12))))
            said.append("frames dropped")
        elif kind == "late":
            faults.append(CameraFault("late", Trigger(at_s=float(rng.uniform(0.2, 3.0))),
                                      duration_s=float(rng.uniform(0.05, 0.3)),
                                      extra_latency_s=float(rng.uniform(0.01, 0.04))))
            said.append("frames late")
        elif kind == "hide":
            w = int(rng.integers(0, n))
            faults.append(CameraFault("hide", Trigger(at_s=float(rng.uniform(0.1, 3.0))),
                                      duration_s=float(rng.uniform(0.05, 0.3)), wire=w))
            said.append(f"{recipe.colors[w]} hidden")
    return Scenario("random", layout, hands, faults, description="; ".join(said))
