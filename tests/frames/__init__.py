"""Frame listing and decoding (dropfilm.frames) and frames unlike the film's."""
