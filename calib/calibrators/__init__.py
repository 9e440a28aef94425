"""Calibrators: observations -> :class:`calib.result.CalibrationResult`, by name.

- :mod:`calib.calibrators.registry`: the names (``zhang``, ``opencv``, ``mrcal``, plug-ins) and
  :func:`~calib.calibrators.registry.calibrate_observations`;
- :mod:`calib.calibrators.opencv`: OpenCV's ``calibrateCamera`` (the reference);
- :mod:`calib.calibrators.mrcal`: mrcal, on Debian's system Python (client, resident server, server);
- :mod:`calib.calibrators.plugins`: the calibrator side of plug-ins.

Our own calibrators are rooms of their own: :mod:`calib.zhang`, :mod:`calib.photometric`.
"""
