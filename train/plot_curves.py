"""Training curves from rsl-rl TensorBoard logs vs env steps (or training minutes), one line per run: goal-reached
and final-pose rates, episode return, goals reached per episode, rotation distance and fall rate; a dotted line in
the run's colour marks each point where it was resumed. A resumed run (its own folder, run.py --resume) is drawn
with the runs it continued (run_config.json's resumed_from). With --at, also a table of each run's curves at those
budgets, each value the mean of the last 50 logged iterations up to there (as docs/results.md reports them).

With --reference, a published curve is drawn beside the runs (and added to the --at table where it has a point).

python train/plot_curves.py logs/reorient/*_dexrep_seed0 logs/reorient/*_base_seed0 --out curves.png
python train/plot_curves.py RUN_A RUN_B --x minutes --at 7,14 --out cmp.png   # equal wall-clock budgets
python train/plot_curves.py logs/handover_egg/RUN --reference bidexhands_handover --at 1,8,32,106 --out egg.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dexrep_warp import cli
from dexrep_warp.cli import checked_main

# rsl-rl's Training/mean_reward is the mean of per-episode reward sums. The goal-reached rate is the authors' code's
# success rate, the final-pose one the paper's text's (docs/paper_fidelity.md). Each label: its tag, then the tag
# runs before dexrep-warp 0.2 logged it under
TAGS = {
    "goal reached at least once (the paper's success rate)": ("Episode/goal_reached_rate",),
    "final-pose rate": ("Episode/final_pose_rate", "Episode/success_rate"),
    "mean episode return": ("Training/mean_reward",),
    "goals reached per episode": ("Episode/goals_per_episode", "Episode/successes_per_episode"),
    "mean rotation distance to goal (rad)": ("Episode/mean_theta",),
    "fall rate": ("Episode/fall_rate",),
}

# Published curves to draw beside a run (--reference NAME): the panel (a TAGS label) and its points (env steps, value,
# spread or None where none is published). bidexhands_handover: Bi-DexHands' ShadowHandOver PPO, the mean of 10 seeds
# of its Train/mean_reward (the mean return of the last 100 episodes, as rsl-rl's Training/mean_reward), the check
# that --task handover_egg reproduces
REFERENCES = {
    "bidexhands_handover": {
        "label": "Bi-DexHands ShadowHandOver PPO (egg, 2048 envs, 10 seeds)",
        "panel": "mean episode return",
        "points": ((1e6, 2.6, None), (8e6, 16.1, None), (32e6, 27.1, None), (106e6, 30.8, 6.4)),
    },
}


def check_reference(name: str | None, x: str) -> None:
    if name is not None and name not in REFERENCES:
        raise ValueError(f"--reference {name}: known references: {', '.join(sorted(REFERENCES))}")
    if name is not None and x != "env_steps":
        raise ValueError(f"--reference {name}: its points are at env steps; drop --x {x}")


def draw_reference(ax, name: str, max_x: float | None = None):
    """The reference's points up to ``max_x`` env steps as black diamonds, their spread as error bars; the artist."""
    ref = REFERENCES[name]
    xs, ys, spread = zip(*[p for p in ref["points"] if max_x is None or p[0] <= max_x] or [(None, None, None)])
    if xs[0] is None:
        return None
    yerr = [0.0 if e is None else e for e in spread]
    return ax.errorbar(xs, ys, yerr=yerr, fmt="D", color="black", ms=6, capsize=4, label=ref["label"])


def reference_row(name: str, budgets: list[float]) -> str:
    """The --at table's row of a reference: its value (+- spread) in its panel's column at the budgets (millions of env
    steps) where it has a point, "–" elsewhere."""
    ref = REFERENCES[name]
    at = {round(x / 1e6, 6): (v, e) for x, v, e in ref["points"]}
    cells = []
    for b in budgets:
        v, e = at.get(round(b, 6), (None, None))
        value = "–" if v is None else f"{v:.3f}" + ("" if e is None else f" ± {e:.3f}")
        cells.append(" | ".join(value if label == ref["panel"] else "–" for label in TAGS))
    return "\n".join(f"| {ref['label']} | {b:g} | {c} |" for b, c in zip(budgets, cells))


