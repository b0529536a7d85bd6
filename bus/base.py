"""What agents need from a bus: publish bytes on a key, subscribe with a callback.

Agents are written against :class:`Bus`; :class:`bus.zenoh_bus.ZenohBus` is
the real one, :class:`bus.memory.MemoryBus` the in-process double for unit
tests.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, Self

Callback = Callable[[str, bytes], None]  # (key, payload)
Server = Callable[[bytes], bytes]  # request payload -> reply payload
ReplyCallback = Callable[[bytes], None]  # reply payload


class BusError(RuntimeError):
    """The bus could not be opened (a port in use, a router out of reach): a one-line reason."""


class Bus(Protocol):
    """A publish/subscribe transport of byte payloads on key expressions."""

    def publish(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        """Send `payload` on `key` (a concrete key, no wildcards), with Zenoh's `attachment` if given (rmw_zenoh's
        samples carry one)."""
        ...

    def declare_token(self, key: str) -> None:
        """Declare a liveliness token on `key` (a concrete key), alive until the bus closes (rmw_zenoh's graph)."""
        ...

    @property
    def session_id(self) -> str:
        """This session's id on the transport, as text (Zenoh's id, in hexadecimal)."""
        ...

    def advertise(self, key: str) -> None:
        """Get ready to publish on `key` (a concrete key), so that the first :meth:`publish` costs no more than
        the others: a process does it for each of its keys as it starts, before its first message is due."""
        ...

    def subscribe(self, key: str, callback: Callback) -> None:
        """Call ``callback(key, payload)`` for every sample matching `key`.

        The callback may run on a transport thread: keep it short (enqueue).
        """
        ...

    def unsubscribe(self, key: str) -> None:
        """Stop every subscription made on exactly `key` (none: nothing happens)."""
        ...

    def serve(self, key: str, server: Server) -> None:
        """Answer every query on `key` with ``server(request payload)`` (a queryable)."""
        ...

    def ask(self, key: str, payload: bytes, on_reply: ReplyCallback, timeout: float = 1.0) -> None:
        """Query `key` without waiting; ``on_reply(payload)`` runs for each answer, on a transport thread or,
        when the answer is already there, on the asking thread within this call (Zenoh on a loaded machine):
        a lock held around `ask` that `on_reply` takes must be reentrant."""
        ...

    @property
    def subscriptions(self) -> tuple[str, ...]:
        """The key expressions subscribed so far, in order."""
        ...

    @property
    def secured(self) -> bool:
        """Whether the session authenticated with credentials (``fleet secrets``)."""
        ...

    def close(self) -> None:
        """Release the transport; later calls are errors."""
        ...

    def __enter__(self) -> Self:
        """A bus is a context manager: it closes on leaving the block."""
        ...

    def __exit__(self, *exc: object) -> None: ...


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh key-expression matching for ``*`` (one chunk) and ``**`` (any number)."""
    return _match(pattern.split("/"), key.split("/"))


def _match(pattern: list[str], key: list[str]) -> bool:
    if not pattern:
        return not key
    head = pattern[0]
    if head == "**":
        return any(_match(pattern[1:], key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    return (head == "*" or head == key[0]) and _match(pattern[1:], key[1:])
