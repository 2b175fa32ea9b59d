"""The one registry type behind objectives, filters and target motions.

A :class:`Registry` is a read-only mapping ``name -> entry`` with two verbs:
``register(name, entry)`` and ``get(name)``. Names are never re-bound: a name is
part of the static :class:`~igtrack_jax.params.Config`, so compiled programs are
cached by it, and replacing the entry behind a name would silently keep running
the old one.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Generic, TypeVar

from igtrack_jax.errors import ValidationError

T = TypeVar("T")


class Registry(Mapping, Generic[T]):
    """A named, append-only collection of entries of one kind.

    Args:
      kind: what the entries are (``"objective"``, ``"filter"``); it is the
        field named by the errors.

    Example:
      >>> reg = Registry("widget")
      >>> reg.register("a", 1)
      >>> reg.get("a")
      1
    """

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, T] = {}

    def register(self, name: str, entry: T) -> None:
        """Add ``entry`` under ``name``.

        Raises:
          ValidationError: if ``name`` is not a non-empty string or is taken.
        """
        if not isinstance(name, str) or not name:
            raise ValidationError(
                self.kind, f"a {self.kind} name must be a non-empty string, got {name!r}"
            )
        if name in self._entries:
            raise ValidationError(self.kind, f"{name!r} is already registered; choose a new name")
        self._entries[name] = entry

    def get(self, name: str) -> T:  # type: ignore[override]
        """The entry registered under ``name``.

        Raises:
          ValidationError: naming the kind, with the registered names.
        """
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise ValidationError(
                self.kind, f"unknown {self.kind} {name!r}; expected one of {self.names()}"
            ) from None

    def unregister(self, name: str) -> None:
        """Remove ``name`` (for tests of temporary entries). Do not register a
        different entry under a removed name in the same process: programs
        compiled for the old entry are cached by the name."""
        self._entries.pop(name, None)

    def names(self) -> list[str]:
        """The registered names, sorted."""
        return sorted(self._entries)

    def __getitem__(self, name: str) -> T:
        return self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {self.names()})"
