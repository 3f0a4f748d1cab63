"""Training curves from rsl-rl TensorBoard logs vs env steps, one line per run: goal-reached and final-pose success
rates, episode return, goals reached per episode, rotation distance and fall rate; a dotted line in the run's colour
marks each point where it was resumed.

python train/plot_curves.py logs/reorient/dexrep_seed0 logs/reorient/base_seed0 --out docs/curves.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

# rsl-rl's Training/mean_reward is the mean of per-episode reward sums. The goal-reached rate is the authors' code's
# success rate (logged since session 11: older event files lack it); the final-pose one is the paper's text's
TAGS = {
    "goal reached at least once (authors' success rate)": "Episode/goal_reached_rate",
    "final-pose success rate": "Episode/success_rate",
    "mean episode return": "Training/mean_reward",
    "goals reached per episode": "Episode/successes_per_episode",
    "mean rotation distance to goal (rad)": "Episode/mean_theta",
    "fall rate": "Episode/fall_rate",
}


def read_run(log_dir: Path) -> tuple[dict[str, tuple[list[int], list[float]]], list[int]]:
    """({label: (env steps, values)} for the TAGS present in a run's event files, env steps where it was resumed).

    A resumed run writes a new event file; where it begins is marked on the plot, since the episode statistics dip
    there for about 150 iterations: the first episodes to end are the ones cut short by the random start of each
    env's episode or by a fall (docs/results.md, session 34)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    config = json.loads((log_dir / "run_config.json").read_text())
    per_iteration = config["env"]["num_envs"] * config["train"]["num_steps_per_env"]
    points: dict[str, dict[int, float]] = {}
    starts = []
    # events.out.tfevents.<unix time>.<host>...: in the order they were written
    for f in sorted(log_dir.glob("events.out.tfevents.*"), key=lambda f: int(f.name.split(".")[3])):
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        steps = []
        for label, tag in TAGS.items():
            if tag in acc.Tags().get("scalars", []):
                for e in acc.Scalars(tag):
                    points.setdefault(label, {})[e.step] = e.value
                    steps.append(e.step)
        if steps:
            starts.append(min(steps))
    curves = {
        label: ([(s + 1) * per_iteration for s in sorted(v)], [v[s] for s in sorted(v)]) for label, v in points.items()
    }
    return curves, [(s + 1) * per_iteration for s in starts[1:]]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("log_dirs", nargs="+")
    ap.add_argument("--out", default="curves.png")
    ap.add_argument("--max_env_steps", type=float, default=None, help="plot up to this many env steps (equal budgets)")
    args = ap.parse_args(argv)
    if args.max_env_steps is not None and args.max_env_steps <= 0:
        raise SystemExit(f"--max_env_steps {args.max_env_steps:g}: give a positive number of env steps")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, (len(TAGS) + 1) // 2, figsize=(18, 8))
    axes = axes.ravel()
    dirs = [Path(d).resolve() for d in args.log_dirs]
    names = [d.name for d in dirs]
    for d in dirs:
        # runs of one name from different folders (train/runs/reorient_old_floor/dexrep_seed0, ...) keep the parent
        label_of_run = d.name if names.count(d.name) == 1 else f"{d.parent.name}/{d.name}"
        curves, resumed_at = read_run(d)
        if args.max_env_steps is not None:
            resumed_at = [x for x in resumed_at if x <= args.max_env_steps]
        for ax, label in zip(axes, TAGS):
            if label in curves:
                steps, values = curves[label]
                n = len(steps) if args.max_env_steps is None else sum(x <= args.max_env_steps for x in steps)
                (line,) = ax.plot(steps[:n], values[:n], label=label_of_run)
                for i, x in enumerate(resumed_at):
                    ax.axvline(
                        x, color=line.get_color(), ls=":", lw=1, label=f"{label_of_run} resumed" if i == 0 else None
                    )
    for ax, label in zip(axes, TAGS):
        ax.set_xlabel("env steps")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend()
        else:  # e.g. the goal-reached rate in runs logged before it was
            ax.text(0.5, 0.5, f"not in these runs' logs ({TAGS[label]})", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
