"""The run configuration: one pydantic model tree for the CLI file, the REST
body and the JSON schema.

Every field carries its unit and its allowed range, so a bad value is refused
before anything moves, with a message naming the key, the value and what is
allowed: every number is finite (no NaN or infinity), every integer bounded
so the loop can hold it (int64), every list bounded in length.  Presets (``engine.presets``) are plain dictionaries of overrides
applied on top of these defaults.

The sections whose fields depend on a kind (``rig``, ``compensator``,
``excitation``, ``substructure``) are tagged unions on ``kind``
(``_KindSection``): one model per kind with only the fields that kind reads,
registered in its section's ``KINDS``; a field of another kind is refused by
name, a section without ``kind`` is its default kind, and the JSON schema's
``oneOf`` and discriminator mapping say which field belongs to which kind.
A config stored before (every kind's fields in each section) is read with
``stored_config`` / ``drop_other_kinds``.
"""
from __future__ import annotations

import math
import typing
from typing import Annotated, Any, ClassVar, Literal, Union

from annotated_types import Ge, Gt, Le, Lt, MaxLen
from pydantic import (BaseModel, BeforeValidator, ConfigDict, Field, StrictBool, TypeAdapter, ValidationError,
                      model_validator)


MAX_STEPS = 50_000_000   # steps of one run (duration / dt)
MAX_DOF = 200            # degrees of freedom of an mdof substructure (a 200x200 M, C, K)
MAX_SCHEDULE = 1000      # plant changes of one run
SEED_MAX = 2**63 - 1     # seeds are int64 where the loop keeps them
LONG_VALUE = 20          # a list longer than this is not echoed back in an error


class ConfigError(ValueError):
    """A configuration a user wrote is wrong; the message says which key, what
    value and what is allowed.

    ``key`` (dotted, e.g. ``rig.kp``; None: the config as a whole), ``value``
    (the value refused) and ``rule`` (what is allowed, where the raiser
    states it apart) are fields, so the REST API maps them to its 422 body
    without reading the message; ``errors``: one entry per bad field
    (``describe_validation_error``) where the error is a failed validation."""

    def __init__(self, message: str, *, key: str | None = None, value: Any = None, rule: str | None = None,
                 errors: list[dict] | None = None):
        super().__init__(message)
        self.key, self.value, self.rule, self.errors = key, value, rule, errors


class _Section(BaseModel):
    # extra="forbid": a misspelt key is an error, never silently ignored;
    # allow_inf_nan=False: every float of the tree, in lists and tuples too,
    # is finite (NaN or an infinity would only fail later, inside the loop).
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


class _KindSection(_Section):
    """Base of a section whose fields depend on its ``kind`` (rig,
    compensator, excitation, substructure): a tagged union.

    The base holds the fields every kind has; each kind is its own model
    (a subclass) with only the fields that kind reads, registered in
    ``KINDS`` (``_kinds``), so a field given for another kind is refused
    by name.  A section without ``kind`` is the section's default kind.
    Calling the base, ``RigConfig(kind="benchmark", ...)``, builds the
    model of that kind; ``isinstance(x, RigConfig)`` holds for every kind."""

    SECTION: ClassVar[str] = ""
    DEFAULT_KIND: ClassVar[str] = ""
    KINDS: ClassVar[dict[str, type[_KindSection]]] = {}
    UNION: ClassVar[Any] = None   # the discriminated union a RunConfig field holds

    def __new__(cls, *args, **data):
        if "KINDS" not in cls.__dict__:   # a kind's own model
            return super().__new__(cls)
        kind = data.get("kind", cls.DEFAULT_KIND)
        model = cls.KINDS.get(kind) if isinstance(kind, str) else None
        if model is None:   # not a kind of this section: pydantic says so, as for a REST body
            TypeAdapter(cls.UNION).validate_python(data)
        return super().__new__(model)

    def check_run(self, run: RunConfig) -> None:
        """Rules between this kind's fields and the rest of the run (dt, the
        rig); ``ConfigError`` naming the key.  Most kinds have none."""


def _kind(value: str, description: str | None = None):
    """The ``kind`` field of one kind's model: that one value."""
    return Field(value, description=description) if description else Field(value)


def _kinds(base: type[_KindSection], *models: type[_KindSection]):
    """Register ``models`` as the kinds of ``base`` (in order: the schema's
    and the error messages' order) and return the union a ``RunConfig``
    field holds: discriminated by ``kind``, with a missing ``kind`` read as
    the section's default."""
    base.KINDS = {m.model_fields["kind"].default: m for m in models}

    def default_kind(value):
        if isinstance(value, dict) and "kind" not in value:
            return {"kind": base.DEFAULT_KIND, **value}
        return value

    doc = " ".join((base.__doc__ or "").split())
    union = Union[models]  # noqa: UP007 (a union of a tuple of models)
    base.UNION = Annotated[union, Field(discriminator="kind", description=doc or None), BeforeValidator(default_kind)]
    return base.UNION


def kind_base(annotation) -> type[_KindSection] | None:
    """The section base (``RigConfig``, ...) whose union ``annotation`` is, or None."""
    if typing.get_origin(annotation) is not Union:
        return None
    args = typing.get_args(annotation)
    for cls in args[0].__mro__ if isinstance(args[0], type) else ():
        if isinstance(cls, type) and issubclass(cls, _KindSection) and "KINDS" in cls.__dict__ \
                and all(a in cls.KINDS.values() for a in args):
            return cls
    return None


def owners(base: type[_KindSection], name: str) -> list[str]:
    """The kinds of ``base`` that have the field ``name``."""
    return [kind for kind, model in base.KINDS.items() if name in model.model_fields]


def field_value(section: _KindSection, name: str):
    """``section.name``, or where this kind has no such field the default of
    the kind that has it (a compiled kernel's parameter slot, which this
    kind never reads)."""
    if name in type(section).model_fields:
        return getattr(section, name)
    base = next(c for c in type(section).__mro__ if "KINDS" in c.__dict__)
    return base.KINDS[owners(base, name)[0]].model_fields[name].get_default(call_default_factory=True)


def stored_config(tree: dict) -> RunConfig:
    """A config stored in a recording, a campaign's store or an export
    (``model_dump`` of its time) as a ``RunConfig``.  Recordings made
    before the sections became tagged unions hold every kind's fields in
    each section: the fields the section's kind does not have are dropped
    (that kind never read them), then the tree is validated as any other."""
    return validate_config(drop_other_kinds(tree))


def drop_other_kinds(tree: dict) -> dict:
    """``tree`` (a config as a nested dict) with, in each kind section, the
    fields of other kinds removed; unknown keys are kept, to be refused."""
    if not isinstance(tree, dict):
        return tree
    out = dict(tree)
    for name, base in KIND_SECTIONS.items():
        section = out.get(name)
        if isinstance(section, dict):
            out[name] = section_for_kind(base, section, section.get("kind", base.DEFAULT_KIND))
    return out


def section_for_kind(base: type[_KindSection], section: dict, kind) -> dict:
    """``section`` without the fields that another kind of ``base`` has and
    ``kind`` has not (a ``kind`` that is no kind of ``base``: as it is)."""
    model = base.KINDS.get(kind) if isinstance(kind, str) else None
    if model is None:
        return section
    return {k: v for k, v in section.items() if k in model.model_fields or not owners(base, k)}


# M, C or K of an mdof substructure: at most MAX_DOF rows of at most MAX_DOF numbers
_Matrix = list[Annotated[list[float], Field(max_length=MAX_DOF)]]


_EXCITATION_KIND = "sine or noise: d directly; ground-motion: xg_dd into the substructure"
_RAMP = ("sine or noise: half-cosine fade-in of d over this time, s "
         "(a command that starts at full speed or off zero jumps the actuator)")
_SEED = "seed of the noise or of the synthetic accelerogram"


