"""SIGINT and SIGTERM at any moment (igtrack_jax.app.signals, docs/reliability.md).

Oracles:
* the handlers themselves, in small interpreters that load ``signals.py`` alone (no
  JAX): a signal that lands in a garbage collector callback or a weakref callback is
  raised after it, not swallowed, and nothing is printed; a signal inside the package's
  writers is raised after the write; a second signal ends the process at once, with
  status 130 and the one line, even while the main thread is blocked in C; the start-up
  handler ends the process with 130 / 143 and one line.
* the command line (``python -m igtrack_jax``): an interrupted ``table2`` exits 130 with
  exactly one line on standard error (no "Traceback", no "Exception ignored"), and
  ``--resume`` then writes the files of an uninterrupted run (timings aside); an
  interrupt while the interpreter is still importing JAX exits 130 with one line too
  (the entry point installs its handler before it imports JAX).
* slow: under CPU load (two busy processes), 13 interrupts spread from the first second
  to the end of ``table2``, ``sweep --grid`` and a chunked ``run``: each exits 130 or 143
  with one line and no traceback, and ``--resume`` reproduces the uninterrupted files.

The subprocesses use their own compile cache (a temporary directory), so that the
first command compiles and the later ones load.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SIGNALS_PY = ROOT / "igtrack_jax" / "app" / "signals.py"

# --------------------------------------------------------------------------- the handlers

#: Loads signals.py on its own (stdlib only), under its package name.
_LOAD = f"""
import importlib.util, sys
spec = importlib.util.spec_from_file_location("igtrack_jax.app.signals", {str(SIGNALS_PY)!r})
sig = importlib.util.module_from_spec(spec)
spec.loader.exec_module(sig)
"""


def _script(body: str, *, timeout: float = 60.0, signals_at=(), sig=signal.SIGINT):
    """Run ``body`` (after :data:`_LOAD`) in a fresh interpreter; send ``sig`` at each time
    of ``signals_at`` [s] after it printed ``READY``. Returns (status, stdout, stderr)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", _LOAD + textwrap.dedent(body)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "READY"
    t0 = time.monotonic()
    for t in signals_at:
        time.sleep(max(0.0, t - (time.monotonic() - t0)))
        if proc.poll() is None:
            proc.send_signal(sig)
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def test_signal_in_a_gc_callback_is_raised_after_it():
    """A garbage collector callback that takes most of the time (as JAX's
    ``_xla_gc_callback`` can): the interrupt is raised outside it, nothing is printed."""
    status, out, err = _script(
        """
        import gc, os, time
        inside = []
        def slow_callback(phase, info):
            inside.append(True)
            time.sleep(0.05)
            inside.pop()
        gc.callbacks.append(slow_callback)
        print("READY", flush=True)
        try:
            with sig.interrupts_raise():
                t0 = time.monotonic()
                while time.monotonic() - t0 < 20:
                    gc.collect()
            print("not interrupted")
        except sig.Interrupted as e:
            late = time.monotonic() - t0 > 10
            print("interrupted", e.status, "inside" if inside else "outside", "late" if late else "soon")
    """,
        signals_at=[0.3],
    )
    assert (status, out.split(), err) == (0, ["interrupted", "130", "outside", "soon"], "")


def test_signal_swallowed_in_a_weakref_callback_is_raised_again():
    """A weakref callback is not recognised beforehand: the interrupt raised in it is
    swallowed by the interpreter, which hands it to :data:`sys.unraisablehook`; it is
    not printed and is raised again outside."""
    status, out, err = _script(
        """
        import time, weakref
        class Thing:
            pass
        def slow_callback(ref):
            time.sleep(0.05)
        print("READY", flush=True)
        try:
            with sig.interrupts_raise():
                t0 = time.monotonic()
                while time.monotonic() - t0 < 20:
                    t = Thing()
                    r = weakref.ref(t, slow_callback)
                    del t
            print("not interrupted")
        except sig.Interrupted as e:
            print("interrupted", e.status, "late" if time.monotonic() - t0 > 10 else "soon")
    """,
        signals_at=[0.3],
    )
    assert (status, out.split(), err) == (0, ["interrupted", "130", "soon"], "")


