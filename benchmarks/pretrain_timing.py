"""
Wall-clock per offline pretraining update (one step of V and one of the subgoal policy) of this checkout and of
other checkouts of the package (e.g. a ``git worktree`` of an older commit), at the paper sizes (V 3x512, batch
1024) and the small CPU sizes (V 2x256, batch 256). Each (checkout, size) is timed in a fresh process, the
checkouts alternating within each repeat so they see the same machine load. Writes the timings, the
configuration and the provenance to ``--output``.

    git worktree add --detach /tmp/dsg-24fe630 24fe630
    OMP_NUM_THREADS=1 python benchmarks/pretrain_timing.py --baseline /tmp/dsg-24fe630 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from provenance import add_provenance_argument, provenance, write_json

SIZES = {
    "paper": {"value_net_arch": [512, 512, 512], "batch_size": 1024},
    "small": {"value_net_arch": [256, 256], "batch_size": 256},
}

# Runs in the timed process, with the checkout under test first on sys.path
WORKER = """
import json, sys, time
import torch as th
th.set_num_threads(1)
import sb3_diffsubgoal
from sb3_diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.datasets import generate_dataset
config = json.loads(sys.argv[1])
env = make_goal_env(config["env"], continuing_task=False)
dataset = generate_dataset(config["env"], n_steps=20_000, seed=0, progress_bar=False)
model = DiffSubgoal(
    "MultiInputPolicy", env, offline_dataset=dataset, pretrain_steps=1, pretrain_batch_size=config["batch_size"],
    value_net_arch=config["value_net_arch"], subgoal_net_arch=[256, 256], seed=0, device=config["device"],
)
model.learn(0)
if config["matmul_precision"]:
    th.set_float32_matmul_precision(config["matmul_precision"])
trainer, buffer, batch_size = model._subgoal_trainer, model.replay_buffer, config["batch_size"]
for _ in range(config["warmup"]):
    trainer.train_step(buffer, batch_size)
times = []
for _ in range(config["updates"]):
    start = time.perf_counter()
    trainer.train_step(buffer, batch_size)
    if config["device"] != "cpu":
        th.cuda.synchronize()
    times.append(time.perf_counter() - start)
print(json.dumps({"seconds": times, "package": sb3_diffsubgoal.__file__}))
"""


def commit_of(root: Path) -> str:
    """Short commit of the checkout at ``root`` (a git worktree or clone)."""
    result = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
    )
    return result.stdout.strip()


def time_checkout(root: Path, config: dict) -> dict:
    """One timed process for the package checkout at ``root``."""
    environment = {**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"}
    output = subprocess.run(
        [sys.executable, "-c", WORKER, json.dumps(config)],
        env=environment,
        cwd=root,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    result = json.loads(output.strip().splitlines()[-1])
    if not result["package"].startswith(str(root)):
        raise RuntimeError(f"the package was imported from {result['package']}, not from {root}")
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", action="append", default=[], help="another checkout of the package (repeatable)")
    parser.add_argument("--env", default="PointMaze_UMaze-v3")
    parser.add_argument("--sizes", nargs="+", choices=list(SIZES), default=list(SIZES))
    parser.add_argument("--updates", type=int, default=None, help="timed updates per process (default 20 paper, 100 small)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--matmul-precision",
        choices=["high", "medium"],
        default=None,
        help="also time this checkout under torch.set_float32_matmul_precision(...) (medium: bfloat16 matmuls on CPUs "
        "with AVX512-BF16/AMX, TF32 on GPUs)",
    )
    parser.add_argument("--output", default="benchmarks/results/pretrain_timing.json")
    add_provenance_argument(parser)
    args = parser.parse_args()
    run_provenance = provenance(sys.orig_argv, other_load=args.other_load)
    here = Path(__file__).resolve().parents[1]
    baselines = {path: f"{commit_of(Path(path))} ({path})" for path in args.baseline}
    roots = {"this checkout": (here, None), **{baselines[path]: (Path(path).resolve(), None) for path in args.baseline}}
    if args.matmul_precision:
        roots[f"this checkout, matmul_precision={args.matmul_precision}"] = (here, args.matmul_precision)
    results: dict[str, dict[str, list[float]]] = {name: {size: [] for size in args.sizes} for name in roots}
    started = time.time()
    for repeat in range(args.repeats):
        for size in args.sizes:
            updates = args.updates or (20 if size == "paper" else 100)
            for name, (root, precision) in roots.items():
                config = {
                    "env": args.env,
                    "device": args.device,
                    "warmup": 3,
                    "updates": updates,
                    "matmul_precision": precision,
                }
                config.update(SIZES[size])
                seconds = time_checkout(root, config)["seconds"]
                results[name][size].append(sorted(seconds)[len(seconds) // 2])
                print(f"repeat {repeat} {size:5s} {name}: median {1e3 * results[name][size][-1]:.1f} ms/update", flush=True)
    summary = {
        name: {
            size: {"median_ms_per_update": 1e3 * sorted(values)[len(values) // 2], "repeats_ms": [1e3 * v for v in values]}
            for size, values in sizes.items()
        }
        for name, sizes in results.items()
    }
    for size in args.sizes:
        for baseline in args.baseline:
            base = summary[baselines[baseline]][size]["median_ms_per_update"]
            for name in roots:
                if roots[name][0] == here:
                    ratio = base / summary[name][size]["median_ms_per_update"]
                    print(f"{size}: {name} is {ratio:.2f}x faster than {baselines[baseline]}")
                    summary[name][size][f"speedup_vs {baselines[baseline]}"] = ratio
    write_json(
        args.output,
        {
            "config": {**vars(args), "sizes": {size: SIZES[size] for size in args.sizes}, "seconds": time.time() - started},
            "results": summary,
            "provenance": run_provenance,
        },
    )


if __name__ == "__main__":
    main()
