"""``--help`` of the Hydra commands: the schema's options, each agent's documented values and the README's examples."""

import subprocess
import sys
from pathlib import Path

from fgr2r.conf.help import EVAL_EXAMPLES, TRAIN_EXAMPLES, documented_options

README = Path(__file__).resolve().parents[1] / "README.md"


def test_each_key_of_a_config_file_is_one_documented_line_with_its_section_dotted(tmp_path):
    path = tmp_path / "x.yaml"
    path.write_text("# a config\ndefaults:\n  - a: b\nlr: 0.1    # step size\n                  # (per update)\n"
                    "opt:   # the optimiser\n  name: adam\n  beta: 0.9  # momentum\nhydra:\n  run:\n    dir: .\n")
    assert documented_options(path, "agent.") == [
        f"{'agent.lr=0.1':<34} step size (per update)",
        f"{'agent.opt.*':<34} the optimiser",
        "agent.opt.name=adam",
        f"{'agent.opt.beta=0.9':<34} momentum",
    ]


def _help(module, *args):
    done = subprocess.run([sys.executable, "-m", module, *args, "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_train_help_lists_the_documented_options_and_the_examples():
    out = _help("fgr2r.train")
    assert "Powered by Hydra" not in out and "== Config ==" not in out  # not Hydra's banner and dump
    assert all(example in out for example in TRAIN_EXAMPLES)
    lines = [line.strip() for line in out.splitlines()]
    assert any(line.startswith("resume=false") and "auto:" in line for line in lines)
    assert any(line.startswith("data.synthetic_iterations=300") for line in lines)
    assert any(line.startswith("agent.params.progress_monitor=true") for line in lines)  # the default agent's


def test_train_help_shows_the_named_agent_s_options():
    out = _help("fgr2r.train", "agent=envdrop")
    assert "options of agent=envdrop" in out and "agent.name=envdrop" in out


def test_eval_help_lists_its_options():
    out = _help("fgr2r.eval")
    assert all(example in out for example in EVAL_EXAMPLES)
    assert any(line.strip().startswith("oracle_shift=false") for line in out.splitlines())


def test_the_help_examples_are_the_readme_s_commands():
    readme = README.read_text()
    assert [e for e in (*TRAIN_EXAMPLES, *EVAL_EXAMPLES) if e not in readme] == []


def test_each_command_s_description_is_its_docstring_s_whole_first_paragraph(capsys):
    import importlib

    import pytest

    for name in ("analyze", "convert", "curves", "doctor", "export", "plot", "r4r", "results", "score"):
        module = importlib.import_module(f"fgr2r.{name}")
        with pytest.raises(SystemExit):
            module.main(["--help"])
        out = " ".join(capsys.readouterr().out.split())
        first = " ".join(module.__doc__.split("\n\n")[0].split())
        assert first in out, name
        assert first.endswith("."), name
