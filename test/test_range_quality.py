"""
Range quality and calibration (docs/algorithm.md Sec. 9.10): ``range_offsets``,
``range_scales`` and the variance a range arrives with, in the core and in a closed loop.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from formation_keeper.core.config import ScenarioFile, SupervisorConfig
from formation_keeper.core.errors import ConfigError
from formation_keeper.core.gate import RangeGate
from formation_keeper.core.links import RangeLinks
from formation_keeper.core.simulate import simulate
from formation_keeper.core.types import Verdict

ROOT = Path(__file__).resolve().parents[1]
GOOD = {'neighbor_names': ['a', 'b', 'c'], 'desired_distances': [2.8284, 2.8284, 5.4641],
        'nominal_neighbor_positions': [0.0, 0.0, 4.0, 0.0, 2.0, 3.4641]}


@pytest.mark.parametrize('change, parameter, words', [
    ({'range_offsets': [0.1, 0.2]}, 'range_offsets', 'expected 3 values'),
    ({'range_scales': [1.0, 1.0, 1.0, 1.0]}, 'range_scales', 'expected 3 values'),
    ({'range_scales': [1.0, 0.0, 1.0]}, 'range_scales', 'positive'),
    ({'range_scales': [1.0, -1.01, 1.0]}, 'range_scales', 'positive'),
    ({'range_offsets': [0.1, math.nan, 0.0]}, 'range_offsets', 'finite'),
    ({'range_scales': [1.0, math.inf, 1.0]}, 'range_scales', 'finite'),
    ({'range_offsets': [0.1, 'x', 0.0]}, 'range_offsets', 'list of numbers'),
])
def test_calibration_parameters_are_validated(change: dict, parameter: str,
                                              words: str) -> None:
    """One value per link or none; finite; positive scales: else ConfigError by name."""
    with pytest.raises(ConfigError) as info:
        SupervisorConfig.from_params({**GOOD, **change})
    assert info.value.parameter == parameter
    assert words in str(info.value)
    cfg = SupervisorConfig.from_params({**GOOD, 'range_offsets': [0.1, 0.0, -0.2],
                                        'range_scales': [1.0, 0.99, 1.02]})
    assert cfg.range_offsets == (0.1, 0.0, -0.2) and cfg.range_scales == (1.0, 0.99, 1.02)


def _links(offsets: tuple[float, ...] = (), scales: tuple[float, ...] = (),
           gate: bool = True) -> RangeLinks:
    return RangeLinks([3.0, 4.0], 0.05, 200.0,
                      [RangeGate(enabled=gate) for _ in range(2)], offsets, scales)


def test_offsets_are_subtracted_then_scales_multiply() -> None:
    """Range = (raw - offset) * scale, per link; the bounds apply to the corrected range."""
    links = _links((0.25, -0.1), (1.0, 0.98))
    assert links.offer(0, 0.0, 3.25) == Verdict.ACCEPTED
    assert links.offer(1, 0.0, 4.0) == Verdict.ACCEPTED
    assert links.stats[0].held == 3.0
    assert links.stats[1].held == pytest.approx((4.0 + 0.1) * 0.98, abs=1e-15)
    # A raw 0.28 m is 0.03 m once corrected: below min_range (0.05 m), invalid.
    assert links.offer(0, 0.02, 0.28) == Verdict.INVALID
    # Offsets only, or scales only: the other is the identity.
    only = _links(scales=(2.0, 1.0))
    only.offer(0, 0.0, 1.5)
    assert only.stats[0].held == 3.0
    # All-zero offsets and unit scales change nothing, to the bit.
    plain, unit = _links(), _links((0.0, 0.0), (1.0, 1.0))
    for t, y in ((0.0, 3.1234567), (0.02, 3.1334567)):
        plain.offer(0, t, y)
        unit.offer(0, t, y)
    assert plain.stats[0].held == unit.stats[0].held


def test_a_reported_variance_floors_the_gate_scale() -> None:
    """A residual beyond gate_floor is accepted when the sample's own sigma allows it."""
    for sigma, expected in ((0.0, None), (0.1, 3.5)):
        gate = RangeGate()
        for k in range(5):
            assert gate.offer(0.02 * k, 3.0) == 3.0      # a flat track: scale stays 0
        assert gate.scale == 0.0
        # The residual 0.5 m exceeds floor 0.3 + 5 * 0 + 2 m/s * 0.02 s, not 0.3 + 5 * 0.1.
        assert gate.width(0.1, sigma) == pytest.approx(0.3 + 5 * sigma + 2.0 * 0.02)
        assert gate.offer(0.1, 3.5, sigma) == expected


def test_bad_variance_is_counted_and_taken_as_unknown() -> None:
    """Negative, NaN and infinite variances are counted; the sample is still used."""
    links = _links()
    for k, var in enumerate((-0.01, math.nan, math.inf, 0.0, 0.0025)):
        assert links.offer(0, 0.02 * k, 3.0, 0.0, var) == Verdict.ACCEPTED
        assert links.stats[0].sigma == (0.05 if var == 0.0025 else 0.0)
    assert links.stats[0].bad_variance == 3
    assert links.stats[1].bad_variance == 0
    # The scale corrects the reported noise too (sigma of the corrected range).
    scaled = _links(scales=(2.0, 1.0))
    scaled.offer(0, 0.0, 1.5, 0.0, 0.01)
    assert scaled.stats[0].sigma == pytest.approx(0.2)


def test_error_covariance_takes_the_reported_noise_when_larger() -> None:
    """Once every link has a sample period, the reported sigma stands in for a smaller scale."""
    links = _links()
    for k in range(3):
        for link, y in ((0, 3.0), (1, 4.0)):
            links.offer(link, 0.02 * k, y, 0.0, 0.01)   # sigma 0.1 m, a residual scale of 0
    cov = links.error_covariance()
    assert cov is not None     # without the variance: None (no residual scale yet)
    assert np.allclose(cov, np.diag([4 * (0.1 * 3.0) ** 2, 4 * (0.1 * 4.0) ** 2]))
    assert _links().error_covariance() is None


def test_a_biased_link_is_corrected_by_its_offset_in_closed_loop() -> None:
    """
    Headless closed loop: a link biased by 0.3 m (the simulator's range_bias) puts agent 0
    off its place; with the matching range_offsets the steady error is the unbiased one.
    """
    f = ScenarioFile.load(ROOT / 'config' / 'default.yaml')
    scn, cfg = f.scenario, f.supervisor
    bias = (0.3, -0.15, 0.0)

    def steady(range_bias: tuple[float, ...], **calibration: tuple[float, ...]) -> float:
        result = simulate(dataclasses.replace(scn, range_bias=range_bias),
                          dataclasses.replace(cfg, **calibration), 60.0)
        return float(result.metrics['steady_rms_range_error_m'])

    unbiased = steady(())
    biased = steady(bias)
    corrected = steady(bias, range_offsets=bias)
    assert biased > 0.2 > 10 * unbiased, (biased, unbiased)
    assert corrected == pytest.approx(unbiased, rel=0.05, abs=1e-3), (corrected, unbiased)
    # The identity calibration leaves the run bit for bit as it was.
    assert steady((), range_offsets=(0.0,) * 3, range_scales=(1.0,) * 3) == unbiased
