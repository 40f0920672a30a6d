"""A driver's hardware hooks, recorded: the fake camera and the fake trigger of
the lifecycle tests share them."""

from __future__ import annotations


class RecordedHooks:
    """Records each hook it is called with; ``fail[name]`` makes that hook raise;
    ``read_result``, when set, is what the driver's read raises."""

    def _init_hooks(self) -> None:
        self.calls: list[str] = []
        self.fail: dict[str, Exception] = {}
        self.read_result: Exception | None = None

    def _hook(self, name: str) -> None:
        self.calls.append(name)
        if name in self.fail:
            raise self.fail[name]

    def _open(self) -> None:
        self._hook("open")

    def _close(self) -> None:
        self._hook("close")

    def _start(self) -> None:
        self._hook("start")

    def _stop(self) -> None:
        self._hook("stop")
