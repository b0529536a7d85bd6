"""Link fault model: which messages a link drops and how long it delays the rest.

Pure numerics shared by the runtime (a vehicle applies it to what it
receives) and the in-process simulator (which applies it to the samples its
vehicles exchange), so both meet the same faults.

A message is named by its link (``leader->follower``), its topic (``pose``,
``refvel``, ...) and its sequence number ``seq`` (the sender's count on that
topic: the control tick, for pose and refvel). Its fate is a pure function of
(seed, link, topic, seq, simulated send time): drawn with a counter-based hash
(SplitMix64), vectorised over ``seq``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_TO_UNIT = 2.0**-53


@dataclass(frozen=True)
class FaultParams:
    """One fault applied to a link (simulated time).

    Attributes
    ----------
    delay_ms, jitter_ms : float
        Delay and uniform ``±jitter``, ms.
    drop : float
        Drop probability in [0, 1].
    blackout : tuple of (float, float)
        Windows ``[start, end)`` of send time, s, in which everything is dropped.
    seed : int
        Seed of the draws.
    """

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    drop: float = 0.0
    blackout: tuple[tuple[float, float], ...] = ()
    seed: int = 0

    @property
    def max_delay(self) -> float:
        """Longest delay this fault can add, s."""
        return max(0.0, self.delay_ms + self.jitter_ms) / 1000.0


def _splitmix64(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    with np.errstate(over="ignore"):
        z = x + _GOLDEN
        z = (z ^ (z >> np.uint64(30))) * _MIX1
        z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


def stream_key(seed: int, link: str, topic: str) -> int:
    """A 64-bit key of one (seed, link, topic): stable across processes and runs."""
    digest = hashlib.blake2b(f"{seed}|{link}|{topic}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little")


def uniforms(key: int | ArrayLike, seq: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two independent uniform draws in [0, 1) per message.

    Parameters
    ----------
    key : int or array_like of uint64
        :func:`stream_key` of the link and topic (one, or one per message).
    seq : array_like of int, shape (m,)
        Sequence numbers, >= 0.

    Returns
    -------
    drop_draw, jitter_draw : ndarray, shape (m,)
    """
    seq = np.asarray(seq, dtype=np.uint64)
    with np.errstate(over="ignore"):
        base = _splitmix64(np.asarray(key, dtype=np.uint64) ^ (seq * _MIX2))
    first = _splitmix64(base)
    second = _splitmix64(first)
    return (first >> np.uint64(11)).astype(np.float64) * _TO_UNIT, (second >> np.uint64(11)).astype(np.float64) * _TO_UNIT


def fates(
    faults: tuple[FaultParams, ...], keys: tuple[int | NDArray[np.uint64], ...], seq: ArrayLike, sent_t: ArrayLike
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Fates of messages on one link and topic under its faults, applied in order.

    A blackout at the send time drops; then ``drop``; otherwise the delays of
    every fault add up (never below 0).

    Parameters
    ----------
    faults : tuple of FaultParams
        The link's faults, in config order.
    keys : tuple of int or of ndarray of uint64, shape (m,)
        ``stream_key(fault.seed, link, topic)`` for each fault (per message: messages of several links).
    seq : array_like of int, shape (m,)
        Sequence numbers of the messages.
    sent_t : array_like of float, shape (m,)
        Simulated send times, s.

    Returns
    -------
    dropped : ndarray of bool, shape (m,)
    delay : ndarray, shape (m,)
        Delay of each message that is not dropped, s (0 for dropped ones).
    """
    seq = np.atleast_1d(np.asarray(seq, dtype=np.int64))
    sent_t = np.broadcast_to(np.asarray(sent_t, dtype=float), seq.shape)
    dropped = np.zeros(seq.shape, dtype=bool)
    delay = np.zeros(seq.shape)
    for fault, key in zip(faults, keys, strict=True):
        for start, end in fault.blackout:
            dropped |= (sent_t >= start) & (sent_t < end)
        drop_draw, jitter_draw = uniforms(key, seq)
        dropped |= drop_draw < fault.drop
        delay += (fault.delay_ms + fault.jitter_ms * (2.0 * jitter_draw - 1.0)) / 1000.0
    return dropped, np.where(dropped, 0.0, np.maximum(delay, 0.0))
