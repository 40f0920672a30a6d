"""ctypes structures of the uEye C API, laid out as uEye.h lays them out.

The header wraps everything in ``#pragma pack(push, 8)``, which is ctypes'
natural alignment for these members, so ``_pack_ = 8`` only makes that
explicit. Two structures are not one fixed shape:

* ``UEYE_CAMERA_LIST`` ends in an array whose length is the number of
  cameras: :func:`camera_list_type` builds the N-element type at run time.
* ``UEYEIMAGEINFO`` grew from 88 bytes (SDK 4.90) to 96 (4.96, focus fields
  after ``bySequencerIndex``). ``is_GetImageInfo`` takes the size and a
  library checks it, so :func:`image_info_type` picks the layout from the
  version the library reports (``is_GetDLLVersion``).
"""

from __future__ import annotations

import ctypes
from ctypes import c_char, c_int32, c_uint8, c_uint16, c_uint32, c_uint64
from typing import Any

HIDS = c_uint32


class _Struct(ctypes.Structure):
    _pack_ = 8


class IS_RECT(_Struct):
    _fields_ = [
        ("s32X", c_int32),
        ("s32Y", c_int32),
        ("s32Width", c_int32),
        ("s32Height", c_int32),
    ]


class UEYE_CAMERA_INFO(_Struct):
    """One camera of the list; 112 bytes."""

    _fields_ = [
        ("dwCameraID", c_uint32),
        ("dwDeviceID", c_uint32),
        ("dwSensorID", c_uint32),
        ("dwInUse", c_uint32),
        ("SerNo", c_char * 16),
        ("Model", c_char * 16),
        ("dwStatus", c_uint32),
        ("dwReserved", c_uint32 * 2),
        ("FullModelName", c_char * 32),
        ("dwReserved2", c_uint32 * 5),
    ]


_list_types: dict[int, type[ctypes.Structure]] = {}


def camera_list_type(count: int) -> type[ctypes.Structure]:
    """``UEYE_CAMERA_LIST`` with room for ``count`` cameras (at least one, as
    the header declares it): ``{ULONG dwCount; UEYE_CAMERA_INFO uci[count]}``."""
    n = max(1, int(count))
    cls = _list_types.get(n)
    if cls is None:
        cls = type(
            f"UEYE_CAMERA_LIST_{n}",
            (_Struct,),
            {"_fields_": [("dwCount", c_uint32), ("uci", UEYE_CAMERA_INFO * n)]},
        )
        _list_types[n] = cls
    return cls


class UEYETIME(_Struct):
    """The host's calendar time of a frame (1 ms resolution); 24 bytes."""

    _fields_ = [
        ("wYear", c_uint16),
        ("wMonth", c_uint16),
        ("wDay", c_uint16),
        ("wHour", c_uint16),
        ("wMinute", c_uint16),
        ("wSecond", c_uint16),
        ("wMilliseconds", c_uint16),
        ("byReserved", c_uint8 * 10),
    ]


#: ``_fields_`` entries: a name and a ctypes type (scalar, array or structure)
_IMAGE_INFO_HEAD: list[
    tuple[str, type[ctypes._SimpleCData[Any] | ctypes.Array[Any] | ctypes.Structure]]
] = [
    ("dwFlags", c_uint32),
    ("byReserved1", c_uint8 * 4),
    ("u64TimestampDevice", c_uint64),  # 0.1 us ticks
    ("TimestampSystem", UEYETIME),
    ("dwIoStatus", c_uint32),
    ("wAOIIndex", c_uint16),
    ("wAOICycle", c_uint16),
    ("u64FrameNumber", c_uint64),
    ("dwImageBuffers", c_uint32),
    ("dwImageBuffersInUse", c_uint32),
    ("dwReserved3", c_uint32),
    ("dwImageHeight", c_uint32),
    ("dwImageWidth", c_uint32),
    ("dwHostProcessTime", c_uint32),
    ("bySequencerIndex", c_uint8),
]


class UEYEIMAGEINFO_490(_Struct):
    """``UEYEIMAGEINFO`` as SDK 4.90 declares it; 88 bytes."""

    _fields_ = list(_IMAGE_INFO_HEAD)


class UEYEIMAGEINFO_496(_Struct):
    """``UEYEIMAGEINFO`` as SDK 4.96 declares it (focus fields added); 96 bytes."""

    _fields_ = [
        *_IMAGE_INFO_HEAD,
        ("byReserved2", c_uint8 * 3),
        ("dwFocusValue", c_uint32),
        ("bFocusing", c_int32),
        ("dwReserved4", c_uint32),
    ]


#: the first version whose UEYEIMAGEINFO is 96 bytes, as (major, minor)
IMAGE_INFO_96_SINCE = (4, 96)


def image_info_type(major: int, minor: int) -> type[ctypes.Structure]:
    """The ``UEYEIMAGEINFO`` layout of SDK ``major.minor``."""
    if (major, minor) >= IMAGE_INFO_96_SINCE:
        return UEYEIMAGEINFO_496
    return UEYEIMAGEINFO_490


class IO_FLASH_PARAMS(_Struct):
    """Flash output timing: delay (may be negative) and duration, in us."""

    _fields_ = [("s32Delay", c_int32), ("u32Duration", c_uint32)]
