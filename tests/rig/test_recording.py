"""Recording to MCAP, read back with Foxglove's reader (``mcap`` with
``mcap-ros2-support``'s decoder) and rosbags' CDR decoder, not with rigsync's
own code: ``rigsync record`` as a user runs it, a recorder killed mid-run,
the ``mcap`` sink splitting files, and a disk that fails."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import mcap.reader as mcap_reader
import mcap_ros2.decoder as mcap_ros2
import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from rigsync.calibration.io import load_calibration
from rigsync.drivers.sim import code
from rigsync.rig import recording
from rigsync.rig.config import load_config
from rigsync.rig.managed import ManagedRig
from rigsync.rig.recording import McapSink
from rigsync.rig.ros2 import typestore

from tests.waiting import wait_until

W, H = 376, 240
SMALL = f"""\
rigs:
  - kind: sim
    name: sim
    cameras: {{width: {W}, height: {H}}}
    trigger: {{port: "sim://", rate_hz: 10.0}}
    sim: {{supersample: 1}}
"""
PAIR_TOPICS = {
    "/sim/left/image_raw": "sensor_msgs/msg/Image",
    "/sim/right/image_raw": "sensor_msgs/msg/Image",
    "/sim/left/camera_info": "sensor_msgs/msg/CameraInfo",
    "/sim/right/camera_info": "sensor_msgs/msg/CameraInfo",
    "/sim/depth/image_rect": "sensor_msgs/msg/Image",
    "/sim/disparity": "stereo_msgs/msg/DisparityImage",
    "/sim/scan/horizontal": "sensor_msgs/msg/LaserScan",
    "/sim/scan/vertical": "sensor_msgs/msg/LaserScan",
}


def record(tmp_path: Path, *args: str, config: str = SMALL) -> subprocess.CompletedProcess[str]:
    cfg = tmp_path / "rigs.yaml"
    cfg.write_text(config)
    return subprocess.run(
        [sys.executable, "-m", "rigsync.cli.main", "record", "--config", str(cfg), *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def decoded(path: Path) -> list[tuple[Any, Any, Any, Any]]:
    """(schema, channel, message, decoded) of every message, with Foxglove's decoder."""
    with path.open("rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[mcap_ros2.DecoderFactory()])
        return list(reader.iter_decoded_messages())


def image_array(msg: Any) -> np.ndarray:
    dtype = {"mono8": np.uint8, "bgr8": np.uint8, "32FC1": np.float32}[msg.encoding]
    a = np.frombuffer(bytes(msg.data), dtype=dtype)
    return (
        a.reshape(msg.height, msg.width, -1).squeeze(-1)
        if msg.encoding != "bgr8"
        else a.reshape(msg.height, msg.width, 3)
    )


def stamp_ns(msg: Any) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_record_writes_ros2_messages_that_foxglove_and_rosbags_read(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    proc = record(tmp_path, "--rig", "sim", "--pairs", "6", "-o", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["pairs"] == 6 and summary["path"] == str(out) and summary["dropped"] == 0
    assert summary["bytes"] == out.stat().st_size

    with out.open("rb") as f:
        reader = mcap_reader.make_reader(f)
        header = reader.get_header()
        assert header.profile == "ros2"
        assert all(s.encoding == "ros2msg" for s in reader.get_summary().schemas.values())
        assert all(c.message_encoding == "cdr" for c in reader.get_summary().channels.values())
        attachments = {a.name: a for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert metadata["rigsync"]["rig"] == "sim" and metadata["rigsync"]["version"]
    assert json.loads(metadata["config"]["rig"])["cameras"]["width"] == W
    # which devices made it: the sim's two cameras by their serials
    assert (metadata["device.left"]["serial"], metadata["device.right"]["serial"]) == (
        "SIM1",
        "SIM2",
    )
    assert metadata["device.left"]["model"] == "simulated uEye ML"
    calib_file = tmp_path / "calibration.yaml"
    calib_file.write_bytes(attachments["calibration.yaml"].data)
    calib = load_calibration(calib_file)

    by_topic: dict[str, list[tuple[Any, Any]]] = defaultdict(list)
    sequences: list[int] = []
    for schema, channel, message, msg in decoded(out):
        by_topic[channel.topic].append((schema, msg))
        if channel.topic == "/sim/left/image_raw":
            sequences.append(message.sequence)
        # rosbags' own decoder reads the same bytes
        again = typestore().deserialize_cdr(message.data, schema.name)
        assert again.__msgtype__ == schema.name
        if schema.name == "sensor_msgs/msg/Image":
            assert bytes(again.data) == bytes(msg.data) and again.header.stamp.sec == (
                msg.header.stamp.sec
            )
    for topic, msgtype in PAIR_TOPICS.items():
        assert len(by_topic[topic]) == 6, topic
        assert {s.name for s, _ in by_topic[topic]} == {msgtype}
    assert "/tf_static" in by_topic and "/sim/rigsync/settings" in by_topic
    assert "/sim/points2" not in by_topic  # not asked for

    lefts = [m for _, m in by_topic["/sim/left/image_raw"]]
    rights = [m for _, m in by_topic["/sim/right/image_raw"]]
    seqs = []
    for left, right in zip(lefts, rights, strict=True):
        assert left.encoding == "mono8" and (left.width, left.height) == (W, H)
        assert stamp_ns(left) == stamp_ns(right)  # one trigger, one stamp
        seq = code.decode(image_array(left))
        assert code.decode(image_array(right)) == seq  # the same trigger exposed both
        seqs.append(seq)
        assert left.header.frame_id == "sim_left_optical_frame"
    assert seqs == sorted(set(seqs))
    assert sequences == seqs  # each pair's messages carry its trigger number
    stamps = {stamp_ns(m) for m in lefts}
    for topic in PAIR_TOPICS:  # every topic of a pair carries the pair's stamp
        assert {stamp_ns(m) for _, m in by_topic[topic]} == stamps, topic

    # camera infos: the calibration in force, the right P[3] = -fx B
    (_, info_r), *_ = by_topic["/sim/right/camera_info"]
    (_, info_l), *_ = by_topic["/sim/left/camera_info"]
    np.testing.assert_allclose(np.reshape(info_l.k, (3, 3)), calib.K1)
    np.testing.assert_allclose(np.reshape(info_r.k, (3, 3)), calib.K2)
    np.testing.assert_allclose(info_r.d, calib.D2.ravel())
    rect = calib.rectify(0.0)
    np.testing.assert_allclose(np.reshape(info_r.p, (3, 4)), rect.P2)
    assert info_r.p[3] == pytest.approx(-info_r.p[0] * calib.baseline_m, rel=1e-6)
    assert info_r.distortion_model == "plumb_bob" and (info_r.width, info_r.height) == (W, H)

    # depth: metres, NaN for no data, the sim's box 4 m ahead in the middle
    (_, depth), *_ = by_topic["/sim/depth/image_rect"][-1:]
    d = image_array(depth)
    assert depth.encoding == "32FC1" and d.shape == (H, W)
    assert np.isnan(d[:10]).all()  # above the matched rows
    assert np.nanmedian(d[H // 2 - 10 : H // 2 + 10, W // 2 - 10 : W // 2 + 10]) == pytest.approx(
        4.0, rel=0.08
    )
    (_, disp), *_ = by_topic["/sim/disparity"][-1:]
    assert disp.t == pytest.approx(calib.baseline_m) and disp.f == pytest.approx(rect.P1[0, 0])
    disparity = image_array(disp.image)
    finite = np.isfinite(disparity) & np.isfinite(d)
    # depth = f B / disparity, pixel by pixel
    np.testing.assert_allclose(d[finite], disp.f * disp.t / disparity[finite], rtol=1e-3)
    (_, scan), *_ = by_topic["/sim/scan/horizontal"][-1:]
    assert scan.header.frame_id == "sim_scan_horizontal"
    assert np.nanmin(np.asarray(scan.ranges, float)) == pytest.approx(4.0, rel=0.08)
    (_, tf), *_ = by_topic["/tf_static"]
    children = {t.child_frame_id: t for t in tf.transforms}
    assert set(children) >= {"sim_left_optical_frame", "sim_right_optical_frame"}
    right_tf = children["sim_right_optical_frame"]
    assert right_tf.header.frame_id == "sim_left_optical_frame"
    assert right_tf.transform.translation.x == pytest.approx(calib.baseline_m, rel=1e-6)
    (_, settings), *_ = by_topic["/sim/rigsync/settings"]
    assert json.loads(settings.data)["rig"] == "sim"


def test_topics_and_compression_are_as_asked(tmp_path: Path) -> None:
    out = tmp_path / "scans.mcap"
    proc = record(
        tmp_path,
        *("--pairs", "2", "-o", str(out), "--topics", "scan/horizontal,points2"),
        *("--compression", "lz4"),
    )
    assert proc.returncode == 0, proc.stderr
    topics = {channel.topic for _, channel, _, _ in decoded(out)}
    assert topics == {
        "/sim/left/image_raw",
        "/sim/right/image_raw",
        "/sim/left/camera_info",
        "/sim/right/camera_info",
        "/sim/scan/horizontal",
        "/sim/points2",
        "/tf_static",
        "/sim/rigsync/settings",
    }
    with out.open("rb") as f:
        reader = mcap_reader.make_reader(f)
        chunks = reader.get_summary().chunk_indexes
    assert chunks and {c.compression for c in chunks} == {"lz4"}
    cloud = next(m for _, c, _, m in decoded(out) if c.topic == "/sim/points2")
    pts = np.frombuffer(bytes(cloud.data), np.float32).reshape(-1, 3)
    assert cloud.point_step == 12 and len(pts) == cloud.width > 1000
    assert [f.name for f in cloud.fields] == ["x", "y", "z"]
    assert np.nanmedian(pts[:, 2]) > 1.0  # forward, metres


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--pairs", "2", "--seconds", "1"), "give one of --seconds S or --pairs N"),
        (("--pairs", "2", "--topics", "scan/sideways"), "--topics scan/sideways: unknown"),
        (("--pairs", "2", "--compression", "gzip"), "--compression 'gzip': expected one of"),
        (("--pairs", "2", "--rig", "nope"), "--rig 'nope': not in --config"),
    ],
)
def test_bad_arguments_are_named(tmp_path: Path, args: tuple[str, ...], message: str) -> None:
    proc = record(tmp_path, *args, "-o", str(tmp_path / "x.mcap"))
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert not (tmp_path / "x.mcap").exists()


def test_an_existing_file_is_kept_and_an_unwritable_path_named(tmp_path: Path) -> None:
    out = tmp_path / "kept.mcap"
    out.write_bytes(b"a flight")
    proc = record(tmp_path, "--pairs", "1", "-o", str(out))
    assert proc.returncode == 2 and "exists; give --overwrite" in proc.stderr
    assert out.read_bytes() == b"a flight"
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    proc = record(tmp_path, "--pairs", "1", "-o", str(blocked / "x.mcap"))
    assert proc.returncode == 2 and f"{blocked / 'x.mcap'}: cannot write" in proc.stderr


def test_a_recorder_killed_mid_run_leaves_a_file_readable_to_its_last_chunk(
    tmp_path: Path,
) -> None:
    out = tmp_path / "killed.mcap"
    cfg = tmp_path / "rigs.yaml"
    cfg.write_text(SMALL)
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "rigsync.cli.main", "record", "--config", str(cfg)),
            *("--seconds", "600", "-o", str(out), "--json"),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    sizes: set[int] = set()

    def chunks_written() -> bool:
        """Each chunk lands on disk in one write, so the file's size steps."""
        if out.exists():
            sizes.add(out.stat().st_size)
        return len(sizes) >= 4  # the header, then three chunks at least

    try:
        wait_until(chunks_written, 120, "three chunks written", poll=0.02)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    with out.open("rb") as f:
        reader = mcap_reader.NonSeekingReader(f, decoder_factories=[mcap_ros2.DecoderFactory()])
        got: list[tuple[str, Any]] = []
        try:
            # in file order: in log-time order the reader would first read to the end
            for _, channel, _, msg in reader.iter_decoded_messages(log_time_order=False):
                got.append((channel.topic, msg))
        except EndOfFile:  # the torn tail: the chunk being written when it was killed
            pass
    lefts = [m for t, m in got if t == "/sim/left/image_raw"]
    rights = [m for t, m in got if t == "/sim/right/image_raw"]
    assert len(lefts) >= 2 and len(rights) >= 2
    for left in lefts:
        assert code.decode(image_array(left)) >= 0 and len(bytes(left.data)) == W * H


def run_rig(config_text: str, tmp_path: Path) -> ManagedRig:
    cfg = tmp_path / "rigs.yaml"
    cfg.write_text(config_text)
    rig = ManagedRig(load_config(cfg).rigs[0], 0)
    rig.start()
    return rig


def test_the_mcap_sink_splits_files_each_whole_and_the_pairs_run_on(tmp_path: Path) -> None:
    folder = tmp_path / "flights"
    text = (
        SMALL
        + f'    sinks: [{{kind: mcap, path: "{folder}/{{rig}}-{{index}}.mcap", split_mb: 1}}]\n'
    )
    rig = run_rig(text, tmp_path)
    try:
        wait_until(lambda: len(list(folder.glob("*.mcap"))) >= 4, 120, "four files")
    finally:
        rig.stop()
    files = sorted(folder.glob("*.mcap"), key=lambda p: int(p.stem.split("-")[1]))
    assert [p.name for p in files[:4]] == ["sim-0.mcap", "sim-1.mcap", "sim-2.mcap", "sim-3.mcap"]
    seqs: list[int] = []
    for path in files:
        with path.open("rb") as f:
            reader = mcap_reader.make_reader(f)
            assert reader.get_summary() is not None  # each closed with its index
            assert {a.name for a in reader.iter_attachments()} == {"calibration.yaml"}
        topics = [c.topic for _, c, _, _ in decoded(path)]
        assert "/tf_static" in topics  # each file stands alone
        seqs += [
            code.decode(image_array(m))
            for _, c, _, m in decoded(path)
            if c.topic == "/sim/left/image_raw"
        ]
        if path != files[-1]:
            assert path.stat().st_size >= 1024 * 1024
    assert seqs == sorted(set(seqs))  # no pair twice, in order across the files
    status = {s["name"]: s for s in rig.sink_status()}
    assert status["mcap"]["errors"] == 0


def test_a_restarted_rig_keeps_its_last_runs_file_and_records_beside_it(tmp_path: Path) -> None:
    folder = tmp_path / "always"
    text = SMALL + f'    sinks: [{{kind: mcap, path: "{folder}/flight.mcap"}}]\n'

    def lefts(path: Path) -> int:
        return [c.topic for _, c, _, _ in decoded(path)].count("/sim/left/image_raw")

    def books() -> dict[str, Any]:
        (mcap,) = [s for s in rig.sink_status() if s["kind"] == "mcap"]
        return mcap

    def written() -> int:
        return int(books()["written"])

    rig = run_rig(text, tmp_path)
    try:
        wait_until(lambda: written() >= 3, 120, "three results recorded")
    finally:
        rig.stop()
    first = (folder / "flight.mcap").read_bytes()
    assert lefts(folder / "flight.mcap") >= 3
    rig.start()  # the same rig again, as a restart over HTTP does
    try:
        wait_until(lambda: written() >= 3, 120, "three results of the second run recorded")
    finally:
        rig.stop()
    assert (folder / "flight.mcap").read_bytes() == first  # kept as it was
    assert lefts(folder / "flight.1.mcap") >= 3
    assert books()["errors"] == 0


def test_a_full_disk_stops_the_recording_with_its_error_and_the_rig_runs_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    writes = {"n": 0}
    real = recording.McapFile.write

    def filling(self: recording.McapFile, message: Any, sequence: int | None = None) -> None:
        writes["n"] += 1
        if writes["n"] > 30:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(self, message, sequence)

    monkeypatch.setattr(recording.McapFile, "write", filling)
    rig = run_rig(SMALL, tmp_path)
    sink = McapSink("sim", tmp_path / "full.mcap")
    runner = rig.attach("rec", sink, inline=False)
    try:
        wait_until(sink.done.is_set, 120, "the recording to stop")
        books = sink.books()
        assert books["state"] == "failed"
        assert f"{tmp_path / 'full.mcap'}: [Errno 28] No space left on device" in books["error"]
        served = rig.latest.seq if rig.latest is not None else -1
        wait_until(lambda: rig.latest is not None and rig.latest.seq > served + 2, 60, "more pairs")
        assert rig.state == "running"
    finally:
        rig.stop()
        runner.close()
    assert runner.errors == 1 and "No space left on device" in (runner.last_error or "")
    # what was written before the disk filled is kept (and the images of the pair
    # it filled on), and the file closed whole
    lefts = [c.topic for _, c, _, _ in decoded(tmp_path / "full.mcap")].count("/sim/left/image_raw")
    assert sink.pairs >= 2 and lefts in (sink.pairs, sink.pairs + 1)


# -- over HTTP --------------------------------------------------------------------------


@pytest.fixture
def served(tmp_path: Path) -> Any:
    """The service on the small sim rig, its config (and so its data folder) in
    ``tmp_path/etc``; a client with the token."""
    from fastapi.testclient import TestClient
    from rigsync.server.app import create_app

    folder = tmp_path / "etc"
    folder.mkdir()
    (folder / "rigs.yaml").write_text(SMALL)
    app = create_app(load_config(folder / "rigs.yaml"), folder / "rigs.yaml")
    with TestClient(app) as client:
        client.headers["Authorization"] = f"Bearer {app.state.token}"
        wait_until(lambda: client.get("/rigs/sim/scans/latest").status_code == 200, 60, "a scan")
        yield client, folder


def test_a_recording_over_http_starts_counts_and_stops(served: Any, tmp_path: Path) -> None:
    client, folder = served
    # until DELETE; one recording of a rig at a time
    resp = client.post(
        "/rigs/sim/recording", json={"path": "flights/a.mcap", "topics": ["scan/horizontal"]}
    )
    assert resp.status_code == 201, resp.text
    assert resp.json()["path"] == str((folder / "flights" / "a.mcap").resolve())
    busy = client.post("/rigs/sim/recording", json={"path": "flights/b.mcap"})
    assert busy.status_code == 409 and "recording already" in busy.text
    wait_until(lambda: client.get("/rigs/sim/recording").json()["pairs"] >= 2, 60, "two pairs")
    ended = client.delete("/rigs/sim/recording").json()
    assert ended["state"] == "stopped" and ended["topics"] == ["scan/horizontal"]
    topics = {c.topic for _, c, _, _ in decoded(folder / "flights" / "a.mcap")}
    assert "/sim/scan/horizontal" in topics and "/sim/depth/image_rect" not in topics
    assert not (folder / "flights" / "b.mcap").exists()
    # for a number of pairs: it stops by itself
    resp = client.post("/rigs/sim/recording", json={"path": "flights/c.mcap", "pairs": 4})
    assert resp.status_code == 201, resp.text
    done = wait_until(
        lambda: (s := client.get("/rigs/sim/recording").json())["state"] == "stopped" and s,
        60,
        "four pairs recorded",
    )
    assert done["pairs"] == 4 and done["dropped"] == 0 and done["error"] is None
    path = folder / "flights" / "c.mcap"
    assert done["bytes"] == path.stat().st_size
    assert [c.topic for _, c, _, _ in decoded(path)].count("/sim/left/image_raw") == 4
    # an existing file is kept unless asked
    again = client.post("/rigs/sim/recording", json={"path": "flights/a.mcap"})
    assert again.status_code == 409 and "overwrite: true" in again.text
    assert client.get("/rigs/sim").json()["state"] == "running"  # the rig never stopped


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ({"path": "../outside.mcap"}, "path", "data folder"),
        ({"path": "/etc/x.mcap"}, "path", "data folder"),
        ({"path": "flight.bag"}, "path", "must end in .mcap"),
        ({"path": "{rig:.>2.0}/x.mcap"}, "path", "expected only {rig}, {start}, {index}"),
        ({"path": "a.mcap", "seconds": -1}, "seconds", "greater than 0"),
        ({"path": "a.mcap", "topics": ["scan/sideways"]}, "topics", "scan/horizontal"),
        ({"path": "a.mcap", "compression": "gzip"}, "compression", "zstd"),
    ],
)
def test_a_bad_recording_request_is_refused_naming_the_field(
    served: Any, body: dict[str, Any], field: str, words: str
) -> None:
    client, folder = served
    resp = client.post("/rigs/sim/recording", json=body)
    assert resp.status_code == 422, resp.text
    (problem,) = resp.json()["detail"]
    assert problem["field"].startswith(field) and words in problem["message"], problem
    assert client.get("/rigs/sim/recording").status_code == 404  # nothing started
    assert not list(folder.rglob("*.mcap"))


