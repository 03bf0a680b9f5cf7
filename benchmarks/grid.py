"""
Run a fixed grid of benchmark cells, (env, algorithm, seed) each one ``benchmarks/train.py`` run, through a shared
Optuna storage, so that any number of worker processes, on one machine or several, share the grid and a killed
worker's cell is taken up again.

The grid is an Optuna study with a ``GridSampler`` over ``env``, ``algo`` and ``seed``: each worker asks the study for
a cell nobody has started, runs it as a child process (``train.py --checkpoint-dir ... --resume``) and reports its
final success rate. The storage's heartbeat marks the cell of a worker that died (SIGKILL, lost machine, session
end) as failed once it has been silent for ``--grace-period`` seconds, and ``RetryHeartbeatStaleTrialCallback``
puts it back in the queue; the next worker resumes it from its newest complete checkpoint. A cell whose result file
already exists with the same settings is reported without running again (its trial says ``reused``). A cell that
fails with an error is reported, the worker goes on, and the next ``work`` start puts it back in the queue. A worker
stops when every cell is done or being run by another live worker.

    python benchmarks/grid.py work --grid sawyerreach       # in as many processes / machines as you like
    python benchmarks/grid.py status --grid sawyerreach     # done / running / waiting / not started, per cell
    python benchmarks/grid.py work --grid ablations_medium --seeds 0 --variants k5 k100   # a part of a grid first

Each grid keeps its result files, checkpoints, logs and (by default) its SQLite storage in ``results/<study>``.
Several machines share a grid through one database URL (``--storage postgresql://...``) and a shared ``--results``
folder (the checkpoints live there). A cell's process dies with its worker (Linux) and holds a lock on its
checkpoints, so a cell never runs twice at once.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shlex
import subprocess
import sys
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import optuna
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback
from optuna.trial import TrialState
from train import ALGORITHMS, PARENT_PID_VARIABLE, build_parser, settings

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Grid:
    """
    A fixed grid: every (env, algorithm, seed[, variant]) combination is one cell.

    :param envs: Env ids; each must have an entry in ``ENV_SETTINGS``
    :param algos: ``train.py`` algorithms
    :param seeds: Seeds
    :param cell_args: ``train.py`` arguments of every cell, after (so over) its env's ``ENV_SETTINGS``
    :param variants: ``(name, train.py arguments)`` pairs, a fourth dimension of the grid: each cell runs with its
        variant's arguments (after ``cell_args``) and its result file is tagged ``_<name>``
    """

    envs: tuple[str, ...]
    algos: tuple[str, ...] = ("diffsubgoal", "sac", "sac_her", "sac_her_rnd")
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    cell_args: str = ""
    variants: tuple[tuple[str, str], ...] = ()

    def search_space(self) -> dict[str, list]:
        """The grid's dimensions and their values (``variant`` only when the grid has variants)."""
        space: dict[str, list] = {"env": list(self.envs), "algo": list(self.algos), "seed": list(self.seeds)}
        if self.variants:
            space["variant"] = [name for name, _ in self.variants]
        return space

    def cells(self) -> list[tuple]:
        """Every cell, as the tuple of its values in ``search_space`` order."""
        return list(itertools.product(*self.search_space().values()))


