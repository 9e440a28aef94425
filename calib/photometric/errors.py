"""Errors of the photometric calibrator (all :class:`scenes.errors.InputError`: the CLI prints one line)."""

from __future__ import annotations

from scenes.errors import InputError


class PhotometricError(InputError):
    """The photometric calibrator cannot run on this input; the message names the view or file."""


class DivergenceError(PhotometricError):
    """The fit diverged (non-finite values, an invalid camera, the board leaving its window).

    Nothing is returned and nothing is written: the message says what happened and at which iteration.
    """
