"""The README's two set-up commands: the first runs the bundled model on the shipped pair,
the second is what `.ci/run` runs."""

import re
import shlex
from pathlib import Path

from click.testing import CliRunner

from emr_infer.cli import main

ROOT = Path(__file__).resolve().parents[1]


def setup_commands() -> list[str]:
    """The bash blocks of the README's set-up section, in order."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Set-up: two commands", 1)[1].split("\n## ", 1)[0]
    return [block.strip() for block in re.findall(r"```bash\n(.*?)```", section, re.S)]


def test_there_are_exactly_two_setup_commands():
    commands = setup_commands()
    assert len(commands) == 2 and all("\n" not in c for c in commands)


def test_the_test_command_is_what_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text()
    install, pytest_part = setup_commands()[1].split(" && ")
    assert install.replace("pip install", "python3 -m pip install -q") in ci
    assert pytest_part.replace("python -m", "python3 -m").replace(" -q", "") in ci.replace(" -q", "")


def test_the_main_job_runs_the_bundled_model_on_the_shipped_pair(tmp_path, monkeypatch):
    install, job = setup_commands()[0].split(" && ")
    assert install == "pip install -e ."
    args = shlex.split(job)
    assert args[:2] == ["emr", "infer"] and "--model" not in args
    args[args.index("-o") + 1] = str(tmp_path / "out")
    monkeypatch.chdir(ROOT)
    result = CliRunner().invoke(main, args[1:])
    assert result.exit_code == 0, result.output
    out = tmp_path / "out"
    for name in ("depth1.npy", "scene_flow.npy", "twist_field.npy", "rigidity.npy", "flow.png", "disp_0.png",
                 "flow_color.png", "depth1_color.png", "ego_motion.json", "emr_result.json"):
        assert (out / name).is_file(), name