# train.py arguments per env (budget, evaluation period, DiffSubgoal's data and pretraining); the rest are
# train.py's defaults: 2x256 nets, batch 256, learning_starts 1000, 50 evaluation episodes.
ENV_SETTINGS = {
    "SawyerReach-v1": "--steps 10000 --eval-freq 2000 --dataset-steps 100000 --pretrain-steps 5000 --subgoal-steps 15",
    "FetchReach-v4": "--steps 6000 --eval-freq 1000 --dataset-steps 100000 --pretrain-steps 5000 --subgoal-steps 15",
    "PointMaze_UMaze-v3": "--steps 30000 --eval-freq 5000",
    "PointMaze_Medium-v3": "--steps 50000 --eval-freq 10000",
    "PointMaze_Large-v3": "--steps 30000 --eval-freq 5000",
    # the package's 12 x 16 maze (sb3_diffsubgoal.envs.ultra), 1000-step episodes: the survey's 300k transitions;
    # 40k pretraining updates (Large's V-horizon finding, about 200 Bellman backups) and the paper's Ultra k = 50
    "PointMaze_Ultra-v3": "--steps 50000 --eval-freq 10000 --dataset-steps 300000 --pretrain-steps 40000 --subgoal-steps 50",
    # AntMaze, FetchPickAndPlace and the kitchen at hyperparams/diffsubgoal.yml's data, pretraining and budgets
    # (FetchPickAndPlace's cut from 1M to 200k): ~40 ms an online step here, so 100k steps are about 70 min of a core;
    # a cell resumes from its checkpoints, across sessions. AntMaze's training episodes end after 25 steps of a flipped
    # ant, for every algorithm (without it, DiffSubgoal's seed-0 UMaze ant lay flipped through 3 of 4 evaluation
    # episodes at 75k steps; checkpoints of cells run without it are refused by --resume: move them aside)
    "AntMaze_UMaze-v5": "--steps 300000 --eval-freq 25000 --dataset-steps 1000000 --pretrain-steps 20000 --subgoal-steps 25 "
    "--truncate-when-flipped",
    "AntMaze_Medium-v5": "--steps 500000 --eval-freq 50000 --dataset-steps 1000000 --pretrain-steps 20000 --subgoal-steps 25 "
    "--truncate-when-flipped",
    "FetchPickAndPlace-v4": "--steps 200000 --eval-freq 20000 --dataset-steps 500000 --pretrain-steps 20000 "
    "--subgoal-steps 15",
    "FrankaKitchenGoal-v1": "--steps 300000 --eval-freq 25000 --dataset-steps 100000 --pretrain-steps 20000 "
    "--subgoal-steps 25",
}


def subgoal_step_variants(*ks: int) -> tuple[tuple[str, str], ...]:
    """The k-ablation's grid variants, ``k<k>`` each with ``--subgoal-steps <k>`` (the paper's Fig. 9)."""
    return tuple((f"k{k}", f"--subgoal-steps {k}") for k in ks)


# The paper's Fig. 10 switches: no subgoals (the env goal goes to the low level, guidance kept), no exploration
# guidance (c = 0 throughout), neither
SWITCHES = {
    "no_subgoals": {"use_subgoals": False},
    "no_guidance": {"guidance_coef_start": 0.0, "guidance_coef_end": 0.0},
    "neither": {"use_subgoals": False, "guidance_coef_start": 0.0, "guidance_coef_end": 0.0},
}


def algo_kwargs_argument(algo_kwargs: dict) -> str:
    """``--algo-kwargs '<json>'`` for a cell's arguments (empty when there are none)."""
    return f"--algo-kwargs {shlex.quote(json.dumps(algo_kwargs, sort_keys=True))}" if algo_kwargs else ""


def switch_variants(base: dict | None = None) -> tuple[tuple[str, str], ...]:
    """The Fig. 10 switches as grid variants, each over the constructor arguments ``base`` (a variant's own
    ``--algo-kwargs`` replaces the cell's, so the base is merged into each)."""
    return tuple((name, algo_kwargs_argument({**(base or {}), **switch})) for name, switch in SWITCHES.items())


SWITCH_ABLATIONS = switch_variants()

# hyperparams/diffsubgoal.yml's FetchReach-v4 settings beyond the paper-envs ones (fetchreach_normalized's best cells)
FETCHREACH_TUNED = {"normalize_low_level": True, "gamma": 0.95, "learning_rate": 0.001}

