"""`cellctl bench vision`: the wire-tip detector on rendered 1280×1024 BayerBG8 frames.

Frames come from the simulated camera over random cables, each in six lightings (±30 %
exposure, white-balance shifts, more noise and blur). With `--scenes varied` (the
default) each cable also has a line's variety (sim_backend.scene_style: flat, angled and
round cut ends, bare conductor, diameter and insulation batches, a fixture darker than
black insulation, bright and dark gripper metal in view, soft shadows, a label and a
neighbouring cable's wire) and a lens of its own (radial and tangential distortion,
given to the detector as a calibrated camera would be); `--scenes classic` is the
renderer's plain look. `--first-seed` picks the cables: the detector was tuned on
cables 0–19, so figures to quote come from seeds it never saw.

Per frame: a whole-frame re-acquire with the gripper's pose unknown (a still image),
a tracking pass (windows around tips predicted 4 px off), and the latency from the
frame's arrival to the estimator's updated value. Tip error is against the renderer's
ground truth (the end of the insulation on the centre line), for both passes; a tip
the renderer drew under another wire has no true position to be seen at and is
counted apart: it should come with a low confidence. A confident wrong tip is one
reported at or above `vision.min_confidence` more than 5 px from its truth.
"""

from __future__ import annotations

import math
import time

import numpy as np

from cellctl.config import CellConfig
from cellctl.vision.colors import ColorTable
from cellctl.vision.estimator import TipEstimator
from cellctl.vision.pipeline import WireDetector

LOW_CONFIDENCE = 0.5   # below this a tip says "I may be wrong"
WRONG_PX = 5.0         # farther than this from the truth, a tip is on something else
LIGHTS = [dict(), dict(gain=0.7), dict(gain=1.3), dict(white_balance=(1.2, 1.0, 0.85)),
          dict(white_balance=(0.85, 1.0, 1.2), gain=1.15), dict(noise_dn=3.0, blur_px=1.2)]


def cable_lens(seed: int) -> list[float]:
    """A lens for cable `seed`: k1 k2 p1 p2 k3, moving the view's corners by up to
    ~30 px (a short, cheap lens; the cell's own moves them by well under one)."""
    rng = np.random.default_rng([seed, 0x1E45])
    return [float(rng.uniform(-4.0, 4.0)), 0.0, float(rng.uniform(-2e-3, 2e-3)),
            float(rng.uniform(-2e-3, 2e-3)), 0.0]


def _frames(cfg: CellConfig, n_cables: int, first_seed: int, varied: bool):
    from sim_backend.render import CameraRenderer, Lighting
    from sim_backend.scenarios import build
    from sim_backend.scene_style import for_cable
    from sim_backend.world import SimWorld

    recipe = cfg.load_recipe()
    for seed in range(first_seed, first_seed + n_cables):
        layout = build("random", cfg, recipe, seed).layout
        style, cable_cfg = None, cfg
        if varied:
            style = for_cable(cfg, recipe, seed)
            cable_cfg = cfg.model_copy(update={"camera": cfg.camera.model_copy(
                update={"distortion": cable_lens(seed)})})
        world = SimWorld(cable_cfg, recipe, layout, seed=seed)
        for k, light in enumerate(LIGHTS):
            r = CameraRenderer(cable_cfg, recipe, layout, seed=100 * seed + k,
                               lighting=Lighting(**light), style=style)
            yield seed, cable_cfg, recipe, r.render(world, 0.0), k, r.style


