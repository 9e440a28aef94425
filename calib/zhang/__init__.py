"""Zhang's calibration method, from scratch (numpy only; no OpenCV, no library optimiser).

Z. Zhang, "A Flexible New Technique for Camera Calibration", Microsoft
Research technical report MSR-TR-98-71 (1998; updated 2008); IEEE TPAMI
22(11), 2000. Read the modules in the order of the paper:

- :mod:`calib.zhang.homography` (Section 2.2, Appendix A)
- :mod:`calib.zhang.closed_form` (Sections 2.3, 3.1, Appendix B)
- :mod:`calib.zhang.extrinsics` (Section 3.1, Appendix C)
- :mod:`calib.zhang.distortion_init` (Section 3.3)
- :mod:`calib.zhang.problem`, :mod:`calib.zhang.jacobians`, :mod:`calib.zhang.lm` (Sections 3.2, 3.3)
- :mod:`calib.zhang.pipeline` (all of it: :func:`calibrate` and the outputs)

Conventions (pixels, frames, distortion order): :mod:`scenes.conventions`.
"""

from calib.zhang.pipeline import SUPPORTS, calibrate
from calib.errors import CalibrationError

__all__ = ["calibrate", "CalibrationError", "SUPPORTS"]
