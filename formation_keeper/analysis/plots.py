"""Plots a person would rather look at than read (matplotlib, headless Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def _pyplot():  # type: ignore[no-untyped-def]
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _run_panels(plt: Any, size: tuple[float, float]) -> tuple[Any, Any, Any, Any]:
    """A run's figure: trajectories (left), range error (top right), speed below it."""
    fig = plt.figure(figsize=size, constrained_layout=True)
    grid = fig.add_gridspec(2, 2, width_ratios=[1.0, 1.3])
    ax_traj = fig.add_subplot(grid[:, 0])
    ax_err = fig.add_subplot(grid[0, 1])
    return fig, ax_traj, ax_err, fig.add_subplot(grid[1, 1], sharex=ax_err)


def plot_run(path: str | Path, t: FloatArray, agent0: FloatArray, neighbors: FloatArray,
             range_error: FloatArray, switch_times: Sequence[float],
             speed: FloatArray | None = None, threshold: float | None = None,
             title: str = '') -> Path:
    """
    Write a PNG: trajectories (left), range-error norm on a log axis with the switching
    instants marked (top right) and the command speed (bottom right).
    """
    plt = _pyplot()
    fig, ax_traj, ax_err, ax_speed = _run_panels(plt, (13, 6.5))
    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    for i in range(neighbors.shape[1]):
        c = colors[(i + 1) % len(colors)]
        ax_traj.plot(neighbors[:, i, 0], neighbors[:, i, 1], '-', color=c, lw=1.0,
                     label=f'neighbour {i + 1}')
        ax_traj.plot(*neighbors[-1, i], 'o', color=c)
    ax_traj.plot(agent0[:, 0], agent0[:, 1], '-', color=colors[0], lw=1.6, label='agent 0')
    ax_traj.plot(*agent0[0], 's', color=colors[0], label='agent 0 start')
    ax_traj.plot(*agent0[-1], 'o', color=colors[0])
    for i in range(neighbors.shape[1]):
        ax_traj.plot([agent0[-1, 0], neighbors[-1, i, 0]], [agent0[-1, 1], neighbors[-1, i, 1]],
                     ':', color='grey', lw=0.8)
    ax_traj.set_aspect('equal', adjustable='datalim')
    ax_traj.set_xlabel('x [m]')
    ax_traj.set_ylabel('y [m]')
    ax_traj.set_title('trajectories (world frame)')
    ax_traj.legend(loc='best', fontsize=8)
    ax_traj.grid(alpha=0.3)
    ax_err.semilogy(t, np.maximum(range_error, 1e-12), lw=1.2, label='range-error norm')
    if threshold is not None:
        ax_err.axhline(threshold, color='green', ls='--', lw=0.9, label=f'{threshold} m')
    for k, ts in enumerate(switch_times):
        ax_err.axvline(ts, color='red', alpha=0.25, lw=0.7,
                       label='switch of G-hat' if k == 0 else None)
    ax_err.set_ylabel('sqrt(sum (|x_i - x_0| - d_i)^2) [m]')
    ax_err.set_title('range error (log) and switching instants')
    ax_err.legend(loc='upper right', fontsize=8)
    ax_err.grid(alpha=0.3, which='both')
    if speed is not None:
        ax_speed.plot(t, speed, lw=1.0, color=colors[3 % len(colors)])
    return _finish(plt, fig, ax_speed, path, title)