GRIDS = {
    "sawyerreach": Grid(envs=("SawyerReach-v1",)),
    "fetchreach": Grid(envs=("FetchReach-v4",)),
    # The paper's ablations of DiffSubgoal (issue 11): subgoal step k, no subgoals, no guidance, neither, corrupted
    # data, RND. Not run yet (70 runs of about 15 min each on a 2-core CPU). "unsuccess" needs a goal the data never
    # reach, so it and its clean reference train and evaluate on one goal cell, the corner (6, 6) (D4RL maze2d-medium's
    # goal); its data lose every trajectory that comes within 0.85 of the cell's centre (goals are drawn within 0.25
    # of it per axis, at most 0.354 away, and success is within 0.45: no kept trajectory reached any goal of the task)
    "ablations_medium": Grid(
        envs=("PointMaze_Medium-v3",),
        algos=("diffsubgoal",),
        cell_args="--steps 30000 --eval-freq 10000",
        variants=(
            *subgoal_step_variants(5, 15, 25, 50, 100),
            *SWITCH_ABLATIONS,
            ("mini", "--corrupt mini"),
            ("incomplete", "--corrupt incomplete"),
            ("noisy", "--corrupt noisy"),
            ("goal_6_6", "--goal-cell 6 6"),
            ("unsuccess_6_6", """--goal-cell 6 6 --corrupt unsuccess --corrupt-kwargs '{"radius": 0.85}'"""),
            ("rnd_0.1", "--rnd-coef 0.1"),
        ),
    ),
    # Is SAC+HER's FetchReach result a matter of its SB3 defaults? rl-zoo3's tuned gamma and learning rate for it
    "fetchreach_sac_her_zoo": Grid(
        envs=("FetchReach-v4",),
        algos=("sac_her",),
        seeds=(0, 1, 2),
        cell_args="""--algo-kwargs '{"gamma": 0.95, "learning_rate": 0.001}'""",
    ),
    # Why is GCSL ahead of DiffSubgoal on FetchReach: do the subgoals matter there? (seeds whose datasets exist)
    "fetchreach_no_subgoals": Grid(
        envs=("FetchReach-v4",),
        algos=("diffsubgoal",),
        seeds=(1, 2, 4),
        cell_args="""--algo-kwargs '{"use_subgoals": false}' --tag _no_subgoals""",
    ),
    # PointMaze Large (issue 10), GCSL included: does GCSL's lead on the reach tasks hold in a maze? Three seeds
    # first; seeds 3 and 4 as a second grid into the same results folder when there is time
    "pointmaze_large": Grid(
        envs=("PointMaze_Large-v3",), algos=("diffsubgoal", "gcsl", "sac_her", "sac_her_rnd", "sac"), seeds=(0, 1, 2)
    ),
    # The cells of pointmaze_large that matter most first, with the baselines RIS and ExPLORe (issue 11), two seeds,
    # into the same results folder (a cell done by either grid is reused by the other)
    "pointmaze_large_core": Grid(
        envs=("PointMaze_Large-v3",), algos=("diffsubgoal", "sac_her", "gcsl", "ris", "explore"), seeds=(0, 1)
    ),
    # Is DiffSubgoal on Large held back by V's horizon? After N pretraining updates with Polyak rate 0.005, V has seen
    # about 0.005 N Bellman backups: at 10k updates it is flat (about -40 = -(1 - 0.99^50)/0.01) beyond ~4 cells
    # (benchmarks/subgoal_oracle.py), so far goals give the subgoal weighting no direction. 40k updates: ~200 backups
    "pointmaze_large_pretrain": Grid(
        envs=("PointMaze_Large-v3",), algos=("diffsubgoal",), seeds=(0, 1, 2), variants=(("pre40k", "--pretrain-steps 40000"),)
    ),
    # What do the 40k updates buy on Large, V's horizon or the subgoal policy's own training? The two models with
    # their own counts (DiffSubgoal's subgoal_pretrain_steps: V's steps first, the policy's last), on the seeds
    # whose 10k and 40k cells exist
    "pointmaze_large_split_pretrain": Grid(
        envs=("PointMaze_Large-v3",),
        algos=("diffsubgoal",),
        seeds=(1, 2),
        variants=(
            ("v40k_pi10k", """--pretrain-steps 40000 --algo-kwargs '{"subgoal_pretrain_steps": 10000}'"""),
            ("v10k_pi40k", """--pretrain-steps 10000 --algo-kwargs '{"subgoal_pretrain_steps": 40000}'"""),
        ),
    ),
    # The third seed of RIS and ExPLORe (the other algorithms of pointmaze_large_core have it in pointmaze_large)
    "pointmaze_large_seed2": Grid(envs=("PointMaze_Large-v3",), algos=("ris", "explore"), seeds=(2,)),
    # d3rlpy's offline-to-online learners on the same maze and data (issue 11)
    "pointmaze_large_offline_to_online": Grid(
        envs=("PointMaze_Large-v3",), algos=("awac", "iql", "cql", "calql"), seeds=(0, 1)
    ),
    # PointMaze Ultra (issue 10): DiffSubgoal and SAC+HER first, SAC and SAC+HER+RND in the full grid, same folder
    "pointmaze_ultra_core": Grid(envs=("PointMaze_Ultra-v3",), algos=("diffsubgoal", "sac_her"), seeds=(0, 1, 2)),
    "pointmaze_ultra": Grid(
        envs=("PointMaze_Ultra-v3",), algos=("diffsubgoal", "sac_her", "sac", "sac_her_rnd"), seeds=(0, 1, 2)
    ),
    # Ultra's k = 50 subgoals are 1.65 m (cells: 1 m) from the state and 23 % lie in walls, while the same low level
    # reaches 1.00 of the goals with oracle subgoals one cell ahead (benchmarks/subgoal_oracle.py): k = 25, as on Large,
    # into its own results folder (the study ultra_subgoal_steps compares them)
    "pointmaze_ultra_k25": Grid(
        envs=("PointMaze_Ultra-v3",), algos=("diffsubgoal",), seeds=(0, 1, 2), variants=subgoal_step_variants(25)
    ),
    # With its low level frozen, the seed-0 Ultra cell's learned subgoals reach 0.28 / 0.42 / 0.50 of the goals after
    # 40k / 80k / 100k offline updates (benchmarks/pretrain_more.py): the full test, 100k updates from the start, into
    # its own results folder. About 80 min of pretraining per cell on this CPU
    "pointmaze_ultra_pretrain": Grid(
        envs=("PointMaze_Ultra-v3",),
        algos=("diffsubgoal",),
        seeds=(0, 1, 2),
        variants=(("pre100k", "--pretrain-steps 100000"),),
    ),
    # The rest of the paper's CPU envs (issue 10), DiffSubgoal and SAC+HER first: hours per cell, run across sessions
    "antmaze_umaze": Grid(envs=("AntMaze_UMaze-v5",), algos=("diffsubgoal", "sac_her"), seeds=(0, 1, 2)),
    "antmaze_medium": Grid(envs=("AntMaze_Medium-v5",), algos=("diffsubgoal", "sac_her"), seeds=(0, 1, 2)),
    "fetchpickandplace": Grid(envs=("FetchPickAndPlace-v4",), algos=("diffsubgoal", "sac_her"), seeds=(0, 1, 2)),
    "kitchen": Grid(envs=("FrankaKitchenGoal-v1",), algos=("diffsubgoal", "sac_her"), seeds=(0, 1, 2)),
    # The kitchen at a session's compute: 50k of ENV_SETTINGS' 300k online steps, the shipped settings; success needs
    # all four tasks, so train.py's evaluations also count the tasks done (tasks_completed)
    "kitchen_50k": Grid(
        envs=("FrankaKitchenGoal-v1",),
        algos=("diffsubgoal", "sac_her", "sac_her_rnd", "sac"),
        seeds=(0, 1, 2),
        cell_args="--steps 50000 --eval-freq 10000",
    ),
    # DiffSubgoal in the kitchen with longer subgoal steps: at the shipped k = 25 the data's state k steps ahead moves
    # no task's object in 88 % of the steps, and the trained high level's subgoals ask for no move in 99 %
    # (kitchen_tasks.py); the pretrained k = 50 high level asks for the microwave or the kettle in 66 %
    "kitchen_50k_k": Grid(
        envs=("FrankaKitchenGoal-v1",),
        algos=("diffsubgoal",),
        seeds=(0, 1, 2),
        cell_args="--steps 50000 --eval-freq 10000",
        variants=subgoal_step_variants(50, 100),
    ),
    # k = 50 with a finer goal-reached test: the env's (every task within 0.3) calls the data's state 50 steps ahead
    # reached in 75 % of the steps, so the subgoals ask for little and V (trained with the same test) is flat around
    # them; an L2 radius of 0.1 over the whole goal vector calls 49 % reached (the data of kitchen_50k, seed 1000).
    # Success and the evaluations are the env's, unchanged
    "kitchen_50k_goal_threshold": Grid(
        envs=("FrankaKitchenGoal-v1",),
        algos=("diffsubgoal",),
        seeds=(0, 1, 2),
        cell_args="--steps 50000 --eval-freq 10000",
        variants=(("k50_threshold0.1", "--subgoal-steps 50 " + algo_kwargs_argument({"goal_threshold": 0.1})),),
    ),
    # The end effector in the goal (EndEffectorInGoal, its data's goals too; train.py --gripper-in-goal) with the
    # goal-reached test on the whole [end effector, objects] vector at 5 cm, as FetchPickAndPlace's gripper_in_goal:
    # subgoals that say where the arm goes while the objects are still (the data's state k steps ahead is reached by
    # that test in 7 % of the steps at k = 25)
    "kitchen_50k_end_effector_goal": Grid(
        envs=("FrankaKitchenGoal-v1",),
        algos=("diffsubgoal",),
        seeds=(0, 1, 2),
        cell_args="--steps 50000 --eval-freq 10000 --gripper-in-goal",
        variants=(("end_effector_in_goal", algo_kwargs_argument({"goal_threshold": 0.05})),),
    ),
    # GCSL (issue 11) on the reach tasks, into the same results folder as their grids (--results)
    "gcsl_reach": Grid(envs=("SawyerReach-v1", "FetchReach-v4"), algos=("gcsl",)),
    # The paper's "RND" baseline (online SAC with the bonus, no HER) on the reach tasks, likewise
    "sac_rnd_reach": Grid(envs=("SawyerReach-v1", "FetchReach-v4"), algos=("sac_rnd",)),
    # What V and the subgoal policy learned from the agent's own episodes buy, against SAC+HER
    "no_dataset": Grid(
        envs=("PointMaze_Medium-v3",),
        algos=("diffsubgoal_no_dataset", "sac_her"),
        seeds=(0, 1, 2),
        cell_args="--steps 30000 --eval-freq 10000",
    ),
    # The method's ablations on a Fetch env (issue 11 asks for one beside the maze): k and the two switches on
    # FetchReach at its paper-envs settings (k = 15 there, so k15 is the reference; 50-step episodes, so k50 points
    # at an episode's last states). About 15 min per cell on this machine
    "ablations_fetchreach": Grid(
        envs=("FetchReach-v4",),
        algos=("diffsubgoal",),
        variants=(
            *subgoal_step_variants(5, 15, 50),
            *SWITCH_ABLATIONS,
        ),
    ),
    # The paper's data-quality and RND ablations on FetchReach at the shipped settings (FETCHREACH_TUNED), scaled to
    # its 50-step episodes and 5 cm success radius as the maze's are to its own: fragments of 2k = 30 steps (the maze:
    # 2k = 50), noise a fifth of the success radius (0.01; the maze: 0.1 of 0.45). No "unsuccess" variant: FetchReach's
    # goals are drawn anew every episode, so there is no goal region for the data to avoid
    "ablations_fetchreach_data": Grid(
        envs=("FetchReach-v4",),
        algos=("diffsubgoal",),
        cell_args=algo_kwargs_argument(FETCHREACH_TUNED),
        variants=(
            ("mini", "--corrupt mini"),
            ("incomplete", """--corrupt incomplete --corrupt-kwargs '{"fragment_length": 30}'"""),
            ("noisy", """--corrupt noisy --corrupt-kwargs '{"noise_scale": 0.01}'"""),
            ("rnd_0.1", "--rnd-coef 0.1"),
        ),
    ),
    # The same ablations on the shipped FetchReach settings (FETCHREACH_TUNED, hyperparams/diffsubgoal.yml): their k = 15
    # and "neither" cells are fetchreach_normalized's normalized_gamma095_lr1e-3 and neither_normalized_gamma095_lr1e-3
    "ablations_fetchreach_tuned": Grid(
        envs=("FetchReach-v4",),
        algos=("diffsubgoal",),
        cell_args=algo_kwargs_argument(FETCHREACH_TUNED),
        variants=(
            *subgoal_step_variants(5, 50),  # over cell_args' --algo-kwargs; the switches carry their own, merged
            *(variant for variant in switch_variants(FETCHREACH_TUNED) if variant[0] != "neither"),
        ),
    ),
    # The shipped FetchReach settings (FETCHREACH_TUNED) on SawyerReach, against the paper-envs cells: rl-zoo3's
    # FetchReach recipe lifts SAC+HER there too (benchmarks/zoo/sac_her_normalized_sawyerreach.yml)
    "sawyerreach_tuned": Grid(
        envs=("SawyerReach-v1",),
        algos=("diffsubgoal",),
        seeds=(0, 1, 2),
        variants=(("normalized_gamma095_lr1e-3", algo_kwargs_argument(FETCHREACH_TUNED)),),
    ),
    # FetchPickAndPlace at a session's compute (40k online steps of ENV_SETTINGS' 200k) with the shipped FetchReach
    # settings (FETCHREACH_TUNED): SB3's defaults left every SAC variant at the floor of FetchReach. Its SB3 SAC+HER is
    # rl-zoo3's FetchReach recipe through benchmarks/zoo_recipe.py (benchmarks/zoo/sac_her_normalized_fetchpickandplace.yml)
    "fetchpickandplace_tuned": Grid(
        envs=("FetchPickAndPlace-v4",),
        algos=("diffsubgoal",),
        seeds=(0, 1, 2),
        cell_args="--steps 40000 --eval-freq 10000",
        variants=(("normalized_gamma095_lr1e-3", algo_kwargs_argument(FETCHREACH_TUNED)),),
    ),
    # The same DiffSubgoal cells with the gripper's position in the goal (GripperInGoal, its data's goals too) and the
    # goal-reached test on the whole [gripper, object] vector at the env's 5 cm: subgoals that say where the gripper goes
    "fetchpickandplace_gripper_goal": Grid(
        envs=("FetchPickAndPlace-v4",),
        algos=("diffsubgoal",),
        seeds=(0, 1, 2),
        cell_args="--steps 40000 --eval-freq 10000 --gripper-in-goal",
        variants=(("gripper_in_goal", algo_kwargs_argument({**FETCHREACH_TUNED, "goal_threshold": 0.05})),),
    ),
    # Which half of that change matters: the gripper in the goal with the env's own goal test (compute_reward, the
    # object's part only; no goal_threshold), so V and the low level's HER reward ignore the gripper
    "fetchpickandplace_gripper_goal_object_test": Grid(
        envs=("FetchPickAndPlace-v4",),
        algos=("diffsubgoal",),
        seeds=(0, 1, 2),
        cell_args="--steps 40000 --eval-freq 10000 --gripper-in-goal",
        variants=(("gripper_in_goal_object_test", algo_kwargs_argument(FETCHREACH_TUNED)),),
    ),
    # The paper-envs baselines of that comparison: SB3 SAC (no HER) and SAC+HER+RND with rl-zoo3's FetchReach gamma and
    # learning rate (raw inputs: the harness has no VecNormalize), the same budget and seeds
    "fetchpickandplace_baselines": Grid(
        envs=("FetchPickAndPlace-v4",),
        algos=("sac", "sac_her_rnd"),
        seeds=(0, 1, 2),
        cell_args="--steps 40000 --eval-freq 10000",
        variants=(("gamma095_lr1e-3", algo_kwargs_argument({"gamma": 0.95, "learning_rate": 0.001})),),
    ),
    # DiffSubgoal's low level with inputs normalised by the dataset's statistics (normalize_low_level) on FetchReach,
    # where SB3's SAC+HER needs VecNormalize (rl-zoo3's recipe; benchmarks/zoo): against the paper-envs cells
    "fetchreach_normalized": Grid(
        envs=("FetchReach-v4",),
        algos=("diffsubgoal",),
        variants=(
            ("normalized", algo_kwargs_argument({"normalize_low_level": True})),
            # no subgoals and no guidance on the normalised low level: how near is it to SAC+HER with VecNormalize?
            ("neither_normalized", algo_kwargs_argument({"normalize_low_level": True, **SWITCHES["neither"]})),
            # both with rl-zoo3's SAC gamma and learning rate for FetchReach (benchmarks/zoo/sac_fetchreach.yml)
            ("normalized_gamma095_lr1e-3", algo_kwargs_argument(FETCHREACH_TUNED)),
            ("neither_normalized_gamma095_lr1e-3", algo_kwargs_argument({**FETCHREACH_TUNED, **SWITCHES["neither"]})),
        ),
    ),
}


