"""Study specs: a base dataset, factors to sweep, calibrators, detectors and seeded trials.

A study spec is a TOML file (``benchmarks/studies/*.toml``)::

    name = "oracle_noise"
    description = "One sentence saying what the study shows."
    base = "default"                 # a scenes/library spec name, or a path (relative to this file)
    seed = 7                         # the study's seed: every trial's seed derives from it
    trials = 50                      # seeded Monte Carlo trials per cell
    calibrators = ["zhang", "opencv", "mrcal"]   # or entry points, or "cmd:PROGRAM {observations} {output}"
    detectors = ["oracle"]           # "oracle" (true corners + noise, no rendering), "sb", "classic", plug-ins
    oracle_sigma_px = 0.2            # oracle corner noise when it is not swept, pixels
    truth = "spec"                   # "spec": poses from the dataset spec; "zhang1999": the paper's planes;
                                     # "degenerate": a case of the degeneracy gallery (factor "case")

    [model]                          # calibration model flags (calib.model.Model)
    skew = false

    [[cell_model]]                   # per-cell model overrides: cells whose factors match "when"
    when = { views = 2 }             # calibrate with [model] updated by "model" (later entries win)
    model = { skew = false }

    [overrides]                      # fixed changes to the base spec, same keys as a dataset spec
    poses = { views = 20 }

    [factors]                        # swept; cells are the cartesian product, in this order
    oracle_sigma_px = [0.1, 0.5, 1.0]

    [plot]
    metrics = ["proj_rms_px", "abs_fx_err"]
    log = false                      # log-log axes (default: chosen from the data)

Factors (each value is checked by building the cell's dataset spec):

``oracle_sigma_px``
    Oracle corner noise, pixels (only with the ``oracle`` detector).
``views``
    Number of views (``poses.views``; for ``truth = "zhang1999"`` the number of planes).
``tilt_deg``
    ``[low, high]`` range of the board's tilt, degrees (``poses.tilt_deg``).
``tilt_max_deg``
    Shorthand for ``tilt_deg = [0, value]``.
``distortion_scale``
    Multiplies the base camera's ``dist`` (0 = no distortion).
``target``
    The name of a spec in ``scenes/library`` (or a path, relative to the study
    file first) whose ``[target]`` table replaces the base's, e.g.
    ``["default", "charuco", "circles"]``; use ``detectors = ["auto"]`` so each
    cell's images get their target's detector. A built-in detector that cannot
    find some cells' board (mrgingham on a 9 x 6 board) is refused in those
    cells' trials with its reason; one that can find no cell's board fails the study.
``plane_angle_deg``
    ``truth = "zhang1999"`` only: the angle of the three planes to the image plane.
``case``
    ``truth = "degenerate"`` only: a case name of :mod:`benchmarks.lessons.degenerate`
    (its poses and its noise; the base spec is not used for the views).
``image_width``
    The same lens on a sensor of this width, pixels (aspect kept; :meth:`scenes.camera.Camera.scaled_to`).
``error_source``
    ``"none"`` or one physical error source at one level (``"board_bow=0.5"``), each alone;
    ``"all"`` or a source's name expands to its three levels (:mod:`benchmarks.error_sources`,
    one entry per source). The report then starts with what each source costs.

``bound = true`` (top level) adds each trial's Cramér–Rao bound (``crlb_<param>``,
``crlb_field_rms_px``, ``render_error_rel_noise``, ``render_error_shift_std``; :mod:`benchmarks.bound`), and the
summary an ``efficiency_<param>`` = CRLB variance / mean squared error per cell.
``render_error_trials = N`` (with ``bound``) measures the render's Monte-Carlo error (two more renders
per view) on each cell's first N trials only; the others have no ``render_error_*`` metrics.
``read_noise_e``, ``exposure``, ``full_well_e``, ``spp``
    Shorthands for ``sensor.*`` and ``render.spp``.
``<section>.<key>``
    Any key of the dataset spec, e.g. ``sensor.read_noise_e`` or ``camera.fx``.

Every trial gets a seed from the study seed and the trial index only
(:func:`trial_seed`), so the cells of a study see the same random poses and
noise draws (common random numbers: differences between cells are the
factor's, not the dice's).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import error_sources
from benchmarks.lessons.degenerate import case_names
from benchmarks.metrics import KNOWN_CALIBRATORS, known_metrics  # noqa: F401 (known_metrics: the parser's list)
from calib import plugins
from calib.calibrators.plugins import calibrator_names
from calib.detection.detect import IMAGE_DETECTORS, resolve_detector
from calib.detection.plugins import detector_names
from calib.model import Model, ModelError
from scenes.camera import Camera
from scenes.errors import InputError
from scenes.grid import MAX_FIELD_COLS
from scenes.io import is_finite_number, load_toml
from scenes.spec import DatasetSpec, SpecError, image_source_keys, load_spec, parse_spec

STUDIES = Path(__file__).resolve().parent / "studies"
DETECTORS = ("oracle", "sb", "classic", "refine", "mrgingham", "charuco", "circles", "auto")
TRUTHS = ("spec", "zhang1999", "degenerate")
SHORTHANDS = {
    "read_noise_e": ("sensor", "read_noise_e"),
    "exposure": ("sensor", "exposure"),
    "full_well_e": ("sensor", "full_well_e"),
    "spp": ("render", "spp"),
}
NAMED_FACTORS = ("oracle_sigma_px", "views", "tilt_deg", "tilt_max_deg", "distortion_scale", "plane_angle_deg",
                 "case", "target", "image_width", "error_source") + tuple(
    SHORTHANDS
)
TOP_KEYS = {
    "name", "description", "base", "seed", "trials", "calibrators", "detectors", "oracle_sigma_px",
    "truth", "model", "overrides", "factors", "plot", "field_cols", "cell_model", "bound", "render_error_trials",
}
#: A study name is a plain file name: it names the results folder OUT/<name>/.
NAME_PATTERN = re.compile(r"[A-Za-z0-9_.-]+")
#: Trials per study at most (cells x detectors x trials); a larger study is more than a day even at the
#: oracle's ~1 ms per trial. Split it into several studies, or raise benchmarks.study.MAX_TRIALS.
MAX_TRIALS = 10_000_000
DEFAULT_METRICS = ("proj_rms_px", "proj_aligned_rms_px", "abs_fx_err", "abs_cx_err", "rot_err_deg", "rms_true_px")


class StudyError(InputError):
    """A study spec that is not valid; the message names the file, key and value."""


@dataclasses.dataclass(frozen=True)
class Trial:
    """One seeded Monte Carlo trial of one cell and detector: everything a worker needs.

    Attributes
    ----------
    trial_id : str
        ``"<cell>/<detector>/<trial>"``, unique in the study.
    cell : int
        Index of the cell (combination of factor values).
    detector : str
    index : int
        Trial index within the cell, 0-based.
    seed : int
        The trial's seed (also the dataset spec's seed).
    factors : dict
        The cell's factor values.
    spec : dict
        The resolved dataset spec of this trial (``DatasetSpec.to_dict()``).
    oracle_sigma_px : float
    truth : str
    plane_angle_deg : float or None
    calibrators : tuple of str
    model : dict
    field_cols : int
    bound : bool
        Also compute the dataset's Cramér–Rao bound (``crlb_*`` metrics; :mod:`benchmarks.bound`).
    render_error : bool
        With ``bound``: also measure the render's Monte-Carlo error (two more renders per view).
    """

    trial_id: str
    cell: int
    detector: str
    index: int
    seed: int
    factors: dict
    spec: dict
    oracle_sigma_px: float
    truth: str
    plane_angle_deg: float | None
    calibrators: tuple
    model: dict
    field_cols: int
    bound: bool = False
    render_error: bool = True

    @property
    def renders(self) -> bool:
        """Whether this trial needs rendered images (every detector but the oracle)."""
        return self.detector != "oracle"


@dataclasses.dataclass(frozen=True)
class Study:
    """A validated study spec."""

    name: str
    description: str
    path: Path | None
    base: str
    seed: int
    trials: int
    calibrators: tuple
    detectors: tuple
    oracle_sigma_px: float
    truth: str
    model: dict
    overrides: dict
    factors: dict
    plot: dict
    field_cols: int
    raw: dict
    cell_model: tuple = ()
    bound: bool = False
    #: With ``bound``: the render error is measured on the first this many trials of each cell (None: all).
    render_error_trials: int | None = None

    def model_for(self, cell: dict) -> dict:
        """The model flags of one cell: ``[model]`` updated by every ``[[cell_model]]`` whose ``when`` matches."""
        model = dict(self.model)
        for entry in self.cell_model:
            if all(cell.get(k) == v for k, v in entry["when"].items()):
                model.update(entry["model"])
        return model

    def content_hash(self) -> str:
        """SHA-256 of what decides the trials: a results store belongs to exactly one of these.

        Covers the spec's keys except ``description`` and ``plot`` (which
        change no trial), and the resolved base dataset spec (so editing the
        library spec a study names is noticed too).
        """
        keep = {k: v for k, v in self.raw.items() if k not in ("description", "plot")}
        blob = {"study": keep, "base": self.base_spec().to_dict()}
        return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()

    def cells(self) -> list[dict]:
        """Every combination of factor values, in order (one empty cell when nothing is swept)."""
        names = list(self.factors)
        return [dict(zip(names, values)) for values in itertools.product(*(self.factors[n] for n in names))]

    def base_spec(self) -> DatasetSpec:
        """The base dataset spec with the study's fixed overrides."""
        where = f"{self._where}: base {self.base!r}"
        base = _load_base(self.base, self.path)
        d = base.to_dict()
        _merge(d, copy.deepcopy(self.overrides))
        try:
            return parse_spec(d, where=f"{where} with [overrides]")
        except SpecError as exc:
            raise StudyError(str(exc)) from None

    def cell_spec(self, cell: dict, seed: int | None = None) -> DatasetSpec:
        """The dataset spec of one cell (and trial seed)."""
        d = self.base_spec().to_dict()
        for name, value in cell.items():
            _apply_factor(d, name, value, self.path)
        if seed is not None:
            d["seed"] = int(seed)
        try:
            return parse_spec(d, where=f"{self._where}: cell {cell}")
        except SpecError as exc:
            raise StudyError(str(exc)) from None

    def n_trials(self) -> int:
        """How many trials the study has: cells x detectors x trials (nothing is built)."""
        return math.prod(len(v) for v in self.factors.values()) * len(self.detectors) * self.trials

    def trial_list(self) -> list[Trial]:
        """All trials, cell-major, then detector, then trial index (:meth:`iter_trials` as a list)."""
        return list(self.iter_trials())

    def iter_trials(self):
        """The trials one by one, in :meth:`trial_list`'s order, built as they are asked for."""
        for c, cell in enumerate(self.cells()):
            cell_dict = self.cell_spec(cell).to_dict()  # validated once per cell; the seed needs no check
            sigma = float(cell.get("oracle_sigma_px", self.oracle_sigma_px))
            angle = cell.get("plane_angle_deg")
            for det in self.detectors:
                for i in range(self.trials):
                    seed = trial_seed(self.seed, i)
                    yield (
                        Trial(
                            trial_id=f"{c:04d}/{det}/{i:05d}",
                            cell=c,
                            detector=det,
                            index=i,
                            seed=seed,
                            factors=dict(cell),
                            spec={**copy.deepcopy(cell_dict), "seed": seed},
                            oracle_sigma_px=sigma,
                            truth=self.truth,
                            plane_angle_deg=None if angle is None else float(angle),
                            calibrators=tuple(self.calibrators),
                            model=self.model_for(cell),
                            field_cols=self.field_cols,
                            bound=self.bound,
                            render_error=self.render_error_trials is None or i < self.render_error_trials,
                        )
                    )

    @property
    def _where(self) -> str:
        return str(self.path) if self.path else f"study {self.name!r}"