def run(cfg: CellConfig, cables: int = 10, repeats: int = 5, first_seed: int = 0,
        scenes: str = "varied") -> dict:
    track, reacq, latency, errs, track_errs, sure_errs = [], [], [], [], [], []
    covered_conf, clear_low, wrong = [], 0, []
    by_light: dict[int, list] = {}
    by_kind: dict[str, list] = {}
    for seed, cable_cfg, recipe, f, k_light, style in _frames(cfg, cables, first_seed,
                                                               scenes == "varied"):
        det = WireDetector.from_config(cable_cfg, recipe,
                                       colors=ColorTable.from_recipe(recipe))
        est = TipEstimator.from_config(cfg, len(recipe.wires))
        for _ in range(repeats):
            t0 = time.perf_counter()
            tips = det.detect(f.image)
            reacq.append((time.perf_counter() - t0) * 1e3)
        for i, (tp, (u, v), hidden) in enumerate(zip(tips, f.truth.tips_px, f.truth.covered,
                                                     strict=True)):
            e = math.hypot(tp.x - u, tp.y - v) if tp.visible else math.inf
            sure = tp.visible and tp.confidence >= cfg.vision.min_confidence
            if sure and e > WRONG_PX:
                wrong.append({"seed": seed, "lighting": k_light,
                              "wire": tp.color, "error_px": round(e, 1),
                              "confidence": round(tp.confidence, 2)})
            if hidden:
                covered_conf.append(tp.confidence)
                continue
            errs.append(e)
            clear_low += tp.confidence < LOW_CONFIDENCE
            if sure:
                sure_errs.append(e)
            by_light.setdefault(k_light, []).append(e)
            for kind in _scene_kinds(style, i):
                by_kind.setdefault(kind, []).append(e)
        tips = _tracking_pass(det, est, f.truth.tips_px + 4.0, f.image, repeats, track,
                              latency)
        track_errs += [math.hypot(tp.x - u, tp.y - v) if tp.visible else math.inf
                       for tp, (u, v), hidden in zip(tips, f.truth.tips_px, f.truth.covered,
                                                     strict=True) if not hidden]
    e = np.array(errs)
    te = np.array(track_errs)
    found = np.isfinite(e)
    on_wire = e <= WRONG_PX

    def stats(a):
        return {"median": round(float(np.median(a)), 3),
                "p99": round(float(np.percentile(a, 99)), 3)}

    return {"bench": "vision", "frames": len(reacq) // repeats, "image": "1280x1024 BayerBG8",
            "scenes": scenes, "seeds": [first_seed, first_seed + cables - 1],
            "tracking_ms": stats(track), "reacquire_ms": stats(reacq),
            "latency_ms": {"p99": round(float(np.percentile(latency, 99)), 3),
                           "median": round(float(np.median(latency)), 3)},
            "tip_error_px": _error_stats(e),
            "found": f"{int(found.sum())}/{len(e)}",
            "colour_identity": f"{int(on_wire.sum())}/{len(e)}",
            "tracking_tip_error_px": {**_error_stats(te),
                                      "found": f"{int(np.isfinite(te).sum())}/{len(te)}"},
            "covered_tips": {"count": len(covered_conf),
                             "low_confidence": int(sum(c < LOW_CONFIDENCE
                                                       for c in covered_conf))},
            "clear_tips_low_confidence": clear_low,
            # what the estimator is given (vision.min_confidence and above)
            "confident_tip_error_px": {**_error_stats(np.array(sure_errs)),
                                       "over_3px": int(np.sum(np.array(sure_errs) > 3.0)),
                                       "tips": len(sure_errs)},
            "confident_wrong": {"count": len(wrong), "first": wrong[:10]},
            "tip_error_by_lighting": _per_group(by_light, "lighting",
                                                lambda k: LIGHTS[k] or {"nominal": True}),
            "tip_error_by_scene": _per_group(by_kind, "scene", lambda k: k)}


def _scene_kinds(style, i: int) -> list[str]:
    """What wire i's scene shows, for `tip_error_by_scene`."""
    cut, _angle = style.cut(i)
    kinds = [f"cut {cut}", "bare conductor" if style.copper(i) > 0 else "no conductor"]
    kinds += [f"with {d}" for d in style.names["distractors"]]
    kinds += ["dark fixture"] if style.names["dark_fixture"] else []
    return kinds + [f"{style.names['jaws']} jaws"]


