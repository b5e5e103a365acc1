"""Saving and loading :class:`~sb3_tdmpc_pc2.algorithm.TDMPCPC2` as SB3 does, with what SB3 leaves out: the
model and the replay buffer are written atomically (a temporary file beside the target, renamed onto it), the
replay buffer with only its filled rows, an env may be given by its ID, ``load`` refuses keywords it does not know,
an env whose spaces differ from the model's is refused with both named, and so is a replay buffer of another
``n_envs``.
"""

from __future__ import annotations

import copy
import io
import json
import pathlib
import pickle
import re
import zipfile
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.save_util import load_from_zip_file, open_path
from stable_baselines3.common.type_aliases import GymEnv

from sb3_tdmpc_pc2.atomic import write_atomically
from sb3_tdmpc_pc2.checks import space_mismatch
from sb3_tdmpc_pc2.keywords import UnknownKeywordError, keyword_names

if TYPE_CHECKING:
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm as _Algorithm
else:
    _Algorithm = object

SelfSaving = TypeVar("SelfSaving", bound="SavingMixin")


def dump_replay_buffer(buffer: Any, file: Any) -> None:
    """Pickle an SB3 replay buffer (ours, SAC's, ...) with only its filled rows.

    A buffer pickles its whole capacity, filled or not (SAC's default 1M-step buffer: 39 MB for Pendulum
    after 1500 steps; ours on h1hand: 1342 MB for 200 steps). Every array whose first axis is the capacity is
    cut to the rows written so far; :func:`restore_replay_buffer` pads them back after loading.
    """
    compact = copy.copy(buffer)
    if not buffer.full:
        cut = [
            key
            for key, value in vars(buffer).items()
            if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == buffer.buffer_size
        ]
        for key in cut:
            setattr(compact, key, getattr(buffer, key)[: buffer.pos])
        compact._cut_arrays = cut
    pickle.dump(compact, file, protocol=pickle.HIGHEST_PROTOCOL)


def restore_replay_buffer(buffer: Any) -> None:
    """Pad the arrays that :func:`dump_replay_buffer` cut back to the buffer's capacity (in place; a buffer
    pickled whole, or already restored, is left as it is)."""
    for key in vars(buffer).pop("_cut_arrays", []):
        rows = getattr(buffer, key)
        full = np.zeros((buffer.buffer_size, *rows.shape[1:]), dtype=rows.dtype)
        full[: len(rows)] = rows
        setattr(buffer, key, full)


def check_saved_model(path: str | pathlib.Path | io.BufferedIOBase, owner: str) -> None:
    """Refuse, before SB3 tries to build it, a zip that is not a model ``owner`` can load: one without the ``data``
    entry that ``save`` writes, or a model of an SB3 (or sb3-contrib) algorithm, named with the class that loads
    it. A file that is not a zip, or a model of a policy of elsewhere (a subclass of ours), is left to SB3.

    :raises ValueError: naming what the file is and how to load it
    """
    file = open_path(path, "r", verbose=0, suffix="zip")
    start = file.tell()
    try:
        with zipfile.ZipFile(file) as archive:
            names = archive.namelist()
            data = archive.read("data").decode() if "data" in names else None
    except zipfile.BadZipFile:
        return
    finally:
        if isinstance(path, io.BufferedIOBase):
            file.seek(start)
        else:
            file.close()
    if data is None:
        raise ValueError(
            f"{path} holds no 'data' entry (it holds {', '.join(names) or 'nothing'}), which model.save() writes "
            f"first: it is not a saved model. Load a file written by {owner}.save()."
        )
    policy = json.loads(data).get("policy_class")
    module = policy.get("__module__", "") if isinstance(policy, dict) else ""
    if not module.startswith(("stable_baselines3.", "sb3_contrib.")):
        return
    name = re.search(r"<function (\w+)\.__init__", str(policy.get("__init__", "")))
    policy_name = f"{module}.{name.group(1) if name else '?'}"
    package, algo = module.split(".")[:2]
    if algo == "common":  # a policy shared by several algorithms (A2C's and PPO's ActorCriticPolicy)
        raise ValueError(
            f"{path} is a model of another SB3 algorithm (its policy is {policy_name}), not a {owner} model: load "
            "it with the class that saved it."
        )
    raise ValueError(
        f"{path} is a {algo.upper()} model (its policy is {policy_name}), not a {owner} model: load it with "
        f"`from {package} import {algo.upper()}; {algo.upper()}.load(...)`."
    )


def _atomic_target(path: str | pathlib.Path, suffix: str) -> pathlib.Path:
    """The file SB3 would write for ``path`` (it appends ``suffix`` when the name has none)."""
    path = pathlib.Path(path)
    return path if path.suffix else path.with_suffix(suffix)


