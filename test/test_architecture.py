"""
The package's layout holds: no import cycles, dependencies one way, nothing outside the repo.

The import graph is read from the source (``ast``), so it holds every import a module can make:
at module level, inside functions (lazy imports) and under ``if TYPE_CHECKING:``.
"""

from __future__ import annotations

import ast
from pathlib import Path
import re
import subprocess

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'formation_keeper'

# The rooms of the package, and which rooms each may import (besides itself). The README's
# "Layout" table shows, for each room, the rooms that may import it: the inverse of this one;
# test_readme_layout_matches_the_rooms keeps them equal. Most specific prefix wins.
_CORE = frozenset({'formation_keeper.core', 'formation_keeper.core.errors',
                   'formation_keeper.core.types', 'formation_keeper.core.config'})
ROOMS: dict[str, frozenset[str]] = {
    'formation_keeper': frozenset(),                     # __init__: the version only
    'formation_keeper.core.errors': frozenset(),
    'formation_keeper.core.types': frozenset(),
    'formation_keeper.core.config': frozenset({'formation_keeper.core.errors'}),
    'formation_keeper.core': _CORE - {'formation_keeper.core'},
    'formation_keeper.blas': frozenset(),
    'formation_keeper.entry': frozenset({'formation_keeper.blas',
                                         'formation_keeper.core.errors'}),
    'formation_keeper.ros_messages': frozenset({'formation_keeper.core.errors'}),
    'formation_keeper.bag': frozenset({'formation_keeper', 'formation_keeper.core.errors'}),
    'formation_keeper.baselines': _CORE,
    'formation_keeper.analysis': _CORE | {'formation_keeper.bag',
                                          'formation_keeper.ros_messages'},
    'formation_keeper.nodes': _CORE | {'formation_keeper.bag', 'formation_keeper.entry',
                                       'formation_keeper.ros_messages'},
    'formation_keeper.sweep': _CORE | {'formation_keeper.baselines', 'formation_keeper.entry',
                                       'formation_keeper.blas'},
    'formation_keeper.launcher': _CORE | {'formation_keeper.entry'},
    'formation_keeper.bench': _CORE | {'formation_keeper.entry'},
    'formation_keeper.cli': _CORE | {'formation_keeper.entry', 'formation_keeper.blas',
                                     'formation_keeper.bag', 'formation_keeper.analysis',
                                     'formation_keeper.nodes', 'formation_keeper.launcher',
                                     'formation_keeper.sweep', 'formation_keeper.bench'},
    'formation_keeper.__main__': frozenset({'formation_keeper.cli'}),
}
# Rooms that must work without ROS: no rclpy or message package, not even lazily.
ROS_FREE = ('formation_keeper.core', 'formation_keeper.bag', 'formation_keeper.baselines',
            'formation_keeper.entry', 'formation_keeper.blas')
