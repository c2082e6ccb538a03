"""The reader's speed work changes no result: the decode-ahead pool (and its nicer threads),
the banded grey conversion, the fast median and elimination, the robust line's pairs taken once, the erf step from the density's
exponential, warm-started refits, the threaded roundel and store searches.

Small and fast: a few tiny images and one short drawn film (640 x 480).
"""

from __future__ import annotations

import sys

import cv2
import numpy as np
import pytest

from dropfilm import frames
from dropfilm.frames import iter_frames, list_frames, to_gray
from dropfilm.locate import roundel
from dropfilm.locate.edges import _solve_lists, fit_erf_edges, median, robust_line
from tests.locate.test_extract import make_film


def _write_frames(folder, n=7, h=37, w=45, broken=(4,)):
    rng = np.random.default_rng(3)
    for k in range(1, n + 1):
        p = folder / f"frame_{k:03d}.png"
        if k in broken:
            p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)     # a header, no image: decode-error
        else:
            cv2.imwrite(str(p), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
    return list_frames(folder)


@pytest.mark.parametrize("threads,depth", [(2, 2), (1, 1), (3, 5)])
def test_decode_ahead_pool_yields_frames_in_order_as_sequential(tmp_path, monkeypatch, threads, depth):
    files = _write_frames(tmp_path)
    monkeypatch.setattr(frames, "DECODE_THREADS", threads)
    monkeypatch.setattr(frames, "DECODE_DEPTH", depth)
    seq = list(iter_frames(files, prefetch=False, convert=to_gray))
    ahead = list(iter_frames(files, prefetch=True, convert=to_gray))
    assert [f.frame for f in ahead] == [f.frame for f in seq] == [f.frame for f in files]
    for a, s in zip(ahead, seq):
        assert a.path == s.path and a.error == s.error
        if s.image is None:
            assert a.image is None and a.error
        else:
            assert a.image.dtype == np.float32 and np.array_equal(a.image, s.image)


def test_decode_ahead_closed_early_and_empty(tmp_path):
    files = _write_frames(tmp_path, n=9, broken=())
    gen = iter_frames(files, prefetch=True)
    assert next(gen).frame == 1 and next(gen).frame == 2
    gen.close()                          # returns (the frames not started are dropped)
    assert list(iter_frames([], prefetch=True)) == []


def test_batch_worker_decodes_in_its_own_thread(tmp_path, monkeypatch):
    # a batch worker turns decode-ahead off: no decoding thread is started at all
    import threading
    from dropfilm import batch
    files = _write_frames(tmp_path, n=3, broken=())
    monkeypatch.setattr(frames, "DECODE_AHEAD", frames.DECODE_AHEAD)
    n_threads = cv2.getNumThreads()
    try:
        batch._init_worker()
        assert frames.DECODE_AHEAD is False
        seen = []
        for f in iter_frames(files):
            seen.append(threading.current_thread().name)
            assert not any(t.name.startswith("dropfilm-decode") for t in threading.enumerate())
        assert len(seen) == 3
    finally:
        cv2.setNumThreads(n_threads)


def _gray_whole_frame(img):
    """The conversion as it was (the whole frame at once), the reference for the banded one."""
    scale = np.float32(1.0 / frames.full_scale(img.dtype))
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3].astype(np.float32), cv2.COLOR_BGR2GRAY)
    else:
        img = img.astype(np.float32)
    img *= scale
    return img


@pytest.mark.parametrize("shape,dtype", [((300, 211, 3), np.uint8), ((129, 64, 4), np.uint16),
                                         ((1, 9, 3), np.uint8), ((257, 33), np.uint16),
                                         ((40, 50, 3), np.float32), ((40, 50), np.float64)])
def test_banded_gray_is_bit_identical(shape, dtype):
    rng = np.random.default_rng(5)
    top = np.iinfo(dtype).max if np.issubdtype(dtype, np.integer) else 1.0
    img = (rng.random(shape) * top).astype(dtype)
    g = to_gray(img)
    assert g.dtype == np.float32 and g.shape == shape[:2]
    assert np.array_equal(g, _gray_whole_frame(img))


