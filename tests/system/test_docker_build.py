"""The container build: Dockerfile, docker/deps.Dockerfile, docker/ scripts, the pinned lock; and the built
image if present.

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
import sys
import tomllib
from pathlib import Path

import pytest
from helpers import ROOT
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

DOCKERFILE = ROOT / "Dockerfile"
DEPS_DOCKERFILE = ROOT / "docker" / "deps.Dockerfile"
VIEW_DOCKERFILE = ROOT / "docker" / "view.Dockerfile"
LOCK = ROOT / "docker" / "requirements.lock"
VIEW_LOCK = ROOT / "docker" / "view-requirements.lock"
NOT_INSTALLED = ROOT / "docker" / "not-installed.txt"
SCRIPTS = [ROOT / "docker" / n for n in ("build-base-image.sh", "make-wheelhouse.sh", "build.sh", "compose-init.sh",
                                         "check-context.sh")]
CHECK_CONTEXT = ROOT / "docker" / "check-context.sh"
IMAGE = os.environ.get("QUADCASCADE_IMAGE", "quadcascade:latest")


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _packages() -> list[str]:
    """The project's packages: pyproject.toml's [tool.setuptools.packages.find] include."""
    return [p.rstrip("*") for p in _pyproject()["tool"]["setuptools"]["packages"]["find"]["include"]]


def _lock(path: Path = LOCK) -> dict[str, str]:
    pins: dict[str, str] = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, version = line.partition("==")
            assert sep, f"not name==version: {line!r}"
            pins[canonicalize_name(name)] = version.strip()
    return pins


def _instructions(path: Path = DOCKERFILE) -> list[str]:
    """Dockerfile instructions with continuation lines joined, comments dropped."""
    text = re.sub(r"\\\n", " ", path.read_text())
    return [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]


def _names(path: Path) -> list[str]:
    lines = (ln.split("#", 1)[0].strip() for ln in path.read_text().splitlines())
    return [canonicalize_name(ln) for ln in lines if ln]


def test_base_image_defaults_to_the_registry_free_base():
    """`docker-compose build` needs no variable where docker/build.sh made the local images."""
    deps = _instructions(DEPS_DOCKERFILE)
    assert deps[0] == "ARG BASE_IMAGE=quadcascade-base:bookworm"
    assert [i for i in deps if i.startswith("FROM ")] == ["FROM ${BASE_IMAGE} AS venv", "FROM ${BASE_IMAGE}"]
    main = _instructions()
    assert main[:2] == ["ARG DEPS_IMAGE=quadcascade-deps:latest", "ARG BASE_IMAGE=quadcascade-base:bookworm"]
    froms = [i for i in main if i.startswith("FROM ")]
    assert froms[0] == "FROM ${DEPS_IMAGE} AS deps"
    assert froms[-1] == "FROM ${DEPS_IMAGE}", "the final image is the deps image plus the project"


def test_dockerfiles_use_no_buildkit_only_syntax():
    """docker-compose 1.29 and a docker CLI without buildx build with the legacy builder."""
    for path in (DOCKERFILE, DEPS_DOCKERFILE, VIEW_DOCKERFILE):
        text = path.read_text()
        assert not re.search(r"^#\s*syntax\s*=", text, re.M)
        for ins in _instructions(path):
            assert not re.match(r"(RUN|COPY|ADD)\s+.*--(mount|link|chmod|parents|exclude)\b", ins), ins
            assert "<<" not in ins, f"heredoc needs BuildKit: {ins}"


def _stages() -> dict[str, list[str]]:
    """The main Dockerfile's instructions by stage name ("final" for the last, unnamed one)."""
    stages: dict[str, list[str]] = {}
    current = ""
    for i in _instructions():
        if i.startswith("FROM "):
            current = i.split()[-1] if " AS " in i else "final"
            stages[current] = []
        elif current:
            stages[current].append(i)
    return stages


