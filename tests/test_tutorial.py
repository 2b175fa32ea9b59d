"""``docs/tutorial.md`` runs as written and shows its real outputs.

Its ```python blocks are run in order in one namespace, in a temporary working
directory (the tutorial writes ``out/tutorial``). A block that prints must be
followed by a ```text block holding what it printed: the words must match
exactly and every number to 1% (a change of defaults that moves the numbers
shows up here). To refresh the shown outputs after such a change, run
``python tests/test_tutorial.py --update`` from the repository root.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TUTORIAL = ROOT / "docs" / "tutorial.md"
BLOCK = re.compile(r"```(python|text)\n(.*?)```\n", re.S)
NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def blocks(markdown: str):
    """``[(python_code, shown_output_or_None, span_of_output_or_None)]`` in order."""
    found = list(BLOCK.finditer(markdown))
    out = []
    for i, m in enumerate(found):
        if m.group(1) != "python":
            continue
        nxt = found[i + 1] if i + 1 < len(found) else None
        between = markdown[m.end() : nxt.start()] if nxt else ""
        if nxt is not None and nxt.group(1) == "text" and between.strip() == "":
            out.append((m.group(2), nxt.group(2), nxt.span(2)))
        else:
            out.append((m.group(2), None, None))
    return out


def run_blocks(markdown: str, workdir: Path) -> list[str]:
    """Run every python block in one namespace in ``workdir``; their printed outputs."""
    from igtrack_jax.objectives import OBJECTIVES

    namespace: dict = {"__name__": "tutorial"}
    printed = []
    cwd = os.getcwd()
    os.chdir(workdir)
    try:
        for i, (code, _, _) in enumerate(blocks(markdown)):
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                exec(compile(code, f"{TUTORIAL.name}[block {i}]", "exec"), namespace)
            printed.append(buf.getvalue())
    finally:
        os.chdir(cwd)
        OBJECTIVES.unregister("distance")  # registered by the tutorial
    return printed


def same_output(actual: str, shown: str, rtol: float = 1e-2) -> bool:
    if NUMBER.sub("#", actual).split() != NUMBER.sub("#", shown).split():
        return False
    for a, b in zip(NUMBER.findall(actual), NUMBER.findall(shown)):
        x, y = float(a), float(b)
        if not math.isclose(x, y, rel_tol=rtol, abs_tol=1e-12):
            return False
    return True


@pytest.mark.slow
def test_tutorial_blocks_run_and_show_their_outputs(tmp_path):
    markdown = TUTORIAL.read_text()
    parsed = blocks(markdown)
    assert len(parsed) >= 8
    printed = run_blocks(markdown, tmp_path)
    assert (tmp_path / "out" / "tutorial" / "trials.csv").is_file()
    assert (tmp_path / "out" / "tutorial" / "my_rmse.pdf").is_file()
    for i, ((code, shown, _), actual) in enumerate(zip(parsed, printed)):
        if shown is None:
            assert actual == "", f"block {i} prints but shows no output:\n{actual}"
        else:
            assert same_output(actual, shown), (
                f"block {i}: shown output is stale (python tests/test_tutorial.py --update)"
                f"\n--- shown\n{shown}--- actual\n{actual}"
            )


def _update() -> None:
    import tempfile

    import jax

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_numpy_dtype_promotion", "strict")  # as the tests run it
    markdown = TUTORIAL.read_text()
    with tempfile.TemporaryDirectory() as d:
        printed = run_blocks(markdown, Path(d))
    pieces, last = [], 0
    for (code, shown, span), actual in zip(blocks(markdown), printed):
        if span is not None:
            pieces += [markdown[last : span[0]], actual]
            last = span[1]
        elif actual:
            print(f"a block prints but has no ```text block after it:\n{code}", file=sys.stderr)
    pieces.append(markdown[last:])
    TUTORIAL.write_text("".join(pieces))
    print("\n".join(printed))


if __name__ == "__main__":
    if sys.argv[1:] == ["--update"]:
        sys.path.insert(0, str(ROOT))
        _update()
    else:
        print(__doc__)
