"""Generator configs (frozen dataclasses), pipelines, and reading them from TOML / JSON files or presets.

A pipeline file is an ordered list of generators::

    name = "rmp70"
    description = "RMP-YOLO training corruption: drop 70% of history steps at random"
    kinematics = "keep"     # or "rederive": heading and velocity from observed positions, any source

    [[generators]]
    name = "random_steps"
    ratio = 0.7
    agents = "all"          # targets | scored | non_targets | all
    types = []              # object types to act on; empty: every type

Every generator has the agent-selection fields ``agents``, ``types``, ``include_sdc`` and
``keep_current`` (``None``, the default, keeps the current step of predicted agents: ``is_target`` or
``is_scored``; ``true`` keeps it for every selected agent; ``false`` for none).

Errors (an unknown generator or field, a ratio outside [0, 1], a gap longer than the history) raise
:class:`ConfigError` naming the generator position and the field, before any data is read.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the tomli backport has the same API
    import tomli as tomllib

from rmpdata.dataset.schema import AGENT_SETS, OBJECT_TYPES
from rmpdata.errors import RmpdataError
from rmpdata.masking.distributions import DistributionError, IntDistribution

#: A pipeline's ``kinematics``: ``keep`` re-derives only what the parent flags as derived (AV1),
#: ``rederive`` re-derives heading and velocity from the observed positions for every source.
KINEMATICS_MODES: tuple[str, ...] = ("keep", "rederive")
NOISE_KINDS: tuple[str, ...] = ("gaussian", "random_walk")


class ConfigError(RmpdataError):
    """A masking pipeline config that cannot be used; the message names the file, generator and field."""


@dataclass(frozen=True)
class GeneratorConfig:
    """Fields every generator has: which agents it acts on and whether their current step is kept.

    Attributes:
        agents: ``targets`` (is_target), ``scored`` (is_scored), ``non_targets`` (not is_target) or ``all``.
        types: object types to act on (``rmpdata.dataset.schema.OBJECT_TYPES``); empty means every type.
        include_sdc: act on the self-driving car too (off by default: the ego pose is known exactly).
        keep_current: ``None`` keeps the current step of predicted agents (is_target or is_scored),
            ``True`` of every selected agent, ``False`` of none.
    """

    name: ClassVar[str] = ""
    agents: str = "all"
    types: tuple[str, ...] = ()
    include_sdc: bool = False
    keep_current: bool | None = None

    def check(self, where: str) -> None:
        """Raise :class:`ConfigError` for out-of-range fields (``where`` names the generator)."""
        if self.agents not in AGENT_SETS:
            raise ConfigError(f"{where}: agents must be one of {', '.join(AGENT_SETS)}, got {self.agents!r}")
        unknown = [t for t in self.types if t not in OBJECT_TYPES]
        if unknown:
            raise ConfigError(
                f"{where}: unknown object type(s) {unknown}; types are {', '.join(OBJECT_TYPES)}"
            )

    def check_history(self, history_steps: int, where: str) -> None:
        """Raise :class:`ConfigError` when a parameter does not fit a history of ``history_steps`` steps."""

    def to_json(self) -> dict[str, Any]:
        """The config as a JSON-able dict (``name`` first), the form manifests and mask files record."""
        out: dict[str, Any] = {"name": self.name}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, IntDistribution):
                value = value.to_json()
            elif isinstance(value, tuple):
                value = [
                    v.to_json() if isinstance(v, IntDistribution) else list(v) if isinstance(v, tuple) else v
                    for v in value
                ]
            out[f.name] = value
        return out


def _check_probability(value: float, where: str, name: str) -> None:
    if not (isinstance(value, (int, float)) and 0.0 <= float(value) <= 1.0):
        raise ConfigError(f"{where}: {name} must be in [0, 1], got {value!r}")


@dataclass(frozen=True)
class RandomSteps(GeneratorConfig):
    """Drop each eligible history step with probability ``ratio``.

    With ``exact``: exactly ``floor(ratio * eligible + 0.5)`` steps per track, chosen uniformly.
    """

    name: ClassVar[str] = "random_steps"
    ratio: float = 0.7
    exact: bool = False

    def check(self, where: str) -> None:
        """Raise :class:`ConfigError` naming ``where`` unless ``ratio`` is a probability."""
        super().check(where)
        _check_probability(self.ratio, where, "ratio")


@dataclass(frozen=True)
class Truncate(GeneratorConfig):
    """Late detection: only the last ``length`` history steps (current step included) stay observed.

    ``length`` is an integer >= 1 or a distribution. ``calibrate``: with ``--calibrate-from REF`` the
    length distribution is replaced, per object type, by REF's distribution of (history - first
    observed step) over its non-selected agents.
    """

    name: ClassVar[str] = "truncate"
    length: IntDistribution = field(default_factory=lambda: IntDistribution.fixed(1))
    calibrate: bool = False

    def check(self, where: str) -> None:
        """Raise :class:`ConfigError` naming ``where`` unless every length is at least one step."""
        super().check(where)
        if self.length.min < 1:
            raise ConfigError(
                f"{where}: length must be >= 1 (a track keeps at least one step), got {self.length.min}"
            )

    def check_history(self, history_steps: int, where: str) -> None:
        """Raise :class:`ConfigError` naming ``where`` when a length exceeds a ``history_steps``-step history."""
        if self.length.max > history_steps:
            raise ConfigError(
                f"{where}: length {self.length.max} is longer than the history ({history_steps} steps)"
            )


@dataclass(frozen=True)
class Occlusion(GeneratorConfig):
    """Contiguous gaps inside the observed stretch (between the first and last observed history step).

    ``gap_count`` gaps per track (integer or distribution, >= 0) of ``gap_length`` steps each (>= 1),
    placed without overlap and at least one observed step apart; gaps that do not fit are left out
    (the realised figures count what was placed). ``calibrate`` as for :class:`Truncate`.

    ``gap_count_by_span`` / ``gap_length_by_span`` (optional lists of distributions) condition the
    draws on the track's interior span ``W`` (observed steps strictly between its first and last
    observed step, 0 .. history - 2): entry ``min(W, len - 1)`` is used instead of ``gap_count`` /
    ``gap_length``. Calibration fills them, because longer observed stretches hold more gaps.
    """

    name: ClassVar[str] = "occlusion"
    gap_count: IntDistribution = field(default_factory=lambda: IntDistribution.fixed(1))
    gap_length: IntDistribution = field(default_factory=lambda: IntDistribution.fixed(2))
    gap_count_by_span: tuple[IntDistribution, ...] = ()
    gap_length_by_span: tuple[IntDistribution, ...] = ()
    calibrate: bool = False

    def count_distributions(self) -> tuple[IntDistribution, ...]:
        """The gap-count distributions: one per observed-span length, or the single ``gap_count``."""
        return self.gap_count_by_span or (self.gap_count,)

    def length_distributions(self) -> tuple[IntDistribution, ...]:
        """The gap-length distributions: one per observed-span length, or the single ``gap_length``."""
        return self.gap_length_by_span or (self.gap_length,)

    @property
    def max_gaps(self) -> int:
        """The most gaps any track can get."""
        return max(d.max for d in self.count_distributions())

    def check(self, where: str) -> None:
        """Raise :class:`ConfigError` naming ``where`` for a gap count outside 0..64 or a gap shorter than one step."""
        super().check(where)
        for d in self.count_distributions():
            if d.min < 0:
                raise ConfigError(f"{where}: gap_count must be >= 0, got {d.min}")
            if d.max > 64:
                raise ConfigError(f"{where}: gap_count must be <= 64, got {d.max}")
        for d in self.length_distributions():
            if d.min < 1:
                raise ConfigError(f"{where}: gap_length must be >= 1, got {d.min}")

    def check_history(self, history_steps: int, where: str) -> None:
        """Raise :class:`ConfigError` naming ``where`` when a gap cannot fit inside a ``history_steps``-step history."""
        # An interior gap leaves an observed step on each side.
        longest = max(d.max for d in self.length_distributions())
        if longest > history_steps - 2:
            raise ConfigError(
                f"{where}: gap_length {longest} is longer than the history allows "
                f"({history_steps} steps: an interior gap is at most {history_steps - 2})"
            )


@dataclass(frozen=True)
class IdSwitch(GeneratorConfig):
    """With ``probability`` per track, the identity changes at a random observed history step ``s``.

    Steps before ``s`` become a separate short track with a new id (``<track_id>~<s>``) that ends there,
    the agent keeps steps from ``s`` on. A track switches at most once per split.
    """

    name: ClassVar[str] = "id_switch"
    probability: float = 0.1

    def check(self, where: str) -> None:
        """Raise :class:`ConfigError` naming ``where`` unless ``probability`` is a probability."""
        super().check(where)
        _check_probability(self.probability, where, "probability")


@dataclass(frozen=True)
class DropAgent(GeneratorConfig):
    """With ``probability`` per track, the agent is missed for its whole history.

    Its current step too, unless kept.
    """

    name: ClassVar[str] = "drop_agent"
    agents: str = "non_targets"
    probability: float = 0.1

    def check(self, where: str) -> None:
        """Raise :class:`ConfigError` naming ``where`` unless ``probability`` is a probability."""
        super().check(where)
        _check_probability(self.probability, where, "probability")


@dataclass(frozen=True)
class Downsample(GeneratorConfig):
    """Keep only every ``every``-th history step, counted back from the current step."""

    name: ClassVar[str] = "downsample"
    every: int = 2

    def check(self, where: str) -> None:
        """Raise :class:`ConfigError` naming ``where`` unless ``every`` is an integer of at least 1."""
        super().check(where)
        if not (isinstance(self.every, int) and self.every >= 1):
            raise ConfigError(f"{where}: every must be an integer >= 1, got {self.every!r}")

    def check_history(self, history_steps: int, where: str) -> None:
        """Raise :class:`ConfigError` naming ``where`` when ``every`` exceeds a ``history_steps``-step history."""
        if self.every > history_steps:
            raise ConfigError(
                f"{where}: every {self.every} is longer than the history ({history_steps} steps)"
            )


@dataclass(frozen=True)
class Noise(GeneratorConfig):
    """Perception noise on observed history states.

    ``kind = "gaussian"``: independent per step. ``kind = "random_walk"``: correlated over time, an AR(1)
    process ``e[t] = correlation * e[t-1] + sqrt(1 - correlation**2) * std * z[t]`` (stationary std
    ``std``); ``correlation = 1`` is a pure random walk with per-step increment ``std``.
    Standard deviations: ``position_std`` (m, x and y), ``heading_std`` (rad), ``velocity_std`` (m/s, vx
    and vy); ``type_scale`` multiplies them per object type (types not listed: 1). Noise is quantised
    (positions to 2**-20 m, heading and velocity to 2**-12) so that a mask file carries it exactly.
    """

    name: ClassVar[str] = "noise"
    kind: str = "gaussian"
    position_std: float = 0.1
    heading_std: float = 0.02
    velocity_std: float = 0.1
    correlation: float = 0.9
    type_scale: tuple[tuple[str, float], ...] = ()

    def check(self, where: str) -> None:
        """Raise :class:`ConfigError` naming ``where`` for an unknown kind, a std or type scale outside [0, 1000), a bad correlation."""
        super().check(where)
        if self.kind not in NOISE_KINDS:
            raise ConfigError(f"{where}: kind must be one of {', '.join(NOISE_KINDS)}, got {self.kind!r}")
        for name in ("position_std", "heading_std", "velocity_std"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= float(value) < 1e3):
                raise ConfigError(f"{where}: {name} must be a number in [0, 1000), got {value!r}")
        _check_probability(self.correlation, where, "correlation")
        for type_name, scale in self.type_scale:
            if type_name not in OBJECT_TYPES:
                raise ConfigError(f"{where}: type_scale names unknown object type {type_name!r}")
            if not (isinstance(scale, (int, float)) and 0.0 <= float(scale) < 1e3):
                raise ConfigError(f"{where}: type_scale.{type_name} must be a number in [0, 1000)")


GENERATORS: dict[str, type[GeneratorConfig]] = {
    cls.name: cls for cls in (RandomSteps, Truncate, Occlusion, IdSwitch, DropAgent, Downsample, Noise)
}


#: Bounds on what a pipeline file (which may come from someone else, inside a mask file) can make
#: this machine hold: generators per pipeline, entries of a ``*_by_span`` list (a history has at most
#: ~110 steps), and distribution values in all (each distribution is bounded by ``MAX_VALUE``).
MAX_GENERATORS = 64
MAX_SPAN_ENTRIES = 256
MAX_PIPELINE_VALUES = 1_000_000


def _distribution_values(config: GeneratorConfig) -> int:
    """How many values the distributions of a generator config hold."""
    total = 0
    for f in fields(config):
        value = getattr(config, f.name)
        items = value if isinstance(value, tuple) else (value,)
        total += sum(len(v.values) for v in items if isinstance(v, IntDistribution))
    return total


def generator_from_dict(spec: dict[str, Any], where: str) -> GeneratorConfig:
    """Build one generator config from its table/dict (``name`` selects the kind)."""
    if not isinstance(spec, dict):
        raise ConfigError(f"{where}: a generator must be a table with a 'name', got {spec!r}")
    kind = spec.get("name")
    if kind not in GENERATORS:
        raise ConfigError(f"{where}: unknown generator {kind!r}; generators are {', '.join(GENERATORS)}")
    cls = GENERATORS[kind]
    where = f"{where} ({kind})"
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in spec.items():
        if key == "name":
            continue
        if key not in known:
            raise ConfigError(f"{where}: unknown field {key!r}; fields are {', '.join(sorted(known))}")
        default = getattr(cls(), key)
        try:
            if isinstance(default, IntDistribution):
                value = IntDistribution.parse(value, field=key)
            elif key.endswith("_by_span"):
                if not isinstance(value, list):
                    raise ConfigError(f"{where}: {key} must be a list of distributions")
                if len(value) > MAX_SPAN_ENTRIES:
                    raise ConfigError(
                        f"{where}: {key} has {len(value)} entries; at most {MAX_SPAN_ENTRIES} "
                        "(one per interior span of a history)"
                    )
                value = tuple(IntDistribution.parse(v, field=f"{key}[{i}]") for i, v in enumerate(value))
            elif key == "types":
                if isinstance(value, str):
                    value = [value]
                if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                    raise ConfigError(f"{where}: types must be a list of object type names, got {value!r}")
                value = tuple(value)
            elif key == "type_scale":
                if not isinstance(value, dict):
                    raise ConfigError(f"{where}: type_scale must be a table type -> scale")
                for type_name, scale in value.items():
                    if isinstance(scale, bool) or not isinstance(scale, (int, float)):
                        raise ConfigError(f"{where}: type_scale.{type_name} must be a number, got {scale!r}")
                value = tuple(sorted((str(k), float(v)) for k, v in value.items()))
            elif key == "keep_current":
                if value is not None and not isinstance(value, bool):
                    raise ConfigError(f"{where}: keep_current must be true, false or absent")
            elif isinstance(default, bool):
                if not isinstance(value, bool):
                    raise ConfigError(f"{where}: {key} must be true or false, got {value!r}")
            elif isinstance(default, float):
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ConfigError(f"{where}: {key} must be a number, got {value!r}")
                value = float(value)
            elif isinstance(default, int):
                if isinstance(value, bool) or not isinstance(value, int):
                    raise ConfigError(f"{where}: {key} must be an integer, got {value!r}")
        except DistributionError as exc:
            raise ConfigError(f"{where}: {exc}") from exc
        kwargs[key] = value
    config = cls(**kwargs)
    config.check(where)
    return config


def _type_scale_dict(config: GeneratorConfig) -> dict[str, Any]:
    out = config.to_json()
    if "type_scale" in out:
        out["type_scale"] = {k: v for k, v in out["type_scale"]}
    return out


@dataclass(frozen=True)
class Pipeline:
    """An ordered list of generators applied to each scenario's history, first to last.

    Attributes:
        generators: the generator configs in order.
        name: a short name (presets: ``rmp70``, ``late-detection``, ``occlusion``, ``noisy``, ``realistic``).
        description: one line for humans.
        defaults_history_steps: the history length (``current_step + 1``) that the built-in parameters
            of its ``calibrate = true`` generators were fitted to (``realistic``: 11, WOMD). Used without
            calibration on a dataset of another history length they would be meaningless (11-step
            truncations of a 50-step history), so that is refused; ``None``: not checked.
        kinematics: ``keep`` (default): the split re-derives the columns its parent's manifest flags as
            derived (``derived_columns``: AV1's heading, vx, vy) and keeps source kinematics (WOMD, AV2)
            as observed; ``rederive``: heading, vx and vy are re-derived from the observed positions for
            every source (strictly position-only splits). See docs/masking.md.
    """

    generators: tuple[GeneratorConfig, ...]
    name: str = ""
    description: str = ""
    defaults_history_steps: int | None = None
    kinematics: str = "keep"

    def to_json(self) -> dict[str, Any]:
        """JSON-able form; ``Pipeline.from_dict(p.to_json()) == p``."""
        out: dict[str, Any] = {
            "name": self.name,
            "description": self.description,
            "generators": [_type_scale_dict(g) for g in self.generators],
        }
        if self.defaults_history_steps is not None:
            out["defaults_history_steps"] = self.defaults_history_steps
        if self.kinematics != "keep":  # absent by default, so existing splits' records are unchanged
            out["kinematics"] = self.kinematics
        return out

    @classmethod
    def from_dict(cls, spec: dict[str, Any], *, source: str = "pipeline") -> Pipeline:
        """Build and check a pipeline from a dict (``source`` names the file in errors)."""
        if not isinstance(spec, dict):
            raise ConfigError(f"{source}: a pipeline must be a table with a 'generators' list")
        unknown = set(spec) - {"name", "description", "generators", "defaults_history_steps", "kinematics"}
        if unknown:
            raise ConfigError(
                f"{source}: unknown field(s) {', '.join(sorted(unknown))}; a pipeline has name, description, "
                "generators, defaults_history_steps, kinematics"
            )
        kinematics = spec.get("kinematics", "keep")
        if kinematics not in KINEMATICS_MODES:
            raise ConfigError(
                f"{source}: kinematics must be one of {', '.join(KINEMATICS_MODES)}, got {kinematics!r}"
            )
        fitted = spec.get("defaults_history_steps")
        if fitted is not None and (isinstance(fitted, bool) or not isinstance(fitted, int) or fitted < 1):
            raise ConfigError(f"{source}: defaults_history_steps must be a positive integer, got {fitted!r}")
        gens = spec.get("generators")
        if not isinstance(gens, list) or not gens:
            raise ConfigError(f"{source}: 'generators' must be a non-empty list of generator tables")
        if len(gens) > MAX_GENERATORS:
            raise ConfigError(f"{source}: {len(gens)} generators; a pipeline has at most {MAX_GENERATORS}")
        configs_list: list[GeneratorConfig] = []
        values = 0
        for i, g in enumerate(gens):
            configs_list.append(generator_from_dict(g, f"{source}: generator {i + 1}"))
            values += _distribution_values(configs_list[-1])
            if values > MAX_PIPELINE_VALUES:  # checked as it goes: one generator's worth at most on top
                raise ConfigError(
                    f"{source}: generator {i + 1}: the pipeline's distributions hold more than "
                    f"{MAX_PIPELINE_VALUES:,} values in all; refusing it"
                )
        configs = tuple(configs_list)
        return cls(
            generators=configs,
            name=str(spec.get("name", "")),
            description=str(spec.get("description", "")),
            defaults_history_steps=fitted,
            kinematics=str(kinematics),
        )

    def check_history(self, history_steps: int, *, source: str = "pipeline") -> None:
        """Raise :class:`ConfigError` when a generator does not fit a history of ``history_steps`` steps."""
        for i, g in enumerate(self.generators):
            g.check_history(history_steps, f"{source}: generator {i + 1} ({g.name})")

    @property
    def needs_calibration(self) -> bool:
        """Whether a generator asks to be calibrated from a reference dataset."""
        return any(getattr(g, "calibrate", False) for g in self.generators)

    def replace(self, **changes: Any) -> Pipeline:
        """A copy of the pipeline with the fields in ``changes`` replaced."""
        return dataclasses.replace(self, **changes)


def load_pipeline(path: Path | str) -> Pipeline:
    """Read a pipeline from a ``.toml`` or ``.json`` file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the pipeline config: {exc}") from exc
    try:
        if path.suffix.lower() == ".json":
            spec = json.loads(text)
        else:
            spec = tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: cannot parse the pipeline config: {exc}") from exc
    return Pipeline.from_dict(spec, source=str(path))


def preset_names() -> list[str]:
    """Names of the presets shipped in ``rmpdata/masking/presets``."""
    folder = resources.files("rmpdata.masking") / "presets"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_preset(name: str) -> Pipeline:
    """The shipped preset ``name`` (``rmp70``, ``late-detection``, ``occlusion``, ``noisy``, ``realistic``)."""
    names = preset_names()
    if name not in names:
        raise ConfigError(f"unknown preset {name!r}; presets are {', '.join(names)}")
    resource = resources.files("rmpdata.masking") / "presets" / f"{name}.toml"
    spec = tomllib.loads(resource.read_text())
    return Pipeline.from_dict(spec, source=f"preset {name}")