def test_a_recording_needs_the_token(served: Any) -> None:
    client, _ = served
    resp = client.post(
        "/rigs/sim/recording", json={"path": "a.mcap"}, headers={"Authorization": ""}
    )
    assert resp.status_code == 401


# -- replay -----------------------------------------------------------------------------


class Keep:
    """An inline sink keeping each result's seq, stamp and depth (mm, as the
    recording's float metres rounded)."""

    def __init__(self) -> None:
        self.got: list[tuple[int, int, np.ndarray]] = []

    def write(self, result: Any) -> None:
        self.got.append((result.seq, result.stamp_ns, result.depth.copy()))

    def close(self) -> None:
        pass


def load_config_text(tmp_path: Path, text: str) -> Any:
    path = tmp_path / "other.yaml"
    path.write_text(text)
    return load_config(path)


def replay_rig(tmp_path: Path, text: str) -> tuple[ManagedRig, Keep]:
    cfg = tmp_path / "replay.yaml"
    cfg.write_text(text)
    rig = ManagedRig(load_config(cfg).rigs[0], 0)
    keep = Keep()
    rig.attach("keep", keep)
    rig.start()
    return rig, keep


def replayed(tmp_path: Path, text: str) -> list[tuple[int, int, np.ndarray]]:
    """(seq, stamp, depth) of every pair a replay without ``loop`` serves."""
    rig, keep = replay_rig(tmp_path, text)
    try:
        wait_until(lambda: "end of the recording" in (rig.reason or ""), 120, "the replay's end")
        assert rig.state == "degraded"  # ended, and saying so
    finally:
        rig.stop()
    return keep.got


