"""Unknown keywords to the algorithms' constructors, reported with the class and the closest valid names.

``TDMPCPC2("Pendulum-v1", horizn=3)`` raises :class:`UnknownKeywordError` (a ``TypeError``): ``TDMPCPC2 got
an unknown keyword 'horizn'. Did you mean 'horizon'?``, and so does a misspelt key of ``policy_kwargs``
(``policy_kwargs=dict(latent_dims=32)``: ``... an unknown key 'latent_dims' in policy_kwargs. Did you mean
'latent_dim'?``). The same error reaches an rl-zoo3 config with a misspelt key (``prior_cof``), which
``python -m sb3_tdmpc_pc2.zoo`` reports without the traceback.
"""

from __future__ import annotations

import difflib
import functools
import inspect
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

Init = TypeVar("Init", bound=Callable[..., None])

#: Keywords of SB3's algorithms (SAC's) that ours name otherwise: ``{SB3's name: ours}``.
RENAMED = {"gamma": "discount", "ent_coef": "entropy_coef"}


class UnknownKeywordError(TypeError):
    """A keyword that a class does not take.

    :param owner: the class name, e.g. ``"TDMPCPC2"``
    :param unknown: the unknown keywords
    :param valid: the keywords the class takes
    :param nested: ``{keyword: names}``: names that belong in that keyword's dict (``policy_kwargs``)
    :param container: the keyword whose dict held the unknown names (``"policy_kwargs"``); ``None``: they were
        keywords of ``owner`` itself
    :param outer: with ``container``: ``owner``'s own keywords, where such a name is pointed
    """

    def __init__(
        self,
        owner: str,
        unknown: Iterable[str],
        valid: Iterable[str],
        nested: Mapping[str, Iterable[str]] | None = None,
        container: str | None = None,
        outer: Iterable[str] = (),
    ) -> None:
        self.owner, self.unknown, self.container = owner, list(unknown), container
        self.valid = sorted(name for name in valid if not name.startswith("_"))
        self.suggestions = {key: difflib.get_close_matches(key, self.valid, n=3, cutoff=0.6) for key in self.unknown}
        outer = set(outer)
        parts = []
        for key in self.unknown:
            home = next((name for name, names in (nested or {}).items() if key in set(names)), None)
            subject = f"{owner} got an unknown keyword {key!r}"
            if container is not None:
                subject = f"{owner} got an unknown key {key!r} in {container}"
            if home is not None:
                parts.append(f"{subject}: it is a key of {home}; pass {home}=dict({key}=...).")
            elif container is None and RENAMED.get(key) in self.valid:
                ours = RENAMED[key]
                parts.append(f"{subject}: {owner} calls SB3's {key!r} {ours!r}; pass {ours}=... instead.")
            elif container is not None and key in outer:
                parts.append(f"{subject}: it is a keyword of {owner}; pass {key}=... itself, not in {container}.")
            elif self.suggestions[key]:
                close = " or ".join(repr(name) for name in self.suggestions[key])
                parts.append(f"{subject}. Did you mean {close}?")
            else:
                parts.append(f"{subject}; {'its keys' if container else 'its keywords'} are {', '.join(self.valid)}.")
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


def checks_keywords(reserved: Mapping[str, Iterable[str]] | None = None, **nested: type[Any]) -> Callable[[Init], Init]:
    """Decorate an ``__init__`` so that an unknown keyword, or an unknown key of a ``nested`` keyword's dict,
    raises :class:`UnknownKeywordError` before it runs.

    :param reserved: ``{keyword: names}``: optional keywords of the nested class that the decorated class passes
        itself (``num_bins``), which that keyword's dict must not hold
    :param nested: ``{keyword: class}``: a keyword whose dict holds the optional keywords of ``class.__init__``
        (``policy_kwargs=TDMPCPolicy``); such a name given at the top level is pointed there, and a key of the dict
        that ``class`` does not take (or that is ``reserved``) is refused.
    """

    def decorate(init: Init) -> Init:
        valid = set(keyword_names(init))  # follows functools.wraps to the undecorated signature

        @functools.wraps(init)
        def wrapper(self: Any, *args: Any, **kwargs: Any) -> None:
            homes = {name: _parameters(cls.__init__, skip=1, optional_only=True) for name, cls in nested.items()}
            owner = type(self).__name__
            if unknown := [key for key in kwargs if key not in valid]:
                raise UnknownKeywordError(owner, unknown, valid, homes)
            for name, names in homes.items():
                keys = kwargs.get(name)
                allowed = set(names) - set((reserved or {}).get(name, ()))
                if isinstance(keys, Mapping) and (unknown := [key for key in keys if key not in allowed]):
                    raise UnknownKeywordError(owner, unknown, allowed, container=name, outer=valid)
            return init(self, *args, **kwargs)

        return wrapper  # type: ignore[return-value]  # functools.wraps: it stands for init, same signature

    return decorate
