"""The diagnosis (dropfilm.diagnose): noise floor, residual tests, candidate refits, workers."""