class ExcitationConfig(_KindSection):
    """What drives the test: a displacement law for d, or a ground motion xg_dd
    that the numerical substructure turns into d."""

    SECTION: ClassVar[str] = "excitation"
    DEFAULT_KIND: ClassVar[str] = "sine"
    GROUND_MOTION: ClassVar[bool] = False   # drives a numerical substructure, not d
    kind: Literal["sine", "noise", "ground-motion"] = Field("sine", description=_EXCITATION_KIND)


class SineExcitation(ExcitationConfig):
    kind: Literal["sine"] = _kind("sine", _EXCITATION_KIND)
    amplitude: float = Field(0.05, gt=0, le=1.0, description="sine amplitude, m")
    frequency: float = Field(2.0, gt=0, le=100.0, description="sine frequency, Hz")
    ramp: float = Field(0.0, ge=0, le=60.0, description=_RAMP)


class NoiseExcitation(ExcitationConfig):
    kind: Literal["noise"] = _kind("noise", _EXCITATION_KIND)
    rms: float = Field(0.01, gt=0, le=1.0, description="band-limited noise rms, m")
    cutoff: float = Field(20.0, gt=0, le=1000.0, description="band-limited noise cut-off, Hz")
    seed: int = Field(1, ge=0, le=SEED_MAX, description=_SEED)
    ramp: float = Field(0.0, ge=0, le=60.0, description=_RAMP)


class GroundMotionExcitation(ExcitationConfig):
    GROUND_MOTION: ClassVar[bool] = True
    kind: Literal["ground-motion"] = _kind("ground-motion", _EXCITATION_KIND)
    seed: int = Field(1, ge=0, le=SEED_MAX, description=_SEED)
    file: str | None = Field(
        None, max_length=4096, description="ground-motion file (.AT2, or text/CSV with one or two columns); "
        "none: the embedded synthetic accelerogram")
    file_dt: float | None = Field(
        None, ge=1e-6, le=1.0, description="sample interval of a one-column file, s")
    units: Literal["g", "m/s2"] = Field("g", description="acceleration units of a text file")
    pga: float | None = Field(
        None, gt=0, le=3.0, description="scale the ground motion to this peak, g; none: as recorded")
    record: Literal["el-centro", "kobe", "morgan-hill"] | None = Field(
        None, description="one of the maRTHS benchmark's records, embedded (m/s^2, with their free decay); "
        "none: excitation.file, or the synthetic accelerogram")
    scale: float | None = Field(
        None, gt=0, le=10.0, description="multiply the ground motion by this factor (the maRTHS benchmark's "
        "intensity, 0.4); none: as recorded, or excitation.pga")

    @model_validator(mode="after")
    def _one_source_one_scaling(self):
        if self.record is not None and self.file is not None:
            raise ConfigError(f"excitation.record = {self.record} and excitation.file are two ground motions: "
                              "give one (remove excitation.file for the embedded record)", key="excitation.file",
                              value=self.file)
        if self.scale is not None and self.pga is not None:
            raise ConfigError("excitation.scale and excitation.pga both scale the ground motion: give one",
                              key="excitation.scale", value=self.scale)
        return self


Excitation = _kinds(ExcitationConfig, SineExcitation, NoiseExcitation, GroundMotionExcitation)


class SubstructureConfig(_KindSection):
    """The numerical substructure (NS).  ``base-isolated`` builds the two-DOF
    building of the paper's Sect. 4 from periods; ``mdof`` takes M, C, K;
    ``opensees`` serves an OpenSees model's genericClient element, which
    integrates the structure and sends each target (docs/opensees.md)."""

    SECTION: ClassVar[str] = "substructure"
    DEFAULT_KIND: ClassVar[str] = "none"
    PRESENT: ClassVar[bool] = True          # a numerical substructure (none: not)
    NEEDS_GROUND_MOTION: ClassVar[bool] = True   # the loop integrates it from xg_dd
    EXTERNAL: ClassVar[bool] = False   # another program integrates it and sends targets (OpenSees)
    kind: Literal["none", "base-isolated", "mdof", "opensees", "marths"] = "none"


class NoSubstructure(SubstructureConfig):
    PRESENT: ClassVar[bool] = False
    NEEDS_GROUND_MOTION: ClassVar[bool] = False
    kind: Literal["none"] = "none"


class BaseIsolatedSubstructure(SubstructureConfig):
    kind: Literal["base-isolated"] = "base-isolated"
    isolated_period: float = Field(1.0, gt=0, le=10.0, description="rigid-body isolated period with isolator_stiffness, s")
    fixed_base_period: float = Field(0.4, gt=0, le=10.0, description="superstructure fixed-base period, s")
    damping_ratio: float = Field(0.02, ge=0, lt=1.0, description="superstructure damping ratio")
    isolator_stiffness: float = Field(800e3, gt=0, le=1e10,
                                      description="K_h,eq of the isolator used to size the mass, N/m")
    base_mass_fraction: float = Field(0.2, gt=0, lt=1.0, description="base-slab mass / total mass")


class MdofSubstructure(SubstructureConfig):
    kind: Literal["mdof"] = "mdof"
    mass: _Matrix | None = Field(None, max_length=MAX_DOF, description="mdof: M, kg")
    damping: _Matrix | None = Field(None, max_length=MAX_DOF, description="mdof: C, N s/m")
    stiffness: _Matrix | None = Field(None, max_length=MAX_DOF, description="mdof: K of the numerical part, N/m")
    interface_dof: int = Field(0, ge=0, lt=MAX_DOF,
                               description="mdof: DOF whose displacement is d and which receives F")

    @model_validator(mode="after")
    def _matrices(self):
        for name in ("mass", "damping", "stiffness"):
            m = getattr(self, name)
            if m is None:
                raise ConfigError(f"substructure.{name} is required when substructure.kind = mdof",
                                  key=f"substructure.{name}")
            n = len(m)
            if any(len(row) != n for row in m):
                raise ConfigError(f"substructure.{name} must be a square matrix (n lists of n numbers)",
                                  key=f"substructure.{name}")
        if not len(self.mass) == len(self.damping) == len(self.stiffness):
            raise ConfigError("substructure.mass, damping and stiffness must have the same size")
        if self.interface_dof >= len(self.mass):
            raise ConfigError(f"substructure.interface_dof = {self.interface_dof} is out of range: "
                              f"allowed 0..{len(self.mass) - 1}", key="substructure.interface_dof",
                              value=self.interface_dof)
        return self


