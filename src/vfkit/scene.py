"""Declarative scenes: planes, curves and fixtures in a TOML file, validated with pydantic.

Example::

    [planes.table]
    origin = [0.45, 0.0, 0.10]            # m
    basis = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]   # the two spanning vectors x1, x2

    [curves.ring]
    circle = { center = [0.45, 0.0, 0.10], radius = 0.05, normal = [0.0, 0.0, 1.0], n = 400 }
    closed = true

    [fixtures.stay_inside]
    type = "within"      # plane | curve | within | within_unilateral | point | line
    plane = "table"
    curve = "ring"
    kp_curve = 0.01
    k_tau_schedule = [500.0, -0.002]      # Appendix B option

A curve is given by exactly one of ``points`` (list of [x, y, z]), ``circle`` or ``csv``
(a file of x,y,z rows, relative to the scene file).
"""

from __future__ import annotations

import inspect
import math
import tomllib
import typing
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import Field, PlainValidator, ValidationError, create_model, model_validator

from vfkit._config import COORD_LIMIT, ConfigModel, Coord, coord_problem
from vfkit._scene_errors import error_lines
from vfkit.control.constraint_specs import ConstraintName, ConstraintSpec
from vfkit.control.controller import ControllerConfig
from vfkit.fixtures import (
    CurveFixture,
    Fixture,
    LineFixture,
    PlaneFixture,
    PointFixture,
    UnilateralWithinCurveFixture,
    WithinCurveFixture,
    fixture_types,
)
from vfkit.geometry import Curve, Plane
from vfkit.plugins import (
    ENTRY_POINT_ERRORS,
    ENV_ERRORS,
    PluginError,
    import_env_plugins,
    import_plugins,
    load_entry_points,
)
from vfkit.sim.plant import PlantConfig

Vec3 = Annotated[list[Coord], Field(min_length=3, max_length=3)]
NonNeg = Annotated[float, Field(ge=0.0)]


#: Largest scene file read (bytes), and largest curve csv.
MAX_SCENE_BYTES = 8 * 1024 * 1024
#: Most points a scene curve may have, however it is given (points, circle n, csv rows,
#: resample_spacing).
MAX_CURVE_POINTS = 200_000


class SceneError(ValueError):
    """A scene file that cannot be used; the message lists every problem found."""


_Model = ConfigModel


class PlaneSpec(_Model):
    origin: Vec3
    basis: Annotated[list[Vec3], Field(min_length=2, max_length=2)] | None = None
    normal: Vec3 | None = None

    @model_validator(mode="after")
    def _one(self) -> PlaneSpec:
        if (self.basis is None) == (self.normal is None):
            raise ValueError("give exactly one of basis (two vectors) or normal")
        return self

    def build(self) -> Plane:
        if self.basis is not None:
            return Plane(self.origin, np.array(self.basis).T)
        return Plane.from_point_normal(self.origin, self.normal)


class CircleSpec(_Model):
    center: Vec3
    radius: Annotated[float, Field(gt=0.0)]
    normal: Vec3 = [0.0, 0.0, 1.0]
    n: Annotated[int, Field(ge=3, le=MAX_CURVE_POINTS)] = 400


