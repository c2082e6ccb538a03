"""The frame reader (dropfilm.locate, dropfilm.extract, dropfilm.inspect): roundel, aircraft edge, store, film-level refit."""
