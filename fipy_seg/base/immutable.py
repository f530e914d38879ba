"""Objects validated once and then fixed: the problems of every geometry."""

from __future__ import annotations

from typing import Any


class Immutable:
    """A class whose instances cannot change once :meth:`_freeze` has run (at the end of
    their validating constructor): assigning an attribute then raises ``AttributeError``,
    so a problem that was checked stays the problem that was checked."""

    def _freeze(self) -> None:
        object.__setattr__(self, "_frozen", True)

    def __setattr__(self, name: str, value: Any) -> None:
        if getattr(self, "_frozen", False):
            raise AttributeError(f"a {type(self).__name__} is immutable; build a new one "
                                 f"(it cannot change {name!r})")
        object.__setattr__(self, name, value)
