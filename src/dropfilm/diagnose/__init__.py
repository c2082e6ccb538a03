"""Missing physics: locate where the identified model misses the film, test the catalog.

Three steps, each on the output-error fit of :func:`dropfilm.identify.output_error`:

1. **Locate** (:func:`analyse_residuals`). The residual (measured - re-simulated)
   of every channel (x_m, z_m, theta_deg) is compared with the measurement noise
   estimated from the frames themselves (:func:`noise_floor`: the larger of the third
   differences of consecutive frames, which cancel any smooth trajectory, and the RMS of
   the reader's per-frame standard errors), tested for structure
   (excess over the noise, Ljung-Box whiteness, Wald-Wolfowitz runs, linear
   trend) and described by projecting it on shape templates (t^2 growth, drift,
   offset, a step at release, decay with separation, oscillation). The frames
   where a smoothed residual stands above the noise are reported.
2. **Test** (:func:`diagnose`). Forward selection over the effect catalog
   (:mod:`dropfilm.effects`): each candidate is refitted with every coefficient
   floating and compared by AICc (small-sample Akaike criterion) with the current
   model; a candidate is significant when delta AICc < ``DELTA_AICC`` and one of
   its key parameters is more than ``Z_MIN`` standard errors from "absent".
   The best significant candidate joins the model and the rest are tested again,
   until nothing more is significant.
3. **Confounding**. From the refit's correlation matrix, an effect parameter
   correlated above ``CONFOUNDED_R`` with an aerodynamic coefficient, another
   effect's parameter, or with the overall scale of the coefficients, and left
   by that correlation within ``Z_SEPARATE`` standard errors of "absent", cannot
   be told apart from them by these data: the effect is reported in ``confounded``
   with the measurement that would separate it, and not claimed in ``selected``
   (it still joins the working model when significant, so that its structure is
   not mistaken for another effect's). Two significant candidates whose delta AICc
   lie within ``RIVAL_AICC`` of each other explain the same mismatch about equally
   well: the pair is reported confounded and neither is claimed.

The delta AICc of a candidate counts each channel's likelihood term at the
effective sample size of its refit's residuals (n over the integrated
autocorrelation time), so that bending the model towards a reader's slowly wandering
errors is not taken for physics (:func:`_delta_aicc`).

AICc: with the channels weighted by their noise floors sigma_c (fixed for the
whole diagnosis) and a common unknown scale, -2 ln L = N ln(WSSR/N) + const, so
AICc = N ln(WSSR/N) + 2k + 2k(k+1)/(N-k-1), N the number of measurements and k
the number of free parameters (coefficients, initial states, effect parameters).

The package, in the order the steps use it: :mod:`~dropfilm.diagnose.noise` (the noise floor),
:mod:`~dropfilm.diagnose.thresholds`, :mod:`~dropfilm.diagnose.residuals` (residual tests and
shapes), :mod:`~dropfilm.diagnose.selection` (AICc, significance, confounding),
:mod:`~dropfilm.diagnose.starts` (a candidate's starts: the global stage of its refit),
:mod:`~dropfilm.diagnose.records` (the records and diagnosis.json), :mod:`~dropfilm.diagnose.text`
(the finding in words) and :mod:`~dropfilm.diagnose.driver` (:func:`diagnose`, the rounds and
their worker processes). Every name is importable from :mod:`dropfilm.diagnose` itself.
"""

from __future__ import annotations

from dropfilm.diagnose.noise import (CHANNELS, SIGMA_COLUMNS, _floor, _third_differences,
                                     noise_floor)  # noqa: F401
from dropfilm.diagnose.thresholds import (CONFOUNDED_R, DELTA_AICC, FRAME_Z, P_STRUCTURE, RIVAL_AICC,
                                          SMOOTH_FRAMES, Z_MIN, Z_SEPARATE)  # noqa: F401
from dropfilm.diagnose.text import (CHANNEL_UNITS, CHANNEL_WORDS, LENGTH_WORDS, SEPARATING_MEASUREMENT,
                                    SHAPE_WORDS, _confounded_group, _finding, _fmt, _partner_label,
                                    _rms_words, _separating, _summary_value, per_drop_summary)  # noqa: F401
from dropfilm.diagnose.records import (CandidateTest, ChannelResidual, Diagnosis, _num)  # noqa: F401
from dropfilm.diagnose.residuals import (LENGTH, _describe, _flag_frames, _pooled_series_tests, _runs,
                                         _templates, analyse_length, analyse_residuals, describe_shape,
                                         ljung_box_p, residuals_of)  # noqa: F401
from dropfilm.diagnose.selection import (NESTED_TOLERANCE, Z_FLAT, _beyond_noise, _channel_ssr, _delta_aicc,
                                         _effect_param_names, _n_free, _reaches, _scale_correlation,
                                         _significance_std, absorbed_by_coefficients, aicc, channel_rms,
                                         confounding, effective_fraction, inadequate_channels, nested_excess,
                                         weighted_ssr)  # noqa: F401
from dropfilm.diagnose.starts import (DATA_STARTS, FitFunction, _absent, _coefficients_at_rate, _default_fit,
                                      _ejection_start, _fit_from_starts, _projection_start, _start_with,
                                      _start_with_per_drop)  # noqa: F401
from dropfilm.diagnose.driver import (DIAGNOSE_WORKERS, _cost_order, _pool_for, _refit_candidates,
                                      _test_candidate, diagnose, diagnose_command)  # noqa: F401
