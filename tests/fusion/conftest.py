from pathlib import Path

import pytest

FIXTURE_MAP = Path(__file__).resolve().parents[2] / "fixtures" / "real_maps" / "lanelet2_karlsruhe" / "mapping_example.osm"


@pytest.fixture(scope="session")
def osm_path() -> Path:
    assert FIXTURE_MAP.is_file(), FIXTURE_MAP
    return FIXTURE_MAP