class CurveSpec(_Model):
    points: Annotated[list[Vec3], Field(max_length=MAX_CURVE_POINTS)] | None = None
    circle: CircleSpec | None = None
    csv: str | None = None
    closed: bool | None = None
    resample_spacing: Annotated[float, Field(gt=0.0)] | None = None

    @model_validator(mode="after")
    def _one(self) -> CurveSpec:
        given = [x is not None for x in (self.points, self.circle, self.csv)]
        if sum(given) != 1:
            raise ValueError("give exactly one of points, circle or csv")
        return self

    def build(self, base: Path | None) -> Curve:
        closed = self.closed
        if self.circle is not None:
            c = self.circle
            frame = Plane.from_point_normal(c.center, c.normal)
            th = np.linspace(0.0, 2 * np.pi, c.n, endpoint=False)
            uv = c.radius * np.column_stack([np.cos(th), np.sin(th)])
            pts = frame.point_at(uv)
            closed = True if closed is None else closed
        elif self.csv is not None:
            pts = _read_csv(Path(self.csv) if base is None else base / self.csv)
        else:
            pts = np.array(self.points)
        curve = Curve(pts, closed=bool(closed))
        if self.resample_spacing is not None:
            count = curve.length / self.resample_spacing
            if not count <= MAX_CURVE_POINTS:
                raise ValueError(
                    f"resample_spacing = {self.resample_spacing:g} m on this "
                    f"{curve.length:.4g} m curve makes {count:.3g} points (at most "
                    f"{MAX_CURVE_POINTS:,}); use a larger spacing"
                )
            curve = curve.resample(spacing=self.resample_spacing)
        return curve


def _read_csv(path: Path) -> np.ndarray:
    """Rows of x,y,z (m) from a curve csv, within the scene limits."""
    try:
        size = path.stat().st_size
        if size > MAX_SCENE_BYTES:
            raise ValueError(f"curve csv {path} is {size:,} bytes (at most {MAX_SCENE_BYTES:,})")
        pts = np.loadtxt(path, delimiter=",", ndmin=2, max_rows=MAX_CURVE_POINTS + 1)
    except OSError as e:
        raise ValueError(f"cannot read curve csv {path}: {e.strerror or e}") from None
    except ValueError as e:
        if "curve csv" in str(e):
            raise
        raise ValueError(f"curve csv {path}: not rows of three numbers x,y,z ({e})") from None
    if pts.shape[0] > MAX_CURVE_POINTS:
        raise ValueError(f"curve csv {path} has more than {MAX_CURVE_POINTS:,} rows")
    if pts.shape[1] != 3:
        raise ValueError(f"curve csv {path}: rows need 3 columns x,y,z, got {pts.shape[1]}")
    if not np.all(np.abs(pts) <= COORD_LIMIT):
        raise ValueError(
            f"curve csv {path}: coordinates must be finite and within ±{COORD_LIMIT:g} m"
        )
    return pts


class _Common(_Model):
    """Options every fixture has."""

    activation_distance: Annotated[float, Field(gt=0.0, allow_inf_nan=True)] = math.inf
    force_stiffness: NonNeg = 0.0
    R_master: Annotated[list[Vec3], Field(min_length=3, max_length=3)] | None = None

    def options(self) -> dict[str, Any]:
        return dict(
            activation_distance=self.activation_distance,
            force_stiffness=self.force_stiffness,
            R_master=None if self.R_master is None else np.array(self.R_master),
        )


class _Options(_Common):
    """Options of the seed's plane-based laws (Appendix B)."""

    k_tau_schedule: Annotated[list[float], Field(min_length=2, max_length=2)] | None = None
    pull_away_ratio: Annotated[float, Field(gt=0.0)] | None = None
    eps_plane: NonNeg = 1e-3

    def options(self) -> dict[str, Any]:
        return dict(
            super().options(),
            k_tau_schedule=tuple(self.k_tau_schedule) if self.k_tau_schedule else None,
            pull_away_ratio=self.pull_away_ratio,
            eps_plane=self.eps_plane,
        )


class PlaneFixtureSpec(_Options):
    type: Literal["plane"]
    plane: str
    ka: NonNeg = 1.0
    k_tau: NonNeg = 0.1
    kp_plane: NonNeg = 0.01


class CurveFixtureSpec(_Options):
    type: Literal["curve"]
    plane: str
    curve: str
    ka: NonNeg = 1.0
    k_tau: NonNeg = 0.1
    kp_plane: NonNeg = 0.01
    kp_curve: NonNeg = 0.01
    eps_curve: NonNeg = 1e-3
    plane_k_tau: NonNeg = 0.0


