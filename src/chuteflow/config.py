"""One validated configuration for every chuteflow command.

Units are those of SPEC §1: lengths in grain diameters d, masses in grain masses m, times in
tau = sqrt(d/g), forces in m g, energies in m g d. Defaults are the paper's values (SPEC §3).

A configuration is a TOML file with the sections ``[contact]``, ``[geometry]``, ``[run]``,
``[engine]`` and ``[output]`` and an optional top-level ``preset = "name"`` whose values the file
then overrides. Unknown keys, out-of-range values and a time step above t_c/20 are refused with a
:class:`ConfigError` that names the key and the allowed range, before any work starts.
"""

from __future__ import annotations

import difflib
import math
import sys
from pathlib import Path
from typing import Any, Literal

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .constants import DT_PER_COLLISION, RHO_S, STEADY_TOL

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


class ContactConfig(_Section):
    """Contact law of SPEC §3 (eqs. 2-7)."""

    kn: float = Field(2e5, gt=0, le=1e9, description="normal stiffness [m g / d]")
    kt: float | None = Field(
        None, gt=0, le=1e9, description="tangential stiffness [m g / d]; default 2/7 kn"
    )
    gamma_n: float = Field(50.0, ge=0, le=1e5, description="normal damping [1/tau]")
    gamma_t: float = Field(0.0, ge=0, le=1e5, description="tangential damping [1/tau]")
    mu: float = Field(0.5, ge=0, le=100, description="Coulomb friction coefficient")
    A: float = Field(0.0, ge=0, le=100, description="cohesive well depth [m g d] (eq. 6)")
    l: float = Field(0.01, gt=0, le=0.5, description="cohesive well width [d] (SPEC §3)")
    rc: float | None = Field(
        None, gt=0, le=2.0, description="cohesion range beyond contact [d]; default 4 l"
    )
    coulomb_cap: Literal["total", "lammps"] = Field(
        "total",
        description="normal force the Coulomb cap sees: 'total' (with cohesion, eq. 4, SPEC §3)"
        " or 'lammps' (elastic + damping only, as a LAMMPS table overlay)",
    )

    @property
    def kt_value(self) -> float:
        return self.kn * 2.0 / 7.0 if self.kt is None else self.kt

    @property
    def rc_value(self) -> float:
        return 4.0 * self.l if self.rc is None else self.rc

    def collision_time(self, m_eff: float = 0.5) -> float:
        """Duration of a damped Hookean collision, t_c = pi / sqrt(kn/m_eff - gamma_n^2/4) [tau]."""
        w2 = self.kn / m_eff - self.gamma_n**2 / 4.0
        return math.pi / math.sqrt(w2) if w2 > 0 else math.inf

    def restitution(self, m_eff: float = 0.5) -> float:
        """Normal restitution e_n = exp(-gamma_n t_c / 2) (SPEC §3)."""
        return math.exp(-self.gamma_n * self.collision_time(m_eff) / 2.0)

    def peak_cohesive_force(self) -> float:
        """Peak attraction sqrt(2) e^(-1/2) A / l [m g], at r = d + l/sqrt(2) (SPEC §3)."""
        return math.sqrt(2.0) * math.exp(-0.5) * self.A / self.l


