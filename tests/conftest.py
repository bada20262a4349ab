"""Shared, session-scoped fixtures: the vehicle, its LPV fit and polytopes.

Append fixtures here; do not rewrite the ones others use.
"""

from __future__ import annotations

import pytest

from design.lpv import LPVModel, fit_lpv
from design.polytope import PartitionPolytope, build_polytopes
from interfaces.partitions import PartitionSet, load_partitions
from plant_sim.params import VehicleParams, default_vehicle


@pytest.fixture(scope="session")
def vehicle() -> VehicleParams:
    """The shipped vehicle parameter set."""
    return default_vehicle()


@pytest.fixture(scope="session")
def lpv_model(vehicle: VehicleParams) -> LPVModel:
    """The default polynomial LPV fit (17 x 11 trim grid)."""
    return fit_lpv(vehicle)


@pytest.fixture(scope="session")
def partitions() -> PartitionSet:
    """The shipped partitions (three velocity bands)."""
    return load_partitions()


@pytest.fixture(scope="session")
def polytopes(lpv_model: LPVModel, partitions: PartitionSet) -> list[PartitionPolytope]:
    """One tensor-product polytope per partition."""
    return build_polytopes(lpv_model, partitions)
