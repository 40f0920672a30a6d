"""A Foxglove WebSocket client that is not foxglove-sdk: plain ``websockets``
speaking the protocol's framing (subprotocol ``foxglove.sdk.v1``), decoding
each message from the schema its channel advertised (a protobuf
FileDescriptorSet, read with Google's protobuf; JSON channels as JSON).

Messages from the server: JSON text frames (``serverInfo``, ``advertise``,
``unadvertise``, ...) and binary frames, opcode 1 for message data: u8
opcode, u32 subscription id, u64 log time (little endian), the payload."""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

SUBPROTOCOL = "foxglove.sdk.v1"


@dataclass
class Channel:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: str
    schema_encoding: str
    decode: Callable[[bytes], Any] = field(repr=False, default=lambda b: b)


def _decoder(doc: dict[str, Any]) -> Callable[[bytes], Any]:
    if doc["encoding"] == "json":
        return lambda data: json.loads(data)
    if doc["encoding"] != "protobuf":
        return lambda data: data
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(doc["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    kind = message_factory.GetMessageClass(pool.FindMessageTypeByName(doc["schemaName"]))
    return lambda data: kind.FromString(data)


class FoxgloveClient:
    """One connection: the channels advertised so far and each subscription's messages."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, Channel] = {}
        self.unadvertised: list[int] = []
        self._subs: dict[int, int] = {}  # subscription id: channel id
        self._next_sub = 1
        self.messages: list[tuple[str, int, Any]] = []  # (topic, log time, decoded)

    @classmethod
    async def connect(cls, url: str) -> FoxgloveClient:
        ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None)
        return cls(ws)

    def by_topic(self, topic: str) -> Channel | None:
        return next((c for c in self.channels.values() if c.topic == topic), None)

    async def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            channel = self.by_topic(topic)
            assert channel is not None, f"{topic} not advertised ({sorted(self.topics())})"
            sub = self._next_sub
            self._next_sub += 1
            self._subs[sub] = channel.id
            subs.append({"id": sub, "channelId": channel.id})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def topics(self) -> set[str]:
        return {c.topic for c in self.channels.values()}

    def _take(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            doc = json.loads(frame)
            op = doc.get("op")
            if op == "serverInfo":
                self.server_info = doc
            elif op == "advertise":
                for c in doc["channels"]:
                    self.channels[c["id"]] = Channel(
                        c["id"],
                        c["topic"],
                        c["encoding"],
                        c.get("schemaName", ""),
                        c.get("schema", ""),
                        c.get("schemaEncoding", ""),
                        _decoder(c),
                    )
            elif op == "unadvertise":
                for cid in doc["channelIds"]:
                    self.channels.pop(cid, None)
                    self.unadvertised.append(cid)
            return
        if frame[0] != 1:  # not message data (time, service responses, ...)
            return
        sub, log_time = struct.unpack_from("<IQ", frame, 1)
        channel = self.channels.get(self._subs.get(sub, -1))
        if channel is not None:
            self.messages.append((channel.topic, log_time, channel.decode(bytes(frame[13:]))))

    async def until(self, done: Callable[[FoxgloveClient], bool], timeout_s: float) -> None:
        """Read frames until ``done(self)`` holds (AssertionError after ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        while not done(self):
            left = deadline - time.monotonic()
            assert left > 0, f"not within {timeout_s:g} s: topics {sorted(self.topics())}"
            try:
                frame = await asyncio.wait_for(self.ws.recv(), timeout=left)
            except TimeoutError:
                continue
            self._take(frame)

    def of(self, topic: str) -> list[Any]:
        return [m for t, _, m in self.messages if t == topic]

    async def close(self) -> None:
        await self.ws.close()