def test_signal_during_a_write_is_raised_after_the_write():
    """Inside the package's writers (here a function of a module named like
    ``igtrack_jax.app.formats``, 0.3 s long) the interrupt waits for the write to end,
    and is raised in the work after it."""
    status, out, err = _script(
        """
        import time, types
        formats = types.ModuleType("igtrack_jax.app.formats")
        exec(
            "import time\\n"
            "def write(log):\\n"
            "    log.append('start')\\n"
            "    t0 = time.monotonic()\\n"
            "    while time.monotonic() - t0 < 0.3:\\n"
            "        pass\\n"
            "    log.append('end')\\n", formats.__dict__)
        log = []
        print("READY", flush=True)
        try:
            with sig.interrupts_raise():
                while True:
                    formats.write(log)
                    t0 = time.monotonic()
                    while time.monotonic() - t0 < 0.1:
                        pass
                    log.append("between")
        except sig.Interrupted as e:
            print("interrupted", e.status, log[-1], log.count("start") - log.count("end"))
    """,
        signals_at=[0.15],
        sig=signal.SIGTERM,
    )
    assert (status, out.split(), err) == (0, ["interrupted", "143", "end", "0"], "")


def test_second_signal_ends_the_process_while_the_main_thread_is_blocked():
    """The main thread is blocked in C (it cannot run a Python handler): the first
    SIGINT is recorded, the second ends the process at once with 130 and one line."""
    t0 = time.monotonic()
    status, out, err = _script(
        """
        import ctypes, signal
        with sig.interrupts_raise(lambda e: f"igtrack: interrupted by {e.name}: the line"):
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
            print("READY", flush=True)
            ctypes.CDLL(None).sleep(30)
        print("returned")
    """,
        signals_at=[0.3, 0.8],
    )
    assert time.monotonic() - t0 < 20
    assert (status, out, err) == (130, "", "igtrack: interrupted by SIGINT: the line\n")


def test_signal_during_a_compilation_is_raised_after_it():
    """A signal that arrives while XLA compiles (``jax.stages.Lowered.compile``) is
    raised once the executable is returned (outside that call). Raised as the compilation returns (what the
    handler did before), it left JAX's caches in a state that freeing them crashed on:
    ``jax.clear_caches()`` or the interpreter's teardown ended with a segmentation
    fault. Here both run, and the process exits 0."""
    script = f"""
import os, signal, sys, threading, time
sys.path.insert(0, {str(ROOT)!r})
import jax, jax.numpy as jnp
from igtrack_jax.app import signals

def chain(x):
    for i in range(200):
        x = jnp.sin(x) * jnp.cos(x + i) + jnp.tanh(x * 0.001 * i)
    return x

lowered = jax.jit(chain).lower(jnp.ones(8))
sent, end = [], 1e30
try:
    with signals.interrupts_raise():
        threading.Timer(0.2, lambda: sent.append(time.monotonic())
                        or os.kill(os.getpid(), signal.SIGINT)).start()
        start = time.monotonic()
        lowered.compile()
        end = time.monotonic()
        while time.monotonic() - end < 20:
            pass
    print("not interrupted")
except signals.Interrupted as e:
    during = bool(sent) and start < sent[0] < end
    tb, codes = e.__traceback__, []
    while tb is not None:
        codes.append(tb.tb_frame.f_code)
        tb = tb.tb_next
    inside = jax.stages.Lowered.compile.__code__ in codes
    print("interrupted", "inside" if inside else "after", "during" if during else "before")
jax.clear_caches()
"""
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=600
    )
    assert (proc.returncode, proc.stdout.split()) == (0, ["interrupted", "after", "during"]), (
        proc.stdout,
        proc.stderr,
    )


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_start_up_handler_exits_with_one_line(sig, status):
    got, out, err = _script(
        """
        import time
        sig.install_early("igtrack", ["run", "--out", "x"])
        print("READY", flush=True)
        while True:
            sum(range(1000))
    """,
        signals_at=[0.2],
        sig=sig,
    )
    name = signal.Signals(sig).name
    assert (got, out) == (status, "")
    assert err == (
        f"igtrack: interrupted by {name}: no output file was written (nothing "
        "partial); run the command again\n"
    )


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_during_the_interpreters_teardown_is_ignored(sig):
    """A signal while the interpreter frees its modules, after the last exit handler, is
    ignored: the command has finished, the process exits with its status, no line."""

    got, out, err = _script(
        """
        import sys, time

        class SlowTeardown:  # freed with the module, after the exit handlers
            def __del__(self):
                print("READY", flush=True)
                time.sleep(1.5)

        sig.install_early("igtrack", ["run", "--out", "x"])
        sys.modules["__main__"].slow = SlowTeardown()
        sys.exit(0)
    """,
        signals_at=[0.3],
        sig=sig,
    )
    assert (got, out, err) == (0, "", "")


