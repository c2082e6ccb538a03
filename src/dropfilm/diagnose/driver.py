"""The diagnosis itself (:func:`diagnose`): forward selection over the catalog, round by round."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import multiprocessing
import os
import pickle
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from dropfilm import workers as worker_state
from dropfilm.diagnose.noise import noise_floor
from dropfilm.diagnose.records import CandidateTest, Diagnosis
from dropfilm.diagnose.residuals import analyse_length, analyse_residuals
from dropfilm.diagnose.selection import (_beyond_noise, _delta_aicc,
                                         _effect_param_names, _n_free, _significance_std,
                                         absorbed_by_coefficients, aicc, channel_rms, confounding,
                                         inadequate_channels, weighted_ssr)
from dropfilm.diagnose.starts import DATA_STARTS, FitFunction, _default_fit, _fit_from_starts
from dropfilm.diagnose.text import (LENGTH_WORDS, _absorbed_group, _confounded_group, _finding, _rival_group,
                                    per_drop_summary)
from dropfilm.diagnose.thresholds import DELTA_AICC, RIVAL_AICC, Z_MIN
from dropfilm.effects import Effect, catalog, ordered
from dropfilm.errors import InputError
from dropfilm.workers import check_workers, init_single_thread

log = logging.getLogger(__name__)


def _test_candidate(drops, fit_fn, current_effects, current_fit, current_aicc, effect, noise, rnd) -> tuple:
    """Refit with ``effect`` added; returns (CandidateTest, fit or None)."""
    effects = ordered(list(current_effects) + [effect])
    units = dict(zip(effect.param_names, effect.units))
    try:
        fit, reference, failed, excess = _fit_from_starts(drops, fit_fn, effects, current_fit, effect, noise,
                                                          current_effects)
    except (RuntimeError, ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        log.warning("diagnose: refit with %s failed: %s", effect.id, exc)
        return CandidateTest(id=effect.id, name=effect.name, explanation=effect.explanation, round=rnd,
                             parameters={}, std_errors={}, units=units, delta_aicc=math.nan, aicc=math.nan,
                             z=math.nan, rms={}, significant=False, confounded_with=(),
                             failed=str(exc).splitlines()[0] if str(exc) else type(exc).__name__), None
    wssr, n = weighted_ssr(fit, drops, noise)
    a = aicc(wssr, n, _n_free(fit))
    names = list(fit.param_names)
    std = _significance_std(fit)
    params, errs, zs = {}, {}, []
    null = dict(zip(effect.param_names, effect.null_values))
    for full, short in _effect_param_names(fit, effect):
        i = names.index(full)
        v, s = float(fit.estimate[i]), float(std[i])
        params[short], errs[short] = v, s
        base = short.split("@")[0]
        if base in effect.key_params and s > 0 and math.isfinite(s):
            zs.append(abs(v - null[base]) / s)
    z = max(zs) if zs else 0.0
    delta = _delta_aicc(fit, reference, drops, noise)
    conf = tuple(confounding(fit, effect, effects))
    significant = bool(delta < DELTA_AICC and z > Z_MIN) and not failed
    absorbed = () if failed else absorbed_by_coefficients(fit, effect, effects)
    test = CandidateTest(id=effect.id, name=effect.name, explanation=effect.explanation, round=rnd,
                         parameters=params, std_errors=errs, units=units, delta_aicc=delta, aicc=a, z=z,
                         rms=channel_rms(fit, drops), significant=significant and not conf,
                         confounded_with=conf, failed=failed, absorbed=absorbed, nested_excess=excess)
    return test, (None if failed else fit)


# The candidates of a round are independent refits of the same model (each several seconds to a
# minute of output-error fitting), so they run in worker processes (``spawn``: a fresh interpreter,
# no threads or locks inherited) when there are cores for them; the results are the same as in
# one process, bit for bit, and come back in the catalog's order.
DIAGNOSE_WORKERS: int | None = None        # None: the CPU count


def _pool_for(fit_fn, drops, workers: int | None, n_tasks: int):
    """A process pool for a round's candidate refits, or None where they run in this process
    (one worker, one task, a fit function or data that cannot be sent to another process, or this
    process itself a one-core worker of a pool: :data:`dropfilm.workers.IN_WORKER`)."""
    if workers is None:
        workers = 1 if worker_state.IN_WORKER else (DIAGNOSE_WORKERS or os.cpu_count() or 1)
    n = min(int(workers), n_tasks)
    if n < 2:
        return None
    try:
        pickle.dumps((fit_fn, drops))
    except (pickle.PicklingError, AttributeError, TypeError):
        log.debug("diagnose: the fit function or the drops cannot be pickled; candidates run in this process")
        return None
    return ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                               initializer=init_single_thread,
                               initargs=worker_state.pool_initargs(worker_state.log_setup()))


def _cost_order(effect: Effect) -> int:
    """How many fits a candidate's test makes (its starts): the longest are submitted first."""
    return len(effect.starts) + (1 if effect.id in DATA_STARTS else 0)