def trial_seed(study_seed: int, index: int) -> int:
    """The seed of trial ``index``: independent of the cell (common random numbers)."""
    return int(np.random.SeedSequence([int(study_seed), int(index)]).generate_state(1)[0])


# --------------------------------------------------------------------- loading


def study_names() -> list[str]:
    """Names of the studies in ``benchmarks/studies``."""
    return sorted(p.stem for p in STUDIES.glob("*.toml"))


def resolve_study_path(name_or_path: str | os.PathLike) -> Path:
    """A path to a study TOML, or the name of one in ``benchmarks/studies``."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    if p.is_dir():
        raise StudyError(f"study {name_or_path} is a folder, not a study file (a TOML file or a named study)")
    named = STUDIES / f"{name_or_path}.toml"
    if named.is_file():
        return named
    raise StudyError(f"study not found: {name_or_path} (not a file, nor one of the named studies {study_names()})")


def load_study(name_or_path: str | os.PathLike) -> Study:
    """Read and validate a study spec (a path or a name in ``benchmarks/studies``)."""
    path = resolve_study_path(name_or_path)
    try:
        data = load_toml(path.read_text(encoding="utf-8"), str(path))
    except InputError as exc:  # nested too deeply for the parser
        raise StudyError(str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: not valid TOML ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError(f"{path}: cannot read ({exc})") from None
    return parse_study(data, path=path)


def parse_study(data: dict[str, Any], path: Path | None = None) -> Study:
    """Validate a study given as nested dicts; errors name the file, key and value."""
    where = str(path) if path else "study"
    if not isinstance(data, dict):
        raise StudyError(f"{where}: a study spec must be a table")
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        raise StudyError(f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(TOP_KEYS))})")
    _check_integers(data, where)
    name = _study_name(data, path, where)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise StudyError(f"{where}: 'description' must be a string, got {description!r}")
    base = data.get("base", "default")
    if not isinstance(base, str) or not base:
        raise StudyError(f"{where}: 'base' must be a spec name or path, got {base!r}")
    seed = _int(data, "seed", where, 0, 0)
    trials = _int(data, "trials", where, 10, 1)
    field_cols = _int(data, "field_cols", where, 48, 2, MAX_FIELD_COLS)
    bound = data.get("bound", False)
    if not isinstance(bound, bool):
        raise StudyError(f"{where}: 'bound' must be true or false, got {bound!r}")
    if bound and data.get("truth", "spec") != "spec":
        raise StudyError(f"{where}: bound = true needs truth = 'spec' (the bound renders the spec's views)")
    render_error_trials = None
    if "render_error_trials" in data:
        if not bound:
            raise StudyError(f"{where}: 'render_error_trials' needs bound = true (the render error is the bound's)")
        render_error_trials = _int(data, "render_error_trials", where, 1, 1)

    factors = _factor_table(data, where)  # first: the checks below look values up in it
    calibrators, detectors = _methods(data, where)

    sigma, truth = _truth(data, where, detectors, factors)

    model = _model_table(data, where)
    cell_model = _cell_models(data.get("cell_model", []), where, factors)

    overrides = data.get("overrides", {})
    if not isinstance(overrides, dict):
        raise StudyError(f"{where}: [overrides] must be a table, got {overrides!r}")

    for fname, values in factors.items():
        _check_factor(fname, values, where, detectors, truth, path)

    plot = _plot(data, where, factors, calibrators)

    study = Study(
        name=name,
        description=description,
        path=path,
        base=base,
        seed=seed,
        trials=trials,
        calibrators=tuple(calibrators),
        detectors=tuple(detectors),
        oracle_sigma_px=float(sigma),
        truth=truth,
        model=model,
        overrides=overrides,
        factors={k: list(v) for k, v in factors.items()},
        plot=plot,
        field_cols=field_cols,
        raw=data,
        cell_model=cell_model,
        bound=bound,
        render_error_trials=render_error_trials,
    )
    if study.n_trials() > MAX_TRIALS:
        raise StudyError(
            f"{where}: {study.n_trials():,} trials ({len(study.cells())} cells x {len(detectors)} detectors x "
            f"{trials} trials) is more than {MAX_TRIALS:,} per study; split it into several studies "
            "(or raise benchmarks.study.MAX_TRIALS)"
        )
    _check_cells(study, where, detectors, bound)
    return study


def _study_name(data: dict, path: Path | None, where: str) -> str:
    """``name`` (default the file's stem): a plain file name, since it names the results folder."""
    name = data.get("name", path.stem if path else None)
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name) or name in (".", ".."):
        raise StudyError(
            f"{where}: 'name' must be a plain file name (letters, digits, '_', '-', '.'; not '.' or '..'): "
            f"it names the results folder; got {name!r}"
        )
    return name