class GeometryConfig(_Section):
    """Box and bed (SPEC §2). Give either ``N`` (flowing grains) or ``H`` (bed height [d])."""

    Lx: float = Field(40.0, gt=0, le=10000, description="box length along the flow [d]")
    Ly: float = Field(10.0, gt=0, le=10000, description="box width [d]")
    H: float | None = Field(
        None, gt=0, le=100000, description="bed height [d], sets N; default 100 if N is unset"
    )
    N: int | None = Field(None, ge=1, le=100_000_000, description="number of flowing grains")
    phi_fill: float = Field(
        0.55, gt=0.3, lt=0.74, description="volume fraction used to turn H into N"
    )
    base_thickness: float = Field(
        1.0, ge=0.5, le=5.0, description="thickness of the frozen base slice [d] (SPEC §2)"
    )

    def replicated(self, nx: int, ny: int) -> GeometryConfig:
        """This geometry tiled nx x ny times along x and y (``run.replicate``): H stays, N
        (if given) grows with the area."""
        return self.model_copy(update={"Lx": self.Lx * nx, "Ly": self.Ly * ny,
                                       "N": None if self.N is None else self.N * nx * ny})

    def continuation_mismatch(self, child: GeometryConfig, nx: int = 1,
                              ny: int = 1) -> str | None:  # fmt: skip
        """Why ``child`` cannot continue this geometry's final state tiled nx x ny (a
        continuation keeps the grains), or None where it can; the caller names the setting."""
        expected = self.replicated(nx, ny)
        if expected == child:
            return None
        tiled = f", tiled {nx} x {ny} (run.replicate)," if (nx, ny) != (1, 1) else ""
        return (f"its geometry{tiled} ({expected}) differs from this run's ({child}); a "
                "continuation keeps the grains")

    def n_flowing(self) -> int:
        """Number of flowing grains: N if given, else H Lx Ly phi_fill / (pi/6)."""
        if self.N is not None:
            return self.N
        H = 100.0 if self.H is None else self.H
        return int(round(H * self.Lx * self.Ly * self.phi_fill * RHO_S))

    @model_validator(mode="after")
    def _n_or_h(self) -> GeometryConfig:
        if self.N is not None and self.H is not None:
            raise ValueError("geometry: give N (flowing grains) or H (bed height), not both")
        return self


class RunConfig(_Section):
    """Protocol (SPEC §5): settle under normal gravity, tilt to theta, run."""

    theta: float = Field(22.0, ge=0, le=89, description="inclination [deg]")
    dt: float = Field(1e-4, gt=0, le=0.01, description="time step [tau]")
    steps: int = Field(1_000_000, ge=0, le=10**10, description="steps after tilting")
    settle_max_time: float = Field(
        50.0, ge=0, le=1e5, description="longest settling under normal gravity [tau]"
    )
    settle_ke: float = Field(
        1e-4, gt=0, le=10, description="settled when kinetic energy per grain is below [m g d]"
    )
    seed: int = Field(0, ge=0, le=2**63 - 1, description="random seed")
    base_seed: int | None = Field(
        None, ge=0, le=2**63 - 1,
        description="the seed of the rough base alone (None: run.seed's). The pour draws "
        "run.seed's numbers either way, so runs that differ only in base_seed pour the same "
        "grains onto different bases, and base_seed = seed is the run without it",
    )
    until: Literal["steps", "steady"] = Field(
        "steps",
        description="'steps': run run.steps after tilting; 'steady': run until the regime is "
        "known (steady, no_flow, or unstable at run.max_time), judged on the KE series",
    )
    max_time: float = Field(
        1000.0, gt=0, le=1e6, description="with until = 'steady': the longest flow [tau]"
    )
    average_time: float = Field(
        50.0, gt=0, le=1e5,
        description="with until = 'steady': the span the KE must be flat over, which becomes "
        "the averaging window of the profiles [tau]",
    )
    steady_tol: float = Field(
        STEADY_TOL, gt=0, lt=1,
        description="steady: the KE changes by less than this (relative, 2 sigma) across the "
        "averaging window",
    )
    steady_rule: Literal["trend", "approach"] = Field(
        "trend",
        description="with until = 'steady': 'trend' calls the flow steady once its KE over "
        "the last average_time is flat to steady_tol at 2 sigma; 'approach' also needs the "
        "approach fit (analysis.ApproachFit) to put that window's KE within steady_tol of the "
        "extrapolated steady KE over its whole error range: longer runs, but a slow creep "
        "cannot pass",
    )
    steady_windows: int = Field(
        1, ge=1, le=20,
        description="with until = 'steady': once the flow is judged steady, it runs on for "
        "this many average_time windows in all, the last one averaged (with the lifetimes' "
        "span after it); the earlier ones give each fitted number's scatter between windows, "
        "the wander a window's own errors cannot see (analysis.WindowScatter needs 3)",
    )
    stop_runaway: bool = Field(
        True,
        description="with until = 'steady': stop as unstable before max_time where the flow is "
        "plainly running away (analysis.runaway)",
    )
    start_from: str | None = Field(
        None,
        description="a finished run's directory: start from its final state (continuation) "
        "instead of a poured and settled bed; its geometry must match",
    )
    replicate: tuple[int, int] = Field(
        (1, 1),
        description="with start_from: the parent's final state tiled nx x ny times along x and "
        "y, as LAMMPS's replicate (a wider bed already in the parent's flow); geometry.Lx and "
        "Ly (and N, if given) are then nx, ny (nx ny) times the parent's",
    )
    replicate_kick: float = Field(
        1e-6, ge=0, le=0.1,
        description="with replicate: rms velocity [sqrt(g d)] per component of a seeded random "
        "kick to every flowing grain, so that the copies part at once (0: exact copies, "
        "parted by round-off only)",
    )

    @model_validator(mode="after")
    def _replicate(self) -> RunConfig:
        nx, ny = self.replicate
        if not (1 <= nx <= 64 and 1 <= ny <= 64):
            raise ValueError(f"run.replicate = [{nx}, {ny}]: each allowed 1 to 64")
        return self  # that it has a parent (run.start_from) is checked where it runs

    @property
    def flow_steps(self) -> int:
        """Most steps after tilting: run.steps, or max_time / dt with until = 'steady'."""
        if self.until == "steady":
            return int(round(self.max_time / self.dt))
        return self.steps


