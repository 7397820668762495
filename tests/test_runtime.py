"""The service runtime over a real router: status, liveliness, bad payloads."""

import threading

import msgpack

from shared import keys, messages
from shared.runtime import Service
from tests.conftest import wait_for


def test_service_publishes_status_and_counts_bad_payloads_given_garbage_on_its_input(bus, session):
    got_status = []
    sub = session.declare_subscriber(keys.status(bus.vid, "probe"),
                                     lambda s: got_status.append(s.payload.to_bytes()))
    handled = []
    svc = Service("probe", bus)
    svc.subscribe(keys.imu(bus.vid), "imu", handled.append)
    thread = threading.Thread(target=svc.run)
    thread.start()
    try:
        alive = lambda: list(session.liveliness().get(keys.alive(bus.vid, "probe")))  # noqa: E731
        wait_for(lambda: any(r.ok for r in alive()), what="liveliness token")
        pub = session.declare_publisher(keys.imu(bus.vid))
        good = messages.make("imu", t=1.0, src_ns=5, seq=1, acc=[0, 0, -9.8], gyr=[0, 0, 0],
                             mag=None)
        # publish until the subscription is matched, then the bad ones, then a good one
        wait_for(lambda: (pub.put(msgpack.packb(good)), handled)[1], what="first sample")
        nan_acc = good | {"acc": [0.0, float("nan"), 1.0]}
        bad = [b"\xc1\xff", msgpack.packb({"v": 1}), msgpack.packb(nan_acc),
               msgpack.packb(good | {"seq": "x"}), msgpack.packb(good | {"v": 2})]
        for payload in bad:
            pub.put(payload)
        pub.put(msgpack.packb(good | {"seq": 2}))
        wait_for(lambda: handled[-1]["seq"] == 2, what="sample after the bad ones")
        assert svc.dropped == len(bad)
        assert "unsupported version" in svc.last_error
        wait_for(lambda: got_status, timeout_s=3, what="status")
        status = messages.decode("status", got_status[-1])
        assert status["service"] == "probe" and status["pid"] > 0
    finally:
        svc.stop()
        thread.join(timeout=5)
        sub.undeclare()
    assert not thread.is_alive()
