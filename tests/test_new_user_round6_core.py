"""Issue 44, the newcomer's sixth round, the core items: predict on no rows, checkpoints that hold every
transition, a model that goes on alone after its pack, vmap's lerp warning, a packed seed's own draws."""

import json
import pickle
import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from torch.func import functional_call, vmap

from sb3_tdmpc_pc2 import TDMPCPC2, PlannerReplayBuffer
from sb3_tdmpc_pc2.evaluation import protocol
from sb3_tdmpc_pc2.lockstep import Lockstep
from sb3_tdmpc_pc2.math import RunningScale, quantiles
from sb3_tdmpc_pc2.packing import PackingError, SeedPack

TINY = dict(
    batch_size=16,
    horizon=3,
    num_samples=32,
    num_elites=4,
    num_pi_trajs=2,
    iterations=2,
    learning_starts=50,
    policy_kwargs=dict(latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2, compile=False),
)


def model_tensors(model) -> dict[str, th.Tensor]:
    """The policy's parameters and buffers and both optimisers' state, by name (the tensors themselves)."""
    tensors = dict(model.policy.state_dict(keep_vars=True))
    for name in ("model_optimizer", "pi_optimizer"):
        optimizer = getattr(model.policy, name)
        for index, param in enumerate(p for group in optimizer.param_groups for p in group["params"]):
            for key, value in optimizer.state[param].items():
                tensors[f"{name}.{index}.{key}"] = value
    return tensors


# -------------------------------------------------------------------- 2: predict on no rows
@pytest.mark.parametrize("evaluation", ["fixed", "paper"])
@pytest.mark.parametrize("deterministic", [False, True])
def test_predict_on_no_rows_returns_empty_actions_and_warm_starts_as_sac_does(deterministic, evaluation):
    model = TDMPCPC2("Pendulum-v1", seed=0, **TINY)
    empty = np.zeros((0, 3), dtype=np.float32)
    with protocol(model, evaluation):
        actions, state = model.predict(empty, deterministic=deterministic)
        again, state_again = model.predict(empty, state=state, episode_start=np.zeros(0, bool))
    for value in (actions, again):
        assert value.shape == (0, 1) and value.dtype == np.float32  # SAC's: an empty (0, action_dim) array
    assert state.shape == state_again.shape == (0, 3, 1)  # an empty warm start, (0, horizon, action_dim)
    decision = model.policy.act(th.zeros(0, 3), use_planner=False)
    assert [tuple(field.shape) for field in decision] == [(0, 1), (0, 1), (0, 1), (0, 3, 1)]


# -------------------------------------------------------------------- 4: checkpoints hold every transition
TINY_CONFIG = """
Pendulum-v1:
  policy: TDMPCPolicy
  n_timesteps: 300
  learning_starts: 100
  pretrain_steps: 10
  batch_size: 16
  buffer_size: 2000
  num_samples: 16
  num_elites: 4
  num_pi_trajs: 2
  iterations: 2
  policy_kwargs: "dict(latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2, compile=False)"
"""