def _tracking_pass(det, est, predicted, image, repeats: int, track_ms: list,
                   latency_ms: list) -> list:
    """`repeats` tracking passes around `predicted`, each timed alone and with the
    estimator's update (the frame → estimate latency); the last pass's tips. Each pass
    starts with nothing kept: the same frame again would reuse every window's tip
    (cellctl.vision.reuse), which is not what a tracking pass costs."""
    for k in range(repeats):
        det.forget()
        t0 = time.perf_counter()
        tips = det.detect(image, predicted=predicted)
        t1 = time.perf_counter()
        est.update(k / 60.0, [(tp.x, tp.y) if tp.visible else (math.nan, math.nan)
                              for tp in tips])
        t2 = time.perf_counter()
        track_ms.append((t1 - t0) * 1e3)
        latency_ms.append((t2 - t0) * 1e3)
    return tips


def _error_stats(e: np.ndarray) -> dict:
    """RMS and worst over the tips found (finite errors); NaN when none were."""
    ok = e[np.isfinite(e)] if len(e) else e
    if len(ok) == 0:
        return {"rms": math.nan, "max": math.nan}
    return {"rms": round(float(np.sqrt(np.mean(ok ** 2))), 3),
            "max": round(float(ok.max()), 3)}


def _per_group(groups: dict, key: str, names) -> list[dict]:
    out = []
    for k, v in sorted(groups.items()):
        st = _error_stats(np.array(v))
        out.append({key: names(k), "rms_px": st["rms"], "max_px": st["max"],
                    "over_3px": int(np.sum(np.array(v) > 3.0)), "wires": len(v)})
    return out


def render(res: dict) -> str:
    return "\n".join([
        f"vision bench: {res['frames']} rendered frames, {res['image']}, one core, "
        f"{res['scenes']} scenes, cables {res['seeds'][0]}-{res['seeds'][1]}",
        f"  tracking (windows)   median {res['tracking_ms']['median']:.2f} ms   "
        f"p99 {res['tracking_ms']['p99']:.2f} ms",
        f"  re-acquire (frame)   median {res['reacquire_ms']['median']:.2f} ms   "
        f"p99 {res['reacquire_ms']['p99']:.2f} ms",
        f"  frame → estimate     median {res['latency_ms']['median']:.2f} ms   "
        f"p99 {res['latency_ms']['p99']:.2f} ms",
        f"  tip error            rms {res['tip_error_px']['rms']:.2f} px   "
        f"max {res['tip_error_px']['max']:.2f} px   (found {res['found']}, "
        f"{res['clear_tips_low_confidence']} with confidence < {LOW_CONFIDENCE})",
        f"  colour identity      {res['colour_identity']} wires found on their own wire "
        f"(within {WRONG_PX:.0f} px)",
        f"  confident and wrong  {res['confident_wrong']['count']} tips at or above "
        f"vision.min_confidence more than {WRONG_PX:.0f} px off",
        f"  confident tips       rms {res['confident_tip_error_px']['rms']:.2f} px   "
        f"max {res['confident_tip_error_px']['max']:.2f} px   "
        f"({res['confident_tip_error_px']['over_3px']}/{res['confident_tip_error_px']['tips']}"
        f" over 3 px)",
        f"  tip error, tracking  rms {res['tracking_tip_error_px']['rms']:.2f} px   "
        f"max {res['tracking_tip_error_px']['max']:.2f} px   "
        f"(found {res['tracking_tip_error_px']['found']})",
        f"  tips under another wire: {res['covered_tips']['count']}, "
        f"{res['covered_tips']['low_confidence']} reported with confidence < {LOW_CONFIDENCE}",
        *[f"    {_light_name(r['lighting']):<34} rms {r['rms_px']:7.2f} px  max "
          f"{r['max_px']:7.2f} px  ({r['over_3px']}/{r['wires']} over 3 px)"
          for r in res["tip_error_by_lighting"]],
        *[f"    {r['scene']:<34} rms {r['rms_px']:7.2f} px  max "
          f"{r['max_px']:7.2f} px  ({r['over_3px']}/{r['wires']} over 3 px)"
          for r in res["tip_error_by_scene"]]])


def _light_name(d: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in d.items()) if d else "nominal"