def test_the_main_build_never_sees_the_wheels_and_only_the_solver_build_runs_on_the_deps_image():
    """The wheels reach only the deps image's build; a source change re-runs cheap steps only, and
    the one project step on the deps image: the default config's solvers compiled at build time
    (the "compiled" stage, ``quadcascade prebuild``), which the final image copies last."""
    ins = _instructions()
    assert not any("whl" in i or "wheelhouse" in i for i in ins), "the main Dockerfile must not touch the wheels"
    stages = _stages()
    # the source is copied only into the empty "src" stage, which the final image copies once
    assert all(not re.match(r"COPY\s+(?!--from)", i) or "compose-init.sh" in i for i in stages["final"])
    assert [i for i in stages["final"] if i.startswith("RUN")] == [
        'RUN useradd --create-home --uid "${UID}" --user-group --shell /bin/bash quad']
    assert stages["final"][-2:] == ["COPY --from=src /prefix/ /opt/venv/",
                                    "COPY --from=compiled /prebuilt/ /opt/venv/share/quadcascade/prebuilt/"]
    assert stages["compiled"] == ["COPY --from=src /prefix/ /opt/venv/",
                                  "RUN /opt/venv/bin/quadcascade prebuild --out /prebuilt"]
    assert "ENV QC_PREBUILT_CACHE=/opt/venv/share/quadcascade/prebuilt" in stages["final"]
    assert next(i for i in ins if i.startswith("FROM scratch"))
    assert any(re.match(r"USER\s+(?!root\b|0\b)", s) for s in stages["final"]), "runs as a non-root user"
    assert "MPLBACKEND=Agg" in " ".join(_instructions(DEPS_DOCKERFILE))


def test_the_src_stage_links_every_package_of_pyproject():
    """One COPY of the context into share/quadcascade/src; the meta stage links each package into site-packages."""
    stages = _stages()
    assert [i for i in stages["src"] if not i.startswith("COPY --from=")] == ["COPY . /prefix/share/quadcascade/src/"]
    meta = " ".join(stages["meta"])
    assert '["packages"]["find"]["include"]' in meta, "the package list comes from pyproject.toml"
    link = 'ln -s "/opt/venv/share/quadcascade/src/$pkg" "/tmp/prefix/lib/python3.11/site-packages/$pkg"'
    assert link in meta
    # what the link points at is what the context holds: every package of pyproject, nothing dropped
    include = _packages()
    files = _context_files()
    for pkg in include:
        assert f"{pkg}/__init__.py" in files, f"{pkg} is not in the build context"


def test_packages_left_out_of_the_image_are_pinned_and_only_fmpys_tools():
    """not-installed.txt names locked packages that only fmpy's build/notebook tools need."""
    pins = _lock()
    skipped = _names(NOT_INSTALLED)
    assert skipped and all(n in pins for n in skipped), "every skipped package is in the lock"
    direct = {canonicalize_name(Requirement(r).name) for r in _pyproject()["project"]["dependencies"]}
    assert not direct & set(skipped), "a direct dependency of the project cannot be left out"
    assert "cmake" in skipped


def test_lock_pins_every_dependency_within_pyproject_bounds():
    pins = _lock()
    data = _pyproject()
    reqs = data["project"]["dependencies"] + data["build-system"]["requires"]
    for spec in reqs:
        req = Requirement(spec)
        name = canonicalize_name(req.name)
        assert name in pins, f"{name} missing from {LOCK.name}: run docker/make-wheelhouse.sh --update-lock"
        assert req.specifier.contains(pins[name], prereleases=True), f"{name}=={pins[name]} vs {req}"


def test_the_view_lock_pins_the_view_extra_on_top_of_the_main_lock():
    """The view image (compose profile "view") adds the "view" extra's wheels to the image's venv: its lock
    pins every requirement of the extra within its bounds and nothing the main lock pins (the same venv)."""
    main, view = _lock(), _lock(VIEW_LOCK)
    assert view and not set(view) & set(main), set(view) & set(main)
    for spec in _pyproject()["project"]["optional-dependencies"]["view"]:
        req = Requirement(spec)
        name = canonicalize_name(req.name)
        assert name in view, f"{name} not in {VIEW_LOCK.name}: docker/make-wheelhouse.sh --update-lock --extra view"
        assert req.specifier.contains(view[name], prereleases=True), f"{name}=={view[name]} vs {req}"
    # installed in a stage of the deps image, copied onto the image in one layer (no pip on the 1 GB image)
    ins = _instructions(VIEW_DOCKERFILE)
    assert [i for i in ins if i.startswith("FROM")] == ["FROM ${DEPS_IMAGE} AS extra", "FROM ${QC_IMAGE}"]
    assert ins[-1] == "COPY --from=extra /extra/ /opt/venv/"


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
    needed = ["pyproject.toml", "docker/requirements.lock", "docker/not-installed.txt", "docker/compose-init.sh"]
    needed += [p + "/__init__.py" for p in _packages()]
    readme = _pyproject()["project"].get("readme")
    if isinstance(readme, str):
        needed.append(readme)
    for path in needed:
        assert not _ignored(path, patterns), f"{path} must stay in the build context"
    for path in ("wheelhouse/casadi-3.8.2-cp311-abi3-manylinux_2_28_x86_64.whl", "wheelhouse", "results/x",
                 "wheelhouse-view", "wheelhouse-view/rerun_sdk-0.47.0-cp310-abi3-manylinux_2_28_x86_64.whl",
                 "docker-compose.yml", ".env", "fmus/variant.fmu", "docker/build.sh"):
        assert _ignored(path, patterns), f"{path} must stay out of the build context"


