"""The simulator's log written by a second process, beside the stepping.

At N = 1000 a logged instant is 3 002 messages to encode, file and write
(:class:`fleet.sim.snapshot_log.SnapshotLogger`): about a third of ``fleet sim``'s
time, on one core while the other idles. :class:`LogWriterProcess` hands each
:class:`~fleet.sim.simulator.Snapshot` (its arrays: about 100 kB at N = 1000, not
its 3 002 messages) over a pipe to a child process, which runs that very
logger into the log package's writer (:func:`fleet.log.open_writer`). The file is the
same, byte for byte; a test holds it.

The child is a new interpreter, ``python -m fleet.sim.writer_process FD``
(no fork of a process that may hold threads, the progress bar's; and unlike
multiprocessing's ``spawn``, no re-import of the caller's main script), given
one end of a socket pair. It imports while the parent builds its simulation;
snapshots wait in the parent until it is ready. It ends when told,
and also when the pipe closes (the parent died, even by SIGKILL): then it
finishes the file with what it has, as the inline writer does when a run
diverges. It runs in its own process group and ignores SIGINT: a terminal's
Ctrl-C reaches the parent, which then closes the pipe.
"""

from __future__ import annotations

import pickle
import signal
import subprocess
import sys
import threading
from multiprocessing.connection import Connection, Pipe
from pathlib import Path

from fleet.config import FleetConfig
from fleet.log import open_writer
from fleet.log.format import check_not_locked
from fleet.log.series import StoredSeries
from fleet.sim.simulator import Snapshot
from fleet.sim.snapshot_log import SnapshotLogger

READY, FAILED, DONE = "ready", "failed", "done"  # child -> parent
SNAPSHOT, FINISH = "snapshot", "finish"  # parent -> child; closing the pipe: close the file without the series
CLOSE_TIMEOUT = 60.0  # s a child may take to finish its file once told (a chunk and the summary: milliseconds)


class LogWriterDied(RuntimeError):
    """The log's writing process ended without saying why (killed, say)."""


def serve(connection: Connection) -> None:
    """The child: take the config and the path, open the log, then log each snapshot sent until told to
    finish (or the pipe closes)."""

    try:
        config, out = connection.recv()
    except EOFError:
        return
    try:
        writer = open_writer(out)
    except Exception as error:
        _send_failure(connection, error)
        return
    try:
        connection.send((READY, None))
    except OSError:  # the parent is gone already
        writer.close()
        return
    stored: StoredSeries | None = None
    try:
        with writer:
            writer.add_config(config)
            logger = SnapshotLogger(writer, config)
            while True:
                try:
                    kind, body = connection.recv()
                except (EOFError, OSError):  # a diverged or interrupted run, or the parent gone (even mid-message):
                    return  # the file is closed with what it has
                if kind == SNAPSHOT:
                    logger(body)
                elif kind == FINISH:
                    stored = logger.attach_series()
                    break
    except Exception as error:
        _send_failure(connection, error)
        return
    connection.send((DONE, stored))


def _send_failure(connection: Connection, error: Exception) -> None:
    """Tell the parent `error` (or, if it does not pickle, its text); nothing if the parent is gone."""
    for told in (error, RuntimeError(f"{type(error).__name__}: {error}")):
        try:
            connection.send((FAILED, told))
            return
        except OSError:
            return  # the parent is gone: no one to tell
        except Exception:
            continue


def _send_quietly(connection: Connection, payload: bytes) -> None:
    """Send a pickled message; a child that died first is reported by the next receive, not here."""
    try:
        connection.send_bytes(payload)  # framed as Connection.send frames a message: the child's recv() unpickles it
    except OSError:
        pass


