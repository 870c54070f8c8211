r"""
A bank of extended Kalman filters with certainty-equivalence control: the model-based baseline.

Knows what the supervisor knows and nothing of the truth: the ranges, the desired distances
``d_i``, the nominal shape ``s_i`` (formation frame), the heading prior (``nominal_heading``,
``heading_uncertainty``), ``target_side``, ``max_speed``, the range validity limits -- and its
own commands. It is built from the :class:`SupervisorConfig` alone. Of the formation's motion it
knows only the model below: a velocity that may turn, change or stop (never the path itself).

**Model** (formation frame). The state of one filter is ``x = [q, theta, w, omega]``: agent 0's
position ``q`` relative to the formation's reference, the heading ``theta`` of agent 0's command
frame relative to the formation frame, the formation velocity ``w`` and its turn rate
``omega``:

.. math::

    \dot q = R(\theta) u_0 - w, \qquad \dot\theta = 0, \qquad \dot w = \omega J w, \qquad
    \dot\omega = 0, \qquad y_i = \lVert s_i - q \rVert + \nu_i,

with white process noise on each (:attr:`EkfTuning.position_noise`, ``heading_noise``,
``velocity_noise``, ``turn_rate_noise``; ``J`` the quarter turn). With ``omega = 0`` and no
process noise it is the paper's constant formation velocity (eq. 1), which the first version
modelled alone (:data:`CONSTANT_VELOCITY_TUNING`); the rest is the *manoeuvre model* below. The
command ``u_0`` is held between control ticks, as the simulator and a real base do; over a gap
``dt`` the prediction is ``q += dt (R(theta) u_0 - w)`` (exact for a given ``theta`` and a
constant ``w``), then ``w`` turns by ``omega dt``; only the covariance is linearised (``F = I +
dt dF``, the rotation and ``d(w)/d(omega) = dt J w`` in the velocity rows). Every range sample
is used when it arrives: predict to its time with the held command, then one scalar update
with ``h = (q - s_i)^T / ||q - s_i||`` (``P -= P h^T h P / S``, symmetrised at every tick).

**The manoeuvre model** (beyond the paper: formations that turn, stop and go, as the sweep's
``--manoeuvres`` draws them). Three parts, each for what the others cannot follow:

* *a constant turn of the velocity* (``omega``, initial sigma :attr:`EkfTuning.turn_rate_sigma`
  0.05 rad/s, noise ``turn_rate_noise`` 1e-5 rad^2/s^3, ``|omega| <= max_turn_rate``): an arc
  of a translating formation is then exact;
* *process noise on the heading and the velocity* (``heading_noise`` 1e-3 rad^2/s,
  ``velocity_noise`` 1e-4 m^2/s^3): a rotating formation turns ``theta`` (agent 0's frame
  against the turning formation's) and a heading step or a stop changes ``w`` at once, which no
  smooth model follows;
* *manoeuvre detection*: the normalised innovation squared ``nu^2 / S`` of the filter in
  control (each capped at 25, the gate's 5 sigma), averaged over
  :attr:`EkfTuning.manoeuvre_samples` (30) samples, above :attr:`EkfTuning.manoeuvre_nis` (6)
  times its running median (multiplicative steps of ``dt / manoeuvre_calm_time``, 2 s; at
  least :attr:`EkfTuning.manoeuvre_floor`, 0.02) raises the velocity noise of every filter to
  :attr:`EkfTuning.manoeuvre_velocity_noise` (0.1 m^2/s^3) until ``manoeuvre_hold`` (1 s)
  after the last such sample: the velocity estimate then follows a step within a few tenths of
  a second.

Chosen by measurement on the sweep's trials (``make_trials(..., manoeuvres=(class,))``, seed 0,
all five dimensions varied, six trials per class and 20 straight ones, 120 s; median steady RMS
range error in cm, success in per cent; for steps and stop-and-go the median peak after a
manoeuvre, cm):

==================================  ========  ========  =========  ==========  ==========
model                               straight  arc       rotating   steps       stop_go
==================================  ========  ========  =========  ==========  ==========
constant velocity (the first)       0.36 100  79.1 0    58.2 0     42.8 (70)   41.8 (93)
velocity noise 1e-4, heading 1e-3   1.01 100  1.83 67   1.20 67    8.2 (20)    19.8 (39)
velocity noise 1e-2                 1.55 67   1.53 67   5.77 0     3.1 (10)    6.2 (20)
constant turn alone                 0.71 100  0.71 100  1.85 67    46.2 (123)  49.9 (132)
constant turn + noise + detection   1.03 100  1.03 100  1.23 67    7.0 (21)    8.9 (27)
==================================  ========  ========  =========  ==========  ==========

(The straight column of the first and last rows is over 20 trials, the rest over 6;
``benchmarks/ekf_manoeuvre_model.py`` re-runs the table.) A
velocity noise high enough for the steps lets the range noise through on the straight runs;
the turn rate alone is exact on arcs but turns a heading step into a spurious turn that lasts
(peaks over 1 m); detection with a threshold of 3-4 times the median raised false alarms on
the noisiest straight runs (90 % success), with 8 it missed more stops (11.7 cm). The last row
is :data:`DEFAULT_TUNING`: on the straight runs it costs 0.7 cm of steady RMS against the
constant-velocity model (1.03 against 0.36 cm; success and convergence unchanged); on the
manoeuvres its steady RMS is 4.7-77 times lower, its peaks after a manoeuvre 3.3 times.

**Measurement noise**: a fixed ``sigma`` = 0.1 m (:attr:`EkfTuning.range_sigma`, the top of the
0-10 cm the sweep draws). With the model exact and the process noise small the filter is nearly
a recursive least-squares fit, so over-stating ``sigma`` costs little (without noise: 0.02 mm
steady RMS; under-stating it would pass noise). An online estimate is
available (``noise_time > 0``: a running median of the innovations of the filter in control,
``sigma^2 = (median / 0.6745)^2 - h P h^T``, multiplicative steps of ``dt / noise_time``) and
is not the default: it finds the noise (4.7 cm for 5 cm) and makes the noise-free tail fast,
but on the 100-trial sweep (below, gain 1/s) it moved the median convergence time from 10.9 to
12.0 s and the p95 steady RMS from 0.72 to 1.01 cm, with 12 trials slower by 12-44 s: a
``sigma`` below 0.1 m while the filters are still badly linearised makes them over-confident,
and the biased fit then inflates the estimate and slows its own correction. (A mean-square
estimate instead of the median let 20 % NLOS outliers inflate ``sigma`` and the gate with it;
that run never converged.)

**The bank** handles what one EKF cannot: a heading unknown on the whole circle and, for
``n = 2``, the mirror ambiguity of the position. Measured on ``config/default.yaml``: one filter
with the bank's heading variance started 0.5-3.1 rad off the true heading converged after
13-66 s (6 s when started right); one filter whose variance covers the circle (``sigma = pi``)
converged in 6 s from most headings but took 8.5-35 s from those 1.2-2.5 rad off its start; the
bank takes 5.7-6.2 s from all 24 headings tried. Once every link has delivered a valid range,
``q`` is trilaterated from the latest ranges (agent 0 has not moved: its command is zero until
then); ``n >= 3`` non-co-linear neighbours fix ``q``, so no mirror hypothesis is needed; ``n =
2`` gives two mirror points and both are kept. Each position is combined with the headings of
the prior, at most :attr:`EkfTuning.heading_spacing` apart (the full circle -- a half-width
within :data:`FULL_CIRCLE_TOLERANCE` of pi, like the file's 3.14159 -- gives 12 headings 30
degrees apart from ``nominal_heading``; a partial interval gets centred cells, like the
supervisor's heading cover), ``w = 0`` and a diagonal covariance (``position_sigma``, half the
heading spacing, ``velocity_sigma``). All filters see the same samples; each accumulates its
log-likelihood ``-(nu^2 / S + log S) / 2``. Filters more than :attr:`EkfTuning.prune` below the
best are dropped (a few near-identical ones stay: 1-6 at the end of the runs measured); control
passes to another filter only when it leads by :attr:`EkfTuning.switch_margin` (hysteresis
between twins). Every filter's ``|w|`` is kept within ``max_speed`` (a formation faster than
agent 0 cannot be followed): without it, an ``n = 2`` run locked onto a hypothesis of a
formation fleeing at 3.9 m/s, chased at full speed (a steady RMS range error of 248 m).

**Robustness**: a sample whose innovation exceeds ``gate sqrt(S) + gate_floor`` (5 sigma +
0.3 m, the supervisor's gate defaults) does not update a filter and costs it the
log-likelihood of the gate's edge (so a wrong filter cannot hide behind its gate); after
:attr:`EkfTuning.gate_reset` consecutive rejections on one link by the filter in control the
bank restarts from the latest ranges (a lasting jump is the truth, e.g. a manoeuvre of the
formation), keeping its heading estimate (the grid is turned to contain it and that filter
starts in control) and the held command. Non-finite ranges and ranges outside ``[min_range,
max_range]`` are rejected as ``'invalid'``; time going backwards by more than 1 s restarts it
(``'time_reset'``).

**Control** (certainty equivalence with the filter in control): the target ``q*`` is the
supervisor's nominal target (the least-squares point of the desired distances to the nominal
shape; the ``target_side`` intersection for ``n = 2``) and

.. math::

    u_0 = R(\hat\theta)^T \operatorname{sat}_{v_{max}}\big(\hat w + k (q^* - \hat q)\big),
    \qquad k = 2/s,

zero (``'waiting'``) until the bank exists. ``k`` is the oracle's gain, so the two differ only
by the estimation; with the command held the discrete loop contracts by ``1 - k h`` per tick
(``k h <= 0.2`` at the slowest rate swept, 10 Hz). ``k = 1/s`` had the same success and steady
RMS on the sweep and a median convergence time of 10.9 s instead of 9.2 s.

**Measured** (:data:`DEFAULT_TUNING`). ``config/default.yaml`` (5 cm noise, 50 Hz, 8 m start),
seeds 1-3 and six headings: converged after 5.8-7.3 s with a steady RMS of 0.93-1.04 cm (the
constant-velocity model: 5.8-6.2 s, 0.29-0.40 cm; the supervisor: 12.1-31.0 s, 0.39-0.77 cm);
noise-free 6.1 s, 0.02 mm; a change of the formation's velocity at 30 s (the test's): a peak
of 0.28 m, back inside 5 cm 1.1 s later without a restart (the constant-velocity model:
1.18 m, restarted its bank, inside after 4.0 s); ``n = 2`` (2 cm noise, the test's four
cases): 3.7-4.4 s and 0.40 cm, but 32.6 s in one (heading -2 rad, the target on the right:
the model's freedom keeps the wrong mirror plausible longer; the constant-velocity model
restarted its bank there and took 8.2 s). With the constant-velocity model (figures of
the first version, not re-run): the 100-trial sweep of ``sweep/`` (all five dimensions varied,
seed 0): 100 % success, median convergence 9.2 s (p95 18.1 s; the oracle 8.7 s, median
per-trial ratio 1.04), median steady RMS 0.30 cm (p95 0.72 cm), the supervisor on the same
trials 99 %, 18.9 s, 0.49 cm; 5 % NLOS outliers of 0.5-3 m: 6.3 s, 0.85 cm; 20 %: 23.5 s,
3.7 cm (the supervisor does not converge); ``n = 2`` (2 cm noise): 3.5-8.2 s, 0.13 cm. Cost:
a few batched 6x6 numpy operations per sample over the live filters, 1.2-1.9 s of wall time
per 120 s run at 50 Hz on the loaded 2-core development machine (the supervisor: 0.3-0.5 s).
On the sweep's manoeuvre classes against the other controllers: docs/benchmarks.md, section 4.
Deterministic (no random numbers).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.geometry import g_matrix, nominal_geometry
from formation_keeper.core.types import Command, Status, Verdict

FloatArray = NDArray[np.float64]

#: Dimension of one filter's state ``[qx, qy, theta, wx, wy, omega]``.
STATE_DIM = 6

#: A heading half-width this close to pi, rad, is the full circle (the file's 3.14159 is).
FULL_CIRCLE_TOLERANCE = 1e-4

#: Median of ``|z|`` for a standard normal ``z`` (the median absolute deviation's scale).
MAD_GAUSS = 0.6745

#: Largest multiplicative step of the running median of the innovations, per sample.
MAX_MEDIAN_STEP = 0.05

#: Median of a chi-squared variable with one degree of freedom (its mean is 1).
CHI2_MEDIAN = 0.4549

#: Largest normalised innovation squared the manoeuvre detection counts (a 5-sigma one).
NIS_CAP = 25.0


@dataclass(frozen=True)
class EkfTuning:
    """
    Design constants of the EKF-bank controller.

    Attributes
    ----------
    gain : proportional gain ``k`` of the certainty-equivalence law, 1/s.
    range_sigma : standard deviation of the range noise the filters assume at the start, m.
    heading_spacing : largest spacing of the heading hypotheses, rad.
    position_sigma : initial standard deviation of each coordinate of ``q``, m.
    velocity_sigma : initial standard deviation of each coordinate of ``w``, m/s.
    position_noise : process-noise density on ``q``, m^2/s.
    heading_noise : process-noise density on ``theta``, rad^2/s.
    velocity_noise : process-noise density on ``w``, m^2/s^3.
    prune : a filter whose log-likelihood falls this far below the best is dropped.
    switch_margin : log-likelihood lead another filter needs to take over control.
    gate : innovation gate in standard deviations ``sqrt(S)`` (0 = no gate).
    gate_floor : added to the gate, m.
    gate_reset : consecutive gated samples on one link that restart the bank.
    noise_time : time constant of the online estimate of the range noise, s (0, the default:
        keep ``range_sigma``; see the module docstring).
    min_sigma, max_sigma : bounds of the estimated range-noise standard deviation, m.
    turn_rate_sigma : initial standard deviation of the turn rate ``omega``, rad/s (with
        ``turn_rate_noise`` 0: no turn-rate state).
    turn_rate_noise : process-noise density on ``omega``, rad^2/s^3.
    max_turn_rate : bound on ``|omega|``, rad/s.
    manoeuvre_velocity_noise : velocity noise density during a detected manoeuvre, m^2/s^3
        (0 = no detection).
    manoeuvre_nis : detection threshold, in running medians of the normalised innovation
        squared.
    manoeuvre_samples : samples the detection averages the normalised innovation squared over.
    manoeuvre_calm_time : time scale of the running median's steps, s.
    manoeuvre_floor : smallest running median the threshold is taken from.
    manoeuvre_hold : a manoeuvre lasts this long after the last sample above the threshold, s.

    """

    gain: float = 2.0
    range_sigma: float = 0.1
    heading_spacing: float = math.radians(30.0)
    position_sigma: float = 0.5
    velocity_sigma: float = 1.0
    position_noise: float = 1e-6
    heading_noise: float = 1e-3
    velocity_noise: float = 1e-4
    prune: float = 30.0
    switch_margin: float = 3.0
    gate: float = 5.0
    gate_floor: float = 0.3
    gate_reset: int = 10
    noise_time: float = 0.0
    min_sigma: float = 0.005
    max_sigma: float = 0.5
    turn_rate_sigma: float = 0.05
    turn_rate_noise: float = 1e-5
    max_turn_rate: float = 1.0
    manoeuvre_velocity_noise: float = 0.1
    manoeuvre_nis: float = 6.0
    manoeuvre_samples: float = 30.0
    manoeuvre_calm_time: float = 2.0
    manoeuvre_floor: float = 0.02
    manoeuvre_hold: float = 1.0


#: The tuning chosen by measurement (see the module docstring): the manoeuvre model.
DEFAULT_TUNING = EkfTuning()

#: The first version's model: a constant formation velocity, nothing of manoeuvres.
CONSTANT_VELOCITY_TUNING = EkfTuning(heading_noise=1e-8, velocity_noise=1e-8,
                                     turn_rate_sigma=0.0, turn_rate_noise=0.0,
                                     manoeuvre_velocity_noise=0.0)


class EkfController:
    """
    A likelihood-weighted bank of range-only EKFs; certainty-equivalence control (see module).

    Knows: the nominal shape, desired distances, heading prior, ``target_side``, ``max_speed``
    and range limits of ``config``; the ranges and its own commands. Never the truth.
    """

    def __init__(self, config: SupervisorConfig, tuning: EkfTuning = DEFAULT_TUNING) -> None:
        if not tuning.gain > 0.0:
            raise ValueError(f'gain must be positive, got {tuning.gain}')
        if not tuning.range_sigma > 0.0:
            raise ValueError(f'range_sigma must be positive, got {tuning.range_sigma}')
        if not tuning.heading_spacing > 0.0:
            raise ValueError(f'heading_spacing must be positive, got {tuning.heading_spacing}')
        self.tuning = tuning
        geometry = nominal_geometry(np.array(config.nominal_neighbor_positions, dtype=float),
                                    np.array(config.desired_distances, dtype=float),
                                    config.target_side)
        self.shape = geometry.neighbors
        self.n = geometry.n
        self.target = geometry.target
        self.max_speed = config.max_speed
        self.min_range = config.min_range
        self.max_range = config.max_range
        self.headings, spacing = _heading_grid(config.nominal_heading,
                                               config.heading_uncertainty,
                                               tuning.heading_spacing)
        self.full_circle = config.heading_uncertainty >= math.pi - FULL_CIRCLE_TOLERANCE
        self.heading_sigma = 0.5 * spacing
        #: Whether the filters have a turn rate (the constant-turn model of the velocity).
        self.turning = tuning.turn_rate_sigma > 0.0 or tuning.turn_rate_noise > 0.0
        turn_noise = tuning.turn_rate_noise if self.turning else 0.0
        self._q = np.diag([tuning.position_noise, tuning.position_noise,
                           tuning.heading_noise, tuning.velocity_noise,
                           tuning.velocity_noise, turn_noise])
        #: Whether manoeuvres are detected (see the module docstring).
        self.adaptive = tuning.manoeuvre_velocity_noise > 0.0
        self._q_manoeuvre = self._q.copy()
        self._q_manoeuvre[3, 3] = self._q_manoeuvre[4, 4] = max(
            tuning.manoeuvre_velocity_noise, tuning.velocity_noise)
        self._f = np.zeros((0, STATE_DIM, STATE_DIM))   # F of the prediction, reused
        self.resets = 0
        self._reset()

    # ------------------------------------------------------------------ state
    def _reset(self) -> None:
        """Forget the bank, the held ranges and command and the noise estimate."""
        self.held = np.full(self.n, math.nan)
        self.x = np.zeros((0, STATE_DIM))
        self.p = np.zeros((0, STATE_DIM, STATE_DIM))
        self.loglik = np.zeros(0)
        self.best = -1
        self.t = -math.inf           # time of the filters' state
        self.command = np.zeros(2)   # held command, agent 0's frame
        self.variance = self.tuning.range_sigma ** 2   # the range-noise variance assumed
        self._median = MAD_GAUSS * self.tuning.range_sigma  # running median of |innovation|
        self._sample_time = -math.inf
        self._gated = np.zeros(self.n, dtype=int)
        self.nis = 0.0                      # low-passed NIS of the filter in control
        self.calm_nis = CHI2_MEDIAN         # running median of the NIS (start: as assumed)
        self.manoeuvre_until = -math.inf    # manoeuvre mode until then

    @property
    def started(self) -> bool:
        """Whether the bank exists (every link has delivered a valid range)."""
        return self.x.shape[0] > 0

    @property
    def manoeuvring(self) -> bool:
        """Whether the filters use the manoeuvre's process noise now."""
        return self.t < self.manoeuvre_until

    @property
    def range_noise(self) -> float:
        """The range-noise standard deviation the filters assume now, m."""
        return math.sqrt(self.variance)

    @property
    def size(self) -> int:
        """Number of live filters."""
        return int(self.x.shape[0])

    def estimate(self) -> FloatArray:
        """State ``[qx, qy, theta, wx, wy, omega]`` of the filter in control (NaN before)."""
        if not self.started:
            return np.full(STATE_DIM, math.nan)
        out: FloatArray = self.x[self.best].copy()
        out[2] = math.remainder(float(out[2]), 2.0 * math.pi)
        return out

    def _start(self, t: float, prefer: float | None = None) -> None:
        """
        Build the bank from the latest range of every link.

        ``prefer``: a heading to start in control with (a restart keeps its heading estimate;
        on the full circle the grid is turned to contain it).
        """
        tun = self.tuning
        positions = _trilaterate(self.shape, self.held)
        headings = list(self.headings)
        first = 0
        if prefer is not None:
            if self.full_circle:
                headings = [prefer + (h - headings[0]) for h in headings]
            else:
                first = int(np.argmin([abs(math.remainder(h - prefer, 2.0 * math.pi))
                                       for h in headings]))
        m = len(positions) * len(headings)
        x = np.zeros((m, STATE_DIM))
        k = 0
        for q in positions:
            for theta in headings:
                x[k, :2] = q
                x[k, 2] = theta
                k += 1
        p0 = np.diag([tun.position_sigma ** 2, tun.position_sigma ** 2,
                      self.heading_sigma ** 2, tun.velocity_sigma ** 2,
                      tun.velocity_sigma ** 2, tun.turn_rate_sigma ** 2])
        self.x = x
        self.p = np.repeat(p0[None, :, :], m, axis=0)
        self.loglik = np.zeros(m)
        self.best = first
        self.t = t
        self._gated[:] = 0
        self._sample_time = t

    # ------------------------------------------------------------------ filter
    def _predict(self, t: float) -> None:
        """Advance every filter to ``t`` with the held command (no-op for ``t <= self.t``)."""
        dt = t - self.t
        if not dt > 0.0:
            return
        x, p = self.x, self.p
        ux, uy = float(self.command[0]), float(self.command[1])
        c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
        # q' = R(theta) u - w; F = I + dt [d(R(theta) u)/dtheta in column 2, -I in 3-4].
        x[:, 0] += dt * (c * ux - s * uy - x[:, 3])
        x[:, 1] += dt * (s * ux + c * uy - x[:, 4])
        f = self._f
        if f.shape[0] != x.shape[0]:
            f = self._f = np.repeat(np.eye(STATE_DIM)[None, :, :], x.shape[0], axis=0)
        f[:, 0, 2] = dt * (-s * ux - c * uy)
        f[:, 1, 2] = dt * (c * ux - s * uy)
        f[:, 0, 3] = f[:, 1, 4] = -dt
        if self.turning:
            # w' = omega J w: w turns by omega dt; F's velocity block is that rotation and
            # its column 5 d(w_new)/d(omega) = dt J w_new.
            ca, sa = np.cos(dt * x[:, 5]), np.sin(dt * x[:, 5])
            wx, wy = x[:, 3].copy(), x[:, 4]
            x[:, 3] = ca * wx - sa * wy
            x[:, 4] = sa * wx + ca * wy
            f[:, 3, 3] = f[:, 4, 4] = ca
            f[:, 3, 4] = -sa
            f[:, 4, 3] = sa
            f[:, 3, 5] = -dt * x[:, 4]
            f[:, 4, 5] = dt * x[:, 3]
        p = f @ p @ f.transpose(0, 2, 1)
        p += dt * (self._q_manoeuvre if self.manoeuvring else self._q)
        self.p = p
        self.t = t

    def _update(self, link: int, y: float) -> bool:
        """One scalar range update of every filter; ``False`` if the best filter gated it."""
        tun = self.tuning
        x, p = self.x, self.p
        dq = x[:, :2] - self.shape[link]
        r = np.maximum(np.hypot(dq[:, 0], dq[:, 1]), 1e-6)
        h = dq / r[:, None]
        nu = y - r
        ph = (p[:, :, :2] @ h[:, :, None])[:, :, 0]                     # P h^T, (m, 5)
        s = ph[:, 0] * h[:, 0] + ph[:, 1] * h[:, 1] + self.variance
        gain = ph / s[:, None]
        if tun.gate > 0.0:
            width = tun.gate * np.sqrt(s) + tun.gate_floor
            use = np.abs(nu) <= width
        else:
            use = np.ones(s.shape[0], dtype=bool)
        if use.all():
            nu_lik = nu
        else:
            # A gated sample leaves the filter alone and costs it the likelihood of the edge.
            nu_lik = np.where(use, nu, width)
            nu = np.where(use, nu, 0.0)
            gain[~use] = 0.0
        self.loglik -= 0.5 * (nu_lik * nu_lik / s + np.log(s))
        b = self.best
        if tun.noise_time > 0.0:
            # Robust online estimate of the range noise: a running median of |nu| of the
            # filter in control (stochastic approximation, multiplicative steps of dt / tau),
            # S = (median / 0.6745)^2 for Gaussian noise, sigma^2 = S - h P h^T. Gated samples
            # count as large ones: outliers cannot inflate the estimate past the median.
            step = min(MAX_MEDIAN_STEP, max(self.t - self._sample_time, 0.0) / tun.noise_time)
            if abs(float(nu_lik[b])) > self._median:
                self._median *= 1.0 + step
            else:
                self._median /= 1.0 + step
            var = (self._median / MAD_GAUSS) ** 2 - float(s[b] - self.variance)
            self.variance = min(max(var, tun.min_sigma ** 2), tun.max_sigma ** 2)
        x += gain * nu[:, None]
        p -= gain[:, :, None] * ph[:, None, :]    # P - P h^T h P / S (symmetrised per tick)
        if self.adaptive:
            # Manoeuvre detection: the averaged normalised innovation squared of the filter in
            # control (each capped at the gate's) above manoeuvre_nis times its running median.
            nis = min(float(nu_lik[b] * nu_lik[b] / s[b]), NIS_CAP)
            gap = max(self.t - self._sample_time, 0.0)
            self.nis += (nis - self.nis) / tun.manoeuvre_samples
            if self.nis > tun.manoeuvre_nis * max(self.calm_nis, tun.manoeuvre_floor):
                self.manoeuvre_until = self.t + tun.manoeuvre_hold
            step = min(MAX_MEDIAN_STEP, gap / tun.manoeuvre_calm_time)
            self.calm_nis *= (1.0 + step) if nis > self.calm_nis else 1.0 / (1.0 + step)
        self._sample_time = self.t
        return bool(use[self.best])

    def _select(self) -> None:
        """Bound ``w``, prune unlikely filters and hand control over (with hysteresis)."""
        tun = self.tuning
        if self.max_speed > 0.0:
            # A formation faster than agent 0 cannot be followed: no filter may believe in one
            # (without this, n = 2 can lock onto a mirror that flees faster than max_speed).
            w = self.x[:, 3:5]
            speed = np.hypot(w[:, 0], w[:, 1])
            fast = speed > self.max_speed
            if np.any(fast):
                w[fast] *= (self.max_speed / speed[fast])[:, None]
        if self.turning:
            np.clip(self.x[:, 5], -tun.max_turn_rate, tun.max_turn_rate, out=self.x[:, 5])
        self.p = 0.5 * (self.p + self.p.transpose(0, 2, 1))
        ll = self.loglik
        top = int(np.argmax(ll))
        if ll[top] > ll[self.best] + tun.switch_margin:
            self.best = top
        keep = ll >= ll[top] - tun.prune
        keep[self.best] = True
        if not np.all(keep):
            index = np.cumsum(keep) - 1
            self.best = int(index[self.best])
            self.x = self.x[keep]
            self.p = self.p[keep]
            self.loglik = ll[keep]
        # Only differences matter; keep the numbers small.
        self.loglik -= self.loglik[self.best]

    # ------------------------------------------------------------------ interface
    def add_range(self, link: int, t: float, value: float) -> str:
        """Offer one range sample of ``link`` taken at ``t``; update the bank with it."""
        if not math.isfinite(value) or not self.min_range <= value <= self.max_range \
                or not math.isfinite(t) or not 0 <= link < self.n:
            return Verdict.INVALID
        if self.started and t < self.t - 1.0:
            self.resets += 1
            self._reset()
        self.held[link] = value
        if not self.started:
            if np.all(np.isfinite(self.held)):
                self._start(t)
            return Verdict.ACCEPTED
        self._predict(t)  # an out-of-order sample is used as if taken now
        if self._update(link, value):
            self._gated[link] = 0
            status = 'accepted'
        else:
            self._gated[link] += 1
            status = 'gated'
            if self._gated[link] >= self.tuning.gate_reset:
                # A lasting jump is the truth (or the bank has lost it): restart from the
                # latest ranges, keeping the heading estimate, the noise estimate and the
                # held command.
                self.resets += 1
                self._start(t, prefer=float(self.x[self.best, 2]))
        return status

    def update(self, t: float, ranges: FloatArray | None = None) -> Command:
        """One control tick: predict to ``t``, command ``R(theta)^T sat(w + k (q* - q))``."""
        if ranges is not None:
            for i, y in enumerate(ranges):
                if not math.isnan(y):
                    self.add_range(i, t, float(y))
        if self.started and t < self.t - 1.0:
            self.resets += 1
            self._reset()
            return Command(t, np.zeros(2), Status.TIME_RESET)
        if not self.started:
            self.command = np.zeros(2)
            return Command(t, np.zeros(2), Status.WAITING)
        self._predict(t)
        self._select()
        q = self.x[self.best, :2]
        theta = float(self.x[self.best, 2])
        w = self.x[self.best, 3:5]
        world = w + self.tuning.gain * (self.target - q)
        speed = math.hypot(float(world[0]), float(world[1]))
        saturated = False
        if self.max_speed > 0.0 and speed > self.max_speed:
            world = world * (self.max_speed / speed)
            saturated = True
        c, s = math.cos(theta), math.sin(theta)
        self.command = np.array([c * world[0] + s * world[1], -s * world[0] + c * world[1]])
        return Command(t, self.command.copy(), Status.OK, saturated=saturated)

    def applied(self, velocity: FloatArray) -> None:
        """
        The tag velocity (command frame) the base gives for the last command: what the
        prediction integrates from now on, instead of the command (a base that lags, turns or
        is limited; :class:`~formation_keeper.core.drive.DrivenController`).
        """
        self.command = np.asarray(velocity, dtype=float).copy()


