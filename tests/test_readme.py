"""The README's commands, as written (with a few updates instead of a few hundred, on the
synthetic world): the first command trains and prints paths that exist, the commands that take
the printed run folder run on it, and the notebook snippet evaluates the trained agent."""

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()
# a few small updates instead of the synthetic world's 300 (the commands' own options otherwise)
TINY = ["iterations=2", "batch_size=4", "agent.params.hidden=32", "agent.params.projection=32",
        "subinstr_module.hidden=32", "progress=false", "tensorboard=false"]


def code_blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def commands() -> list[str]:
    """Every command line of the README's bash blocks, comments removed."""
    lines = [line.split("  #")[0].strip() for block in code_blocks("bash") for line in block.splitlines()]
    return [line for line in lines if line and not line.startswith("#")]


def _run(argv, cwd, timeout=600):
    env = {**os.environ, "FGR2R_DATA": str(cwd / "no-data-here"), "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, *argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.strip().splitlines()


def _python_m(command: str) -> list[str]:
    words = shlex.split(command)
    assert words[:2] == ["python", "-m"], command
    return words[1:]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """The first command's training part, run as written (plus TINY) in an empty folder."""
    first = code_blocks("bash")[0].splitlines()[0]
    train = first.split("&&")[-1].strip()
    assert train == "python -m fgr2r.train agent=selfmonitor subinstr=true"
    cwd = tmp_path_factory.mktemp("user")
    return cwd, _run(_python_m(train) + TINY, cwd)


def test_the_first_command_ends_by_printing_its_run_folder_and_checkpoints_which_exist(trained):
    cwd, out = trained
    folder, best, last = out[-3:]
    assert folder.startswith("run folder: ") and best.startswith("best checkpoint (val_unseen SR ")
    assert last.startswith("last checkpoint (iteration 2): ")
    run = folder.split(": ", 1)[1]
    for line in (best, last):
        assert (cwd / line.split("): ", 1)[1]).is_file()
    assert (cwd / run / "metrics.jsonl").is_file() and (cwd / run / "config.yaml").is_file()
    # the README's sample of these lines is the real folder name, up to the start time
    sample = code_blocks("text")[0].splitlines()
    stamp = re.compile(r"\d{8}-\d{6}")
    assert stamp.sub("T", sample[0]) == stamp.sub("T", folder)
    assert stamp.sub("T", sample[2].split("): ")[1]) == stamp.sub("T", last.split("): ")[1])
    assert sample[1].endswith("/checkpoints/best_val_unseen_sr.pt") and best.endswith("/checkpoints/best_val_unseen_sr.pt")


def _run_dir(trained):
    return trained[1][-3].split(": ", 1)[1]


def test_the_readme_s_evaluation_command_runs_on_the_printed_run_folder_and_says_where_it_wrote(trained):
    cwd, _ = trained
    command = next(c for c in commands() if c.startswith("python -m fgr2r.eval ckpt=RUN_DIR/"))
    out = _run(_python_m(command.replace("RUN_DIR", _run_dir(trained))) + ["progress=false"], cwd)
    assert out[-1].startswith("wrote ")
    folder, files = out[-1][len("wrote "):].split(": ")
    assert files.split(", ") == ["metrics_val_unseen.json", "steps_val_unseen.json", "trajectories_val_unseen.json"]
    assert all((cwd / folder / name).is_file() for name in files.split(", "))


def test_the_readme_s_score_command_scores_the_run_on_its_own_world(trained):
    cwd, _ = trained
    command = next(c for c in commands() if c.startswith("python -m fgr2r.score RUN_DIR"))
    out = _run(_python_m(command.replace("RUN_DIR", _run_dir(trained))) + ["--json"], cwd)
    scored = json.loads(out[-1])
    run = cwd / _run_dir(trained)
    # the run's own evaluation at its best iteration, as training wrote it
    best = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if "val_unseen/sr" in line]
    first_best = max(best, key=lambda r: r["val_unseen/sr"])  # max keeps the first of equals, as selection does
    logged = json.loads((run / "eval" / f"iter{first_best['iteration']:06d}" / "metrics_val_unseen.json").read_text())
    assert scored["n"] > 100 and scored["sr"] == pytest.approx(logged["sr"]) and scored["ndtw"] == pytest.approx(logged["ndtw"])


def test_the_notebook_snippet_evaluates_the_trained_agent(tmp_path, monkeypatch):
    snippet = code_blocks("python")[0]
    assert '"iterations=200"' in snippet
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("FGR2R_DATA", str(tmp_path / "no-data-here"))
    scope = {}
    exec(snippet.replace('"iterations=200"', ", ".join(f'"{o}"' for o in TINY)), scope)  # noqa: S102
    summary, result, results = scope["summary"], scope["result"], scope["results"]
    best = summary["best"]["iteration"]
    logged = json.loads((Path(summary["run_dir"]) / "eval" / f"iter{best:06d}" / "metrics_val_unseen.json").read_text())
    assert result.metrics == pytest.approx(results["val_unseen"].metrics)
    assert {k: result.metrics[k] for k in logged if k in result.metrics} == pytest.approx(
        {k: v for k, v in logged.items() if k in result.metrics})


def test_code_and_configs_cite_no_path_outside_the_repository():
    import fgr2r

    root = Path(fgr2r.__file__).resolve().parents[1]
    files = [p for d in ("fgr2r", "scripts", "benchmarks") for p in (root / d).rglob("*")
             if p.suffix in (".py", ".yaml", ".sh")]
    assert len(files) > 50
    citing = [str(p.relative_to(root)) for p in files if "shared/docs" in p.read_text()]
    assert citing == []
