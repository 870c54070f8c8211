"""
The live stack against the headless simulator on the same configuration and seeds.

Usage: ``python benchmarks/bench_live_vs_sim.py [CONFIG] [--seeds 1 2 3 4 5] [--duration 60]
[--transport-delay 0.003] [--tick-jitter 0.002] [--json FILE]``.

For every seed (the ``neighbor_sim`` section's ``seed``, written into a copy of the file):

* **live**: ``formation-keeper launch`` (simulator, supervisor and recorder as three processes
  over DDS on this machine, real time), then ``analyze`` of its bag: convergence time and steady
  RMS of the truth range-error norm (``metrics.json``; the supervisor's first tick is t = 0);
* **headless**: ``simulate`` of the same file and seed for the same duration: as the ideal
  loop (the control timer alone, no delays); with the node's ticks (at each range's arrival
  when the supervisor's ``tick_on_range`` is on, its default: the scenario's
  ``tick_on_range``) and a fixed model of the node's timing (``--transport-delay``,
  ``--tick-jitter``: a range reaches the supervisor and a command the base that much late,
  timer ticks run up to that much late); and with the timing *measured in that live run* from
  its input log: the median delay from a range's header stamp to the tick that took it in
  (ticks on arrival), or to its receipt and the tick jitter whose model (lateness uniform in
  [0, tick_jitter], independent per tick) has the spread of the measured tick intervals (the
  timer alone).

It prints the three side by side, their medians and the ratio of the medians (the issue's target:
live and headless within 25 %). The seeds give different noise realisations live and headless
(the simulator node draws its samples step by step, the headless loop all at once), so a seed is
a pairing of scenarios, not of noise: compare the medians.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from formation_keeper.analysis.replay import _ticks_from_input_log, _topic  # noqa: E402
from formation_keeper.analysis.report import analyze  # noqa: E402
from formation_keeper.bag.reader import BagReader  # noqa: E402
from formation_keeper.core.config import ScenarioFile  # noqa: E402
from formation_keeper.core.simulate import simulate  # noqa: E402

KINDS = ('live', 'ideal', 'timed', 'measured')


def _with_seed(config: Path, seed: int, folder: Path) -> Path:
    """A copy of ``config`` whose neighbor_sim seed is ``seed``."""
    data = yaml.safe_load(config.read_text())
    for key, section in data.items():
        if key.endswith('neighbor_sim'):
            section['ros__parameters']['seed'] = seed
    path = folder / f'seed{seed}.yaml'
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _figures(metrics: dict[str, Any], duration: float) -> dict[str, float]:
    conv = metrics['convergence_time_s']
    return {'convergence_s': duration if conv is None else float(conv),
            'steady_rms_m': float(metrics['steady_rms_range_error_m'])}


def measured_timing(bag: Path, on_range: bool) -> tuple[float, float]:
    """
    ``(transport_delay, tick_jitter)`` of a live run, from its supervisor input log.

    With ticks at the ranges' arrival (``on_range``) the delay is the median from a range's
    header stamp to the tick that took it in, and there is no jitter to model (the ticks follow
    the ranges); on the timer alone it is the delay to the range's receipt, and the jitter that
    of the tick intervals.
    """
    reader = BagReader(bag)
    ticks = _ticks_from_input_log(reader, str(_topic(reader.topics, 'supervisor/inputs')))
    if on_range:
        used = [tk.t - stamp for tk in ticks for _, _, _, stamp in tk.samples if stamp > 0.0]
        return float(np.median(used)), 0.0
    delays = [t - stamp for tk in ticks for _, t, _, stamp in tk.samples if stamp > 0.0]
    # Lateness uniform in [0, J], independent per tick, gives intervals of variance J^2 / 6.
    # (A timer that falls a period behind skips it: lateness against the schedule would
    # accumulate, the intervals do not.)
    intervals = np.diff([tk.t for tk in ticks])
    return float(np.median(delays)), float(np.sqrt(6.0) * np.std(intervals))


def live(config: Path, duration: float, folder: Path) -> tuple[dict[str, float], Path]:
    """One live run of ``config``; its figures from the bag's truth, and the bag."""
    bag = folder / (config.stem + '_bag')
    cmd = [sys.executable, '-m', 'formation_keeper', 'launch', str(config), '--duration',
           str(duration), '--bag', str(bag)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=duration + 120)
    if proc.returncode != 0:
        raise RuntimeError(f'launch failed ({proc.returncode}): '
                           f'{(proc.stdout + proc.stderr)[-2000:]}')
    return _figures(analyze(bag, folder / (config.stem + '_analysis')), duration), bag


