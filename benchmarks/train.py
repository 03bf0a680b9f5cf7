"""
Train one (env, algorithm, seed) cell of the benchmark and record the evaluation success rate along training.

Algorithms: ``diffsubgoal``, ``diffsubgoal_no_dataset`` (no offline data: V and the subgoal policy learn from the
agent's own episodes), ``gcsl`` (the package's GCSL, with its own learning rate 1e-3), ``ris`` (the package's RIS,
with the authors' learning rates), ``explore`` (the package's ExPLORe on the DiffSubgoal cell's trajectories with
their actions), ``awac`` / ``iql`` / ``cql`` / ``calql`` (d3rlpy's, offline on the same trajectories with their
actions and hindsight rewards, then online); SB3 SAC without HER (``sac``, the env's sparse reward
only), with the package's RND bonus and no HER (``sac_rnd``, the paper's "RND" baseline), with HER (``sac_her``) and
with HER and the bonus (``sac_her_rnd``; the bonus is ``RNDRewardWrapper`` around the training env, and HER's
relabelled transitions get the env's reward without it, see its docstring). Every algorithm gets the same env,
networks, batch size, learning starts, seed and step budget.
Envs: PointMaze by default; any env with a dataset generator.
One run per call (``benchmarks/grid.py`` runs a grid of them); ``benchmarks/report.py --write`` generates
benchmark.md's tables from the JSON files. Every evaluation uses the same episodes (the eval env is reset with seed
``10_000 + seed`` before each one); where the env's last step reports it, each point also averages
``tasks_completed`` (the kitchen's tasks done, of four).

With ``--checkpoint-dir`` a run saves its model, replay buffer (and RND state) and curve after every evaluation, and
``--resume`` continues a stopped run from its newest complete checkpoint, into the same result file, which lists the
steps it was resumed at and the provenance of the processes before each resume (``earlier_provenance``).
DiffSubgoal's offline phase is checkpointed too, every ``--pretrain-checkpoint-freq`` updates, so a run stopped
during a long pretraining (100k updates on PointMaze Ultra: over an hour here) resumes within it (not with
``--pretrained-dir``, whose offline phase runs in one go). A resumed run is not the same random
sequence as an uninterrupted one (SB3's ``load`` reseeds, and the unfinished episode is dropped). A larger ``--steps``
extends a finished run; a checkpoint made with other settings (the data generator's version among them) is refused,
and a lock file keeps a second process off a cell that is running. With ``--pretrained-dir`` DiffSubgoal's offline
phase is saved once per (env, seed, dataset, generator version, pretraining) and reused, so runs that differ only
online (e.g. ``--guidance-goal``) start from the same V and subgoal policy (their ``pretrain_seconds`` then only count
the loading). Generating a dataset that is not cached yet is timed apart, as ``dataset_seconds``.

    python benchmarks/train.py --algo diffsubgoal --env PointMaze_UMaze-v3 --steps 30000 --seed 0
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import fcntl
import json
import os
import shutil
import signal
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from provenance import add_provenance_argument, provenance, write_json
from stable_baselines3 import SAC, HerReplayBuffer
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_diffsubgoal import GCSL, RIS, DiffSubgoal, ExPLORe
from sb3_diffsubgoal.common.evaluation import evaluate_episodes
from sb3_diffsubgoal.common.rnd import RND, RNDRewardWrapper
from sb3_diffsubgoal.common.wrappers import ScaleAction, TerminateWhenFlipped, TruncateWhenFlipped, make_goal_env
from sb3_diffsubgoal.datasets import (
    ObservationDataset,
    cached_dataset_path,
    corrupt,
    generate_dataset,
    load_dataset,
)
from sb3_diffsubgoal.datasets.cache import cache_file, write_atomically
from sb3_diffsubgoal.datasets.generate import find_generator
from sb3_diffsubgoal.envs.gripper_goal import GripperInGoal, with_gripper_in_goal
from sb3_diffsubgoal.envs.kitchen import FrankaKitchenGoalEnv
from sb3_diffsubgoal.envs.kitchen_arm_goal import EndEffectorInGoal, with_end_effector_in_goal
from sb3_diffsubgoal.envs.mazes import maze_layout
from sb3_diffsubgoal.offline_to_online import OfflineToOnline

# diffsubgoal_no_dataset: DiffSubgoal without offline data, V and the subgoal policy learned from its own episodes
# d3rlpy's offline-to-online learners (sb3_diffsubgoal.offline_to_online), pretrained for --pretrain-steps on the
# DiffSubgoal cell's trajectories with their actions and hindsight rewards
D3RLPY_ALGORITHMS = ("awac", "iql", "cql", "calql")
ALGORITHMS = ("diffsubgoal", "diffsubgoal_no_dataset", "explore", "gcsl", "ris", "sac", "sac_rnd", "sac_her", "sac_her_rnd",
              *D3RLPY_ALGORITHMS)  # fmt: skip
# the algorithm class of each cell that is not SB3's SAC
ALGORITHM_CLASSES = {"diffsubgoal": DiffSubgoal, "diffsubgoal_no_dataset": DiffSubgoal, "explore": ExPLORe, "gcsl": GCSL,
                     "ris": RIS}  # fmt: skip
DIFFSUBGOAL_ALGORITHMS = ("diffsubgoal", "diffsubgoal_no_dataset")
# The RND bonus weight when --rnd-coef is not given: none for DiffSubgoal (its benchmark default), the wrapper's for
# SAC+RND (the paper's "RND" baseline: online SAC with the bonus, no HER) and SAC+HER+RND; the other SAC variants none.
RND_ALGORITHMS = ("sac_rnd", "sac_her_rnd")  # SB3 SAC on the env wrapped in RNDRewardWrapper
DEFAULT_RND_COEF = {"sac_rnd": 0.1, "sac_her_rnd": 0.1, "explore": 0.1}
# Numbers an env's last step reports that each evaluation point averages beside the success rate, where the env has
# them: the kitchen's count of its four tasks done, which tells partial progress where success (all four) is 0
EVALUATION_INFO_KEYS = ("tasks_completed",)


PARENT_PID_VARIABLE = "BENCHMARK_PARENT_PID"  # set by grid.py: the worker this run must not outlive


def die_with_parent() -> None:
    """
    When started by a ``grid.py`` worker, get SIGKILL when the worker dies (Linux ``PR_SET_PDEATHSIG``), so that the
    cell a dead worker leaves behind, once taken up by another worker, never runs twice at once.
    """
    parent = os.environ.get(PARENT_PID_VARIABLE)
    if parent is None or not sys.platform.startswith("linux"):
        return
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
    if os.getppid() != int(parent):  # the worker died before the line above took effect
        sys.exit(f"the grid worker {parent} is gone; not starting this cell")


def rnd_coef(args: argparse.Namespace) -> float:
    """The RND bonus weight of this run (``--rnd-coef`` or the algorithm's default)."""
    return DEFAULT_RND_COEF.get(args.algo, 0.0) if args.rnd_coef is None else args.rnd_coef


# Arguments that change what a run measures (the step budget aside): a checkpoint or result file of other values
# measured something else
MEASURED_ARGS = ("env", "algo", "seed", "eval_freq", "eval_episodes", "net_width", "net_depth", "batch_size",
                 "learning_starts", "algo_kwargs", "goal_cell", "truncate_when_flipped", "terminate_when_flipped",
                 "action_scale", "gripper_in_goal", "tag")  # fmt: skip
DIFFSUBGOAL_ARGS = ("dataset_steps", "pretrain_steps", "subgoal_steps", "guidance_goal", "corrupt", "corrupt_kwargs")
# What runs recorded before an argument existed did: the value it stands for
SETTINGS_BEFORE_THEY_EXISTED = {"algo_kwargs": "{}", "corrupt": None, "corrupt_kwargs": "{}", "generator_version": 1,
                                "goal_cell": None, "truncate_when_flipped": False, "terminate_when_flipped": False,
                                "action_scale": 1.0, "gripper_in_goal": False}  # fmt: skip


def settings(args: argparse.Namespace) -> dict:
    """What this run measures, the budget aside: the measured arguments and the effective RND weight."""
    dataset_args = {"explore": ("dataset_steps",), **dict.fromkeys(D3RLPY_ALGORITHMS, ("dataset_steps", "pretrain_steps"))}
    dataset_args = dataset_args.get(args.algo, ())  # what the prior data and the offline phase were
    keys = MEASURED_ARGS + (DIFFSUBGOAL_ARGS if args.algo in DIFFSUBGOAL_ALGORITHMS else dataset_args)
    values = {key: getattr(args, key, SETTINGS_BEFORE_THEY_EXISTED.get(key)) for key in keys}
    uses_data = "dataset_steps" in keys and args.algo != "diffsubgoal_no_dataset"
    if uses_data:  # data of another generator version are other data (e.g. AntMaze v2: fewer flips)
        values["generator_version"] = find_generator(args.env).version
    return {**values, "rnd_coef": rnd_coef(args)}


def position_in_goal(env: gym.Env) -> gym.Env:
    """``--gripper-in-goal``'s wrapper: the kitchen's end effector (EndEffectorInGoal), else a Fetch gripper."""
    return EndEffectorInGoal(env) if isinstance(env.unwrapped, FrankaKitchenGoalEnv) else GripperInGoal(env)


def dataset_position_in_goal(dataset: ObservationDataset, env: gym.Env) -> ObservationDataset:
    """The generated data with the goals of :func:`position_in_goal`'s wrapper of ``env`` (wrapped or not)."""
    kitchen = env.unwrapped
    return (
        with_end_effector_in_goal(dataset, kitchen)
        if isinstance(kitchen, FrankaKitchenGoalEnv)
        else with_gripper_in_goal(dataset)
    )


def evaluation_env(args: argparse.Namespace) -> gym.Env:
    """The env a run evaluates on, and trains on before the training env's own wrappers: every algorithm sees it as
    the data generator does (``make_goal_env``; AntMaze: 27-D observations), with ``--goal-cell``, ``--action-scale``
    and ``--gripper-in-goal`` applied."""
    env = make_goal_env(args.env, ends_at_goal=True, **goal_cell_kwargs(args))
    env = position_in_goal(env) if args.gripper_in_goal else env
    return ScaleAction(env, args.action_scale) if args.action_scale != 1.0 else env


def end_flipped_episodes(args: argparse.Namespace, env: gym.Env) -> gym.Env:
    """The training env's AntMaze wrappers: ``--truncate-when-flipped``, then ``--terminate-when-flipped`` over it
    (which ends the episode at the flip, before the truncation 25 steps on could)."""
    env = TruncateWhenFlipped(env) if args.truncate_when_flipped else env
    return TerminateWhenFlipped(env) if args.terminate_when_flipped else env


def training_env(args: argparse.Namespace, env):
    """
    The env the model trains on: ``env``, or for ``sac_rnd`` / ``sac_her_rnd`` a monitored VecEnv of it with the RND
    bonus, whose networks are seeded with the run's seed (they are built before SB3 seeds anything).
    """
    if args.algo not in RND_ALGORITHMS:
        return env
    th.manual_seed(args.seed)
    venv = DummyVecEnv([lambda: Monitor(env)])  # Monitor: SB3's rollout/ep_* logs, as for the unwrapped cells
    return RNDRewardWrapper(venv, coef=rnd_coef(args), net_arch=[args.net_width] * args.net_depth)


def goal_cell_kwargs(args: argparse.Namespace) -> dict:
    """
    ``gym.make`` arguments that fix a maze's goal to ``--goal-cell`` (its map with that one cell marked ``"g"``; the
    start stays random), or none. The data-quality ablation "unsuccess" needs a fixed goal its data never reach.
    """
    if args.goal_cell is None:
        return {}
    layout = maze_layout(args.env)
    if layout is None:
        sys.exit(f"--goal-cell: only PointMaze and AntMaze envs have a maze map, not {args.env}")
    # Other goal cells become free cells, combined ones reset cells
    maze_map = [[{"g": 0, "c": "r"}.get(cell, cell) for cell in row] for row in layout.maze_map]
    row, col = args.goal_cell
    if not (0 <= row < len(maze_map) and 0 <= col < len(maze_map[0])) or maze_map[row][col] == 1:
        sys.exit(f"--goal-cell {row} {col} is not a free cell of {args.env}'s map (1 = wall): {maze_map}")
    maze_map[row][col] = "g"
    return {"maze_map": maze_map}


def corrupt_kwargs(args: argparse.Namespace, env) -> dict:
    """``corrupt()``'s options: ``--corrupt-kwargs``; for "unsuccess" the region defaults to the ``--goal-cell``'s centre."""
    kwargs = json.loads(args.corrupt_kwargs)
    if args.corrupt == "unsuccess" and "center" not in kwargs:
        if args.goal_cell is None:
            sys.exit(
                '--corrupt unsuccess: give --goal-cell (the region the data must not reach) or "center" in --corrupt-kwargs'
            )
        kwargs["center"] = env.unwrapped.maze.cell_rowcol_to_xy(np.array(args.goal_cell)).tolist()
    return kwargs


def pretrained_path(args: argparse.Namespace) -> Path:
    """Where the offline phase of DiffSubgoal is kept for reuse (it depends on the env, seed, data and pretraining)."""
    name = f"{args.env}_seed{args.seed}_data{args.dataset_steps}_pre{args.pretrain_steps}_k{args.subgoal_steps}"
    version = find_generator(args.env).version
    name += f"_w{args.net_width}x{args.net_depth}_b{args.batch_size}" + (f"_v{version}" if version > 1 else "")
    return Path(args.pretrained_dir) / f"{name}.zip"


def prior_dataset_path(args: argparse.Namespace) -> Path:
    """
    ExPLORe's and d3rlpy's prior data: the trajectories of the DiffSubgoal cell with the same seed (same generator,
    seed and size), with their actions, kept in ``<out-dir>/datasets/`` next to the action-free file; generated when
    absent.
    """
    path = Path(cache_file(args.env, args.dataset_steps, 1000 + args.seed, cache_dir=args.out_dir))  # not generated
    with_actions = path.with_name(path.stem + "_actions.npz")
    if not with_actions.exists():
        dataset = generate_dataset(args.env, args.dataset_steps, seed=1000 + args.seed, keep_actions=True, progress_bar=False)
        write_atomically(dataset, str(with_actions))
    return with_actions


def prior_dataset(args: argparse.Namespace, env) -> ObservationDataset:
    """The prior data of :func:`prior_dataset_path`, loaded and checked against ``env``."""
    return load_dataset(prior_dataset_path(args), env=env)


def prepare_dataset(args: argparse.Namespace) -> float:
    """
    Generate the dataset a cell learns from when it is not cached yet (DiffSubgoal's action-free one; ExPLORe's and
    d3rlpy's with actions), so that generating it is timed apart from the offline phase.

    :return: Seconds spent (about 0 when the cache already holds it; 0 for algorithms without a dataset)
    """
    start = time.perf_counter()
    if args.algo == "diffsubgoal":
        cached_dataset_path(args.env, args.dataset_steps, seed=1000 + args.seed, cache_dir=args.out_dir)
    elif args.algo == "explore" or args.algo in D3RLPY_ALGORITHMS:
        prior_dataset_path(args)
    else:
        return 0.0
    return time.perf_counter() - start


class OfflineToOnlineCell:
    """
    A d3rlpy learner with the methods of an SB3 model that the run loop and :class:`Checkpoint` use (``learn`` in
    chunks, ``predict``, ``num_timesteps``, ``save`` / ``load`` and the replay-buffer pair, which keeps the online
    episodes: the offline segments are made again from the dataset and seed).
    """

    def __init__(self, args: argparse.Namespace, env) -> None:
        # --algo-kwargs go to the d3rlpy config; --learning-starts is not used (updates start at once, on the offline data)
        self.learner = OfflineToOnline(args.algo, env, prior_dataset(args, env), net_arch=(args.net_width,) * args.net_depth,
                                       batch_size=args.batch_size, seed=args.seed,
                                       config_kwargs=json.loads(args.algo_kwargs))  # fmt: skip
        self.env, self.pretrain_steps = env, args.pretrain_steps

    @property
    def num_timesteps(self) -> int:
        return self.learner.online_steps

    def learn(self, total_timesteps: int, reset_num_timesteps: bool = True) -> None:
        """0 steps: the offline phase; otherwise that many online steps (d3rlpy resets the env at each call)."""
        if total_timesteps == 0:
            self.learner.pretrain(self.pretrain_steps)
        else:
            self.learner.finetune(self.env, total_timesteps)

    def predict(self, *args, **kwargs):
        return self.learner.predict(*args, **kwargs)

    def save(self, path) -> None:
        self.learner.save(path)

    def save_replay_buffer(self, path) -> None:
        self.learner.save_online_data(path)

    def load_replay_buffer(self, path) -> None:
        self.learner.load_online_data(path)

    @classmethod
    def load(cls, path, env, device: str, args: argparse.Namespace) -> OfflineToOnlineCell:
        cell = cls(args, env)
        cell.learner.load(path)
        return cell


def build_model(args: argparse.Namespace, env):
    common = dict(
        learning_starts=args.learning_starts,
        batch_size=args.batch_size,
        policy_kwargs=dict(net_arch=[args.net_width] * args.net_depth),
        seed=args.seed,
        verbose=0,
        device="cpu",
        **json.loads(args.algo_kwargs),  # e.g. '{"gamma": 0.95}': over the shared settings
    )
    if args.algo in ("sac", "sac_rnd"):
        return SAC("MultiInputPolicy", env, **common)
    if args.algo == "gcsl":  # its own learning rate and goal relabelling
        return GCSL("MultiInputPolicy", env, **common)
    if args.algo == "ris":  # its own learning rates and goal relabelling; the high-level policy as wide as the rest
        common["policy_kwargs"]["subgoal_net_arch"] = [args.net_width] * args.net_depth
        return RIS("MultiInputPolicy", env, **common)
    if args.algo in D3RLPY_ALGORITHMS:
        return OfflineToOnlineCell(args, env)
    if args.algo == "explore":
        return ExPLORe("MultiInputPolicy", env, prior_dataset=prior_dataset(args, env), rnd_coef=rnd_coef(args), **common)
    if args.algo in ("sac_her", "sac_her_rnd"):
        return SAC(
            "MultiInputPolicy",
            env,
            replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
            **common,
        )
    dataset = None
    if args.algo == "diffsubgoal":
        dataset_path = cached_dataset_path(args.env, args.dataset_steps, seed=1000 + args.seed, cache_dir=args.out_dir)
        dataset = load_dataset(dataset_path)
        dataset = dataset_position_in_goal(dataset, env) if args.gripper_in_goal else dataset  # the generator's: the env's
        dataset.check_compatible(env)
        if args.corrupt is not None:  # the paper's data-quality ablations, on the same generated data
            dataset = corrupt(dataset, args.corrupt, seed=args.seed, **corrupt_kwargs(args, env))
    return DiffSubgoal(
        "MultiInputPolicy",
        env,
        offline_dataset=dataset,
        subgoal_steps=args.subgoal_steps,
        pretrain_steps=args.pretrain_steps,
        pretrain_batch_size=args.batch_size,
        value_net_arch=[args.net_width] * args.net_depth,
        subgoal_net_arch=[args.net_width] * args.net_depth,
        rnd_coef=rnd_coef(args),
        guidance_goal=args.guidance_goal,
        **common,
    )


def pretrained_model(args: argparse.Namespace, env) -> DiffSubgoal:
    """DiffSubgoal after its offline phase: loaded from ``--pretrained-dir`` when saved there, else pretrained."""
    path = pretrained_path(args)
    if not path.exists():
        model = build_model(args, env)
        model.learn(0)
        path.parent.mkdir(parents=True, exist_ok=True)
        model.save(path)
        return model
    model = DiffSubgoal.load(path, env=env, device="cpu", guidance_goal=args.guidance_goal, rnd_coef=rnd_coef(args))
    model.set_random_seed(args.seed)
    return model


@dataclasses.dataclass
class RunHistory:
    """
    Which processes a run's result comes from: the steps each resume began at, and the provenance of every process
    before this one (``earlier_provenance[i]`` ran up to ``resumed_at[i]``; None where its checkpoint predates this record).
    """

    provenance: dict
    resumed_at: list[int] = dataclasses.field(default_factory=list)
    earlier_provenance: list[dict | None] = dataclasses.field(default_factory=list)

    def resumed(self, timings: dict, steps: int) -> RunHistory:
        """The history of a process that resumes at ``steps`` the checkpoint whose timings are ``timings``."""
        before = timings.get("resumed_at", [])
        earlier = timings.get("earlier_provenance", [None] * len(before))
        return RunHistory(self.provenance, [*before, steps], [*earlier, timings.get("provenance")])

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def run_timings(
    args: argparse.Namespace, pretrain_seconds: float, train_seconds: float, dataset_seconds: float | None, history: RunHistory
) -> dict:
    """What a checkpoint keeps beside the curve: the run's timings, its history (resumes, provenance) and its settings."""
    return {
        "pretrain_seconds": pretrain_seconds,
        "train_seconds": train_seconds,
        "dataset_seconds": dataset_seconds,
        **history.as_dict(),
        "settings": settings(args),
    }


def offline_phase(
    model,
    checkpoint: Checkpoint | None,
    args: argparse.Namespace,
    history: RunHistory,
    seconds: float,
    dataset_seconds: float | None,
) -> float:
    """
    Run what remains of a model's offline phase (DiffSubgoal's pretraining; d3rlpy's offline training; nothing for
    SB3's algorithms). With a checkpoint folder DiffSubgoal's is done in rounds of ``--pretrain-checkpoint-freq``
    updates, each followed by a checkpoint with an empty curve, so that a run killed within it resumes there.

    :param seconds: Pretraining seconds spent before (by the run this one resumes)
    :param dataset_seconds: Seconds spent generating the dataset (kept in the checkpoints)
    :return: Pretraining seconds in all
    """
    if checkpoint is not None and args.algo == "diffsubgoal":
        while not model.pretrained and model.pretrain_progress[1] > 0:
            start = time.perf_counter()
            model.pretrain(max_updates=args.pretrain_checkpoint_freq)
            seconds += time.perf_counter() - start  # the checkpoints are not counted, as in the online phase
            checkpoint.save(model, [], run_timings(args, seconds, seconds, dataset_seconds, history))
    start = time.perf_counter()
    model.learn(0)  # DiffSubgoal: the offline phase (what is left of it) happens here; SAC: nothing
    return seconds + time.perf_counter() - start


class Checkpoint:
    """
    Model, replay buffer, RND state (``sac_rnd``, ``sac_her_rnd``) and curve of a run after an evaluation, written so
    that a kill at any moment leaves the newest complete checkpoint in ``folder`` or, during the swap, in ``folder.old``.
    """

    def __init__(self, folder: str) -> None:
        self.folder = Path(folder)
        self.staging = self.folder.with_name(self.folder.name + ".partial")
        self.previous = self.folder.with_name(self.folder.name + ".old")

    def lock(self) -> None:
        """
        Hold an exclusive lock on this run's checkpoints until the process ends; exit at once if another process
        holds it (the same cell started twice: two writers would mix their files).
        """
        self.folder.parent.mkdir(parents=True, exist_ok=True)
        self._lock_file = open(self.folder.with_name(self.folder.name + ".lock"), "w")  # held until the process ends
        try:
            fcntl.flock(self._lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            sys.exit(f"{self.folder}: another process is running this cell; not starting a second one")

    def save(self, model, curve: list[dict], timings: dict, rnd: RND | None = None) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)  # what a killed save left
        if self.folder.exists():
            shutil.rmtree(self.previous, ignore_errors=True)  # a killed clean-up's leftovers; ``folder`` is complete
        self.staging.mkdir(parents=True)
        model.save(self.staging / "model.zip")
        model.save_replay_buffer(self.staging / "replay_buffer.pkl")
        if rnd is not None:
            th.save({"module": rnd.state_dict(), "optimizer": rnd.optimizer.state_dict()}, self.staging / "rnd.pt")
        (self.staging / "state.json").write_text(json.dumps({"curve": curve, **timings}))
        if self.folder.exists():
            self.folder.rename(self.previous)
        self.staging.rename(self.folder)  # the complete checkpoint appears in one rename
        shutil.rmtree(self.previous, ignore_errors=True)

    def load(self, algo_class, env, rnd: RND | None = None, **load_kwargs):
        """
        The newest complete checkpoint as ``(model, curve, timings)`` (``rnd`` gets its saved state), or None;
        ``load_kwargs`` go to the algorithm's ``load`` (ExPLORe's ``prior_dataset``).
        """
        folder = self.folder if self.folder.exists() else self.previous
        if not (folder / "state.json").exists():
            return None
        state = json.loads((folder / "state.json").read_text())
        model = algo_class.load(folder / "model.zip", env=env, device="cpu", **load_kwargs)
        model.load_replay_buffer(folder / "replay_buffer.pkl")
        if rnd is not None:
            saved = th.load(folder / "rnd.pt")
            rnd.load_state_dict(saved["module"])
            rnd.optimizer.load_state_dict(saved["optimizer"])
        curve = state.pop("curve")
        return model, curve, state

    def check_settings(self, expected: dict, steps: int) -> None:
        """Refuse to resume a checkpoint made with other settings, or past this run's budget."""
        folder = self.folder if self.folder.exists() else self.previous
        if not (folder / "state.json").exists():
            return
        state = json.loads((folder / "state.json").read_text())
        saved = state.get("settings")
        if saved is not None:  # settings added since the checkpoint was written had their old meaning then
            saved = {**{key: value for key, value in SETTINGS_BEFORE_THEY_EXISTED.items() if key in expected}, **saved}
        if saved is not None and saved != expected:
            differ = {
                key: (saved.get(key), expected.get(key)) for key in {*saved, *expected} if saved.get(key) != expected.get(key)
            }
            sys.exit(f"{folder} was made with other settings (saved, now): {differ}; use another --checkpoint-dir")
        if state["curve"] and state["curve"][-1]["steps"] > steps:
            sys.exit(f"{folder} is at {state['curve'][-1]['steps']} steps, past --steps {steps}")


def positive_int(text: str) -> int:
    """An integer argument >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def json_object(text: str) -> str:
    """A JSON object argument (``--algo-kwargs``, ``--corrupt-kwargs``), kept as its canonical text (sorted keys)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise argparse.ArgumentTypeError(f"not JSON: {error}") from error
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"a JSON object of keyword arguments, got {text!r}")
    return json.dumps(value, sort_keys=True)


