"""
Headless benchmarks: cost of one supervisor tick and the real-time factor of ``simulate``.

Usage: ``python benchmarks/bench_core.py [--json PATH] [--duration S]``. A thin wrapper of
:mod:`formation_keeper.bench` (``formation-keeper bench`` runs these and the DDS and recorder
benchmarks): the tick cost is every ``add_range`` of a control tick plus ``update``, timed with
``perf_counter_ns`` inside a converging closed-loop run of the default scenario, after a
warm-up; the real-time factor is simulated seconds per wall-clock second of a whole run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import formation_keeper.bench as bench  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--json', type=Path, default=None)
    parser.add_argument('--duration', type=float, default=bench.DURATION_S)
    args = parser.parse_args()
    out: dict[str, object] = {'machine': bench.machine()}
    u = bench.update_cost(args.duration)
    s = bench.real_time_factor(args.duration)
    out['update'], out['simulate'] = u, s
    print(f'supervisor tick (add_range x {u["samples_per_tick_mean"]:.1f} + update): '
          f'p50 {u["update_us_p50"]:.1f} us, p99 {u["update_us_p99"]:.1f} us over '
          f'{u["updates"]} ticks')
    print(f'simulate: {s["real_time_factor"]:.0f}x real time '
          f'({s["simulate_duration_s"]:.0f} s in {s["simulate_wall_s"]:.2f} s)')
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + '\n')


if __name__ == '__main__':
    main()