class OpenSeesSubstructure(SubstructureConfig):
    NEEDS_GROUND_MOTION: ClassVar[bool] = False   # OpenSees integrates it, with its own record
    EXTERNAL: ClassVar[bool] = True
    kind: Literal["opensees"] = "opensees"
    host: str = Field("127.0.0.1", min_length=1, max_length=255, pattern=r"^[A-Za-z0-9.:\-]+$",
                      description="opensees: the address the run listens on for the genericClient element")
    port: int = Field(8090, ge=0, le=65535, description="opensees: the port it listens on (0: any free port)")
    n: int = Field(2, ge=2, le=MAX_DOF,
                   description="opensees: the element's -dof entries over all its nodes (2: a spring from a "
                   "fixed node to a mass)")
    dof: int = Field(1, ge=0, lt=MAX_DOF,
                     description="opensees: which of the n entries is the rig's DOF (its displacement is the "
                     "target, its force F)")
    reaction_dof: int | None = Field(
        0, ge=0, lt=MAX_DOF,
        description="opensees: the entry that gets the reaction -F (the fixed node's); d is the displacement "
        "of dof relative to it; none: d is dof's displacement and the other entries get 0")
    analysis_dt: float | None = Field(
        None, gt=0, le=1.0,
        description="opensees: OpenSees' analysis step, s, a whole multiple of dt (the loop runs "
        "analysis_dt / dt steps per target); none: dt")
    timeout: float = Field(10.0, gt=0, le=3600.0,
                           description="opensees: s the connected client may stay silent before the run ends "
                           "in its safe state")
    connect_timeout: float = Field(600.0, gt=0, le=86400.0,
                                   description="opensees: s the run waits for the client to connect")
    tangent_stiffness: float = Field(
        0.0, ge=0, le=1e12,
        description="opensees: the specimen stiffness answered to getTangentStiff and getInitialStiff, N/m")
    identify_tangent_stiffness: bool = Field(
        False, description="opensees: answer getTangentStiff and getInitialStiff with the specimen stiffness "
        "identified live (F against y, least squares over the last 0.5 s of the test), tangent_stiffness "
        "until the rig has moved")
    extrapolation: int | None = Field(
        None, ge=0, le=1_000_000,
        description="opensees, realtime: loop steps (of dt) the command is extrapolated past the last target "
        "while OpenSees computes the next (the predictor-corrector); a target later than that slows the command "
        "to a hold and stretches the test; 0..analysis_dt/dt - 1; none: half the analysis step, "
        "(analysis_dt/dt) // 2")

    @model_validator(mode="after")
    def _entries(self):
        for name in ("dof", "reaction_dof"):
            v = getattr(self, name)
            if v is not None and v >= self.n:
                raise ConfigError(f"substructure.{name} = {v} is out of range: allowed 0..{self.n - 1} "
                                  f"(substructure.n = {self.n} entries)", key=f"substructure.{name}", value=v)
        if self.reaction_dof == self.dof:
            raise ConfigError(f"substructure.reaction_dof = {self.dof} is the rig's dof: "
                              "choose another entry, or none", key="substructure.reaction_dof", value=self.dof)
        return self

    def substeps(self, dt: float) -> int:
        """Loop steps per OpenSees analysis step."""
        return 1 if self.analysis_dt is None else int(round(self.analysis_dt / dt))

    def extrapolation_steps(self, dt: float) -> int:
        """Loop steps the realtime command may be extrapolated past the last target."""
        return self.substeps(dt) // 2 if self.extrapolation is None else self.extrapolation

    def check_run(self, run: RunConfig) -> None:
        n = self.substeps(run.dt)
        if self.analysis_dt is not None and (
                n < 1 or abs(n * run.dt - self.analysis_dt) > 1e-9 * self.analysis_dt):
            raise ConfigError(f"substructure.analysis_dt = {self.analysis_dt:g} s must be a whole "
                              f"multiple of dt = {run.dt:g} s (the loop steps per OpenSees step)",
                              key="substructure.analysis_dt", value=self.analysis_dt)
        if self.extrapolation is not None and self.extrapolation > n - 1:
            raise ConfigError(f"substructure.extrapolation = {self.extrapolation} loop steps is too long for an "
                              f"analysis step of {n} loop steps (analysis_dt / dt): allowed 0..{n - 1}, so that "
                              "at least one step is left to correct toward the target",
                              key="substructure.extrapolation", value=self.extrapolation)


class MarthsSubstructure(SubstructureConfig):
    """The multi-axial benchmark's 29-DOF numerical substructure (the
    3-storey 4-bay reference frame minus the physical frame's partition,
    Newmark average acceleration; engine.marths, docs/marths.md)."""

    kind: Literal["marths"] = "marths"

    def check_run(self, run: RunConfig) -> None:
        if run.rig.ACTUATORS != 2:
            raise ConfigError("substructure.kind = marths is loaded at its interface by two actuators: set "
                              "rig.kind = marths (or take the preset marths)", key="substructure.kind",
                              value="marths")


Substructure = _kinds(SubstructureConfig, NoSubstructure, BaseIsolatedSubstructure, MdofSubstructure,
                      OpenSeesSubstructure, MarthsSubstructure)


class ScheduleStep(_Section):
    """A change of the first-order rig's plant at time t (to show adaptation)."""

    t: float = Field(ge=0, le=3600.0, description="time of the change, s")
    tau: float | None = Field(None, gt=0, le=10.0, description="new time constant, s")
    k: float | None = Field(None, gt=0, le=10.0, description="new gain")


class SafetyConfig(_Section):
    """Interlocks of one rig and the safe state a run ends in (``engine.safety``).

    Every step is checked between read and write: the reading (finite,
    |y|, |F|, the tracking error |r_{k-1} - y_k| of the rig) and the new
    command (finite, |r|, the rate |r_k - r_{k-1}| / dt).  A trip, a stop
    request, a lost realtime deadline or the recorder falling behind put the
    command into the safe state: hold the last command sent for
    ``hold_time``, then ramp it linearly to ``rest_position`` over
    ``ramp_time`` (longer if ``max_rate`` needs it), while the rig still
    answers.  A limit left at none is derived from the rig's stroke (and dt).

    The defaults stop what no test should do (a tracking error of a quarter
    of the stroke, a command moving faster than 10 m/s) and let every preset
    run to the end on the simulated rigs, whose worst are about 35 mm and
    3 m/s (the noise of sim1 and sim2).  On a real rig set ``max_error``, ``max_rate`` and ``max_F`` to
    what the actuator and the specimen allow.
    """

    max_r: float | None = Field(
        None, gt=0, le=10.0, description="limit on |r|, m; none: rig.stroke")
    max_y: float | None = Field(
        None, gt=0, le=10.0, description="limit on |y|, m; none: rig.stroke")
    max_F: float = Field(
        250e3, gt=0, le=1e9,
        description="limit on |F|, N (the simulated actuator delivers at most 210 kN); "
        "set the load cell's or the specimen's rating")
    max_error: float | None = Field(
        None, gt=0, le=20.0,
        description="limit on the rig's tracking error |r_{k-1} - y_k|, m; none: 0.25 rig.stroke")
    max_rate: float | None = Field(
        10.0, gt=0, le=1e6,
        description="limit on the command rate |r_k - r_{k-1}| / dt, m/s; none: no limit "
        "(set the actuator's velocity for a real rig)")
    min_stability_margin: float | None = Field(
        None, gt=0, le=100.0,
        description="RTHS runs: enter the safe state when the live stability margin (critical delay / effective "
        "delay of the loop, engine.stability) falls below this; none: no such interlock (the margin is still "
        "computed, recorded and shown)")
    hold_time: float = Field(
        0.5, ge=0, le=60.0,
        description="safe state: hold the last command sent this long (at least one step), s")
    ramp_time: float = Field(
        2.0, ge=0, le=600.0,
        description="safe state: then ramp the command to rest_position over this time, s")
    rest_position: float = Field(
        0.0, ge=-10.0, le=10.0,
        description="safe state: where the ramp ends, m (within the stroke and max_r)")
    emergency_ramp_time: float = Field(
        0.5, gt=0, le=60.0,
        description="emergency stop: no hold, ramp to rest_position at max_rate, or over this time "
        "where max_rate is none, s")


class BenchmarkPlantConfig(_Section):
    """The RTHS benchmark plant (Silva, Gomez, Maghareh, Dyke, Spencer 2020),
    command u to measured displacement x (``engine.rigs.benchmark``)::

        G(s) = gain a1b0 / ((s^2 + b1 s + b2) ((s + a3)(m_e s^2 + c_e s + k_e) + a2 s) + a1b0)

    with c_e = 2 zeta_e sqrt(k_e m_e).  The defaults are the benchmark's
    nominal values; change them to study a perturbed plant (an unstable
    combination is refused when the rig is built)."""

    gain: float = Field(1.0261, gt=0, le=10.0, description="command gain")
    a1b0: float = Field(2.1283e13, gt=0, le=1e16,
                        description="servo-valve gain a1 b0, N/(m s^3)")
    a2: float = Field(4.2297e6, ge=0, le=1e10,
                      description="oil-column (velocity) feedback a2, N/m")
    a3: float = Field(3.3, ge=0, le=1e4, description="actuator chamber pole a3, 1/s")
    b1: float = Field(425.0, ge=0, le=1e5, description="servo-valve damping term b1, 1/s")
    b2: float = Field(9.9976e4, gt=0, le=1e10,
                      description="servo-valve stiffness term b2, 1/s^2")
    m_e: float = Field(29.13, gt=0, le=1e5, description="moving mass m_e, kg")
    k_e: float = Field(1.19e6, ge=0, le=1e10, description="specimen stiffness k_e, N/m")
    zeta_e: float = Field(0.0097, ge=0, le=10.0, description="specimen damping ratio zeta_e")


