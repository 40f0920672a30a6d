"""``kind: remote``: a rig that runs on another computer, under ``rigsync agent``.

The family is config only: the rig's devices and pipeline are the agent's,
and the service reaches them over Zenoh (``rigsync.rig.remote``), so there is
nothing here to build. Its fields::

    {name: sim2, kind: remote, connect: [tcp/10.0.0.7:7447], rig: sim}

``rig`` is the agent's name for it (default: ``name``). An endpoint off this
machine must be ``tls/`` or ``quic/`` unless ``insecure: true`` says the link
is trusted; ``zenoh_config`` (a Zenoh JSON5 file) carries TLS certificates
and user/password authentication.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

from pydantic import Field, PrivateAttr, field_validator, model_validator

from .base import DeviceConfigError
from .config import RigFields

#: Zenoh transports whose links are encrypted
SECURE = ("tls", "quic")


def _endpoint(value: str) -> tuple[str, str]:
    protocol, sep, rest = value.partition("/")
    address = rest.split("#", 1)[0].split("?", 1)[0]
    host = address.rsplit(":", 1)[0] if ":" in address else address
    if not sep or not protocol or not host:
        raise ValueError(f"expected PROTOCOL/HOST:PORT such as tcp/127.0.0.1:7447, got {value!r}")
    return protocol, host.strip("[]")


def leaves_machine(endpoint: str) -> bool:
    """Whether ``endpoint`` may reach another machine (not loopback, not a
    Unix socket; a host name counts as leaving, since it may resolve anywhere)."""
    protocol, host = _endpoint(endpoint)
    if protocol.startswith("unix") or host == "localhost":
        return False
    try:
        return not ipaddress.ip_address(host).is_loopback
    except ValueError:
        return True


class RemoteFields(RigFields):
    kind: Literal["remote"]
    connect: Annotated[list[str], Field(min_length=1)]
    rig: Annotated[str, Field(pattern=r"^[a-z0-9-]+$", max_length=64)] | None = None
    insecure: bool = False
    zenoh_config: Path | None = None
    #: seconds an answer of the agent may take (a PATCH, a calibration)
    query_timeout_s: Annotated[float, Field(gt=0, le=300)] = 10.0
    #: the agent's health period (1 s); silent for 3 periods makes the rig degraded
    silent_after_s: Annotated[float, Field(gt=0, le=300)] = 3.0

    CAMERA_SETTINGS: ClassVar[tuple[str, ...]] = ()
    #: one view's size as the agent last sent it (none until then)
    _image_size: tuple[int, int] | None = PrivateAttr(default=None)

    @property
    def image_size(self) -> tuple[int, int]:
        return self._image_size or (0, 0)

    @field_validator("connect")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for endpoint in v:
            _endpoint(endpoint)
        return v

    @model_validator(mode="after")
    def _secure(self) -> RemoteFields:
        open_links = [
            e for e in self.connect if leaves_machine(e) and _endpoint(e)[0] not in SECURE
        ]
        if open_links and not self.insecure:
            raise ValueError(
                f"connect: {', '.join(open_links)} leaves this machine without TLS; use "
                "tls/HOST:PORT (with the certificates in zenoh_config), or say insecure: true "
                "for a link you trust"
            )
        return self

    @property
    def remote_name(self) -> str:
        return self.rig or str(getattr(self, "name", ""))


class RemoteFamily:
    kinds = ("remote",)
    config_models: ClassVar[dict[str, type[RigFields]]] = {"remote": RemoteFields}

    def build(self, config: Any) -> Any:
        raise DeviceConfigError(
            config.name, "a remote rig's devices are its agent's (rigsync agent), not built here"
        )


FAMILY = RemoteFamily()