def _refit_candidates(pool, args: list, effects: list) -> tuple[list, object]:
    """``_test_candidate(*a)`` for each of a round's ``args``, in order: in ``pool``'s workers (the
    candidates with the most starts submitted first) when there are two or more, else here.
    Returns the results and the pool to use next (None once its workers have failed)."""
    if pool is not None and len(args) > 1:
        order = sorted(range(len(args)), key=lambda i: -_cost_order(effects[i]))
        try:
            futures = {i: pool.submit(_test_candidate, *args[i]) for i in order}
            return [futures[i].result() for i in range(len(args))], pool
        except BrokenProcessPool as exc:
            # e.g. a script without the ``if __name__ == "__main__":`` guard that ``spawn`` needs
            log.warning("diagnose: the worker processes failed (%s); the candidates are refitted in "
                        "this process", exc)
            pool = None
    return [_test_candidate(*a) for a in args], pool


@dataclass
class _Search:
    """The forward selection's state: the working model and what the rounds have decided."""

    current_effects: list
    current_fit: object
    current_aicc: float
    decided: dict = field(default_factory=dict)       # effect id -> its latest CandidateTest
    selected: list = field(default_factory=list)
    confounded: list = field(default_factory=list)    # {"ids": [...], "text": ...}
    rounds: list = field(default_factory=list)        # per round, the tuple of its CandidateTests

    def grouped(self, eid: str) -> bool:
        return any(eid in c["ids"] for c in self.confounded)


def diagnose(drops: Sequence, *, candidates: Sequence[Effect] | None = None, fit: FitFunction | None = None,
             baseline=None, max_rounds: int = 4, workers: int | None = None) -> Diagnosis:
    """Locate the model's mismatch with the film and test the candidate effects.

    Parameters
    ----------
    drops : the drops (``dropfilm.identify.Drop``) of one pooled identification.
    candidates : effects to test; default the modelled effects of
        :func:`dropfilm.effects.catalog` for the first drop's film (apparent mass
        referred to the baseline fit's C_M).
    fit : ``fit(drops, effects=..., start=...) -> Identification``; default
        :func:`dropfilm.identify.output_error`.
    baseline : an already computed baseline fit (no effects), to save one fit. An equation-error
        fit is not one: the candidates are output-error refits, compared with the baseline's
        re-simulation, so the diagnosis then fits its own output-error baseline.
    max_rounds : at most this many effects join the model.
    workers : processes for each round's candidate refits (default :data:`DIAGNOSE_WORKERS`,
        the CPU count; 1: all in this process). The result does not depend on it.

    Returns
    -------
    :class:`Diagnosis`.
    """
    drops = list(drops)
    if not drops:
        raise InputError("diagnose: no trajectories given")
    fit_fn = fit or _default_fit
    noise = _checked_noise_floor(drops)
    if baseline is not None and getattr(baseline, "method", "output-error") != "output-error":
        # (an equation-error fit re-simulated misses the film by more than the output-error minimum:
        # every candidate refitted by output-error would seem to explain the difference)
        log.info("diagnose: the baseline given is an %s fit; the diagnosis fits its own output-error baseline",
                 baseline.method)
        baseline = None
    base = baseline if baseline is not None else fit_fn(drops, effects=(), start=None)
    wssr, n = weighted_ssr(base, drops, noise)
    base_aicc = aicc(wssr, n, _n_free(base))
    base_mismatched = inadequate_channels(base, drops, noise)
    base_res = _beyond_noise(analyse_residuals(base, drops, noise), base_mismatched)
    candidates = _modelled_candidates(candidates, drops, base)

    search = _Search(current_effects=[], current_fit=base, current_aicc=base_aicc)
    _run_rounds(search, drops, fit_fn, noise, base, base_mismatched, candidates, max_rounds, workers)
    if base_mismatched:              # (no mismatch: nothing an effect could be confounded in explaining)
        _confounded_in_own_test(search)
    _absorbed_groups(search)
    # An effect in a confounded group is not claimed, even if a later round found it significant.
    search.selected = [sid for sid in search.selected if not search.grouped(sid)]
    _keep_claimed(search, drops, fit_fn, noise, base, base_aicc)
    return _record(search, drops, noise, base, base_aicc, base_res, candidates)


