"""
The types every controller and every consumer of one share: a leaf module (no package imports).

* :class:`Status` — the status of a control tick, one enum for the core, the nodes, the input
  log, ``replay`` and the baselines (docs/algorithm.md Secs. 9.7-9.8 and 9.10: waiting, running,
  stale, time reset, disabled);
* :class:`Verdict` — what became of one range sample;
* :class:`Command` — the output of one control tick;
* :class:`Controller` — what the simulator and the tools need of a controller (the supervisor
  and the baselines).

Both enums are string enums: a status compares equal to its name (``Status.OK == 'ok'``) and
prints as it, so logs, YAML and JSON keep the plain words. Their integer codes (for the
``~/state`` array and the input log) live here too, and nowhere else.
"""

from __future__ import annotations

from enum import StrEnum
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class Status(StrEnum):
    """The status of one control tick."""

    WAITING = 'waiting'        # not every link has delivered a valid range yet
    OK = 'ok'                  # control running
    STALE = 'stale'            # a link is older than stale_timeout: zero, integrators frozen
    TIME_RESET = 'time_reset'  # time went backwards: state reset
    DISABLED = 'disabled'      # stopped by request (~/enable, lifecycle): zero, frozen

    @property
    def code(self) -> int:
        """The integer code of this status in the ``~/state`` array and the input log."""
        return _STATUS_CODES[self]

    @classmethod
    def code_of(cls, status: str) -> int:
        """The code of ``status`` (a :class:`Status` or its name); -1 for anything else."""
        return _STATUS_CODES.get(status, -1)

    @classmethod
    def from_code(cls, code: int) -> str:
        """The status of an integer code; ``'unknown'`` for a code no status has."""
        return _STATUS_BY_CODE.get(code, 'unknown')


_STATUS_CODES: dict[str, int] = {Status.WAITING: 0, Status.OK: 1, Status.STALE: 2,
                                 Status.TIME_RESET: 3, Status.DISABLED: 4}
_STATUS_BY_CODE: dict[int, str] = {v: Status(k) for k, v in _STATUS_CODES.items()}


class Verdict(StrEnum):
    """What became of one range sample offered to a controller."""

    ACCEPTED = 'accepted'          # now the held range of its link
    GATED = 'gated'                # an outlier (UWB non-line-of-sight): rejected and counted
    INVALID = 'invalid'            # NaN, Inf, or outside [min_range, max_range]
    OUT_OF_ORDER = 'out_of_order'  # older than the link's last sample (by time or stamp)


class Command(NamedTuple):
    """The output of one control tick (a named tuple: built at every tick, it must be cheap)."""

    t: float
    velocity: FloatArray
    status: str
    switched: bool = False
    saturated: bool = False
    #: The base command ``(linear.x, linear.y, angular.z)`` when it is not ``velocity``
    #: itself (a unicycle base, formation_keeper.core.drive); None: ``(vx, vy, 0)``.
    twist: tuple[float, float, float] | None = None

    def base_twist(self) -> tuple[float, float, float]:
        """The command for the base: ``(linear.x, linear.y, angular.z)``."""
        if self.twist is not None:
            return self.twist
        return float(self.velocity[0]), float(self.velocity[1]), 0.0


class Controller(Protocol):
    """What the simulator needs of a controller (the supervisor and the baselines)."""

    def add_range(self, link: int, t: float, value: float) -> str:
        """Offer one range sample; return its :class:`Verdict`."""

    def update(self, t: float, ranges: FloatArray | None = None) -> Command:
        """One control tick."""