# --------------------------------------------------------------------------- the executable's exit


class _Exited(Exception):
    pass


@pytest.fixture
def console(monkeypatch):
    """``cli.console_main`` with ``main`` returning ``status``, the start-up handler not
    installed in this process, and ``os._exit`` raising :class:`_Exited`."""
    import io

    from igtrack_jax.app import cli, signals

    class Closed(io.StringIO):
        def flush(self):
            raise BrokenPipeError

    def run(status, *, fast=False, profiler=False, interrupted=False):
        calls = []
        monkeypatch.setattr(cli, "main", lambda: print("to stderr", file=sys.stderr) or status)
        monkeypatch.setattr(signals, "install_early", lambda prog: calls.append("early"))
        monkeypatch.setattr(signals, "finished", lambda s: calls.append(("finished", s)))
        monkeypatch.setattr(signals, "interrupted", lambda: interrupted)
        monkeypatch.setattr(os, "_exit", lambda s: (_ for _ in ()).throw(_Exited(s)))
        monkeypatch.setattr("logging.shutdown", lambda: calls.append("logging"))
        monkeypatch.setattr(sys, "stdout", Closed())
        err = io.StringIO()
        monkeypatch.setattr(sys, "stderr", err)
        monkeypatch.setattr(sys, "gettrace", lambda: None)
        monkeypatch.setattr(sys, "getprofile", lambda: object() if profiler else None)
        if fast:
            monkeypatch.setenv("IGTRACK_FAST_EXIT", "1")
        else:
            monkeypatch.delenv("IGTRACK_FAST_EXIT", raising=False)
        try:
            cli.console_main()
        except (SystemExit, _Exited) as e:
            how = "sys.exit" if isinstance(e, SystemExit) else "os._exit"
            code = e.code if isinstance(e, SystemExit) else e.args[0]
            return how, code, calls, err.getvalue()
        raise AssertionError("console_main returned")

    return run


def test_console_main_exits_as_usual_with_mains_status(console):
    """The handler goes in first; the streams are flushed (a closed stdout is not an
    error); the interpreter exits as usual, exit handlers and teardown included."""
    assert console(3) == ("sys.exit", 3, ["early", ("finished", 3)], "to stderr\n")


@pytest.mark.parametrize("status, interrupted", [(130, True), (143, True), (130, False)])
def test_console_main_after_an_interrupt_ends_without_exit_handlers(console, status, interrupted):
    how, code, calls, _ = console(status, interrupted=interrupted)
    assert (how, code) == ("os._exit", status) and "logging" not in calls


def test_console_main_fast_exit_is_opt_in(console):
    """``IGTRACK_FAST_EXIT=1``: logging is shut down and the teardown skipped, except
    under a profiler or a tracer."""
    how, code, calls, _ = console(0, fast=True)
    assert (how, code) == ("os._exit", 0) and "logging" in calls
    how, code, calls, _ = console(0, fast=True, profiler=True)
    assert (how, code) == ("sys.exit", 0) and "logging" not in calls


