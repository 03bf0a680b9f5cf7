"""
rl-zoo3 bridge: ``sb3-diffsubgoal train | enjoy | optimize ...`` (or ``python -m sb3_diffsubgoal.zoo ...``).

This is the only module of the package that imports :mod:`rl_zoo3` (importing it patches
``gymnasium.wrappers.TimeLimit``). :func:`register` makes DiffSubgoal, its Optuna sampler, the names used in YAML
strings, the gymnasium-robotics envs and this package's ultra mazes known to rl-zoo3; :func:`main` adds
``--algo diffsubgoal`` and the packaged hyperparameter file (unless given) and runs the zoo's ``train`` or ``enjoy``.
See ``docs/rl_zoo.md``.
"""

from __future__ import annotations

import os
import random
import sys
import time
from collections.abc import Sequence
from importlib import resources
from typing import TYPE_CHECKING, Any

import optuna

from sb3_diffsubgoal.common.wrappers import report_success_in_spec

if TYPE_CHECKING:
    from rl_zoo3.exp_manager import ExperimentManager

ALGO_NAME = "diffsubgoal"
COMMANDS = ("train", "enjoy", "optimize")
CONFIG_FILE = "diffsubgoal.yml"

USAGE = f"""usage: sb3-diffsubgoal {{train,enjoy,optimize}} [rl-zoo3 arguments]

  train     rl-zoo3 train with --algo {ALGO_NAME} and the packaged hyperparameters (-conf overrides them)
  enjoy     rl-zoo3 enjoy with --algo {ALGO_NAME}
  optimize  rl-zoo3 train -optimize (Optuna; --storage/--study-name share a study between processes)

Run "sb3-diffsubgoal train --help" for the rl-zoo3 options."""


class InfeasibleHyperparameters(optuna.TrialPruned, ValueError):
    """A sampled configuration that DiffSubgoal cannot use: Optuna records the trial as pruned."""


def default_config_path() -> str:
    """
    The hyperparameter file shipped with the package (``sb3_diffsubgoal/hyperparams/diffsubgoal.yml``), falling back
    to the repository's ``hyperparams/diffsubgoal.yml`` in a source checkout.

    :return: Path of the YAML file
    """
    packaged = resources.files("sb3_diffsubgoal") / "hyperparams" / CONFIG_FILE
    if packaged.is_file():
        return str(packaged)
    repository = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "hyperparams", CONFIG_FILE)
    if os.path.isfile(repository):
        return repository
    raise FileNotFoundError(f"no packaged {CONFIG_FILE} (looked at {packaged} and {repository})")


