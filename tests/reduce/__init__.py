"""The reduction (dropfilm.reduce, Eqs. 1-4): pixels to the c.g. trajectory, its error covariance and origin."""
