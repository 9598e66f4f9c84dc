"""``Bus.request_retried``: a peer that starts serving late answers a later try."""

from __future__ import annotations

import threading
import time

import pytest

from server.bus import Bus, BusConfig, BusError, free_endpoint
from server.protocol import EstopReply


def test_a_query_is_asked_again_until_a_late_server_answers_and_fails_after_its_time() -> None:
    ep = free_endpoint()
    server, client = Bus.open(BusConfig(listen=(ep,))), Bus.open(BusConfig(connect=(ep,)))
    stop = threading.Event()

    def serve_late() -> None:
        time.sleep(1.5)  # more than one try (1 s) after the first query
        inbox = server.inbox()
        server.serve("test/late", inbox, "q")
        while not stop.is_set():
            item = inbox.get(timeout=0.05)
            if item is not None:
                server.reply(item, EstopReply(cell="c", latched=False, t_s=0.0, v_WP=[0.0, 0.0]))

    t = threading.Thread(target=serve_late, daemon=True)
    try:
        t.start()
        t0 = time.monotonic()
        reply = client.request_retried("test/late", None, EstopReply, within_s=10.0)
        assert reply.cell == "c" and time.monotonic() - t0 >= 1.5
        t0 = time.monotonic()
        with pytest.raises(BusError):
            client.request_retried("test/nobody", None, EstopReply, within_s=1.5)
        assert time.monotonic() - t0 >= 1.5
    finally:
        stop.set()
        t.join(5)
        client.close()
        server.close()
