"""Trainer configs: frozen dataclasses, named presets, TOML files (no torch import here).

A :class:`TrainConfig` has three sections, each a frozen dataclass: ``data`` (what a sample holds),
``model`` (widths and switches) and ``optim`` (optimiser, schedule, epochs, masking). A TOML file has the
same sections; it may start from a named config with ``base = "tiny"`` and override single fields.
Unknown fields and impossible sizes are a :class:`TrainConfigError` naming the field, before any work.

Named configs (:data:`NAMED_CONFIGS`):

- ``tiny``: trains on 2 CPU cores in minutes (width 64, 8 agents, 16 map segments);
- ``small``: width 128, 16 agents, 32 segments;
- ``paper``: the paper's widths (256, as MTR), 32 agents, 64 segments, lr 1e-4 halved every 2 epochs;
- the ablation variants of the robustness study: ``tiny-a`` / ``small-a`` (no recovery module, clean
  data), ``tiny-b`` / ``small-b`` (no recovery, on-the-fly ``rmp70`` masking: augmentation only),
  ``tiny-c`` / ``small-c`` (the recovery module with ``rmp70``, which is also what ``tiny``/``small`` are).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rmpdata.errors import RmpdataError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: Which agents of a scenario are samples.
SAMPLE_SELECTIONS = ("targets", "scored", "full_future")
TOKENISERS = ("multiscale", "mlp")
PREDICTION_LOSSES = ("laplace", "smooth_l1")


class TrainConfigError(RmpdataError):
    """A trainer config with an unknown field, a wrong type or an impossible value."""


@dataclass(frozen=True)
class DataConfig:
    """What one sample holds (sizes of the padded axes and which agents are samples).

    Attributes:
        num_agents: N_a, the target plus its nearest other agents (by last observed position).
        num_segments: N_l, nearest map segments (by the target's last observed position).
        samples: ``targets`` (``is_target``), ``scored`` (``is_scored``) or ``full_future`` (every agent
            observed at the current step whose whole future is valid: many more samples on AV1).
        neighbour_radius_m: other agents farther than this from the target are left out.
    """

    num_agents: int = 8
    num_segments: int = 16
    samples: str = "targets"
    neighbour_radius_m: float = 100.0

    def check(self) -> None:
        """Raise :class:`TrainConfigError` for a value out of range (sizes, sample selection)."""
        _positive(self.num_agents, "data.num_agents")
        if self.num_segments < 0:
            raise TrainConfigError(f"data.num_segments must be >= 0, got {self.num_segments}")
        if self.samples not in SAMPLE_SELECTIONS:
            raise TrainConfigError(
                f"data.samples must be one of {', '.join(SAMPLE_SELECTIONS)}, got {self.samples!r}"
            )
        if not self.neighbour_radius_m > 0:
            raise TrainConfigError("data.neighbour_radius_m must be positive")


@dataclass(frozen=True)
class ModelConfig:
    """Widths and switches of :class:`rmpdata.train.model.RecoverThenPredict`.

    Attributes:
        width: token width d.
        heads: attention heads (must divide ``width``).
        local_k: each token attends to its ``local_k`` nearest tokens (agents and map together).
        layers_before_recovery / layers_after_recovery: local-attention layers (paper: 1 and 4).
        decoder_layers: layers of the motion-query decoder.
        num_modes: K predicted trajectories.
        recovery: the history-recovery module (False: the ablation).
        tokeniser: ``multiscale`` (1-D convolutions k = 1, 3, 5 + 2-layer LSTM + MLP) or ``mlp``.
        lstm_layers: LSTM layers of the multi-scale tokeniser.
    """

    width: int = 64
    heads: int = 4
    local_k: int = 16
    layers_before_recovery: int = 1
    layers_after_recovery: int = 4
    decoder_layers: int = 1
    num_modes: int = 6
    recovery: bool = True
    tokeniser: str = "multiscale"
    lstm_layers: int = 2

    def check(self) -> None:
        """Raise :class:`TrainConfigError` for a value out of range (widths, heads, layer counts)."""
        for name in ("width", "heads", "local_k", "num_modes", "lstm_layers", "decoder_layers"):
            _positive(getattr(self, name), f"model.{name}")
        for name in ("layers_before_recovery", "layers_after_recovery"):
            if getattr(self, name) < 0:
                raise TrainConfigError(f"model.{name} must be >= 0")
        if self.width % self.heads:
            raise TrainConfigError(
                f"model.width ({self.width}) must be a multiple of model.heads ({self.heads})"
            )
        if self.width % 4:
            raise TrainConfigError(
                f"model.width must be a multiple of 4 (sinusoidal encoding), got {self.width}"
            )
        if self.tokeniser not in TOKENISERS:
            raise TrainConfigError(f"model.tokeniser must be one of {', '.join(TOKENISERS)}")


@dataclass(frozen=True)
class OptimConfig:
    """Optimiser, schedule, losses and on-the-fly masking.

    Attributes:
        lr: AdamW learning rate; halved every ``lr_halve_every`` epochs from epoch ``lr_halve_from``.
        weight_decay: AdamW weight decay.
        grad_clip: maximum gradient norm.
        epochs: training epochs.
        batch_size: samples per step.
        recovery_weight: total loss = prediction + recovery_weight x recovery.
        prediction_loss: ``laplace`` (NLL of the winning mode) or ``smooth_l1``.
        mask_preset: on-the-fly corruption of a clean dataset: a masking preset name (``rmp70``), a
            pipeline file, or ``none``. A split is used as it is (no further corruption).
        log_every: steps between JSONL step lines.
    """

    lr: float = 1e-4
    weight_decay: float = 0.01
    grad_clip: float = 5.0
    lr_halve_every: int = 2
    lr_halve_from: int = 2
    epochs: int = 10
    batch_size: int = 32
    recovery_weight: float = 1.0
    prediction_loss: str = "laplace"
    mask_preset: str = "rmp70"
    log_every: int = 50

    def check(self) -> None:
        """Raise :class:`TrainConfigError` for a value out of range (rates, epochs, loss kind)."""
        if not self.lr > 0:
            raise TrainConfigError("optim.lr must be positive")
        for name in ("lr_halve_every", "epochs", "batch_size", "log_every"):
            _positive(getattr(self, name), f"optim.{name}")
        if self.lr_halve_from < 0 or self.weight_decay < 0 or self.grad_clip <= 0 or self.recovery_weight < 0:
            raise TrainConfigError("optim: lr_halve_from, weight_decay, recovery_weight >= 0, grad_clip > 0")
        if self.prediction_loss not in PREDICTION_LOSSES:
            raise TrainConfigError(f"optim.prediction_loss must be one of {', '.join(PREDICTION_LOSSES)}")


@dataclass(frozen=True)
class TrainConfig:
    """The whole trainer config (``name`` is informative)."""

    name: str = "custom"
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)

    def check(self) -> TrainConfig:
        """Check every section (raise :class:`TrainConfigError`) and return the config itself."""
        self.data.check()
        self.model.check()
        self.optim.check()
        return self

    def to_dict(self) -> dict[str, Any]:
        """The config as nested plain dicts (JSON-ready)."""
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        """The config as JSON with sorted keys (the same config gives the same text)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    def replace(self, section: str | None = None, **changes: Any) -> TrainConfig:
        """A copy with fields changed (``section`` = data/model/optim, or None for ``name``)."""
        if section is None:
            return dataclasses.replace(self, **changes).check()
        return dataclasses.replace(
            self, **{section: dataclasses.replace(getattr(self, section), **changes)}
        ).check()


_SECTIONS = {"data": DataConfig, "model": ModelConfig, "optim": OptimConfig}


def _positive(value: Any, name: str) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise TrainConfigError(f"{name} must be a positive integer, got {value!r}")


def from_dict(
    spec: dict[str, Any], *, source: str = "config", base: TrainConfig | None = None
) -> TrainConfig:
    """A config from a dict with sections ``data``, ``model``, ``optim`` (and ``name``, ``base``).

    Fields absent from ``spec`` keep the value of ``base`` (or of the named config ``spec["base"]``).
    """
    spec = dict(spec)
    if "base" in spec:
        base = named_config(str(spec.pop("base")))
    base = base or TrainConfig()
    unknown = sorted(set(spec) - {"name", *_SECTIONS})
    if unknown:
        raise TrainConfigError(
            f"{source}: unknown field(s) {', '.join(unknown)} (sections: data, model, optim)"
        )
    sections: dict[str, Any] = {}
    for name, kind in _SECTIONS.items():
        values = spec.get(name, {})
        if not isinstance(values, dict):
            raise TrainConfigError(f"{source}: [{name}] must be a table")
        current = getattr(base, name)
        known = {f.name: f for f in dataclasses.fields(kind)}
        bad = sorted(set(values) - set(known))
        if bad:
            raise TrainConfigError(f"{source}: unknown field(s) {', '.join(f'{name}.{b}' for b in bad)}")
        typed = {}
        for key, value in values.items():
            wanted = type(getattr(current, key))
            if wanted is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if type(value) is not wanted:
                raise TrainConfigError(
                    f"{source}: {name}.{key} must be {wanted.__name__}, got {type(value).__name__} {value!r}"
                )
            typed[key] = value
        sections[name] = dataclasses.replace(current, **typed)
    config = TrainConfig(name=str(spec.get("name", base.name)), **sections)
    try:
        return config.check()
    except TrainConfigError as exc:
        raise TrainConfigError(f"{source}: {exc}") from None


def _named() -> dict[str, TrainConfig]:
    tiny = TrainConfig(
        name="tiny",
        data=DataConfig(num_agents=8, num_segments=16),
        model=ModelConfig(width=64, heads=4, local_k=12, decoder_layers=1),
        # Few CPU epochs: a larger step than the paper's 1e-4, halved every 4 epochs.
        optim=OptimConfig(lr=1e-3, lr_halve_every=4, lr_halve_from=4, batch_size=64, epochs=8),
    )
    small = TrainConfig(
        name="small",
        data=DataConfig(num_agents=16, num_segments=32),
        model=ModelConfig(width=128, heads=8, local_k=24, decoder_layers=2),
        optim=OptimConfig(lr=5e-4, lr_halve_every=4, lr_halve_from=4, batch_size=64, epochs=16),
    )
    paper = TrainConfig(
        name="paper",
        data=DataConfig(num_agents=32, num_segments=64),
        model=ModelConfig(width=256, heads=8, local_k=16, decoder_layers=3),
        optim=OptimConfig(lr=1e-4, lr_halve_every=2, lr_halve_from=2, batch_size=32, epochs=30),
    )
    out = {"tiny": tiny, "small": small, "paper": paper}
    for base in (tiny, small):
        out[f"{base.name}-a"] = base.replace(name=f"{base.name}-a").replace("model", recovery=False)
        out[f"{base.name}-a"] = out[f"{base.name}-a"].replace("optim", mask_preset="none")
        out[f"{base.name}-b"] = base.replace(name=f"{base.name}-b").replace("model", recovery=False)
        out[f"{base.name}-c"] = base.replace(name=f"{base.name}-c")
    return {name: config.check() for name, config in out.items()}


NAMED_CONFIGS: dict[str, TrainConfig] = _named()


def named_config(name: str) -> TrainConfig:
    """The named config ``name`` (see the module docstring)."""
    if name not in NAMED_CONFIGS:
        raise TrainConfigError(f"unknown config {name!r}; named configs are {', '.join(NAMED_CONFIGS)}")
    return NAMED_CONFIGS[name]


def load_config(name_or_path: str | Path) -> TrainConfig:
    """A named config, or a TOML (or JSON) file of one."""
    text = str(name_or_path)
    if text in NAMED_CONFIGS:
        return NAMED_CONFIGS[text]
    path = Path(text)
    if not path.exists():
        raise TrainConfigError(f"{text}: neither a named config ({', '.join(NAMED_CONFIGS)}) nor a file")
    try:
        raw = path.read_text()
        spec = json.loads(raw) if path.suffix.lower() == ".json" else tomllib.loads(raw)
    except (OSError, json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise TrainConfigError(f"{path}: cannot read the trainer config: {exc}") from None
    return from_dict(spec, source=str(path))
