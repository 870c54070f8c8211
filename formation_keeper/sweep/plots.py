"""
The plots of a sweep: success rates, convergence-time and steady-RMS ECDFs, success by parameter.

With manoeuvres, also the per-class figure: success, steady RMS and the peak after a manoeuvre
per class and controller; with more than one base, the per-base figure: success, steady RMS and
the convergence time per base and controller.

matplotlib (Agg backend) is imported when :func:`write_plots` runs, not with the module.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from formation_keeper.sweep.table import SweepTable, wilson_interval


def write_plots(table: SweepTable, out: Path) -> list[Path]:
    """
    success_rate.png, convergence_time.png, steady_rms.png, success_by_parameter.png,
    manoeuvre_classes.png if the table has a class other than straight, and bases.png if it has
    more than one base.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    names = table.controllers()
    summary = {s['controller']: s for s in table.summary()}
    files = []

    fig, ax = plt.subplots(figsize=(6, 4))
    rates = [100 * summary[c]['success_rate'] for c in names]
    lows, highs = [], []
    for c in names:
        lo, hi = wilson_interval(summary[c]['success_rate'], summary[c]['trials'])
        lows.append(max(0.0, 100 * (summary[c]['success_rate'] - lo)))
        highs.append(max(0.0, 100 * (hi - summary[c]['success_rate'])))
    ax.bar(names, rates, yerr=[lows, highs], capsize=6, color='tab:blue')
    for i, r in enumerate(rates):
        ax.text(i, r + 1, f'{r:.1f} %', ha='center', va='bottom')
    ax.set_ylim(0, 110)
    ax.set_ylabel('success rate (%), 95 % Wilson interval')
    ax.set_title(f'{table.meta.get("trials", "?")} trials')
    fig.tight_layout()
    files.append(out / 'success_rate.png')
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    for column, fname, xlabel, bound in (
            ('convergence_time_s', 'convergence_time.png',
             'convergence time to the threshold (s)', None),
            ('steady_rms_range_error_m', 'steady_rms.png',
             'steady RMS range error, second half (m)', table.meta.get('rms_bound'))):
        fig, ax = plt.subplots(figsize=(7, 4))
        for c in names:
            v = table.numeric(column, c)
            total = v.size
            v = np.sort(v[np.isfinite(v) & (v > 0)])
            if v.size:
                ax.step(v, np.arange(1, v.size + 1) / max(total, 1), where='post',
                        label=f'{c} ({100 * v.size / max(total, 1):.0f} % shown)')
        if bound:
            ax.axvline(bound, color='k', ls='--', lw=1, label='success bound')
        ax.set_xscale('log')
        ax.set_ylim(0, 1.02)
        ax.set_xlabel(xlabel)
        ax.set_ylabel('fraction of trials (ECDF)')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        files.append(out / fname)
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)

    rows = table.breakdown()
    params = list(dict.fromkeys(r['parameter'] for r in rows))
    if params:
        fig, axes = plt.subplots(1, len(params), figsize=(3.2 * len(params), 3.4),
                                 squeeze=False, sharey=True)
        for ax, p in zip(axes[0], params):
            sub = [r for r in rows if r['parameter'] == p]
            mids = [0.5 * (r['low'] + r['high']) for r in sub]
            for c in names:
                ax.plot(mids, [100 * r[c] for r in sub], 'o-', label=c)
            ax.set_xlabel(p)
            ax.grid(True, alpha=0.3)
        axes[0][0].set_ylabel('success rate (%) per quartile')
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        files.append(out / 'success_by_parameter.png')
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    if table.has_manoeuvres():
        files.append(_class_plot(table, out / 'manoeuvre_classes.png', plt))
    if len(table.bases()) > 1:
        files.append(_base_plot(table, out / 'bases.png', plt))
    return files


def _class_plot(table: SweepTable, path: Path, plt: Any) -> Path:
    """Per class: success rate (bars), steady RMS and peak after a manoeuvre (box plots)."""
    return _group_plot(table, path, plt, 'manoeuvre', table.manoeuvres(), table.class_summary(),
                       ('steady_rms_range_error_m', 'peak_after_manoeuvre_m'),
                       'peak range error after a manoeuvre (m)',
                       'by manoeuvre class (values floored at 1e-6 m)')


def _base_plot(table: SweepTable, path: Path, plt: Any) -> Path:
    """Per base: success rate (bars), steady RMS and convergence time (box plots)."""
    return _group_plot(table, path, plt, 'base', table.bases(), table.base_summary(),
                       ('steady_rms_range_error_m', 'convergence_time_s'),
                       'convergence time to the threshold (s)',
                       'by base (RMS floored at 1e-6 m)')


def _group_plot(table: SweepTable, path: Path, plt: Any, key: str, groups: list[str],
                rows: list[dict[str, Any]], columns: tuple[str, str], third_label: str,
                title: str) -> Path:
    """
    Per group (the values of column ``key``): success rate (bars, from the summary ``rows``),
    then box plots of ``columns``: the steady RMS, and a second one labelled ``third_label``.
    """
    names = table.controllers()
    summary = {(s[key], s['controller']): s for s in rows}
    width = 0.8 / max(len(names), 1)
    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    fig, axes = plt.subplots(1, 3, figsize=(5.0 * 3, 4.2))
    x = np.arange(len(groups))
    for i, c in enumerate(names):
        offset = (i - 0.5 * (len(names) - 1)) * width
        rates = [100 * summary[(g, c)]['success_rate'] if (g, c) in summary else np.nan
                 for g in groups]
        axes[0].bar(x + offset, rates, width, label=c, color=colors[i % len(colors)])
        for ax, column in zip(axes[1:], columns):
            data = [table.numeric(column, c, **{key: g}) for g in groups]
            data = [np.maximum(v[np.isfinite(v)], 1e-6) for v in data]
            where = [k for k, v in enumerate(data) if v.size]
            if not where:
                continue
            color = colors[i % len(colors)]
            ax.boxplot([data[k] for k in where], positions=x[where] + offset,
                       widths=0.9 * width, patch_artist=True, manage_ticks=False,
                       boxprops={'facecolor': color, 'edgecolor': color},
                       whiskerprops={'color': color}, capprops={'color': color},
                       flierprops={'markeredgecolor': color, 'markersize': 3},
                       medianprops={'color': 'k'})
    axes[0].set_ylim(0, 110)
    axes[0].set_ylabel('success rate (%)')
    axes[1].set_ylabel('steady RMS range error, second half (m)')
    axes[1].axhline(table.meta.get('rms_bound', 0.05), color='k', ls='--', lw=1)
    axes[2].set_ylabel(third_label)
    for ax in axes[1:]:
        ax.set_yscale('log')
        ax.grid(True, which='both', axis='y', alpha=0.3)
    for ax in axes:
        ax.set_xticks(x)
        ax.set_xticklabels(groups)
    fig.suptitle(f'{table.meta.get("trials", "?")} trials, {title}')
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc='lower center', ncol=len(names), fontsize=9)
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
