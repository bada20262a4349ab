"""The gains-artifact schema: round trip, validation errors, and no cvxpy in the loader."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from interfaces.artifact import (
    SCHEMA_VERSION,
    ActuatorFilter,
    ArtifactError,
    Certificate,
    Diagnostics,
    GainsArtifact,
    InputLimits,
    SolverInfo,
    TrimTable,
    load_artifact,
    save_artifact,
    to_json,
)
from interfaces.partitions import load_partitions
from interfaces.weights import polytope_weights


def _synthetic(seed: int = 0) -> GainsArtifact:
    """A structurally valid artifact with random numbers (no synthesis involved)."""
    rng = np.random.default_rng(seed)
    parts = load_partitions()
    n = parts.n_modes
    au = np.zeros((4, 4))
    au[0, 1] = au[2, 3] = 1.0
    au[1, 0] = au[3, 2] = -144.0
    au[1, 1] = au[3, 3] = -19.2
    bu = np.zeros((4, 2))
    bu[1, 0] = bu[3, 1] = 144.0
    cu = np.zeros((2, 4))
    cu[0, 0] = cu[1, 2] = 1.0
    coef = np.zeros((5, 5))
    coef[:, 0] = [0.02, 0.28, 0.2, 0.0, 0.0]
    coef[1, 1] = 0.01
    cert = Certificate(
        x=np.stack([np.eye(15)] * n), w=rng.normal(size=(n, 6, 2, 15)), a=rng.normal(size=(n, 6, 15, 15)),
        b=rng.normal(size=(n, 6, 15, 2)), c=rng.normal(size=(n, 6, 2, 15)), b1=rng.normal(size=(15, 4)),
        scaling=np.eye(15), common_x=False, min_margin=-1e-6,
    )
    return GainsArtifact(
        method="pdt", created_utc="2026-01-01T00:00:00Z", vehicle_name="test", vehicle_sha256="ab" * 32,
        alpha=(0.005,) * n, mu=(1.65,) * n, q_max=3, dwell_time_s=(400.6,) * n, gamma0=1.2, beta=50.0, gamma=60.0,
        partitions=parts, domains=tuple(p.domain for p in parts.partitions),
        gains_physical=rng.normal(size=(n, 6, 2, 15)),
        input_limits=InputLimits(0.05, 1.2, -0.349, 0.349),
        actuator_filter=ActuatorFilter(12.0, 0.8, au, bu, cu),
        trim_table=TrimTable(9000.0, 800.0, 87500.0, 2500.0, coef, np.full(5, 1e-4)),
        certificate=cert, solver=SolverInfo("CLARABEL", "optimal", 1.0),
        diagnostics=Diagnostics(10.0, 50.0, None, {"note": "synthetic"}),
    )


def _write(tmp_path: Path, doc: dict[str, Any], name: str = "a.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def test_round_trip_preserves_everything(tmp_path: Path) -> None:
    art = _synthetic()
    p = save_artifact(art, tmp_path / "g.json")
    back = load_artifact(p, expected_vehicle_sha256="ab" * 32)
    assert back.n_modes == 3
    np.testing.assert_array_equal(back.gains_physical, art.gains_physical)
    np.testing.assert_array_equal(back.certificate.w, art.certificate.w)
    assert back.dwell_time_s == art.dwell_time_s
    assert back.domain(1) == art.partitions.partitions[1].domain
    # the law's pieces: K(rho) = sum lambda_k K_k with the shared Bernstein weights
    lam = polytope_weights(back.domain(0), 8500.0, 86000.0)
    np.testing.assert_allclose(back.gain_at(0, 8500.0, 86000.0), np.tensordot(lam, art.gains_physical[0], 1))
    x_eq, u_eq = back.trim_at(9800.0, 87500.0)  # v = 1, h = 0
    assert x_eq.shape == (9,) and u_eq.shape == (2,)
    assert x_eq[0] == 87500.0 and x_eq[1] == 9800.0 and x_eq[2] == x_eq[3] == pytest.approx(0.02)
    assert u_eq[0] == pytest.approx(0.29)
    with pytest.raises(IndexError):
        back.gains(3)


def test_truncated_file_is_a_clear_error(tmp_path: Path) -> None:
    p = save_artifact(_synthetic(), tmp_path / "g.json")
    text = p.read_text()
    p.write_text(text[: len(text) // 2])
    with pytest.raises(ArtifactError, match=r"g\.json.*truncated or corrupt"):
        load_artifact(p)


def test_corrupted_number_is_detected_by_the_content_hash(tmp_path: Path) -> None:
    doc = to_json(_synthetic())
    doc["gains"][0][0][0][0] += 1.0
    with pytest.raises(ArtifactError, match="content_sha256"):
        load_artifact(_write(tmp_path, doc))


def test_wrong_schema_version(tmp_path: Path) -> None:
    doc = to_json(_synthetic())
    doc["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(ArtifactError, match=r"a\.json: field 'schema_version'"):
        load_artifact(_write(tmp_path, doc))


def test_vehicle_hash_mismatch(tmp_path: Path) -> None:
    p = save_artifact(_synthetic(), tmp_path / "g.json")
    with pytest.raises(ArtifactError, match=r"field 'vehicle\.sha256'"):
        load_artifact(p, expected_vehicle_sha256="cd" * 32)


def test_wrong_shape_and_non_finite(tmp_path: Path) -> None:
    doc = to_json(_synthetic())
    doc["gains"] = doc["gains"][:2]
    with pytest.raises(ArtifactError, match=r"field 'gains': shape \(2, 6, 2, 15\), expected \(3, 6, 2, 15\)"):
        load_artifact(_write(tmp_path, doc))
    doc = to_json(_synthetic())
    doc["certificate"]["X"][0][0][0] = float("nan")
    p = tmp_path / "nan.json"
    p.write_text(json.dumps(doc))  # json writes NaN; the loader must refuse it
    with pytest.raises(ArtifactError, match=r"field 'certificate\.X': contains non-finite"):
        load_artifact(p)


def test_missing_field_and_missing_file(tmp_path: Path) -> None:
    doc = to_json(_synthetic())
    del doc["trim_table"]["h_scale_ft"]
    with pytest.raises(ArtifactError, match=r"field 'trim_table\.h_scale_ft': missing"):
        load_artifact(_write(tmp_path, doc))
    with pytest.raises(ArtifactError, match="not found"):
        load_artifact(tmp_path / "nope.json")


def test_loader_does_not_import_cvxpy_or_design() -> None:
    code = (
        "import sys, interfaces.artifact as a; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('cvxpy', 'design', 'scipy', 'clarabel')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.parametrize(("key", "where", "match"), [
    ("alpha", "switching", r"field 'certificate\.alpha': differs from switching\.alpha"),
    ("mu", "switching", r"field 'certificate\.mu': differs from switching\.mu"),
    ("gamma0", "performance", r"field 'certificate\.gamma0': differs from performance\.gamma0"),
])
def test_certificate_copies_must_match_what_is_flown(tmp_path: Path, key: str, where: str, match: str) -> None:
    doc = to_json(_synthetic())
    assert doc["certificate"][key] == doc[where][key]  # the JSON repeats them; the record holds them once
    doc["certificate"][key] = [v * 1.01 for v in doc[where][key]] if key != "gamma0" else doc[where][key] * 1.01
    with pytest.raises(ArtifactError, match=match):
        load_artifact(_write(tmp_path, doc))
