"""`cellctl bench vision`: the wire-tip detector on rendered 1280×1024 BayerBG8 frames.

Frames come from the simulated camera over random cables and lighting (±30 %
exposure, white-balance shifts, more noise and blur). Per frame: a whole-frame
re-acquire, a tracking pass (windows around tips predicted 4 px off), and the
latency from the frame's arrival to the estimator's updated value (tracking pass +
estimator update). Tip error is against the renderer's ground truth, for both
passes; a tip the renderer drew under another wire has no true position to be seen
at and is counted apart: it should come with a low confidence.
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
LIGHTS = [dict(), dict(gain=0.7), dict(gain=1.3), dict(white_balance=(1.2, 1.0, 0.85)),
          dict(white_balance=(0.85, 1.0, 1.2), gain=1.15), dict(noise_dn=3.0, blur_px=1.2)]


def _frames(cfg: CellConfig, n_cables: int):
    from sim_backend.render import CameraRenderer, Lighting
    from sim_backend.scenarios import build
    from sim_backend.world import SimWorld

    recipe = cfg.load_recipe()
    for seed in range(n_cables):
        layout = build("random", cfg, recipe, seed).layout
        world = SimWorld(cfg, recipe, layout, seed=seed)
        for k, light in enumerate(LIGHTS):
            r = CameraRenderer(cfg, recipe, layout, seed=100 * seed + k,
                               lighting=Lighting(**light))
            yield recipe, r.render(world, 0.0), k


def run(cfg: CellConfig, cables: int = 10, repeats: int = 5) -> dict:
    track, reacq, latency, errs, track_errs, sure_errs = [], [], [], [], [], []
    covered_conf, clear_low = [], 0
    by_light: dict[int, list] = {}
    for recipe, f, k_light in _frames(cfg, cables):
        det = WireDetector.from_config(cfg, recipe, colors=ColorTable.from_recipe(recipe))
        est = TipEstimator(len(recipe.wires), 1.0 / cfg.camera.fps)
        for _ in range(repeats):
            t0 = time.perf_counter()
            tips = det.detect(f.image)
            reacq.append((time.perf_counter() - t0) * 1e3)
        for tp, (u, v), hidden in zip(tips, f.truth.tips_px, f.truth.covered, strict=True):
            if hidden:
                covered_conf.append(tp.confidence)
                continue
            e = math.hypot(tp.x - u, tp.y - v) if tp.visible else math.inf
            errs.append(e)
            clear_low += tp.confidence < LOW_CONFIDENCE
            if tp.confidence >= cfg.vision.min_confidence:
                sure_errs.append(e)
            by_light.setdefault(k_light, []).append(e)
        predicted = f.truth.tips_px + 4.0
        for k in range(repeats):
            t0 = time.perf_counter()
            tips = det.detect(f.image, predicted=predicted)
            t1 = time.perf_counter()
            est.update(k / 60.0, [(tp.x, tp.y) if tp.visible else (math.nan, math.nan)
                                  for tp in tips])
            t2 = time.perf_counter()
            track.append((t1 - t0) * 1e3)
            latency.append((t2 - t0) * 1e3)
        track_errs += [math.hypot(tp.x - u, tp.y - v) if tp.visible else math.inf
                       for tp, (u, v), hidden in zip(tips, f.truth.tips_px, f.truth.covered,
                                                     strict=True) if not hidden]
    e = np.array(errs)
    te = np.array(track_errs)
    found = np.isfinite(e)

    def stats(a):
        return {"median": round(float(np.median(a)), 3),
                "p99": round(float(np.percentile(a, 99)), 3)}

    return {"bench": "vision", "frames": len(reacq) // repeats, "image": "1280x1024 BayerBG8",
            "tracking_ms": stats(track), "reacquire_ms": stats(reacq),
            "latency_ms": {"p99": round(float(np.percentile(latency, 99)), 3),
                           "median": round(float(np.median(latency)), 3)},
            "tip_error_px": {"rms": round(float(np.sqrt(np.mean(e[found] ** 2))), 3),
                             "max": round(float(e[found].max()), 3)},
            "found": f"{int(found.sum())}/{len(e)}",
            "tracking_tip_error_px": {
                "rms": round(float(np.sqrt(np.mean(te[np.isfinite(te)] ** 2))), 3),
                "max": round(float(te[np.isfinite(te)].max()), 3),
                "found": f"{int(np.isfinite(te).sum())}/{len(te)}"},
            "covered_tips": {"count": len(covered_conf),
                             "low_confidence": int(sum(c < LOW_CONFIDENCE
                                                       for c in covered_conf))},
            "clear_tips_low_confidence": clear_low,
            # what the estimator is given (vision.min_confidence and above)
            "confident_tip_error_px": {
                "rms": round(float(np.sqrt(np.mean(np.square(sure_errs)))), 3),
                "max": round(float(np.max(sure_errs)), 3),
                "over_3px": int(np.sum(np.array(sure_errs) > 3.0)),
                "tips": len(sure_errs)},
            "tip_error_by_lighting": [
                {"lighting": LIGHTS[k] or {"nominal": True},
                 "rms_px": round(float(np.sqrt(np.mean(np.array(v)[np.isfinite(v)] ** 2))), 3),
                 "max_px": round(float(np.max(v)), 3),
                 "over_3px": int(np.sum(np.array(v) > 3.0)), "wires": len(v)}
                for k, v in sorted(by_light.items())]}


def render(res: dict) -> str:
    return "\n".join([
        f"vision bench: {res['frames']} rendered frames, {res['image']}, one core",
        f"  tracking (windows)   median {res['tracking_ms']['median']:.2f} ms   "
        f"p99 {res['tracking_ms']['p99']:.2f} ms",
        f"  re-acquire (frame)   median {res['reacquire_ms']['median']:.2f} ms   "
        f"p99 {res['reacquire_ms']['p99']:.2f} ms",
        f"  frame → estimate     median {res['latency_ms']['median']:.2f} ms   "
        f"p99 {res['latency_ms']['p99']:.2f} ms",
        f"  tip error            rms {res['tip_error_px']['rms']:.2f} px   "
        f"max {res['tip_error_px']['max']:.2f} px   (found {res['found']}, "
        f"{res['clear_tips_low_confidence']} with confidence < {LOW_CONFIDENCE})",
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
          for r in res["tip_error_by_lighting"]]])


def _light_name(d: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in d.items()) if d else "nominal"
