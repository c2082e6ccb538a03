"""What the tests share: the ``validation`` marker on tests/validation/, and the fixtures used in
more than one folder. Helper modules are in tests/helpers/ (imported as ``tests.helpers.<name>``)."""

from __future__ import annotations

from pathlib import Path

import pytest

VALIDATION = Path(__file__).parent / "validation"


def pytest_collection_modifyitems(config, items):
    """Every test under tests/validation/ is a long statistical study: marked ``validation``."""
    for item in items:
        if Path(item.path).is_relative_to(VALIDATION):
            item.add_marker(pytest.mark.validation)


@pytest.fixture(scope="package")
def small_clean_b_film(tmp_path_factory) -> Path:
    """synth's clean-b, seed 3, 640 x 480, 8 frames: rendered once for the run, read only (copy it to change it)."""
    from dropfilm.cli import main
    d = tmp_path_factory.mktemp("clean-b-640") / "film"
    assert main(["synth", str(d), "--scenario", "clean-b", "--seed", "3", "--size", "640x480", "--frames", "8",
                 "-q"]) == 0
    return d


@pytest.fixture
def standin_film(tmp_path) -> Path:
    """A film of three small random grey frames and the full tank's film.toml, for the stand-in reader."""
    from tests.helpers.standin import make_film
    return make_film(tmp_path / "film", 3, seed=0)
