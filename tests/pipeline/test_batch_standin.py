"""The batch tests' stand-in frame reader (tests/helpers/standin.py) itself."""

from tests.helpers.standin import extract_film, make_film
from dropfilm.trajectory import read_trajectory_csv


def test_standin_reads_a_film(tmp_path):
    """The stand-in itself: one row per frame; a corrupt frame rejected with its reason."""
    film = make_film(tmp_path / "f", 5, seed=1)
    (film / "frame_0003.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    s = extract_film(film, tmp_path / "t.csv")
    traj = read_trajectory_csv(tmp_path / "t.csv")
    assert (s.n_frames, s.n_usable) == (5, 4)
    assert list(traj.frame) == [1, 2, 3, 4, 5]
    assert traj.reason[2] == "decode-error"
