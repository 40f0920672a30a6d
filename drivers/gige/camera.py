"""GigECamera: one GigE Vision camera through Aravis (:mod:`.api`).

What the driver does, and why:

* **Finding the camera.** By ``serial`` (the device's serial number, as
  ``rigsync devices`` lists it), by Aravis ``device_id`` (``Vendor-Model-Serial``)
  or by IP ``address``: looked up in Aravis's device list, refreshed by a
  discovery broadcast at each open, so a camera that came back at a new
  address is found again.
* **Settings in GenICam's order**: pixel format and region (the payload
  depends on them), then packet size (``packet_size``, or negotiated with the
  camera when None: the largest the path carries without fragmentation) and
  packet delay, frame rate, exposure, gain and auto gain, then the trigger.
  They are kept on the object, so the runtime's close + open after a lost
  camera restores every one.
* **Triggering.** ``trigger="Line0"``: every rising edge on the camera's
  Line0 input (the trigger board) starts a frame; ``"Software"``: each
  :meth:`fire` (one per pulse of the rig's trigger) sends the
  TriggerSoftware command; ``None``: the camera free-runs at ``fps``. Either
  way frames are paired by the trigger book on their arrival times, as
  hardware-triggered cameras are.
* **Capture.** ``buffers`` buffers of the camera's payload are pushed to the
  Aravis stream; :meth:`read` pops one (the stream's own thread fills them),
  copies the image out and pushes the buffer back at once. A buffer that
  arrived incomplete (missing packets after the resends) is counted and
  dropped, never handed on as an image.
* **Losing the camera.** A pop that times out proves nothing at a slow
  trigger; once frames stay away for ``lost_after_s`` the camera is asked a
  register over the control channel. No answer is
  :class:`~.base.DeviceDisconnected` naming the camera's serial and address,
  and the runtime reopens it with backoff.
* **Health**: :attr:`device_stats` holds the stream's completed, failed and
  underrun buffers and the GigE Vision stream's resent and missing packets.
"""

from __future__ import annotations

import ctypes
import logging
import queue
import re
import threading
import time
from ctypes import byref, c_double, c_int, c_size_t, c_uint64
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from ..base import (
    CameraBase,
    CameraInfo,
    DeviceConfigError,
    DeviceDisconnected,
    DeviceError,
    DeviceNotFound,
    DeviceTimeout,
    Frame,
    now_ns,
)
from . import api as api_mod
from .api import AUTO_CONTINUOUS, AUTO_OFF, BUFFER_STATUS, BUFFER_SUCCESS, AravisError

log = logging.getLogger(__name__)

FIRE_JOIN_S = 5.0  # a firing thread inside a control write that times out
# A controller that ended without leaving control (killed) holds a camera until its
# heartbeat timeout (GigE Vision's default: 3 s): an open waits that long for it.
CONTROL_WAIT_S = 4.0

#: PFNC pixel formats the driver turns into 8-bit grey, and how
MONO8 = 0x01080001
MONO16 = {0x01100003: 2, 0x01100005: 4, 0x01100007: 8}  # Mono10, Mono12, Mono16: bits to drop
BAYER8 = {
    0x01080008: cv2.COLOR_BayerRG2GRAY,  # BayerGR8 (OpenCV names the second row's pair)
    0x01080009: cv2.COLOR_BayerBG2GRAY,  # BayerRG8
    0x0108000A: cv2.COLOR_BayerGR2GRAY,  # BayerGB8
    0x0108000B: cv2.COLOR_BayerGB2GRAY,  # BayerBG8
}
PIXEL_FORMATS = (
    "Mono8",
    "Mono10",
    "Mono12",
    "Mono16",
    "BayerGR8",
    "BayerRG8",
    "BayerGB8",
    "BayerBG8",
)


@dataclass(frozen=True)
class GigEDevice:
    """One camera of Aravis's device list."""

    device_id: str
    vendor: str | None
    model: str | None
    serial: str | None
    address: str | None
    physical_id: str | None
    protocol: str | None


