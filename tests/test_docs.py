"""The README's commands are the ones CI runs."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    command = next(line for line in ci.splitlines() if "pytest" in line and not line.startswith("#"))
    assert command in readme, f"README lacks the test command CI runs: {command}"


def test_results_json_records_every_evaluated_run_with_what_reproduces_it():
    import json

    results = json.loads((ROOT / "docs" / "results.json").read_text())
    fields = {"task", "obs", "seed", "preset", "object_scale", "rotation_sampling", "env_steps", "minutes", "card",
              "commit", "eval"}  # fmt: skip
    assert results["runs"], "no evaluated run"
    for run in results["runs"]:
        assert fields <= set(run), sorted(fields - set(run))
        for split in ("seen", "unseen"):
            ev = run["eval"][split]
            assert 0.0 <= ev["goal_reached_rate"] <= 1.0 and ev["episodes"] >= 100
