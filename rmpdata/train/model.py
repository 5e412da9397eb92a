"""The compact recover-then-predict model (after RMP-YOLO), sized by a :class:`ModelConfig`.

Forward pass on a batch from :func:`rmpdata.train.data.collate` (B samples, N_a agents, N_l segments,
T_p history steps, T_f future steps, K modes, width d):

1. Tokenisation: agent histories (B, N_a, T_p, F1) and the relative-motion sequences (B, N_l, T_p, F3)
   go through a sequence tokeniser (multi-scale 1-D convolutions with kernels 1, 3, 5, a 2-layer LSTM
   and an MLP; or a plain MLP over the flattened sequence, ``tokeniser = "mlp"``); map segments
   (B, N_l, P, F2) through a PointNet-like encoder (point MLP + max-pool + MLP).
2. Fusion: a cascade of three multi-context-gating blocks (agents with R, map with R, agents with map);
   map tokens = fused map + fused R.
3. ``layers_before_recovery`` local-attention layers: every token attends to its ``local_k`` nearest
   tokens (agents and map together, by the agent's last position / the segment centre), with sinusoidal
   encodings of those positions.
4. Recovery (``recovery = true``): an MLP gives each agent's recovered history (B, N_a, T_p, 4: x, y, vx,
   vy in the sample's frame, metres and m/s); a PointNet-like encoder of it is added to the agent token.
5. ``layers_after_recovery`` more local-attention layers; then a decoder: K learned motion queries plus
   the target's token attend to all tokens and give K trajectories (B, K, T_f, 2) metres with Laplace
   scales (B, K, T_f, 2) and K scores (B, K) (logits; softmax gives the probabilities).

No dropout and no random op in the forward pass: training is deterministic on CPU given the seed.
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from rmpdata.train.config import ModelConfig
from rmpdata.train.data import (
    AGENT_FEATURES,
    NUM_OBJECT_TYPES,
    RELATIVE_FEATURES,
    agent_feature_size,
    map_feature_size,
)

#: Fixed input scales (features are metres, m/s, m/s^2 in the data): keep first-layer inputs near unit size.
POSITION_SCALE = 10.0
VELOCITY_SCALE = 5.0


def _mlp(inputs: int, hidden: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(inputs, hidden), nn.LayerNorm(hidden), nn.ReLU(), nn.Linear(hidden, outputs)
    )


def masked_max(values: torch.Tensor, mask: torch.Tensor, dim: int) -> torch.Tensor:
    """Max over ``dim`` of the entries where ``mask`` is True; 0 where none is."""
    filled = values.masked_fill(~mask.unsqueeze(-1), float("-inf"))
    out = filled.max(dim=dim).values
    return torch.where(torch.isfinite(out), out, torch.zeros_like(out))


def sinusoidal_encoding(position: torch.Tensor, width: int, max_wavelength_m: float = 400.0) -> torch.Tensor:
    """(..., 2) metres -> (..., width): sin/cos of x and y at width/4 wavelengths from 1 m to ``max``."""
    count = width // 4
    wavelengths = torch.logspace(0.0, math.log10(max_wavelength_m), count, device=position.device)
    angles = position.unsqueeze(-1) * (2.0 * math.pi / wavelengths)  # (..., 2, count)
    return torch.cat([angles.sin(), angles.cos()], dim=-1).flatten(-2)


class SequenceTokeniser(nn.Module):
    """(B, N, T, F) sequences with (B, N, T) validity -> (B, N, d) tokens."""

    def __init__(self, features: int, steps: int, width: int, kind: str, lstm_layers: int) -> None:
        super().__init__()
        self.kind = kind
        if kind == "multiscale":
            self.convs = nn.ModuleList(nn.Conv1d(features, width, k, padding=k // 2) for k in (1, 3, 5))
            self.merge = nn.Linear(3 * width, width)
            self.lstm = nn.LSTM(width, width, num_layers=lstm_layers, batch_first=True)
            self.out = _mlp(width, width, width)
        else:
            self.out = _mlp(features * steps, width, width)

    def forward(self, sequences: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """(B, N, d) tokens from (B, N, T, F) sequences and their (B, N, T) validity (invalid steps zeroed)."""
        b, n, t, f = sequences.shape
        x = sequences * valid.unsqueeze(-1)
        if self.kind != "multiscale":
            return self.out(x.reshape(b, n, t * f))
        flat = x.reshape(b * n, t, f).transpose(1, 2)  # (BN, F, T)
        multi = torch.cat([F.relu(conv(flat)) for conv in self.convs], dim=1).transpose(1, 2)  # (BN, T, 3d)
        _, (hidden, _) = self.lstm(self.merge(multi))
        return self.out(hidden[-1]).reshape(b, n, -1)


class PointNetEncoder(nn.Module):
    """(B, N, P, F) point sets with (B, N, P) validity -> (B, N, d): point MLP, max-pool, MLP."""

    def __init__(self, features: int, width: int) -> None:
        super().__init__()
        self.point = _mlp(features, width, width)
        self.out = _mlp(width, width, width)

    def forward(self, points: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """(B, N, d) from (B, N, P, F) point sets and their (B, N, P) validity (max over valid points)."""
        return self.out(masked_max(self.point(points), valid, dim=2))


class ContextGating(nn.Module):
    """Gate every element by a context vector pooled from another set (multi-context gating)."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.element = nn.Linear(width, width)
        self.context = nn.Linear(width, width)
        self.norm = nn.LayerNorm(width)

    def forward(self, x: torch.Tensor, context_set: torch.Tensor, context_mask: torch.Tensor) -> torch.Tensor:
        """(B, N, d) ``x`` gated by the max of the valid ``context_set`` tokens (B, M, d), mask (B, M)."""
        context = masked_max(context_set, context_mask, dim=1)  # (B, d)
        return self.norm(x + self.element(x) * torch.sigmoid(self.context(context)).unsqueeze(1))


