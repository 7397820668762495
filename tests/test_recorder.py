"""The recorder service: rotation, crash safety, a full disk; files and process for real."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import warnings

import psutil
import pytest

from services.recorder.files import RotatingRecorder
from services.recorder.settings import RecorderSettings
from shared import keys, messages
from shared.recording import TruncatedRecording, read_recording
from tests.conftest import REPO, wait_for

pytestmark = pytest.mark.timeout(120)


def _imu_payload(seq: int, t: float) -> bytes:
    return messages.encode("imu", messages.make(
        "imu", t=t, src_ns=int(t * 1e9), seq=seq, acc=[0.0, 0.0, -9.8], gyr=[0.0, 0.0, 0.01],
        mag=[20.0, 1.0, 40.0]))


def _read_all(folder, prefix=""):
    """Samples of every file in ``folder``, oldest file first; and the files cut short."""
    out, cut = [], []
    for path in sorted(folder.glob(f"{prefix}*.mcap"), key=lambda p: p.stat().st_mtime_ns):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out += list(read_recording(path))
        if any(issubclass(w.category, TruncatedRecording) for w in caught):
            cut.append(path)
    return out, cut


class _Reports:
    def __init__(self):
        self.errors, self.dropped = [], 0

    def error(self, reason):
        self.errors.append(reason)

    def drop(self, reason, n):
        self.dropped += n


def test_every_sample_is_in_order_across_files_given_rotation_by_size_and_by_time(tmp_path):
    settings = RecorderSettings(folder=str(tmp_path / "rec"), rotate_bytes=20_000, rotate_s=2.0,
                                fsync=False)
    reports = _Reports()
    rec = RotatingRecorder(settings, "uav0-", reports.error, reports.drop)
    sent = []
    t0_ns = 10**12
    for i in range(3000):  # 15 s at 200 Hz
        now_ns = t0_ns + i * 5_000_000
        payload = _imu_payload(i, now_ns * 1e-9)
        rec.write(keys.imu("uav0"), payload, now_ns)
        rec.poll(now_ns)
        sent.append((keys.imu("uav0"), now_ns, payload))
    rec.close()
    got, cut = _read_all(tmp_path / "rec")
    assert got == sent and cut == [] and reports.errors == [] and reports.dropped == 0
    files = list((tmp_path / "rec").glob("uav0-*.mcap"))
    assert len(files) == rec.files_opened >= 8  # 15 s in files of at most 2 s
    assert rec.bytes_total == sum(f.stat().st_size for f in files)


def test_errors_are_reported_and_recording_resumes_given_a_folder_that_cannot_be_written(
        tmp_path):
    blocker = tmp_path / "rec"
    blocker.write_text("a file where the folder should be")
    settings = RecorderSettings(folder=str(blocker / "inner"), retry_s=1.0, fsync=False)
    reports = _Reports()
    rec = RotatingRecorder(settings, "uav0-", reports.error, reports.drop)
    sent = []
    for i in range(1000):  # 5 s at 200 Hz; the folder becomes writable at 2 s
        now_ns = 10**12 + i * 5_000_000
        if i == 400:
            blocker.unlink()
        payload = _imu_payload(i, now_ns * 1e-9)
        rec.write(keys.imu("uav0"), payload, now_ns)
        sent.append((keys.imu("uav0"), now_ns, payload))
    rec.close()
    # retried once a second while blocked: at 0, 1 and 2 s (the last one succeeds)
    assert len(reports.errors) == 2 and "Not a directory" in reports.errors[0]
    got, cut = _read_all(blocker / "inner")
    assert got == sent[400:] and reports.dropped == 400


def test_the_oldest_files_go_given_a_retention_limit(tmp_path):
    settings = RecorderSettings(folder=str(tmp_path), rotate_bytes=10_000, keep_bytes=30_000,
                                fsync=False)
    other = tmp_path / "uav1-20000101-000000.mcap"
    other.write_bytes(b"x" * 50_000)  # another vehicle's file: never touched
    rec = RotatingRecorder(settings, "uav0-", _Reports().error, _Reports().drop)
    for i in range(4000):
        now_ns = 10**12 + i * 5_000_000
        rec.write(keys.imu("uav0"), _imu_payload(i, now_ns * 1e-9), now_ns)
        rec.poll(now_ns)
    rec.close()
    ours = list(tmp_path.glob("uav0-*.mcap"))
    assert rec.files_opened > 6 and len(ours) < rec.files_opened
    # what is kept stays under the limit, plus the file opened after the last check
    assert sum(p.stat().st_size for p in ours) <= 30_000 + 12_000
    assert other.stat().st_size == 50_000
    got, _ = _read_all(tmp_path, "uav0-")
    seqs = [messages.decode("imu", p)["seq"] for _, _, p in got]
    assert seqs == list(range(seqs[0], 4000))  # the newest samples, without a gap


# ---- the service as a process -------------------------------------------------------


class _Publisher:
    """imu at 200 Hz on a vehicle id of its own; remembers when each sample went out."""

    def __init__(self, session, vid):
        self.key = keys.imu(vid)
        self._pub = session.declare_publisher(self.key)
        self.sent_ns: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        seq = 0
        next_s = time.monotonic()
        while not self._stop.is_set():
            now_ns = time.monotonic_ns()
            self._pub.put(_imu_payload(seq, now_ns * 1e-9))
            self.sent_ns.append(now_ns)
            seq += 1
            next_s += 0.005
            time.sleep(max(0.0, next_s - time.monotonic()))

    def stop(self):
        self._stop.set()
        self._thread.join(5)
        self._pub.undeclare()


def _start_recorder(router, vid, tmp_path, **settings):
    config = tmp_path / "recorder.toml"
    table = {"folder": str(tmp_path / "rec")} | settings
    config.write_text("[recorder]\n" + "".join(
        f"{k} = {v!r}\n".replace("'", '"') for k, v in table.items()))
    return subprocess.Popen([sys.executable, "-m", "services.recorder", "--config", str(config),
                             "--router", router, "--vid", vid], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _alive(session, vid):
    return {str(r.ok.key_expr).rsplit("/", 1)[-1]
            for r in session.liveliness().get(keys.alive(vid, "*"), timeout=1.0)
            if r.ok is not None}


def _statuses(session, vid):
    got = []
    sub = session.declare_subscriber(keys.status(vid, "recorder"),
                                     lambda s: got.append(messages.decode("status",
                                                                          s.payload.to_bytes())))
    return got, sub


def test_at_most_the_last_second_is_lost_given_the_recorder_killed_with_sigkill(
        router, session, tmp_path):
    vid = "reckill"
    proc = _start_recorder(router, vid, tmp_path)
    statuses, sub = _statuses(session, vid)
    pub = None
    try:
        wait_for(lambda: "recorder" in _alive(session, vid), timeout_s=30, what="recorder alive")
        time.sleep(0.5)  # its subscription reaches the router
        pub = _Publisher(session, vid)
        wait_for(lambda: statuses and statuses[-1]["rx"] > 600, timeout_s=30,
                 what="3 s recorded")
        time.sleep(0.77)  # anywhere within a flush period
        kill_ns = time.monotonic_ns()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if pub:
            pub.stop()
        sub.undeclare()
        if proc.poll() is None:
            proc.kill()
    got, cut = _read_all(tmp_path / "rec")
    assert len(cut) == 1  # killed: no summary; read to its last whole chunk
    seqs = [messages.decode("imu", p)["seq"] for k, _, p in got if k == pub.key]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # nothing missing in between
    last_sent_ns = pub.sent_ns[seqs[-1]]
    lost_s = (kill_ns - last_sent_ns) * 1e-9
    print(f"killed recorder: last recorded sample sent {lost_s:.3f} s before the kill")
    assert lost_s <= 1.0
    assert sum(1 for t in pub.sent_ns if t <= kill_ns - 1e9) <= seqs[-1] + 1


def test_a_full_disk_is_reported_and_recording_resumes_given_a_file_size_limit(
        router, session, tmp_path):
    vid = "recfull"
    proc = _start_recorder(router, vid, tmp_path, retry_s=0.5)
    statuses, sub = _statuses(session, vid)
    pub = None
    limit = psutil.Process(proc.pid)
    try:
        wait_for(lambda: "recorder" in _alive(session, vid), timeout_s=30, what="recorder alive")
        time.sleep(0.5)
        pub = _Publisher(session, vid)
        wait_for(lambda: statuses and statuses[-1]["rx"] > 200, timeout_s=30, what="recording")
        # No write may grow a file now: what a full disk does, for this process only.
        limit.rlimit(psutil.RLIMIT_FSIZE, (1, psutil.RLIM_INFINITY))
        full_ns = time.monotonic_ns()
        wait_for(lambda: statuses[-1]["errors"] >= 3, timeout_s=20, what="write errors")
        during = statuses[-1]
        assert proc.poll() is None and "recorder" in _alive(session, vid)
        assert "File too large" in during["last_error"] and during["dropped"] > 0
        assert during["file"] is None
        limit.rlimit(psutil.RLIMIT_FSIZE, (psutil.RLIM_INFINITY, psutil.RLIM_INFINITY))
        back_ns = time.monotonic_ns()
        wait_for(lambda: statuses[-1]["file"] is not None
                 and statuses[-1]["t"] * 1e9 > back_ns, timeout_s=20, what="a new file")
        resumed = statuses[-1]
        time.sleep(1.5)
    finally:
        if pub:
            pub.stop()
        sub.undeclare()
        proc.terminate()
        proc.wait(15)
    assert proc.returncode == 0, proc.stderr.read()
    got, cut = _read_all(tmp_path / "rec")
    seqs = [messages.decode("imu", p)["seq"] for k, _, p in got if k == pub.key]
    sent_at = pub.sent_ns
    before = [s for s in seqs if sent_at[s] < full_ns - 1e9]
    after = [s for s in seqs if sent_at[s] > back_ns + 1e9]
    assert before == list(range(before[0], before[0] + len(before)))
    assert after and after == list(range(after[0], len(sent_at)))  # up to the last one sent
    assert resumed["files"] >= 2 and len(cut) == 1  # the file that hit the limit