def build_parser() -> argparse.ArgumentParser:
    """The command line of one run (``benchmarks/grid.py`` parses its cells with it too)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=ALGORITHMS, required=True)
    parser.add_argument("--env", default="PointMaze_UMaze-v3")
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--eval-freq", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--net-width", type=int, default=256)
    parser.add_argument("--net-depth", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--dataset-steps", type=int, default=200_000)
    parser.add_argument("--pretrain-steps", type=int, default=10_000)
    parser.add_argument("--subgoal-steps", type=int, default=25)
    parser.add_argument(
        "--rnd-coef",
        type=float,
        default=None,
        help="RND bonus weight (default: 0.1 for the RND algorithms and explore, else 0)",
    )
    parser.add_argument("--guidance-goal", choices=["pursued_subgoal", "relabelled_goal"], default="pursued_subgoal")
    parser.add_argument("--algo-kwargs", default="{}", type=json_object, help="JSON dict of constructor arguments")
    parser.add_argument("--corrupt", default=None, choices=["mini", "incomplete", "noisy", "unsuccess"],
                        help="DiffSubgoal: corrupt its dataset so (sb3_diffsubgoal.datasets.corrupt)")  # fmt: skip
    parser.add_argument("--corrupt-kwargs", default="{}", type=json_object, help="JSON dict of corrupt()'s options")
    parser.add_argument("--goal-cell", type=int, nargs=2, default=None, metavar=("ROW", "COL"),
                        help="mazes: train and evaluate on this one goal cell (default: the env's random goals)")  # fmt: skip
    parser.add_argument("--truncate-when-flipped", action="store_true",
                        help="AntMaze: truncate training episodes after 25 flipped steps (TruncateWhenFlipped)")  # fmt: skip
    parser.add_argument("--terminate-when-flipped", action="store_true",
                        help="AntMaze: terminate training episodes at a flip (TerminateWhenFlipped; it comes first "
                             "where --truncate-when-flipped is given too)")  # fmt: skip
    parser.add_argument("--action-scale", type=float, default=1.0,
                        help="factor in (0, 1] on the agent's actions, training and evaluation (ScaleAction)")  # fmt: skip
    parser.add_argument("--gripper-in-goal", action="store_true",
                        help="Fetch object tasks: goals [gripper xyz, object xyz] (GripperInGoal); the kitchen: [end "
                             "effector xyz, object joints] (EndEffectorInGoal); the data's too; success and reward stay "
                             "the env's")  # fmt: skip
    parser.add_argument("--pretrained-dir", default=None, help="save / reuse DiffSubgoal's offline phase here")
    parser.add_argument("--checkpoint-dir", default=None, help="checkpoint after every evaluation into this folder")
    parser.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --checkpoint-dir")
    parser.add_argument("--pretrain-checkpoint-freq", type=positive_int, default=10_000,
                        help="with --checkpoint-dir: DiffSubgoal's offline updates between two checkpoints")  # fmt: skip
    parser.add_argument("--tag", default="", help="suffix of the result file name")
    parser.add_argument("--out-dir", default="benchmarks/results")
    add_provenance_argument(parser)
    return parser


def main() -> None:
    args = build_parser().parse_args()
    if args.algo == "diffsubgoal" and args.pretrained_dir and (args.corrupt or args.algo_kwargs != "{}"):
        sys.exit("--pretrained-dir: a saved offline phase is reused by env, seed, data and sizes only, so it cannot be "
                 "combined with --corrupt or --algo-kwargs (run without --pretrained-dir)")  # fmt: skip
    if args.action_scale != 1.0 and (args.algo == "explore" or args.algo in D3RLPY_ALGORITHMS):
        sys.exit(f"--action-scale: {args.algo} learns from the prior data's actions, which are the env's own, not the "
                 "scaled agent's (run it without --action-scale)")  # fmt: skip
    if args.gripper_in_goal and (args.algo == "explore" or args.algo in D3RLPY_ALGORITHMS or args.pretrained_dir):
        sys.exit(f"--gripper-in-goal: not with {args.algo} or --pretrained-dir, whose prior data or saved offline phase "
                 "keep the env's goals")  # fmt: skip
    die_with_parent()
    th.set_num_threads(1)
    run_provenance = provenance(sys.orig_argv, other_load=args.other_load)  # before the run: the code that runs
    os.makedirs(args.out_dir, exist_ok=True)

    env = evaluation_env(args)
    env = end_flipped_episodes(args, env)  # the training env only
    eval_env = Monitor(evaluation_env(args))
    run_name = f"{args.env}_{args.algo}_seed{args.seed}{args.tag}"
    checkpoint = Checkpoint(os.path.join(args.checkpoint_dir, run_name)) if args.checkpoint_dir else None

    train_env = training_env(args, env)
    rnd = train_env.rnd if isinstance(train_env, RNDRewardWrapper) else None
    algo_class = OfflineToOnlineCell if args.algo in D3RLPY_ALGORITHMS else ALGORITHM_CLASSES.get(args.algo, SAC)
    if checkpoint is not None:
        checkpoint.lock()
        if args.resume:
            checkpoint.check_settings(settings(args), args.steps)
    resuming = args.resume and checkpoint is not None
    load_kwargs = {"prior_dataset": prior_dataset(args, train_env)} if args.algo == "explore" and resuming else {}
    load_kwargs = {"args": args} if args.algo in D3RLPY_ALGORITHMS else load_kwargs
    restored = checkpoint.load(algo_class, train_env, rnd, **load_kwargs) if args.resume and checkpoint else None
    if restored is not None:
        model, curve, timings = restored
        pretrain_seconds, train_seconds = timings["pretrain_seconds"], timings["train_seconds"]
        dataset_seconds = timings.get("dataset_seconds")  # None: a checkpoint of a run that counted it in pretraining
        history = RunHistory(run_provenance).resumed(timings, model.num_timesteps)
        print(f"resumed {run_name} at {model.num_timesteps} steps", flush=True)
        if not curve:  # stopped within the offline phase
            done, planned = model.pretrain_progress
            print(f"offline phase at {done} of {planned} updates", flush=True)
            pretrain_seconds = offline_phase(model, checkpoint, args, history, pretrain_seconds, dataset_seconds)
            train_seconds = pretrain_seconds
    else:
        curve, history = [], RunHistory(run_provenance)
        reuses_pretrained = args.algo == "diffsubgoal" and bool(args.pretrained_dir) and pretrained_path(args).exists()
        dataset_seconds = 0.0 if reuses_pretrained else prepare_dataset(args)
        start = time.perf_counter()
        if args.algo == "diffsubgoal" and args.pretrained_dir:
            model = pretrained_model(args, env)
            pretrain_seconds = time.perf_counter() - start
        else:
            model = build_model(args, train_env)
            pretrain_seconds = offline_phase(model, checkpoint, args, history, time.perf_counter() - start, dataset_seconds)
        train_seconds = pretrain_seconds
    done_steps = curve[-1]["steps"] if curve else 0
    while done_steps < args.steps:
        chunk = min(args.eval_freq, args.steps - done_steps)
        start = time.perf_counter()
        model.learn(chunk, reset_num_timesteps=done_steps == 0)
        elapsed = time.perf_counter() - start
        train_seconds += elapsed
        done_steps += chunk
        eval_env.reset(seed=10_000 + args.seed)  # the same evaluation episodes at every point
        evaluation = evaluate_episodes(model, eval_env, args.eval_episodes, info_keys=EVALUATION_INFO_KEYS)
        curve.append({"steps": done_steps, **evaluation, "train_seconds": train_seconds})
        print(json.dumps({"algo": args.algo, "env": args.env, "seed": args.seed, **curve[-1]}), flush=True)
        if checkpoint is not None:
            checkpoint.save(model, curve, run_timings(args, pretrain_seconds, train_seconds, dataset_seconds, history), rnd)

    result = {
        "algo": args.algo,
        "env": args.env,
        "seed": args.seed,
        "args": vars(args),
        "rnd_coef": rnd_coef(args),
        "curve": curve,
        "train_seconds": train_seconds,
        "pretrain_seconds": pretrain_seconds,
        "dataset_seconds": dataset_seconds,
        "seconds_per_step_online": (train_seconds - pretrain_seconds) / args.steps,
        "settings": settings(args),
        **history.as_dict(),  # provenance: this process's; resumed_at, earlier_provenance: the processes before it
    }
    write_json(os.path.join(args.out_dir, f"{run_name}.json"), result)


if __name__ == "__main__":
    main()
