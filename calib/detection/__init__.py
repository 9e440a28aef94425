"""Detection: images -> observations (corners of a chessboard, ChArUco or circle grid, in pixels).

- :mod:`calib.detection.detect`: the dispatcher (:func:`~calib.detection.detect.detect_dataset`,
  ``detect_image_folder``, ``detect_points``), OpenCV's chessboard detectors and the corner ordering,
  the oracle detector (truth + noise);
- :mod:`calib.detection.targets`: ChArUco and circle-grid detection and ordering;
- :mod:`calib.detection.plugins`: the detector side of plug-ins (entry points, ``cmd:`` programs);
- :mod:`calib.detection.cli`: ``zhangbench detect``.
"""