def _finish(plt: Any, fig: Any, ax_speed: Any, path: str | Path, title: str) -> Path:
    """Label the speed axis (the bottom right one), add the title, write the PNG."""
    ax_speed.set_xlabel('t [s]')
    ax_speed.set_ylabel('command speed [m/s]')
    ax_speed.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_replay(path: str | Path, result: Any) -> Path:
    """
    Write a PNG of a replay: commands (replayed and recorded), the entries of G-hat with the
    switching instants, and the monitoring signal on a log axis.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True, constrained_layout=True)
    t = result.t
    axes[0].plot(t, result.velocity[:, 0], label='vx replayed')
    axes[0].plot(t, result.velocity[:, 1], label='vy replayed')
    if result.recorded_velocity is not None:
        axes[0].plot(t, result.recorded_velocity[:, 0], '--', label='vx recorded')
        axes[0].plot(t, result.recorded_velocity[:, 1], '--', label='vy recorded')
    axes[0].set_ylabel('command [m/s]')
    axes[0].legend(fontsize=8, ncol=4)
    for j in range(result.g_hat.shape[1]):
        axes[1].step(t, result.g_hat[:, j], where='post', lw=1.0, label=f'G-hat[{j}]')
    for k, ts in enumerate(result.switch_times):
        for ax in axes[1:]:
            ax.axvline(ts, color='red', alpha=0.25, lw=0.7,
                       label='switch' if k == 0 and ax is axes[1] else None)
    axes[1].set_ylabel('G-hat entries')
    axes[1].legend(fontsize=8, ncol=5)
    axes[2].semilogy(t, np.maximum(result.monitor_signal, 1e-12), lw=1.0)
    axes[2].set_ylabel('monitoring signal mu(G-hat)')
    axes[2].set_xlabel('t [s]')
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f'replay ({result.source})')
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_analysis(path: str | Path, t: FloatArray, err: FloatArray, agent0: FloatArray | None,
                  neighbors: FloatArray | None, replayed: Any, residuals: Any,
                  threshold: float, names: Sequence[str], source: str) -> Path:
    """
    Write the analysis PNG of a bag: trajectories, range error (log) with switching instants,
    command speed, and per-link range residuals with the gated outliers marked.
    """
    plt = _pyplot()
    fig = plt.figure(figsize=(14, 9), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=[1.0, 1.4])
    ax_traj = fig.add_subplot(grid[:, 0])
    ax_err = fig.add_subplot(grid[0, 1])
    ax_speed = fig.add_subplot(grid[1, 1])
    ax_res = fig.add_subplot(grid[2, 1])
    t0 = float(t[0])
    if agent0 is not None and neighbors is not None:
        for i, name in enumerate(names):
            ax_traj.plot(neighbors[:, i, 0], neighbors[:, i, 1], lw=1.0, label=name)
            ax_traj.plot(*neighbors[-1, i], 'o', color=ax_traj.lines[-1].get_color())
        ax_traj.plot(agent0[:, 0], agent0[:, 1], lw=1.8, color='black', label='agent 0')
        ax_traj.plot(*agent0[0], 's', color='black')
        ax_traj.set_aspect('equal', adjustable='datalim')
        ax_traj.legend(fontsize=8)
    else:
        ax_traj.text(0.5, 0.5, 'no truth poses in this bag', ha='center',
                     transform=ax_traj.transAxes)
    ax_traj.set_title('trajectories (truth, world frame)')
    ax_traj.set_xlabel('x [m]')
    ax_traj.set_ylabel('y [m]')
    ax_traj.grid(alpha=0.3)
    ax_err.semilogy(t - t0, np.maximum(err, 1e-12), lw=1.1, label=f'range error ({source})')
    ax_err.axhline(threshold, color='green', ls='--', lw=0.9, label=f'{threshold} m')
    if replayed is not None:
        r0 = float(replayed.t[0]) if len(replayed.t) else 0.0
        for k, ts in enumerate(replayed.switch_times):
            ax_err.axvline(ts - r0, color='red', alpha=0.25, lw=0.7,
                           label='switch' if k == 0 else None)
        speed = np.hypot(replayed.velocity[:, 0], replayed.velocity[:, 1])
        ax_speed.plot(replayed.t - r0, speed, lw=1.0)
    ax_err.set_ylabel('range-error norm [m]')
    ax_err.legend(fontsize=8, loc='upper right')
    ax_err.grid(alpha=0.3, which='both')
    ax_speed.set_ylabel('command speed [m/s]')
    ax_speed.grid(alpha=0.3)
    if residuals:
        res = np.array([(lk, ts, r, g) for lk, ts, r, g in residuals], dtype=float)
        r0 = float(replayed.t[0])
        for i, name in enumerate(names):
            sel = res[:, 0] == i
            ok = sel & (res[:, 3] == 0)
            bad = sel & (res[:, 3] == 1)
            ax_res.plot(res[ok, 1] - r0, res[ok, 2], '.', ms=1.5, label=f'{name}')
            if np.any(bad):
                ax_res.plot(res[bad, 1] - r0, res[bad, 2], 'x', ms=4,
                            color=ax_res.lines[-1].get_color(), label=f'{name} gated')
        ax_res.legend(fontsize=7, ncol=3)
    else:
        ax_res.text(0.5, 0.5, 'residuals need truth poses and the supervisor input log',
                    ha='center', transform=ax_res.transAxes)
    ax_res.set_ylabel('measured - true range [m]')
    ax_res.set_xlabel('t [s]')
    ax_res.grid(alpha=0.3)
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_formation(path: str | Path, result: Any, threshold: float | None = None,
                   title: str = '') -> Path:
    """
    Write the PNG of a formation's run (:class:`~formation_keeper.core.formation_sim.
    FormationResult`): every trajectory (left: leaders thin, followers thick from their start
    squares, their targets' last places crosses, each follower's links at the end dotted),
    every follower's range-error norm and the worst one on a log axis (top right), and every
    follower's command speed (bottom right).
    """
    plt = _pyplot()
    fig, ax_traj, ax_err, ax_speed = _run_panels(plt, (14, 7))
    formation = result.formation
    for i, name in enumerate(formation.leader_names):
        line, = ax_traj.plot(result.leaders[:, i, 0], result.leaders[:, i, 1], '-', lw=0.9,
                             color='grey')
        ax_traj.plot(*result.leaders[-1, i], 'o', color='grey')
        ax_traj.annotate(name, result.leaders[-1, i], fontsize=8, xytext=(3, 3),
                         textcoords='offset points')
    ax_traj.plot([], [], '-', color='grey', lw=0.9, label='leaders')
    t = result.t
    for k, f in enumerate(formation.followers):
        xy = result.followers[:, k]
        line, = ax_traj.plot(xy[:, 0], xy[:, 1], '-', lw=1.5, label=f.name)
        color = line.get_color()
        ax_traj.plot(*xy[0], 's', color=color)
        ax_traj.plot(*xy[-1], 'o', color=color)
        ax_traj.plot(*result.targets[-1, k], 'x', color=color, ms=8)
        for nb in result.neighbors[k][-1]:
            ax_traj.plot([xy[-1, 0], nb[0]], [xy[-1, 1], nb[1]], ':', color=color, lw=0.8)
        ax_err.semilogy(t, np.maximum(result.range_error[:, k], 1e-12), lw=1.0, color=color,
                        label=f.name)
        ax_speed.plot(t, np.hypot(result.velocity[:, k, 0], result.velocity[:, k, 1]), lw=0.9,
                      color=color, label=f.name)
    ax_err.semilogy(t, np.maximum(result.formation_error, 1e-12), lw=0.8, color='black',
                    ls='--', label='worst follower')
    if threshold is not None:
        ax_err.axhline(threshold, color='green', ls='--', lw=0.9, label=f'{threshold} m')
    ax_traj.set_aspect('equal', adjustable='datalim')
    ax_traj.set_xlabel('x [m]')
    ax_traj.set_ylabel('y [m]')
    ax_traj.set_title('trajectories (world frame; x: targets at the end)')
    ax_traj.legend(loc='best', fontsize=8)
    ax_traj.grid(alpha=0.3)
    ax_err.set_ylabel('range-error norm [m]')
    ax_err.set_title("each follower's sqrt(sum (|x_i - x_f| - d_i)^2), log")
    ax_err.legend(loc='upper right', fontsize=8, ncol=2)
    ax_err.grid(alpha=0.3, which='both')
    return _finish(plt, fig, ax_speed, path, title)
