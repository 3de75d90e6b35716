"""``python -m meshae``: the command line of :mod:`meshae.cli`."""

from .cli import main

if __name__ == "__main__":
    raise SystemExit(main())
