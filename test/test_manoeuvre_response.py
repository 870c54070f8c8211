"""The onsets of a formation's manoeuvres (core/path.py) and a run's response to them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_keeper.core.metrics import manoeuvre_response, RECOVERY_RADIUS
from formation_keeper.core.path import FormationPath, PiecewiseVelocity

STEP = math.pi / 4


def test_onsets_are_where_a_straight_line_or_a_stop_is_left() -> None:
    steps = FormationPath([(9.0, 0.3, 0.0), (1.0, 0.3, STEP), (9.0, 0.3, 0.0),
                           (1.0, 0.3, -STEP)], heading=0.5, repeat=True)
    assert steps.onsets(60.0) == pytest.approx([9.0, 19.0, 29.0, 39.0, 49.0, 59.0])
    stop_go = FormationPath([(10.0, 0.4, 0.0), (3.0, 0.0, 0.0)], repeat=True)
    # Each stop and each go, the go of a period following the stop of the one before.
    assert stop_go.onsets(40.0) == pytest.approx([10.0, 13.0, 23.0, 26.0, 36.0, 39.0])
    assert FormationPath([(120.0, 0.3, 0.01)]).onsets(120.0).size == 0      # an arc
    # Leaving a turn is no onset; a 0 s segment in the middle never applies, a last one does.
    quarter = FormationPath([(15.7, 0.5, 0.1), (0.0, 0.5, 0.0)])
    assert quarter.onsets(100.0).size == 0
    turn_then = FormationPath([(10.0, 0.5, 0.0), (0.0, 2.0, 0.0), (5.0, 0.5, 0.0),
                               (0.0, 0.5, 0.2)])
    assert turn_then.onsets(100.0) == pytest.approx([15.0])
    assert PiecewiseVelocity([0.3, 0.2], [(30.0, -0.2, 0.3), (40.0, -0.2, 0.3)]).onsets(
        120.0) == pytest.approx([30.0])
    assert PiecewiseVelocity([0.3, 0.2]).onsets(120.0).size == 0


def _series() -> tuple[np.ndarray, np.ndarray]:
    """
    A run sampled every 0.01 s: from 1 m down to 0.01 m, first under 5 cm at 5 s; a 0.3 m bump
    after the onset at 20 s (above 10 cm from 21 s, back under at 25 s), a 0.15 m bump after the
    one at 50 s (back under at 52.5 s), a 8 cm ripple after the one at 70 s.
    """
    t = np.round(np.arange(0.0, 100.0 + 1e-9, 0.01), 2)
    knots = [(0.0, 1.0), (5.0, 0.05), (10.0, 0.01), (20.0, 0.01), (21.0, 0.1), (22.0, 0.3),
             (25.0, 0.1), (26.0, 0.01), (50.0, 0.01), (51.0, 0.15), (52.5, 0.1), (53.0, 0.01),
             (70.0, 0.01), (71.0, 0.08), (72.0, 0.01), (100.0, 0.01)]
    err = np.interp(t, [k[0] for k in knots], [k[1] for k in knots])
    return t, err


def test_peak_and_recovery_on_a_known_series() -> None:
    t, err = _series()
    # The onset at 3 s comes before the first reach (5 s): it does not count.
    out = manoeuvre_response(t, err, np.array([3.0, 20.0, 50.0, 70.0]))
    assert out['manoeuvres_counted'] == 3
    assert out['peak_after_manoeuvre_m'] == pytest.approx(0.3)
    # Above 10 cm from 21 s, back at 25 s: 5 s after the onset at 20 s (50 s: 2.5 s).
    assert out['recovery_time_s'] == pytest.approx(5.0)
    only_late = manoeuvre_response(t, err, np.array([50.0, 70.0]))
    assert only_late['peak_after_manoeuvre_m'] == pytest.approx(0.15)
    assert only_late['recovery_time_s'] == pytest.approx(2.5)
    # A ripple inside 10 cm recovers at once.
    ripple = manoeuvre_response(t, err, np.array([70.0]))
    assert ripple['peak_after_manoeuvre_m'] == pytest.approx(0.08)
    assert ripple['recovery_time_s'] == 0.0
    assert RECOVERY_RADIUS == 0.10


def test_windows_end_at_the_next_onset_and_recovery_may_run_past_it() -> None:
    t, err = _series()
    # The window of 20 s ends at 22 s, before the peak: the peak then belongs to 22 s's window;
    # the return under 10 cm (25 s) is still counted from 20 s.
    out = manoeuvre_response(t, err, np.array([20.0, 22.0]))
    assert out['peak_after_manoeuvre_m'] == pytest.approx(0.3)
    assert out['recovery_time_s'] == pytest.approx(5.0)
    assert out['manoeuvres_counted'] == 2


def test_never_back_is_inf_unless_the_end_cuts_it_and_no_onset_is_none() -> None:
    t, err = _series()
    cut = t <= 23.0
    # Still above 10 cm when the run ends: an earlier onset never came back (inf), the last
    # one's return was cut short by the end (censored: left out).
    out = manoeuvre_response(t[cut], err[cut], np.array([20.0, 22.5]))
    assert math.isinf(out['recovery_time_s']) and out['manoeuvres_counted'] == 2
    censored = manoeuvre_response(t[cut], err[cut], np.array([20.0]))
    assert censored['recovery_time_s'] is None
    assert censored['peak_after_manoeuvre_m'] == pytest.approx(err[cut][t[cut] >= 20.0].max())
    early = manoeuvre_response(t[cut], err[cut], np.array([15.0, 20.0]))
    assert early['recovery_time_s'] == 0.0     # 15 s's window stays inside 10 cm
    assert manoeuvre_response(t, err, np.array([])) == {
        'manoeuvres_counted': 0, 'peak_after_manoeuvre_m': None, 'recovery_time_s': None}
    never = manoeuvre_response(t, err + 1.0, np.array([20.0]))
    assert never['peak_after_manoeuvre_m'] is None
    assert manoeuvre_response(t, err, np.array([20.0]), threshold=0.005)[
        'manoeuvres_counted'] == 0