class WithinFixtureSpec(_Options):
    type: Literal["within", "within_unilateral"]
    plane: str
    curve: str
    ka: NonNeg = 1.0
    kp_plane: NonNeg = 0.01
    kp_curve: NonNeg = 0.01
    tanh_p: Annotated[float, Field(gt=0.0)] = 100.0
    tanh_a: float | None = None
    eps_curve: NonNeg = 1e-3
    plane_k_tau: NonNeg = 0.0
    curve_correction: Literal["always", "outside"] | None = None
    planarity_tol: Annotated[float, Field(gt=0.0)] = 1e-3


class PointFixtureSpec(_Common):
    type: Literal["point"]
    target: Vec3
    ka: NonNeg = 1.0
    k_tau: NonNeg = 0.1
    kp: NonNeg = 0.01
    eps: NonNeg = 1e-3


class LineFixtureSpec(_Common):
    type: Literal["line"]
    point: Vec3
    direction: Vec3
    ka: NonNeg = 1.0
    k_tau: NonNeg = 0.1
    kp: NonNeg = 0.01
    eps: NonNeg = 1e-3


_BUILTIN_SPECS = (
    PlaneFixtureSpec,
    CurveFixtureSpec,
    WithinFixtureSpec,
    PointFixtureSpec,
    LineFixtureSpec,
)
FixtureSpec = Annotated[
    PlaneFixtureSpec | CurveFixtureSpec | WithinFixtureSpec | PointFixtureSpec | LineFixtureSpec,
    Field(discriminator="type"),
]


# ------------------------------------------------------------- user (registered) fixture types

_OPTION_FIELDS = {
    k: (f.annotation if not f.metadata else Annotated[(f.annotation, *f.metadata)], f.default)
    for k, f in _Common.model_fields.items()
}


def _numbers(value: Any) -> Any:
    """A user fixture's numeric argument: a number, a list of numbers or a list of lists, each
    a finite coordinate in metres (one message, not one per way it could have been read)."""

    def check(x: Any, depth: int) -> Any:
        if isinstance(x, bool) or isinstance(x, str) or x is None:
            raise ValueError(f"expected a number (m) or a list of numbers, got {x!r}")
        if isinstance(x, int | float):
            if not math.isfinite(x):
                raise ValueError(f"expected a finite number, got {x!r}")
            if abs(x) > COORD_LIMIT:
                raise ValueError(coord_problem(float(x)))
            return float(x)
        if isinstance(x, list | tuple) and depth < 2:
            return [check(y, depth + 1) for y in x]
        raise ValueError(
            f"expected a number (m), a list of numbers or a list of lists, got {type(x).__name__}"
        )

    return check(value, 0)


_Numbers = Annotated[Any, PlainValidator(_numbers)]


class _UserSpec(_Model):
    """Base of the spec models made from a registered fixture's constructor."""

    _cls: ClassVar[type]
    _refs: ClassVar[dict[str, str]]  # constructor argument -> "plane" | "curve"


def _field_for(annotation: Any) -> tuple[Any, str | None]:
    """The scene-side type of a constructor argument, and whether it names a plane/curve."""
    args = typing.get_args(annotation)
    if annotation is Plane or Plane in args:
        return str, "plane"
    if annotation is Curve or Curve in args:
        return str, "curve"
    if annotation in (float, int, bool, str):
        return annotation, None
    if annotation in (inspect.Parameter.empty, Any, object, np.ndarray) or not args:
        return _Numbers, None
    return annotation, None


