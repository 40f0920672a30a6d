"""The udev rules and their installer.

The rules file is parsed by :func:`parse_rules` (which refuses what it does not
know) and then run, by a small evaluator of udev's matching below, against
device chains built the way the kernel reports them (tty or video node ->
USB interface -> USB device -> root hub). The USB ids are written out here from
the issue, not taken from the code, so a rule dropped from the file fails."""

from __future__ import annotations

import fnmatch
import grp
import os
import re
import stat
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from rigsync.cli import udev as udev_cli
from rigsync.cli.main import app
from rigsync.cli.udev import Rule, UdevSyntaxError, parse_rules, rules_for_group
from typer.testing import CliRunner

runner = CliRunner()
RULES = Path(__file__).resolve().parents[2] / "udev" / "99-rigsync.rules"


# -- a small evaluator of udev's matching, for the keys the file uses --------------------


@dataclass
class Dev:
    subsystem: str
    kernel: str
    attrs: dict[str, str] = field(default_factory=dict)
    devtype: str | None = None
    parent: Dev | None = None

    def chain(self) -> list[Dev]:
        out, d = [], self
        while d is not None:
            out.append(d)
            d = d.parent
        return out


@dataclass
class Outcome:
    mode: str | None = None
    group: str | None = None
    symlinks: list[str] = field(default_factory=list)
    env: dict[str, str] = field(default_factory=dict)


def _glob(pattern: str, value: str | None) -> bool:
    if value is None:
        return False
    return any(fnmatch.fnmatchcase(value, p) for p in pattern.split("|"))


def _test(op: str, pattern: str, value: str | None) -> bool:
    hit = _glob(pattern, value)
    return hit if op == "==" else not hit


def evaluate(rules: list[Rule], dev: Dev, action: str = "add", env: dict | None = None) -> Outcome:
    """Apply the rules to one event as udevd would: each rule's match keys on
    the device, its parent keys (ATTRS, SUBSYSTEMS, KERNELS) all on one device
    of the chain, then its assignments in order, with %s{attr}, $env{KEY}, %k."""
    out = Outcome(env={"DEVTYPE": dev.devtype or "", **(env or {})})
    labels = {t.value: i for i, r in enumerate(rules) for t in r.get("LABEL")}
    i = 0
    while i < len(rules):
        rule, i = rules[i], i + 1
        parent_keys = [t for t in rule.tokens if t.key in ("ATTRS", "SUBSYSTEMS", "KERNELS")]
        own = {
            "ACTION": action,
            "SUBSYSTEM": dev.subsystem,
            "KERNEL": dev.kernel,
        }
        ok = True
        for t in rule.tokens:
            if not t.is_match or t in parent_keys:
                continue
            if t.key == "ATTR":
                value = dev.attrs.get(t.attr)
            elif t.key == "ENV":
                value = out.env.get(t.attr, "")
            else:
                value = own[t.key]
            ok = ok and _test(t.op, t.value, value)
        attr_dev = dev
        if ok and parent_keys:
            for d in dev.chain():
                fields = {"SUBSYSTEMS": d.subsystem, "KERNELS": d.kernel}
                if all(
                    _test(t.op, t.value, d.attrs.get(t.attr) if t.key == "ATTRS" else fields[t.key])
                    for t in parent_keys
                ):
                    attr_dev = d
                    break
            else:
                ok = False
        if not ok:
            continue

        def subst(v: str, attr_dev: Dev = attr_dev) -> str:
            v = re.sub(r"%s\{([^}]+)\}", lambda m: attr_dev.attrs.get(m[1], ""), v)
            v = re.sub(r"\$env\{([^}]+)\}", lambda m: out.env.get(m[1], ""), v)
            return v.replace("%k", dev.kernel)

        for t in rule.tokens:
            if t.is_match:
                continue
            if t.key == "MODE":
                out.mode = t.value
            elif t.key == "GROUP":
                out.group = t.value
            elif t.key == "SYMLINK":
                links = subst(t.value).split()
                out.symlinks = links if t.op in ("=", ":=") else [*out.symlinks, *links]
            elif t.key == "ENV":
                out.env[t.attr] = subst(t.value)
            elif t.key == "GOTO":
                i = labels[t.value]
    return out


ROOT_HUB = Dev("usb", "usb1", {"idVendor": "1d6b", "idProduct": "0002", "serial": "0000:00:14.0"})


