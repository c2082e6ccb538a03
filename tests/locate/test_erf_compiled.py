"""The compiled core of the edge fits (dropfilm.locate._erfgn, built by setup.py) fits what the NumPy code
fits: the same starts, steps, stopping rule and standard errors, one profile at a time in C.

For a cold start on ten-sample profiles (the store's long edges) the two agree to the last bits of NumPy's
own vector maths, which change between NumPy releases (bit for bit with the release the kernel was written
against, within 1e-6 with NumPy 2.4.6). Elsewhere
NumPy's einsum sums a profile's samples in another order (for other lengths, and for the subsets of
profiles still moving, which a warm start reaches at once), and a profile whose last step falls either
side of the 1e-3 px stopping rule ends up to about 1e-3 px elsewhere (its edge's standard error is some
0.1 px); the C code always sums in the order NumPy takes on a whole ten-sample batch.
"""

from __future__ import annotations

import shutil
import sysconfig
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.special import erf

from dropfilm.locate import edges

needs_compiled = pytest.mark.skipif(edges._erfgn is None, reason="dropfilm.locate._erfgn not built (no C compiler)")


def test_the_compiled_core_is_built_where_a_compiler_is():
    # setup.py builds it optionally: a machine with a C compiler must not silently fall back to NumPy
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(cc) is None:
        pytest.skip(f"no C compiler ({cc}) on this machine")
    if not (Path(sysconfig.get_paths()["include"]) / "Python.h").is_file():
        pytest.skip("no Python headers (Python.h) on this machine")
    assert edges._erfgn is not None and edges.USE_COMPILED


def _profiles(E, J, rng, *, shared=True, ramp=0.02, curve=0.0, blur=1.1, noise=0.02):
    x = np.arange(J, dtype=float)
    x0 = (J - 1) / 2 + rng.uniform(-1.2, 1.2, E)
    X = x if shared else x[None, :] + rng.uniform(-0.4, 0.4, (E, 1))
    y = (X if not shared else x[None, :]) - x0[:, None]
    prof = (0.2 + 0.5 * 0.5 * (1 + erf(y / (blur * np.sqrt(2)))) + ramp * y.clip(0) + curve * y.clip(0) ** 2
            + rng.normal(0, noise, (E, J)))
    return prof, X, x0


MODES = [dict(), dict(ramp=True), dict(ramp="d"), dict(fix_s=True, s0=1.1), dict(fix_s=True, s0="s", ramp="d"),
         dict(ramp="d", curve="q"), dict(ramp=True, curve=True)]


def _kw(mode, E, rng):
    out = dict(mode)
    if out.get("ramp") == "d":
        out["ramp"] = np.full(E, 0.02)
    if out.get("curve") == "q":
        out["curve"] = np.full(E, 0.001)
    if out.get("s0") == "s":
        out["s0"] = rng.uniform(1.0, 1.2, E)
    return out


def _both(monkeypatch, *args, **kw):
    monkeypatch.setattr(edges, "USE_COMPILED", False)
    ref = edges.fit_erf_edges(*args, **kw)
    monkeypatch.setattr(edges, "USE_COMPILED", True)
    return ref, edges.fit_erf_edges(*args, **kw)


FIELDS = ("x0", "sigma_x0", "s", "contrast", "noise", "ok", "ramp", "level")


@needs_compiled
@pytest.mark.parametrize("shared", [True, False])
@pytest.mark.parametrize("mode", range(len(MODES)))
def test_compiled_fits_are_numpys_on_ten_sample_profiles(monkeypatch, mode, shared):
    """The same starts, steps and stopping: the same accepted profiles, and every field within the last
    bits' difference of NumPy's own vector maths (its exp and its summation order change between releases:
    1e-15 px in most modes, 4e-7 px where the blur is free, against the fit's 1e-3 px stopping rule)."""
    rng = np.random.default_rng(10 * mode + shared)
    prof, X, truth = _profiles(401, 10, rng, shared=shared, ramp=0.0)     # (odd: a pair of SIMD lanes, one alone)
    prof[7] = np.nan                                  # a profile off the image: fails in both
    prof[9, :] = 0.5                                  # no edge at all (a singular system)
    ref, got = _both(monkeypatch, prof, X, **_kw(MODES[mode], 401, rng))
    assert np.array_equal(ref.ok, got.ok)
    for f in FIELDS:
        a, b = np.asarray(getattr(ref, f), float), np.asarray(getattr(got, f), float)
        assert np.allclose(a, b, rtol=1e-6, atol=1e-6, equal_nan=True), f
    assert not got.ok[7] and got.ok.mean() > 0.9
    if mode in (0, 3):                                # (the 4- and 3-parameter steps, flat far side)
        cr = 1.88 * np.sqrt(1.1) / (0.5 / 0.02)       # the edge's Cramer-Rao bound, px
        assert np.sqrt(np.mean((got.x0[got.ok] - truth[got.ok]) ** 2)) < 2.0 * cr


@needs_compiled
@pytest.mark.parametrize("J", [7, 11, 13, 15])
@pytest.mark.parametrize("mode", [0, 1, 3, 5])
def test_compiled_fits_agree_with_numpys_to_the_stopping_rule_on_other_lengths(monkeypatch, J, mode):
    rng = np.random.default_rng(J * 7 + mode)
    prof, X, _ = _profiles(300, J, rng)
    _agree(*_both(monkeypatch, prof, X, **_kw(MODES[mode], 300, rng)))


def _agree(ref, got):
    both = ref.ok & got.ok
    assert np.mean(ref.ok == got.ok) > 0.99 and both.mean() > 0.9
    assert np.max(np.abs(ref.x0[both] - got.x0[both])) < 3e-3           # (the stopping rule's 1e-3 px, thrice)
    assert np.median(np.abs(ref.x0[both] - got.x0[both])) < 1e-9          # and most profiles to rounding
    np.testing.assert_allclose(got.sigma_x0[both], ref.sigma_x0[both], rtol=0.02)


@needs_compiled
def test_compiled_warm_start_and_empty_batches(monkeypatch):
    rng = np.random.default_rng(5)
    prof, X, _ = _profiles(200, 10, rng)
    first = edges.fit_erf_edges(prof, X, ramp=True)
    d = np.full(200, float(np.median(first.ramp[first.ok])))
    for start in (first, replace(first, level=None)):         # (the level refitted from the start's shape)
        _agree(*_both(monkeypatch, prof, X, ramp=d, start=start))
    ref, got = _both(monkeypatch, np.empty((0, 10)), np.arange(10.0))
    assert got.x0.shape == ref.x0.shape == (0,)
    with pytest.raises(ValueError):                           # the C entry point checks its buffers' sizes
        edges._erfgn.fit(prof, X, *(np.zeros(3) for _ in range(8)), np.zeros(3, np.uint8), 10, 200, 1, 0, 0, 0,
                         4, 0.25, 6.0)


def test_the_numpy_code_can_be_chosen_from_the_environment():
    # DROPFILM_NO_COMPILED=1: the NumPy fits, as on a machine without a C compiler (to compare, or to rule
    # the compiled core out)
    import os
    import subprocess
    import sys
    code = "from dropfilm.locate import edges; print(edges.USE_COMPILED)"
    env = {**os.environ, "DROPFILM_NO_COMPILED": "1"}
    assert subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip() == "False"
    env["DROPFILM_NO_COMPILED"] = "0"
    assert subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip() == str(edges._erfgn is not None)
