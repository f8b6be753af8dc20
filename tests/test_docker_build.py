"""The container build: Dockerfile, docker/ scripts, the pinned lock; and the built image if present.

The static checks always run. The image checks (marked ``docker``, run by ``.ci/run`` when a
Docker engine answers) build ``quadcascade:latest`` with ``docker/build.sh`` first;
``QUADCASCADE_IMAGE`` names an existing image to check instead.
"""

from __future__ import annotations

import fnmatch
import os
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
DOCKERFILE = ROOT / "Dockerfile"
LOCK = ROOT / "docker" / "requirements.lock"
SCRIPTS = [ROOT / "docker" / n for n in ("build-base-image.sh", "make-wheelhouse.sh", "build.sh")]
IMAGE = os.environ.get("QUADCASCADE_IMAGE", "quadcascade:latest")


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _lock() -> dict[str, str]:
    pins: dict[str, str] = {}
    for line in LOCK.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, version = line.partition("==")
            assert sep, f"not name==version: {line!r}"
            pins[canonicalize_name(name)] = version.strip()
    return pins


def _instructions() -> list[str]:
    """Dockerfile instructions with continuation lines joined, comments dropped."""
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    return [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]


def test_dockerfile_base_image_arg_defaults_to_python_slim():
    ins = _instructions()
    assert ins[0] == "ARG BASE_IMAGE=python:3.11-slim-bookworm"
    froms = [i for i in ins if i.upper().startswith("FROM ")]
    assert froms[0].startswith("FROM ${BASE_IMAGE}")
    assert froms[-1] == "FROM ${BASE_IMAGE}"


def test_dockerfile_uses_no_buildkit_only_syntax():
    """docker-compose 1.29 and a docker CLI without buildx build with the legacy builder."""
    text = DOCKERFILE.read_text()
    assert not re.search(r"^#\s*syntax\s*=", text, re.M)
    for ins in _instructions():
        assert not re.match(r"(RUN|COPY|ADD)\s+.*--(mount|link|chmod|parents|exclude)\b", ins), ins
        assert "<<" not in ins, f"heredoc needs BuildKit: {ins}"


def test_dependencies_are_installed_before_the_source_is_copied():
    ins = _instructions()
    copy_src = next(i for i, s in enumerate(ins) if re.match(r"COPY\s+\.\s", s))
    install = next(i for i, s in enumerate(ins) if "requirements.lock" in s and s.startswith("RUN"))
    assert install < copy_src
    assert "ENV" in " ".join(ins) and "MPLBACKEND=Agg" in " ".join(ins)
    assert any(re.match(r"USER\s+(?!root\b|0\b)", s) for s in ins), "runs as a non-root user"


def test_lock_pins_every_dependency_within_pyproject_bounds():
    pins = _lock()
    data = _pyproject()
    reqs = data["project"]["dependencies"] + data["build-system"]["requires"]
    for spec in reqs:
        req = Requirement(spec)
        name = canonicalize_name(req.name)
        assert name in pins, f"{name} missing from {LOCK.name}: run docker/make-wheelhouse.sh --update-lock"
        assert req.specifier.contains(pins[name], prereleases=True), f"{name}=={pins[name]} vs {req}"


def _dockerignore() -> list[str]:
    lines = (ROOT / ".dockerignore").read_text().splitlines()
    return [ln.strip() for ln in lines if ln.strip() and not ln.startswith("#")]


def _ignored(path: str, patterns: list[str]) -> bool:
    ignored = False
    for pat in patterns:
        neg = pat.startswith("!")
        pat = pat.lstrip("!").strip("/")
        plain = pat.removeprefix("**/")
        hit = fnmatch.fnmatch(path, pat) or fnmatch.fnmatch(path, plain) or path.startswith(pat + "/")
        if hit:
            ignored = not neg
    return ignored


def test_dockerignore_keeps_what_the_build_needs():
    patterns = _dockerignore()
    for must in (".git", ".venv"):
        assert _ignored(must, patterns), f"{must} should be excluded from the build context"
    include = _pyproject()["tool"]["setuptools"]["packages"]["find"]["include"]
    needed = ["pyproject.toml", "docker/requirements.lock", "wheelhouse/x.whl"]
    needed += [p.rstrip("*") + "/__init__.py" for p in include]
    readme = _pyproject()["project"].get("readme")
    if isinstance(readme, str):
        needed.append(readme)
    for path in needed:
        assert not _ignored(path, patterns), f"{path} must stay in the build context"


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_scripts_are_strict_executable_bash(script: Path):
    text = script.read_text()
    assert text.startswith("#!/usr/bin/env bash\n")
    assert "set -euo pipefail" in text
    assert os.access(script, os.X_OK), f"{script.name} is not executable"
    subprocess.run(["bash", "-n", str(script)], check=True)


def test_scripts_hard_code_no_mirror_or_registry_host():
    for script in [*SCRIPTS, DOCKERFILE]:
        text = script.read_text()
        urls = re.findall(r"https?://[^\s\"')]+", text)
        assert not urls, f"{script.name} names {urls}; read mirrors from the machine's configuration"


@pytest.mark.skipif(shutil.which("shellcheck") is None, reason="shellcheck not installed")
def test_scripts_are_shellcheck_clean():
    subprocess.run(["shellcheck", *map(str, SCRIPTS)], check=True)


@pytest.fixture(scope="module")
def image() -> str:
    """The image, built the registry-free way by docker/build.sh (Docker's cache makes it quick)."""
    if "QUADCASCADE_IMAGE" not in os.environ:
        r = subprocess.run(["bash", str(ROOT / "docker" / "build.sh")], cwd=ROOT, capture_output=True, text=True,
                           timeout=3600)
        assert r.returncode == 0, r.stderr[-3000:]
    return IMAGE


def _run(*cmd: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["docker", "run", "--rm", "-i", IMAGE, *cmd],
        input=stdin,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


@pytest.mark.docker
def test_image_smoke_test_passes(image: str) -> None:
    """Imports, gcc, CasADi codegen compiled with gcc and CasADi JIT, Agg, a Zenoh session."""
    r = _run("python", "-", stdin=(ROOT / "docker" / "smoke_test.py").read_text())
    assert r.returncode == 0, r.stdout + r.stderr
    assert "smoke test: ok" in r.stdout


@pytest.mark.docker
def test_image_runs_as_non_root_with_the_console_script(image: str) -> None:
    r = _run("sh", "-c", 'id -u; command -v quadcascade; echo "$MPLBACKEND"')
    assert r.returncode == 0, r.stderr
    uid, script, backend = r.stdout.split()
    assert uid != "0"
    assert script == "/opt/venv/bin/quadcascade"
    assert backend == "Agg"
