"""
Range noise models for the simulator: the kinds of error UWB ranging shows.

A measured range is ``y = ||x_i - x_0|| + bias_i + gauss + uniform + outlier`` or lost:

* Gaussian, standard deviation ``noise_std`` (UWB line of sight: about 5 cm);
* bounded uniform in ``[-noise_bound, noise_bound]`` (the paper's assumption, eq. 3);
* a constant per-link bias (antenna orientation: 15-50 cm);
* NLOS outliers: with probability ``outlier_rate`` a positive excess uniform in
  ``[outlier_min, outlier_max]``;
* dropouts: with probability ``dropout_rate`` the sample is lost (NaN).

Miss-alignment (eq. 5) is not noise: it comes from desired distances that no point satisfies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class NoiseModel:
    """Parameters of the range noise of every link."""

    std: float = 0.0
    bound: float = 0.0
    outlier_rate: float = 0.0
    outlier_min: float = 0.5
    outlier_max: float = 3.0
    dropout_rate: float = 0.0
    bias: tuple[float, ...] = ()

    def corrupt(self, true_ranges: FloatArray, links: NDArray[np.int64],
                rng: np.random.Generator) -> FloatArray:
        """
        Corrupt ``true_ranges`` (one per sample, of link ``links[i]``); lost samples are NaN.

        Vectorised: draws every random number of the batch at once, in a fixed order, so a
        seed gives the same stream whatever the batch size of later calls.
        """
        count = true_ranges.shape[0]
        draws = rng.random((count, 5))
        y = true_ranges.astype(float).copy()
        if self.bias:
            y += np.asarray(self.bias)[links]
        if self.std > 0.0:
            # Box-Muller from two uniforms keeps the stream layout fixed.
            u1 = np.maximum(draws[:, 0], 1e-300)
            y += self.std * np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * draws[:, 1])
        if self.bound > 0.0:
            y += self.bound * (2.0 * draws[:, 2] - 1.0)
        if self.outlier_rate > 0.0:
            # Given a hit, draws[:, 3] / rate is uniform on [0, 1): it sets the magnitude.
            hit = draws[:, 3] < self.outlier_rate
            frac = draws[:, 3] / self.outlier_rate
            y = np.where(hit, y + self.outlier_min + (self.outlier_max - self.outlier_min)
                         * frac, y)
        if self.dropout_rate > 0.0:
            y = np.where(draws[:, 4] < self.dropout_rate, np.nan, y)
        return y
