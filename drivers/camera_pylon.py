"""`pylon` camera: Basler cameras through pypylon (the paper's acA1300-60gc).

configure(): open the camera by serial number (or the first found), load a pylon
feature file (.pfs) if given, then set the configured features — pixel format,
exposure, gain, frame rate, trigger, ROI — reading each back, so a value the camera
does not take fails loudly with its name. activate(): grab on pylon's own grab
thread with the latest-image-only strategy (one buffer: never a growing queue); each
frame keeps the camera's timestamp (mapped to the host clock at the first frame)
and frame id. A lost camera is raised as DeviceLost from latest(), noticed two ways:
pylon's device-removal event, and — because that event is known not to fire every
time (pypylon issue #235) and a stalled GigE link sends no event at all — a watchdog:
free-running, no frame for `stall_timeout_s` (default ten frame periods, at least
0.5 s) is a lost camera too.

pypylon is imported in configure(), not at module import: without it, only a config
that chooses `pylon` fails, with DriverNotAvailable. Tests run it against pylon's
camera emulator (PYLON_CAMEMU=1), including its image-file mode.
"""

from __future__ import annotations

import os
import threading
import time

from drivers.base import CameraDriver, Frame
from drivers.errors import (
    DeviceLost,
    DeviceNotFound,
    DriverConfigError,
    DriverError,
    DriverNotAvailable,
    DriverStateError,
)


def _pylon():
    try:
        from pypylon import genicam, pylon
    except ImportError as e:
        raise DriverNotAvailable(f"the pylon camera driver needs pypylon "
                                 f"(pip install pypylon): {e}") from None
    return pylon, genicam


