"""PlannerReplayBuffer: window sampling, episode boundaries, terminal masking, n_envs, persistence."""

import pickle

import numpy as np
import pytest
from gymnasium import spaces

from sb3_tdmpc_pc2.buffer import RANDOM_ACTION_STD, PlannerReplayBuffer

OBS_SPACE = spaces.Box(-np.inf, np.inf, (2,), np.float32)
ACT_SPACE = spaces.Box(-1.0, 1.0, (1,), np.float32)


def fill(buffer, episodes_per_env, terminated_ends=True, steps=None):
    """Write episodes whose steps encode (env, episode, step) in the observation: obs = [env*1000 + episode, step].

    ``episodes_per_env[i]`` lists env i's episode lengths (streams are padded with a long last episode).
    The final observation of an episode has step = length. Actions = step / 100, rewards = env*1000 + ep + step/1000.
    """
    n_envs = buffer.n_envs
    cursors = [[0, 0] for _ in range(n_envs)]  # (episode, step)
    total = max(sum(lengths) for lengths in episodes_per_env) if steps is None else steps
    for _ in range(total):
        obs, next_obs, action, reward, done, infos = [], [], [], [], [], []
        for env in range(n_envs):
            episode, step = cursors[env]
            lengths = episodes_per_env[env]
            length = lengths[episode] if episode < len(lengths) else 10**9
            end = step + 1 == length
            obs.append([env * 1000 + episode, step])
            next_obs.append([env * 1000 + episode, step + 1])
            action.append([step / 100])
            reward.append(env * 1000 + episode + step / 1000)
            done.append(end)
            truncated = end and not (terminated_ends and episode % 2 == 0)
            infos.append({"TimeLimit.truncated": truncated})
            cursors[env] = [episode + 1, 0] if end else [episode, step + 1]
        buffer.add(
            np.array(obs),
            np.array(next_obs),
            np.array(action),
            np.array(reward),
            np.array(done),
            infos,
            plan_mean=np.array(action) * 2,
            plan_std=np.full((n_envs, 1), 0.5),
        )


def check_windows(samples, horizon):
    obs = samples.observations.numpy()
    for b in range(obs.shape[1]):
        ids, steps = obs[:, b, 0], obs[:, b, 1]
        assert np.all(ids == ids[0]), f"window crosses an episode end: {obs[:, b]}"
        np.testing.assert_array_equal(steps, steps[0] + np.arange(horizon + 1))
        np.testing.assert_allclose(samples.actions.numpy()[:, b, 0], steps[:-1] / 100, atol=1e-6)
        np.testing.assert_allclose(samples.plan_mean.numpy()[:, b, 0], steps[:-1] / 50, atol=1e-6)
        np.testing.assert_allclose(samples.rewards.numpy()[:, b, 0], ids[0] + steps[:-1] / 1000, atol=1e-3)


def test_windows_never_cross_episode_ends():
    buffer = PlannerReplayBuffer(1000, OBS_SPACE, ACT_SPACE, device="cpu", horizon=3)
    fill(buffer, [[5, 4, 9, 3, 7, 12]])
    np.random.seed(0)
    samples = buffer.sample(512)
    assert samples.observations.shape == (4, 512, 2)
    assert samples.actions.shape == samples.plan_mean.shape == samples.plan_std.shape == (3, 512, 1)
    check_windows(samples, 3)
    # Every valid start is reachable, including windows that end on an episode's final observation.
    starts = set(map(tuple, samples.observations.numpy()[0]))
    assert (0.0, 1.0) in starts and (0.0, 2.0) in starts  # episode of length 5: starts 0, 1, 2
    assert (3.0, 0.0) in starts and (3.0, 1.0) not in starts  # length 3: only start 0


def test_terminal_masking_and_bootstrap_through_time_limits():
    buffer = PlannerReplayBuffer(1000, OBS_SPACE, ACT_SPACE, device="cpu", horizon=2)
    fill(buffer, [[4, 4, 4, 4, 30]])  # even episodes terminate, odd ones are truncated
    np.random.seed(1)
    samples = buffer.sample(400)
    obs, terminated = samples.observations.numpy(), samples.terminated.numpy()[..., 0]
    episode, last_step = obs[0, :, 0], obs[-1, :, 1]
    ends = last_step == np.array([4, 4, 4, 4, 30])[episode.astype(int)]
    assert np.all(terminated[0] == 0)
    np.testing.assert_array_equal(terminated[1], (ends & (episode % 2 == 0)).astype(np.float32))
    assert terminated[1].sum() > 0
    # episodic=False: bootstrap through terminations as the reference code does.
    buffer.episodic = False
    assert buffer.sample(400).terminated.sum().item() == 0.0


def test_n_envs_three_windows_stay_in_their_env():
    buffer = PlannerReplayBuffer(3000, OBS_SPACE, ACT_SPACE, device="cpu", n_envs=3, horizon=3)
    fill(buffer, [[6, 5, 40], [3, 3, 3, 3, 40], [50]])
    np.random.seed(2)
    samples = buffer.sample(600)
    check_windows(samples, 3)
    envs = samples.observations.numpy()[0, :, 0] // 1000
    assert set(envs.astype(int)) == {0, 1, 2}


