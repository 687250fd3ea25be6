"""The exploration space: a field given by two GPS corners, seen as a box in local metres.

The box is ``[0, L1] x [0, L2]`` with x pointing east and y pointing north, measured in an
east/north/up tangent plane whose origin is the field's south-west corner. Both axes stay in
metres, so the box keeps the field's real aspect ratio; nothing is squashed onto a unit square.

The conversions are the WGS84 ellipsoid's geodetic <-> ECEF <-> ENU formulas written here in
numpy (what pymap3d's ``geodetic2enu`` and ``enu2geodetic`` compute, to well under a
millimetre), for arrays of points; ``Field.projector`` (``GeoProjector``) is the same formulas
in plain floats for the one point at a time a rover converts every control tick (its own fix,
its simulated vehicle, each peer heartbeat), where numpy's per-call cost would dominate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# A field larger than this is not a place a ground swarm covers with one tangent plane;
# refusing it early beats silently distorted coverage.
MAX_FIELD_SIDE_M = 50_000.0


_A = 6378137.0  # WGS84 semi-major axis, m
_F = 1.0 / 298.257223563  # WGS84 flattening
_E2 = _F * (2.0 - _F)  # first eccentricity squared
# Fixed-point steps of the geodetic latitude from ECEF (Bowring's iteration). Each one
# shrinks the error by about e^2 h / a; for points within metres of the ellipsoid, as a
# tangent-plane field's are (50 km out the plane is 200 m up), three reach float precision.
_LAT_STEPS = 4


def _ecef(lat_deg: FloatArray, lon_deg: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Geodetic (degrees, on the ellipsoid: h = 0) -> ECEF x, y, z metres."""
    phi, lam = np.radians(lat_deg), np.radians(lon_deg)
    s = np.sin(phi)
    n = _A / np.sqrt(1.0 - _E2 * s * s)
    c = np.cos(phi)
    return n * c * np.cos(lam), n * c * np.sin(lam), n * (1.0 - _E2) * s


def _geodetic(x: FloatArray, y: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray]:
    """ECEF metres -> geodetic latitude, longitude in degrees (the height is dropped)."""
    p = np.hypot(x, y)
    phi = np.arctan2(z, p * (1.0 - _E2))
    for _ in range(_LAT_STEPS):
        s = np.sin(phi)
        n = _A / np.sqrt(1.0 - _E2 * s * s)
        phi = np.arctan2(z + _E2 * n * s, p)
    return np.degrees(phi), np.degrees(np.arctan2(y, x))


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
    def _frame(self) -> tuple[FloatArray, FloatArray]:
        """The tangent plane at the south-west corner: its ECEF origin (3,) and the rotation
        (3, 3) whose rows are the east, north and up unit vectors in ECEF."""
        origin = np.array(_ecef(np.array(self.sw_lat), np.array(self.sw_lon)), dtype=np.float64)
        phi, lam = math.radians(self.sw_lat), math.radians(self.sw_lon)
        sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
        rot = np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])
        return origin, rot

    @cached_property
    def projector(self) -> GeoProjector:
        """This field's conversions for one point at a time, in plain floats."""
        return GeoProjector(self.sw_lat, self.sw_lon)

    @cached_property
    def lengths(self) -> tuple[float, float]:
        """(L1, L2) in metres: east extent along the south edge, north extent along the west edge."""
        e = self.to_local(self.sw_lat, self.ne_lon)[0]
        n = self.to_local(self.ne_lat, self.sw_lon)[1]
        return float(e), float(n)

    def to_local(self, lat: ArrayLike, lon: ArrayLike) -> FloatArray:
        """GPS positions -> (..., 2) east/north metres from the south-west corner."""
        lat_a, lon_a = np.broadcast_arrays(np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64))
        origin, rot = self._frame
        x, y, z = _ecef(lat_a, lon_a)
        d = np.stack([x - origin[0], y - origin[1], z - origin[2]], axis=-1)  # (..., 3)
        return d @ rot[:2].T

    def to_geodetic(self, xy: ArrayLike) -> FloatArray:
        """(..., 2) east/north metres -> (..., 2) latitude/longitude in degrees.

        The point of the tangent plane (up = 0) straight below or above which the answer
        lies, as pymap3d's ``enu2geodetic`` with up 0 gives it.
        """
        xy_a = np.asarray(xy, dtype=np.float64)
        origin, rot = self._frame
        ecef = origin + xy_a @ rot[:2]  # (..., 3)
        lat, lon = _geodetic(ecef[..., 0], ecef[..., 1], ecef[..., 2])
        return np.stack([lat, lon], axis=-1)

    def contains(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """Which of (..., 2) local points lie inside the box (edges included)."""
        xy_a = np.asarray(xy, dtype=np.float64)
        L = np.asarray(self.lengths)
        return np.all((xy_a >= 0.0) & (xy_a <= L), axis=-1)


class GeoProjector:
    """GPS <-> east/north metres on the tangent plane at an origin, as ``Field.to_local`` and
    ``Field.to_geodetic`` compute them (the WGS84 ellipsoid), for one point at a time in
    plain floats.

    A rover converts its own fix every control tick and places every peer heartbeat with it;
    through numpy a single point costs tens of microseconds in array set-up, and more on a
    node where dozens of daemons share a core and each call starts cold. The same formulas in
    plain floats cost a few microseconds.
    """

    _A = _A
    _E2 = _E2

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

    def to_geodetic(self, east: float, north: float) -> tuple[float, float]:
        """(lat, lon) degrees of the tangent-plane point (east, north) metres (up 0), by the
        same ECEF step and Bowring iteration as ``Field.to_geodetic``."""
        sp, cp, sl, cl = self._sin_phi, self._cos_phi, self._sin_lam, self._cos_lam
        x = self._origin[0] - sl * east - sp * cl * north
        y = self._origin[1] + cl * east - sp * sl * north
        z = self._origin[2] + cp * north
        p = math.hypot(x, y)
        phi = math.atan2(z, p * (1.0 - self._E2))
        for _ in range(_LAT_STEPS):
            s = math.sin(phi)
            n = self._A / math.sqrt(1.0 - self._E2 * s * s)
            phi = math.atan2(z + self._E2 * n * s, p)
        return math.degrees(phi), math.degrees(math.atan2(y, x))
