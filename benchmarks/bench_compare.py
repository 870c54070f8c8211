"""
Tick cost and headless speed of this tree against another revision, interleaved, same machine.

Usage: ``python benchmarks/bench_compare.py REV [--rounds N]``. Checks ``REV`` out into a
temporary git worktree, then runs ``formation-keeper bench --no-external`` alternately on that
tree and on this one (``PYTHONPATH`` picks the tree), ``N`` rounds each, so that a change of the
machine's load hits both alike; prints the median, minimum and maximum tick p50 and real-time
factor of each and their ratio. For refactors that must not cost time (the architecture issue:
tick p50 within 10 %).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile

ROOT = Path(__file__).resolve().parents[1]


def _bench(tree: Path, out: Path) -> tuple[float, float]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    subprocess.run([sys.executable, '-m', 'formation_keeper.bench', '--no-external',
                    '--out', str(out)], cwd=ROOT, env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    data = json.loads(out.read_text())
    return float(data['update']['update_us_p50']), float(data['simulate']['real_time_factor'])


def _line(name: str, values: list[float], unit: str) -> str:
    return (f'{name:10s} median {statistics.median(values):8.1f} {unit}  min '
            f'{min(values):8.1f}  max {max(values):8.1f}')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('rev', help='the revision to compare with (e.g. a commit before a change)')
    parser.add_argument('--rounds', type=int, default=8, help='runs of each tree (8)')
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        other = Path(tmp) / 'other'
        subprocess.run(['git', 'worktree', 'add', '--detach', str(other), args.rev], cwd=ROOT,
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            figures: dict[str, list[tuple[float, float]]] = {args.rev: [], 'this tree': []}
            for i in range(args.rounds):
                for name, tree in ((args.rev, other), ('this tree', ROOT)):
                    figures[name].append(_bench(tree, Path(tmp) / f'{i}.json'))
        finally:
            subprocess.run(['git', 'worktree', 'remove', '--force', str(other)], cwd=ROOT,
                           check=False)
    for name, rows in figures.items():
        print(_line(f'{name}:', [r[0] for r in rows], 'us tick p50'))
        print(_line('', [r[1] for r in rows], 'x real time'))
    old, new = (statistics.median(r[0] for r in figures[k]) for k in figures)
    print(f'tick p50 ratio (this tree / {args.rev}): {new / old:.3f}')


if __name__ == '__main__':
    main()