def _context_files() -> list[str]:
    """What `docker build .` sends: the files not excluded by .dockerignore (first-match semantics as above)."""
    patterns = _dockerignore()
    out = []
    for dirpath, dirnames, filenames in os.walk(ROOT):
        rel_dir = os.path.relpath(dirpath, ROOT)
        keep = []
        for d in dirnames:
            rel = os.path.normpath(os.path.join(rel_dir, d))
            if not _ignored(rel, patterns) or rel == "docker":
                keep.append(d)
        dirnames[:] = keep
        for f in filenames:
            rel = os.path.normpath(os.path.join(rel_dir, f))
            if not _ignored(rel, patterns):
                out.append(rel)
    return out


def test_the_build_context_is_the_source_tree_only():
    files = _context_files()
    assert not [f for f in files if f.endswith(".whl") or f.startswith("wheelhouse")]
    size = sum((ROOT / f).stat().st_size for f in files)
    print(f"build context: {len(files)} files, {size / 1e6:.2f} MB")
    assert size < 20e6, f"the build context is {size / 1e6:.0f} MB: something large is not in .dockerignore"


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_scripts_are_strict_executable_bash(script: Path):
    text = script.read_text()
    assert text.startswith("#!/usr/bin/env bash\n")
    assert "set -euo pipefail" in text
    assert os.access(script, os.X_OK), f"{script.name} is not executable"
    subprocess.run(["bash", "-n", str(script)], check=True)


def _owners(uid: str, gid: str = "1000") -> subprocess.CompletedProcess[str]:
    """compose-init's ``owners`` as compose runs it (QC_UID given), its file writes stubbed out."""
    script = ROOT / "docker" / "compose-init.sh"
    stubs = "mkdir() { :; }; find() { :; }; chmod() { :; }"
    return subprocess.run(["bash", "-c", f'source "{script}"; {stubs}; owners'], capture_output=True, text=True,
                          env={**os.environ, "QC_UID": uid, "QC_GID": gid, "QC_UID_GIVEN": uid}, check=True)


def test_init_warns_in_one_loud_line_when_the_services_would_run_as_root():
    for uid, gid in (("0", "0"), ("0", "1000"), ("1000", "0"), ("00", "1000")):
        r = _owners(uid, gid)
        lines = r.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("init: WARNING: ") and "ROOT" in lines[0], r.stderr
        assert f"QC_UID={int(uid)} QC_GID={int(gid)}" in lines[0]
        assert f"the services run as {int(uid)}:{int(gid)}" in r.stdout
    quiet = _owners("1000", "1000")
    assert quiet.stderr == "" and "the services run as 1000:1000" in quiet.stdout


def test_scripts_hard_code_no_mirror_or_registry_host():
    for script in [*SCRIPTS, DOCKERFILE, DEPS_DOCKERFILE]:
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


@pytest.mark.docker
def test_image_imports_every_package_through_its_link_and_nothing_else_from_the_context(image: str) -> None:
    include = _packages()
    probe = ("import importlib, os, sys, sysconfig; site = sysconfig.get_path('purelib'); "
             f"pkgs = {include!r}; "
             "print(all(os.path.islink(os.path.join(site, p)) and importlib.import_module(p).__file__.startswith(site)"
             " for p in pkgs)); "
             "print(sorted(set(os.listdir(site)) & {'docker', 'README.md', 'pyproject.toml'})); "
             "print(any('share/quadcascade' in p for p in sys.path))")
    r = _run("python", "-c", probe)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[:3] == ["True", "[]", "False"], r.stdout


