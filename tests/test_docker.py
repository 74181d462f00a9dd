"""The deployment files, checked against the code without a container engine: what the image
copies exists, what it runs is a declared console script, the health check asks /readyz, it
does not run as root, and every setting the compose file passes is a valid service setting."""

import re
import tomllib
from pathlib import Path

import pytest
import yaml

from service.settings import Settings

ROOT = Path(__file__).parent.parent
DOCKERFILE = (ROOT / "docker" / "Dockerfile").read_text()
COMPOSE = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())


def instructions(name: str) -> list[str]:
    joined = DOCKERFILE.replace("\\\n", " ")
    return [line.split(None, 1)[1] for line in joined.splitlines()
            if line.split(None, 1)[:1] == [name]]


def test_the_image_copies_what_exists_and_runs_the_service_unprivileged():
    for copy in instructions("COPY"):
        *sources, _ = copy.split()
        for source in sources:
            assert (ROOT / source).exists(), f"COPY {source}: not in the repository"
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    command = instructions("CMD")[-1]
    assert re.search(r'\["(\w[\w-]*)"', command).group(1) in project["scripts"]
    assert instructions("USER") and instructions("USER")[-1] not in ("root", "0")
    assert "/readyz" in instructions("HEALTHCHECK")[-1]
    # CPU only and small: the image installs the service's dependencies, and torch is not one
    # (the shipped network runs in numpy; torch is for training, in the `sim` extra).
    assert any("pip install ." in run for run in instructions("RUN"))
    assert not any(d.startswith("torch") for d in project["dependencies"])
    assert any(d.startswith("torch==") for d in project["optional-dependencies"]["sim"])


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