# The method's ablations (k, no subgoals, no guidance, neither) with three seeds, into the same results folder as
# the full grid (a cell done by either is reused by the other): run with --results <folder of ablations_medium>. The
# data-quality and RND variants are left to the full grid
METHOD_ABLATIONS = ("k5", "k15", "k25", "k50", "k100", "no_subgoals", "no_guidance", "neither")
GRIDS["ablations_medium_method"] = replace(
    GRIDS["ablations_medium"],
    seeds=(0, 1, 2),
    variants=tuple(variant for variant in GRIDS["ablations_medium"].variants if variant[0] in METHOD_ABLATIONS),
)


def cell_arguments(env: str, algo: str, seed: int, results: Path, cell_args: str) -> list[str]:
    """The ``train.py`` arguments of one cell: its env's settings, then ``cell_args`` (which override them)."""
    if env not in ENV_SETTINGS:
        raise ValueError(f"no settings for env {env!r} in benchmarks/grid.py ENV_SETTINGS (known: {sorted(ENV_SETTINGS)})")
    return [
        "--algo", algo, "--env", env, "--seed", str(seed), *shlex.split(ENV_SETTINGS[env]), *shlex.split(cell_args),
        "--out-dir", str(results), "--checkpoint-dir", str(results / "checkpoints"), "--resume",
    ]  # fmt: skip