MAX_MODEL_ORDER = 4  # of an identified rig's denominator
_Finite = Annotated[float, Field(allow_inf_nan=False)]
MAX_MODEL_DELAY = 0.2  # s


class IdentifiedModel(_Section):
    """A linear model of a rig identified from a recording (``engine.identify``),
    played by ``rig.kind = identified``: y = G(s) e^(-s delay) r with
    G(s) = num(s) / den(s) in continuous time (so it runs at any dt), and a
    spring-dashpot specimen F = specimen_stiffness y + specimen_damping y'."""

    num: tuple[_Finite, ...] = Field(min_length=1, max_length=MAX_MODEL_ORDER,
                                     description="numerator of G(s), highest power of s first")
    den: tuple[_Finite, ...] = Field(min_length=2, max_length=MAX_MODEL_ORDER + 1,
                                     description=f"denominator of G(s), highest power of s first; "
                                   f"order 1..{MAX_MODEL_ORDER}")
    delay: float = Field(0.0, ge=0, le=MAX_MODEL_DELAY,
                         description="pure delay of y behind r, s")
    specimen_stiffness: float = Field(0.0, ge=0, le=1e10, description="k_s, N/m")
    specimen_damping: float = Field(0.0, ge=0, le=1e9, description="c_s, N s/m")
    source: str | None = Field(None, description="the recording the model was identified from")

    @model_validator(mode="after")
    def _proper_and_stable(self):
        import numpy as np

        # finiteness and the lengths' bounds are the fields' own rules
        num, den = np.asarray(self.num, float), np.asarray(self.den, float)
        if den[0] == 0:
            raise ValueError("rig.model.den must have a non-zero first (highest-power) coefficient")
        order = den.size - 1
        if num.size > order:
            raise ValueError(f"rig.model.num must have 1..{order} coefficients (a strictly proper G(s))")
        poles = np.roots(den)
        if np.any(poles.real >= 0):
            raise ValueError(f"rig.model.den has unstable poles {np.round(poles, 3).tolist()}: "
                             "allowed only poles with negative real parts")
        return self


class RigConfig(_KindSection):
    """The experimental testing system (ETS) behind the ``Rig`` protocol."""

    SECTION: ClassVar[str] = "rig"
    DEFAULT_KIND: ClassVar[str] = "first-order"
    ACTUATORS: ClassVar[int] = 1   # actuators the rig drives in one step
    NOISE_SEED: ClassVar[str] = "seed"   # the field that seeds its measurement noise (a campaign's repeats)
    kind: Literal["first-order", "servo-hydraulic", "benchmark", "identified", "openfresco-tcp",
                  "marths"] = "first-order"
    stroke: float = Field(0.25, gt=0, le=5.0, description="command saturation |r| <= stroke, m")
    max_velocity: float | None = Field(
        None, gt=0, le=100.0,
        description="the actuator's rated velocity, m/s: a step whose command asks the first-order model for "
        "more (|k_hat r - y| / tau_hat above it) is velocity saturation; none: not checked (a simulated "
        "servo-hydraulic rig reports its valve saturation itself)")
    safety: SafetyConfig = Field(default_factory=SafetyConfig)

    @model_validator(mode="after")
    def _rest_within_limits(self):
        self._check_kind()
        rest = abs(self.safety.rest_position)
        limit = min(self.stroke, self.safety.max_r or self.stroke)
        if rest > limit:
            raise ConfigError(f"rig.safety.rest_position = {self.safety.rest_position} m is outside the command "
                              f"limit: allowed within +-{limit:g} m (rig.stroke, rig.safety.max_r)",
                              key="rig.safety.rest_position", value=self.safety.rest_position)
        return self

    def _check_kind(self) -> None:
        """A kind's own rule, checked before the shared ones."""


class SimulatedRigConfig(RigConfig):
    """The fields of every rig the engine simulates (``engine.rigs.simulated``):
    its measurement noise, quantisation and seed."""

    noise_rms: float = Field(0.0, ge=0, le=0.1, description="white measurement noise on y, m")
    force_noise_rms: float = Field(0.0, ge=0, le=1e6, description="white measurement noise on F, N")
    quantise: StrictBool = Field(False, description="16-bit quantisation of y over +-stroke")
    seed: int = Field(7, ge=0, le=SEED_MAX, description="seed of the measurement noise")


class FirstOrderRig(SimulatedRigConfig):
    # first-order: k/(tau s + 1), eq. (1)
    kind: Literal["first-order"] = "first-order"
    tau: float = Field(0.025, gt=0, le=10.0, description="first-order: plant time constant, s")
    k: float = Field(0.97, gt=0, le=10.0, description="first-order: plant gain")
    schedule: list[ScheduleStep] = Field(default_factory=list, max_length=MAX_SCHEDULE,
                                         description="first-order: plant changes mid-run")
    tau_amplitude_slope: float = Field(
        0.0, ge=0, le=100.0, description="first-order: tau grows by this fraction per metre of |y|")


class ServoHydraulicRig(SimulatedRigConfig):
    kind: Literal["servo-hydraulic"] = "servo-hydraulic"
    kp: float = Field(800.0, gt=0, le=1e5, description="servo-hydraulic: proportional gain of the controller")
    specimen: Literal["spring", "bouc-wen"] = Field("bouc-wen", description="servo-hydraulic: specimen model")
    spring_stiffness: float = Field(800e3, gt=0, le=1e10, description="servo-hydraulic spring specimen, N/m")


class BenchmarkRig(SimulatedRigConfig):
    kind: Literal["benchmark"] = "benchmark"
    benchmark: BenchmarkPlantConfig = Field(default_factory=BenchmarkPlantConfig,
                                            description="benchmark: the RTHS benchmark plant's parameters")


class IdentifiedRig(SimulatedRigConfig):
    kind: Literal["identified"] = "identified"
    model: IdentifiedModel | None = Field(None, description="identified: the rig model (eadc rehearse fills it)")

    def _check_kind(self) -> None:
        if self.model is None:
            raise ConfigError("rig.kind = identified needs rig.model (num, den, delay): "
                              "`eadc rehearse RECORDING.mcap` identifies one from a recorded run",
                              key="rig.kind", value="identified")


class OpenFrescoTcpRig(RigConfig):
    kind: Literal["openfresco-tcp"] = "openfresco-tcp"
    host: str = Field("127.0.0.1", max_length=253, description="openfresco-tcp: controller host")
    port: int = Field(8090, ge=1, le=65535, description="openfresco-tcp: controller port")
    data_size: int = Field(256, ge=2, le=65536, description="openfresco-tcp: doubles per message")
    connect_timeout: float = Field(5.0, gt=0, le=120.0, description="openfresco-tcp: connect timeout, s")
    step_timeout: float = Field(0.5, gt=0, le=60.0, description="openfresco-tcp: per-step reply timeout, s")
    poll: StrictBool = Field(True, description="openfresco-tcp: wait for each reply by polling the socket in a loop "
                       "(lowest round trip; the loop's core is busy anyway) rather than asleep in poll(2); "
                       "docs/real-rig.md")


class ActuatorCompensator(_Section):
    """What one actuator's compensator does not share with the others."""

    alpha: float | None = Field(None, gt=1.0, le=1000.0,
                                description="eq. (19) pole/zero ratio of this actuator's lead, > 1; none: "
                                "compensator.alpha")


