"""The application layer: command line, input parsing, file formats, plots, studies
and the benchmark. It imports the core; the core never imports it.

``igtrack_jax.app.load_run`` (:func:`igtrack_jax.app.runs.load_run`) reads a run
directory back with the labels of its arrays.

``igtrack_jax.app.enable_compile_cache(path=None)``
(:func:`igtrack_jax.app.exe_cache.enable_compile_cache`) keeps compiled programs on
disk, in the command line's directory unless ``path`` is given, so that a later
Python process loads them instead of compiling them again;
``igtrack_jax.app.disable_compile_cache()`` turns that off. It is off until called
(docs/performance.md, "Compiling once from Python").
"""

__all__ = ["load_run", "RunData", "enable_compile_cache", "disable_compile_cache"]


def __getattr__(name):
    # Lazy, so that importing one application module does not import the others.
    if name in ("load_run", "RunData"):
        from igtrack_jax.app import runs

        return getattr(runs, name)
    if name in ("enable_compile_cache", "disable_compile_cache"):
        from igtrack_jax.app import exe_cache

        return getattr(exe_cache, name)
    raise AttributeError(f"module 'igtrack_jax.app' has no attribute {name!r}")