@pytest.mark.docker
def test_image_flies_an_fmu_without_the_packages_left_out(image: str) -> None:
    """fmpy's build and notebook dependencies are not installed, and the FMU plant still builds, checks and flies."""
    skipped = _names(NOT_INSTALLED)
    probe = "import importlib.metadata as m, sys; print(' '.join(d.metadata['Name'] for d in m.distributions()))"
    r = _run("python", "-c", probe)
    assert r.returncode == 0, r.stderr
    installed = {canonicalize_name(n) for n in r.stdout.split()}
    assert "fmpy" in installed and not installed & set(skipped), sorted(installed & set(skipped))
    r = _run("sh", "-c", "cd /tmp && quadcascade fmu build -o /tmp/p.fmu >/dev/null && quadcascade fmu check /tmp/p.fmu"
             " && quadcascade sim --plant /tmp/p.fmu --scenario hover --duration 0.2 --json")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert '"mse_cm2"' in r.stdout


@pytest.mark.docker
def test_image_size_is_reported(image: str) -> None:
    r = subprocess.run(["docker", "image", "inspect", "-f", "{{.Size}}", image], capture_output=True, text=True,
                       check=True)
    size = int(r.stdout.strip())
    print(f"image {image}: {size / 1e6:.0f} MB")
    venv = _run("du", "-sm", "/opt/venv")
    assert venv.returncode == 0, venv.stderr
    print(f"/opt/venv: {venv.stdout.split()[0]} MB")
    assert 300e6 < size < 1.5e9, f"{size / 1e6:.0f} MB"


