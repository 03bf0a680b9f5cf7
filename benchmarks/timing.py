"""
Wall-clock per online env step of DiffSubgoal and SB3 SAC+HER at equal networks and batch (2x256, batch 256,
``subgoal_interval=1``, one torch thread), measured in one process, alternating the two algorithms so both see the
same machine load; then, for each, a per-part profile of one more run: env step, subgoal proposal, action
prediction, HER sampling, the forwards of each network inside ``train`` (critics, target critics, actor, guidance
critic, V), the backward passes, the optimizer steps, and the rest of ``train`` (loss arithmetic, Polyak updates,
metrics, logging) and of SB3's rollout loop. The profile's timers wrap those calls (forward hooks, patched methods),
so its parts add up to the instrumented step time, reported next to the plain one. Writes the timings, the
profile, the configuration and the provenance to ``--output`` (default ``benchmarks/results/timing_<env>.json``).

    OMP_NUM_THREADS=1 python benchmarks/timing.py --env PointMaze_UMaze-v3 --steps 1000 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict

import numpy as np
import torch as th
from provenance import add_provenance_argument, provenance, write_json
from stable_baselines3 import SAC, HerReplayBuffer

from sb3_diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.datasets import generate_dataset


class Timers:
    """Seconds per part; nested timed calls are charged to the innermost part only."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self._stack: list[list] = []

    def start(self, name: str) -> None:
        now = time.perf_counter()
        if self._stack:
            outer = self._stack[-1]
            self.seconds[outer[0]] += now - outer[1]
        self._stack.append([name, now])

    def stop(self) -> None:
        now = time.perf_counter()
        name, started = self._stack.pop()
        self.seconds[name] += now - started
        if self._stack:
            self._stack[-1][1] = now

    def wrap(self, owner: object, attribute: str, name: str) -> None:
        original = getattr(owner, attribute)

        def timed(*args, **kwargs):
            self.start(name)
            try:
                return original(*args, **kwargs)
            finally:
                self.stop()

        setattr(owner, attribute, timed)

    def hook(self, module: th.nn.Module, name: str) -> None:
        module.register_forward_pre_hook(lambda *_: self.start(name))
        module.register_forward_hook(lambda *_: self.stop())


def instrument(model, timers: Timers) -> None:
    timers.wrap(model.env, "step", "env step")
    timers.wrap(model.replay_buffer, "sample", "HER sampling")
    timers.wrap(model.policy, "predict", "action prediction")
    timers.wrap(model, "train", "train: other (losses, Polyak, metrics, logging)")
    networks = {"critic": model.critic, "critic_target": model.critic_target, "actor": model.actor}
    if isinstance(model, DiffSubgoal):
        timers.wrap(model, "_propose_subgoals", "subgoal proposal")
        networks.update(guidance_critic=model.guidance_critic, value_net=model.value_net)
        optimizers = [model.actor.optimizer, model.critic.optimizer, model.guidance_critic.optimizer]
    else:
        optimizers = [model.actor.optimizer, model.critic.optimizer]
    for name, network in networks.items():
        timers.hook(network, f"forward: {name}")
    for optimizer in [*optimizers, model.ent_coef_optimizer]:
        if optimizer is not None:
            timers.wrap(optimizer, "step", "optimizer steps")
    timers.wrap(th.Tensor, "backward", "backward passes")


def profile(model, steps: int) -> dict:
    """Per-part milliseconds per env step of ``steps`` instrumented steps (the model's timers stay installed)."""
    timers = Timers()
    original_backward = th.Tensor.backward
    instrument(model, timers)
    try:
        start = time.perf_counter()
        timers.start("rollout loop and callbacks")
        model.learn(steps, reset_num_timesteps=False)
        timers.stop()
        total = time.perf_counter() - start
    finally:
        th.Tensor.backward = original_backward
    parts = {name: 1e3 * seconds / steps for name, seconds in sorted(timers.seconds.items(), key=lambda item: -item[1])}
    return {"instrumented_ms_per_step": 1e3 * total / steps, "parts_ms": parts}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="PointMaze_UMaze-v3")
    parser.add_argument("--steps", type=int, default=1000, help="timed online steps per repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--net-width", type=int, default=256)
    parser.add_argument("--net-depth", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--matmul-precision",
        choices=["highest", "high", "medium"],
        default="highest",
        help="torch.set_float32_matmul_precision for both algorithms (high: TF32 on GPUs)",
    )
    parser.add_argument("--output", default=None, help="result file (default: benchmarks/results/timing_<env>.json)")
    add_provenance_argument(parser)
    args = parser.parse_args()
    th.set_num_threads(1)
    run_provenance = provenance(sys.orig_argv, other_load=args.other_load)
    th.set_float32_matmul_precision(args.matmul_precision)
    widths = [args.net_width] * args.net_depth
    common = dict(
        learning_starts=1000, batch_size=args.batch_size, policy_kwargs=dict(net_arch=widths), seed=0, device=args.device
    )
    models = {
        "sac_her": SAC(
            "MultiInputPolicy",
            make_goal_env(args.env, continuing_task=False),
            replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
            **common,
        ),
        "diffsubgoal": DiffSubgoal(
            "MultiInputPolicy",
            make_goal_env(args.env, continuing_task=False),
            offline_dataset=generate_dataset(args.env, n_steps=20_000, seed=0, progress_bar=False),
            pretrain_steps=200,
            pretrain_batch_size=args.batch_size,
            value_net_arch=widths,
            subgoal_net_arch=widths,
            **common,
        ),
    }
    for model in models.values():
        model.learn(1500)  # warm-up: past learning_starts, buffers filled, pretraining done
    timings: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(args.repeats):
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(args.steps, reset_num_timesteps=False)
            timings[name].append((time.perf_counter() - start) / args.steps)
    result = {
        name: {"ms_per_step": 1000 * float(np.median(values)), "all_ms": [1000 * v for v in values]}
        for name, values in timings.items()
    }
    result["ratio_diffsubgoal_over_sac_her"] = result["diffsubgoal"]["ms_per_step"] / result["sac_her"]["ms_per_step"]
    for name, model in models.items():  # after the plain timings: the timers stay on the models
        result[name]["profile"] = profile(model, args.steps)
    result["args"] = vars(args)
    result["provenance"] = run_provenance
    print(json.dumps(result, indent=1))
    write_json(args.output or f"benchmarks/results/timing_{args.env}.json", result)


if __name__ == "__main__":
    main()
