"""`cellctl` command line (docs/design.md 3.1)."""

from __future__ import annotations

import argparse
import json
import sys

from cellctl.config import DEFAULT_CONFIG, ConfigError, load_config


def _cmd_config_check(args) -> int:
    try:
        cfg = load_config(args.path)
    except ConfigError as e:
        for loc, msg in e.problems:
            print(f"{e.source}: {loc}: {msg}" if loc else f"{e.source}: {msg}", file=sys.stderr)
        print(f"{args.path}: {len(e.problems)} problem(s)", file=sys.stderr)
        return 1
    recipe = cfg.load_recipe()
    print(f"{args.path}: ok (cell {cfg.cell.line}/{cfg.cell.name}, recipe {recipe.name}: "
          f"{', '.join(recipe.colors)})")
    return 0


def _cmd_bench(args) -> int:
    cfg = load_config(args.config)
    if args.what == "controller":
        from cellctl.bench import controller as b

        res = b.run(cfg, steps=args.steps)
    elif args.what == "vision":
        from cellctl.bench import vision as b

        res = b.run(cfg, cables=args.cables)
    elif args.what == "cycle":
        from cellctl.bench import cycle as b

        res = b.run(args.config, recipe=args.recipe or cfg.recipe, seeds=args.seeds,
                    scenario=args.scenario, jobs=args.jobs, vision=args.vision,
                    first_seed=args.first_seed)
    else:
        from cellctl.bench import loop as b

        res = b.run(args.config, duration_s=args.duration)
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
    from cellctl.runtime.service import ServiceOptions, run_service

    if args.cables is not None and args.cables < 1:
        print("cellctl run: --cables must be at least 1", file=sys.stderr)
        return 2
    return run_service(ServiceOptions(config_path=args.config, cables=args.cables,
                                      first_seed=args.first_seed, data_dir=args.data_dir))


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

    c = sub.add_parser("config", help="configuration tools")
    csub = c.add_subparsers(dest="config_cmd", required=True)
    chk = csub.add_parser("check", help="validate a config file; exit 1 naming every problem")
    chk.add_argument("path")
    chk.set_defaults(func=_cmd_config_check)

    b = sub.add_parser("bench", help="benchmarks (print figures, never pass/fail)")
    b.add_argument("what", choices=["controller", "vision", "loop", "cycle"])
    b.add_argument("--config", default=str(DEFAULT_CONFIG))
    b.add_argument("--json", action="store_true")
    b.add_argument("--steps", type=int, default=100_000, help="controller: steps per recipe")
    b.add_argument("--seeds", type=int, default=200, help="cycle: cables (seeds) to run")
    b.add_argument("--first-seed", type=int, default=0, help="cycle: the first seed")
    b.add_argument("--recipe", default=None, help="cycle: recipe (default: the config's)")
    b.add_argument("--scenario", default="random", choices=["exp1", "exp2", "exp3", "random"])
    b.add_argument("--jobs", type=int, default=1, help="cycle: worker processes")
    b.add_argument("--vision", default="truth", choices=["truth", "pipeline"],
                   help="cycle: the simulator's tips, or rendered frames through the detector")
    b.add_argument("--cables", type=int, default=10, help="vision: cables (x 6 lightings)")
    b.add_argument("--duration", type=float, default=10.0,
                   help="loop: seconds for the Python loop, and as many for the C loop")
    b.set_defaults(func=_cmd_bench)

    v = sub.add_parser("vision", help="wire-tip detection in image files, colour teach-in")
    vsub = v.add_subparsers(dest="vision_cmd", required=True)
    d = vsub.add_parser("detect", help="wire tips in image files (docs/design.md 3.3)")
    d.add_argument("images", nargs="+", metavar="IMAGE")
    d.add_argument("--config", default=str(DEFAULT_CONFIG))
    d.add_argument("--recipe", default=None)
    d.add_argument("--colors", default=None, help="taught colours (cellctl vision teach)")
    d.add_argument("--bayer", choices=["BG", "RG", "GB", "GR"], default=None,
                   help="the images are single-channel raw Bayer (GenICam pattern name)")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=lambda a: _vision("cmd_detect", a))
    t = vsub.add_parser("teach", help="teach wire colours from points an operator clicked")
    t.add_argument("image", metavar="IMAGE")
    t.add_argument("--recipe", required=True)
    t.add_argument("--at", action="append", required=True, metavar="COLOR=X,Y")
    t.add_argument("-o", "--output", required=True, metavar="FILE")
    t.add_argument("--config", default=str(DEFAULT_CONFIG))
    t.add_argument("--bayer", choices=["BG", "RG", "GB", "GR"], default=None)
    t.set_defaults(func=lambda a: _vision("cmd_teach", a))

    cal = sub.add_parser("calibrate", help="camera intrinsics and camera-robot pose")
    csub2 = cal.add_subparsers(dest="calibrate_cmd", required=True)
    ci = csub2.add_parser("intrinsics", help="from checkerboard images (OpenCV)")
    ci.add_argument("images", nargs="+", metavar="IMAGE")
    ci.add_argument("--board", default="9x6", help="inner corners, COLSxROWS")
    ci.add_argument("--square-mm", type=float, required=True)
    ci.add_argument("-o", "--output", required=True)
    ci.set_defaults(func=_cmd_calibrate)
    ch = csub2.add_parser("handeye", help="camera pose from gripper poses and image points")
    ch.add_argument("samples", help="CSV: q0_rad,q1_rad,q2_m,u_px,v_px per sample")
    ch.add_argument("--config", default=str(DEFAULT_CONFIG))
    ch.add_argument("-o", "--output", required=True)
    ch.set_defaults(func=_cmd_calibrate)

    r = sub.add_parser("run", help="the long-running cell service (control and vision "
                       "processes, production cable after cable)")
    r.add_argument("--config", default=str(DEFAULT_CONFIG),
                   help="cell config (default: the embedded simulated cell)")
    r.add_argument("--cables", type=int, default=None,
                   help="stop after N cables (default: run until SIGTERM/SIGINT)")
    r.add_argument("--first-seed", type=int, default=None,
                   help="simulated cell: the first cable's seed (default: random, logged)")
    r.add_argument("--data-dir", default="cellctl-data",
                   help="where fault flight recorders are written")
    r.set_defaults(func=_cmd_run)

    s = sub.add_parser("sim", help="one closed-loop run of the simulated cell")
    s.add_argument("scenario", choices=["exp1", "exp2", "exp3", "random"])
    s.add_argument("--config", default=str(DEFAULT_CONFIG))
    s.add_argument("--recipe", default=None)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--vision", choices=["pipeline", "truth"], default=None,
                   help="truth: the simulator's tips at the camera's rate; pipeline: rendered "
                   "frames through the detector (default truth; --hil always pipeline)")
    s.add_argument("--realtime", action="store_true", help="pace the run to the wall clock")
    s.add_argument("--hil", action="store_true",
                   help="over hardware-in-the-loop: the simulated cell served as CANopen "
                   "devices and a camera by a child process, run through the service's "
                   "device drivers (config/hil.yaml unless --config)")
    s.add_argument("--json", action="store_true")
    s.add_argument("--plot", metavar="PNG")
    s.add_argument("--record", metavar="FILE")
    s.set_defaults(func=_cmd_sim)
    return p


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
