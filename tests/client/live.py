"""The real service (``rigsync serve`` in its own process) on the built-in
simulated rig, for the stream and client tests."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

import httpx

from tests.serving import processed as processed_at_least
from tests.serving import serve

TOKEN = "streams-test-token-0123456789abcdef"


@contextmanager
def live_service(
    min_pairs: int = 10, token: str = TOKEN, rate_hz: float | None = None
) -> Iterator[str]:
    """The base URL of a running service whose sim rig (triggered at
    ``rate_hz``, by default the built-in 20 Hz) has published ``min_pairs``
    pairs; changes need ``token``."""
    with serve(
        token=token,
        rate_hz=rate_hz,
        until=processed_at_least(min_pairs),
        what=f"{min_pairs} processed pairs from the sim rig",
        timeout_s=5.0,
    ) as running:
        yield running.url


def processed(client: httpx.Client) -> tuple[int, float]:
    """The rig's processed-pair count and when it was read."""
    doc = client.get("/rigs/sim").json()
    return doc["health"]["runtime"]["processed"], time.monotonic()
