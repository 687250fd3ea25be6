"""What users install is what we test: the wheel, installed in a fresh environment, serves the app.

See ``install_helpers`` for how the environment is made offline and why that is faithful.
"""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

from .install_helpers import build_wheel, fresh_venv_with, serve_and_check

REPO = Path(__file__).resolve().parents[2]
NOT_SOURCE = (".venv", ".git", "out", "artifacts", ".pytest_cache", "build", "dist", "*.egg-info", "__pycache__")


def test_the_wheel_installed_in_a_fresh_venv_serves_the_app_from_an_unrelated_folder(tmp_path: Path) -> None:
    # Build from a copy: setuptools writes build/ and *.egg-info into the folder it builds.
    source = tmp_path / "source"
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(*NOT_SOURCE))
    wheel = build_wheel(source, tmp_path / "dist")

    names = zipfile.ZipFile(wheel).namelist()
    assert "rover_agent/web/index.html" in names and "rover_agent/web/style.css" in names
    assert any(n.startswith("rover_agent/web/js/") and n.endswith(".js") for n in names)
    assert not any(n.startswith(("tests/", "web/")) for n in names), "the wheel carries files outside the package"

    bin_dir = fresh_venv_with(wheel, tmp_path / "venv")
    elsewhere = tmp_path / "somewhere-else"
    elsewhere.mkdir()
    shutil.rmtree(source)  # nothing of the source may be needed any more
    fetched = serve_and_check(bin_dir, elsewhere)
    assert "/js/main.js" in fetched and "/style.css" in fetched
    # Every module the app loads came from the wheel.
    shipped = {"/" + n.removeprefix("rover_agent/web/") for n in names if n.startswith("rover_agent/web/")}
    assert set(fetched) - {"/"} <= shipped
