"""The command line and what runs the stages: batch, report, config, workers, safe outputs (run and
batch end to end on rendered films, and the first run, are in tests/validation/)."""
