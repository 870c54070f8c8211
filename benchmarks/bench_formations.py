"""
Formations of many robots (headless): the targets of docs/benchmarks.md Sec. 7, measured.

Usage::

    python benchmarks/bench_formations.py six [--path straight|arc] [--seeds 1 2 3]
        [--duration S] [--threshold M] [--within S] [--speed MPS] [--radius M] [--fine-mode]
        [--config FILE] [--json FILE]
    python benchmarks/bench_formations.py sweep [--trials 200] [--seed 0] [--jobs 2]
        [--duration 180] [--out DIR]

``six`` runs config/six_robots.yaml (three leaders, three followers in a chain) for each seed,
on its arc or, with ``--path straight``, on a straight line at ``--speed`` along +x
(``--radius`` and ``--speed`` set the arc: ``path_segments [0, speed, speed / radius]``), with
the file's supervisors (the defaults: the station schedule), or the fine mode alone with
``--fine-mode`` (``track_estimator_margin: 0`` for every follower). It prints each follower's
convergence time (under ``--threshold`` to the end of the run), steady RMS (second half of the
run) and its distance from its target at the end, and whether every follower met "under the
threshold within ``--within`` s" and, with ``--rms``, "steady RMS at most that".

``sweep`` draws ``--trials`` random formations of 4 to 10 agents (uniform): the leaders a
random triangle as the single-agent sweep draws it (``formation_keeper.sweep.random_triangle``,
sides 2-8 m), at a random orientation; each follower, in turn, ranges to 2 or 3 (uniform)
agents drawn among those placed before it, its target 1.5-6 m from their centroid at a uniform
bearing, every desired distance 1-10 m, every agent at least 1 m from the others' places, and
``sigma_min(G) / sigma_max(G) >= 0.2`` (eq. 13, eq. 17 for two neighbours). Every follower
starts 2-15 m from its target at a uniform bearing and heading (unknown to its supervisor,
full-circle cover), 5 cm range noise at 50 Hz, the formation moving straight at 0-0.4 m/s in a
uniform direction, default supervisors. A trial succeeds when every follower is under 5 cm to
the end of the ``--duration`` (180 s) run (the formation's convergence time exists). Writes
``formations.csv`` (one row per trial, the worst follower described) and ``summary.md``, and
prints the success rate and the failures. Trial ``i`` draws from
``numpy.random.default_rng([seed, i])``: the same formation whatever ``--jobs``. Variants:
``--neighbours LO HI`` (neighbours per follower), ``--two-start LO HI`` (the start distance of
the followers with two neighbours, the same draw rescaled) and ``--bearing-condition C`` (a
follower's bearings to its neighbours spread at least that much, see
:data:`BEARING_CONDITION`).
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import math
from multiprocessing import Pool
from pathlib import Path
import sys
import time
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from formation_keeper.blas import limit_blas_threads  # noqa: E402
from formation_keeper.core.config import load_params_sections  # noqa: E402
from formation_keeper.core.formation import Formation, formation_from_sections  # noqa: E402
from formation_keeper.core.formation_sim import simulate_formation  # noqa: E402
from formation_keeper.core.geometry import cross2, g_matrix, rotation  # noqa: E402
from formation_keeper.sweep import random_triangle  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'six_robots.yaml'
FINE_MODE = {'track_estimator_margin': 0.0}
#: Random formations: agents, neighbours, distances (m), starts (m), speed (m/s).
AGENTS = (4, 10)
NEIGHBOURS = (2, 3)
TARGET_RADIUS = (1.5, 6.0)
DESIRED = (1.0, 10.0)
SEPARATION = 1.0
MIN_CONDITION = 0.2
#: Least sigma_min / sigma_max of the unit vectors from a follower's neighbours to its target
#: (``--bearing-condition``): how well its place is fixed by theirs (an error of a neighbour's
#: position moves the target by up to 1 / sigma_min times it); eq. 13 does not depend on the
#: target, so the condition on G does not bound it for three neighbours. 0 (any) by default:
#: 0.2 was measured to change the sweep's success by one trial (docs/benchmarks.md Sec. 7).
BEARING_CONDITION = 0.0
START = (2.0, 15.0)
SPEED_MAX = 0.4
NOISE = 0.05


# ------------------------------------------------------------------------------- six robots
def six_formation(config: Path, path: str, speed: float, radius: float,
                  fine_mode: bool) -> Formation:
    """config/six_robots.yaml on the chosen path, with the fine mode alone if asked."""
    sections = copy.deepcopy(load_params_sections(config))
    for key, params in sections:
        node = key.strip('/').split('/')[-1]
        if node == 'neighbor_sim':
            if path == 'straight':
                params['path_segments'] = []
                params['formation_velocity'] = [speed, 0.0]
            elif path == 'arc' and radius > 0.0:
                params['path_segments'] = [0.0, speed, speed / radius]
                params['formation_velocity'] = [1.0, 0.0]
        elif node == 'supervisor' and fine_mode:
            params.update(FINE_MODE)
    return formation_from_sections(sections)


def cmd_six(args: argparse.Namespace) -> int:
    """The six-robot targets: per seed and follower, convergence and steady RMS."""
    formation = six_formation(Path(args.config), args.path, args.speed, args.radius,
                              args.fine_mode)
    rows = []
    met = True
    for seed in args.seeds:
        started = time.perf_counter()
        result = simulate_formation(formation, args.duration, seed=seed,
                                    threshold=args.threshold)
        wall = time.perf_counter() - started
        for name, m in result.metrics['followers'].items():
            conv = m['convergence_time_s']
            ok = conv is not None and conv <= args.within and (
                args.rms is None or m['steady_rms_range_error_m'] <= args.rms)
            met = met and ok
            rows.append({'seed': seed, 'follower': name, 'convergence_time_s': conv,
                         'steady_rms_m': m['steady_rms_range_error_m'],
                         'final_target_distance_m': m['final_target_distance_m'],
                         'met': ok, 'wall_s': wall})
            print(f'seed {seed} {name}: converged '
                  + ('never' if conv is None else f'in {conv:6.2f} s')
                  + f', steady RMS {m["steady_rms_range_error_m"] * 100:5.2f} cm, target off '
                  f'{m["final_target_distance_m"] * 100:5.2f} cm at the end'
                  + ('' if ok else '  <- misses'), flush=True)
    what = (f'every follower under {args.threshold * 100:g} cm within {args.within:g} s'
            + ('' if args.rms is None else f', steady RMS <= {args.rms * 100:g} cm'))
    print(f'{args.path}, {"fine mode alone" if args.fine_mode else "file supervisors"}: '
          f'{what}: {"met" if met else "NOT met"} on seeds {args.seeds}')
    if args.json:
        Path(args.json).write_text(json.dumps({'rows': rows, 'met': met}, indent=2) + '\n')
    return 0 if met else 1


# --------------------------------------------------------------------- random formations
def _condition(matrix: np.ndarray) -> float:
    s = np.linalg.svd(matrix, compute_uv=False)
    return float(s[-1] / s[0])


def random_sections(rng: np.random.Generator, bearing_condition: float = BEARING_CONDITION,
                    two_start: tuple[float, float] | None = None,
                    neighbours: tuple[int, int] = NEIGHBOURS
                    ) -> tuple[list[tuple[str, dict[str, Any]]], dict[str, Any]]:
    """
    The sections of one random formation (module docstring) and what describes it.

    ``bearing_condition``: the least :data:`BEARING_CONDITION` a follower's place may have (0:
    any). ``two_start``: the start distance range of followers with two neighbours (the same
    draw, rescaled from :data:`START`), None: :data:`START`. ``neighbours``: the range of a
    follower's neighbour count (:data:`NEIGHBOURS`).
    """
    agents = int(rng.integers(AGENTS[0], AGENTS[1] + 1))
    shape, _ = random_triangle(rng)
    world = shape @ rotation(rng.uniform(-math.pi, math.pi)).T
    names = ['l1', 'l2', 'l3']
    places = list(world)
    depth = dict.fromkeys(names, 0)
    followers: list[dict[str, Any]] = []
    while len(places) < agents:
        name = f'f{len(followers) + 1}'
        count = int(rng.integers(neighbours[0], neighbours[1] + 1))
        pick = rng.choice(len(places), size=count, replace=False)
        nb = np.array([places[i] for i in pick])
        radius = rng.uniform(*TARGET_RADIUS)
        bearing = rng.uniform(0.0, 2.0 * math.pi)
        target = nb.mean(axis=0) + radius * np.array([math.cos(bearing), math.sin(bearing)])
        desired = np.linalg.norm(nb - target[None, :], axis=1)
        others = np.linalg.norm(np.array(places) - target[None, :], axis=1)
        g = g_matrix(nb, target)
        bearings = (target[None, :] - nb) / desired[:, None]
        if desired.min() < DESIRED[0] or desired.max() > DESIRED[1] \
                or others.min() < SEPARATION or _condition(g) < MIN_CONDITION \
                or _condition(bearings) < bearing_condition:
            continue     # draw again (the draws of a trial stay fixed by its seed)
        nbr_names = [names[i] for i in pick]
        start_r = rng.uniform(*START)
        if count == 2 and two_start is not None:
            start_r = two_start[0] + (start_r - START[0]) / (START[1] - START[0]) * (
                two_start[1] - two_start[0])
        start_b = rng.uniform(0.0, 2.0 * math.pi)
        sup: dict[str, Any] = {
            'neighbor_names': nbr_names,
            'desired_distances': [float(d) for d in desired],
            'nominal_neighbor_positions': [float(v) for v in (nb - nb[0]).ravel()]}
        if count == 2:
            sup['target_side'] = 1 if cross2(nb[1] - nb[0], target - nb[0]) >= 0 else -1
        followers.append({'name': name, 'sup': sup, 'heading': rng.uniform(-math.pi, math.pi),
                          'start': target + start_r * np.array([math.cos(start_b),
                                                                math.sin(start_b)]),
                          'start_distance': start_r, 'neighbours': count,
                          'bearing_condition': _condition(bearings)})
        depth[name] = 1 + max(depth[n] for n in nbr_names)
        names.append(name)
        places.append(target)
    speed = rng.uniform(0.0, SPEED_MAX)
    direction = rng.uniform(-math.pi, math.pi)
    truth = {'neighbor_names': ['l1', 'l2', 'l3'],
             'neighbor_positions': [float(v) for v in world.ravel()],
             'formation_velocity': [speed * math.cos(direction), speed * math.sin(direction)],
             'noise_std': NOISE, 'range_rate': 50.0, 'seed': int(rng.integers(1, 2**31 - 1)),
             'follower_names': [f['name'] for f in followers],
             'follower_positions': [float(v) for f in followers for v in f['start']],
             'follower_headings': [float(f['heading']) for f in followers]}
    sections = [('/**/neighbor_sim', truth)]
    sections += [(f'/{f["name"]}/supervisor', f['sup']) for f in followers]
    info = {'agents': agents, 'speed_mps': speed,
            'two_neighbour_followers': sum(f['neighbours'] == 2 for f in followers),
            'chain_depth': max(depth.values()),
            'depth': depth, 'followers': {f['name']: f for f in followers}}
    return sections, info


def run_random(task: tuple[int, int, float, float, tuple[float, float] | None,
                           tuple[int, int]]) -> dict[str, Any]:
    """One random formation's run: a row describing it and its worst follower."""
    seed, index, duration, bearing_condition, two_start, neighbours = task
    limit_blas_threads()
    sections, info = random_sections(np.random.default_rng([seed, index]), bearing_condition,
                                     two_start, neighbours)
    row: dict[str, Any] = {'trial': index, 'agents': info['agents'],
                           'followers': info['agents'] - 3, 'speed_mps': info['speed_mps'],
                           'two_neighbour_followers': info['two_neighbour_followers'],
                           'chain_depth': info['chain_depth']}
    started = time.perf_counter()
    try:
        formation = formation_from_sections(sections)
        result = simulate_formation(formation, duration)
    except Exception as exc:  # a crash is a failed trial with its reason, not a lost sweep
        row.update(success=False, error=f'{type(exc).__name__}: {exc}')
        return row
    total = result.metrics['formation']
    worst = total['slowest_follower']
    m = result.metrics['followers'][worst]
    f = info['followers'][worst]
    row.update(success=bool(total['converged']), convergence_time_s=total['convergence_time_s'],
               max_steady_rms_m=total['max_steady_rms_range_error_m'],
               followers_converged=total['followers_converged'], worst_follower=worst,
               worst_neighbours=f['neighbours'], worst_depth=info['depth'][worst],
               worst_start_distance_m=f['start_distance'],
               worst_bearing_condition=f['bearing_condition'],
               worst_convergence_time_s=m['convergence_time_s'],
               worst_steady_rms_m=m['steady_rms_range_error_m'],
               worst_final_error_m=m['final_range_error_m'],
               worst_target_distance_m=m['final_target_distance_m'],
               wall_s=time.perf_counter() - started, error='')
    return row