ROS_MODULES = re.compile(r'^(rclpy|rosidl\w*|rosbag2\w*|\w+_msgs|\w+_srvs|\w+_interfaces)\b')


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob('*.py')):
        parts = path.relative_to(ROOT).with_suffix('').parts
        name = '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)
        out[name] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """Every module ``name`` imports (package modules resolved to the module, not a name)."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')
                base = base[:len(base) - node.level + 1]
                module = '.'.join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ''
            submodules = {f'{module}.{a.name}' for a in node.names} & MODULES.keys()
            found.update(submodules)
            if len(submodules) < len(node.names):    # some names are the module's own
                found.add(module)
    return found


GRAPH = {name: {m for m in _imports(name, path) if m in MODULES and m != name}
         for name, path in MODULES.items()}


def _room(module: str) -> str:
    best = ''
    for room in ROOMS:
        if (module == room or module.startswith(room + '.')) and len(room) > len(best):
            best = room
    return best


def test_the_graph_sees_lazy_and_type_only_imports(tmp_path: Path) -> None:
    """The reader finds imports inside functions and under TYPE_CHECKING (it can fail)."""
    source = ('from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n'
              '    from formation_keeper.core.config import SupervisorConfig\n'
              'def f():\n    from formation_keeper import cli\n')
    probe = tmp_path / 'probe_imports.py'
    probe.write_text(source)
    found = _imports('formation_keeper.core.probe', probe)
    assert {'formation_keeper.core.config', 'formation_keeper.cli'} <= found


def test_no_import_cycles() -> None:
    """No cycle of any length among the package's modules (Tarjan's strongly connected sets)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(GRAPH[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    assert not cycles, f'import cycles: {cycles}'


def test_dependencies_point_one_way() -> None:
    """Each module imports only its own room and the rooms that room may import."""
    wrong = []
    for name, deps in sorted(GRAPH.items()):
        room = _room(name)
        assert room, f'{name} is in no room of ROOMS'
        for dep in sorted(deps):
            dep_room = _room(dep)
            if dep_room != room and dep_room not in ROOMS[room]:
                wrong.append(f'{name} -> {dep}')
    assert not wrong, 'imports against the layout:\n' + '\n'.join(wrong)


@pytest.mark.parametrize('room', ROS_FREE)
def test_ros_free_rooms_import_no_ros(room: str) -> None:
    """core, bag, baselines and the entry wrapper never import rclpy or messages, even lazily."""
    bad = [f'{name}: {imp}' for name, path in MODULES.items() if _room(name).startswith(room)
           for imp in sorted(_imports(name, path)) if ROS_MODULES.match(imp)]
    assert not bad, bad


def _path(room: str) -> str:
    """``formation_keeper.core.types`` -> ``core/types.py``; a package -> ``sweep/``."""
    rel = room.removeprefix('formation_keeper.').replace('.', '/')
    return rel + '/' if (PACKAGE / rel).is_dir() else rel + '.py'


def layout_rows() -> dict[str, set[str]]:
    """For each room's path, the paths of the rooms that may import it (itself aside)."""
    rows: dict[str, set[str]] = {}
    for room in ROOMS:
        if room in ('formation_keeper', 'formation_keeper.__main__'):
            continue
        rows[_path(room)] = {_path(r) for r, deps in ROOMS.items() if room in deps and r != room}
    return rows


def test_readme_layout_matches_the_rooms() -> None:
    """The README's layout table lists every room and exactly the rooms that may import it."""
    readme = (ROOT / 'README.md').read_text()
    section = readme.split('\n## Layout\n', 1)[1].split('\n## ', 1)[0]
    found = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip('|').split('|')]
        if len(cells) == 3 and cells[0].startswith('`'):
            found[cells[0].strip('`')] = set(re.findall(r'`([^`]+)`', cells[2])) - {'nothing'}
    assert found == layout_rows()


# Names of files outside this repository that earlier notes cited.
OUTSIDE = re.compile(r'\.\./shared|ALGORITHM\.md|ROS_AND_BAGS\.md|STYLE\.md|/work/')


def test_no_file_refers_outside_the_repository() -> None:
    """No tracked file cites a file that a clone of the repository does not have."""
    files = subprocess.run(['git', 'ls-files'], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    bad = []
    for name in files:
        path = ROOT / name
        if path.suffix not in ('.py', '.md', '.yaml', '.txt', '.toml', '.cfg', '.xml', '') \
                or not path.is_file() or name == 'test/test_architecture.py':
            continue
        for i, line in enumerate(path.read_text(errors='replace').splitlines(), 1):
            if OUTSIDE.search(line):
                bad.append(f'{name}:{i}: {line.strip()}')
    assert not bad, '\n'.join(bad)


def test_markdown_links_stay_inside_the_repository() -> None:
    """Every relative link of the README and docs/ resolves to a file of the repository."""
    bad = []
    for md in [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]:
        for target in re.findall(r'\]\(([^)#\s]+)', md.read_text()):
            if '://' in target or target.startswith('mailto:'):
                continue
            resolved = (md.parent / target).resolve()
            if ROOT not in resolved.parents or not resolved.exists():
                bad.append(f'{md.name}: {target}')
    assert not bad, bad
