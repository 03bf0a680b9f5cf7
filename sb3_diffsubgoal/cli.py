"""The ``sb3-diffsubgoal`` command: ``quickstart``, ``dataset generate | inspect | ...`` and the rl-zoo3 bridge
``train | enjoy | optimize`` (:mod:`sb3_diffsubgoal.zoo`)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from gymnasium import spaces as gym_spaces

    from sb3_diffsubgoal.common.evaluation import SubgoalRollout

QUICKSTART_DEFAULTS = {
    "env": "PointMaze_UMaze-v3",
    "steps": 10_000,
    "dataset_steps": 200_000,
    "pretrain_steps": 5_000,
    "subgoal_steps": 25,
    "net_width": 256,
    "eval_episodes": 50,
}

ZOO_COMMANDS = {
    "train": "rl-zoo3 train with DiffSubgoal and the packaged hyperparameters (rl-zoo3 options follow)",
    "enjoy": "rl-zoo3 enjoy: run a model trained with 'train' (rl-zoo3 options follow)",
    "optimize": "rl-zoo3 Optuna tuning (train -optimize; --storage/--study-name share a study)",
}


def _set_threads() -> None:
    import torch as th

    if "OMP_NUM_THREADS" not in os.environ:
        th.set_num_threads(1)  # 5-10x faster than the default on small CPUs


def quickstart(args: argparse.Namespace) -> float:
    """Generate data, pretrain, train online, evaluate, save the model and a picture of the subgoal chain."""
    _set_threads()
    from stable_baselines3.common.monitor import Monitor

    from sb3_diffsubgoal import DiffSubgoal
    from sb3_diffsubgoal.common.evaluation import evaluate_success, rollout_with_subgoals
    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.datasets import generate_dataset

    os.makedirs(args.out_dir, exist_ok=True)
    start = time.perf_counter()
    dataset_path = os.path.join(args.out_dir, f"{args.env}_dataset.npz")
    print(f"[1/4] Generating {args.dataset_steps} steps of non-expert, action-free {args.env} data")
    dataset = generate_dataset(args.env, n_steps=args.dataset_steps, seed=args.seed, progress_bar=True)
    dataset.save(dataset_path)

    env = make_goal_env(args.env, ends_at_goal=True)  # as its generator records it (AntMaze: 27-D observations)
    widths = [args.net_width, args.net_width]
    model = DiffSubgoal(
        "MultiInputPolicy",
        env,
        offline_dataset=dataset_path,
        subgoal_steps=args.subgoal_steps,
        pretrain_steps=args.pretrain_steps,
        pretrain_batch_size=256,
        value_net_arch=widths,
        subgoal_net_arch=widths,
        policy_kwargs=dict(net_arch=widths),
        seed=args.seed,
        verbose=0,
    )
    print(
        f"[2/4] Pretraining V(s, g) and the diffusion subgoal policy ({args.pretrain_steps} steps), then training "
        f"online for {args.steps} env steps"
    )
    model.learn(args.steps, progress_bar=True)
    model_path = os.path.join(args.out_dir, "diffsubgoal_model.zip")
    model.save(model_path)

    print(f"[3/4] Evaluating on {args.eval_episodes} episodes")
    eval_env = Monitor(make_goal_env(args.env, ends_at_goal=True))
    eval_env.reset(seed=args.seed + 10_000)
    success_rate = evaluate_success(model, eval_env, args.eval_episodes)

    episode = rollout_with_subgoals(model, eval_env, seed=args.seed + 20_000)
    title = f"DiffSubgoal on {args.env} ({'success' if episode['success'] else 'failure'})"
    picture = _draw_subgoals(args.env, episode, os.path.join(args.out_dir, "subgoal_chain.png"), title)
    print(
        f"[4/4] Saved the model to {model_path} and the subgoal chain to {picture} "
        f"({time.perf_counter() - start:.0f} s in all)"
    )
    print(f"success rate over {args.eval_episodes} episodes: {success_rate:.2f}")
    return success_rate


def dataset_generate(args: argparse.Namespace) -> None:
    from sb3_diffsubgoal.datasets import generate_dataset, summarize_dataset

    dataset = generate_dataset(
        args.env, n_steps=args.steps, seed=args.seed, noise=args.noise, keep_actions=args.keep_actions, progress_bar=True
    )
    path = dataset.save(args.output)
    print(summarize_dataset(dataset))
    print(f"saved to {path}")


def dataset_inspect(args: argparse.Namespace) -> None:
    from sb3_diffsubgoal.datasets import load_dataset, summarize_dataset
    from sb3_diffsubgoal.viz import plot_dataset_coverage

    dataset = load_dataset(args.path)
    print(summarize_dataset(dataset))
    env_id = args.env or dataset.metadata.get("env_id")
    if args.plot:
        if env_id is None:
            raise SystemExit("dataset inspect --plot needs --env: the dataset metadata names no env_id")
        print(f"coverage picture: {plot_dataset_coverage(dataset, env_id, args.plot)}")


def _goal_slice(text: str | None):
    """``"a:b"`` -> a function taking ``observations[..., a:b]`` as achieved goals (None: no function)."""
    if text is None:
        return None
    start, _, stop = text.partition(":")
    columns = slice(int(start) if start else None, int(stop) if stop else None)
    return lambda observations: observations[..., columns]


def dataset_convert(args: argparse.Namespace) -> None:
    from sb3_diffsubgoal.datasets import export_to_minari, load_dataset, summarize_dataset

    dataset = load_dataset(
        args.source,
        format=args.format,
        achieved_goal_fn=_goal_slice(args.goal_slice),
        env_id=args.env,
        layout=args.layout,
        frame=args.frame,
        keep_actions=args.keep_actions,
        include_val=args.include_val,
    )
    print(summarize_dataset(dataset))
    if args.output:
        print(f"saved to {dataset.save(args.output)}")
    if args.minari_id:
        print(f"Minari dataset written to {export_to_minari(dataset, args.minari_id, env=args.env)}")


def dataset_corrupt(args: argparse.Namespace) -> None:
    from sb3_diffsubgoal.datasets import corrupt, load_dataset, summarize_dataset

    options = dict(fraction=args.fraction, fragment_length=args.fragment_length, noise_scale=args.noise_scale)
    center = None if args.center is None else [float(value) for value in args.center.split(",")]
    dataset = corrupt(load_dataset(args.path), args.kind, center=center, radius=args.radius, seed=args.seed, **options)
    print(summarize_dataset(dataset))
    print(f"saved to {dataset.save(args.output)}")


def dataset_plot(args: argparse.Namespace) -> None:
    from sb3_diffsubgoal.datasets import load_dataset
    from sb3_diffsubgoal.viz import plot_dataset_coverage

    dataset = load_dataset(args.path)
    env_id = args.env or dataset.metadata.get("env_id")
    if env_id is None:
        raise SystemExit("dataset plot needs --env: the dataset metadata names no env_id")
    print(f"coverage picture: {plot_dataset_coverage(dataset, env_id, args.output)}")


def plot_curves(args: argparse.Namespace) -> None:
    from sb3_diffsubgoal.learning_curves import find_runs, load_success_curve, plot_learning_curves

    if args.label and len(args.label) != len(args.runs):
        raise ValueError(f"got {len(args.label)} --label for {len(args.runs)} runs: give one per run or none")
    grouped: dict[str, list] = {}
    for index, path in enumerate(args.runs):
        found = find_runs(path)
        for label, runs in found.items():
            if args.label:  # a folder of several envs keeps them apart under the given label
                label = args.label[index] if len(found) == 1 else f"{args.label[index]} {label}"
            grouped.setdefault(label, []).extend(load_success_curve(run, window=args.window) for run in runs)
    print(f"learning curves: {plot_learning_curves(grouped, args.output, title=args.title)}")


def _observation_shapes(space: gym_spaces.Space) -> dict[str, tuple[int, ...] | None]:
    """The shape of each key of a Dict observation space (key ``""`` for any other space)."""
    from gymnasium import spaces

    items = space.spaces.items() if isinstance(space, spaces.Dict) else [("", space)]
    return {key: subspace.shape for key, subspace in items}


def _load_model_and_env(args: argparse.Namespace):
    _set_threads()
    from sb3_diffsubgoal import DiffSubgoal
    from sb3_diffsubgoal.common.wrappers import make_goal_env

    model = DiffSubgoal.load(args.model, device="cpu")
    env = make_goal_env(args.env, ends_at_goal=True)
    model_shapes, env_shapes = _observation_shapes(model.observation_space), _observation_shapes(env.observation_space)
    if model_shapes != env_shapes:
        raise ValueError(
            f"{args.model} was trained on observations shaped {model_shapes}, but --env {args.env} (made by "
            f"make_goal_env) gives {env_shapes}: pass the env the model was trained on"
        )
    return model, env


def _draw_subgoals(env_id: str, episode: SubgoalRollout, path: str, title: str) -> str:
    """An episode of ``rollout_with_subgoals``: the subgoal chain over the maze, or per-coordinate panels elsewhere."""
    from sb3_diffsubgoal.envs.mazes import maze_layout
    from sb3_diffsubgoal.viz import goal_dim_names, plot_goal_trajectory, plot_subgoal_chain

    achieved, subgoals, goal = episode["achieved_goals"], episode["subgoals"], episode["desired_goal"]
    if maze_layout(env_id) is not None:
        return plot_subgoal_chain(env_id, achieved, subgoals, goal, path, title=title)
    names = goal_dim_names(env_id, goal.size)
    return plot_goal_trajectory(achieved, subgoals, goal, path, dim_names=names, title=title)


def plot_subgoals(args: argparse.Namespace) -> None:
    from sb3_diffsubgoal.common.evaluation import rollout_with_subgoals

    model, env = _load_model_and_env(args)
    episode = rollout_with_subgoals(model, env, seed=args.seed)
    title = f"{args.env}, reset seed {args.seed}: {'success' if episode['success'] else 'failure'}"
    print(f"subgoals: {_draw_subgoals(args.env, episode, args.output, title)}")


def plot_values(args: argparse.Namespace) -> None:
    import numpy as np

    from sb3_diffsubgoal.viz import plot_value_map

    model, env = _load_model_and_env(args)
    observation, _ = env.reset(seed=args.seed)
    goal = observation["desired_goal"] if args.goal is None else np.array(args.goal, dtype=np.float32)
    if goal.shape != observation["desired_goal"].shape:
        raise ValueError(f"--goal has {goal.size} coordinates; {args.env}'s goals have {observation['desired_goal'].size}")
    print(f"value map: {plot_value_map(args.env, model.predict_value, observation, goal, args.output)}")


def _shows_default(default: object) -> bool:
    return default is not None and default is not False and default is not argparse.SUPPRESS


class _HelpFormatter(argparse.HelpFormatter):
    """Help that names each option's default, unless it is None or False."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "%(default)" in text or not action.option_strings or not _shows_default(action.default):
            return text
        return f"{text} (default: %(default)s)"