class ActuatorSafety(_Section):
    """One actuator's own interlock limits (rig.actuators[i].safety); a limit
    left at none is rig.safety's.  The actuators share one safe state, so
    its hold, ramp and rest position are rig.safety's, and its ramp keeps
    to the lowest max_rate of them all."""

    max_r: float | None = Field(None, gt=0, le=10.0, description="this actuator's limit on |r|, m")
    max_y: float | None = Field(None, gt=0, le=10.0, description="this actuator's limit on |y|, m")
    max_F: float | None = Field(None, gt=0, le=1e9, description="this actuator's limit on |F|, N (its load cell's)")
    max_error: float | None = Field(None, gt=0, le=20.0, description="this actuator's limit on |r_{k-1} - y_k|, m")
    max_rate: float | None = Field(None, gt=0, le=1e6, description="this actuator's limit on |dr/dt|, m/s")


class ActuatorEstimator(_Section):
    """One actuator's own EKF settings (rig.actuators[i].estimator, eadc:
    one EKF per actuator); what it leaves at none is the run's estimator."""

    tau0: float | None = Field(None, gt=0, le=10.0, description="this actuator's initial tau estimate, s")
    k0: float | None = Field(None, gt=0, le=10.0, description="this actuator's initial k estimate")
    P0: tuple[float, float, float] | None = Field(None, description="this actuator's initial covariance diagonal")
    Q: tuple[float, float, float] | None = Field(None, description="this actuator's process noise diagonal")
    R: float | None = Field(None, gt=0, le=1.0, description="this actuator's measurement noise variance, m^2")


class ActuatorConfig(_Section):
    """One actuator of a rig with several (rig.actuators): its own settings;
    what it does not set is the run's."""

    compensator: ActuatorCompensator = Field(default_factory=ActuatorCompensator)
    safety: ActuatorSafety = Field(default_factory=ActuatorSafety)
    estimator: ActuatorEstimator = Field(default_factory=ActuatorEstimator)


class MarthsRig(RigConfig):
    """The multi-axial benchmark's rig (engine.marths, docs/marths.md): two
    actuators through a coupler on a one-storey frame, the 2 x 2 control
    plant with its noise, 18-bit quantisation and the 3.8 V command limit;
    the frame's restoring force fed back; or, with ``host``, a controller
    of both actuators over the network.  The safety limits apply to each
    actuator."""

    ACTUATORS: ClassVar[int] = 2
    NOISE_SEED: ClassVar[str] = "noise_seed"
    kind: Literal["marths"] = "marths"
    seed: int | None = Field(None, ge=0, le=SEED_MAX,
                             description="marths: the uncertain plant drawn with this seed (engine.marths.plant.draw); "
                             "none: the nominal plant")
    noise_seed: int | None = Field(123, ge=0, le=SEED_MAX,
                                   description="marths: seed of the strokes' measurement noise (123: the benchmark's "
                                   "nominal trial); none: no noise")
    clip: StrictBool = Field(False, description="marths: saturate the commands at 3.8 V before the plant (the "
                             "benchmark does not; it judges a trial that exceeds them not realizable)")
    feedback: Literal["model", "measured"] = Field(
        "model", description="marths: the restoring force the substructure takes at its interface. model: the "
        "frame's, from the measured strokes (the benchmark's physicalFrame_feedbackForce); measured: X's force "
        "and theta_1's moment from the actuators' measured forces (J^T F: a controller's load cells), "
        "theta_2's moment from the frame's model")
    actuators: list[ActuatorConfig] = Field(
        default_factory=list, max_length=2,
        description="marths: actuator 1's and actuator 2's own settings (compensator.alpha, safety limits), in "
        "that order; empty: both the run's")
    host: str | None = Field(
        None, max_length=253, description="marths: the controller of both actuators, over OpenFresco's generic "
        "TCP protocol with vectors (eadc rig-emulator --marths, or a lab's); none: the plant simulated in process")
    port: int = Field(8090, ge=1, le=65535, description="marths: the controller's port (with rig.host)")
    connect_timeout: float = Field(5.0, gt=0, le=120.0, description="marths: connect timeout, s (with rig.host)")
    step_timeout: float = Field(0.5, gt=0, le=60.0, description="marths: per-step reply timeout, s (with rig.host)")

    @model_validator(mode="after")
    def _both_or_none(self):
        if len(self.actuators) not in (0, 2):
            raise ConfigError(f"rig.actuators has {len(self.actuators)} entry: give one per actuator (2: "
                              "actuator 1's, then actuator 2's), or none", key="rig.actuators",
                              value=len(self.actuators))
        simulated = sorted({"seed", "noise_seed", "clip"} & self.model_fields_set)
        if self.host is not None and simulated:
            raise ConfigError(f"rig.{simulated[0]} sets the plant simulated in process; with rig.host the "
                              "controller's plant is its own (eadc rig-emulator --marths takes --marths-draw, "
                              f"--noise-seed and --clip): remove rig.{simulated[0]} or rig.host",
                              key=f"rig.{simulated[0]}", value=getattr(self, simulated[0]))
        return self

    def own_limits(self, i: int) -> dict[str, float]:
        """Actuator i's own limits (rig.actuators[i].safety), those it sets."""
        if not self.actuators:
            return {}
        return {k: v for k, v in self.actuators[i].safety.model_dump().items() if v is not None}

    def actuator_rig(self, i: int) -> MarthsRig:
        """This rig as actuator i's interlocks see it: rig.safety with its own limits."""
        return self.model_copy(update={"safety": self.safety.model_copy(update=self.own_limits(i)), "actuators": []})

    def estimators(self, run: RunConfig) -> tuple[EstimatorConfig, ...]:
        """Each actuator's EKF settings: run.estimator with its own
        (rig.actuators[i].estimator), validated as a whole."""
        if not self.actuators:
            return (run.estimator,) * self.ACTUATORS
        out = []
        for i, a in enumerate(self.actuators):
            own = {k: v for k, v in a.estimator.model_dump().items() if v is not None}
            try:
                out.append(EstimatorConfig.model_validate({**run.estimator.model_dump(), **own}) if own
                           else run.estimator)
            except ValidationError as exc:   # its own values, with the run's: name the actuator's entry
                why = exc.errors()[0]["msg"].removeprefix("Value error, ").replace("estimator.", "")
                raise ConfigError(f"{why} (actuator {i + 1}'s own EKF settings over the run's estimator)",
                                  key=f"rig.actuators.{i}.estimator", value=own) from None
        return tuple(out)

    def alphas(self, run: RunConfig) -> tuple[float, ...]:
        """Eq. (19)'s alpha of each actuator: its own, or compensator.alpha."""
        shared = getattr(run.compensator, "alpha", None)
        own = [a.compensator.alpha for a in self.actuators] or [None] * self.ACTUATORS
        return tuple(shared if a is None else a for a in own)

    def check_run(self, run: RunConfig) -> None:
        if run.substructure.kind != "marths":
            raise ConfigError("rig.kind = marths closes its loop through the benchmark's numerical substructure: "
                              "set substructure.kind = marths (or take the preset marths)",
                              key="substructure.kind", value=run.substructure.kind)
        if run.compensator.kind not in ("none", "eadc", "coupled", "rls-fir"):
            raise ConfigError(f"compensator.kind = {run.compensator.kind} drives one actuator; with rig.kind = "
                              "marths choose none, eadc (one EKF and eq. (19) per actuator), coupled or rls-fir",
                              key="compensator.kind", value=run.compensator.kind)
        if self.max_velocity is not None:
            raise ConfigError("rig.max_velocity is not checked by a maRTHS run (its commands are judged in volts, "
                              "the realizable metric); remove it", key="rig.max_velocity", value=self.max_velocity)
        c = run.compensator
        ekf = [i for i, a in enumerate(self.actuators) if a.estimator.model_dump(exclude_none=True)]
        self.estimators(run)   # each actuator's own EKF settings hold with the run's
        if ekf and c.kind != "eadc":
            why = ("the coupled EKF is one for both actuators: set estimator" if c.kind == "coupled"
                   else f"compensator.kind = {c.kind} has no EKF")
            raise ConfigError(f"rig.actuators[{ekf[0]}].estimator: {why}; an actuator's own EKF settings are "
                              "for compensator.kind = eadc (one EKF per actuator)",
                              key=f"rig.actuators.{ekf[0]}.estimator")
        own = [i + 1 for i, a in enumerate(self.actuators) if a.compensator.alpha is not None]
        if own and not hasattr(c, "alpha"):
            raise ConfigError(f"rig.actuators[{own[0] - 1}].compensator.alpha: compensator.kind = {c.kind} has no "
                              "alpha (eq. (19)'s lead); choose eadc or coupled, or remove it",
                              key=f"rig.actuators.{own[0] - 1}.compensator.alpha")
        if c.kind == "eadc" and (c.inverse != "eq19" or c.feedback != "none"):
            raise ConfigError("with rig.kind = marths the eadc compensator is eq. (19) per actuator: "
                              "compensator.inverse = eq19 and compensator.feedback = none",
                              key="compensator.inverse" if c.inverse != "eq19" else "compensator.feedback")


