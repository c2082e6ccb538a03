"""The command line and what runs the stages: run, batch, report, config, workers, safe outputs, the first run."""
