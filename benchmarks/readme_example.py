"""
Runs the README's "Use it" Python example exactly as written (the first ``python`` block after "## Use it"), in a
scratch folder, and records its wall time, then the success rate of the trained agent over 50 deterministic
evaluation episodes (not part of the timed example).

    OMP_NUM_THREADS=1 python benchmarks/readme_example.py
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import torch as th
from provenance import add_provenance_argument, provenance, write_json

from sb3_diffsubgoal.common.evaluation import evaluate_success
from sb3_diffsubgoal.common.wrappers import make_goal_env


def readme_example(readme: Path) -> str:
    """The first ``python`` code block after the "## Use it" heading."""
    text = readme.read_text()
    section = text[text.index("## Use it") :]
    match = re.search(r"```python\n(.*?)```", section, flags=re.DOTALL)
    if match is None:
        raise ValueError(f"{readme}: no python block after '## Use it'")
    return match.group(1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--output", default="benchmarks/results/readme_example.json")
    add_provenance_argument(parser)
    args = parser.parse_args()
    th.set_num_threads(1)
    run_provenance = provenance(sys.orig_argv, other_load=args.other_load)
    code = readme_example(Path(__file__).resolve().parents[1] / "README.md")
    output = Path(args.output).resolve()
    namespace: dict = {}
    with tempfile.TemporaryDirectory() as scratch:
        os.chdir(scratch)
        start = time.perf_counter()
        exec(compile(code, "README.md example", "exec"), namespace)
        seconds = time.perf_counter() - start
        env_id = namespace["env"].spec.id  # a fresh env like the example's
        success = evaluate_success(namespace["model"], make_goal_env(env_id, continuing_task=False), args.eval_episodes)
    print(f"README example: {seconds / 60:.1f} min, success {success:.2f} over {args.eval_episodes} episodes")
    write_json(
        str(output),
        {
            "code": code,
            "wall_seconds": seconds,
            "success_rate": success,
            "eval_episodes": args.eval_episodes,
            "env_id": env_id,
            "provenance": run_provenance,
        },
    )


if __name__ == "__main__":
    main()