def usb_device(vid: str, pid: str, serial: str | None = "SER123") -> Dev:
    attrs = {"idVendor": vid, "idProduct": pid}
    if serial is not None:
        attrs["serial"] = serial
    return Dev("usb", "1-3", attrs, "usb_device", ROOT_HUB)


def child(kind: str, parent_usb: Dev, kernel: str, index: str | None = None) -> Dev:
    iface = Dev("usb", f"{parent_usb.kernel}:1.0", {"bInterfaceClass": "0e"}, "usb_interface")
    iface.parent = parent_usb
    attrs = {"index": index} if index is not None else {}
    return Dev(kind, kernel, attrs, None, iface)


@pytest.fixture(scope="module")
def rules() -> list[Rule]:
    return parse_rules(RULES.read_text(), str(RULES))


ZEDS = ["f582", "f682", "f780", "f880"]
TRIGGERS = [
    ("2341", "0043"),
    ("2341", "8036"),
    ("2a03", "0043"),
    ("1a86", "7523"),
    ("0403", "6001"),
]


def test_the_rules_file_parses_into_rules(rules: list[Rule]) -> None:
    assert len(rules) > 10
    assert rules[0].get("GOTO") and rules[-1].get("LABEL")


@pytest.mark.parametrize("pid", ["1000", "1221", "1008"])
def test_ueye_usb_devices_are_granted(rules: list[Rule], pid: str) -> None:
    got = evaluate(rules, usb_device("1409", pid))
    assert (got.group, got.mode) == ("plugdev", "0660")


@pytest.mark.parametrize("pid", ZEDS)
def test_zed_usb_device_and_video_nodes(rules: list[Rule], pid: str) -> None:
    usb = usb_device("2b03", pid, serial="27164421")
    assert (evaluate(rules, usb).group, evaluate(rules, usb).mode) == ("plugdev", "0660")
    capture = evaluate(rules, child("video4linux", usb, "video0", index="0"))
    assert (capture.group, capture.mode) == ("plugdev", "0660")
    assert capture.symlinks == ["rigsync/zed-27164421"]
    meta = evaluate(rules, child("video4linux", usb, "video1", index="1"))
    assert meta.group == "plugdev" and meta.symlinks == [], "one link, to the capture node"


def test_a_zed_without_serial_is_linked_by_its_port(rules: list[Rule]) -> None:
    usb = usb_device("2b03", "f582", serial=None)
    tag = "pci-0000_00_14_0-usb-0_3_1_0"
    got = evaluate(rules, child("video4linux", usb, "video0", "0"), env={"ID_PATH_TAG": tag})
    assert got.symlinks == [f"rigsync/zed-port-{tag}"] and got.group == "plugdev"


@pytest.mark.parametrize("pid", ["f681", "f781", "f881"])
def test_zed_imus_are_granted(rules: list[Rule], pid: str) -> None:
    usb = usb_device("2b03", pid)
    assert evaluate(rules, usb).group == "plugdev"
    assert evaluate(rules, child("hidraw", usb, "hidraw0")).group == "plugdev"


def test_capture_cards(rules: list[Rule]) -> None:
    usb = usb_device("2935", "0008", serial="B208200526000")
    assert evaluate(rules, usb).group == "plugdev"
    node = evaluate(rules, child("video4linux", usb, "video2", "0"))
    assert (node.group, node.mode) == ("plugdev", "0660")
    assert node.symlinks == ["rigsync/capture-B208200526000"]


@pytest.mark.parametrize(("vid", "pid"), TRIGGERS)
def test_trigger_boards_are_granted_linked_and_kept_from_modemmanager(
    rules: list[Rule], vid: str, pid: str
) -> None:
    tty = child("tty", usb_device(vid, pid, serial="85735313"), "ttyACM0")
    got = evaluate(rules, tty)
    assert (got.group, got.mode) == ("plugdev", "0660")
    assert got.symlinks == ["rigsync/trigger-85735313"]
    assert got.env.get("ID_MM_DEVICE_IGNORE") == "1"


def test_a_board_without_serial_gets_its_port_not_the_hubs_serial(rules: list[Rule]) -> None:
    tty = child("tty", usb_device("1a86", "7523", serial=None), "ttyUSB0")
    tag = "pci-0000_00_14_0-usb-0_1_2_1_0"
    got = evaluate(rules, tty, env={"ID_PATH_TAG": tag})
    assert got.symlinks == [f"rigsync/trigger-port-{tag}"]
    assert got.group == "plugdev"