HELP_FORMAT = _HelpFormatter
LOAD_FORMATS = ("npz", "minari", "d4rl", "ogbench", "npy_folder")
LAYOUT_CHOICES = ("d4rl_maze2d", "d4rl_antmaze", "xy", "flat")
FRAME_CHOICES = ("d4rl_maze2d", "ogbench")


def _silence_robotics_notice() -> None:
    """Drop gymnasium-robotics' Adroit reward notice, printed on its import, which has nothing to do with this tool."""
    try:
        from farama_notifications import notifications
    except ImportError:
        return
    notifications.pop("gymnasium_robotics", None)


def check_output_path(path: str) -> str:
    """
    Fail before any work when an output file cannot be written: its folder must exist and be writable.

    :param path: Output file path
    :return: The path
    """
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise ValueError(f"output {path!r}: folder {folder!r} does not exist (create it first)")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"output {path!r}: folder {folder!r} is not writable")
    if os.path.isdir(path):
        raise ValueError(f"output {path!r} is a folder; give a file name")
    return path


def build_parser() -> argparse.ArgumentParser:
    from sb3_diffsubgoal import __version__

    parser = argparse.ArgumentParser(prog="sb3-diffsubgoal", description="DiffSubgoal for Stable-Baselines3")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_DefaultsParser)

    quick = commands.add_parser("quickstart", help="data -> pretraining -> online training -> evaluation -> picture")
    quick.add_argument("--env", default=QUICKSTART_DEFAULTS["env"])
    quick.add_argument("--steps", type=int, default=QUICKSTART_DEFAULTS["steps"], help="online env steps")
    quick.add_argument("--dataset-steps", type=int, default=QUICKSTART_DEFAULTS["dataset_steps"])
    quick.add_argument("--pretrain-steps", type=int, default=QUICKSTART_DEFAULTS["pretrain_steps"])
    quick.add_argument("--subgoal-steps", type=int, default=QUICKSTART_DEFAULTS["subgoal_steps"])
    quick.add_argument("--net-width", type=int, default=QUICKSTART_DEFAULTS["net_width"])
    quick.add_argument("--eval-episodes", type=int, default=QUICKSTART_DEFAULTS["eval_episodes"])
    quick.add_argument("--seed", type=int, default=0)
    quick.add_argument("--out-dir", default="diffsubgoal_quickstart")
    quick.set_defaults(func=quickstart)

    dataset = commands.add_parser("dataset", help="generate or inspect observation-only datasets")
    dataset_commands = dataset.add_subparsers(dest="dataset_command", required=True)
    generate = dataset_commands.add_parser("generate", help="make non-expert observation data for an env")
    generate.add_argument("env", help="env id, e.g. PointMaze_Medium-v3")
    generate.add_argument("--steps", type=int, default=200_000)
    generate.add_argument("--seed", type=int, default=0)
    generate.add_argument("--noise", type=float, default=None, help="controller noise (default: the generator's)")
    generate.add_argument("--keep-actions", action="store_true", help="also store the actions")
    generate.add_argument("--output", "-o", required=True, help="output .npz path")
    generate.set_defaults(func=dataset_generate)
    inspect = dataset_commands.add_parser("inspect", help="counts, dims, bounds; optional xy coverage picture")
    inspect.add_argument("path")
    inspect.add_argument("--plot", default=None, help="write an xy coverage PNG here (maze envs)")
    inspect.add_argument("--env", default=None, help="env id for the picture (default: from the metadata)")
    inspect.set_defaults(func=dataset_inspect)
    plot = dataset_commands.add_parser("plot", help="xy coverage PNG over the maze")
    plot.add_argument("path")
    plot.add_argument("--output", "-o", required=True, help="output PNG path")
    plot.add_argument("--env", default=None, help="env id (default: from the metadata)")
    plot.set_defaults(func=dataset_plot)
    convert = dataset_commands.add_parser("convert", help="read Minari / D4RL / OGBench / .npy data; write .npz or Minari")
    convert.add_argument("source", help="file, folder or local Minari dataset id")
    convert.add_argument("--output", "-o", default=None, help="write our .npz here")
    convert.add_argument("--minari-id", default=None, help="also write a local Minari dataset with this id")
    convert.add_argument("--env", default=None, help="target env id (frame conversion, Minari export, metadata)")
    convert.add_argument("--format", default=None, choices=LOAD_FORMATS, help="force the input format instead of detecting it")
    convert.add_argument("--goal-slice", default=None, help="achieved goal = observation[..., a:b], e.g. 0:3")
    convert.add_argument("--layout", default=None, choices=LAYOUT_CHOICES, help="observation layout (D4RL/OGBench)")
    convert.add_argument("--frame", default=None, choices=FRAME_CHOICES, help="convert maze xy from these coordinates")
    convert.add_argument("--keep-actions", action="store_true")
    convert.add_argument("--include-val", action="store_true", help="OGBench: also read <name>-val.npz")
    convert.set_defaults(func=dataset_convert)
    corrupt = dataset_commands.add_parser("corrupt", help="mini / incomplete / noisy / unsuccess copy of a dataset")
    corrupt.add_argument("path")
    corrupt.add_argument("--kind", required=True, choices=["mini", "incomplete", "noisy", "unsuccess"])
    corrupt.add_argument("--fraction", type=float, default=0.1, help="mini: fraction of trajectories kept")
    corrupt.add_argument("--fragment-length", type=int, default=50, help="incomplete: transitions per fragment")
    corrupt.add_argument("--noise-scale", type=float, default=0.1, help="noisy: std of the observation noise")
    corrupt.add_argument("--center", default=None, help="unsuccess: goal-space point, comma separated (e.g. 1,1)")
    corrupt.add_argument("--radius", type=float, default=0.5, help="unsuccess: radius around --center")
    corrupt.add_argument("--seed", type=int, default=0)
    corrupt.add_argument("--output", "-o", required=True, help="output .npz path")
    corrupt.set_defaults(func=dataset_corrupt)

    plots = commands.add_parser("plot", help="learning curves of runs; subgoals and values of a saved model")
    plot_commands = plots.add_subparsers(dest="plot_command", required=True, parser_class=_DefaultsParser)
    curves = plot_commands.add_parser("curves", help="success vs online steps from evaluations.npz / Monitor files")
    curves.add_argument("runs", nargs="+", help="evaluations.npz or Monitor files, run folders, or rl-zoo3 logs/<algo>")
    curves.add_argument("--label", action="append", help="legend label per run path (repeat; same label: averaged)")
    curves.add_argument("--window", type=int, default=100, help="Monitor files: episodes in the rolling mean")
    curves.add_argument("--title", default="Success rate during training")
    curves.add_argument("--output", "-o", required=True, help="output PNG path")
    curves.set_defaults(func=plot_curves)
    subgoals = _model_plot_parser(plot_commands, "subgoals", "one deterministic episode of a saved model and its subgoals")
    subgoals.set_defaults(func=plot_subgoals)
    values = _model_plot_parser(plot_commands, "values", "the model's V(s, g) over a maze for one goal")
    values.add_argument("--goal", type=float, nargs="+", default=None, help="goal coordinates (default: a reset's)")
    values.set_defaults(func=plot_values)

    # rl-zoo3 bridge: main() forwards everything after the command to sb3_diffsubgoal.zoo.main (listed here for --help)
    for command, text in ZOO_COMMANDS.items():
        commands.add_parser(command, help=text, add_help=False)
    return parser