def same_depth(a: np.ndarray, b: np.ndarray) -> bool:
    """The same pixels valid, with more than 1000 of them, and equal to the millimetre."""
    finite = np.isfinite(a)
    return bool(
        np.array_equal(finite, np.isfinite(b))
        and finite.sum() > 1000
        and np.abs(a[finite] - b[finite]).max() < 0.001
    )


def recorded_depths(path: Path) -> dict[int, np.ndarray]:
    return {
        stamp_ns(msg): image_array(msg)
        for _, channel, _, msg in decoded(path)
        if channel.topic == "/sim/depth/image_rect"
    }


def test_a_replay_serves_the_recorded_pairs_with_their_numbers_stamps_and_depth(
    tmp_path: Path,
) -> None:
    out = tmp_path / "flight.mcap"
    proc = record(tmp_path, "--pairs", "8", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    recorded: dict[int, tuple[int, np.ndarray]] = {}
    for _, channel, message, msg in decoded(out):
        if channel.topic == "/sim/depth/image_rect":
            recorded[stamp_ns(msg)] = (message.sequence, image_array(msg))
    got = replayed(tmp_path, f"rigs:\n  - {{kind: replay, name: again, file: {out}, rate: 0}}\n")
    # every recorded pair, none dropped (rate 0 waits for the rig), in order
    assert [stamp for _, stamp, _ in got] == sorted(recorded)
    for seq, stamp, depth in got:
        recorded_seq, recorded_depth = recorded[stamp]
        assert seq == recorded_seq
        assert same_depth(depth, recorded_depth)


def test_a_replay_keeps_the_recorded_timing_and_loops_with_numbers_running_on(
    tmp_path: Path,
) -> None:
    out = tmp_path / "flight.mcap"
    assert record(tmp_path, "--pairs", "4", "-o", str(out)).returncode == 0
    rig, keep = replay_rig(
        # a relative file: beside the config file, wherever the rig is run from
        tmp_path,
        "rigs:\n  - {kind: replay, name: again, file: flight.mcap, rate: 1.0, loop: true}\n",
    )
    try:
        wait_until(lambda: len(keep.got) >= 10, 120, "ten pairs, over two loops")
    finally:
        rig.stop()
    seqs = [seq for seq, _, _ in keep.got]
    stamps = [stamp for _, stamp, _ in keep.got]
    assert seqs == sorted(set(seqs)) and stamps == sorted(set(stamps))  # rising over loops
    gaps = np.diff(stamps)
    # the sim rig's 10 Hz: the recorded spacing, also across the loop's seam
    assert np.allclose(gaps, 100_000_000, rtol=0.02), gaps


def test_a_replay_of_no_recording_is_refused_naming_the_file(tmp_path: Path) -> None:
    from rigsync.rig.config import ConfigError

    cfg = tmp_path / "replay.yaml"
    cfg.write_text(f"rigs:\n  - {{kind: replay, name: r, file: {tmp_path / 'none.mcap'}}}\n")
    with pytest.raises(ConfigError) as err:
        load_config(cfg)
    text = "\n".join(issue.format(cfg) for issue in err.value.issues)
    assert f"no recording at {str(tmp_path / 'none.mcap')!r}" in text


def test_placeholders_are_the_bare_three_and_names_are_ros_names(tmp_path: Path) -> None:
    from rigsync.rig.ros2 import ros_namespace

    for bad in ("x/{rig:.>2.0}/a.mcap", "{rig.__class__}.mcap", "{when}.mcap", "a{.mcap"):
        with pytest.raises(ValueError, match=r"^path: "):
            McapSink("sim", tmp_path / bad)
    assert [ros_namespace(n) for n in ("sim", "uav-front", "2cams")] == [
        "sim",
        "uav_front",
        "rig_2cams",
    ]


def test_odometry_is_recorded_as_odom_and_tf(tmp_path: Path) -> None:
    class Counting(McapSink):
        poses = 0

        def write_odometry(self, pose: Any) -> None:
            super().write_odometry(pose)
            self.poses += 1

    out = tmp_path / "odom.mcap"
    rig = run_rig(SMALL + "    odometry: {enabled: true}\n", tmp_path)
    sink = Counting("sim", out)
    runner = rig.attach("rec", sink, inline=False)
    try:  # odometry is the lowest-priority thread: a busy machine gives its poses late
        wait_until(lambda: sink.poses >= 3, 240, "three poses recorded")
    finally:
        rig.stop()
        runner.close()
    pairs: dict[int, int] = {}  # stamp -> the pair's sequence
    odom: list[tuple[int, Any]] = []
    tf: list[Any] = []
    for _, channel, message, msg in decoded(out):
        if channel.topic == "/sim/left/image_raw":
            pairs[stamp_ns(msg)] = message.sequence
        elif channel.topic == "/sim/odom":
            odom.append((message.sequence, msg))
        elif channel.topic == "/tf":
            tf.append(msg)
    assert odom, "no pose recorded"
    for sequence, msg in odom:
        assert pairs[stamp_ns(msg)] == sequence  # the pose of a recorded pair, by its number
        assert msg.header.frame_id == "sim_odom" and msg.child_frame_id == "sim_base_link"
        q = msg.pose.pose.orientation
        assert np.hypot.reduce([q.x, q.y, q.z, q.w]) == pytest.approx(1.0, abs=1e-6)
        p = msg.pose.pose.position
        assert np.hypot.reduce([p.x, p.y, p.z]) < 0.05  # the sim rig stands still
    (moved,) = tf[-1].transforms
    assert (moved.header.frame_id, moved.child_frame_id) == ("sim_odom", "sim_base_link")
    assert len(tf) == len(odom)


TUNED = SMALL + "    matcher: {block_size: 11}\n"  # the default is 5


def test_a_replay_changes_its_matcher_where_the_recording_did(tmp_path: Path) -> None:
    out = tmp_path / "tuned.mcap"
    rig = run_rig(SMALL, tmp_path)
    sink = McapSink("sim", out)
    runner = rig.attach("rec", sink, inline=False)
    try:
        wait_until(lambda: sink.pairs >= 5, 120, "five pairs recorded")
        (tuned,) = load_config_text(tmp_path, TUNED).rigs
        rig.set_block("matcher", tuned)
        changed_at = sink.pairs
        wait_until(lambda: sink.pairs >= changed_at + 5, 120, "five more pairs")
    finally:
        rig.stop()
        runner.close()
    recorded = recorded_depths(out)
    changes = [
        (message.log_time, json.loads(msg.data)["matcher"]["block_size"])
        for _, channel, message, msg in decoded(out)
        if channel.topic == "/sim/rigsync/settings"
    ]
    sizes = [size for _, size in changes]
    assert sizes[0] == 5 and sizes[-1] == 11
    (changed,) = [
        at for (at, size), before in zip(changes[1:], sizes, strict=False) if size != before
    ]
    after = [stamp for stamp in recorded if stamp > changed]
    assert 3 <= len(after) < len(recorded) - 3
    # the replay follows: every pair to the millimetre, before the change and after
    got = replayed(tmp_path, f"rigs:\n  - {{kind: replay, name: again, file: {out}, rate: 0}}\n")
    assert [stamp for _, stamp, _ in got] == sorted(recorded)
    assert all(same_depth(depth, recorded[stamp]) for _, stamp, depth in got)
    # a matcher the config names is kept: the pairs after the change come out otherwise
    own = f"{{kind: replay, name: own, file: {out}, rate: 0, matcher: {{block_size: 5}}}}"
    kept = {stamp: depth for _, stamp, depth in replayed(tmp_path, f"rigs:\n  - {own}\n")}
    assert all(same_depth(kept[s], recorded[s]) for s in recorded if s < changed)
    assert not any(same_depth(kept[s], recorded[s]) for s in after)


def test_a_matcher_change_on_a_replay_runs_its_pairs_again(tmp_path: Path) -> None:
    out = tmp_path / "flight.mcap"
    assert record(tmp_path, "--pairs", "6", "-o", str(out)).returncode == 0
    rig, keep = replay_rig(
        tmp_path, f"rigs:\n  - {{kind: replay, name: again, file: {out}, rate: 0}}\n"
    )
    try:
        wait_until(lambda: "end of the recording" in (rig.reason or ""), 120, "the replay's end")
        first = list(keep.got)
        (tuned,) = load_config_text(
            tmp_path,
            f"rigs:\n  - {{kind: replay, name: again, file: {out}, matcher: {{block_size: 11}}}}\n",
        ).rigs
        rig.set_block("matcher", tuned)  # as PATCH /rigs/again/matcher does
        wait_until(lambda: len(keep.got) >= 2 * len(first), 120, "the pairs again")
        wait_until(lambda: "end of the recording" in (rig.reason or ""), 120, "the second end")
    finally:
        rig.stop()
    again = keep.got[len(first) :]
    assert len(first) == len(again) == 6
    # the numbers and stamps run on (served results never go back) ...
    seqs = [seq for seq, _, _ in keep.got]
    stamps = [stamp for _, stamp, _ in keep.got]
    assert seqs == sorted(set(seqs)) and stamps == sorted(set(stamps))
    # ... over the same pairs: a replay tuned from the start gives their depth
    tuned = f"{{kind: replay, name: t, file: {out}, rate: 0, matcher: {{block_size: 11}}}}"
    from_the_start = replayed(tmp_path, f"rigs:\n  - {tuned}\n")
    for (_, _, depth), (_, _, expected), (_, _, before) in zip(
        again, from_the_start, first, strict=True
    ):
        assert same_depth(depth, expected) and not same_depth(depth, before)