def grid_cell_arguments(grid: Grid, cell: dict, results: Path, cell_args: str) -> list[str]:
    """
    The ``train.py`` arguments of one cell of ``grid``: its env's settings, the grid's ``cell_args``, its variant's
    arguments and result tag, then the worker's ``cell_args``.

    :param cell: The cell's values by dimension name (``Grid.search_space``'s keys)
    """
    variant = f"{dict(grid.variants)[cell['variant']]} --tag _{cell['variant']}" if "variant" in cell else ""
    return cell_arguments(cell["env"], cell["algo"], cell["seed"], results, f"{grid.cell_args} {variant} {cell_args}")


def same_settings(planned: argparse.Namespace, result: dict) -> bool:
    """Whether a result file measured what the planned cell would: same settings and the same step budget."""
    done = argparse.Namespace(**result["args"])
    recorded = settings(done)
    if "generator_version" in recorded:  # from the result, not today's code (results written before it was: 1)
        recorded["generator_version"] = result.get("settings", {}).get("generator_version", 1)
    return recorded == settings(planned) and done.steps == planned.steps


def run_cell(trial: optuna.Trial, grid: Grid, results: Path, cell_args: str) -> float:
    """
    Optuna objective: run (or reuse) the trial's cell and return its final success rate. When the sampler hands out a
    cell that another live trial is running (it does once no cell is left unstarted), this worker stops instead.
    """
    cell = {name: trial.suggest_categorical(name, values) for name, values in grid.search_space().items()}
    env, algo, seed = cell["env"], cell["algo"], cell["seed"]
    name = " / ".join(f"{value}" for value in cell.values())
    running = [
        other.number
        for other in trial.study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
        if other.number != trial.number and other.params == trial.params
    ]
    if running:
        trial.study.stop()
        raise optuna.TrialPruned(f"cell {name} is running in trial {running[0]}; nothing left to start")
    arguments = grid_cell_arguments(grid, cell, results, cell_args)
    planned = build_parser().parse_args(arguments)
    result_file = results / f"{env}_{algo}_seed{seed}{planned.tag}.json"
    if result_file.exists() and same_settings(planned, json.loads(result_file.read_text())):
        trial.set_user_attr("reused", str(result_file))
    else:
        log = results / "logs" / f"{result_file.stem}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        command = [sys.executable, str(HERE / "train.py"), *arguments]
        trial.set_user_attr("command", " ".join(command))
        with open(log, "a") as handle:
            environment = {  # the child dies with this worker, and imports this checkout's package
                **os.environ,
                PARENT_PID_VARIABLE: str(os.getpid()),
                "PYTHONPATH": os.pathsep.join(filter(None, [str(HERE.parent), os.environ.get("PYTHONPATH")])),
            }
            done = subprocess.run(command, stdout=handle, stderr=subprocess.STDOUT, env=environment)
        if done.returncode != 0:
            raise RuntimeError(f"cell {name} failed with exit code {done.returncode}; see {log}")
    return json.loads(result_file.read_text())["curve"][-1]["success_rate"]


