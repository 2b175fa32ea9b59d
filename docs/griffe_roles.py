"""A griffe extension for the API reference: Sphinx-style roles in docstrings
(:func:`run`, :class:`~igtrack_jax.params.Config`) are shown as inline code
(``run``, ``Config``), as the Markdown renderer would otherwise print the role's
name. Loaded by mkdocs.yml (``extensions: [docs/griffe_roles.py]``); the package
itself never imports it."""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|data|attr|obj|exc|const):`~?([^`]+)`")


def _target(match: re.Match) -> str:
    text = match.group(1)
    whole = match.group(0)
    short = text.rsplit(".", 1)[-1] if "`~" in whole else text
    return f"`{short}`"


class SphinxRolesToCode(griffe.Extension):
    """Rewrite the roles of every docstring before it is parsed."""

    def on_instance(self, *, obj, **kwargs) -> None:  # noqa: D102 - griffe hook
        if obj.docstring is not None:
            obj.docstring.value = ROLE.sub(_target, obj.docstring.value)
