"""``python -m igtrack_jax`` runs the ``igtrack`` command line."""

import sys

from igtrack_jax.app.cli import main

if __name__ == "__main__":
    sys.exit(main())