def _methods(data: dict, where: str) -> tuple[list, list]:
    """``calibrators`` and ``detectors``: built in, entry points, or ``cmd:`` plug-ins."""
    calibrators = _str_list(data, "calibrators", where, ["zhang"])
    known = _known_methods()
    bad = [c for c in calibrators if c not in known and not _plugin(c, "calibrator", where)]
    if bad:
        raise StudyError(f"{where}: calibrators: unknown calibrator {bad[0]!r} (known: {sorted(known)}, "
                         "zhangbench.calibrators entry points, cmd:'PROGRAM {observations} {output}')")
    detectors = _str_list(data, "detectors", where, ["oracle"])
    bad = [d for d in detectors if d not in DETECTORS and not _plugin(d, "detector", where)]
    if bad:
        raise StudyError(f"{where}: detectors: unknown detector {bad[0]!r} (known: {list(DETECTORS)}, "
                         "zhangbench.detectors entry points, cmd:'PROGRAM {image} {output}')")
    return calibrators, detectors


def _truth(data: dict, where: str, detectors: list, factors: dict) -> tuple[float, str]:
    """``oracle_sigma_px`` and ``truth``, and what each truth needs of the detectors and factors."""
    sigma = data.get("oracle_sigma_px", 0.2)
    if not _is_number(sigma) or sigma < 0:
        raise StudyError(f"{where}: 'oracle_sigma_px' must be a number >= 0 (pixels), got {sigma!r}")
    truth = data.get("truth", "spec")
    if truth not in TRUTHS:
        raise StudyError(f"{where}: 'truth' must be one of {list(TRUTHS)}, got {truth!r}")
    if truth == "degenerate" and (detectors != ["oracle"] or "case" not in factors):
        raise StudyError(f"{where}: truth = 'degenerate' needs detectors = ['oracle'] and a factor 'case' "
                         "(the gallery's oracle corners)")
    if truth == "zhang1999" and detectors != ["oracle"]:
        raise StudyError(f"{where}: truth = 'zhang1999' has no images; 'detectors' must be ['oracle'], got {detectors}")
    return sigma, truth


