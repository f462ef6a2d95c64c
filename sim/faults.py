"""Fault injection: loss, latency, GPS noise and silent vehicles, for the reliability tests.

* ``loss``: probability in [0, 1) that a datagram (or TCP chunk) is dropped, each way;
* ``loss_burst``: mean length of a burst of lost datagrams (>= 1; 1: each datagram is lost
  independently). Above 1 the loss of each direction is a two-state Gilbert-Elliott
  channel: the bad state drops every datagram, the good state none, and the mean time in
  the bad state is ``loss_burst`` datagrams with a stationary loss rate of ``loss``, so
  p(bad->good) = 1 / loss_burst and p(good->bad) = p(bad->good) * loss / (1 - loss) per
  datagram (a radio's fades: a run of lost frames, then a clean stretch);
* ``latency_ms``: one-way delay added to every packet, simulated milliseconds (wall
  delay = latency / speedup);
* ``reorder``: probability in [0, 1) that a datagram the simulator sends is held back and
  sent just after the next datagram of the same channel (a swap; the next one is never
  held itself);
* ``gps_noise``: standard deviation (m) of white noise on reported horizontal positions
  (GPS_RAW_INT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED; the true state is not disturbed);
* ``kills``: (sysid, t) pairs: vehicle ``sysid`` falls silent at simulated time ``t`` s
  (it keeps flying its last command, sends and hears nothing);
* ``revives``: (sysid, t) pairs: vehicle ``sysid`` speaks and listens again from ``t`` s
  (``--kill SYSID@T:T_BACK``: the link returns; the vehicle was flying all along).

Which packet is lost or held is seeded (``seed``). On the wall clock the draws come from one
generator in the order packets pass, which the machine's timing sets. In lockstep
(:meth:`Faults.use_steps`) each packet's fate is a keyed hash of the seed, its direction,
the physics step it passes in and its frame without the sequence byte and checksum (and how
many identical frames passed before it in that step): the same packet in the same step
meets the same fate whatever else passed or in what order, so a seeded lossy flight is
the same run to run.

The bursty channel keeps that in lockstep by living on the step grid, not on the packets:
each direction's state changes once per physics step, the transition at step ``k`` drawn
from the keyed hash of (seed, direction, ``k``), and every datagram passing in a step meets
that step's state. A burst of B datagrams is B / r steps at the direction's mean rate r
datagrams per step (all datagrams of the steps before ``k`` over those steps, counted from
the direction's first datagram), so p(bad->good) = r / B and p(good->bad) = r / B *
loss / (1 - loss) per step (both scaled down together if one would pass 1: a burst is at
least one step, the stationary loss stays ``loss``). The state at a step depends only on
the seed and the counts of earlier steps, never on the order of packets in a step. On the
wall clock it is a per-datagram chain drawn from the seeded generator.
"""

from __future__ import annotations

import asyncio
import hashlib
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .errors import SimConfigError

__all__ = ["FaultConfig", "Faults", "frame_key", "parse_kill", "parse_kill_revive"]