def open_study(name: str, grid: Grid, storage_url: str, heartbeat_interval: int, grace_period: int) -> optuna.Study:
    storage = RDBStorage(
        storage_url,
        heartbeat_interval=heartbeat_interval,
        grace_period=grace_period,
        heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(),
    )
    sampler = optuna.samplers.GridSampler(grid.search_space())
    return optuna.create_study(study_name=name, storage=storage, sampler=sampler, direction="maximize", load_if_exists=True)


def newest_trials(study: optuna.Study, grid: Grid) -> dict[tuple, optuna.trial.FrozenTrial]:
    """The newest trial of every cell of the grid that has one, by cell (values in ``search_space`` order)."""
    keys = list(grid.search_space())
    newest = {}
    for trial in sorted(study.get_trials(deepcopy=False), key=lambda trial: trial.number):
        if set(keys) <= trial.params.keys():
            newest[tuple(trial.params[key] for key in keys)] = trial
    return newest


def requeue_failed_cells(study: optuna.Study, grid: Grid) -> list[tuple]:
    """
    Put back in the queue every cell whose newest trial failed with an error (a stale heartbeat is retried by the
    storage already), so that a fixed bug or a freed resource lets the grid finish.

    :return: The cells put back.
    """
    failed = [cell for cell, trial in newest_trials(study, grid).items() if trial.state == TrialState.FAIL]
    for cell in failed:
        study.enqueue_trial(dict(zip(grid.search_space(), cell, strict=True)))
    return failed


