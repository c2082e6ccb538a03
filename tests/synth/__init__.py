"""synth, the renderer of test films, against its truth."""
