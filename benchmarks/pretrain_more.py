"""
Would longer offline pretraining help a trained DiffSubgoal? The model's V and subgoal policy are trained further on
its dataset, ``--rounds`` times ``--steps`` gradient steps, and a copy of the model is saved after each round as
``<out-dir>/model_pretrain<total updates>.zip``; its low level is left as it was. The copies are then read by the
checks that need no online training: ``subgoal_validity.py`` (are the subgoals in free cells?) and
``subgoal_oracle.py`` (the frozen low level's success with them, and V's ranking of maze distances). A log of each
round (updates, seconds, the last pretraining metrics) and the provenance go to ``<out-dir>/pretrain_more.json``,
each round's ``pretrain/`` metrics to ``<out-dir>/logs_pretrain<total updates>/progress.csv`` (its
``pretrain/steps`` count on from the model's earlier updates; the input statistics stay those the model was fitted
with).

    python benchmarks/pretrain_more.py --model <checkpoints>/PointMaze_Ultra-v3_diffsubgoal_seed0/model.zip \
        --dataset <results>/datasets/PointMaze_Ultra-v3_300000_seed1000.npz --env PointMaze_Ultra-v3 \
        --steps 20000 --rounds 3 --out-dir <results>/pretrain_more_seed0
    python benchmarks/subgoal_oracle.py --model <results>/pretrain_more_seed0/model_pretrain60000.zip --cells-ahead \
        --dataset ... --env PointMaze_Ultra-v3 --seed 0 --output <results>/pretrain_more_seed0/subgoal_oracle_60000.json

(give each check its own ``--output``: their default file is per env and seed). ``--override`` continues with some of
the model's saved settings changed, e.g. ``'{"awr_temperature": 10.0}'`` or ``'{"gamma": 0.995}'`` (V's discount and
its goal sampling; the frozen low level is not trained, so its own use of gamma does not matter to the checks); the
networks' sizes cannot change. The dataset must be the one the model was pretrained on: a ``train.py --corrupt``
cell's corrupted data are not on disk, so such cells are not supported; nor are models that train V and the subgoal
policy online (``online_subgoal_training``), whose normalizers were fitted on their online data too.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch as th
from provenance import add_provenance_argument, provenance, write_json
from stable_baselines3.common.logger import configure
from subgoal_validity import load_pretrained, sha256

from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.datasets import load_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, help="a trained DiffSubgoal (e.g. a benchmark cell's checkpoint)")
    parser.add_argument("--dataset", required=True, help="the dataset it was pretrained on")
    parser.add_argument("--env", required=True)
    parser.add_argument("--steps", type=int, required=True, help="pretraining updates per round (V and subgoal policy)")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--out-dir", required=True)
    parser.add_argument("--seed", type=int, default=0, help="seed of the pretraining batches")
    parser.add_argument("--override", default="{}", help="JSON: saved settings to change before training on")
    add_provenance_argument(parser)
    args = parser.parse_args()
    if args.steps < 1 or args.rounds < 1:
        parser.error(f"--steps and --rounds must be >= 1, got {args.steps} and {args.rounds}")
    th.set_num_threads(1)
    run_provenance = provenance(sys.orig_argv, other_load=args.other_load)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = make_goal_env(args.env, continuing_task=False)
    overrides = json.loads(args.override)
    model = load_pretrained(args.model, env=env, device="cpu", custom_objects=overrides)
    not_applied = {key: value for key, value in overrides.items() if getattr(model, key, object()) != value}
    if not_applied:
        raise ValueError(f"--override {not_applied}: not settings saved with {args.model}")
    if model.online_subgoal_training:
        raise ValueError(f"{args.model}: online_subgoal_training=True; its V and subgoal policy also trained on online data")
    if model.subgoal_pretrain_steps is not None:
        raise ValueError(
            f"{args.model}: subgoal_pretrain_steps={model.subgoal_pretrain_steps}; V and subgoal policy must share one count"
        )
    # only the offline data: the checkpoint's replay buffer (with the online episodes) is not loaded
    model.replay_buffer.add_trajectories(load_dataset(args.dataset, env=env))
    model.set_random_seed(args.seed)
    updates = int(model.pretrain_steps)
    log = {"model": args.model, "model_sha256": sha256(args.model), "dataset_sha256": sha256(args.dataset)}
    log.update({"initial_pretrain_steps": updates, "rounds": [], "args": vars(args), "provenance": run_provenance})
    for _ in range(args.rounds):
        start = time.perf_counter()
        model.set_logger(configure(str(out_dir / f"logs_pretrain{updates + args.steps}"), ["csv"]))
        updates += args.steps
        model.pretrain_steps = updates  # the new total: pretrain() runs the steps beyond those done
        metrics = model.pretrain()
        path = out_dir / f"model_pretrain{updates}.zip"
        model.save(path)
        seconds = time.perf_counter() - start
        log["rounds"].append({"pretrain_steps": updates, "seconds": seconds, "metrics": metrics, "model": str(path)})
        print(f"{updates} updates ({seconds:.0f} s): {path}", flush=True)
        write_json(out_dir / "pretrain_more.json", log)


if __name__ == "__main__":
    main()