class EngineConfig(_Section):
    """Numerical engine settings."""

    device: Literal["cpu", "cuda"] = Field(
        "cpu", description="backend: 'cpu' (Numba, all cores) or 'cuda' (one NVIDIA GPU)"
    )
    threads: int = Field(0, ge=0, le=4096, description="Numba threads; 0 = all cores")
    skin: float = Field(
        0.1, gt=0, le=2.0, description="neighbour-list skin [d] (SPEC §4), set by measurement"
    )
    max_overlap: float = Field(
        0.05, gt=0, le=0.5, description="overlap that stops a run as blown up [d]"
    )
    skin_frame: Literal["shear", "fixed"] = Field(
        "shear",
        description="the skin test's frame: 'shear' measures displacements against the mean "
        "flow's profile at each rebuild (a bound that holds for any flow; far fewer rebuilds in "
        "a chute), 'fixed' against rest (rebuild once a grain moved skin/2)",
    )


class OutputConfig(_Section):
    """How often things are written (in steps)."""

    thermo_every: int = Field(1000, ge=1, le=10**9, description="kinetic-energy series interval")
    checkpoint_every: int = Field(50_000, ge=1, le=10**10, description="checkpoint interval")
    dump_every: int = Field(50_000, ge=0, le=10**10, description="snapshot interval; 0 = none")
    sample_every: int = Field(
        100, ge=1, le=10**9, description="profile/stress sampling interval (steps), SPEC §6"
    )
    profile_window: int = Field(
        100, ge=1, le=10**9, description="samples averaged into one written profile"
    )
    profile_dz: float = Field(1.0, gt=0.01, le=50, description="profile bin width [d]")
    lifetime_time: float = Field(
        10.0, ge=0, le=1e6, description="contact lifetimes over the last ... of the run [tau]"
    )
    lifetime_every: int = Field(
        20, ge=1, le=10**6, description="contact-lifetime sampling interval (steps)"
    )
    lifetime_probe_every: float = Field(
        50.0, ge=0, le=1e6,
        description="every ... of the flow [tau] the contact lifetimes are also sampled for "
        "lifetime_time (probes/): the same contact numbers on earlier stretches of the flow, "
        "for errors that see its wander; 0 = none",
    )
    cluster_age: float = Field(
        0.3, gt=0, le=1e3,
        description="clusters of contacts lasting at least this long [tau], sampled with the "
        "lifetimes over the whole bed (contact_clusters.csv)",
    )
    cluster_range: float = Field(
        1.0, gt=0.5, le=2.0,
        description="a contact for the clusters: centres closer than this [d] (1.0: touching; "
        "the lifetimes' 1.01 d joins a dense bed into one cluster)",
    )
    lifetime_zlo: float | None = Field(
        None, ge=0, description="slab bottom [d from the base bottom]; default 20 % of the bed"
    )
    lifetime_zhi: float | None = Field(
        None, gt=0, description="slab top [d from the base bottom]; default 40 % of the bed"
    )


