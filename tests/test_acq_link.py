"""Serial links: a port that is not there yet, goes away and comes back; pyserial URLs."""

import queue
import socket

from services.acquisition.link import SerialLink
from tests.conftest import wait_for
from tests.test_acq_service import Pty


def make_link(url):
    got, events = queue.Queue(), queue.Queue()
    link = SerialLink("imu", url, 57600, 0.05, on_bytes=lambda d, ns: got.put((d, ns)),
                      on_event=events.put)
    return link, got, events


def drain(q, n_bytes, timeout_s=5.0):
    data = b""
    while len(data) < n_bytes:
        chunk, src_ns = q.get(timeout=timeout_s)
        assert src_ns > 0
        data += chunk
    return data


def test_link_waits_then_reads_then_reports_loss_given_a_pty_that_comes_and_goes(tmp_path):
    path = str(tmp_path / "imu")
    link, got, events = make_link(path)
    link.start()
    try:
        assert "cannot be opened" in events.get(timeout=5)  # nothing at the path yet
        pty = Pty(path)
        assert events.get(timeout=5) is None  # opened: the outage is over
        # the link may open just after our write (and flush it): write until it reads
        wait_for(lambda: (pty.write(b"hello"), not got.empty())[1], interval_s=0.05)
        pty.write(b"\x00\xa5\x5a" * 100)
        assert b"\x00\xa5\x5a" * 100 in drain(got, 300)
        pty.close()
        assert "lost" in events.get(timeout=5)
        pty = Pty(path)
        assert events.get(timeout=5) is None
        pty.close()
    finally:
        link.stop()


def test_link_reads_a_pyserial_socket_url_given_a_tcp_server():
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        link, got, events = make_link(f"socket://127.0.0.1:{server.getsockname()[1]}")
        link.start()
        try:
            conn, _ = server.accept()
            with conn:
                # opening flushes what already waits: send until the link reads
                wait_for(lambda: (conn.sendall(b"x"), not got.empty())[1], interval_s=0.05)
                conn.sendall(b"$")
                data = b""
                while not data.endswith(b"$"):
                    data += drain(got, 1)
                payload = b"GPGGA,1*00\r\n" * 10
                conn.sendall(payload)
                assert drain(got, len(payload)) == payload
            assert "lost" in events.get(timeout=5)  # the server hung up
        finally:
            link.stop()