def user_spec(name: str, cls: type) -> type[_UserSpec]:
    """A validated spec model for a registered fixture type, from its ``__init__`` signature:
    arguments annotated ``Plane``/``Curve`` take the name of a scene plane/curve; numbers and
    arrays take TOML numbers and lists; ``**options`` admits ``ka`` and the options every
    fixture has (activation_distance, force_stiffness, R_master), forwarded to the base class."""
    sig = inspect.signature(cls.__init__)
    try:
        hints = typing.get_type_hints(cls.__init__)
    except Exception:  # unresolvable annotations: treat every argument as numbers
        hints = {}
    fields: dict[str, Any] = {"type": (Literal[name], ...)}
    refs: dict[str, str] = {}
    for pname, prm in list(sig.parameters.items())[1:]:
        if prm.kind is prm.VAR_POSITIONAL:
            continue
        if prm.kind is prm.VAR_KEYWORD:
            extra = {"ka": (NonNeg, 1.0), **_OPTION_FIELDS}  # forwarded to the base class
            fields.update({k: v for k, v in extra.items() if k not in fields})
            continue
        ann, ref = _field_for(hints.get(pname, prm.annotation))
        if ref:
            refs[pname] = ref
        default = ... if prm.default is prm.empty else prm.default
        if isinstance(default, np.ndarray):
            default = default.tolist()
        fields[pname] = (ann, default)
    model = create_model(f"{cls.__name__}Spec", __base__=_UserSpec, **fields)
    model._cls = cls
    model._refs = refs
    return model


_SPEC_CACHE: dict[tuple, type] = {}


def scene_spec_model() -> type[SceneSpec]:
    """SceneSpec extended with every registered fixture type (cached per registry state)."""
    load_entry_points()
    import_env_plugins()
    reg = fixture_types()
    if not reg:
        return SceneSpec
    key = tuple(sorted((n, id(c)) for n, c in reg.items()))
    model = _SPEC_CACHE.get(key)
    if model is None:
        specs = tuple(user_spec(n, c) for n, c in sorted(reg.items()))
        union = typing.Union[_BUILTIN_SPECS + specs]  # noqa: UP007 (built at run time)
        model = create_model(
            "SceneSpec",
            __base__=SceneSpec,
            fixtures=(dict[str, Annotated[union, Field(discriminator="type")]], {}),
        )
        _SPEC_CACHE.clear()
        _SPEC_CACHE[key] = model
    return model


class TrialTable(_Model):
    """A study's trial settings (``[trial]`` in a scene file)."""

    seconds: Annotated[float, Field(gt=0.0, le=600.0)] = 30.0  # simulated seconds per trial


class SceneSpec(_Model):
    imports: list[str] = []  # plug-ins imported before validation (vfkit.plugins)
    planes: dict[str, PlaneSpec] = {}
    curves: dict[str, CurveSpec] = {}
    fixtures: dict[str, FixtureSpec] = {}
    constraints: dict[ConstraintName, ConstraintSpec] = {}  # docs/constraints.md
    controller: ControllerConfig | None = None  # station controller gains and limits
    plant: PlantConfig | None = None  # simulated plant settings
    trial: TrialTable | None = None  # the study's trial length (vfkit study --scene)

    @model_validator(mode="after")
    def _same_period(self) -> SceneSpec:
        dt = self.controller.dt if self.controller is not None else ControllerConfig().dt
        ts = self.plant.timestep if self.plant is not None else PlantConfig().timestep
        if abs(dt - ts) > 1e-12:
            raise ValueError(
                f"controller.dt = {dt} s must equal plant.timestep = {ts} s (one control "
                "tick per simulation step)"
            )
        return self


class Scene:
    """Built scene: named planes, curves and fixtures."""

    def __init__(
        self,
        planes: dict[str, Plane],
        curves: dict[str, Curve],
        fixtures: dict[str, Fixture],
        spec: SceneSpec,
        constraints: dict | None = None,
    ) -> None:
        self.planes = planes
        self.curves = curves
        self.fixtures = fixtures
        self.constraints = dict(constraints or {})  # name -> fixtures.constraints.Constraint
        self.spec = spec
        self.controller = spec.controller
        self.plant = spec.plant

    @property
    def task_plane(self) -> Plane:
        """The tasks' plane: ``table`` when the scene names one, else its first plane."""
        return self.planes.get("table") or next(iter(self.planes.values()))

    def __repr__(self) -> str:
        names = {k: list(getattr(self, k)) for k in ("planes", "curves", "fixtures", "constraints")}
        return "Scene(" + ", ".join(f"{k}={v}" for k, v in names.items()) + ")"


