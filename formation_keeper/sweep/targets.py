"""
The acceptance targets of a sweep, as data: what counts as a successful run.

**Success** of a run: converged (the truth-based range-error norm enters the threshold, 5 cm,
and stays there to the end of the run) early enough to have stayed inside for at least the last
:data:`SETTLED_FRACTION` of the run (30 s of 120 s: a run that slips back in just before the end
has not settled), and the steady RMS (second half of the run) is at most
:data:`SUCCESS_RMS_BOUND` (5 cm; ``--rms-bound``).
"""

from __future__ import annotations

#: Largest steady RMS range error of a successful run, m.
SUCCESS_RMS_BOUND = 0.05
#: A successful run has been inside the threshold for at least this fraction of it (the end).
SETTLED_FRACTION = 0.25
