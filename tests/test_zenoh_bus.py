"""The real Zenoh bus on loopback: closing while other threads publish; where callbacks run; Zenoh's runtime."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from e2e import free_port, wait_for

from bus.settings import BusSettings
from bus.zenoh_bus import FLEET_RUNTIME, ZenohBus, zenoh_config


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
            except BaseException as error:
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


def test_a_process_declares_its_publishers_as_it_starts_not_at_its_first_message() -> None:
    """LinkPublisher advertises its key: the declaration is not paid by the first message (the world's first tick)."""
    from bus.clock import SystemClock
    from bus.link import LinkPublisher, Sender

    hub = f"tcp/127.0.0.1:{free_port()}"
    heard: list[bytes] = []
    with ZenohBus(BusSettings("peer", (hub,), ())) as sender, ZenohBus(BusSettings("peer", (), (hub,))) as receiver:
        receiver.subscribe("test/advertise/cmd", lambda key, payload: heard.append(payload))
        publisher = LinkPublisher(sender, "test/advertise/cmd", "cmd", Sender(1, 1), SystemClock())
        assert list(sender._publishers) == ["test/advertise/cmd"]  # declared before anything was sent
        sender.advertise("test/advertise/cmd")  # again: the same publisher
        assert len(sender._publishers) == 1

        def arrived() -> bool:
            publisher.send(0.0, (1.0, 0.0))
            return bool(heard)

        assert wait_for(arrived, timeout=20, poll=0.05)
        assert len(sender._publishers) == 1
    sender.advertise("test/advertise/other")  # closed: nothing, and no error
    assert list(sender._publishers) == ["test/advertise/cmd"]



@pytest.mark.parametrize("callbacks", ["thread", "transport", "queue"])
def test_callbacks_run_on_a_thread_per_subscription_or_on_the_transports(callbacks: str) -> None:
    """A vehicle's bus runs its callbacks on Zenoh's receiving thread: no hand-off to a Python thread of each subscription's."""
    hub = f"tcp/127.0.0.1:{free_port()}"
    heard: dict[str, set[tuple[int, bool]]] = {"a": set(), "b": set()}

    def on(which: str) -> Callable[[str, bytes], None]:
        # (the thread, whether Python's threading started it: Zenoh's own threads are foreign to it)
        return lambda key, payload: heard[which].add(
            (threading.get_native_id(), not isinstance(threading.current_thread(), threading._DummyThread)))

    with ZenohBus(BusSettings("peer", (hub,), ())) as sender, ZenohBus(BusSettings("peer", (), (hub,)), callbacks=callbacks) as receiver:
        receiver.subscribe("test/callbacks/a", on("a"))
        receiver.subscribe("test/callbacks/b", on("b"))

        def both_heard() -> bool:
            sender.publish("test/callbacks/a", b"1")
            sender.publish("test/callbacks/b", b"2")
            return bool(heard["a"]) and bool(heard["b"])

        assert wait_for(both_heard, timeout=20, poll=0.05)
    python_started = {started for which in heard.values() for _thread, started in which}
    if callbacks in ("thread", "queue"):
        assert python_started == {True}
        assert {thread for thread, _ in heard["a"]}.isdisjoint(thread for thread, _ in heard["b"])  # one thread each
    else:
        assert python_started == {False}


def test_a_queue_holds_what_a_stalled_callback_cannot_take_yet_and_ends_with_the_bus() -> None:
    """The recorder's mode: while its callback is stalled, Zenoh keeps queueing (without the GIL); nothing is lost,
    the order is kept, and each subscription's thread ends when the bus closes.

    On Zenoh's own thread (``"transport"``) the same stall blocks the link, the sender's queue overflows and its
    puts are dropped: this test then fails.
    """
    hub = f"tcp/127.0.0.1:{free_port()}"
    count = 12_000  # 12 MB: more than the link's socket buffers and Zenoh's queues hold
    body = b"x" * 1000
    release = threading.Event()
    heard: list[int] = []

    def on_message(key: str, payload: bytes) -> None:
        release.wait(timeout=60)  # stalled until everything is sent
        heard.append(int.from_bytes(payload[:4], "little"))

    # the sender's own queue made roomier and its puts paced, so that it drops nothing while the receiver reads: a
    # drop can only come from a receiver that stopped reading (Zenoh's default queue holds ~128 of these messages)
    sending = zenoh_config(BusSettings("peer", (hub,), ()))
    sending.insert_json5("transport/link/tx/queue/size/data", "16")
    receiver = ZenohBus(BusSettings("peer", (), (hub,)), callbacks="queue")
    with ZenohBus(BusSettings("peer", (hub,), (), zenoh_json=str(sending))) as sender:
        try:
            receiver.subscribe("test/queue/data", on_message)
            probes = iter(range(1_000_000))
            # the subscription reaches the sender a little after the link: a probe until one is held (callback stalled)
            assert wait_for(lambda: sender.publish("test/queue/probe", b"") or receiver.peers() > 0, timeout=20, poll=0.05)
            receiver.subscribe("test/queue/probe", lambda key, payload: heard.append(-1))
            assert wait_for(lambda: sender.publish("test/queue/probe", next(probes).to_bytes(4, "little")) or -1 in heard,
                            timeout=20, poll=0.05)
            for index in range(count):
                sender.publish("test/queue/data", index.to_bytes(4, "little") + body)
                if index % 100 == 99:
                    time.sleep(0.001)
            release.set()
            assert wait_for(lambda: len([i for i in heard if i >= 0]) >= count, timeout=60, poll=0.05), (
                f"{len([i for i in heard if i >= 0])} of {count} heard")
            assert [i for i in heard if i >= 0] == list(range(count))
        finally:
            release.set()
            receiver.close()
    assert not [thread.name for thread in threading.enumerate() if thread.name.startswith("fleet queue")]


def test_an_unknown_callback_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="callbacks must be one of thread, transport, queue"):
        ZenohBus(BusSettings("peer", ("tcp/127.0.0.1:0",), ()), callbacks="inline")