def test_median_is_numpys_bit_for_bit():
    rng = np.random.default_rng(7)
    for n in list(range(1, 25)) + [200, 201, 3600]:
        for dtype in (np.float64, np.float32, np.int64):
            a = (rng.normal(size=n) * 50).astype(dtype)
            m = median(a)
            assert m == np.median(a) and np.asarray(m).dtype == np.asarray(np.median(a)).dtype
        a = rng.normal(size=n)
        a[n // 2] = np.nan
        assert np.isnan(median(a))


def test_batched_elimination_matches_lapack():
    rng = np.random.default_rng(11)
    for n in (3, 4, 5, 6):
        J = rng.normal(size=(n, 12, 50))
        A = np.einsum("pje,qje->pqe", J, J)
        b = rng.normal(size=(n, 50))
        x = np.array(_solve_lists(A, b))
        ref = np.linalg.solve(A.transpose(2, 0, 1), b.T[:, :, None])[:, :, 0].T
        np.testing.assert_allclose(x, ref, rtol=1e-9, atol=1e-12)
        lists = [[A[i, j] for j in range(n)] for i in range(n)]
        assert np.array_equal(np.array(_solve_lists(lists, list(b))), x)     # nested lists as before
    singular = np.zeros((4, 4, 3))
    assert not np.any(np.isfinite(_solve_lists(singular, np.ones((4, 3)))[0]))


def _robust_line_textbook(u, v, sig, huber=2.0, reject=4.0, iterations=6):
    """robust_line as first written: Theil-Sen over the full matrix of pairs, plain IRLS expressions."""
    good = np.isfinite(u) & np.isfinite(v) & np.isfinite(sig)
    u, v, sig = u[good], v[good], np.maximum(sig[good], 1e-4)
    idx = np.linspace(0, len(u) - 1, min(len(u), 60)).astype(int)
    du = u[idx][:, None] - u[idx][None, :]
    dv = v[idx][:, None] - v[idx][None, :]
    m = np.abs(du) > 1e-9
    slope = float(np.median(dv[m] / du[m]))
    inter = float(np.median(v - slope * u))
    res = (v - inter - slope * u) / sig
    scale = max(1.4826 * float(np.median(np.abs(res - np.median(res)))), 1.0)
    inv2 = 1.0 / sig**2
    w = (np.abs(res) < max(reject * scale, 6.0)) * inv2
    for _ in range(iterations):
        S0 = float(w.sum())
        uref = float(w @ u) / S0
        du = u - uref
        wdu = w * du
        S1, S2 = float(wdu.sum()), float(wdu @ du)
        b_ = float(wdu @ v) / S2
        a_ = (float(w @ v) - b_ * S1) / S0
        ares = np.abs((v - a_ - b_ * du) / sig)
        w_new = (ares < reject) * np.minimum(huber / np.maximum(ares, 1e-12), 1.0) * inv2
        converged = np.max(np.abs(w_new - w)) <= 1e-6 * np.max(w_new)
        w = w_new
        if converged:
            break
    S0 = float(w.sum())
    uref = float(w @ u) / S0
    wdu = w * (u - uref)
    b_ = float(wdu @ v) / float(wdu @ (u - uref))
    return float(w @ v) / S0, b_, uref


@pytest.mark.parametrize("n", [5, 17, 60, 61, 400])
def test_robust_line_is_its_textbook_form_bit_for_bit_and_rejects_outliers(n):
    # the pairs taken once (not the full matrix) and the weights updated in place: the same numbers
    rng = np.random.default_rng(n)
    for trial in range(20):
        u = np.sort(rng.uniform(0, 300, n)) if trial % 2 else np.arange(n, dtype=float) * 2.0
        sig = rng.uniform(0.03, 0.1, n)
        v = 40.0 + 0.02 * u + rng.normal(0, 1, n) * sig
        bad = (rng.random(n) < 0.2) & (n > 5)             # a pylon's or a highlight's points
        v[bad] += rng.choice([-1, 1], bad.sum()) * rng.uniform(1, 5, bad.sum())
        if trial == 3 and n > 5:
            v[n // 2] = np.nan                            # (a failed edge point: left out)
        fit = robust_line(u, v, sig)
        a, b, uref = _robust_line_textbook(u, v, sig)
        assert (fit.intercept, fit.slope, fit.u_ref) == (a, b, uref)
        if n >= 60:                                       # against truth, within 4 sigma of the fit's own error
            assert abs(fit.slope - 0.02) < 4 * np.sqrt(fit.cov[1, 1])
            assert abs(fit.at(fit.u_ref) - (40.0 + 0.02 * fit.u_ref)) < 4 * np.sqrt(fit.cov[0, 0])
            assert not np.any(fit.inliers & bad & (np.abs(v - 40.0 - 0.02 * u) > 2.0))


def test_erf_fit_recovers_edges():
    rng = np.random.default_rng(2)
    x = np.arange(13.0)
    x0 = 6.0 + rng.uniform(-1, 1, 300)
    from scipy.special import erf
    prof = 0.2 + 0.5 * 0.5 * (1 + erf((x[None, :] - x0[:, None]) / (1.3 * np.sqrt(2)))) \
        + rng.normal(0, 0.01, (300, 13))
    fit = fit_erf_edges(prof, x)
    assert fit.ok.mean() > 0.95
    cr = 1.88 * np.sqrt(1.3) / (0.5 / 0.01)           # Cramer-Rao bound of the edge, px
    assert np.sqrt(np.mean((fit.x0[fit.ok] - x0[fit.ok]) ** 2)) < 2.0 * cr
    assert 0.5 < np.median(fit.sigma_x0[fit.ok]) / cr < 1.5


def test_threaded_roundel_search_finds_what_a_sequential_one_does(tmp_path, monkeypatch):
    make_film(tmp_path / "film", n=1, colour=True)
    gray = to_gray(frames.read_frame(list_frames(tmp_path / "film")[0].path))
    monkeypatch.setattr(roundel, "SEARCH_THREADS", 1)
    seq = roundel.search_roundel(gray)
    monkeypatch.setattr(roundel, "SEARCH_THREADS", 2)
    par = roundel.search_roundel(gray)
    assert seq[:3] == par[:3] and abs(seq[3] - par[3]) < 1e-5


def test_extraction_with_and_without_decode_ahead_is_identical(tmp_path, monkeypatch):
    from dropfilm.extract import extract_film
    make_film(tmp_path / "film", n=5)
    monkeypatch.setattr(frames, "DECODE_AHEAD", True)
    extract_film(tmp_path / "film", tmp_path / "a.csv")
    monkeypatch.setattr(frames, "DECODE_AHEAD", False)
    monkeypatch.setattr(roundel, "SEARCH_THREADS", 1)
    extract_film(tmp_path / "film", tmp_path / "b.csv")
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()


def test_step_function_approximation_is_within_its_bound():
    # the erf step's Phi from the density's exponential (Abramowitz & Stegun 7.1.26): 7.5e-8 at most
    from scipy.special import ndtr
    from dropfilm.locate.edges import _phi_from_exp
    z = np.linspace(-12.0, 12.0, 480001)
    err = np.abs(_phi_from_exp(z, np.exp(-0.5 * z * z)) - ndtr(z))
    assert err.max() < 7.5e-8
    assert _phi_from_exp(np.zeros(1), np.ones(1))[0] == pytest.approx(0.5, abs=1e-9)


def _noisy_steps(rng, n=400, ramp=0.0):
    from scipy.special import ndtr
    x = np.arange(12.0)
    x0 = 5.5 + rng.uniform(-1, 1, n)
    y = x[None, :] - x0[:, None]
    s = 0.9
    prof = 0.25 + 0.4 * ndtr(y / s) + ramp * (y * ndtr(y / s) + s * np.exp(-0.5 * (y / s) ** 2) / np.sqrt(2 * np.pi))
    return x, x0, prof + rng.normal(0, 0.01, prof.shape)


def test_warm_started_refit_converges_where_the_cold_one_does():
    # a refit started from a fit of nearly the same profiles (FilmReader.finish, the sky's slope taken
    # out) lands where a cold start does, well within the edges' own errors
    rng = np.random.default_rng(4)
    x, x0, prof = _noisy_steps(rng, ramp=-0.02)
    first = fit_erf_edges(prof, x, ramp=True)
    d = np.full(len(prof), float(np.median(first.ramp[first.ok])))
    cold = fit_erf_edges(prof, x, ramp=d)
    warm = fit_erf_edges(prof, x, ramp=d, start=first)
    ok = cold.ok & warm.ok
    assert ok.mean() > 0.95
    assert np.max(np.abs(warm.x0[ok] - cold.x0[ok]) / cold.sigma_x0[ok]) < 0.05
    np.testing.assert_allclose(warm.sigma_x0[ok], cold.sigma_x0[ok], rtol=1e-2)
    assert np.sqrt(np.mean((warm.x0[ok] - x0[ok]) ** 2)) < 1.5 * np.median(cold.sigma_x0[ok])
    # a start without its levels (an EdgeFit made elsewhere) takes them from the profiles
    from dataclasses import replace
    bare = fit_erf_edges(prof, x, ramp=d, start=replace(first, level=None))
    assert np.max(np.abs(bare.x0[ok] - cold.x0[ok]) / cold.sigma_x0[ok]) < 0.05


def test_threaded_store_search_finds_what_a_sequential_one_does(tmp_path, monkeypatch):
    from dropfilm.locate.store import search_store
    make_film(tmp_path / "film", n=1)
    gray = to_gray(frames.read_frame(list_frames(tmp_path / "film")[0].path))
    H, W = gray.shape
    monkeypatch.setattr(roundel, "SEARCH_THREADS", 1)
    seq = search_store(gray, length_px=W / 3.0, radius_px=W / 60.0, flying_left=False)
    monkeypatch.setattr(roundel, "SEARCH_THREADS", 2)
    par = search_store(gray, length_px=W / 3.0, radius_px=W / 60.0, flying_left=False)
    assert seq and par and seq == par


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="thread priorities are Linux's")
def test_decoders_run_nicer_than_the_measuring_thread(tmp_path):
    # the measurer is the critical path: the decode-ahead threads yield the cores to it
    import os
    import threading
    files = _write_frames(tmp_path, n=4, broken=())
    seen = []

    def convert(img):
        seen.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
        return to_gray(img)

    mine = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    out = list(iter_frames(files, prefetch=True, convert=convert))
    assert len(out) == 4 and len(seen) == 4
    assert all(p == min(mine + frames.DECODE_NICE, 19) for p in seen)
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == mine     # the caller's is untouched


SPEED_FRAMES = 12
SPEED_BOUND = 2.3     # extraction / plain decode loop, best of 3, on these 12 frames, where the first frame's
                      # whole-frame searches weigh more than on the benchmark's 40. Measured on this kind of 2-core
                      # machine, idle: 1.76-1.83x (the edge fits compiled); 2.60-2.78x with the decode-ahead threads
                      # off, the regression this guards against.


def test_extraction_keeps_up_with_decoding(tmp_path):
    """The small version of the speed benchmark: 12 frames of 1600 x 1200 colour PNG, the reader's
    time against a plain cv2.imread loop over the same files, in the same process."""
    import time
    import synth
    from dropfilm.extract import extract_film
    film = tmp_path / "film"
    synth.render_film("clean-a", film, seed=0, overrides={"camera": {"width_px": 1600, "height_px": 1200},
                                                          "frames": SPEED_FRAMES,
                                                          "degrade": {"blur_sigma_px": 1.0, "grain_percent": 3.0}})
    files = sorted(film.glob("frame_*.png"))
    ratios = []
    for _ in range(3):
        t0 = time.perf_counter()
        for f in files:
            cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        dec = time.perf_counter() - t0
        t0 = time.perf_counter()
        s = extract_film(film, tmp_path / "t.csv")
        ratios.append((time.perf_counter() - t0) / dec)
    assert s.n_usable == SPEED_FRAMES
    assert min(ratios) <= SPEED_BOUND, ratios