def run_segments(log_dir: Path) -> list[Path]:
    """The folders of a run, oldest first: a resumed run's run_config.json names the checkpoint it continued. Where
    that checkpoint's folder is not here (the runs were trained on another machine and copied), the folder of that
    name beside this one is taken: segments copied side by side keep their join."""
    segments, seen = [], set()
    d = Path(log_dir)
    while d is not None and d not in seen and (d / "run_config.json").is_file():
        seen.add(d)
        segments.append(d)
        resumed = json.loads((d / "run_config.json").read_text()).get("resumed_from")
        if resumed is None:
            break
        previous = Path(resumed["checkpoint"]).parent
        d = previous if (previous / "run_config.json").is_file() else d.parent / previous.name
    return segments[::-1]


def segment_env_steps(segments: list[Path]):
    """iteration -> env steps trained up to its end, over a run's segments (oldest first), each counted with its own
    envs per iteration: num_envs x num_steps_per_env x its ranks (run.py --distributed), so a run resumed on another
    number of GPUs or envs keeps its earlier steps."""
    rows = []  # (first iteration, env steps per iteration) of each segment
    for k, d in enumerate(segments):
        config = json.loads((d / "run_config.json").read_text())
        agent = config.get("agent") or config["train"]  # "train": runs before dexrep-warp 0.2
        ranks = (config.get("distributed") or {}).get("world_size", 1)
        resumed = config.get("resumed_from")
        # the oldest segment counts from iteration 0 (also when the run it continued is gone)
        first = resumed["iteration"] + 1 if k > 0 and resumed.get("iteration") is not None else 0
        rows.append((first, ranks * config["env"]["num_envs"] * agent["num_steps_per_env"]))

    def env_steps(iteration: int) -> int:
        ends = [first for first, _ in rows[1:]] + [iteration + 1]
        return sum(per * max(0, min(iteration + 1, end) - first) for (first, per), end in zip(rows, ends))

    return env_steps


def read_run(log_dir: Path, x: str = "env_steps") -> tuple[dict[str, tuple[list[float], list[float]]], list[float]]:
    """({label: (xs, values)} for the TAGS present in a run's event files, xs where it was resumed).

    x is "env_steps" or "minutes": training wall-clock, each resumed segment timed from its first logged iteration
    (so the env build and the gaps between sessions are left out) and the segments joined end to end.

    A resumed run writes a new event file; where it begins is marked on the plot, since the episode statistics dip
    there for about 150 iterations: the first episodes to end are the ones cut short by the random start of each
    env's episode or by a fall."""
    if x not in ("env_steps", "minutes"):
        raise ValueError(f"x={x!r}: use 'env_steps' or 'minutes'")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    if not (log_dir / "run_config.json").is_file():
        raise ValueError(f"{log_dir}: not a run folder (no run_config.json)")
    env_steps = segment_env_steps(run_segments(log_dir))
    points: dict[str, dict[int, float]] = {}
    wall: dict[int, float] = {}  # iteration -> seconds of training (segments joined) when it was logged
    starts = []
    trained_s = 0.0  # in the segments before this event file
    # events.out.tfevents.<unix time>.<host>...: in the order they were written
    files = [f for d in run_segments(log_dir) for f in d.glob("events.out.tfevents.*")]
    for f in sorted(files, key=lambda f: int(f.name.split(".")[3])):
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        steps, times = [], {}
        present = acc.Tags().get("scalars", [])
        for label, tags in TAGS.items():
            tag = next((t for t in tags if t in present), None)
            if tag is not None:
                for e in acc.Scalars(tag):
                    points.setdefault(label, {})[e.step] = e.value
                    steps.append(e.step)
                    times[e.step] = e.wall_time
        if steps:
            starts.append(min(steps))
            t0 = times[min(times)]
            wall |= {i: trained_s + t - t0 for i, t in times.items()}
            trained_s = max(wall.values())

    def to_x(iteration: int) -> float:
        return float(env_steps(iteration)) if x == "env_steps" else wall[iteration] / 60.0

    curves = {label: ([to_x(i) for i in sorted(v)], [v[i] for i in sorted(v)]) for label, v in points.items()}
    return curves, [to_x(i) for i in starts[1:]]