def test_ready_writes_the_file_named_by_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The healthchecks of docker-compose.yml test the file foundation.service.ready() writes."""
    from foundation import service
    from foundation.errors import RunError

    monkeypatch.delenv(service.READY_FILE_ENV, raising=False)
    service.ready()  # no variable: nothing happens
    target = tmp_path / "run" / "qc-ready"
    monkeypatch.setenv(service.READY_FILE_ENV, str(target))
    service.ready()
    assert target.read_text() == f"{os.getpid()}\n"
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(service.READY_FILE_ENV, str(blocker / "ready"))
    with pytest.raises(RunError, match="cannot write the ready file"):
        service.ready()
    compose = (ROOT / "docker-compose.yml").read_text()
    assert f"{service.READY_FILE_ENV}: /tmp/qc-ready" in compose and '"-f", "/tmp/qc-ready"' in compose


# --- secrets never enter an image (issue 22) ------------------------------------------------------


def _context_copy(dest: Path) -> Path:
    """The build context (what .dockerignore lets through) copied to ``dest``, with the .dockerignore."""
    for rel in [*_context_files(), ".dockerignore"]:
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, dest / rel)
    return dest


def _check_context(folder: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", str(CHECK_CONTEXT), str(folder)], capture_output=True, text=True, timeout=60)


def test_the_context_check_refuses_credential_files_with_one_line(tmp_path: Path) -> None:
    """docker/check-context.sh, which the Dockerfile's check stage runs on the copied context."""
    from quadcascade import secrets

    ctx = _context_copy(tmp_path / "ctx")
    r = _check_context(ctx)
    assert r.returncode == 0 and not r.stderr, r.stderr  # the source tree holds none
    secrets.init(ctx / "mysecrets")  # the documented mistake: a set made inside the tree
    (ctx / "mysecrets" / "mavlink.key").unlink()  # .dockerignore leaves **/*.key out: the rest still reaches COPY
    r = _check_context(ctx)
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: the build context holds credential files ("), r.stderr
    for name in ("credentials.txt", "bridge.json5", "position.json5"):
        assert f"mysecrets/zenoh/{name}" in lines[0]
    assert "~/.config/quadcascade/secrets" in lines[0]
    for stray, text in (("deploy/id_ed25519", "x"), ("conf/router.json5", '{"password": "x"}'), ("a/b.pem", "x")):
        clean = tmp_path / stray.replace("/", "-")
        (clean / stray).parent.mkdir(parents=True)
        (clean / stray).write_text(text)
        r = _check_context(clean)
        assert r.returncode == 1 and stray in r.stderr, (stray, r.stderr)
    harmless = tmp_path / "harmless"
    (harmless / "conf").mkdir(parents=True)
    (harmless / "conf" / "client.json5").write_text('{"mode": "client"}')
    (harmless / ".gitignore").write_text("results\n")
    assert _check_context(harmless).returncode == 0


def test_the_build_runs_the_context_check_before_the_source_is_copied():
    """Every builder runs the check stage: the src stage copies its (empty) result first."""
    stages = _stages()
    assert stages["check"] == ["COPY . /ctx/", "RUN bash /ctx/docker/check-context.sh /ctx && mkdir /checked"]
    assert stages["src"][0] == "COPY --from=check /checked/ /prefix/"
    assert next(i for i in _instructions() if i.endswith(" AS check")) == "FROM ${BASE_IMAGE} AS check"
    assert "docker/check-context.sh" in _context_files()


def test_secrets_init_writes_outside_the_source_tree_by_default(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    from quadcascade import secrets

    monkeypatch.delenv(secrets.SECRETS_HOME_ENV, raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    assert secrets.default_dir() == tmp_path / "config" / "quadcascade" / "secrets"
    monkeypatch.setenv(secrets.SECRETS_HOME_ENV, str(tmp_path / "mine"))
    assert secrets.default_dir() == tmp_path / "mine"
    r = subprocess.run([sys.executable, "-m", "quadcascade", "secrets", "init"], capture_output=True, text=True,
                       timeout=60, env={**os.environ, secrets.SECRETS_HOME_ENV: str(tmp_path / "mine")})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(tmp_path / "mine") and secrets.SecretsSet(tmp_path / "mine").complete()


@pytest.mark.docker
def test_a_build_with_a_secrets_folder_in_the_tree_is_refused(image: str, tmp_path: Path) -> None:
    """The documented `quadcascade secrets init ./mysecrets` in the tree: the build fails with the
    check's one line; the image built from the clean tree holds no credential file."""
    from quadcascade import secrets

    ctx = _context_copy(tmp_path / "ctx")
    secrets.init(ctx / "mysecrets")
    base = os.environ.get("BASE_IMAGE", "quadcascade-base:bookworm")
    r = subprocess.run(["docker", "build", "--force-rm", "--target", "check", "--build-arg", f"BASE_IMAGE={base}", "-f",
                        str(DOCKERFILE), str(ctx)],
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode != 0, r.stdout[-2000:]
    assert "error: the build context holds credential files (mysecrets/" in r.stdout + r.stderr
    inside = _run("bash", "/opt/venv/share/quadcascade/src/docker/check-context.sh", "/opt/venv/share/quadcascade/src")
    assert inside.returncode == 0, inside.stderr


@pytest.mark.docker
def test_on_a_cgroupfs_engine_the_build_puts_the_containers_beside_the_hosts_processes(image: str) -> None:
    """Docker's cgroupfs driver puts every container in one /docker cgroup that a loaded host weighs as
    one process (docs/realtime.md): build.sh writes ``QC_CGROUP_PARENT=/`` into .env, once, unless the
    user chose a parent; compose reads it."""
    driver = subprocess.run(["docker", "info", "--format", "{{.CgroupDriver}}"], capture_output=True,
                            text=True).stdout.strip()
    env = ROOT / ".env"
    lines = env.read_text().splitlines() if env.exists() else []
    chosen = [ln for ln in lines if ln.startswith("QC_CGROUP_PARENT=")]
    if driver != "cgroupfs":
        pytest.skip(f"the engine's cgroup driver is {driver!r}: build.sh leaves Docker's parent")
    if "QC_CGROUP_PARENT" in os.environ or "QUADCASCADE_IMAGE" in os.environ:
        pytest.skip("QC_CGROUP_PARENT (or a prebuilt QUADCASCADE_IMAGE) set: build.sh did not choose")
    assert len(chosen) == 1, f".env has {chosen}"  # once, however often the build ran
    r = subprocess.run(["bash", str(ROOT / "docker" / "build.sh")], cwd=ROOT, capture_output=True, text=True,
                       timeout=3600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert [ln for ln in env.read_text().splitlines() if ln.startswith("QC_CGROUP_PARENT=")] == ["QC_CGROUP_PARENT=/"]
