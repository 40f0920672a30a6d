"""Aravis 0.8 over ctypes: loading, one signature table, one error check.

Why ctypes rather than GObject introspection: the ``gi`` module comes with
the system's Python (``python3-gi``) and not with a virtual environment on
another interpreter, and PyGObject from pip needs a C build against the
system's girepository. ``libaravis-0.8.so.0`` itself is all this needs, as
the uEye driver needs only its SDK's library. The library is loaded on first
use (:func:`get_api`): ``RIGSYNC_ARAVIS_LIB`` (a file path) first, then the
platform's name; its absence is an :class:`AravisLibraryNotFound` that says
what to install, so importing the driver works on any machine.

Every function is declared once in :data:`SIGNATURES`. Calls that take a
``GError **`` go through :meth:`AravisApi.call`, which raises
:class:`AravisError` with GLib's message (and frees the error), so no call
site can forget to look.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading
from ctypes import (
    POINTER,
    Structure,
    c_char_p,
    c_double,
    c_int,
    c_int64,
    c_size_t,
    c_uint,
    c_uint32,
    c_uint64,
    c_void_p,
)
from typing import Any

ENV_VAR = "RIGSYNC_ARAVIS_LIB"
LIBRARY_FILES = ("libaravis-0.8.so.0", "libaravis-0.8.so")
INSTALL_HINT = (
    "install Aravis 0.8 (Debian: apt-get install libaravis-0.8-0, and aravis-tools for "
    f"arv-viewer-0.8 and the fake camera), or set {ENV_VAR} to the library file"
)

#: ArvBufferStatus
BUFFER_SUCCESS = 0
BUFFER_STATUS = {
    0: "success",
    1: "cleared",
    2: "timeout",
    3: "missing packets",
    4: "wrong packet id",
    5: "size mismatch",
    6: "filling",
    7: "aborted",
    8: "payload not supported",
}
#: ArvAuto
AUTO_OFF, AUTO_ONCE, AUTO_CONTINUOUS = 0, 1, 2
#: ArvAcquisitionMode
ACQUISITION_CONTINUOUS = 0


class GError(Structure):
    _fields_ = [("domain", c_uint32), ("code", c_int), ("message", c_char_p)]


_P_ERR = POINTER(POINTER(GError))
_P_U64 = POINTER(c_uint64)
_P_DOUBLE = POINTER(c_double)
_P_INT = POINTER(c_int)
_P_SIZE = POINTER(c_size_t)

#: name -> (restype, argtypes); the trailing ``GError **`` where the C call has one
SIGNATURES: dict[str, tuple[Any, list[Any]]] = {
    "arv_update_device_list": (None, []),
    "arv_get_n_devices": (c_uint, []),
    "arv_get_device_id": (c_char_p, [c_uint]),
    "arv_get_device_vendor": (c_char_p, [c_uint]),
    "arv_get_device_model": (c_char_p, [c_uint]),
    "arv_get_device_serial_nbr": (c_char_p, [c_uint]),
    "arv_get_device_address": (c_char_p, [c_uint]),
    "arv_get_device_physical_id": (c_char_p, [c_uint]),
    "arv_get_device_protocol": (c_char_p, [c_uint]),
    "arv_camera_new": (c_void_p, [c_char_p, _P_ERR]),
    "arv_camera_get_model_name": (c_char_p, [c_void_p, _P_ERR]),
    "arv_camera_get_vendor_name": (c_char_p, [c_void_p, _P_ERR]),
    "arv_camera_get_device_serial_number": (c_char_p, [c_void_p, _P_ERR]),
    "arv_camera_get_sensor_size": (None, [c_void_p, _P_INT, _P_INT, _P_ERR]),
    "arv_camera_set_region": (None, [c_void_p, c_int, c_int, c_int, c_int, _P_ERR]),
    "arv_camera_get_region": (None, [c_void_p, _P_INT, _P_INT, _P_INT, _P_INT, _P_ERR]),
    "arv_camera_set_pixel_format_from_string": (None, [c_void_p, c_char_p, _P_ERR]),
    "arv_camera_get_pixel_format_as_string": (c_char_p, [c_void_p, _P_ERR]),
    "arv_camera_set_acquisition_mode": (None, [c_void_p, c_int, _P_ERR]),
    "arv_camera_set_frame_rate": (None, [c_void_p, c_double, _P_ERR]),
    "arv_camera_get_frame_rate": (c_double, [c_void_p, _P_ERR]),
    "arv_camera_set_trigger": (None, [c_void_p, c_char_p, _P_ERR]),
    "arv_camera_clear_triggers": (None, [c_void_p, _P_ERR]),
    "arv_camera_software_trigger": (None, [c_void_p, _P_ERR]),
    "arv_camera_set_exposure_time": (None, [c_void_p, c_double, _P_ERR]),
    "arv_camera_get_exposure_time": (c_double, [c_void_p, _P_ERR]),
    "arv_camera_set_exposure_time_auto": (None, [c_void_p, c_int, _P_ERR]),
    "arv_camera_set_gain": (None, [c_void_p, c_double, _P_ERR]),
    "arv_camera_get_gain": (c_double, [c_void_p, _P_ERR]),
    "arv_camera_get_gain_bounds": (None, [c_void_p, _P_DOUBLE, _P_DOUBLE, _P_ERR]),
    "arv_camera_set_gain_auto": (None, [c_void_p, c_int, _P_ERR]),
    "arv_camera_get_gain_auto": (c_int, [c_void_p, _P_ERR]),
    "arv_camera_is_gain_auto_available": (c_int, [c_void_p, _P_ERR]),
    "arv_camera_get_payload": (c_uint, [c_void_p, _P_ERR]),
    "arv_camera_is_gv_device": (c_int, [c_void_p]),
    "arv_camera_get_device": (c_void_p, [c_void_p]),
    "arv_gv_device_is_controller": (c_int, [c_void_p]),
    "arv_camera_gv_set_packet_size": (None, [c_void_p, c_int, _P_ERR]),
    "arv_camera_gv_get_packet_size": (c_uint, [c_void_p, _P_ERR]),
    "arv_camera_gv_auto_packet_size": (c_uint, [c_void_p, _P_ERR]),
    "arv_camera_gv_set_packet_delay": (None, [c_void_p, c_int64, _P_ERR]),
    "arv_camera_create_stream": (c_void_p, [c_void_p, c_void_p, c_void_p, _P_ERR]),
    "arv_camera_start_acquisition": (None, [c_void_p, _P_ERR]),
    "arv_camera_stop_acquisition": (None, [c_void_p, _P_ERR]),
    "arv_buffer_new_allocate": (c_void_p, [c_size_t]),
    "arv_buffer_get_status": (c_int, [c_void_p]),
    "arv_buffer_get_data": (c_void_p, [c_void_p, _P_SIZE]),
    "arv_buffer_get_image_width": (c_int, [c_void_p]),
    "arv_buffer_get_image_height": (c_int, [c_void_p]),
    "arv_buffer_get_image_pixel_format": (c_uint32, [c_void_p]),
    "arv_buffer_get_frame_id": (c_uint64, [c_void_p]),
    "arv_buffer_get_timestamp": (c_uint64, [c_void_p]),
    "arv_stream_push_buffer": (None, [c_void_p, c_void_p]),
    "arv_stream_timeout_pop_buffer": (c_void_p, [c_void_p, c_uint64]),
    "arv_stream_try_pop_buffer": (c_void_p, [c_void_p]),
    "arv_stream_get_statistics": (None, [c_void_p, _P_U64, _P_U64, _P_U64]),
    "arv_gv_stream_get_statistics": (None, [c_void_p, _P_U64, _P_U64]),
    "arv_stream_get_n_infos": (c_uint, [c_void_p]),
    "arv_stream_get_info_name": (c_char_p, [c_void_p, c_uint]),
    "arv_stream_get_info_type": (c_size_t, [c_void_p, c_uint]),
    "arv_stream_get_info_uint64": (c_uint64, [c_void_p, c_uint]),
}
#: GType of the stream infos that are counters
G_TYPE_UINT64 = 11 << 2
GOBJECT = {"g_object_unref": (None, [c_void_p])}
GLIB = {"g_error_free": (None, [POINTER(GError)])}


class AravisLibraryNotFound(OSError):
    """Aravis is not installed here (or not where ``RIGSYNC_ARAVIS_LIB`` says)."""


class AravisError(Exception):
    """An Aravis call that set its ``GError``: the function, GLib's code and message."""

    def __init__(self, function: str, code: int, message: str) -> None:
        self.function = function
        self.code = code
        self.message = message
        super().__init__(f"{function}: {message}")