def list_devices(api: api_mod.AravisApi) -> list[GigEDevice]:
    """Every camera Aravis finds (a discovery broadcast on every interface)."""
    api.plain("arv_update_device_list")
    found = []
    for i in range(api.plain("arv_get_n_devices")):
        device_id = api.text("arv_get_device_id", i)
        if device_id is None:
            continue
        found.append(
            GigEDevice(
                device_id,
                api.text("arv_get_device_vendor", i),
                api.text("arv_get_device_model", i),
                api.text("arv_get_device_serial_nbr", i),
                api.text("arv_get_device_address", i),
                api.text("arv_get_device_physical_id", i),
                api.text("arv_get_device_protocol", i),
            )
        )
    return found


class GigECamera(CameraBase):
    driver = "gige"

    def __init__(
        self,
        name: str,
        *,
        serial: str | None = None,
        device_id: str | None = None,
        address: str | None = None,
        exposure_ms: float | None = None,
        gain: float | None = None,
        auto_gain: bool = False,
        pixel_format: str = "Mono8",
        region: tuple[int, int, int, int] | None = None,
        fps: float | None = None,
        trigger: str | None = "Software",
        packet_size: int | None = None,
        packet_delay_ns: int = 0,
        buffers: int = 8,
        lost_after_s: float = 2.0,
        size: tuple[int, int] | None = None,
    ) -> None:
        super().__init__(name)
        if sum(x is not None for x in (serial, device_id, address)) != 1:
            raise ValueError(f"{name}: give exactly one of serial, device_id, address")
        self.serial, self.device_id, self.address = serial, device_id, address
        self._exposure_ms, self._gain, self._auto_gain = exposure_ms, gain, auto_gain
        self.pixel_format, self.region, self.fps = pixel_format, region, fps
        self.trigger = trigger
        self.packet_size, self.packet_delay_ns = packet_size, packet_delay_ns
        self.buffers, self.lost_after_s = buffers, lost_after_s
        self.size = size  # (width, height) the rig expects: its calibration's
        self._api: api_mod.AravisApi | None = None
        self._cam: int | None = None
        self._stream: int | None = None
        self._device: GigEDevice | None = None
        self._io = threading.Lock()  # camera calls from the capture thread and the trigger's
        self._last_frame = 0.0
        self._incomplete = 0
        self._fired = 0
        self._fire_errors = 0
        self._fire_dropped = 0
        self._suspect: str | None = None  # why a software trigger failed: the camera is gone?
        self._firing: queue.Queue[bool | None] | None = None
        self._firer: threading.Thread | None = None
        self._sensor: tuple[int, int] = (0, 0)
        self._size: tuple[int, int] = (0, 0)
        self._negotiated: int | None = None

    # -- identity ------------------------------------------------------------------
    @property
    def wanted(self) -> str:
        """How the config names the camera, as errors say it."""
        if self.serial is not None:
            return f"serial {self.serial}"
        if self.device_id is not None:
            return f"device id {self.device_id}"
        return f"address {self.address}"

    def _where(self) -> str:
        d = self._device
        if d is None:
            return self.wanted
        return f"{d.serial or d.device_id} at {d.address}" if d.address else str(d.device_id)

    def _find(self, api: api_mod.AravisApi) -> GigEDevice:
        devices = list_devices(api)
        for d in devices:
            if (
                (self.serial is not None and d.serial == self.serial)
                or (self.device_id is not None and d.device_id == self.device_id)
                or (self.address is not None and d.address == self.address)
            ):
                return d
        there = ", ".join(f"{d.serial} at {d.address}" for d in devices) or "none"
        raise DeviceNotFound(
            self.name, f"no GigE Vision camera with {self.wanted} (found: {there})"
        )

    # -- lifecycle -----------------------------------------------------------------
    def _open(self) -> None:
        try:
            api = api_mod.get_api()
        except api_mod.AravisLibraryNotFound as exc:
            raise DeviceNotFound(self.name, str(exc)) from None
        device = self._find(api)
        deadline = time.monotonic() + CONTROL_WAIT_S
        while True:
            try:
                cam = api.call("arv_camera_new", device.device_id.encode())
            except AravisError as exc:
                raise DeviceNotFound(
                    self.name, f"{device.device_id}: cannot open: {_said(exc)}"
                ) from None
            self._api, self._cam, self._device = api, cam, device
            try:
                self._check_control(api, cam, device)
                break
            except DeviceDisconnected:
                self._release()
                if time.monotonic() >= deadline:
                    raise
            time.sleep(0.25)  # a controller that died: its lease ends at the heartbeat timeout
        try:
            self._configure()
        except BaseException:
            self._release()
            raise

    def _check_control(self, api: api_mod.AravisApi, cam: int, device: GigEDevice) -> None:
        """GigE Vision lets one application control a camera: where another
        has it, every setting would time out, so say who is in the way."""
        if not api.plain("arv_camera_is_gv_device", cam):
            return
        try:
            controller = api.plain(
                "arv_gv_device_is_controller", api.plain("arv_camera_get_device", cam)
            )
        except AravisError:  # an Aravis without the call: the settings will tell
            return
        if not controller:
            raise DeviceDisconnected(
                self.name,
                f"{device.serial or device.device_id} at {device.address}: controlled by another "
                "application (GigE Vision allows one: close it, arv-viewer or another rigsync)",
            )

    def _configure(self) -> None:
        width, height = c_int(), c_int()
        self._call("arv_camera_get_sensor_size", byref(width), byref(height))
        self._sensor = (width.value, height.value)
        self._set(
            "PixelFormat", "arv_camera_set_pixel_format_from_string", self.pixel_format.encode()
        )
        if self.region is not None:
            x, y, w, h = self.region
            self._set("region", "arv_camera_set_region", x, y, w, h)
        x_, y_, w_, h_ = c_int(), c_int(), c_int(), c_int()
        self._call("arv_camera_get_region", byref(x_), byref(y_), byref(w_), byref(h_))
        self._size = (w_.value, h_.value)
        if self.size is not None and self._size != tuple(self.size):
            raise DeviceConfigError(
                self.name,
                f"image size: {self._where()} gives {self._size[0]}x{self._size[1]}, the rig "
                f"expects {self.size[0]}x{self.size[1]} (cameras.width/height, or a region)",
            )
        if self._call_plain("arv_camera_is_gv_device"):
            if self.packet_size is None:
                self._negotiated = int(self._call("arv_camera_gv_auto_packet_size"))
            else:
                self._set("GevSCPSPacketSize", "arv_camera_gv_set_packet_size", self.packet_size)
            if self.packet_delay_ns:
                self._set("GevSCPD", "arv_camera_gv_set_packet_delay", self.packet_delay_ns)
        self._call("arv_camera_set_acquisition_mode", api_mod.ACQUISITION_CONTINUOUS)
        if self.fps is not None:
            self._set("AcquisitionFrameRate", "arv_camera_set_frame_rate", float(self.fps))
        if self._exposure_ms is not None:
            self._try_call("arv_camera_set_exposure_time_auto", AUTO_OFF)
            self._set("ExposureTime", "arv_camera_set_exposure_time", self._exposure_ms * 1e3)
        if self._gain is not None and not self._auto_gain:
            self._try_call("arv_camera_set_gain_auto", AUTO_OFF)
            self._set("Gain", "arv_camera_set_gain", float(self._gain))
        if self._auto_gain:
            self._set("GainAuto", "arv_camera_set_gain_auto", AUTO_CONTINUOUS)
        elif self._gain is None:
            self._try_call("arv_camera_set_gain_auto", AUTO_OFF)
        if self.trigger is None:
            self._call("arv_camera_clear_triggers")
        else:
            self._set("TriggerSource", "arv_camera_set_trigger", self.trigger.encode())

    def _release(self) -> None:
        api, self._api = self._api, None
        stream, self._stream = self._stream, None
        cam, self._cam = self._cam, None
        if api is not None:
            api.unref(stream)
            api.unref(cam)

    def _close(self) -> None:
        with self._io:
            self._release()

    def _start(self) -> None:
        api = self._require()
        try:
            stream = api.call("arv_camera_create_stream", self._cam, None, None)
        except AravisError as exc:
            raise DeviceDisconnected(
                self.name, f"{self._where()}: no stream: {_said(exc)}"
            ) from None
        if not stream:
            raise DeviceDisconnected(self.name, f"{self._where()}: no stream")
        payload = int(self._call("arv_camera_get_payload"))
        for _ in range(self.buffers):
            api.plain(
                "arv_stream_push_buffer", stream, api.plain("arv_buffer_new_allocate", payload)
            )
        self._stream = stream
        try:
            self._call("arv_camera_start_acquisition")
        except DeviceError:
            api.unref(stream)
            self._stream = None
            raise
        self._last_frame = time.monotonic()
        self._suspect = None
        self._start_firing()

    def _stop(self) -> None:
        self._stop_firing()
        api, stream = self._api, self._stream
        if api is None:
            return
        try:
            self._call("arv_camera_stop_acquisition")
        except DeviceError as exc:  # a camera that went away stops by itself
            log.info("%s: stop: %s", self.name, exc)
        with self._io:
            self._stream = None
            api.unref(stream)  # frees the buffers it holds

    # -- capture -------------------------------------------------------------------
    def fire(self) -> bool:
        """Ask for one TriggerSoftware command, sent by the camera's own firing
        thread: the trigger's thread calls this for every pulse and must never
        wait on a camera that stopped answering (a control-channel write then
        takes its timeout). False where the camera is not streaming, or the
        previous command is still on its way (the pulse is lost and counted,
        as a pulse on an unplugged cable is)."""
        if not self.streaming or self.trigger != "Software" or self._firing is None:
            return False
        if self._suspect is not None:  # its last command failed: the reader reports it
            self._fire_dropped += 1
            return False
        try:
            self._firing.put_nowait(True)
        except queue.Full:
            self._fire_dropped += 1
            return False
        return True

    def _fire_loop(self, requests: queue.Queue[bool | None]) -> None:
        while requests.get() is not None:
            try:
                self._call("arv_camera_software_trigger")
            except DeviceError as exc:  # every retry of the control write went unanswered
                self._fire_errors += 1
                self._suspect = exc.message.split(": ", 1)[-1]
            else:
                self._fired += 1

    def _start_firing(self) -> None:
        if self.trigger != "Software":
            return
        requests: queue.Queue[bool | None] = queue.Queue(maxsize=1)
        self._firing = requests
        self._firer = threading.Thread(
            target=self._fire_loop, args=(requests,), name=f"{self.name}-fire", daemon=True
        )
        self._firer.start()

    def _stop_firing(self) -> None:
        requests, self._firing = self._firing, None
        firer, self._firer = self._firer, None
        if requests is None or firer is None:
            return
        while True:  # make room for the sentinel: pending requests are moot now
            try:
                requests.get_nowait()
            except queue.Empty:
                break
        requests.put(None)
        self._join(firer, FIRE_JOIN_S)

    def _read(self, timeout: float) -> Frame:
        api = self._require()
        stream = self._stream
        deadline = time.monotonic() + timeout
        while True:
            left_us = max(0, int((deadline - time.monotonic()) * 1e6))
            buf = api.plain("arv_stream_timeout_pop_buffer", stream, left_us)
            if not buf:
                self._check_alive()
                raise DeviceTimeout(self.name, f"no frame within {timeout:g}s")
            host = now_ns()
            try:
                status = api.plain("arv_buffer_get_status", buf)
                if status != BUFFER_SUCCESS:
                    self._incomplete += 1
                    log.debug("%s: buffer %s", self.name, BUFFER_STATUS.get(status, status))
                    if time.monotonic() >= deadline:
                        raise DeviceTimeout(self.name, f"no complete frame within {timeout:g}s")
                    continue
                image = self._image(api, buf)
                frame_id = int(api.plain("arv_buffer_get_frame_id", buf))
                stamp = int(api.plain("arv_buffer_get_timestamp", buf))
            finally:
                api.plain("arv_stream_push_buffer", stream, buf)
            self._last_frame = time.monotonic()
            return Frame(
                image,
                host,
                self.name,
                device_ts_ns=stamp or None,
                frame_no=frame_id,
                gain=self._gain_now(),
                exposure_ms=self._exposure_ms,
            )

    def _gain_now(self) -> float | None:
        """The gain in force: read from the camera while its auto gain runs
        (what the gain mirror copies to the other camera), else the one set."""
        if not self._auto_gain:
            return self._gain
        try:
            return float(self._call("arv_camera_get_gain"))
        except DeviceError:
            return self._gain

    def _image(self, api: api_mod.AravisApi, buf: int) -> np.ndarray:
        size = c_size_t()
        data = api.plain("arv_buffer_get_data", buf, byref(size))
        width = api.plain("arv_buffer_get_image_width", buf)
        height = api.plain("arv_buffer_get_image_height", buf)
        fmt = api.plain("arv_buffer_get_image_pixel_format", buf)
        raw = ctypes.string_at(data, size.value)
        if fmt == MONO8 or fmt in BAYER8:
            image = np.frombuffer(raw, np.uint8, width * height).reshape(height, width).copy()
            return image if fmt == MONO8 else cv2.cvtColor(image, BAYER8[fmt])
        if fmt in MONO16:
            wide = np.frombuffer(raw, "<u2", width * height).reshape(height, width)
            return (wide >> MONO16[fmt]).astype(np.uint8)
        raise DeviceConfigError(
            self.name, f"pixel format 0x{fmt:08x}: expected one of {', '.join(PIXEL_FORMATS)}"
        )

    def _check_alive(self) -> None:
        """A software trigger that went unanswered through every retry means
        the camera is gone; otherwise, after ``lost_after_s`` without a frame,
        one register read decides whether it is still there."""
        if self._suspect is None and time.monotonic() - self._last_frame < self.lost_after_s:
            return
        api = self._require()
        with self._io:  # after a software trigger in flight, which may settle it
            if self._suspect is None:
                try:
                    api.call("arv_camera_get_exposure_time", self._cam)  # one register
                except AravisError as exc:
                    self._suspect = _said(exc)
        if self._suspect is not None:
            raise DeviceDisconnected(
                self.name, f"GigE camera {self._where()} stopped answering ({self._suspect})"
            )
        self._last_frame = time.monotonic()  # there, only quiet: ask again later

    # -- settings ------------------------------------------------------------------
    def get_gain(self) -> float:
        if self._cam is None:
            return float(self._gain or 0.0)
        return float(self._call("arv_camera_get_gain"))

    def set_gain(self, value: float) -> None:
        self._set("Gain", "arv_camera_set_gain", float(value))
        self._gain = float(value)

    def get_exposure_ms(self) -> float:
        if self._cam is None:
            return float(self._exposure_ms or 0.0)
        return float(self._call("arv_camera_get_exposure_time")) / 1e3

    def set_exposure_ms(self, value: float) -> None:
        self._set("ExposureTime", "arv_camera_set_exposure_time", float(value) * 1e3)
        self._exposure_ms = float(value)

    def get_auto_gain(self) -> bool:
        if self._cam is None:
            return self._auto_gain
        return int(self._call("arv_camera_get_gain_auto")) != AUTO_OFF

    def set_auto_gain(self, on: bool) -> None:
        self._set("GainAuto", "arv_camera_set_gain_auto", AUTO_CONTINUOUS if on else AUTO_OFF)
        self._auto_gain = on

    def gain_bounds(self) -> tuple[float, float]:
        lo, hi = c_double(), c_double()
        self._call("arv_camera_get_gain_bounds", byref(lo), byref(hi))
        return lo.value, hi.value

    @property
    def device_stats(self) -> dict[str, int]:
        """Stream and packet counters (for ``/rigs/{rig}/health`` and ``/metrics``)."""
        out = {
            "incomplete_buffers": self._incomplete,
            "software_triggers": self._fired,
            "software_trigger_errors": self._fire_errors,
            "software_triggers_dropped": self._fire_dropped,
        }
        api, stream = self._api, self._stream
        if api is None or stream is None:
            return out
        with self._io:
            if self._stream is None:
                return out
            out.update(_stream_counters(api, stream))
        return out

    def info(self) -> CameraInfo:
        d = self._device
        extra: dict[str, Any] = {
            "address": d.address if d else None,
            "device_id": d.device_id if d else None,
            "pixel_format": self.pixel_format,
            "trigger": self.trigger or "free run",
            "sensor": list(self._sensor),
        }
        if self._negotiated is not None:
            extra["packet_size"] = self._negotiated
        elif self.packet_size is not None:
            extra["packet_size"] = self.packet_size
        return CameraInfo(
            name=self.name,
            driver=self.driver,
            model=(d.model if d else None) or "GigE Vision camera",
            serial=d.serial if d else self.serial,
            width=self._size[0],
            height=self._size[1],
            fps=float(self.fps or 0.0),
            extra=extra,
        )

    # -- calls -----------------------------------------------------------------------
    def _require(self) -> api_mod.AravisApi:
        if self._api is None or self._cam is None:
            raise DeviceDisconnected(self.name, f"{self.wanted}: not open")
        return self._api

    def _call(self, function: str, *args: Any) -> Any:
        api = self._require()
        try:
            with self._io:
                return api.call(function, self._cam, *args)
        except AravisError as exc:
            raise DeviceDisconnected(self.name, f"{self._where()}: {_said(exc)}") from None

    def _call_plain(self, function: str, *args: Any) -> Any:
        api = self._require()
        with self._io:
            return api.plain(function, self._cam, *args)

    def _try_call(self, function: str, *args: Any) -> None:
        """A setting the camera may not have (auto exposure on a fixed camera)."""
        try:
            self._call(function, *args)
        except DeviceError as exc:
            log.debug("%s: %s", self.name, exc)

    def _set(self, feature: str, function: str, *args: Any) -> None:
        """A setting the camera must take: its refusal is a config error naming it."""
        api = self._require()
        try:
            with self._io:
                api.call(function, self._cam, *args)
        except AravisError as exc:
            shown = ", ".join(
                a.decode() if isinstance(a, bytes) else f"{a:g}" if isinstance(a, float) else str(a)
                for a in args
            )
            raise DeviceConfigError(
                self.name, f"{feature} {shown}: refused by {self._where()}: {_said(exc)}"
            ) from None


