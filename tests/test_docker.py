"""The deployment files, checked against the code without a container engine: what the image
copies exists and is in the build context, what it runs is a declared console script, the
health check asks /readyz on the configured port, it does not run as root, it installs the
service's own dependencies from a hashed lock, and every setting the compose file passes is a
valid service setting. tests/test_image.py builds and runs the image where podman can."""

import os
import re
import tomllib
from pathlib import Path

import pytest
import yaml
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from service.settings import Settings

ROOT = Path(__file__).parent.parent
DOCKERFILE = (ROOT / "docker" / "Dockerfile").read_text()
LOCK = (ROOT / "docker" / "requirements.lock").read_text()
COMPOSE = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())


def instructions(name: str) -> list[str]:
    joined = DOCKERFILE.replace("\\\n", " ")
    return [line.split(None, 1)[1] for line in joined.splitlines()
            if line.split(None, 1)[:1] == [name]]


def copied() -> list[str]:
    """The repository paths the Dockerfile COPYs (not what it copies from another stage)."""
    sources = []
    for copy in instructions("COPY"):
        words = copy.split()
        if any(w.startswith("--from=") for w in words):
            continue
        *paths, _ = [w for w in words if not w.startswith("--")]
        sources += paths
    return sources


def glob_regex(pattern: str) -> re.Pattern:
    """A .dockerignore pattern as a regex: `*` and `?` within a path segment, `**` across."""
    regex, i = "", 0
    while i < len(pattern):
        if pattern.startswith("**/", i):
            regex, i = regex + "(?:.*/)?", i + 3
        elif pattern.startswith("**", i):
            regex, i = regex + ".*", i + 2
        else:
            regex += {"*": "[^/]*", "?": "[^/]"}.get(pattern[i], re.escape(pattern[i]))
            i += 1
    return re.compile(regex)


def dockerignore() -> list[tuple[bool, re.Pattern]]:
    """.dockerignore as (exception, pattern) rules, in Docker's reading: `!` an exception, and
    the last rule that matches a path or one of its parent directories decides."""
    rules = []
    for line in (ROOT / ".dockerignore").read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            pattern = os.path.normpath(line.removeprefix("!").strip()).lstrip("/")
            rules.append((line.startswith("!"), glob_regex(pattern)))
    return rules


def ignored(path: str, rules) -> bool:
    parts = path.split("/")
    prefixes = ["/".join(parts[:i]) for i in range(1, len(parts) + 1)]
    verdict = False
    for exception, regex in rules:
        if any(regex.fullmatch(prefix) for prefix in prefixes):
            verdict = not exception
    return verdict


def test_the_image_copies_what_exists_and_runs_the_service_unprivileged():
    assert "docker/requirements.lock" in copied() and "boxgrasp" in copied()
    for source in copied():
        assert (ROOT / source).exists(), f"COPY {source}: not in the repository"
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    command = instructions("CMD")[-1]
    assert re.search(r'\["(\w[\w-]*)"', command).group(1) in project["scripts"]
    assert instructions("USER") and instructions("USER")[-1].split(":")[0] not in ("root", "0")
    # The health check asks the port the service was given, read when it runs.
    check = instructions("HEALTHCHECK")[-1]
    assert "/readyz" in check and "BOXGRASP_PORT" in check
    assert "BOXGRASP_PORT=8000" in " ".join(instructions("ENV"))
    assert set(instructions("EXPOSE")[-1].split()) == {"8000", "7447"}


def test_both_stages_start_from_one_base_argument():
    froms = instructions("FROM")
    assert len(froms) == 2 and froms[0] == "${BASE} AS build" and froms[1] == "${BASE}"
    assert DOCKERFILE.index("ARG BASE") < DOCKERFILE.index("\nFROM ")
    # the run stage takes the build stage's virtual environment, not a second install
    assert any(c.startswith("--from=build /opt/venv") for c in instructions("COPY"))


def test_the_build_context_holds_what_the_image_copies():
    rules = dockerignore()
    for source in copied():
        files = [source] if (ROOT / source).is_file() else [
            str(path.relative_to(ROOT)) for path in (ROOT / source).rglob("*")
            if path.is_file() and "__pycache__" not in path.parts]
        assert files, source
        for path in files:
            assert not ignored(path, rules), f"{path}: COPYed but left out by .dockerignore"
    assert not ignored("boxgrasp/data/quality.npz", rules)  # the shipped network
    for path in (".venv/bin/python", ".git/HEAD", "data/x.npz", "test-output/a.png",
                 "bench/results/plan.json", "boxgrasp/__pycache__/box.cpython-311.pyc",
                 "boxgrasp/teacher/scenes.npz"):
        assert ignored(path, rules), f"{path}: in the build context"


def test_the_image_installs_the_services_dependencies_from_a_hashed_lock():
    # CPU only and small: the image installs the service's dependencies, and torch is not one
    # (the shipped network runs in numpy; torch is for training, in the `sim` extra).
    runs = instructions("RUN")
    assert any(re.search(r"pip install .*--require-hashes .*--no-deps .*-r \S*requirements"
                         r"\.lock", run) for run in runs)
    assert any(re.search(r"pip install --no-deps [^&]*\.(\s|$)", run) for run in runs)
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert not any(d.startswith("torch") for d in project["dependencies"])
    assert any(d.startswith("torch==") for d in project["optional-dependencies"]["sim"])
    # Every dependency pinned within pyproject's range, every pin hashed, nothing from the
    # extras (a changed range needs the lock made again: its first lines say how).
    pins = dict(re.findall(r"^([a-z0-9][a-z0-9._-]*)==(\S+)", LOCK, re.MULTILINE))
    for dependency in map(Requirement, project["dependencies"]):
        name = canonicalize_name(dependency.name)
        assert name in pins, f"{name}: not in docker/requirements.lock"
        assert dependency.specifier.contains(pins[name]), f"{name}=={pins[name]}: {dependency}"
    blocks = re.split(r"\n(?=[a-z0-9])", LOCK.split("\n", 2)[2])
    assert len(blocks) == len(pins) and all("--hash=sha256:" in b for b in blocks)
    assert "torch" not in pins and "pybullet" not in pins
    assert "uv pip compile pyproject.toml" in LOCK.splitlines()[1]  # how to make it again


@pytest.mark.parametrize("name", [n for n in COMPOSE["services"] if n.startswith("boxgrasp")])
def test_every_compose_setting_is_a_valid_service_setting(name, monkeypatch):
    service = COMPOSE["services"][name]
    assert service["build"]["dockerfile"] == "docker/Dockerfile"
    environment = service["environment"]
    fields = {f"BOXGRASP_{field.upper()}" for field in Settings.model_fields}
    assert set(environment) <= fields, set(environment) - fields
    for key, value in environment.items():
        monkeypatch.setenv(key, value)
    settings = Settings()  # raises on a value out of range
    assert settings.zenoh_mode == "client" and settings.zenoh_connect == ["tcp/router:7447"]
    router = COMPOSE["services"]["router"]
    assert "tcp/0.0.0.0:7447" in router["command"] and name != "router"