class Config(_Section):
    """The whole configuration. ``Config()`` is the paper's H = 100 chute at theta = 22 deg."""

    preset: str | None = Field(None, description="name of the preset the file builds on")
    contact: ContactConfig = ContactConfig()
    geometry: GeometryConfig = GeometryConfig()
    run: RunConfig = RunConfig()
    engine: EngineConfig = EngineConfig()
    output: OutputConfig = OutputConfig()

    @model_validator(mode="after")
    def _consistency(self) -> Config:
        problem = dt_problem(self.contact, self.run.dt) or box_problem(
            (self.geometry.Lx, self.geometry.Ly), (True, True), self.contact, self.engine,
            ("geometry.Lx", "geometry.Ly"))  # fmt: skip
        if problem:
            raise ValueError(problem)
        r, o = self.run, self.output
        if 0 < o.lifetime_probe_every <= o.lifetime_time:
            raise ValueError(
                f"output.lifetime_probe_every = {o.lifetime_probe_every:g} tau: allowed 0 (no "
                f"probes) or above output.lifetime_time = {o.lifetime_time:g} tau (probes do "
                "not overlap)"
            )
        if r.until == "steady":
            if r.average_time >= r.max_time:
                raise ValueError(
                    f"run.average_time = {r.average_time:g} must be below run.max_time = "
                    f"{r.max_time:g} tau"
                )
            if o.lifetime_time >= r.average_time:
                raise ValueError(
                    f"output.lifetime_time = {o.lifetime_time:g} must be below run.average_time"
                    f" = {r.average_time:g} tau: the lifetimes are sampled inside the window"
                )
        return self

    def to_toml(self) -> str:
        """The full configuration (every key, defaults resolved; keys left to their default
        rule, such as contact.kt = 2/7 kn, are left out) as TOML text (tomli_w)."""
        doc: dict[str, Any] = {} if self.preset is None else {"preset": self.preset}
        for section in ("contact", "geometry", "run", "engine", "output"):
            doc[section] = {k: v for k, v in getattr(self, section).model_dump().items()
                            if v is not None}  # fmt: skip
        return tomli_w.dumps(doc)


# --- presets -------------------------------------------------------------------------------

