"""The diagnosis's thresholds: when a candidate is significant, confounded or a rival, and when a
residual is structured (written into diagnosis.json's ``thresholds``)."""

# Selection thresholds. delta AICc < -10 is "essentially no support" for the
# smaller model (Burnham & Anderson); 3 standard errors keeps a parameter that is
# merely absorbing noise out (two-sided p = 0.003).
DELTA_AICC = -10.0
Z_MIN = 3.0
# |correlation| above which two parameters may not be separable by the data, and
# the distance from "absent" (in standard errors, which carry the correlation)
# beyond which a correlated parameter is separated all the same (its error is
# then under 10 % of its value, half the 20 % tolerance).
CONFOUNDED_R = 0.95
Z_SEPARATE = 10.0
# Two candidates whose delta AICc differ by less than this explain a mismatch about
# equally well (Burnham & Anderson: beyond 10 the worse has essentially no support).
RIVAL_AICC = 10.0
# A residual test is "structured" below this p-value (three channels, four tests:
# about 1 % false alarms on a white residual).
P_STRUCTURE = 1e-3
# Frames: a 5-frame moving mean of the normalised residual beyond 3.5 of its sigmas
# (about 5 % chance of a false flag somewhere in 3 drops x 40 white frames).
SMOOTH_FRAMES = 5
FRAME_Z = 3.5