def _ref(kind: str, name: str, table: dict, where: str) -> Any:
    if name not in table:
        have = ", ".join(sorted(table)) or "none defined"
        raise SceneError(f"{where}: unknown {kind} {name!r} (defined: {have})")
    return table[name]


def build_scene(
    data: dict[str, Any], base: Path | None = None, source: str = "scene", run_imports: bool = True
) -> Scene:
    """Validate a scene mapping (as parsed from TOML) and build its objects.

    The scene's ``imports`` (files relative to ``base``, or modules: :mod:`vfkit.plugins`)
    are imported first, so the types they register are known; with ``run_imports=False``
    (a scene loaded from the station's page) they must have been imported already."""
    if isinstance(data, dict) and "imports" in data:
        try:
            import_plugins(data["imports"], base, run=run_imports)
        except PluginError as e:
            raise SceneError(f"{source}: imports: {e}") from None
    model = scene_spec_model()
    try:
        spec = model.model_validate(data)
    except ValidationError as e:
        lines = [f"{source}: invalid scene", *error_lines(e, data, ENTRY_POINT_ERRORS, model)]
        lines += [f"  (VFKIT_PLUGINS: {msg})" for msg in ENV_ERRORS.values()]
        raise SceneError("\n".join(lines)) from None
    planes, curves, fixtures = {}, {}, {}
    for name, ps in spec.planes.items():
        try:
            planes[name] = ps.build()
        except ValueError as e:
            raise SceneError(f"{source}: planes.{name}: {e}") from None
    for name, cs in spec.curves.items():
        try:
            curves[name] = cs.build(base)
        except ValueError as e:
            raise SceneError(f"{source}: curves.{name}: {e}") from None
    for name, fs in spec.fixtures.items():
        where = f"{source}: fixtures.{name}"
        try:
            fixtures[name] = _build_fixture(fs, planes, curves, where)
        except SceneError:
            raise
        except ValueError as e:
            raise SceneError(f"{where}: {e}") from None
    constraints = {}
    for name, ks in spec.constraints.items():
        try:
            constraints[name] = ks.build(base)
        except ValueError as e:
            raise SceneError(f"{source}: constraints.{name}: {e}") from None
    return Scene(planes, curves, fixtures, spec, constraints)


def _build_fixture(fs, planes, curves, where) -> Fixture:
    if isinstance(fs, _UserSpec):
        kw = fs.model_dump(exclude={"type"})
        for arg, kind in fs._refs.items():
            kw[arg] = _ref(kind, kw[arg], planes if kind == "plane" else curves, where)
        if kw.get("R_master") is not None:
            kw["R_master"] = np.array(kw["R_master"])
        return fs._cls(**kw)
    if isinstance(fs, PointFixtureSpec):
        g = dict(ka=fs.ka, k_tau=fs.k_tau, kp=fs.kp, eps=fs.eps)
        return PointFixture(fs.target, **g, **fs.options())
    if isinstance(fs, LineFixtureSpec):
        g = dict(ka=fs.ka, k_tau=fs.k_tau, kp=fs.kp, eps=fs.eps)
        return LineFixture(fs.point, fs.direction, **g, **fs.options())
    plane = _ref("plane", fs.plane, planes, where)
    # gains and law settings go to the constructor by name; options via _Options.options()
    kw = fs.model_dump(exclude={"type", "plane", "curve", *_Options.model_fields})
    kw.update(fs.options())
    if isinstance(fs, PlaneFixtureSpec):
        return PlaneFixture(plane, **kw)
    curve = _ref("curve", fs.curve, curves, where)
    if isinstance(fs, CurveFixtureSpec):
        return CurveFixture(plane, curve, **kw)
    cls = UnilateralWithinCurveFixture if fs.type == "within_unilateral" else WithinCurveFixture
    return cls(plane, curve, **kw)