def _checked_noise_floor(drops: list) -> dict:
    """:func:`noise_floor`, or InputError where a channel's cannot be estimated."""
    noise = noise_floor(drops)
    for c, v in noise.items():
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{drops[0].source or drops[0].name}: cannot estimate the {c} noise floor "
                             f"(needs runs of 4 consecutive usable frames with varying values)")
    return noise


def _modelled_candidates(candidates, drops: list, base) -> list[Effect]:
    """The modelled effects among ``candidates``; None: the catalog's for the first drop's film, apparent
    mass referred to the baseline fit's C_M."""
    if candidates is None:
        cat = catalog(drops[0].cfg, reference_cm=tuple(np.asarray(base.estimate[6:13], float)))
        candidates = [e for e in cat.values() if e.modelled]
    return [e for e in candidates if e.modelled]


def _run_rounds(search: _Search, drops, fit_fn, noise: dict, base, base_mismatched, candidates,
                max_rounds: int, workers: int | None) -> None:
    """Forward selection: each round refits every remaining candidate on the working model and the
    best significant one joins it, until none is significant, none remains or ``max_rounds``."""
    remaining = list(candidates)
    pool = _pool_for(fit_fn, drops, workers, len(remaining))     # the rounds after the first retest fewer
    with pool if pool is not None else contextlib.nullcontext():
        for rnd in range(1, max_rounds + 1):
            if not remaining:
                break
            current = search.current_fit
            mismatched = base_mismatched if current is base else inadequate_channels(current, drops, noise)
            args = [(drops, fit_fn, list(search.current_effects), current, search.current_aicc, e, noise, rnd)
                    for e in remaining]
            results, pool = _refit_candidates(pool, args, remaining)
            tests = [t for t, _ in results]
            fits = {e.id: f for e, (_, f) in zip(remaining, results)}
            search.decided.update((t.id, t) for t in tests)
            if not mismatched:
                # nothing beyond the noise to explain: the refits are listed for the record, none significant
                tests = [dataclasses.replace(t, significant=False) for t in tests]
                search.decided.update((t.id, t) for t in tests)
                search.rounds.append(tuple(tests))
                break
            search.rounds.append(tuple(tests))
            remaining = _join_best(search, tests, fits, remaining)
            if remaining is None:
                break


def _join_best(search: _Search, tests: list, fits: dict, remaining: list) -> list | None:
    """The round's best significant candidate (by the criteria, confounded or not) joins the working
    model; it is selected unless it is confounded or has rivals. Returns the candidates to retest next
    round, or None when none was significant."""
    strong = [t for t in tests if t.delta_aicc < DELTA_AICC and t.z > Z_MIN and fits[t.id] is not None]
    if not strong:
        return None
    best = min(strong, key=lambda t: t.delta_aicc)
    # Rivals: other significant candidates that explain the same mismatch about as well
    # (delta AICc within RIVAL_AICC of the best): the data cannot say which of them it is.
    rivals = [t for t in strong if t.id != best.id and t.delta_aicc - best.delta_aicc < RIVAL_AICC]
    search.current_effects.append(next(e for e in remaining if e.id == best.id))
    search.current_fit, search.current_aicc = fits[best.id], best.aicc
    for t in rivals:
        search.confounded.append(_rival_group(best, t))
        if t.confounded_with:
            search.confounded.append(_confounded_group(t))
    if best.confounded_with:
        search.confounded.append(_confounded_group(best, joined=True))
    elif not rivals:
        search.selected.append(best.id)
    # Later rounds retest only the candidates this round supported at all (delta AICc < 0): one that
    # cannot beat its own penalty alone is not expected to once another effect has taken up part of the
    # residual, and each refit costs a full output-error fit.
    supported = {t.id for t in tests if math.isfinite(t.delta_aicc) and t.delta_aicc < 0}
    return [e for e in remaining if e.id != best.id and e.id in supported]


def _confounded_in_own_test(search: _Search) -> None:
    """Candidates never significant but confounded in their own test (the round in which they improved
    the fit most): their group is reported too."""
    strongest: dict[str, CandidateTest] = {}
    for rnd_tests in search.rounds:
        for t in rnd_tests:
            if math.isfinite(t.delta_aicc) and (t.id not in strongest or t.delta_aicc < strongest[t.id].delta_aicc):
                strongest[t.id] = t
    for t in strongest.values():
        if t.id in search.selected or search.grouped(t.id):
            continue
        if t.confounded_with and t.delta_aicc < DELTA_AICC and not t.failed:
            search.confounded.append(_confounded_group(t))


