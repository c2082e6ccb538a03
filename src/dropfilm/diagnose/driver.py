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
from dropfilm.diagnose.text import (LENGTH_WORDS, SEPARATING_MEASUREMENT, _confounded_group, _finding,
                                    _partner_label, _separating, per_drop_summary)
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
    baseline : an already computed baseline fit (no effects), to save one fit.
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
    noise = noise_floor(drops)
    for c, v in noise.items():
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{drops[0].source or drops[0].name}: cannot estimate the {c} noise floor "
                             f"(needs runs of 4 consecutive usable frames with varying values)")
    base = baseline if baseline is not None else fit_fn(drops, effects=(), start=None)
    wssr, n = weighted_ssr(base, drops, noise)
    base_aicc = aicc(wssr, n, _n_free(base))
    base_mismatched = inadequate_channels(base, drops, noise)
    base_res = _beyond_noise(analyse_residuals(base, drops, noise), base_mismatched)
    if candidates is None:
        cat = catalog(drops[0].cfg, reference_cm=tuple(np.asarray(base.estimate[6:13], float)))
        candidates = [e for e in cat.values() if e.modelled]
    candidates = [e for e in candidates if e.modelled]

    current_effects: list[Effect] = []
    current_fit, current_aicc = base, base_aicc
    decided: dict[str, CandidateTest] = {}
    selected: list[str] = []
    confounded: list[dict] = []
    rounds = []
    remaining = list(candidates)
    adequate_baseline = not base_mismatched
    pool = _pool_for(fit_fn, drops, workers, len(remaining))     # the rounds after the first retest fewer
    with pool if pool is not None else contextlib.nullcontext():
        for rnd in range(1, max_rounds + 1):
            if not remaining:
                break
            mismatched = base_mismatched if current_fit is base else inadequate_channels(current_fit, drops, noise)
            args = [(drops, fit_fn, list(current_effects), current_fit, current_aicc, e, noise, rnd) for e in remaining]
            results, pool = _refit_candidates(pool, args, remaining)
            tests = []
            fits = {}
            for e, (t, f) in zip(remaining, results):
                tests.append(t)
                fits[e.id] = f
                decided[e.id] = t
            if not mismatched:
                # nothing beyond the noise to explain: the refits are listed for the record, none significant
                tests = [dataclasses.replace(t, significant=False) for t in tests]
                for t in tests:
                    decided[t.id] = t
                rounds.append(tuple(tests))
                break
            rounds.append(tuple(tests))
            # Significant by the criteria, confounded or not: the best one joins the working model.
            strong = [t for t in tests if t.delta_aicc < DELTA_AICC and t.z > Z_MIN and fits[t.id] is not None]
            if not strong:
                break
            best = min(strong, key=lambda t: t.delta_aicc)
            # Rivals: other significant candidates that explain the same mismatch about as well
            # (delta AICc within RIVAL_AICC of the best): the data cannot say which of them it is.
            rivals = [t for t in strong if t.id != best.id and t.delta_aicc - best.delta_aicc < RIVAL_AICC]
            eff = next(e for e in remaining if e.id == best.id)
            current_effects.append(eff)
            current_fit, current_aicc = fits[best.id], best.aicc
            # Later rounds retest only the candidates this round supported at all
            # (delta AICc < 0): one that cannot beat its own penalty alone is not
            # expected to once another effect has taken up part of the residual,
            # and each refit costs a full output-error fit.
            supported = {t.id for t in tests if math.isfinite(t.delta_aicc) and t.delta_aicc < 0}
            remaining = [e for e in remaining if e.id != best.id and e.id in supported]
            for t in rivals:
                confounded.append({"ids": [best.id, t.id], "text": (
                    f"{best.id} and {t.id} explain the same mismatch about equally well (delta AICc "
                    f"{best.delta_aicc:.1f} and {t.delta_aicc:.1f}): these data cannot tell them apart. "
                    f"{_separating(best.id)} or {_separating(t.id)[:1].lower()}{_separating(t.id)[1:]} would.")})
                if t.confounded_with:
                    confounded.append(_confounded_group(t, "would improve the fit"))
            if best.confounded_with:
                ids = [best.id] + list(dict.fromkeys(_partner_label(p) for _, p, _ in best.confounded_with))
                pairs = ", ".join(f"{a} with {b} (r = {r:+.3f})" for a, b, r in best.confounded_with)
                confounded.append({"ids": ids, "text": (
                    f"{best.id} improves the fit (delta AICc = {best.delta_aicc:.1f}) but its parameters are "
                    f"correlated with what the model already fits: {pairs}; these data cannot tell them apart. "
                    f"{SEPARATING_MEASUREMENT.get(best.id, 'An independent measurement')[:1].upper()}"
                    f"{SEPARATING_MEASUREMENT.get(best.id, 'an independent measurement')[1:]} would separate them.")})
            elif not rivals:
                selected.append(best.id)
    # Candidates never significant but confounded in their own test (the round in which
    # they improved the fit most): report the group too.
    strongest: dict[str, CandidateTest] = {}
    for rnd_tests in rounds:
        for t in rnd_tests:
            if math.isfinite(t.delta_aicc) and (t.id not in strongest or t.delta_aicc < strongest[t.id].delta_aicc):
                strongest[t.id] = t
    for t in strongest.values():
        if adequate_baseline:
            break                     # no mismatch: nothing an effect could be confounded in explaining
        if t.id in selected or any(t.id in c["ids"] for c in confounded):
            continue
        if t.confounded_with and t.delta_aicc < DELTA_AICC and not t.failed:
            ids = [t.id] + list(dict.fromkeys(_partner_label(p) for _, p, _ in t.confounded_with))
            pairs = ", ".join(f"{a} with {b} (r = {r:+.3f})" for a, b, r in t.confounded_with)
            confounded.append({"ids": ids, "text": (
                f"{t.id} would improve the fit (delta AICc = {t.delta_aicc:.1f}) but {pairs}: the data cannot "
                f"separate them; {SEPARATING_MEASUREMENT.get(t.id, 'an independent measurement')} would.")})
    # An effect the coefficients can absorb at a plausible size (absorbed_by_coefficients: the camera
    # speed on one drop) is reported confounded even when it is not significant, mismatch or not: a
    # model that fits within the noise is then no evidence that the effect is absent.
    for t in decided.values():
        if not t.absorbed or t.id in selected or any(t.id in c["ids"] for c in confounded):
            continue
        partners = list(dict.fromkeys(_partner_label(p) for _, p, _, _, _ in t.absorbed if p))
        pairs = "; ".join(
            f"{a.split('.', 1)[1]} = {t.parameters.get(a.split('.', 1)[1], math.nan):.4g} +- "
            f"{t.std_errors.get(a.split('.', 1)[1], math.nan):.2g}, plausible {lo:.4g} to {hi:.4g}"
            + (f", correlated with {p} (r = {r:+.3f})" if p else "") for a, p, r, lo, hi in t.absorbed)
        confounded.append({"ids": [t.id] + partners, "text": (
            f"{t.name.capitalize()} ({t.id}) could hide in the coefficients: {pairs}. A size of it in that range "
            f"fits these data about as well as none, the coefficients ({', '.join(partners) or 'all'}) absorbing "
            f"it, so these data cannot say whether it is there. {_separating(t.id)} would separate them.")})

    # An effect in a confounded group is not claimed, even if a later round found it significant.
    selected = [sid for sid in selected if not any(sid in c["ids"] for c in confounded)]
    # The final model holds the claimed effects only: a confounded effect helped the search
    # (its structure was not left for another effect to take) but is not claimed, so it must
    # not move the coefficients reported.
    claimed = [e for e in current_effects if e.id in selected]
    if len(claimed) != len(current_effects):
        if claimed:
            refit = fit_fn(drops, effects=ordered(claimed), start=current_fit)
            current_fit, current_aicc = refit, aicc(*weighted_ssr(refit, drops, noise), _n_free(refit))
        else:
            current_fit, current_aicc = base, base_aicc
        current_effects = claimed
    final_res = (_beyond_noise(analyse_residuals(current_fit, drops, noise),
                               inadequate_channels(current_fit, drops, noise)) if current_effects else base_res)
    final_rms = channel_rms(current_fit, drops)
    base_rms = channel_rms(base, drops)
    length_res = analyse_length(drops)
    length_list = [length_res] if length_res is not None and length_res.structured else []
    mismatches = tuple({"channel": r.channel, "frames": list(r.frames) if r.frames else [],
                        "text": r.text()} for r in list(base_res) + length_list if r.structured)
    unexplained = tuple({"channel": r.channel, "frames": list(r.frames) if r.frames else [],
                         "shape": r.shape, "text": "located but unexplained: " + r.text()}
                        for r in final_res if r.structured)
    unexplained += tuple({"channel": r.channel, "frames": list(r.frames) if r.frames else [],
                          "shape": r.shape, "text": "located but unexplained: " + r.text() + LENGTH_WORDS}
                         for r in length_list)
    finding = _finding(base_res, final_res, decided, selected, confounded, base_rms, final_rms,
                       base_aicc, current_aicc)
    if length_list:
        finding += " The " + length_list[0].text()[4:] + LENGTH_WORDS + "."
    estimates = {e.id: {"parameters": decided[e.id].parameters, "std_errors": decided[e.id].std_errors,
                        "units": decided[e.id].units} for e in current_effects}
    return Diagnosis(
        noise=noise, baseline_rms=base_rms, baseline_aicc=base_aicc, baseline_residuals=tuple(base_res),
        mismatches=mismatches, candidates=tuple(decided[e.id] for e in candidates), rounds=tuple(rounds),
        selected=tuple(selected), confounded=tuple(confounded), unexplained=unexplained,
        final_rms=final_rms, final_aicc=current_aicc, final_residuals=tuple(final_res),
        final_effects=tuple(e.id for e in current_effects), finding=finding, length_residual=length_res,
        baseline_coefficients=dict(base.coefficients), final_coefficients=dict(current_fit.coefficients),
        final_std_errors=dict(current_fit.std_errors), effect_estimates=estimates,
        baseline_fit=base, final_fit=current_fit)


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