PRESETS: dict[str, dict[str, Any]] = {
    # The main job's default: a small cohesive chute for a 2-core laptop (about ten minutes)
    # that ends steady with a plug (paper §III.A). At 25 deg a 24 d bed without cohesion keeps
    # accelerating (unstable), while A = 0.1 holds it to a steady flow under a top layer that
    # barely shears (eq. 11: w = A (1 - 1/e) / (l sin theta) = 15 d, an upper bound); at
    # 22-24 deg cohesive beds of this size stop, or creep with their KE wandering by 15 %
    # (README, "Why 25 degrees"). run.until = "steady" stops it once its KE is flat over 50 tau
    # and averages that window. Realisations differ in how long the approach takes: 168-384 tau
    # (the laptop report's two seeds 208 and 375), hence max_time = 400.
    "quick": {
        "contact": {"A": 0.1},
        "geometry": {"Lx": 10.0, "Ly": 10.0, "H": 24.0},
        "run": {"theta": 25.0, "until": "steady", "max_time": 400.0, "average_time": 50.0,
                "steps": 1_500_000, "settle_max_time": 20.0, "settle_ke": 1e-3},
        "output": {"thermo_every": 1000, "checkpoint_every": 50_000, "dump_every": 250_000},
    },
    # The paper's sizes (SPEC §2), theta = 22 deg, A = 0.6, 10^7 steps after equilibration.
    "paper-H100": {
        "contact": {"A": 0.6},
        "geometry": {"N": 42_000},
        "run": {"theta": 22.0, "steps": 10_000_000},
        "output": {"thermo_every": 1000, "checkpoint_every": 200_000, "dump_every": 1_000_000},
    },
    "paper-H200": {
        "contact": {"A": 0.6},
        "geometry": {"N": 83_000},
        "run": {"theta": 22.0, "steps": 10_000_000},
        "output": {"thermo_every": 1000, "checkpoint_every": 200_000, "dump_every": 1_000_000},
    },
    "paper-H300": {
        "contact": {"A": 0.6},
        "geometry": {"N": 125_000},
        "run": {"theta": 22.0, "steps": 10_000_000},
        "output": {"thermo_every": 1000, "checkpoint_every": 200_000, "dump_every": 1_000_000},
    },
}


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def dt_problem(contact: ContactConfig, dt: float, name: str = "run.dt") -> str | None:
    """Why the time step dt [tau] is not allowed with ``contact``, or None: a binary collision
    is resolved with at least DT_PER_COLLISION steps (SPEC §3-4)."""
    top = contact.collision_time(0.5) / DT_PER_COLLISION
    if 0.0 < dt <= top:
        return None
    why = "is not positive" if dt <= 0.0 else f"is above t_c/{DT_PER_COLLISION} = {top:.4g} tau"
    return (f"{name} = {dt:g} {why} for kn = {contact.kn:g}, gamma_n = {contact.gamma_n:g}; "
            f"allowed: 0 < dt <= {top:.4g}")  # fmt: skip


def box_problem(box, periodic, contact: ContactConfig, engine: EngineConfig,
                names=("box[0]", "box[1]")) -> str | None:  # fmt: skip
    """Why a box side is too small, or None: a periodic side holds at least three cells of the
    neighbour list's range d + rc + skin, so that no pair sees two images of one grain."""
    cell = 1.0 + contact.rc_value + engine.skin
    for a in range(2):
        if periodic[a] and box[a] < 3 * cell:
            return (f"{names[a]} = {box[a]:g} is too small for a periodic side: allowed >= "
                    f"3 (d + rc + skin) = {3 * cell:.4g} d")  # fmt: skip
    return None


def check_box(box, periodic, contact: ContactConfig, engine: EngineConfig) -> None:
    """Raise :class:`ConfigError` with :func:`box_problem`'s reason."""
    problem = box_problem(box, periodic, contact, engine)
    if problem:
        raise ConfigError(problem)


def validated(section: type[_Section], values: dict[str, Any]) -> Any:
    """``section(**values)``, a validation error turned into a :class:`ConfigError`."""
    try:
        return section(**values)
    except ValidationError as err:
        raise ConfigError(format_error(err)) from None


