"""`cellctl vision detect` and `cellctl vision teach` (docs/design.md 3.1, 3.3)."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from cellctl.config import CellConfig, Recipe, load_config
from cellctl.vision.bayer import ImageFormatError, pattern_name
from cellctl.vision.colors import ColorTable, ColorTableError
from cellctl.vision.pipeline import WireDetector


def read_image(path: str, bayer: str | None, expect: tuple[int, int] | None = None
               ) -> np.ndarray:
    """An 8-bit BGR PNG/JPEG, or with `bayer` a single-channel raw Bayer PNG; with
    `expect` (width, height) it must be the camera's full frame."""
    if not Path(path).is_file():
        raise ImageFormatError(f"{path}: no such file")
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ImageFormatError(f"{path}: cannot read an image (missing, or not PNG/JPEG)")
    if img.dtype != np.uint8:
        raise ImageFormatError(f"{path}: {img.dtype} pixels; expected 8-bit")
    if bayer and img.ndim != 2:
        raise ImageFormatError(f"{path}: {img.shape[2]} channels; a raw Bayer image "
                               f"(--bayer {bayer}) has one")
    if not bayer:
        if img.ndim == 2:
            raise ImageFormatError(f"{path}: a single-channel image; for a raw camera "
                                   f"frame say its pattern with --bayer BG|RG|GB|GR")
        if img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
        elif img.shape[2] != 3:
            raise ImageFormatError(f"{path}: {img.shape[2]} channels; expected BGR (3)")
    h, w = img.shape[:2]
    if bayer and (h % 2 or w % 2):
        raise ImageFormatError(f"{path}: {w}x{h}: a Bayer frame has an even width and "
                               "height (whole 2x2 cells)")
    if expect is not None and (w, h) != tuple(expect):
        raise ImageFormatError(f"{path}: {w}x{h} px, but the camera gives {expect[0]}x"
                               f"{expect[1]} (camera.width_px, camera.height_px): the groove "
                               "map and the calibration are in its pixels")
    return img


def make_detector(cfg: CellConfig, recipe: Recipe, colors_file: str | None,
                  bayer: str | None) -> WireDetector:
    path = colors_file or cfg.vision.colors_file
    if path:
        p = Path(path)
        if not p.is_absolute() and not p.exists():
            p = Path(cfg.source_dir) / p
        colors = ColorTable.load(p, recipe)
    else:
        colors = ColorTable.from_recipe(recipe)
    fmt = pattern_name(bayer) if bayer else "BGR8"
    return WireDetector.from_config(cfg, recipe, colors=colors, pixel_format=fmt)


def cmd_detect(args) -> int:
    cfg = load_config(args.config)
    recipe = cfg.load_recipe(args.recipe)
    try:
        det = make_detector(cfg, recipe, args.colors, args.bayer)
    except (ColorTableError, ImageFormatError) as e:
        print(f"cellctl vision detect: {e}", file=sys.stderr)
        return 1
    try:
        tool = parse_tool(args.tool_px)
    except ValueError as e:
        print(f"cellctl vision detect: {e}", file=sys.stderr)
        return 2
    failed = 0
    frame = (cfg.camera.width_px, cfg.camera.height_px)
    for path in args.images:
        try:
            img = read_image(path, args.bayer, frame)
            t0 = time.perf_counter()
            tips = detect_with_tool(det, img, tool)
            ms = (time.perf_counter() - t0) * 1e3
        except ImageFormatError as e:
            print(f"cellctl vision detect: {e}", file=sys.stderr)
            failed += 1
            continue
        except (ValueError, cv2.error) as e:      # the others are still processed
            print(f"cellctl vision detect: {path}: cannot be processed: {e}", file=sys.stderr)
            failed += 1
            continue
        if args.json:
            print(json.dumps({"image": path, "wires": [t.as_json() for t in tips],
                              "elapsed_ms": round(ms, 2)}))
        else:
            print(f"{path}  ({ms:.1f} ms)")
            for t in tips:
                where = f"({t.x:7.1f}, {t.y:7.1f})" if t.visible else "   not visible    "
                print(f"  {t.color:<14} {where}  confidence {t.confidence:.2f}")
    return 1 if failed else 0


def parse_tool(text: str | None) -> tuple[float, float, bool] | None:
    """`--tool-px X,Y[,closed]` → (x, y, closed)."""
    if text is None:
        return None
    parts = [s.strip() for s in text.split(",")]
    try:
        if len(parts) not in (2, 3) or (len(parts) == 3 and parts[2] != "closed"):
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError
    except ValueError:
        raise ValueError(f"--tool-px {text!r}: expected X,Y or X,Y,closed (pixels), e.g. "
                         "--tool-px 531,535,closed") from None
    return x, y, len(parts) == 3


def detect_with_tool(det, img, tool: tuple[float, float, bool] | None):
    """Tips with the gripper masked at `tool`, as the loop reads a frame. Shut jaws hold
    the wire whose end, seen without the mask, lies nearest the tool point."""
    if tool is None:
        return det.detect(img)
    x, y, closed = tool
    held = None
    if closed:
        free = det.detect(img)
        d = [math.hypot(t.x - x, t.y - y) if t.visible else math.inf for t in free]
        if min(d) < math.inf:
            held = d.index(min(d))
    return det.detect(img, gripper_px=(x, y), held=held)


def parse_at(items: list[str]) -> dict[str, tuple[float, float]]:
    points = {}
    for item in items:
        name, sep, xy = item.partition("=")
        try:
            if not sep:
                raise ValueError
            x, y = (float(v) for v in xy.split(","))
        except ValueError:
            raise ColorTableError(f"--at {item!r}: expected COLOR=X,Y (pixels), "
                                  f"e.g. --at red=531,535") from None
        if name in points:
            raise ColorTableError(f"--at names {name} twice")
        points[name] = (x, y)
    return points


def cmd_teach(args) -> int:
    cfg = load_config(args.config)
    recipe = cfg.load_recipe(args.recipe)
    try:
        points = parse_at(args.at)
        img = read_image(args.image, args.bayer)
        det = make_detector(cfg, recipe, None, args.bayer)
        table = ColorTable.teach(det.lab_image(img), recipe, points)
    except (ColorTableError, ImageFormatError) as e:
        print(f"cellctl vision teach: {e}", file=sys.stderr)
        return 1
    table.save(args.output)
    print(f"{args.output}: {len(table.wires)} wire colours of recipe {recipe.name} taught "
          f"from {args.image}" + (" (+ sheath)" if "sheath" in points else ""))
    return 0