def cell_states(study: optuna.Study, grid: Grid) -> dict[tuple, str]:
    """The state of every cell: its newest trial's ("complete", "running", "complete (reused)", ...) or "not started"."""
    newest = newest_trials(study, grid)
    states = {}
    for cell in grid.cells():
        trial = newest.get(cell)
        states[cell] = (
            "not started"
            if trial is None
            else trial.state.name.lower() + (" (reused)" if "reused" in trial.user_attrs else "")
        )
    return states


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("command", choices=["work", "status"])
    parser.add_argument("--grid", choices=sorted(GRIDS), help="a named grid (or give --envs, --algos, --seeds)")
    parser.add_argument("--envs", nargs="+", choices=sorted(ENV_SETTINGS))
    parser.add_argument("--algos", nargs="+", choices=ALGORITHMS)
    parser.add_argument("--seeds", nargs="+", type=int)
    parser.add_argument("--variants", nargs="+", help="only these of the grid's variants (by name)")
    parser.add_argument("--study", default=None, help="study name (default: the grid's name)")
    parser.add_argument("--results", default=None, help="result files, checkpoints, logs (default: results/<study>)")
    parser.add_argument("--storage", default=None, help="Optuna RDB URL (default: sqlite file grid.db in --results)")
    parser.add_argument("--cell-args", default="", help="extra train.py arguments for every cell (override the env's)")
    parser.add_argument("--heartbeat-interval", type=int, default=60, help="seconds between a worker's heartbeats")
    parser.add_argument("--grace-period", type=int, default=300, help="silent seconds before a cell is taken up again")
    args = parser.parse_args()
    grid = GRIDS[args.grid] if args.grid else Grid(envs=())
    unknown = set(args.variants or ()) - {name for name, _ in grid.variants}
    if unknown:
        parser.error(f"--variants {sorted(unknown)}: not variants of this grid ({[name for name, _ in grid.variants]})")
    grid = Grid(
        envs=tuple(args.envs or grid.envs),
        algos=tuple(args.algos or grid.algos),
        seeds=tuple(args.seeds if args.seeds is not None else grid.seeds),
        cell_args=grid.cell_args,
        variants=tuple(variant for variant in grid.variants if args.variants is None or variant[0] in args.variants),
    )
    if not grid.envs:
        parser.error("give --grid or --envs")
    name = args.study or args.grid or "_".join(grid.envs)
    results = Path(args.results or HERE / "results" / name).resolve()
    results.mkdir(parents=True, exist_ok=True)
    storage = args.storage or f"sqlite:///{results / 'grid.db'}"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)  # the heartbeat's
    study = open_study(name, grid, storage, args.heartbeat_interval, args.grace_period)
    if args.command == "work":
        for cell in requeue_failed_cells(study, grid):
            print(f"queued again after a failure: {cell}")
        # A failed cell is reported and left for the next worker start; the others go on
        study.optimize(lambda trial: run_cell(trial, grid, results, args.cell_args), catch=(RuntimeError,))
    for cell, state in cell_states(study, grid).items():
        env, algo, seed, *variant = cell
        print(f"{env:24s} {algo:12s} seed {seed}{' ' + variant[0] if variant else ''}: {state}")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