def _absorbed_groups(search: _Search) -> None:
    """An effect the coefficients can absorb at a plausible size (absorbed_by_coefficients: the camera
    speed on one drop) is reported confounded even when it is not significant, mismatch or not: a model
    that fits within the noise is then no evidence that the effect is absent."""
    for t in search.decided.values():
        if t.absorbed and t.id not in search.selected and not search.grouped(t.id):
            search.confounded.append(_absorbed_group(t))


def _keep_claimed(search: _Search, drops, fit_fn, noise: dict, base, base_aicc: float) -> None:
    """The final model holds the claimed effects only: a confounded effect helped the search (its
    structure was not left for another effect to take) but is not claimed, so it must not move the
    coefficients reported."""
    claimed = [e for e in search.current_effects if e.id in search.selected]
    if len(claimed) == len(search.current_effects):
        return
    if claimed:
        refit = fit_fn(drops, effects=ordered(claimed), start=search.current_fit)
        search.current_fit, search.current_aicc = refit, aicc(*weighted_ssr(refit, drops, noise), _n_free(refit))
    else:
        search.current_fit, search.current_aicc = base, base_aicc
    search.current_effects = claimed


def _located(res, length_list: list, prefix: str = "", suffix: str = "", shape: bool = False) -> tuple:
    """The structured residuals of ``res`` and ``length_list`` as diagnosis.json's mismatch records."""
    out = []
    for r, words in [(r, "") for r in res] + [(r, suffix) for r in length_list]:
        if r.structured:
            d = {"channel": r.channel, "frames": list(r.frames) if r.frames else []}
            if shape:
                d["shape"] = r.shape
            d["text"] = prefix + r.text() + words
            out.append(d)
    return tuple(out)


def _record(search: _Search, drops, noise: dict, base, base_aicc: float, base_res, candidates) -> Diagnosis:
    """The :class:`Diagnosis` of a finished search."""
    fit, effects = search.current_fit, search.current_effects
    final_res = (_beyond_noise(analyse_residuals(fit, drops, noise), inadequate_channels(fit, drops, noise))
                 if effects else base_res)
    final_rms = channel_rms(fit, drops)
    base_rms = channel_rms(base, drops)
    length_res = analyse_length(drops)
    length_list = [length_res] if length_res is not None and length_res.structured else []
    mismatches = _located(base_res, length_list)
    unexplained = _located(final_res, length_list, prefix="located but unexplained: ", suffix=LENGTH_WORDS,
                           shape=True)
    finding = _finding(base_res, final_res, search.decided, search.selected, search.confounded, base_rms,
                       final_rms, base_aicc, search.current_aicc)
    if length_list:
        finding += " The " + length_list[0].text()[4:] + LENGTH_WORDS + "."
    decided = search.decided
    estimates = {e.id: {"parameters": decided[e.id].parameters, "std_errors": decided[e.id].std_errors,
                        "units": decided[e.id].units} for e in effects}
    return Diagnosis(
        noise=noise, baseline_rms=base_rms, baseline_aicc=base_aicc, baseline_residuals=tuple(base_res),
        mismatches=mismatches, candidates=tuple(decided[e.id] for e in candidates), rounds=tuple(search.rounds),
        selected=tuple(search.selected), confounded=tuple(search.confounded), unexplained=unexplained,
        final_rms=final_rms, final_aicc=search.current_aicc, final_residuals=tuple(final_res),
        final_effects=tuple(e.id for e in effects), finding=finding, length_residual=length_res,
        baseline_coefficients=dict(base.coefficients), final_coefficients=dict(fit.coefficients),
        final_std_errors=dict(fit.std_errors), effect_estimates=estimates,
        baseline_fit=base, final_fit=fit)


def diagnose_command(trajectories: Sequence[Path], *, config: Path | None = None, output: Path,
                     workers: int | None = None) -> str:
    """`dropfilm diagnose TRAJ.csv [...] -o diagnosis.json [--workers N]`: returns the text to print."""
    from dropfilm.identify import load_drops
    from dropfilm.trajectory import atomic_write_text
    check_workers(workers)
    drops = load_drops(trajectories, config=config)
    result = diagnose(drops, workers=workers)
    output = Path(output)
    atomic_write_text(output, result.to_json())
    lines = [f"wrote {output}", result.finding]
    if result.selected:
        lines.append("selected: " + ", ".join(result.selected))
    for eid, est in result.effect_estimates.items():
        for line in per_drop_summary(est.get("parameters", {}), est.get("units", {})):
            lines.append(f"  {eid}: {line}")
    for c in result.confounded:
        lines.append("confounded: " + " / ".join(c["ids"]))
    return "\n".join(lines)
