"""
Where an online env step's time goes, for DiffSubgoal and SB3 SAC+HER at equal low-level nets (2x256, batch 256,
``subgoal_interval=1``, one torch thread): env step, subgoal proposal, action prediction, HER sampling, the forwards
of each network inside ``train`` (critics, target critics, actor, guidance critic, V), the backward passes, the
optimizer steps, and the rest (loss arithmetic, Polyak updates, metrics and logging, SB3's rollout loop). Timers
wrap those calls (forward hooks, patched methods), so the parts add up to the instrumented step time, which is
reported next to the uninstrumented one.

    OMP_NUM_THREADS=1 python benchmarks/online_profile.py --steps 1000
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict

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


def build(algo: str, env_id: str, widths: list[int], batch_size: int):
    common = dict(learning_starts=1000, batch_size=batch_size, policy_kwargs=dict(net_arch=widths), seed=0, device="cpu")
    env = make_goal_env(env_id, continuing_task=False)
    if algo == "sac_her":
        her = dict(n_sampled_goal=4, goal_selection_strategy="future")
        return SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=her, **common)
    dataset = generate_dataset(env_id, n_steps=20_000, seed=0, progress_bar=False)
    return DiffSubgoal(
        "MultiInputPolicy",
        env,
        offline_dataset=dataset,
        pretrain_steps=200,
        pretrain_batch_size=batch_size,
        value_net_arch=widths,
        subgoal_net_arch=widths,
        **common,
    )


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="PointMaze_UMaze-v3")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--net-width", type=int, default=256)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--output", default="benchmarks/results/online_profile.json")
    add_provenance_argument(parser)
    args = parser.parse_args()
    th.set_num_threads(1)
    run_provenance = provenance(sys.orig_argv, other_load=args.other_load)
    widths = [args.net_width, args.net_width]
    models = {algo: build(algo, args.env, widths, args.batch_size) for algo in ("sac_her", "diffsubgoal")}
    for model in models.values():
        model.learn(1500)  # past learning_starts, pretraining done
    plain = {algo: 0.0 for algo in models}
    for algo, model in models.items():  # uninstrumented, alternating halves
        for _ in range(2):
            start = time.perf_counter()
            model.learn(args.steps // 2, reset_num_timesteps=False)
            plain[algo] += (time.perf_counter() - start) / args.steps
    results = {}
    original_backward = th.Tensor.backward
    for algo, model in models.items():
        timers = Timers()
        instrument(model, timers)
        start = time.perf_counter()
        timers.start("rollout loop and callbacks")
        model.learn(args.steps, reset_num_timesteps=False)
        timers.stop()
        total = time.perf_counter() - start
        th.Tensor.backward = original_backward
        parts = {name: 1e3 * seconds / args.steps for name, seconds in sorted(timers.seconds.items(), key=lambda x: -x[1])}
        results[algo] = {
            "ms_per_step": 1e3 * plain[algo],
            "instrumented_ms_per_step": 1e3 * total / args.steps,
            "parts_ms": parts,
        }
        print(f"{algo}: {1e3 * plain[algo]:.1f} ms/step ({1e3 * total / args.steps:.1f} instrumented)")
        for name, value in parts.items():
            print(f"  {name:48s} {value:6.2f} ms")
    ratio = plain["diffsubgoal"] / plain["sac_her"]
    print(f"DiffSubgoal / SAC+HER = {ratio:.2f}")
    config = {**vars(args), "learning_starts": 1000, "subgoal_interval": 1, "n_sampled_goal": 4}
    write_json(args.output, {"config": config, "ratio": ratio, "results": results, "provenance": run_provenance})


if __name__ == "__main__":
    main()