def _heading_grid(nominal: float, half_width: float, spacing: float
                  ) -> tuple[list[float], float]:
    """Heading hypotheses over ``nominal +- half_width`` at most ``spacing`` apart."""
    if half_width >= math.pi - FULL_CIRCLE_TOLERANCE:
        k = max(1, math.ceil(2.0 * math.pi / spacing - 1e-9))
        delta = 2.0 * math.pi / k
        return [nominal + i * delta for i in range(k)], delta
    width = 2.0 * half_width
    k = max(1, math.ceil(width / spacing - 1e-9))
    delta = width / k
    if width <= 0.0:
        return [nominal], spacing
    return [nominal - half_width + (i + 0.5) * delta for i in range(k)], delta


def _trilaterate(shape: FloatArray, ranges: FloatArray) -> list[FloatArray]:
    """Positions consistent with ``ranges`` to ``shape``: one for n >= 3, two mirrors for 2."""
    if shape.shape[0] >= 3:
        # ||q - s_i||^2 - ||q - s_n||^2 = y_i^2 - y_n^2 is linear in q; then Gauss-Newton.
        g = g_matrix(shape)
        rhs = (ranges[:-1] ** 2 - ranges[-1] ** 2) - (np.sum(shape[:-1] ** 2, 1)
                                                       - np.sum(shape[-1] ** 2))
        q = np.linalg.lstsq(g, rhs, rcond=None)[0]
        for _ in range(20):
            diff = q[None, :] - shape
            r = np.maximum(np.linalg.norm(diff, axis=1), 1e-9)
            step = np.linalg.lstsq(diff / r[:, None], ranges - r, rcond=None)[0]
            q = q + step
            if float(np.linalg.norm(step)) < 1e-9:
                break
        return [q]
    p1, p2 = shape[0], shape[1]
    base = p2 - p1
    dist = max(float(np.hypot(*base)), 1e-9)
    d1, d2 = float(ranges[0]), float(ranges[1])
    a = (d1 * d1 - d2 * d2 + dist * dist) / (2.0 * dist)
    h = math.sqrt(max(d1 * d1 - a * a, 0.0))
    ex = base / dist
    ey = np.array([-ex[1], ex[0]])
    return [p1 + a * ex + h * ey, p1 + a * ex - h * ey]
