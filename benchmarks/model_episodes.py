"""
What the scripts that replay a trained cell's evaluation episodes share (``ant_flips.py``, ``object_motion.py``): their
command line (the model, its train.py algorithm, the env, the cell's seed, the episode count, the output), the
episodes themselves (one reset with ``10_000 + seed``, as train.py's evaluations, then unseeded resets), the result
file (per-episode records, their summary, arguments and provenance), and reading the model's saved replay buffer.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from provenance import add_provenance_argument, provenance, write_json
from stable_baselines3 import SAC
from stable_baselines3.common.save_util import load_from_pkl
from train import ALGORITHM_CLASSES, ALGORITHMS, D3RLPY_ALGORITHMS


def add_model_arguments(parser: argparse.ArgumentParser, env_help: str) -> None:
    """``--model``, ``--algo`` (an SB3 algorithm of train.py), ``--env``, ``--seed``, ``--episodes``, ``--output``."""
    parser.add_argument("--model", required=True, help="a trained model zip")
    sb3_models = [algo for algo in ALGORITHMS if algo not in D3RLPY_ALGORITHMS]
    parser.add_argument("--algo", default="diffsubgoal", choices=sb3_models, help="its train.py algorithm")
    parser.add_argument("--env", required=True, help=env_help)
    parser.add_argument("--seed", type=int, default=0, help="the cell's seed: episodes are reset from 10_000 + seed")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--output", required=True)
    add_provenance_argument(parser)


def load_cell_model(args: argparse.Namespace, env):
    """The ``--model`` zip as its ``--algo``'s class, on the CPU, with ``env`` (a HER buffer needs it)."""
    return ALGORITHM_CLASSES.get(args.algo, SAC).load(args.model, env=env, device="cpu")


def saved_transitions(path: str) -> tuple[Any, Callable[[np.ndarray], np.ndarray]]:
    """
    A saved replay buffer and a reader of its filled rows: ``rows(array)`` gives one of its arrays' stored
    transitions, the env axis folded in ((N, n_envs, ...) -> (N * n_envs, ...)).
    """
    buffer = load_from_pkl(path)
    n_rows = buffer.buffer_size if buffer.full else buffer.pos

    def rows(values: np.ndarray) -> np.ndarray:
        return values[:n_rows].reshape(-1, *values.shape[2:])

    return buffer, rows


def replay_and_write(
    args: argparse.Namespace,
    model,
    env,
    run_episode: Callable,
    summarise: Callable[[list[dict]], dict],
    model_algo: str,
    **extra,
) -> dict:
    """
    Run ``args.episodes`` episodes of ``model`` in ``env`` and write their result file to ``args.output``.

    :param run_episode: ``(model, env) -> record`` of one episode from the env's next reset
    :param summarise: The records' summary, stored at the file's top level
    :param model_algo: The model's algorithm name (``model_algo``, not ``algo``: report.py reads files with ``algo``
        and ``env`` as training runs)
    :param extra: More top-level entries, after the summary
    :return: The result written
    """
    th.set_num_threads(1)
    run_provenance = provenance(sys.orig_argv, other_load=args.other_load)
    env.reset(seed=10_000 + args.seed)
    episodes = [run_episode(model, env) for _ in range(args.episodes)]
    result = {
        "env": args.env,
        "model_algo": model_algo,
        "seed": args.seed,
        "model_steps": int(model.num_timesteps),
        **summarise(episodes),
        **extra,
        "episodes": episodes,
        "args": vars(args),
        "provenance": run_provenance,
    }
    print({key: value for key, value in result.items() if key not in ("episodes", "args", "provenance")})
    write_json(args.output, result)
    return result
