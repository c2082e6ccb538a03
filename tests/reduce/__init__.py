"""The reduction (dropfilm.reduce, Eqs. 1-4): pixels to the c.g. trajectory and its origin (the statistics of
its error covariance are in tests/validation/)."""
