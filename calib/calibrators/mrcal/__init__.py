"""mrcal as a reference calibrator, on Debian's system Python (it is not in the virtual environment).

- :mod:`calib.calibrators.mrcal.client`: :func:`~calib.calibrators.mrcal.client.calibrate_mrcal`
  (corners out, the solution back, as a :class:`calib.result.CalibrationResult`);
- :mod:`calib.calibrators.mrcal.resident`: one long-lived server process per process, and its pipe;
- :mod:`calib.calibrators.mrcal.server`: the program the system Python runs (imports only mrcal
  and the standard library: never this package).
"""