class PylonCamera(CameraDriver):
    def __init__(self, serial: str | None = None, pixel_format: str | None = "BayerBG8",
                 exposure_us: float | None = None, gain_db: float | None = None,
                 frame_rate: float | None = None, trigger: str = "off",
                 roi: dict | None = None, pfs_file: str | None = None,
                 emulation: bool = False, image_files: str | None = None,
                 timeout_s: float = 1.0, stall_timeout_s: float | None = None):
        super().__init__()
        self.serial = serial
        self.features = {"PixelFormat": pixel_format, "ExposureTime": exposure_us,
                         "Gain": gain_db, "AcquisitionFrameRate": frame_rate}
        self.trigger = trigger
        self.roi = roi or {}
        self.pfs_file = pfs_file
        self.emulation = emulation
        self.image_files = image_files
        self.timeout_s = timeout_s
        self._cam = None
        self._latest: Frame | None = None
        self._lost = threading.Event()
        self._clock_offset: float | None = None
        self._tick_s = 1e-9
        if stall_timeout_s is None:
            stall_timeout_s = max(0.5, 10.0 / frame_rate) if frame_rate else 0.5
        self.stall_timeout_s = float(stall_timeout_s)
        self._last_arrival = 0.0

    # ---- lifecycle --------------------------------------------------------------
    def on_configure(self) -> None:
        self._lost.clear()   # a camera found again is a new start
        if self.emulation:
            os.environ.setdefault("PYLON_CAMEMU", "1")
        pylon, genicam = _pylon()
        tlf = pylon.TlFactory.GetInstance()
        devices = tlf.EnumerateDevices()
        if self.serial is not None:
            match = [d for d in devices if d.GetSerialNumber() == str(self.serial)]
            if not match:
                seen = ", ".join(d.GetSerialNumber() for d in devices) or "none"
                raise DeviceNotFound(f"no Basler camera with serial {self.serial} "
                                     f"(found: {seen})")
            dev = match[0]
        elif devices:
            dev = devices[0]
        else:
            raise DeviceNotFound("no Basler camera found (set PYLON_CAMEMU=1 to emulate one)")
        try:
            cam = pylon.InstantCamera(tlf.CreateDevice(dev))
            cam.RegisterConfiguration(_RemovalWatch(self._lost), pylon.RegistrationMode_Append,
                                      pylon.Cleanup_Delete)
            cam.Open()
        except genicam.GenericException as e:
            raise DriverError(f"cannot open camera {dev.GetSerialNumber()}: {e}") from None
        self._cam = cam
        try:
            if self.pfs_file:
                if not os.path.isfile(self.pfs_file):
                    raise DriverConfigError(f"pylon feature file {self.pfs_file}: no such file")
                pylon.FeaturePersistence.Load(self.pfs_file, cam.GetNodeMap(), True)
            self._apply(genicam)
        except Exception:
            cam.Close()
            self._cam = None
            raise
        if self._has("GevTimestampTickFrequency"):
            self._tick_s = 1.0 / float(cam.GevTimestampTickFrequency.Value)

    def on_activate(self) -> None:
        pylon, _ = _pylon()
        self._latest = None
        self._clock_offset = None
        self._last_arrival = time.monotonic()   # the watchdog counts from the start
        self._handler = _LatestFrame(self)
        self._cam.RegisterImageEventHandler(self._handler, pylon.RegistrationMode_ReplaceAll,
                                            pylon.Cleanup_None)
        self._cam.StartGrabbing(pylon.GrabStrategy_LatestImageOnly,
                                pylon.GrabLoop_ProvidedByInstantCamera)

    def on_deactivate(self) -> None:
        if self._cam is not None and self._cam.IsGrabbing():
            self._cam.StopGrabbing()

    def on_cleanup(self) -> None:
        if self._cam is not None:
            self._cam.Close()
            self._cam = None

    # ---- cyclic -------------------------------------------------------------------
    def latest(self) -> Frame | None:
        if self._lost.is_set():
            raise DeviceLost("the Basler camera was removed (cable, power?)")
        if self.state.value != "active":
            raise DriverStateError("pylon camera: latest() before activate()")
        if self.trigger == "off":
            quiet_s = time.monotonic() - self._last_arrival
            if quiet_s > self.stall_timeout_s:
                self._lost.set()
                raise DeviceLost(f"no frame from the free-running Basler camera for "
                                 f"{quiet_s:.2f} s (limit {self.stall_timeout_s:.2f} s): "
                                 f"link or camera lost")
        return self._latest

    def wait_frame(self, after_id: int = 0, timeout_s: float | None = None) -> Frame:
        """Block until a frame newer than `after_id` (for tools and tests, not the loop)."""
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while time.monotonic() < deadline:
            f = self.latest()
            if f is not None and f.id > after_id:
                return f
            time.sleep(0.001)
        raise DriverError(f"no frame from the camera within {timeout_s or self.timeout_s} s")

    def trigger_software(self) -> None:
        self._cam.TriggerSoftware.Execute()

    def save_features(self, path: str) -> None:
        """Write the camera's current features as a pylon feature file (.pfs)."""
        pylon, _ = _pylon()
        if self._cam is None:
            raise DriverStateError("pylon camera: configure() before save_features()")
        if self._cam.IsGrabbing():
            # pylon leaves out features locked while grabbing (Width, Height, ...)
            raise DriverStateError("pylon camera: deactivate() before save_features(): "
                                   "features locked while grabbing would be left out")
        pylon.FeaturePersistence.Save(path, self._cam.GetNodeMap())

    def feature(self, name: str):
        return getattr(self._cam, name).Value

    # ---- internals ----------------------------------------------------------------
    def _has(self, name: str) -> bool:
        _, genicam = _pylon()
        return genicam.IsAvailable(self._cam.GetNodeMap().GetNode(name))

    def _set(self, names: tuple[str, ...], value) -> None:
        """Set the first of `names` the camera has (models name features differently)."""
        _, genicam = _pylon()
        for name in names:
            if self._has(name):
                node = getattr(self._cam, name)
                try:
                    node.Value = value
                except genicam.GenericException as e:
                    raise DriverConfigError(f"camera feature {name} = {value!r} rejected: "
                                            f"{str(e).splitlines()[0]}") from None
                back = node.Value
                ok = abs(back - value) <= 1e-3 * max(1.0, abs(value)) if isinstance(
                    value, float) else back == value
                if not ok:
                    raise DriverConfigError(f"camera feature {name}: set {value!r}, "
                                            f"reads back {back!r}")
                return
        raise DriverConfigError(f"this camera has no feature {' or '.join(names)}")

    def _apply(self, genicam) -> None:
        f = self.features
        for key in ("Width", "Height", "OffsetX", "OffsetY"):
            if key in self.roi:
                self._set((key,), int(self.roi[key]))
        if f["PixelFormat"] is not None:
            self._set(("PixelFormat",), f["PixelFormat"])
        if f["ExposureTime"] is not None:
            self._set(("ExposureTime", "ExposureTimeAbs"), float(f["ExposureTime"]))
        if f["Gain"] is not None:
            self._set(("Gain",), float(f["Gain"]))
        if f["AcquisitionFrameRate"] is not None:
            if self._has("AcquisitionFrameRateEnable"):
                self._cam.AcquisitionFrameRateEnable.Value = True
            self._set(("AcquisitionFrameRate", "AcquisitionFrameRateAbs"),
                      float(f["AcquisitionFrameRate"]))
        if self.trigger == "off":
            self._set(("TriggerMode",), "Off")
        elif self.trigger == "software" or self.trigger.startswith("hardware:"):
            self._set(("TriggerSelector",), "FrameStart")
            self._set(("TriggerMode",), "On")
            src = "Software" if self.trigger == "software" else self.trigger.split(":", 1)[1]
            self._set(("TriggerSource",), src)
        else:
            raise DriverConfigError(f"trigger {self.trigger!r}: use off, software or "
                                    f"hardware:LINE (e.g. hardware:Line1)")
        if self.image_files is not None:
            # pylon's emulator replays image files (ImageFileMode) instead of test patterns
            self._set(("TestImageSelector",), "Off")
            self._set(("ImageFileMode",), "On")
            self._set(("ImageFilename",), str(self.image_files))

    def _on_frame(self, res) -> None:
        """Called on pylon's grab thread: keep the newest frame (one reference swap)."""
        if not res.GrabSucceeded():
            return
        host = time.monotonic()
        self._last_arrival = host
        ts = res.TimeStamp
        if ts:
            t_cam = ts * self._tick_s
            if self._clock_offset is None:
                self._clock_offset = host - t_cam
            t = t_cam + self._clock_offset
        else:
            t = host  # the emulator has no camera clock
        fmt = self.features["PixelFormat"] or "Mono8"
        self._latest = Frame(res.Array.copy(), t, int(res.ID), fmt)


def _handler_bases():
    pylon, _ = _pylon()
    return pylon.ImageEventHandler, pylon.ConfigurationEventHandler


class _LatestFrame:
    """pylon image event handler (built on first use: pypylon may be absent)."""

    def __new__(cls, cam: PylonCamera):
        image_base, _ = _handler_bases()

        class Handler(image_base):
            def OnImageGrabbed(self, camera, res):
                cam._on_frame(res)

        return Handler()


class _RemovalWatch:
    def __new__(cls, lost: threading.Event):
        _, config_base = _handler_bases()

        class Watch(config_base):
            def OnCameraDeviceRemoved(self, camera):
                lost.set()

        return Watch()