# --------------------------------------------------------------------------- the command line

TABLE2 = [
    "table2",
    "--trials",
    "2",
    "--steps",
    "4",
    "--horizon",
    "2",
    "--objectives",
    "kf",
    "--quiet",
]
GRID = [
    "sweep",
    "--grid",
    "sigma_r=1e-4,8e-4",
    "--trials",
    "4",
    "--steps",
    "3",
    "--horizons",
    "2",
    "--chunk-size",
    "2",
    "--quiet",
]
RUN = [
    "run",
    "--trials",
    "6",
    "--steps",
    "3",
    "--horizon",
    "2",
    "--chunk-size",
    "2",
    "--metrics-only",
    "--quiet",
]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """The subprocesses' environment: this package, a compile cache of their own, and
    matplotlib's font cache built here first (on a fresh machine matplotlib prints a line
    while it builds it, which is not the command's output)."""
    import matplotlib
    import matplotlib.font_manager  # noqa: F401  (builds the font cache once)

    cache = tmp_path_factory.mktemp("cache")
    e = {k: v for k, v in os.environ.items() if k != "IGTRACK_NO_COMPILE_CACHE"}
    return {
        **e,
        "PYTHONPATH": str(ROOT),
        "XDG_CACHE_HOME": str(cache),
        "MPLCONFIGDIR": matplotlib.get_cachedir(),
    }


def _igtrack(argv, env, out_dir):
    return subprocess.Popen(
        [sys.executable, "-m", "igtrack_jax", *map(str, argv), "--out", str(out_dir)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _finish(argv, env, out_dir, timeout=1800):
    proc = _igtrack(argv, env, out_dir)
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err
    return err


def _saved(out_dir: Path) -> int:
    units = out_dir / ".units"
    return sum(1 for p in units.glob("*.json") if p.name != "run.json") if units.is_dir() else 0


def _interrupt(
    argv, env, out_dir, *, at=None, when=None, sig=signal.SIGINT, twice=False, timeout=1800
):
    """Start the command, send ``sig`` ``at`` seconds after the start or once ``when()``
    holds (a second one 50 ms later if ``twice``); returns (status, stderr, sent)."""
    proc = _igtrack(argv, env, out_dir)
    t0 = time.monotonic()
    sent = None
    while proc.poll() is None:
        if (at is not None and time.monotonic() - t0 >= at) or (when is not None and when()):
            proc.send_signal(sig)
            sent = time.monotonic() - t0
            if twice:
                time.sleep(0.05)
                if proc.poll() is None:
                    proc.send_signal(sig)
            break
        if time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail("the command did not reach the moment of the signal")
        time.sleep(0.01)
    _, err = proc.communicate(timeout=timeout)
    _interrupt.exit_after = None if sent is None else time.monotonic() - t0 - sent
    return proc.returncode, err, sent


def _check_one_line(status, err, sig=signal.SIGINT):
    lines = err.splitlines()
    assert status == 128 + sig, err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"igtrack: interrupted by {signal.Signals(sig).name}"), err
    assert "Traceback" not in err and "Exception ignored" not in err


def _table2_doc(out_dir: Path) -> dict:
    doc = json.loads((out_dir / "table2.json").read_text())
    doc.pop("wall_time_s")
    for row in doc["cells"].values():
        for cell in row.values():
            for k in (
                "decision_time_s",
                "single_decision_latency_s",
                "compile_time_s",
                "run_time_s",
            ):
                cell.pop(k)
    for r in doc["ratios"].values():
        for k in ("amortised", "single_decision"):
            r.pop(k)
    return doc


def _grid_doc(out_dir: Path) -> dict:
    doc = json.loads((out_dir / "sweep.json").read_text())
    for k in ("wall_time_s", "machine"):
        doc.pop(k)
    for row in doc["rows"]:
        row.pop("decision_time_s")
    for c in doc["calls"]:
        for k in ("compile_time_s", "compiled_now", "run_time_s", "decision_time_s"):
            c.pop(k)
    return doc


def _run_doc(out_dir: Path) -> dict:
    doc = json.loads((out_dir / "summary.json").read_text())
    for k in ("decision_time_s", "compile_time_s", "wall_time_s"):
        doc.pop(k)
    return doc


#: Per command: the arrays file, the arrays that are timings, and the JSON without timings.
RESULTS = {
    "table2": ("table2_errors.npz", (), _table2_doc),
    "sweep": ("sweep.npz", ("decision_time_s",), _grid_doc),
    "run": ("summaries.npz", (), _run_doc),
}


def _same_results(argv, out_dir: Path, ref_dir: Path) -> bool:
    """The final files of ``out_dir`` equal those of ``ref_dir``: the file names (no
    ``.units``, no temporary file), the arrays bit for bit, the JSON without timings."""
    npz, timings, doc = RESULTS[argv[0]]
    names = sorted(p.name for p in out_dir.iterdir())
    if names != sorted(p.name for p in ref_dir.iterdir()):
        return False
    with np.load(out_dir / npz) as a, np.load(ref_dir / npz) as b:
        if sorted(a.files) != sorted(b.files) or any(
            a[k].tobytes() != b[k].tobytes() for k in a.files if k not in timings
        ):
            return False
    return doc(out_dir) == doc(ref_dir)


@pytest.fixture(scope="module")
def table2_reference(env, tmp_path_factory):
    ref = tmp_path_factory.mktemp("t2ref") / "ref"
    _finish(TABLE2, env, ref)
    return ref


def test_the_entry_point_installs_its_handler_before_jax():
    """``python -m igtrack_jax`` and the ``igtrack`` script go through
    :func:`igtrack_jax.app.signals.console_entry`, and the package and ``signals``
    import without JAX: the start-up handler is in place before the long JAX import."""
    probe = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys, igtrack_jax.app.signals; print(int('jax' in sys.modules))",
        ],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert probe.stdout.strip() == "0", probe.stderr
    assert "console_entry" in (ROOT / "igtrack_jax" / "__main__.py").read_text()
    assert (
        'igtrack = "igtrack_jax.app.signals:console_entry"' in (ROOT / "pyproject.toml").read_text()
    )