def test_asking_starts_no_python_thread_and_every_answer_arrives() -> None:
    """A vehicle asks each leader's clock every heartbeat, under its lock: zenoh-python, given a plain function,
    starts a Python thread for every get and waits for it to start (milliseconds on a loaded machine).

    An answer runs on Zenoh's own thread or, on a loaded machine, on the asking thread within `ask` itself
    (seen beside a busy core: all 20 there); never on a Python thread of zenoh-python's."""
    hub = f"tcp/127.0.0.1:{free_port()}"
    answers: list[tuple[bytes, str]] = []
    asks = 20
    asker = threading.current_thread()

    def where() -> str:
        thread = threading.current_thread()
        return "zenoh" if isinstance(thread, threading._DummyThread) else "asker" if thread is asker else thread.name
    with ZenohBus(BusSettings("peer", (hub,), ())) as server, ZenohBus(BusSettings("peer", (), (hub,))) as client:
        server.serve("test/ask/time", lambda request: b"answer to " + request)
        assert wait_for(lambda: client.peers() > 0, timeout=20, poll=0.05)
        # the queryable's declaration reaches the client after the link: ask until one answer comes back
        probes: list[bytes] = []
        assert wait_for(lambda: client.ask("test/ask/time", b"probe", probes.append) or bool(probes), timeout=20, poll=0.2)
        started: list[str] = []
        original = threading.Thread.start

        def counting_start(thread: threading.Thread) -> None:
            started.append(thread.name)
            original(thread)

        threading.Thread.start = counting_start  # type: ignore[method-assign]
        try:
            for index in range(asks):
                client.ask("test/ask/time", str(index).encode(), lambda payload: answers.append((payload, where())))
            assert wait_for(lambda: len(answers) >= asks, timeout=20, poll=0.05)
        finally:
            threading.Thread.start = original  # type: ignore[method-assign]
        assert started == []
    assert sorted(payload for payload, _ in answers) == sorted(b"answer to " + str(index).encode() for index in range(asks))
    assert {thread for _, thread in answers} <= {"zenoh", "asker"}  # not on a Python thread of zenoh-python's


