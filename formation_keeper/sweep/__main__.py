"""``python -m formation_keeper.sweep``: the ``sweep`` sub-command alone."""

from formation_keeper.sweep.cli import main

if __name__ == '__main__':
    raise SystemExit(main())