class SavingMixin(_Algorithm):
    """``save``, ``save_replay_buffer``, ``load`` and ``set_env`` of :class:`~sb3_tdmpc_pc2.algorithm.TDMPCPC2`."""

    _pretrained: bool

    def _check_batch_fits(self) -> None:
        raise NotImplementedError

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """Save as SB3 does, atomically: a temporary file beside the target is renamed onto it."""
        if isinstance(path, io.BufferedIOBase):
            return super().save(path, exclude, include)
        write_atomically(_atomic_target(path, ".zip"), lambda file: BaseAlgorithm.save(self, file, exclude, include))

    def get_parameters(self) -> dict[str, dict]:
        """SB3's state dicts of the policy and optimisers; each tensor on its own storage when the model is a seed
        of a pack (:mod:`sb3_tdmpc_pc2.packing`), whose tensors are views of the pack's stacks: ``torch.save`` of
        a view writes its whole storage, every seed's values."""
        params = super().get_parameters()
        if getattr(self, "_pack_member", None) is None:
            return params
        return th.utils._pytree.tree_map_only(th.Tensor, lambda tensor: tensor.clone(), params)

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Save the replay buffer (pickle) atomically, with only its filled rows (:func:`dump_replay_buffer`);
        :meth:`load_replay_buffer` restores its capacity."""
        assert self.replay_buffer is not None, "The replay buffer is not defined"
        buffer = self.replay_buffer
        if isinstance(path, io.BufferedIOBase):
            return dump_replay_buffer(buffer, path)
        write_atomically(_atomic_target(path, ".pkl"), lambda file: dump_replay_buffer(buffer, file))

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        """Load a replay buffer as SB3 does, back to its full capacity (:func:`restore_replay_buffer`).

        :raises ValueError: for a buffer saved with another ``n_envs`` than this model's (its streams are per
            env); the model keeps its own buffer then
        """
        own = self.replay_buffer
        super().load_replay_buffer(path, truncate_last_traj)
        loaded = self.replay_buffer
        assert loaded is not None  # SB3 has just set it
        saved = loaded.n_envs
        if saved != self.n_envs:
            self.replay_buffer = own
            raise ValueError(
                f"The replay buffer at {path} was saved with n_envs={saved}, but this model has n_envs={self.n_envs} "
                f"(its env's): the buffer keeps one stream per env. Load it into a model with an env of {saved} envs "
                "(`load(..., env=make_vec_env(ENV_ID, n_envs=...))` or `set_env`), or go on without it (the model's "
                "own buffer fills as it learns)."
            )
        restore_replay_buffer(loaded)

    @classmethod
    def load(  # type: ignore[override]  # device, custom_objects, ... are keywords only, checked by name
        cls: type[SelfSaving],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | str | None = None,
        **kwargs: Any,
    ) -> SelfSaving:
        """Load a model as SB3 does; ``env`` may also be an env ID (``"Pendulum-v1"``), as for the constructor.
        Keywords other than the constructor's and SB3's ``load`` ones are refused."""
        inits = [
            klass.__init__ for klass in cls.__mro__ if issubclass(klass, SavingMixin) and "__init__" in vars(klass)
        ]
        valid = {
            *(name for init in inits for name in keyword_names(init)),
            "custom_objects",
            "print_system_info",
            "force_reset",
        }
        if unknown := [key for key in kwargs if key not in valid]:
            raise UnknownKeywordError(f"{cls.__name__}.load", unknown, valid)
        check_saved_model(path, cls.__name__)
        env = maybe_make_env(env, kwargs.get("verbose", 0)) if isinstance(env, str) else env
        try:
            model = super().load(path, env=env, **kwargs)
        except ValueError as error:
            if env is None or "spaces do not match" not in str(error):
                raise
            data, _, _ = load_from_zip_file(path, device="cpu", custom_objects=kwargs.get("custom_objects"))
            assert data is not None
            saved = data["observation_space"], data["action_space"]
            raise space_mismatch(f"the model saved at {path}", *saved, env) from error
        model._pretrained = model._n_updates > 0
        return model

    def set_env(self, env: GymEnv | str, force_reset: bool = True) -> None:
        """Set the env to learn on, as SB3 does (or an env ID, as for the constructor); an env with other spaces
        is refused with both spaces named."""
        env = maybe_make_env(env, self.verbose) if isinstance(env, str) else env
        try:
            super().set_env(env, force_reset)
        except ValueError as error:
            if "spaces do not match" not in str(error):
                raise
            raise space_mismatch("this model", self.observation_space, self.action_space, env) from error
        self._check_batch_fits()
