"""The Docker image cannot drift from the package: stage exactly what ``docker/Dockerfile`` copies,
build and install the wheel from there as its stages do, and check the app is served.

No Docker engine runs here, so the Dockerfile is read: its stages, WORKDIRs and COPY lines (from
the build context, and between stages) are replayed into folders; the RUN lines are checked to
be the wheel build and the wheel install this replay stands for.
"""

from __future__ import annotations

import json
import shlex
import shutil
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from .install_helpers import build_wheel, fresh_venv_with, serve_and_check

REPO = Path(__file__).resolve().parents[2]
DOCKERFILE = REPO / "docker" / "Dockerfile"


@dataclass
class Stage:
    name: str
    workdir: PurePosixPath = PurePosixPath("/")
    copies: list[tuple[str | None, list[str], str]] = field(default_factory=list)  # (from stage, sources, dest)
    runs: list[str] = field(default_factory=list)
    user: str | None = None


def instructions(text: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    out: list[tuple[str, str]] = []
    pending = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not pending and (not line or line.startswith("#")):
            continue
        if line.endswith("\\"):
            pending += line[:-1].rstrip() + " "
            continue
        line, pending = pending + line, ""
        word, _, rest = line.partition(" ")
        out.append((word.upper(), rest.strip()))
    return out


def parse_dockerfile(text: str) -> list[Stage]:
    stages: list[Stage] = []
    for word, rest in instructions(text):
        if word == "FROM":
            parts = rest.split()
            name = parts[2] if len(parts) >= 3 and parts[1].upper() == "AS" else str(len(stages))
            stages.append(Stage(name))
            continue
        stage = stages[-1]
        if word == "WORKDIR":
            stage.workdir = stage.workdir / rest
        elif word == "COPY":
            args = json.loads(rest) if rest.startswith("[") else shlex.split(rest)
            source_stage = None
            while args and args[0].startswith("--"):
                flag = args.pop(0)
                if flag.startswith("--from="):
                    source_stage = flag.split("=", 1)[1]
            *sources, dest = args
            stage.copies.append((source_stage, sources, dest))
        elif word == "RUN":
            stage.runs.append(rest)
        elif word == "USER":
            stage.user = rest
    return stages


def in_root(root: Path, stage: Stage, path: str) -> Path:
    """A path of the stage's filesystem (absolute, or relative to its WORKDIR) under root."""
    p = PurePosixPath(path)
    absolute = p if p.is_absolute() else stage.workdir / p
    return root / str(absolute).lstrip("/")


def replay_copy(src: Path, dest: Path, dest_is_dir: bool) -> None:
    """COPY semantics: a directory's contents go into dest; a file goes to dest, or into it."""
    assert src.exists(), f"the Dockerfile copies {src}, which does not exist"
    if src.is_dir():
        shutil.copytree(src, dest, dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
    else:
        target = dest / src.name if dest_is_dir else dest
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, target)


def test_a_wheel_built_from_exactly_what_the_dockerfile_copies_serves_the_app(tmp_path: Path) -> None:
    stages = parse_dockerfile(DOCKERFILE.read_text())
    assert len(stages) >= 2, "the image is built in stages: a wheel, then its install"
    build = next((s for s in stages if any("pip wheel" in r for r in s.runs)), None)
    assert build is not None, "no stage builds a wheel (RUN pip wheel ...)"
    final = stages[-1]
    assert any("pip install" in r and ".whl" in r for r in final.runs), "the final stage does not install a wheel"
    assert not any(s for _, s, _ in final.copies if "pyproject.toml" in s or "rover_agent" in s), \
        "the final stage copies the source tree instead of installing the wheel"
    assert final.user not in (None, "root", "0"), "the image must not run as root"

    roots = {s.name: tmp_path / f"stage-{s.name}" for s in stages}
    for stage in (build, final):
        for from_stage, sources, dest in stage.copies:
            if from_stage is not None:
                continue  # between stages: only the wheel, replayed below
            dest_is_dir = dest.endswith("/") or dest in (".", "./") or len(sources) > 1
            for src in sources:
                replay_copy(REPO / src, in_root(roots[stage.name], stage, dest), dest_is_dir)

    # The build stage's RUN: `pip wheel ... .` in its WORKDIR.
    wheel = build_wheel(in_root(roots[build.name], build, "."), tmp_path / "wheels")
    # The final stage's RUN: `pip install <the wheel>`, outside any source folder.
    bin_dir = fresh_venv_with(wheel, tmp_path / "image-venv")
    workdir = in_root(roots[final.name], final, ".")
    workdir.mkdir(parents=True, exist_ok=True)
    assert not (workdir / "rover_agent").exists() and not (workdir / "pyproject.toml").exists()
    fetched = serve_and_check(bin_dir, workdir)
    assert "/js/main.js" in fetched and "/style.css" in fetched


def test_the_dockerfile_parser_understands_the_forms_it_meets() -> None:
    stages = parse_dockerfile(
        "FROM a AS one\nWORKDIR /src\nCOPY x y ./\nRUN pip wheel \\\n  -w /w .\n"
        "# a comment\nFROM b\nWORKDIR /opt\nWORKDIR app\nCOPY --from=one --chown=1:1 /w /tmp/w\n"
        'COPY ["s p", "d/"]\nUSER rover\n'
    )
    one, two = stages
    assert (one.name, str(one.workdir), one.copies, one.runs) == ("one", "/src", [(None, ["x", "y"], "./")], ["pip wheel -w /w ."])
    assert (two.name, str(two.workdir), two.user) == ("1", "/opt/app", "rover")
    assert two.copies == [("one", ["/w"], "/tmp/w"), (None, ["s p"], "d/")]