class LogWriterProcess:
    """A simulator sink whose snapshots are logged to `out` by a child process.

    Call it with each snapshot (as :class:`fleet.sim.snapshot_log.SnapshotLogger`),
    then :meth:`finish` to attach the series and close the file, or
    :meth:`close` to close it without them. A failure of the child (the file
    locked by another run, a full disk) is raised in the parent at the next
    call, as the child raised it.
    """

    def __init__(self, config: FleetConfig, out: str | Path) -> None:
        check_not_locked(out)  # the clear error before any work; the child's own lock is the guarantee
        self._ready = False  # the child has said READY
        self._finished = False
        self._broken = False  # it failed or ended, or an interrupted I/O cut a message: nothing more is sent
        self._pending: list[Snapshot] = []
        self._connection, child_end = Pipe()
        fd = child_end.fileno()
        # its own process group: a terminal's Ctrl-C reaches the parent only (which then tells the child),
        # not a child still importing; the child ends on EOF however the parent ends
        self._process = subprocess.Popen([sys.executable, "-m", __name__, str(fd)], pass_fds=(fd,), stdin=subprocess.DEVNULL,
                                         process_group=0)
        try:
            self._start(config, out, child_end)
        except BaseException:  # interrupted while starting: no child left behind
            self._process.kill()
            self._process.wait()
            raise

    def _start(self, config: FleetConfig, out: str | Path, child_end: Connection) -> None:
        child_end.close()  # so that the child's end closing reads as EOF here
        # the config (380 kB pickled at N = 1000) fills the socket's buffer: sent from a thread, so that the
        # simulation is built while the child imports; the child has read it all before it says READY.
        # Pickled here, not in that thread: building the simulation fills the config's cached properties,
        # and a dict that grows while it is pickled fails the pickling (the child then waited for ever)
        payload = pickle.dumps((config, str(out)), protocol=pickle.HIGHEST_PROTOCOL)
        self._config_sent = threading.Thread(target=_send_quietly, args=(self._connection, payload),
                                             name="fleet-sim-log-config", daemon=True)
        self._config_sent.start()

    @property
    def started(self) -> bool:
        """Whether the child has opened the file and is taking snapshots (until then they wait here)."""
        return self._ready

    def __call__(self, snap: Snapshot) -> None:
        self._pending.append(snap)
        if not self._ready and not self._connection.poll():
            return  # still importing: the snapshots wait here
        self._send_pending()

    def _send_pending(self) -> None:
        if not self._ready:
            self._receive(READY)
            self._config_sent.join()
            self._ready = True
        elif self._connection.poll():  # after READY the child speaks only to fail: raised here
            self._receive(FAILED)
        for snap in self._pending:
            self._send((SNAPSHOT, snap))
        self._pending.clear()

    def _send(self, message: tuple[str, object]) -> None:
        try:
            self._connection.send(message)
        except (BrokenPipeError, ConnectionResetError):
            self._receive(DONE)  # its reason, if it gave one
            raise self._died() from None
        except BaseException:
            self._broken = True  # interrupted (Ctrl-C) within a message: nothing more can follow it
            raise

    def _receive(self, expected: str, timeout: float | None = None) -> object:
        if timeout is not None and not self._connection.poll(timeout):
            raise LogWriterDied(f"the log writer did not finish within {timeout:g} s")
        try:
            kind, body = self._connection.recv()
        except (EOFError, ConnectionResetError):
            self._broken = True
            raise self._died() from None
        except BaseException:
            self._broken = True  # interrupted within a message: the rest of the stream is not aligned
            raise
        if kind == FAILED:
            self._broken = True
            raise body
        if kind != expected:
            raise LogWriterDied(f"the log writer said {kind!r} where {expected!r} was due")
        return body

    def _died(self) -> LogWriterDied:
        return LogWriterDied(f"the log writer process ended (exit code {self._wait(5.0)}) before the log was finished")

    def _wait(self, timeout: float) -> int:
        """The child's exit code, killing it if it has not ended within `timeout` s."""
        try:
            return self._process.wait(timeout)
        except subprocess.TimeoutExpired:
            self._process.kill()
            return self._process.wait()

    def finish(self) -> StoredSeries:
        """Log what is pending, attach the run's series, close the file; returns the series."""
        self._send_pending()
        self._send((FINISH, None))
        stored = self._receive(DONE, CLOSE_TIMEOUT)
        self._finished = True
        self._connection.close()
        self._wait(CLOSE_TIMEOUT)
        return stored  # type: ignore[return-value]

    def close(self) -> None:
        """Unless finished: log the snapshots not yet sent, then close the file without the series (a diverged
        or interrupted run, as the inline writer does) and wait for the child. Safe to call twice."""
        if self._finished:
            return
        self._finished = True
        try:
            if self._pending and not self._broken and self._process.poll() is None:
                self._send_pending()
        finally:
            self._config_sent.join(CLOSE_TIMEOUT)  # done, or ended by the child's end closing
            self._connection.close()  # the child reads EOF, closes its file and ends
            self._wait(CLOSE_TIMEOUT)


def main(argv: list[str]) -> int:
    """``python -m fleet.sim.writer_process FD``: serve the connection on inherited descriptor FD."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # an interrupt is the parent's to handle: it closes the pipe
    serve(Connection(int(argv[1])))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
