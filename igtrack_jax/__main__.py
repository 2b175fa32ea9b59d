"""``python -m igtrack_jax`` runs the ``igtrack`` command line."""

from igtrack_jax.app.cli import console_main

if __name__ == "__main__":
    console_main()
