"""Rendered test films (synth.render_film), made once per pytest run and shared.

20 frames of 1600 x 1200 (the renderer's default size; the reader needs the
full-size aircraft edge) keep a film at about 2.5 s to render and 1.5 s to read.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

FRAMES = 20
BATCH_FRAMES = 12      # batch tests check bookkeeping, not the fit: short films
_CACHE: dict[tuple, Path] = {}
_BASE: list[Path] = []


def rendered_film(tmp_path_factory, scenario: str, seed: int, frames: int = FRAMES) -> Path:
    """A pristine rendered film folder (render once; callers copy it before changing it)."""
    import synth
    key = (scenario, seed, frames)
    if key not in _CACHE:
        if not _BASE:
            _BASE.append(tmp_path_factory.mktemp("rendered"))
        folder = _BASE[0] / f"{scenario}-s{seed}-n{frames}"
        logging.getLogger(__name__).info("rendering %s", folder.name)
        synth.render_film(scenario, folder, seed=seed, overrides={"frames": frames})
        _CACHE[key] = folder
    return _CACHE[key]


def film_copy(tmp_path_factory, dest: Path, scenario: str, seed: int, frames: int = FRAMES) -> Path:
    """A copy of a rendered film at ``dest`` (file times kept)."""
    shutil.copytree(rendered_film(tmp_path_factory, scenario, seed, frames), dest)
    return dest


def batch_root(tmp_path_factory, root: Path) -> Path:
    """ROOT with two clean films, the damaged film (a truncated and a dropped frame) and a
    film whose film.toml is wrong (a key missing): the last one must fail, the others not.
    The damaged film has 14 frames (frame 7 truncated on disk, frame 12 dropped), the others 12."""
    film_copy(tmp_path_factory, root / "drop_a", "clean-a", 1, BATCH_FRAMES)
    film_copy(tmp_path_factory, root / "drop_b", "clean-b", 2, BATCH_FRAMES)
    film_copy(tmp_path_factory, root / "archive" / "damaged", "damaged", 3, BATCH_FRAMES + 2)
    broken = film_copy(tmp_path_factory, root / "archive" / "broken", "clean-c", 4, BATCH_FRAMES)
    toml = (broken / "film.toml").read_text()
    (broken / "film.toml").write_text("\n".join(l for l in toml.splitlines() if not l.startswith("mass_kg")))
    return root