class MultiContextGating(nn.Module):
    """Fuse two token sets both ways: x gated by pooled y, y gated by pooled x."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.x_by_y = ContextGating(width)
        self.y_by_x = ContextGating(width)

    def forward(
        self, x: torch.Tensor, x_mask: torch.Tensor, y: torch.Tensor, y_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(``x`` gated by pooled ``y``, ``y`` gated by pooled ``x``); shapes as given, (B, N, d) and (B, M, d)."""
        return self.x_by_y(x, y, y_mask), self.y_by_x(y, x, x_mask)


class LocalAttentionLayer(nn.Module):
    """Pre-norm transformer layer where each token attends to its ``k`` nearest valid tokens."""

    def __init__(self, width: int, heads: int, k: int) -> None:
        super().__init__()
        self.heads = heads
        self.k = k
        self.norm1 = nn.LayerNorm(width)
        self.qk = nn.Linear(width, 2 * width)
        self.v = nn.Linear(width, width)
        self.proj = nn.Linear(width, width)
        self.norm2 = nn.LayerNorm(width)
        self.ffn = nn.Sequential(nn.Linear(width, 2 * width), nn.ReLU(), nn.Linear(2 * width, width))

    def forward(self, x: torch.Tensor, encoding: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
        """(B, N, d) tokens after the layer; ``encoding`` (B, N, d) positions, ``allowed`` (B, N, N) bool."""
        b, n, d = x.shape
        h = self.norm1(x)
        q, k = self.qk(h + encoding).chunk(2, dim=-1)  # positions steer who attends to whom
        v = self.v(h)  # values carry content only

        def heads(t: torch.Tensor) -> torch.Tensor:
            return t.reshape(b, n, self.heads, d // self.heads).transpose(1, 2)

        attended = F.scaled_dot_product_attention(
            heads(q), heads(k), heads(v), attn_mask=allowed.unsqueeze(1)
        )
        x = x + self.proj(attended.transpose(1, 2).reshape(b, n, d))
        return x + self.ffn(self.norm2(x))


def local_neighbourhood(position: torch.Tensor, mask: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N, N) bool: token j is among the ``k`` nearest valid tokens of token i (always itself if valid).

    Every query row has at least one allowed key as long as one token of the sample is valid.
    """
    distance = torch.cdist(position, position)  # (B, N, N)
    distance = distance.masked_fill(~mask.unsqueeze(1), float("inf"))
    k = min(k, position.shape[1])
    nearest = distance.topk(k, dim=-1, largest=False).indices
    allowed = torch.zeros_like(distance, dtype=torch.bool).scatter_(-1, nearest, True)
    return allowed & mask.unsqueeze(1)


class RecoveryModule(nn.Module):
    """Agent token -> recovered history (T_p, 4) -> PointNet-like encoding added to the token.

    Kept lean on purpose (the paper's module adds +1.2% parameters / +1.1% step time to MTR): the point
    encoder works at a quarter of the width, with a learned per-step bias instead of a step one-hot.
    """

    def __init__(self, width: int, history_steps: int) -> None:
        super().__init__()
        self.history_steps = history_steps
        hidden = max(8, width // 4)
        self.decode = _mlp(width, width, history_steps * 4)
        self.point_in = nn.Linear(4, hidden)
        self.step_bias = nn.Parameter(torch.zeros(history_steps, hidden))
        self.point_hidden = nn.Linear(hidden, hidden)
        self.out = nn.Linear(hidden, width)
        self.register_buffer(
            "scale",
            torch.tensor([POSITION_SCALE, POSITION_SCALE, VELOCITY_SCALE, VELOCITY_SCALE]),
            persistent=False,
        )

    def forward(self, tokens: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(tokens with the encoding added (B, N, d), recovered history (B, N, T_p, 4) in model units x scale)."""
        b, n, _ = tokens.shape
        normalised = self.decode(tokens).reshape(b, n, self.history_steps, 4)
        points = self.point_hidden(F.relu(self.point_in(normalised) + self.step_bias))  # (B, N, T_p, h)
        # every step of a real agent is a point; padded agents are masked out of the residual
        encoding = self.out(points.max(dim=2).values) * mask.unsqueeze(-1)
        return tokens + encoding, normalised * self.scale


class MotionDecoder(nn.Module):
    """K learned motion queries (plus the target token) attend to all tokens."""

    def __init__(self, width: int, heads: int, layers: int, num_modes: int, future_steps: int) -> None:
        super().__init__()
        self.future_steps = future_steps
        self.queries = nn.Parameter(torch.randn(num_modes, width) * 0.1)
        self.layers = nn.ModuleList(
            nn.TransformerDecoderLayer(
                width, heads, 2 * width, dropout=0.0, batch_first=True, norm_first=True
            )
            for _ in range(layers)
        )
        self.norm = nn.LayerNorm(width)
        self.trajectory = _mlp(width, 2 * width, future_steps * 4)
        self.score = _mlp(width, width, 1)

    def forward(
        self, target: torch.Tensor, memory: torch.Tensor, memory_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(trajectory (B, K, T_f, 2) m, Laplace scale (B, K, T_f, 2) m, mode logits (B, K)) of the target."""
        b = target.shape[0]
        q = self.queries.unsqueeze(0) + target.unsqueeze(1)  # (B, K, d)
        for layer in self.layers:
            q = layer(q, memory, memory_key_padding_mask=~memory_mask)
        q = self.norm(q)
        out = self.trajectory(q).reshape(b, q.shape[1], self.future_steps, 4)
        trajectory = out[..., :2] * POSITION_SCALE
        scale = F.softplus(out[..., 2:]) + 0.01  # Laplace scale in units of POSITION_SCALE
        return trajectory, scale * POSITION_SCALE, self.score(q).squeeze(-1)


def _agent_input_scale(history_steps: int) -> torch.Tensor:
    numeric = [1 / POSITION_SCALE] * 2 + [1.0, 1.0] + [1 / VELOCITY_SCALE] * 4 + [1.0]
    assert len(numeric) == len(AGENT_FEATURES)
    rest = [1.0] * NUM_OBJECT_TYPES + [1 / VELOCITY_SCALE] * 2 + [1.0] + [1.0] * history_steps
    return torch.tensor(numeric + rest)


def _relative_input_scale() -> torch.Tensor:
    scale = [1 / POSITION_SCALE] * 3 + [1.0] * 3
    assert len(scale) == len(RELATIVE_FEATURES)
    return torch.tensor(scale)


def _map_input_scale() -> torch.Tensor:
    return torch.tensor([1 / POSITION_SCALE] * 2 + [1.0] * (map_feature_size() - 2))


class RecoverThenPredict(nn.Module):
    """The model (see the module docstring); ``forward(batch)`` returns a dict of tensors."""

    def __init__(self, config: ModelConfig, history_steps: int, future_steps: int) -> None:
        super().__init__()
        config.check()
        self.config = config
        self.history_steps = history_steps
        self.future_steps = future_steps
        d = config.width
        self.agent_tokeniser = SequenceTokeniser(
            agent_feature_size(history_steps), history_steps, d, config.tokeniser, config.lstm_layers
        )
        self.relative_tokeniser = SequenceTokeniser(
            len(RELATIVE_FEATURES), history_steps, d, config.tokeniser, config.lstm_layers
        )
        self.map_encoder = PointNetEncoder(map_feature_size(), d)
        self.fuse_agents_relative = MultiContextGating(d)
        self.fuse_map_relative = MultiContextGating(d)
        self.fuse_agents_map = MultiContextGating(d)
        self.type_embedding = nn.Embedding(2, d)  # 0 agent, 1 map
        self.position_mlp = _mlp(d, d, d)
        self.before = nn.ModuleList(
            LocalAttentionLayer(d, config.heads, config.local_k) for _ in range(config.layers_before_recovery)
        )
        self.recovery = RecoveryModule(d, history_steps) if config.recovery else None
        self.after = nn.ModuleList(
            LocalAttentionLayer(d, config.heads, config.local_k) for _ in range(config.layers_after_recovery)
        )
        self.decoder = MotionDecoder(d, config.heads, config.decoder_layers, config.num_modes, future_steps)
        self.register_buffer("agent_scale", _agent_input_scale(history_steps), persistent=False)
        self.register_buffer("relative_scale", _relative_input_scale(), persistent=False)
        self.register_buffer("map_scale", _map_input_scale(), persistent=False)

    def forward(self, batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        """``trajectory``, ``scale``, ``logits`` (and ``recovered`` with the recovery module) of a batch."""
        agent_mask, map_mask = batch["agent_mask"], batch["map_mask"]
        agents = self.agent_tokeniser(batch["agents"] * self.agent_scale, batch["agent_step_valid"])
        relative = self.relative_tokeniser(batch["relative"] * self.relative_scale, batch["relative_valid"])
        map_tokens = self.map_encoder(batch["map"] * self.map_scale, batch["map_point_valid"])
        agents, relative_a = self.fuse_agents_relative(agents, agent_mask, relative, map_mask)
        map_tokens, relative_m = self.fuse_map_relative(map_tokens, map_mask, relative_a, map_mask)
        agents, map_tokens = self.fuse_agents_map(agents, agent_mask, map_tokens, map_mask)
        map_tokens = map_tokens + relative_m

        n_a = agents.shape[1]
        tokens = torch.cat([agents, map_tokens], dim=1)
        mask = torch.cat([agent_mask, map_mask], dim=1)
        position = torch.cat([batch["agent_position"], batch["map_position"]], dim=1)
        kinds = torch.cat(
            [torch.zeros_like(agent_mask, dtype=torch.long), torch.ones_like(map_mask, dtype=torch.long)],
            dim=1,
        )
        encoding = self.position_mlp(sinusoidal_encoding(position, tokens.shape[-1])) + self.type_embedding(
            kinds
        )
        allowed = local_neighbourhood(position, mask, self.config.local_k)
        for layer in self.before:
            tokens = layer(tokens, encoding, allowed)
        out: dict[str, torch.Tensor] = {}
        if self.recovery is not None:
            recovered_agents, recovered = self.recovery(tokens[:, :n_a], agent_mask)
            tokens = torch.cat([recovered_agents, tokens[:, n_a:]], dim=1)
            out["recovered"] = recovered
        for layer in self.after:
            tokens = layer(tokens, encoding, allowed)
        tokens = tokens * mask.unsqueeze(-1)
        trajectory, scale, logits = self.decoder(tokens[:, 0], tokens, mask)
        out.update(trajectory=trajectory, scale=scale, logits=logits)
        return out


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