Rig = _kinds(RigConfig, FirstOrderRig, ServoHydraulicRig, BenchmarkRig, IdentifiedRig, OpenFrescoTcpRig,
             MarthsRig)


class EstimatorConfig(_Section):
    """The EKF of eqs. (5)-(18), state [y, tau, k]."""

    discretisation: Literal["forward", "exact"] = Field(
        "forward", description="forward: eq. (3), the paper's; exact: zero-order hold a = exp(-dt/tau)")
    y0: float = Field(0.0, ge=-10.0, le=10.0, description="initial y estimate, m")
    tau0: float = Field(0.01, gt=0, le=10.0, description="initial tau estimate, s")
    k0: float = Field(0.1, gt=0, le=10.0, description="initial k estimate")
    P0: tuple[float, float, float] = Field((1e-6, 1e-3, 1e-2), description="initial covariance diagonal (y, tau, k)")
    Q: tuple[float, float, float] = Field((1e-12, 1e-12, 1e-10), description="process noise diagonal (y, tau, k)")
    R: float = Field(1e-10, gt=0, le=1.0, description="measurement noise variance, m^2 (1e-10: 10 um rms)")
    tau_floor: float = Field(1e-3, gt=0, le=10.0, description="tau_hat is kept above this, s")
    k_floor: float = Field(0.01, gt=0, le=10.0,
                           description="k_hat is kept above this (the compensator divides by it)")
    # where tau and k are not learnt (engine.estimator, docs/adaptation.md)
    min_excitation: float = Field(
        10.0, ge=0, le=1e6,
        description="hold tau_hat and k_hat while |r| and |y| are both below this many sqrt(R) (the rig's motion "
        "is at the noise level, as at the start of a faded-in test); 0: learn from every sample, as the paper")
    hold_on_saturation: StrictBool = Field(
        True, description="hold tau_hat and k_hat while the command is at the stroke, the rig reports saturation "
        "or the command asks for more than rig.max_velocity, and for saturation_hold after; false: learn from "
        "every sample, as the paper")
    saturation_hold: float = Field(
        0.02, ge=0, le=10.0,
        description="keep holding tau_hat and k_hat this long after a saturation ends (the rig's recovery is not "
        "first-order either), s")

    @model_validator(mode="after")
    def _positive(self):
        for name in ("P0", "Q"):
            if any(v < 0 for v in getattr(self, name)):
                raise ValueError(f"estimator.{name} must hold three numbers >= 0")
        if self.tau0 <= self.tau_floor:
            raise ValueError(f"estimator.tau0 = {self.tau0} must be above estimator.tau_floor = {self.tau_floor}")
        return self


def _alpha():
    return Field(10.0, gt=1.0, le=1000.0, description="eq. (19) pole/zero ratio, > 1")


def _delay():
    return Field(0.025, ge=0, le=1.0, description="polynomial: delay to extrapolate over; "
                 "ats: the expected delay, a1's start value (a0 starts at 1, a2 at delay^2/2), s")


class CompensatorConfig(_KindSection):
    """Eq. (19) and the baselines to compare it with on the same rig.

    ``ats`` is the adaptive time series compensator (Chae, Kazemibidokhti,
    Ricles 2013; ``engine.ats``): r = a0 d + a1 d' + a2 d'', the coefficients
    identified by bounded least squares over a moving window."""

    SECTION: ClassVar[str] = "compensator"
    DEFAULT_KIND: ClassVar[str] = "eadc"
    kind: Literal["eadc", "none", "model-based", "polynomial", "ats", "coupled", "rls-fir"] = "eadc"


class EadcCompensator(CompensatorConfig):
    kind: Literal["eadc"] = "eadc"
    inverse: Literal["eq19", "exact"] = Field(
        "eq19", description="eadc: eq19, the paper's lead (tau s + 1) / (k (tau s / alpha + 1)); exact: the one-step "
        "inverse of the EKF's discrete model, r_k = (d_k+1 - a d_k) / b (a, b from tau_hat and k_hat in the "
        "estimator's own discretisation; no added pole, alpha unused)")
    target_ahead: bool = Field(
        True, description="eadc, inverse = exact: d_k+1 is known at step k (the excitation law and the "
        "substructure's central difference give it: every target source of eadc-lab); false: the target for "
        "t_k+1 is treated as arriving only then (an external master, an operator), and the inverse "
        "extrapolates it from d_k, d_k-1, d_k-2")
    feedback: Literal["none", "pi"] = Field(
        "none", description="eadc: feedback on the tracking error d_k - y_k added to the feedforward command; pi: "
        "gains from tau_hat and k_hat live (Kp = feedback_speed / k_hat, Ki = Kp / tau_hat), bounded by "
        "feedback_limit, with anti-windup")
    feedback_speed: float = Field(
        1.0, gt=0, le=20.0, description="eadc feedback: the error's closed-loop time constant is tau_hat / this")
    feedback_limit: float = Field(
        0.005, gt=0, le=1.0, description="eadc feedback: |feedback term| <= this, m; its change per step is "
        "also kept within half the command-rate limit (rig.safety.max_rate dt / 2) and the sum never "
        "beyond the command limit (rig.stroke, rig.safety.max_r)")
    alpha: float = _alpha()
    max_adapt_rate: float = Field(
        20.0, ge=0, le=1e6,
        description="eadc: the tau and k that eq. (19) uses follow tau_hat and k_hat at most this fast, as a "
        "relative change per second, 1/s (20: doubling takes 35 ms); 0: the estimates as they are, as the paper")

    def check_run(self, run: RunConfig) -> None:
        if self.feedback != "none":
            max_error = run.rig.safety.max_error or 0.25 * run.rig.stroke
            if self.feedback_limit >= max_error:
                raise ConfigError(f"compensator.feedback_limit = {self.feedback_limit:g} m must be below the "
                                  f"tracking-error interlock rig.safety.max_error = {max_error:g} m, or the "
                                  "feedback alone could trip it", key="compensator.feedback_limit",
                                  value=self.feedback_limit)


class NoCompensator(CompensatorConfig):
    kind: Literal["none"] = "none"


class ModelBasedCompensator(CompensatorConfig):
    kind: Literal["model-based"] = "model-based"
    alpha: float = _alpha()
    tau: float = Field(0.025, gt=0, le=10.0, description="model-based: fixed tau, s")
    k: float = Field(1.0, gt=0, le=10.0, description="model-based: fixed k")


class PolynomialCompensator(CompensatorConfig):
    kind: Literal["polynomial"] = "polynomial"
    delay: float = _delay()


