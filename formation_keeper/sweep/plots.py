"""
The plots of a sweep: success rates, convergence-time and steady-RMS ECDFs, success by parameter.

matplotlib (Agg backend) is imported when :func:`write_plots` runs, not with the module.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from formation_keeper.sweep.table import SweepTable, wilson_interval


def write_plots(table: SweepTable, out: Path) -> list[Path]:
    """success_rate.png, convergence_time.png, steady_rms.png, success_by_parameter.png."""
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
    return files
