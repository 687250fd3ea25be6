"""The exploration space: a field given by two GPS corners, seen as a box in local metres.

The box is ``[0, L1] x [0, L2]`` with x pointing east and y pointing north, measured in an
east/north/up tangent plane whose origin is the field's south-west corner. Both axes stay in
metres, so the box keeps the field's real aspect ratio; nothing is squashed onto a unit square.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# A field larger than this is not a place a ground swarm covers with one tangent plane;
# refusing it early beats silently distorted coverage.
MAX_FIELD_SIDE_M = 50_000.0


def _check_lat_lon(name: str, lat: float, lon: float) -> None:
    if not (np.isfinite(lat) and np.isfinite(lon)):
        raise ValueError(f"{name}: latitude/longitude must be finite numbers, got ({lat}, {lon})")
    if not -90.0 <= lat <= 90.0:
        raise ValueError(f"{name}: latitude {lat} is outside [-90, 90]")
    if not -180.0 <= lon <= 180.0:
        raise ValueError(f"{name}: longitude {lon} is outside [-180, 180]")


@dataclass(frozen=True)
class Field:
    """A rectangular field between a south-west and a north-east GPS corner.

    ``lengths`` is ``(L1, L2)``: the east extent along the south edge and the north extent
    along the west edge, in metres.
    """

    sw_lat: float
    sw_lon: float
    ne_lat: float
    ne_lon: float

    def __post_init__(self) -> None:
        _check_lat_lon("south-west corner", self.sw_lat, self.sw_lon)
        _check_lat_lon("north-east corner", self.ne_lat, self.ne_lon)
        if not self.ne_lat > self.sw_lat:
            raise ValueError("north-east corner must lie north of the south-west corner")
        if not self.ne_lon > self.sw_lon:
            raise ValueError(
                "north-east corner must lie east of the south-west corner "
                "(fields across the antimeridian are not supported)"
            )
        if max(self.lengths) > MAX_FIELD_SIDE_M:
            raise ValueError(
                f"field side {max(self.lengths):.0f} m exceeds {MAX_FIELD_SIDE_M:.0f} m"
            )

    @cached_property
    def lengths(self) -> tuple[float, float]:
        """(L1, L2) in metres: east extent along the south edge, north extent along the west edge."""
        e, _, _ = pymap3d.geodetic2enu(self.sw_lat, self.ne_lon, 0.0, self.sw_lat, self.sw_lon, 0.0)
        _, n, _ = pymap3d.geodetic2enu(self.ne_lat, self.sw_lon, 0.0, self.sw_lat, self.sw_lon, 0.0)
        return float(e), float(n)

    def to_local(self, lat: ArrayLike, lon: ArrayLike) -> FloatArray:
        """GPS positions -> (..., 2) east/north metres from the south-west corner."""
        lat_a = np.asarray(lat, dtype=np.float64)
        lon_a = np.asarray(lon, dtype=np.float64)
        e, n, _ = pymap3d.geodetic2enu(lat_a, lon_a, 0.0, self.sw_lat, self.sw_lon, 0.0)
        return np.stack([np.asarray(e, dtype=np.float64), np.asarray(n, dtype=np.float64)], axis=-1)

    def to_geodetic(self, xy: ArrayLike) -> FloatArray:
        """(..., 2) east/north metres -> (..., 2) latitude/longitude in degrees."""
        xy_a = np.asarray(xy, dtype=np.float64)
        lat, lon, _ = pymap3d.enu2geodetic(
            xy_a[..., 0], xy_a[..., 1], 0.0, self.sw_lat, self.sw_lon, 0.0
        )
        return np.stack([np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)], axis=-1)

    def contains(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """Which of (..., 2) local points lie inside the box (edges included)."""
        xy_a = np.asarray(xy, dtype=np.float64)
        L = np.asarray(self.lengths)
        return np.all((xy_a >= 0.0) & (xy_a <= L), axis=-1)


class GeoProjector:
    """GPS -> east/north metres on the tangent plane at an origin, as ``Field.to_local``
    computes them (the WGS84 ellipsoid), for one point at a time in plain floats.

    A rover places every peer heartbeat with it, and pymap3d costs about 150 us a call through
    numpy for a single point: at a few hundred rovers gossiping that is a good share of the
    event loop. The same formulas in plain floats cost a few microseconds.
    """

    _A = 6378137.0  # WGS84 semi-major axis, m
    _E2 = (1.0 / 298.257223563) * (2.0 - 1.0 / 298.257223563)  # first eccentricity squared

    def __init__(self, origin_lat: float, origin_lon: float) -> None:
        phi, lam = math.radians(origin_lat), math.radians(origin_lon)
        self._sin_phi, self._cos_phi = math.sin(phi), math.cos(phi)
        self._sin_lam, self._cos_lam = math.sin(lam), math.cos(lam)
        self._origin = self._ecef(origin_lat, origin_lon)

    @classmethod
    def _ecef(cls, lat: float, lon: float) -> tuple[float, float, float]:
        phi, lam = math.radians(lat), math.radians(lon)
        s = math.sin(phi)
        n = cls._A / math.sqrt(1.0 - cls._E2 * s * s)
        c = math.cos(phi)
        return n * c * math.cos(lam), n * c * math.sin(lam), n * (1.0 - cls._E2) * s

    def to_local(self, lat: float, lon: float) -> tuple[float, float]:
        """(east, north) metres of (lat, lon) degrees from the origin, on the tangent plane."""
        x, y, z = self._ecef(lat, lon)
        dx, dy, dz = x - self._origin[0], y - self._origin[1], z - self._origin[2]
        east = -self._sin_lam * dx + self._cos_lam * dy
        north = -self._sin_phi * self._cos_lam * dx - self._sin_phi * self._sin_lam * dy + self._cos_phi * dz
        return east, north