@pytest.mark.parametrize(
    "dev",
    [
        usb_device("046d", "c52b"),  # a mouse receiver
        child("video4linux", usb_device("046d", "0825"), "video0", "0"),  # a webcam
        child("tty", usb_device("067b", "2303"), "ttyUSB0"),  # a Prolific adapter
        child("tty", usb_device("1a86", "5523"), "ttyUSB0"),  # a CH341 in another mode
        usb_device("2b03", "f999"),  # a Stereolabs product we do not know
    ],
)
def test_other_devices_are_left_alone(rules: list[Rule], dev: Dev) -> None:
    got = evaluate(rules, dev)
    assert (got.group, got.mode, got.symlinks) == (None, None, [])


def test_removal_events_skip_everything(rules: list[Rule]) -> None:
    got = evaluate(rules, child("tty", usb_device("2341", "0043"), "ttyACM0"), action="remove")
    assert (got.group, got.symlinks) == (None, [])


def test_the_group_is_substituted_everywhere(rules: list[Rule]) -> None:
    text = rules_for_group("rigops")
    sub = parse_rules(text)
    assert {t.value for r in sub for t in r.get("GROUP")} == {"rigops"}
    assert "plugdev" not in "".join(t.value for r in sub for t in r.tokens)
    tty = child("tty", usb_device("2341", "0043"), "ttyACM0")
    assert evaluate(sub, tty).group == "rigops"
    with pytest.raises(ValueError, match="not a group name"):
        rules_for_group("Bad Group")


# -- the parser ------------------------------------------------------------------------


def test_parser_reads_the_syntax_it_claims() -> None:
    text = (
        "# a comment\n"
        "\n"
        'ACTION=="remove", GOTO="end"\n'
        'SUBSYSTEM=="tty", ATTRS{idVendor}=="2341", \\\n'
        '    ATTR{x}!="y",ENV{A}="1", ENV{B}=="", SYMLINK+="a/b-%s{serial}"\n'
        "  # indented comment\n"
        'LABEL="end"\n'
    )
    rules = parse_rules(text)
    assert [r.line for r in rules] == [3, 4, 7]
    toks = rules[1].tokens
    assert [(t.key, t.attr, t.op, t.value) for t in toks] == [
        ("SUBSYSTEM", None, "==", "tty"),
        ("ATTRS", "idVendor", "==", "2341"),
        ("ATTR", "x", "!=", "y"),
        ("ENV", "A", "=", "1"),
        ("ENV", "B", "==", ""),
        ("SYMLINK", None, "+=", "a/b-%s{serial}"),
    ]


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ('FOO=="x"', "unknown key 'FOO'"),
        ('MODE=="0660"', "MODE does not take '=='"),
        ('ATTR{idVendor}="1409"', "ATTR does not take '='"),
        ('SUBSYSTEM~="usb"', "expected KEY"),
        ('ATTRS=="1409"', "ATTRS needs {attribute}"),
        ('GROUP{x}="plugdev"', "GROUP takes no {attribute}"),
        ("SUBSYSTEM==usb", "expected KEY"),
        ('SUBSYSTEM=="usb" MODE="0660"', "expected a comma"),
        ('SUBSYSTEM=="usb",', "ends in a comma"),
        ('MODE="rw"', "not an octal mode"),
        ('GOTO="nowhere"', "has no LABEL"),
        ('SUBSYSTEM=="usb", \\', "ends in a backslash"),
    ],
)
def test_parser_refuses_what_it_does_not_know(text: str, why: str) -> None:
    with pytest.raises(UdevSyntaxError, match=re.escape(why)) as err:
        parse_rules("# first line\n" + text + "\n", "x.rules")
    assert str(err.value).startswith("x.rules:2: ")


# -- rigsync udev install --------------------------------------------------------------


