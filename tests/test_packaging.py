"""The package as users get it: a wheel installed elsewhere runs the demo from an empty folder."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _listed_packages() -> list[str]:
    text = (ROOT / "pyproject.toml").read_text()
    block = re.search(r"^packages = \[(.*?)\]", text, flags=re.S | re.M).group(1)
    return re.findall(r'"([^"]+)"', block)


def test_the_listed_packages_are_every_package_in_the_tree():
    from setuptools import find_packages

    found = set(find_packages(str(ROOT), include=["stlie*", "robots*", "sim*"]))
    assert set(_listed_packages()) == found | {"stlie.configs"}, "update [tool.setuptools] packages in pyproject.toml"


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_built_wheel_runs_the_demo_from_an_empty_folder(tmp_path):
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", str(ROOT), "-w", str(dist)],
                   check=True, timeout=300)
    wheel = next(dist.glob("stlie_teleop-*.whl"))
    import zipfile

    names = zipfile.ZipFile(wheel).namelist()
    for needed in ("stlie/configs/robots/sim.yaml", "stlie/configs/models/arm_dctmlp.yaml", "stlie/checkpoints/arm_dctmlp.pt",
                   "robots/descriptions/ur5e.xml"):
        assert needed in names, needed
    # A fresh environment with only the wheel of this project; its dependencies come from this
    # test environment's site-packages by a .pth line (not processed as a site dir, so the
    # editable install of the checkout is not visible). `.ci/run` also installs it from the registries.
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], capture_output=True, text=True,
                          check=True).stdout.strip()
    (Path(site) / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True, timeout=300)
    empty = tmp_path / "empty"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("STLIE_CONFIG_DIR", "PYTHONPATH")}
    where = subprocess.run([str(py), "-c", "import stlie, stlie.config as c; print(stlie.__file__); print(c.CONFIG_DIR)"], cwd=empty, env=env,
                           capture_output=True, text=True, check=True).stdout.split()
    assert all(str(venv) in w for w in where), where  # the wheel's code and configs, not the checkout's
    run = subprocess.run([str(venv / "bin" / "teleop"), "run", "--robot", "sim", "--duration", "10", "--json", "summary.json"], cwd=empty,
                         env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode in (0, 1), run.stderr[-2000:]
    import json

    summary = json.loads((empty / "summary.json").read_text())
    assert summary["robot"] == "sim" and summary["compensated"]["tracking_ticks"] > 0
    overloaded = any("too loaded" in p for p in summary["problems"])
    assert run.returncode == 0 or overloaded, summary["problems"]  # only an overloaded machine may fail the real-time run
