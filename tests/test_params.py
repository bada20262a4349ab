"""The vehicle parameter set and its file format (MODEL.md section 1)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from plant_sim.params import DEFAULT_VEHICLE_PATH, VehicleFileError, VehicleParams, load_vehicle

DEFAULT_TEXT = DEFAULT_VEHICLE_PATH.read_text()


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "vehicle.toml"
    path.write_text(text)
    return path


def _replace_value(text: str, field: str, new: str) -> str:
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.split("=")[0].strip() == field:
            lines[i] = f"{field} = {new}"
            return "\n".join(lines) + "\n"
    raise AssertionError(f"no field {field}")


def test_default_vehicle_matches_model_md(vehicle: VehicleParams) -> None:
    # spot values of MODEL.md's constant table
    assert vehicle.mass_slug_per_ft == 300.0 and vehicle.iyy_slugft2_per_ft == 5.0e5
    assert vehicle.cm_0 == 0.18979 and vehicle.cm_de == -1.2897
    assert (vehicle.omega1_rad_per_s, vehicle.omega2_rad_per_s) == (21.17, 53.92)
    assert vehicle.gravity_ftps2(87500.0) == pytest.approx(31.951, abs=1e-3)  # = -a24 of App. A


def test_every_constant_carries_a_source() -> None:
    raw = tomllib.loads(DEFAULT_TEXT)
    entries = {**raw["constants"], **raw["limits"]}
    assert set(entries) == set(load_vehicle().values())
    for key, entry in entries.items():
        assert isinstance(entry, dict) and entry["source"].strip(), key


def test_swapped_vehicle_and_hash(tmp_path: Path, vehicle: VehicleParams) -> None:
    same = load_vehicle(_write(tmp_path, DEFAULT_TEXT))
    assert same.sha256() == vehicle.sha256()
    heavier = load_vehicle(_write(tmp_path, _replace_value(DEFAULT_TEXT, "mass_slug_per_ft", "310.0")))
    assert heavier.mass_slug_per_ft == 310.0 and heavier.sha256() != vehicle.sha256()
    bare = load_vehicle(_write(tmp_path, _replace_value(DEFAULT_TEXT, "chord_ft", "17")))  # bare number
    assert bare.chord_ft == 17.0


@pytest.mark.parametrize(("field", "value", "message"), [
    ("mass_slug_per_ft", '"heavy"', "field 'mass_slug_per_ft' must be a finite number"),
    ("cl_alpha", "nan", "field 'cl_alpha' must be a finite number"),
    ("cd_0", "true", "field 'cd_0' must be a finite number"),
    ("hs_ft", "-1.0", "field 'hs_ft' = -1.0 must be positive"),
    ("phi_min", "2.0", "field 'phi_min' must be below 'phi_max'"),
])
def test_bad_field_names_file_and_field(tmp_path: Path, field: str, value: str, message: str) -> None:
    path = _write(tmp_path, _replace_value(DEFAULT_TEXT, field, value))
    with pytest.raises(VehicleFileError) as exc:
        load_vehicle(path)
    assert str(path) in str(exc.value) and message in str(exc.value)


def test_missing_and_unknown_fields(tmp_path: Path) -> None:
    text = "\n".join(line for line in DEFAULT_TEXT.splitlines() if not line.startswith("zeta2 ")) + "\n"
    with pytest.raises(VehicleFileError, match="missing field 'zeta2'"):
        load_vehicle(_write(tmp_path, text))
    text = DEFAULT_TEXT.replace("[limits]", "wing_flex = 1.0\n\n[limits]")
    with pytest.raises(VehicleFileError, match=r"unknown field.*wing_flex"):
        load_vehicle(_write(tmp_path, text))


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(VehicleFileError, match="not found"):
        load_vehicle(tmp_path / "absent.toml")
    with pytest.raises(VehicleFileError, match="not a readable TOML"):
        load_vehicle(_write(tmp_path, "mass = = 3\n"))
    with pytest.raises(VehicleFileError, match=r"\[constants\] must be a table"):
        load_vehicle(_write(tmp_path, "constants = 3\n"))
