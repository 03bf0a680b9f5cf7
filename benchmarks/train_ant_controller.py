"""
Train (or resume) the AntMaze waypoint controller and export its actor weights as package data.

    OMP_NUM_THREADS=1 python benchmarks/train_ant_controller.py --steps 400000 --dir runs/ant_controller
    python benchmarks/train_ant_controller.py --export-only --dir runs/ant_controller   # weights from the latest run

Stopping the process (Ctrl-C) and running the same command again resumes from the latest checkpoint.
"""

from __future__ import annotations

import argparse

import torch as th

from sb3_diffsubgoal.datasets.generators.ant_controller import (
    WEIGHTS_FILE,
    AntWaypointController,
    evaluate_waypoint_following,
    export_controller_weights,
    latest_checkpoint,
    train_ant_controller,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=400_000, help="total env steps of the run")
    parser.add_argument("--dir", default="runs/ant_controller", help="checkpoint folder")
    parser.add_argument("--checkpoint-freq", type=int, default=25_000)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--export-only", action="store_true", help="only export the latest checkpoint's actor")
    parser.add_argument("--output", default=str(WEIGHTS_FILE), help="exported weights zip")
    parser.add_argument("--eval-waypoints", type=int, default=200, help="waypoint trials of the exported controller")
    args = parser.parse_args()
    th.set_num_threads(1)
    if args.export_only:
        from pathlib import Path

        from stable_baselines3 import SAC

        path = latest_checkpoint(Path(args.dir))
        if path is None:
            raise SystemExit(f"no checkpoint in {args.dir}")
        model = SAC.load(path, device="cpu")
    else:
        model = train_ant_controller(args.steps, args.dir, args.checkpoint_freq, seed=args.seed, device=args.device)
    out = export_controller_weights(model, args.output, training_steps=int(model.num_timesteps))
    metrics = evaluate_waypoint_following(AntWaypointController(out), n_waypoints=args.eval_waypoints)
    out = export_controller_weights(model, args.output, training_steps=int(model.num_timesteps), **metrics)
    print(f"exported the actor after {model.num_timesteps} steps to {out}; waypoint following: {metrics}")


if __name__ == "__main__":
    main()
