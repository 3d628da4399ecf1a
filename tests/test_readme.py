"""The README's test command is what CI runs."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _code_blocks(text: str) -> list[str]:
    return [b.strip() for b in re.findall(r"```\n(.*?)```", text, flags=re.S)]


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci/run").read_text()
    test_cmds = [b for b in _code_blocks(readme) if "pytest" in b]
    assert len(test_cmds) == 1, "the README should show exactly one test command"
    # CI creates its own venv; the install-and-test part must be identical.
    tail = test_cmds[0].split("&&", 2)[-1].strip()
    assert tail in ci, f"CI does not run the README's test command: {tail!r}"


def test_teleop_version(capsys):
    from stlie import __version__
    from stlie.cli import main

    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert __version__ in capsys.readouterr().out


def test_cli_errors_name_the_problem_and_exit_2(capsys, tmp_path):
    from stlie.cli import main

    assert main(["run", "--robot", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown robot 'nope'" in err and "sim" in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nsteps: [1\n")
    assert main(["train", str(bad)]) == 2
    assert "not valid YAML" in capsys.readouterr().err
    assert main(["run", "--source", str(tmp_path / "missing.npz")]) == 2
    assert "does not exist" in capsys.readouterr().err
