"""Uncertainty: what a calibration's covariance says, and the best any calibrator can do.

- :mod:`calib.uncertainty.parameters`: the covariance of any result at its own parameters
  (the covariance itself is the leaf :mod:`calib.covariance`);
- :mod:`calib.uncertainty.projection`: the covariance propagated to pixels over the image;
- :mod:`calib.uncertainty.bound`: the Cramer-Rao bound of the views;
- :mod:`calib.uncertainty.cli`: ``zhangbench uncertainty``.
"""
