"""Shared fixtures: plants are expensive to settle, so each built-in case is settled once per session."""

from __future__ import annotations

import pytest

from voltswarm.plant.case import Case, load_case


@pytest.fixture(scope="session")
def cigre() -> Case:
    return load_case("cigre-mv")


@pytest.fixture(scope="session")
def pogaku() -> Case:
    return load_case("pogaku-4dg")