def _said(exc: AravisError) -> str:
    """Aravis's message without the chain of GenICam node names it prefixes
    ("[PayloadSize] [PixelFormat] GigEVision read_register timeout")."""
    return re.sub(r"^(\[[^\]]*\]\s*)+", "", exc.message) or exc.message


def _stream_counters(api: api_mod.AravisApi, stream: int) -> dict[str, int]:
    """Every counter the stream keeps (Aravis 0.8.22 and later name them:
    received, missing and resent packets, resend requests, failed and
    timed-out buffers...), without the ``n_``; on an older Aravis the
    GigE stream's resent and missing packets and the buffer counts."""
    out: dict[str, int] = {}
    try:
        n = api.plain("arv_stream_get_n_infos", stream)
    except AravisError:
        n = None
    if n is not None:
        for i in range(n):
            name = api.plain("arv_stream_get_info_name", stream, i)
            if name and api.plain("arv_stream_get_info_type", stream, i) == api_mod.G_TYPE_UINT64:
                key = name.decode().removeprefix("n_")
                out[key] = int(api.plain("arv_stream_get_info_uint64", stream, i))
        return out
    completed, failures, underruns = c_uint64(), c_uint64(), c_uint64()
    resent, missing = c_uint64(), c_uint64()
    api.plain(
        "arv_stream_get_statistics", stream, byref(completed), byref(failures), byref(underruns)
    )
    api.plain("arv_gv_stream_get_statistics", stream, byref(resent), byref(missing))
    return {
        "completed_buffers": completed.value,
        "failures": failures.value,
        "underruns": underruns.value,
        "resent_packets": resent.value,
        "missing_packets": missing.value,
    }
