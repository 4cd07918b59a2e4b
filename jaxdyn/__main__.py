"""``python -m jaxdyn``: see ``jaxdyn.cli`` (``demo``, ``info PATH``)."""

import sys

from .cli import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