def test_interrupt_while_importing_exits_130_with_one_line(env, tmp_path):
    """SIGINT 0.3-1 s after the start, while the interpreter imports the package and
    JAX: exit 130, one line, nothing written."""
    for at in (0.3, 1.0):
        out_dir = tmp_path / f"at{at}"
        status, err, sent = _interrupt(TABLE2, env, out_dir, at=at)
        _check_one_line(status, err)
        # at once: not held until the command has finished
        assert "as the command finished" not in err, err
        assert not out_dir.exists() or _saved(out_dir) == 0


def test_interrupted_table2_resumes_to_the_uninterrupted_files(env, tmp_path, table2_reference):
    """Two interrupts, each answered with exit 130 and one line: SIGINT at 1 s, then
    (with ``--resume``) two SIGINTs 50 ms apart once a cell is saved; ``--resume``
    then writes what an uninterrupted run writes."""
    out_dir = tmp_path / "t2"
    status, err, _ = _interrupt(TABLE2, env, out_dir, at=1.0)
    _check_one_line(status, err)
    status, err, _ = _interrupt(
        [*TABLE2, "--resume"], env, out_dir, when=lambda: _saved(out_dir) >= 1, twice=True
    )
    _check_one_line(status, err)
    assert "--resume" in err and "finished unit" in err
    assert _saved(out_dir) >= 1
    _finish([*TABLE2, "--resume"], env, out_dir)
    assert _same_results(TABLE2, out_dir, table2_reference)


