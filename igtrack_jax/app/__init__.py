"""The application layer: command line, input parsing, file formats, plots, studies
and the benchmark. It imports the core; the core never imports it.

``igtrack_jax.app.load_run`` (:func:`igtrack_jax.app.runs.load_run`) reads a run
directory back with the labels of its arrays.
"""

__all__ = ["load_run", "RunData"]


def __getattr__(name):
    # Lazy, so that importing one application module does not import the others.
    if name in ("load_run", "RunData"):
        from igtrack_jax.app import runs

        return getattr(runs, name)
    raise AttributeError(f"module 'igtrack_jax.app' has no attribute {name!r}")