def format_error(err: ValidationError) -> str:
    """A pydantic validation error as lines naming each setting and its allowed range."""
    msgs = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"])
        msg = e["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        if e["type"] == "extra_forbidden":
            msg = "unknown key" + _unknown_key_hint(e["loc"])
        ctx = e.get("ctx") or {}
        bounds = ", ".join(f"{k} {v}" for k, v in ctx.items() if k in ("gt", "ge", "lt", "le"))
        if bounds:
            msg += f" (allowed: {bounds})"
        msgs.append(f"{loc}: {msg}" if loc else msg)
    return "invalid configuration:\n  " + "\n  ".join(msgs)


def _unknown_key_hint(loc: tuple) -> str:
    """Where an unknown ``section.key`` lives instead, or the keys its section allows."""
    if len(loc) != 2 or loc[0] not in Config.model_fields:
        return ""
    section, key = loc
    homes = [f"{name}.{key}" for name, field in Config.model_fields.items()
             if isinstance(field.annotation, type) and issubclass(field.annotation, _Section)
             and key in field.annotation.model_fields]  # fmt: skip
    if homes:
        return f" in [{section}]; it is {' or '.join(homes)}"
    allowed = list(Config.model_fields[section].annotation.model_fields)
    lower = {name.lower(): name for name in allowed}
    close = difflib.get_close_matches(str(key).lower(), list(lower), n=1)
    hint = f"; did you mean {section}.{lower[close[0]]}?" if close else ""
    return f"{hint} (allowed in [{section}]: {', '.join(allowed)})"


def from_dict(data: dict[str, Any]) -> Config:
    """Validate a nested dict (a TOML document), applying ``preset`` first if named."""
    data = dict(data)
    preset = data.get("preset")
    if preset is not None:
        if preset not in PRESETS:
            raise ConfigError(
                f"preset: unknown preset {preset!r} (allowed: {', '.join(sorted(PRESETS))})"
            )
        base = _merge(PRESETS[preset], {})
        user_geo = data.get("geometry", {})
        if isinstance(user_geo, dict) and ("N" in user_geo or "H" in user_geo):
            base["geometry"] = {k: v for k, v in base.get("geometry", {}).items()
                                if k not in ("N", "H")}  # fmt: skip
        data = _merge(base, data)
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_error(err)) from None


def preset(name: str, **overrides: Any) -> Config:
    """A preset configuration, e.g. ``preset("quick")``, with nested overrides."""
    return from_dict(_merge({"preset": name}, overrides))


def apply_overrides(cfg: Config, overrides: dict[str, Any], where: str = "--set") -> Config:
    """``cfg`` with ``{"section.key": value}`` overrides applied, validated again.

    Setting ``geometry.N`` drops ``geometry.H`` and the reverse (they exclude each other)."""
    if not overrides:
        return cfg
    data = cfg.model_dump(exclude_none=True)
    for key, value in overrides.items():
        if "." not in key:
            raise ConfigError(f"{where} {key!r}: expected section.key, e.g. contact.A")
        section, name = key.strip().split(".", 1)
        if section not in ("contact", "geometry", "run", "engine", "output"):
            raise ConfigError(
                f"{where} {key!r}: unknown section {section!r} (allowed: contact, geometry, "
                "run, engine, output)"
            )
        data.setdefault(section, {})
        data[section][name] = value
        if name in ("N", "H") and section == "geometry":
            data[section].pop("H" if name == "N" else "N", None)
    data.pop("preset", None)
    return from_dict(data)


def load(path: str | Path | None = None, preset_name: str | None = None) -> Config:
    """Read a TOML configuration; with no path, the ``quick`` preset (or ``preset_name``)."""
    if path is None:
        return from_dict({"preset": preset_name or "quick"})
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot read the configuration: {err}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None
    if preset_name is not None:
        data.setdefault("preset", preset_name)
    return from_dict(data)


def continuation(run_dir: str | Path, overrides: dict[str, Any] | None = None) -> Config:
    """The configuration of a run that continues the finished run in ``run_dir`` from its final
    state (``run.start_from``): that run's own ``config.toml``, its law, slope, time step,
    geometry, run and output settings, less what was that run's alone (its own
    ``run.start_from`` and tiling, ``run.replicate`` and ``run.replicate_kick``) and the
    machine it ran on (``engine.device``, ``engine.threads``), then ``overrides``
    (``{"section.key": value}``, as ``apply_overrides``)."""
    d = Path(run_dir)
    if not (d / "config.toml").exists():
        raise ConfigError(f"run.start_from = {str(d)!r}: no run configuration there "
                          "(config.toml)")  # fmt: skip
    own, machine = RunConfig(), EngineConfig()
    cfg = apply_overrides(load(d / "config.toml"), {
        "run.start_from": str(d.resolve()), "run.replicate": list(own.replicate),
        "run.replicate_kick": own.replicate_kick, "engine.device": machine.device,
        "engine.threads": machine.threads}, where=f"{d / 'config.toml'}:")  # fmt: skip
    return apply_overrides(cfg, overrides or {})
