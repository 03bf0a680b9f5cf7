"""
Run one cell through rl-zoo3's own ``train`` (``sb3-diffsubgoal train``, any zoo algorithm and hyperparameter file)
and record its evaluations as a result file in ``benchmarks/train.py``'s format, so benchmark.md's tables and
figures show it beside the cells of ``train.py``. It checks a baseline against the recipe its maintainers tuned,
with their code path (their env wrappers, ``VecNormalize``, their ``EvalCallback``), not this package's harness.

    python benchmarks/zoo_recipe.py --name sac_her_zoo_recipe --algo sac --env FetchReach-v4 \
        --conf benchmarks/zoo/sac_fetchreach.yml --seed 0 --eval-freq 1000 \
        --output benchmarks/results/fetchreach_sac_her_zoo/FetchReach-v4_sac_her_zoo_recipe_seed0.json

The success rate of an evaluation is the mean of ``evaluations.npz``'s ``successes`` row (the env's
``info["is_success"]`` at each episode's end, as rl-zoo3's ``EvalCallback`` records it); its eval env is rl-zoo3's,
reset with the zoo's own seeds, not ``train.py``'s ``10_000 + seed``. ``seconds_per_step_online`` is the wall time of
the whole ``train`` call over its steps, evaluations included.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from provenance import add_provenance_argument, provenance, write_json

from sb3_diffsubgoal import zoo


def curve_from_evaluations(path: str | Path) -> list[dict[str, float]]:
    """
    :param path: An ``evaluations.npz`` written by SB3's ``EvalCallback``.
    :return: One ``{"steps", "success_rate", "mean_return"}`` point per evaluation.
    :raises ValueError: when the file has no ``successes`` (the env reports no ``is_success``) or its rows do not
        match its ``timesteps``.
    """
    evaluations = np.load(path)
    if "successes" not in evaluations.files or evaluations["successes"].size == 0:
        raise ValueError(f"{path}: no 'successes' array (keys: {evaluations.files}); does the env report is_success?")
    timesteps, successes, returns = evaluations["timesteps"], evaluations["successes"], evaluations["results"]
    if len(successes) != len(timesteps):
        raise ValueError(f"{path}: {len(successes)} rows of successes for {len(timesteps)} timesteps")
    return [
        {"steps": int(step), "success_rate": float(np.mean(success)), "mean_return": float(np.mean(episode_returns))}
        for step, success, episode_returns in zip(timesteps, successes, returns, strict=True)
    ]


def recipe(conf: str, env: str) -> dict:
    """The hyperparameters of ``env`` in the YAML file ``conf`` (a clear error when it has no section for it)."""
    with open(conf) as handle:
        sections = yaml.safe_load(handle)
    if env not in sections:
        raise ValueError(f"{conf}: no section {env!r} (sections: {sorted(sections)})")
    return sections[env]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--name", required=True, help="the result's algorithm name, e.g. sac_her_zoo_recipe")
    parser.add_argument("--algo", required=True, help="rl-zoo3's algorithm, e.g. sac")
    parser.add_argument("--env", required=True)
    parser.add_argument("--conf", required=True, help="rl-zoo3 hyperparameter YAML with a section for --env")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=None, help="default: the YAML's n_timesteps")
    parser.add_argument("--eval-freq", type=int, default=1000)
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--log-folder", default=None, help="rl-zoo3's -f (default: a temporary folder)")
    parser.add_argument("--output", required=True)
    add_provenance_argument(parser)
    args = parser.parse_args()
    hyperparams = recipe(args.conf, args.env)
    steps = int(args.steps or hyperparams["n_timesteps"])
    run_provenance = provenance(sys.orig_argv, other_load=args.other_load)
    with tempfile.TemporaryDirectory() as scratch:
        logs = Path(args.log_folder or scratch)
        start = time.perf_counter()
        zoo.main(
            ["train", "--algo", args.algo, "--env", args.env, "-conf", args.conf, "--seed", str(args.seed),
             "-n", str(steps), "--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes),
             "--n-eval-envs", "1", "-f", str(logs)]
        )  # fmt: skip
        wall_seconds = time.perf_counter() - start
        runs = sorted((logs / args.algo).glob(f"{args.env}_*"), key=lambda path: path.stat().st_mtime)
        curve = curve_from_evaluations(runs[-1] / "evaluations.npz")
    result = {
        "algo": args.name,
        "env": args.env,
        "seed": args.seed,
        "args": {**vars(args), "steps": steps, "zoo_hyperparams": hyperparams},
        "curve": curve,
        "train_seconds": wall_seconds,
        "pretrain_seconds": 0.0,
        "seconds_per_step_online": wall_seconds / steps,
        "resumed_at": [],
        "provenance": run_provenance,
    }
    print(json.dumps(result["curve"]))
    write_json(args.output, result)


if __name__ == "__main__":
    main()