def _model_table(data: dict, where: str) -> dict:
    """``[model]``, through :meth:`calib.model.Model.from_dict`, as a dict."""
    model = data.get("model", {})
    if not isinstance(model, dict):
        raise StudyError(f"{where}: [model] must be a table, got {model!r}")
    try:
        model = Model.from_dict(model, where=f"{where}: model").to_dict()
    except ModelError as exc:
        raise StudyError(str(exc)) from None
    return model


def _plot(data: dict, where: str, factors: dict, calibrators: list) -> dict:
    """``[plot]``: ``metrics`` (known to the calibrators), ``x`` (a factor), ``log``."""
    plot = data.get("plot", {})
    if not isinstance(plot, dict) or sorted(set(plot) - {"metrics", "x", "log"}):
        raise StudyError(f"{where}: [plot] takes 'metrics' (list), 'x' (a factor name), 'log' (bool), got {plot!r}")
    log = plot.get("log")
    if log is not None and not isinstance(log, bool):
        raise StudyError(f"{where}: plot.log must be true or false, got {log!r}")
    metrics = plot.get("metrics", list(DEFAULT_METRICS))
    if not isinstance(metrics, list) or not all(isinstance(m, str) for m in metrics):
        raise StudyError(f"{where}: plot.metrics must be a list of metric names, got {metrics!r}")
    known_m = known_metrics(calibrators)
    bad = [m for m in metrics if m not in known_m]
    if bad:
        raise StudyError(f"{where}: plot.metrics: unknown metric {bad[0]!r} (known: {', '.join(sorted(known_m))})")
    x = plot.get("x", next(iter(factors), None))
    if x is not None and (not isinstance(x, str) or x not in factors):
        raise StudyError(f"{where}: plot.x must be one of the factors {list(factors)}, got {x!r}")
    plot = {"metrics": metrics, "x": x, "log": log}
    return plot


