"""Camera drivers: registry, lifecycle, file replay, and pylon against its emulator."""

import os
import subprocess
import sys
import textwrap

import cv2
import numpy as np
import pytest

from drivers import registry
from drivers.base import State
from drivers.errors import DriverConfigError, DriverNotAvailable, DriverStateError


def test_registry_is_lazy_and_names_what_it_knows():
    assert {"pylon", "file", "sim"} <= set(registry.available("camera"))
    with pytest.raises(DriverNotAvailable, match=r"known: file, pylon, shm, sim"):
        registry.driver_class("camera", "gige-magic")
    with pytest.raises(DriverConfigError, match=r"camera driver 'file' has no option "
                                                r"exposure_ms \(options: path, fps"):
        registry.make("camera", "file", path="x", exposure_ms=3)


def test_missing_pypylon_fails_only_when_pylon_is_chosen(root):
    code = textwrap.dedent("""
        import sys
        sys.modules["pypylon"] = None          # as on a machine without the SDK
        from drivers import registry
        from drivers.errors import DriverNotAvailable
        cam = registry.make("camera", "pylon")  # importing the driver is fine
        assert sys.modules["pypylon"] is None   # ... and did not try the SDK yet
        try:
            cam.configure()
        except DriverNotAvailable as e:
            print("OK", e)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root)
    assert r.stdout.startswith("OK") and "pip install pypylon" in r.stdout, r.stderr


def test_file_camera_replays_a_folder_at_its_frame_rate(tmp_path):
    for k in range(3):
        cv2.imwrite(str(tmp_path / f"f{k}.png"), np.full((8, 10), 10 * k, np.uint8))
    now = [100.0]
    cam = registry.make("camera", "file", path=str(tmp_path), fps=10.0, clock=lambda: now[0])
    with pytest.raises(DriverStateError):
        cam.latest()
    cam.configure()
    cam.activate()
    assert cam.state is State.ACTIVE
    assert cam.latest().image[0, 0] == 0 and cam.latest().id == 1
    now[0] += 0.15
    f = cam.latest()
    assert f.image[0, 0] == 10 and f.id == 2 and f.t == pytest.approx(100.1)
    now[0] += 0.2
    assert cam.latest().image[0, 0] == 0        # looped
    cam.cleanup()
    assert cam.state is State.UNCONFIGURED


def test_file_camera_errors_name_the_file(tmp_path):
    cv2.imwrite(str(tmp_path / "c.png"), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(DriverConfigError, match=r"c\.png has 3 channels"):
        registry.make("camera", "file", path=str(tmp_path)).configure()
    with pytest.raises(DriverConfigError, match="neither a folder nor a file"):
        registry.make("camera", "file", path=str(tmp_path / "nope")).configure()


EMU = textwrap.dedent("""
    import json, sys, numpy as np, cv2
    from drivers.camera_pylon import PylonCamera
    from drivers.errors import DriverConfigError, DeviceNotFound
    src = sys.argv[1]
    out = {}
    cam = PylonCamera(pixel_format="Mono8", frame_rate=60.0, exposure_us=5000.0,
                      roi={"Width": 1280, "Height": 1024}, image_files=src, emulation=True)
    cam.configure(); cam.activate()
    f = cam.wait_frame(0, 5.0)
    g = cam.wait_frame(f.id, 5.0)
    ref = cv2.imread(src, cv2.IMREAD_UNCHANGED)
    out["shape"] = list(f.image.shape); out["equal"] = bool(np.array_equal(ref, f.image))
    out["ids"] = [f.id, g.id]; out["t_increases"] = g.t > f.t
    try:
        cam.save_features(sys.argv[2])
        out["saved_while_grabbing"] = True
    except Exception as e:
        out["saved_while_grabbing"] = type(e).__name__
    cam.deactivate()
    cam.save_features(sys.argv[2])
    cam.cleanup()
    # .pfs round trip: a camera configured from the file reads back its features
    cam2 = PylonCamera(pixel_format=None, pfs_file=sys.argv[2], emulation=True)
    cam2.configure()
    out["pfs"] = [cam2.feature("PixelFormat"), cam2.feature("Width"), cam2.feature("Height")]
    cam2.cleanup()
    # software trigger: no frame until triggered, then exactly that one
    import time
    cam3 = PylonCamera(pixel_format="Mono8", trigger="software", emulation=True)
    cam3.configure(); cam3.activate()
    time.sleep(0.3)
    out["before_trigger"] = cam3.latest() is not None
    cam3.trigger_software()
    f3 = cam3.wait_frame(0, 5.0)
    time.sleep(0.3)
    out["after_trigger"] = [f3.id, cam3.latest().id]
    cam3.cleanup()
    # a stalled camera: the emulator cannot be unplugged, so grabbing is stopped behind
    # the driver's back (what a dead GigE link looks like from here: no more frames)
    from drivers.errors import DeviceLost
    cam4 = PylonCamera(pixel_format="Mono8", frame_rate=60.0, emulation=True,
                       stall_timeout_s=0.3)
    cam4.configure(); cam4.activate()
    cam4.wait_frame(0, 5.0)
    out["stall_before"] = cam4.latest() is not None
    cam4._cam.StopGrabbing()
    time.sleep(0.5)
    try:
        cam4.latest()
        out["stall"] = "no error"
    except DeviceLost as e:
        out["stall"] = str(e)
    try:
        cam4.latest()
        out["stall_again"] = "no error"
    except DeviceLost:
        out["stall_again"] = "DeviceLost"
    cam4.cleanup()
    for kw, exc in ((dict(serial="nope"), DeviceNotFound),
                    (dict(pixel_format="RGB99"), DriverConfigError),
                    (dict(trigger="sometimes"), DriverConfigError)):
        try:
            PylonCamera(emulation=True, **kw).configure()
            out[str(kw)] = "no error"
        except exc as e:
            out[str(kw)] = str(e)
    print(json.dumps(out))
""")


@pytest.fixture(scope="module")
def emulator_run(tmp_path_factory, cfg, root):
    pytest.importorskip("pypylon")
    from scenes import scene

    _, _, _, frame = scene(cfg, 3)
    d = tmp_path_factory.mktemp("emu")
    cv2.imwrite(str(d / "frame.png"), frame.image)
    env = {**os.environ, "PYLON_CAMEMU": "1"}
    r = subprocess.run([sys.executable, "-c", EMU, str(d / "frame.png"), str(d / "cam.pfs")],
                       capture_output=True, text=True, cwd=root, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    import json

    return json.loads(r.stdout.strip().splitlines()[-1]), frame, d


def test_pylon_emulator_replays_rendered_frames(emulator_run):
    out, _, _ = emulator_run
    assert out["shape"] == [1024, 1280] and out["equal"]
    assert out["ids"][1] > out["ids"][0] and out["t_increases"]


def test_pylon_feature_file_round_trip(emulator_run):
    out, _, d = emulator_run
    assert (d / "cam.pfs").read_text().startswith("# {")
    assert out["pfs"] == ["Mono8", 1280, 1024]
    assert out["saved_while_grabbing"] == "DriverStateError"


def test_pylon_software_trigger(emulator_run):
    out, _, _ = emulator_run
    assert out["before_trigger"] is False
    first, later = out["after_trigger"]
    assert first == later          # one trigger, one frame


def test_pylon_stalled_camera_is_reported_lost(emulator_run):
    out, _, _ = emulator_run
    assert out["stall_before"] is True
    assert out["stall"].startswith("no frame from the free-running Basler camera")
    assert out["stall_again"] == "DeviceLost"      # stays lost until reconfigured


def test_pylon_errors_are_typed_and_named(emulator_run):
    out, _, _ = emulator_run
    assert "no Basler camera with serial nope" in out["{'serial': 'nope'}"]
    assert "PixelFormat = 'RGB99' rejected" in out["{'pixel_format': 'RGB99'}"]
    assert "trigger 'sometimes'" in out["{'trigger': 'sometimes'}"]


def test_pylon_frames_through_the_detector(emulator_run, cfg):
    """The emulator path end to end: a grabbed frame gives the rendered truth's tips."""
    from cellctl.vision.colors import ColorTable
    from cellctl.vision.pipeline import WireDetector

    _, frame, d = emulator_run
    img = cv2.imread(str(d / "frame.png"), cv2.IMREAD_UNCHANGED)  # what the camera gave
    tips = WireDetector(ColorTable.from_recipe(cfg.load_recipe()), "BayerBG8",
                        sheath_px=cfg.vision.sheath_px).detect(img)
    for t, (u, v) in zip(tips, frame.truth.tips_px, strict=True):
        assert t.visible and np.hypot(t.x - u, t.y - v) < 3.5


def test_sim_camera_renders_once_per_frame_period(cfg):
    from scenes import scene

    _, world, renderer, _ = scene(cfg, 2)
    cam = registry.make("camera", "sim", world=world, renderer=renderer, fps=60.0)
    with pytest.raises(DriverConfigError, match="needs the simulated world"):
        registry.make("camera", "sim").configure()
    cam.configure()
    cam.activate()
    a = cam.latest()
    assert a.image.shape == (1024, 1280) and a.pixel_format == "BayerBG8" and a.id == 1
    world.step()
    assert cam.latest() is a                     # same frame period: no new render
    for _ in range(17):
        world.step()
    b = cam.latest()
    assert b.id == 2 and b.t == pytest.approx(1 / 60)


def test_shm_camera_waits_for_a_block_that_is_not_sized_yet():
    """The HIL camera's block is created, then sized (two calls, not one): a reader on
    a loaded machine opened it in between and failed with ValueError ("cannot mmap an
    empty file") instead of waiting for it as for a block not there yet."""
    import threading
    import time
    import uuid

    from drivers.camera_shm import ShmCameraWriter

    name = f"cellctl_test_{uuid.uuid4().hex[:8]}"
    path = f"/dev/shm/{name}"
    if not os.path.isdir("/dev/shm"):
        pytest.skip("no /dev/shm")
    fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o600)   # created, size 0
    writer: list[ShmCameraWriter] = []

    def size_it_later() -> None:
        time.sleep(0.3)
        os.close(fd)
        os.unlink(path)
        writer.append(ShmCameraWriter(name, 64, 48))   # created and sized
        writer[0].write(np.full((48, 64), 7, np.uint8), 12.5, 3, "BayerBG8")

    t = threading.Thread(target=size_it_later)
    cam = registry.make("camera", "shm", name=name, connect_timeout_s=3.0)
    t.start()
    try:
        time.sleep(0.05)                  # the reader meets the empty block first
        cam.configure()
        cam.activate()
        t.join()
        deadline = time.monotonic() + 1.0
        f = cam.latest()
        while f is None and time.monotonic() < deadline:
            time.sleep(0.01)
            f = cam.latest()
        assert f is not None and f.id == 3 and f.t == 12.5 and f.image.shape == (48, 64)
        assert int(f.image[0, 0]) == 7
    finally:
        t.join()
        cam.cleanup()
        if writer:
            # reader and writer share this process's resource tracker here, and the
            # reader unregistered the writer's block (in HIL they are two processes)
            from multiprocessing import resource_tracker

            resource_tracker.register(writer[0].shm._name, "shared_memory")
            writer[0].close()