@pytest.fixture
def fake_udevadm(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A udevadm first on PATH that appends its arguments to a log file (and
    fails when FAKE_UDEVADM_FAIL names its first argument)."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    log = tmp_path / "udevadm.log"
    script = bin_dir / "udevadm"
    script.write_text(
        "#!/bin/sh\n"
        f'echo "$*" >> "{log}"\n'
        'if [ "$1" = "$FAKE_UDEVADM_FAIL" ]; then echo "Failed to send reload request" >&2; '
        "exit 1; fi\n"
    )
    script.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    return log


def my_group() -> str:
    return grp.getgrgid(os.getgid()).gr_name


def test_dry_run_prints_the_file_and_commands_and_touches_nothing(
    tmp_path: Path, fake_udevadm: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(os, "geteuid", lambda: 1000)  # not root: a dry run needs nothing
    rules_dir = tmp_path / "rules.d"
    rules_dir.mkdir()
    result = runner.invoke(
        app, ["udev", "install", "--dry-run", "--group", "rigops", "--rules-dir", str(rules_dir)]
    )
    assert result.exit_code == 0, result.output
    assert result.stdout == rules_for_group("rigops")
    assert 'GROUP="rigops"' in result.stdout and 'GROUP="plugdev"' not in result.stdout
    err = result.stderr.splitlines()
    assert err[0].startswith(f"would write {rules_dir / '99-rigsync.rules'} ")
    assert "would run: udevadm control --reload-rules" in err
    assert "would run: udevadm trigger" in err
    assert list(rules_dir.iterdir()) == [] and not fake_udevadm.exists()


def test_without_root_it_refuses_in_one_line(
    tmp_path: Path, fake_udevadm: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    rules_dir = tmp_path / "rules.d"
    rules_dir.mkdir()
    result = runner.invoke(app, ["udev", "install", "--rules-dir", str(rules_dir)])
    assert result.exit_code == 2
    assert len(result.stderr.splitlines()) == 1 and "root" in result.stderr
    assert "sudo" in result.stderr
    assert list(rules_dir.iterdir()) == [] and not fake_udevadm.exists()


def test_install_writes_the_rules_and_reloads_udev(
    tmp_path: Path, fake_udevadm: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    rules_dir = tmp_path / "rules.d"
    rules_dir.mkdir()
    (rules_dir / "99-rigsync.rules").write_text("# an older version\n")
    group = my_group()

    result = runner.invoke(
        app, ["udev", "install", "--group", group, "--rules-dir", str(rules_dir)]
    )

    assert result.exit_code == 0, result.output
    target = rules_dir / "99-rigsync.rules"
    assert target.read_text() == rules_for_group(group)
    assert stat.S_IMODE(target.stat().st_mode) == 0o644
    assert [p.name for p in rules_dir.iterdir()] == ["99-rigsync.rules"], "no temp file left"
    assert fake_udevadm.read_text().splitlines() == ["control --reload-rules", "trigger"]
    assert f"wrote {target}" in result.stdout


def test_a_failing_udevadm_is_reported(
    tmp_path: Path, fake_udevadm: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    monkeypatch.setenv("FAKE_UDEVADM_FAIL", "control")
    rules_dir = tmp_path / "rules.d"
    rules_dir.mkdir()
    result = runner.invoke(
        app, ["udev", "install", "--group", my_group(), "--rules-dir", str(rules_dir)]
    )
    assert result.exit_code == 2
    assert "udevadm control --reload-rules" in result.stderr
    assert "Failed to send reload request" in result.stderr
    assert fake_udevadm.read_text().splitlines() == ["control --reload-rules"], "stops there"


@pytest.mark.parametrize(
    ("args", "why"),
    [
        (["--group", "no-such-group-rigsync"], "no such group"),
        (["--group", "Not A Group"], "not a group name"),
    ],
)
def test_install_refuses_a_bad_group(
    tmp_path: Path, fake_udevadm: Path, monkeypatch: pytest.MonkeyPatch, args: list, why: str
) -> None:
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    rules_dir = tmp_path / "rules.d"
    rules_dir.mkdir()
    result = runner.invoke(app, ["udev", "install", *args, "--rules-dir", str(rules_dir)])
    assert result.exit_code == 2 and why in result.stderr
    assert list(rules_dir.iterdir()) == [] and not fake_udevadm.exists()


def test_install_without_udevadm_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    monkeypatch.setattr(udev_cli.shutil, "which", lambda name: None)
    rules_dir = tmp_path / "rules.d"
    rules_dir.mkdir()
    result = runner.invoke(
        app, ["udev", "install", "--group", my_group(), "--rules-dir", str(rules_dir)]
    )
    assert result.exit_code == 2 and "udevadm not found" in result.stderr
    assert list(rules_dir.iterdir()) == []