@dataclass(frozen=True)
class FaultConfig:
    """Validated fault settings (all off by default)."""

    loss: float = 0.0
    loss_burst: float = 1.0
    """Mean burst of lost datagrams (1: independent loss); see the module docstring."""
    latency_ms: float = 0.0
    gps_noise: float = 0.0
    reorder: float = 0.0
    """Probability that a sent datagram swaps places with its channel's next one."""
    kills: tuple[tuple[int, float], ...] = ()
    """(sysid, simulated s): the vehicle falls silent then."""
    revives: tuple[tuple[int, float], ...] = ()
    """(sysid, simulated s): its link returns then (after its kill)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.loss) and 0.0 <= self.loss < 1.0):
            raise SimConfigError("--loss", self.loss, "a probability in [0, 1)")
        if not (math.isfinite(self.loss_burst) and 1.0 <= self.loss_burst <= 1e6):
            raise SimConfigError("--loss-burst", self.loss_burst, "1 to 1e6 datagrams")
        if self.loss_burst > 1.0 and self.loss > 0.0 and \
                self.loss_burst * (1.0 - self.loss) < self.loss * (1.0 - 1e-9):
            raise SimConfigError("--loss-burst", self.loss_burst,
                                 f"at least loss / (1 - loss) = "
                                 f"{self.loss / (1.0 - self.loss):.6g} for --loss {self.loss}")
        if not (math.isfinite(self.latency_ms) and 0.0 <= self.latency_ms <= 60_000):
            raise SimConfigError("--latency", self.latency_ms, "0 to 60000 ms")
        if not (math.isfinite(self.reorder) and 0.0 <= self.reorder < 1.0):
            raise SimConfigError("--reorder", self.reorder, "a probability in [0, 1)")
        if not (math.isfinite(self.gps_noise) and 0.0 <= self.gps_noise <= 1000):
            raise SimConfigError("--gps-noise", self.gps_noise, "0 to 1000 m")
        for sysid, t in self.kills:
            if not (1 <= sysid <= 255 and math.isfinite(t) and t >= 0):
                raise SimConfigError("--kill", f"{sysid}@{t}", "SYSID@SECONDS, sysid 1..255")
        killed = dict(self.kills)
        for sysid, t in self.revives:
            if sysid not in killed or not (math.isfinite(t) and t > killed[sysid]):
                raise SimConfigError("--kill", f"{sysid}@{killed.get(sysid)}:{t}",
                                     "SYSID@T:T_BACK with T_BACK > T")


def parse_kill(text: str) -> tuple[int, float]:
    """``"SYSID@SECONDS"`` -> (sysid, seconds); raises SimConfigError."""
    try:
        sysid, t = text.split("@", 1)
        return int(sysid), float(t)
    except ValueError:
        raise SimConfigError("--kill", text, "SYSID@SECONDS, e.g. 3@20") from None


def parse_kill_revive(text: str) -> tuple[tuple[int, float], tuple[int, float] | None]:
    """``"SYSID@T"`` or ``"SYSID@T:T_BACK"`` -> ((sysid, T), (sysid, T_BACK) or None)."""
    head, sep, back = text.partition(":")
    kill = parse_kill(head) if sep else parse_kill(text)
    if not sep:
        return kill, None
    try:
        return kill, (kill[0], float(back))
    except ValueError:
        raise SimConfigError("--kill", text, "SYSID@T[:T_BACK], e.g. 3@20:30") from None


class Faults:
    """Runtime side of :class:`FaultConfig` (one seeded generator)."""

    def __init__(self, cfg: FaultConfig, speedup: float = 1.0) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed)
        self.delay = cfg.latency_ms / 1000.0 / speedup
        """Wall-clock delay per packet, s."""
        self.dropped = 0
        self.reordered = 0
        """Datagrams held back behind their channel's next one (``reorder``)."""
        self.delay_steps = 0
        """In lockstep (:meth:`use_steps`): the delay in physics steps."""
        self._steps: Callable[[], int] | None = None
        self._key = cfg.seed.to_bytes(8, "little", signed=True)
        self._seen: dict[bytes, int] = {}
        """Digests of the packets that passed in step ``_seen_step`` (lockstep fates)."""
        self._seen_step = -1
        self._pending: deque[tuple[int, Callable[[bytes], None], bytes]] = deque()
        self._channels = (_BurstChannel(), _BurstChannel())
        """The Gilbert-Elliott state of each direction (0 sent, 1 received)."""

    def use_steps(self, steps: Callable[[], int] | None, dt: float = 0.02) -> None:
        """Delay in simulated time (``steps()``: the physics step now, ``dt`` s each), as in
        lockstep, where wall time says nothing; None: back to the wall clock (what is
        still pending is sent at once)."""
        if steps is None:
            self._steps = None
            self.flush(1 << 62)
            return
        self._steps = steps
        self.delay_steps = int(round(self.cfg.latency_ms / 1000.0 / dt))

    def later(self, send: Callable[[bytes], None], buf: bytes) -> None:
        """``send(buf)`` after the latency: at the step ``delay_steps`` on in lockstep, else
        ``delay`` wall s on."""
        if self._steps is not None:
            self._pending.append((self._steps() + self.delay_steps, send, buf))
        else:
            asyncio.get_running_loop().call_later(self.delay, send, buf)

    def flush(self, step: int) -> None:
        """Send what :meth:`later` held for steps up to ``step``."""
        pending = self._pending
        while pending and pending[0][0] <= step:
            _, send, buf = pending.popleft()
            send(buf)

    def hold(self, buf: bytes = b"") -> bool:
        """True if the sent datagram ``buf`` is to be held back behind the next
        (``reorder``)."""
        if self.cfg.reorder > 0.0 and self._chance(2, buf) < self.cfg.reorder:
            self.reordered += 1
            return True
        return False

    def drop(self, buf: bytes = b"", inbound: bool = False) -> bool:
        """True if the packet ``buf`` (sent by the simulator, or ``inbound``) is lost."""
        if self.cfg.loss <= 0.0:
            return False
        if self.cfg.loss_burst > 1.0:
            lost = self._bad(int(inbound))
        else:
            lost = self._chance(int(inbound), buf) < self.cfg.loss
        if lost:
            self.dropped += 1
        return lost

    def _bad(self, direction: int) -> bool:
        """The bursty channel's state for one datagram of ``direction`` now (True: bad,
        the datagram is lost)."""
        ch = self._channels[direction]
        p_bg = 1.0 / self.cfg.loss_burst
        ratio = self.cfg.loss / (1.0 - self.cfg.loss)
        if self._steps is None:  # wall clock: a per-datagram chain
            bad = ch.bad
            u = float(self.rng.random())
            ch.bad = u >= p_bg if bad else u < p_bg * ratio
            return bad
        step = self._steps()
        if ch.step is None:
            ch.first = ch.step = step
        while ch.step < step:  # close step ch.step, then draw step ch.step + 1's state
            ch.total += ch.now
            ch.now = 0
            ch.step += 1
            q = ch.total / (ch.step - ch.first) * p_bg  # per-step p(bad->good)
            q_gb = q * ratio
            top = max(q, q_gb)
            if top > 1.0:
                q, q_gb = q / top, q_gb / top
            head = (4 + direction).to_bytes(1, "little") + ch.step.to_bytes(8, "little")
            digest = hashlib.blake2b(head, digest_size=8, key=self._key).digest()
            u = int.from_bytes(digest, "little") / 2.0**64
            ch.bad = u >= q if ch.bad else u < q_gb
        ch.now += 1
        return ch.bad

    def _chance(self, kind: int, buf: bytes) -> float:
        """A uniform draw in [0, 1): from the generator on the wall clock; in lockstep the
        keyed hash of (kind, step, ``buf``'s frame, its repeat count in the step)."""
        if self._steps is None:
            return float(self.rng.random())
        step = self._steps()
        if step != self._seen_step:
            self._seen.clear()
            self._seen_step = step
        head = kind.to_bytes(1, "little") + step.to_bytes(8, "little") + frame_key(buf)
        digest = hashlib.blake2b(head, digest_size=8, key=self._key).digest()
        repeat = self._seen.get(digest, 0)
        self._seen[digest] = repeat + 1
        if repeat:
            digest = hashlib.blake2b(digest + repeat.to_bytes(4, "little"), digest_size=8,
                                     key=self._key).digest()
        return int.from_bytes(digest, "little") / 2.0**64


class _BurstChannel:
    """One direction's Gilbert-Elliott state (:meth:`Faults._bad`)."""

    __slots__ = ("bad", "step", "first", "total", "now")

    def __init__(self) -> None:
        self.bad = False
        self.step: int | None = None
        """Lockstep: the physics step the state is for."""
        self.first = 0
        """Lockstep: the step of the direction's first datagram."""
        self.total = 0
        """Lockstep: datagrams in the steps ``first`` .. ``step`` - 1."""
        self.now = 0
        """Lockstep: datagrams so far in step ``step``."""


def frame_key(buf: bytes) -> bytes:
    """``buf``'s first MAVLink frame without its sequence byte, checksum and signature,
    and the datagram's length: what identifies a packet whatever was sent before it.
    Bytes that are not a MAVLink frame are their own key."""
    if len(buf) >= 10 and buf[0] == 0xFD:
        end = 10 + buf[1]
        return buf[:4] + buf[5:end] + len(buf).to_bytes(4, "little")
    if len(buf) >= 6 and buf[0] == 0xFE:
        end = 6 + buf[1]
        return buf[:2] + buf[3:end] + len(buf).to_bytes(4, "little")
    return bytes(buf)