def _check_cells(study: Study, where: str, detectors: list, bound: bool) -> None:
    """Build every cell's dataset spec now, so a bad value fails before any trial runs."""
    study.base_spec()
    renders = any(d != "oracle" for d in detectors)
    refused: dict[str, list] = {}
    for cell in study.cells():
        spec = study.cell_spec(cell)
        unmodelled = (image_source_keys(spec) + [f"target.{k}" for k in spec.board_shape.to_spec()]) if bound else []
        if unmodelled:
            raise StudyError(f"{where}: cell {cell}: bound = true, but the spec sets {', '.join(unmodelled)}, which the "
                             "bound does not model (benchmarks.bound: a grey PNG of a sharp, evenly lit diffuse board)")
        if renders:  # a render past the renderer's limits fails here, not in every trial
            from renderer.dataset import check_render_budget  # noqa: PLC0415 (no Mitsuba import)

            try:
                check_render_budget(spec)
            except InputError as exc:
                raise StudyError(f"{where}: cell {cell}: {exc}") from None
            for det, reason in _detectors_refused(spec.target, detectors).items():
                refused.setdefault(det, []).append((cell, reason))
    # A detector that cannot find some cells' board (mrgingham on a 9 x 6 board in a study that also has
    # a 10 x 10 one) is refused in those cells' trials, with its reason (benchmarks.trial.prepare);
    # one that can find no cell's board is a mistake in the study.
    for det, cells in refused.items():
        if len(cells) == len(study.cells()):
            cell, reason = cells[0]
            raise StudyError(f"{where}: cell {cell}: {reason}")