def convert_diffsubgoal_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Turn sampled (or stored, for ``--trial-id``) trial parameters into DiffSubgoal keyword arguments.

    :param sampled_params: Trial parameters as :func:`sample_diffsubgoal_params` suggests them
    :return: Constructor keyword arguments
    """
    hyperparams = dict(sampled_params)
    if "one_minus_gamma" in hyperparams:
        hyperparams["gamma"] = 1.0 - hyperparams.pop("one_minus_gamma")
    start, end = hyperparams.get("guidance_coef_start"), hyperparams.get("guidance_coef_end")
    if start is not None and end is not None and end > start:
        raise InfeasibleHyperparameters(f"guidance_coef_end ({end:.3g}) must not exceed guidance_coef_start ({start:.3g})")
    interval, steps = hyperparams.get("subgoal_interval"), hyperparams.get("subgoal_steps")
    if interval is not None and steps is not None and interval > steps:
        raise InfeasibleHyperparameters(f"subgoal_interval ({interval}) must not exceed subgoal_steps ({steps})")
    return hyperparams


def sample_diffsubgoal_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """
    Optuna sampler of DiffSubgoal hyperparameters (the rl-zoo3 ``HYPERPARAMS_SAMPLER`` signature).

    Samples ``subgoal_steps``, ``subgoal_interval``, ``guidance_coef_start``/``end``, ``rnd_coef``, ``awr_temperature``,
    ``learning_rate``, ``subgoal_learning_rate`` and ``gamma`` (as ``one_minus_gamma``); the network sizes, batch sizes
    and the dataset stay as in the YAML. Infeasible combinations (guidance decaying upwards, subgoals re-planned less
    often than their horizon) raise :class:`InfeasibleHyperparameters`, a ``ValueError`` that Optuna records as pruned.

    :param trial: The Optuna trial
    :param n_actions: Action dimension (unused)
    :param n_envs: Number of envs (unused)
    :param additional_args: rl-zoo3's extra arguments (unused: DiffSubgoal sets up its HER buffer itself)
    :return: DiffSubgoal keyword arguments
    """
    params = {
        "subgoal_steps": trial.suggest_categorical("subgoal_steps", [5, 10, 15, 25, 50]),
        "subgoal_interval": trial.suggest_categorical("subgoal_interval", [1, 2, 5, 10]),
        "guidance_coef_start": trial.suggest_float("guidance_coef_start", 0.3, 3.0, log=True),
        "guidance_coef_end": trial.suggest_float("guidance_coef_end", 0.0, 1.0),
        "rnd_coef": trial.suggest_categorical("rnd_coef", [0.0, 0.01, 0.1, 0.5]),
        "awr_temperature": trial.suggest_float("awr_temperature", 0.1, 10.0, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 3e-5, 3e-3, log=True),
        "subgoal_learning_rate": trial.suggest_float("subgoal_learning_rate", 3e-5, 3e-3, log=True),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 1e-3, 0.05, log=True),
    }
    return convert_diffsubgoal_params(params)


def register() -> None:
    """
    Make DiffSubgoal usable by rl-zoo3 in this process (idempotent): ``ALGOS["diffsubgoal"]``, the Optuna sampler and
    converter, the names that YAML strings may use (``DiffSubgoalHerReplayBuffer``, ``DiffSubgoal``,
    ``sb3_diffsubgoal``, e.g. ``replay_buffer_class: DiffSubgoalHerReplayBuffer``), and the gymnasium-robotics envs
    plus ``PointMaze_Ultra-v3`` / ``AntMaze_Ultra-v5``.
    """
    import rl_zoo3.exp_manager
    import rl_zoo3.hyperparams_opt
    import rl_zoo3.utils

    import sb3_diffsubgoal
    from sb3_diffsubgoal.envs import register_robotics_envs

    register_robotics_envs()
    rl_zoo3.utils.ALGOS[ALGO_NAME] = sb3_diffsubgoal.DiffSubgoal
    rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER[ALGO_NAME] = sample_diffsubgoal_params
    rl_zoo3.hyperparams_opt.HYPERPARAMS_CONVERTER[ALGO_NAME] = convert_diffsubgoal_params
    # rl-zoo3 eval()s string-valued policy_kwargs / replay_buffer_class / replay_buffer_kwargs in these globals
    names = {
        "sb3_diffsubgoal": sb3_diffsubgoal,
        "DiffSubgoal": sb3_diffsubgoal.DiffSubgoal,
        "DiffSubgoalHerReplayBuffer": sb3_diffsubgoal.DiffSubgoalHerReplayBuffer,
    }
    for name, value in names.items():
        setattr(rl_zoo3.exp_manager, name, value)
    _patch_eval_env_kwargs(rl_zoo3.exp_manager.ExperimentManager)


def _patch_eval_env_kwargs(manager_class: type[ExperimentManager]) -> None:
    """
    Give the eval envs the YAML ``env_kwargs`` when ``--eval-env-kwargs`` is not given, and record ``is_success`` in
    the Monitor files unless the YAML sets ``monitor_kwargs`` (idempotent).

    rl-zoo3 2.9 binds ``eval_env_kwargs`` to the CLI ``--env-kwargs`` dict before reading the YAML and then rebinds
    ``env_kwargs`` to the YAML's, so without this the EvalCallback env of ``PointMaze_*`` ignores
    ``continuing_task: False`` (episodes never end at the goal and success is read at the time limit only).

    :param manager_class: ``rl_zoo3.exp_manager.ExperimentManager``
    """
    original = manager_class._preprocess_hyperparams
    if getattr(original, "_diffsubgoal_patched", False):
        return

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]):
        result = original(self, hyperparams)
        if self._eval_env_kwargs_args is None:
            self.eval_env_kwargs = self.env_kwargs
        if not self.monitor_kwargs:  # monitor.csv gets an is_success column (rl_zoo3.plots.plot_train -y success)
            self.monitor_kwargs = {"info_keywords": ("is_success",)}
        return result

    _preprocess_hyperparams._diffsubgoal_patched = True  # type: ignore[attr-defined]
    manager_class._preprocess_hyperparams = _preprocess_hyperparams  # type: ignore[method-assign]


def _has_option(argv: Sequence[str], *names: str) -> bool:
    """Whether one of the option ``names`` is in ``argv`` (as ``--name value`` or ``--name=value``)."""
    return any(argument in names or argument.split("=", 1)[0] in names for argument in argv)


def build_zoo_argv(command: str, argv: Sequence[str]) -> list[str]:
    """
    The rl-zoo3 arguments for ``command``: ``argv`` plus ``--algo diffsubgoal``, ``-conf <packaged YAML>`` (train and
    optimize), ``-optimize`` (optimize) and ``--num-threads 1`` (when ``OMP_NUM_THREADS`` is unset), each only when
    the user did not give it.

    :param command: ``"train"``, ``"enjoy"`` or ``"optimize"``
    :param argv: The user's rl-zoo3 arguments
    :return: The arguments passed on to rl-zoo3
    """
    if command not in COMMANDS:
        raise ValueError(f"unknown command {command!r}, expected one of {', '.join(COMMANDS)}")
    arguments = list(argv)
    added: list[str] = []
    if not _has_option(arguments, "--algo"):
        added += ["--algo", ALGO_NAME]
    if command != "enjoy" and not _has_option(arguments, "-conf", "--conf-file"):
        added += ["-conf", default_config_path()]
    if command == "optimize" and not _has_option(arguments, "-optimize", "--optimize-hyperparameters"):
        added.append("-optimize")
    if "OMP_NUM_THREADS" not in os.environ and not _has_option(arguments, "--num-threads"):
        added += ["--num-threads", "1"]  # several times faster than torch's default on small CPUs
    return added + arguments


def _option_value(argv: Sequence[str], name: str) -> str | None:
    """The value of the last ``name value`` / ``name=value`` option in ``argv`` (None when absent)."""
    value = None
    for index, argument in enumerate(argv):
        if argument == name and index + 1 < len(argv):
            value = argv[index + 1]
        elif argument.startswith(name + "="):
            value = argument[len(name) + 1 :]
    return value


def prepare_storage(storage: str, attempts: int = 5) -> None:
    """
    Create the tables of an Optuna RDB storage, retrying when another worker creates them at the same moment
    (two processes starting together on a fresh sqlite file race on ``CREATE TABLE``). Journal files (``*.log``)
    need nothing.

    :param storage: Optuna storage URL, e.g. ``sqlite:///study.db`` or ``postgresql://user:pass@host/db``
    :param attempts: How many times to try
    """
    if storage.endswith(".log"):
        return
    for attempt in range(attempts):
        try:
            optuna.storages.RDBStorage(storage)
            return
        except Exception:
            if attempt == attempts - 1:
                raise
            time.sleep(0.5 + random.random())


def main(argv: Sequence[str] | None = None) -> None:
    """
    Run ``train``, ``enjoy`` or ``optimize`` through rl-zoo3 with DiffSubgoal registered.

    :param argv: ``[command, *rl_zoo3_arguments]``; default ``sys.argv[1:]``
    """
    arguments = list(sys.argv[1:] if argv is None else argv)
    if not arguments or arguments[0] in ("-h", "--help"):
        print(USAGE)
        return
    command = arguments[0]
    if command not in COMMANDS:
        raise SystemExit(f"{USAGE}\n\nerror: unknown command {command!r}")
    zoo_argv = build_zoo_argv(command, arguments[1:])
    register()
    env_id = _option_value(zoo_argv, "--env")
    if env_id is not None:
        report_success_in_spec(env_id)  # the Monitor files and enjoy's "Success rate" see info["is_success"]
    storage = _option_value(zoo_argv, "--storage")
    if command != "enjoy" and storage is not None:
        prepare_storage(storage)
    saved_argv = sys.argv
    sys.argv = [f"sb3-diffsubgoal {command}", *zoo_argv]  # rl-zoo3 parses sys.argv
    try:
        if command == "enjoy":
            from rl_zoo3.enjoy import enjoy

            enjoy()
        else:
            from rl_zoo3.train import train

            train()
    finally:
        sys.argv = saved_argv


if __name__ == "__main__":
    main()