def cmd_sweep(args: argparse.Namespace) -> int:
    """The random-formation sweep: success rate and failures."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    two = tuple(args.two_start) if args.two_start else None
    tasks = [(args.seed, i, args.duration, args.bearing_condition, two,
              (args.neighbours[0], args.neighbours[1])) for i in range(args.trials)]
    rows: list[dict[str, Any]] = []
    started = time.perf_counter()
    with Pool(args.jobs) as pool:
        for row in pool.imap_unordered(run_random, tasks):
            rows.append(row)
            done = len(rows)
            ok = sum(r['success'] for r in rows)
            bar = '#' * (30 * done // args.trials)
            print(f'\r[{bar:<30}] {done}/{args.trials} trials, {ok} succeeded, '
                  f'{time.perf_counter() - started:.0f} s', end='', file=sys.stderr, flush=True)
    print(file=sys.stderr)
    rows.sort(key=lambda r: r['trial'])
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with (out / 'formations.csv').open('w', newline='') as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    summary = _summary(rows, args, time.perf_counter() - started)
    (out / 'summary.md').write_text(summary)
    print(summary)
    return 0


def _summary(rows: list[dict[str, Any]], args: argparse.Namespace, wall: float) -> str:
    """The summary of a sweep (Markdown): success overall, by size, the failures."""
    ok = [r for r in rows if r['success']]
    conv = np.array([r['convergence_time_s'] for r in ok], dtype=float)
    lines = [f'# {len(rows)} random formations (seed {args.seed}, {args.duration:g} s, '
             f'{wall:.0f} s wall on {args.jobs} processes)', '',
             f'{args.neighbours[0]}-{args.neighbours[1]} neighbours per follower; bearing '
             f'condition >= {args.bearing_condition:g}; followers with two neighbours '
             'start ' + ('%g-%g m' % tuple(args.two_start) if args.two_start
                         else '%g-%g m' % START) + ' from their targets', '',
             f'success (every follower under 5 cm to the end): {len(ok)}/{len(rows)} = '
             f'{100.0 * len(ok) / max(len(rows), 1):.1f} %'
             + (f'; formation convergence median {np.median(conv):.1f} s, p95 '
                f'{np.percentile(conv, 95):.1f} s, max {conv.max():.1f} s' if conv.size else ''),
             '', '| agents | trials | success | median formation convergence (s) |',
             '| --- | --- | --- | --- |']
    for agents in range(AGENTS[0], AGENTS[1] + 1):
        sel = [r for r in rows if r['agents'] == agents]
        good = [r['convergence_time_s'] for r in sel if r['success']]
        if sel:
            lines.append(f'| {agents} | {len(sel)} | {100.0 * len(good) / len(sel):.1f} % | '
                         + (f'{np.median(good):.1f}' if good else '-') + ' |')
    fails = [r for r in rows if not r['success']]
    lines += ['', f'failures ({len(fails)}):', '']
    if fails:
        lines += ['| trial | agents | chain depth | worst follower | its neighbours | its depth '
                  '| its bearing condition | its start (m) | its steady RMS (m) '
                  '| its final error (m) | error |',
                  '| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |']
        for r in fails:
            if r.get('error'):
                lines.append(f'| {r["trial"]} | {r["agents"]} | {r["chain_depth"]} | | | | | '
                             f'| | | {r["error"]} |')
                continue
            lines.append(f'| {r["trial"]} | {r["agents"]} | {r["chain_depth"]} | '
                         f'{r["worst_follower"]} | {r["worst_neighbours"]} | '
                         f'{r["worst_depth"]} | {r["worst_bearing_condition"]:.2f} | '
                         f'{r["worst_start_distance_m"]:.1f} | '
                         f'{r["worst_steady_rms_m"]:.4f} | {r["worst_final_error_m"]:.4f} | |')
    return '\n'.join(lines) + '\n'


def main() -> int:
    """Parse the command line and run a benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    p = sub.add_parser('six', help='config/six_robots.yaml per seed')
    p.add_argument('--config', default=str(CONFIG))
    p.add_argument('--path', choices=('straight', 'arc'), default='arc')
    p.add_argument('--seeds', type=int, nargs='+', default=[1, 2, 3, 4, 5])
    p.add_argument('--duration', type=float, default=120.0)
    p.add_argument('--threshold', type=float, default=0.05)
    p.add_argument('--within', type=float, default=60.0)
    p.add_argument('--rms', type=float, default=None, help='steady RMS bound, m')
    p.add_argument('--speed', type=float, default=0.3, help='m/s (straight; arc with --radius)')
    p.add_argument('--radius', type=float, default=0.0, help='arc radius, m (0: the file)')
    p.add_argument('--fine-mode', action='store_true', help='track_estimator_margin: 0')
    p.add_argument('--json', default=None)
    p.set_defaults(func=cmd_six)
    p = sub.add_parser('sweep', help='random formations of 4-10 agents')
    p.add_argument('--trials', type=int, default=200)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--jobs', type=int, default=2)
    p.add_argument('--duration', type=float, default=180.0)
    p.add_argument('--out', default='formations_sweep')
    p.add_argument('--bearing-condition', type=float, default=BEARING_CONDITION,
                   help=f'least bearing condition of a follower ({BEARING_CONDITION}; 0: any)')
    p.add_argument('--neighbours', type=int, nargs=2, default=list(NEIGHBOURS),
                   metavar=('LO', 'HI'), help='neighbours per follower (2 3)')
    p.add_argument('--two-start', type=float, nargs=2, default=None, metavar=('LO', 'HI'),
                   help='start distance range of the followers with two neighbours (m)')
    p.set_defaults(func=cmd_sweep)
    args = parser.parse_args()
    limit_blas_threads()
    return int(args.func(args))


if __name__ == '__main__':
    raise SystemExit(main())
