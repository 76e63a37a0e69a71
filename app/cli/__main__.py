"""``python -m app.cli``: the ``cockpit`` command."""

import sys

from . import main

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