# -------------------------------------------------------------------- factors


def _check_factor(name: str, values: list, where: str, detectors: list, truth: str, path: Path | None = None) -> None:
    key = f"factors.{name}"
    if name == "oracle_sigma_px":
        if detectors != ["oracle"]:
            raise StudyError(f"{where}: {key} needs detectors = ['oracle'], got {detectors}")
        for v in values:
            if not _is_number(v) or v < 0:
                raise StudyError(f"{where}: {key}: {v!r} is not a noise level >= 0 (pixels)")
    elif name == "plane_angle_deg":
        if truth != "zhang1999":
            raise StudyError(f"{where}: {key} needs truth = 'zhang1999'")
        for v in values:
            if not _is_number(v) or not 0 <= v < 90:
                raise StudyError(f"{where}: {key}: {v!r} is not an angle in [0, 90) degrees")
    elif name == "case":
        if truth != "degenerate":
            raise StudyError(f"{where}: {key} needs truth = 'degenerate'")
        bad = [v for v in values if v not in case_names()]
        if bad:
            raise StudyError(f"{where}: {key}: {bad[0]!r} is not a degeneracy case (cases: {', '.join(case_names())})")
    elif name == "views":
        for v in values:
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise StudyError(f"{where}: {key}: {v!r} is not a number of views >= 1")
    elif name == "distortion_scale":
        for v in values:
            if not _is_number(v):
                raise StudyError(f"{where}: {key}: {v!r} is not a number")
    elif name == "tilt_max_deg":
        for v in values:
            if not _is_number(v) or not 0 <= v <= 85:
                raise StudyError(f"{where}: {key}: {v!r} is not an angle in [0, 85] degrees")
    elif name == "target":
        for v in values:
            if not isinstance(v, str) or not v:
                raise StudyError(f"{where}: {key}: {v!r} is not the name of a library spec (whose [target] is used)")
            try:
                _load_base(v, path, key)
            except SpecError as exc:
                raise StudyError(f"{where}: {key}: {exc}") from None
    elif name == error_sources.FACTOR:
        pass  # parsed by error_sources.expand; each cell's spec is validated when it is built
    elif name == "image_width":
        for v in values:
            if isinstance(v, bool) or not isinstance(v, int) or v < 16:
                raise StudyError(f"{where}: {key}: {v!r} is not an image width >= 16 (pixels)")
    elif name in ("tilt_deg",) or name in SHORTHANDS:
        pass  # checked by the dataset spec's validation of each cell
    elif "." in name:
        section, _, sub = name.partition(".")
        if section not in ("camera", "target", "poses", "lighting", "render", "sensor", "motion") or not sub:
            raise StudyError(f"{where}: {key}: not a dataset spec key '<section>.<key>'")
    else:
        raise StudyError(
            f"{where}: unknown factor {name!r} (known: {', '.join(NAMED_FACTORS)}, or a spec key like 'sensor.read_noise_e')"
        )


