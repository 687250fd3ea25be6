"""Build a wheel, install it as a user would (not editable) in a fresh virtual environment, start
``rover-agent run`` from an unrelated folder and check what it serves.

Offline on purpose. The fresh environment is made with ``python -m venv`` (pip comes from the
interpreter's own bundled copy) and the wheel goes in with ``pip install --no-deps --no-index``;
its dependencies are not downloaded again but reached through one ``.pth`` line naming the
project environment's site-packages. That keeps the test independent of any package index
(none is needed, none is asked) and quick, and still tests the part that differs between a
source checkout and an install: only what the wheel carries is in the fresh environment, where
``rover_agent`` is imported from. A line in a ``.pth`` file adds a directory to ``sys.path``
without running the ``.pth`` files inside it, so the project's editable hook (which would map
``rover_agent`` back to the checkout) stays inert, and the fresh environment's own
site-packages comes first. The wheel is built with ``--no-build-isolation`` for the same reason:
the build backend (setuptools and wheel, in the test extras) is already in the project
environment, so nothing is fetched.
"""

from __future__ import annotations

import html.parser
import os
import re
import secrets
import shutil
import socket
import subprocess
import sys
import sysconfig
import time
import urllib.parse
from pathlib import Path

import httpx

BUILD_TIMEOUT_S = 120


def run(cmd: list[str], cwd: Path, timeout: float = BUILD_TIMEOUT_S, env: dict[str, str] | None = None) -> str:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    if proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
    return proc.stdout


def user_env() -> dict[str, str]:
    """This environment without anything pointing at the checkout or configuring a rover."""
    drop = ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "PYTHONSTARTUP")
    env = {k: v for k, v in os.environ.items() if k not in drop and not k.startswith("ROVER_AGENT_")}
    env["PYTHONUNBUFFERED"] = "1"
    env["PIP_NO_INPUT"] = "1"
    return env


def build_wheel(source: Path, out: Path) -> Path:
    """``pip wheel`` of a source folder (built in place there, so pass a copy); the wheel's path."""
    out.mkdir(parents=True, exist_ok=True)
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
         "--disable-pip-version-check", "-w", str(out), str(source)], cwd=source, env=user_env())
    wheels = sorted(out.glob("rover_agent-*.whl"))
    assert len(wheels) == 1, f"expected one rover_agent wheel in {out}, found {wheels}"
    return wheels[0]


def fresh_venv_with(wheel: Path, where: Path) -> Path:
    """A new virtual environment with the wheel installed (not editable); its ``bin`` folder."""
    run([sys.executable, "-m", "venv", str(where)], cwd=where.parent, env=user_env())
    py = where / "bin" / "python"
    purelib = Path(run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                       cwd=where.parent, env=user_env()).strip())
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (purelib / "zz_project_dependencies.pth").write_text("".join(f"{d}\n" for d in sorted(deps)))
    run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "--disable-pip-version-check", str(wheel)],
        cwd=where.parent, env=user_env())
    return where / "bin"


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Refs(html.parser.HTMLParser):
    """Scripts and stylesheets a page references."""

    def __init__(self) -> None:
        super().__init__()
        self.scripts: list[str] = []
        self.styles: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if tag == "script" and a.get("src"):
            self.scripts.append(a["src"])
        if tag == "link" and "stylesheet" in a.get("rel", "").split() and a.get("href"):
            self.styles.append(a["href"])


_IMPORT = re.compile(r"""(?:\bimport\s*(?:[\w*{}\s,]+\s*from\s*)?|\bimport\s*\(\s*)["']([^"']+)["']""")


def _local(base: str, ref: str) -> str | None:
    """The path of a same-origin reference, or None for another origin."""
    url = urllib.parse.urljoin(base, ref)
    parts = urllib.parse.urlsplit(url)
    return None if parts.scheme or parts.netloc else parts.path


def check_app(base_url: str) -> list[str]:
    """GET / and every script and stylesheet it references, following JS module imports;
    asserts each answers 200 and returns the paths fetched."""
    with httpx.Client(base_url=base_url, timeout=10, follow_redirects=False) as http:
        page = http.get("/")
        assert page.status_code == 200, f"GET / -> {page.status_code} {page.headers.get('location', '')}"
        assert page.headers["content-type"].startswith("text/html")
        refs = _Refs()
        refs.feed(page.text)
        assert refs.scripts and refs.styles, "index.html references no script or no stylesheet"
        fetched: list[str] = ["/"]
        queue = [p for p in (_local("/", r) for r in refs.scripts + refs.styles) if p]
        seen: set[str] = set()
        while queue:
            path = queue.pop(0)
            if path in seen:
                continue
            seen.add(path)
            r = http.get(path)
            assert r.status_code == 200, f"GET {path} -> {r.status_code}"
            fetched.append(path)
            if path.endswith(".js"):
                for spec in _IMPORT.findall(r.text):
                    if spec.startswith((".", "/")):
                        local = _local(path, spec)
                        if local:
                            queue.append(local)
        return fetched


def serve_and_check(bin_dir: Path, workdir: Path) -> list[str]:
    """Start ``rover-agent run`` (sim driver, loopback, a free port, a temp state dir) from
    ``workdir`` with the installed console script; check the app; stop it. Paths fetched."""
    py = bin_dir / "python"
    where = run([str(py), "-c", "import rover_agent; print(rover_agent.__file__)"], cwd=workdir, env=user_env()).strip()
    assert Path(where).is_relative_to(bin_dir.parent), f"rover_agent imported from {where}, not the fresh install"
    port = free_tcp_port()
    state = workdir / "state"
    argv = [str(bin_dir / "rover-agent"), "run", "--driver", "sim", "--id", "install-check",
            "--http-host", "127.0.0.1", "--http-port", str(port), "--state-dir", str(state),
            "--gossip-group", f"239.255.{secrets.randbelow(250) + 1}.{secrets.randbelow(250) + 1}",
            "--gossip-port", str(20000 + secrets.randbelow(30000)), "--gossip-interface", "127.0.0.1",
            "--swarm-key", secrets.token_hex(32)]
    log_path = workdir / "daemon.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(argv, cwd=workdir, stdout=log, stderr=subprocess.STDOUT, env=user_env())
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"rover-agent run exited {proc.returncode}:\n{log_path.read_text()[-3000:]}")
            try:
                if httpx.get(base + "/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise AssertionError(f"no /healthz within 60 s:\n{log_path.read_text()[-3000:]}")
            time.sleep(0.2)
        return check_app(base)
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)


def copy_tree(src: Path, dst: Path) -> None:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build"),
                    dirs_exist_ok=True)
