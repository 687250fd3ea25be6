"""A message's coefficients (c_k, phi_k): a sequence of floats over the float64 array they are.

c_k are arrays where they are made and where they are used: a rover's own becomes its
heartbeat, a teammate's goes into team fusion. A STATE carries 256 of them and arrives from
every peer twice a second, so the message holds the array itself (read-only) and shows it as
floats only when asked, instead of building 256 Python floats and a tuple of them for each
datagram and freeing them when the next one replaces it.

A ``Coefficients`` equals, and hashes as, the tuple of the same floats, so messages made from
tuples and messages read off the wire compare as ever.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any, overload

import numpy as np
from numpy.typing import NDArray

__all__ = ["Coefficients", "coefficient_array"]


class Coefficients(Sequence[float]):
    """Read-only coefficients as floats, row-major; ``array`` is their flat float64 array."""

    __slots__ = ("array",)

    array: NDArray[np.float64]

    def __init__(self, array: NDArray[np.float64]) -> None:
        """Hold ``array`` (flat float64, never written again: it is shared, not copied)."""
        array.flags.writeable = False
        self.array = array

    @classmethod
    def of(cls, values: NDArray[np.float64]) -> Coefficients:
        """The coefficients ``values`` (any shape, read row-major), from a copy of them."""
        return cls(np.array(values, dtype=np.float64).ravel())

    def __len__(self) -> int:
        return int(self.array.shape[0])

    @overload
    def __getitem__(self, i: int) -> float: ...
    @overload
    def __getitem__(self, i: slice) -> tuple[float, ...]: ...
    def __getitem__(self, i: int | slice) -> float | tuple[float, ...]:
        if isinstance(i, slice):
            return self.floats()[i]
        return float(self.array[i])

    def __iter__(self) -> Iterator[float]:
        return iter(self.floats())

    def floats(self) -> tuple[float, ...]:
        """The plain tuple of the same floats."""
        values: list[float] = self.array.tolist()
        return tuple(values)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Coefficients):
            return bool(self.array.shape == other.array.shape and np.equal(self.array, other.array).all())
        if isinstance(other, tuple):
            return self.floats() == other
        return NotImplemented

    def __hash__(self) -> int:
        return hash(self.floats())

    def __repr__(self) -> str:
        return f"Coefficients({self.floats()!r})"

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> NDArray[Any]:
        """numpy reads the array itself (``np.asarray(ck)``), not 256 floats one by one."""
        if dtype is None and not copy:
            return self.array
        return np.array(self.array, dtype=dtype, copy=True)

    def __reduce__(self) -> tuple[Any, ...]:
        return (Coefficients, (self.array,))  # read-only: shared by a copy, written out by pickle

    def __deepcopy__(self, memo: dict[int, Any]) -> Coefficients:
        return self  # read-only: a copy would be the same values


def coefficient_array(values: Sequence[float]) -> NDArray[np.float64]:
    """``values`` as a float64 array: the one they are (read-only) when they are
    ``Coefficients``, else converted."""
    if isinstance(values, Coefficients):
        return values.array
    return np.asarray(values, dtype=np.float64)