def test_a_signal_as_the_command_exits_never_kills_it(env, tmp_path):
    """A signal just after ``igtrack run`` printed its last line, while the process
    flushes, runs its exit handlers and frees JAX's programs (most of a second), where
    Python puts back the default action of handled signals: the process exits with 130
    and the line, or (in the interpreter's teardown) with 0; never killed by the signal
    (a negative status, no line)."""
    argv = [a for a in RUN if a != "--quiet"]
    _finish(argv, env, tmp_path / "warm")  # the programs compiled and cached
    for i, delay in enumerate((0.0, 0.15, 0.3, 0.5)):
        proc = _igtrack(argv, env, tmp_path / f"o{i}")
        for line in proc.stdout:
            if "average tracking error" in line:
                break
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode in (0, 130), (delay, proc.returncode, err)
        assert len(err.splitlines()) == (1 if proc.returncode else 0), err


# --------------------------------------------------------------------------- stress (slow)


#: Each stress command's last file: present (and no saved unit left) once it finished.
FINAL = {"table2": "table2.json", "grid": "sweep.json", "run": "summary.json"}


class _Busy:
    """Two processes that keep the CPUs busy while the block runs."""

    def __enter__(self):
        self.procs = [
            subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)
        ]
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait()


@pytest.mark.slow
def test_interrupts_at_any_moment_under_load(env, tmp_path, capsys):
    """13 interrupts (SIGINT, and SIGTERM for every third) spread from the first second
    to the end of the command, under CPU load; prints the table of the outcomes."""
    rows = []
    with _Busy():
        for name, argv, count in (("table2", TABLE2, 5), ("grid", GRID, 4), ("run", RUN, 4)):
            ref = tmp_path / f"{name}_ref"
            t0 = time.monotonic()
            _finish(argv, env, ref)  # also compiles this command's programs
            t0 = time.monotonic()
            _finish(argv, env, tmp_path / f"{name}_warm")
            duration = time.monotonic() - t0
            delays = [1.0] + [duration * (i + 1) / count for i in range(count - 1)]
            for i, at in enumerate(delays):
                sig = signal.SIGTERM if len(rows) % 3 == 2 else signal.SIGINT
                out_dir = tmp_path / f"{name}_{i}"
                status, err, sent = _interrupt(argv, env, out_dir, at=at, sig=sig)
                exit_after = _interrupt.exit_after
                lines = err.splitlines()
                done = (out_dir / FINAL[name]).is_file() and not (out_dir / ".units").exists()
                _finish([*argv, "--resume"], env, out_dir)
                rows.append(
                    dict(
                        command=name,
                        delay=round(at, 1),
                        signal=signal.Signals(sig).name,
                        sent=sent is not None,
                        status=status,
                        lines=len(lines),
                        exit_after=exit_after,
                        finished=done,
                        traceback="Traceback" in err or "Exception ignored" in err,
                        same=_same_results(argv, out_dir, ref),
                        err=err,
                    )
                )
    with capsys.disabled():
        print(
            "\ncommand  delay[s]  signal   status  exit after[s]  stderr lines  traceback  "
            "resume equal"
        )
        for r in rows:
            after = "-" if r["exit_after"] is None else f"{r['exit_after']:.1f}"
            print(
                f"{r['command']:8} {r['delay']:8.1f}  {r['signal']:7}  {r['status']:6}  "
                f"{after:>13}  {r['lines']:12}  {str(r['traceback']):9}  {r['same']}"
            )
    assert len(rows) >= 12
    for r in rows:
        want = (128 + signal.Signals[r["signal"]]) if r["sent"] else 0
        # in the last moments the command may have finished (its files complete, no unit
        # left): the interpreter's teardown, under a second after the last exit handler,
        # ignores the signal, and the process exits 0 with no line
        finished = r["finished"] and r["status"] == 0 and r["lines"] == 0 and r["exit_after"] < 1.5
        assert finished or (r["status"] == want and r["lines"] == (1 if r["sent"] else 0)), r
        assert not r["traceback"] and r["same"], r
        # a signal waits at most for one compilation to return, never for the command
        assert r["exit_after"] is None or r["exit_after"] < 60, r