def _apply_factor(d: dict, name: str, value: Any, path: Path | None = None) -> None:
    """Set one factor's value in a spec dict (``DatasetSpec.to_dict()`` layout); ``path``: the study file."""
    if name in ("oracle_sigma_px", "plane_angle_deg", "case"):
        return
    if name == "views":
        d["poses"]["views"] = value
    elif name == "tilt_deg":
        d["poses"]["tilt_deg"] = value
    elif name == "tilt_max_deg":
        d["poses"]["tilt_deg"] = [0.0, float(value)]
    elif name == "distortion_scale":
        d["camera"]["dist"] = [float(value) * k for k in d["camera"]["dist"]]
    elif name == "target":
        d["target"] = _load_base(value, path, "factors.target").target.to_spec()
    elif name == "image_width":  # the same lens on a resampled sensor, aspect kept
        cam = Camera.from_json(d["camera"])
        w0, h0 = cam.image_size
        d["camera"] = cam.scaled_to((int(value), max(1, round(int(value) * h0 / w0)))).to_json()
    elif name == error_sources.FACTOR:
        error_sources.apply(d, value)
    elif name in SHORTHANDS:
        section, key = SHORTHANDS[name]
        d[section][key] = value
    else:
        section, _, key = name.partition(".")
        d.setdefault(section, {})[key] = value


# -------------------------------------------------------------------- helpers


def _known_methods() -> set[str]:
    """The calibrators a study may name (available or not: an unavailable one is reported per trial)."""
    known = set(KNOWN_CALIBRATORS)
    try:
        from calib.calibrators import registry  # noqa: PLC0415
    except ImportError:
        return known
    names = getattr(registry, "METHODS", None)
    if names is not None:
        known |= set(names)
    return known


def _plugin(name: str, kind: str, where: str) -> bool:
    """Whether ``name`` is a plug-in calibrator/detector (:mod:`calib.plugins`); a malformed cmd: raises."""
    if plugins.is_command(name):
        ph, req = ((plugins.CALIBRATOR_PLACEHOLDERS, ("observations", "output")) if kind == "calibrator"
                   else (plugins.DETECTOR_PLACEHOLDERS, ("image", "output")))
        try:
            plugins.parse_command(name, ph, req)
        except plugins.PluginError as exc:
            raise StudyError(f"{where}: {kind}s: {exc}") from None
        return True
    names = calibrator_names() if kind == "calibrator" else detector_names()
    return name in names


def _load_base(base: str, path: Path | None, key: str = "base") -> DatasetSpec:
    """A spec named ``base``: a path relative to the study file ``path``, else a path or a library name."""
    if path is not None and (path.parent / base).is_file():
        return load_spec(path.parent / base)
    try:
        return load_spec(base)
    except SpecError as exc:
        raise StudyError(f"{path or 'study'}: {key}: {exc}") from None


def _merge(dst: dict, src: dict) -> None:
    for k, v in src.items():
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            _merge(dst[k], v)
        else:
            dst[k] = v


