"""uvicorn's server, told at the signal that the service stops.

uvicorn, on SIGINT or SIGTERM, stops listening and then waits for open
connections to finish before the app's shutdown runs; an MJPEG stream, an
event stream or a long poll never finishes by itself, so each waited out the
graceful timeout and was cancelled with a traceback.  This server calls
``on_exit`` first (the stream hub's :meth:`Shutdown.begin`), so those end at
once and uvicorn's wait is short.
"""

from __future__ import annotations

from collections.abc import Callable
from types import FrameType

import uvicorn


class Server(uvicorn.Server):
    def __init__(self, config: uvicorn.Config, on_exit: Callable[[], None]) -> None:
        super().__init__(config)
        self._on_exit = on_exit

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        self._on_exit()
        super().handle_exit(sig, frame)
