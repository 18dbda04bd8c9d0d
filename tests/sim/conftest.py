"""Shared simulator fixtures: one short route and traverses of it, simulated once."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from evpr_dataset.samples import SensorChunk
from evpr_dataset.sim import DrivingStyle, Route, Traverse, TraverseScene, make_route

ROUTE_M = 300.0
ROUTE_SEED = 0  # one signalised intersection with a right turn at about 160 m
STYLE = DrivingStyle(start_still_s=3.0, stop_at_lights=1.0, red_light_s=(6.0, 6.0))


@dataclass
class Simulated:
    """A scene and what it produced over ``[0, end_us)`` in one chunk."""

    scene: TraverseScene
    chunk: SensorChunk


@pytest.fixture(scope="package")
def route() -> Route:
    return make_route(ROUTE_M, ROUTE_SEED)


@pytest.fixture(scope="package")
def day(route: Route) -> Traverse:
    return Traverse(route, "day", seed=1, style=STYLE)


@pytest.fixture(scope="package")
def day_sim(day: Traverse) -> Simulated:
    """The first 6 s of the day traverse: 3 s standing still, then driving off."""
    scene = TraverseScene(day)
    return Simulated(scene, scene.chunk(0, 6_000_000))
