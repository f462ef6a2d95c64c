"""Flat-earth geodesy around a common fleet origin: the one conversion between latitude /
longitude and the fleet frame, used by the bridge (positions heard, :mod:`gcs.mavlink.fleet`)
and by the simulator (positions sent, sim.telemetry). Pure arithmetic.

Local positions are metres North and East of the fleet origin ``(lat0, lon0)`` (deg);
latitude/longitude in degrees. The approximation (equirectangular, WGS-84 equatorial
radius) is good to centimetres over the few kilometres a flock covers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["EARTH_RADIUS", "FlatEarth"]

EARTH_RADIUS = 6_378_137.0
"""Metres (WGS-84 equatorial radius)."""


@dataclass(frozen=True)
class FlatEarth:
    """Conversion between local North-East metres and latitude/longitude degrees."""

    lat0: float
    """Origin latitude, deg."""
    lon0: float
    """Origin longitude, deg."""

    @property
    def _m_per_deg_lat(self) -> float:
        return math.radians(1.0) * EARTH_RADIUS

    @property
    def _m_per_deg_lon(self) -> float:
        return math.radians(1.0) * EARTH_RADIUS * math.cos(math.radians(self.lat0))

    def to_latlon(self, ne: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lat, lon) deg of local positions ``ne`` (``B + (2,)``, m)."""
        ne = np.asarray(ne, dtype=float)
        return (self.lat0 + ne[..., 0] / self._m_per_deg_lat,
                self.lon0 + ne[..., 1] / self._m_per_deg_lon)

    def to_ne(self, lat: np.ndarray | float, lon: np.ndarray | float) -> np.ndarray:
        """Local positions (``B + (2,)``, m) of (lat, lon) deg."""
        north = (np.asarray(lat, dtype=float) - self.lat0) * self._m_per_deg_lat
        east = (np.asarray(lon, dtype=float) - self.lon0) * self._m_per_deg_lon
        return np.stack([north, east], axis=-1)
