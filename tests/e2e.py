"""Helpers for end-to-end tests: real processes on loopback Zenoh, always cleaned up."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from bus.settings import free_loopback_port


def free_port() -> int:
    """A loopback port for a test's listener: the one ``fleet up`` picks for its own hub (below the ephemeral range)."""
    return free_loopback_port()


def fleet_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "fleet", *args]


def run_marker(out: Path) -> str:
    """What the command line of every process of a ``fleet up`` that writes `out` holds: its run's folder, where the
    launcher writes the resolved config they all read (``fleet up`` itself names `out`, not the folder)."""
    return str(out.with_name(out.stem + ".logs").resolve())


def command_lines_mentioning(text: str) -> dict[int, str]:
    """``{pid: command line}`` of the live processes whose command line contains `text` (arguments space-separated)."""
    lines = {}
    for pid in processes_mentioning(text):
        try:
            lines[pid] = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:  # ended meanwhile
            pass
    return lines


def processes_mentioning(text: str) -> list[int]:
    """PIDs of live processes whose command line contains `text`."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmdline:
            found.append(int(entry.name))
    return found


def kill_mentioning(text: str) -> None:
    for pid in processes_mentioning(text):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@contextmanager
def launched(argv: list[str], marker: str, **popen: object) -> Iterator[subprocess.Popen[bytes]]:
    """Start `argv`; on the way out kill it and every process whose command line has `marker`.

    A test that fails inside gets the end of what the process printed (unless the test read it) as a note on
    its error: an asynchronous failure is hard to tell apart from another without it.
    """
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **popen)  # type: ignore[call-overload]
    try:
        yield process
    except BaseException as error:
        if process.poll() is None:
            process.kill()
        if process.stdout is not None and not process.stdout.closed:
            try:
                output, _ = process.communicate(timeout=30)
            except (subprocess.TimeoutExpired, ValueError, OSError):
                output = b"(unreadable)"
            text = (output or b"").decode(errors="replace")
            error.add_note(f"{' '.join(argv[:6])} ... (exit {process.returncode}) printed, at the end:\n{text[-4000:]}")
        raise
    finally:
        if process.poll() is None:
            process.kill()
        process.wait()
        kill_mentioning(marker)
        deadline = time.monotonic() + 5
        while processes_mentioning(marker) and time.monotonic() < deadline:
            time.sleep(0.1)


def fleet_up_log(config_path: str | Path, out: Path, duration: float, *extra: str, speed: float = 2.0, timeout: float = 240) -> Path:
    """Run ``fleet up`` of `config_path` to its end on a fresh loopback hub, quiet; assert it exits 0; return the log `out`."""
    hub = f"tcp/127.0.0.1:{free_port()}"
    argv = fleet_argv("up", str(config_path), "--duration", repr(duration), "--speed", repr(speed), "--out", str(out), "--hub", hub,
                      "-q", *extra)
    with launched(argv, run_marker(out)) as process:
        output, _ = process.communicate(timeout=timeout)
    assert process.returncode == 0, output.decode(errors="replace")
    return out


def wait_for(predicate, timeout: float, poll: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return False


def join_run_code(hub: str, after_t: float = 0.0, senders: tuple[int, ...] = (1, 2, 3)) -> str:
    """Python source that opens a Zenoh peer on `hub`, waits until the run's world clock passes
    `after_t` and it has heard a pose of each of `senders` (sysids; a peer hears each vehicle only once
    it has connected to it), and leaves ``bus``, ``instance`` (the run's) and ``boots`` (sysid ->
    incarnation, from every pose heard) defined: what a rogue process on the network could learn. It
    prints what it did, with times, and exits 3 if the run never got there within 60 s; ``_leave()``
    ends it, and so does an exception (exit 4): with its session open, the interpreter would wait
    for zenoh's callback threads for ever."""
    return f"""
import json, os, sys, threading, time, traceback
def _die(kind, value, trace):
    traceback.print_exception(kind, value, trace)
    sys.stdout.flush(); sys.stderr.flush()
    os._exit(4)
sys.excepthook = _die
from bus.settings import BusSettings
from bus.zenoh_bus import ZenohBus
from bus.codec import encode_fields
_started = time.monotonic()
def _say(what):
    print(f"joiner {{time.monotonic() - _started:7.2f}} s: {{what}}", flush=True)
bus = ZenohBus(BusSettings("peer", ("tcp/127.0.0.1:0",), ({hub!r},)))
_say("session open")
_seen, boots, _running = {{}}, {{}}, threading.Event()
def _check():
    if _seen.get("t", -1.0) > {after_t!r} and all(sysid in boots for sysid in {tuple(senders)!r}):
        _running.set()
def _on_clock(key, payload):
    _seen.update(json.loads(payload)["header"])
    _check()
def _on_pose(key, payload):
    try:  # it hears its own publications too, bad input included
        header = json.loads(payload)["header"]
        boots[header["sysid"]] = header["boot"]
    except (ValueError, KeyError, TypeError):
        return
    _check()
bus.subscribe("fleet/triangle/world/clock", _on_clock)
bus.subscribe("fleet/triangle/*/pose", _on_pose)
_say("subscribed")
if not _running.wait(timeout=60):
    _say(f"never heard the world clock pass {after_t!r} s and poses of {tuple(senders)!r} (last clock header: {{_seen}}, boots {{boots}})")
    os._exit(3)  # not sys.exit: with the session open, the interpreter would wait for zenoh's threads
instance = _seen["instance"]
_say(f"joined at world t = {{_seen['t']:.2f}} s, {{bus.peers()}} peers, boots {{boots}}")
def _leave():
    # what such a process does is publish; its teardown is not under test, so it may not hold up the test
    closing = threading.Thread(target=bus.close, daemon=True)
    closing.start()
    closing.join(timeout=10)
    _say("closed" if not closing.is_alive() else "its session was still closing after 10 s: left")
    os._exit(0)
"""


def _of_each_thread(pid: int, read: Callable[[Path], int]) -> set[int]:
    """`read` of every thread of process `pid` (its /proc task folder), those that ended meanwhile left out."""
    values = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            values.add(read(task))
        except (OSError, IndexError, ValueError):  # a thread that ended meanwhile
            pass
    return values


def thread_policies(pid: int) -> set[int]:
    """The scheduling policy (``os.SCHED_*``) of every thread of process `pid` (Linux)."""
    return _of_each_thread(pid, lambda task: os.sched_getscheduler(int(task.name)))


def thread_niceness(pid: int) -> set[int]:
    """The nice value of every thread of process `pid` (Linux /proc)."""
    return _of_each_thread(pid, lambda task: int((task / "stat").read_text().rsplit(")", 1)[1].split()[16]))
