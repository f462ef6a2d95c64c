"""What to simulate: :class:`SimConfig` (frozen, validated on construction), and the
helpers that read its addresses (:func:`parse_udp_address`) and lay out its homes
(:func:`grid_positions`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.hosts import host_problem

from .airframe import DEFAULT_AIRFRAME, airframe_named
from .errors import LinkError, SimConfigError
from .faults import FaultConfig
from .params import ParamStore
from .physics import AirframeConfig
from .signing import KEY_BYTES

__all__ = ["SimConfig", "parse_udp_address", "grid_positions"]


_FORM = "udp:HOST:PORT, e.g. udp:127.0.0.1:14550, or none"


def parse_udp_address(spec: str) -> tuple[str, int] | None:
    """``"udp:HOST:PORT"`` (or ``HOST:PORT``) -> (host, port); ``"none"`` -> None.

    HOST is a unicast IP address (an IPv6 one in brackets, ``[::1]``) or a host name
    (dot-separated labels of letters, digits and inner hyphens); PORT is 1..65535. A
    malformed address, a multicast, broadcast, reserved (240.0.0.0/4) or unspecified
    (0.0.0.0) one, or a malformed name raises :class:`LinkError` saying which. Pure: no
    name is looked up (``localhost`` passes; a name that does not resolve fails when
    the link opens)."""
    if spec.strip().lower() == "none":
        return None
    text = spec[4:] if spec.startswith("udp:") else spec
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise LinkError(spec, _FORM) from None
    if not host:
        raise LinkError(spec, _FORM)
    if not 1 <= p <= 65535:
        raise LinkError(spec, f"udp:HOST:PORT with a port 1..65535 (not {port})")
    bracketed = host.startswith("[") and host.endswith("]")
    if ":" in host and not bracketed:
        raise LinkError(spec, "udp:[IPV6]:PORT, the IPv6 address in brackets")
    problem = host_problem(host)
    if problem is not None:
        raise LinkError(spec, f"udp:HOST:PORT with HOST a unicast address or a host name "
                              f"({problem})")
    return (host[1:-1] if bracketed else host), p


def grid_positions(n: int, spacing: float) -> np.ndarray:
    """(n, 2) positions on a square grid, ``spacing`` m apart, rows along East."""
    cols = max(1, math.ceil(math.sqrt(n)))
    k = np.arange(n)
    return np.stack([-(k // cols) * spacing, (k % cols) * spacing], axis=1).astype(float)


@dataclass(frozen=True)
class SimConfig:
    """What to simulate. Validated on construction (:class:`SimConfigError`)."""

    count: int = 1
    """Number of vehicles (ignored with a scenario, which gives its own)."""
    sysid_offset: int = 0
    """Vehicle i (0-based) has sysid ``sysid_offset + i + 1``."""
    autopilot: str = "ardupilot"
    """"ardupilot" or "px4" (modes, parameters, OFFBOARD rules)."""
    home: tuple[float, float, float] = (-35.363261, 149.165230, 584.0)
    """Fleet origin: latitude deg, longitude deg, altitude m AMSL (every home's altitude)."""
    spacing: float = 10.0
    """Grid spacing of the homes without a scenario, m."""
    positions: tuple[tuple[float, float], ...] | None = None
    """Homes (North, East m from the origin), e.g. a scenario's initial positions."""
    velocities: tuple[tuple[float, float], ...] | None = None
    """Initial velocities with ``airborne``, m/s North/East."""
    obstacles: tuple[tuple[float, float, float], ...] = ()
    """Obstacles (north m, east m, radius m) for collision detection."""
    airborne: bool = False
    """Start armed, in the guided mode, flying ``velocities`` at ``airborne_alt``."""
    airborne_alt: float = 20.0
    """Altitude of an airborne start, m above home."""
    gcs: tuple[str, int] | None = ("127.0.0.1", 14550)
    """Shared link's ground-station address (None: no shared link)."""
    extra_gcs: tuple[tuple[str, int], ...] = ()
    """More ground stations, each a shared link of its own (own socket, rates, seq)."""
    shared_bind: tuple[str, int] = ("127.0.0.1", 0)
    """Local address of the shared link's socket."""
    tcp_base: int | None = None
    """Vehicle i listens on TCP tcp_base + 10 i."""
    udp_base: int | None = None
    """Vehicle i listens on UDP udp_base + i."""
    udp_out_base: int | None = None
    """Vehicle i sends to UDP udp_out_base + i on ``bind_host`` (PX4 SITL style)."""
    bind_host: str = "127.0.0.1"
    speedup: float = 1.0
    airframe: AirframeConfig = field(default_factory=AirframeConfig)
    airframe_name: str | None = None
    """Airframe profile of every vehicle (``--airframe``: ideal, arducopter, px4;
    sim/airframe.py); None: the autopilot's own (arducopter for ardupilot, px4 for px4)."""
    autopilot_rate: float = 10.0
    """Autopilot timer updates per simulated second."""
    ekf_delay: float = 3.0
    """Simulated seconds after boot before the position estimate is ready."""
    duration: float | None = None
    """Stop after this many simulated seconds (None: run until stopped)."""
    faults: FaultConfig = field(default_factory=FaultConfig)
    params: tuple[tuple[str, float], ...] = ()
    """Parameter overrides applied to every vehicle."""
    lockstep: bool = False
    """Advance simulated time only as far as the ground station on the shared link
    grants (:mod:`sim.lockstep`); needs ``gcs``."""
    lockstep_timeout: float = 10.0
    """Wall s without a grant (after the first) before lockstep is given up and the
    simulator runs free; six times as long for the first grant."""
    signing_key: bytes | None = field(default=None, repr=False)
    """MAVLink 2 signing key (32 bytes, :mod:`sim.signing`): with it only correctly
    signed, fresh frames reach the vehicles and telemetry is signed; None: no signing.
    Never shown in a repr."""

    def __post_init__(self) -> None:
        n = self.n
        if not isinstance(self.count, int) or self.count < 1:
            raise SimConfigError("--count", self.count, "an integer >= 1")
        if not isinstance(self.sysid_offset, int) or self.sysid_offset < 0 \
                or self.sysid_offset + n > 250:
            raise SimConfigError("--sysid-offset", self.sysid_offset,
                                 f"an integer >= 0 with offset + {n} vehicles <= 250")
        if not (math.isfinite(self.lockstep_timeout) and 0.1 <= self.lockstep_timeout <= 3600):
            raise SimConfigError("--lockstep-timeout", self.lockstep_timeout, "0.1 to 3600 s")
        if self.lockstep and self.gcs is None:
            raise SimConfigError("--lockstep", True, "a shared ground-station link (--gcs)")
        if self.autopilot not in ("ardupilot", "px4"):
            raise SimConfigError("--autopilot", self.autopilot, "ardupilot or px4")
        shaped = airframe_named(self.airframe_name or DEFAULT_AIRFRAME[self.autopilot],
                                self.autopilot).shaped
        if shaped and self.airframe.velocity_tau != 1.0:
            raise SimConfigError("--tau", self.airframe.velocity_tau,
                                 "1 unless --airframe ideal (it sets the ideal airframe's loop)")
        lat, lon, alt = self.home
        if not (math.isfinite(lat) and -85 < lat < 85 and math.isfinite(lon)
                and -180 <= lon <= 180 and math.isfinite(alt) and -500 < alt < 10000):
            raise SimConfigError("--home", self.home, "LAT,LON,ALT with |lat| < 85")
        if not (math.isfinite(self.spacing) and self.spacing > 0):
            raise SimConfigError("--spacing", self.spacing, "a number > 0 m")
        if not (math.isfinite(self.speedup) and 0.01 <= self.speedup <= 1000):
            raise SimConfigError("--speedup", self.speedup, "0.01 to 1000")
        if not (math.isfinite(self.autopilot_rate) and 1 <= self.autopilot_rate <= 1000):
            raise SimConfigError("autopilot_rate", self.autopilot_rate, "1 to 1000 Hz")
        if not (math.isfinite(self.ekf_delay) and 0 <= self.ekf_delay <= 3600):
            raise SimConfigError("--ekf-delay", self.ekf_delay, "0 to 3600 s")
        if not (math.isfinite(self.airborne_alt) and 1 <= self.airborne_alt <= 10000):
            raise SimConfigError("--airborne-alt", self.airborne_alt, "1 to 10000 m")
        if self.duration is not None and not (math.isfinite(self.duration)
                                              and self.duration > 0):
            raise SimConfigError("--duration", self.duration, "a number > 0 s")
        for name, base, step in (("--tcp-base", self.tcp_base, 10),
                                 ("--udp-base", self.udp_base, 1),
                                 ("--udp-out-base", self.udp_out_base, 1)):
            if base is not None and not (1 <= base and base + step * (n - 1) <= 65535):
                raise SimConfigError(name, base, f"a port with {base} + {step} * "
                                     f"{n - 1} <= 65535")
        store = ParamStore(self.autopilot)
        for name, value in self.params:
            if name in ("SYSID_THISMAV", "MAV_SYS_ID"):
                raise SimConfigError("--param", name, "not the sysid (use --sysid-offset)")
            why = store.set(name, value)
            if why is not None:
                known = ", ".join(d.name for d in store.defs)
                raise SimConfigError("--param", f"{name}={value:g}",
                                     f"a known parameter in range ({why}); known: {known}")
        if self.signing_key is not None and (not isinstance(self.signing_key, bytes)
                                             or len(self.signing_key) != KEY_BYTES):
            raise SimConfigError("--signing-key", "(key)", f"{KEY_BYTES} bytes")
        for arr, name in ((self.positions, "positions"), (self.velocities, "velocities")):
            if arr is not None:
                a = np.asarray(arr, dtype=float)
                if a.shape != (n, 2) or not np.isfinite(a).all():
                    raise SimConfigError(name, a.shape, f"({n}, 2) finite numbers")

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return len(self.positions) if self.positions is not None else self.count