def node_ticks_on_range(config: Path) -> bool:
    """Whether the supervisor of ``config`` ticks at the ranges' arrival (the node's default)."""
    data = yaml.safe_load(config.read_text())
    for key, section in data.items():
        if key.endswith('supervisor'):
            return bool(section.get('ros__parameters', {}).get('tick_on_range', True))
    return True


def headless(config: Path, duration: float, delay: float, jitter: float,
             on_range: bool = False) -> dict[str, float]:
    """One headless run of ``config`` with the given timing model (and the node's ticks)."""
    f = ScenarioFile.load(config, {'neighbor_sim': {'transport_delay': delay,
                                                    'tick_jitter': jitter,
                                                    'tick_on_range': on_range}})
    res = simulate(f.scenario, f.supervisor, duration)
    return _figures(res.metrics, duration)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('config', nargs='?', default=str(ROOT / 'config' / 'default.yaml'))
    parser.add_argument('--seeds', type=int, nargs='+', default=[1, 2, 3, 4, 5])
    parser.add_argument('--duration', type=float, default=60.0)
    parser.add_argument('--transport-delay', type=float, default=0.003,
                        help='headless model of the node timing: range/command delay (s)')
    parser.add_argument('--tick-jitter', type=float, default=0.002,
                        help='headless model of the node timing: tick lateness (s)')
    parser.add_argument('--json', default=None)
    args = parser.parse_args()
    rows = []
    started = time.perf_counter()
    on_range = node_ticks_on_range(Path(args.config))
    print(f'the node ticks on the control timer{" and at each range" if on_range else ""}; '
          'headless: ideal (the timer alone, no delays), timed (--transport-delay, '
          "--tick-jitter), measured (the live run's timing)", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for seed in args.seeds:
            config = _with_seed(Path(args.config), seed, folder)
            figures, bag = live(config, args.duration, folder)
            delay, jitter = measured_timing(bag, on_range)
            row = {'seed': seed, 'live': figures,
                   'ideal': headless(config, args.duration, 0.0, 0.0),
                   'timed': headless(config, args.duration, args.transport_delay,
                                     0.0 if on_range else args.tick_jitter, on_range),
                   'measured': headless(config, args.duration, delay, jitter, on_range),
                   'measured_timing': {'transport_delay_s': delay, 'tick_jitter_s': jitter}}
            rows.append(row)
            print(f'seed {seed}: ' + '  '.join(
                f'{k} {row[k]["convergence_s"]:.2f} s / {100 * row[k]["steady_rms_m"]:.2f} cm'
                for k in KINDS) + f'  (measured delay {1e3 * delay:.1f} ms, jitter '
                f'{1e3 * jitter:.1f} ms)', flush=True)
    summary: dict[str, Any] = {}
    for kind in KINDS:
        summary[kind] = {key: float(np.median([r[kind][key] for r in rows]))
                         for key in ('convergence_s', 'steady_rms_m')}
    for kind in KINDS[1:]:
        summary[f'{kind}_over_live_convergence'] = (summary[kind]['convergence_s']
                                                    / summary['live']['convergence_s'])
    print('medians: ' + '  '.join(
        f'{k} {summary[k]["convergence_s"]:.2f} s / {100 * summary[k]["steady_rms_m"]:.2f} cm'
        for k in KINDS))
    print('headless / live convergence: ' + ', '.join(
        f'{k} {summary[f"{k}_over_live_convergence"]:.2f}' for k in KINDS[1:])
        + f' (target within 0.75-1.25); wall {time.perf_counter() - started:.0f} s')
    if args.json:
        Path(args.json).write_text(json.dumps({'rows': rows, 'summary': summary,
                                               'options': vars(args)}, indent=1))


if __name__ == '__main__':
    main()
