"""The camera model a calibration estimates: one frozen, validated :class:`Model`, and what each calibrator supports.

The flags (OpenCV's default model when none is given)::

    skew                 estimate K[0, 1] (Zhang's gamma); else it is 0
    radial               how many of the lens's radial coefficients are estimated, in order
                         (brown_conrady k1 k2 k3: 0-3; rational, thin_prism k1..k6: 0-6;
                         fisheye k1..k4: 0-4; the others are 0); default all of them
    tangential           estimate p1, p2; else they are 0 (default: true where the lens has them)
    fix_aspect           hold fx / fy fixed
    fix_principal_point  hold (cx, cy) fixed
    lens                 the lens model, a key of scenes.lenses.LENSES (default brown_conrady;
                         it appears in the flags only when it is not the default, so the
                         default model's files and hashes are unchanged)
    board_warp           also fit the board's bow, mrcal's two ``calobject_warp`` parameters
                         (``scenes.board_shape``); off: the board is taken as flat and true to size

A thin prism's s1..s4 are always estimated.

``board_warp`` is a flag of the board, not of the camera: when it is false it is
left out of the mapping (``dict(model)``, ``**model``, ``to_dict()``), so
calibrators and files that predate it see exactly the camera flags.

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

from scenes import lenses
from scenes.conventions import PARAM_NAMES
from scenes.errors import InputError
from calib.errors import ModelError, UnsupportedModel  # noqa: F401 (defined with every error class)

__all__ = ["Model", "ModelError", "PARAM_NAMES", "Supports", "UnsupportedModel"]

#: The camera flags, in the order they are printed and stored (``lens`` only when it is not the default).
FLAGS = ("skew", "radial", "tangential", "fix_aspect", "fix_principal_point", "lens")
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
    radial: int | None = None
    tangential: bool | None = None
    fix_aspect: bool = False
    fix_principal_point: bool = False
    lens: str = lenses.DEFAULT
    board_warp: bool = False

    def __post_init__(self) -> None:
        try:
            lens = lenses.get(self.lens, where="model.lens")
        except lenses.LensError as exc:
            raise ModelError(str(exc)) from None
        if self.tangential is None:
            object.__setattr__(self, "tangential", bool(lens.tangential))
        if self.radial is None:
            object.__setattr__(self, "radial", len(lens.radial))
        for name in ("skew", "tangential", "fix_aspect", "fix_principal_point", "board_warp"):
            value = getattr(self, name)
            if isinstance(value, np.bool_):  # numpy's bool: accepted, stored as bool
                object.__setattr__(self, name, bool(value))
            elif not isinstance(value, bool):
                raise ModelError(f"model.{name} must be true or false, got {value!r}")
        r, n = self.radial, len(lens.radial)
        if isinstance(r, bool) or not isinstance(r, numbers.Integral) or not 0 <= r <= n:
            choices = ", ".join(str(i) for i in range(n)) + f" or {n}"
            raise ModelError(f"model.radial must be {choices} (number of coefficients {' '.join(lens.radial)} of lens "
                             f"{lens.name}), got {r!r}")
        object.__setattr__(self, "radial", int(r))
        if self.tangential and not lens.tangential:
            raise ModelError(f"model.tangential must be false for lens {lens.name}: it has no tangential terms")

    @property
    def lens_model(self) -> lenses.LensModel:
        """The lens model (:data:`scenes.lenses.LENSES`)."""
        return lenses.LENSES[self.lens]

    def _keys(self) -> tuple[str, ...]:
        camera = FLAGS if self.lens != lenses.DEFAULT else FLAGS[:-1]
        return camera + tuple(f for f in BOARD_FLAGS if getattr(self, f))

    # -- a read-only mapping of the flags ------------------------------------------------------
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
        return hash(tuple(getattr(self, f) for f in self._keys()))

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

    @property
    def param_names(self) -> tuple[str, ...]:
        """The full intrinsic vector of the lens (:data:`PARAM_NAMES` for brown_conrady)."""
        return self.lens_model.param_names

    def free_parameters(self) -> tuple[str, ...]:
        """Names of the estimated parameters (order :attr:`param_names`); with ``fix_aspect`` ``fx`` follows ``fy``."""
        lens = self.lens_model
        free = {"fx": not self.fix_aspect, "fy": True, "cx": not self.fix_principal_point,
                "cy": not self.fix_principal_point, "skew": self.skew}
        free |= {k: i < self.radial for i, k in enumerate(lens.radial)}
        free |= {p: self.tangential for p in lens.tangential}
        free |= {s: True for s in lens.prism}
        return tuple(n for n in lens.param_names if free[n])


#: Every lens model.
ALL_LENSES = frozenset(lenses.LENSES)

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
        The ``(radial, tangential)`` combinations supported for brown_conrady.
    distortion_why : str
        Why the other combinations are not.
    lenses : frozenset of str
        The lens models supported (:data:`scenes.lenses.LENSES`); default brown_conrady only.
    lens_why : str
        Why the others are not.
    lens_rules : tuple of (str, str, str or None)
        Per-lens exceptions, ``(lens, flag, why)``: ``flag`` is ``"skew"``,
        ``"fix_aspect"`` or ``"fix_principal_point"`` (refused when true),
        ``"radial"`` (refused unless all the lens's radial terms) or
        ``"tangential"`` (refused when false); ``why = None`` instead allows a
        flag that is refused in general (e.g. skew for a fisheye).
    """

    skew: str | None = None
    fix_aspect: str | None = None
    fix_principal_point: str | None = None
    board_warp: str | None = "it fits a flat board (no board shape parameters)"
    distortion: frozenset = ALL_DISTORTION
    distortion_why: str = ""
    lenses: frozenset = frozenset({lenses.DEFAULT})
    lens_why: str = "it only calibrates the brown_conrady lens model"
    lens_rules: tuple = ()

    def problem(self, model: Model, method: str) -> str | None:
        """The first reason ``method`` cannot estimate ``model``, as a sentence; None when it can."""
        if model.lens not in self.lenses:
            return f"model lens={model.lens} is not supported by {method}: {self.lens_why}"
        rules = {flag: why for lens, flag, why in self.lens_rules if lens == model.lens}
        for flag, why in rules.items():
            value = getattr(model, flag)
            refused = ((flag == "radial" and value != len(model.lens_model.radial))
                       or (flag == "tangential" and not value)
                       or (flag not in ("radial", "tangential") and value))
            if why is not None and refused:
                return f"model {flag}={str(value).lower()} with lens={model.lens} is not supported by {method}: {why}"
        for flag in ("skew", "fix_aspect", "fix_principal_point", "board_warp"):
            why = getattr(self, flag)
            if getattr(model, flag) and why is not None and not (flag in rules and rules[flag] is None):
                return f"model {flag}=true is not supported by {method}: {why}"
        if model.lens == lenses.DEFAULT and (model.radial, model.tangential) not in self.distortion:
            return (f"model radial={model.radial}, tangential={str(model.tangential).lower()} is not supported by "
                    f"{method}: {self.distortion_why}")
        return None

    def check(self, model: Model, method: str, error: type[InputError] = UnsupportedModel) -> None:
        """Raise ``error`` (default :class:`UnsupportedModel`) if ``method`` cannot estimate ``model``."""
        why = self.problem(model, method)
        if why is not None:
            raise error(why)
