"""Shared fixtures: the default configuration (Table 1)."""

from __future__ import annotations

import pytest

from foundation.config import Config


@pytest.fixture(scope="session")
def cfg() -> Config:
    return Config()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Container tests run only when asked for by name (``-m docker``): a ``-m`` of one's own
    (``-m "not slow"``, the fast tier) replaces the default ``not docker`` and would build images."""
    if "docker" in (config.option.markexpr or "").replace("not docker", ""):
        return
    skip = pytest.mark.skip(reason="a container test: run with -m docker")
    for item in items:
        if "docker" in item.keywords:
            item.add_marker(skip)