class AravisApi:
    """The loaded library, its functions declared; :meth:`call` checks errors."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.cdll = ctypes.CDLL(path)
        self._gobject = ctypes.CDLL(
            ctypes.util.find_library("gobject-2.0") or "libgobject-2.0.so.0"
        )
        self._glib = ctypes.CDLL(ctypes.util.find_library("glib-2.0") or "libglib-2.0.so.0")
        self._fn: dict[str, Any] = {}
        for table, lib in ((SIGNATURES, self.cdll), (GOBJECT, self._gobject), (GLIB, self._glib)):
            for name, (restype, argtypes) in table.items():
                fn = getattr(lib, name, None)
                if fn is None:
                    continue  # an older Aravis: the call says so when it is made
                fn.restype, fn.argtypes = restype, argtypes
                self._fn[name] = fn

    def fn(self, name: str) -> Any:
        try:
            return self._fn[name]
        except KeyError:
            raise AravisError(name, -1, f"not in {self.path} (an older Aravis?)") from None

    def call(self, name: str, *args: Any) -> Any:
        """``name(*args, &error)``: its result, or :class:`AravisError`."""
        err = POINTER(GError)()
        result = self.fn(name)(*args, ctypes.byref(err))
        if err:
            code, text = err.contents.code, (err.contents.message or b"").decode(errors="replace")
            self.fn("g_error_free")(err)
            raise AravisError(name, code, text or "failed")
        return result

    def plain(self, name: str, *args: Any) -> Any:
        """A call without a ``GError``."""
        return self.fn(name)(*args)

    def text(self, name: str, *args: Any) -> str | None:
        """A call returning a C string (owned by Aravis), decoded."""
        raw = self.call(name, *args) if _takes_error(name) else self.plain(name, *args)
        return raw.decode(errors="replace") if raw else None

    def unref(self, obj: int | None) -> None:
        if obj:
            self.fn("g_object_unref")(obj)


def _takes_error(name: str) -> bool:
    argtypes = SIGNATURES.get(name, (None, []))[1]
    return bool(argtypes) and argtypes[-1] is _P_ERR


_api: AravisApi | None = None
_api_lock = threading.Lock()


def get_api() -> AravisApi:
    """The Aravis library, loaded once; :class:`AravisLibraryNotFound` if absent."""
    global _api
    with _api_lock:
        if _api is None:
            _api = AravisApi(_find_library())
        return _api


def reset_api() -> None:
    """Forget the loaded library, so the next :func:`get_api` looks again
    (``RIGSYNC_ARAVIS_LIB`` changed: tests)."""
    global _api
    with _api_lock:
        _api = None


def _find_library() -> str:
    given = os.environ.get(ENV_VAR)
    if given:
        if not os.path.isfile(given):
            raise AravisLibraryNotFound(f"{ENV_VAR}={given}: no such file; {INSTALL_HINT}")
        return given
    found = ctypes.util.find_library("aravis-0.8")
    for name in (found, *LIBRARY_FILES):
        if not name:
            continue
        try:
            ctypes.CDLL(name)
        except OSError:
            continue
        return name
    raise AravisLibraryNotFound(f"no Aravis library (libaravis-0.8.so.0); {INSTALL_HINT}")