def _model_plot_parser(plot_commands, name: str, text: str) -> argparse.ArgumentParser:
    """A ``plot`` sub-command that reads a saved model: the model, its env, a reset seed and the output."""
    command = plot_commands.add_parser(name, help=text)
    command.add_argument("model", help="a saved DiffSubgoal model (.zip)")
    command.add_argument("--env", required=True, help="env id the model was trained on")
    command.add_argument("--seed", type=int, default=0, help="reset seed of the episode (values: of the goal)")
    command.add_argument("--output", "-o", required=True, help="output PNG path")
    return command


class _DefaultsParser(argparse.ArgumentParser):
    """Sub-command parsers that show every option's default in ``--help``."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HELP_FORMAT)
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs):  # type: ignore[override]
        # argparse shows defaults only for options with a help text: give the others one
        optional = bool(args) and str(args[0]).startswith("-")
        if optional and "help" not in kwargs and _shows_default(kwargs.get("default")):
            kwargs["help"] = "(default: %(default)s)"
        return super().add_argument(*args, **kwargs)


OUTPUT_OPTIONS = ("output", "plot")


def main(argv: Sequence[str] | None = None) -> None:
    """
    Run the command. Errors print one line and exit with status 1; ``--debug`` (before the command) shows the
    traceback instead.

    :param argv: Arguments (default: ``sys.argv[1:]``)
    """
    _silence_robotics_notice()
    arguments = list(sys.argv[1:] if argv is None else argv)
    if arguments and arguments[0] in ZOO_COMMANDS:
        from sb3_diffsubgoal.zoo import main as zoo_main  # imports rl_zoo3: only for these commands

        zoo_main(arguments)
        return
    parser = build_parser()
    args = parser.parse_args(arguments)
    try:
        for option in OUTPUT_OPTIONS:
            if getattr(args, option, None):
                check_output_path(getattr(args, option))
        args.func(args)
    except Exception as error:
        if args.debug:
            raise
        print(f"sb3-diffsubgoal: error: {error} ({type(error).__name__}; --debug shows the traceback)", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main(sys.argv[1:])
