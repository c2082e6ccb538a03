"""The diagnosis's parts (dropfilm.diagnose): the noise floor, residual tests and shapes (the end-to-end
diagnoses are in tests/validation/)."""
