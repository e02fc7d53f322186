"""Recorder round trip: what is written reads back with the official mcap readers."""

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from drivers.base import ImageSample, PressureSample, WrenchSample
from rig.errors import RecorderError
from rig.record.recorder import Recorder, TimeAnchor


def test_round_trip_counts_timestamps_and_values(tmp_path):
    path = tmp_path / "s.mcap"
    anchor = TimeAnchor(monotonic_ns=1_000, utc_ns=1_700_000_000_000_000_000)
    with Recorder(path, anchor=anchor, metadata={"session": {"kind": "test"}}, block_when_full=True) as rec:
        for k in range(500):
            rec.write_sample("ft", WrenchSample(t_device_ns=k, t_host_ns=1_000 + k * 1_000_000, seq=k % 65536,
                                                force_n=(0.1 * k, 0.0, -1.0), torque_nm=(0.0, 0.0, 0.001 * k)))
        for k in range(5):
            img = np.full((4, 6, 3), k, dtype=np.uint8)
            rec.write_sample("camera", ImageSample(t_device_ns=k, t_host_ns=1_000 + k * 33_000_000, seq=k,
                                                   image=img, meta={"K": np.eye(3)}))
        rec.write_sample("regulator", PressureSample(t_device_ns=0, t_host_ns=2_000, seq=0, pressure_bar=0.15,
                                                     kind="setpoint"))
        rec.event("phase", "push", t_host_ns=5_000)
        rec.add_attachment("bundle.json", b'{"a": 1}', "application/json")
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        wrenches = [(m.log_time, m.sequence, d) for _, _, m, d in reader.iter_decoded_messages("/ft/wrench")]
        assert len(wrenches) == 500
        assert [s for _, s, _ in wrenches] == list(range(500))
        assert wrenches[7][0] == anchor.utc_ns + 7 * 1_000_000
        assert wrenches[7][2].wrench.force.x == pytest.approx(0.7)
        stamp = wrenches[7][2].header.stamp
        assert stamp.sec * 1_000_000_000 + stamp.nanosec == anchor.utc_ns + 7 * 1_000_000
        f.seek(0)
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        images = [d for _, _, _, d in reader.iter_decoded_messages("/camera/color")]
        assert len(images) == 5 and images[3].encoding == "rgb8"
        assert bytes(images[3].data) == bytes([3]) * (4 * 6 * 3)
        f.seek(0)
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        sp = [d for _, _, _, d in reader.iter_decoded_messages("/regulator/setpoint")]
        assert sp[0].fluid_pressure == pytest.approx(15000.0)
        events = [d for _, _, _, d in reader.iter_decoded_messages("/session/events")]
        assert (events[0].kind, events[0].detail) == ("phase", "push")
        f.seek(0)
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["session"]["kind"] == "test"
        assert meta["time_anchor"]["utc_ns"] == str(anchor.utc_ns)
        assert meta["recorder_stats"]["dropped_total"] == "0"
        attachments = list(reader.iter_attachments())
        assert attachments[0].name == "bundle.json" and attachments[0].data == b'{"a": 1}'


def test_full_queue_drops_are_counted_not_silent(tmp_path):
    rec = Recorder(tmp_path / "d.mcap", queue_size=1)
    # not opened: no writer thread drains the queue, so the second sample cannot fit
    rec._queue.put_nowait(object())
    rec.write_sample("ft", WrenchSample(t_device_ns=0, t_host_ns=0, seq=0, force_n=(0, 0, 0), torque_nm=(0, 0, 0)))
    assert rec.dropped["/ft/wrench"] == 1


def test_unwritable_directory_is_a_clear_error(tmp_path):
    with pytest.raises(RecorderError, match="does not exist"):
        Recorder(tmp_path / "missing" / "x.mcap").open()
