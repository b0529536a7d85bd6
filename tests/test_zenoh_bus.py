"""The real Zenoh bus on loopback: closing while other threads publish."""

from __future__ import annotations

import threading

from bus.settings import BusSettings
from bus.zenoh_bus import ZenohBus


def _isolated_peer() -> ZenohBus:
    return ZenohBus(BusSettings("peer", ("tcp/127.0.0.1:0",), ()))


def test_close_while_other_threads_publish_raises_nowhere() -> None:
    """A vehicle's callbacks may publish while its main thread closes the bus (the CI failure 'Already borrowed')."""
    for _ in range(5):
        bus = _isolated_peer()
        errors: list[BaseException] = []
        started = threading.Barrier(4)

        def publish_forever(key: str) -> None:
            started.wait()
            try:
                for index in range(1_000_000):
                    bus.publish(key, index.to_bytes(8, "little"))
                    if bus._closed and index % 64 == 0:  # keep publishing a little after close: must be dropped
                        return
            except BaseException as error:  # noqa: BLE001 - the test reports whatever escaped
                errors.append(error)

        threads = [threading.Thread(target=publish_forever, args=(f"test/close/{n}",)) for n in range(3)]
        for thread in threads:
            thread.start()
        started.wait()
        bus.close()
        for thread in threads:
            thread.join(timeout=30)
        assert not any(thread.is_alive() for thread in threads)
        assert errors == []

