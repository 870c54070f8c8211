"""The README's reference tables match the code."""

from __future__ import annotations

from pathlib import Path
import re
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / 'README.md').read_text()


def test_parameter_tables_are_generated_from_the_code() -> None:
    """Blocks between <!-- params:NODE --> markers equal `formation-keeper params NODE`."""
    for node in ('supervisor', 'neighbor_sim', 'formation_sim', 'recorder', 'range_adapter'):
        proc = subprocess.run([sys.executable, '-m', 'formation_keeper', 'params', node],
                              capture_output=True, text=True, cwd=ROOT, timeout=60, check=True)
        block = re.search(rf'<!-- params:{node} -->\n(.*?)\n<!-- /params:{node} -->', README,
                          re.S)
        assert block, f'README has no params:{node} block'
        assert block.group(1).strip() == proc.stdout.strip(), (
            f'README table of {node} is stale: paste the output of '
            f'`formation-keeper params {node}` between its markers')


def test_recorder_and_range_adapter_parameters_are_documented() -> None:
    """Every parameter the recorder and the range adapter declare has a row in the README."""
    from formation_keeper.nodes.range_adapter import RANGE_ADAPTER_PARAMETERS
    from formation_keeper.nodes.recorder import RECORDER_PARAMETERS
    for specs in (RECORDER_PARAMETERS, RANGE_ADAPTER_PARAMETERS):
        declared = {spec.name for spec in specs}
        assert declared
        for name in declared:
            assert f'| `{name}` |' in README, name


def test_cli_commands_are_documented() -> None:
    """Every sub-command of formation-keeper appears in the README's command table."""
    from formation_keeper.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == 'command')
    for name in sub.choices:  # type: ignore[union-attr]
        assert f'`formation-keeper {name}' in README, name


def test_readme_has_the_two_commands() -> None:
    """The newcomer's two commands, and the Makefile targets behind them."""
    assert 'make demo' in README and 'make test' in README
    makefile = (ROOT / 'Makefile').read_text()
    assert re.search(r'^demo:', makefile, re.M) and re.search(r'^test:', makefile, re.M)
    assert 'make test' in (ROOT / '.ci' / 'run').read_text()
