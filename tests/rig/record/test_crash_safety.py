"""Crash safety: kill -9 mid-recording, a full disk, and finding unclosed files."""

import errno
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from mcap.reader import make_reader

from drivers.base import WrenchSample
from rig.cli.main import main
from rig.errors import RecorderError
from rig.record.recorder import Recorder, TimeAnchor
from rig.record.recover import find_unclosed, is_closed, recover
from rig.session.inspect import inspect_session

WRITER = textwrap.dedent("""
    import sys, time
    from drivers.base import WrenchSample
    from rig.record.recorder import Recorder, TimeAnchor
    rec = Recorder(sys.argv[1], anchor=TimeAnchor(monotonic_ns=0, utc_ns=0), flush_interval_s=0.5)
    rec.open()
    print("started", flush=True)
    k = 0
    while True:
        t = time.monotonic_ns()
        rec.write_sample("ft", WrenchSample(t_device_ns=t, t_host_ns=t, seq=k, force_n=(k, 0.0, 0.0),
                                            torque_nm=(0.0, 0.0, 0.0)))
        k += 1
        time.sleep(0.002)
""")


@pytest.mark.subprocess
def test_sigkill_mid_session_loses_at_most_the_flush_window(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "started"
    time.sleep(2.5)
    t_kill = time.monotonic_ns()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stdout.close()
    assert not is_closed(path)
    assert find_unclosed(tmp_path) == [path]
    assert inspect_session(path).partial  # the intact part is readable before recovery too

    report = recover(path)
    assert report.output.exists() and is_closed(report.output)
    with open(report.output, "rb") as f:
        reader = make_reader(f)
        times = sorted((m.log_time, m.sequence) for _, _, m in reader.iter_messages(topics=["/ft/wrench"]))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    seqs = [s for _, s in times]
    assert seqs == list(range(len(seqs)))  # nothing missing before the last intact message
    flush_window_ns = 0.5e9
    margin_ns = 0.2e9  # scheduling slack of a loaded CI machine
    assert times[-1][0] >= t_kill - flush_window_ns - margin_ns
    assert meta["recovery"]["partial"] == "true"
    assert int(meta["recovery"]["loss_window_start_ns"]) >= times[-1][0]  # any topic's last message
    assert int(meta["recovery"]["loss_window_end_ns"]) >= times[-1][0]


class _FullDisk:
    """A file that fails with ENOSPC once ``limit`` bytes have been written."""

    def __init__(self, path, limit):
        self._f = open(path, "wb")  # noqa: SIM115
        self._limit = limit
        self._written = 0

    def write(self, data):
        if self._written + len(data) > self._limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._written += len(data)
        return self._f.write(data)

    def flush(self):
        self._f.flush()

    def close(self):
        self._f.close()

    def __getattr__(self, name):
        return getattr(self._f, name)


def test_full_disk_ends_cleanly_and_keeps_what_was_written(tmp_path):
    path = tmp_path / "full.mcap"
    rec = Recorder(path, anchor=TimeAnchor(monotonic_ns=0, utc_ns=0), flush_interval_s=0.0, chunk_size=2048,
                   block_when_full=True, opener=lambda p: _FullDisk(p, 60_000))
    rec.open()
    k = 0
    while not rec.failed and k < 50_000:
        rec.write_sample("ft", WrenchSample(t_device_ns=k * 1_000_000, t_host_ns=k * 1_000_000, seq=k,
                                            force_n=(float(k), 0.0, 0.0), torque_nm=(0.0, 0.0, 0.0)))
        k += 1
        if k % 100 == 0:
            time.sleep(0.001)  # let the writer thread catch up
    assert rec.failed
    with pytest.raises(RecorderError, match="No space left on device.*rig recover"):
        rec.close()
    report = recover(path)
    assert report.messages > 100
    assert report.per_topic["/ft/wrench"] > 100


def test_record_warns_about_an_unclosed_file_from_a_previous_run(tmp_path, capsys):
    stale = tmp_path / "old.mcap"
    stale.write_bytes(b"\x89MCAP0\r\n")
    (tmp_path / "old.mcap.recording").write_text('{"pid": 999999999}')
    assert main(["record", "--sim", "--seconds", "0.3", "--no-poke", "--quiet", "--out", str(tmp_path / "new.mcap")]) == 0
    err = capsys.readouterr().err
    assert f"rig recover {stale}" in err
    assert find_unclosed(tmp_path) == [stale]  # the new, cleanly closed file is not listed


def test_recover_refuses_what_is_not_an_mcap_file(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello")
    assert main(["recover", str(bad)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
