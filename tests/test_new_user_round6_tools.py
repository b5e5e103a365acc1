"""Issue 44, the newcomer's sixth round, the command-line tools: the zoo's ``--trial-id 0``, damaged evaluation
tables, ``fidelity``'s errors and console script, the published curves of a wheel install, and the tools' wording."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

# ------------------------------------------------------------------ 1: zoo train --trial-id 0


def _study(storage: str, name: str) -> None:
    """A study of two finished trials (no training): trial 0 and trial 1, each with its own parameters."""
    import optuna

    study = optuna.create_study(storage=storage, study_name=name, direction="maximize")
    distributions = {
        "prior_coef": optuna.distributions.FloatDistribution(0.1, 10.0, log=True),
        "num_samples": optuna.distributions.CategoricalDistribution([128, 256, 512]),
    }
    trials = [(2.0, {"prior_coef": 7.5, "num_samples": 128}), (1.0, {"prior_coef": 0.2, "num_samples": 512})]
    for value, params in trials:
        study.add_trial(optuna.trial.create_trial(params=params, distributions=distributions, value=value))


def _hyperparameters(tmp_path: Path, trial_id: int | None, **custom: object) -> dict:
    pytest.importorskip("rl_zoo3")
    from rl_zoo3.exp_manager import ExperimentManager

    from sb3_tdmpc_pc2.zoo import CONFIG_DIR, register

    register()
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    if not (tmp_path / "study.db").exists():
        _study(storage, "small")
    manager = ExperimentManager(
        argparse.Namespace(),
        "tdmpcpc2",
        "Pendulum-v1",
        str(tmp_path / "logs"),
        hyperparams=custom or None,
        storage=storage,
        study_name="small",
        trial_id=trial_id,
        config=str(CONFIG_DIR / "tdmpcpc2.yml"),
    )
    return manager.read_hyperparameters()[0]


def test_zoo_trial_id_0_applies_that_trials_parameters(tmp_path: Path) -> None:
    config = _hyperparameters(tmp_path, None)
    assert config["prior_coef"] != 7.5 and config["num_samples"] != 128
    first = _hyperparameters(tmp_path, 0)  # rl-zoo3 alone tests the id for truth: the config's values
    assert first["prior_coef"] == 7.5 and first["num_samples"] == 128 and first["num_elites"] == 16
    assert _hyperparameters(tmp_path, 1)["prior_coef"] == 0.2  # other ids as before
    # --hyperparams still come last, as for any other trial
    assert _hyperparameters(tmp_path, 0, prior_coef=3.0)["prior_coef"] == 3.0
