"""
The acceptance targets of a sweep, as data: a successful run, and what the trials must show.

**Success** of a run: converged (the truth-based range-error norm enters the threshold, 5 cm,
and stays there to the end of the run) early enough to have stayed inside for at least the last
:data:`SETTLED_FRACTION` of the run (30 s of 120 s: a run that slips back in just before the end
has not settled), and the steady RMS (second half of the run) is at most
:data:`SUCCESS_RMS_BOUND` (5 cm; ``--rms-bound``).

**Targets** over the trials (:data:`TARGETS`, the target table of ``summary.md`` and the
``requirements`` of ``sweep.json``): each a :class:`Target` on one figure of the per-controller
summary (:meth:`formation_keeper.sweep.table.SweepTable.summary`), or on the ratio of one
controller's figure to another's. :meth:`~formation_keeper.sweep.table.SweepTable.requirements`
evaluates them; nothing else holds their numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
import operator
from typing import Callable

#: Largest steady RMS range error of a successful run, m.
SUCCESS_RMS_BOUND = 0.05
#: A successful run has been inside the threshold for at least this fraction of it (the end).
SETTLED_FRACTION = 0.25

#: The comparisons a target may make, figure against bound.
COMPARISONS: dict[str, Callable[[float, float], bool]] = {
    '>=': operator.ge, '<=': operator.le, '>': operator.gt, '<': operator.lt}


@dataclass(frozen=True)
class Target:
    """
    One acceptance target: ``figure <comparison> bound``.

    The figure is ``metric`` (a key of a summary row) of ``controller``; with ``versus``, it is
    that divided by the same metric of ``versus``, and the measured text adds the median over
    the trials of the paired ratio of convergence times. ``unit`` is how the metric is shown:
    ``'%'`` for a fraction (in per cent), else a suffix (``'s'``). A target whose controllers
    are not both in the sweep is left out.
    """

    name: str
    description: str
    controller: str
    metric: str
    comparison: str
    bound: float
    versus: str | None = None
    unit: str = ''

    def __post_init__(self) -> None:
        if self.comparison not in COMPARISONS:
            raise ValueError(f'target {self.name}: comparison {self.comparison!r} is not one of '
                             + ', '.join(COMPARISONS))

    def met(self, figure: float) -> bool:
        """Whether ``figure`` meets the target (NaN never does)."""
        return bool(COMPARISONS[self.comparison](figure, self.bound))


#: The supervisor's targets, in the order of the target table (the speed-up over extremum
#: seeking is extremum seeking's median convergence time over the supervisor's).
TARGETS: tuple[Target, ...] = (
    Target('success_rate', 'supervisor success rate >= 99 %',
           controller='supervisor', metric='success_rate', comparison='>=', bound=0.99,
           unit='%'),
    Target('convergence_vs_oracle', "supervisor median convergence <= 3x the oracle's",
           controller='supervisor', metric='median_convergence_all_s', comparison='<=',
           bound=3.0, versus='oracle', unit='s'),
    Target('speedup_vs_extremum_seeking',
           'supervisor >= 10x faster than extremum seeking (medians)',
           controller='extremum_seeking', metric='median_convergence_all_s', comparison='>=',
           bound=10.0, versus='supervisor', unit='s'),
)
