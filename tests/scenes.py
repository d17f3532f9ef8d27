"""One rendered frame of a random cable, with its world: the shared set-up of the
vision, CLI and camera-driver tests."""

from __future__ import annotations

from sim_backend.render import CameraRenderer, Lighting
from sim_backend.scenarios import build
from sim_backend.world import SimWorld


def scene(cfg, seed: int, render_seed: int | None = None, lighting: Lighting | None = None):
    """(recipe, world, renderer, frame) for `random` cable `seed`."""
    recipe = cfg.load_recipe()
    layout = build("random", cfg, recipe, seed).layout
    world = SimWorld(cfg, recipe, layout, seed=seed)
    renderer = CameraRenderer(cfg, recipe, layout, seed=seed if render_seed is None
                              else render_seed, lighting=lighting)
    return recipe, world, renderer, renderer.render(world, 0.0)
