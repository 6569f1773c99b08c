"""What ``pip install .`` (not ``-e``) installs: every package and the bundled TOML sets, so that
``load_robot("experiment")`` works from the installed copy alone. Built offline from the tree
(no build isolation: the test extras install setuptools), unpacked, and imported from there."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("control_core", "drivers", "app")


def test_the_wheel_holds_every_module_and_asset_and_runs_from_its_own_copy(tmp_path):
    # from a copy: setuptools reuses a tree's build/ folder, which may hold what it no longer does
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(
        ".*", "build", "dist", "*.egg-info", "__pycache__", "runs", "out", "*.rrd"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "--quiet", "-w", str(tmp_path), str(source)], check=True, timeout=600,
                   capture_output=True)
    (wheel,) = tmp_path.glob("tdcr_console-*.whl")
    held = set(zipfile.ZipFile(wheel).namelist())
    wanted = {path.relative_to(ROOT).as_posix()
              for folder in (*PACKAGES, "assets")
              for path in (ROOT / folder).rglob("*")
              if path.suffix in (".py", ".toml") and "__pycache__" not in path.parts}
    assert wanted and not wanted - held, sorted(wanted - held)
    unpacked = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(unpacked)
    probe = ("import control_core, app.cli; from control_core import load_robot; "
             "from control_core.config import assets_dir; "
             "print(control_core.__file__, assets_dir(), load_robot('experiment').name)")
    out = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, check=True, timeout=300,
                         capture_output=True, text=True,
                         env={"PYTHONPATH": str(unpacked), "PATH": "/usr/bin:/bin"}).stdout
    module, assets, name = out.split()
    assert Path(module).is_relative_to(unpacked) and Path(assets).is_relative_to(unpacked), out
    assert name == "experiment"
