"""`cellctl` command line (docs/design.md 3.1)."""

from __future__ import annotations

import argparse
import json
import sys

from cellctl.config import DEFAULT_CONFIG, ConfigError, ignored_settings, load_config


def _cmd_config_check(args) -> int:
    try:
        cfg = load_config(args.path)
    except ConfigError as e:
        for loc, msg in e.problems:
            print(f"{e.source}: {loc}: {msg}" if loc else f"{e.source}: {msg}", file=sys.stderr)
        print(f"{args.path}: {len(e.problems)} problem(s)", file=sys.stderr)
        return 1
    recipe = cfg.load_recipe()
    problems = _file_and_driver_problems(cfg, recipe)
    for p in problems:
        print(f"{args.path}: {p}", file=sys.stderr)
    if problems:
        print(f"{args.path}: {len(problems)} problem(s)", file=sys.stderr)
        return 1
    for note in ignored_settings(cfg):
        print(f"{args.path}: note: {note}")
    print(f"{args.path}: ok (cell {cfg.cell.line}/{cfg.cell.name}, recipe {recipe.name}: "
          f"{', '.join(recipe.colors)})")
    return 0


def _file_and_driver_problems(cfg, recipe) -> list[str]:
    """What `load_config` does not open: the colour file, and each chosen driver built
    from its options (constructors check options and files; nothing is connected)."""
    from pathlib import Path

    from cellctl.errors import CellctlError

    out = []
    if cfg.vision.colors_file:
        from cellctl.vision.colors import ColorTable

        path = Path(cfg.source_dir) / cfg.vision.colors_file
        try:
            ColorTable.load(str(path), recipe)
        except (CellctlError, OSError, ValueError) as e:
            out.append(f"vision.colors_file: {e}")
    if not cfg.drivers.simulated:
        from cellctl.runtime.control_process import make_driver

        for kind in ("motion", "gripper", "camera"):
            choice = getattr(cfg.drivers, kind)
            try:
                make_driver(kind, choice, cfg.source_dir)
            except CellctlError as e:
                out.append(f"drivers.{kind} ({choice.name}): {e}")
            except TypeError as e:
                out.append(f"drivers.{kind} ({choice.name}): {e}")
    return out


