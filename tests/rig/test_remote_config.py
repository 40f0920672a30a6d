"""``kind: remote`` in a service's config, and the agent's zenoh sink options."""

from __future__ import annotations

from pathlib import Path

import pytest
from rigsync.rig.config import ConfigError, load_config
from rigsync.rig.zenoh_sink import parse_options


def _load(tmp_path: Path, rig: str) -> object:
    path = tmp_path / "rigs.yaml"
    path.write_text(f"rigs:\n  - {rig}\n")
    return load_config(path).rigs[0]


def _refusal(tmp_path: Path, rig: str) -> str:
    with pytest.raises(ConfigError) as info:
        _load(tmp_path, rig)
    return "\n".join(issue.format("rigs.yaml") for issue in info.value.issues)


def test_a_remote_rig_names_its_agent_and_its_agents_name_for_it(tmp_path: Path) -> None:
    rig = _load(tmp_path, "{name: front, kind: remote, connect: [tcp/127.0.0.1:7447]}")
    assert rig.remote_name == "front"  # type: ignore[attr-defined]
    rig = _load(tmp_path, "{name: front, kind: remote, connect: ['tcp/[::1]:7447'], rig: sim}")
    assert rig.remote_name == "sim"  # type: ignore[attr-defined]
    # a Zenoh config file beside the config, as every path of a config is
    rig = _load(
        tmp_path, "{name: a, kind: remote, connect: [tcp/127.0.0.1:1], zenoh_config: z.json5}"
    )
    assert rig.zenoh_config == tmp_path / "z.json5"  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    "endpoint", ["tcp/10.0.0.7:7447", "udp/192.168.1.20:7447", "tcp/rig.local:7447"]
)
def test_an_endpoint_off_this_machine_needs_tls_or_says_insecure(
    tmp_path: Path, endpoint: str
) -> None:
    message = _refusal(tmp_path, f"{{name: a, kind: remote, connect: [{endpoint}]}}")
    assert f"{endpoint} leaves this machine without TLS" in message and "rigs.yaml:2" in message
    rig = _load(tmp_path, f"{{name: a, kind: remote, connect: [{endpoint}], insecure: true}}")
    assert rig.insecure is True  # type: ignore[attr-defined]
    secure = endpoint.replace("tcp/", "tls/").replace("udp/", "quic/")
    assert _load(tmp_path, f"{{name: a, kind: remote, connect: [{secure}]}}") is not None


@pytest.mark.parametrize(
    ("rig", "expected"),
    [
        ("{name: a, kind: remote, connect: []}", "connect: must have at least 1 item, got 0"),
        ("{name: a, kind: remote, connect: [127.0.0.1:7447]}", "expected PROTOCOL/HOST:PORT"),
        ("{name: a, kind: remote}", "connect"),
        ("{name: a, kind: remote, connect: [tcp/127.0.0.1:1], rig: Bad}", "rig"),
    ],
)
def test_a_bad_remote_rig_is_refused_with_the_field(
    tmp_path: Path, rig: str, expected: str
) -> None:
    assert expected in _refusal(tmp_path, rig)


@pytest.mark.parametrize(
    ("options", "expected"),
    [
        ({"images": "gif"}, "images"),
        ({"topics": ["scan/diagonal"]}, "topics: unknown scan/diagonal"),
        ({"rate_hz": {"scan/sideways": 5}}, "rate_hz: unknown scan/sideways"),
        ({"rate_hz": {"rigsync/result": 0}}, "rate_hz.rigsync/result"),
        ({"colour": True}, "colour"),
    ],
)
def test_zenoh_sink_options_are_checked_by_name(options: dict, expected: str) -> None:
    with pytest.raises(ValueError, match=expected):
        parse_options(options)
