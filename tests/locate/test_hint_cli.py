"""``--hint``: a person's pixel positions of the store on one frame, for the reader.

Parsing (``dropfilm.config.hint_from_option``, ``dropfilm.extract.hint_for_film``): good words, and
malformed ones refused with one line and exit status 2 before anything is measured. The hint reaching
the reader: ``extract --hint`` puts it into the film's configuration (``dropfilm.extract.film_config``)
without changing the trajectory of a film whose search works; ``run`` and ``batch`` hand the reader
film.toml's ``[hint]``. Films: a rendered 8-frame 640 x 480 clean-b (about 1 s to render, 1 s to read).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import dropfilm.extract
from dropfilm.cli import main
from dropfilm.config import Hint, hint_from_option, load_config
from dropfilm.errors import InputError
from dropfilm.extract import film_config, hint_for_film
from dropfilm.locate.track import FilmReader
from dropfilm.trajectory import read_trajectory_csv

HINT_TOML = "\n[hint]\nframe = 2\ntail_px = [275.7, 144.8]\nnose_px = [443.8, 151.6]\n"


@pytest.fixture(scope="module")
def film(small_clean_b_film) -> Path:
    return small_clean_b_film


@pytest.fixture(scope="module")
def plain(film, tmp_path_factory):
    """The film extracted without a hint (the search finds the store in every frame)."""
    csv = tmp_path_factory.mktemp("plain") / "trajectory.csv"
    assert main(["extract", str(film), "-o", str(csv), "-q"]) == 0
    traj = read_trajectory_csv(csv)
    assert traj.usable.all()
    return traj


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("dropfilm: error: ")
    return err[0]


def test_hint_words_parse():
    h = hint_from_option(["tail=10.5,20", "nose=200,30"], default_frame=7)
    assert h == Hint(frame=7, tail_px=(10.5, 20.0), nose_px=(200.0, 30.0), roundel_px=None)
    h = hint_from_option("nose=200,30 tail=10,20 roundel=300,40 frame=3", default_frame=1)
    assert h.frame == 3 and h.roundel_px == (300.0, 40.0) and h.tail_px == (10.0, 20.0)


@pytest.mark.parametrize("words, says", [
    (["tail=10,20"], "nose=U,V is missing"),
    (["tail=10,20", "nose=200"], "two pixel coordinates"),
    (["tail=10,20", "nose=a,b"], "two pixel coordinates"),
    (["tail=10,20", "nose=inf,3"], "two pixel coordinates"),
    (["tail=10,20", "nose=200,30", "frame=two"], "frame number"),
    (["tail=10,20", "nose=200,30", "tail=1,2"], "given twice"),
    (["tail=10,20", "nose=200,30", "wing=1,2"], "KEY one of tail, nose, roundel, frame"),
    (["tail=10,20", "nose=12,21"], "under 8 px apart"),
])
def test_malformed_hint_words_are_refused(words, says):
    with pytest.raises(InputError, match=says):
        hint_from_option(words, default_frame=1)


def test_hint_frame_defaults_to_the_films_first_and_must_be_in_it(film):
    assert hint_for_film(film, ["tail=275.7,144.8", "nose=443.8,151.6"]).frame == 1
    assert hint_for_film(film, ["tail=275.7,144.8", "nose=443.8,151.6", "frame=8"]).frame == 8
    with pytest.raises(InputError, match="no such frame"):
        hint_for_film(film, ["tail=275.7,144.8", "nose=443.8,151.6", "frame=9"])
    with pytest.raises(InputError, match="outside frame 1"):
        hint_for_film(film, ["tail=275.7,144.8", "nose=700,151.6"])


@pytest.mark.parametrize("words, says", [
    (["tail=275,144"], "nose=U,V is missing"),
    (["tail=275,144", "nose=443;151"], "two pixel coordinates"),
    (["tail=275,144", "nose=443,151", "frame=99"], "no such frame"),
    (["tail=275,144", "nose=4430,151"], "outside frame"),
])
def test_cli_malformed_hint_is_one_line_and_exit_2_before_measuring(film, tmp_path, capsys, monkeypatch, words, says):
    def must_not_run(*a, **k):
        raise AssertionError("measured before the hint was checked")
    monkeypatch.setattr(dropfilm.extract, "extract_film", must_not_run)
    csv = tmp_path / "t.csv"
    assert main(["extract", str(film), "-o", str(csv), "--hint", *words]) == 2
    assert says in _one_error_line(capsys)
    assert not csv.exists()


def test_film_config_puts_the_hint_in_the_readers_config(film, tmp_path):
    """film_config: film.toml's [hint], replaced by the option's; the reader is built on that config."""
    assert film_config(film).hint is None
    hint = hint_for_film(film, ["tail=275.7,144.8", "nose=443.8,151.6", "frame=2"])
    cfg = film_config(film, hint)
    assert cfg.hint == hint and FilmReader(cfg).cfg.hint == hint
    assert cfg.store == load_config(film / "film.toml").store
    with_table = tmp_path / "film"
    shutil.copytree(film, with_table)
    (with_table / "film.toml").write_text((film / "film.toml").read_text() + HINT_TOML)
    from_toml = film_config(with_table).hint
    assert from_toml == Hint(frame=2, tail_px=(275.7, 144.8), nose_px=(443.8, 151.6))
    other = hint_for_film(with_table, ["tail=280,145", "nose=440,150"])
    assert film_config(with_table, other).hint == other            # the option wins over film.toml's


def test_extract_with_a_hint_keeps_the_trajectory_of_a_film_the_search_reads(film, plain, tmp_path):
    """Where the search finds the store anyway, a hint at the store's true ends changes nothing that
    matters: every frame usable as before, the same positions to well under a pixel and a millimetre."""
    u, v = plain.tail_u_px[0], plain.tail_v_px[0]
    L, phi = plain.length_px[0], np.radians(plain.axis_deg[0] + plain.aircraft_axis_deg[0])
    nose = (u + L * np.cos(phi), v + L * np.sin(phi))
    csv = tmp_path / "t.csv"
    assert main(["extract", str(film), "-o", str(csv), "-q", "--hint", f"tail={u:.1f},{v:.1f}",
                 f"nose={nose[0]:.1f},{nose[1]:.1f}"]) == 0
    got = read_trajectory_csv(csv)
    assert np.array_equal(got.usable, plain.usable) and np.array_equal(got.frame, plain.frame)
    np.testing.assert_allclose(got.tail_u_px, plain.tail_u_px, atol=0.05)
    np.testing.assert_allclose(got.tail_v_px, plain.tail_v_px, atol=0.05)
    np.testing.assert_allclose(got.x_m, plain.x_m, atol=1e-3)
    np.testing.assert_allclose(got.z_m, plain.z_m, atol=1e-3)
    np.testing.assert_allclose(got.theta_deg, plain.theta_deg, atol=0.01)


class _Recording(FilmReader):
    """A FilmReader that notes the hint of each config it is built on."""

    hints: list = []

    def __init__(self, cfg, **kw):
        _Recording.hints.append(cfg.hint)
        super().__init__(cfg, **kw)


def test_run_and_batch_give_the_reader_film_tomls_hint(film, tmp_path, monkeypatch):
    from dropfilm.batch import FilmJob, extract_one, fingerprint
    from dropfilm.pipeline import extract_stage
    d = tmp_path / "hinted"
    shutil.copytree(film, d)
    (d / "film.toml").write_text((film / "film.toml").read_text() + HINT_TOML)
    want = load_config(d / "film.toml").hint
    assert want is not None
    monkeypatch.setattr(dropfilm.extract, "FilmReader", _Recording)
    _Recording.hints = []
    extract_stage([d], tmp_path / "run", progress=False, reuse=False, workers=1)      # run's extraction
    assert _Recording.hints == [want]
    assert load_config(tmp_path / "run" / "film.toml").hint == want                  # (OUT's copy keeps it)
    _Recording.hints = []
    job = FilmJob(name="hinted", film_dir=str(d), out_dir=str(tmp_path / "batch" / "hinted"),
                  fingerprint=fingerprint(d))
    res = extract_one(job, str(tmp_path / "batch"))                                  # batch's, in this process
    assert res.status == "done" and _Recording.hints == [want]


def test_help_explains_the_hint(capsys):
    for cmd in ("extract", "inspect"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        out = " ".join(capsys.readouterr().out.split())
        assert "--hint KEY=U,V" in out and "tail=U,V nose=U,V" in out and "frame=N" in out
        assert "first frame" in out and "[hint]" in out