_THREADS_OF_A_RUN = """
import os, sys
from e2e import free_port, wait_for
from bus.settings import BusSettings
from bus.zenoh_bus import ZenohBus
hub = f"tcp/127.0.0.1:{free_port()}"
heard = []
with ZenohBus(BusSettings("peer", (hub,), ())) as a, ZenohBus(BusSettings("peer", (), (hub,)), callbacks="transport") as b:
    b.subscribe("test/threads", lambda key, payload: heard.append(payload))
    if not wait_for(lambda: a.publish("test/threads", b"x") or bool(heard), timeout=20, poll=0.1):
        sys.exit("nothing heard")
    names = sorted({open(f"/proc/self/task/{task}/comm").read().strip() for task in os.listdir("/proc/self/task")})
    print(os.environ["ZENOH_RUNTIME"], "|", " ".join(names))
"""


@pytest.mark.parametrize("given", [None, "", "()"])
def test_sessions_run_on_fleets_runtime_unless_the_environment_names_one(given: str | None) -> None:
    """Fleet hands Zenoh's receiving tasks to its application runtime's one worker (no rx threads);
    ``ZENOH_RUNTIME`` set by the user wins (``()``: Zenoh's defaults), an empty one counts as unset."""
    env = {key: value for key, value in os.environ.items() if key != "ZENOH_RUNTIME"}
    if given is not None:
        env["ZENOH_RUNTIME"] = given
    tests = Path(__file__).parent
    env["PYTHONPATH"] = os.pathsep.join([str(tests), str(tests.parent), env.get("PYTHONPATH", "")])
    done = subprocess.run([sys.executable, "-c", _THREADS_OF_A_RUN], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    runtime, names = done.stdout.strip().rsplit("|", 1)
    threads = names.split()
    if given == "()":
        assert runtime.strip() == "()"
        assert any(name.startswith("rx-") for name in threads), threads
    else:
        assert runtime.strip() == FLEET_RUNTIME
        assert not any(name.startswith(("rx-", "acc-", "net-")) for name in threads), threads
        assert "app-0" in threads and any(name.startswith("tx-") for name in threads), threads


def test_routers_get_the_deeper_data_queue_secured_or_not_and_clients_keep_zenohs(tmp_path: Path) -> None:
    """At N = 100 on two cores a router's links overflowed Zenoh's two batches: the log lost 11-12 %."""
    from bus.settings import ROUTER_DATA_QUEUE_BATCHES, from_secrets
    from fleet.config import load_config
    from fleet.deploy.secrets import load, write_secrets

    def data_queue(settings: BusSettings) -> int:
        return int(zenoh_config(settings).get_json("transport/link/tx/queue/size/data"))

    assert ROUTER_DATA_QUEUE_BATCHES == 8
    assert data_queue(BusSettings("router", ("tcp/127.0.0.1:0",), ())) == ROUTER_DATA_QUEUE_BATCHES
    assert data_queue(BusSettings("client", (), ("tcp/127.0.0.1:7447",))) == 2
    assert data_queue(BusSettings("peer", ("tcp/127.0.0.1:0",), ())) == 2
    config = load_config(Path(__file__).resolve().parent.parent / "configs" / "triangle.toml")
    write_secrets(config, "tls/localhost:7447", tmp_path)
    router = from_secrets(load(tmp_path, "router"))
    assert data_queue(router) == ROUTER_DATA_QUEUE_BATCHES
    assert zenoh_config(router).get_json("transport/link/tls/listen_certificate").endswith('router-cert.pem"')  # TLS kept
    assert data_queue(from_secrets(load(tmp_path, "v1"))) == 2