def _count(lo: int, hi: int):
    """An argparse type: a whole number in [lo, hi], named in the error."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{v} is outside {lo}..{hi}")
        return v
    return parse


def _positive_mm(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of mm") from None
    if not (v > 0 and v < 1000):
        raise argparse.ArgumentTypeError(f"{v:g} mm: a square is more than 0 and under 1 m")
    return v


def _seconds(lo: float, hi: float):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{v:g} s is outside {lo:g}..{hi:g} s")
        return v
    return parse


def _cmd_bench(args) -> int:
    import os

    if args.what == "cycle" and args.jobs > (os.cpu_count() or 1) and not args.force_jobs:
        print(f"cellctl bench cycle: --jobs {args.jobs} is more than the {os.cpu_count()} "
              "CPUs (the figures would measure the machine's overload); --force-jobs to "
              "insist", file=sys.stderr)
        return 2
    cfg = load_config(args.config)
    if args.what == "controller":
        from cellctl.bench import controller as b

        res = b.run(cfg, steps=args.steps)
    elif args.what == "vision":
        from cellctl.bench import vision as b

        res = b.run(cfg, cables=args.cables, first_seed=args.first_seed,
                    scenes=args.scenes)
    elif args.what == "cycle":
        from cellctl.bench import cycle as b

        res = b.run(args.config, recipe=args.recipe or cfg.recipe, seeds=args.seeds,
                    scenario=args.scenario, jobs=args.jobs, vision=args.vision,
                    first_seed=args.first_seed, scenes=args.scenes)
    elif args.what == "service":
        from cellctl.bench import service as b

        res = b.run(args.config, cables=args.cables, rate_hz=args.rate, window_s=args.window_s)
    else:
        from cellctl.bench import loop as b

        res = (b.run_hil(None if args.config == str(DEFAULT_CONFIG) else args.config)
               if args.hil else b.run(args.config, duration_s=args.duration))
    print(json.dumps(res) if args.json else b.render(res))
    return 0


def _cmd_sim(args) -> int:
    args.vision_given = args.vision is not None
    if args.vision is None:
        args.vision = "pipeline" if args.hil else "truth"
    try:
        from cellctl.simrun import main as sim_main
    except ImportError as e:
        print(f"cellctl sim: the simulated cell is not available: {e}", file=sys.stderr)
        return 2
    return sim_main(args)


def _cmd_run(args) -> int:
    from cellctl.api.auth import TokenError, load_tokens_file
    from cellctl.api.context import ServiceSettings
    from cellctl.api.server import serve
    from cellctl.config import ConfigError, load_config
    from cellctl.runtime.service import print_line

    if args.cables is not None and args.cables < 1:
        print("cellctl run: --cables must be at least 1", file=sys.stderr)
        return 2
    try:
        cfg = load_config(args.config)
        tokens = dict(cfg.api.tokens)
        tokens_file = args.tokens_file or cfg.api.tokens_file
        if tokens_file:
            from pathlib import Path

            tf = Path(tokens_file)
            if not tf.is_absolute() and not args.tokens_file:
                tf = Path(cfg.source_dir) / tf
            tokens.update(load_tokens_file(tf))
    except (ConfigError, TokenError) as e:
        print(f"cellctl run: {e}", file=sys.stderr)
        return 1
    s = ServiceSettings(config_path=args.config, data_dir=args.data_dir,
                        first_seed=args.first_seed, tokens=tokens, auto_cables=args.cables,
                        log=print_line)
    summary: dict = {}
    rc = serve(s, args.host or cfg.api.host, args.port or cfg.api.port, summary)
    print_line({"event": "stopped", **summary, "exit_code": rc})
    return rc


def _cmd_tokens(args) -> int:
    from cellctl.api.auth import write_tokens_file

    try:
        write_tokens_file(args.path)
    except FileExistsError:
        print(f"cellctl tokens: {args.path} exists (kept as it is)", file=sys.stderr)
        return 0 if args.keep else 1
    except OSError as e:
        print(f"cellctl tokens: {args.path}: {e.strerror}", file=sys.stderr)
        return 1
    print(f"cellctl tokens: wrote a token per role to {args.path} (mode 600)", file=sys.stderr)
    return 0


def _cmd_calibrate(args) -> int:
    import cv2

    from cellctl import calibration as cal

    try:
        if args.calibrate_cmd == "intrinsics":
            try:
                cols, rows = (int(v) for v in args.board.lower().split("x"))
            except ValueError:
                print(f"--board {args.board!r}: expected COLSxROWS inner corners, e.g. 9x6",
                      file=sys.stderr)
                return 1
            images = []
            for p in args.images:
                img = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
                if img is None:
                    raise cal.CalibrationError(f"{p}: cannot read an image")
                images.append(img)
            res = cal.calibrate_intrinsics(images, (cols, rows), args.square_mm / 1000.0)
        else:
            cfg = load_config(args.config)
            q, uv = cal.read_samples(args.samples)
            res = cal.calibrate_handeye(cfg, q, uv)
    except cal.CalibrationError as e:
        print(f"cellctl calibrate {args.calibrate_cmd}: {e}", file=sys.stderr)
        return 1
    cal.write(args.output, res, f"cellctl calibrate {args.calibrate_cmd}")
    print(f"{args.output}: reprojection RMS {res['reprojection_rms_px']:.3f} px; name it in "
          f"the config as camera.calibration_file")
    return 0


def _vision(name: str, args) -> int:
    from cellctl.vision import cli as vcli

    return getattr(vcli, name)(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cellctl", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    _add_config(sub)
    _add_bench(sub)
    _add_vision(sub)
    _add_calibrate(sub)
    _add_run(sub)
    _add_sim(sub)
    return p


def _add_config(sub) -> None:
    """`cellctl config`: the config tools."""
    c = sub.add_parser("config", help="configuration tools")
    csub = c.add_subparsers(dest="config_cmd", required=True)
    chk = csub.add_parser("check", help="validate a config file; exit 1 naming every problem")
    chk.add_argument("path", help="the config file (its recipe is checked too)")
    chk.set_defaults(func=_cmd_config_check)


def _add_bench(sub) -> None:
    """`cellctl bench`: the benchmarks, each verb with its own options."""
    b = sub.add_parser("bench", help="benchmarks (print figures, never pass/fail)")
    bsub = b.add_subparsers(dest="what", required=True,
                            metavar="{controller,vision,loop,cycle,service}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--config", default=str(DEFAULT_CONFIG), help="cell config")
    common.add_argument("--json", action="store_true", help="one JSON object")
    bc = bsub.add_parser("controller", parents=[common],
                         help="time per TwoLevelController.step() with 4 and 8 wires")
    bc.add_argument("--steps", type=_count(1000, 10_000_000), default=100_000,
                    help="steps per recipe (1000..10^7)")
    bv = bsub.add_parser("vision", parents=[common], help="the detector on rendered frames")
    bv.add_argument("--cables", type=_count(1, 1000), default=10,
                    help="cables, each in six lightings (1..1000)")
    bv.add_argument("--first-seed", type=int, default=1000,
                    help="the first cable (the detector was tuned on 0-19)")
    bv.add_argument("--scenes", choices=["varied", "classic"], default="varied",
                    help="a line's variety of cut ends, materials, distractors and lenses, "
                    "or the renderer's plain look")
    bl = bsub.add_parser("loop", parents=[common],
                         help="the 1 kHz loop under the simulated service, and a C loop")
    bl.add_argument("--duration", type=_seconds(1.0, 3600.0), default=10.0,
                    help="seconds for the Python loop, and as many for the C loop (1..3600)")
    bl.add_argument("--hil", action="store_true",
                    help="over HIL (config/hil.yaml unless --config): the service's loop with "
                    "the device drivers for one exp1 cable, and the C loop beside it on "
                    "the same core")
    by = bsub.add_parser("cycle", parents=[common], help="the closed loop over many seeds")
    by.add_argument("--seeds", type=_count(1, 1_000_000), default=200,
                    help="cables (seeds) to run")
    by.add_argument("--first-seed", type=int, default=0, help="the first seed")
    by.add_argument("--recipe", default=None, help="recipe (default: the config's)")
    by.add_argument("--scenario", default="random", choices=["exp1", "exp2", "exp3", "random"],
                    help="the scenario of every seed")
    by.add_argument("--jobs", type=_count(1, 256), default=1,
                    help="worker processes (at most the CPUs unless --force-jobs)")
    by.add_argument("--force-jobs", action="store_true", help="allow more jobs than CPUs")
    by.add_argument("--vision", default="truth", choices=["truth", "pipeline"],
                    help="the simulator's tips, or rendered frames through the detector")
    by.add_argument("--scenes", default=None, choices=["classic", "varied"],
                    help="how a random cable is drawn for --vision pipeline (default: the "
                    "config's sim.scenes): the plain look, or a line's variety")
    bs = bsub.add_parser("service", parents=[common],
                         help="cellctl run as the line sees it: cables/h, REST latency under "
                         "load, the loop's lateness, Zenoh latency")
    bs.add_argument("--cables", type=_count(1, 100_000), default=200,
                    help="cables in the order (1..100000)")
    bs.add_argument("--rate", type=_seconds(0.0, 5000.0), default=200.0,
                    help="REST requests per second from the second process (0: none)")
    bs.add_argument("--window-s", type=_seconds(2.0, 600.0), default=30.0,
                    help="length of each window with and without REST load")
    b.set_defaults(func=_cmd_bench)


def _add_vision(sub) -> None:
    """`cellctl vision`: vision detect and teach."""
    v = sub.add_parser("vision", help="wire-tip detection in image files, colour teach-in")
    vsub = v.add_subparsers(dest="vision_cmd", required=True)
    d = vsub.add_parser("detect", help="wire tips in image files (docs/design.md 3.3)")
    d.add_argument("images", nargs="+", metavar="IMAGE",
                   help="8-bit BGR PNG/JPEG files, or raw Bayer PNGs with --bayer")
    d.add_argument("--config", default=str(DEFAULT_CONFIG), help="cell config")
    d.add_argument("--recipe", default=None, help="recipe (default: the config's)")
    d.add_argument("--colors", default=None, help="taught colours (cellctl vision teach)")
    d.add_argument("--bayer", choices=["BG", "RG", "GB", "GR"], default=None,
                   help="the images are single-channel raw Bayer (GenICam pattern name)")
    d.add_argument("--json", action="store_true",
                   help="one JSON object per image (docs/design.md 3.3)")
    d.add_argument("--tool-px", default=None, metavar="X,Y[,closed]",
                   help="the gripper is in view at this image point: masked as the loop "
                   "masks it (a wire under open jaws is not visible); `closed`: the jaws are "
                   "shut on the wire whose end lies nearest, reported at the grasp point")
    d.set_defaults(func=lambda a: _vision("cmd_detect", a))
    t = vsub.add_parser("teach", help="teach wire colours from points an operator clicked")
    t.add_argument("image", metavar="IMAGE", help="one frame of the batch's cable")
    t.add_argument("--recipe", required=True, help="the recipe whose colours are taught")
    t.add_argument("--at", action="append", required=True, metavar="COLOR=X,Y",
                   help="a point on that colour's insulation, in pixels (repeat per colour)")
    t.add_argument("-o", "--output", required=True, metavar="FILE",
                   help="the colour file to write (vision.colors_file)")
    t.add_argument("--config", default=str(DEFAULT_CONFIG), help="cell config")
    t.add_argument("--bayer", choices=["BG", "RG", "GB", "GR"], default=None,
                   help="the image is single-channel raw Bayer (GenICam pattern name)")
    t.set_defaults(func=lambda a: _vision("cmd_teach", a))


def _add_calibrate(sub) -> None:
    """`cellctl calibrate`: camera intrinsics and hand-eye."""
    cal = sub.add_parser("calibrate", help="camera intrinsics and camera-robot pose")
    csub2 = cal.add_subparsers(dest="calibrate_cmd", required=True)
    ci = csub2.add_parser("intrinsics", help="from checkerboard images (OpenCV)")
    ci.add_argument("images", nargs="+", metavar="IMAGE",
                    help="checkerboard views (at least 3 with the board found)")
    ci.add_argument("--board", default="9x6", help="inner corners, COLSxROWS")
    ci.add_argument("--square-mm", type=_positive_mm, required=True,
                    help="the board's square size in mm (> 0)")
    ci.add_argument("-o", "--output", required=True,
                    help="the calibration file to write (camera.calibration_file)")
    ci.set_defaults(func=_cmd_calibrate)
    ch = csub2.add_parser("handeye", help="camera pose from gripper poses and image points")
    ch.add_argument("samples", help="CSV: q0_rad,q1_rad,q2_m,u_px,v_px per sample")
    ch.add_argument("--config", default=str(DEFAULT_CONFIG),
                    help="cell config (the robot model and the camera intrinsics)")
    ch.add_argument("-o", "--output", required=True,
                    help="the calibration file to write (camera.calibration_file)")
    ch.set_defaults(func=_cmd_calibrate)


def _add_run(sub) -> None:
    """`cellctl run`: the service, and its tokens file."""
    r = sub.add_parser("run", help="the long-running cell service: control and vision "
                       "processes, REST for the MES and the soldering machine, Zenoh "
                       "telemetry, records (docs/service.md)")
    r.add_argument("--config", default=str(DEFAULT_CONFIG),
                   help="cell config (default: the embedded simulated cell)")
    r.add_argument("--cables", type=int, default=None,
                   help="produce one order of N cables at once, then exit (default: wait "
                   "for the MES; run until SIGTERM/SIGINT)")
    r.add_argument("--first-seed", type=int, default=None,
                   help="simulated cell: the first cable's seed (default: random, logged)")
    r.add_argument("--data-dir", default="cellctl-data",
                   help="records (cellctl.sqlite3) and fault flight recorders")
    r.add_argument("--tokens-file", default=None,
                   help="API tokens, `role=token` lines (default: the config's api.tokens_file)")
    r.add_argument("--host", default=None, help="REST bind address (default: the config's)")
    r.add_argument("--port", type=_count(1, 65535), default=None,
                   help="REST port (default: the config's)")
    r.set_defaults(func=_cmd_run)

    t = sub.add_parser("tokens", help="write a new API tokens file (a random token per role)")
    t.add_argument("path", help="the file to write (mode 600); an existing one is never replaced")
    t.add_argument("--keep", action="store_true",
                   help="exit 0 when the file already exists (make run)")
    t.set_defaults(func=_cmd_tokens)


def _add_sim(sub) -> None:
    """`cellctl sim`: one closed-loop run."""
    s = sub.add_parser("sim", help="one closed-loop run of the simulated cell")
    s.add_argument("scenario", choices=["exp1", "exp2", "exp3", "random"],
                   help="exp1-3: the paper's experiments; random: a cable from the seed")
    s.add_argument("--config", default=str(DEFAULT_CONFIG), help="cell config")
    s.add_argument("--recipe", default=None, help="recipe (default: the config's)")
    s.add_argument("--seed", type=int, default=0, help="the cable's seed (layout, disturbances)")
    s.add_argument("--vision", choices=["pipeline", "truth"], default=None,
                   help="truth: the simulator's tips at the camera's rate; pipeline: rendered "
                   "frames through the detector (default truth; --hil always pipeline)")
    s.add_argument("--realtime", action="store_true", help="pace the run to the wall clock")
    s.add_argument("--hil", action="store_true",
                   help="over hardware-in-the-loop: the simulated cell served as CANopen "
                   "devices and a camera by a child process, run through the service's "
                   "device drivers (config/hil.yaml unless --config)")
    s.add_argument("--json", action="store_true", help="print one JSON object (docs/design.md 3.2)")
    s.add_argument("--plot", metavar="PNG", help="plot the errors (the paper's Figs. 4/6) to PNG")
    s.add_argument("--record", metavar="FILE", help="write the run's trace as .npz")
    s.set_defaults(func=_cmd_sim)

def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as e:
        print(str(e), file=sys.stderr)
        return 1
    except BrokenPipeError:  # `cellctl sim exp1 | head`: the reader left, not an error
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
