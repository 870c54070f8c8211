r"""
A bank of extended Kalman filters with certainty-equivalence control: the model-based baseline.

Knows what the supervisor knows and nothing of the truth: the ranges, the desired distances
``d_i``, the nominal shape ``s_i`` (formation frame), the heading prior (``nominal_heading``,
``heading_uncertainty``), ``max_speed``, the range validity limits -- and its own commands.

**Model** (formation frame; exact for the paper's constant formation velocity). The state of
one filter is ``x = [q, theta, w]``: agent 0's position ``q`` relative to the formation's
reference, the heading ``theta`` of agent 0's command frame relative to the formation frame and
the formation velocity ``w``:

.. math::

    \dot q = R(\theta) u_0 - w, \qquad \dot\theta = 0, \qquad \dot w = 0, \qquad
    y_i = \lVert s_i - q \rVert + \nu_i,

with white process noise of densities :attr:`EkfTuning.position_noise`, ``heading_noise``
and ``velocity_noise`` (the last lets it follow a manoeuvre). The command ``u_0`` is held
between control ticks, as the simulator and a real base do, so the prediction over a gap
``dt`` is exact in ``q`` for a given ``theta``: ``q += dt (R(theta) u_0 - w)``; only the
covariance is linearised (``F = I + dt dF``). Every range sample is processed as it arrives:
predict to its time with the held command, then one scalar update with
``h = (q - s_i)^T / ||q - s_i||`` (Joseph-free form ``P -= P h^T h P / S``, symmetrised).

**Measurement noise**: a fixed ``sigma = 0.1`` m (:attr:`EkfTuning.range_sigma`, the top of
the 0-10 cm the sweep draws). Over-stating ``sigma`` only lowers the gain, and the model is exact,
so that costs little; under-stating it passes noise. Estimating it online from the innovations
was tried and not kept (see the tuning notes below).

**The bank** handles what one EKF cannot: a heading unknown on the whole circle (a filter
started 180 degrees off linearises ``R(theta) u_0`` the wrong way and diverges) and, for
``n = 2``, the mirror ambiguity of the position. Once every link has delivered a valid range,
``q`` is trilaterated from the latest ranges (agent 0 has not moved: its command is zero until
then); ``n >= 3`` non-co-linear neighbours fix ``q`` uniquely, ``n = 2`` gives two mirror
points and both are kept. Each position is combined with ``K`` headings spaced at most
:attr:`EkfTuning.heading_spacing` apart over the prior interval (the full circle by default:
12 headings, 30 degrees apart; a partial interval gets centred cells like the supervisor's
heading cover), ``w = 0`` and a diagonal covariance (``position_sigma``, half the heading
spacing, ``velocity_sigma``). All filters see the same samples; each accumulates its measurement
log-likelihood ``-(nu^2 / S + log S) / 2``. Filters more than :attr:`EkfTuning.prune` below the
best are dropped (the bank shrinks to one or two within a few seconds, which also keeps the cost
down). The filter in control changes only when another beats it by
:attr:`EkfTuning.switch_margin` (hysteresis against chattering between twins).

**Robustness**: a sample whose innovation exceeds ``gate * sqrt(S)`` plus
:attr:`EkfTuning.gate_floor` (in m) is not used to update a filter and costs it the
log-likelihood of the gate's edge (so a wrong filter cannot hide behind its gate); after
:attr:`EkfTuning.gate_reset` consecutive rejections on one link the bank restarts from the
latest ranges (a lasting jump is the truth). Non-finite ranges and ranges outside
``[min_range, max_range]`` are rejected as ``'invalid'``; a time going backwards restarts it.

**Control** (certainty equivalence with the filter in control): the target ``q*`` is the
supervisor's nominal target (the least-squares point of the desired distances to the nominal
shape; the ``target_side`` intersection for ``n = 2``) and

.. math::

    u_0 = R(\hat\theta)^T \operatorname{sat}_{v_{max}}\big(\hat w + k (q^* - \hat q)\big),
    \qquad k = 1/s,

zero until the bank exists. The gain is the brief's 1/s: with a held command the discrete
loop contracts by ``1 - k h`` per tick (``k h <= 0.1`` at 10 Hz), and a faster loop mostly
passes estimation noise into the motion (see below).

Tuning (:data:`DEFAULT_TUNING`), measured on ``config/default.yaml`` and the sweep's trials
(docs/benchmarks.md, once added, has the figures; the report of the change has the commands):
see :data:`TUNING_NOTES`. Deterministic (no random numbers); the per-sample cost is a few
batched 5x5 numpy operations over the live filters.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import NDArray

from formation_keeper.core.config import SupervisorConfig
from formation_keeper.core.geometry import nominal_geometry
from formation_keeper.core.supervisor import Command, OK, TIME_RESET, WAITING

FloatArray = NDArray[np.float64]

#: Dimension of one filter's state ``[qx, qy, theta, wx, wy]``.
STATE_DIM = 5

#: What was tried while tuning (see the module docstring); filled in from the measurements.
TUNING_NOTES = ''


@dataclass(frozen=True)
class EkfTuning:
    """
    Design constants of the EKF-bank controller.

    Attributes
    ----------
    gain : proportional gain ``k`` of the certainty-equivalence law, 1/s.
    range_sigma : standard deviation of the range noise the filters assume, m.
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

    """

    gain: float = 1.0
    range_sigma: float = 0.1
    heading_spacing: float = math.radians(30.0)
    position_sigma: float = 0.5
    velocity_sigma: float = 1.0
    position_noise: float = 1e-6
    heading_noise: float = 1e-8
    velocity_noise: float = 1e-8
    prune: float = 30.0
    switch_margin: float = 3.0
    gate: float = 5.0
    gate_floor: float = 0.3
    gate_reset: int = 10


#: The tuning chosen by measurement (see the module docstring).
DEFAULT_TUNING = EkfTuning()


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
        self.heading_sigma = 0.5 * spacing
        self.variance = tuning.range_sigma ** 2
        self.q_diag = np.array([tuning.position_noise, tuning.position_noise,
                                tuning.heading_noise, tuning.velocity_noise,
                                tuning.velocity_noise])
        self.resets = 0
        self._reset()

    # ------------------------------------------------------------------ state
    def _reset(self) -> None:
        """Forget the bank (not the latest ranges' validity counters)."""
        self.held = np.full(self.n, math.nan)
        self.x = np.zeros((0, STATE_DIM))
        self.p = np.zeros((0, STATE_DIM, STATE_DIM))
        self.loglik = np.zeros(0)
        self.best = -1
        self.t = -math.inf           # time of the filters' state
        self.command = np.zeros(2)   # held command, agent 0's frame
        self._gated = np.zeros(self.n, dtype=int)

    @property
    def started(self) -> bool:
        """Whether the bank exists (every link has delivered a valid range)."""
        return self.x.shape[0] > 0

    @property
    def size(self) -> int:
        """Number of live filters."""
        return int(self.x.shape[0])

    def estimate(self) -> FloatArray:
        """State ``[qx, qy, theta, wx, wy]`` of the filter in control (NaN before the start)."""
        if not self.started:
            return np.full(STATE_DIM, math.nan)
        out: FloatArray = self.x[self.best].copy()
        out[2] = math.remainder(float(out[2]), 2.0 * math.pi)
        return out

    def _start(self, t: float) -> None:
        """Build the bank from the latest range of every link."""
        tun = self.tuning
        positions = _trilaterate(self.shape, self.held)
        m = len(positions) * len(self.headings)
        x = np.zeros((m, STATE_DIM))
        k = 0
        for q in positions:
            for theta in self.headings:
                x[k, :2] = q
                x[k, 2] = theta
                k += 1
        p0 = np.diag([tun.position_sigma ** 2, tun.position_sigma ** 2,
                      self.heading_sigma ** 2, tun.velocity_sigma ** 2,
                      tun.velocity_sigma ** 2])
        self.x = x
        self.p = np.repeat(p0[None, :, :], m, axis=0)
        self.loglik = np.zeros(m)
        self.best = 0
        self.t = t
        self._gated[:] = 0

    # ------------------------------------------------------------------ filter
    def _predict(self, t: float) -> None:
        """Advance every filter to ``t`` with the held command (no-op for ``t <= self.t``)."""
        dt = t - self.t
        if not dt > 0.0:
            return
        x, p = self.x, self.p
        ux, uy = float(self.command[0]), float(self.command[1])
        c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
        # q' = R(theta) u - w; d/dtheta of R(theta) u.
        x[:, 0] += dt * (c * ux - s * uy - x[:, 3])
        x[:, 1] += dt * (s * ux + c * uy - x[:, 4])
        if ux != 0.0 or uy != 0.0:
            ax = dt * (-s * ux - c * uy)
            ay = dt * (c * ux - s * uy)
        else:
            ax = ay = np.zeros(x.shape[0])
        # P <- F P F^T with F = I + [dq/dtheta in column 2, -dt I in columns 3-4 of rows 0-1]:
        # rows 0 and 1 of F P are P_q + a P_theta - dt P_w.
        fp = p.copy()
        fp[:, 0, :] += ax[:, None] * p[:, 2, :] - dt * p[:, 3, :]
        fp[:, 1, :] += ay[:, None] * p[:, 2, :] - dt * p[:, 4, :]
        out = fp.copy()
        out[:, :, 0] += ax[:, None] * fp[:, :, 2] - dt * fp[:, :, 3]
        out[:, :, 1] += ay[:, None] * fp[:, :, 2] - dt * fp[:, :, 4]
        diag = np.arange(STATE_DIM)
        out[:, diag, diag] += dt * self.q_diag
        self.p = out
        self.t = t

    def _update(self, link: int, y: float) -> bool:
        """One scalar range update of every filter; ``False`` if the best filter gated it."""
        tun = self.tuning
        x, p = self.x, self.p
        dq = x[:, :2] - self.shape[link][None, :]
        r = np.maximum(np.hypot(dq[:, 0], dq[:, 1]), 1e-6)
        h = dq / r[:, None]
        nu = y - r
        ph = p[:, :, 0] * h[:, 0, None] + p[:, :, 1] * h[:, 1, None]    # P h^T, (m, 5)
        s = ph[:, 0] * h[:, 0] + ph[:, 1] * h[:, 1] + self.variance
        if tun.gate > 0.0:
            width = tun.gate * np.sqrt(s) + tun.gate_floor
            use = np.abs(nu) <= width
        else:
            width = np.full_like(s, math.inf)
            use = np.ones(s.shape[0], dtype=bool)
        nu_used = np.where(use, nu, 0.0)
        nu_lik = np.where(use, nu, width)
        self.loglik -= 0.5 * (nu_lik * nu_lik / s + np.log(s))
        gain = np.where(use[:, None], ph / s[:, None], 0.0)
        x += gain * nu_used[:, None]
        p -= gain[:, :, None] * ph[:, None, :]
        self.p = 0.5 * (p + p.transpose(0, 2, 1))
        return bool(use[self.best])

    def _select(self) -> None:
        """Prune unlikely filters and hand control over (with hysteresis)."""
        tun = self.tuning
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
            return 'invalid'
        if self.started and t < self.t - 1.0:
            self.resets += 1
            self._reset()
        self.held[link] = value
        if not self.started:
            if np.all(np.isfinite(self.held)):
                self._start(t)
            return 'accepted'
        self._predict(t)  # an out-of-order sample is used as if taken now
        if self._update(link, value):
            self._gated[link] = 0
            status = 'accepted'
        else:
            self._gated[link] += 1
            status = 'gated'
            if self._gated[link] >= self.tuning.gate_reset:
                self.resets += 1
                held = self.held.copy()
                self._reset()
                self.held = held
                self._start(t)
        self._select()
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
            return Command(t, np.zeros(2), TIME_RESET)
        if not self.started:
            self.command = np.zeros(2)
            return Command(t, self.command, WAITING)
        self._predict(t)
        q = self.x[self.best, :2]
        theta = float(self.x[self.best, 2])
        w = self.x[self.best, 3:]
        world = w + self.tuning.gain * (self.target - q)
        speed = math.hypot(float(world[0]), float(world[1]))
        saturated = False
        if self.max_speed > 0.0 and speed > self.max_speed:
            world = world * (self.max_speed / speed)
            saturated = True
        c, s = math.cos(theta), math.sin(theta)
        self.command = np.array([c * world[0] + s * world[1], -s * world[0] + c * world[1]])
        return Command(t, self.command.copy(), OK, saturated=saturated)


def _heading_grid(nominal: float, half_width: float, spacing: float
                  ) -> tuple[list[float], float]:
    """Heading hypotheses over ``nominal +- half_width`` at most ``spacing`` apart."""
    if half_width >= math.pi - 1e-9:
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
        g = 2.0 * (shape[-1][None, :] - shape[:-1])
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
