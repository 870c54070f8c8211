"""Allow ``python -m formation_keeper`` to behave like the ``formation-keeper`` command."""

from formation_keeper.cli import main

if __name__ == '__main__':
    raise SystemExit(main())