class AtsCompensator(CompensatorConfig):
    kind: Literal["ats"] = "ats"
    delay: float = _delay()
    window: float = Field(1.0, gt=0, le=60.0,
                          description="ats: length of the least-squares window, s")
    update_every: int = Field(16, ge=1, le=100_000, description="ats: steps between updates of a0, a1, a2")
    a0_range: tuple[float, float] = Field((0.9, 1.1), description="ats: bounds of a0")
    a1_range: tuple[float, float] = Field((0.0, 0.060), description="ats: bounds of a1, s")
    a2_range: tuple[float, float] = Field((0.0, 3.2e-3), description="ats: bounds of a2, s^2")
    max_change: float = Field(0.01, gt=0, le=1.0,
                              description="ats: largest change of a coefficient per update, "
                              "as a fraction of its range")
    filter_cutoff: float = Field(20.0, gt=0, le=1e5,
                                 description="ats: cut-off of the 6th-order Butterworth low-pass on y "
                                 "(and on the command), Hz; below the Nyquist frequency 1/(2 dt)")
    min_amplitude: float = Field(1e-3, ge=0, le=10.0,
                                 description="ats: no adaptation while the command's amplitude "
                                 "(sqrt(2) times its rms over the window) is below this, m")

    @model_validator(mode="after")
    def _ats_ranges(self):
        for name, top in (("a0_range", 10.0), ("a1_range", 1.0), ("a2_range", 1.0)):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and -top <= lo <= hi <= top):
                raise ConfigError(f"compensator.{name} = [{lo:g}, {hi:g}] must be two finite numbers "
                                  f"-{top:g} <= low <= high <= {top:g}", key=f"compensator.{name}", value=[lo, hi])
        if not self.a1_range[0] <= self.delay <= self.a1_range[1]:
            raise ConfigError(f"compensator.delay = {self.delay:g} s is outside compensator.a1_range = "
                              f"[{self.a1_range[0]:g}, {self.a1_range[1]:g}] s: a1 starts at the delay",
                              key="compensator.delay", value=self.delay)
        return self

    def check_run(self, run: RunConfig) -> None:
        if self.filter_cutoff >= 0.5 / run.dt:
            raise ConfigError(f"compensator.filter_cutoff = {self.filter_cutoff:g} Hz must be below the Nyquist "
                              f"frequency 1/(2 dt) = {0.5 / run.dt:g} Hz", key="compensator.filter_cutoff",
                              value=self.filter_cutoff)
        window_steps = round(self.window / run.dt)
        if not self.update_every <= window_steps <= 1_000_000:
            raise ConfigError(f"compensator.window = {self.window:g} s is {window_steps} steps at dt = "
                              f"{run.dt:g} s: allowed from compensator.update_every ({self.update_every}) to "
                              "1,000,000 steps", key="compensator.window", value=self.window)


class CoupledCompensator(CompensatorConfig):
    """Several actuators on one specimen (rig.kind = marths): one EKF of
    each actuator's lag and the gain matrix K, K_hat^-1 d, then eq. (19) per
    actuator (engine.marths.coupled, docs/marths.md)."""

    kind: Literal["coupled"] = "coupled"
    alpha: float = _alpha()

    def check_run(self, run: RunConfig) -> None:
        if run.rig.ACTUATORS < 2:
            raise ConfigError("compensator.kind = coupled compensates several actuators together: it needs "
                              "rig.kind = marths; for one actuator choose eadc", key="compensator.kind",
                              value="coupled")


class RlsFirCompensator(CompensatorConfig):
    """RoDeAC's baseline for several actuators (rig.kind = marths): per
    actuator a 4-tap FIR inverse adapted by recursive least squares
    (lambda = 1) on the 20 Hz Butterworth-filtered stroke, started from the
    offline calibration on the benchmark's records (engine.marths.rls_fir,
    docs/marths.md)."""

    kind: Literal["rls-fir"] = "rls-fir"
    calibration: str | None = Field(
        None, min_length=1, max_length=4096,
        description="rls-fir: the offline calibration a run starts from, a JSON file of `eadc calibrate` "
        "(fitted on trials run without compensation, on this rig); none: the benchmark's own, on the "
        "simulated plant (engine.marths.calibration)")

    def check_run(self, run: RunConfig) -> None:
        if run.rig.ACTUATORS < 2:
            raise ConfigError("compensator.kind = rls-fir is the maRTHS benchmark's baseline of several actuators: "
                              "it needs rig.kind = marths; for one actuator choose eadc", key="compensator.kind",
                              value="rls-fir")


Compensator = _kinds(CompensatorConfig, EadcCompensator, NoCompensator, ModelBasedCompensator,
                     PolynomialCompensator, AtsCompensator, CoupledCompensator, RlsFirCompensator)

# the sections with kinds, by their key in the run config
KIND_SECTIONS: dict[str, type[_KindSection]] = {
    c.SECTION: c for c in (ExcitationConfig, SubstructureConfig, RigConfig, CompensatorConfig)}


class RunConfig(_Section):
    """One run: what drives it, through which substructure, on which rig,
    estimated and compensated how, for how long."""

    preset: str | None = Field(None, max_length=100, description="name of the preset this config started from")
    duration: float = Field(10.0, gt=0, le=3600.0, description="simulated duration, s")
    dt: float = Field(1e-3, ge=1e-5, le=0.1, description="control period, s")
    mode: Literal["fast", "realtime"] = Field("fast", description="fast: as fast as the machine goes; realtime: paced at dt")
    metrics_start: float = Field(2.0, ge=0, le=3600.0,
                                 description="metrics are computed from this time on (all of a shorter run), s")
    max_consecutive_overruns: int | None = Field(
        None, ge=0, le=MAX_STEPS,
        description="realtime watchdog: enter the safe state after this many late steps in a row (a step "
        "that ends more than dt after its release); none: max(10 steps, 10 ms); 0: never")
    max_overrun_fraction: float = Field(
        0.25, gt=0, le=1.0,
        description="realtime watchdog: enter the safe state when more than this fraction of the steps of "
        "one overrun_window were late; 1: never")
    loop_cpu: int | None = Field(
        None, ge=0, le=4095,
        description="pin the loop's thread to this CPU (Linux; the rest of the process is left where it is): "
        "on a lab machine, a core isolated for the test; none: wherever the OS puts it")
    overrun_window: float = Field(
        1.0, gt=0, le=3600.0,
        description="realtime watchdog: the window of max_overrun_fraction, s (at least 100 steps)")
    excitation: Excitation = Field(default_factory=SineExcitation)
    substructure: Substructure = Field(default_factory=NoSubstructure)
    rig: Rig = Field(default_factory=FirstOrderRig)
    estimator: EstimatorConfig = Field(default_factory=EstimatorConfig)
    compensator: Compensator = Field(default_factory=EadcCompensator)

    @model_validator(mode="after")
    def _coherent(self):
        ground = self.excitation.GROUND_MOTION
        if ground and not self.substructure.PRESENT:
            raise ConfigError("excitation.kind = ground-motion needs a numerical substructure: "
                              "set substructure.kind to base-isolated or mdof", key="excitation.kind")
        if self.substructure.NEEDS_GROUND_MOTION and not ground:
            raise ConfigError(f"substructure.kind = {self.substructure.kind} is driven by a ground motion: "
                              "set excitation.kind = ground-motion", key="substructure.kind")
        # each kind's rules against dt and the rig (opensees' analysis_dt, ats' window, the eadc's feedback)
        self.substructure.check_run(self)
        self.rig.check_run(self)
        self.compensator.check_run(self)
        if self.n_steps > MAX_STEPS:
            raise ValueError(f"duration / dt = {self.n_steps} steps is too many: allowed at most {MAX_STEPS:,}")
        return self

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def watchdog_consecutive(self) -> int:
        """Late steps in a row before the safe state (0: off): the config's,
        or max(10 steps, 10 ms) when it is none."""
        if self.max_consecutive_overruns is not None:
            return self.max_consecutive_overruns
        return max(10, math.ceil(0.01 / self.dt - 1e-9))

    @property
    def watchdog_window(self) -> int:
        """Steps per window of ``max_overrun_fraction``."""
        return max(100, int(round(self.overrun_window / self.dt)))