def table_at(runs: dict[str, dict], budgets: list[float], x: str, window: int = 50) -> str:
    """Markdown: per run and budget, each curve's mean over the last `window` logged points up to the budget."""
    unit = "M env-steps" if x == "env_steps" else "min"
    scale = 1e6 if x == "env_steps" else 1.0
    labels = list(TAGS)
    lines = [f"| run | at ({unit}) | " + " | ".join(labels) + " |", "|---|---:|" + "---:|" * len(labels)]
    for name, curves in runs.items():
        for b in budgets:
            cells = []
            limit = b * scale * (1 + 1e-9)  # round-off: a budget of exactly N iterations takes the Nth
            for label in labels:
                xs, values = curves.get(label, ([], []))
                upto = [v for xv, v in zip(xs, values) if xv <= limit][-window:]
                reached = bool(xs) and xs[-1] * (1 + 1e-9) >= b * scale
                cells.append(f"{sum(upto) / len(upto):.3f}" if upto and reached else "–")
            lines.append(f"| {name} | {b:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    return checked_main("plot_curves.py", plot, argv)


def plot(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("log_dirs", nargs="+")
    ap.add_argument("--out", default="curves.png")
    ap.add_argument(
        "--x",
        choices=("env_steps", "minutes"),
        default="env_steps",
        help="x axis: env steps, or minutes of training (wall-clock, resumed segments joined)",
    )
    ap.add_argument(
        "--max_x", type=float, default=None, help="plot up to this many env steps or minutes (equal budgets)"
    )
    ap.add_argument(
        "--at",
        default=None,
        help="also print a table at these budgets, comma-separated: millions of env steps, or minutes",
    )
    ap.add_argument(
        "--reference",
        default=None,
        help=f"draw a published curve beside the runs (env steps only): {', '.join(sorted(REFERENCES))}",
    )
    args = ap.parse_args(argv)
    if args.max_x is not None and not args.max_x > 0:  # also nan
        raise ValueError(f"--max_x {args.max_x:g}: give a positive number of env steps or minutes")
    check_reference(args.reference, args.x)
    budgets = cli.number_list("--at", args.at) if args.at else []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, (len(TAGS) + 1) // 2, figsize=(18, 8))
    axes = axes.ravel()
    dirs = [Path(d).resolve() for d in args.log_dirs]
    missing = [str(d) for d in dirs if not (d / "run_config.json").is_file()]
    if missing:
        raise ValueError(f"{', '.join(missing)}: not a run folder (no run_config.json)")
    names = [d.name for d in dirs]
    tables = {}
    for d in dirs:
        # runs of one name from different folders keep the parent
        label_of_run = d.name if names.count(d.name) == 1 else f"{d.parent.name}/{d.name}"
        curves, resumed_at = read_run(d, args.x)
        tables[label_of_run] = curves
        if args.max_x is not None:
            resumed_at = [x for x in resumed_at if x <= args.max_x]
        for ax, label in zip(axes, TAGS):
            if label in curves:
                xs, values = curves[label]
                n = len(xs) if args.max_x is None else sum(x <= args.max_x for x in xs)
                (line,) = ax.plot(xs[:n], values[:n], label=label_of_run)
                for i, x in enumerate(resumed_at):
                    ax.axvline(
                        x, color=line.get_color(), ls=":", lw=1, label=f"{label_of_run} resumed" if i == 0 else None
                    )
    if args.reference is not None:
        draw_reference(axes[list(TAGS).index(REFERENCES[args.reference]["panel"])], args.reference, args.max_x)
    for ax, label in zip(axes, TAGS):
        ax.set_xlabel("env steps" if args.x == "env_steps" else "minutes of training")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend()
        else:  # e.g. the goal-reached rate in runs logged before it was
            ax.text(0.5, 0.5, f"not in these runs' logs ({TAGS[label][0]})", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")
    if budgets:
        print(table_at(tables, budgets, args.x))
        if args.reference is not None:
            print(reference_row(args.reference, budgets))


if __name__ == "__main__":
    main()