def test_windows_do_not_cross_the_write_pointer_after_wrapping():
    buffer = PlannerReplayBuffer(20, OBS_SPACE, ACT_SPACE, device="cpu", horizon=3)
    fill(buffer, [[]], steps=200)  # one unfinished episode, wraps the 20-row buffer many times
    assert buffer.full
    np.random.seed(3)
    samples = buffer.sample(300)
    check_windows(samples, 3)
    steps = samples.observations.numpy()[:, :, 1]
    # Rows hold steps 180..199; s_200 is not stored yet, so the newest window is 196..199.
    assert steps.min() == 180 and steps.max() == 199


def test_short_episodes_are_skipped_and_none_valid_raises():
    buffer = PlannerReplayBuffer(100, OBS_SPACE, ACT_SPACE, device="cpu", horizon=3)
    fill(buffer, [[1, 2, 1, 2, 2, 4, 1]])
    samples = buffer.sample(16)  # only the 4-step episode holds a window: start 0 or 1
    check_windows(samples, 3)
    assert set(samples.observations.numpy()[0, :, 0]) == {5.0}
    empty = PlannerReplayBuffer(100, OBS_SPACE, ACT_SPACE, device="cpu", horizon=3)
    fill(empty, [[1, 2, 2, 1, 2]])
    with pytest.raises(ValueError, match="no window of horizon"):
        empty.sample(4)


def test_defaults_for_actions_without_a_planner():
    buffer = PlannerReplayBuffer(10, OBS_SPACE, ACT_SPACE, device="cpu", horizon=1)
    buffer.add(np.zeros((1, 2)), np.ones((1, 2)), np.array([[0.3]]), np.array([1.0]), np.array([False]), [{}])
    assert buffer.plan_mean[0, 0, 0] == pytest.approx(0.3)
    assert buffer.plan_std[0, 0, 0] == pytest.approx(RANDOM_ACTION_STD)


@pytest.mark.parametrize("bad", ["obs", "reward", "next"])
def test_non_finite_data_is_rejected(bad):
    buffer = PlannerReplayBuffer(10, OBS_SPACE, ACT_SPACE, device="cpu")
    obs, next_obs, reward = np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1)
    {"obs": obs, "reward": reward, "next": next_obs}[bad][0] = np.nan
    with pytest.raises(ValueError, match="Non-finite"):
        buffer.add(obs, next_obs, np.zeros((1, 1)), reward, np.array([False]), [{}])
    assert buffer.size() == 0


def test_rejects_image_and_dict_spaces():
    with pytest.raises(TypeError, match="FlattenObservation"):
        PlannerReplayBuffer(10, spaces.Box(0, 255, (8, 8, 3), np.uint8), ACT_SPACE)
    with pytest.raises(TypeError, match="FlattenObservation"):
        PlannerReplayBuffer(10, spaces.Dict({"a": OBS_SPACE}), ACT_SPACE)


def test_each_observation_stored_once_in_float32():
    buffer = PlannerReplayBuffer(1000, spaces.Box(-1, 1, (151,), np.float64), spaces.Box(-1, 1, (61,)), device="cpu")
    assert not hasattr(buffer, "next_observations") or buffer.next_observations is None
    assert buffer.observations.dtype == np.float32
    per_step = buffer.nbytes / 1000
    assert per_step == 151 * 4 + 3 * 61 * 4 + 4 + 2


def test_pickle_round_trip(tmp_path):
    buffer = PlannerReplayBuffer(200, OBS_SPACE, ACT_SPACE, device="cpu", n_envs=2, horizon=3)
    fill(buffer, [[5, 7, 30], [4, 40]])
    path = tmp_path / "buffer.pkl"
    path.write_bytes(pickle.dumps(buffer))
    loaded = pickle.loads(path.read_bytes())
    assert loaded.pos == buffer.pos and loaded.size() == buffer.size()
    np.random.seed(4)
    a = buffer.sample(64)
    np.random.seed(4)
    b = loaded.sample(64)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.numpy(), y.numpy())
    assert loaded.final_observations.keys() == buffer.final_observations.keys()


@pytest.mark.parametrize("full", [False, True])
def test_finished_episodes_only_samples_the_ended_episodes_of_each_env(full):
    """The reference's buffer receives whole episodes: a running episode is not sampled until it ends."""

    def buffer(**kwargs):
        return PlannerReplayBuffer(40 if full else 1000, OBS_SPACE, ACT_SPACE, "cpu", n_envs=2, horizon=3, **kwargs)

    # env 0: an episode of 10 steps, then a running one; env 1: three of 6, then a running one
    episodes = [[10], [6, 6, 6]]
    early = buffer(finished_episodes_only=True)
    fill(early, episodes, steps=4)
    assert early.sampleable_size() == 0  # no episode has ended yet
    finished = buffer(finished_episodes_only=True)
    fill(finished, episodes, steps=25)  # when full (20 rows per env), the 5 oldest rows are overwritten
    samples = finished.sample(400)
    check_windows(samples, 3)
    ids, steps = samples.observations.numpy()[0, :, 0], samples.observations.numpy()[0, :, 1]
    assert set(ids) <= {0.0, 1000.0, 1001.0, 1002.0}, "a window from a running episode was sampled"
    assert steps[ids == 0.0].max() == 10 - 3  # a window may end on the episode's end
    assert finished.sampleable_size() == ((10 - 5) + (18 - 5)) // 2 if full else (10 + 18) // 2
    everything = buffer()
    fill(everything, episodes, steps=25)
    assert everything.sampleable_size() == everything.size()
    assert {1.0, 1003.0} <= set(everything.sample(400).observations.numpy()[0, :, 0])  # the default samples them
    restored = pickle.loads(pickle.dumps(finished))
    assert restored.sampleable_size() == finished.sampleable_size()