def describe_validation_error(err: ValidationError, model: type[BaseModel] | None = None) -> list[dict]:
    """One entry per bad field: its dotted key, its value, and a sentence
    saying what is wrong and what is allowed (range and meaning of a number,
    the choices, the known keys of a section for a misspelt one, the kinds
    that have a field given for another kind).  The CLI and the REST API
    both speak through this."""
    model = model or RunConfig
    out = []
    for e in err.errors():
        loc, section = _walk(model, [str(p) for p in e["loc"]])
        ctx = e.get("ctx") or {}
        etype = e["type"]
        message = e["msg"].removeprefix("Value error, ")
        value = e.get("input")
        if etype == "union_tag_invalid":   # a kind that is none of the section's: as a bad choice
            base = kind_base_at(model, loc)
            loc, section, etype = [*loc, "kind"], base, "literal_error"
            value = value.get("kind") if isinstance(value, dict) else value
            ctx = {"expected": _choices(list(base.KINDS) if base else [])}
        if "expected" in ctx:
            message = f"allowed: {ctx['expected']}"
        key = ".".join(loc)
        cause = ctx.get("error")
        if etype == "value_error" and isinstance(cause, ConfigError) and cause.key:
            key = cause.key  # a rule over several fields names its field
        allowed = _allowed(section, loc, etype)
        if etype == "extra_forbidden":
            foreign = _foreign(section, loc)
            if foreign:
                message, allowed = foreign, None
        if etype == "too_long":
            n = ctx.get("actual_length")
            message = f"{n} entries" if n is not None else "too many entries"
            allowed = allowed or f"allowed: at most {ctx.get('max_length')} entries"
        if allowed and allowed not in message:
            message = f"{message}; {allowed}"
        if isinstance(value, dict) and etype != "extra_forbidden":
            value = None  # a whole section: the key says which field
        if isinstance(value, (list, tuple)) and len(value) > LONG_VALUE:
            value = None  # a 1500x1500 matrix is not quoted back; the message gives its length
        out.append({"key": key or "(config)", "value": value, "message": message})
    return out


def _choices(values: list[str]) -> str:
    """'a', 'b' or 'c', as pydantic words the choices of a Literal."""
    quoted = [repr(v) for v in values]
    return quoted[0] if len(quoted) == 1 else f"{', '.join(quoted[:-1])} or {quoted[-1]}"


def _walk(model: type[BaseModel], loc: list[str]) -> tuple[list[str], type[BaseModel] | None]:
    """A pydantic error location as the user's dotted key (the kind tags a
    tagged union adds, ``rig.first-order.kp``, left out: ``rig.kp``) and the
    section model the field is in (the kind's own), or None."""
    shown, current = [], model
    for i, part in enumerate(loc):
        base = kind_base(current)
        if base is not None and part in base.KINDS:
            current = base.KINDS[part]
            continue
        shown.append(part)
        if i == len(loc) - 1:
            break
        current = _child(current, part)
    section = current if isinstance(current, type) and issubclass(current, BaseModel) else None
    return shown, section


def _child(current, part: str):
    """One step down a location: a list's item type for an index, a
    section's field annotation for a name, else None."""
    if part.isdigit():
        args = typing.get_args(current)
        return args[0] if args else None
    if isinstance(current, type) and issubclass(current, BaseModel) and part in current.model_fields:
        return current.model_fields[part].annotation
    return None


def kind_base_at(model: type[BaseModel], parts: list[str]) -> type[_KindSection] | None:
    """The section base whose union the dotted location ``parts`` is (``["rig"]``: ``RigConfig``)."""
    if not parts:
        return None
    parent = section_of(model, parts[:-1])
    info = parent.model_fields.get(parts[-1]) if parent is not None else None
    return kind_base(info.annotation) if info is not None else None


def _foreign(section: type[BaseModel] | None, loc: list[str]) -> str | None:
    """For a key this kind does not have but another kind of its section
    does: 'rig.kp is a servo-hydraulic field; this rig is first-order: ...'."""
    if section is None or not issubclass(section, _KindSection) or "KINDS" in section.__dict__:
        return None
    base = next(c for c in section.__mro__ if "KINDS" in c.__dict__)
    name, dotted = loc[-1], ".".join(loc)
    kinds = owners(base, name)
    if not kinds:
        return None
    kind = section.model_fields["kind"].default
    which = " or ".join(kinds)
    article = "an" if which[0] in "aeio" or which.startswith("mdof") else "a"
    to = f"= {kinds[0]}" if len(kinds) == 1 else f"to {which}"
    return (f"{dotted} is {article} {which} field; this {base.SECTION} is {kind}: set {base.SECTION}.kind "
            f"{to}, or remove {dotted}")


def _allowed(section: type[BaseModel] | None, loc: list[str], error_type: str) -> str | None:
    """'allowed: 0 < rig.tau <= 10 (first-order: plant time constant, s)' for
    a number, the known keys of a section for a misspelt key.  ``loc``: the
    dotted key's parts, ``section``: the model the field is in."""
    name = loc[-1] if loc else None
    if section is None or name is None:
        return None
    if error_type == "extra_forbidden":
        where = ".".join(p for p in loc[:-1] if not p.isdigit()) or "the run config"
        return f"unknown key: {where} takes {', '.join(section.model_fields)}"
    info = section.model_fields.get(name)
    if info is None:
        return None
    dotted = ".".join(loc)
    lo = hi = ""
    for m in info.metadata:
        if isinstance(m, Gt):
            lo = f"{_number(m.gt)} < "
        elif isinstance(m, Ge):
            lo = f"{_number(m.ge)} <= "
        elif isinstance(m, Lt):
            hi = f" < {_number(m.lt)}"
        elif isinstance(m, Le):
            hi = f" <= {_number(m.le)}"
    text = f"allowed: {lo}{dotted}{hi}" if (lo or hi) else None
    if error_type == "too_long":
        limit = next((m.max_length for m in info.metadata if isinstance(m, MaxLen)), None)
        text = f"allowed: at most {limit} entries" if limit is not None else None
    if info.description:
        text = f"{text} ({info.description})" if text else f"{dotted}: {info.description}"
    return text


def _number(x) -> str:
    """A bound as an operator writes it: 50000000, not 5e+07; 0.001, 1e-05."""
    return str(x) if isinstance(x, int) else f"{x:g}"


def section_of(model: type[BaseModel], parts: list[str]) -> type[BaseModel] | None:
    """The section model a dotted location (list indexes included) ends in;
    a tagged union's location ends in its base (``["rig"]``: ``RigConfig``)."""
    current = model
    for part in parts:
        base = kind_base(current)
        if base is not None:
            current = base.KINDS.get(part)   # only a kind's tag goes on from a union
            continue
        current = _child(current, part)
        if current is None:
            return None
    current = kind_base(current) or current
    return current if isinstance(current, type) and issubclass(current, BaseModel) else None


def validate_config(tree: dict) -> RunConfig:
    """A config tree as a RunConfig; ``ConfigError`` naming each bad key,
    its value and what is allowed (``errors``: every entry; ``key``,
    ``value``, ``rule``: the first's)."""
    try:
        return RunConfig.model_validate(tree)
    except ValidationError as err:
        raise config_error(err) from err


def config_error(err: ValidationError) -> ConfigError:
    """A failed validation as one ``ConfigError``."""
    entries = describe_validation_error(err)
    first = entries[0] if entries else {"key": None, "value": None, "message": ""}
    return ConfigError(format_validation_error(err, entries), key=first["key"], value=first["value"],
                       rule=first["message"], errors=entries)


def format_validation_error(err: ValidationError, entries: list[dict] | None = None) -> str:
    lines = []
    for e in entries if entries is not None else describe_validation_error(err):
        value = e["value"]
        # a rule over several fields quotes its values itself
        shown = "" if value is None or isinstance(value, dict) or e["message"].startswith(e["key"]) else f" = {value!r}"
        lines.append(f"{e['key']}{shown}: {e['message']}")
    return "invalid configuration:\n  " + "\n  ".join(lines)
