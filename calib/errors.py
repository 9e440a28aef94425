"""Every error (and warning) class of :mod:`calib`, in one leaf module.

All the errors are :class:`scenes.errors.InputError` (the CLI prints one line
and exits 2) except the mrcal server's transport failures
(:class:`MrcalUnavailable`, :class:`ServerDied`, :class:`ServerTimeout`).
The modules that raise them re-export them under their old names
(``calib.detection.detect.DetectionError`` is this module's class), and no
module has to import a higher one just to catch an error.

Why a calibration could not be done: :class:`CalibrationError` and its
reasons. Every check in :mod:`calib.zhang` that refuses its input raises
:class:`CalibrationError` with a machine-readable ``reason`` (one of
:data:`REASONS`) and a message a person can act on: which view, which
field, what is wrong and what to do about it.
"""

from __future__ import annotations

from scenes.errors import InputError

#: reason -> what it means.
REASONS = {
    "too_few_points": "a view has fewer than 4 points (a homography has 8 degrees of freedom)",
    "too_few_views": "fewer views than the model's closed-form solution needs",
    "degenerate_views": "the views do not constrain the intrinsics (parallel to the image or to each other)",
    "collinear_points": "the points of a view lie on one line (no homography)",
    "not_finite": "NaN or infinite coordinates",
    "mismatched_lengths": "lists or point arrays that must pair up do not",
    "non_planar": "object points that are not on the plane z = 0",
    "bad_shape": "an array of the wrong shape",
    "bad_option": "a model option that is not valid",
    "not_positive_definite": "the closed-form B = K^-T K^-1 is not positive definite",
}


class CalibrationError(InputError):
    """Input that Zhang's method cannot calibrate; ``reason`` says why (a key of :data:`REASONS`).

    Parameters
    ----------
    reason : str
        One of :data:`REASONS`.
    message : str
        The human-readable explanation, naming the view or field.
    """

    def __init__(self, reason: str, message: str) -> None:
        if reason not in REASONS:
            raise ValueError(f"unknown CalibrationError reason {reason!r}")
        super().__init__(message)
        self.reason = reason


# ---------------------------------------------------------------- the model flags (calib.model)


class ModelError(InputError):
    """Model flags that are not a model: an unknown flag or a value of the wrong kind."""


class UnsupportedModel(InputError):
    """A valid model that a calibrator cannot estimate; the message names the flag and the calibrator."""


# ---------------------------------------------------------------- observations (calib.observations)


class ObservationsError(InputError):
    """An observations file or object that is not valid; the message names the file, view and field."""


# ---------------------------------------------------------------- calibration files (calib.result)


class CalibrationFileError(InputError):
    """A calibration file that is not valid; the message names the file and field."""


# ---------------------------------------------------------------- stored covariances (calib.covariance)


class CovarianceFileError(InputError):
    """A stored covariance that is not valid; the message names the field."""


# ---------------------------------------------------------------- plug-ins (calib.plugins)


class PluginError(InputError):
    """A plug-in that cannot be loaded, fails, or returns something that is not valid; the message says which and why."""


# ---------------------------------------------------------------- detection (calib.detection)


class DetectionError(InputError):
    """Corners could not be detected (or ordered) in one image; the message says why."""


class DetectionWarning(UserWarning):
    """A view was dropped because detection failed in it."""


# ---------------------------------------------------------------- the photometric calibrator (calib.photometric)


class PhotometricError(InputError):
    """The photometric calibrator cannot run on this input; the message names the view or file."""


class DivergenceError(PhotometricError):
    """The fit diverged (non-finite values, an invalid camera, the board leaving its window).

    Nothing is returned and nothing is written: the message says what happened and at which iteration.
    """


class PhotometricWarning(UserWarning):
    """A view was dropped by the photometric calibrator (its reason is in the message)."""


# ---------------------------------------------------------------- uncertainty and bounds (calib.uncertainty)


class UncertaintyError(InputError):
    """A result that has no covariance, or a request that cannot be answered; the message says why."""


class BoundError(InputError):
    """A bound that cannot be computed (singular information, bad inputs); the message says why."""


# ---------------------------------------------------------------- export formats (calib.formats)


class FormatError(InputError):
    """A calibration that a format cannot hold, or a file in a format that cannot be read; names the file and field."""


# ---------------------------------------------------------------- the calibrators (calib.calibrators)


class RegistryError(InputError):
    """An unknown method, an unavailable calibrator or a bad model dict."""


class MrcalUnavailable(RuntimeError):
    """mrcal is not installed (or not runnable); the message says why and how to install it."""


class MrcalUnsupportedModel(UnsupportedModel):
    """The requested model has no mrcal lens model; the message says which flag and why."""


class MrcalInputError(InputError):
    """Observations that mrcal's corners format cannot express (not a regular grid, ...)."""


class MrcalFailed(InputError):
    """``mrcal-calibrate-cameras`` (or reading its result) failed on these observations.

    Like :class:`calib.zhang.CalibrationError`, a calibrator failing with a
    reason: the one-line message quotes the tail of mrcal's output.
    """


class ServerDied(RuntimeError):
    """The server process ended (or its pipe broke) before answering; the message quotes its stderr."""


class ServerTimeout(RuntimeError):
    """The server did not answer within the time limit (it has been killed)."""