def test_a_checkpoint_holds_every_transition_of_its_steps_and_a_resume_loses_none(tmp_path, monkeypatch):
    pytest.importorskip("rl_zoo3")
    from sb3_tdmpc_pc2.experiments.run import RunSpec, run

    config = tmp_path / "tdmpcpc2.yml"
    config.write_text(TINY_CONFIG)
    run_dir = tmp_path / "run"
    spec = RunSpec("tdmpcpc2", "tdmpcpc2", "Pendulum-v1", 0, 300, str(run_dir), str(config), {}, 1000, 1, 150)

    def checkpoint() -> tuple[int, int, int]:
        """The checkpoint's step, its replay buffer's rows and its model's update count."""
        folder = run_dir / "checkpoint"
        names = json.loads((folder / "checkpoint.json").read_text())
        with open(folder / names["replay_buffer"], "rb") as file:
            buffer = pickle.load(file)
        model = TDMPCPC2.load(folder / names["model"])
        assert not buffer.full and model.num_timesteps == names["timesteps"]
        return names["timesteps"], buffer.pos, model._n_updates

    class Crash(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == 160:
                raise RuntimeError("crash at step 160")
            return True

    learn = TDMPCPC2.learn

    def learn_until_the_crash(self, total_timesteps, callback=None, **kwargs):
        return learn(self, total_timesteps, [callback, Crash()], **kwargs)

    monkeypatch.setattr(TDMPCPC2, "learn", learn_until_the_crash)
    with pytest.raises(RuntimeError, match="crash at step 160"):
        run(spec)
    monkeypatch.undo()
    # The checkpoint of step 150: its 150 transitions, the burst (10 updates, at step 101) and one update per step
    # from 102 to 150 (49). Before, written before SB3 stored step 150's transition and ran its update: 149 and 58.
    assert checkpoint() == (150, 150, 10 + 49)
    run(spec)  # resumes from step 150
    assert json.loads((run_dir / "run.json").read_text())["done"]
    # as a run that never stopped: every transition and every update (before: 298 rows, the last one written at 300
    # again before its step's transition)
    assert checkpoint() == (300, 300, 10 + 199)
    unbroken = TDMPCPC2("Pendulum-v1", seed=0, **{**TINY, "learning_starts": 100, "pretrain_steps": 10}).learn(300)
    assert (unbroken.replay_buffer.pos, unbroken._n_updates) == (300, 10 + 199)


# -------------------------------------------------------------------- 7: a model goes on alone after its pack
def packed_learn(steps: int, size: int = 2, **overrides) -> list:
    pack = Lockstep(size)

    def job(seed: int):
        def learn():
            model = TDMPCPC2("Pendulum-v1", seed=seed, **{**TINY, **overrides})
            pack.join(seed, model)
            return model.learn(steps)

        return learn

    return pack.run([job(seed) for seed in range(size)])


def test_a_model_goes_on_alone_once_its_pack_has_ended(tmp_path):
    models = packed_learn(80)
    first, second = models
    assert first._pack_member is None and second._pack_member is None
    for name, tensor in model_tensors(first).items():  # its own storage, not a view into the pack's stacks
        assert tensor.untyped_storage().nbytes() == tensor.nbytes, name
    second_before = {name: tensor.detach().clone() for name, tensor in model_tensors(second).items()}
    first.save(tmp_path / "first.zip")
    twin = TDMPCPC2.load(tmp_path / "first.zip", env="Pendulum-v1")  # the same state, in tensors of its own

    np.random.seed(0)
    batches = [first.replay_buffer.sample(16) for _ in range(3)]
    for model in (first, twin):  # three updates of each on the same batches and draws: the same result
        model.policy.set_training_mode(True)
        queue = list(batches)
        model.replay_buffer.sample = lambda batch_size, env=None, queue=queue: queue.pop(0)
        th.manual_seed(3)
        for _ in range(3):
            model._update(16)
    for name, tensor in model_tensors(twin).items():
        assert th.equal(tensor, model_tensors(first)[name]), name
    assert not th.equal(first.policy.world_model.pi[0].weight, second_before["world_model.pi.0.weight"])
    del first.replay_buffer.sample

    first.learn(30, reset_num_timesteps=False)  # before: LockstepError, the model still routed to the ended pack
    assert first.num_timesteps == 110
    for name, tensor in model_tensors(second).items():  # the other seed is untouched by the first's updates
        assert th.equal(tensor, second_before[name]), name
    pack = SeedPack([twin])  # a pack of its own, ended: the model's tensors its own again, the pack refuses to run
    pack.release()
    for name, tensor in model_tensors(twin).items():
        assert tensor.untyped_storage().nbytes() == tensor.nbytes, name
    with pytest.raises(PackingError, match="released"):
        pack.update([batches[0]])


# -------------------------------------------------------------------- 8: no lerp_ fallback under vmap
def test_running_scale_update_batches_under_vmap_and_equals_the_in_place_lerp():
    scale = RunningScale(tau=0.01)
    th.manual_seed(0)
    values = th.rand(64) * 10
    batches = th.randn(64, 32, 2) * th.logspace(-1, 2, 64).reshape(64, 1, 1)
    stacked = values.clone()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        vmap(lambda value, x: _update(scale, value, x))(stacked, batches)
    assert not [w for w in caught if "performance drop" in str(w.message)]
    for seed in range(64):  # each seed's value as the in-place lerp_ of before gives it, to the bit
        low, high = quantiles(batches[seed].reshape(32, -1), th.tensor([0.05, 0.95])).mean(-1)
        before = values[seed].clone().lerp_(th.clamp(high - low, min=1.0), 0.01)
        eager = RunningScale(tau=0.01)
        eager.value.fill_(values[seed])
        eager.update(batches[seed])
        assert th.equal(eager.value, before), seed
        assert th.equal(stacked[seed], before), seed


def _update(scale: RunningScale, value: th.Tensor, x: th.Tensor) -> th.Tensor:
    class Call(th.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.scale = scale

        def forward(self, batch: th.Tensor) -> th.Tensor:
            self.scale.update(batch)
            return self.scale.value

    return functional_call(Call(), {"scale.value": value}, (x,))


# -------------------------------------------------------------------- a packed seed's own draws
class RecordingBuffer(PlannerReplayBuffer):
    """Records NumPy's global state at each batch it samples (the replay indices are drawn from it)."""

    def sample(self, batch_size, env=None):
        self.states = getattr(self, "states", [])
        self.states.append(np.random.get_state()[1].copy())
        return super().sample(batch_size, env)


class RecordEvaluationNoise(BaseCallback):
    """Every 10 steps, a paper-protocol decision (fresh MPPI noise from the global torch stream), recording the
    global torch state it drew from and the noise a draw of it gives."""

    def __init__(self) -> None:
        super().__init__()
        self.records: list[tuple[int, th.Tensor, th.Tensor]] = []

    def _on_step(self) -> bool:
        if self.num_timesteps % 10 == 0:
            state = th.random.get_rng_state()
            with protocol(self.model, "paper"):
                self.model.predict(np.zeros(3, np.float32), deterministic=True)
            self.records.append((self.num_timesteps, state, th.randn(4)))
        return True


def test_a_packed_seed_draws_its_replay_indices_seed_actions_and_evaluation_noise_as_alone():
    steps, learning_starts = 90, 50

    def learn(seed: int, pack: Lockstep | None = None):
        model = TDMPCPC2("Pendulum-v1", seed=seed, replay_buffer_class=RecordingBuffer, **TINY)
        if pack is not None:
            pack.join(seed, model)
        callback = RecordEvaluationNoise()
        model.learn(steps, callback=callback)
        return model, callback.records

    pack = Lockstep(2, seed=5)
    packed = pack.run([lambda: learn(0, pack), lambda: learn(1, pack)])
    for seed, (model, records) in enumerate(packed):
        alone, alone_records = learn(seed)
        seed_phase = slice(0, learning_starts)
        np.testing.assert_array_equal(model.replay_buffer.actions[seed_phase], alone.replay_buffer.actions[seed_phase])
        assert len(model.replay_buffer.states) == len(alone.replay_buffer.states) > 10
        for mine, theirs in zip(model.replay_buffer.states, alone.replay_buffer.states, strict=True):
            np.testing.assert_array_equal(mine, theirs)  # the replay indices: the same NumPy draws
        assert [r[0] for r in records] == [r[0] for r in alone_records] == list(range(10, steps + 1, 10))
        for (step, state, noise), (_, alone_state, alone_noise) in zip(records, alone_records, strict=True):
            assert th.equal(state, alone_state), step  # the evaluation noise: the same torch draws
            assert th.equal(noise, alone_noise), step
        # the plans and updates drew from the pack's stream, not the model's training stream: other models
        assert not th.equal(model.policy.world_model.pi[0].weight, alone.policy.world_model.pi[0].weight)