def with_task_geometry(scene: Scene) -> Scene:
    """``scene`` with the seed's plane ``table`` and curve ``circle`` (seed_tasks.toml) where
    it has none: the tasks start and are scored on them, so a scene of one's own fixtures
    runs as it is."""
    if "table" in scene.planes and "circle" in scene.curves:
        return scene
    seed_tasks = packaged_scene()
    planes = {"table": seed_tasks.planes["table"], **scene.planes}
    curves = {"circle": seed_tasks.curves["circle"], **scene.curves}
    return Scene(planes, curves, scene.fixtures, scene.spec, scene.constraints)


def packaged_scene(name: str = "seed_tasks") -> Scene:
    """A scene shipped with vfkit (``seed_tasks``: the seed's three tasks, Table IV.1)."""
    f = _packaged(name)
    if f is None:
        raise SceneError(f"no packaged scene named {name!r}")
    return loads_scene(f.read_text(), source=f"{name}.toml")


def _packaged(name: str):
    """The packaged scene file ``name`` (a Traversable), or None where there is none."""
    from importlib import resources

    f = resources.files("vfkit").joinpath(f"scenes/{name}.toml")
    return f if f.is_file() else None


def packaged_scenes() -> list[str]:
    """The names of the scenes shipped with vfkit (``seed_tasks``, its variants, ...)."""
    from importlib import resources

    d = resources.files("vfkit").joinpath("scenes")
    return sorted(f.name.removesuffix(".toml") for f in d.iterdir() if f.name.endswith(".toml"))


def scene_file(path: str | Path) -> Path:
    """The scene file ``path`` names: a file, or a packaged scene's name (``seed_tasks``,
    ``seed_tasks_equations``: see :func:`packaged_scenes`) where no such file exists."""
    p = Path(path)
    name = str(path)
    if not p.exists() and "/" not in name and not name.endswith(".toml"):
        f = _packaged(name)
        if f is not None:
            return Path(str(f))
    return p


def load_scene(path: str | Path, run_imports: bool = True) -> Scene:
    """Read and build a scene TOML file (or a packaged scene by name, :func:`scene_file`);
    SceneError (a ValueError) says what is wrong. ``run_imports``: see :func:`build_scene`."""
    p = scene_file(path)
    try:
        if p.is_dir():
            raise SceneError(f"scene file {p} is a folder; give a .toml file")
        size = p.stat().st_size
        if size > MAX_SCENE_BYTES:
            raise SceneError(f"scene file {p} is {size:,} bytes (at most {MAX_SCENE_BYTES:,})")
        raw = p.read_bytes()
    except OSError as e:
        hint = ""
        if "/" not in str(path) and not str(path).endswith(".toml"):
            hint = f" (a packaged scene is one of: {', '.join(packaged_scenes())})"
        raise SceneError(f"cannot read scene file {p}: {e.strerror or e}{hint}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(
            f"{p}: not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start}); "
            "TOML files must be UTF-8"
        ) from None
    return loads_scene(text, base=p.parent, source=str(p), run_imports=run_imports)


def loads_scene(
    text: str, base: Path | None = None, source: str = "scene", run_imports: bool = True
) -> Scene:
    """Build a scene from TOML text."""
    if len(text) > MAX_SCENE_BYTES:
        raise SceneError(f"{source}: {len(text):,} characters (at most {MAX_SCENE_BYTES:,})")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{source}: not valid TOML: {e}") from None
    return build_scene(data, base=base, source=source, run_imports=run_imports)
