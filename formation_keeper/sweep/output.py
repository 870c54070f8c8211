"""
A sweep's output directory: the table, the summary, the JSON and the plots, written together.

``sweep.csv`` (one row per trial and controller: the scenario parameters, the manoeuvre and
the base, every metric of ``simulate``, ``success``, ``first_reach_time_s``, the response to the
manoeuvres, ``wall_time_s``), ``sweep.parquet`` (if pyarrow is installed), ``summary.md``,
``sweep.json`` (the options, the summary, the targets and, with manoeuvres, the per-class
summary; with a base other than holonomic, the per-base summary) and the plots
``success_rate.png``, ``convergence_time.png``, ``steady_rms.png``,
``success_by_parameter.png``, with manoeuvres ``manoeuvre_classes.png`` and with more than one
base ``bases.png``.
"""

from __future__ import annotations

from pathlib import Path

from formation_keeper.sweep.plots import write_plots
from formation_keeper.sweep.table import SweepTable


def write_sweep(table: SweepTable, out: str | Path) -> list[Path]:
    """Write sweep.csv, sweep.parquet (if pyarrow), summary.md, sweep.json and the plots."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [table.write_csv(out / 'sweep.csv')]
    parquet = table.write_parquet(out / 'sweep.parquet')
    if parquet is not None:
        files.append(parquet)
    (out / 'summary.md').write_text(table.markdown())
    files.append(out / 'summary.md')
    (out / 'sweep.json').write_text(table.summary_json())
    files.append(out / 'sweep.json')
    files += write_plots(table, out)
    return files
