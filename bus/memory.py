"""In-memory bus double, for unit tests only (end-to-end tests use Zenoh)."""

from __future__ import annotations

from bus.base import Callback, ReplyCallback, Server, key_matches


class MemoryBus:
    """Synchronous in-process bus: ``publish`` calls matching callbacks at once.

    Several :class:`MemoryBus` objects made with the same ``hub`` list share
    their subscribers, like processes on one network.
    """

    def __init__(self, hub: list[tuple[str, Callback]] | None = None, servers: dict[str, Server] | None = None) -> None:
        self._hub: list[tuple[str, Callback]] = hub if hub is not None else []
        self._servers: dict[str, Server] = servers if servers is not None else {}
        self._mine: list[tuple[str, Callback]] = []
        self.published: list[tuple[str, bytes]] = []
        self.attachments: list[bytes | None] = []  # each published sample's, in order
        self.tokens: list[str] = []
        self.closed = False

    def sibling(self) -> MemoryBus:
        """Another endpoint on the same in-memory network."""
        return MemoryBus(self._hub, self._servers)

    def publish(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        self._check_open()
        self.published.append((key, payload))
        self.attachments.append(attachment)
        for pattern, callback in list(self._hub):
            if key_matches(pattern, key):
                callback(key, payload)

    def advertise(self, key: str) -> None:
        self._check_open()  # nothing to declare in memory

    def declare_token(self, key: str) -> None:
        self._check_open()
        self.tokens.append(key)

    session_id = "0"  # one in-memory network, no ids

    def subscribe(self, key: str, callback: Callback) -> None:
        self._check_open()
        self._hub.append((key, callback))
        self._mine.append((key, callback))

    def unsubscribe(self, key: str) -> None:
        self._check_open()
        gone = [entry for entry in self._mine if entry[0] == key]
        self._mine = [entry for entry in self._mine if entry[0] != key]
        for entry in gone:
            self._hub.remove(entry)

    def serve(self, key: str, server: Server) -> None:
        self._check_open()
        self._servers[key] = server

    def ask(self, key: str, payload: bytes, on_reply: ReplyCallback, timeout: float = 1.0) -> None:
        self._check_open()
        for pattern, server in list(self._servers.items()):
            if key_matches(pattern, key):
                on_reply(server(payload))

    secured = False  # an in-memory double authenticates nothing

    @property
    def subscriptions(self) -> tuple[str, ...]:
        return tuple(key for key, _callback in self._mine)

    def close(self) -> None:
        self.closed = True

    def __enter__(self) -> MemoryBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_open(self) -> None:
        if self.closed:
            raise RuntimeError("bus is closed")
