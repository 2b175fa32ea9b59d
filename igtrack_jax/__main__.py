"""``python -m igtrack_jax`` runs the ``igtrack`` command line.

It goes through :func:`igtrack_jax.app.signals.console_entry`, which installs the
start-up signal handler before the command line imports JAX.
"""

from igtrack_jax.app.signals import console_entry

if __name__ == "__main__":
    console_entry()