def _check_integers(obj: Any, where: str, key: str = "") -> None:
    """Refuse an integer outside TOML's 64 bits anywhere in the study (TOML 1.0 says a reader must).

    Python's TOML reader keeps a 400-digit integer, and every later check of it
    as a number would raise OverflowError; a value that large is no setting.
    """
    if isinstance(obj, dict):
        for k, v in obj.items():
            _check_integers(v, where, f"{key}.{k}" if key else str(k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_integers(v, where, f"{key}[{i}]")
    elif isinstance(obj, int) and not isinstance(obj, bool) and not -(2**63) <= obj < 2**63:
        raise StudyError(f"{where}: {key}: an integer of {len(str(abs(obj)))} digits is out of range "
                         "(TOML integers are 64-bit)")


def _detectors_refused(target, detectors) -> dict:
    """``{detector: reason}`` of the built-in image detectors that cannot find ``target`` (its type, its shape)."""
    out = {}
    for det in detectors:
        if det in IMAGE_DETECTORS:
            try:
                resolve_detector(target, det)
            except InputError as exc:
                out[det] = str(exc)
    return out


def _factor_table(data: dict, where: str) -> dict:
    """``[factors]``: a table whose every value is a non-empty list (a scalar or a string is not a sweep)."""
    factors = data.get("factors", {})
    if not isinstance(factors, dict):
        raise StudyError(f"{where}: [factors] must be a table, got {factors!r}")
    factors = dict(factors)
    for fname, values in factors.items():
        if not isinstance(values, list) or not values:
            raise StudyError(f"{where}: factors.{fname} must be a non-empty list of values, got {values!r}")
        if fname == error_sources.FACTOR:  # "all" and source names: their three levels
            try:
                factors[fname] = error_sources.expand(values)
            except ValueError as exc:
                raise StudyError(f"{where}: factors.{fname}: {exc}") from None
    return factors


def _cell_models(entries: Any, where: str, factors: dict) -> tuple:
    """Validate ``[[cell_model]]``: each ``{when = {factor = value}, model = {flag = value}}``."""
    if not isinstance(entries, list):
        raise StudyError(f"{where}: cell_model must be an array of tables [[cell_model]], got {entries!r}")
    out = []
    for i, e in enumerate(entries):
        w = f"{where}: cell_model[{i}]"
        if not isinstance(e, dict) or sorted(e) != ["model", "when"]:
            raise StudyError(f"{w}: needs exactly 'when' (factor values) and 'model' (flags), got {e!r}")
        if not isinstance(e["when"], dict) or not e["when"]:
            raise StudyError(f"{w}: 'when' must be a non-empty table of factor values")
        for k, v in e["when"].items():
            if k not in factors or v not in factors[k]:
                raise StudyError(f"{w}: when.{k} = {v!r} matches no cell (factors: {factors})")
        if not isinstance(e["model"], dict):
            raise StudyError(f"{w}: 'model' must be a table of model flags")
        try:
            Model.from_dict(e["model"], where=f"{w}: model")  # the flags alone; the cell's model is checked whole later
        except ModelError as exc:
            raise StudyError(str(exc)) from None
        out.append({"when": dict(e["when"]), "model": dict(e["model"])})
    return tuple(out)


def _is_number(v: Any) -> bool:
    return is_finite_number(v)


def _int(data, key, where, default, minimum, maximum=None):
    v = data.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum or (maximum is not None and v > maximum):
        most = "" if maximum is None else f" and <= {maximum}"
        raise StudyError(f"{where}: '{key}' must be an integer >= {minimum}{most}, got {v!r:.40}")
    return v


def _str_list(data, key, where, default):
    v = data.get(key, default)
    if not isinstance(v, list) or not v or not all(isinstance(s, str) and s for s in v):
        raise StudyError(f"{where}: '{key}' must be a non-empty list of names, got {v!r}")
    if len(set(v)) != len(v):
        raise StudyError(f"{where}: '{key}' lists a name twice: {v}")
    return list(v)
