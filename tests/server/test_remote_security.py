"""An agent reached over a network: Zenoh's TLS and user/password
authentication, set in the Zenoh config files of the agent and the service
(``--zenoh-config`` and a remote rig's ``zenoh_config``), as they are."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import free_port, require_tools
from tests.server.test_remote import START_S, AgentProcess
from tests.serving import Service
from tests.waiting import wait_until

PASSWORD = "rig-link-password-0123"


def _certificates(folder: Path) -> None:
    """A test CA, and a certificate it signed for 127.0.0.1 and localhost."""
    require_tools("openssl")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]

    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True)

    openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.crt", "-subj", "/CN=test-ca")
    openssl("req", *ec, "-keyout", "agent.key", "-out", "agent.csr", "-subj", "/CN=localhost")
    (folder / "ext.cnf").write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
        "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n"
    )
    openssl(
        *("x509", "-req", "-in", "agent.csr", "-CA", "ca.crt", "-CAkey", "ca.key"),
        *("-CAcreateserial", "-out", "agent.crt", "-days", "2", "-extfile", "ext.cnf"),
    )


def _zenoh_config(folder: Path, name: str, password: str, **extra: Any) -> Path:
    tls: dict[str, str] = {"root_ca_certificate": str(folder / "ca.crt")}
    auth: dict[str, str] = {"user": "service", "password": password}
    if "listen" in extra:  # the agent: its certificate, and who may connect
        tls.update(
            listen_private_key=str(folder / "agent.key"),
            listen_certificate=str(folder / "agent.crt"),
        )
        (folder / "users.txt").write_text(f"service:{PASSWORD}\n")
        auth["dictionary_file"] = str(folder / "users.txt")
    doc = {
        "mode": "peer",
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tls": tls}, "auth": {"usrpwd": auth}},
        **{k: {"endpoints": v} for k, v in extra.items()},
    }
    path = folder / f"{name}.json5"
    path.write_text(json.dumps(doc))  # JSON is JSON5
    return path


@pytest.fixture
def tls_agent(tmp_path: Path) -> Any:
    _certificates(tmp_path)
    port = free_port()
    config = _zenoh_config(tmp_path, "agent", PASSWORD, listen=[f"tls/127.0.0.1:{port}"])
    agent = AgentProcess(tmp_path, "sim", port=port, args=["--zenoh-config", str(config)])
    try:
        yield agent
    finally:
        agent.stop()


def _state(folder: Path, endpoint: str, password: str) -> list[str]:
    """What a session with ``password`` gets from the agent's state queryable."""
    import zenoh

    config = zenoh.Config.from_file(
        str(_zenoh_config(folder, f"client-{password}", password, connect=[endpoint]))
    )
    session = zenoh.open(config)
    try:

        def answered() -> list[str]:
            replies = session.get("rigsync/sim/rigsync/state", timeout=2.0)
            return [r.ok.payload.to_string() for r in replies if r.ok is not None]

        if password != PASSWORD:
            return answered()  # the agent is up: the right password got an answer before
        return wait_until(answered, START_S, "an answer over TLS", poll=0.5)
    finally:
        session.close()


def test_an_agent_over_tls_answers_only_who_knows_the_password(
    tmp_path: Path, tls_agent: AgentProcess
) -> None:
    endpoint = f"tls/127.0.0.1:{tls_agent.port}"
    (answer,) = _state(tmp_path, endpoint, PASSWORD)
    assert json.loads(answer)["rig"] == "sim"
    assert _state(tmp_path, endpoint, "not-the-password") == []
    # the service, through its remote rig's own Zenoh config
    service_zenoh = _zenoh_config(tmp_path, "service", PASSWORD)
    config = tmp_path / "service.yaml"
    config.write_text(
        f"rigs: [{{name: sim, kind: remote, connect: ['{endpoint}'], "
        f"zenoh_config: {service_zenoh}}}]\n"
    )
    service = Service(config, timeout_s=30.0)
    try:
        service.wait(
            lambda c: c.get("/rigs/sim/scans/latest").status_code == 200,
            "a scan over TLS",
            START_S,
        )
    finally:
        service.stop()
    assert "Traceback" not in tls_agent.output, tls_agent.output
