"""The photometric calibrator: the camera fitted to the pixels themselves.

It minimises the weighted sum of squared differences between the observed
images and renders of the board (:mod:`renderer.jacobian`, the bilinear board
model) over the intrinsics, the distortion, every view's pose and every view's
black and white level, by Levenberg-Marquardt with the image Jacobians,
starting from Zhang's method on detected corners. Modules, one job each:

- :mod:`~calib.detection.linear_images`: image files -> linear intensities;
- :mod:`~calib.photometric.region`: the window per view and the mask of
  pixels whose appearance the squares fix;
- :mod:`~calib.photometric.trim`: a board trimmed through its outer squares (the widths measured in the images);
- :mod:`~calib.photometric.model`: the forward model ``black + (white - black) * render``;
- :mod:`~calib.photometric.coverage`: the sharp board over the pixel area, analytic (its image and Jacobian);
- :mod:`~calib.detection.pixel_variance`: the weights (sensor model or fitted);
- :mod:`~calib.photometric.lm`: Levenberg-Marquardt with the Schur complement;
- :mod:`~calib.photometric.edge_test`: do the edges tell the camera the corners do (``pixels = "auto"``);
- :mod:`~calib.photometric.calibrate`: the chain of these stages.
"""

from calib.photometric.calibrate import (PhotometricOptions, PhotometricWarning, calibrate_photometric,
                                         calibrate_photometric_sharp)
from calib.errors import DivergenceError, PhotometricError

__all__ = ["calibrate_photometric", "calibrate_photometric_sharp", "PhotometricOptions", "PhotometricWarning", "PhotometricError", "DivergenceError"]
