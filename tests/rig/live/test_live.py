"""The live view end to end: ``rig record --sim --live`` watched by a real Foxglove client in Node.

The client (``@foxglove/ws-protocol``'s FoxgloveClient, decoding with ``@foxglove/rosmsg2-serialization``)
subscribes to every advertised channel; what it got is compared with the MCAP file of the same run:
topics, schemas, the CDR bytes of every message, and the rates on the session clock (log times, so
machine load cannot move them). A second run has a client that stops reading for 5 s: the file must
hold exactly what an unwatched run of the same simulated session holds.
"""

from __future__ import annotations

import hashlib
import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from foxglove_node import StderrWatch, start_client
from mcap.reader import make_reader

from rig.live.server import LATCHED_TOPICS

pytestmark = [pytest.mark.subprocess]

SECONDS = "6"  # long enough that a client started after the URL is printed sees most of it, on a busy machine too
RECORD = ["record", "--sim", "--seconds", SECONDS, "--quiet"]


def _file_messages(path: Path) -> tuple[dict[str, dict], dict[str, list[tuple[int, str]]], dict[str, str]]:
    """Channels (schema name, text, encoding), (log time, md5) per topic in file order, and the metadata records."""
    channels: dict[str, dict] = {}
    messages: dict[str, list[tuple[int, str]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            channels[channel.topic] = {
                "schemaName": schema.name,
                "schema": schema.data.decode(),
                "schemaEncoding": schema.encoding,
                "encoding": channel.message_encoding,
            }
            messages.setdefault(channel.topic, []).append(
                (message.log_time, hashlib.md5(message.data).hexdigest())
            )
        f.seek(0)
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    return channels, messages, meta


def _rate_hz(log_times: list[int]) -> float:
    return (len(log_times) - 1) / ((log_times[-1] - log_times[0]) / 1e9)


def _run_live(argv: list[str], tmp: Path, name: str, *, stalls: tuple[tuple[int, int], ...] = ((-1, 0),)):
    """Run a ``rig`` command with ``--live 127.0.0.1:0`` and connect one client per ``(stall_after,
    stall_ms)`` to the URL it prints; returns its stdout and what each client saw."""
    stdout_path = tmp / f"{name}.stdout"
    with open(stdout_path, "w") as stdout:
        proc = subprocess.Popen([sys.executable, "-m", "rig.cli.main", *argv, "--live", "127.0.0.1:0"],
                                stdout=stdout, stderr=subprocess.PIPE, text=True)  # fmt: skip
    watch = StderrWatch(proc)
    try:
        url = watch.url()
        clients = [start_client(url, tmp / f"{name}.client{i}.json", stall_after=after, stall_ms=ms)
                   for i, (after, ms) in enumerate(stalls)]  # fmt: skip
        proc.wait(timeout=300)
        stderr = watch.text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert proc.returncode == 0, stderr
    return stdout_path.read_text(), [c.result() for c in clients]


@pytest.fixture(scope="module")
def watched(tmp_path_factory):
    """One simulated session watched by two clients: one reads everything (a large per-client
    backlog), the other stops reading for 5 s after its first 50 messages."""
    tmp = tmp_path_factory.mktemp("live")
    out = tmp / "watched.mcap"
    _, (live, stalled) = _run_live([*RECORD, "--out", str(out), "--live-backlog", "100000"], tmp, "watched",
                                   stalls=((-1, 0), (50, 5000)))  # fmt: skip
    return out, live, stalled


@pytest.mark.slow
def test_foxglove_client_sees_the_files_topics_schemas_bytes_and_rates(watched):
    out, live, _ = watched
    channels, messages, _ = _file_messages(out)
    assert live["protocol"] in ("foxglove.sdk.v1", "foxglove.websocket.v1")
    assert live["errors"] == []  # every message decoded with its advertised schema

    # the full-size frames stay in the file: colour goes live as JPEG, depth (600 kB a frame) not at all
    expected_topics = (set(channels) - {"/camera/color", "/camera/depth"}) | {"/camera/color/compressed"}
    assert set(live["channels"]) == expected_topics
    for topic, ch in live["channels"].items():
        assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg", topic
        if topic != "/camera/color/compressed":
            assert ch["schemaName"] == channels[topic]["schemaName"], topic
            assert ch["schema"] == channels[topic]["schema"], topic
    assert live["channels"]["/camera/color/compressed"]["schemaName"] == "sensor_msgs/msg/CompressedImage"

    for topic, got in live["messages"].items():
        if topic == "/camera/color/compressed":
            continue
        in_file = messages[topic]
        seen = [(int(m["t"]), m["md5"]) for m in got]
        if topic in LATCHED_TOPICS:  # re-sent to every subscriber whenever a viewer joins: once is enough
            seen = list(dict.fromkeys(seen))
        if not seen:  # a sparse topic (events, commands) may have said everything before the client came
            assert len(in_file) < 30, f"{topic}: nothing received"
            continue
        # what the client saw is one unbroken run of the file's messages, byte for byte
        start = in_file.index(seen[0])
        assert seen == in_file[start : start + len(seen)], topic
        if len(in_file) >= 30:
            assert len(seen) >= len(in_file) // 3, f"{topic}: {len(seen)} of {len(in_file)} received"
            assert _rate_hz([t for t, _ in seen]) == pytest.approx(
                _rate_hz([t for t, _ in in_file]), rel=0.03
            )

    frames = live["messages"]["/camera/color/compressed"]
    raw = [t for t, _ in messages["/camera/color"]]
    live_t = [int(m["t"]) for m in frames]
    twice = sorted({t for t in live["advertised"] if live["advertised"].count(t) > 1})
    assert live_t, f"no camera frame reached the viewer; server status {live['status']}, advertised twice: {twice}"
    start = raw.index(live_t[0])
    assert live_t == raw[start : start + len(live_t)]  # every frame from the first one seen, none lost
    assert len(live_t) >= len(raw) // 3
    assert all(m["format"] == "jpeg" and (m["w"], m["h"]) == (320, 240) for m in frames)  # 640×480 downscaled


#: device streams of the simulated session (SECONDS long) and their rates (PokeSessionConfig defaults)
DEVICE_STREAMS = {"/ft/wrench": 300, "/camera/color": 30, "/arm/state": 100, "/regulator/pressure": 50}


@pytest.mark.slow
def test_client_that_stops_reading_for_5_s_costs_the_recording_no_message(watched):
    out, _, stalled = watched
    assert stalled["stalled_ms"] >= 5000 and stalled["messages"]  # it really stopped, then read again
    with open(out, "rb") as f:
        seqs: dict[str, list[int]] = {}
        for _, channel, message in make_reader(f).iter_messages(topics=list(DEVICE_STREAMS)):
            seqs.setdefault(channel.topic, []).append(message.sequence)
        f.seek(0)
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    # every sample of every device is in the file: sequence numbers 0..N-1, N = seconds × rate + 1
    for topic, rate_hz in DEVICE_STREAMS.items():
        assert seqs[topic] == list(range(int(SECONDS) * rate_hz + 1)), topic
    stats = meta["recorder_stats"]
    assert stats["dropped_total"] == "0"
    _, messages, _ = _file_messages(out)
    assert json.loads(stats["messages"]) == {t: len(m) for t, m in messages.items()}
    live_stats = json.loads(stats["live"])  # the live view's own counts travel with the session
    assert len(live_stats["clients"]) == 2
    assert all(
        c["sent"] > 0 and {"dropped", "dropped_by_topic"} <= set(c) for c in live_stats["clients"].values()
    )


def _busy_port() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    sock.listen(1)
    return sock


PORT_ARGV = {
    "record": ["record", "--sim", "--seconds", "1", "--out", "{out}"],
    "camera": ["camera", "record", "--backend", "sim", "--seconds", "1", "--out", "{out}"],
    "ft": ["ft", "stream", "--port", "/dev/null-not-a-port", "--seconds", "1", "--out", "{out}"],
    "regulator": [
        "regulator",
        "pump",
        "--modbus",
        "tcp://127.0.0.1:1",
        "--profile",
        "generic",
        "--seconds",
        "1",
        "--out",
        "{out}",
    ],
    "run": ["run", "natural_motion", "--sim", "--quick", "--out", "{dir}", "--name", "s"],
}


def _port_in_use_message(port: int) -> str:
    return f"error: live server: cannot listen on 127.0.0.1:{port} (address already in use); choose another --live port"


def test_port_in_use_is_one_line_exit_2_and_nothing_started(tmp_path):
    sock = _busy_port()
    try:
        port = sock.getsockname()[1]
        argv = [a.format(out=tmp_path / "s.mcap") for a in PORT_ARGV["record"]]
        proc = subprocess.run([sys.executable, "-m", "rig.cli.main", *argv, "--live", f"127.0.0.1:{port}"],
                              capture_output=True, text=True, timeout=120)  # fmt: skip
    finally:
        sock.close()
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [_port_in_use_message(port)]
    assert list(tmp_path.iterdir()) == []  # no session file, no marker: nothing started


@pytest.mark.parametrize("command", ["camera", "ft", "regulator", "run"])
def test_every_recording_command_refuses_a_port_in_use_before_starting(tmp_path, capsys, command):
    from rig.cli.main import main

    sock = _busy_port()
    try:
        port = sock.getsockname()[1]
        argv = [a.format(out=tmp_path / "s.mcap", dir=tmp_path) for a in PORT_ARGV[command]]
        code = main([*argv, "--live", f"127.0.0.1:{port}"])
    finally:
        sock.close()
    assert code == 2
    assert capsys.readouterr().err.strip().splitlines() == [_port_in_use_message(port)]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_rig_live_replays_a_session_to_a_foxglove_client(watched, tmp_path):
    recorded, _, _ = watched
    out, (live,) = _run_live(
        ["live", str(recorded), "--speed", "4", "--live-backlog", "100000"], tmp_path, "replay"
    )
    channels, messages, _ = _file_messages(recorded)
    assert live["errors"] == []
    assert set(live["channels"]) == (set(channels) - {"/camera/color", "/camera/depth"}) | {"/camera/color/compressed"}
    # it waited for the viewer: the file from its first message on, in order, byte for byte (the
    # very end may still be in the server's outbox when it stops)
    for topic, got in live["messages"].items():
        if topic != "/camera/color/compressed":
            seen = [(int(m["t"]), m["md5"]) for m in got]
            assert seen == messages[topic][: len(seen)] and len(seen) >= len(messages[topic]) // 2, topic
    frames = [int(m["t"]) for m in live["messages"]["/camera/color/compressed"]]
    raw = [t for t, _ in messages["/camera/color"]]
    assert frames == raw[: len(frames)] and len(frames) >= len(raw) // 2
    sent = sum(len(m) for topic, m in messages.items() if topic != "/camera/depth")  # depth stays in the file
    assert out.startswith(f"replayed {sent} messages")


@pytest.mark.slow
def test_the_file_carries_the_frames_foxglove_draws_in_3d(watched):
    from mcap_ros2.decoder import DecoderFactory

    recorded, live, _ = watched
    with open(recorded, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        got: dict[str, list] = {}
        for _, channel, _, msg in reader.iter_decoded_messages(topics=["/tf_static", "/tf", "/arm/pose"]):
            got.setdefault(channel.topic, []).append(msg)
    (static,) = got["/tf_static"]
    frames = {(t.header.frame_id, t.child_frame_id): t.transform for t in static.transforms}
    assert set(frames) == {("flange", "tool_tip"), ("base", "camera")}
    assert frames[("flange", "tool_tip")].translation.z == pytest.approx(
        -0.155
    )  # the sim tool, flange to tip
    cam = frames[("base", "camera")]
    assert (
        abs(math.dist((0, 0, 0, 0), (cam.rotation.x, cam.rotation.y, cam.rotation.z, cam.rotation.w)) - 1)
        < 1e-9
    )
    # /tf: the flange in the base frame at every arm sample, the same pose as /arm/pose
    assert len(got["/tf"]) == len(got["/arm/pose"])
    for tf, pose in zip(got["/tf"], got["/arm/pose"], strict=True):
        (t,) = tf.transforms
        assert (t.header.frame_id, t.child_frame_id) == ("base", "flange")
        assert (t.header.stamp.sec, t.header.stamp.nanosec) == (
            pose.header.stamp.sec,
            pose.header.stamp.nanosec,
        )
        p = pose.pose.position
        assert (t.transform.translation.x, t.transform.translation.y, t.transform.translation.z) == (
            p.x,
            p.y,
            p.z,
        )
    assert (
        "/tf_static" in live["messages"] and live["messages"]["/tf_static"]
    )  # latched: a late viewer gets it


def test_rig_live_layout_prints_a_foxglove_layout_for_the_recorded_topics(capsys):
    from rig.cli.main import main

    assert main(["live", "--layout"]) == 0
    path = Path(capsys.readouterr().out.strip())
    layout = json.loads(path.read_text())
    text = json.dumps(layout["configById"])
    for topic in ("/camera/color/compressed", "/ft/wrench", "/surgemod/force", "/surgemod/overlay/compressed", "/regulator/pressure",
                  "/arm/state", "/session/events"):  # fmt: skip
        assert topic in text, topic
    assert {p.split("!")[0] for p in layout["configById"]} >= {"Image", "Plot", "3D", "StateTransitions"}


def test_a_missed_subscribe_callback_does_not_withhold_frames_from_a_subscribed_viewer(tmp_path, monkeypatch):
    """The SDK once skipped ``on_subscribe`` for the camera channel (created as the viewer connected):
    the viewer was subscribed but got no frame. Frames now follow the SDK's own view of subscribers."""
    import time

    import numpy as np

    from rig.live.server import LiveConfig, LiveServer

    monkeypatch.setattr(LiveServer, "_subscribed", lambda self, client_id, topic, on: None)  # every callback lost
    server = LiveServer(LiveConfig(host="127.0.0.1", port=0)).start()
    frame = np.full((480, 640, 3), 128, np.uint8)
    try:
        server.offer_image("/camera/color/compressed", frame, stamp_ns=1, log_time=1)  # the channel exists
        assert server.flush()
        client = start_client(server.url, tmp_path / "client.json")
        deadline = time.monotonic() + 60
        while not server._channels["/camera/color/compressed"].has_sinks():
            assert time.monotonic() < deadline, "the client never subscribed"
            time.sleep(0.02)
        for i in range(5):
            server.offer_image("/camera/color/compressed", frame, stamp_ns=10 + i, log_time=10 + i)
        assert server.flush()
    finally:
        server.close()
    frames = client.result()["messages"]["/camera/color/compressed"]
    assert [int(m["t"]) for m in frames] == [10, 11, 12, 13, 14]
