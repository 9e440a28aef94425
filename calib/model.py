"""The camera model a calibration estimates: one frozen, validated :class:`Model`, and what each calibrator supports.

The flags (OpenCV's default model when none is given)::

    skew                 estimate K[0, 1] (Zhang's gamma); else it is 0
    radial               0-3 radial coefficients k1 k2 k3 (the others are 0)
    tangential           estimate p1, p2; else they are 0
    fix_aspect           hold fx / fy fixed
    fix_principal_point  hold (cx, cy) fixed
    board_warp           also fit the board's bow, mrcal's two ``calobject_warp`` parameters
                         (``scenes.board_shape``); off: the board is taken as flat and true to size

``board_warp`` is a flag of the board, not of the camera: when it is false it is
left out of the mapping (``dict(model)``, ``**model``, ``to_dict()``), so
calibrators and files that predate it see exactly the five camera flags.

A :class:`Model` is checked once, where it is made (:meth:`Model.from_dict`
for files, CLI flags and studies); every calibrator receives a valid one. It
is also a read-only mapping of the flags, so ``dict(model)``, ``**model`` and
``model["radial"]`` work where a plain dict of flags used to be passed.

Each calibrator declares what it can estimate with a :class:`Supports`
(``calib.zhang.SUPPORTS``, ``calib.calibrators.opencv.SUPPORTS``,
``calib.calibrators.mrcal.client.SUPPORTS``); :meth:`Supports.check` refuses the rest with
a message naming the flag and why.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Mapping
from typing import Any, Iterator

import numpy as np

from scenes.conventions import PARAM_NAMES
from scenes.errors import InputError
from calib.errors import ModelError, UnsupportedModel  # noqa: F401 (defined with every error class)

__all__ = ["Model", "ModelError", "PARAM_NAMES", "Supports", "UnsupportedModel"]

#: The camera flags, in the order they are printed and stored.
FLAGS = ("skew", "radial", "tangential", "fix_aspect", "fix_principal_point")
#: Flags of the board, in the mapping only when true (module docstring).
BOARD_FLAGS = ("board_warp",)


@dataclasses.dataclass(frozen=True)
class Model(Mapping):
    """The model flags of one calibration (see the module docstring); validated on construction.

    Raises
    ------
    ModelError
        A flag of the wrong type or value, naming it (``model.radial must be 0, 1, 2 or 3``).
    """

    skew: bool = False
    radial: int = 3
    tangential: bool = True
    fix_aspect: bool = False
    fix_principal_point: bool = False
    board_warp: bool = False

    def __post_init__(self) -> None:
        for name in ("skew", "tangential", "fix_aspect", "fix_principal_point", "board_warp"):
            value = getattr(self, name)
            if isinstance(value, np.bool_):  # numpy's bool: accepted, stored as bool
                object.__setattr__(self, name, bool(value))
            elif not isinstance(value, bool):
                raise ModelError(f"model.{name} must be true or false, got {value!r}")
        r = self.radial
        if isinstance(r, bool) or not isinstance(r, numbers.Integral) or r not in (0, 1, 2, 3):
            raise ModelError(f"model.radial must be 0, 1, 2 or 3 (number of k coefficients), got {r!r}")
        object.__setattr__(self, "radial", int(r))

    # -- a read-only mapping of the flags ------------------------------------------------------
    def _keys(self) -> tuple[str, ...]:
        return FLAGS + tuple(f for f in BOARD_FLAGS if getattr(self, f))

    def __getitem__(self, key: str) -> Any:
        if key not in self._keys():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys())

    def __len__(self) -> int:
        return len(self._keys())

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Mapping):
            return dict(self.items()) == dict(other.items())
        return NotImplemented

    def __hash__(self) -> int:
        return hash(tuple(getattr(self, f) for f in FLAGS + BOARD_FLAGS))

    # -- conversions ----------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, flags: Mapping[str, Any] | None = None, where: str = "model") -> "Model":
        """A model from a mapping of flags; missing flags take their defaults.

        Raises
        ------
        ModelError
            An unknown flag (``where: unknown flag(s) [...]``) or a bad value.
        """
        if isinstance(flags, Model):
            return flags
        flags = dict(flags or {})
        unknown = sorted(set(flags) - set(FLAGS + BOARD_FLAGS))
        if unknown:
            raise ModelError(f"{where}: unknown flag(s) {unknown}; the flags are {sorted(FLAGS + BOARD_FLAGS)}")
        try:
            return cls(**flags)
        except ModelError as exc:
            raise ModelError(str(exc).replace("model.", f"{where}.", 1)) from None

    def to_dict(self) -> dict[str, Any]:
        """The flags as a plain dict (the ``model`` object of the result files)."""
        return {f: getattr(self, f) for f in self._keys()}

    def text(self) -> str:
        """``skew=False, radial=3, ...``: the flags on one line."""
        return ", ".join(f"{f}={getattr(self, f)}" for f in self._keys())

    def free_parameters(self) -> tuple[str, ...]:
        """Names of the estimated parameters (order :data:`PARAM_NAMES`); with ``fix_aspect`` ``fx`` follows ``fy``."""
        free = {"fx": not self.fix_aspect, "fy": True, "cx": not self.fix_principal_point,
                "cy": not self.fix_principal_point, "skew": self.skew, "k1": self.radial >= 1,
                "k2": self.radial >= 2, "k3": self.radial >= 3, "p1": self.tangential, "p2": self.tangential}
        return tuple(n for n in PARAM_NAMES if free[n])


#: Every (radial, tangential) combination.
ALL_DISTORTION = frozenset((r, t) for r in range(4) for t in (False, True))


@dataclasses.dataclass(frozen=True)
class Supports:
    """What a calibrator can estimate. ``None`` for a flag means "yes"; a string says why not.

    Attributes
    ----------
    skew, fix_aspect, fix_principal_point, board_warp : str or None
        Why ``flag = true`` is refused, or None if it is supported (``false`` always is).
        ``board_warp`` is refused unless a calibrator says it fits the board's shape.
    distortion : frozenset of (int, bool)
        The ``(radial, tangential)`` combinations supported.
    distortion_why : str
        Why the other combinations are not.
    """

    skew: str | None = None
    fix_aspect: str | None = None
    fix_principal_point: str | None = None
    board_warp: str | None = "it fits a flat board (no board shape parameters)"
    distortion: frozenset = ALL_DISTORTION
    distortion_why: str = ""

    def problem(self, model: Model, method: str) -> str | None:
        """The first reason ``method`` cannot estimate ``model``, as a sentence; None when it can."""
        for flag in ("skew", "fix_aspect", "fix_principal_point", "board_warp"):
            why = getattr(self, flag)
            if getattr(model, flag) and why is not None:
                return f"model {flag}=true is not supported by {method}: {why}"
        if (model.radial, model.tangential) not in self.distortion:
            return (f"model radial={model.radial}, tangential={str(model.tangential).lower()} is not supported by "
                    f"{method}: {self.distortion_why}")
        return None

    def check(self, model: Model, method: str, error: type[InputError] = UnsupportedModel) -> None:
        """Raise ``error`` (default :class:`UnsupportedModel`) if ``method`` cannot estimate ``model``."""
        why = self.problem(model, method)
        if why is not None:
            raise error(why)
