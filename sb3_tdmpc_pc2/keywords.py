"""Unknown keywords to the algorithms' constructors, reported with the class and the closest valid names.

``TDMPCPC2("Pendulum-v1", horizn=3)`` raises :class:`UnknownKeywordError` (a ``TypeError``): ``TDMPCPC2 got
an unknown keyword 'horizn'. Did you mean 'horizon'?``. The same error reaches an rl-zoo3 config with a
misspelt key (``prior_cof``), which ``python -m sb3_tdmpc_pc2.zoo`` reports without the traceback.
"""

from __future__ import annotations

import difflib
import functools
import inspect
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

Init = TypeVar("Init", bound=Callable[..., None])


class UnknownKeywordError(TypeError):
    """A keyword that a class does not take.

    :param owner: the class name, e.g. ``"TDMPCPC2"``
    :param unknown: the unknown keywords
    :param valid: the keywords the class takes
    :param nested: ``{keyword: names}``: names that belong in that keyword's dict (``policy_kwargs``)
    """

    def __init__(
        self,
        owner: str,
        unknown: Iterable[str],
        valid: Iterable[str],
        nested: Mapping[str, Iterable[str]] | None = None,
    ) -> None:
        self.owner, self.unknown = owner, list(unknown)
        self.valid = sorted(name for name in valid if not name.startswith("_"))
        self.suggestions = {key: difflib.get_close_matches(key, self.valid, n=3, cutoff=0.6) for key in self.unknown}
        parts = []
        for key in self.unknown:
            home = next((name for name, names in (nested or {}).items() if key in set(names)), None)
            if home is not None:
                parts.append(
                    f"{owner} got an unknown keyword {key!r}: it is a key of {home}; pass {home}=dict({key}=...)."
                )
            elif self.suggestions[key]:
                close = " or ".join(repr(name) for name in self.suggestions[key])
                parts.append(f"{owner} got an unknown keyword {key!r}. Did you mean {close}?")
            else:
                parts.append(f"{owner} got an unknown keyword {key!r}; its keywords are {', '.join(self.valid)}.")
        super().__init__(" ".join(parts))


def _parameters(function: Callable[..., Any], skip: int = 0, optional_only: bool = False) -> list[str]:
    """The keyword-passable parameter names of ``function``, without the first ``skip`` (and, with
    ``optional_only``, without those that have no default)."""
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return [
        p.name
        for p in list(inspect.signature(function).parameters.values())[skip:]
        if p.kind in kinds and not (optional_only and p.default is inspect.Parameter.empty)
    ]


def keyword_names(init: Callable[..., Any]) -> list[str]:
    """The keywords an ``__init__`` takes (the undecorated signature's, ``self`` left out)."""
    return _parameters(init, skip=1)


def checks_keywords(**nested: type[Any]) -> Callable[[Init], Init]:
    """Decorate an ``__init__`` so that an unknown keyword raises :class:`UnknownKeywordError` before it runs.

    :param nested: ``{keyword: class}``: a keyword whose dict holds the keywords of ``class.__init__``
        (``policy_kwargs=TDMPCPolicy``); such a name given at the top level is pointed there.
    """

    def decorate(init: Init) -> Init:
        valid = set(keyword_names(init))  # follows functools.wraps to the undecorated signature

        @functools.wraps(init)
        def wrapper(self: Any, *args: Any, **kwargs: Any) -> None:
            unknown = [key for key in kwargs if key not in valid]
            if unknown:
                homes = {name: _parameters(cls.__init__, skip=1, optional_only=True) for name, cls in nested.items()}
                raise UnknownKeywordError(type(self).__name__, unknown, valid, homes)
            return init(self, *args, **kwargs)

        return wrapper  # type: ignore[return-value]  # functools.wraps: it stands for init, same signature

    return decorate
